"""The CLI end to end: info, synth, evaluate, and one-line errors with exit status 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from frontend_eval.cli.main import main

from tests.support import KITTI_SAMPLE as SAMPLE
from tests.support import needs

needs_sample = needs(SAMPLE)


def run(*args: str):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def sfmlearner_ate(gtruth_xyz: np.ndarray, pred_xyz: np.ndarray) -> float:
    """SfMLearner's compute_ate, written out here independently of the package."""
    offset = gtruth_xyz[0] - pred_xyz[0]
    pred = pred_xyz + offset[None, :]
    scale = np.sum(gtruth_xyz * pred) / np.sum(pred ** 2)
    err = pred * scale - gtruth_xyz
    return float(np.sqrt(np.sum(err ** 2)) / gtruth_xyz.shape[0])


def kitti_rows(path: Path) -> np.ndarray:
    rows = np.loadtxt(path).reshape(-1, 3, 4)
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3, :] = rows
    return T


def write_rows(path: Path, T: np.ndarray) -> None:
    np.savetxt(path, T[:, :3, :].reshape(len(T), 12), fmt="%.12e")


@needs_sample
def test_info_json_on_real_kitti_sample():
    res = run("info", SAMPLE, "--json")
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["kind"] == "kitti_odometry"
    (seq,) = out["sequences"]
    assert seq["name"] == "turn_51"
    assert seq["frames"] == 51
    assert (seq["height"], seq["width"]) == (128, 416)
    assert seq["has_poses"] is True
    # P0 of the sample scaled to 416x128 by hand.
    assert seq["fx"] == pytest.approx(718.856 * 416 / 1241, rel=1e-9)
    assert seq["fy"] == pytest.approx(718.856 * 128 / 376, rel=1e-9)
    assert seq["cx"] == pytest.approx(607.1928 * 416 / 1241, rel=1e-9)
    assert seq["cy"] == pytest.approx(185.2157 * 128 / 376, rel=1e-9)


@pytest.mark.parametrize("scene,kind,hw", [("street", "kitti_odometry", (128, 416)), ("room", "scannet", (240, 320))])
def test_synth_then_info(tmp_path, scene, kind, hw):
    out = tmp_path / scene
    res = run("synth", "--scene", scene, "--frames", 6, "--seed", 1, out)
    assert res.exit_code == 0, res.output
    res = run("info", out, "--json")
    assert res.exit_code == 0, res.output
    info = json.loads(res.stdout)
    assert info["kind"] == kind
    (seq,) = info["sequences"]
    assert seq["frames"] == 6
    assert (seq["height"], seq["width"]) == hw
    assert seq["has_poses"] and seq["has_depth"] and seq["has_semantics"]
    res = run("info", out)  # the table form
    assert res.exit_code == 0 and seq["name"] in res.output


def test_synth_no_traffic(tmp_path):
    """--no-traffic renders the street with no moving-object pixel; on the room it is a usage error (exit 2)."""
    res = run("synth", "--scene", "street", "--frames", 2, "--seed", 1, "--height", 32, "--width", 104,
              "--no-traffic", tmp_path / "s")
    assert res.exit_code == 0, res.output
    seq = tmp_path / "s" / "sequences" / "street_s1"
    assert json.loads((seq / "synthetic.json").read_text())["traffic"] is False
    assert not any(cv2.imread(str(f), cv2.IMREAD_UNCHANGED).any() for f in (seq / "dynamic_gt").glob("*.png"))
    res = run("synth", "--scene", "room", "--frames", 2, "--no-traffic", tmp_path / "r")
    assert res.exit_code == 2 and "--no-traffic" in res.output


@needs_sample
def test_evaluate_ground_truth_against_itself_is_zero():
    gt = SAMPLE / "poses" / "turn_51.txt"
    res = run("evaluate", "--gt", gt, "--est", gt, "--json")
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["n_snippets"] == 47
    for key in ("zhou_ate_mean", "zhou_ate_std", "sim3_ate_rmse", "se3_ate_rmse"):
        assert abs(out[key]) < 1e-9, key
    text = run("evaluate", "--gt", gt, "--est", gt).output
    assert "mean 0.000000  std 0.000000" in text


@needs_sample
def test_evaluate_perturbed_sample_matches_sfmlearner_formula(tmp_path):
    gt_path = SAMPLE / "poses" / "turn_51.txt"
    gt = kitti_rows(gt_path)
    rng = np.random.default_rng(7)
    est = gt.copy()
    est[:, :3, 3] = 1.3 * gt[:, :3, 3] + rng.normal(scale=0.05, size=(len(gt), 3))  # scale drift + noise
    est_path = tmp_path / "est.txt"
    write_rows(est_path, est)
    out = json.loads(run("evaluate", "--gt", gt_path, "--est", est_path, "--json").stdout)

    est_read = kitti_rows(est_path)  # what the tool reads back (12-digit text)
    ates = []
    for s in range(len(gt) - 4):
        g, p = gt[s:s + 5], est_read[s:s + 5]
        g_xyz = np.stack([(np.linalg.inv(g[0]) @ T)[:3, 3] for T in g])
        p_xyz = np.stack([(np.linalg.inv(p[0]) @ T)[:3, 3] for T in p])
        ates.append(sfmlearner_ate(g_xyz, p_xyz))
    assert out["n_snippets"] == 47
    assert out["zhou_ate_mean"] == pytest.approx(np.mean(ates), rel=1e-12, abs=1e-15)
    assert out["zhou_ate_std"] == pytest.approx(np.std(ates), rel=1e-9, abs=1e-15)
    assert out["zhou_ate_mean"] > 0.001


@needs_sample
def test_evaluate_tum_format_matches_kitti_format(tmp_path):
    gt = kitti_rows(SAMPLE / "poses" / "turn_51.txt")
    est = gt.copy()
    est[:, :3, 3] *= 0.7
    est[:, 0, 3] += np.linspace(0, 0.5, len(gt))
    from frontend_eval.trajectory_io import write_tum_trajectory

    t = np.arange(len(gt)) * 0.1
    write_tum_trajectory(tmp_path / "gt.tum", t, gt)
    write_tum_trajectory(tmp_path / "est.tum", t + 0.003, est)  # within the 0.02 s association window
    write_rows(tmp_path / "gt.txt", gt)
    write_rows(tmp_path / "est.txt", est)
    a = json.loads(run("evaluate", "--gt", tmp_path / "gt.txt", "--est", tmp_path / "est.txt", "--json").stdout)
    b = json.loads(run("evaluate", "--gt", tmp_path / "gt.tum", "--est", tmp_path / "est.tum", "--format", "tum",
                       "--json").stdout)
    assert a["n_snippets"] == b["n_snippets"] == 47
    for key in ("zhou_ate_mean", "sim3_ate_rmse", "se3_ate_rmse"):
        assert b[key] == pytest.approx(a[key], rel=1e-6, abs=1e-9)


def test_evaluate_bad_inputs_give_one_line_and_exit_2(tmp_path):
    good = tmp_path / "gt.txt"
    write_rows(good, np.tile(np.eye(4), (6, 1, 1))
               + np.pad(np.arange(6)[:, None, None] * np.eye(4)[None, :, 3:], ((0, 0), (0, 0), (3, 0))))
    short = tmp_path / "short.txt"
    write_rows(short, np.tile(np.eye(4), (4, 1, 1)))
    broken = tmp_path / "broken.txt"
    broken.write_text(good.read_text().splitlines()[0] + "\n1 2 three 4 5 6 7 8 9 10 11 12\n")
    cases = [
        (["--gt", good, "--est", tmp_path / "missing.txt"], "missing.txt"),
        (["--gt", good, "--est", short], "short.txt"),
        (["--gt", good, "--est", broken], "broken.txt:2"),
        (["--gt", good, "--est", good, "--format", "tum"], "gt.txt:1"),
    ]
    for args, needle in cases:
        res = CliRunner().invoke(main, ["evaluate", *map(str, args)])
        assert res.exit_code == 2, (args, res.output)
        lines = [ln for ln in res.output.splitlines() if ln.strip()]
        assert len(lines) == 1 and needle in lines[0], res.output
        assert "Traceback" not in res.output


def test_console_script_reports_bad_folder_with_exit_2(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "frontend_eval.cli.main", "info", str(tmp_path)],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert str(tmp_path) in proc.stderr and "Traceback" not in proc.stderr


def test_library_log_lines_are_printed_on_the_terminal_as_the_commands_print(capsys):
    """The CLI's one handler on the ``frontend_eval`` logger: an INFO line as it is, a WARNING after 'warning: ',
    on the stderr of the moment; a raised level hides INFO, a prefix goes before INFO; nothing from other loggers."""
    import logging

    from frontend_eval.cli.common import log_to_terminal, terminal_log

    log_to_terminal()
    log_to_terminal()
    package = logging.getLogger("frontend_eval")
    assert sum(h.get_name() == "frontend-eval terminal" for h in package.handlers) == 1
    log = logging.getLogger("frontend_eval.sweep.store")
    log.info("%s: rebuilt from %s parts", "/r", 4)
    log.warning("/r: could not write the partial tables")
    log.debug("not shown")
    with terminal_log(logging.WARNING):
        log.info("rendering ... (once)")
        log.warning("still shown")
    with terminal_log(prefix="warning: "):
        log.info("/r: a note on a compared run")
    log.info("back to plain")
    logging.getLogger("elsewhere").warning("not the package's")
    assert capsys.readouterr().err.splitlines() == [
        "/r: rebuilt from 4 parts", "warning: /r: could not write the partial tables", "warning: still shown",
        "warning: /r: a note on a compared run", "back to plain"]
