"""Fused C kernels for the CPU hot loops, compiled on first use with the system C compiler and loaded by ctypes.

Eager torch on a CPU streams every intermediate image of the tracking and depth-search loops through memory (each
op is one pass); the kernels in ``kernels.c`` do the same arithmetic in one pass per pixel. They are optional: where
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
from pathlib import Path

import numpy as np
import torch

__all__ = ["available", "depth_search", "disabled", "level_data", "level_down", "lib", "status", "tau2",
           "threads", "track_level", "usable"]

_SOURCE = Path(__file__).with_name("kernels.c")
_FLAGS = ["-O3", "-march=native", "-fno-math-errno", "-fPIC", "-shared", "-pthread", "-std=c99"]
_lock = threading.Lock()
_lib = None
_status = "not loaded yet"
_tried = False
_disabled_depth = 0


def cache_dir() -> Path:
    """Where built kernels are kept: $FRONTEND_EVAL_CACHE, else $XDG_CACHE_HOME/frontend-eval, else ~/.cache/…"""
    root = os.environ.get("FRONTEND_EVAL_CACHE")
    if root:
        return Path(root) / "native"
    xdg = os.environ.get("XDG_CACHE_HOME")
    return Path(xdg or Path.home() / ".cache") / "frontend-eval" / "native"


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
    lib.fe_depth_search.argtypes = [c_int, c_int, c_int, c_int, p, p, p, p, p, p, p, p, c_int, c_double, c_double,
                                    c_int, p, p, p]
    lib.fe_tau2.restype = c_int
    lib.fe_tau2.argtypes = [c_int, c_int, c_int, p, p, p, p, c_double, c_double, c_double, p]
    lib.fe_level_data.restype = c_int
    lib.fe_level_data.argtypes = [c_int, c_int, c_int, p, p, p, p, p, p, p, p, p]
    lib.fe_level_down.restype = c_int
    lib.fe_level_down.argtypes = [c_int, c_int, c_int, p, p, p, p, p, p, p, p, p, p]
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


def depth_search(A, s_a9, inv_sd_a, I_f, lo, span, P, kt, n_samples: int, zero_mean: bool, var_floor: float,
                 full_support: float, min_pixels_per_thread: int = 32768):
    """The candidate loop of the per-pixel depth search in one fused pass (see kernels.c, fe_depth_search):
    A = a·I_kf + b, I_f, lo, span (B,H,W); s_a9, inv_sd_a (B,H−2,W−2); P (B,3,H,W), kt (B,3) float32 CPU tensors
    -> (best score, its candidate index int64, lowest score), each (B,H−2,W−2) tensors."""
    L = lib()
    B, H, W = A.shape
    ins = [_f32(t) for t in (A, s_a9, inv_sd_a, I_f, lo, span, P, kt.reshape(B, 3))]
    best = torch.empty(B, H - 2, W - 2, dtype=torch.float32)
    worst = torch.empty_like(best)
    best_k = torch.empty(B, H - 2, W - 2, dtype=torch.int32)
    n_threads = max(1, min(threads(), (B * H * W * n_samples // 8) // max(min_pixels_per_thread, 1)))
    rc = L.fe_depth_search(B, H, W, int(n_samples), *(_ptr(t) for t in ins), int(bool(zero_mean)), float(var_floor),
                      float(full_support), n_threads, _ptr(best), _ptr(worst), _ptr(best_k))
    if rc != 0:
        raise MemoryError("fe_depth_search: could not allocate its per-thread buffers")
    return best, best_k.long(), worst


def tau2(lo, hi, P, kt, tau_lambda_px: float, min_parallax_px: float, tau2_max: float):
    """τ² of one pixel of epipolar error (kernels.c, fe_tau2): lo, hi (B,H,W), P (B,3,H,W), kt (B,3) float32 CPU
    -> τ² (B,H,W)."""
    B, H, W = lo.shape
    ins = [_f32(t) for t in (lo, hi, P, kt.reshape(B, 3))]
    out = torch.empty(B, H, W)
    lib().fe_tau2(B, H, W, *(_ptr(t) for t in ins), float(tau_lambda_px) ** 2, float(min_parallax_px),
                  float(tau2_max), _ptr(out))
    return out


def level_data(I_f, mu, ok, W, cam: np.ndarray):
    """One pyramid level's alignment data (kernels.c, fe_level_data): I_f, μ, ok (0/1), W (B,H,W) float32 CPU,
    cam (B,5) (fx, s, cx, fy, cy) -> (X (B,3,N), I_stack (B,3,H,W), W·ok, ok refined by finite X), tensors."""
    B, H, Wd = I_f.shape
    ins = [_f32(t) for t in (I_f, mu, ok, W)]
    cam = np.ascontiguousarray(cam, dtype=np.float64)
    X = torch.empty(B, 3, H * Wd)
    stack = torch.empty(B, 3, H, Wd)
    W_out, ok_out = torch.empty(B, H, Wd), torch.empty(B, H, Wd)
    lib().fe_level_data(B, H, Wd, *(_ptr(t) for t in ins), _ptr(cam), _ptr(X), _ptr(stack), _ptr(W_out), _ptr(ok_out))
    return X, stack, W_out, ok_out


def level_down(I_f, I_kf, mu, W, ok):
    """The 2x2 child pyramid level (kernels.c, fe_level_down): (B,H,W) float32 CPU tensors -> the same five at
    (B,H//2,W//2): block means of I_f and I_kf, means of μ and W over the valid children, ok = any valid."""
    B, H, Wd = I_f.shape
    ins = [_f32(t) for t in (I_f, I_kf, mu, W, ok)]
    outs = [torch.empty(B, H // 2, Wd // 2) for _ in range(5)]
    lib().fe_level_down(B, H, Wd, *(_ptr(t) for t in ins), *(_ptr(t) for t in outs))
    return tuple(outs)


_TRIU = np.triu_indices(9)


def symmetric_9x9(upper: np.ndarray) -> np.ndarray:
    """(B,45) upper triangle (row-major, as the kernels write it) -> (B,9,9) symmetric."""
    B = upper.shape[0]
    A = np.zeros((B, 9, 9))
    A[:, _TRIU[0], _TRIU[1]] = upper
    A[:, _TRIU[1], _TRIU[0]] = upper
    return A
