"""Compile the C kernels and their cffi wrapper into the cache, once per host/CPU, build configuration and source.

The interface is ``kernels.h``: its declarations between the ``cdef`` marker comments go to ``ffi.cdef``, and the
wrapper that cffi generates in API mode ``#include``s the same header, as ``kernels.c`` does, so one compiler run
checks the definitions, the declarations and the wrapper's calls against each other (a mismatch is a compile
error, never a wrong call). cffi only writes the wrapper's C source (``ffi.emit_c_code``); the compiler is run here
with exactly the flags below (``ffi.compile`` would take Python's own build flags and need setuptools at run time).

Flags: a portable baseline, :data:`BASE_FLAGS` (no ``-march=native``: the build runs on any CPU of the
architecture; on x86-64 with glibc the hot loops carry an AVX2 clone chosen at load time, see kernels.c); per-CPU
flags are opt-in through ``$FRONTEND_EVAL_NATIVE_FLAGS`` (e.g. ``-march=native``), appended and part of the cache
key. ``-ffp-contract=off`` (GCC's default under ``-std=c99``, not clang's) keeps multiply-adds unfused, so the
numbers do not depend on the instruction set the clones or the flags select.

Cache: ``fe_kernels_<config>_<sources><EXT_SUFFIX>`` in :func:`cache_dir`, where ``config`` hashes the host
(name, machine, CPU model), the Python ABI, the compiler and its version, and the flags, and ``sources`` hashes
kernels.c, kernels.h and the cffi version. A build is compiled in a private temporary folder and renamed into place
(os.replace), so concurrent first uses are safe; then the other builds with the same ``config`` (older sources) are
removed, and nothing else: builds of other hosts, CPUs, Pythons or flags sharing the folder stay.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.machinery
import importlib.util
import os
import platform
import shlex
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path
from typing import NamedTuple

SOURCE_DIR = Path(__file__).resolve().parent  # kernels.c and kernels.h
BASE_FLAGS = ("-O3", "-fno-math-errno", "-ffp-contract=off", "-fPIC", "-shared", "-pthread", "-std=c99")
FLAGS_ENV = "FRONTEND_EVAL_NATIVE_FLAGS"
PREFIX = "fe_kernels_"
_CDEF_BEGIN, _CDEF_END = "/* cdef: begin */", "/* cdef: end */"


class BuildError(RuntimeError):
    """Why the kernels could not be built or loaded (status() shows the message)."""


class Built(NamedTuple):
    """A loaded build: cffi's ffi and lib of the module, the shared object, and how it was compiled."""

    ffi: object
    lib: object
    path: Path
    compiler: str  # the command and its version line
    flags: tuple[str, ...]


def cache_dir() -> Path:
    """Where builds are kept: runtime.cache_root()/native ($FRONTEND_EVAL_CACHE, $XDG_CACHE_HOME, ~/.cache)."""
    from ..runtime import cache_root

    return cache_root() / "native"


def find_compiler() -> list[str] | None:
    """The C compiler command: $CC (it may carry arguments, e.g. "ccache gcc") if found, else cc, gcc or clang."""
    cc = shlex.split(os.environ.get("CC", ""))
    if cc and shutil.which(cc[0]):
        return cc
    for name in ("cc", "gcc", "clang"):
        if shutil.which(name):
            return [name]
    return None


def flags() -> tuple[str, ...]:
    """BASE_FLAGS, then the per-CPU flags of $FRONTEND_EVAL_NATIVE_FLAGS (shell-split)."""
    extra = tuple(shlex.split(os.environ.get(FLAGS_ENV, "")))
    mac = ("-undefined", "dynamic_lookup") if sys.platform == "darwin" else ()  # Python's symbols come at load
    return BASE_FLAGS + mac + extra


def compiler_version(cc: list[str]) -> str:
    """The first line of ``cc --version``."""
    try:
        proc = subprocess.run([*cc, "--version"], capture_output=True, text=True, timeout=30, check=False)
    except (OSError, subprocess.SubprocessError) as exc:
        raise BuildError(f"C compiler {shlex.join(cc)} does not run: {exc}") from None
    lines = (proc.stdout or proc.stderr).strip().splitlines()
    if proc.returncode != 0 or not lines:
        raise BuildError(f"C compiler {shlex.join(cc)} does not run (--version: exit status {proc.returncode})")
    return lines[0].strip()


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (else its feature list, as on ARM), else platform.processor()."""
    found = {}
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text(errors="replace").splitlines():
            key, _, value = line.partition(":")
            found.setdefault(key.strip(), value.strip())
    for key in ("model name", "cpu model", "uarch", "Features", "flags", "isa"):
        if found.get(key):
            return found[key]
    return platform.processor()


def _digest(*parts: str | bytes) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(p if isinstance(p, bytes) else p.encode())
        h.update(b"\0")
    return h.hexdigest()[:16]


def config_key(compiler: str, build_flags: tuple[str, ...]) -> str:
    """Hash of what a build is valid for: host name, machine, CPU model, Python ABI, compiler (with its version),
    flags."""
    return _digest(platform.node(), platform.machine(), cpu_model(), sys.platform, _abi_tag(), compiler,
                   " ".join(build_flags))


def sources_key(source_dir: Path) -> str:
    """Hash of what a build is made from: kernels.c, kernels.h and the cffi version (it writes the wrapper)."""
    import cffi

    return _digest((source_dir / "kernels.c").read_bytes(), (source_dir / "kernels.h").read_bytes(),
                   cffi.__version__)


def _abi_tag() -> str:
    return sysconfig.get_config_var("EXT_SUFFIX") or sys.implementation.cache_tag or ""


def cdef_text(header: str) -> str:
    """The part of kernels.h that cffi parses: between the ``cdef: begin`` and ``cdef: end`` marker comments."""
    try:
        body = header.split(_CDEF_BEGIN, 1)[1].split(_CDEF_END, 1)[0]
    except IndexError:
        raise BuildError(f"kernels.h lacks the {_CDEF_BEGIN!r} ... {_CDEF_END!r} markers") from None
    return body


def _python_includes() -> list[str]:
    paths = sysconfig.get_paths()
    dirs = list(dict.fromkeys(p for p in (paths.get("include"), paths.get("platinclude")) if p))
    if not any(Path(d, "Python.h").is_file() for d in dirs):
        raise BuildError(f"no Python headers (Python.h not in {', '.join(dirs) or 'sysconfig include paths'}; "
                         f"install the Python development package)")
    return dirs


def _first_error(stderr: str, returncode: int) -> str:
    lines = [ln.strip() for ln in stderr.strip().splitlines()]
    return next((ln for ln in lines if "error" in ln), lines[0] if lines else f"exit status {returncode}")[:400]


def _compile(cc: list[str], build_flags: tuple[str, ...], source_dir: Path, name: str, target: Path) -> None:
    """Generate the wrapper of module ``name`` and compile it with kernels.c into ``target`` (via a temporary
    folder next to it and os.replace)."""
    import cffi

    header = (source_dir / "kernels.h").read_text()
    ffi = cffi.FFI()
    try:
        ffi.cdef(cdef_text(header))
    except cffi.CDefError as exc:
        raise BuildError(f"cffi cannot parse kernels.h: {exc}") from None
    ffi.set_source(name, '#include "kernels.h"', compiler_verbose=False)  # (emit_c_code would print otherwise)
    includes = _python_includes()
    target.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{name}-", dir=target.parent))
    try:
        wrapper = work / f"{name}.c"
        ffi.emit_c_code(str(wrapper))
        tmp = work / target.name
        cmd = [*cc, *build_flags, *(f"-I{d}" for d in includes), f"-I{source_dir}", str(wrapper),
               str(source_dir / "kernels.c"), "-o", str(tmp), "-lm"]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
        except (OSError, subprocess.SubprocessError) as exc:
            raise BuildError(f"{shlex.join(cc)} could not run: {exc}") from None
        if proc.returncode != 0:
            raise BuildError(f"{shlex.join(cc)} failed: {_first_error(proc.stderr, proc.returncode)}")
        os.replace(tmp, target)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def remove_stale(target: Path, config: str) -> list[Path]:
    """Remove the builds of the same ``config`` but other sources (a loaded one stays mapped): -> those removed.
    Builds of other configurations (hosts, CPUs, Pythons, compilers, flags) are kept."""
    removed = []
    for old in target.parent.glob(f"{PREFIX}{config}_*"):
        if old != target and old.is_file():
            with contextlib.suppress(OSError):
                old.unlink()
                removed.append(old)
    return removed


def _load(name: str, path: Path):
    loader = importlib.machinery.ExtensionFileLoader(name, str(path))
    spec = importlib.util.spec_from_file_location(name, path, loader=loader)
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    return module


class Plan(NamedTuple):
    """What a build is: the compiler command and its version line, the flags, the configuration key, the module's
    name and the shared object's path in the cache."""

    cc: list[str]
    compiler: str
    flags: tuple[str, ...]
    config: str
    name: str
    path: Path


def plan(source_dir: Path | None = None) -> Plan:
    """The build the kernels need on this host, from ``source_dir`` (default SOURCE_DIR); BuildError where cffi
    or a C compiler is missing."""
    source_dir = SOURCE_DIR if source_dir is None else Path(source_dir)
    try:
        import cffi  # noqa: F401  (the wrapper's generator, and its runtime _cffi_backend)
    except ImportError:
        raise BuildError("cffi is not installed (pip install 'cffi>=1.15')") from None
    cc = find_compiler()
    if cc is None:
        raise BuildError("no C compiler found (tried $CC, cc, gcc, clang)")
    compiler = f"{shlex.join(cc)}: {compiler_version(cc)}"
    build_flags = flags()
    config = config_key(compiler, build_flags)
    name = f"{PREFIX}{config}_{sources_key(source_dir)}"
    return Plan(cc, compiler, build_flags, config, name, cache_dir() / f"{name}{_abi_tag() or '.so'}")


def build_and_load(source_dir: Path | None = None) -> Built:
    """The kernels of :func:`plan`, compiled on first use (then the stale builds of the same configuration removed)
    and loaded; BuildError (or the loader's ImportError/OSError) says why not."""
    source_dir = SOURCE_DIR if source_dir is None else Path(source_dir)
    p = plan(source_dir)
    if not p.path.exists():
        _compile(p.cc, p.flags, source_dir, p.name, p.path)
        remove_stale(p.path, p.config)
    module = _load(p.name, p.path)
    return Built(module.ffi, module.lib, p.path, p.compiler, p.flags)
