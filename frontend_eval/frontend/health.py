"""A snippet's health without ground truth: the signals that tell a user its numbers are not to be trusted.

- translation_condition: how well the final photometric cost of eq. (5) pins the translation once rotation and
  affine brightness are free (the condition number of the translation block's Schur complement of the
  Gauss-Newton system at the estimate);
- posterior_shift: how far the posterior update moved the keyframe's inverse depth from its prior, in prior σ0;
- converged_share: the share of keyframe pixels whose inverse-depth σ shrank to half its prior σ0 or less.

The per-frame photometric error after tracking (Σ_V W|r| / |V|, tracking.TrackingResult) is the fourth signal.
results/real shows which of them separate the bad snippets on real frames.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

__all__ = ["converged_share", "posterior_shift", "translation_condition"]

#: A pixel has converged when its σ is at most this fraction of its prior σ0 (its variance shrank 4x).
CONVERGED_SIGMA_RATIO = 0.5


def translation_condition(H: np.ndarray) -> np.ndarray:
    """Condition number λmax / λmin of S = H_tt − H_to H_oo⁻¹ H_ot, the Schur complement of the translation block of
    the Gauss-Newton system H (B,8,8) over (v, ω, a, b) (o: ω, a, b) -> (B,), inf where S or H_oo is singular
    and NaN where H is not finite."""
    H = np.asarray(H, dtype=np.float64)
    out = np.full(H.shape[0], np.nan)
    for i, h in enumerate(H):
        if not np.isfinite(h).all():
            continue
        try:
            S = h[:3, :3] - h[:3, 3:] @ np.linalg.solve(h[3:, 3:], h[3:, :3])
        except np.linalg.LinAlgError:
            out[i] = np.inf
            continue
        ev = np.linalg.eigvalsh(0.5 * (S + S.T))
        out[i] = ev[-1] / ev[0] if ev[0] > 0 else np.inf
    return out


def _valid(prior_mu: Tensor) -> Tensor:
    """Pixels with a usable prior inverse depth (finite, > 0): (B,H,W) bool."""
    return torch.isfinite(prior_mu) & (prior_mu > 0)


def posterior_shift(mu: Tensor, prior_mu: Tensor, prior_sigma2: Tensor) -> Tensor:
    """Median over the pixels with a usable prior of |μ − μ0| / σ0, the posterior's move in prior standard
    deviations: (B,H,W) each -> (B,) (NaN where no pixel has a prior)."""
    ok = _valid(prior_mu) & torch.isfinite(mu) & (prior_sigma2 > 0)
    z = (mu - prior_mu).abs() / prior_sigma2.clamp_min(1e-30).sqrt()
    return torch.stack([z[b][ok[b]].median() if ok[b].any() else z.new_tensor(float("nan"))
                        for b in range(mu.shape[0])])


def converged_share(sigma2: Tensor, prior_mu: Tensor, prior_sigma2: Tensor) -> Tensor:
    """Share of the pixels with a usable prior whose σ is at most CONVERGED_SIGMA_RATIO σ0: (B,H,W) each -> (B,)
    (NaN where no pixel has a prior)."""
    ok = _valid(prior_mu) & (prior_sigma2 > 0)
    conv = ok & (sigma2 <= CONVERGED_SIGMA_RATIO**2 * prior_sigma2)
    n = ok.flatten(1).sum(1)
    share = conv.flatten(1).sum(1).to(sigma2.dtype) / n.clamp_min(1).to(sigma2.dtype)
    return torch.where(n > 0, share, torch.full_like(share, float("nan")))
