"""Self-supervised training losses of the depth + outlier-mask network (Zhang & Leonard 2021, §III-A/B).

As SfMLearner (Zhou et al. 2017) / vid2depth: the target frame is synthesised from each source frame with the
predicted inverse depth of the target and the predicted relative pose (view synthesis), the photometric error of
paper eq. (1) is weighted per pixel by the outlier mask W(p) predicted by the depth network from the target image
alone, and the mask is kept from collapsing to zero by a cross-entropy term toward an all-ones mask.

Conventions (those of ``frontend_eval.geometry``): pixel centres at integer (u, v); bilinear sampling with
``grid_sample(align_corners=True)`` and zero padding, which is exactly the integer-centre convention; images in
[0, 1]; T_target_to_source maps target-camera points into the source camera (X_s = R X_t + t, paper eq. 3).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from ..geometry import backproject_planar, bilinear_sample, downsample, project, pyramid_intrinsics, transform_points
from .dispnet import N_SCALES
from .posenet import pose_vec_to_mat

__all__ = [
    "LossWeights",
    "dssim",
    "inverse_warp",
    "mask_regulariser",
    "photometric_error",
    "photometric_loss",
    "smoothness_loss",
    "ssim",
    "total_loss",
]

MASK_EPS = 1e-6  # clamp of the mask inside log() in mask_regulariser
SSIM_C1 = 0.01**2  # SSIM stabilisers for images in [0, 1] (monodepth2)
SSIM_C2 = 0.03**2


@dataclass(frozen=True)
class LossWeights:
    """Weights of the terms of ``total_loss`` (all dimensionless multipliers of losses in image-intensity units)."""

    smooth_weight: float = 1e-3  # edge-aware smoothness of mean-normalised inverse depth, divided by 2^s at scale s
    #                              (monodepth2's 1e-3)
    mask_weight: float = 0.2  # cross-entropy of the outlier mask toward all-ones, per scale (SfMLearner's KITTI 0.2)
    ssim_weight: float = 0.0  # share of (1-SSIM)/2 in the photometric error, rest is L1; 0 = SfMLearner,
    #                           0.85 = monodepth2
    min_reprojection: bool = False  # per pixel the smallest error over the sources, not their sum (monodepth2)
    automask: bool = False  # with min_reprojection: only pixels the warp explains better than no motion (monodepth2)

    def __post_init__(self) -> None:
        """Reject negative weights and an ssim_weight outside [0, 1]."""
        for name in ("smooth_weight", "mask_weight", "ssim_weight"):
            v = float(getattr(self, name))
            if not v >= 0.0:
                raise ValueError(f"LossWeights: {name} must be >= 0, got {v!r}")
        if self.ssim_weight > 1.0:
            raise ValueError(f"LossWeights: ssim_weight must be in [0, 1], got {self.ssim_weight!r}")


def inverse_warp(source: Tensor, inv_depth: Tensor, T_target_to_source: Tensor, K: Tensor) -> tuple[Tensor, Tensor]:
    """View synthesis, eqs. (2)-(3): warped(p) = I_s(pi(K (R K^-1 p~ / rho(p) + t))): -> (warped (B,3,H,W),
    valid (B,1,H,W)).

    source (B,C,H,W), inv_depth (B,1,H,W) of the target, T_target_to_source (B,4,4), K (B,3,3). valid = the projected
    point lies in front of the source camera (z > 0) and inside the source image (its 2x2 bilinear support, u in
    [0, W-1], v in [0, H-1]); warped is zero where not valid."""
    if source.dim() != 4 or inv_depth.dim() != 4 or inv_depth.shape[1] != 1:
        raise ValueError(f"inverse_warp: bad shapes source {tuple(source.shape)}, inv_depth {tuple(inv_depth.shape)}")
    if source.shape[-2:] != inv_depth.shape[-2:] or source.shape[0] != inv_depth.shape[0]:
        raise ValueError(f"inverse_warp: source {tuple(source.shape)} and inv_depth {tuple(inv_depth.shape)} differ")
    X = backproject_planar(inv_depth[:, 0], K).permute(0, 2, 3, 1)  # (B,H,W,3) target camera
    Xs = transform_points(T_target_to_source.to(X.dtype), X)
    uv, z = project(Xs, K.to(X.dtype))
    warped, inside = bilinear_sample(source, uv)
    valid = (inside & (z > 0))[:, None]
    return warped * valid.to(warped.dtype), valid


def ssim(x: Tensor, y: Tensor) -> Tensor:
    """SSIM = (2 mu_x mu_y + C1)(2 s_xy + C2) / ((mu_x^2 + mu_y^2 + C1)(s_x + s_y + C2)), 3x3 mean, reflect pad
    (monodepth2)."""
    x = F.pad(x, (1, 1, 1, 1), mode="reflect")
    y = F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x, mu_y = F.avg_pool2d(x, 3, 1), F.avg_pool2d(y, 3, 1)
    s_x = F.avg_pool2d(x * x, 3, 1) - mu_x * mu_x
    s_y = F.avg_pool2d(y * y, 3, 1) - mu_y * mu_y
    s_xy = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    num = (2 * mu_x * mu_y + SSIM_C1) * (2 * s_xy + SSIM_C2)
    den = (mu_x * mu_x + mu_y * mu_y + SSIM_C1) * (s_x + s_y + SSIM_C2)
    return num / den


def dssim(x: Tensor, y: Tensor) -> Tensor:
    """Structural dissimilarity clamp((1 - SSIM(x, y)) / 2, 0, 1) per pixel and channel: (B,C,H,W) -> (B,C,H,W)."""
    return ((1 - ssim(x, y)) * 0.5).clamp(0.0, 1.0)


def photometric_error(target: Tensor, warped: Tensor, ssim_weight: float = 0.0) -> Tensor:
    """Per-pixel e(p) = mean_c[(1-a)|I_t - I_w| + a (1-SSIM)/2], a = ssim_weight: (B,C,H,W) pair -> (B,1,H,W)."""
    err = (target - warped).abs()
    if ssim_weight > 0:
        err = (1 - ssim_weight) * err + ssim_weight * dssim(target, warped)
    return err.mean(1, keepdim=True)


def photometric_loss(target: Tensor, warped: Tensor, valid: Tensor, mask: Tensor, ssim_weight: float = 0.0,
                     denominator=None) -> Tensor:
    """Eq. (1): L_pho = sum_{p in V} W(p) e(p) / |V|, e = ``photometric_error`` (L1, optionally with SSIM).

    target, warped (B,C,H,W); valid (B,1,H,W) bool; mask W (B,1,H,W). Sum and |V| are over the whole batch; 0 if
    no pixel is valid. ``denominator(count, minimum)``, when given, turns |V| into the divisor (default:
    ``count.clamp_min(minimum)``); the training loop's DDP share passes one counting |V| over every process's share
    of the batch (``training.distributed.shared_denominator``)."""
    err = photometric_error(target, warped, ssim_weight)
    v = valid.to(err.dtype)
    if denominator is not None:
        return (v * mask * err).sum() / denominator(v.sum(), 1.0)
    return (v * mask * err).sum() / v.sum().clamp_min(1.0)


def min_reprojection_loss(target: Tensor, sources: Sequence[Tensor], warps: Sequence[tuple[Tensor, Tensor]],
                          mask: Tensor, ssim_weight: float = 0.0, automask: bool = False, denominator=None) -> Tensor:
    """Monodepth2's eq. 4 with its auto-mask (Godard et al. 2019, §3.3): L_pho = sum_{p in V} W(p) min_j e_j(p) / |V|,
    e_j the error of source j's warp (``photometric_error``), V the pixels some warp reaches and, with ``automask``,
    whose min_j e_j is below min_j e(I_t, I_j), the error of no motion at all.

    target (B,C,H,W); sources: the unwarped source images; warps: their (warped, valid) from ``inverse_warp``; mask
    W (B,1,H,W); ``denominator``: as in ``photometric_loss``."""
    errs = torch.cat([photometric_error(target, w, ssim_weight) for w, _ in warps], 1)  # (B,N,H,W)
    valid = torch.cat([v for _, v in warps], 1)
    big = torch.finfo(errs.dtype).max
    best = torch.where(valid, errs, torch.full_like(errs, big)).amin(1, keepdim=True)
    keep = valid.any(1, keepdim=True)
    if automask:
        still = torch.cat([photometric_error(target, s, ssim_weight) for s in sources], 1).amin(1, keepdim=True)
        keep = keep & (best < still)
    v = keep.to(errs.dtype)
    best = torch.where(keep, best, torch.zeros_like(best))
    if denominator is not None:
        return (v * mask * best).sum() / denominator(v.sum(), 1.0)
    return (v * mask * best).sum() / v.sum().clamp_min(1.0)


def mask_regulariser(mask: Tensor) -> Tensor:
    """Cross-entropy toward the all-ones mask, mean_p -log(clamp(W(p), 1e-6, 1)) (SfMLearner's explainability reg.)."""
    return -torch.log(mask.clamp(MASK_EPS, 1.0)).mean()


def smoothness_loss(inv_depth: Tensor, image: Tensor) -> Tensor:
    """Edge-aware smoothness mean|dx d*| e^{-|dx I|} + mean|dy d*| e^{-|dy I|}, d* = d / mean_image(d) (monodepth2).

    inv_depth (B,1,H,W); image (B,C,H,W), its gradient averaged over channels; forward differences."""
    d = inv_depth / (inv_depth.mean((2, 3), keepdim=True) + 1e-7)
    dx = (d[..., :, 1:] - d[..., :, :-1]).abs()
    dy = (d[..., 1:, :] - d[..., :-1, :]).abs()
    ix = (image[..., :, 1:] - image[..., :, :-1]).abs().mean(1, keepdim=True)
    iy = (image[..., 1:, :] - image[..., :-1, :]).abs().mean(1, keepdim=True)
    return (dx * torch.exp(-ix)).mean() + (dy * torch.exp(-iy)).mean()


def total_loss(
    target: Tensor,
    sources: Sequence[Tensor],
    inv_depths: Sequence[Tensor],
    masks: Sequence[Tensor],
    poses: Tensor,
    K: Tensor,
    weights: LossWeights = LossWeights(),
    denominator=None,
) -> tuple[Tensor, dict[str, Tensor]]:
    """L = sum_s [sum_j L_pho(I_t, I_j->t) + mask_weight L_mask + smooth_weight / 2^s L_smooth] (SfMLearner, 4 scales).

    target (B,3,H,W) and sources (N of (B,3,H,W)) at full resolution; inv_depths, masks: the DispNet predictions
    [(B,1,H/2^s,W/2^s), s = 0..3], finest first; poses: T_target_to_source as (B,N,4,4) matrices or PoseNet's (B,N,6)
    vectors; K (B,3,3) at full resolution. As SfMLearner, the images are DOWNSAMPLED to each scale (2x2 block
    average, ``geometry.downsample``) with K scaled consistently (``geometry.pyramid_intrinsics``), rather than the
    predictions upsampled. Returns (total, {"photometric", "mask", "smooth"}: the unweighted per-term sums over
    scales, detached). ``denominator``: passed to ``photometric_loss``."""
    n_scales = len(inv_depths)
    if n_scales != len(masks) or n_scales < 1 or n_scales > N_SCALES:
        raise ValueError(f"total_loss: need 1..{N_SCALES} scales of inv_depths and masks, got {n_scales}, {len(masks)}")
    is_vec, is_mat = poses.dim() == 3 and poses.shape[-1] == 6, poses.dim() == 4 and poses.shape[-2:] == (4, 4)
    if not (is_vec or is_mat) or poses.shape[1] != len(sources):
        raise ValueError(f"total_loss: poses must be (B,{len(sources)},4,4) or (B,{len(sources)},6), "
                         f"got {tuple(poses.shape)}")
    T = pose_vec_to_mat(poses) if is_vec else poses
    tgt, srcs = target, list(sources)
    zero = target.new_zeros(())
    total, photo_sum, mask_sum, smooth_sum = zero, zero, zero, zero
    for s in range(n_scales):
        if s > 0:
            tgt, srcs = downsample(tgt), [downsample(x) for x in srcs]
        d, m = inv_depths[s], masks[s]
        if d.shape[-2:] != tgt.shape[-2:] or m.shape[-2:] != tgt.shape[-2:]:
            raise ValueError(f"total_loss: scale {s}: inv_depth {tuple(d.shape)} / mask {tuple(m.shape)} "
                             f"vs image {tuple(tgt.shape)}")
        Ks = pyramid_intrinsics(K, s)
        if weights.min_reprojection:
            photo = min_reprojection_loss(tgt, srcs, [inverse_warp(src, d, T[:, j], Ks) for j, src in enumerate(srcs)],
                                          m, weights.ssim_weight, weights.automask, denominator)
        else:
            photo = zero
            for j, src in enumerate(srcs):
                warped, valid = inverse_warp(src, d, T[:, j], Ks)
                photo = photo + photometric_loss(tgt, warped, valid, m, weights.ssim_weight, denominator)
        reg = mask_regulariser(m)
        smooth = smoothness_loss(d, tgt)
        total = total + photo + weights.mask_weight * reg + weights.smooth_weight / 2**s * smooth
        photo_sum = photo_sum + photo.detach()
        mask_sum = mask_sum + reg.detach()
        smooth_sum = smooth_sum + smooth.detach()
    return total, {"photometric": photo_sum, "mask": mask_sum, "smooth": smooth_sum}
