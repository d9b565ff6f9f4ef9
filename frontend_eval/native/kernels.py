"""The Python side of each C kernel (kernels.h): tensors and arrays in, the kernel's parameter struct filled by
name, results out. Each wrapper names the kernel it calls; the kernels' comments in kernels.c name the torch
functions they mirror."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from .loader import ffi, lib, threads


def _api():
    """(ffi, lib) of the loaded kernels (the callers hold a native Backend: frontend.backend.Backend.kernels_apply)."""
    return ffi(), lib()


def _t(F, t: torch.Tensor, ctype: str = "float *"):
    """A C pointer to a contiguous tensor's data (the caller keeps the tensor alive through the call)."""
    return F.cast(ctype, t.data_ptr())


def _a(F, a: np.ndarray, ctype: str = "double[]"):
    """A C array over a contiguous numpy array's data (it keeps the array alive; ~7x cheaper than a.ctypes)."""
    return F.from_buffer(ctype, a)


def _f32(t: torch.Tensor) -> torch.Tensor:
    return t.contiguous() if t.dtype == torch.float32 else t.float().contiguous()


def _f64(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


def _n_threads(work: int, min_per_thread: int, *caps: int) -> int:
    """Threads for ``work`` units at least ``min_per_thread`` each, at most threads() and each of ``caps``."""
    return max(1, min(threads(), *caps, work // max(min_per_thread, 1)))


def track_level(X, I_kf, W, depth_ok, I_stack, cam: np.ndarray, T: np.ndarray, ab: np.ndarray, min_z: float,
                delta: float, want_normal: bool, active: np.ndarray | None = None,
                min_pixels_per_thread: int = 131072) -> np.ndarray:
    """One fused pass of the alignment at one level (fe_track_level): X (B,3,N), I_kf, W, depth_ok (B,H,W)
    float32 CPU tensors, I_stack (B,3,H,W) [I, fx ∂I/∂u, fy ∂I/∂v], cam (B,5) (fx, s, cx, fy, cy), T (B,4,4),
    ab (B,2) float64 numpy -> (B,50) float64: the upper triangle of Σ_V W/max(|r|,δ) j jᵀ (45 entries, zero unless
    want_normal), |V|, Σ_V W huber(r), Σ_V W |r|, |D| (pixels with depth_ok), Σ_{D∖V} W; rows of elements where
    ``active`` (B,) is False are 0 (not computed). Gives tracking the Gauss-Newton system at its estimate (the
    health signal), and the tests the row pass of fe_align to check against photometric.normal_equations."""
    F, L = _api()
    B, H, Wd = I_kf.shape
    X, I_kf, W, depth_ok, I_stack = (_f32(t) for t in (X, I_kf, W, depth_ok, I_stack))
    cam = _f64(cam)
    T12 = np.ascontiguousarray(np.asarray(T, dtype=np.float64)[:, :3, :4].reshape(B, 12))
    ab = _f64(ab)
    out = np.empty((B, 50), dtype=np.float64)
    act = None if active is None else np.ascontiguousarray(active, dtype=np.uint8)
    n_pix = B * H * Wd if act is None else int(act.sum()) * H * Wd
    prm = F.new("fe_track_params *", {"min_z": min_z, "delta": delta, "want_normal": bool(want_normal)})
    rc = L.fe_track_level(B, H, Wd, _t(F, X), _t(F, I_kf), _t(F, W), _t(F, depth_ok), _t(F, I_stack), _a(F, cam),
                          _a(F, T12), _a(F, ab), prm, F.NULL if act is None else _a(F, act, "unsigned char[]"),
                          _n_threads(n_pix, min_pixels_per_thread), _a(F, out))
    if rc != 0:
        raise MemoryError("fe_track_level: could not allocate its row buffer")
    return out


def align(levels, T0: np.ndarray, ab0: np.ndarray, active: np.ndarray, n_iter, n_multi: int, lm: bool,
          min_z: float, delta: float, w_affine: float, lambda0: float, step_tol: float, rel_cost_tol: float,
          by_depth: bool = True, check_levels: bool = True, min_pixels_per_thread: int = 8192):
    """The whole coarse-to-fine alignment in one call (fe_align): ``levels`` finest first, each a tuple
    (X (B,3,N), I_kf, W, depth_ok (B,H,W), I_stack (B,3,H,W) float32 CPU tensors, cam (B,5) float64 numpy);
    T0 (C,B,4,4), ab0 (C,B,2) float64 and active (C,B) bool numpy: C starts per element (aligned on the coarsest
    n_multi levels when C > 1, the cheapest going on); n_iter: maximum iterations per level, finest first;
    by_depth: eq. (5)'s data term normalised by |D| with the pixels that left V at huber(δ) (else by |V|);
    check_levels: each level below the coarsest starts from the start's pose where that is cheaper there.
    -> (T (B,4,4), ab (B,2), stats (B,4): cost, |V|, Σ W|r|/|V| at level 0 and the chosen start's cost there,
    iterations (B,) int64, chosen start (B,) int64, sums (B,50): track_level's sums at T at level 0 with the normal
    equations), numpy."""
    F, L_ = _api()
    C, B = T0.shape[:2]
    keep, lv_c = [], []  # keep: the tensors the level structs point into, alive until the call returns
    for lvl, lv in enumerate(levels):
        X, I_kf, W, ok, stack = (_f32(t) for t in lv[:5])
        keep += [X, I_kf, W, ok, stack]
        lv_c.append({"H": I_kf.shape[1], "W": I_kf.shape[2], "X": _t(F, X), "I_kf": _t(F, I_kf), "Wt": _t(F, W),
                     "depth_ok": _t(F, ok), "I_stack": _t(F, stack), "cam": _a(F, _f64(lv[5])),
                     "n_iter": int(n_iter[lvl])})
    levels_c = F.new("fe_align_level[]", lv_c)
    prm = F.new("fe_align_params *", {"min_z": min_z, "delta": delta, "w_affine": w_affine, "lambda0": lambda0,
                                      "step_tol": step_tol, "rel_cost_tol": rel_cost_tol, "n_multi": int(n_multi),
                                      "lm": bool(lm), "by_depth": bool(by_depth),
                                      "check_levels": bool(check_levels)})
    T0c, ab0c = _f64(T0), _f64(ab0)
    act = np.ascontiguousarray(active, dtype=np.uint8)
    T, ab, stats = np.empty((B, 4, 4)), np.empty((B, 2)), np.empty((B, 4))
    iters, sel = np.empty(B, dtype=np.int64), np.empty(B, dtype=np.int32)
    sums = np.empty((B, 50))
    n_pix = lv_c[0]["H"] * lv_c[0]["W"] * B
    rc = L_.fe_align(B, C, len(lv_c), levels_c, _a(F, T0c), _a(F, ab0c), _a(F, act, "unsigned char[]"), prm,
                     _n_threads(n_pix, min_pixels_per_thread, B), _a(F, T), _a(F, ab), _a(F, stats),
                     _a(F, iters, "int64_t[]"), _a(F, sel, "int[]"), _a(F, sums))
    if rc != 0:
        raise MemoryError("fe_align: could not allocate a row buffer")
    return T, ab, stats, iters, sel.astype(np.int64), sums


def depth_search(I_kf, I_f, mu, sigma, ab: np.ndarray, Mg: np.ndarray, ktg: np.ndarray, Mp: np.ndarray,
                 ktp: np.ndarray, n_samples: int, zero_mean: bool, require_full_range: bool, min_inv_depth: float,
                 n_sigma: float, ncc_threshold: float, min_patch_std: float, var_floor: float, full_support: float,
                 tau_lambda_px: float, min_parallax_px: float, tau2_max: float, min_pixels_per_thread: int = 32768):
    """The whole per-pixel depth search in one call (fe_depth_search): I_kf, I_f, μ, σ (B,H,W) float32 CPU
    tensors; ab (B,2) affine a, b; Mg, ktg: the rays q(ρ) = Mg (u, v, 1) + ρ ktg in the current camera's
    grid_sample coordinates, Mp, ktp the same in pixels ((B,3,3), (B,3) float64 numpy)
    -> (measurement, has (bool), best NCC, τ², failed_match (bool)), each (B,H,W)."""
    F, L = _api()
    B, H, W = mu.shape
    I_kf, I_f, mu, sigma = (_f32(t) for t in (I_kf, I_f, mu, sigma))
    ab, Mg, ktg, Mp, ktp = (_f64(m) for m in (ab, Mg, ktg, Mp, ktp))
    prm = F.new("fe_depth_search_params *", {
        "n_samples": int(n_samples), "zero_mean": bool(zero_mean), "require_full_range": bool(require_full_range),
        "min_inv_depth": min_inv_depth, "n_sigma": n_sigma, "ncc_threshold": ncc_threshold,
        "min_patch_var": min_patch_std**2, "var_floor": var_floor, "full_support": full_support,
        "tau2": {"tau_lambda2": tau_lambda_px**2, "min_parallax": min_parallax_px, "tau2_max": tau2_max}})
    meas, ncc, tau2_ = (torch.empty(B, H, W) for _ in range(3))
    has, failed = torch.empty(B, H, W, dtype=torch.uint8), torch.empty(B, H, W, dtype=torch.uint8)
    u8 = "unsigned char *"
    rc = L.fe_depth_search(B, H, W, _t(F, I_kf), _t(F, I_f), _t(F, mu), _t(F, sigma), _a(F, ab), _a(F, Mg),
                           _a(F, ktg), _a(F, Mp), _a(F, ktp), prm,
                           _n_threads(B * H * W * n_samples // 8, min_pixels_per_thread), _t(F, meas),
                           _t(F, has, u8), _t(F, ncc), _t(F, tau2_), _t(F, failed, u8))
    if rc != 0:
        raise MemoryError("fe_depth_search: could not allocate its buffers")
    return meas, has.bool(), ncc, tau2_, failed.bool()


def argmax_classes(probs) -> np.ndarray:
    """Labels of class scores (C,H,W) float32 CPU (C <= 256): the first class of highest score per pixel, uint8
    (H,W) numpy (fe_argmax_classes)."""
    F, L = _api()
    x = _f32(probs)
    C = x.shape[0]
    if C > 256:
        raise ValueError(f"argmax_classes: {C} classes do not fit uint8 labels")
    best = np.empty(x[0].numel(), dtype=np.float32)
    out = np.empty(tuple(x.shape[1:]), dtype=np.uint8)
    L.fe_argmax_classes(C, best.size, _t(F, x), _a(F, best, "float[]"), _a(F, out, "unsigned char[]"))
    return out


def posterior(mu, sigma2, alpha, beta, x, tau2, has, failed, z_range: float, penalty: bool, min_sigma2: float,
              min_ab: float, min_pixels_per_thread: int = 65536):
    """The masked Gaussian×Beta posterior update in one pass (fe_posterior): state, x, τ² (B,H,W) float32 CPU
    tensors, has and failed (or None) bool -> (μ', σ'², α', β') tensors (depth_filter.update_posterior)."""
    F, L = _api()
    ins = [_f32(t) for t in (mu, sigma2, alpha, beta, x, tau2)]
    masks = [None if m is None else m.to(torch.uint8).contiguous() for m in (has, failed)]
    outs = [torch.empty_like(ins[0]) for _ in range(4)]
    n = ins[0].numel()
    prm = F.new("fe_posterior_params *", {"z_range": z_range, "min_sigma2": min_sigma2, "min_ab": min_ab,
                                          "penalty": bool(penalty)})
    L.fe_posterior(n, *(_t(F, t) for t in ins), *(F.NULL if m is None else _t(F, m, "unsigned char *") for m in masks),
                   prm, _n_threads(n, min_pixels_per_thread), *(_t(F, t) for t in outs))
    return tuple(outs)


def tau2(lo, hi, P, kt, tau_lambda_px: float, min_parallax_px: float, tau2_max: float):
    """τ² of one pixel of epipolar error (fe_tau2): lo, hi (B,H,W), P (B,3,H,W), kt (B,3) float32 CPU
    -> τ² (B,H,W)."""
    F, L = _api()
    B, H, W = lo.shape
    lo, hi, P, kt = (_f32(t) for t in (lo, hi, P, kt.reshape(B, 3)))
    out = torch.empty(B, H, W)
    prm = F.new("fe_tau2_params *", {"tau_lambda2": float(tau_lambda_px) ** 2, "min_parallax": min_parallax_px,
                                     "tau2_max": tau2_max})
    L.fe_tau2(B, H, W, _t(F, lo), _t(F, hi), _t(F, P), _t(F, kt), prm, _t(F, out))
    return out


class PyramidLevel(NamedTuple):
    """One level of the alignment pyramid as the kernels use it (pyramid.Level holds the same, and more)."""

    I_f: torch.Tensor  # (B,H,W) current frame
    I_kf: torch.Tensor  # (B,H,W) keyframe
    X: torch.Tensor  # (B,3,N) keyframe points (0 where the depth is not usable)
    I_stack: torch.Tensor  # (B,3,H,W) [I_f, fx ∂I_f/∂u, fy ∂I_f/∂v]
    W: torch.Tensor  # (B,H,W) pixel weight, 0 where the depth is not usable
    ok: torch.Tensor  # (B,H,W) 1.0 where the depth is usable
    cam: np.ndarray  # (B,5) float64 (fx, s, cx, fy, cy)


def pyramid(I_f, I_kf, mu, W, cams: np.ndarray, min_pixels_per_thread: int = 16384):
    """Every level of the alignment pyramid in one call (fe_pyramid): I_f, I_kf, μ, W (B,H,W) float32 CPU tensors
    (μ and W as given: non-finite or non-positive μ is not usable, W is cleaned to finite >= 0), cams (L,B,5)
    float64 per level -> (levels (PyramidLevel, finest first), stats (B,3) float64 numpy: usable pixels at level 0,
    the lower median of their depth 1/μ (NaN where none), the std of I_f)."""
    F, lib_ = _api()
    B, H, Wd = I_f.shape
    L = cams.shape[0]
    I_f, I_kf, mu, W = (_f32(t) for t in (I_f, I_kf, mu, W))

    def take(n):  # per level: I_f, I_kf (levels > 0), μ, W, ok, X (3), I_stack (3), W_out, ok_out, each its own
        # block (below glibc's mmap threshold once runtime.keep_freed_memory_for_reuse ran, so reused, not faulted in)
        return torch.empty(B * n, dtype=torch.float32)

    levels, lv_c, scratch = [], [], []
    for lvl in range(L):
        h, w = H >> lvl, Wd >> lvl
        n = h * w
        If_l = I_f if lvl == 0 else take(n).view(B, h, w)
        Ikf_l = I_kf if lvl == 0 else take(n).view(B, h, w)
        mu_l, W_l, ok_l = (take(n).view(B, h, w) for _ in range(3))
        X = take(3 * n).view(B, 3, n)
        stack = take(3 * n).view(B, 3, h, w)
        W_out, ok_out = take(n).view(B, h, w), take(n).view(B, h, w)
        cam = _f64(cams[lvl])
        scratch += [mu_l, W_l, ok_l]  # alive until the call returns
        lv_c.append({"I_f": _t(F, If_l), "I_kf": _t(F, Ikf_l), "mu": _t(F, mu_l), "Wt": _t(F, W_l), "ok": _t(F, ok_l),
                     "X": _t(F, X), "I_stack": _t(F, stack), "Wt_out": _t(F, W_out), "ok_out": _t(F, ok_out),
                     "cam": _a(F, cam)})
        levels.append(PyramidLevel(If_l, Ikf_l, X, stack, W_out, ok_out, cam))
    levels_c = F.new("fe_pyramid_level[]", lv_c)
    stats = np.empty((B, 3))
    rc = lib_.fe_pyramid(B, H, Wd, L, levels_c, _t(F, mu), _t(F, W), _n_threads(B * H * Wd, min_pixels_per_thread, B),
                         _a(F, stats))
    if rc != 0:
        raise MemoryError("fe_pyramid: could not allocate a scratch buffer")
    return levels, stats


_TRIU = np.triu_indices(9)


def symmetric_9x9(upper: np.ndarray) -> np.ndarray:
    """(B,45) upper triangle (row-major, as the kernels write it: track_level's output) -> (B,9,9) symmetric."""
    B = upper.shape[0]
    A = np.zeros((B, 9, 9))
    A[:, _TRIU[0], _TRIU[1]] = upper
    A[:, _TRIU[1], _TRIU[0]] = upper
    return A


def sweep_grid(Ap, b, planes, H: int, W: int, min_pixels_per_thread: int = 65536):
    """The plane sweep's sampling grids of one neighbour (fe_sweep_grid, plane_sweep.warp_to_reference's): Ap (3,N)
    = A (u, v, 1) per reference pixel, b (3) = K t, planes (D) float32 CPU tensors -> (grid (D,H,W,2) in
    grid_sample's coordinates, (2, 2) off the image; inside (D,1,H,W) float32, 1 on the image)."""
    F, L = _api()
    Ap, b, planes = (_f32(t) for t in (Ap, b, planes))
    D = planes.numel()
    if tuple(Ap.shape) != (3, H * W) or b.numel() != 3:
        raise ValueError(f"sweep_grid: Ap must be (3, {H * W}) and b (3,) (got {tuple(Ap.shape)}, {tuple(b.shape)})")
    grid, inside = torch.empty(D, H, W, 2), torch.empty(D, 1, H, W)
    L.fe_sweep_grid(D, H, W, _t(F, Ap), _t(F, b), _t(F, planes), _n_threads(D * H * W, min_pixels_per_thread, D),
                    _t(F, grid), _t(F, inside))
    return grid, inside


def sweep_scores(ref, ref_mean, ref_var, warped, inside, count, window: int, eps: float, sums, counts,
                 min_pixels_per_thread: int = 32768) -> None:
    """Add one neighbour's plane-sweep scores in place (fe_sweep_scores, plane_sweep.sweep's loop body): ref,
    ref_mean, ref_var, count (H,W), warped, inside (D,1,H,W) float32 CPU tensors; sums, counts (D,H,W) contiguous
    float32 views, the ZNCC added where the whole window was inside and 1 added there."""
    F, L = _api()
    D, _, H, W = warped.shape
    ref, ref_mean, ref_var, warped, inside, count = (_f32(t) for t in (ref, ref_mean, ref_var, warped, inside, count))
    if not (sums.is_contiguous() and counts.is_contiguous() and sums.dtype == counts.dtype == torch.float32):
        raise ValueError("sweep_scores: sums and counts must be contiguous float32 tensors (they are added to)")
    if tuple(sums.shape) != (D, H, W) or tuple(counts.shape) != (D, H, W) or tuple(inside.shape) != (D, 1, H, W):
        raise ValueError(f"sweep_scores: warped is {tuple(warped.shape)}; inside must be (D, 1, H, W), sums and "
                         f"counts (D, H, W) (got {tuple(inside.shape)}, {tuple(sums.shape)}, {tuple(counts.shape)})")
    if any(tuple(t.shape) != (H, W) for t in (ref, ref_mean, ref_var, count)):
        raise ValueError(f"sweep_scores: ref, ref_mean, ref_var and count must be ({H}, {W})")
    rc = L.fe_sweep_scores(D, H, W, int(window), _t(F, ref), _t(F, ref_mean), _t(F, ref_var), _t(F, warped),
                           _t(F, inside), _t(F, count), float(eps), _n_threads(D * H * W, min_pixels_per_thread, D),
                           _t(F, sums), _t(F, counts))
    if rc != 0:
        raise MemoryError("fe_sweep_scores: could not allocate a scratch buffer")
