"""Pose estimation by direct image alignment of a frame to its keyframe (paper §IV "Pose Estimation", eq. 5).

    min_{T_f_kf, a, b}  (1/|V|) Σ_{p∈V} W(p) · huber(I_f(Π(p; T_f_kf, μ)) − (a·I_kf(p) + b))  +  w[(a−1)² + b²]

with W(p) = α/(α+β) (the mean inlier probability; the caller passes the map), μ the keyframe inverse depth,
Π the projection of eq. (3)-(4), V the pixels with valid inverse depth that project in front of the current
camera and inside the current image.

Solved by Gauss–Newton (default) or Levenberg–Marquardt (DSO's λ schedule) on 8 parameters — a left-multiplicative
SE(3) increment δ = (v, ω) composed as T ← exp(δ)·T, and a, b — with analytic Jacobians, Huber by IRLS, coarse to
fine on an image pyramid, B independent (frame, keyframe) pairs per call with per-element convergence.
A step is kept only if it lowers the cost; a rejected step ends the level under GN and raises λ (×4) under LM
(λ halves on success). A level also ends when ||δ|| < step_tol or the relative decrease < rel_cost_tol.
Pyramids: 2x2 means of the images and of W; μ is the mean over the valid children (invalid where none is);
the intrinsics follow geometry.pyramid_intrinsics.

Failures (no valid depth, non-finite values, |V| ratio below the minimum, a cost or a pose jump beyond the sanity
bounds) are flagged per element with a reason, and their pose and a, b are NaN, never a plausible-looking value.

Directions: ``T_f_kf`` maps keyframe coordinates into the current frame (X_f = T_f_kf X_kf), the transform the
warp uses; ``T_kf_f`` = T_f_kf⁻¹ (frame into keyframe) is the package's naming convention for relative poses.
Intensities are expected on [0, 1] (huber_delta is in those units).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from frontend_eval import geometry as G
from frontend_eval import native
from frontend_eval.validation import check_number

__all__ = ["TrackingParams", "TrackingResult", "check_iterations", "constant_motion_guess", "photometric_cost",
           "track"]


@dataclass(frozen=True)
class TrackingParams:
    """Settings of the direct image alignment (defaults after DSO / LSD-SLAM, see design/references.md)."""

    pyramid_levels: int = 4  # number of pyramid levels (level 0 = full resolution), -
    iterations: tuple[int, ...] = (20, 20, 15, 10)  # max iterations per level, coarse -> fine, one per level, -
    huber_delta: float = 9.0 / 255.0  # Huber threshold on the residual, intensity units on [0, 1] (DSO 9/255)
    w_affine: float = 1e-4  # weight w of the affine regulariser w[(a-1)^2 + b^2], same units as the mean Huber cost
    solver: str = "gn"  # 'gn' (Gauss-Newton) or 'lm' (Levenberg-Marquardt), -
    lm_lambda0: float = 0.01  # initial LM damping at each level (H_ii *= 1 + lambda), -
    min_valid_ratio: float = 0.1  # fail below this |V| / (#pixels with valid depth) at level 0, fraction
    step_tol: float = 1e-4  # converged when ||increment|| (8 params: m, rad, -, -) falls below this
    rel_cost_tol: float = 1e-4  # converged when an accepted step lowers the cost by less than this fraction
    min_z: float = 1e-3  # points closer than this in front of the current camera are excluded, depth units (m)
    max_translation_jump: float = 0.5  # fail if |t - t_init| exceeds this times the keyframe median depth, -
    max_rotation_jump_deg: float = 30.0  # fail if the rotation moves further than this from the guess, degrees
    max_cost_increase: float = 0.5  # fail if the final cost exceeds the guess's cost by this fraction, -
    accumulate_float64: bool = False  # form J^T W J in float64 (else float32 row sums, added up in float64), -
    multistart_levels: int = 1  # coarsest levels on which extra initial guesses are aligned before picking one, -
    cpu_chunk_pixels: int = 65536  # on the CPU, align at most this many pixels (batch x level) at a time, so the
    #                                working set stays in cache (0: the whole batch at once), pixels
    min_affine_gain: float = 0.25  # fail if the affine gain a ends below this (e.g. a black frame), -
    max_affine_gain: float = 4.0  # fail if the affine gain a ends above this, -
    min_image_std: float = 0.005  # fail if the current frame's intensity std is below this (no texture), [0,1]

    def __post_init__(self):
        """ValueError naming the field when a value is outside its range (inf allowed on the 'fail if above' bounds)."""
        check_number("pyramid_levels", self.pyramid_levels, ge=1, integer=True)
        object.__setattr__(self, "iterations", check_iterations(self.iterations, self.pyramid_levels))
        check_number("huber_delta", self.huber_delta, gt=0)
        check_number("w_affine", self.w_affine, ge=0)
        if self.solver not in ("gn", "lm"):
            raise ValueError(f"solver must be 'gn' or 'lm', got {self.solver!r}")
        check_number("lm_lambda0", self.lm_lambda0, gt=0)
        check_number("min_valid_ratio", self.min_valid_ratio, ge=0, le=1)
        check_number("step_tol", self.step_tol, gt=0)
        check_number("rel_cost_tol", self.rel_cost_tol, gt=0)
        check_number("min_z", self.min_z, gt=0)
        check_number("max_translation_jump", self.max_translation_jump, gt=0, finite=False)
        check_number("max_rotation_jump_deg", self.max_rotation_jump_deg, gt=0, finite=False)
        check_number("max_cost_increase", self.max_cost_increase, ge=0, finite=False)
        if not isinstance(self.accumulate_float64, (bool, np.bool_)):
            raise ValueError(f"accumulate_float64 must be true or false, got {self.accumulate_float64!r}")
        check_number("multistart_levels", self.multistart_levels, ge=0, integer=True)
        check_number("cpu_chunk_pixels", self.cpu_chunk_pixels, ge=0, integer=True)
        check_number("min_affine_gain", self.min_affine_gain, ge=0)
        check_number("max_affine_gain", self.max_affine_gain, gt=0, finite=False)
        if not self.min_affine_gain < self.max_affine_gain:
            raise ValueError(f"min_affine_gain ({self.min_affine_gain:g}) must be below max_affine_gain "
                             f"({self.max_affine_gain:g})")
        check_number("min_image_std", self.min_image_std, ge=0)


def check_iterations(iterations, levels: int) -> tuple[int, ...]:
    """``iterations`` as a tuple of ints, one per pyramid level, each >= 0 and at least one > 0; else ValueError."""
    if isinstance(iterations, (str, bytes)) or not hasattr(iterations, "__len__"):
        raise ValueError(f"iterations must be a list of {levels} integers (one per pyramid level), got {iterations!r}")
    its = tuple(iterations)
    if len(its) != levels:
        raise ValueError(f"iterations needs one entry per level ({levels}), got {its}")
    bad = [v for v in its if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < 0]
    if bad:
        raise ValueError(f"iterations must be integers >= 0 (max iterations per level, coarse -> fine), got {its}: "
                         f"{bad[0]!r} is not")
    if not any(v > 0 for v in its):
        raise ValueError(f"iterations must have at least one level with > 0 iterations, got {its}")
    return tuple(int(v) for v in its)


@dataclass
class TrackingResult:
    """Per pair: pose (NaN where failed), affine a, b, |V| ratio, errors, iterations, failure flag and reason."""

    T_f_kf: Tensor  # (B,4,4) keyframe -> current frame; NaN rows where failed
    a: Tensor  # (B,) affine gain (NaN where failed)
    b: Tensor  # (B,) affine offset (NaN where failed)
    valid_ratio: Tensor  # (B,) |V| at level 0 / #pixels with valid inverse depth at level 0
    n_valid: Tensor  # (B,) |V| at level 0 (int64)
    photometric_error: Tensor  # (B,) Σ_V W |r| / |V| at level 0, intensity units
    cost: Tensor  # (B,) final objective of eq. (5) at level 0 (Huber data term + regulariser)
    iterations: Tensor  # (B,) Gauss-Newton/LM iterations used, all levels (int64)
    failed: Tensor  # (B,) bool
    reasons: list = field(default_factory=list)  # B strings, '' where not failed

    @property
    def T_kf_f(self) -> Tensor:
        """Frame into keyframe, T_f_kf⁻¹: (B,4,4)."""
        return G.invert_pose(self.T_f_kf)


# --------------------------------------------------------------------------------------------------------------
# small pure pieces


def huber_weight(r: Tensor, delta: float) -> Tensor:
    """IRLS weight of the Huber loss, ρ'(r)/r = min(1, δ/|r|): (...) -> (...)."""
    return torch.clamp(delta / r.abs().clamp_min(1e-30), max=1.0)


def huber_loss(r: Tensor, delta: float) -> Tensor:
    """Huber ρ(r) = r²/2 if |r| ≤ δ else δ(|r| − δ/2), as m(|r| − m/2) with m = min(|r|, δ): (...) -> (...)."""
    ar = r.abs()
    m = ar.clamp_max(delta)
    return m * (ar - 0.5 * m)


def valid_inverse_depth(inv_depth: Tensor) -> Tensor:
    """Mask of usable keyframe inverse depth μ > 0 and finite: (B,H,W) -> bool (B,H,W)."""
    return torch.isfinite(inv_depth) & (inv_depth > 0)


def masked_downsample(x: Tensor, mask: Tensor):
    """2x2 average of x over the masked pixels only, and the mask 'any of the 4 valid': (B,H,W) -> 2 x (B,H/2,W/2)."""
    m = mask.to(x.dtype)
    num = G.downsample(torch.where(mask, x, torch.zeros_like(x)))
    den = G.downsample(m)
    ok = den > 0
    return torch.where(ok, num / den.clamp_min(1e-12), torch.zeros_like(num)), ok


def constant_motion_guess(T_f1_kf: Tensor, T_f2_kf: Tensor) -> Tensor:
    """Constant-motion initial guess T_f_kf ≈ (T_f1_kf T_f2_kf⁻¹) T_f1_kf from the last two frames f1 (newest),
    f2 (before it), both against the same keyframe: (B,4,4) x2 -> (B,4,4)."""
    return T_f1_kf @ G.invert_pose(T_f2_kf) @ T_f1_kf


# --------------------------------------------------------------------------------------------------------------
# one pyramid level: data and linearisation
#
# Layout, chosen for the CPU (measured in benchmarks/bench_tracking.py): per-pixel quantities are (B,H,W) images,
# points (B,3,N) so that the warp is one (3x3)·(3xN) GEMM, the Jacobian (B,H,9,W) so that JᵀΩJ is a batch of B·H
# small (9xW)·(Wx9) products (one tall-skinny GEMM over N is 4-5x slower), masks are 0/1 floats (bool compare and
# select kernels are several times slower than arithmetic on this build).


@dataclass
class _Level:
    """Keyframe data at one pyramid level, per-level constants, and buffers reused across iterations."""

    X: Tensor  # (B,3,N) keyframe points X = K⁻¹(u, v, 1)/μ (zeros where the depth is invalid)
    I_kf: Tensor  # (B,H,W) keyframe intensity
    W: Tensor  # (B,H,W) pixel weight W(p), 0 where the depth is invalid
    depth_ok: Tensor  # (B,H,W) bool, μ valid
    K: Tensor  # (B,3,3) intrinsics at this level
    I_f_stack: Tensor  # (B,3,H,W) current frame [I, fx·∂I/∂u, fy·∂I/∂v]
    J: Tensor | None  # (B,H,9,W) Jacobian buffer of the torch path (made on first use); rows 6, 7 constant
    skew_ratio: Tensor  # (B,1,1) s / fx
    grid_scale: Tensor  # (B,1,1,2) (x/z, y/z) -> grid_sample coordinates (align_corners=True): scale ...
    grid_offset: Tensor  # (B,1,1,2) ... and offset
    grid_skew: Tensor | None  # (B,1,1) skew term of the grid x coordinate (None when every skew is 0)
    ok_f: Tensor  # (B,H,W) float32 1.0 where μ is valid (for the native kernel)
    cam: Tensor  # (B,5) float64 (fx, s, cx, fy, cy) at this level (for the native kernel)

    @property
    def shape(self):
        return self.I_kf.shape

    def narrow(self, start: int, length: int) -> _Level:
        """Batch elements start .. start + length − 1 (views)."""
        return _Level(*(None if getattr(self, f.name) is None else getattr(self, f.name)[start : start + length]
                        for f in fields(self)))

    def take(self, idx: Tensor) -> _Level:
        """Batch elements idx (copies)."""
        return _Level(*(None if getattr(self, f.name) is None
                        else getattr(self, f.name).index_select(0, idx.to(getattr(self, f.name).device))
                        for f in fields(self)))

    def repeat(self, C: int) -> _Level:
        """The level with every batch element repeated C times (block-wise: element c·B + i is i)."""
        rep = lambda x: None if x is None else x.repeat(C, *([1] * (x.dim() - 1)))
        return _Level(*(rep(getattr(self, f.name)) for f in fields(self)))


def _new_jacobian_buffer(I_kf: Tensor) -> Tensor:
    """(B,H,9,W) with the constant affine rows ∂r/∂a = −I_kf, ∂r/∂b = −1 filled in."""
    B, H, W = I_kf.shape
    J = torch.empty(B, H, 9, W, dtype=I_kf.dtype, device=I_kf.device)
    torch.neg(I_kf, out=J[:, :, 6])
    J[:, :, 7] = -1.0
    return J


def _camera(K_l: Tensor) -> Tensor:
    """(fx, s, cx, fy, cy) of K (B,3,3): -> (B,5) float64 on the CPU."""
    return torch.stack([K_l[:, 0, 0], K_l[:, 0, 1], K_l[:, 0, 2], K_l[:, 1, 1], K_l[:, 1, 2]], 1).double().cpu()


def _make_level(I_f_l, I_kf_l, mu_l, ok_l, W_l, K_l, prepared=None, cam=None) -> _Level:
    """One _Level from the images, μ, its validity and W at that level (prepared: (X, I_stack, W·ok, ok 0/1) from
    the native kernel, else computed here; cam: _camera(K_l) when already at hand)."""
    B, H, W = I_kf_l.shape
    sx, sy = 2.0 / max(W - 1, 1), 2.0 / max(H - 1, 1)
    fx, s, cx, fy, cy = K_l[:, 0, 0], K_l[:, 0, 1], K_l[:, 0, 2], K_l[:, 1, 1], K_l[:, 1, 2]
    if prepared is None:
        X = G.backproject_planar(torch.where(ok_l, mu_l, torch.ones_like(mu_l)), K_l)
        ok_l = ok_l & torch.isfinite(X).all(1)  # μ so small that 1/μ overflows
        X = torch.where(ok_l[:, None], X, torch.zeros_like(X)).reshape(B, 3, -1)
        gx, gy = G.image_gradients(I_f_l)
        stack = torch.stack([I_f_l, gx * fx.view(B, 1, 1), gy * fy.view(B, 1, 1)], dim=1)
        W_ok, ok_f = torch.where(ok_l, W_l, torch.zeros_like(W_l)).contiguous(), ok_l.to(I_kf_l.dtype)
    else:
        X, stack, W_ok, ok_f = prepared
        ok_l = ok_f > 0
    return _Level(
        X=X,
        I_kf=I_kf_l.contiguous(),
        W=W_ok,
        depth_ok=ok_l,
        K=K_l,
        I_f_stack=stack,
        J=None,
        skew_ratio=(s / fx).view(B, 1, 1),
        grid_scale=torch.stack([fx * sx, fy * sy], 1).view(B, 1, 1, 2),
        grid_offset=torch.stack([cx * sx - 1.0, cy * sy - 1.0], 1).view(B, 1, 1, 2),
        grid_skew=(s * sx).view(B, 1, 1) if bool((s != 0).any()) else None,
        ok_f=ok_f,
        cam=_camera(K_l) if cam is None else cam,
    )


def _build_levels(I_f, I_kf, inv_depth, K, weights, levels):
    """Pyramids of the current frame (+ gradients) and keyframe (intensity, μ, W, validity), one _Level each."""
    if native.usable(I_f, I_kf, inv_depth, weights):
        return _build_levels_native(I_f, I_kf, inv_depth, K, weights, levels)
    out = []
    I_f_l, I_kf_l, mu_l, W_l = I_f, I_kf, inv_depth, weights
    ok_l = valid_inverse_depth(inv_depth)
    mu_l = torch.where(ok_l, mu_l, torch.zeros_like(mu_l))
    for lvl in range(levels):
        if lvl > 0:
            I_f_l, I_kf_l = G.downsample(I_f_l), G.downsample(I_kf_l)
            W_l, _ = masked_downsample(W_l, ok_l)
            mu_l, ok_l = masked_downsample(mu_l, ok_l)
        out.append(_make_level(I_f_l, I_kf_l, mu_l, ok_l, W_l, G.pyramid_intrinsics(K, lvl)))
    return out


def _build_levels_native(I_f, I_kf, inv_depth, K, weights, levels):
    """_build_levels with the pixel work in one native call (native.pyramid): the same levels."""
    cams = _pyramid_cameras(K, levels)
    out = []
    for lvl, lv in enumerate(native.pyramid(I_f, I_kf, inv_depth, weights, cams)[0]):
        out.append(_make_level(lv.I_f, lv.I_kf, None, None, None, G.pyramid_intrinsics(K, lvl),
                               (lv.X, lv.I_stack, lv.W, lv.ok), torch.from_numpy(lv.cam)))
    return out


class _Warp(NamedTuple):
    """The warp of every keyframe pixel and what was sampled there, all (B,H,W) unless noted."""

    r: Tensor  # residual I_f(Π(p)) − (a I_kf + b), 0 outside V
    ar: Tensor  # |r|
    valid: Tensor  # 1.0 on V (depth ok, in front by more than min_z, 2x2 support inside I_f), else 0.0
    Y: Tensor  # (B,3,H,W) the point in the current camera, Y = T X
    xy: Tensor  # (B,2,H,W) (x/z, y/z)
    iz: Tensor  # 1/z (z clamped at min_z)
    grad: Tensor  # (B,2,H,W) (fx ∂I_f/∂u, fy ∂I_f/∂v) at Π(p), per pixel of this level


def _residuals(lv: _Level, T: Tensor, ab: Tensor, min_z: float) -> _Warp:
    """Warp of eq. (3)-(4), Y = R X + t, Π(p) = K Y / z, and r = I_f(Π(p)) − (a I_kf + b) on V: T (B,4,4),
    ab (B,2), both in the level's dtype."""
    B, H, W = lv.shape
    R, t = T[:, :3, :3], T[:, :3, 3:]
    if H * W >= 16384:
        Y = torch.baddbmm(t, R, lv.X)
    else:  # tiny GEMMs cost more than three broadcast multiply-adds
        X = lv.X
        Y = torch.addcmul(t, R[:, :, 0:1], X[:, 0:1])
        Y.addcmul_(R[:, :, 1:2], X[:, 1:2]).addcmul_(R[:, :, 2:3], X[:, 2:3])
    Y = Y.view(B, 3, H, W)
    z = Y[:, 2]
    iz = z.clamp_min(min_z).reciprocal_()
    xy = Y[:, :2] * iz[:, None]
    grid = torch.addcmul(lv.grid_offset, xy.permute(0, 2, 3, 1), lv.grid_scale)  # (B,H,W,2)
    if lv.grid_skew is not None:
        grid[..., 0] += xy[:, 1] * lv.grid_skew
    grid.clamp_(-2.0, 2.0)  # T and X are finite (checked by the callers), so is the grid
    valid = ((grid.abs().amax(-1) <= 1.0) & (z > min_z) & lv.depth_ok).to(Y.dtype)
    vals = torch.nn.functional.grid_sample(lv.I_f_stack, grid, mode="bilinear", padding_mode="zeros",
                                           align_corners=True)  # (B,3,H,W)
    abv = ab.view(B, 2, 1, 1)
    r = (vals[:, 0] - torch.addcmul(abv[:, 1], abv[:, 0], lv.I_kf)).mul_(valid)
    return _Warp(r, r.abs(), valid, Y, xy, iz, vals[:, 1:])


def _jacobian(lv: _Level, w: _Warp) -> Tensor:
    """[∂r/∂(v, ω, a, b), r] with ∂r/∂v = ∇I·∂Π/∂Y, ∂r/∂ω = Y × ∂r/∂v (T ← exp(δ)T), ∂r/∂a = −I_kf, ∂r/∂b = −1,
    written into the level's buffer: -> (B,H,9,W), row k = J[:, :, k]."""
    x, y, z = w.Y.unbind(1)
    xn, yn = w.xy.unbind(1)
    gx, gy = w.grad.unbind(1)  # fx ∂I/∂u, fy ∂I/∂v
    if lv.J is None:
        lv.J = _new_jacobian_buffer(lv.I_kf)
    J = lv.J
    J0, J1, J2, J3, J4, J5 = (J[:, :, k] for k in range(6))
    # ∂Π/∂Y rows: du = [fx, s, −(fx x + s y)/z] / z, dv = [0, fy, −fy y/z] / z, contracted with ∇I
    torch.mul(gx, w.iz, out=J0)
    if lv.grid_skew is not None:
        torch.mul(torch.addcmul(gy, gx, lv.skew_ratio), w.iz, out=J1)
    else:
        torch.mul(gy, w.iz, out=J1)
    torch.mul(J0, xn, out=J2).addcmul_(J1, yn).neg_()
    torch.mul(y, J2, out=J3).addcmul_(z, J1, value=-1.0)
    torch.mul(z, J0, out=J4).addcmul_(x, J2, value=-1.0)
    torch.mul(x, J1, out=J5).addcmul_(y, J0, value=-1.0)
    J[:, :, 8] = w.r
    return J


def _sums(w: _Warp, W: Tensor, params: TrackingParams) -> np.ndarray:
    """(|V|, Σ_V W huber(r)) per element, float64 numpy: -> (B, 2)."""
    m = w.ar.clamp_max(params.huber_delta)
    loss = m.mul_(torch.sub(w.ar, m, alpha=0.5)).mul_(W)  # huber(r) = m(|r| − m/2), r = 0 outside V
    out = torch.stack([w.valid.sum((1, 2)), loss.sum((1, 2))], 1)
    return out.cpu().numpy().astype(np.float64)


def _cost_np(sums: np.ndarray, ab: np.ndarray, params: TrackingParams) -> np.ndarray:
    """Eq. (5) from _sums: Σ_V W huber(r) / |V| + w[(a−1)² + b²], inf where |V| = 0: -> (B,) float64."""
    n, data = sums[:, 0], sums[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        cost = data / n + params.w_affine * ((ab[:, 0] - 1.0) ** 2 + ab[:, 1] ** 2)
    return np.where(n > 0, cost, np.inf)


def _objective(w: _Warp, W: Tensor, ab: Tensor, params: TrackingParams):
    """Eq. (5): Σ_V W huber(r) / |V| + w[(a−1)² + b²], and |V|: -> (cost (B,), |V| (B,) int64), torch."""
    sums = _sums(w, W, params)
    cost = _cost_np(sums, ab.detach().cpu().double().numpy(), params)
    return (torch.from_numpy(cost).to(W.device, W.dtype),
            torch.from_numpy(np.rint(sums[:, 0]).astype(np.int64)).to(W.device))


def _level_objective(lv: _Level, T: Tensor, ab: Tensor, params: TrackingParams):
    """Eq. (5), |V| and Σ_V W|r| / |V| at one level for T (B,4,4), ab (B,2): -> (cost, |V| int64, error), (B,) each
    (the native pass where it applies)."""
    if _evaluator(lv, params) is _NativeEval:
        ab_np = ab.detach().cpu().double().numpy()
        out = _native_pass(lv, T.detach().cpu().double().numpy(), ab_np, params, False)
        cost = _cost_np(out[:, 45:47], ab_np, params)
        err = out[:, 47] / np.maximum(out[:, 45], 1.0)
        dev, dt = lv.I_kf.device, lv.I_kf.dtype
        return (torch.from_numpy(cost).to(dev, dt), torch.from_numpy(np.rint(out[:, 45]).astype(np.int64)).to(dev),
                torch.from_numpy(err).to(dev, dt))
    w = _residuals(lv, T, ab, params.min_z)
    cost, n = _objective(w, lv.W, ab, params)
    return cost, n, _abs_error(w, lv.W)


def _abs_error(w: _Warp, W: Tensor):
    """Mean weighted absolute residual Σ_V W |r| / |V|: -> (B,)."""
    B = W.shape[0]
    return (W * w.r.abs()).reshape(B, -1).sum(-1) / w.valid.reshape(B, -1).sum(-1).clamp_min(1.0)


def _normal_equations(lv: _Level, w: _Warp, n_valid: np.ndarray, ab: np.ndarray, params: TrackingParams):
    """IRLS Gauss-Newton system H = JᵀΩJ/|V| + 2w·E_ab, g = JᵀΩr/|V| + 2w(a−1, b), Ω = W·huber weight on V
    (huber weight δ / max(|r|, δ)): n_valid (B,) |V| -> H (B,8,8), g (B,8), float64 numpy (per-row partial sums in
    the working dtype unless accumulate_float64)."""
    B, H_, W_ = lv.shape
    J = _jacobian(lv, w)
    omega = (lv.W * w.valid).div_(w.ar.clamp_min(params.huber_delta))  # Ω / δ
    Jw = J * omega[:, :, None, :]
    if params.accumulate_float64:
        J, Jw = J.double(), Jw.double()
    A = torch.bmm(Jw.view(B * H_, 9, W_), J.view(B * H_, 9, W_).transpose(1, 2))  # rows of [[H, g], [gᵀ, rᵀΩr]]
    A = A.view(B, H_, 9, 9).sum(1, dtype=torch.float64).cpu().numpy()
    return _system_from_sums(A, n_valid, ab, params)


def _system_from_sums(A: np.ndarray, n_valid: np.ndarray, ab: np.ndarray, params: TrackingParams):
    """H, g of eq. (5) from A = Σ_V (Ω/δ) [J r][J r]ᵀ (B,9,9): H = δA₈ₓ₈/|V| and g = δA_{:8,8}/|V|, plus the
    regulariser w[(a−1)² + b²] (2w on the a, b diagonal, 2w(a−1, b) in g): -> (H (B,8,8), g (B,8))."""
    A = A * (params.huber_delta / np.maximum(n_valid, 1.0))[:, None, None]  # a new array: H, g are its views
    Hm, g = A[:, :8, :8], A[:, :8, 8]
    w2 = 2.0 * params.w_affine
    Hm[:, 6, 6] += w2
    Hm[:, 7, 7] += w2
    g[:, 6] += w2 * (ab[:, 0] - 1.0)
    g[:, 7] += w2 * ab[:, 1]
    return Hm, g


class _TorchEval:
    """Linearisation by eager torch ops (any device): the state is the _Warp; H, g are formed on demand."""

    compacts = True  # converged elements are dropped from the batch (else they would still be computed)

    @staticmethod
    def residuals(lv: _Level, T: np.ndarray, ab: np.ndarray, params: TrackingParams, active=None) -> _Warp:
        dt, dev = lv.I_kf.dtype, lv.I_kf.device
        return _residuals(lv, torch.from_numpy(T).to(dev, dt), torch.from_numpy(ab).to(dev, dt), params.min_z)

    @staticmethod
    def sums(lv: _Level, w: _Warp, params: TrackingParams) -> np.ndarray:
        return _sums(w, lv.W, params)

    @staticmethod
    def normal(lv: _Level, w: _Warp, n_valid: np.ndarray, ab: np.ndarray, params: TrackingParams):
        return _normal_equations(lv, w, n_valid, ab, params)

    @staticmethod
    def take(w: _Warp, keep_t: Tensor) -> _Warp:
        return _Warp(*(x.index_select(0, keep_t) for x in w))


class _NativeState(NamedTuple):
    """What one fused pass gives per element: (B,48) = 45 entries of Σ_V W/max(|r|,δ) j jᵀ, |V|, Σ W huber, Σ W|r|."""

    out: np.ndarray


class _NativeEval:
    """The same linearisation by one fused C pass per evaluation (frontend_eval.native; float32 CPU levels)."""

    compacts = False  # elements that are not active cost nothing

    @staticmethod
    def residuals(lv: _Level, T: np.ndarray, ab: np.ndarray, params: TrackingParams, active=None) -> _NativeState:
        return _NativeState(_native_pass(lv, T, ab, params, True, active))

    @staticmethod
    def sums(lv: _Level, st: _NativeState, params: TrackingParams) -> np.ndarray:
        return st.out[:, 45:47].copy()

    @staticmethod
    def normal(lv: _Level, st: _NativeState, n_valid: np.ndarray, ab: np.ndarray, params: TrackingParams):
        return _system_from_sums(native.symmetric_9x9(st.out[:, :45]), n_valid, ab, params)


def _native_pass(lv: _Level, T: np.ndarray, ab: np.ndarray, params: TrackingParams, want_normal: bool,
                 active=None) -> np.ndarray:
    """native.track_level on a level: -> (B,48) (see there)."""
    return native.track_level(lv.X, lv.I_kf, lv.W, lv.ok_f, lv.I_f_stack, lv.cam.numpy(), T, ab, params.min_z,
                              params.huber_delta, want_normal=want_normal, active=active)


def _evaluator(lv: _Level, params: TrackingParams):
    """The native evaluator where it applies (float32 CPU levels, kernels built), else the torch one."""
    if not params.accumulate_float64 and native.usable(lv.I_kf):
        return _NativeEval
    return _TorchEval


def _select(mask: np.ndarray, new, old):
    """Per batch element new where mask else old (shortcut when all or none): mask (B,) bool numpy -> like new.
    Works on tensors, numpy arrays and _Warp tuples."""
    if mask.all():
        return new
    if not mask.any():
        return old
    if isinstance(new, tuple):
        return type(new)(*(_select(mask, a, b) for a, b in zip(new, old)))
    if isinstance(new, np.ndarray):
        return np.where(mask.reshape(-1, *([1] * (new.ndim - 1))), new, old)
    m = torch.from_numpy(mask).to(new.device).view(-1, *([1] * (new.dim() - 1)))
    return torch.where(m, new, old)


def _increment(H: np.ndarray, g: np.ndarray, lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Damped step δ = −(H + λ diag(H))⁻¹ g (λ = 0: Gauss-Newton; 0 where H is singular) and its pose increment:
    H (B,8,8), g (B,8), λ (B,) -> (exp(δ_{0:6}) (B,4,4), δ (B,8)), float64 numpy.

    The 8x8 solves and exponentials run in numpy on the host whatever the device: as torch calls on (B,8)-sized
    tensors they cost more than the pixel work of a coarse level."""
    d = np.diagonal(H, axis1=-2, axis2=-1)
    eps = 1e-12 * np.maximum(np.abs(d).max(-1, keepdims=True), 1e-30)
    Hd = H + (d * lam[:, None] + eps)[:, :, None] * np.eye(8)
    try:
        sol = -np.linalg.solve(Hd, g[:, :, None])[:, :, 0]
    except np.linalg.LinAlgError:  # some element singular: solve one by one, 0 for those
        sol = np.zeros_like(g)
        for i in range(H.shape[0]):
            try:
                sol[i] = -np.linalg.solve(Hd[i], g[i])
            except np.linalg.LinAlgError:
                pass
    sol[~np.isfinite(sol).all(-1)] = 0.0
    return _se3_exp_np(sol[:, :6]), sol


def _se3_exp_np(xi: np.ndarray) -> np.ndarray:
    """SE(3) exponential (as geometry.se3_exp) in numpy float64: (B,6) -> (B,4,4)."""
    v, w = xi[:, :3], xi[:, 3:]
    t2 = np.einsum("ij,ij->i", w, w)
    t = np.sqrt(t2)
    A = np.sinc(t / np.pi)  # sin t / t
    Bc = 0.5 * np.sinc(t / (2.0 * np.pi)) ** 2  # (1 − cos t) / t² = ½ (sin(t/2) / (t/2))²
    small = t2 < 1e-4
    with np.errstate(divide="ignore", invalid="ignore"):
        C = np.where(small, 1.0 / 6 - t2 / 120 * (1 - t2 / 42), (t - np.sin(t)) / (t2 * t))  # (t − sin t) / t³
    Wm = np.zeros((xi.shape[0], 3, 3))
    Wm[:, 0, 1], Wm[:, 0, 2], Wm[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    Wm[:, 1, 0], Wm[:, 2, 0], Wm[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    W2 = Wm @ Wm
    T = np.zeros((xi.shape[0], 4, 4))
    T[:, :3, :3] = A[:, None, None] * Wm + Bc[:, None, None] * W2
    T[:, :3, 3] = np.einsum("bij,bj->bi", Bc[:, None, None] * Wm + C[:, None, None] * W2, v) + v
    T[:, 0, 0] += 1.0
    T[:, 1, 1] += 1.0
    T[:, 2, 2] += 1.0
    T[:, 3, 3] = 1.0
    return T


def photometric_cost(I_f, I_kf, inv_depth, K, T_f_kf, ab=None, weights=None, params: TrackingParams | None = None):
    """Eq. (5) at full resolution for given T_f_kf (B,4,4), ab (B,2): -> (cost (B,), |V| (B,), Σ W|r|/|V| (B,))."""
    params = params or TrackingParams()
    B = I_f.shape[0]
    dt = I_f.dtype
    if ab is None:
        ab = torch.tensor([1.0, 0.0], dtype=dt, device=I_f.device).expand(B, 2)
    if weights is None:
        weights = torch.ones_like(I_kf)
    lv = _build_levels(I_f, I_kf, inv_depth, K.to(dt), weights, 1)[0]
    return _level_objective(lv, T_f_kf.to(dt), ab.to(dt), params)


# --------------------------------------------------------------------------------------------------------------
# the solver


def _check_inputs(I_f, I_kf, inv_depth, K, weights, T_init, ab_init, guesses):
    """Raise ValueError on inconsistent shapes."""
    if I_f.dim() != 3:
        raise ValueError(f"track: images must be (B,H,W) gray, got I_f {tuple(I_f.shape)}")
    B, H, W = I_f.shape
    for name, x in (("I_kf", I_kf), ("inv_depth", inv_depth), ("weights", weights)):
        if x is not None and tuple(x.shape) != (B, H, W):
            raise ValueError(f"track: {name} must be {(B, H, W)}, got {tuple(x.shape)}")
    if tuple(K.shape) != (B, 3, 3):
        raise ValueError(f"track: K must be {(B, 3, 3)}, got {tuple(K.shape)}")
    if T_init is not None and tuple(T_init.shape) != (B, 4, 4):
        raise ValueError(f"track: T_f_kf_init must be {(B, 4, 4)}, got {tuple(T_init.shape)}")
    if ab_init is not None and tuple(ab_init.shape) != (B, 2):
        raise ValueError(f"track: ab_init must be {(B, 2)}, got {tuple(ab_init.shape)}")
    if guesses is not None and (guesses.dim() != 4 or tuple(guesses.shape[1:]) != (B, 4, 4)):
        raise ValueError(f"track: extra_guesses must be (C, {B}, 4, 4), got {tuple(guesses.shape)}")


def _align_level(lv: _Level, T: np.ndarray, ab: np.ndarray, active: np.ndarray, n_iter: int, params: TrackingParams,
                 iters_used: np.ndarray):
    """Inner loop at one level: IRLS GN/LM with per-element convergence. The controller state lives on the host
    in float64 numpy (T (B,4,4), ab (B,2), active (B,) bool); the pixel work runs in torch on the level's device,
    or in one fused native pass per evaluation on the CPU (see _evaluator).
    -> (T, ab, cost (B,)); adds the iterations used to iters_used (B,) int64 in place."""
    lm = params.solver == "lm"
    B = T.shape[0]
    dev = lv.I_kf.device
    ev = _evaluator(lv, params)
    lam = np.full(B, params.lm_lambda0 if lm else 0.0)
    w = ev.residuals(lv, T, ab, params)
    sums = ev.sums(lv, w, params)
    cost = _cost_np(sums, ab, params)
    running = active & (sums[:, 0] > 0)
    if not running.any() or n_iter == 0:
        return T, ab, cost
    H, g = ev.normal(lv, w, sums[:, 0], ab, params)
    eye = np.eye(4)
    out_T, out_ab, out_cost = T.copy(), ab.copy(), cost.copy()
    idx = np.arange(B)  # positions of the elements still iterated (the batch shrinks as they converge)
    for _ in range(n_iter):
        dT, delta = _increment(H, g, lam)
        dT[~running] = eye
        delta[~running] = 0.0
        T_new = dT @ T
        ab_new = ab + delta[:, 6:]
        w_n = ev.residuals(lv, T_new, ab_new, params, running)
        sums_n = ev.sums(lv, w_n, params)
        cost_n = _cost_np(sums_n, ab_new, params)
        with np.errstate(invalid="ignore"):
            accept = running & (cost_n <= cost) & (sums_n[:, 0] > 0) & np.isfinite(cost_n)
            rel_dec = (cost - cost_n) / np.maximum(cost, 1e-30)
        iters_used[idx] += running
        step_small = np.linalg.norm(delta, axis=-1) < params.step_tol
        T, ab, cost = _select(accept, T_new, T), _select(accept, ab_new, ab), _select(accept, cost_n, cost)
        w, sums = _select(accept, w_n, w), _select(accept, sums_n, sums)
        with np.errstate(invalid="ignore"):
            if lm:
                lam = np.where(accept, lam * 0.5, np.where(running, lam * 4.0, lam))
                done = step_small | (accept & (rel_dec < params.rel_cost_tol)) | (lam > 1e8)
            else:
                done = step_small | ~accept | (rel_dec < params.rel_cost_tol)
        running = running & ~done
        if not running.any():
            break
        if accept.any():
            H_n, g_n = ev.normal(lv, w, sums[:, 0], ab, params)
            H, g = _select(accept, H_n, H), _select(accept, g_n, g)
        if ev.compacts and 2 * int(running.sum()) <= len(running):  # drop the converged elements
            out_T[idx], out_ab[idx], out_cost[idx] = T, ab, cost
            keep = np.flatnonzero(running)
            keep_t = torch.from_numpy(keep).to(dev)
            lv = lv.take(keep_t)
            w = ev.take(w, keep_t)
            idx, T, ab, cost, sums = idx[keep], T[keep], ab[keep], cost[keep], sums[keep]
            H, g, lam, running = H[keep], g[keep], lam[keep], running[keep]
    out_T[idx], out_ab[idx], out_cost[idx] = T, ab, cost
    return out_T, out_ab, out_cost


def chunk_size(batch: int, pixels: int, device: torch.device, cap: int) -> int:
    """Batch elements processed at once: all on a GPU or with cap 0, else enough to hold about ``cap`` pixels
    (at least one): eager torch on the CPU streams every intermediate through memory, so a working set that fits
    in the caches is faster per element than one large batch."""
    if device.type != "cpu" or cap <= 0:
        return batch
    return max(1, min(batch, cap // max(pixels, 1)))


def _align_chunked(lv: _Level, T, ab, active, n_iter, params: TrackingParams, iters_used):
    """_align_level over cache-sized chunks of the batch (see chunk_size); the same numbers as one call."""
    B, H, W = lv.shape
    c = chunk_size(B, H * W, lv.I_kf.device, params.cpu_chunk_pixels)
    if c >= B or _evaluator(lv, params) is _NativeEval:  # the fused pass streams row by row: no chunks needed
        return _align_level(lv, T, ab, active, n_iter, params, iters_used)
    parts = [_align_level(lv.narrow(s, min(c, B - s)), T[s : s + c], ab[s : s + c], active[s : s + c], n_iter, params,
                          iters_used[s : s + c]) for s in range(0, B, c)]
    return tuple(np.concatenate(x) for x in zip(*parts))


def _align_pyramid(levels, Ts, abs_, act, n_multi: int, params: TrackingParams):
    """Coarse to fine by _align_level: C starts per element (Ts (C,B,4,4), abs_ (C,B,2), act (C,B), float64 / bool
    numpy) on the coarsest n_multi levels, then the start of lowest cost there on the finer levels
    -> (T (B,4,4), ab (B,2), iterations (B,) int64, chosen start (B,) int64)."""
    C, B = Ts.shape[:2]
    Ts, abs_, act = Ts.reshape(C * B, 4, 4), abs_.reshape(C * B, 2), act.reshape(C * B)
    iters = np.zeros(C * B, dtype=np.int64)
    lvl_order = list(reversed(range(params.pyramid_levels)))
    for lvl in lvl_order[:n_multi]:
        n_iter = params.iterations[params.pyramid_levels - 1 - lvl]
        Ts, abs_, cost_c = _align_chunked(levels[lvl].repeat(C), Ts, abs_, act, n_iter, params, iters)
    sel = np.zeros(B, dtype=np.int64)
    if C > 1:
        sel = np.where(act, cost_c, np.inf).reshape(C, B).argmin(0)
        pick = sel * B + np.arange(B)
        Ts, abs_, act = Ts[pick], abs_[pick], act[pick]
        iters = iters.reshape(C, B).sum(0)
    for lvl in lvl_order[n_multi:]:
        n_iter = params.iterations[params.pyramid_levels - 1 - lvl]
        Ts, abs_, _ = _align_chunked(levels[lvl], Ts, abs_, act, n_iter, params, iters)
    return Ts, abs_, iters, sel


def track(
    I_f: Tensor,
    I_kf: Tensor,
    inv_depth_kf: Tensor,
    K: Tensor,
    weights: Tensor | None = None,
    T_f_kf_init: Tensor | None = None,
    ab_init: Tensor | None = None,
    params: TrackingParams | None = None,
    extra_guesses: Tensor | None = None,
) -> TrackingResult:
    """Eq. (5) direct alignment of B (frame, keyframe) pairs: I_f, I_kf, inv_depth_kf (μ), weights (W = α/(α+β))
    all (B,H,W), K (B,3,3), T_f_kf_init (B,4,4) (identity if None), ab_init (B,2) ((1, 0) if None)
    -> TrackingResult. Computes in float32 on the inputs' device.

    extra_guesses (C,B,4,4): further initial poses (like DSO's several motion guesses). All C + 1 starts are
    aligned on the coarsest ``params.multistart_levels`` levels; per element the one of lowest cost there goes on
    to the finer levels, and the failure tests compare against that start.

    On the CPU with the native kernels (frontend_eval.native) the pyramid and the whole controller run in C
    (the same steps as _build_levels and _align_level, which are the reference and the path on other devices)."""
    params = params or TrackingParams()
    _check_inputs(I_f, I_kf, inv_depth_kf, K, weights, T_f_kf_init, ab_init, extra_guesses)
    dev, dt = I_f.device, torch.float32
    B, H, W = I_f.shape
    if min(H, W) < 2**params.pyramid_levels:
        raise ValueError(f"track: {H}x{W} images are too small for {params.pyramid_levels} pyramid levels")
    I_f, I_kf, mu = I_f.to(dt), I_kf.to(dev, dt), inv_depth_kf.to(dev, dt)
    K = K.to(dev, dt)
    weights = torch.ones_like(I_kf) if weights is None else weights.to(dev, dt)
    eye = torch.eye(4, dtype=dt, device=dev).expand(B, 4, 4)
    ab_id = torch.tensor([1.0, 0.0], dtype=dt, device=dev).expand(B, 2)
    T0 = eye if T_f_kf_init is None else T_f_kf_init.to(dev, dt)
    ab0 = ab_id if ab_init is None else ab_init.to(dev, dt)
    starts = torch.stack([T0] + ([] if extra_guesses is None else list(extra_guesses.to(dev, dt).unbind(0))))
    if not params.accumulate_float64 and native.usable(I_f, I_kf, mu, weights):
        out = _track_native(I_f, I_kf, mu, K, weights, starts, ab0, params)
    else:
        out = _track_torch(I_f, I_kf, mu, K, weights, starts, ab0, params)
    return _result(out, params, dev)


class _Aligned(NamedTuple):
    """What both alignment paths hand to _result, float64 / int64 / bool numpy, (B, ...)."""

    T: np.ndarray  # (B,4,4) the estimate (float32 values)
    ab: np.ndarray  # (B,2)
    T0: np.ndarray  # (B,4,4) the chosen start (as given, may be non-finite)
    init_finite: np.ndarray  # (B,) bool: that start and ab_init are finite
    cost: np.ndarray  # eq. (5) at level 0 at T, ab
    cost_init: np.ndarray  # ... at the start (identity / (1, 0) where not finite)
    n_valid: np.ndarray  # |V| at level 0, int64
    abs_err: np.ndarray  # Σ_V W|r| / |V| at level 0
    n_depth: np.ndarray  # pixels with usable inverse depth at level 0, int64
    median_depth: np.ndarray  # median keyframe depth 1/μ over them (NaN where none)
    frame_std: np.ndarray  # intensity std of the current frame
    iterations: np.ndarray  # int64, all levels (and all starts)


def _starts(starts: np.ndarray, ab0: np.ndarray, n_depth: np.ndarray):
    """The C starts made finite: starts (C,B,4,4), ab0 (B,2), n_depth (B,) numpy -> (T (C,B,4,4), ab (C,B,2) float64,
    init_finite (C,B), active (C,B) bool): identity and (1, 0) replace a start where it or ab0 is not finite."""
    C, B = starts.shape[:2]
    init_finite = np.isfinite(starts).all((-1, -2)) & np.isfinite(ab0).all(-1)[None]
    Ts = np.where(init_finite[..., None, None], starts, np.eye(4))
    abs_ = np.where(init_finite[..., None], ab0[None], np.array([1.0, 0.0]))
    return Ts, abs_, init_finite, init_finite & (n_depth > 0)[None]


def _pyramid_cameras(K: Tensor, levels: int) -> np.ndarray:
    """(fx, s, cx, fy, cy) of geometry.pyramid_intrinsics(K, l) for every level (its float32 arithmetic):
    K (B,3,3) -> (L,B,5) float64."""
    k = K.detach().cpu().numpy().astype(np.float32)
    half, out = np.float32(0.5), []
    for lvl in range(levels):
        s = np.float32(2.0**lvl)
        out.append(np.stack([k[:, 0, 0] / s, k[:, 0, 1] / s, (k[:, 0, 2] + half) / s - half, k[:, 1, 1] / s,
                             (k[:, 1, 2] + half) / s - half], 1))
    return np.stack(out).astype(np.float64)


def _track_native(I_f, I_kf, mu, K, weights, starts: Tensor, ab0: Tensor, params: TrackingParams) -> _Aligned:
    """track's alignment by the native kernels: fe_pyramid, then fe_align (float32 CPU inputs)."""
    levels, stats = native.pyramid(I_f, I_kf, mu, weights, _pyramid_cameras(K, params.pyramid_levels))
    n_depth = np.rint(stats[:, 0]).astype(np.int64)
    starts_np = starts.double().numpy()
    ab0_np = ab0.double().numpy()
    Ts, abs_, init_finite, active = _starts(starts_np, ab0_np, n_depth)
    C, B = Ts.shape[:2]
    n_multi = min(params.multistart_levels, params.pyramid_levels) if C > 1 else 0
    T, ab, lvl0, iters, sel = native.align(
        [(lv.X, lv.I_kf, lv.W, lv.ok, lv.I_stack, lv.cam) for lv in levels], Ts, abs_, active,
        params.iterations[::-1], n_multi, params.solver == "lm", params.min_z, params.huber_delta,
        params.w_affine, params.lm_lambda0, params.step_tol, params.rel_cost_tol)
    idx = np.arange(B)
    return _Aligned(T=T.astype(np.float32).astype(np.float64), ab=ab.astype(np.float32).astype(np.float64),
                    T0=starts_np[sel, idx], init_finite=init_finite[sel, idx], cost=lvl0[:, 0], cost_init=lvl0[:, 3],
                    n_valid=np.rint(lvl0[:, 1]).astype(np.int64), abs_err=lvl0[:, 2], n_depth=n_depth,
                    median_depth=stats[:, 1], frame_std=stats[:, 2], iterations=iters)


def _track_torch(I_f, I_kf, mu, K, weights, starts: Tensor, ab0: Tensor, params: TrackingParams) -> _Aligned:
    """track's alignment by _build_levels and _align_level (any device)."""
    dev, dt = I_f.device, I_f.dtype
    B = I_f.shape[0]
    weights = torch.where(torch.isfinite(weights), weights.clamp_min(0), torch.zeros_like(weights))
    levels = _build_levels(I_f, I_kf, mu, K, weights, params.pyramid_levels)
    depth_ok0 = levels[0].depth_ok
    n_depth = depth_ok0.reshape(B, -1).sum(-1).cpu().numpy().astype(np.int64)
    starts_np = starts.double().cpu().numpy()
    Ts, abs_, init_finite, active = _starts(starts_np, ab0.double().cpu().numpy(), n_depth)
    C = Ts.shape[0]
    n_multi = min(params.multistart_levels, params.pyramid_levels) if C > 1 else 0
    T, ab, iters, sel = _align_pyramid(levels, Ts, abs_, active, n_multi, params)
    idx = np.arange(B)
    T0, init0 = starts_np[sel, idx], init_finite[sel, idx]
    T0s, ab0s = Ts[sel, idx], abs_[sel, idx]
    cost_init, _, _ = _level_objective(levels[0], _tensor(T0s, dev, dt), _tensor(ab0s, dev, dt), params)
    T32, ab32 = _tensor(T, dev, dt), _tensor(ab, dev, dt)
    cost, n_valid, abs_err = _level_objective(levels[0], T32, ab32, params)
    frame_std = I_f.reshape(B, -1).std(dim=1)
    median = _median_depth(mu, depth_ok0)
    return _Aligned(T=_f64(T32), ab=_f64(ab32), T0=T0, init_finite=init0, cost=_f64(cost), cost_init=_f64(cost_init),
                    n_valid=n_valid.cpu().numpy().astype(np.int64), abs_err=_f64(abs_err), n_depth=n_depth,
                    median_depth=_f64(median), frame_std=_f64(frame_std),
                    iterations=iters)


def _tensor(x: np.ndarray, dev, dt) -> Tensor:
    """A numpy array as a tensor of dtype dt on dev."""
    return torch.from_numpy(np.ascontiguousarray(x)).to(dev, dt)


def _f64(x: Tensor) -> np.ndarray:
    """A tensor as a float64 numpy array on the host."""
    return x.detach().cpu().numpy().astype(np.float64)


def _rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    """Angle of rotation matrices, atan2(|vee(R − Rᵀ)|/2, (tr R − 1)/2) in degrees: (B,3,3) -> (B,)."""
    v = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], -1)
    return np.degrees(np.arctan2(0.5 * np.linalg.norm(v, axis=-1), 0.5 * (np.trace(R, axis1=1, axis2=2) - 1.0)))


def _result(out: _Aligned, params: TrackingParams, dev) -> TrackingResult:
    """The failure tests on an alignment and the TrackingResult (NaN pose, a, b where failed)."""
    dt = torch.float32
    valid_ratio = (out.n_valid / np.maximum(out.n_depth, 1)).astype(np.float32)
    T0 = np.where(out.init_finite[:, None, None], out.T0, np.eye(4))
    with np.errstate(invalid="ignore"):
        jump = np.linalg.norm(out.T[:, :3, 3] - T0[:, :3, 3], axis=-1)
        rot_deg = _rotation_angle_deg(out.T[:, :3, :3] @ T0[:, :3, :3].transpose(0, 2, 1))
    finite = np.isfinite(out.T).all((-1, -2)) & np.isfinite(out.ab).all(-1)
    cost32, cost_init32 = out.cost.astype(np.float32), out.cost_init.astype(np.float32)
    reasons = []
    for i in range(len(out.T)):
        reasons.append(
            _failure_reason(
                n_depth=int(out.n_depth[i]), init_finite=bool(out.init_finite[i]), finite=bool(finite[i]),
                cost_finite=math.isfinite(cost32[i]), valid_ratio=float(valid_ratio[i]), cost=float(cost32[i]),
                cost_init=float(cost_init32[i]), jump=float(jump[i]), median_depth=float(out.median_depth[i]),
                rot_deg=float(rot_deg[i]), params=params,
            ) or _frame_failure(float(out.frame_std[i]), float(out.ab[i, 0]), params)
        )
    failed = np.array([bool(r) for r in reasons])

    def as_t(x, d=dt):
        return _tensor(x, dev, d)

    T_out = np.where(failed[:, None, None], np.nan, out.T)
    ab_out = np.where(failed[:, None], np.nan, out.ab)
    return TrackingResult(
        T_f_kf=as_t(T_out),
        a=as_t(ab_out[:, 0]),
        b=as_t(ab_out[:, 1]),
        valid_ratio=as_t(valid_ratio),
        n_valid=as_t(out.n_valid, torch.int64),
        photometric_error=as_t(out.abs_err),
        cost=as_t(out.cost),
        iterations=as_t(out.iterations, torch.int64),
        failed=as_t(failed, torch.bool),
        reasons=reasons,
    )


def _median_depth(mu: Tensor, ok: Tensor) -> Tensor:
    """Median keyframe depth 1/μ over valid pixels (NaN where none): (B,H,W) -> (B,)."""
    depth = torch.where(ok, 1.0 / torch.where(ok, mu, torch.ones_like(mu)), torch.full_like(mu, float("nan")))
    return torch.nanmedian(depth.reshape(mu.shape[0], -1), dim=-1).values


def _frame_failure(frame_std: float, gain: float, params: TrackingParams) -> str:
    """Failures that no cost test sees: a frame without texture, or an affine gain that explains the image away."""
    if frame_std < params.min_image_std:
        return f"current frame has no texture (intensity std {frame_std:.4f} below {params.min_image_std:g})"
    if math.isfinite(gain) and not params.min_affine_gain <= gain <= params.max_affine_gain:
        return f"affine gain a = {gain:.3g} outside [{params.min_affine_gain:g}, {params.max_affine_gain:g}]"
    return ""


def _failure_reason(*, n_depth, init_finite, finite, cost_finite, valid_ratio, cost, cost_init, jump, median_depth, rot_deg,
                    params: TrackingParams) -> str:
    """The first failure that applies, '' when the estimate is usable."""
    if n_depth == 0:
        return "no pixel with valid keyframe inverse depth"
    if not init_finite:
        return "non-finite initial guess"
    if not finite:
        return "non-finite pose or affine parameters"
    if valid_ratio < params.min_valid_ratio:
        return f"valid ratio {valid_ratio:.3f} below minimum {params.min_valid_ratio:.3f}"
    if not cost_finite:
        return "non-finite cost"
    if math.isfinite(cost_init) and cost > cost_init * (1.0 + params.max_cost_increase):
        return f"diverged: cost rose from {cost_init:.3g} to {cost:.3g}"
    if math.isfinite(median_depth) and jump > params.max_translation_jump * median_depth:
        return (f"diverged: translation moved {jump:.3g} from the guess, over {params.max_translation_jump:g} x "
                f"median depth {median_depth:.3g}")
    if rot_deg > params.max_rotation_jump_deg:
        return f"diverged: rotation moved {rot_deg:.3g} deg from the guess, over {params.max_rotation_jump_deg:g}"
    return ""
