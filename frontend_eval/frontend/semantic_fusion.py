"""Semantic label fusion across keyframes (paper §IV "Keyframe Criteria and Keyframe Propagation", eq. 9).

The class probabilities of the last keyframe's pixels with a high inlier probability are forward-projected with
their latest inverse depth μ and the relative pose onto the new keyframe (nearest pixel, nearest depth wins), then
fused with the new softmax prediction by SemanticFusion's normalised product
P(c | I_0..j) = P(c | I_0..j−1) · P(O = c | I_j) / Z (reset to uniform where Z ≤ 1e-5). A keyframe's labels
(its semantically segmented image S_j of Algorithm 1) are the argmax of its class probabilities.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from .. import geometry, native
from .backend import Backend

__all__ = ["class_labels", "fuse_class_probs", "propagate_and_fuse", "propagate_class_probs"]


def fuse_class_probs(
    prior: Tensor, prob: Tensor, has_prior: Tensor | None = None, reset_threshold: float = 1e-5
) -> Tensor:
    """Paper eq. 9 / SemanticFusion: fused[c] = prior[c]·prob[c] / Z, uniform where Z ≤ reset_threshold, = prob where
    there is no propagated prior: prior, prob (B,C,H,W), has_prior (B,H,W) bool or None (all) -> (B,C,H,W)."""
    if prior.shape != prob.shape or prob.dim() != 4:
        raise ValueError(f"fuse_class_probs: prior {tuple(prior.shape)} and prob {tuple(prob.shape)} must be (B,C,H,W)")
    C = prob.shape[1]
    product = prior.to(prob.dtype) * prob
    Z = product.sum(dim=1, keepdim=True)
    underflow = Z <= reset_threshold
    fused = torch.where(underflow, torch.full_like(product, 1.0 / C), product / torch.where(underflow, 1.0, Z))
    if has_prior is not None:
        if has_prior.shape != (prob.shape[0],) + prob.shape[2:]:
            raise ValueError(f"fuse_class_probs: has_prior {tuple(has_prior.shape)} must be (B,H,W)")
        fused = torch.where(has_prior[:, None].bool(), fused, prob)
    return fused


def propagate_class_probs(
    probs_kf: Tensor,
    mu_kf: Tensor,
    inlier_prob_kf: Tensor,
    T_new_kf: Tensor,
    K: Tensor,
    min_inlier_prob: float,
):
    """Forward-project P(c | I_0..j−1) onto the new keyframe (eqs. 2–3 with μ, nearest-pixel splat, z-buffer):
    probs_kf (B,C,H,W), mu_kf, inlier_prob_kf (B,H,W), T_new_kf (B,4,4) last keyframe→new, K (B,3,3)
    -> (probs (B,C,H,W) on the new keyframe grid, uniform where none; has_prior (B,H,W) bool).

    A source pixel splats when E[ρ] ≥ min_inlier_prob, μ > 0 and it lands in front of the camera inside the image;
    among sources landing on one pixel the smallest depth z wins (ties: the larger flat source index).
    """
    if probs_kf.dim() != 4:
        raise ValueError(f"propagate_class_probs: probs_kf must be (B,C,H,W), got {tuple(probs_kf.shape)}")
    B, C, H, W = probs_kf.shape
    if mu_kf.shape != (B, H, W) or inlier_prob_kf.shape != (B, H, W):
        raise ValueError(
            f"propagate_class_probs: mu_kf {tuple(mu_kf.shape)}, inlier_prob_kf {tuple(inlier_prob_kf.shape)} "
            f"must be {(B, H, W)}"
        )
    dtype, dev = mu_kf.dtype, mu_kf.device
    positive = mu_kf > 0
    mu_safe = torch.where(positive, mu_kf, torch.ones_like(mu_kf))
    X = geometry.transform_points(T_new_kf.to(dtype), geometry.backproject(mu_safe, K.to(dtype)))
    uv, z = geometry.project(X, K.to(dtype))
    u = torch.round(uv[..., 0])
    v = torch.round(uv[..., 1])
    ok = (
        positive
        & (inlier_prob_kf >= min_inlier_prob)
        & (z > 0)
        & torch.isfinite(u)
        & torch.isfinite(v)
        & (u >= 0)
        & (u <= W - 1)
        & (v >= 0)
        & (v <= H - 1)
    )
    batch = torch.arange(B, device=dev).view(B, 1, 1).expand(B, H, W)
    src = torch.arange(B * H * W, device=dev).view(B, H, W)
    ui = torch.where(ok, u, torch.zeros_like(u)).long()
    vi = torch.where(ok, v, torch.zeros_like(v)).long()
    tgt = (batch * H + vi) * W + ui
    tgt_ok, z_ok, src_ok = tgt[ok], z[ok], src[ok]
    # z-buffer: nearest depth per target pixel, then one winning source among those at that depth
    zbuf = torch.full((B * H * W,), float("inf"), dtype=dtype, device=dev)
    zbuf.scatter_reduce_(0, tgt_ok, z_ok, reduce="amin", include_self=True)
    front = z_ok <= zbuf[tgt_ok]
    winner = torch.full((B * H * W,), -1, dtype=torch.long, device=dev)
    winner.scatter_reduce_(0, tgt_ok[front], src_ok[front], reduce="amax", include_self=True)
    has_prior = (winner >= 0).view(B, H, W)
    flat_probs = probs_kf.permute(0, 2, 3, 1).reshape(B * H * W, C)
    out = torch.full((B * H * W, C), 1.0 / C, dtype=probs_kf.dtype, device=dev)
    hit = winner >= 0
    out[hit] = flat_probs[winner[hit]]
    return out.view(B, H, W, C).permute(0, 3, 1, 2).contiguous(), has_prior


def propagate_and_fuse(
    probs_kf: Tensor,
    mu_kf: Tensor,
    inlier_prob_kf: Tensor,
    T_new_kf: Tensor,
    K: Tensor,
    probs_new: Tensor,
    min_inlier_prob: float,
) -> Tensor:
    """Algorithm 1, "fuse the semantic class probabilities between the last keyframe and this keyframe": the last
    keyframe's P(c | I_0..j−1) propagated onto the new one (propagate_class_probs), fused with its prediction
    P(O = c | I_j) by eq. 9 (fuse_class_probs; the prediction alone where nothing landed): probs_kf, probs_new
    (B,C,H,W), mu_kf, inlier_prob_kf (B,H,W), T_new_kf (B,4,4) last keyframe→new, K (B,3,3) -> (B,C,H,W)."""
    prior, has_prior = propagate_class_probs(probs_kf, mu_kf, inlier_prob_kf, T_new_kf, K, min_inlier_prob)
    return fuse_class_probs(prior, probs_new, has_prior)


def class_labels(probs: Tensor, backend: Backend) -> np.ndarray:
    """S_j: the first class of highest probability per pixel of class probabilities (C,H,W) -> uint8 (H,W) numpy."""
    if backend.kernels_apply(probs):
        return native.argmax_classes(probs)
    # max(0).indices: the first maximal class like argmax(0), ~5x faster over the class dimension on the CPU
    return probs.max(0).indices.to(torch.uint8).cpu().numpy()
