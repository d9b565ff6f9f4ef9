"""Keyframe insertion prior (Zhang & Leonard 2021, §IV "Keyframe Insertion"), batched torch, inverse depth.

The per-pixel probability model is a Gaussian on the (inverse) depth times a Beta on the inlier probability ρ,
eq. (7) of the paper, ``q(d, ρ) = Beta(ρ | α, β) · N(d | μ, σ²)`` (Vogiatzis & Hernández 2011), the posterior of the
measurement model of eq. (4). At insertion the CNN gives μ0 (predicted inverse depth) and the outlier
mask m ∈ [0, 1] (expected inlier probability); σ0 = sigma0_ratio · μ0 and α0 / (α0 + β0) = m with α0 + β0 a tuning
constant (``alpha0_plus_beta0``) that sets the Beta's variance.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = ["DepthState", "keyframe_prior"]


@dataclass(frozen=True)
class DepthState:
    """Per-pixel posterior parameters (μ, σ², α, β) of a keyframe, each a (B, H, W) tensor; μ in inverse depth (1/m)."""

    mu: Tensor
    sigma2: Tensor
    alpha: Tensor
    beta: Tensor

    def __post_init__(self) -> None:
        shape = self.mu.shape
        if self.mu.dim() != 3:
            raise ValueError(f"DepthState tensors must be (B, H, W); mu has shape {tuple(shape)}")
        for name in ("sigma2", "alpha", "beta"):
            t = getattr(self, name)
            if t.shape != shape:
                raise ValueError(f"DepthState.{name} has shape {tuple(t.shape)}, expected {tuple(shape)} like mu")

    @property
    def sigma(self) -> Tensor:
        """Standard deviation σ of the inverse depth, (B, H, W)."""
        return self.sigma2.sqrt()

    @property
    def inlier_probability(self) -> Tensor:
        """Beta mean E[ρ] = α / (α + β), (B, H, W) — the weight W(p) of the photometric loss in tracking."""
        return self.alpha / (self.alpha + self.beta)

    def masked_update(self, new: DepthState, mask: Tensor) -> DepthState:
        """Take ``new`` where ``mask`` (B, H, W) bool is true, keep ``self`` elsewhere."""
        return DepthState(
            mu=torch.where(mask, new.mu, self.mu),
            sigma2=torch.where(mask, new.sigma2, self.sigma2),
            alpha=torch.where(mask, new.alpha, self.alpha),
            beta=torch.where(mask, new.beta, self.beta),
        )


def keyframe_prior(
    inv_depth: Tensor,
    outlier_mask: Tensor,
    sigma0_ratio: float | Tensor,
    alpha0_plus_beta0: float,
    mask_eps: float = 1e-3,
) -> DepthState:
    """Paper §IV-A prior: μ0 = predicted inverse depth, σ0 = sigma0_ratio·μ0, α0 = m·(α0+β0), β0 = (1−m)·(α0+β0).

    inv_depth: (B, H, W) predicted inverse depth (1/m), > 0. outlier_mask: (B, H, W) mask value m (expected inlier
    probability), clipped to [mask_eps, 1 − mask_eps] so that α0, β0 > 0. sigma0_ratio: σ0 as a fraction of μ0
    (unitless), one number or per pixel (B, H, W) (a predictor's own uncertainty), > 0. alpha0_plus_beta0: the
    Beta pseudo-count α0 + β0 (unitless, > 0). Returns a DepthState of (B, H, W).
    """
    if inv_depth.dim() != 3:
        raise ValueError(f"inv_depth must be (B, H, W), got shape {tuple(inv_depth.shape)}")
    if outlier_mask.shape != inv_depth.shape:
        raise ValueError(f"outlier_mask shape {tuple(outlier_mask.shape)} != inv_depth shape {tuple(inv_depth.shape)}")
    if isinstance(sigma0_ratio, Tensor):
        if sigma0_ratio.shape != inv_depth.shape:
            raise ValueError(f"sigma0_ratio shape {tuple(sigma0_ratio.shape)} != inv_depth shape "
                             f"{tuple(inv_depth.shape)}")
        if not bool(torch.all(sigma0_ratio > 0)):  # NaN fails too
            raise ValueError("sigma0_ratio must be > 0 at every pixel")
    elif not sigma0_ratio > 0:
        raise ValueError(f"sigma0_ratio must be > 0, got {sigma0_ratio}")
    if not alpha0_plus_beta0 > 0:
        raise ValueError(f"alpha0_plus_beta0 must be > 0, got {alpha0_plus_beta0}")
    if not 0 < mask_eps < 0.5:
        raise ValueError(f"mask_eps must be in (0, 0.5), got {mask_eps}")
    mu0 = inv_depth
    sigma0 = (sigma0_ratio.to(mu0.dtype) if isinstance(sigma0_ratio, Tensor) else sigma0_ratio) * mu0
    m = outlier_mask.to(mu0.dtype).clamp(mask_eps, 1.0 - mask_eps)
    alpha0 = m * alpha0_plus_beta0
    beta0 = (1.0 - m) * alpha0_plus_beta0
    return DepthState(mu=mu0, sigma2=sigma0 * sigma0, alpha=alpha0, beta=beta0)
