"""The photometric objective of the alignment, eq. (5) of the paper, and its linearisation, one function a step:

    E(T, a, b) = (1/|V|) Σ_{p∈V} W(p) · huber(r(p))  +  w[(a−1)² + b²],    r(p) = I_f(Π(p; T, μ)) − (a·I_kf(p) + b)

as printed (Normalisation.VALID), or by default (Normalisation.DEPTH) averaged over the pixels D with valid inverse
depth, those that left V charged huber(δ) = δ²/2, the cost of one threshold residual:

    E_D(T, a, b) = (1/|D|) [Σ_{p∈V} W(p) · huber(r(p)) + (δ²/2) Σ_{p∈D∖V} W(p)]  +  w[(a−1)² + b²]

(1/|V| alone rewards a pose that pushes high-residual pixels out of view: results/real, cause 2).

- warp_residuals: the warp of eqs. (2)-(3) and the residual r of eq. (5) against the affine brightness a·I_kf + b
  (DSO's affine brightness transfer);
- huber_loss, huber_weight: the Huber norm of the data term, minimised by iteratively re-weighted least squares;
- residual_sums, normaliser, affine_regulariser, photometric_objective: eq. (5)'s data term, normalised by |V| or
  |D|, plus the regulariser;
- jacobian, normal_equations: the IRLS Gauss-Newton system of eq. (5) in the 8 parameters (v, ω, a, b).

The damped step solved from the normal equations is frontend/solver.py's; the C kernels (frontend_eval.native,
fe_align) run the same steps on the CPU and are tested against these functions.

Layout, chosen for the CPU (measured in benchmarks/bench_tracking.py): per-pixel quantities are (B,H,W) images,
points (B,3,N) so that the warp is one (3x3)·(3xN) GEMM, the Jacobian (B,H,9,W) so that JᵀΩJ is a batch of B·H
small (9xW)·(Wx9) products (one tall-skinny GEMM over N is 4-5x slower), masks are 0/1 floats (bool compare and
select kernels are several times slower than arithmetic on this build).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from .params import Normalisation
from .pyramid import Level

__all__ = ["Warp", "abs_error", "affine_regulariser", "huber_loss", "huber_weight", "jacobian", "normal_equations",
           "normaliser", "photometric_objective", "residual_sums", "warp_residuals"]


def huber_loss(r: Tensor, delta: float) -> Tensor:
    """The Huber norm of eq. (5)'s data term (Huber 1964; DSO's robust photometric error), ρ(r) = r²/2 if |r| ≤ δ
    else δ(|r| − δ/2), as m(|r| − m/2) with m = min(|r|, δ): (...) -> (...)."""
    ar = r.abs()
    m = ar.clamp_max(delta)
    return m.mul_(torch.sub(ar, m, alpha=0.5))  # in place: image-sized temporaries cost page faults on the CPU


def huber_weight(r: Tensor, delta: float) -> Tensor:
    """The iteratively re-weighted least-squares weight of eq. (5)'s Huber norm (the paper's §IV "Pose Estimation",
    as in DSO), ρ'(r)/r = min(1, δ/|r|), as δ / max(|r|, δ): (...) -> (...)."""
    return r.abs().clamp_min_(delta).reciprocal_().mul_(delta)  # = delta / max(|r|, delta), one temporary


class Warp(NamedTuple):
    """The warp of every keyframe pixel and what was sampled there, all (B,H,W) unless noted."""

    r: Tensor  # residual I_f(Π(p)) − (a I_kf + b), 0 outside V
    valid: Tensor  # 1.0 on V (depth ok, in front by more than min_z, 2x2 support inside I_f), else 0.0
    Y: Tensor  # (B,3,H,W) the point in the current camera, Y = T X
    xy: Tensor  # (B,2,H,W) (x/z, y/z)
    iz: Tensor  # 1/z (z clamped at min_z)
    grad: Tensor  # (B,2,H,W) (fx ∂I_f/∂u, fy ∂I_f/∂v) at Π(p), per pixel of this level


def warp_residuals(lv: Level, T: Tensor, ab: Tensor, min_z: float) -> Warp:
    """Eqs. (2)-(3) and the residual of eq. (5): Y = R X + t, Π(p) = K Y / z, r = I_f(Π(p)) − (a I_kf + b) on V,
    I_f sampled bilinearly: T (B,4,4), ab (B,2), both in the level's dtype -> Warp."""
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
    pred = torch.addcmul(abv[:, 1], abv[:, 0], lv.I_kf)  # a I_kf + b
    r = torch.sub(vals[:, 0], pred, out=pred).mul_(valid)
    return Warp(r, valid, Y, xy, iz, vals[:, 1:])


def residual_sums(w: Warp, lv: Level, delta: float) -> np.ndarray:
    """The sums of eq. (5)'s data term per element, (|V|, Σ_V W huber(r), |D|, Σ_{D∖V} W) with D the level's pixels
    with valid inverse depth, float64 numpy: -> (B, 4)."""
    loss = huber_loss(w.r, delta).mul_(lv.W)  # r = 0 outside V
    left = (lv.depth_ok.to(w.valid.dtype) - w.valid).mul_(lv.W)  # V ⊆ D
    out = torch.stack([w.valid.sum((1, 2)), loss.sum((1, 2)), lv.depth_ok.sum((1, 2)).to(loss.dtype),
                       left.sum((1, 2))], 1)
    return out.cpu().numpy().astype(np.float64)


def normaliser(sums: np.ndarray, normalisation: Normalisation) -> np.ndarray:
    """The count eq. (5)'s data term is averaged over, |V| (VALID, as printed) or |D| (DEPTH), from residual_sums
    (B,4) -> (B,)."""
    return sums[:, 2] if normalisation == Normalisation.DEPTH else sums[:, 0]


def affine_regulariser(ab: np.ndarray, w_affine: float) -> np.ndarray:
    """Eq. (5)'s regulariser on the affine brightness (after D3VO), w[(a−1)² + b²]: ab (B,2) -> (B,)."""
    return w_affine * ((ab[:, 0] - 1.0) ** 2 + ab[:, 1] ** 2)


def photometric_objective(sums: np.ndarray, ab: np.ndarray, w_affine: float, delta: float,
                          normalisation: Normalisation = Normalisation.DEPTH) -> np.ndarray:
    """Eq. (5): Σ_V W huber(r) / |V| + w[(a−1)² + b²] (VALID), or E_D = (Σ_V W huber(r) + δ²/2 Σ_{D∖V} W) / |D|
    + w[(a−1)² + b²] (DEPTH), from residual_sums (B,4) and ab (B,2), inf where |V| = 0 -> (B,) float64."""
    data = sums[:, 1] + (0.5 * delta * delta * sums[:, 3] if normalisation == Normalisation.DEPTH else 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        cost = data / normaliser(sums, normalisation) + affine_regulariser(ab, w_affine)
    return np.where(sums[:, 0] > 0, cost, np.inf)


def abs_error(w: Warp, W: Tensor) -> Tensor:
    """Mean weighted absolute residual Σ_V W |r| / |V|: -> (B,)."""
    B = W.shape[0]
    return (W * w.r.abs()).reshape(B, -1).sum(-1) / w.valid.reshape(B, -1).sum(-1).clamp_min(1.0)


def _new_jacobian_buffer(I_kf: Tensor) -> Tensor:
    """(B,H,9,W) with the constant affine rows ∂r/∂a = −I_kf, ∂r/∂b = −1 filled in."""
    B, H, W = I_kf.shape
    J = torch.empty(B, H, 9, W, dtype=I_kf.dtype, device=I_kf.device)
    torch.neg(I_kf, out=J[:, :, 6])
    J[:, :, 7] = -1.0
    return J


def jacobian(lv: Level, w: Warp) -> Tensor:
    """[∂r/∂(v, ω, a, b), r] of eq. (5)'s residual, ∂r/∂v = ∇I·∂Π/∂Y, ∂r/∂ω = Y × ∂r/∂v (left increment
    T ← exp(δ)T), ∂r/∂a = −I_kf, ∂r/∂b = −1, written into the level's buffer: -> (B,H,9,W), row k = J[:, :, k]."""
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


def normal_equations(lv: Level, w: Warp, n_norm: np.ndarray, ab: np.ndarray, delta: float, w_affine: float,
                     accumulate_float64: bool = False):
    """IRLS Gauss-Newton system of eq. (5): H = JᵀΩJ/n + 2w·E_ab, g = JᵀΩr/n + 2w(a−1, b), Ω = W·huber_weight(r)
    on V (E_ab: ones on the a, b diagonal; the charge of the pixels outside V is constant in a step): n_norm (B,) the
    normaliser n (|V| or |D|), ab (B,2) -> H (B,8,8), g (B,8), float64 numpy (the per-row sums in the level's dtype,
    added up in float64, unless accumulate_float64)."""
    B, H_, W_ = lv.shape
    J = jacobian(lv, w)
    omega = huber_weight(w.r, delta).mul_(lv.W).mul_(w.valid)
    if lv.J_weighted is None:
        lv.J_weighted = torch.empty_like(J)
    Jw = torch.mul(J, omega[:, :, None, :], out=lv.J_weighted)
    if accumulate_float64:
        J, Jw = J.double(), Jw.double()
    A = torch.bmm(Jw.view(B * H_, 9, W_), J.view(B * H_, 9, W_).transpose(1, 2))  # rows of [[H, g], [gᵀ, rᵀΩr]]
    A = A.view(B, H_, 9, 9).sum(1, dtype=torch.float64).cpu().numpy()
    A /= np.maximum(n_norm, 1.0)[:, None, None]
    Hm, g = A[:, :8, :8], A[:, :8, 8]
    w2 = 2.0 * w_affine  # the regulariser's gradient and Hessian
    Hm[:, 6, 6] += w2
    Hm[:, 7, 7] += w2
    g[:, 6] += w2 * (ab[:, 0] - 1.0)
    g[:, 7] += w2 * ab[:, 1]
    return Hm, g
