"""The network shipped in the package (``network:kitti-small``): its file is the one recorded (checksum, size), it
predicts the shapes and ranges the front-end needs, one real frame's prediction agrees with a committed reference
computed from the float32 training checkpoint (so float16 shipping keeps its accuracy), it serves ``run`` on a KITTI
folder by default, and bad names and damaged files are one-line errors with exit status 2."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from click.testing import CliRunner
from frontend_eval.cli.main import main

from frontend_eval.datasets import open_dataset
from frontend_eval.errors import ConfigError, DataError
from frontend_eval.models import registry
from frontend_eval.models.registry import DEFAULT_KITTI, SHIPPED, resolve_shipped, sha256_of
from frontend_eval.networks.checkpoint import build_network, load_checkpoint
from frontend_eval.predictors.factory import make_predictor
from tests.support.layouts import write_kitti_odometry

REFERENCE = Path(__file__).resolve().parents[1] / "data" / "kitti_small_reference"
MODEL = SHIPPED[DEFAULT_KITTI]


def _frame() -> np.ndarray:
    """The committed reference frame (KITTI 07 frame 130, never trained on), gray uint8 at 128x416."""
    img = cv2.imread(str(REFERENCE / "frame.png"), cv2.IMREAD_UNCHANGED)
    assert img is not None and img.shape == MODEL.resolution
    return img


def _net():
    return build_network(load_checkpoint(resolve_shipped(DEFAULT_KITTI)))


def _predict(net, gray: np.ndarray) -> dict[str, np.ndarray]:
    x = torch.from_numpy(gray.astype(np.float32) / 255.0)[None, None].expand(1, 3, *gray.shape).contiguous()
    with torch.no_grad():
        out = net(x)
    return {k: v[0, 0].numpy() for k, v in out.items()}


def test_shipped_file_is_the_recorded_one():
    """SHA-256 as recorded, at most 20 MB, float16 weights, a depth checkpoint at 128x416, a model card beside it."""
    assert MODEL.path.is_file()
    assert sha256_of(MODEL.path) == MODEL.sha256
    assert MODEL.path.stat().st_size <= 20e6
    data = load_checkpoint(MODEL.path)
    assert data["model"] == "depth" and tuple(data["resolution"]) == MODEL.resolution
    assert {v.dtype for v in data["state_dict"].values() if v.is_floating_point()} == {torch.float16}
    assert "optimizer" not in data and "pose_state_dict" not in data
    card = (MODEL.path.parent / MODEL.card).read_text()
    assert MODEL.sha256 in card and "CC BY-NC-SA" in card


def test_prediction_shapes_and_ranges_on_a_real_frame():
    """Inverse depth finite, in DispNet's (0.01, 10.01) 1/m and metric-looking (median depth 3-60 m); mask in [0, 1];
    nearer at the bottom of the image (the road) than at the top."""
    out = _predict(_net(), _frame())
    inv, mask = out["disp"], out["mask"]
    assert inv.shape == MODEL.resolution and mask.shape == MODEL.resolution
    assert np.isfinite(inv).all() and inv.min() > 0.01 and inv.max() < 10.01
    assert 3.0 < float(np.median(1.0 / inv)) < 60.0
    assert mask.min() >= 0.0 and mask.max() <= 1.0
    assert np.median(inv[-16:]) > 2 * np.median(inv[:16])


def test_one_frame_matches_the_float32_reference():
    """The shipped float16 weights against the float32 training checkpoint's prediction of the same frame (computed
    once by scripts/cnn/ship.py --reference): inverse depth within 2 % (log), mask within 0.02."""
    ref = np.load(REFERENCE / "reference.npz")
    out = _predict(_net(), _frame())
    assert np.abs(np.log(out["disp"]) - np.log(ref["inv_depth"].astype(np.float32))).max() < 0.02
    assert np.abs(out["mask"] - ref["mask"].astype(np.float32)).max() < 0.02


@pytest.fixture(scope="module")
def kitti_folder(tmp_path_factory):
    """A 3-frame KITTI odometry folder at 128x416 (the reference frame, shifted), no ground truth depth."""
    root = tmp_path_factory.mktemp("kitti_user")
    write_kitti_odometry(root, seq="05", n=3, hw=MODEL.resolution, P0=(240.0, 240.0, 208.0, 64.0))
    img = _frame()
    for i in range(3):
        cv2.imwrite(str(root / "sequences" / "05" / "image_0" / f"{i:06d}.png"), np.roll(img, 2 * i, axis=1))
    return root


def test_network_kitti_small_is_a_predictor(kitti_folder):
    seq = open_dataset(kitti_folder).sequence("05")
    p = make_predictor("network:kitti-small", seq)
    assert p.name == "network:kitti-small"
    pred = p.predict(seq, [0, 2])
    assert pred.inv_depth.shape == (2, *MODEL.resolution) and pred.inlier_prob.shape == (2, *MODEL.resolution)
    assert p.provenance()["depth"]["path"] == str(MODEL.path.resolve())


def test_run_on_a_kitti_folder_uses_the_shipped_network_and_says_so(kitti_folder):
    from frontend_eval.cli.common import default_predictor

    ds = open_dataset(kitti_folder)
    assert default_predictor(str(kitti_folder), ds, [], announce=False) == "network:kitti-small"


def test_track_on_a_kitti_folder_uses_the_shipped_network_too(kitti_folder, tmp_path):
    res = CliRunner().invoke(main, ["track", "--data", str(kitti_folder), "--out", str(tmp_path / "t")])
    assert res.exit_code == 0, res.output
    assert "no --predictor given" in res.stderr and "network:kitti-small predicts" in res.stderr
    assert "predictor network:kitti-small" in res.stderr
    assert len((tmp_path / "t" / "poses.txt").read_text().splitlines()) == 3


def test_a_synthetic_street_keeps_the_simulated_default(tmp_path):
    from frontend_eval.cli.common import default_predictor
    from frontend_eval.datasets import synthetic

    synthetic.generate("street", tmp_path, frames=2, seed=1, height=64, width=208)
    assert default_predictor(str(tmp_path), open_dataset(tmp_path), []) == "simulated"


def test_unknown_name_lists_the_shipped_ones(kitti_folder, tmp_path):
    with pytest.raises(ConfigError, match="kitti-small"):
        make_predictor("network:kitti-huge")
    res = CliRunner().invoke(main, ["run", "--data", str(kitti_folder), "--predictor", "network:kitti-huge",
                                    "--out", str(tmp_path / "r"), "--quiet"])
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "kitti-huge" in lines[0] and "kitti-small" in lines[0], res.stderr


def test_resolution_mismatch_says_what_to_set(kitti_folder):
    seq = open_dataset(kitti_folder, size=(64, 208)).sequence("05")
    with pytest.raises(DataError, match="dataset.height: 128 and dataset.width: 416"):
        make_predictor("network:kitti-small", seq)


def test_other_input_channels_are_named(tmp_path):
    data = load_checkpoint(MODEL.path)
    w = data["state_dict"]["conv1.0.weight"]
    data["state_dict"]["conv1.0.weight"] = w[:, :1].contiguous()
    bad = tmp_path / "one_channel.pt"
    torch.save({k: v for k, v in data.items() if k != "path"}, bad)
    with pytest.raises(DataError, match="1 input channels"):
        build_network(load_checkpoint(bad))


def test_damaged_shipped_file_and_corrupt_checkpoints_are_one_line(kitti_folder, tmp_path, monkeypatch):
    damaged = tmp_path / "models"
    damaged.mkdir()
    raw = MODEL.path.read_bytes()
    (damaged / MODEL.file).write_bytes(raw[: len(raw) // 2])
    monkeypatch.setattr(registry, "HERE", damaged)
    with pytest.raises(DataError, match="damaged"):
        resolve_shipped(DEFAULT_KITTI)
    monkeypatch.undo()
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(raw[:4096])
    for spec in (f"network:{corrupt}",):
        res = CliRunner().invoke(main, ["run", "--data", str(kitti_folder), "--predictor", spec,
                                        "--out", str(tmp_path / "r2"), "--quiet"])
        assert res.exit_code == 2, res.output
        lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and "corrupt.pt" in lines[0], res.stderr
    shutil.rmtree(damaged)
