"""The RUN folder of a sweep, written as the work finishes so that a killed run loses at most the batches in
flight and ``--resume`` computes only what is missing.

RUN/parts/<unit key>.csv         the rows of one finished unit (written last, atomically: its presence = done)
RUN/parts/<unit key>.seg.csv     its segmentation counts (when it has semantics)
RUN/trajectories/<protocol>/<dataset>/<sequence>/<method[-setting]>/<start>.txt   TUM format, camera-to-first
                                 camera (the snippet's ground truth beside it in .../gt/<start>.txt): evo_ape reads both
RUN/snippets.csv (+ .parquet with pyarrow), RUN/segmentation.csv   all parts, merged in a fixed order
RUN/config.yaml, RUN/versions.json   the resolved configuration(s) and package versions, git commit, device
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pandas as pd

from ..atomic import atomic_write_text
from ..errors import ConfigError
from ..reporting.tables import read_segmentation, read_snippets
from ..trajectory_io import write_tum_trajectory
from .metrics import COLUMNS, SEG_COLUMNS
from .plan import Unit, _safe

SORT = ["protocol", "dataset", "sequence", "method", "setting", "start"]


def frame_csv(df: pd.DataFrame) -> str:
    """CSV text with floats at full precision (they read back bit-identical)."""
    return df.to_csv(index=False, float_format=None)


class RunStore:
    """One RUN folder (see the module docstring)."""

    def __init__(self, out: str | Path, config_text: str, versions: dict, resume: bool):
        self.out = Path(out)
        self.parts = self.out / "parts"
        cfg_path = self.out / "config.yaml"
        has_parts = self.parts.is_dir() and any(self.parts.glob("*.csv"))
        if has_parts and not resume:
            raise ConfigError(f"{self.out} already holds a run: add --resume to finish it, or choose another --out")
        if resume and cfg_path.is_file() and cfg_path.read_text() != config_text:
            raise ConfigError(f"{cfg_path}: the run was made with another configuration or other options than now "
                              "(compare the file): resume it with the same command, or choose another --out")
        self.parts.mkdir(parents=True, exist_ok=True)
        atomic_write_text(cfg_path, config_text)
        atomic_write_text(self.out / "versions.json", json.dumps(versions, indent=2) + "\n")

    def done(self, unit: Unit) -> bool:
        return (self.parts / f"{unit.key}.csv").is_file()

    def save(self, result) -> None:
        """Trajectories, then segmentation counts, then the rows (the marker that the unit is done)."""
        u = result.unit
        who = u.method if not u.setting else f"{u.method}-{u.setting}"
        base = self.out / "trajectories" / u.protocol / _safe(u.dataset) / _safe(u.sequence)
        for start, (ts, est, gt) in result.trajectories.items():
            _write_tum(base / who / f"{start:06d}.txt", ts, est)
            if gt is not None:
                _write_tum(base / "gt" / f"{start:06d}.txt", ts, gt)
        if result.figure is not None:
            fig = self.out / "figures" / "outlier_mask.npz"
            fig.parent.mkdir(parents=True, exist_ok=True)
            tmp = fig.with_suffix(".tmp.npz")
            np.savez_compressed(tmp, **{k: np.asarray(v) for k, v in result.figure.items()})
            os.replace(tmp, fig)
        if result.seg_rows:
            atomic_write_text(self.parts / f"{u.key}.seg.csv",
                              frame_csv(pd.DataFrame(result.seg_rows, columns=list(SEG_COLUMNS))))
        atomic_write_text(self.parts / f"{u.key}.csv", frame_csv(pd.DataFrame(result.rows, columns=list(COLUMNS))))

    def merge(self) -> tuple[pd.DataFrame, pd.DataFrame]:
        """All finished parts -> (snippets, segmentation), sorted, written to snippets.csv / segmentation.csv."""
        snip, seg = read_parts(self.parts)
        atomic_write_text(self.out / "snippets.csv", frame_csv(snip))
        atomic_write_text(self.out / "segmentation.csv", frame_csv(seg[[c for c in SEG_COLUMNS if c in seg]]))
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            pass
        else:
            tmp = self.out / "snippets.parquet.tmp"
            snip.to_parquet(tmp, index=False)
            os.replace(tmp, self.out / "snippets.parquet")
        return snip, seg


def _write_tum(path: Path, ts: np.ndarray, poses: np.ndarray) -> None:
    """A TUM trajectory of the finite poses, atomically."""
    ok = np.isfinite(poses.reshape(len(poses), -1)).all(1)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    write_tum_trajectory(tmp, np.asarray(ts)[ok], poses[ok])
    os.replace(tmp, path)


def read_parts(parts: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The rows of every finished part (a .csv whose unit is done), in a fixed order."""
    snip = [read_snippets(p) for p in sorted(parts.glob("*.csv")) if not p.name.endswith(".seg.csv")]
    seg = [read_segmentation(p) for p in sorted(parts.glob("*.seg.csv"))]
    snip_df = (pd.concat(snip, ignore_index=True) if snip else pd.DataFrame(columns=list(COLUMNS)))
    snip_df = snip_df.sort_values(SORT, kind="mergesort").reset_index(drop=True)
    seg_df = pd.concat(seg, ignore_index=True) if seg else pd.DataFrame(columns=list(SEG_COLUMNS))
    seg_df = seg_df.sort_values(["protocol", "sequence", "method", "setting", "start", "labels", "cls"],
                                kind="mergesort").reset_index(drop=True)
    return snip_df, seg_df


def read_run(run: str | Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(snippets, segmentation) of a RUN folder, from its snippets.csv (DataError-like ConfigError if missing)."""
    run = Path(run)
    p = run / "snippets.csv"
    if not p.is_file():
        raise ConfigError(f"{p}: not found (is {run} a folder written by frontend-eval run?)")
    seg_p = run / "segmentation.csv"
    has_seg = seg_p.is_file() and seg_p.stat().st_size > 0
    return read_snippets(p), read_segmentation(seg_p) if has_seg else pd.DataFrame(columns=list(SEG_COLUMNS))
