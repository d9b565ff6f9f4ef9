"""Whether the C kernels run: built and loaded once per process (build.py), switched off by disabled() or by
FRONTEND_EVAL_NATIVE=0, and why not (status())."""

from __future__ import annotations

import contextlib
import os
import threading

import torch

from . import build

_lock = threading.Lock()
_built: build.Built | None = None
_status = "not loaded yet"
_tried = False
_disabled_depth = 0


def _is_disabled() -> bool:
    """Switched off by disabled() or by FRONTEND_EVAL_NATIVE=0 (false, no, off)."""
    return bool(_disabled_depth) or os.environ.get("FRONTEND_EVAL_NATIVE", "1").strip().lower() in (
        "0", "false", "no", "off")


def _load() -> build.Built | None:
    global _built, _status, _tried
    if _tried:
        return _built
    with _lock:
        if _tried:
            return _built
        try:
            _built = build.build_and_load()
            _status = f"loaded ({_built.compiler}; {' '.join(_built.flags)}; {_built.path.name})"
        except Exception as exc:  # any failure: fall back to the torch path, and say why
            _built = None
            _status = f"unavailable: {exc}"
        _tried = True
    return _built


def lib():
    """The loaded kernels (cffi's lib: lib.fe_align(...), see kernels.h), or None when they are unavailable or
    disabled (see status())."""
    if _is_disabled():
        return None
    built = _load()
    return None if built is None else built.lib


def ffi():
    """The kernels' cffi FFI (ffi.new of their parameter structs, ffi.cast of pointers), or None as lib()."""
    if _is_disabled():
        return None
    built = _load()
    return None if built is None else built.ffi


def available() -> bool:
    """True when the kernels are built and enabled."""
    return lib() is not None


def status() -> str:
    """One line: loaded (the compiler and its version, the flags, the build), disabled, or why they are
    unavailable."""
    if _is_disabled():
        return "disabled"
    _load()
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

