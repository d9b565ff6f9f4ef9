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
from dataclasses import dataclass, field

import torch
from torch import Tensor

from frontend_eval import geometry as G

__all__ = ["TrackingParams", "TrackingResult", "track", "constant_motion_guess", "photometric_cost"]


@dataclass(frozen=True)
class TrackingParams:
    """Settings of the direct image alignment (defaults after DSO / LSD-SLAM, see design/references.md)."""

    pyramid_levels: int = 4  # number of pyramid levels (level 0 = full resolution), -
    iterations: tuple = (20, 20, 15, 10)  # max iterations per level, coarse -> fine, one per level, -
    huber_delta: float = 9.0 / 255.0  # Huber threshold on the residual, intensity units on [0, 1] (DSO 9/255)
    w_affine: float = 1e-4  # weight w of the affine regulariser w[(a-1)^2 + b^2], same units as the mean Huber cost
    solver: str = "gn"  # 'gn' (Gauss-Newton) or 'lm' (Levenberg-Marquardt), -
    lm_lambda0: float = 0.01  # initial LM damping at each level (H_ii *= 1 + lambda), -
    min_valid_ratio: float = 0.1  # fail below this |V| / (#pixels with valid depth) at level 0, fraction
    step_tol: float = 1e-5  # converged when ||increment|| (8 params: m, rad, -, -) falls below this
    rel_cost_tol: float = 1e-6  # converged when an accepted step lowers the cost by less than this fraction
    min_z: float = 1e-3  # points closer than this in front of the current camera are excluded, depth units (m)
    max_translation_jump: float = 0.5  # fail if |t - t_init| exceeds this times the keyframe median depth, -
    max_rotation_jump_deg: float = 30.0  # fail if the rotation moves further than this from the guess, degrees
    max_cost_increase: float = 0.5  # fail if the final cost exceeds the guess's cost by this fraction, -
    accumulate_float64: bool = True  # accumulate the normal equations in float64, -
    min_affine_gain: float = 0.25  # fail if the affine gain a ends below this (e.g. a black frame), -
    max_affine_gain: float = 4.0  # fail if the affine gain a ends above this, -
    min_image_std: float = 0.005  # fail if the current frame's intensity std is below this (no texture), [0,1]

    def __post_init__(self):
        if self.pyramid_levels < 1:
            raise ValueError(f"pyramid_levels must be >= 1, got {self.pyramid_levels}")
        if len(self.iterations) != self.pyramid_levels:
            raise ValueError(
                f"iterations needs one entry per level ({self.pyramid_levels}), got {tuple(self.iterations)}"
            )
        if self.solver not in ("gn", "lm"):
            raise ValueError(f"solver must be 'gn' or 'lm', got {self.solver!r}")
        if self.huber_delta <= 0:
            raise ValueError(f"huber_delta must be > 0, got {self.huber_delta}")
        if self.w_affine < 0:
            raise ValueError(f"w_affine must be >= 0, got {self.w_affine}")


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


@dataclass
class _Level:
    """Flattened keyframe data at one pyramid level (N = H_l * W_l)."""

    X: Tensor  # (B,N,3) keyframe points (zeros where invalid)
    I_kf: Tensor  # (B,N) keyframe intensity
    W: Tensor  # (B,N) pixel weight W(p), 0 where the depth is invalid
    depth_ok: Tensor  # (B,N) bool
    K: Tensor  # (B,3,3) intrinsics at this level
    M: Tensor  # (B,3,3) intrinsics followed by pixel -> grid_sample normalisation (align_corners=True)
    I_f_stack: Tensor  # (B,3,H,W) current frame [I, gx, gy]


def _grid_normaliser(H: int, W: int, like: Tensor) -> Tensor:
    """Matrix taking homogeneous pixels (u, v, 1) to grid_sample coordinates (2u/(W-1) - 1, 2v/(H-1) - 1, 1)."""
    return torch.tensor(
        [[2.0 / max(W - 1, 1), 0.0, -1.0], [0.0, 2.0 / max(H - 1, 1), -1.0], [0.0, 0.0, 1.0]],
        dtype=like.dtype,
        device=like.device,
    )


def _build_levels(I_f, I_kf, inv_depth, K, weights, levels):
    """Pyramids of the current frame (+ gradients) and keyframe (intensity, μ, W, validity), one _Level each."""
    out = []
    I_f_l, I_kf_l, mu_l, W_l = I_f, I_kf, inv_depth, weights
    ok_l = valid_inverse_depth(inv_depth)
    mu_l = torch.where(ok_l, mu_l, torch.zeros_like(mu_l))
    for lvl in range(levels):
        if lvl > 0:
            I_f_l, I_kf_l = G.downsample(I_f_l), G.downsample(I_kf_l)
            W_l, _ = masked_downsample(W_l, ok_l)
            mu_l, ok_l = masked_downsample(mu_l, ok_l)
        B, H, W = I_kf_l.shape
        K_l = G.pyramid_intrinsics(K, lvl)
        X = G.backproject(torch.where(ok_l, mu_l, torch.ones_like(mu_l)), K_l)
        ok_l = ok_l & torch.isfinite(X).all(-1)  # μ so small that 1/μ overflows
        X = torch.where(ok_l[..., None], X, torch.zeros_like(X))
        gx, gy = G.image_gradients(I_f_l)
        out.append(
            _Level(
                X=X.reshape(B, -1, 3),
                I_kf=I_kf_l.reshape(B, -1),
                W=torch.where(ok_l, W_l, torch.zeros_like(W_l)).reshape(B, -1),
                depth_ok=ok_l.reshape(B, -1),
                K=K_l,
                M=_grid_normaliser(H, W, K_l) @ K_l,
                I_f_stack=torch.stack([I_f_l, gx, gy], dim=1),
            )
        )
    return out


def _residuals(lv: _Level, T: Tensor, ab: Tensor, min_z: float):
    """Warp of eq. (3)-(4) (Y = T X, Π = K Y / z) and r = I_f(Π(p)) − (a I_kf + b), V = depth ok & in front &
    2x2 support inside: -> (r (B,N), valid (B,N), Y (B,N,3), ∇I_f(Π(p)) (B,N,2))."""
    B, N = lv.I_kf.shape
    Y = torch.baddbmm(T[:, None, :3, 3], lv.X, T[:, :3, :3].transpose(-1, -2))
    Q = Y @ lv.M.transpose(-1, -2)  # (grid_x z, grid_y z, z)
    z = Y[..., 2]
    grid = Q[..., :2] / Q[..., 2:]
    grid = torch.nan_to_num(grid, nan=2.0, posinf=2.0, neginf=-2.0).clamp_(-2.0, 2.0)
    valid = lv.depth_ok & (grid.abs().amax(-1) <= 1.0) & (z > min_z)
    vals = torch.nn.functional.grid_sample(
        lv.I_f_stack, grid[:, None], mode="bilinear", padding_mode="zeros", align_corners=True
    )[:, :, 0]  # (B,3,N)
    r = vals[:, 0] - torch.addcmul(ab[:, 1:2], ab[:, 0:1], lv.I_kf)
    r = torch.where(valid, r, torch.zeros_like(r))
    return r, valid, Y, vals[:, 1:].transpose(1, 2)


def _jacobian(lv: _Level, r: Tensor, Y: Tensor, grad: Tensor) -> Tensor:
    """[∂r/∂(v, ω, a, b), r] with ∂r/∂v = ∇I·∂Π/∂Y, ∂r/∂ω = Y × ∂r/∂v (T ← exp(δ)T), ∂r/∂a = −I_kf, ∂r/∂b = −1:
    -> (B,N,9)."""
    K = lv.K
    fx, s, fy = K[:, 0, 0, None], K[:, 0, 1, None], K[:, 1, 1, None]
    x, y, z = Y.unbind(-1)
    iz = 1.0 / torch.where(z.abs() > 1e-12, z, torch.ones_like(z))
    gx, gy = grad[..., 0], grad[..., 1]
    B, N = r.shape
    J = torch.empty(B, N, 9, dtype=r.dtype, device=r.device)
    # dΠ/dY rows: du = [fx, s, -(fx x + s y)/z] / z, dv = [0, fy, -fy y / z] / z
    Jx = torch.mul(gx * fx, iz, out=J[..., 0])
    Jy = torch.mul(torch.addcmul(gx * s, gy, fy), iz, out=J[..., 1])
    Jz = torch.mul(torch.addcmul(Jx * x, Jy, y), -iz, out=J[..., 2])
    torch.sub(y * Jz, z * Jy, out=J[..., 3])
    torch.sub(z * Jx, x * Jz, out=J[..., 4])
    torch.sub(x * Jy, y * Jx, out=J[..., 5])
    torch.neg(lv.I_kf, out=J[..., 6])
    J[..., 7] = -1.0
    J[..., 8] = r
    return J


def _objective(r, valid, W, ab, params: TrackingParams):
    """Eq. (5): Σ_V W huber(r) / |V| + w[(a−1)² + b²], and |V|: -> (cost (B,), |V| (B,))."""
    n = valid.sum(-1)
    data = (W * huber_loss(r, params.huber_delta)).sum(-1) / n.clamp_min(1).to(r.dtype)  # r = 0 outside V
    reg = params.w_affine * ((ab[:, 0] - 1) ** 2 + ab[:, 1] ** 2)
    cost = torch.where(n > 0, data + reg, torch.full_like(data, float("inf")))
    return cost, n


def _abs_error(r, valid, W):
    """Mean weighted absolute residual Σ_V W |r| / |V|: -> (B,)."""
    return (W * r.abs()).sum(-1) / valid.sum(-1).clamp_min(1).to(r.dtype)


def _normal_equations(lv: _Level, r, valid, Y, grad, ab, params: TrackingParams):
    """IRLS Gauss-Newton system H = JᵀΩJ/|V| + 2w·E_ab, g = JᵀΩr/|V| + 2w(a−1, b), Ω = W·huber weight:
    -> H (B,8,8), g (B,8)."""
    Jr = _jacobian(lv, r, Y, grad)
    omega = lv.W * huber_weight(r, params.huber_delta) * valid
    acc = torch.float64 if params.accumulate_float64 else Jr.dtype
    Jr = Jr.to(acc)
    A = (Jr * omega.to(acc)[..., None]).transpose(1, 2) @ Jr  # (B,9,9) = [[H, g], [g^T, r^T Ω r]]
    A = A / valid.sum(-1).clamp_min(1).to(acc)[:, None, None]
    H, g = A[:, :8, :8].clone(), A[:, :8, 8].clone()
    w2 = 2.0 * params.w_affine
    H[:, 6, 6] += w2
    H[:, 7, 7] += w2
    g[:, 6] += w2 * (ab[:, 0].to(acc) - 1)
    g[:, 7] += w2 * ab[:, 1].to(acc)
    return H, g


def _select(mask: Tensor, new: Tensor, old: Tensor) -> Tensor:
    """Per batch element new where mask else old (shortcut when all or none): mask (B,) -> like new."""
    if bool(mask.all()):
        return new
    if not bool(mask.any()):
        return old
    return torch.where(mask.view(-1, *([1] * (new.dim() - 1))), new, old)


def _solve(H: Tensor, g: Tensor, lam: Tensor) -> Tensor:
    """Damped step δ = −(H + λ diag(H))⁻¹ g (λ = 0: Gauss-Newton), safe for singular H: -> (B,8)."""
    d = torch.diagonal(H, dim1=-2, dim2=-1)
    eps = 1e-12 * d.abs().amax(-1, keepdim=True).clamp_min(1e-30)
    Hd = H + torch.diag_embed(d * lam[:, None] + eps)
    sol, info = torch.linalg.solve_ex(Hd, -g[..., None])
    sol = sol[..., 0]
    ok = (info == 0) & torch.isfinite(sol).all(-1)
    return torch.where(ok[:, None], sol, torch.zeros_like(sol))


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
    r, valid, _, _ = _residuals(lv, T_f_kf.to(dt), ab.to(dt), params.min_z)
    cost, n = _objective(r, valid, lv.W, ab.to(dt), params)
    return cost, n, _abs_error(r, valid, lv.W)


# --------------------------------------------------------------------------------------------------------------
# the solver


def _check_inputs(I_f, I_kf, inv_depth, K, weights, T_init, ab_init):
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


def _align_level(lv: _Level, T, ab, active, n_iter, params: TrackingParams, iters_used):
    """Inner loop at one level: IRLS GN/LM with per-element convergence: -> (T (B,4,4), ab (B,2)); counts iterations."""
    lm = params.solver == "lm"
    B = T.shape[0]
    lam = torch.full((B,), params.lm_lambda0 if lm else 0.0, dtype=torch.float64, device=T.device)
    r, valid, Y, grad = _residuals(lv, T, ab, params.min_z)
    cost, n = _objective(r, valid, lv.W, ab, params)
    running = active & (n > 0)
    if not bool(running.any()):
        return T, ab
    H, g = _normal_equations(lv, r, valid, Y, grad, ab, params)
    for _ in range(n_iter):
        delta = _solve(H, g, lam)
        delta = torch.where(running[:, None], delta, torch.zeros_like(delta))
        T_new = G.se3_exp(delta[:, :6]).to(T.dtype) @ T
        ab_new = ab + delta[:, 6:].to(ab.dtype)
        r_n, valid_n, Y_n, grad_n = _residuals(lv, T_new, ab_new, params.min_z)
        cost_n, n_n = _objective(r_n, valid_n, lv.W, ab_new, params)
        accept = running & (cost_n <= cost) & (n_n > 0) & torch.isfinite(cost_n)
        iters_used += running.to(iters_used.dtype)
        rel_dec = (cost - cost_n) / cost.clamp_min(1e-30)
        step_small = torch.linalg.vector_norm(delta, dim=-1) < params.step_tol
        T, ab, cost = _select(accept, T_new, T), _select(accept, ab_new, ab), _select(accept, cost_n, cost)
        r, valid = _select(accept, r_n, r), _select(accept, valid_n, valid)
        Y, grad = _select(accept, Y_n, Y), _select(accept, grad_n, grad)
        if lm:
            lam = torch.where(accept, lam * 0.5, torch.where(running, lam * 4.0, lam))
            done = step_small | (accept & (rel_dec < params.rel_cost_tol)) | (lam > 1e8)
        else:
            done = step_small | ~accept | (rel_dec < params.rel_cost_tol)
        running = running & ~done
        if not bool(running.any()):
            break
        if bool(accept.any()):
            H_n, g_n = _normal_equations(lv, r, valid, Y, grad, ab, params)
            H, g = _select(accept, H_n, H), _select(accept, g_n, g)
    return T, ab


def track(
    I_f: Tensor,
    I_kf: Tensor,
    inv_depth_kf: Tensor,
    K: Tensor,
    weights: Tensor | None = None,
    T_f_kf_init: Tensor | None = None,
    ab_init: Tensor | None = None,
    params: TrackingParams | None = None,
) -> TrackingResult:
    """Eq. (5) direct alignment of B (frame, keyframe) pairs: I_f, I_kf, inv_depth_kf (μ), weights (W = α/(α+β))
    all (B,H,W), K (B,3,3), T_f_kf_init (B,4,4) (identity if None), ab_init (B,2) ((1, 0) if None)
    -> TrackingResult. Computes in float32 on the inputs' device."""
    params = params or TrackingParams()
    _check_inputs(I_f, I_kf, inv_depth_kf, K, weights, T_f_kf_init, ab_init)
    dev, dt = I_f.device, torch.float32
    B, H, W = I_f.shape
    if min(H, W) < 2**params.pyramid_levels:
        raise ValueError(f"track: {H}x{W} images are too small for {params.pyramid_levels} pyramid levels")
    I_f, I_kf, mu = I_f.to(dt), I_kf.to(dev, dt), inv_depth_kf.to(dev, dt)
    K = K.to(dev, dt)
    weights = torch.ones_like(I_kf) if weights is None else weights.to(dev, dt)
    weights = torch.where(torch.isfinite(weights), weights.clamp_min(0), torch.zeros_like(weights))
    T0 = torch.eye(4, dtype=dt, device=dev).expand(B, 4, 4) if T_f_kf_init is None else T_f_kf_init.to(dev, dt)
    ab0 = torch.tensor([1.0, 0.0], dtype=dt, device=dev).expand(B, 2) if ab_init is None else ab_init.to(dev, dt)
    T, ab = T0.clone(), ab0.clone()

    levels = _build_levels(I_f, I_kf, mu, K, weights, params.pyramid_levels)
    depth_ok0 = levels[0].depth_ok
    n_depth = depth_ok0.sum(-1)
    init_finite = torch.isfinite(T0).all(-1).all(-1) & torch.isfinite(ab0).all(-1)
    active = (n_depth > 0) & init_finite
    T = torch.where(init_finite[:, None, None], T, torch.eye(4, dtype=dt, device=dev).expand(B, 4, 4))
    ab = torch.where(init_finite[:, None], ab, torch.tensor([1.0, 0.0], dtype=dt, device=dev).expand(B, 2))

    r0, valid0, _, _ = _residuals(levels[0], T, ab, params.min_z)
    cost_init, _ = _objective(r0, valid0, levels[0].W, ab, params)

    iters = torch.zeros(B, dtype=torch.int64, device=dev)
    for lvl in reversed(range(params.pyramid_levels)):
        n_iter = params.iterations[params.pyramid_levels - 1 - lvl]
        T, ab = _align_level(levels[lvl], T, ab, active, n_iter, params, iters)

    r, valid, _, _ = _residuals(levels[0], T, ab, params.min_z)
    cost, n_valid = _objective(r, valid, levels[0].W, ab, params)
    abs_err = _abs_error(r, valid, levels[0].W)
    valid_ratio = n_valid.to(dt) / n_depth.clamp_min(1).to(dt)

    median_depth = _median_depth(mu, depth_ok0.reshape(B, H, W))
    dt_norm = torch.linalg.vector_norm(T[:, :3, 3] - T0[:, :3, 3], dim=-1)
    R_rel = T[:, :3, :3] @ T0[:, :3, :3].transpose(-1, -2)
    rot_deg = torch.rad2deg(torch.linalg.vector_norm(G.so3_log(R_rel), dim=-1))

    frame_std = I_f.reshape(B, -1).std(dim=1)
    reasons = []
    for i in range(B):
        reasons.append(
            _failure_reason(
                n_depth=int(n_depth[i]),
                init_finite=bool(init_finite[i]),
                finite=bool(torch.isfinite(T[i]).all() and torch.isfinite(ab[i]).all()),
                cost_finite=bool(torch.isfinite(cost[i])),
                valid_ratio=float(valid_ratio[i]),
                cost=float(cost[i]),
                cost_init=float(cost_init[i]),
                jump=float(dt_norm[i]),
                median_depth=float(median_depth[i]),
                rot_deg=float(rot_deg[i]),
                params=params,
            ) or _frame_failure(float(frame_std[i]), float(ab[i, 0]), params)
        )
    failed = torch.tensor([bool(s) for s in reasons], dtype=torch.bool, device=dev)
    nan = torch.tensor(float("nan"), dtype=dt, device=dev)
    T_out = torch.where(failed[:, None, None], nan, T)
    ab_out = torch.where(failed[:, None], nan, ab)
    return TrackingResult(
        T_f_kf=T_out,
        a=ab_out[:, 0],
        b=ab_out[:, 1],
        valid_ratio=valid_ratio,
        n_valid=n_valid,
        photometric_error=abs_err,
        cost=cost,
        iterations=iters,
        failed=failed,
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
