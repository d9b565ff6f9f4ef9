"""``frontend-eval pseudo-labels``: windows, the files it writes and how training reads them (frames without a label
skipped), labels with ORB poses against the renderer's depth, resuming and bad input; on real frames, agreement
with the shared MVS prior that was made with the true poses."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from frontend_eval.cli.main import main

from frontend_eval.datasets import open_dataset
from frontend_eval.errors import DataError
from frontend_eval.mvs.pseudo_labels import MANIFEST, PseudoLabelParams, label_frame, unlabelled_frames, window
from frontend_eval.training.labels import DepthLabelFrames, FileDepthLabels
from tests.support import KITTI_07, needs

H, W = 128, 416


def test_windows_stay_inside_the_sequence():
    assert window(0, 10, 1) == [0, 1, 2]
    assert window(5, 10, 1) == [4, 5, 6]
    assert window(9, 10, 2) == [5, 6, 7, 8, 9]
    assert window(1, 2, 1) == [0, 1]
    with pytest.raises(ValueError, match="radius"):
        PseudoLabelParams(radius=0)
    with pytest.raises(ValueError, match="poses"):
        PseudoLabelParams(poses="lidar")


@pytest.fixture(scope="module")
def street(street5):
    """The suite's 5-frame synthetic street at 128x416 (depth ground truth, exact poses; tests/conftest.py)."""
    return street5


@pytest.fixture(scope="module")
def labelled(street, tmp_path_factory):
    """``frontend-eval pseudo-labels`` with ORB poses on frames 1-3 of the street, 2 neighbours a side: (labels
    folder, CLI result). (With 1 a side, ORB's translation direction for frames 1-3 is 7 degrees off and frame 2's
    label 19% off in depth: a 3-frame window has no bundle adjustment worth the name.)"""
    out = tmp_path_factory.mktemp("pl_out")
    res = CliRunner().invoke(main, ["pseudo-labels", "--data", str(street), "--frames", "1:4", "--out", str(out),
                                    "--config", "synthetic", "--radius", "2", "--quiet"])
    return out, res


def _seq(root):
    ds = open_dataset(root, size=(H, W))
    return ds.sequence(ds.sequence_names[0])


def test_orb_pose_labels_match_the_rendered_depth_up_to_scale(street, labelled):
    """Each labelled frame: files in the files layout, conf in {0, 1}, and on the confident pixels the median-scaled
    depth within 5% (median) of the renderer's depth: ORB's unknown scale is the only difference."""
    out, res = labelled
    assert res.exit_code == 0, res.output
    seq = _seq(street)
    folder = out / seq.name
    manifest = json.loads((folder / MANIFEST).read_text())
    assert manifest["complete"] and sorted(manifest["frames"], key=int) == ["1", "2", "3"]
    assert manifest["device"] == "cpu"  # where the sweeps ran (--device; not part of the labels' parameters)
    assert "labelled" in res.output
    for i in (1, 2, 3):
        if manifest["frames"][str(i)]["reason"]:
            continue
        inv = np.load(folder / f"{i:06d}_invdepth.npy")
        conf = np.load(folder / f"{i:06d}_conf.npy")
        assert inv.shape == (H, W) and inv.dtype == np.float32 and (inv > 0).all() and np.isfinite(inv).all()
        assert set(np.unique(conf)) <= {0.0, 1.0} and conf.mean() > 0.1
        depth = seq[i].depth
        ok = (conf > 0) & (depth > 0)
        d = 1.0 / inv[ok]
        d *= np.median(depth[ok] / d)
        assert np.median(np.abs(d / depth[ok] - 1)) < 0.05
    assert sum(not v["reason"] for v in manifest["frames"].values()) >= 2


def test_a_rerun_keeps_the_labels_and_other_parameters_are_refused(street, labelled):
    out, _ = labelled
    seq = _seq(street)
    f = out / seq.name / "000002_invdepth.npy"
    before = f.stat().st_mtime_ns
    res = CliRunner().invoke(main, ["pseudo-labels", "--data", str(street), "--frames", "1:4", "--out", str(out),
                                    "--config", "synthetic", "--radius", "2", "--quiet"])
    assert res.exit_code == 0, res.output
    assert f.stat().st_mtime_ns == before
    res = CliRunner().invoke(main, ["pseudo-labels", "--data", str(street), "--frames", "1:4", "--out", str(out),
                                    "--config", "synthetic", "--radius", "3", "--quiet"])
    assert res.exit_code == 2
    assert MANIFEST in res.output and "--overwrite" in res.output


def test_training_skips_the_frames_the_manifest_says_got_no_label(street, labelled, tmp_path):
    """A label folder whose manifest records frame 0 as failed: DepthLabelFrames trains on the rest and does not ask
    for frame 0's files; a frame missing with no manifest entry is still an error naming its file."""
    import shutil

    out, _ = labelled
    seq = _seq(street)
    folder = tmp_path / "labels" / seq.name
    shutil.copytree(out / seq.name, folder)
    m = json.loads((folder / MANIFEST).read_text())
    for i in (0, 4):
        m["frames"][str(i)] = {"reason": "ORB poses failed (test)", "step": None, "confident": None, "seconds": 0}
    for i in (1, 2, 3):
        m["frames"][str(i)]["reason"] = ""
        if not (folder / f"{i:06d}_invdepth.npy").is_file():  # a frame the sweep skipped: give it a label
            np.save(folder / f"{i:06d}_invdepth.npy", np.full((H, W), 0.1, np.float32))
            np.save(folder / f"{i:06d}_conf.npy", np.ones((H, W), np.float32))
    (folder / MANIFEST).write_text(json.dumps(m))
    labels = FileDepthLabels(tmp_path / "labels")
    assert unlabelled_frames(folder) == {0: "ORB poses failed (test)", 4: "ORB poses failed (test)"}
    frames = DepthLabelFrames([seq], labels)
    assert [fi for _, fi in frames.frames] == [1, 2, 3]
    img, inv, conf = frames.batch([0])
    assert inv.shape == (1, 1, H, W)
    (folder / "000002_invdepth.npy").unlink()
    with pytest.raises(DataError, match="000002_invdepth.npy"):
        DepthLabelFrames([seq], labels)


def test_the_configs_sweep_knobs_make_the_labels(street, labelled, tmp_path):
    """predictor.multiview.sweep of --config reaches the sweep: the manifest records it, and a plane range that ends
    before the scene's inverse depths (all planes farther than 1000 frame steps) leaves too few confident pixels."""
    import yaml

    out, _ = labelled
    config = tmp_path / "far_planes.yaml"
    sweep = {"planes": 16, "min_inv_depth": 0.0001, "max_inv_depth": 0.001}
    config.write_text(yaml.safe_dump({"dataset": {"height": H, "width": W},
                                      "predictor": {"multiview": {"sweep": sweep}}}))
    res = CliRunner().invoke(main, ["pseudo-labels", "--data", str(street), "--frames", "2:3", "--out",
                                    str(tmp_path / "far"), "--config", str(config), "--radius", "2", "--quiet"])
    assert res.exit_code == 0, res.output
    seq = _seq(street)
    manifest = json.loads((tmp_path / "far" / seq.name / MANIFEST).read_text())
    recorded = manifest["source"]["params"]["sweep"]
    assert {k: recorded[k] for k in sweep} == sweep
    assert json.loads((out / seq.name / MANIFEST).read_text())["source"]["params"]["sweep"]["planes"] == 128
    assert "confident" in manifest["frames"]["2"]["reason"]
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"predictor": {"multiview": {"sweep": {"plane": 16}}}}))
    res = CliRunner().invoke(main, ["pseudo-labels", "--data", str(street), "--out", str(tmp_path / "bad"),
                                    "--config", str(bad), "--quiet"])
    assert res.exit_code == 2 and "plane" in res.output


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the refusal where no CUDA device is present")
def test_a_cuda_device_that_is_absent_is_refused_before_any_frame_is_labelled(tmp_path, street):
    out = tmp_path / "o"
    res = CliRunner().invoke(main, ["pseudo-labels", "--data", str(street), "--out", str(out), "--config",
                                    "synthetic", "--device", "cuda", "--quiet"])
    assert res.exit_code == 2 and "no CUDA device" in res.output and not out.exists()


def test_ground_truth_poses_on_a_sequence_without_them_is_refused(tmp_path, street):
    import shutil

    root = tmp_path / "noposes"
    shutil.copytree(street, root)
    for p in root.rglob("*"):
        if p.name in ("poses.txt", "groundtruth.txt") or p.parent.name == "poses":
            p.unlink()
    seq = _seq(root)
    if seq.poses is not None:
        pytest.skip("the synthetic layout keeps poses elsewhere")
    res = CliRunner().invoke(main, ["pseudo-labels", "--data", str(root), "--poses", "ground-truth", "--out",
                                    str(tmp_path / "o"), "--config", "synthetic", "--quiet"])
    assert res.exit_code == 2 and "no ground-truth poses" in res.output


@needs(KITTI_07, "KITTI 07 excerpt")
def test_on_real_frames_orb_pose_labels_agree_with_the_true_pose_mvs_prior():
    """KITTI 07 frames 30 and 70 (radius 2, ORB poses, no ground truth): on the pixels both call confident, the
    median-scaled depth is within 4% (median) of the shared prior's, which was made with the true poses."""
    seq = open_dataset(KITTI_07, size=(H, W)).sequence("07")
    own = open_dataset(KITTI_07, size=tuple(seq.src_hw)).sequence("07")
    params = PseudoLabelParams(radius=2)
    prior = KITTI_07 / "predictions" / "mvs_gt_poses" / "07"
    for r in (30, 70):
        frames = window(r, len(seq), 2)
        lab = label_frame(r, seq, {j: seq.gray(j) for j in frames}, {j: own.gray(j) for j in frames},
                          np.asarray(own.K, np.float64), params)
        assert lab.reason == "", lab.reason
        ref = np.load(prior / f"{r:06d}_invdepth.npy")
        both = lab.confident & (np.load(prior / f"{r:06d}_conf.npy") > 0.5)
        assert both.mean() > 0.2
        d = ref[both] / lab.inv_depth[both]  # depth ratio ours / prior's
        assert np.median(np.abs(d / np.median(d) - 1)) < 0.04
