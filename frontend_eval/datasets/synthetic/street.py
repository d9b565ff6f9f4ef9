"""The street scene: a gently curving four-lane road with markings, parking lanes, sidewalks, terrain strips,
building rows at varying setbacks, poles with signs, trees, parked cars and independently moving cars.

Road frame: a point is (s, l) = (arc length along the centre line, signed lateral offset, + = right of the driving
direction). Lanes: oncoming at l = -5.25 and -1.75, overtaking lane at +1.75, the camera's lane at +5.25; parking
lanes |l| in [7, 9.2], curb to 9.45, sidewalk to 12.2, terrain beyond; buildings start at |l| >= 13.5. The heading
of the centre line is a sum of slow sinusoids (|heading| <= 0.45 rad, radius of curvature >= ~130 m), so the road
never folds back on itself and any length works. Scenery is generated in 50 m chunks, each from its own random
stream, and only chunks within [-30, +190] m of the camera are kept and rendered: constant cost per frame (a
chunk pops in 190-240 m ahead, a few pixels wide at 128x416: frames differ there only where depth disagrees).
Moving cars: an overtaking stream in the inner lane, two oncoming streams (each lane at its own constant speed, so
cars in a lane never collide) and a lead car 11-33 m ahead in the camera's lane; ``traffic=False`` leaves them all
out (their random streams are still drawn, so road, scenery and camera path are those of the street with traffic).
Render world: y down, ground plane y = 0, camera 1.65 m above it.

Harder variants (``hardness.Hardness``): ``rotation`` turns the camera about its own axes on top of the car's
orientation (``hardness.HandHeldRotation`` with yaw sweeps of +-29 degrees), the centre's path unchanged;
``lead_car`` replaces the lead car by ``LeadVan``, a high-roof van that keeps 8-10 m (to its centre) ahead of
the camera at the camera's lateral offset, so it stays nearly still in the image; ``low_texture`` removes that share
of texture contrast from asphalt, curb, pavers, grass and the facades' plaster (lane markings, windows and floor
bands stay). The camera path is laid out one frame past the last, so the pose after the last frame exists (the
shutter of motion blur ends there).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...labels import CITYSCAPES_ID as C
from .camera import SmoothSignal, stream
from .hardness import STREET_SWEEPS, HandHeldRotation
from .materials import CarBody, CarCabin, Facade, Noisy, Sign, flattened
from .primitives import (
    Box,
    Cylinder,
    Ellipsoid,
    GroundPlane,
    Hit,
    Primitive,
    rot_x,
    rot_y,
    rot_z,
)
from .texture import TextureBank, box_stripe, mix, pulse_train

CAM_HEIGHT = 1.65
CAM_LANE = 5.25
CHUNK = 50.0
VIEW_BEHIND, VIEW_AHEAD = 30.0, 190.0
PARK_L, CURB_L, WALK_L, TERRAIN_L, BUILD_L = 7.0, 9.2, 9.45, 12.2, 13.5
SKY_LABEL = C["sky"]


class RoadPath:
    """The road centre line: heading theta(s) as a sum of sinusoids, position tabulated by integration."""

    def __init__(self, rng: np.random.Generator, length: float, step: float = 0.25):
        self.amp = np.array([0.22, 0.14, 0.08]) * rng.uniform(0.6, 1.0, 3)
        self.freq = 2 * np.pi / np.array([rng.uniform(500, 800), rng.uniform(280, 450), rng.uniform(180, 260)])
        self.phase = rng.uniform(0, 2 * np.pi, 3)
        self.theta0 = float(self.heading(0.0))
        # Tabulated well past the horizon (ground seen up to ~5 km), in 5 km blocks so that the values seen by a
        # sequence never depend on its length.
        self.s = np.arange(-200.0, (np.ceil(length / 5000.0) + 1) * 5000.0, step)
        th = self.heading(self.s)
        dx, dz = np.sin(th), np.cos(th)
        x = np.concatenate([[0.0], np.cumsum(0.5 * (dx[1:] + dx[:-1]) * step)])
        z = np.concatenate([[0.0], np.cumsum(0.5 * (dz[1:] + dz[:-1]) * step)])
        i0 = int(np.argmin(np.abs(self.s)))
        self.x, self.z = x - x[i0], z - z[i0]
        self.sin, self.cos = dx, dz

    def heading(self, s):
        """Heading theta(s) (radians, from +z towards +x)."""
        s = np.asarray(s, dtype=np.float64)
        return (self.amp * np.sin(self.freq * s[..., None] + self.phase)).sum(-1)

    def point(self, s, lat=0.0) -> np.ndarray:
        """World point(s) (..., 3) on the ground at road coordinates (s, l = ``lat``)."""
        s = np.asarray(s, dtype=np.float64)
        th = self.heading(s)
        x = np.interp(s, self.s, self.x) + lat * np.cos(th)
        z = np.interp(s, self.s, self.z) - lat * np.sin(th)
        return np.stack([x, np.zeros_like(x), z], axis=-1)

    def project(self, p: np.ndarray, s_guess: float, iters: int = 5) -> tuple[np.ndarray, np.ndarray]:
        """Road coordinates (s, l) of ground points p (M, 3): the foot point on the centre line, by Newton steps.

        Used only for lane markings and zone boundaries (mm accuracy is plenty); textures use world x, z.
        """
        x, z = p[:, 0], p[:, 2]
        th0 = float(self.heading(s_guess))
        c0 = self.point(s_guess)
        s = s_guess + (x - c0[0]) * np.sin(th0) + (z - c0[2]) * np.cos(th0)
        for _ in range(iters):
            ex = x - np.interp(s, self.s, self.x)
            ez = z - np.interp(s, self.s, self.z)
            s = s + ex * np.interp(s, self.s, self.sin) + ez * np.interp(s, self.s, self.cos)
        ex = x - np.interp(s, self.s, self.x)
        ez = z - np.interp(s, self.s, self.z)
        return s, ex * np.interp(s, self.s, self.cos) - ez * np.interp(s, self.s, self.sin)

    def frame(self, s: float, lat: float, y: float = 0.0, reverse: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(R, centre) of an object at (s, l = ``lat``) and height y whose local z runs along (or against) the road."""
        th = float(self.heading(s)) + (np.pi if reverse else 0.0)
        c = self.point(s, lat)
        c[1] = y
        return rot_y(th), c


class StreetGround(GroundPlane):
    """The ground: asphalt with lane markings, curb, paved sidewalk and grass, chosen by the lateral offset l."""

    def __init__(self, path: RoadPath, s_guess: float, low_texture: float = 0.0):
        super().__init__(0.0, material=self._shade, label=C["road"])
        self.path, self.s_guess = path, s_guess
        self.grout = 0.35
        self.asphalt = Noisy((0.31, 0.31, 0.32), fine=0.008, coarse=0.25, c_fine=0.3, c_coarse=0.2, hue=0.015)
        self.paint = Noisy((0.86, 0.86, 0.83), fine=0.01, coarse=0.3, c_fine=0.05, c_coarse=0.06, hue=0.0)
        self.curb = Noisy((0.66, 0.65, 0.62), fine=0.01, coarse=0.2, c_fine=0.08, c_coarse=0.05)
        self.pavers = Noisy((0.55, 0.52, 0.49), fine=0.01, coarse=0.3, c_fine=0.2, c_coarse=0.15, hue=0.03,
                            offset=(0.3, 0.6))
        self.grass = Noisy((0.27, 0.36, 0.15), fine=0.012, coarse=0.4, c_fine=0.4, c_coarse=0.25, hue=0.05,
                           offset=(0.6, 0.1))
        if low_texture > 0:
            self.asphalt, self.curb, self.pavers, self.grass = (
                flattened(m, low_texture) for m in (self.asphalt, self.curb, self.pavers, self.grass))
            self.grout = 0.35 * (1.0 - low_texture)

    def surface(self, p: np.ndarray) -> Hit:
        hit = super().surface(p)
        s, lat = self.path.project(p, self.s_guess)
        sin, cos = np.interp(s, self.path.s, self.path.sin), np.interp(s, self.path.s, self.path.cos)
        zero = np.zeros_like(s)
        hit.ea = np.stack([cos, zero, -sin], axis=1)  # lateral
        hit.eb = np.stack([sin, zero, cos], axis=1)   # along the road
        hit.aux = {"s": s, "l": lat}
        return hit

    def labels(self, hit: Hit) -> np.ndarray:
        al = np.abs(hit.aux["l"])
        return np.where(al < CURB_L, C["road"], np.where(al < TERRAIN_L, C["sidewalk"], C["terrain"])).astype(np.int32)

    def _markings(self, s, lat, fl, fs) -> np.ndarray:
        """Coverage of lane paint: double centre line, dashed lane lines, solid edge lines."""
        m = box_stripe(lat, fl, 0.05, 0.17) + box_stripe(lat, fl, -0.17, -0.05)
        dash = pulse_train(s, fs, 9.0, 0.0, 3.0)
        for c in (-3.5, 3.5):
            m += box_stripe(lat, fl, c - 0.06, c + 0.06) * dash
        for c in (-PARK_L, PARK_L):
            m += box_stripe(lat, fl, c - 0.08, c + 0.08)
        return np.clip(m, 0.0, 1.0)

    def _shade(self, hit: Hit, fa, fb, tex: TextureBank) -> np.ndarray:
        """Ground albedo: the zone materials blended by filtered coverage of |l|, plus paint and paver grout."""
        s, lat = hit.aux["s"], hit.aux["l"]
        al = np.abs(lat)
        col = np.zeros((len(s), 3), dtype=np.float32)
        zones = ((0.0, CURB_L, self.asphalt), (CURB_L, WALK_L, self.curb), (WALK_L, TERRAIN_L, self.pavers),
                 (TERRAIN_L, 1e9, self.grass))
        for a, b, mat in zones:
            w = box_stripe(al, fa, a, b)
            idx = np.nonzero(w > 0)[0]
            if not idx.size:
                continue
            c = mat.at(hit.ta[idx], hit.tb[idx], fa[idx], fb[idx], tex)
            if mat is self.asphalt:
                m = self._markings(s[idx], lat[idx], fa[idx], fb[idx])
                c = mix(c, self.paint.at(hit.ta[idx], hit.tb[idx], fa[idx], fb[idx], tex), m)
            elif mat is self.pavers:
                grout = np.maximum(pulse_train(s[idx], fb[idx], 0.4, 0.0, 0.02),
                                   pulse_train(al[idx], fa[idx], 0.4, 0.0, 0.02))
                c = c * (1.0 - self.grout * grout[:, None])
            col[idx] += c * w[idx, None]
        return col


def sky_color(d: np.ndarray, tex: TextureBank) -> np.ndarray:
    """Sky radiance along unit world directions d (M, 3): horizon-to-zenith gradient with faint clouds."""
    elev = np.clip(-d[:, 1], -1.0, 1.0)
    az = np.arctan2(d[:, 0], d[:, 2])
    w = np.clip(elev * 2.5, 0.0, 1.0)[:, None]
    horizon = np.float32([0.80, 0.85, 0.90])
    zenith = np.float32([0.42, 0.60, 0.86])
    col = horizon * (1 - w) + zenith * w
    clouds = tex.noise.sample(az * 120.0, elev * 300.0, np.full(len(d), 2.0))[:, 1]
    return (col + 0.07 * np.clip(clouds, 0.0, 3.0)[:, None] * w).astype(np.float32)


# ------------------------------------------------------------------------------------------------------------
# Objects

FACADE_COLORS = [(0.72, 0.66, 0.55), (0.62, 0.60, 0.58), (0.58, 0.34, 0.26), (0.80, 0.78, 0.72), (0.70, 0.56, 0.36),
                 (0.48, 0.50, 0.52), (0.66, 0.62, 0.50)]
CAR_COLORS = [(0.75, 0.75, 0.76), (0.15, 0.15, 0.17), (0.55, 0.08, 0.07), (0.12, 0.22, 0.45), (0.85, 0.85, 0.83),
              (0.40, 0.42, 0.44), (0.20, 0.35, 0.22), (0.70, 0.55, 0.20)]


def make_car(R: np.ndarray, c: np.ndarray, dims: tuple[float, float, float], color, rng_offset: tuple[float, float],
             *, dynamic: bool, obj_id: int) -> list[Primitive]:
    """A car as two textured boxes (body and cabin) at ground centre c with local z forward; dims = (W, H, L)."""
    w, h, ln = dims
    paint = Noisy(tuple(color), fine=0.01, coarse=0.15, c_fine=0.16, c_coarse=0.18, hue=0.03, offset=rng_offset)
    glass = Noisy((0.10, 0.12, 0.15), fine=0.02, coarse=0.25, c_fine=0.25, c_coarse=0.6, hue=0.02,
                  offset=(rng_offset[1], rng_offset[0]))
    body_h = 0.58 * h
    bh = (w / 2, body_h / 2, ln / 2)
    body = Box(c + R @ np.array([0.0, -body_h / 2, 0.0]), bh, R, material=CarBody(paint, bh), label=C["car"],
               dynamic=dynamic, obj_id=obj_id)
    cab_h = h - body_h
    ch = (0.44 * w, cab_h / 2, 0.29 * ln)
    cabin = Box(c + R @ np.array([0.0, -body_h - cab_h / 2, -0.06 * ln]), ch, R, material=CarCabin(paint, glass, ch),
                label=C["car"], dynamic=dynamic, obj_id=obj_id)
    return [body, cabin]


@dataclass
class Chunk:
    """The static primitives of one 50 m stretch of road."""

    index: int
    prims: list[Primitive]


def _building(path: RoadPath, rng, s0: float, s1: float, side: int, low_texture: float = 0.0) -> Primitive:
    """One building block between s0 and s1 on one side (side = +1 right, -1 left)."""
    setback, depth, height = rng.uniform(BUILD_L, 17.5), rng.uniform(8, 15), rng.uniform(6, 22)
    sc = 0.5 * (s0 + s1)
    R, c = path.frame(sc, side * (setback + depth / 2), -height / 2)
    wall = Noisy(tuple(np.clip(np.array(FACADE_COLORS[rng.integers(len(FACADE_COLORS))]) * rng.uniform(0.85, 1.1),
                               0, 1)),
                 fine=0.015, coarse=0.35, c_fine=0.24, c_coarse=0.2, hue=0.04, offset=tuple(rng.uniform(0, 1, 2)))
    if low_texture > 0:
        wall = flattened(wall, low_texture)
    glass = Noisy((0.13, 0.15, 0.19), fine=0.03, coarse=0.5, c_fine=0.25, c_coarse=0.5, hue=0.03,
                  offset=tuple(rng.uniform(0, 1, 2)))
    mat = Facade(wall, glass, height, floor_h=rng.uniform(2.9, 3.6), spacing=rng.uniform(2.4, 4.0),
                 win_w=rng.uniform(0.9, 1.5), win_h=rng.uniform(1.3, 1.8), sill=rng.uniform(0.7, 1.0))
    return Box(c, (depth / 2, height / 2, (s1 - s0) / 2), R, material=mat, label=C["building"])


def make_chunk(path: RoadPath, seed: int, k: int, low_texture: float = 0.0) -> Chunk:
    """Generate the buildings, poles, signs, trees and parked cars of chunk k (s in [50k, 50k + 50))."""
    rng = stream(seed, "street-chunk", k + 1000)
    s_lo, s_hi = k * CHUNK, (k + 1) * CHUNK
    prims: list[Primitive] = []
    metal = Noisy((0.46, 0.47, 0.48), fine=0.005, coarse=0.1, c_fine=0.12, c_coarse=0.15, hue=0.01)
    bark = Noisy((0.30, 0.22, 0.15), fine=(0.008, 0.03), coarse=0.2, c_fine=0.3, c_coarse=0.15, hue=0.03)
    for side in (-1, 1):
        cur = s_lo + rng.uniform(0, 3)
        while cur < s_hi - 6:
            ln = min(rng.uniform(8, 24), s_hi - cur)
            if ln < 6:
                break
            prims.append(_building(path, rng, cur, cur + ln, side, low_texture))
            cur += ln + (0.0 if rng.random() < 0.55 else rng.uniform(2, 10))
        for sp in np.sort(rng.uniform(s_lo, s_hi, rng.integers(1, 3))):
            r, height = rng.uniform(0.06, 0.09), rng.uniform(4.5, 8.0)
            c = path.point(sp, side * 9.75)
            prims.append(Cylinder(c[0], c[2], r, -height, 0.0, material=metal, label=C["pole"]))
            if rng.random() < 0.5:
                reverse = (side < 0) != (rng.random() < 0.25)
                R, _ = path.frame(sp, 0.0, reverse=reverse)
                half = (rng.uniform(0.28, 0.36), rng.uniform(0.28, 0.36), 0.015)
                y = -rng.uniform(2.1, 2.9)
                ctr = c + R @ np.array([0.0, 0.0, -(r + 0.02)])
                ctr[1] = y
                prims.append(Box(ctr, half, R, material=Sign(metal, half), label=C["traffic sign"]))
        for st in np.sort(rng.uniform(s_lo, s_hi, rng.integers(1, 4))):
            c = path.point(st, side * rng.uniform(12.6, 13.0))
            trunk_h, rr = rng.uniform(2.2, 3.2), rng.uniform(0.12, 0.2)
            rx, ry = rng.uniform(1.3, 2.3), rng.uniform(1.5, 2.8)
            leaves = Noisy((0.17, 0.31, 0.10), fine=0.015, coarse=0.15, c_fine=0.45, c_coarse=0.3, hue=0.05,
                           offset=tuple(rng.uniform(0, 1, 2)))
            prims.append(Cylinder(c[0], c[2], rr, -trunk_h - 0.5, 0.0, material=bark, label=C["vegetation"]))
            prims.append(Ellipsoid((c[0], -(trunk_h + 0.7 * ry), c[2]), (rx, ry, rx), material=leaves,
                                   label=C["vegetation"]))
        cur = s_lo + rng.uniform(0, 5)
        while cur < s_hi - 5:
            if rng.random() < 0.35:
                cur += rng.uniform(5, 20)
                continue
            dims = (rng.uniform(1.7, 1.85), rng.uniform(1.4, 1.6), rng.uniform(3.8, 4.8))
            R, c = path.frame(cur + dims[2] / 2, side * 8.1, reverse=side < 0)
            prims += make_car(R, c, dims, CAR_COLORS[rng.integers(len(CAR_COLORS))], tuple(rng.uniform(0, 1, 2)),
                              dynamic=False, obj_id=0)
            cur += dims[2] + rng.uniform(0.8, 3.0)
    return Chunk(k, prims)


@dataclass
class MovingCar:
    """A car driving along a lane: s(i) = s0 + direction * speed * i (or camera-relative for the lead car)."""

    obj_id: int
    lane: float
    direction: int
    speed: float
    s0: float
    dims: tuple[float, float, float]
    color: tuple[float, float, float]
    offset: tuple[float, float]


class Traffic:
    """The moving cars: three lane streams (overtaking, two oncoming) and a lead car ahead in the camera's lane."""

    LANES = ((1.75, 1, (1.55, 1.9), 0.3), (-1.75, -1, (1.2, 1.6), 0.2), (-5.25, -1, (0.9, 1.3), 0.1))
    SLOT = 12.5

    def __init__(self, seed: int, cam_s: np.ndarray):
        rng = stream(seed, "traffic")
        self.cars: list[MovingCar] = []
        n = len(cam_s)
        i = np.arange(n)
        next_id = 1
        for lane_k, (lane, direction, (v0, v1), p) in enumerate(self.LANES):
            speed = rng.uniform(v0, v1)
            forced = {0: -8.0, 1: 42.0}.get(lane_k)
            lo = np.min(cam_s - VIEW_BEHIND - direction * speed * i)
            hi = np.max(cam_s + VIEW_AHEAD - direction * speed * i)
            for slot in range(int(np.floor(lo / self.SLOT)) - 1, int(np.ceil(hi / self.SLOT)) + 2):  # +-1: jitter
                srng = stream(seed, "traffic-slot", lane_k, slot + 100000)
                s0 = slot * self.SLOT + srng.uniform(-2.0, 2.0)
                occupied = srng.random() < p
                if forced is not None and abs(slot * self.SLOT - forced) < self.SLOT:
                    occupied, s0 = abs(slot * self.SLOT - forced) < self.SLOT / 2, forced
                if occupied:
                    self.cars.append(self._car(srng, next_id, lane, direction, speed, s0))
                    next_id += 1
        self.lead = self._car(rng, next_id, CAM_LANE, 1, 0.0, 0.0)
        self.lead_gap = SmoothSignal(rng, (120.0, 260.0), 3, zero_at_start=True)

    @staticmethod
    def _car(rng, obj_id, lane, direction, speed, s0) -> MovingCar:
        """A moving car with random size, colour and texture offset."""
        dims = (rng.uniform(1.7, 1.9), rng.uniform(1.4, 1.7), rng.uniform(3.9, 4.9))
        return MovingCar(obj_id, lane, direction, speed, s0, dims, CAR_COLORS[rng.integers(len(CAR_COLORS))],
                         tuple(rng.uniform(0, 1, 2)))

    def positions(self, i: int, cam_s: float, dt: float = 0.0, cam_ds: float = 0.0,
                  lead: bool = True) -> list[tuple[MovingCar, float]]:
        """(car, s) of every moving car within frame i's view window, at the time dt frames after frame i (the camera
        moving cam_ds metres a frame); ``lead=False`` leaves out the lead car."""
        out = []
        t = i + dt
        for car in self.cars:
            s = car.s0 + car.direction * car.speed * t
            if cam_s - VIEW_BEHIND < s < cam_s + VIEW_AHEAD:
                out.append((car, s))
        if lead:
            out.append((self.lead, cam_s + dt * cam_ds + 11.0 + 22.0 * float(self.lead_gap(t)) ** 2))
        return out


class LeadVan:
    """The lead car of ``lead_car``: a high-roof van (labelled car, as Cityscapes labels vans) in the camera's lane,
    its centre GAP m ahead of the camera (a slow smooth signal), at the camera's lateral offset and the road's heading:
    it drives at the camera's speed and stays nearly still in the image, its rear 5.0-7.2 m from the camera."""

    GAP = (8.0, 10.0)

    def __init__(self, seed: int, obj_id: int):
        rng = stream(seed, "lead-car")
        dims = (rng.uniform(1.95, 2.05), rng.uniform(2.6, 2.8), rng.uniform(5.6, 6.0))
        self.car = MovingCar(obj_id, CAM_LANE, 1, 0.0, 0.0, dims, CAR_COLORS[rng.integers(len(CAR_COLORS))],
                             tuple(rng.uniform(0, 1, 2)))
        self.gap = SmoothSignal(rng, (150.0, 300.0), 3)

    def distance(self, t: float) -> float:
        """Road distance (m) from the camera to the van's centre at time t (frames)."""
        lo, hi = self.GAP
        return 0.5 * (lo + hi) + 0.5 * (hi - lo) * float(self.gap(t))


class StreetScene:
    """Camera trajectory, scenery and traffic of a street sequence, rendered frame by frame."""

    name = "street"

    def __init__(self, seed: int, frames: int, traffic: bool = True, rotation: float = 0.0, lead_car: bool = False,
                 low_texture: float = 0.0):
        self.seed, self.traffic_on, self.low_texture = seed, traffic, float(low_texture)
        rng = stream(seed, "street-camera")
        speed = SmoothSignal(rng, (30.0, 150.0), 3)
        # Frame by frame (not one vector call): SIMD tails would make values depend on the sequence length. One
        # frame past the last, so that the pose after the last frame exists.
        self.speed = np.array([1.0 + 0.2 * float(speed(i)) for i in range(frames + 1)])
        self.cam_s = np.concatenate([[0.0], np.cumsum(self.speed)[:-1]])
        self.weave = SmoothSignal(rng, (40.0, 160.0), 3)
        self.yaw_j = SmoothSignal(rng, (8.0, 40.0), 4, zero_at_start=True)
        self.pitch_j = SmoothSignal(rng, (6.0, 30.0), 4, zero_at_start=True)
        self.roll_j = SmoothSignal(rng, (6.0, 30.0), 4, zero_at_start=True)
        self.path = RoadPath(stream(seed, "street-path"), float(self.cam_s[frames - 1]) + VIEW_AHEAD)
        self.traffic = Traffic(seed, self.cam_s[:frames])
        self.lead = LeadVan(seed, self.traffic.lead.obj_id) if lead_car else None
        self.turn = None
        if rotation > 0:
            self.turn = HandHeldRotation(seed, rotation, lambda i: self._car_camera(i)[0], STREET_SWEEPS)
        self._chunks: dict[int, Chunk] = {}

    def lateral(self, t: float) -> float:
        """The camera's lateral offset l (m) at time t (frames): its lane weaving by +-0.3 m."""
        return CAM_LANE + 0.3 * float(self.weave(t))

    def camera(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(R_wc, centre) of frame i in the render world (y down, ground y = 0)."""
        R, c = self._car_camera(i)
        if self.turn is not None:
            R = self.turn(i)
        return R, c

    def _car_camera(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(R_wc, centre) of frame i of the camera fixed to the car: the lane's heading, weaving and small jitter."""
        s = float(self.cam_s[i])
        lat = self.lateral(i)
        dlat = 0.3 * float(self.weave.derivative(i))
        yaw = float(self.path.heading(s)) + np.arctan2(dlat, self.speed[i]) + np.radians(0.3) * float(self.yaw_j(i))
        R = (rot_y(yaw) @ rot_x(np.radians(0.6) * float(self.pitch_j(i)))
             @ rot_z(np.radians(0.4) * float(self.roll_j(i))))
        c = self.path.point(s, lat)
        c[1] = -CAM_HEIGHT
        return R, c

    def _chunk(self, k: int) -> Chunk:
        """Chunk k, generated on first use and cached while it is near the camera."""
        if k not in self._chunks:
            self._chunks[k] = make_chunk(self.path, self.seed, k, self.low_texture)
        return self._chunks[k]

    def moving(self, i: int, dt: float = 0.0) -> list[tuple[MovingCar, np.ndarray, np.ndarray]]:
        """(car, R, ground centre) of the moving cars near the camera at frame i, or dt frames after it (without
        traffic none, but the lead van of ``lead_car``)."""
        out = []
        cam_s, cam_ds = float(self.cam_s[i]), float(self.speed[i])
        if self.traffic_on:
            for car, s in self.traffic.positions(i, cam_s, dt, cam_ds, lead=self.lead is None):
                R, c = self.path.frame(s, car.lane, reverse=car.direction < 0)
                out.append((car, R, c))
        if self.lead is not None:
            t = i + dt
            R, c = self.path.frame(cam_s + dt * cam_ds + self.lead.distance(t), self.lateral(t))
            out.append((self.lead.car, R, c))
        return out

    def primitives(self, i: int, dt: float = 0.0) -> list[Primitive]:
        """Everything to render at frame i: ground, nearby static chunks, moving cars (those dt frames later)."""
        s = float(self.cam_s[i])
        k0, k1 = int(np.floor((s - VIEW_BEHIND) / CHUNK)), int(np.floor((s + VIEW_AHEAD) / CHUNK))
        for k in [k for k in self._chunks if k < k0]:
            del self._chunks[k]
        prims: list[Primitive] = [StreetGround(self.path, s, self.low_texture)]
        for k in range(k0, k1 + 1):
            prims += self._chunk(k).prims
        for car, R, c in self.moving(i, dt):
            prims += make_car(R, c, car.dims, car.color, car.offset, dynamic=True, obj_id=car.obj_id)
        return prims
