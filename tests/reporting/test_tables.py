"""Tables I-IV from hand-built per-snippet results: numbers against plain-Python means / population stds of the
input lists, failed counts, bold cells, row order, renderers and the CSV round trip."""

from __future__ import annotations

import io
import math

import numpy as np
import pandas as pd
import pytest

from frontend_eval.reporting.tables import (
    Table,
    build_tables,
    compare_runs,
    format_all_markdown,
    read_segmentation,
    read_snippets,
    table_i,
    table_ii,
    table_iii,
    table_iv,
    write_tables,
)

NAN = float("nan")
F = "FAILED"  # marker: a snippet with failed=True (its value, 0.5, must never be averaged in)

# (method, setting) -> sequence -> values; NAN = undefined value with failed False; F = failed True
KITTI = {
    ("orb_short", ""): {"09": [0.05, 0.07, 0.09], "10": [0.08, 0.10]},
    ("frontend", "full"): {"09": [0.01, 0.03, F, NAN], "10": [0.04, 0.06]},
    ("frontend", "om_dw"): {"09": [0.02, 0.04, 0.06], "10": [0.05, 0.05, F]},
    ("frontend", "pu_dw"): {"09": [0.10, 0.20], "10": [0.09, 0.11]},
    ("frontend", "om_pu"): {"09": [0.30, F, F], "10": [0.07, 0.09]},
    ("frontend", "none"): {"09": [0.40, 0.60], "10": [NAN, 0.12, 0.14]},
}
ROW_LABELS = ["ORB (short, measured)", "O.M.+P.U.+D.W.", "O.M.+D.W.", "P.U.+D.W.", "O.M.+P.U.", "None"]
ROW_KEYS = list(KITTI)


def make_rows(spec, protocol="kitti_snippets", dataset="kitti_odometry", metric="zhou_ate", length=5):
    recs = []
    for (method, setting), per_seq in spec.items():
        for seq, vals in per_seq.items():
            for k, v in enumerate(vals):
                failed = v is F
                value = 0.5 if failed else v
                recs.append(dict(
                    protocol=protocol, dataset=dataset, sequence=seq, snippet_length=length, start=k, method=method,
                    setting=setting, zhou_ate=value if metric == "zhou_ate" else NAN,
                    zhou_ate_rmse=value * math.sqrt(length) if metric == "zhou_ate" else NAN,
                    sim3_ate=value if metric == "sim3_ate" else 2.0 * value, valid_ratio=0.9, keyframes=1,
                    failed=failed, reason="lost" if failed else "", seconds=0.1, miou_raw=NAN, miou_fused=NAN))
    return pd.DataFrame.from_records(recs)


def hand_stats(vals):
    """mean, population std, n, n_failed of a cell's input list, in plain Python."""
    good = [v for v in vals if v is not F and not math.isnan(v)]
    if not good:
        return NAN, NAN, 0, len(vals)
    m = sum(good) / len(good)
    s = math.sqrt(sum((v - m) ** 2 for v in good) / len(good))
    return m, s, len(good), len(vals) - len(good)


@pytest.fixture()
def kitti_df():
    return make_rows(KITTI)


def test_table_i_numbers_match_hand_computation(kitti_df):
    t = table_i(kitti_df)
    assert isinstance(t, Table)
    assert t.rows == ROW_LABELS
    assert t.columns == ["09", "10"]
    for i, key in enumerate(ROW_KEYS):
        for j, seq in enumerate(["09", "10"]):
            m, s, n, nf = hand_stats(KITTI[key][seq])
            assert t.mean[i, j] == pytest.approx(m, abs=1e-15)
            assert t.std[i, j] == pytest.approx(s, abs=1e-15)
            assert t.n[i, j] == n
            assert t.n_failed[i, j] == nf
    # full / 09: the failed 0.5 and the NaN are left out -> mean of 0.01, 0.03 with population std 0.01
    assert t.mean[1, 0] == pytest.approx(0.02)
    assert t.std[1, 0] == pytest.approx(0.01)
    # per-row failed totals over the sequences
    assert t.row_failed.tolist() == [0, 2, 1, 0, 2, 1]


def test_table_i_bold_and_ties(kitti_df):
    t = table_i(kitti_df)
    bold = t.bold
    # 09: full (0.020) is best alone; 10: full 0.050 and om_dw 0.050 tie -> both bold
    assert bold[:, 0].tolist() == [False, True, False, False, False, False]
    assert bold[:, 1].tolist() == [False, True, True, False, False, False]


def test_table_i_markdown(kitti_df):
    md = table_i(kitti_df).to_markdown()
    lines = md.splitlines()
    assert lines[0].startswith("**Table I")
    assert "| Method | 09 | 10 | failed |" in lines
    assert "**0.020 ± 0.010**" in md
    table_lines = [ln for ln in lines if ln.startswith("| ") and "Method" not in ln]
    assert [ln.split(" | ")[0][2:] for ln in table_lines] == ROW_LABELS
    full = table_lines[1]
    assert full == "| O.M.+P.U.+D.W. | **0.020 ± 0.010** | **0.050 ± 0.010** | 2 |"
    orb = table_lines[0]
    # 0.05, 0.07, 0.09: mean 0.07, std sqrt(0.0008/3)
    assert orb == f"| ORB (short, measured) | 0.070 ± {math.sqrt(0.0008 / 3):.3f} | 0.090 ± 0.010 | 0 |"


def test_table_i_latex(kitti_df):
    tex = table_i(kitti_df).to_latex()
    for s in (r"\begin{table}", r"\toprule", r"\midrule", r"\bottomrule", r"\caption{", r"\label{tab:table1}",
              r"\textbf{0.020 $\pm$ 0.010}", r"\textbf{0.050 $\pm$ 0.010}"):
        assert s in tex
    assert "±" not in tex
    # a rule between the baselines and the settings, as in the paper
    lines = tex.splitlines()
    i_orb = next(i for i, ln in enumerate(lines) if ln.startswith("ORB"))
    assert lines[i_orb + 1] == r"\midrule"
    assert lines[i_orb + 2].startswith("O.M.+P.U.+D.W. & ")


def test_column_all_failed_has_no_bold_and_counts():
    spec = {k: {"09": list(v["09"]), "10": [F, NAN]} for k, v in KITTI.items()}
    t = table_i(make_rows(spec))
    assert np.isnan(t.mean[:, 1]).all()
    assert not t.bold[:, 1].any()
    assert t.n_failed[:, 1].tolist() == [2] * 6
    assert t.bold[:, 0].sum() == 1
    assert "| n/a | 4 |" in t.to_markdown().splitlines()[5]  # full: 2 failed in 09 + 2 in 10


def test_snippets_without_ground_truth_are_counted_apart_not_as_failed():
    """Sequence "11" has no ground-truth poses (ground_truth False, metrics NaN): its cells read "no GT", its
    tracking failures alone are failures, and sequence "09"'s numbers are the plain-Python ones."""
    spec = {("orb_short", ""): {"09": [0.05, 0.07], "11": [NAN, F, NAN]},
            ("frontend", "full"): {"09": [0.01, F, 0.03], "11": [NAN, NAN, NAN, NAN]}}
    df = make_rows(spec)
    df["ground_truth"] = df["sequence"] == "09"
    t = table_i(df)
    assert t.columns == ["09", "11"]
    assert t.mean[:, 0].tolist() == pytest.approx([0.06, 0.02])
    assert t.n[:, 1].tolist() == [0, 0] and t.n_failed[:, 1].tolist() == [1, 0]
    assert t.n_unscored.tolist() == [[0, 2], [0, 4]]
    assert t.cell_text(0, 1) == t.cell_text(1, 1) == "no GT"
    assert t.row_failed.tolist() == [1, 1]  # orb's failure in 11, full's in 09
    md = t.to_markdown()
    assert "| ORB (short, measured) | 0.060 ± 0.010 | no GT | 1 |" in md
    assert 'A cell reading "no GT"' in t.caption
    tidy = t.to_frame()
    assert tidy["n_unscored"].tolist() == [0, 2, 0, 4]
    # a sequence with ground truth has no such note, and the text is the same with the column absent (older runs)
    only_09 = df[df["sequence"] == "09"]
    assert "no GT" not in table_i(only_09).caption
    assert table_i(only_09.drop(columns="ground_truth")).to_markdown() == table_i(only_09).to_markdown()
    # without the column, an undefined value is a failure as before
    old = table_i(df.drop(columns="ground_truth"))
    assert old.n_failed[:, 1].tolist() == [3, 4] and old.cell_text(0, 1) == "n/a"


def test_row_order_only_present_rows_and_unknown_baseline():
    spec = {("frontend", "none"): {"09": [0.3]}, ("my_base", ""): {"09": [0.2]}, ("frontend", "full"): {"09": [0.1]},
            ("orb_short", ""): {"09": [0.4]}}
    t = table_i(make_rows(spec))
    assert t.rows == ["ORB (short, measured)", "my_base", "O.M.+P.U.+D.W.", "None"]
    assert r"my\_base" in t.to_latex()


def test_csv_round_trip(kitti_df):
    t = table_i(kitti_df)
    back = pd.read_csv(io.StringIO(t.to_csv()), dtype={"column": str, "setting": str}, keep_default_na=False,
                       na_values={"mean": ["", "NaN", "nan"], "std": ["", "NaN", "nan"]})
    assert len(back) == 12
    for i, key in enumerate(ROW_KEYS):
        for j, seq in enumerate(["09", "10"]):
            r = back[(back["row"] == ROW_LABELS[i]) & (back["column"] == seq)].iloc[0]
            m, s, n, nf = hand_stats(KITTI[key][seq])
            assert r["mean"] == t.mean[i, j]  # full precision survives
            assert r["std"] == pytest.approx(s, abs=1e-15)
            assert (r["n"], r["n_failed"]) == (n, nf)
            assert bool(r["bold"]) == bool(t.bold[i, j])
            assert (r["method"], r["setting"]) == key
    assert back[back["bold"]]["text"].tolist() == ["0.020 ± 0.010", "0.050 ± 0.010", "0.050 ± 0.000"]


def test_table_ii_from_snippets_and_from_sequences(kitti_df):
    snip = make_rows(KITTI, metric="zhou_ate")  # sim3_ate = 2 x value
    t = table_ii(snip)
    assert t.rows == ["O.M.+P.U.+D.W.", "None"]
    assert "over the 5-frame KITTI snippets" in t.caption and "protocol 'sequence'" not in t.caption
    full09 = hand_stats([2 * v if v is not F else F for v in KITTI[("frontend", "full")]["09"]])
    assert t.mean[0, 0] == pytest.approx(full09[0])
    none10 = [0.24, 0.28]
    assert t.mean[1, 1] == pytest.approx(sum(none10) / 2)
    assert "±" not in t.to_markdown()

    seq_spec = {("frontend", "full"): {"0009": [4.09], "0046": [0.59]},
                ("frontend", "none"): {"0009": [4.88], "0046": [0.64]},
                ("frontend", "om_dw"): {"0009": [1.0], "0046": [0.1]},
                ("orb_short", ""): {"0009": [0.1], "0046": [0.1]}}
    seq = make_rows(seq_spec, protocol="sequence", dataset="kitti_raw", metric="sim3_ate")
    t2 = table_ii(pd.concat([snip, seq], ignore_index=True))
    assert t2.columns == ["0009", "0046"]
    assert t2.rows == ["O.M.+P.U.+D.W.", "None"]
    assert t2.mean.tolist() == [[4.09, 0.59], [4.88, 0.64]]
    assert t2.bold.tolist() == [[True, True], [False, False]]
    assert "whole-sequence runs (protocol 'sequence')" in t2.caption
    assert "| O.M.+P.U.+D.W. | **4.090** | **0.590** | 0 |" in t2.to_markdown()


def test_table_iii_scannet():
    spec = {("frontend", s): {"0144_00": [a, b], "0559_01": [c]}
            for s, a, b, c in [("full", 0.01, 0.02, 0.021), ("om_dw", 0.02, 0.03, 0.042), ("pu_dw", 0.07, 0.08, F),
                               ("om_pu", 0.08, 0.08, 0.024), ("none", 0.018, 0.018, 0.027)]}
    df = make_rows(spec, protocol="scannet_snippets", dataset="scannet", metric="sim3_ate", length=30)
    t = table_iii(pd.concat([df, make_rows(KITTI)], ignore_index=True))
    assert t.rows == ROW_LABELS[1:]
    assert t.columns == ["0144_00", "0559_01"]
    assert t.mean[0].tolist() == pytest.approx([0.015, 0.021])
    assert math.isnan(t.mean[2, 1]) and t.n_failed[2, 1] == 1
    assert t.bold[:, 0].tolist() == [True, False, False, False, False]
    assert t.bold[:, 1].tolist() == [True, False, False, False, False]
    assert r"0144\_00" in t.to_latex()
    assert table_iii(make_rows(KITTI)) is None


def seg_rows(counts):
    recs = []
    for (seq, start, labels, cls), (tp, fp, fn) in counts.items():
        recs.append(dict(protocol="scannet_snippets", sequence=seq, start=start, method="frontend", setting="full",
                         labels=labels, cls=cls, tp=tp, fp=fp, fn=fn))
    return pd.DataFrame.from_records(recs)


SEG = {
    ("0144_00", 0, "raw", 0): (10, 0, 10), ("0144_00", 0, "raw", 1): (0, 5, 0),
    ("0144_00", 30, "raw", 0): (30, 10, 0), ("0144_00", 30, "raw", 2): (0, 0, 0),
    ("0144_00", 0, "fused", 0): (15, 0, 5), ("0144_00", 0, "fused", 1): (1, 4, 0),
    ("0144_00", 30, "fused", 0): (30, 5, 5), ("0144_00", 30, "fused", 2): (0, 0, 0),
    ("0559_01", 0, "raw", 3): (8, 2, 0), ("0559_01", 0, "fused", 3): (8, 2, 0),
}


def hand_miou(counts, seq, labels):
    per = {}
    for (q, _, lab, cls), (tp, fp, fn) in counts.items():
        if q == seq and lab == labels:
            a = per.setdefault(cls, [0, 0, 0])
            a[0] += tp
            a[1] += fp
            a[2] += fn
    ious = [tp / (tp + fp + fn) for tp, fp, fn in per.values() if tp + fp + fn > 0]
    return 100.0 * sum(ious) / len(ious)


def test_table_iv_miou_from_counts():
    other = seg_rows({("0144_00", 0, "raw", 0): (0, 100, 100)}).assign(setting="none")
    t = table_iv(pd.concat([seg_rows(SEG), other], ignore_index=True))
    assert t.rows == ["Raw (%)", "Fused (%)"]
    assert t.columns == ["0144_00", "0559_01"]
    # raw 0144_00: class 0 -> 40 / 60, class 1 -> 0 / 5, class 2 has no pixels
    assert t.mean[0, 0] == pytest.approx(100.0 * (40 / 60 + 0.0) / 2)
    for i, lab in enumerate(["raw", "fused"]):
        for j, seq in enumerate(t.columns):
            assert t.mean[i, j] == pytest.approx(hand_miou(SEG, seq, lab))
    assert t.bold.tolist() == [[False, True], [True, True]]  # 0559_01 tie
    md = t.to_markdown()
    assert f"| Raw (%) | {hand_miou(SEG, '0144_00', 'raw'):.2f} | **80.00** |" in md
    assert f"**{hand_miou(SEG, '0144_00', 'fused'):.2f}**" in md
    assert t.n[0, 0] == 2
    assert table_iv(None) is None
    assert table_iv(seg_rows(SEG).assign(protocol="kitti_snippets")) is None


def test_empty_inputs_give_none():
    empty = make_rows({})
    assert table_i(empty) is None and table_ii(empty) is None and table_iii(empty) is None
    assert build_tables(empty, None) == []
    assert "No tables" in format_all_markdown([])


def test_write_tables_and_read_back(tmp_path, kitti_df):
    df = kitti_df
    csv = tmp_path / "snippets.csv"
    df.to_csv(csv, index=False)
    seg_csv = tmp_path / "segmentation.csv"
    seg_rows(SEG).to_csv(seg_csv, index=False)
    back = read_snippets(csv)
    assert back["sequence"].tolist()[:1] == ["09"]
    assert set(back.loc[back["method"] == "orb_short", "setting"]) == {""}
    out = tmp_path / "tables"
    paths = write_tables(back, read_segmentation(seg_csv), out)
    assert set(paths) == {"table1", "table2", "table4", "tables"}
    for name in ("table1", "table2", "table4"):
        assert [p.name for p in paths[name]] == [f"{name}.md", f"{name}.tex", f"{name}.csv"]
        assert all(p.is_file() and p.stat().st_size > 0 for p in paths[name])
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temp files left
    allmd = (out / "tables.md").read_text(encoding="utf-8")
    assert "Table I:" in allmd and "Table II:" in allmd and "Table IV:" in allmd and "Table III:" not in allmd
    assert (out / "table1.md").read_text(encoding="utf-8") == table_i(df).to_markdown()
    t1 = pd.read_csv(out / "table1.csv", dtype={"column": str})
    assert t1["mean"].to_numpy() == pytest.approx(table_i(df).mean.ravel(), nan_ok=True)


def test_compare_runs_differences():
    a = make_rows({("frontend", "full"): {"09": [0.02, 0.04, F]}, ("orb_short", ""): {"09": [0.1]}})
    b = make_rows({("frontend", "full"): {"09": [0.05, 0.07, 0.03]}, ("frontend", "none"): {"09": [0.2]}})
    c = compare_runs(a, b)
    assert list(c[["method", "setting"]].itertuples(index=False, name=None)) == [
        ("orb_short", ""), ("frontend", "full"), ("frontend", "none")]
    full = c[(c["method"] == "frontend") & (c["setting"] == "full")].iloc[0]
    assert full["zhou_ate_a"] == pytest.approx(0.03)
    assert full["zhou_ate_b"] == pytest.approx(0.05)
    assert full["zhou_ate_diff"] == pytest.approx(0.02)
    assert full["sim3_ate_diff"] == pytest.approx(2 * 0.05 - 2 * 0.03)
    assert (full["n_a"], full["n_b"], full["failed_a"], full["failed_b"]) == (3, 3, 1, 0)
    orb = c[c["method"] == "orb_short"].iloc[0]
    assert math.isnan(orb["zhou_ate_b"]) and math.isnan(orb["zhou_ate_diff"]) and orb["n_b"] == 0
    none = c[c["setting"] == "none"].iloc[0]
    assert none["zhou_ate_b"] == pytest.approx(0.2) and math.isnan(none["zhou_ate_a"])
