"""``frontend-eval run`` / ``table`` / ``compare`` end to end on small synthetic sets: what the run folder holds,
every number of snippets.csv recomputed from the trajectory files it wrote (SfMLearner's formula by hand, evo for
the sim(3) ATE), resume after a kill, validation before work, and the paper's ordering of the settings."""

from __future__ import annotations

import copy

import numpy as np
import pandas as pd
import pytest
import yaml
from click.testing import CliRunner

from frontend_eval.cli.main import main
from frontend_eval.config import PRESET_OVERRIDES
from frontend_eval.datasets.synthetic import generate
from frontend_eval.reporting.tables import read_snippets
from frontend_eval.trajectory_io import read_tum_trajectory

pytestmark = pytest.mark.pipeline  # end to end: CI runs these again with FRONTEND_EVAL_NATIVE=0


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    root = tmp_path_factory.mktemp("street")
    generate("street", root, frames=24, seed=4)  # moving cars cover 6-18 % of the image (most from frame 12)
    return root


@pytest.fixture(scope="module")
def street_run(street, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "a"
    res = invoke("run", "--data", street, "--methods", "frontend", "--settings", "full,om_dw,none", "--quiet",
                 "--out", out)
    assert res.exit_code == 0, res.output
    return out, res.output


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _zhou_by_hand(gt_xyz, est_xyz):
    """SfMLearner's compute_ate written out again: shift the first positions together, fit the scale
    sum(g.p)/sum(p.p), error sqrt(sum |s p - g|^2) / L (an independent re-implementation for the check)."""
    p = est_xyz + (gt_xyz[0] - est_xyz[0])
    s = float(np.sum(gt_xyz * p) / np.sum(p * p))
    return float(np.sqrt(np.sum((s * p - gt_xyz) ** 2)) / len(gt_xyz))


def test_run_writes_rows_trajectories_tables(street_run):
    out, output = street_run
    df = read_snippets(out / "snippets.csv")
    assert len(df) == 20 * 3  # 24 frames: 20 five-frame snippets (stride 1), three settings
    assert set(df.setting) == {"full", "om_dw", "none"} and set(df.protocol) == {"kitti_snippets"}
    assert df.start.tolist() == list(range(20)) * 3
    assert not df.failed.any() and (df.keyframes == 0).all()
    for _, r in df.iterrows():
        base = out / "trajectories" / "kitti_snippets" / r.dataset / r.sequence
        _, gt = read_tum_trajectory(base / "gt" / f"{r.start:06d}.txt")
        _, est = read_tum_trajectory(base / f"frontend-{r.setting}" / f"{r.start:06d}.txt")
        assert len(gt) == len(est) == 5
        assert r.zhou_ate == pytest.approx(_zhou_by_hand(gt[:, :3, 3], est[:, :3, 3]), rel=1e-6)
        # sim(3) ATE with evo's own API on the written files
        from evo.core import metrics, sync
        from evo.tools import file_interface

        t_gt = file_interface.read_tum_trajectory_file(str(base / "gt" / f"{r.start:06d}.txt"))
        t_est = file_interface.read_tum_trajectory_file(str(base / f"frontend-{r.setting}" / f"{r.start:06d}.txt"))
        t_gt, t_est = sync.associate_trajectories(t_gt, t_est)
        t_est.align(t_gt, correct_scale=True)
        ape = metrics.APE(metrics.PoseRelation.translation_part)
        ape.process_data((t_gt, t_est))
        assert r.sim3_ate == pytest.approx(ape.get_statistic(metrics.StatisticsType.rmse), rel=1e-4, abs=1e-7)
    # the printed Table I is the mean of those numbers (population std), failed column 0
    full = df[df.setting == "full"].zhou_ate
    assert f"{full.mean():.3f} ± {full.std(ddof=0):.3f}" in output
    for name in ("table1.md", "table1.tex", "table1.csv", "table2.md", "tables.md"):
        assert (out / "tables" / name).is_file()
    assert (out / "figures" / "ate_kitti_snippets.png").is_file()
    assert (out / "figures" / "outlier_mask.png").is_file()
    assert (out / "config.yaml").is_file() and (out / "versions.json").is_file()


def test_the_papers_ordering_on_moving_cars(street_run):
    """What the paper reports (Table I), on a synthetic street with moving cars: the full system and the outlier
    mask with down-weighting both have a lower mean Zhou ATE than none (measured here: 0.0044, 0.0062, 0.0095; the
    same order on seeds 5 and 6). Where the cars cover only ~6 % of the image (this street's first 12 frames)
    O.M.+D.W. and None are within noise of each other; the mask pays where the cars cover 12-18 %."""
    df = read_snippets(street_run[0] / "snippets.csv")
    means = df.groupby("setting").zhou_ate.mean()
    assert means["full"] < means["none"] and means["om_dw"] < means["none"], means


def test_resume_after_a_kill_gives_the_same_tables(street, street_run, tmp_path, monkeypatch):
    """A run killed after two batches, resumed: only the rest is computed, and the tables are identical to an
    uninterrupted run's (the numbers are deterministic)."""
    import frontend_eval.sweep.executors as S

    out = tmp_path / "killed"
    real = S.run_unit
    calls = {"n": 0}

    def dies_on_third(ctx, unit, want_figure=False):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(ctx, unit, want_figure)

    monkeypatch.setattr(S, "run_unit", dies_on_third)
    cfg = tmp_path / "batch4.yaml"  # batches of 4 snippets: 15 units of work (5 batches x 3 settings)
    kitti = copy.deepcopy(PRESET_OVERRIDES["kitti"][1])  # what the uninterrupted run got, with smaller batches
    kitti["evaluation"]["batch_size"] = 4
    cfg.write_text(yaml.safe_dump(kitti))
    args = ["run", "--data", street, "--config", cfg, "--methods", "frontend", "--settings", "full,om_dw,none",
            "--quiet", "--out", out]
    res = invoke(*args)
    assert res.exit_code != 0
    assert len(read_snippets(out / "snippets.csv")) == 2 * 4  # two units (batches of 4 snippets) made it to disk
    monkeypatch.setattr(S, "run_unit", real)
    res = invoke(*args)  # without --resume: refused, nothing touched
    assert res.exit_code == 2 and "--resume" in res.output
    res = invoke(*args, "--resume")
    assert res.exit_code == 0, res.output
    ref = street_run[0]
    for name in ("table1.md", "table1.tex", "table2.md"):
        assert (out / "tables" / name).read_text() == (ref / "tables" / name).read_text()
    a = read_snippets(out / "snippets.csv").drop(columns="seconds")
    b = read_snippets(ref / "snippets.csv").drop(columns="seconds")
    pd.testing.assert_frame_equal(a, b)


def test_table_and_compare_commands(street_run, tmp_path):
    out = street_run[0]
    res = invoke("table", out)
    assert res.exit_code == 0 and "Table I" in res.output
    res = invoke("compare", out, out)
    assert res.exit_code == 0, res.output
    assert "zhou_ate_diff" in res.output and "0.0000" in res.output


def test_a_sequence_without_ground_truth_poses_is_tracked_not_scored(street, tmp_path):
    """A KITTI folder with no poses file (a user's own video, KITTI's test sequences 11-21): every snippet is run
    and written, the tables say "no GT" instead of counting the snippets as failed, and the warnings say so once."""
    import shutil

    root = tmp_path / "unposed"
    shutil.copytree(street, root)
    shutil.rmtree(root / "poses")
    (root / "sequences" / "street_s4" / "times.txt").unlink()
    out = tmp_path / "run"
    res = invoke("run", "--data", root, "--methods", "frontend,orb_short", "--settings", "full", "--quiet",
                 "--out", out)
    assert res.exit_code == 0, res.output
    assert res.output.count("no ground-truth poses, so its snippets are tracked") == 1
    assert res.output.count("times.txt not found") == 1  # the folder is opened several times, warned about once
    d = pd.read_csv(out / "snippets.csv")
    assert len(d) == 2 * 20 and not d["ground_truth"].any() and d["zhou_ate"].isna().all()
    n_failed = {m: int(g["failed"].sum()) for m, g in d.groupby("method")}
    table1 = (out / "tables" / "table1.md").read_text()
    assert f"| ORB (short, measured) | no GT | {n_failed['orb_short']} |" in table1
    assert f"| O.M.+P.U.+D.W. | no GT | {n_failed['frontend']} |" in table1
    assert 'A cell reading "no GT"' in table1
    tidy = pd.read_csv(out / "tables" / "table1.csv")
    assert tidy["n_unscored"].tolist() == [20 - n_failed["orb_short"], 20 - n_failed["frontend"]]
    assert f"{40 - sum(n_failed.values())} not scored: no ground truth" in res.output
    assert (out / "figures" / "ate_kitti_snippets.png").exists()
    # the whole sequence: Table II says no GT, and the trajectory and point cloud are drawn all the same
    seq_out = tmp_path / "seq"
    res = invoke("run", "--data", root, "--protocol", "sequence", "--settings", "full", "--quiet", "--out", seq_out)
    assert res.exit_code == 0, res.output
    assert "| O.M.+P.U.+D.W. | no GT | 0 |" in (seq_out / "tables" / "table2.md").read_text()
    assert (seq_out / "figures" / "trajectory_street_s4.png").is_file()
    assert list((seq_out / "figures").glob("pointcloud_street_s4_*.png"))


@pytest.mark.parametrize("args,needle", [
    (["--settings", "full,bogus"], "unknown setting 'bogus'"),
    (["--methods", "frontend,orbslam"], "unknown method 'orbslam'"),
    (["--protocol", "sequence", "--methods", "orb_short"], "orb_short runs on snippets only"),
    (["--sequences", "nope"], "no sequence 'nope'"),
    (["--predictor", "network:x.pt"], "network"),
])
def test_bad_input_fails_before_any_work(street, tmp_path, args, needle):
    out = tmp_path / "bad"
    res = invoke("run", "--data", street, "--quiet", "--out", out, *args)
    assert res.exit_code == 2, res.output
    assert needle in res.output and res.output.count("\n") <= 2
    assert not (out / "parts").exists() or not any((out / "parts").iterdir())


def test_bad_config_key_and_wrong_folder(street, tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("frontend:\n  tracking:\n    pyramid_levelz: 3\n")
    res = invoke("run", "--data", street, "--config", cfg, "--quiet", "--out", tmp_path / "x")
    assert res.exit_code == 2 and "pyramid_levelz" in res.output
    empty = tmp_path / "empty"
    empty.mkdir()
    res = invoke("run", "--data", empty, "--quiet", "--out", tmp_path / "y")
    assert res.exit_code == 2 and str(empty) in res.output


def test_predictions_folder_missing_frames(street, tmp_path):
    """files:DIR without the files of some frames: one line naming the missing file, exit 2, before any work."""
    from frontend_eval.datasets import open_dataset
    from frontend_eval.predictors import make_predictor

    seq = open_dataset(street).sequence("street_s4")
    sim = make_predictor("simulated", seq)
    pred_dir = tmp_path / "pred" / "street_s4"
    pred_dir.mkdir(parents=True)
    for i in range(len(seq) - 2):  # the last two frames (22, 23) are missing
        p = sim.predict_frame(seq, i)
        np.save(pred_dir / f"{i:06d}_invdepth.npy", p.inv_depth)
        np.save(pred_dir / f"{i:06d}_mask.npy", p.inlier_prob)
    res = invoke("run", "--data", street, "--predictor", f"files:{tmp_path / 'pred'}", "--quiet",
                 "--out", tmp_path / "z")
    assert res.exit_code == 2, res.output
    assert "000022" in res.output and "missing" in res.output


def test_workers_give_the_same_rows(street, street_run, tmp_path):
    out = tmp_path / "w2"
    res = invoke("run", "--data", street, "--methods", "frontend", "--settings", "full,om_dw,none", "--quiet",
                 "--workers", "2", "--out", out)
    assert res.exit_code == 0, res.output
    a = read_snippets(out / "snippets.csv").drop(columns="seconds")
    b = read_snippets(street_run[0] / "snippets.csv").drop(columns="seconds")
    pd.testing.assert_frame_equal(a, b)


def test_sequence_protocol(street, tmp_path):
    """--protocol sequence: each sequence end to end, its sim(3) ATE recomputed with evo from the written
    trajectory, t_rel undefined on a 24 m street (KITTI segments start at 100 m), the trajectory plot and the
    rendered point cloud, and Table II from the whole-sequence rows."""
    from frontend_eval.evaluation.ate import sim3_ate

    out = tmp_path / "seq"
    res = invoke("run", "--data", street, "--protocol", "sequence", "--settings", "full,none", "--quiet",
                 "--out", out)
    assert res.exit_code == 0, res.output
    df = read_snippets(out / "snippets.csv")
    assert len(df) == 2 and set(df.protocol) == {"sequence"} and (df.snippet_length == 24).all()
    for _, r in df.iterrows():
        base = out / "trajectories" / "sequence" / r.dataset / r.sequence
        _, gt = read_tum_trajectory(base / "gt" / "000000.txt")
        _, est = read_tum_trajectory(base / f"frontend-{r.setting}" / "000000.txt")
        assert r.sim3_ate == pytest.approx(sim3_ate(gt, est).rmse, rel=1e-6)
        assert np.isnan(r.t_rel)
        assert (out / "sequences" / r.dataset / r.sequence / r.setting / "pointcloud.ply").is_file()
    assert (out / "figures" / "trajectory_street_s4.png").is_file()
    assert list((out / "figures").glob("pointcloud_street_s4_*.png"))
    assert "whole-sequence" in (out / "tables" / "table2.md").read_text()


def test_scannet_protocol_miou_from_the_counts(tmp_path_factory, tmp_path):
    """Long snippets (here 10 frames) of a synthetic room: the ScanNet-style rows (aligned ATE, mIoU raw and
    fused), and Table IV equal to the mIoU recomputed by hand from segmentation.csv's per-class counts."""
    room = tmp_path_factory.mktemp("room")
    generate("room", room, frames=20, seed=3)
    out = tmp_path / "room"
    res = invoke("run", "--data", room, "--snippet-length", 10, "--settings", "full", "--methods", "frontend",
                 "--quiet", "--out", out)
    assert res.exit_code == 0, res.output
    df = read_snippets(out / "snippets.csv")
    assert len(df) == 2 and set(df.protocol) == {"scannet_snippets"} and np.isfinite(df.sim3_ate).all()
    seg = pd.read_csv(out / "segmentation.csv", dtype={"sequence": str})
    for labels, col in (("raw", "miou_raw"), ("fused", "miou_fused")):
        for start in (0, 10):
            s = seg[(seg.labels == labels) & (seg.start == start)]
            miou = np.mean(s.tp / (s.tp + s.fp + s.fn))
            assert df[df.start == start][col].item() == pytest.approx(miou, rel=1e-9)
        s = seg[seg.labels == labels].groupby("cls")[["tp", "fp", "fn"]].sum()
        pct = 100 * np.mean(s.tp / (s.tp + s.fp + s.fn))
        assert f"{pct:.2f}" in (out / "tables" / "table4.md").read_text()


def test_embedded_default_prints_tables_i_to_iv(tmp_path, monkeypatch):
    """`frontend-eval run` with no --data: renders the embedded sets into the cache (here shrunk to a few frames)
    and prints Tables I-IV; a second run reuses the rendered sets."""
    import frontend_eval.sweep.embedded as E

    monkeypatch.setenv("FRONTEND_EVAL_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(E, "STREET", (("street", 1, 6, (256, 832)),))
    monkeypatch.setattr(E, "ROOM", (("room", 1, 31, None),))
    monkeypatch.chdir(tmp_path)
    res = invoke("run", "--quiet")
    assert res.exit_code == 0, res.output
    assert "rendering" not in res.output  # --quiet: no progress lines
    for title in ("Table I:", "Table II:", "Table III:", "Table IV:"):
        assert title in res.output
    assert "ORB (short, measured)" in res.output
    df = read_snippets(tmp_path / "runs" / "embedded" / "snippets.csv")
    assert set(df.protocol) == {"kitti_snippets", "scannet_snippets"}
    assert len(df) == 2 * 6 + 1 * 6  # street: 2 snippets x (5 settings + ORB); room: 1 snippet x (5 + ORB)
    sets = tmp_path / "cache" / "embedded" / f"v{E.VERSION}"
    stamp = (sets / "street" / ".complete").stat().st_mtime
    (sets / "room" / ".complete").unlink()  # as an interrupted render leaves it: rendered again, saying so
    res = invoke("run", "--settings", "full", "--methods", "frontend", "--out", tmp_path / "again")
    assert res.exit_code == 0, res.output
    assert (sets / "street" / ".complete").stat().st_mtime == stamp
    assert f"rendering the embedded room set (1 sequences) into {sets / 'room'} (once)" in res.output
    assert "rendering the embedded street set" not in res.output and (sets / "room" / ".complete").is_file()
    assert sorted(p.name for p in sets.iterdir()) == ["room", "street"]  # no temporary folder left
