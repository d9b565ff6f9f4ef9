"""The RUN folder of a sweep, written as the work finishes so that a killed run loses at most the batches in
flight and ``--resume`` computes only what is missing, from the same configuration and the same inputs.

What is written, in order (``layout`` names every path): config.yaml, inputs.json and versions.json when the run
opens; per finished unit its trajectories, segmentation counts and rows under parts/, then its manifest (written
last: checksums and row counts of those files and of the configuration and inputs; its presence and a match of
every checksum = the unit is done, see ``manifest``); at the end snippets.csv (+ .parquet with pyarrow) and
segmentation.csv, all verified parts merged in a fixed order, and manifest.json with the run's status (running /
complete / partial / failed), the units planned and done, the checksums of the merged tables and the command that
resumes it. RUN/.lock is held meanwhile (see ``lock``).
"""

from __future__ import annotations

import json
import logging
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from ..atomic import atomic_write, atomic_write_text
from ..errors import ConfigError, DataError
from ..reporting.tables import read_segmentation, read_snippets
from ..trajectory_io import write_tum_trajectory
from . import manifest as M
from .fingerprint import describe_changes, fingerprint_sha256
from .layout import GROUND_TRUTH, RunLayout, method_label
from .metrics import COLUMNS, SEG_COLUMNS
from .plan import Unit

log = logging.getLogger(__name__)

SORT = ["protocol", "dataset", "sequence", "method", "setting", "start"]
SEG_SORT = ["protocol", "sequence", "method", "setting", "start", "labels", "cls"]


def frame_csv(df: pd.DataFrame) -> str:
    """CSV text with floats at full precision (they read back bit-identical)."""
    return df.to_csv(index=False, float_format=None)


class RunStore:
    """One RUN folder being written by a sweep (see the module docstring).

    Opening it checks that a folder already holding a run is only continued with ``resume``, and then only with the
    same configuration (``config.yaml``, and the checksum every part and the run manifest carry, so deleting
    config.yaml does not help) and the same inputs (``inputs.json``'s fingerprint); parts that fail their check are
    removed, named in the log, and computed again.
    """

    def __init__(self, out: str | Path, config_text: str, versions: dict, resume: bool, units: list[Unit],
                 inputs: dict, resume_command: str = ""):
        self.layout = RunLayout(out)
        self.out = self.layout.root
        self.config_sha256 = M.sha256_text(config_text)
        self.inputs = inputs
        self.inputs_sha256 = fingerprint_sha256(inputs)
        self.keys = [u.key for u in units]
        self.resume_command = resume_command
        lay = self.layout
        on_disk = lay.part_keys()
        holds_run = bool(on_disk) or lay.snippets.is_file() or lay.manifest.is_file()
        if holds_run and not resume:
            raise ConfigError(f"{self.out} already holds a run: add --resume to finish it, or choose another --out")
        if resume:
            self._check_same_run(config_text, on_disk)
        lay.parts.mkdir(parents=True, exist_ok=True)
        atomic_write_text(lay.config, config_text)
        atomic_write_text(lay.inputs, json.dumps(inputs, indent=1, sort_keys=True) + "\n")
        atomic_write_text(lay.versions, json.dumps(versions, indent=2) + "\n")
        self.done_keys: set[str] = set()
        planned = set(self.keys)
        for key in on_disk:
            check = M.check_part(lay, key)
            if check.ok and key in planned:
                self.done_keys.add(key)
            elif key in planned:
                if check.problem:
                    log.info("%s: computing unit %s again", check.problem, key)
                M.remove_part(lay, key)
        self.write_manifest("running")

    def _check_same_run(self, config_text: str, on_disk: list[str]) -> None:
        """ConfigError when the folder's run was made with another configuration or from other inputs."""
        lay = self.layout
        if lay.config.is_file() and lay.config.read_text() != config_text:
            raise ConfigError(f"{lay.config}: the run was made with another configuration or other options than "
                              "now (compare the file): resume it with the same command, or choose another --out")
        recorded = []
        doc, _ = M.read_run_manifest(lay)
        if doc is not None:
            recorded.append((lay.manifest, doc))
        for key in on_disk:
            part, _ = M.read_json(lay.part_manifest(key))
            if part is not None:
                recorded.append((lay.part_manifest(key), part))
        for path, d in recorded:
            if d.get("config_sha256") not in (None, self.config_sha256):
                raise ConfigError(f"{path}: made with another configuration or other options than now (its "
                                  "checksum differs): resume with the command that started the run, or choose "
                                  "another --out")
        old_inputs, _ = M.read_json(lay.inputs)
        if old_inputs is not None and fingerprint_sha256(old_inputs) != self.inputs_sha256:
            changes = describe_changes(old_inputs, self.inputs)
            raise ConfigError(f"{lay.inputs}: the inputs changed since the run started ("
                              f"{'; '.join(changes) or 'fingerprint differs'}): its results would mix two data sets; "
                              "choose another --out, or delete the folder to start over")
        for path, d in recorded:
            if d.get("inputs_sha256") not in (None, self.inputs_sha256):
                raise ConfigError(f"{path}: computed from other inputs than now (their fingerprint differs): "
                                  "choose another --out, or delete the folder to start over")

    def done(self, unit: Unit) -> bool:
        return unit.key in self.done_keys

    def save(self, result) -> None:
        """A remote task's files, trajectories, segmentation counts, the rows, then the manifest (the marker that it
        is done)."""
        u, lay = result.unit, self.layout
        files: dict[str, int | None] = {}
        for rel, content in sorted(result.files.items()):  # a remote task's whole-sequence outputs
            atomic_write(lay.root / rel, lambda f, c=content: f.write(c))
        for start, (ts, est, gt) in result.trajectories.items():
            for label, poses in ((method_label(u.method, u.setting), est), (GROUND_TRUTH, gt)):
                if poses is None:
                    continue
                path = lay.trajectory(u.protocol, u.dataset, u.sequence, label, start)
                _write_tum(path, ts, poses)
                files[lay.relative(path)] = None
        if result.figure is not None:
            maps = {k: np.asarray(v) for k, v in result.figure.items()}
            atomic_write(lay.outlier_mask_maps, lambda f: np.savez_compressed(f, **maps))
        if result.seg_rows:
            seg = atomic_write_text(lay.part_segmentation(u.key),
                                    frame_csv(pd.DataFrame(result.seg_rows, columns=list(SEG_COLUMNS))))
            files[lay.relative(seg)] = len(result.seg_rows)
        rows = atomic_write_text(lay.part_rows(u.key), frame_csv(pd.DataFrame(result.rows, columns=list(COLUMNS))))
        files[lay.relative(rows)] = len(result.rows)
        M.write_part_manifest(lay, u.key, files, self.config_sha256, self.inputs_sha256)
        self.done_keys.add(u.key)

    def write_manifest(self, status: str, error: str | None = None, files: dict[str, int] | None = None) -> None:
        """RUN/manifest.json with this run's status."""
        M.write_run_manifest(self.layout, status=status, units=self.keys, done=len(self.done_keys),
                             config_sha256=self.config_sha256, inputs_sha256=self.inputs_sha256,
                             resume_command=self.resume_command, error=error, files=files)

    def merge(self, status: str = "complete", error: str | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
        """The verified parts -> (snippets, segmentation), sorted, written to snippets.csv / segmentation.csv, and
        the run manifest with ``status`` (``complete`` only when every planned unit is done) and their checksums."""
        if status == "complete" and len(self.done_keys) < len(self.keys):
            status = "partial"
        snip, seg = read_parts(self.layout, [k for k in self.keys if k in self.done_keys])
        files = write_merged(self.layout, snip, seg)
        self.write_manifest(status, error, files)
        return snip, seg


def write_merged(layout: RunLayout, snip: pd.DataFrame, seg: pd.DataFrame) -> dict[str, int]:
    """snippets.csv, segmentation.csv (and snippets.parquet with pyarrow): -> {file name: rows} for the manifest."""
    atomic_write_text(layout.snippets, frame_csv(snip))
    atomic_write_text(layout.segmentation, frame_csv(seg[[c for c in SEG_COLUMNS if c in seg]]))
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        pass
    else:
        atomic_write(layout.snippets_parquet, lambda f: snip.to_parquet(f, index=False))
    return {layout.relative(layout.snippets): len(snip), layout.relative(layout.segmentation): len(seg)}


def _write_tum(path: Path, ts: np.ndarray, poses: np.ndarray) -> None:
    """A TUM trajectory of the finite poses (written atomically)."""
    ok = np.isfinite(poses.reshape(len(poses), -1)).all(1)
    write_tum_trajectory(path, np.asarray(ts)[ok], poses[ok])


def read_parts(layout: RunLayout, keys: list[str]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The rows of the given units' parts, in a fixed order."""
    snip = [read_snippets(layout.part_rows(k)) for k in keys]
    seg = [read_segmentation(layout.part_segmentation(k)) for k in keys if layout.part_segmentation(k).is_file()]
    snip_df = pd.concat(snip, ignore_index=True) if snip else pd.DataFrame(columns=list(COLUMNS))
    snip_df = snip_df.sort_values(SORT, kind="mergesort").reset_index(drop=True)
    seg_df = pd.concat(seg, ignore_index=True) if seg else pd.DataFrame(columns=list(SEG_COLUMNS))
    seg_df = seg_df.sort_values(SEG_SORT, kind="mergesort").reset_index(drop=True)
    return snip_df, seg_df


def _read_merged(layout: RunLayout) -> tuple[pd.DataFrame, pd.DataFrame]:
    p, seg_p = layout.snippets, layout.segmentation
    has_seg = seg_p.is_file() and seg_p.stat().st_size > 0
    try:
        return (read_snippets(p),
                read_segmentation(seg_p) if has_seg else pd.DataFrame(columns=list(SEG_COLUMNS)))
    except (ValueError, pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise DataError(p, f"cannot read as a run's table ({exc.__class__.__name__})") from None


def _rebuilt_status(old: str | None, done: int, total: int, holding_lock: bool) -> str:
    """A run's status once its rows are rebuilt from ``done`` of ``total`` verified parts: complete when all are
    there; failed stays failed; 'running' stays so unless we hold the lock (then its process is gone: partial)."""
    if done == total:
        return "complete"
    if old == "failed" or (old == "running" and not holding_lock):
        return old
    return "partial"


def load_run(run: str | Path, write: bool = False) -> tuple[pd.DataFrame, pd.DataFrame, str]:
    """(snippets, segmentation, status note) of a RUN folder, verified against its manifests.

    With parts (a run folder as ``run`` leaves it): every part is checked (DataError naming those that fail, and
    the command that recomputes them), and where snippets.csv / segmentation.csv do not match the manifest they
    are rebuilt from the parts (saying so in the log; written back with ``write``). Without parts (a copied results
    folder): snippets.csv and segmentation.csv must match the manifest (DataError naming the file otherwise). The
    note is '' for a complete run, else 'partial: N of M units ...' or 'failed: ...'. A folder without manifest.json
    (written by an older frontend-eval) is read as it is, with a warning that it cannot be verified.
    """
    lay = RunLayout(run)
    doc, err = M.read_run_manifest(lay)
    if doc is None:
        if not lay.snippets.is_file():
            raise ConfigError(f"{lay.snippets}: not found (is {lay.root} a folder written by frontend-eval run?)")
        if err != "missing":
            raise DataError(lay.manifest, err)
        warnings.warn(f"{lay.manifest} not found (an older frontend-eval wrote this run?): its files "
                      "cannot be verified", UserWarning, stacklevel=2)
        return (*_read_merged(lay), "")
    keys = list(doc.get("units", []))
    on_disk = set(lay.part_keys())
    merged = (lay.relative(lay.snippets), lay.relative(lay.segmentation))
    if on_disk:
        checks = [M.check_part(lay, k) for k in keys if k in on_disk]
        bad = [c for c in checks if c.state == "bad"]
        if bad:
            names = "; ".join(c.problem for c in bad[:3]) + (f"; and {len(bad) - 3} more" if len(bad) > 3 else "")
            fix = doc.get("resume_command") or "the run's command with --resume"
            raise DataError(lay.parts, f"{len(bad)} of {len(checks)} finished units fail their check ({names}): "
                                       f"`{fix}` computes them again")
        done = [c.key for c in checks if c.ok]
        files = doc.get("files", {})
        stale = [name for name in merged if name not in files or M.check_entry(lay.root / name, files[name])]
        if stale or doc.get("units_done") != len(done):
            snip, seg = read_parts(lay, done)
            log.info("%s: %s did not match the verified parts: rebuilt from %s parts",
                     lay.root, ", ".join(stale) or "the merged tables", len(done))
            status = _rebuilt_status(doc.get("status"), len(done), len(keys), holding_lock=write)
            if write:
                written = write_merged(lay, snip, seg)
                M.write_run_manifest(lay, status=status, units=keys, done=len(done),
                                     config_sha256=doc.get("config_sha256", ""),
                                     inputs_sha256=doc.get("inputs_sha256", ""),
                                     resume_command=doc.get("resume_command", ""), error=doc.get("error"),
                                     files=written)
            doc = {**doc, "units_done": len(done), "status": status}
            return snip, seg, M.status_line(doc)
    else:
        for name, entry in doc.get("files", {}).items():
            problem = M.check_entry(lay.root / name, entry)
            if problem:
                raise DataError(lay.root / name, f"{problem}; no parts/ here to rebuild it from")
        if merged[0] not in doc.get("files", {}):
            raise DataError(lay.snippets, f"the run has no merged rows yet ({M.status_line(doc)})")
    snip, seg = _read_merged(lay)
    return snip, seg, M.status_line(doc)


def read_run(run: str | Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(snippets, segmentation) of a RUN folder, verified (``load_run`` without writing)."""
    snip, seg, _ = load_run(run)
    return snip, seg
