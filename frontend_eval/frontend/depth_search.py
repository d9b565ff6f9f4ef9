"""Discrete depth search (paper §IV "Discrete Depth Search", eq. 6), batched torch, inverse depth.

For every keyframe pixel p the 3×3 patch ω around p is projected into the current frame with the estimated pose
T_f_kf at a few candidate inverse depths, I_f is sampled bilinearly, and the candidate maximising the NCC between
I'_kf = a·I_kf + b and I_f(Π(ω)) gives the measurement x for the posterior update.

Reading of the paper (the default, ``patch_depth="per_pixel"``): "For each pixel in ω, the depth range of two
standard deviations (2σ_{k−1}) above and below the Gaussian mean μ_{k−1} is discretized into a few points. We
discretize the entire patch (D_kf(ω)) together ... The center pixel is assigned with the discrete depth point that
maximizes the NCC score." So every patch pixel q has its own range [μ(q) − 2σ(q), μ(q) + 2σ(q)] (clamped at
min_inv_depth), all nine are discretised with the same fractions s_k ∈ [0, 1] (candidate k puts q at
lo(q) + s_k·(hi(q) − lo(q))), and the centre takes its own k-th point for the best k. Because the fraction is shared,
candidate k is one full-image warp of I_f, and the patch of p is the 3×3 neighbourhood of that warp.
``patch_depth="centre"`` is the alternative (a fronto-parallel patch: all nine pixels at the centre's candidate).

NCC: ``zero_mean=True`` (default) uses the mean-subtracted NCC of REMODE/SVO, for which the 0.5 threshold is meant;
``zero_mean=False`` is eq. (6) exactly as printed (no mean subtraction — there I'_kf's offset b matters and scores of
positive images sit near 1, so a threshold near 0.9+ is needed). For the zero-mean NCC, a > 0 and b have no effect.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from frontend_eval import geometry, native
from frontend_eval.frontend.backend import Backend, select_backend
from frontend_eval.frontend.chunking import chunk_size
from frontend_eval.frontend.depth_filter import search_range, tau2_one_pixel
from frontend_eval.frontend.params import PatchDepth

__all__ = ["DepthSearchResult", "SearchOptions", "candidate_inv_depths", "discrete_depth_search",
           "discrete_depth_search_reference"]

_OFFSETS = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1)]
_N_PATCH = float(len(_OFFSETS))


class DepthSearchResult(NamedTuple):
    """Depth search output, each (B, H, W): measurement x (1/m; = μ where none), has_measurement (bool),
    best_ncc (NaN where no candidate was valid), tau2 (τ² of x, (1/m)², from tau2_one_pixel), failed_match (bool:
    a textured patch that projects into the frame but matches nowhere in μ ± 2σ: evidence of an outlier)."""

    measurement: Tensor
    has_measurement: Tensor
    best_ncc: Tensor
    tau2: Tensor
    failed_match: Tensor | None = None


class SearchOptions(NamedTuple):
    """The search's settings: discrete_depth_search's keyword arguments but a, b and cpu_chunk_pixels (its defaults;
    discrete_depth_search_reference takes them by keyword too, with n_samples 16 unless given)."""

    n_samples: int = 8
    min_inv_depth: float = 1e-3
    ncc_threshold: float = 0.5
    min_patch_std: float = 0.01
    zero_mean: bool = True
    patch_depth: PatchDepth | str = PatchDepth.PER_PIXEL
    require_full_range: bool = False
    tau_lambda_px: float = 1.0
    n_sigma: float = 2.0
    backend: Backend | None = None

    def checked(self) -> SearchOptions:
        """These options with patch_depth parsed (ValueError naming the allowed names)."""
        return self._replace(patch_depth=PatchDepth.parse(self.patch_depth, "discrete_depth_search: patch_depth"))


def _shift(x: Tensor, dy: int, dx: int, fill) -> Tensor:
    """y[:, i, j] = x[:, i + dy, j + dx], ``fill`` where that falls outside: (B,H,W) -> (B,H,W)."""
    H, W = x.shape[-2:]
    out = torch.full_like(x, fill)
    out[:, max(0, -dy) : H - max(0, dy), max(0, -dx) : W - max(0, dx)] = x[
        :, max(0, dy) : H + min(0, dy), max(0, dx) : W + min(0, dx)
    ]
    return out


def candidate_inv_depths(lo: Tensor, hi: Tensor, n_samples: int) -> Tensor:
    """The search grid ρ_k = lo + s_k (hi − lo), s_k = k/(n−1): (B,H,W) -> (n_samples, B, H, W)."""
    s = torch.linspace(0.0, 1.0, n_samples, dtype=lo.dtype, device=lo.device).view(-1, 1, 1, 1)
    return lo[None] + s * (hi - lo)[None]


def _warp(I_f: Tensor, X_kf: Tensor, T_f_kf: Tensor, K: Tensor):
    """I_f(Π(X)) for keyframe points X (B,H,W,3): -> (values (B,H,W), valid (B,H,W): inside and in front)."""
    uv, z = geometry.project(geometry.transform_points(T_f_kf, X_kf), K)
    val, inside = geometry.bilinear_sample(I_f, uv)
    return val, inside & (z > 0)


def _ncc(s_a, s_b, s_ab, s_aa, s_bb, zero_mean: bool, var_floor: float) -> Tensor:
    """NCC of eq. (6) for two 9-sample patches from their sums (mean-subtracted if zero_mean, as REMODE):
    (B,H,W) each -> (B,H,W)."""
    if zero_mean:
        cov = s_ab - s_a * s_b / _N_PATCH
        va = (s_aa - s_a * s_a / _N_PATCH).clamp_min(var_floor)
        vb = (s_bb - s_b * s_b / _N_PATCH).clamp_min(var_floor)
        return cov / torch.sqrt(va * vb).clamp_min(torch.finfo(s_a.dtype).tiny)
    return s_ab / torch.sqrt(s_aa * s_bb).clamp_min(torch.finfo(s_a.dtype).tiny)


def _prepare(I_kf, I_f, mu, sigma, T_f_kf, K, a, b, n_samples: int):
    """Validate the search inputs (ValueError) and bring them to μ's dtype: -> (I_kf, I_f, T, K, a·I_kf + b)."""
    if I_kf.dim() != 3 or I_f.shape[0] != I_kf.shape[0] or I_f.dim() != 3:
        raise ValueError(
            f"discrete_depth_search: I_kf, I_f must be (B,H,W); got {tuple(I_kf.shape)}, {tuple(I_f.shape)}"
        )
    if mu.shape != I_kf.shape or sigma.shape != I_kf.shape:
        raise ValueError(
            f"discrete_depth_search: mu {tuple(mu.shape)}, sigma {tuple(sigma.shape)} "
            f"must match I_kf {tuple(I_kf.shape)}"
        )
    if n_samples < 2:
        raise ValueError(f"discrete_depth_search: n_samples must be >= 2, got {n_samples}")
    dtype, dev = mu.dtype, mu.device
    I_kf = I_kf.to(dtype)
    a_t = torch.as_tensor(a, dtype=dtype, device=dev).reshape(-1, 1, 1)
    b_t = torch.as_tensor(b, dtype=dtype, device=dev).reshape(-1, 1, 1)
    return I_kf, I_f.to(dtype), T_f_kf.to(dtype), K.to(dtype), a_t * I_kf + b_t


def discrete_depth_search_reference(I_kf: Tensor, I_f: Tensor, mu: Tensor, sigma: Tensor, T_f_kf: Tensor, K: Tensor,
                                    a=1.0, b=0.0, **options) -> DepthSearchResult:
    """Reference implementation of discrete_depth_search (one warp and nine shifted copies per candidate; both
    patch_depth modes). Slow but plain; the fast path is checked against it.

    Paper eq. (6) by gridding μ ± 2σ: I_kf, I_f (B,H,W) gray, μ, σ (B,H,W) keyframe inverse depth (1/m),
    T_f_kf (B,4,4) keyframe→frame, K (B,3,3), a, b affine (float or (B,)) -> DepthSearchResult of (B,H,W);
    options: the fields of SearchOptions by keyword (n_samples 16 unless given).

    No measurement where: the keyframe patch leaves the keyframe image; its std (of I_kf, intensity units) is below
    min_patch_std; no candidate has all nine projections inside I_f and in front of the camera (with
    require_full_range, where any candidate fails that); or the best NCC is below ncc_threshold.
    Cost: n_samples full-image warps (×9 for patch_depth="centre"); memory O(B·H·W), independent of n_samples.
    τ² comes from tau2_one_pixel (on ``backend``, default select_backend(device of μ)).
    """
    opts = SearchOptions(**{"n_samples": 16, **options}).checked()
    return _reference_search(I_kf, I_f, mu, sigma, T_f_kf, K, a, b, opts)


def _reference_search(I_kf, I_f, mu, sigma, T_f_kf, K, a, b, o: SearchOptions) -> DepthSearchResult:
    """discrete_depth_search_reference with its options checked."""
    n_samples, min_patch_std, patch_depth = o.n_samples, o.min_patch_std, o.patch_depth
    I_kf, I_f, T, Km, I_kf_aff = _prepare(I_kf, I_f, mu, sigma, T_f_kf, K, a, b, n_samples)
    dtype, dev = mu.dtype, mu.device
    B, H, W = mu.shape

    # keyframe patch sums (candidate independent) and texture test
    kf_patch = [_shift(I_kf_aff, dy, dx, 0.0) for dy, dx in _OFFSETS]
    s_a = sum(kf_patch)
    s_aa = sum(p * p for p in kf_patch)
    raw = [_shift(I_kf, dy, dx, 0.0) for dy, dx in _OFFSETS]
    raw_mean = sum(raw) / _N_PATCH
    raw_var = (sum(r * r for r in raw) / _N_PATCH - raw_mean * raw_mean).clamp_min(0.0)
    border = torch.zeros(B, H, W, dtype=torch.bool, device=dev)
    border[:, 1:-1, 1:-1] = True
    textured = raw_var >= min_patch_std**2
    var_floor = (1e-2 * min_patch_std) ** 2 * _N_PATCH if min_patch_std > 0 else 1e-12

    lo, hi = search_range(mu, sigma, o.min_inv_depth, o.n_sigma)
    rho = candidate_inv_depths(lo, hi, n_samples)  # (n, B, H, W)
    if patch_depth == PatchDepth.CENTRE:
        Kinv = torch.linalg.inv(Km)
        ray_off = {(dy, dx): (Kinv[:, :, 0] * dx + Kinv[:, :, 1] * dy).view(B, 1, 1, 3) for dy, dx in _OFFSETS}

    best = torch.full((B, H, W), -float("inf"), dtype=dtype, device=dev)
    best_rho = mu.clone()
    all_valid = torch.ones(B, H, W, dtype=torch.bool, device=dev)
    for k in range(n_samples):
        rho_k = rho[k]
        X = geometry.backproject(rho_k, Km)
        if patch_depth == PatchDepth.PER_PIXEL:
            warped, valid = _warp(I_f, X, T, Km)
            f_patch = [(_shift(warped, dy, dx, 0.0), _shift(valid, dy, dx, False)) for dy, dx in _OFFSETS]
        else:
            f_patch = [_warp(I_f, X + ray_off[off] / rho_k[..., None], T, Km) for off in _OFFSETS]
        s_b = sum(v for v, _ in f_patch)
        s_bb = sum(v * v for v, _ in f_patch)
        s_ab = sum(p * v for p, (v, _) in zip(kf_patch, f_patch))
        valid_k = border.clone()
        for _, ok in f_patch:
            valid_k &= ok
        ncc_k = _ncc(s_a, s_b, s_ab, s_aa, s_bb, o.zero_mean, var_floor)
        ncc_k = torch.where(valid_k, ncc_k, torch.full_like(ncc_k, -float("inf")))
        better = ncc_k > best
        best = torch.where(better, ncc_k, best)
        best_rho = torch.where(better, rho_k, best_rho)
        all_valid &= valid_k

    any_valid = torch.isfinite(best)
    has = any_valid & textured & border & (best >= o.ncc_threshold)
    if o.require_full_range:
        has &= all_valid
    tau2 = _tau2(mu, sigma, T, Km, o)
    measurement = torch.where(has, best_rho, mu)
    best_ncc = torch.where(any_valid, best, torch.full_like(best, float("nan")))
    failed_match = any_valid & textured & border & (best < o.ncc_threshold)
    return DepthSearchResult(measurement, has, best_ncc, tau2, failed_match)


def _tau2(mu: Tensor, sigma: Tensor, T: Tensor, K: Tensor, o: SearchOptions) -> Tensor:
    """τ² of the measurements (tau2_one_pixel with the search's options): (B,H,W)."""
    return tau2_one_pixel(mu, sigma, T, K, tau_lambda_px=o.tau_lambda_px, min_inv_depth=o.min_inv_depth,
                          n_sigma=o.n_sigma, backend=o.backend)


def _box3(x: Tensor) -> Tensor:
    """Sums over the 3x3 windows centred on the interior pixels: (..., H, W) -> (..., H-2, W-2)."""
    h = x[..., :, :-2] + x[..., :, 1:-1]
    h += x[..., :, 2:]
    v = h[..., :-2, :] + h[..., 1:-1, :]
    v += h[..., 2:, :]
    return v


def _interior(x: Tensor) -> Tensor:
    return x[..., 1:-1, 1:-1]


def _full(interior: Tensor, fill) -> Tensor:
    """(B, H-2, W-2) -> (B, H, W) with ``fill`` on the one-pixel border."""
    B, h, w = interior.shape
    out = torch.full((B, h + 2, w + 2), fill, dtype=interior.dtype, device=interior.device)
    out[:, 1:-1, 1:-1] = interior
    return out


def _grid_normaliser(H: int, W: int) -> np.ndarray:
    """The map M from pixels (u, v, 1) to grid_sample coordinates (align_corners=True): (3,3) float64."""
    sx, sy = 2.0 / max(W - 1, 1), 2.0 / max(H - 1, 1)
    return np.array([[sx, 0.0, -1.0], [0.0, sy, -1.0], [0.0, 0.0, 1.0]])


def _ray_maps(T: Tensor, K: Tensor, M: np.ndarray | None = None):
    """geometry.projected_rays as matrices: q(ρ) = (M K R K⁻¹)(u, v, 1) + ρ M K t (M the identity if None):
    T (B,4,4), K (B,3,3) -> ((B,3,3), (B,3)) float64 numpy."""
    Tn, Kn = T.detach().double().cpu().numpy(), K.detach().double().cpu().numpy()
    MK = Kn if M is None else M @ Kn
    return MK @ Tn[:, :3, :3] @ np.linalg.inv(Kn), (MK @ Tn[:, :3, 3:])[..., 0]


def _candidate_loop(I_kf_aff, inv_sd_a, s_a9, I_f, lo, span, P, kt, n_samples: int, var_floor: float,
                    full_support: float, want_worst: bool):
    """The candidates of the per-pixel search in torch (s_a9 None: NCC without mean subtraction): -> (best score,
    its candidate index, lowest score or None), each (B,H−2,W−2). Candidates whose patch leaves I_f get −1e8 or
    less, below any NCC: (s_1 − 9 + 1e-4)⁻ · 1e12."""
    B, H, W = I_f.shape
    dtype, dev = I_f.dtype, I_f.device
    tiny = torch.finfo(dtype).tiny
    src = torch.stack([I_f, torch.ones_like(I_f)], dim=1)  # (B,2,H,W): intensity and support indicator
    chans = torch.empty(B, 4, H, W, dtype=dtype, device=dev)
    grid = torch.empty(B, H, W, 2, dtype=dtype, device=dev)
    ncc_all = torch.empty(n_samples, B, H - 2, W - 2, dtype=dtype, device=dev)
    for k in range(n_samples):
        rho_k = torch.addcmul(lo, span, torch.tensor(k / (n_samples - 1), dtype=dtype, device=dev))
        q = torch.addcmul(P, kt, rho_k[:, None])  # (B,3,H,W)
        iden = q[:, 2].clamp_min(tiny).reciprocal_()  # behind the camera (q_z <= 0): coordinates ~1e38, off-image
        torch.mul(q[:, 0], iden, out=grid[..., 0])
        torch.mul(q[:, 1], iden, out=grid[..., 1])
        grid.clamp_(-2.0, 2.0)
        sampled = torch.nn.functional.grid_sample(src, grid, mode="bilinear", padding_mode="zeros",
                                                  align_corners=True)
        chans[:, :2] = sampled
        w = sampled[:, 0]
        torch.mul(w, w, out=chans[:, 2])
        torch.mul(w, I_kf_aff, out=chans[:, 3])
        sums = _box3(chans)  # (B,4,H-2,W-2): Σw, Σ support, Σw², Σ a·I_kf·w
        s_b, s_1, s_bb, s_ab = sums.unbind(1)
        if s_a9 is not None:
            cov = torch.addcmul(s_ab, s_a9, s_b, value=-1.0)
            vb = torch.addcmul(s_bb, s_b, s_b, value=-1.0 / _N_PATCH).clamp_min_(var_floor)
        else:
            cov = s_ab
            vb = s_bb.clamp_min(tiny)
        ncc = cov.mul_(vb.rsqrt_()).mul_(inv_sd_a)
        torch.add(ncc, (s_1 - full_support).clamp_max_(0.0), alpha=1e12, out=ncc_all[k])
    best, idx = ncc_all.max(0)
    return best, idx, (ncc_all.amin(0) if want_worst else None)


def discrete_depth_search(
    I_kf: Tensor,
    I_f: Tensor,
    mu: Tensor,
    sigma: Tensor,
    T_f_kf: Tensor,
    K: Tensor,
    a=1.0,
    b=0.0,
    n_samples: int = 8,
    min_inv_depth: float = 1e-3,
    ncc_threshold: float = 0.5,
    min_patch_std: float = 0.01,
    zero_mean: bool = True,
    patch_depth: PatchDepth | str = PatchDepth.PER_PIXEL,
    require_full_range: bool = False,
    tau_lambda_px: float = 1.0,
    n_sigma: float = 2.0,
    cpu_chunk_pixels: int = 65536,
    backend: Backend | None = None,
) -> DepthSearchResult:
    """Paper eq. (6) by gridding μ ± 2σ: I_kf, I_f (B,H,W) gray, μ, σ (B,H,W) keyframe inverse depth (1/m),
    T_f_kf (B,4,4) keyframe→frame, K (B,3,3), a, b affine (float or (B,)) -> DepthSearchResult of (B,H,W).
    On the CPU the batch runs in pieces of about cpu_chunk_pixels pixels (0: all at once).

    No measurement where: the keyframe patch leaves the keyframe image; its std (of I_kf, intensity units) is below
    min_patch_std; no candidate has all nine projections inside I_f and in front of the camera (with
    require_full_range, where any candidate fails that); or the best NCC is below ncc_threshold.

    The same numbers as discrete_depth_search_reference, computed with fewer passes over memory (that path
    dominated the front-end's time): per candidate the keyframe rays are moved along the translation in the current
    camera's grid_sample coordinates (q = M R K⁻¹ p̃ + ρ M t, M the pixel -> grid normaliser), I_f and a ones image
    are sampled in one call (the ones channel is 1 exactly where the 2x2 support lies inside I_f; points behind
    the camera are sent off-image), and the five patch sums come from separable 3x3 box sums on the interior.
    patch_depth="centre" runs the reference path (nine warps a candidate).
    backend (default: select_backend(device of μ)): where its kernels apply, the whole search (and τ²) runs in one
    native pass per element (native.depth_search), the CPU fast path of the torch code below.
    """
    opts = SearchOptions(n_samples, min_inv_depth, ncc_threshold, min_patch_std, zero_mean, patch_depth,
                         require_full_range, tau_lambda_px, n_sigma, backend).checked()
    opts = opts._replace(backend=backend or select_backend(mu.device))
    return _search(I_kf, I_f, mu, sigma, T_f_kf, K, a, b, opts, cpu_chunk_pixels)


def _search(I_kf, I_f, mu, sigma, T_f_kf, K, a, b, o: SearchOptions, cpu_chunk_pixels: int) -> DepthSearchResult:
    """discrete_depth_search with its options checked and o.backend chosen: on the CPU's torch path in cache-sized
    pieces of the batch (same numbers), the reference for patch_depth="centre", else the kernels or the torch code."""
    B, H, W = mu.shape
    c = chunk_size(B, H * W, mu.device, cpu_chunk_pixels)
    if c < B and not o.backend.kernels_apply(mu):
        def part(x, s):
            return x[s : s + c] if torch.is_tensor(x) and x.dim() > 0 else x

        pieces = [_search(I_kf[s : s + c], I_f[s : s + c], mu[s : s + c], sigma[s : s + c], T_f_kf[s : s + c],
                          K[s : s + c], part(a, s), part(b, s), o, 0) for s in range(0, B, c)]
        return DepthSearchResult(*(torch.cat(x) for x in zip(*pieces)))
    if o.patch_depth == PatchDepth.CENTRE:
        return _reference_search(I_kf, I_f, mu, sigma, T_f_kf, K, a, b, o)
    I_kf, I_f, T, Km, I_kf_aff = _prepare(I_kf, I_f, mu, sigma, T_f_kf, K, a, b, o.n_samples)
    if H < 3 or W < 3:
        raise ValueError(f"discrete_depth_search: images of {H}x{W} have no interior pixel")
    var_floor = (1e-2 * o.min_patch_std) ** 2 * _N_PATCH if o.min_patch_std > 0 else 1e-12
    full_support = _N_PATCH - 1e-4  # all nine samples with their whole 2x2 support inside I_f
    if o.backend.kernels_apply(I_kf, I_f, mu, sigma):  # everything below in one pass per element
        return _native_search(I_kf, I_f, mu, sigma, T, Km, a, b, o, var_floor, full_support)
    return _torch_search(I_kf, I_f, mu, sigma, T, Km, I_kf_aff, o, var_floor, full_support)


def _native_search(I_kf, I_f, mu, sigma, T, Km, a, b, o: SearchOptions, var_floor: float,
                   full_support: float) -> DepthSearchResult:
    """The per-pixel search and τ² in one native pass per element (native.depth_search)."""
    B, H, W = mu.shape
    ab = np.stack([np.broadcast_to(np.asarray(torch.as_tensor(x, dtype=torch.float64).cpu()), (B,))
                   for x in (a, b)], 1)
    Mg, ktg = _ray_maps(T, Km, _grid_normaliser(H, W))
    Mp, ktp = _ray_maps(T, Km)
    out = native.depth_search(I_kf, I_f, mu, sigma, ab, Mg, ktg, Mp, ktp, o.n_samples, o.zero_mean,
                              o.require_full_range, o.min_inv_depth, o.n_sigma, o.ncc_threshold, o.min_patch_std,
                              var_floor, full_support, o.tau_lambda_px, 1e-6, 1e8)
    return DepthSearchResult(*out)


def _torch_search(I_kf, I_f, mu, sigma, T, Km, I_kf_aff, o: SearchOptions, var_floor: float,
                  full_support: float) -> DepthSearchResult:
    """The per-pixel search in torch: keyframe patch sums, the candidates (_candidate_loop), the measurement."""
    dtype, dev = mu.dtype, mu.device
    B, H, W = mu.shape
    n_samples, zero_mean = o.n_samples, o.zero_mean
    # keyframe patch sums on the interior (candidate independent) and the texture test
    kf = _box3(torch.stack([I_kf_aff, I_kf_aff * I_kf_aff, I_kf, I_kf * I_kf], dim=1))
    s_a, s_aa = kf[:, 0], kf[:, 1]
    raw_mean = kf[:, 2] / _N_PATCH
    raw_var = (kf[:, 3] / _N_PATCH - raw_mean * raw_mean).clamp_min(0.0)
    textured = _full(raw_var >= o.min_patch_std**2, False)
    tiny = torch.finfo(dtype).tiny
    if zero_mean:
        s_a9 = s_a / _N_PATCH
        inv_sd_a = (s_aa - s_a * s_a9).clamp_min(var_floor).rsqrt()
    else:
        inv_sd_a = s_aa.clamp_min(tiny).rsqrt()

    # rays in the current camera's grid coordinates: q(ρ) = P + ρ kt, P = M R K⁻¹ (u, v, 1), kt = M t
    Nrm = torch.from_numpy(_grid_normaliser(H, W)).to(dev, dtype)
    P, kt = geometry.projected_rays(T, Km, H, W, Nrm)

    lo, hi = search_range(mu, sigma, o.min_inv_depth, o.n_sigma)
    span = hi - lo
    best_int, idx, worst = _candidate_loop(I_kf_aff, inv_sd_a, s_a9 if zero_mean else None, I_f, lo, span, P, kt,
                                           n_samples, var_floor, full_support, o.require_full_range)
    any_valid_int = best_int > -1.0 - 1e-3
    all_valid = None
    if o.require_full_range:
        all_valid = _full(worst > -1.0 - 1e-3, False)
    frac = idx.to(dtype) / (n_samples - 1)
    best_rho = _interior(lo) + frac * _interior(span)

    best = _full(torch.where(any_valid_int, best_int, torch.full_like(best_int, -float("inf"))), -float("inf"))
    any_valid = torch.isfinite(best)
    has = any_valid & textured & (best >= o.ncc_threshold)
    if all_valid is not None:
        has &= all_valid
    tau2 = _tau2(mu, sigma, T, Km, o)
    rho_full = mu.clone()
    rho_full[:, 1:-1, 1:-1] = best_rho
    measurement = torch.where(has, rho_full, mu)
    best_ncc = torch.where(any_valid, best, torch.full_like(best, float("nan")))
    failed_match = any_valid & textured & (best < o.ncc_threshold)
    return DepthSearchResult(measurement, has, best_ncc, tau2, failed_match)
