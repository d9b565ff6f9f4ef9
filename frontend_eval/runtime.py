"""Where tensors run: CPU by default, CUDA when asked and present."""

from __future__ import annotations

import os
from pathlib import Path

import torch

from .errors import ConfigError


def resolve_device(spec: str) -> torch.device:
    """torch.device for 'cpu', 'cuda' or 'cuda:N'; ConfigError when CUDA is asked for but absent."""
    try:
        dev = torch.device(spec)
    except RuntimeError:
        raise ConfigError(f"unknown device {spec!r} (use cpu or cuda)") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device {spec!r} asked for but no CUDA device is available (torch {torch.__version__})")
    if dev.type not in ("cpu", "cuda"):
        raise ConfigError(f"unsupported device {spec!r} (use cpu or cuda)")
    return dev


_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3
_MALLOC_TUNED = False


def keep_freed_memory_for_reuse(mmap_threshold: int = 32 << 20, trim_threshold: int = 1 << 30) -> bool:
    """Ask glibc's malloc to serve blocks up to ``mmap_threshold`` bytes (its maximum, 32 MiB) from the heap and to
    keep up to ``trim_threshold`` freed bytes instead of returning them to the kernel.

    Eager torch on the CPU allocates a fresh tensor for nearly every op; by default glibc maps each block above
    ~128 KiB-32 MiB anew and unmaps it on free, so ops on batches of images pay page faults on first touch.
    Measured on 2 cores: elementwise ops on (16, 128, 416) float32 tensors 10-20 % faster, single images unchanged
    (glibc's dynamic threshold already adapts to those). Process-wide and idempotent; a no-op (returns False) where
    the C library is not glibc. The CLI calls it; the library does not change the process on import."""
    global _MALLOC_TUNED
    if _MALLOC_TUNED:
        return True
    import ctypes
    import ctypes.util
    import sys

    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    ok = bool(mallopt(_M_MMAP_THRESHOLD, int(mmap_threshold)))
    ok &= bool(mallopt(_M_TRIM_THRESHOLD, int(trim_threshold)))
    ok &= bool(mallopt(_M_TOP_PAD, 64 << 20))
    _MALLOC_TUNED = ok
    return ok


def cache_root() -> Path:
    """The tool's cache folder (built kernels, rendered embedded sets): $FRONTEND_EVAL_CACHE, else
    $XDG_CACHE_HOME/frontend-eval, else ~/.cache/frontend-eval."""
    root = os.environ.get("FRONTEND_EVAL_CACHE")
    if root:
        return Path(root)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return Path(xdg or Path.home() / ".cache") / "frontend-eval"
