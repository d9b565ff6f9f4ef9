"""The paper's Tables I-IV from a sweep's per-snippet results, as Markdown, LaTeX (booktabs) and tidy CSV.

Input: the per-snippet results (a run's ``snippets.csv``, one row per sequence x snippet x method/setting) and the
segmentation counts (a run's ``segmentation.csv``, long format, one row per snippet x labels x class).

- Table I: Zhou ATE on ``kitti_snippets``, "mean ± std" (population std, ddof 0, as SfMLearner) per sequence.
- Table II: sim(3) ATE, settings full and none: whole-sequence runs (protocol ``sequence``) when there are any,
  else the mean over the ``kitti_snippets`` rows.
- Table III: mean sim(3) ATE (aligned ATE RMSE) on ``scannet_snippets``.
- Table IV: mIoU (%) of the raw and fused labels on ``scannet_snippets`` (setting full).

Failed snippets (``failed`` True, or a non-finite metric) are never averaged in; they are counted per cell
(``n_failed``) and per row (the "failed" column). Snippets of a sequence without ground-truth poses
(``ground_truth`` False) are not failures: they were tracked but cannot be scored, so they are counted apart
(``n_unscored``) and a cell with nothing else reads "no GT". The best value of each column is bold (lowest ATE,
highest mIoU); ties are judged on the value as displayed (rounded to the table's decimals), and all tied cells are
bold.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..atomic import atomic_write_text
from ..evaluation.ate import summarise
from ..evaluation.protocols import Method, Scoring
from ..evaluation.segmentation import miou_from_counts
from ..frontend.settings import SETTINGS

#: Display labels of the baselines; a baseline not listed here is shown under its own name.
BASELINE_LABELS: dict[str, str] = {Method.ORB_SHORT: "ORB (short, measured)"}

#: Column dtypes for reading a run's CSVs back (sequence names such as "09" must stay strings).
SNIPPET_DTYPES = {"protocol": str, "dataset": str, "sequence": str, "method": str, "setting": str, "reason": str}
SEGMENTATION_DTYPES = {"protocol": str, "sequence": str, "method": str, "setting": str, "labels": str}

_NUMERAL = {1: "I", 2: "II", 3: "III", 4: "IV"}


# ----------------------------------------------------------------------------------------------------------------
# Reading and normalising the inputs


def read_snippets(path: str | Path) -> pd.DataFrame:
    """A run's ``snippets.csv`` with sequence/setting as strings ("09" stays "09", an empty setting stays "")."""
    head = pd.read_csv(path, nrows=0).columns
    df = pd.read_csv(path, dtype=SNIPPET_DTYPES, keep_default_na=False,
                     na_values={c: ["", "nan", "NaN"] for c in head if c not in SNIPPET_DTYPES})
    return _normalise(df)


def read_segmentation(path: str | Path) -> pd.DataFrame:
    """A run's ``segmentation.csv`` with sequence/setting as strings."""
    return _normalise(pd.read_csv(path, dtype=SEGMENTATION_DTYPES, keep_default_na=False))


def _as_bool(s: pd.Series, missing: bool = False) -> pd.Series:
    """A CSV column as bool: "true" / "1" / "yes" (any case) and truthy values True; empty / NaN -> ``missing``."""
    if s.dtype == bool:
        return s
    def one(v):
        if v is None or (isinstance(v, float) and math.isnan(v)) or (isinstance(v, str) and not v.strip()):
            return missing
        if isinstance(v, str):
            return v.strip().lower() in ("true", "1", "yes")
        return bool(v)
    return s.map(one).astype(bool)


def _normalise(df: pd.DataFrame) -> pd.DataFrame:
    """A copy with string keys (NaN setting -> ""), ``failed`` as bool (missing -> False), ``ground_truth`` as bool
    (missing -> True: runs written before the column scored every snippet they could)."""
    out = df.copy()
    for c in ("protocol", "dataset", "sequence", "method", "setting", "labels"):
        if c in out.columns:
            out[c] = out[c].fillna("").astype(str)
    if "failed" in out.columns:
        out["failed"] = _as_bool(out["failed"])
    elif len(out):
        out["failed"] = False
    if "ground_truth" in out.columns:
        out["ground_truth"] = _as_bool(out["ground_truth"], missing=True)
    elif len(out):
        out["ground_truth"] = True
    return out


# ----------------------------------------------------------------------------------------------------------------
# Rows and columns


def row_label(method: str, setting: str) -> str:
    """Display label of a (method, setting) row: the settings' labels (``SETTINGS``), BASELINE_LABELS for
    baselines."""
    if method == Method.FRONTEND:
        return SETTINGS[setting].label if setting in SETTINGS else (setting or Method.FRONTEND.value)
    base = BASELINE_LABELS.get(method, method)
    return f"{base} [{setting}]" if setting else base


def _row_sort_key(key: tuple[str, str]):
    method, setting = key
    if method != Method.FRONTEND:
        known = list(BASELINE_LABELS)
        return (0, known.index(method) if method in known else len(known), method, setting)
    order = list(SETTINGS)
    if setting in order:
        return (1, order.index(setting), "", "")
    return (1, len(order), setting, "")


def ordered_rows(df: pd.DataFrame) -> list[tuple[str, str]]:
    """The (method, setting) pairs present, baselines first, then the settings in the order of ``SETTINGS``."""
    if not len(df):
        return []
    keys = {(str(m), str(s)) for m, s in zip(df["method"], df["setting"])}
    return sorted(keys, key=_row_sort_key)


def _column_keys(df: pd.DataFrame) -> tuple[list[tuple[str, str]], list[str]]:
    """Sorted (dataset, sequence) columns; labelled by sequence, or "dataset/sequence" when datasets are mixed."""
    ds = df["dataset"] if "dataset" in df.columns else pd.Series([""] * len(df), index=df.index)
    keys = sorted({(str(d), str(s)) for d, s in zip(ds, df["sequence"])}, key=lambda k: (k[1], k[0]))
    mixed = len({d for d, _ in keys}) > 1
    if mixed:
        keys = sorted(keys)
    labels = [f"{d}/{s}" if mixed else s for d, s in keys]
    return keys, labels


def _midrules(rows: list[tuple[str, str]]) -> tuple[int, ...]:
    """Row indices before which a rule separates the baselines from the front-end settings."""
    front = [method == Method.FRONTEND for method, _ in rows]
    return tuple(i for i in range(1, len(rows)) if front[i - 1] != front[i])


# ----------------------------------------------------------------------------------------------------------------
# The table


def _escape_latex(s: str) -> str:
    rep = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_", "{": r"\{",
           "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}", "±": r"$\pm$"}
    return "".join(rep.get(ch, ch) for ch in s)


def _escape_md(s: str) -> str:
    return s.replace("|", r"\|")


@dataclass
class Table:
    """A results table: per cell mean / std / n (values averaged) / n_failed (left out), the best cells bold.

    ``better`` is "lower" or "higher". ``show_std`` renders cells as "mean ± std" (else the mean alone);
    ``show_failed`` appends a "failed" column with each row's total of failed snippets.
    """

    name: str                       # file stem, "table1"
    title: str                      # one line, shown above the Markdown table
    caption: str                    # the LaTeX caption (also shown under the Markdown table)
    rows: list[str]                 # display labels
    columns: list[str]              # display labels
    mean: np.ndarray                # (R, C) float, NaN where no finite value
    std: np.ndarray                 # (R, C) float
    n: np.ndarray                   # (R, C) int
    n_failed: np.ndarray            # (R, C) int
    n_unscored: np.ndarray | None = None  # (R, C) int: snippets without ground truth (not failed); None: zeros
    better: str = "lower"
    decimals: int = 3
    show_std: bool = True
    show_failed: bool = True
    row_keys: list[tuple[str, str]] = field(default_factory=list)
    midrules: tuple[int, ...] = ()  # rules before these row indices
    corner: str = "Method"          # header of the label column

    def __post_init__(self):
        r, c = len(self.rows), len(self.columns)
        self.mean = np.asarray(self.mean, dtype=np.float64).reshape(r, c)
        self.std = np.asarray(self.std, dtype=np.float64).reshape(r, c)
        self.n = np.asarray(self.n, dtype=np.int64).reshape(r, c)
        self.n_failed = np.asarray(self.n_failed, dtype=np.int64).reshape(r, c)
        self.n_unscored = (np.zeros((r, c), dtype=np.int64) if self.n_unscored is None
                           else np.asarray(self.n_unscored, dtype=np.int64).reshape(r, c))
        if self.better not in ("lower", "higher"):
            raise ValueError(f"better must be 'lower' or 'higher', got {self.better!r}")

    # -- derived ---------------------------------------------------------------------------------------------

    @property
    def label(self) -> str:
        """The LaTeX label, ``tab:<name>``."""
        return f"tab:{self.name}"

    @property
    def bold(self) -> np.ndarray:
        """(R, C) bool: the best finite value of each column (ties as displayed all bold; none if none finite)."""
        out = np.zeros(self.mean.shape, dtype=bool)
        for j in range(self.mean.shape[1]):
            col = self.mean[:, j]
            ok = np.isfinite(col)
            if not ok.any():
                continue
            best = np.min(col[ok]) if self.better == "lower" else np.max(col[ok])
            shown = self._fmt(best)
            out[:, j] = ok & np.array([self._fmt(v) == shown for v in col])
        return out

    @property
    def row_failed(self) -> np.ndarray:
        """(R,) failed snippets of each row, over all columns."""
        return self.n_failed.sum(axis=1)

    def _fmt(self, v: float) -> str:
        return f"{v:.{self.decimals}f}" if math.isfinite(v) else "n/a"

    def cell_text(self, i: int, j: int) -> str:
        """The plain cell text: "0.060 ± 0.140", "16.82", "no GT" (nothing scored: no ground truth) or "n/a"
        (nothing finite)."""
        m, s = self.mean[i, j], self.std[i, j]
        if not math.isfinite(m):
            return "no GT" if self.n[i, j] == 0 and self.n_unscored[i, j] > 0 else "n/a"
        if self.show_std and math.isfinite(s):
            return f"{self._fmt(m)} ± {self._fmt(s)}"
        return self._fmt(m)

    # -- renderers -------------------------------------------------------------------------------------------

    def to_markdown(self) -> str:
        """A GitHub pipe table with the title line above and the caption below; bold as **x**."""
        bold = self.bold
        header = [self.corner] + list(self.columns) + (["failed"] if self.show_failed else [])
        lines = [f"**{_escape_md(self.title)}**", "",
                 "| " + " | ".join(_escape_md(h) for h in header) + " |",
                 "|" + "|".join([":---"] + ["---:"] * (len(header) - 1)) + "|"]
        for i, r in enumerate(self.rows):
            cells = []
            for j in range(len(self.columns)):
                t = self.cell_text(i, j)
                cells.append(f"**{t}**" if bold[i, j] else t)
            if self.show_failed:
                cells.append(str(int(self.row_failed[i])))
            lines.append("| " + " | ".join([_escape_md(r)] + cells) + " |")
        if self.caption:
            lines += ["", _escape_md(self.caption)]
        return "\n".join(lines) + "\n"

    def to_latex(self) -> str:
        """A booktabs table environment (\\toprule / \\midrule / \\bottomrule), bold as \\textbf{...}."""
        bold = self.bold
        header = [self.corner] + list(self.columns) + (["failed"] if self.show_failed else [])
        spec = "l" + "c" * len(self.columns) + ("r" if self.show_failed else "")
        out = [r"\begin{table}", r"\centering", rf"\caption{{{_escape_latex(self.caption or self.title)}}}",
               rf"\label{{{self.label}}}", rf"\begin{{tabular}}{{{spec}}}", r"\toprule",
               " & ".join(_escape_latex(h) for h in header) + r" \\", r"\midrule"]
        for i, r in enumerate(self.rows):
            if i in self.midrules:
                out.append(r"\midrule")
            cells = []
            for j in range(len(self.columns)):
                t = _escape_latex(self.cell_text(i, j))
                cells.append(rf"\textbf{{{t}}}" if bold[i, j] else t)
            if self.show_failed:
                cells.append(str(int(self.row_failed[i])))
            out.append(" & ".join([_escape_latex(r)] + cells) + r" \\")
        out += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
        return "\n".join(out) + "\n"

    def to_frame(self) -> pd.DataFrame:
        """Tidy: one row per table row x column with mean, std, n, n_failed, n_unscored, bold and the displayed
        text."""
        bold = self.bold
        recs = []
        for i, r in enumerate(self.rows):
            method, setting = self.row_keys[i] if i < len(self.row_keys) else ("", "")
            for j, c in enumerate(self.columns):
                recs.append({"table": self.name, "row": r, "method": method, "setting": setting, "column": c,
                             "mean": float(self.mean[i, j]), "std": float(self.std[i, j]), "n": int(self.n[i, j]),
                             "n_failed": int(self.n_failed[i, j]), "n_unscored": int(self.n_unscored[i, j]),
                             "bold": bool(bold[i, j]),
                             "text": self.cell_text(i, j)})
        cols = ["table", "row", "method", "setting", "column", "mean", "std", "n", "n_failed", "n_unscored", "bold",
                "text"]
        return pd.DataFrame.from_records(recs, columns=cols)

    def to_csv(self, path: str | Path | None = None) -> str:
        """The tidy frame as CSV text (full float precision); also written atomically to ``path`` when given."""
        text = self.to_frame().to_csv(index=False)
        if path is not None:
            atomic_write_text(Path(path), text)
        return text


# ----------------------------------------------------------------------------------------------------------------
# Building the tables


def _failed_as_nan(df: pd.DataFrame, metric: str) -> np.ndarray:
    """The metric of each row of a _normalise'd frame, NaN where the snippet failed."""
    v = pd.to_numeric(df[metric], errors="coerce").to_numpy(dtype=np.float64)
    return np.where(df["failed"].to_numpy(dtype=bool), np.nan, v)


def _unscored(df: pd.DataFrame) -> np.ndarray:
    """(N,) bool of a _normalise'd frame: the snippets tracked without ground truth to score them (not failed)."""
    return ~df["ground_truth"].to_numpy(dtype=bool) & ~df["failed"].to_numpy(dtype=bool)


def _grid(df: pd.DataFrame, metric: str, rows: list[tuple[str, str]], cols: list[tuple[str, str]]):
    """(mean, std, n, n_failed, n_unscored) arrays over rows x cols, via ``summarise`` of the non-failed values
    of the snippets with ground truth; those without are counted in n_unscored."""
    R, C = len(rows), len(cols)
    mean = np.full((R, C), np.nan)
    std = np.full((R, C), np.nan)
    n = np.zeros((R, C), dtype=np.int64)
    nf = np.zeros((R, C), dtype=np.int64)
    nu = np.zeros((R, C), dtype=np.int64)
    if "dataset" not in df.columns:
        df = df.assign(dataset="")
    vals = _failed_as_nan(df, metric)
    unscored = _unscored(df)
    groups = df.groupby(["method", "setting", "dataset", "sequence"], sort=False).indices
    for i, (m, s) in enumerate(rows):
        for j, (d, q) in enumerate(cols):
            idx = groups.get((m, s, d, q))
            if idx is None:
                continue
            nu[i, j] = int(unscored[idx].sum())
            sm = summarise(vals[idx[~unscored[idx]]])
            mean[i, j], std[i, j], n[i, j], nf[i, j] = sm.mean, sm.std, sm.n, sm.n_failed
    return mean, std, n, nf, nu


def _metric_table(df: pd.DataFrame, *, name: str, title: str, caption: str, metric: str, show_std: bool,
                  keep_rows=None) -> Table | None:
    if df is None or not len(df):
        return None
    if metric not in df.columns:
        raise ValueError(f"{name}: the results have no column {metric!r}")
    rows = ordered_rows(df)
    if keep_rows is not None:
        rows = [r for r in rows if r in keep_rows]
    if not rows:
        return None
    df = df[[(m, s) in set(rows) for m, s in zip(df["method"], df["setting"])]]
    col_keys, col_labels = _column_keys(df)
    mean, std, n, nf, nu = _grid(df, metric, rows, col_keys)
    if nu.any():
        caption = caption + " " + _NO_GT_NOTE
    return Table(name=name, title=title, caption=caption, rows=[row_label(*r) for r in rows], columns=col_labels,
                 mean=mean, std=std, n=n, n_failed=nf, n_unscored=nu, better="lower", decimals=3, show_std=show_std,
                 show_failed=True, row_keys=rows, midrules=_midrules(rows))


def _protocol(df: pd.DataFrame | None, protocol: str) -> pd.DataFrame:
    if df is None or not len(df):
        return pd.DataFrame()
    df = _normalise(df)
    return df[df["protocol"] == protocol]


_ABBREVIATIONS = ("O.M., D.W. and P.U. stand for outlier mask, down-weighting in the pose estimation and posterior "
                  "update.")
_FAILED_NOTE = ("Failed snippets (tracking failure or undefined value) are left out of the means and counted in "
                "the failed column.")
_NO_GT_NOTE = ("A cell reading \"no GT\" is a sequence without ground-truth poses: its snippets were tracked "
               "(snippets.csv, trajectories/) but not scored, and they are not counted as failed.")


#: Tables I and III, by file name: (protocol, metric, show the std, title, the caption before the two notes)
_SNIPPET_TABLES = {
    "table1": (Scoring.KITTI_SNIPPETS, "zhou_ate", True,
               "Table I: ATE on KITTI odometry, 5-frame snippets (SfMLearner's evaluation, lower is better)",
               "Absolute trajectory error on 5-frame KITTI snippets with the evaluation of Zhou et al. "
               "(mean ± population std over snippets, lower is better)."),
    "table3": (Scoring.SCANNET_SNIPPETS, "sim3_ate", False,
               "Table III: mean ATE RMSE on ScanNet, 30-frame snippets (aligned, lower is better)",
               "Mean absolute trajectory error (aligned ATE RMSE) on 30-frame snippets made from ScanNet "
               "sequences (lower is better)."),
}


def _snippet_table(df: pd.DataFrame, name: str) -> Table | None:
    """Table ``name`` of ``_SNIPPET_TABLES``: its metric per sequence over the snippets of its protocol; the caption
    ends with the notes on the rows' abbreviations and on failed snippets."""
    scoring, metric, show_std, title, what = _SNIPPET_TABLES[name]
    return _metric_table(_protocol(df, scoring), name=name, metric=metric, show_std=show_std, title=title,
                         caption=what + " " + _ABBREVIATIONS + " " + _FAILED_NOTE)


def table_i(df: pd.DataFrame) -> Table | None:
    """Table I: Zhou ATE (SfMLearner) on 5-frame KITTI snippets, "mean ± std" per sequence; None without rows."""
    return _snippet_table(df, "table1")


def table_ii(df: pd.DataFrame) -> Table | None:
    """Table II: sim(3) ATE of settings full and none, from whole-sequence runs if present, else the snippet mean."""
    if df is None or not len(df):
        return None
    keep = {(Method.FRONTEND, "full"), (Method.FRONTEND, "none")}
    seq = _protocol(df, Scoring.SEQUENCE)
    seq = seq[[(m, s) in keep for m, s in zip(seq["method"], seq["setting"])]] if len(seq) else seq
    if len(seq):
        source = Scoring.SEQUENCE
        d = seq
        caption = ("sim(3)-aligned ATE RMSE (evo) of whole-sequence runs (protocol 'sequence'), for the full system "
                   "and the system without the three components (lower is better). " + _FAILED_NOTE)
    else:
        source = Scoring.KITTI_SNIPPETS
        d = _protocol(df, Scoring.KITTI_SNIPPETS)
        caption = ("Mean sim(3)-aligned ATE RMSE over the 5-frame KITTI snippets (no whole-sequence runs in these "
                   "results), for the full system and the system without the three components (lower is better). "
                   + _FAILED_NOTE)
    over = "whole sequences" if source == Scoring.SEQUENCE else "mean over 5-frame KITTI snippets"
    return _metric_table(d, name="table2", metric="sim3_ate", show_std=False, keep_rows=keep,
                         title=f"Table II: sim(3) ATE, full vs none ({over}, lower is better)", caption=caption)


def table_iii(df: pd.DataFrame) -> Table | None:
    """Table III: mean aligned ATE RMSE (``sim3_ate``) on 30-frame ScanNet snippets per sequence."""
    return _snippet_table(df, "table3")


def table_iv(seg_df: pd.DataFrame | None) -> Table | None:
    """Table IV: mIoU (%) of the raw and fused labels per ScanNet sequence (protocol scannet_snippets, setting full).

    Counts are summed over the snippets per class before the ratio (``miou_from_counts``; classes with
    tp+fp+fn = 0 are left out).
    ``n`` is the number of snippets contributing to a cell.
    """
    d = _protocol(seg_df, Scoring.SCANNET_SNIPPETS)
    if not len(d):
        return None
    d = d[(d["method"] == Method.FRONTEND) & (d["setting"] == "full")]
    d = d[d["labels"].isin(["raw", "fused"])]
    if not len(d):
        return None
    seqs = sorted(d["sequence"].unique())
    rows = [lab for lab in ("raw", "fused") if (d["labels"] == lab).any()]
    mean = np.full((len(rows), len(seqs)), np.nan)
    n = np.zeros((len(rows), len(seqs)), dtype=np.int64)
    for i, lab in enumerate(rows):
        for j, q in enumerate(seqs):
            g = d[(d["labels"] == lab) & (d["sequence"] == q)]
            if not len(g):
                continue
            per_cls = g.groupby("cls")[["tp", "fp", "fn"]].sum()
            mean[i, j] = 100.0 * miou_from_counts(per_cls["tp"], per_cls["fp"], per_cls["fn"])
            n[i, j] = g["start"].nunique() if "start" in g.columns else len(g)
    return Table(name="table4", title="Table IV: mIoU (%) of the raw CNN segmentation and the fused labels "
                                      "(ScanNet, 30-frame snippets, higher is better)",
                 caption=("mIoU of the raw CNN semantic segmentation prediction and of the fused semantic labels "
                          "through keyframe propagation, counts summed over the snippets' keyframes."),
                 rows=[{"raw": "Raw (%)", "fused": "Fused (%)"}[r] for r in rows], columns=seqs, mean=mean,
                 std=np.full(mean.shape, np.nan), n=n, n_failed=np.zeros(mean.shape, dtype=np.int64),
                 better="higher", decimals=2, show_std=False, show_failed=False,
                 row_keys=[(Method.FRONTEND, "full")] * len(rows), corner="")


def build_tables(df: pd.DataFrame | None, seg_df: pd.DataFrame | None = None) -> list[Table]:
    """Tables I-IV, those the data has rows for, in order."""
    out = [table_i(df) if df is not None else None, table_ii(df) if df is not None else None,
           table_iii(df) if df is not None else None, table_iv(seg_df)]
    return [t for t in out if t is not None]


def note_markdown(note: str) -> str:
    """The Markdown line that heads the tables of a run that is not complete ('' for no note)."""
    return f"> **{_escape_md(note)}** (these tables hold only the finished units)\n\n" if note else ""


def format_all_markdown(tables: list[Table], note: str = "") -> str:
    """All tables' Markdown, separated by blank lines (a note when there is none), headed by ``note`` if any."""
    if not tables:
        return note_markdown(note) + "No tables: the results have no rows for any of Tables I-IV.\n"
    return note_markdown(note) + "\n".join(t.to_markdown() for t in tables)


def write_tables(df: pd.DataFrame | None, seg_df: pd.DataFrame | None, out_dir: str | Path,
                 note: str = "") -> dict[str, list[Path]]:
    """Write ``tableN.md/.tex/.csv`` for each table present and ``tables.md`` with all of them, each atomically;
    with a ``note`` (a run that is not complete: 'partial: 3 of 10 units') the Markdown and LaTeX files start with it.

    Returns {table name: [md, tex, csv paths]} plus {"tables": [tables.md]}. Files of tables absent from this data
    (from an earlier run into the same folder) are not removed.
    """
    out = Path(out_dir)
    tables = build_tables(df, seg_df)
    written: dict[str, list[Path]] = {}
    tex_note = "".join(f"% {line}\n" for line in note.splitlines()) if note else ""
    for t in tables:
        paths = [out / f"{t.name}.md", out / f"{t.name}.tex", out / f"{t.name}.csv"]
        atomic_write_text(paths[0], note_markdown(note) + t.to_markdown())
        atomic_write_text(paths[1], tex_note + t.to_latex())
        t.to_csv(paths[2])
        written[t.name] = paths
    atomic_write_text(out / "tables.md", format_all_markdown(tables, note))
    written["tables"] = [out / "tables.md"]
    return written


# ----------------------------------------------------------------------------------------------------------------
# Comparing two runs


def compare_runs(df_a: pd.DataFrame, df_b: pd.DataFrame, names: tuple[str, str] = ("A", "B")) -> pd.DataFrame:
    """Per (protocol, sequence, method, setting): mean Zhou ATE and sim(3) ATE of runs A and B, B - A, counts.

    Means are over the non-failed finite values (as in the tables). Columns: the four keys, ``zhou_ate_a``,
    ``zhou_ate_b``, ``zhou_ate_diff`` (B - A; positive = B worse), the same for ``sim3_ate``, ``n_a``/``n_b``
    (rows) and ``failed_a``/``failed_b`` (rows with failed True). A key present in one run only gets NaN means
    and zero counts for the other (an outer join), so a dropped or added configuration shows up. Runs with no
    (protocol, sequence) in common are a ConfigError naming both runs' sequences: nothing could be compared.
    """
    from ..errors import ConfigError

    keys = ["protocol", "sequence", "method", "setting"]

    def sequences(df: pd.DataFrame) -> set[tuple[str, str]]:
        df = _normalise(df)
        return set(zip(df["protocol"], df["sequence"])) if len(df) else set()

    seq_a, seq_b = sequences(df_a), sequences(df_b)
    if not seq_a & seq_b:
        def listing(s):
            return ", ".join(f"{q} ({p})" for p, q in sorted(s)) or "no rows"
        raise ConfigError(f"{names[0]} and {names[1]} have no sequence in common, so nothing can be compared "
                          f"({names[0]}: {listing(seq_a)}; {names[1]}: {listing(seq_b)})")

    def per_run(df: pd.DataFrame) -> pd.DataFrame:
        df = _normalise(df)
        recs = []
        if len(df):
            zv = _failed_as_nan(df, "zhou_ate") if "zhou_ate" in df.columns else np.full(len(df), np.nan)
            sv = _failed_as_nan(df, "sim3_ate") if "sim3_ate" in df.columns else np.full(len(df), np.nan)
            failed = df["failed"].to_numpy(dtype=bool)
            for k, idx in df.groupby(keys, sort=True).indices.items():
                recs.append(dict(zip(keys, k), zhou_ate=summarise(zv[idx]).mean, sim3_ate=summarise(sv[idx]).mean,
                                 n=len(idx), failed=int(failed[idx].sum())))
        return pd.DataFrame.from_records(recs, columns=keys + ["zhou_ate", "sim3_ate", "n", "failed"])

    a, b = per_run(df_a), per_run(df_b)
    m = a.merge(b, on=keys, how="outer", suffixes=("_a", "_b"))
    for c in ("n_a", "n_b", "failed_a", "failed_b"):
        m[c] = m[c].fillna(0).astype(np.int64)
    for metric in ("zhou_ate", "sim3_ate"):
        for side in ("a", "b"):
            m[f"{metric}_{side}"] = pd.to_numeric(m[f"{metric}_{side}"]).astype(np.float64)
        m[f"{metric}_diff"] = m[f"{metric}_b"] - m[f"{metric}_a"]
    m["_row"] = [_row_sort_key((mm, s)) for mm, s in zip(m["method"], m["setting"])]
    m = m.sort_values(["protocol", "sequence", "_row"], kind="stable").drop(columns="_row").reset_index(drop=True)
    return m[keys + ["zhou_ate_a", "zhou_ate_b", "zhou_ate_diff", "sim3_ate_a", "sim3_ate_b", "sim3_ate_diff",
                     "n_a", "n_b", "failed_a", "failed_b"]]
