"""The model card's "Measured" table (``frontend_eval/models/kitti_small.md``) says what the committed result tables
say: every mean / median in it is the committed per-snippet (or summary) value at the card's two significant
digits. A rerun that changes the tables and leaves the card behind fails here."""

from __future__ import annotations

import re
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[2]
CARD = ROOT / "frontend_eval" / "models" / "kitti_small.md"
CNN_REAL = ROOT / "results" / "cnn" / "real"
REAL = ROOT / "results" / "real"
SHIPPED = "kitti-small (shipped, float16)"
HELD_OUT_START = 100
# the card's columns after "frames": (prior of the source table, method_setting)
COLUMNS = [("shipped", "frontend/full"), ("shipped", "frontend/om_dw"), ("shipped", "frontend/om_pu"),
           ("shipped", "frontend/none"), ("mvs", "orb_short"), ("constant 15 m", "frontend/full"),
           ("mvs", "frontend/full")]


def _card_rows() -> dict[str, list[tuple[float, float] | None]]:
    """The Measured table: row label -> per column (mean, median) or None for an empty cell."""
    text = CARD.read_text()
    table = text[text.index("## Measured"):].split("\n\n")[1]
    rows = {}
    for line in table.splitlines()[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows[cells[0]] = [tuple(float(v) for v in c.split(" / ")) if c else None for c in cells[1:]]
    return rows


def _two_digits(x: float) -> float:
    return float(f"{x:.2g}")


def _per_snippet(sequence: str, starts) -> dict[tuple[str, str], tuple[float, float]]:
    """(prior, method_setting) -> (mean, median) Zhou ATE over the snippets with a start in ``starts``."""
    net = pd.read_csv(CNN_REAL / "per_snippet.csv")
    net = net[(net.sequence == sequence) & (net.prior == SHIPPED)].assign(prior="shipped")
    ref = pd.read_csv(REAL / f"per_snippet_{sequence}.csv")
    d = pd.concat([net, ref], ignore_index=True)
    d = d[d.start.isin(starts) & ~d.failed.astype(bool)]
    return {k: (g.zhou_ate.mean(), g.zhou_ate.median()) for k, g in d.groupby(["prior", "method_setting"])}


def _check(row: list, source: dict) -> None:
    for cell, key in zip(row, COLUMNS):
        if cell is None:
            continue
        mean, median = source[key]
        assert cell == (_two_digits(mean), _two_digits(median)), (key, cell, mean, median)


def test_card_table_has_the_three_rows():
    labels = list(_card_rows())
    assert len(labels) == 3
    assert labels[0].startswith("07 frames 100–159") and labels[1].startswith("turn_51")
    assert labels[2].startswith("07 frames 0–99")


def test_held_out_row_is_the_committed_tables():
    row = _card_rows()["07 frames 100–159, held out (56 snippets)"]
    source = _per_snippet("07", range(HELD_OUT_START, 160))
    assert all(row), "every cell of the held-out row is filled"
    _check(row, source)


def test_turn_51_row_is_the_committed_tables():
    row = next(v for k, v in _card_rows().items() if k.startswith("turn_51"))
    _check(row, _per_snippet("turn_51", range(0, 47)))


def test_trained_on_row_is_the_committed_tables():
    """07 frames 0-99: the network's columns from ``summary_07_trained_on.csv`` (its per-snippet rows are not
    committed), the references from results/real on the same 96 snippets (starts 0-95)."""
    row = next(v for k, v in _card_rows().items() if k.startswith("07 frames 0–99"))
    summary = pd.read_csv(CNN_REAL / "summary_07_trained_on.csv")
    assert (summary.snippets == 96).all() and (summary.failed == 0).all()
    source = _per_snippet("07", range(0, HELD_OUT_START - 4))
    source.update({("shipped", r.method_setting): (r["mean"], r["median"]) for _, r in summary.iterrows()})
    _check(row, source)


@pytest.mark.parametrize("sequence, count", [("07", 56), ("turn_51", 47)])
def test_the_sources_cover_the_snippets(sequence, count):
    """The committed tables hold every snippet the card counts, none failed (so no mean above leaves one out)."""
    net = pd.read_csv(CNN_REAL / "per_snippet.csv")
    net = net[(net.sequence == sequence) & (net.prior == SHIPPED)]
    assert net.groupby("method_setting").size().eq(count).all()
    assert not net.failed.astype(bool).any()
    assert re.search(rf"\({count}( snippets)?\)", CARD.read_text())
