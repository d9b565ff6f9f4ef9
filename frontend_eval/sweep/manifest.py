"""Checksums of what a RUN folder holds, so that a truncated, emptied or edited file is never read as data.

- ``parts/<unit>.manifest.json``: written last (atomically) for each finished unit: the SHA-256, size and row count
  of the unit's rows, segmentation counts and trajectory files, and the checksums of the configuration and inputs
  the unit was computed from. A unit is done when its manifest exists and every file it lists verifies.
- ``manifest.json``: the run as a whole: its status (``running``, ``complete``, ``partial``: interrupted,
  ``failed``: stopped by an error), the units planned and done, the error, the command that resumes it, and the
  checksums of ``snippets.csv`` and ``segmentation.csv``.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import io
import json
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from ..atomic import atomic_write_text
from .layout import RunLayout

RUN_FORMAT = "frontend-eval/run"
PART_FORMAT = "frontend-eval/part"
VERSION = 1
STATUSES = ("running", "complete", "partial", "failed")


def sha256_bytes(data: bytes) -> str:
    """Hex SHA-256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def sha256_text(text: str) -> str:
    """Hex SHA-256 of ``text`` as UTF-8."""
    return sha256_bytes(text.encode("utf-8"))


def csv_rows(data: bytes) -> int:
    """Data rows of a CSV text (its header excluded; quoted newlines counted once), -1 when it does not parse."""
    if not data.strip():
        return -1
    try:
        return len(pd.read_csv(io.BytesIO(data), dtype=str, keep_default_na=False))
    except (ValueError, pd.errors.ParserError, UnicodeDecodeError):
        return -1


def file_entry(path: Path, rows: int | None = None) -> dict:
    """{sha256, bytes[, rows]} of a file as it is on disk now."""
    data = Path(path).read_bytes()
    out = {"sha256": sha256_bytes(data), "bytes": len(data)}
    if rows is not None:
        out["rows"] = int(rows)
    return out


def check_entry(path: Path, entry: dict) -> str:
    """'' when ``path`` matches its manifest entry, else what is wrong with it (missing, truncated, changed)."""
    path = Path(path)
    if not path.is_file():
        return "missing"
    data = path.read_bytes()
    if sha256_bytes(data) == entry.get("sha256") and len(data) == entry.get("bytes"):
        return ""
    if "rows" in entry:
        n = csv_rows(data)
        found = "unreadable" if n < 0 else f"{n} rows"
        return f"checksum differs from its manifest ({found}, {entry['rows']} recorded: truncated or edited)"
    return f"checksum differs from its manifest ({len(data)} bytes, {entry.get('bytes')} recorded)"


# ----------------------------------------------------------------------------------------------------------------
# Parts


def write_part_manifest(layout: RunLayout, key: str, files: dict[str, int | None], config_sha256: str,
                        inputs_sha256: str) -> Path:
    """The manifest of one finished unit: ``files`` maps paths relative to the run folder to their row counts (None
    for files that are not tables)."""
    doc = {"format": PART_FORMAT, "version": VERSION, "unit": key, "config_sha256": config_sha256,
           "inputs_sha256": inputs_sha256,
           "files": {rel: file_entry(layout.root / rel, rows) for rel, rows in files.items()}}
    return atomic_write_text(layout.part_manifest(key), json.dumps(doc, indent=1) + "\n")


def read_json(path: Path) -> tuple[dict | None, str]:
    """(document, '') of a JSON file, or (None, what is wrong)."""
    try:
        doc = json.loads(Path(path).read_text())
    except FileNotFoundError:
        return None, "missing"
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        return None, f"unreadable ({exc.__class__.__name__})"
    if not isinstance(doc, dict):
        return None, "not a JSON object"
    return doc, ""


@dataclass(frozen=True)
class PartCheck:
    """One unit's state on disk: ``done`` (its manifest and every file it lists verify), ``unfinished`` (no
    manifest: it never finished) or ``bad`` (a manifest that does not verify); ``problem`` says what is wrong."""

    key: str
    state: str
    problem: str = ""

    @property
    def ok(self) -> bool:
        return self.state == "done"


def check_part(layout: RunLayout, key: str) -> PartCheck:
    """Verify the unit ``key`` of a RUN folder against its manifest."""
    mpath, rows = layout.part_manifest(key), layout.relative(layout.part_rows(key))
    name = layout.relative(mpath)
    doc, err = read_json(mpath)
    if doc is None and err == "missing":
        if layout.part_rows(key).is_file():
            return PartCheck(key, "unfinished", f"{rows} has no manifest (the unit did not finish, or an older "
                                                "frontend-eval wrote it)")
        return PartCheck(key, "unfinished")
    if doc is None:
        return PartCheck(key, "bad", f"{name}: {err}")
    if doc.get("format") != PART_FORMAT or doc.get("unit") != key or not isinstance(doc.get("files"), dict):
        return PartCheck(key, "bad", f"{name}: not a manifest of this unit")
    if rows not in doc["files"]:
        return PartCheck(key, "bad", f"{name}: lists no rows file")
    for rel, entry in doc["files"].items():
        problem = check_entry(layout.root / rel, entry)
        if problem:
            return PartCheck(key, "bad", f"{rel}: {problem}")
    return PartCheck(key, "done")


def remove_part(layout: RunLayout, key: str) -> None:
    """Delete a unit's rows, segmentation counts and manifest (before it is computed again)."""
    for p in layout.part_files(key):
        p.unlink(missing_ok=True)


# ----------------------------------------------------------------------------------------------------------------
# The run


def now() -> str:
    return _dt.datetime.now().astimezone().isoformat(timespec="seconds")


def write_run_manifest(layout: RunLayout, *, status: str, units: list[str], done: int, config_sha256: str,
                       inputs_sha256: str, resume_command: str, error: str | None = None,
                       files: dict[str, int] | None = None) -> Path:
    """RUN/manifest.json (see the module docstring); ``files`` maps file names in RUN to their row counts."""
    if status not in STATUSES:
        raise ValueError(f"unknown run status {status!r}")
    doc = {"format": RUN_FORMAT, "version": VERSION, "status": status, "units_total": len(units),
           "units_done": int(done), "error": error, "resume_command": resume_command,
           "config_sha256": config_sha256, "inputs_sha256": inputs_sha256, "updated": now(),
           "files": {name: file_entry(layout.root / name, rows) for name, rows in (files or {}).items()},
           "units": list(units)}
    return atomic_write_text(layout.manifest, json.dumps(doc, indent=1) + "\n")


def read_run_manifest(layout: RunLayout) -> tuple[dict | None, str]:
    """(RUN/manifest.json, '') or (None, what is wrong: 'missing', unreadable, not a run manifest)."""
    doc, err = read_json(layout.manifest)
    if doc is not None and doc.get("format") != RUN_FORMAT:
        return None, "not a frontend-eval run manifest"
    return doc, err


def status_line(doc: dict) -> str:
    """'partial: N of M units ...' / 'failed: ...' for a run that is not complete; '' for a complete one."""
    status = doc.get("status")
    done, total = doc.get("units_done", "?"), doc.get("units_total", "?")
    if status == "complete":
        return ""
    if status == "failed":
        return f"failed: {done} of {total} units, stopped by: {doc.get('error') or 'an error'}"
    if status == "running":
        return f"partial: {done} of {total} units (the run did not finish: killed, or still running)"
    return f"partial: {done} of {total} units (interrupted)"
