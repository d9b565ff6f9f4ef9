"""Multi-view plane-sweep stereo (Collins 1996; ZNCC matching as in Gallup et al. 2007): the inverse depth of each
reference pixel is the fronto-parallel plane, of ``planes`` uniformly spaced in inverse depth, at which the
neighbouring frames' windows agree best with the reference's by zero-mean normalised cross-correlation; a pixel is
confident only where two disjoint halves of the neighbours choose the same plane (a cross-frame consistency check),
the match is strong and unique, the window is textured and the planes move the pixel far enough to tell apart.

Pure functions on torch tensors; ``sweep`` is the entry point. Inverse depth is in the poses' unit (1/m with metric
poses; ``pseudo_labels`` normalises each window so one frame-to-frame step is 1). Everything runs on the device of
the reference image: on the CPU the ZNCC window sums are OpenCV's box filter, elsewhere (a GPU) torch's avg_pool2d,
the same sums up to float rounding. On the CPU, where the package's C kernels load (``frontend_eval.native``), two
of them do each plane's sampling grid and its scores, the same float operations as the torch code in fewer passes
over memory (tests/native check the two give the same numbers).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from .. import native
from ..validation import check_rules

__all__ = ["PlaneSweepParams", "SweepResult", "box_mean", "plane_homography", "sweep", "warp_to_reference",
           "zncc"]

_RULES = [
    ("planes", lambda v: v < 8, ">= 8"),
    ("window", lambda v: v < 3 or v % 2 == 0, "odd and >= 3"),
    ("min_inv_depth", lambda v: not v >= 0, ">= 0"),
    ("max_inv_depth", lambda v: not v > 0, "> 0"),
    ("min_zncc", lambda v: not -1 <= v <= 1, "in [-1, 1]"),
    ("min_uniqueness", lambda v: not v >= 0, ">= 0"),
    ("min_texture", lambda v: not v >= 0, ">= 0"),
    ("consistency_planes", lambda v: not v >= 0, ">= 0"),
    ("min_sweep_px", lambda v: not v >= 0, ">= 0"),
    ("plane_chunk", lambda v: v < 1, ">= 1"),
]
_MESSAGE = "plane sweep: {name} must be {rule} (got {value!r})"


@dataclass(frozen=True)
class PlaneSweepParams:
    """The plane sweep's knobs (defaults: a KITTI street at 128x416, poses normalised to one frame step)."""

    planes: int = 128  # fronto-parallel planes, uniform in inverse depth over [min_inv_depth, max_inv_depth], count
    min_inv_depth: float = 0.002  # the farthest plane, in the poses' unit (1/step: 500 steps away)
    max_inv_depth: float = 0.5  # the nearest plane (2 steps away), 1/step
    window: int = 7  # ZNCC window side, px
    min_zncc: float = 0.6  # a confident pixel's mean ZNCC over the neighbours at its plane, -
    min_uniqueness: float = 0.05  # its margin over the best ZNCC more than 3 planes away (repetitive texture), -
    min_texture: float = 0.01  # the reference window's intensity standard deviation (images in [0, 1]), -
    consistency_planes: float = 2.0  # most planes between the two neighbour halves' choices, planes
    min_sweep_px: float = 4.0  # least distance a pixel moves in some neighbour over the whole plane range, px
    plane_chunk: int = 16  # planes warped at once (memory: chunk x neighbours x H x W floats), count

    def __post_init__(self):
        check_rules(self, _RULES, _MESSAGE)
        if not self.max_inv_depth > self.min_inv_depth:
            raise ValueError(f"plane sweep: max_inv_depth ({self.max_inv_depth}) must exceed min_inv_depth "
                             f"({self.min_inv_depth})")

    def inv_depths(self) -> torch.Tensor:
        """The planes' inverse depths (planes,) float64, nearest last."""
        return torch.linspace(self.min_inv_depth, self.max_inv_depth, self.planes, dtype=torch.float64)


@dataclass
class SweepResult:
    """What ``sweep`` measured at each reference pixel (all (H, W))."""

    inv_depth: torch.Tensor  # float32, the best plane refined by a parabola through its neighbours' scores
    confident: torch.Tensor  # bool, every check passed
    score: torch.Tensor  # float32, mean ZNCC over the neighbours at the best plane
    halves_disagree: torch.Tensor  # float32, planes between the two halves' best planes


@lru_cache(maxsize=8)
def _box_count(height: int, width: int, window: int) -> torch.Tensor:
    """How many pixels of each pixel's window x window box lie inside the height x width image, float32 (H, W)."""
    r = window // 2

    def along(n: int) -> np.ndarray:
        i = np.arange(n)
        return np.minimum(i + r, n - 1) - np.maximum(i - r, 0) + 1

    return torch.from_numpy(np.outer(along(height), along(width)).astype(np.float32))


def box_mean(x: torch.Tensor, window: int) -> torch.Tensor:
    """Mean over the window x window box around each pixel (borders: over the part inside), x (N, C, H, W); on the
    CPU by OpenCV's box filter (about 10x torch's avg_pool2d there), elsewhere by avg_pool2d."""
    if x.device.type != "cpu" or x.dtype != torch.float32 or x.requires_grad:
        return F.avg_pool2d(x, window, stride=1, padding=window // 2, count_include_pad=False)
    N, C, H, W = x.shape
    src = x.detach().contiguous().numpy().reshape(N * C, H, W)
    sums = np.empty_like(src)
    for i in range(N * C):
        cv2.boxFilter(src[i], -1, (window, window), dst=sums[i], normalize=False, borderType=cv2.BORDER_CONSTANT)
    return torch.from_numpy(sums.reshape(N, C, H, W)) / _box_count(H, W, window)


def zncc(ref: torch.Tensor, ref_mean: torch.Tensor, ref_var: torch.Tensor, img: torch.Tensor, window: int,
         eps: float = 1e-8) -> torch.Tensor:
    """ZNCC(p) = cov(r, s) / sqrt(var r var s) over each pixel's window; ref (1, 1, H, W), img (N, 1, H, W). The
    square root is the correctly rounded one (taken in float64), as the C kernels' is: torch's float32 one on the
    CPU (torch 2.13's build) is 1 ulp off for about a fifth of its inputs."""
    m = box_mean(img, window)
    var = (box_mean(img * img, window) - m * m).clamp_min(0)
    cov = box_mean(img * ref, window) - m * ref_mean
    return cov / torch.sqrt((ref_var * var + eps).double()).float()


def plane_homography(K: torch.Tensor, T_src_ref: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(A, b) with source pixel ~ A p + rho b for reference pixel p at inverse depth rho: A = K R K^-1, b = K t."""
    R, t = T_src_ref[:3, :3], T_src_ref[:3, 3]
    return K @ R @ torch.linalg.inv(K), K @ t


def _source_rays(K: torch.Tensor, T_src_ref: torch.Tensor, H: int, W: int, dev: torch.device
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """(A p (3, H·W), b) float32 on dev for every reference pixel p = (u, v, 1) (plane_homography, in float64):
    the source pixel of p at inverse depth rho is A p + rho b."""
    A, b = plane_homography(K.to(dev, torch.float64), T_src_ref.to(dev, torch.float64))
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64, device=dev),
                          torch.arange(W, dtype=torch.float64, device=dev), indexing="ij")
    return (A @ torch.stack([u, v, torch.ones_like(u)], 0).reshape(3, -1)).float(), b.float()


def warp_to_reference(img: torch.Tensor, K: torch.Tensor, T_src_ref: torch.Tensor, inv_depths: torch.Tensor
                      ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The source image ``img`` (H, W) resampled at each reference pixel's projection for each plane:
    (warped (D, 1, H, W), inside (D, 1, H, W) float, source pixel positions (D, H, W, 2)), float32 (A p in float64,
    the per-plane sums and divisions in float32: the sampling grid is float32 anyway)."""
    H, W = img.shape
    dev = img.device
    Ap, b = _source_rays(K, T_src_ref, H, W, dev)
    q = Ap[None] + inv_depths.to(dev, torch.float32)[:, None, None] * b[None, :, None]  # (D, 3, HW)
    z = q[:, 2]
    front = z > 1e-9
    uv = q[:, :2] / torch.where(front, z, torch.ones_like(z))[:, None]
    grid = torch.stack([uv[:, 0] * (2 / (W - 1)) - 1, uv[:, 1] * (2 / (H - 1)) - 1], -1).reshape(-1, H, W, 2)
    inside = front.reshape(-1, H, W) & (grid.abs() <= 1).all(-1)
    grid = torch.where(inside[..., None], grid, torch.full_like(grid, 2.0))
    src = img[None, None].float().expand(len(inv_depths), 1, H, W)
    warped = F.grid_sample(src, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    return warped, inside[:, None].float(), uv.reshape(-1, 2, H, W).permute(0, 2, 3, 1)


def _native_scores(img, rays, planes, ref, ref_mean, ref_var, window: int, sums, counts) -> None:
    """sweep's loop body for one neighbour and a chunk of planes by the C kernels (CPU): warp_to_reference's grid
    (native.sweep_grid, from the neighbour's ``rays`` = _source_rays), torch's grid_sample, then zncc and the
    whole-window test added to sums and counts (native.sweep_scores)."""
    H, W = img.shape
    Ap, b = rays
    grid, inside = native.sweep_grid(Ap, b, planes.float(), H, W)
    src = img[None, None].float().expand(len(planes), 1, H, W)
    warped = F.grid_sample(src, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    native.sweep_scores(ref[0, 0], ref_mean[0, 0], ref_var[0, 0], warped, inside, _box_count(H, W, window), window,
                        1e-8, sums, counts)


def _mean_score(sums: torch.Tensor, counts: torch.Tensor) -> torch.Tensor:
    """The mean ZNCC over the neighbours that saw a plane, sums / counts, and -2 (below any ZNCC) where none did."""
    return (sums / counts.clamp_min(1)).masked_fill_(counts == 0, -2.0)


def _refine(scores: torch.Tensor, best: torch.Tensor) -> torch.Tensor:
    """Sub-plane offset in [-0.5, 0.5] of a parabola through the scores at best-1, best, best+1 (0 at the ends)."""
    D = scores.shape[0]
    lo, hi = (best - 1).clamp(0, D - 1), (best + 1).clamp(0, D - 1)
    s0, s1, s2 = (scores.gather(0, i[None])[0] for i in (lo, best, hi))
    curv = s0 - 2 * s1 + s2
    off = torch.where(curv < -1e-9, 0.5 * (s0 - s2) / torch.where(curv < -1e-9, curv, -torch.ones_like(curv)),
                      torch.zeros_like(curv))
    interior = (best > 0) & (best < D - 1)
    return torch.where(interior, off.clamp(-0.5, 0.5), torch.zeros_like(off))


@torch.no_grad()
def sweep(reference: torch.Tensor, neighbours: list[torch.Tensor], K: torch.Tensor, T_src_ref: list[torch.Tensor],
          halves: tuple[list[int], list[int]], params: PlaneSweepParams | None = None) -> SweepResult:
    """Plane-sweep inverse depth of ``reference`` (H, W) in [0, 1] from ``neighbours`` (each (H, W)) with the
    reference-to-neighbour poses ``T_src_ref`` (4x4, the reference camera's points into the neighbour's frame) and
    intrinsics K (3x3, this resolution); ``halves``: two disjoint lists of neighbour indices for the consistency
    check. Runs on the reference's device (the neighbours must be on it; K and the poses are moved there), and
    returns its maps there. ValueError on malformed input."""
    p = PlaneSweepParams() if params is None else params
    if reference.ndim != 2 or any(n.shape != reference.shape for n in neighbours):
        raise ValueError(f"the reference and its neighbours must be (H, W) images of one size (got "
                         f"{tuple(reference.shape)} and {[tuple(n.shape) for n in neighbours]})")
    dev = reference.device
    if any(n.device != dev for n in neighbours):
        raise ValueError(f"the neighbours must be on the reference's device {dev} (got "
                         f"{sorted({str(n.device) for n in neighbours})})")
    if len(neighbours) != len(T_src_ref) or len(neighbours) < 2:
        raise ValueError(f"need at least 2 neighbours with one pose each (got {len(neighbours)} images and "
                         f"{len(T_src_ref)} poses)")
    a, b = halves
    if not a or not b or set(a) & set(b) or not set(a) | set(b) <= set(range(len(neighbours))):
        raise ValueError(f"halves {halves} must be two non-empty disjoint lists of neighbour indices")
    H, W = reference.shape
    planes = p.inv_depths().to(dev)
    K = K.to(dev)
    D = len(planes)
    ref = reference.float()[None, None]
    ref_mean = box_mean(ref, p.window)
    ref_var = (box_mean(ref * ref, p.window) - ref_mean ** 2).clamp_min(0)
    # per group of neighbours (half a, half b, and any in neither) the sums of their scores and their counts; all
    # neighbours' are the groups' sums
    rest = [n for n in range(len(neighbours)) if n not in a and n not in b]
    group = {n: g for g, members in enumerate((a, b, rest)) for n in members}
    sums = torch.zeros(3 if rest else 2, D, H, W, device=dev)
    counts = torch.zeros_like(sums)
    sweep_px = torch.zeros(H, W, device=dev)
    kernels = dev.type == "cpu" and native.available()  # the C kernels: the same numbers, in fewer passes
    for n, (img, T) in enumerate(zip(neighbours, T_src_ref)):
        T = T.to(dev)
        ends = warp_to_reference(img, K, T, planes[[0, -1]])[2]
        sweep_px = torch.maximum(sweep_px, (ends[1] - ends[0]).norm(dim=-1))
        rays = _source_rays(K, T, H, W, dev) if kernels else None  # the same for every chunk of planes
        for s in range(0, D, p.plane_chunk):
            chunk = slice(s, s + p.plane_chunk)
            if kernels:
                _native_scores(img, rays, planes[chunk], ref, ref_mean, ref_var, p.window, sums[group[n], chunk],
                               counts[group[n], chunk])
                continue
            warped, inside, _ = warp_to_reference(img, K, T, planes[chunk])
            score = zncc(ref, ref_mean, ref_var, warped, p.window)[:, 0]
            ok = box_mean(inside, p.window)[:, 0] > 0.999  # the whole window lands inside the neighbour
            sums[group[n], chunk] += torch.where(ok, score, torch.zeros_like(score))
            counts[group[n], chunk] += ok
    count_all = counts.sum(0)
    mean_all = _mean_score(sums.sum(0), count_all)
    best_all = mean_all.argmax(0)  # (H, W)
    best_a, best_b = (_mean_score(sums[g], counts[g]).argmax(0) for g in (0, 1))
    score_all = mean_all.gather(0, best_all[None])[0]
    idx = torch.arange(D, device=dev)[:, None, None]
    far = (idx - best_all[None]).abs() > 3
    second = mean_all.masked_fill(~far, -2.0).amax(0)
    disagree = (best_a - best_b).abs().float()
    index = best_all.float() + _refine(mean_all, best_all)
    step = (p.max_inv_depth - p.min_inv_depth) / (D - 1)
    inv = (p.min_inv_depth + index * step).float()
    confident = ((score_all >= p.min_zncc) & (score_all - second >= p.min_uniqueness)
                 & (ref_var[0, 0].sqrt() >= p.min_texture) & (disagree <= p.consistency_planes)
                 & (best_all > 0) & (best_all < D - 1) & (sweep_px >= p.min_sweep_px)
                 & (counts[0].gather(0, best_all[None])[0] > 0) & (counts[1].gather(0, best_all[None])[0] > 0))
    return SweepResult(inv_depth=inv, confident=confident, score=score_all.float(), halves_disagree=disagree)


def fill(inv_depth: np.ndarray, confident: np.ndarray) -> np.ndarray:
    """Inverse depth everywhere by push-pull interpolation (Gortler et al. 1996): the confident values kept, each
    other pixel the confidence-weighted mean at the finest pyramid level (OpenCV area averages) where its cell holds
    a confident pixel, bilinearly upsampled; float32 (H, W) > 0. ValueError when no pixel is confident."""
    import cv2

    if not confident.any():
        raise ValueError("no confident pixel to fill from")
    w = confident.astype(np.float32)
    v = np.where(confident, inv_depth, 0).astype(np.float32)
    levels = [(v, w)]
    while min(levels[-1][0].shape) > 1 and not (levels[-1][1] > 0).all():
        lv, lw = levels[-1]
        size = (max(1, lv.shape[1] // 2), max(1, lv.shape[0] // 2))
        levels.append((cv2.resize(lv, size, interpolation=cv2.INTER_AREA),
                       cv2.resize(lw, size, interpolation=cv2.INTER_AREA)))
    lv, lw = levels[-1]
    est = np.where(lw > 0, lv / np.maximum(lw, 1e-12), float(inv_depth[confident].mean())).astype(np.float32)
    for lv, lw in reversed(levels[:-1]):
        up = cv2.resize(est, (lv.shape[1], lv.shape[0]), interpolation=cv2.INTER_LINEAR)
        own = lv / np.maximum(lw, 1e-12)
        est = np.where(lw > 0.5, own, up * (1 - 2 * lw) + own * (2 * lw)).astype(np.float32)
    out = np.where(confident, inv_depth, est).astype(np.float32)
    return np.maximum(out, max(float(inv_depth[confident].min()), 1e-6)).astype(np.float32)
