"""Harder synthetic sequences: the options of ``generate(..., hardness=Hardness(...))``, each off by default, and
the camera-side models they add (fast hand-held rotation, exposure jumps, the shutter of motion blur).

- ``rotation`` (degrees a frame, 0 = off): the camera's orientation follows a sweep path (yaw sweeping back and
  forth, bounded pitch and roll: ``SweepPath``) re-timed frame by frame so that the inter-frame rotation angle
  follows a speed profile of median ``rotation`` (a slow +-20 % sweep of speed and a fast +-8 % wobble, capped at
  ``ROTATION_CAP``): ``HandHeldRotation``. Each frame also carries a small jitter rotation about all three axes.
- ``exposure_jumps``: auto-exposure steps on top of the smooth drift, every 8-20 frames: ``ExposureJumps``.
- ``motion_blur`` (share S of the frame interval the shutter is open, 0 = off): a frame's image is the mean of n
  renders at the poses ``interpolate_pose(frame i, frame i + 1, t)`` for t = S k / (n - 1), k = 0..n-1, with n from
  the pixel motion over the shutter (``subframe_count``); depth, labels and the pose are those of t = 0.
- ``lead_car`` (street): a van driving ahead in the camera's lane at the camera's speed (``street.LeadVan``).
- ``low_texture`` (share F of texture contrast removed from large surfaces): ``materials.flattened``.

Each option draws from its own random streams (``camera.stream`` keys "fast-rotation", "exposure-jumps",
"lead-car"), so switching one on leaves every other part of the sequence as it was.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from .camera import Exposure, SmoothSignal, stream

MAX_ROTATION = 12.0     # degrees a frame: the largest median --rotation accepted
ROTATION_CAP = 15.0     # degrees a frame no inter-frame rotation exceeds
_SPEED_CAP = 14.5       # degrees a frame the speed profile is clipped to (margin to ROTATION_CAP for the solver)
JUMP_GAP = (8, 20)      # frames between exposure jumps (inclusive)
JUMP_DOWN, JUMP_UP = (0.6, 0.8), (1.25, 1.6)  # gain factors of one jump
JUMP_OFFSET = 0.03      # offset step of one jump
GAIN_RANGE = (0.45, 2.0)  # the overall gain a_i stays inside
OFFSET_LEVEL = 0.06     # |sum of the offset steps| stays at most this
SUBFRAMES = (3, 8)      # sub-frame renders a blurred frame averages (fewest, most)
SUBFRAME_SPACING = 2.0  # pixels of motion between sub-frames the count aims at


class HardnessError(ValueError):
    """A Hardness option out of its range; ``option`` names it."""

    def __init__(self, option: str, message: str):
        self.option = option
        super().__init__(f"{option} {message}")


def _number(option: str, value, lo: float, hi: float, what: str) -> float:
    """``value`` as a float in [lo, hi], else HardnessError naming the option and the range."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise HardnessError(option, f"must be a number ({what}), got {value!r}")
    v = float(value)
    if not lo <= v <= hi:  # also refuses NaN
        raise HardnessError(option, f"must be in [{lo:g}, {hi:g}] ({what}), got {value!r}")
    return v


def _flag(option: str, value) -> bool:
    """``value`` as a bool, else HardnessError naming the option."""
    if not isinstance(value, (bool, np.bool_)):
        raise HardnessError(option, f"must be True or False, got {value!r}")
    return bool(value)


@dataclass(frozen=True)
class Hardness:
    """Options that make a synthetic sequence harder; every one off by default (then the output is byte-identical
    to a render without them)."""

    rotation: float = 0.0        # median inter-frame rotation, degrees a frame; 0 = the scene's own gentle motion
    exposure_jumps: bool = False  # sudden auto-exposure steps every 8-20 frames
    motion_blur: float = 0.0     # shutter open for this share of the frame interval; 0 = no blur
    lead_car: bool = False       # street: a van ahead in the camera's lane at the camera's speed
    low_texture: float = 0.0     # share of texture contrast removed from large surfaces; 1 = flat-shaded

    def __post_init__(self):
        rotation = _number("rotation", self.rotation, 0.0, MAX_ROTATION,
                           f"degrees a frame: 0 = off, at most {MAX_ROTATION:g}")
        values = {"rotation": rotation, "exposure_jumps": _flag("exposure_jumps", self.exposure_jumps),
                  "motion_blur": _number("motion_blur", self.motion_blur, 0.0, 1.0,
                                         "the shutter's share of the frame interval"),
                  "lead_car": _flag("lead_car", self.lead_car),
                  "low_texture": _number("low_texture", self.low_texture, 0.0, 1.0,
                                         "the share of texture contrast removed")}
        for key, v in values.items():
            object.__setattr__(self, key, v)

    @property
    def active(self) -> bool:
        """Whether any option is on."""
        return self != Hardness()

    def as_dict(self) -> dict:
        """The options as plain values (for synthetic.json)."""
        return asdict(self)


# ---------------------------------------------------------------------------------------------------------------
# Rotations


def euler_yxz(yaw, pitch, roll) -> np.ndarray:
    """rot_y(yaw) @ rot_x(pitch) @ rot_z(roll) for arrays of angles (radians), shape (..., 3, 3)."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    R = np.empty(np.broadcast(cy, cp, cr).shape + (3, 3))
    R[..., 0, 0] = cy * cr + sy * sp * sr
    R[..., 0, 1] = -cy * sr + sy * sp * cr
    R[..., 0, 2] = sy * cp
    R[..., 1, 0] = cp * sr
    R[..., 1, 1] = cp * cr
    R[..., 1, 2] = -sp
    R[..., 2, 0] = -sy * cr + cy * sp * sr
    R[..., 2, 1] = sy * sr + cy * sp * cr
    R[..., 2, 2] = cy * cp
    return R


def rotation_angle(M: np.ndarray) -> np.ndarray:
    """Rotation angle (radians, in [0, pi]) of rotation matrices M (..., 3, 3), accurate near 0 and pi."""
    skew = np.stack([M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0], M[..., 1, 0] - M[..., 0, 1]], -1)
    cos = 0.5 * (M[..., 0, 0] + M[..., 1, 1] + M[..., 2, 2] - 1.0)
    return np.arctan2(0.5 * np.linalg.norm(skew, axis=-1), cos)


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector w (axis times angle), by Rodrigues' formula."""
    w = np.asarray(w, dtype=np.float64)
    theta = float(np.linalg.norm(w))
    W = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if theta < 1e-12:
        return np.eye(3) + W
    return np.eye(3) + math.sin(theta) / theta * W + (1.0 - math.cos(theta)) / theta ** 2 * (W @ W)


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector (axis times angle) of a rotation matrix with angle below pi."""
    theta = float(rotation_angle(R))
    v = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-12:
        return v
    return v * (theta / math.sin(theta))


def interpolate_pose(R0: np.ndarray, c0: np.ndarray, R1: np.ndarray, c1: np.ndarray,
                     t: float) -> tuple[np.ndarray, np.ndarray]:
    """The pose at fraction t from (R0, c0) to (R1, c1): rotation by slerp, centre on the straight line."""
    R = R0 @ so3_exp(t * so3_log(R0.T @ R1))
    return R, c0 + t * (c1 - c0)


@dataclass(frozen=True)
class SweepAmplitudes:
    """How far a sweep path turns (radians): yaw amplitude, pitch about ``pitch0``, roll."""

    yaw: float
    pitch: float
    roll: float
    pitch0: float = 0.0


ROOM_SWEEPS = SweepAmplitudes(yaw=1.8, pitch=0.2, roll=0.08, pitch0=-0.22)  # +-100 deg yaw, 1-24 deg down
STREET_SWEEPS = SweepAmplitudes(yaw=0.5, pitch=0.08, roll=0.05)  # around the car's own orientation


class SweepPath:
    """Orientation along a path parameter tau: yaw sweeping back and forth, pitch and roll bounded (their periods in
    tau are shorter than yaw's, their amplitudes much smaller, so yaw dominates except where a sweep reverses)."""

    def __init__(self, rng: np.random.Generator, amp: SweepAmplitudes, yaw0: float = 0.0):
        self.amp, self.yaw0 = amp, float(yaw0)
        self.yaw = SmoothSignal(rng, (50.0, 150.0), 3)
        self.pitch = SmoothSignal(rng, (25.0, 70.0), 3)
        self.roll = SmoothSignal(rng, (25.0, 70.0), 3)

    def __call__(self, tau) -> np.ndarray:
        """R(tau), (..., 3, 3) for an array of tau."""
        a = self.amp
        return euler_yxz(self.yaw0 + a.yaw * self.yaw(tau), a.pitch0 + a.pitch * self.pitch(tau),
                         a.roll * self.roll(tau))


def first_crossing(angle: Callable[[np.ndarray], np.ndarray], tau0: float, target: float, span: float,
                   grid: int = 32) -> float:
    """The first tau >= tau0 where ``angle(tau)`` (vectorised) reaches ``target``: a grid search over growing spans,
    then three grid refinements of the bracket and a linear step. Grids have a fixed size, so the result never
    depends on anything but the arguments."""
    if float(angle(np.array([tau0]))[0]) >= target:
        return tau0
    k = np.arange(1, grid + 1) / grid
    lo, hi = tau0, None
    for _ in range(8):
        g = angle(tau0 + span * k)
        hit = np.nonzero(g >= target)[0]
        if hit.size:
            j = int(hit[0])
            lo, hi = tau0 + span * (k[j - 1] if j else 0.0), tau0 + span * k[j]
            break
        span *= 4.0
    if hi is None:
        return tau0 + span / 4.0
    for _ in range(3):
        taus = lo + (hi - lo) * np.arange(0, grid + 1) / grid
        taus[-1] = hi  # reached the target before: the bracket keeps a hit
        g = angle(taus)
        j = int(np.nonzero(g >= target)[0][0])
        lo, hi = taus[max(j - 1, 0)], taus[j]
        if j == 0:
            return float(lo)
    g_lo, g_hi = angle(np.array([lo, hi]))
    w = (target - g_lo) / (g_hi - g_lo) if g_hi > g_lo else 1.0
    return float(lo + np.clip(w, 0.0, 1.0) * (hi - lo))


class HandHeldRotation:
    """Fast hand-held rotation: R_i = B_i P(tau_i) J_i with B_i the scene's own orientation (identity in the room),
    P the sweep path and J_i a small jitter rotation; tau_{i+1} is solved so that the angle of R_i^T R_{i+1} is the
    speed profile's theta_i = deg (1 + 0.2 sweep(i) + 0.08 wobble(i)), clipped at 14.5 degrees.

    Tabulated frame by frame from frame 0 on first use, so frame i never depends on the sequence length.
    """

    def __init__(self, seed: int, deg: float, base: Callable[[int], np.ndarray], amp: SweepAmplitudes,
                 yaw0: float = 0.0):
        rng = stream(seed, "fast-rotation")
        self.deg, self.base = float(deg), base
        self.path = SweepPath(rng, amp, yaw0)
        self.sweep = SmoothSignal(rng, (10.0, 40.0), 4)
        self.wobble = SmoothSignal(rng, (2.5, 6.0), 4)
        self.jitter = [SmoothSignal(rng, (2.5, 7.0), 5) for _ in range(3)]
        self.tau = [0.0]
        self.R = [self._orientation(0, 0.0)]

    def step_angle(self, i: int) -> float:
        """theta_i: the rotation angle (radians) from frame i to frame i + 1."""
        deg = self.deg * (1.0 + 0.2 * float(self.sweep(i)) + 0.08 * float(self.wobble(i)))
        return math.radians(min(deg, _SPEED_CAP))

    def _jitter(self, i: int) -> np.ndarray:
        """J_i: a rotation of at most 0.05 deg per degree of ``deg`` about each camera axis."""
        return so3_exp(math.radians(0.05 * self.deg) * np.array([float(j(i)) for j in self.jitter]))

    def _orientation(self, i: int, tau) -> np.ndarray:
        """B_i P(tau) J_i for an array of tau, (..., 3, 3)."""
        return self.base(i) @ self.path(np.asarray(tau, dtype=np.float64)) @ self._jitter(i)

    def __call__(self, i: int) -> np.ndarray:
        """R_i (camera-to-world rotation of frame i)."""
        while len(self.R) <= i:
            k = len(self.R) - 1
            Rk, tau_k = self.R[k], self.tau[k]
            step = self.tau[k] - self.tau[k - 1] if k else 1.0
            B, J = self.base(k + 1), self._jitter(k + 1)
            tau = first_crossing(lambda t: rotation_angle(Rk.T @ (B @ self.path(t) @ J)), tau_k,
                                 self.step_angle(k), max(2.0 * step, 1e-3))
            self.tau.append(tau)
            self.R.append(B @ self.path(np.array(tau)) @ J)
        return self.R[i]


# ---------------------------------------------------------------------------------------------------------------
# Exposure


def jump_factor(level: float, up: bool, u: float, lo: float, hi: float) -> float:
    """The gain factor of one jump from ``level``: in JUMP_UP (``up``) or JUMP_DOWN, at the fraction u of the part of
    that interval keeping the level in [lo, hi] (the other direction when none of it does)."""
    for interval in ((JUMP_UP, JUMP_DOWN) if up else (JUMP_DOWN, JUMP_UP)):
        a, b = max(interval[0], lo / level), min(interval[1], hi / level)
        if a <= b:
            return a + u * (b - a)
    raise AssertionError("no feasible exposure jump")  # cannot happen for the ranges above


class ExposureJumps:
    """Auto-exposure steps on top of a smooth ``Exposure``: every 8-20 frames (seeded) the gain a_i is multiplied by a
    factor in [0.6, 0.8] or [1.25, 1.6] and the offset b_i shifted by +-0.03, so that a_i stays in [0.45, 2.0] and the
    summed offset steps in [-0.06, 0.06]."""

    def __init__(self, rng: np.random.Generator, smooth: Exposure):
        self.rng, self.smooth = rng, smooth
        self.frames: list[int] = [0]
        self.gain: list[float] = [1.0]
        self.offset: list[float] = [0.0]
        # The smooth gain is in [0.85, 1.15]: the jump level keeps the product in GAIN_RANGE.
        self.level_range = (GAIN_RANGE[0] / 0.85, GAIN_RANGE[1] / 1.15)

    def _next_jump(self) -> None:
        """Draw the next jump (always the same 4 draws, so the schedule is a prefix of a longer one)."""
        gap = int(self.rng.integers(JUMP_GAP[0], JUMP_GAP[1] + 1))
        up, u, sign = self.rng.random() < 0.5, float(self.rng.random()), 1.0 if self.rng.random() < 0.5 else -1.0
        level, off = self.gain[-1], self.offset[-1]
        self.frames.append(self.frames[-1] + gap)
        self.gain.append(level * jump_factor(level, up, u, *self.level_range))
        if abs(off + sign * JUMP_OFFSET) > OFFSET_LEVEL + 1e-12:
            sign = -sign
        self.offset.append(off + sign * JUMP_OFFSET)

    def jump_frames(self, frames: int) -> list[int]:
        """The frames (below ``frames``) at which the exposure jumps."""
        while self.frames[-1] < frames:
            self._next_jump()
        return [f for f in self.frames[1:] if f < frames]

    def __call__(self, i: int) -> tuple[float, float]:
        """(a_i, b_i) of frame i."""
        while self.frames[-1] <= i:
            self._next_jump()
        k = int(np.searchsorted(self.frames, i, side="right")) - 1
        a, b = self.smooth(i)
        return a * self.gain[k], b + self.offset[k]


# ---------------------------------------------------------------------------------------------------------------
# Motion blur


def shutter_motion_px(K: np.ndarray, depth: np.ndarray, R0: np.ndarray, c0: np.ndarray, R1: np.ndarray,
                      c1: np.ndarray, stride: int = 4) -> float:
    """95th percentile of the pixel motion of the frame's points (every ``stride``-th pixel; sky at 1 km) between
    the poses (R0, c0) and (R1, c1)."""
    h, w = depth.shape
    v, u = np.mgrid[0:h:stride, 0:w:stride]
    z = depth[v, u]
    z = np.where(z > 0, z, 1000.0)
    rays = np.stack([u, v, np.ones_like(u)], -1).reshape(-1, 3).astype(np.float64) @ np.linalg.inv(K).T
    X = c0 + (rays * z.reshape(-1, 1)) @ R0.T
    Xc = (X - c1) @ R1
    front = Xc[:, 2] > 0.05
    if not front.any():
        return 0.0
    uv1 = Xc[front, :2] / Xc[front, 2:3] * np.diag(K)[:2] + K[:2, 2]
    uv0 = np.stack([u, v], -1).reshape(-1, 2)[front]
    return float(np.percentile(np.linalg.norm(uv1 - uv0, axis=1), 95))


def subframe_count(motion_px: float) -> int:
    """Sub-frame renders for a shutter that moves points ``motion_px`` pixels: about SUBFRAME_SPACING pixels apart,
    at least 3, at most 8."""
    return int(np.clip(math.ceil(motion_px / SUBFRAME_SPACING) + 1, SUBFRAMES[0], SUBFRAMES[1]))
