"""Pose estimation by direct image alignment of a frame to its keyframe (paper §IV "Pose Estimation", eq. 5).

    min_{T_f_kf, a, b}  (1/|V|) Σ_{p∈V} W(p) · huber(I_f(Π(p; T_f_kf, μ)) − (a·I_kf(p) + b))  +  w[(a−1)² + b²]

with W(p) = α/(α+β) (the mean inlier probability; the caller passes the map), μ the keyframe inverse depth,
Π the projection of eqs. (2)-(3), V the pixels with valid inverse depth that project in front of the current
camera and inside the current image. By default (TrackingParams.normalisation 'depth') the data term is averaged
over all pixels D with valid inverse depth instead, those outside V charged huber(δ) (photometric.py).

Solved by Gauss–Newton (default) or Levenberg–Marquardt (DSO's λ schedule) on 8 parameters — a left-multiplicative
SE(3) increment δ = (v, ω) composed as T ← exp(δ)·T, and a, b — with analytic Jacobians, Huber by IRLS, coarse to
fine on an image pyramid, B independent (frame, keyframe) pairs per call with per-element convergence. The steps
have one home each: the pyramid in pyramid.py, the objective and its normal equations in photometric.py, the damped
step and the iterations in solver.py; this module chooses the path, runs it and judges the result.

Failures (no valid depth, non-finite values, |V| ratio below the minimum, a cost or a pose jump beyond the sanity
bounds, an implausible affine gain, a final photometric error above max_photometric_error) are flagged per element
with a reason, and their pose and a, b are NaN, never a plausible-looking value. The result also carries the
condition number of the translation part of the Gauss-Newton system at the estimate (health.py).

Directions: ``T_f_kf`` maps keyframe coordinates into the current frame (X_f = T_f_kf X_kf), the transform the
warp uses; ``T_kf_f`` = T_f_kf⁻¹ (frame into keyframe) is the package's naming convention for relative poses.
Intensities are expected on [0, 1] (huber_delta is in those units).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from frontend_eval import geometry as G
from frontend_eval import native

from .backend import Backend, select_backend
from .health import translation_condition
from .params import Normalisation, Solver, TrackingParams, check_iterations
from .photometric import (abs_error, normal_equations, normaliser, photometric_objective, residual_sums,
                          warp_residuals)
from .pyramid import Level, build_levels, median_depth, pyramid_cameras
from .solver import align_pyramid

__all__ = ["DATA_FAILURES", "TrackingParams", "TrackingResult", "check_iterations", "constant_motion_guess",
           "photometric_cost", "track"]

_NO_DEPTH = "no pixel with valid keyframe inverse depth"
_NO_START = "non-finite initial guess"
_NO_TEXTURE = "current frame has no texture"
#: The failure reasons (their first words) that blame the data, not the start: another start cannot mend them.
DATA_FAILURES = (_NO_DEPTH, _NO_START, _NO_TEXTURE)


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
    translation_condition: Tensor  # (B,) float64 condition number of the translation part of the Gauss-Newton
    #                                system at the estimate, level 0 (health.translation_condition)
    failed: Tensor  # (B,) bool
    reasons: list = field(default_factory=list)  # B strings, '' where not failed

    @property
    def T_kf_f(self) -> Tensor:
        """Frame into keyframe, T_f_kf⁻¹: (B,4,4)."""
        return G.invert_pose(self.T_f_kf)


def constant_motion_guess(T_f1_kf: Tensor, T_f2_kf: Tensor) -> Tensor:
    """Constant-motion initial guess (DSO, LSD-SLAM) T_f_kf ≈ T_f1_kf T_f2_kf⁻¹ T_f1_kf from the last two frames f1
    (newest), f2 (before it), both against the same keyframe: (B,4,4) x2 -> (B,4,4). The form A B⁻¹ A is the same
    for camera-to-world poses T_w_c (its inverse is A⁻¹ B A⁻¹), which the pipeline passes; computed as
    A (B⁻¹ A), the last motion T_c2_c1 = T_w_c2⁻¹ T_w_c1 applied once more."""
    return T_f1_kf @ (G.invert_pose(T_f2_kf) @ T_f1_kf)


def _level_objective(lv: Level, T: Tensor, ab: Tensor, params: TrackingParams):
    """Eq. (5), |V| and Σ_V W|r| / |V| at one level for T (B,4,4), ab (B,2) in the level's dtype
    -> (cost, |V| int64, error), (B,) tensors on the level's device."""
    w = warp_residuals(lv, T, ab, params.min_z)
    sums = residual_sums(w, lv, params.huber_delta)
    cost = photometric_objective(sums, ab.detach().cpu().double().numpy(), params.w_affine, params.huber_delta,
                                 params.normalisation)
    dev, dt = lv.I_kf.device, lv.I_kf.dtype
    return (torch.from_numpy(cost).to(dev, dt), torch.from_numpy(np.rint(sums[:, 0]).astype(np.int64)).to(dev),
            abs_error(w, lv.W))


def photometric_cost(I_f, I_kf, inv_depth, K, T_f_kf, ab=None, weights=None, params: TrackingParams | None = None,
                     backend: Backend | None = None):
    """Eq. (5) at full resolution for given T_f_kf (B,4,4), ab (B,2) ((1, 0) if None), images (B,H,W), K (B,3,3)
    -> (cost (B,), |V| (B,), Σ W|r|/|V| (B,)); backend: which path builds the level (default: select_backend)."""
    params = params or TrackingParams()
    B = I_f.shape[0]
    dt = I_f.dtype
    if ab is None:
        ab = torch.tensor([1.0, 0.0], dtype=dt, device=I_f.device).expand(B, 2)
    if weights is None:
        weights = torch.ones_like(I_kf)
    lv = build_levels(I_f, I_kf, inv_depth, K.to(dt), weights, 1, backend)[0]
    return _level_objective(lv, T_f_kf.to(dt), ab.to(dt), params)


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
    backend: Backend | None = None,
) -> TrackingResult:
    """Eq. (5) direct alignment of B (frame, keyframe) pairs: I_f, I_kf, inv_depth_kf (μ), weights (W = α/(α+β))
    all (B,H,W), K (B,3,3), T_f_kf_init (B,4,4) (identity if None), ab_init (B,2) ((1, 0) if None)
    -> TrackingResult. Computes in float32 on the inputs' device.

    extra_guesses (C,B,4,4): further initial poses (like DSO's several motion guesses). All C + 1 starts are
    aligned on the coarsest ``params.multistart_levels`` levels; per element the one of lowest cost there goes on
    to the finer levels, and the failure tests compare against that start.

    backend (default: select_backend(device, params.accumulate_float64)): where its kernels apply, the pyramid and
    the whole controller run in C (native.pyramid, native.align: the CPU fast path of build_levels and
    solver.align_pyramid, which are the reference and the path on other devices). The C controller sums in float32
    rows, so accumulate_float64 runs the Python controller on whatever levels the backend builds."""
    params = params or TrackingParams()
    _check_inputs(I_f, I_kf, inv_depth_kf, K, weights, T_f_kf_init, ab_init, extra_guesses)
    dev, dt = I_f.device, torch.float32
    B, H, W = I_f.shape
    if min(H, W) < 2**params.pyramid_levels:
        raise ValueError(f"track: {H}x{W} images are too small for {params.pyramid_levels} pyramid levels")
    backend = backend or select_backend(dev, params.accumulate_float64)
    I_f, I_kf, mu = I_f.to(dt), I_kf.to(dev, dt), inv_depth_kf.to(dev, dt)
    K = K.to(dev, dt)
    weights = torch.ones_like(I_kf) if weights is None else weights.to(dev, dt)
    eye = torch.eye(4, dtype=dt, device=dev).expand(B, 4, 4)
    ab_id = torch.tensor([1.0, 0.0], dtype=dt, device=dev).expand(B, 2)
    T0 = eye if T_f_kf_init is None else T_f_kf_init.to(dev, dt)
    ab0 = ab_id if ab_init is None else ab_init.to(dev, dt)
    starts = torch.stack([T0] + ([] if extra_guesses is None else list(extra_guesses.to(dev, dt).unbind(0))))
    if not params.accumulate_float64 and backend.kernels_apply(I_f, I_kf, mu, weights):
        out = _track_native(I_f, I_kf, mu, K, weights, starts, ab0, params)
    else:
        out = _track_torch(I_f, I_kf, mu, K, weights, starts, ab0, params, backend)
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
    H: np.ndarray  # (B,8,8) the Gauss-Newton system of eq. (5) at T, ab at level 0


def _starts(starts: np.ndarray, ab0: np.ndarray, n_depth: np.ndarray):
    """The C starts made finite: starts (C,B,4,4), ab0 (B,2), n_depth (B,) numpy -> (T (C,B,4,4), ab (C,B,2) float64,
    init_finite (C,B), active (C,B) bool): identity and (1, 0) replace a start where it or ab0 is not finite."""
    C, B = starts.shape[:2]
    init_finite = np.isfinite(starts).all((-1, -2)) & np.isfinite(ab0).all(-1)[None]
    Ts = np.where(init_finite[..., None, None], starts, np.eye(4))
    abs_ = np.where(init_finite[..., None], ab0[None], np.array([1.0, 0.0]))
    return Ts, abs_, init_finite, init_finite & (n_depth > 0)[None]


def _track_native(I_f, I_kf, mu, K, weights, starts: Tensor, ab0: Tensor, params: TrackingParams) -> _Aligned:
    """track's alignment by the native kernels: fe_pyramid, then fe_align (float32 CPU inputs)."""
    levels, stats = native.pyramid(I_f, I_kf, mu, weights, pyramid_cameras(K, params.pyramid_levels))
    n_depth = np.rint(stats[:, 0]).astype(np.int64)
    starts_np = starts.double().numpy()
    ab0_np = ab0.double().numpy()
    Ts, abs_, init_finite, active = _starts(starts_np, ab0_np, n_depth)
    C, B = Ts.shape[:2]
    n_multi = min(params.multistart_levels, params.pyramid_levels) if C > 1 else 0
    T, ab, lvl0, iters, sel, sums0 = native.align(
        [(lv.X, lv.I_kf, lv.W, lv.ok, lv.I_stack, lv.cam) for lv in levels], Ts, abs_, active,
        params.iterations[::-1], n_multi, params.solver == Solver.LM, params.min_z, params.huber_delta,
        params.w_affine, params.lm_lambda0, params.step_tol, params.rel_cost_tol,
        by_depth=params.normalisation == Normalisation.DEPTH, check_levels=params.check_coarse_levels)
    idx = np.arange(B)
    H0 = _native_system(sums0, params)
    return _Aligned(T=T.astype(np.float32).astype(np.float64), ab=ab.astype(np.float32).astype(np.float64),
                    T0=starts_np[sel, idx], init_finite=init_finite[sel, idx], cost=lvl0[:, 0], cost_init=lvl0[:, 3],
                    n_valid=np.rint(lvl0[:, 1]).astype(np.int64), abs_err=lvl0[:, 2], n_depth=n_depth,
                    median_depth=stats[:, 1], frame_std=stats[:, 2], iterations=iters, H=H0)


def _native_system(sums: np.ndarray, params: TrackingParams) -> np.ndarray:
    """The Gauss-Newton system H of eq. (5) (the system of photometric.normal_equations) from fe_align's sums at
    its estimate, level 0 (B,50) -> (B,8,8); NaN where they are (an element that could not be aligned)."""
    n = sums[:, 48] if params.normalisation == Normalisation.DEPTH else sums[:, 45]
    H = native.symmetric_9x9(sums[:, :45])[:, :8, :8] * (params.huber_delta / np.maximum(n, 1.0))[:, None, None]
    H[:, 6, 6] += 2.0 * params.w_affine
    H[:, 7, 7] += 2.0 * params.w_affine
    return H


def _track_torch(I_f, I_kf, mu, K, weights, starts: Tensor, ab0: Tensor, params: TrackingParams,
                 backend: Backend) -> _Aligned:
    """track's alignment by build_levels and solver.align_pyramid (any device)."""
    dev, dt = I_f.device, I_f.dtype
    B = I_f.shape[0]
    weights = torch.where(torch.isfinite(weights), weights.clamp_min(0), torch.zeros_like(weights))
    levels = build_levels(I_f, I_kf, mu, K, weights, params.pyramid_levels, backend)
    depth_ok0 = levels[0].depth_ok
    n_depth = depth_ok0.reshape(B, -1).sum(-1).cpu().numpy().astype(np.int64)
    starts_np = starts.double().cpu().numpy()
    Ts, abs_, init_finite, active = _starts(starts_np, ab0.double().cpu().numpy(), n_depth)
    C = Ts.shape[0]
    n_multi = min(params.multistart_levels, params.pyramid_levels) if C > 1 else 0
    T, ab, iters, sel = align_pyramid(levels, Ts, abs_, active, n_multi, params)
    idx = np.arange(B)
    T0, init0 = starts_np[sel, idx], init_finite[sel, idx]
    T0s, ab0s = Ts[sel, idx], abs_[sel, idx]
    cost_init, _, _ = _level_objective(levels[0], _tensor(T0s, dev, dt), _tensor(ab0s, dev, dt), params)
    T32, ab32 = _tensor(T, dev, dt), _tensor(ab, dev, dt)
    cost, n_valid, abs_err = _level_objective(levels[0], T32, ab32, params)
    w0 = warp_residuals(levels[0], T32, ab32, params.min_z)
    H0, _ = normal_equations(levels[0], w0, normaliser(residual_sums(w0, levels[0], params.huber_delta),
                                                       params.normalisation), ab, params.huber_delta, params.w_affine)
    frame_std = I_f.reshape(B, -1).std(dim=1)
    median = median_depth(mu, depth_ok0)
    return _Aligned(T=_f64(T32), ab=_f64(ab32), T0=T0, init_finite=init0, cost=_f64(cost), cost_init=_f64(cost_init),
                    n_valid=n_valid.cpu().numpy().astype(np.int64), abs_err=_f64(abs_err), n_depth=n_depth,
                    median_depth=_f64(median), frame_std=_f64(frame_std),
                    iterations=iters, H=H0)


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
            ) or _frame_failure(float(out.frame_std[i]), float(out.ab[i, 0]), float(out.abs_err[i]), params)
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
        translation_condition=as_t(translation_condition(out.H), torch.float64),
        failed=as_t(failed, torch.bool),
        reasons=reasons,
    )


def _frame_failure(frame_std: float, gain: float, abs_err: float, params: TrackingParams) -> str:
    """Failures that no cost test sees: a frame without texture, an affine gain that explains the image away, a
    pose that leaves the frame unexplained."""
    if frame_std < params.min_image_std:
        return f"{_NO_TEXTURE} (intensity std {frame_std:.4f} below {params.min_image_std:g})"
    if math.isfinite(gain) and not params.min_affine_gain <= gain <= params.max_affine_gain:
        return f"affine gain a = {gain:.3g} outside [{params.min_affine_gain:g}, {params.max_affine_gain:g}]"
    if abs_err > params.max_photometric_error:
        return (f"photometric error {abs_err:.3g} above {params.max_photometric_error:g} (mean weighted |residual| "
                f"after tracking)")
    return ""


def _failure_reason(*, n_depth, init_finite, finite, cost_finite, valid_ratio, cost, cost_init, jump, median_depth,
                    rot_deg, params: TrackingParams) -> str:
    """The first failure that applies, '' when the estimate is usable."""
    if n_depth == 0:
        return _NO_DEPTH
    if not init_finite:
        return _NO_START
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
