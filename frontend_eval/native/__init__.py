"""C kernels of the front-end's steps on the CPU, compiled on first use with the system C compiler, loaded by ctypes.

Eager torch on a CPU streams every intermediate image through memory (each op is one pass), and the alignment's
controller pays a host round trip per iteration; the kernels in ``kernels.c`` do the same arithmetic in one pass
per pixel, and run whole steps (the pyramid, the coarse-to-fine alignment, the depth search, the posterior update)
in one call per batch. They are optional: where
no C compiler is found, where the build fails, or with ``FRONTEND_EVAL_NATIVE=0`` in the environment, the front-end
runs its torch code (the reference, and the path on GPUs) and ``status()`` says why. tests/test_native.py checks
that both paths give the same numbers.

The shared library is built once per source version, compiler flags and machine into the user's cache directory
(``$FRONTEND_EVAL_CACHE`` or ``$XDG_CACHE_HOME/frontend-eval`` or ``~/.cache/frontend-eval``), written under a
temporary name and renamed, so concurrent first uses are safe; builds of older versions are then removed.
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import threading
from typing import NamedTuple
from pathlib import Path

import numpy as np
import torch

__all__ = ["align", "argmax_classes", "available", "depth_search", "disabled", "lib", "posterior", "pyramid", "status", "tau2", "threads",
           "track_level", "usable"]

_SOURCE = Path(__file__).with_name("kernels.c")
_FLAGS = ["-O3", "-march=native", "-fno-math-errno", "-fPIC", "-shared", "-pthread", "-std=c99"]
_lock = threading.Lock()
_lib = None
_status = "not loaded yet"
_tried = False
_disabled_depth = 0


def cache_dir() -> Path:
    """Where built kernels are kept: runtime.cache_root()/native ($FRONTEND_EVAL_CACHE, $XDG_CACHE_HOME, ~/.cache)."""
    from ..runtime import cache_root

    return cache_root() / "native"


def _compiler() -> str | None:
    cc = os.environ.get("CC")
    if cc and shutil.which(cc):
        return cc
    for name in ("cc", "gcc", "clang"):
        if shutil.which(name):
            return name
    return None


def _build(cc: str) -> Path:
    """Compile kernels.c (once per source, flags, compiler and machine) -> path of the shared library."""
    src = _SOURCE.read_bytes()
    key = hashlib.sha256(b"\0".join([src, " ".join(_FLAGS).encode(), cc.encode(), platform.node().encode(),
                                     platform.machine().encode(), sys.platform.encode()])).hexdigest()[:16]
    out_dir = cache_dir()
    target = out_dir / f"fe_kernels_{key}.so"
    if target.exists():
        return target
    out_dir.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=target.stem, suffix=".so.tmp", dir=out_dir)
    os.close(fd)
    try:
        proc = subprocess.run([cc, *_FLAGS, str(_SOURCE), "-o", tmp, "-lm"], capture_output=True, text=True,
                              timeout=120)
        if proc.returncode != 0:
            lines = proc.stderr.strip().splitlines()
            first = next((ln for ln in lines if "error" in ln), lines[0] if lines else f"exit status {proc.returncode}")
            raise RuntimeError(f"{cc} failed on {_SOURCE}: {first.strip()[:300]}")
        os.replace(tmp, target)
        for old in out_dir.glob("fe_kernels_*.so"):  # builds of other versions (a loaded one stays mapped)
            if old != target:
                with contextlib.suppress(OSError):
                    old.unlink()
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return target


def _declare(lib) -> None:
    c_int, c_double, p = ctypes.c_int, ctypes.c_double, ctypes.c_void_p
    lib.fe_depth_search.restype = c_int
    lib.fe_depth_search.argtypes = [c_int, c_int, c_int, c_int, p, p, p, p, p, p, p, p, p, c_int, c_int, p, c_int,
                                    p, p, p, p, p]
    lib.fe_tau2.restype = c_int
    lib.fe_tau2.argtypes = [c_int, c_int, c_int, p, p, p, p, c_double, c_double, c_double, p]
    lib.fe_align.restype = c_int
    lib.fe_align.argtypes = [c_int, c_int, c_int, c_int, c_int, p, p, p, p, p, p, p, p, c_int, p, p, p, p, p]
    lib.fe_argmax_classes.restype = c_int
    lib.fe_argmax_classes.argtypes = [c_int, ctypes.c_size_t, p, p, p]
    lib.fe_posterior.restype = c_int
    lib.fe_posterior.argtypes = [ctypes.c_size_t, p, p, p, p, p, p, p, p, c_double, c_int, c_double, c_double, c_int,
                                 p, p, p, p]
    lib.fe_pyramid.restype = c_int
    lib.fe_pyramid.argtypes = [c_int, c_int, c_int, c_int, p, p, p, p, c_int, p]
    lib.fe_track_level.restype = c_int
    lib.fe_track_level.argtypes = [c_int, c_int, c_int, p, p, p, p, p, p, p, p, c_double, c_double, c_int, p, c_int,
                                   p]


def _is_disabled() -> bool:
    """Switched off by disabled() or by FRONTEND_EVAL_NATIVE=0 (false, no, off)."""
    return bool(_disabled_depth) or os.environ.get("FRONTEND_EVAL_NATIVE", "1").strip().lower() in (
        "0", "false", "no", "off")


def lib():
    """The loaded kernels (ctypes.CDLL), or None when they are unavailable or disabled (see status())."""
    global _lib, _status, _tried
    if _is_disabled():
        return None
    if _tried:
        return _lib
    with _lock:
        if _tried:
            return _lib
        try:
            cc = _compiler()
            if cc is None:
                raise RuntimeError("no C compiler found (tried $CC, cc, gcc, clang)")
            _lib = ctypes.CDLL(str(_build(cc)))
            _declare(_lib)
            _status = f"loaded ({cc}, {' '.join(_FLAGS)})"
        except Exception as exc:  # any failure: fall back to the torch path, and say why
            _lib = None
            _status = f"unavailable: {exc}"
        _tried = True
    return _lib


def available() -> bool:
    """True when the kernels are built and enabled."""
    return lib() is not None


def status() -> str:
    """One line: loaded (with the compiler and flags), disabled, or why they are unavailable."""
    if _is_disabled():
        return "disabled"
    lib()
    return _status


@contextlib.contextmanager
def disabled():
    """Run the torch code paths inside this block (for comparisons and tests)."""
    global _disabled_depth
    _disabled_depth += 1
    try:
        yield
    finally:
        _disabled_depth -= 1


def threads() -> int:
    """Most threads a kernel uses: torch's intra-op thread count. Each call starts its threads anew (tens of µs in
    a VM), and torch's idle OpenMP workers keep spinning for a while after each op, so the kernels only split work
    of at least ``min_pixels_per_thread`` pixels per thread."""
    return max(1, torch.get_num_threads())


def usable(*tensors) -> bool:
    """The kernels apply: they are available and every tensor is a float32 CPU tensor."""
    if lib() is None:
        return False
    return all(t.device.type == "cpu" and t.dtype == torch.float32 for t in tensors)


def _ptr(x) -> int:
    return x.data_ptr() if torch.is_tensor(x) else x.ctypes.data


def _f32(t: torch.Tensor) -> torch.Tensor:
    return t.contiguous() if t.dtype == torch.float32 else t.float().contiguous()


def track_level(X, I_kf, W, depth_ok, I_stack, cam: np.ndarray, T: np.ndarray, ab: np.ndarray, min_z: float,
                delta: float, want_normal: bool, active: np.ndarray | None = None,
                min_pixels_per_thread: int = 131072) -> np.ndarray:
    """One fused pass of the alignment at one level (see kernels.c, fe_track_level): X (B,3,N), I_kf, W,
    depth_ok (B,H,W) float32 CPU tensors, I_stack (B,3,H,W) [I, fx ∂I/∂u, fy ∂I/∂v], cam (B,5) (fx, s, cx, fy, cy),
    T (B,4,4), ab (B,2) float64 numpy -> (B,48) float64: the upper triangle of Σ_V W/max(|r|,δ) j jᵀ (45 entries,
    zero unless want_normal), |V|, Σ_V W huber(r), Σ_V W |r|; rows of elements where ``active`` (B,) is False are 0
    (not computed)."""
    L = lib()
    B, H, Wd = I_kf.shape
    tensors = [_f32(t) for t in (X, I_kf, W, depth_ok, I_stack)]
    cam = np.ascontiguousarray(cam, dtype=np.float64)
    T12 = np.ascontiguousarray(np.asarray(T, dtype=np.float64)[:, :3, :4].reshape(B, 12))
    ab = np.ascontiguousarray(ab, dtype=np.float64)
    out = np.empty((B, 48), dtype=np.float64)
    act = None if active is None else np.ascontiguousarray(active, dtype=np.uint8)
    n_pix = B * H * Wd if act is None else int(act.sum()) * H * Wd
    n_threads = max(1, min(threads(), n_pix // max(min_pixels_per_thread, 1)))
    rc = L.fe_track_level(B, H, Wd, *(_ptr(t) for t in tensors), _ptr(cam), _ptr(T12), _ptr(ab), float(min_z),
                          float(delta), int(bool(want_normal)), None if act is None else _ptr(act), n_threads,
                          _ptr(out))
    if rc != 0:
        raise MemoryError("fe_track_level: could not allocate its row buffer")
    return out


def align(levels, T0: np.ndarray, ab0: np.ndarray, active: np.ndarray, n_iter, n_multi: int, lm: bool,
          min_z: float, delta: float, w_affine: float, lambda0: float, step_tol: float, rel_cost_tol: float,
          min_pixels_per_thread: int = 8192):
    """The whole coarse-to-fine alignment in one call (kernels.c, fe_align): ``levels`` finest first, each a tuple
    (X (B,3,N), I_kf, W, depth_ok (B,H,W), I_stack (B,3,H,W) float32 CPU tensors, cam (B,5) float64 numpy);
    T0 (C,B,4,4), ab0 (C,B,2) float64 and active (C,B) bool numpy: C starts per element (aligned on the coarsest
    n_multi levels when C > 1, the cheapest going on); n_iter: maximum iterations per level, finest first.
    -> (T (B,4,4), ab (B,2), stats (B,4): cost, |V|, Σ W|r|/|V| at level 0 and the chosen start's cost there,
    iterations (B,) int64, chosen start (B,) int64), numpy."""
    L_ = lib()
    C, B = T0.shape[:2]
    tensors = [[_f32(t) for t in lv[:5]] for lv in levels]
    dims = np.array([t[1].shape[1:] for t in tensors], dtype=np.int32)
    ptrs = np.array([[_ptr(t) for t in lv] for lv in tensors], dtype=np.uintp)
    cams = np.ascontiguousarray(np.stack([np.asarray(lv[5], dtype=np.float64) for lv in levels]))
    iters_lv = np.ascontiguousarray(n_iter, dtype=np.int32)
    T0c = np.ascontiguousarray(T0, dtype=np.float64)
    ab0c = np.ascontiguousarray(ab0, dtype=np.float64)
    act = np.ascontiguousarray(active, dtype=np.uint8)
    prm = np.array([min_z, delta, w_affine, lambda0, step_tol, rel_cost_tol], dtype=np.float64)
    T, ab, stats = np.empty((B, 4, 4)), np.empty((B, 2)), np.empty((B, 4))
    iters, sel = np.empty(B, dtype=np.int64), np.empty(B, dtype=np.int32)
    n_pix = int(dims[0].prod()) * B
    n_threads = max(1, min(threads(), B, n_pix // max(min_pixels_per_thread, 1)))
    rc = L_.fe_align(B, C, len(levels), int(n_multi), int(bool(lm)), _ptr(dims), _ptr(ptrs), _ptr(cams),
                     _ptr(iters_lv), _ptr(T0c), _ptr(ab0c), _ptr(act), _ptr(prm), n_threads, _ptr(T), _ptr(ab),
                     _ptr(stats), _ptr(iters), _ptr(sel))
    if rc != 0:
        raise MemoryError("fe_align: could not allocate a row buffer")
    return T, ab, stats, iters, sel.astype(np.int64)


def depth_search(I_kf, I_f, mu, sigma, ab: np.ndarray, Mg: np.ndarray, ktg: np.ndarray, Mp: np.ndarray,
                 ktp: np.ndarray, n_samples: int, zero_mean: bool, require_full_range: bool, min_inv_depth: float,
                 n_sigma: float, ncc_threshold: float, min_patch_std: float, var_floor: float, full_support: float,
                 tau_lambda_px: float, min_parallax_px: float, tau2_max: float, min_pixels_per_thread: int = 32768):
    """The whole per-pixel depth search in one call (kernels.c, fe_depth_search): I_kf, I_f, μ, σ (B,H,W) float32
    CPU tensors; ab (B,2) affine a, b; Mg, ktg: the rays q(ρ) = Mg (u, v, 1) + ρ ktg in the current camera's
    grid_sample coordinates, Mp, ktp the same in pixels ((B,3,3), (B,3) float64 numpy)
    -> (measurement, has (bool), best NCC, τ², failed_match (bool)), each (B,H,W)."""
    L = lib()
    B, H, W = mu.shape
    ins = [_f32(t) for t in (I_kf, I_f, mu, sigma)]
    mats = [np.ascontiguousarray(m, dtype=np.float64) for m in (ab, Mg, ktg, Mp, ktp)]
    prm = np.array([min_inv_depth, n_sigma, ncc_threshold, min_patch_std**2, var_floor, full_support,
                    tau_lambda_px**2, min_parallax_px, tau2_max], dtype=np.float64)
    meas, ncc, tau2 = (torch.empty(B, H, W) for _ in range(3))
    has, failed = torch.empty(B, H, W, dtype=torch.uint8), torch.empty(B, H, W, dtype=torch.uint8)
    n_threads = max(1, min(threads(), (B * H * W * n_samples // 8) // max(min_pixels_per_thread, 1)))
    rc = L.fe_depth_search(B, H, W, int(n_samples), *(_ptr(t) for t in ins), *(_ptr(m) for m in mats),
                           int(bool(zero_mean)), int(bool(require_full_range)), _ptr(prm), n_threads, _ptr(meas),
                           _ptr(has), _ptr(ncc), _ptr(tau2), _ptr(failed))
    if rc != 0:
        raise MemoryError("fe_depth_search: could not allocate its buffers")
    return meas, has.bool(), ncc, tau2, failed.bool()


def argmax_classes(probs) -> np.ndarray:
    """Labels of class scores (C,H,W) float32 CPU (C <= 256): the first class of highest score per pixel, uint8
    (H,W) numpy (kernels.c, fe_argmax_classes)."""
    x = _f32(probs)
    C = x.shape[0]
    if C > 256:
        raise ValueError(f"argmax_classes: {C} classes do not fit uint8 labels")
    best = np.empty(x[0].numel(), dtype=np.float32)
    out = np.empty(tuple(x.shape[1:]), dtype=np.uint8)
    lib().fe_argmax_classes(C, best.size, _ptr(x), _ptr(best), _ptr(out))
    return out


def posterior(mu, sigma2, alpha, beta, x, tau2, has, failed, z_range: float, penalty: bool, min_sigma2: float,
              min_ab: float, min_pixels_per_thread: int = 65536):
    """The masked Gaussian×Beta posterior update in one pass (kernels.c, fe_posterior): state, x, τ² (B,H,W)
    float32 CPU tensors, has and failed (or None) bool -> (μ', σ'², α', β') tensors (depth_filter.update_posterior)."""
    ins = [_f32(t) for t in (mu, sigma2, alpha, beta, x, tau2)]
    masks = [None if m is None else m.to(torch.uint8).contiguous() for m in (has, failed)]
    outs = [torch.empty_like(ins[0]) for _ in range(4)]
    n = ins[0].numel()
    n_threads = max(1, min(threads(), n // max(min_pixels_per_thread, 1)))
    lib().fe_posterior(n, *(_ptr(t) for t in ins), *(None if m is None else _ptr(m) for m in masks), float(z_range),
                       int(bool(penalty)), float(min_sigma2), float(min_ab), n_threads, *(_ptr(t) for t in outs))
    return tuple(outs)


def tau2(lo, hi, P, kt, tau_lambda_px: float, min_parallax_px: float, tau2_max: float):
    """τ² of one pixel of epipolar error (kernels.c, fe_tau2): lo, hi (B,H,W), P (B,3,H,W), kt (B,3) float32 CPU
    -> τ² (B,H,W)."""
    B, H, W = lo.shape
    ins = [_f32(t) for t in (lo, hi, P, kt.reshape(B, 3))]
    out = torch.empty(B, H, W)
    lib().fe_tau2(B, H, W, *(_ptr(t) for t in ins), float(tau_lambda_px) ** 2, float(min_parallax_px),
                  float(tau2_max), _ptr(out))
    return out


class PyramidLevel(NamedTuple):
    """One level of the alignment pyramid as the kernels use it (tracking._Level holds the same, and more)."""

    I_f: torch.Tensor  # (B,H,W) current frame
    I_kf: torch.Tensor  # (B,H,W) keyframe
    X: torch.Tensor  # (B,3,N) keyframe points (0 where the depth is not usable)
    I_stack: torch.Tensor  # (B,3,H,W) [I_f, fx ∂I_f/∂u, fy ∂I_f/∂v]
    W: torch.Tensor  # (B,H,W) pixel weight, 0 where the depth is not usable
    ok: torch.Tensor  # (B,H,W) 1.0 where the depth is usable
    cam: np.ndarray  # (B,5) float64 (fx, s, cx, fy, cy)


def pyramid(I_f, I_kf, mu, W, cams: np.ndarray, min_pixels_per_thread: int = 16384):
    """Every level of the alignment pyramid in one call (kernels.c, fe_pyramid): I_f, I_kf, μ, W (B,H,W) float32
    CPU tensors (μ and W as given: non-finite or non-positive μ is not usable, W is cleaned to finite >= 0),
    cams (L,B,5) float64 per level -> (levels (PyramidLevel, finest first), stats (B,3) float64 numpy: usable
    pixels at level 0, the lower median of their depth 1/μ (NaN where none), the std of I_f)."""
    B, H, Wd = I_f.shape
    L = cams.shape[0]
    I_f, I_kf, mu, W = (_f32(t) for t in (I_f, I_kf, mu, W))
    shapes = [(H >> lvl, Wd >> lvl) for lvl in range(L)]

    def take(n):  # per level: I_f, I_kf (levels > 0), μ, W, ok, X (3), I_stack (3), W_out, ok_out, each its own
        # block (below glibc's mmap threshold once runtime.keep_freed_memory_for_reuse ran, so reused, not faulted in)
        return torch.empty(B * n, dtype=torch.float32)

    levels, ptrs, scratch = [], [], []
    for lvl, (h, w) in enumerate(shapes):
        n = h * w
        If_l = I_f if lvl == 0 else take(n).view(B, h, w)
        Ikf_l = I_kf if lvl == 0 else take(n).view(B, h, w)
        mu_l, W_l, ok_l = (take(n).view(B, h, w) for _ in range(3))
        X = take(3 * n).view(B, 3, n)
        stack = take(3 * n).view(B, 3, h, w)
        W_out, ok_out = take(n).view(B, h, w), take(n).view(B, h, w)
        scratch += [mu_l, W_l, ok_l]  # alive until the call returns
        ptrs.append([_ptr(t) for t in (If_l, Ikf_l, mu_l, W_l, ok_l, X, stack, W_out, ok_out)])
        levels.append(PyramidLevel(If_l, Ikf_l, X, stack, W_out, ok_out, np.ascontiguousarray(cams[lvl])))
    ptrs = np.array(ptrs, dtype=np.uintp)
    cams = np.ascontiguousarray(cams, dtype=np.float64)
    stats = np.empty((B, 3))
    n_threads = max(1, min(threads(), B, B * H * Wd // max(min_pixels_per_thread, 1)))
    rc = lib().fe_pyramid(B, H, Wd, L, _ptr(ptrs), _ptr(cams), _ptr(mu), _ptr(W), n_threads, _ptr(stats))
    if rc != 0:
        raise MemoryError("fe_pyramid: could not allocate a scratch buffer")
    return levels, stats


_TRIU = np.triu_indices(9)


def symmetric_9x9(upper: np.ndarray) -> np.ndarray:
    """(B,45) upper triangle (row-major, as the kernels write it) -> (B,9,9) symmetric."""
    B = upper.shape[0]
    A = np.zeros((B, 9, 9))
    A[:, _TRIU[0], _TRIU[1]] = upper
    A[:, _TRIU[1], _TRIU[0]] = upper
    return A
