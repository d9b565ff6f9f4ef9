"""``frontend-eval track`` end to end on a synthetic street: the files it writes and what they hold."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from frontend_eval.cli.main import main

from frontend_eval.datasets import open_dataset
from frontend_eval.datasets.synthetic import generate
from frontend_eval.reporting.pointcloud import read_ply

pytestmark = pytest.mark.pipeline  # end to end: CI runs these again with FRONTEND_EVAL_NATIVE=0


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    root = tmp_path_factory.mktemp("street")
    generate("street", root, frames=14, seed=5)
    return root


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_track_writes_poses_status_keyframes_and_pointclouds(street, tmp_path):
    out = tmp_path / "trk"
    res = invoke("track", "--data", street, "--setting", "full", "--predictor", "simulated", "--frames", 12,
                 "--start", 1, "--out", out)
    assert res.exit_code == 0, res.output
    seq = open_dataset(street).sequence("street_s5")
    rows = np.loadtxt(out / "poses.txt")
    assert rows.shape == (12, 12)
    # the first pose is the ground truth of frame 1; the others are estimates close to it (a few cm)
    np.testing.assert_allclose(rows[0].reshape(3, 4), seq.poses[1][:3], atol=1e-6)
    est = rows.reshape(-1, 3, 4)[:, :, 3]
    err = np.linalg.norm(est - seq.poses[1:13, :3, 3], axis=1)
    assert err.max() < 0.5, err
    status = pd.read_csv(out / "status.csv", keep_default_na=False)
    assert list(status.columns) == ["frame", "keyframe", "valid_ratio", "photometric_error", "iterations", "a", "b",
                                    "failed", "reason"]
    assert status.frame.tolist() == list(range(1, 13)) and bool(status.keyframe[0])
    kf_files = sorted((out / "keyframes").glob("*.npz"))
    assert [int(p.stem) for p in kf_files] == status.frame[status.keyframe].tolist()
    kf = np.load(kf_files[0])
    for key in ("mu", "sigma2", "inlier_prob", "prior_inlier_prob", "prior_mu", "raw_labels", "fused_labels",
                "T_w_kf", "K"):
        assert key in kf.files
    assert kf["mu"].shape == (128, 416) and np.all((kf["inlier_prob"] >= 0) & (kf["inlier_prob"] <= 1))
    np.testing.assert_allclose(kf["T_w_kf"], seq.poses[1], atol=1e-6)
    cloud = read_ply(out / "pointcloud.ply")
    sem = read_ply(out / "pointcloud_semantic.ply")
    assert len(cloud["points"]) > 10000 and len(sem["labels"]) == len(cloud["points"])
    # points of the first keyframe lie at their ground-truth depth: reproject a few into frame 1 and compare
    K, T = kf["K"], kf["T_w_kf"]
    Xc = (np.linalg.inv(T) @ np.c_[cloud["points"][:2000], np.ones(2000)].T)[:3]
    uv = (K @ Xc)[:2] / Xc[2]
    u, v = np.round(uv).astype(int)
    inside = (u >= 0) & (u < 416) & (v >= 0) & (v < 128)
    gt_depth = seq[1].depth[v[inside], u[inside]]
    ok = gt_depth > 0
    rel = np.abs(Xc[2][inside][ok] - gt_depth[ok]) / gt_depth[ok]
    assert np.median(rel) < 0.15  # within the simulated CNN's depth error level
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 12 and summary["setting"] == "full" and summary["keyframes"] == len(kf_files)


@pytest.mark.parametrize("args,needle", [
    (["--setting", "fulll"], "unknown setting 'fulll'"),
    (["--predictor", "oracle"], "oracle"),
    (["--start", 40], "--start 40"),
    (["--device", "cuda:7"], "cuda"),
])
def test_track_bad_choices_exit_2(street, tmp_path, args, needle):
    res = invoke("track", "--data", street, "--out", tmp_path / "x", *args)
    if needle == "cuda" and res.exit_code == 0:
        pytest.skip("a CUDA device is present")
    assert res.exit_code == 2, res.output
    assert needle in res.output and "Traceback" not in res.output


def test_track_unknown_config_key_is_named(street, tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("frontend:\n  posterior:\n    z_range: 3\n")
    res = invoke("track", "--data", street, "--config", cfg, "--out", tmp_path / "x")
    assert res.exit_code == 2 and "'frontend.posterior.z_range'" in res.output
