"""C kernels of the front-end's steps on the CPU, compiled on first use with the system C compiler, called through
cffi.

Eager torch on a CPU streams every intermediate image through memory (each op is one pass), and the alignment's
controller pays a host round trip per iteration; the kernels in ``kernels.c`` do the same arithmetic in one pass
per pixel, and run whole steps (the pyramid, the coarse-to-fine alignment, the depth search, the posterior update)
in one call per batch; two more do the multiview prior's plane sweep (its sampling grids and its scores). They are
optional: where no C compiler, no Python headers or no cffi is found, where the build fails, or with
``FRONTEND_EVAL_NATIVE=0`` in the environment, the front-end and the sweep run their torch code (the reference, and
the path on GPUs) and ``status()`` says why. tests/native/test_kernels.py checks that both paths give
the same numbers.

One interface: ``kernels.h`` declares every kernel and its parameter struct once; ``kernels.c`` includes it, and
cffi (API mode) generates its wrapper from the same declarations and compiles it against the header, so a
definition that disagrees with a declaration does not compile (build.py). On the Python side cffi checks every
call's argument count and types, and each kernel's parameter struct is filled by field name (kernels.py; an
unknown name is an error).

Why compiled at first use, not when the package is installed: the wheel stays pure Python (one ``py3-none-any``
wheel for every platform, no build toolchain or per-platform wheels to publish), a user without a C compiler
still installs and runs (on the torch path), and per-CPU flags (``$FRONTEND_EVAL_NATIVE_FLAGS``, e.g.
``-march=native``) are chosen on the machine that runs. The cost: the first use on a host, and after each change of
the sources, flags, compiler or Python, compiles for a few seconds; the build is cached per host and CPU
(build.py: ``$FRONTEND_EVAL_CACHE`` or ``$XDG_CACHE_HOME/frontend-eval`` or ``~/.cache/frontend-eval``, under
``native/``).

Modules: build (compile, cache), loader (load once, switch off, status), kernels (the wrappers).
"""

from __future__ import annotations

from .kernels import (PyramidLevel, align, argmax_classes, depth_search, posterior, pyramid, sweep_grid, sweep_scores,
                      symmetric_9x9, tau2, track_level)
from .loader import available, disabled, lib, status, threads

__all__ = ["PyramidLevel", "align", "argmax_classes", "available", "depth_search", "disabled", "lib", "posterior",
           "pyramid", "status", "sweep_grid", "sweep_scores", "symmetric_9x9", "tau2", "threads", "track_level"]
