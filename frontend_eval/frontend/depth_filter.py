"""Posterior update of the keyframe depth model (paper §IV "Posterior Update"), batched torch, inverse depth.

The measurement model is eq. (4) of the paper, x ~ ρ N(d, τ²) + (1 − ρ) U(d_min, d_max), and the posterior is
approximated by eq. (7), Beta(ρ | a, b) · N(d | μ, σ²) (Vogiatzis & Hernández, "Video-based, real-time multi-view
stereo", Image and Vision Computing 2011, supplementary material; in the form of SVO, Forster et al. 2014, and
REMODE, Pizzoli et al. 2014). Given a measurement x with variance τ² (eq. (8)), state (μ, σ², a, b) and the width
z_range of the uniform component:

    s² = 1/(1/σ² + 1/τ²);  m = s²(μ/σ² + x/τ²)
    C1 = a/(a+b) · N(x; μ, σ² + τ²);  C2 = b/(a+b) · 1/z_range;  C1, C2 normalised to sum 1
    f = C1(a+1)/(a+b+1) + C2·a/(a+b+1)
    e = C1(a+1)(a+2)/((a+b+1)(a+b+2)) + C2·a(a+1)/((a+b+1)(a+b+2))
    μ' = C1·m + C2·μ;  σ'² = C1(s² + m²) + C2(σ² + μ²) − μ'²
    a' = (e − f)/(f − e/f);  b' = a'(1 − f)/f

Numerics (algebraically identical forms, chosen so float32 does not cancel or underflow):
- C1, C2 are normalised in log space (a sigmoid of log C1 − log C2), so a measurement far in the Gaussian's tail
  gives C1 = 0, C2 = 1 rather than 0/0.
- σ'² is evaluated as C1(s² + (m − μ')²) + C2(σ² + (μ − μ')²), equal to the above because C1 + C2 = 1.
- With v = e − f² = Var[ρ] of the two-Beta mixture, computed without cancellation as
  C1·(a+1)b/((A+1)²(A+2)) + C2·a(b+1)/((A+1)²(A+2)) + C1·C2/(A+1)² (A = a + b), SVO's a', b' become
  a' = f·n, b' = (1 − f)·n with n = f(1 − f)/v − 1 (the Beta moment match), so f − e/f = −v/f never divides by 0.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from frontend_eval import geometry, native
from frontend_eval.frontend.backend import Backend, select_backend
from frontend_eval.frontend.keyframe_prior import DepthState

__all__ = ["search_range", "tau2_one_pixel", "update_posterior", "updated_parts", "vogiatzis_update"]

_LOG_2PI = math.log(2.0 * math.pi)


def _as_like(x, ref: Tensor) -> Tensor:
    """A float or tensor as a tensor with ref's dtype/device (broadcastable against ref)."""
    return torch.as_tensor(x, dtype=ref.dtype, device=ref.device)


def vogiatzis_update(
    mu: Tensor,
    sigma2: Tensor,
    a: Tensor,
    b: Tensor,
    x: Tensor,
    tau2: Tensor,
    z_range,
    min_sigma2: float = 1e-20,
    min_ab: float = 1e-6,
):
    """Vogiatzis & Hernández 2011's Gaussian×Beta update of eq. (7) by one measurement of eq. (4) (the moment
    matching of the module docstring): all (B, H, W) -> (μ', σ'², a', b').

    z_range: width of the uniform outlier range in inverse depth (1/m), a float or a tensor broadcastable to
    (B, H, W), > 0. Every pixel is updated; use update_posterior for a has_measurement mask.
    """
    z_range = _as_like(z_range, mu)
    # Gaussian product
    s2 = 1.0 / (1.0 / sigma2 + 1.0 / tau2)
    m = s2 * (mu / sigma2 + x / tau2)
    # mixture weights, normalised in log space
    A = a + b
    var_pred = sigma2 + tau2
    log_n = -0.5 * (_LOG_2PI + torch.log(var_pred)) - 0.5 * (x - mu) ** 2 / var_pred
    log_c1 = torch.log(a) - torch.log(A) + log_n
    log_c2 = torch.log(b) - torch.log(A) - torch.log(z_range)
    c1 = torch.sigmoid(log_c1 - log_c2)
    c2 = torch.sigmoid(log_c2 - log_c1)
    # Beta moments f = E[ρ], v = Var[ρ] of the mixture C1·Beta(a+1, b) + C2·Beta(a, b+1)
    f = (c1 * (a + 1.0) + c2 * a) / (A + 1.0)
    denom = (A + 1.0) ** 2 * (A + 2.0)
    v = c1 * (a + 1.0) * b / denom + c2 * a * (b + 1.0) / denom + c1 * c2 / (A + 1.0) ** 2
    # Gaussian moments
    mu_new = c1 * m + c2 * mu
    sigma2_new = c1 * (s2 + (m - mu_new) ** 2) + c2 * (sigma2 + (mu - mu_new) ** 2)
    sigma2_new = sigma2_new.clamp_min(min_sigma2)
    # Beta moment match: a' = (e − f)/(f − e/f) = f·n, b' = a'(1 − f)/f = (1 − f)·n
    tiny = torch.finfo(mu.dtype).tiny
    n = (f * (1.0 - f) / v.clamp_min(tiny) - 1.0).clamp_min(min_ab)
    a_new = (f * n).clamp_min(min_ab)
    b_new = ((1.0 - f) * n).clamp_min(min_ab)
    return mu_new, sigma2_new, a_new, b_new


def update_posterior(
    state: DepthState,
    x: Tensor,
    tau2: Tensor,
    has_measurement: Tensor,
    z_range,
    failed_match: Tensor | None = None,
    svo_failed_match_penalty: bool = False,
    min_sigma2: float = 1e-20,
    min_ab: float = 1e-6,
    backend: Backend | None = None,
) -> DepthState:
    """Paper §IV "Posterior Update": vogiatzis_update where has_measurement, state unchanged elsewhere; all (B,H,W).

    x: measured inverse depth (1/m); tau2: its variance τ² ((1/m)²); has_measurement: bool mask (pixels with a
    non-finite x or τ², or τ² ≤ 0, count as no measurement). z_range: uniform outlier range width (1/m).
    svo_failed_match_penalty: SVO's b += 1 for a failed match, on ``failed_match`` (bool (B,H,W)) pixels without a
    measurement, or on every pixel without one when failed_match is None. Off by default (the paper does not say).
    backend (default: select_backend(device of the state)): where its kernels apply (float32 CPU tensors and a
    float z_range), the same update runs in one native pass (native.posterior).
    """
    shape = state.mu.shape
    for name, t in (("x", x), ("tau2", tau2), ("has_measurement", has_measurement)):
        if t.shape != shape:
            raise ValueError(f"update_posterior: {name} has shape {tuple(t.shape)}, expected {tuple(shape)}")
    x = x.to(state.mu.dtype)
    tau2 = tau2.to(state.mu.dtype)
    backend = backend or select_backend(state.mu.device)
    if isinstance(z_range, (int, float)) and backend.kernels_apply(state.mu, state.sigma2, state.alpha, state.beta, x,
                                                                   tau2):
        out = native.posterior(state.mu, state.sigma2, state.alpha, state.beta, x, tau2, has_measurement.bool(),
                               None if failed_match is None else failed_match.bool(), z_range,
                               svo_failed_match_penalty, min_sigma2, min_ab)
        return DepthState(*out)
    has = has_measurement.bool() & torch.isfinite(x) & torch.isfinite(tau2) & (tau2 > 0)
    # harmless stand-ins where there is no measurement (those results are discarded)
    x_s = torch.where(has, x, state.mu)
    tau2_s = torch.where(has, tau2, torch.ones_like(tau2))
    mu, s2, a, b = vogiatzis_update(
        state.mu, state.sigma2, state.alpha, state.beta, x_s, tau2_s, z_range, min_sigma2=min_sigma2, min_ab=min_ab
    )
    out = state.masked_update(DepthState(mu, s2, a, b), has)
    if svo_failed_match_penalty:
        failed = ~has if failed_match is None else (failed_match.bool() & ~has)
        out = DepthState(out.mu, out.sigma2, out.alpha, out.beta + failed.to(out.beta.dtype))
    return out


def updated_parts(before: DepthState, after: DepthState, parts: str) -> DepthState:
    """The posterior of eq. (7) with only some factors updated: 'both' -> after; 'inlier_ratio' -> after's Beta (α, β)
    with before's Gaussian (μ, σ²); 'inverse_depth' -> after's Gaussian with before's Beta."""
    if parts == "both":
        return after
    if parts == "inlier_ratio":
        return DepthState(before.mu, before.sigma2, after.alpha, after.beta)
    if parts == "inverse_depth":
        return DepthState(after.mu, after.sigma2, before.alpha, before.beta)
    raise ValueError(f"updated_parts: parts must be 'both', 'inlier_ratio' or 'inverse_depth', got {parts!r}")


def search_range(mu: Tensor, sigma: Tensor, min_inv_depth: float, n_sigma: float = 2.0):
    """Paper §IV "Discrete Depth Search" range μ ± 2σ (δd of eq. (8) is its width), clamped to ≥ min_inv_depth:
    (B,H,W) -> (lo, hi), hi ≥ lo."""
    lo = (mu - n_sigma * sigma).clamp_min(min_inv_depth)
    hi = torch.maximum(mu + n_sigma * sigma, lo)
    return lo, hi


def tau2_one_pixel(
    mu: Tensor,
    sigma: Tensor,
    T_f_kf: Tensor,
    K: Tensor,
    tau_lambda_px: float = 1.0,
    min_inv_depth: float = 1e-3,
    n_sigma: float = 2.0,
    min_parallax_px: float = 1e-6,
    tau2_max: float = 1e8,
    backend: Backend | None = None,
) -> Tensor:
    """Eq. (8) of the paper, τ² = (δd/δλ)²·τ_λ²: one pixel of matching error along the epipolar line (REMODE) taken
    to inverse depth by a numerical Jacobian (LSD-SLAM, Engel et al. 2013): (B,H,W) μ, σ (1/m), T_f_kf (B,4,4),
    K (B,3,3) -> τ² (B,H,W).

    δd = hi − lo of the search range (4σ unless clamped at min_inv_depth); δλ = pixel distance in the current frame
    between the projections of the keyframe pixel at inverse depths lo and hi (a numerical Jacobian of the
    projection). Where δλ < min_parallax_px (no parallax), or an end lies behind the camera, τ² = tau2_max.
    backend (default: select_backend(device of μ)): where its kernels apply, the same arithmetic in one native pass.
    """
    if mu.dim() != 3 or sigma.shape != mu.shape:
        raise ValueError(
            f"tau2_one_pixel: mu, sigma must be (B,H,W) alike, got {tuple(mu.shape)}, {tuple(sigma.shape)}"
        )
    lo, hi = search_range(mu, sigma, min_inv_depth, n_sigma)
    B, H, W = mu.shape
    P, kt = geometry.projected_rays(T_f_kf.to(mu.dtype), K.to(mu.dtype), H, W)  # pixel q(ρ) = P + ρ Kt
    if (backend or select_backend(mu.device)).kernels_apply(lo, hi, P, kt):
        return native.tau2(lo, hi, P, kt, tau_lambda_px, min_parallax_px, tau2_max)
    q_lo = torch.addcmul(P, kt, lo[:, None])
    q_hi = torch.addcmul(P, kt, hi[:, None])
    z_lo, z_hi = q_lo[:, 2], q_hi[:, 2]  # the sign of the depth q_z / ρ (ρ > 0)
    uv_lo = q_lo[:, :2] / torch.where(z_lo.abs() > 0, z_lo, torch.ones_like(z_lo))[:, None]
    uv_hi = q_hi[:, :2] / torch.where(z_hi.abs() > 0, z_hi, torch.ones_like(z_hi))[:, None]
    duv = uv_hi - uv_lo
    d_lambda = torch.hypot(duv[:, 0], duv[:, 1])  # (vector_norm over dim 1 is ~100x slower on the CPU)
    d_d = hi - lo
    ok = (d_lambda >= min_parallax_px) & (z_lo > 0) & (z_hi > 0) & torch.isfinite(d_lambda)
    tau2 = (d_d / torch.where(ok, d_lambda, torch.ones_like(d_lambda))) ** 2 * tau_lambda_px**2
    return torch.where(ok, tau2.clamp_max(tau2_max), torch.full_like(tau2, tau2_max))
