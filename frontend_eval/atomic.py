"""Atomic writes: a temporary file (or folder) with a unique name in the target's folder, then a rename, so a
reader (or a resumed run) never sees half a file, and two writers never share a temporary file."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO

from .errors import DataError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: Mode of the files written (what open() would give: 0o666 less the umask; mkstemp alone makes them 0o600).
FILE_MODE = 0o666 & ~_umask()


def atomic_write(path: str | Path, write: Callable[[IO[bytes]], None]) -> Path:
    """Call ``write(f)`` on a binary temporary file next to ``path``, then os.replace it onto ``path``: -> the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, FILE_MODE)
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; -> the path."""
    return atomic_write(path, lambda f: f.write(text.encode("utf-8")))


@contextlib.contextmanager
def atomic_folder(path: str | Path) -> Iterator[Path]:
    """``with atomic_folder(path) as tmp:`` fill the new folder ``tmp`` (next to ``path``); when the block ends
    without an error it is renamed onto ``path`` (a folder already there is removed first), else removed. Should
    another writer's folder land on ``path`` in between, that one is kept and ``tmp`` dropped."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        yield tmp
        if path.exists():
            shutil.rmtree(path, ignore_errors=True)
        try:
            os.replace(tmp, path)
        except OSError:
            if not path.is_dir():
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def nearest_existing(path: str | Path) -> Path:
    """``path`` itself, or its nearest parent that exists (a folder, or a file standing where a folder should)."""
    p = Path(os.path.abspath(path))
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def writable_folder(path: str | Path, what: str = "output folder", keep: bool = False) -> Path:
    """Check, before any work, that ``path`` can be created and written (a file made and removed in it): DataError
    naming it and what stops it (a parent that is a file, no permission, a read-only file system). Folders this
    made are removed again unless ``keep``."""
    p = Path(path)
    ancestor = nearest_existing(p)
    if ancestor.exists() and not ancestor.is_dir():
        raise DataError(p, f"cannot use as the {what}: {ancestor} is a file, not a folder")
    created = [d for d in (p, *p.parents) if not d.exists()]
    try:
        p.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=p, prefix=".write-check.", suffix=".tmp")
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise DataError(p, f"cannot write the {what} here ({exc.strerror or exc.__class__.__name__})") from None
    finally:
        if not keep:
            for d in created:  # deepest first
                try:
                    d.rmdir()
                except OSError:
                    break
    return p
