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
    "depth_inconsistency",
    "dssim",
    "geometry_consistency_loss",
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
    geometry_consistency: float = 0.0  # weight of L_GC, the depth inconsistency between target and sources, per scale
    #                                    (SC-SfMLearner's 0.5; needs the sources' inverse depths)
    self_discovered_mask: bool = False  # weight each source's photometric error by 1 - D_diff (SC-SfMLearner's
    #                                     self-discovered mask: moving objects and occlusions break the depth
    #                                     consistency; needs the sources' inverse depths)

    def __post_init__(self) -> None:
        """Reject negative weights and an ssim_weight outside [0, 1]."""
        for name in ("smooth_weight", "mask_weight", "ssim_weight", "geometry_consistency"):
            v = float(getattr(self, name))
            if not v >= 0.0:
                raise ValueError(f"LossWeights: {name} must be >= 0, got {v!r}")
        if self.ssim_weight > 1.0:
            raise ValueError(f"LossWeights: ssim_weight must be in [0, 1], got {self.ssim_weight!r}")

    @property
    def needs_source_depth(self) -> bool:
        """Whether ``total_loss`` needs the sources' inverse depths (SC-SfMLearner's terms)."""
        return self.geometry_consistency > 0 or self.self_discovered_mask


def _target_in_source(inv_depth: Tensor, T_target_to_source: Tensor, K: Tensor) -> tuple[Tensor, Tensor]:
    """Eq. (3): each target pixel's point X_s = R K^-1 p~ / rho(p) + t in the source camera, projected -> (uv
    (B,H,W,2), z (B,H,W) its depth there)."""
    X = backproject_planar(inv_depth[:, 0], K).permute(0, 2, 3, 1)  # (B,H,W,3) target camera
    Xs = transform_points(T_target_to_source.to(X.dtype), X)
    return project(Xs, K.to(X.dtype))


def _check_pair(name: str, source: Tensor, inv_depth: Tensor) -> None:
    """A (B,C,H,W) source and a (B,1,H,W) target inverse depth of the same batch and size, or ValueError."""
    if source.dim() != 4 or inv_depth.dim() != 4 or inv_depth.shape[1] != 1:
        raise ValueError(f"{name}: bad shapes source {tuple(source.shape)}, inv_depth {tuple(inv_depth.shape)}")
    if source.shape[-2:] != inv_depth.shape[-2:] or source.shape[0] != inv_depth.shape[0]:
        raise ValueError(f"{name}: source {tuple(source.shape)} and inv_depth {tuple(inv_depth.shape)} differ")


def inverse_warp(source: Tensor, inv_depth: Tensor, T_target_to_source: Tensor, K: Tensor) -> tuple[Tensor, Tensor]:
    """View synthesis, eqs. (2)-(3): warped(p) = I_s(pi(K (R K^-1 p~ / rho(p) + t))): -> (warped (B,3,H,W),
    valid (B,1,H,W)).

    source (B,C,H,W), inv_depth (B,1,H,W) of the target, T_target_to_source (B,4,4), K (B,3,3). valid = the projected
    point lies in front of the source camera (z > 0) and inside the source image (its 2x2 bilinear support, u in
    [0, W-1], v in [0, H-1]); warped is zero where not valid."""
    _check_pair("inverse_warp", source, inv_depth)
    uv, z = _target_in_source(inv_depth, T_target_to_source, K)
    warped, inside = bilinear_sample(source, uv)
    valid = (inside & (z > 0))[:, None]
    return warped * valid.to(warped.dtype), valid


def depth_inconsistency(inv_depth: Tensor, source_inv_depth: Tensor, T_target_to_source: Tensor,
                        K: Tensor) -> tuple[Tensor, Tensor]:
    """SC-SfMLearner's eq. 5 (Bian et al. 2019): D_diff(p) = |D_t->s(p) - D_s'(p)| / (D_t->s(p) + D_s'(p)) -> (diff
    (B,1,H,W) in [0, 1), zero where not valid; valid (B,1,H,W)).

    D_t->s(p) is the depth of target pixel p's point in the source camera (eq. 3 with the target's inverse depth),
    D_s'(p) the source's own predicted depth 1 / source_inv_depth, bilinearly sampled where that point projects; valid
    as ``inverse_warp``'s. Two depth maps of one scene that agree up to the pose give 0; a scale factor c between them
    gives |1 - c| / (1 + c) everywhere (what makes the depth scale consistent from frame to frame)."""
    _check_pair("depth_inconsistency", source_inv_depth, inv_depth)
    uv, z = _target_in_source(inv_depth, T_target_to_source, K)
    eps = torch.finfo(z.dtype).eps
    depth_s, inside = bilinear_sample(source_inv_depth.clamp_min(eps).reciprocal(), uv)
    valid = (inside & (z > 0))[:, None]
    z = z[:, None]
    diff = (z - depth_s).abs() / (z + depth_s).clamp_min(eps)
    return torch.where(valid, diff, torch.zeros_like(diff)), valid


def geometry_consistency_loss(diff: Tensor, valid: Tensor, denominator=None) -> Tensor:
    """SC-SfMLearner's eq. 6: L_GC = sum_{p in V} D_diff(p) / |V| over the batch (0 if no pixel is valid);
    ``denominator`` as in ``photometric_loss``."""
    v = valid.to(diff.dtype)
    if denominator is not None:
        return (v * diff).sum() / denominator(v.sum(), 1.0)
    return (v * diff).sum() / v.sum().clamp_min(1.0)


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
                          mask: Tensor, ssim_weight: float = 0.0, automask: bool = False, denominator=None,
                          source_weights: Sequence[Tensor] | None = None) -> Tensor:
    """Monodepth2's eq. 4 with its auto-mask (Godard et al. 2019, §3.3): L_pho = sum_{p in V} W(p) min_j e_j(p) / |V|,
    e_j the error of source j's warp (``photometric_error``), V the pixels some warp reaches and, with ``automask``,
    whose min_j e_j is below min_j e(I_t, I_j), the error of no motion at all.

    target (B,C,H,W); sources: the unwarped source images; warps: their (warped, valid) from ``inverse_warp``; mask
    W (B,1,H,W); ``denominator``: as in ``photometric_loss``; ``source_weights`` (one (B,1,H,W) per source, e.g.
    SC-SfMLearner's 1 - D_diff): the chosen source's weight multiplies its error (the choice is unweighted)."""
    errs = torch.cat([photometric_error(target, w, ssim_weight) for w, _ in warps], 1)  # (B,N,H,W)
    valid = torch.cat([v for _, v in warps], 1)
    big = torch.finfo(errs.dtype).max
    best, which = torch.where(valid, errs, torch.full_like(errs, big)).min(1, keepdim=True)
    keep = valid.any(1, keepdim=True)
    if automask:
        still = torch.cat([photometric_error(target, s, ssim_weight) for s in sources], 1).amin(1, keepdim=True)
        keep = keep & (best < still)
    if source_weights is not None:
        best = best * torch.cat(list(source_weights), 1).gather(1, which)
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
    source_inv_depths: Sequence[Sequence[Tensor]] | None = None,
) -> tuple[Tensor, dict[str, Tensor]]:
    """L = sum_s [sum_j L_pho(I_t, I_j->t) + mask_weight L_mask + smooth_weight / 2^s L_smooth] (SfMLearner, 4 scales).

    target (B,3,H,W) and sources (N of (B,3,H,W)) at full resolution; inv_depths, masks: the DispNet predictions
    [(B,1,H/2^s,W/2^s), s = 0..3], finest first; poses: T_target_to_source as (B,N,4,4) matrices or PoseNet's (B,N,6)
    vectors; K (B,3,3) at full resolution. As SfMLearner, the images are DOWNSAMPLED to each scale (2x2 block
    average, ``geometry.downsample``) with K scaled consistently (``geometry.pyramid_intrinsics``), rather than the
    predictions upsampled. Returns (total, {"photometric", "mask", "smooth"}: the unweighted per-term sums over
    scales, detached). ``denominator``: passed to ``photometric_loss``.

    SC-SfMLearner's terms (Bian et al. 2019), where ``weights`` asks for them: ``source_inv_depths`` are the sources'
    own predictions, per scale a list over the sources of (B,1,H/2^s,W/2^s); each scale adds geometry_consistency x
    sum_j L_GC(target, source j) (``depth_inconsistency``), and with ``self_discovered_mask`` source j's photometric
    error is weighted by 1 - D_diff_j; the parts then include "geometry"."""
    n_scales = len(inv_depths)
    if n_scales != len(masks) or n_scales < 1 or n_scales > N_SCALES:
        raise ValueError(f"total_loss: need 1..{N_SCALES} scales of inv_depths and masks, got {n_scales}, {len(masks)}")
    is_vec, is_mat = poses.dim() == 3 and poses.shape[-1] == 6, poses.dim() == 4 and poses.shape[-2:] == (4, 4)
    if not (is_vec or is_mat) or poses.shape[1] != len(sources):
        raise ValueError(f"total_loss: poses must be (B,{len(sources)},4,4) or (B,{len(sources)},6), "
                         f"got {tuple(poses.shape)}")
    T = pose_vec_to_mat(poses) if is_vec else poses
    if weights.needs_source_depth and (source_inv_depths is None or len(source_inv_depths) != n_scales
                                       or any(len(x) != len(sources) for x in source_inv_depths)):
        raise ValueError(f"total_loss: geometry_consistency / self_discovered_mask need the {len(sources)} sources' "
                         f"inverse depths at each of the {n_scales} scales")
    tgt, srcs = target, list(sources)
    zero = target.new_zeros(())
    total, photo_sum, mask_sum, smooth_sum, geometry_sum = zero, zero, zero, zero, zero
    for s in range(n_scales):
        if s > 0:
            tgt, srcs = downsample(tgt), [downsample(x) for x in srcs]
        d, m = inv_depths[s], masks[s]
        if d.shape[-2:] != tgt.shape[-2:] or m.shape[-2:] != tgt.shape[-2:]:
            raise ValueError(f"total_loss: scale {s}: inv_depth {tuple(d.shape)} / mask {tuple(m.shape)} "
                             f"vs image {tuple(tgt.shape)}")
        Ks = pyramid_intrinsics(K, s)
        warps = [inverse_warp(src, d, T[:, j], Ks) for j, src in enumerate(srcs)]
        consistency = None
        if weights.needs_source_depth:
            consistency = [depth_inconsistency(d, sd, T[:, j], Ks) for j, sd in enumerate(source_inv_depths[s])]
            geometry = sum(geometry_consistency_loss(diff, valid, denominator) for diff, valid in consistency)
            total = total + weights.geometry_consistency * geometry
            geometry_sum = geometry_sum + geometry.detach()
        sdm = [1 - diff for diff, _ in consistency] if weights.self_discovered_mask else None
        if weights.min_reprojection:
            photo = min_reprojection_loss(tgt, srcs, warps, m, weights.ssim_weight, weights.automask, denominator,
                                          sdm)
        else:
            photo = zero
            for j, (warped, valid) in enumerate(warps):
                w = m if sdm is None else m * sdm[j]
                photo = photo + photometric_loss(tgt, warped, valid, w, weights.ssim_weight, denominator)
        reg = mask_regulariser(m)
        smooth = smoothness_loss(d, tgt)
        total = total + photo + weights.mask_weight * reg + weights.smooth_weight / 2**s * smooth
        photo_sum = photo_sum + photo.detach()
        mask_sum = mask_sum + reg.detach()
        smooth_sum = smooth_sum + smooth.detach()
    parts = {"photometric": photo_sum, "mask": mask_sum, "smooth": smooth_sum}
    if weights.needs_source_depth:
        parts["geometry"] = geometry_sum
    return total, parts
