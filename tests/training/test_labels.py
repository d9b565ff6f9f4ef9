"""Depth learned from per-frame labels (``training.supervision: labels``): the silog loss and the mask target against
hand-derived values, photometric augmentation, the label readers, frame ranges, and a tiny run end to end whose
checkpoint serves the network predictor and whose depth error falls."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
import torch
from click.testing import CliRunner
from frontend_eval.cli.main import main

from frontend_eval.datasets import open_dataset, synthetic
from frontend_eval.errors import ConfigError, DataError
from frontend_eval.predictors.files import write_frame
from frontend_eval.predictors.network import NetworkPredictor
from frontend_eval.training import TrainingParams, train
from frontend_eval.training.augment import gaussian_kernel, photometric_augment
from frontend_eval.training.labels import (
    DepthLabelFrames,
    FileDepthLabels,
    GroundTruthDepthLabels,
    frame_range,
    make_depth_labels,
    restrict_frames,
)
from frontend_eval.training.supervised import mask_target, silog

H, W = 64, 208


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    """A 12-frame synthetic street at 64x208 (depth ground truth)."""
    root = tmp_path_factory.mktemp("label_street")
    synthetic.generate("street", root, frames=12, seed=6, height=H, width=W)
    return root


def _seq(root):
    ds = open_dataset(root, size=(H, W))
    return ds.sequence(ds.sequence_names[0])


# -- the math ---------------------------------------------------------------------------------------------------


def test_silog_of_a_constant_log_error_is_its_unexplained_share():
    """e = c everywhere: sqrt(c^2 - lam c^2) = |c| sqrt(1 - lam); lam = 1 is blind to scale, lam = 0 is log L2."""
    label = torch.rand(2, 1, 4, 5) + 0.5
    w = torch.ones_like(label)
    c = 0.3
    for lam in (0.0, 0.5, 0.85):
        got = float(silog(label.log() + c, label.log(), w, lam))
        assert got == pytest.approx(c * math.sqrt(1 - lam), rel=1e-5)
    assert float(silog(label.log() * 1.0 + c, label.log(), w, 1.0)) < 1e-3


def test_silog_weights_drop_pixels():
    """A pixel of weight 0 does not count: errors (0, 0, 1) with the 1 weighted out give 0."""
    pred = torch.zeros(1, 1, 1, 3)
    label = torch.tensor([[[[0.0, 0.0, -1.0]]]])
    w = torch.tensor([[[[1.0, 1.0, 0.0]]]])
    assert float(silog(pred, label, w, 0.0)) < 1e-3
    # with the pixel weighted in: sqrt(mean e^2) = sqrt(1/3)
    assert float(silog(pred, label, torch.ones_like(w), 0.0)) == pytest.approx(math.sqrt(1 / 3), rel=1e-5)


def test_mask_target_is_one_where_only_the_scale_is_off_and_decays_with_the_error():
    """W* = exp(-|e - mean e| / s): a pure scale error gives 1; one pixel off by d more gives exp(-|d - d/n| / s)."""
    label = torch.rand(1, 1, 2, 2) + 0.5
    ones = torch.ones_like(label)
    assert torch.allclose(mask_target(label.log() + 0.7, label.log(), ones, 0.15), ones)
    err = torch.zeros(1, 1, 2, 2)
    err[0, 0, 0, 0] = 0.4
    t = mask_target(label.log() + err, label.log(), ones, 0.2)
    assert float(t[0, 0, 0, 0]) == pytest.approx(math.exp(-(0.4 - 0.1) / 0.2), rel=1e-5)
    assert float(t[0, 0, 1, 1]) == pytest.approx(math.exp(-0.1 / 0.2), rel=1e-5)


def test_gaussian_kernel_sums_to_one_and_has_the_asked_variance():
    g = gaussian_kernel(1.0)
    x = torch.arange(g.numel()) - g.numel() // 2
    assert float(g.sum()) == pytest.approx(1.0)
    assert float((g * x**2).sum()) == pytest.approx(1.0, rel=0.05)  # truncated at 2.5 sigma


def test_augmentation_is_seeded_keeps_gray_gray_and_stays_in_range():
    img = torch.rand(3, 1, 16, 20).expand(3, 3, 16, 20).contiguous()
    a = photometric_augment(img, 1.0, torch.Generator().manual_seed(3))
    b = photometric_augment(img, 1.0, torch.Generator().manual_seed(3))
    assert torch.equal(a, b)
    assert float(a.min()) >= 0.0 and float(a.max()) <= 1.0
    assert torch.equal(a[:, 0], a[:, 1]) and torch.equal(a[:, 1], a[:, 2])
    assert not torch.equal(a, img)
    assert photometric_augment(img, 0.0, torch.Generator()) is img


# -- readers, ranges, errors ------------------------------------------------------------------------------------


def test_ground_truth_labels_are_inverse_depth_with_confidence_one(street):
    seq = _seq(street)
    inv, conf = GroundTruthDepthLabels().read(seq, 3)
    depth = seq[3].depth
    ok = depth > 0
    assert np.allclose(inv[ok], 1.0 / depth[ok], rtol=1e-6)
    assert (conf[ok] == 1).all() and (inv[~ok] == 0).all()


def test_file_labels_read_inverse_depth_and_confidence(street, tmp_path):
    seq = _seq(street)
    folder = tmp_path / "labels" / seq.name
    rng = np.random.default_rng(0)
    inv = rng.uniform(0.05, 0.5, (len(seq), H, W)).astype(np.float32)
    for i in range(len(seq)):
        write_frame(folder, i, inv[i], np.ones((H, W), np.float32), None)
        np.save(folder / f"{i:06d}_conf.npy", np.full((H, W), 0.25 * (i % 4), np.float32))
    labels = make_depth_labels(tmp_path / "labels")
    assert isinstance(labels, FileDepthLabels)
    got_inv, got_conf = labels.read(seq, 5)
    assert np.array_equal(got_inv, inv[5]) and np.allclose(got_conf, 0.25)
    frames = DepthLabelFrames([seq], labels)
    img, inv_b, conf_b = frames.batch([5, 5], [False, True])
    assert img.shape == (2, 3, H, W) and inv_b.shape == (2, 1, H, W)
    assert torch.equal(inv_b[1, 0], torch.from_numpy(inv[5][:, ::-1].copy()))
    (folder / "000007_invdepth.npy").unlink()
    with pytest.raises(DataError, match="000007_invdepth.npy"):
        DepthLabelFrames([seq], labels)


def test_frame_ranges_and_restricted_sequences(street):
    assert frame_range("0:100") == (0, 100) and frame_range("100:") == (100, None) and frame_range(":5") == (0, 5)
    for bad in ("5", "a:b", "9:3"):
        with pytest.raises(ConfigError):
            frame_range(bad)
    seq = _seq(street)
    sub = restrict_frames(seq, 2, 6)
    assert list(np.flatnonzero(sub.valid)) == [2, 3, 4, 5] and seq.valid.all()
    assert len(DepthLabelFrames([sub], GroundTruthDepthLabels())) == 4
    with pytest.raises(DataError, match="no valid frame"):
        restrict_frames(seq, 50, None)


def test_labels_needs_a_folder_or_ground_truth(tmp_path):
    with pytest.raises(ConfigError, match="ground-truth"):
        make_depth_labels(tmp_path / "nope")


# -- end to end ---------------------------------------------------------------------------------------------------


def test_label_training_learns_depth_and_serves_the_predictor(street, tmp_path):
    """Ground-truth labels on a synthetic street: the held-in depth error falls over 4 epochs, the checkpoint is
    a depth checkpoint the network predictor reads, and a rerun gives the same losses (determinism)."""
    seq = _seq(street)
    params = TrainingParams(width=0.125, batch_size=2, epochs=4, steps_per_epoch=12, learning_rate=1e-3,
                            supervision="labels", augment=1.0)
    res = train("depth", [seq], params, tmp_path / "a", progress=False, labels=GroundTruthDepthLabels())
    log = res.log
    assert log.eval_abs_rel.iloc[-1] < 0.95 * log.eval_abs_rel.iloc[0]
    assert log.silog.iloc[-1] < 0.8 * log.silog.iloc[0]
    assert {"silog", "mask", "eval_mask_auc_wrong"} <= set(log.columns)
    pred = NetworkPredictor(tmp_path / "a").predict(seq, [0, 1])
    assert pred.inv_depth.shape == (2, H, W) and float(pred.inlier_prob.min()) >= 0
    again = train("depth", [seq], params, tmp_path / "b", progress=False, labels=GroundTruthDepthLabels())
    pd.testing.assert_series_equal(log.total, again.log.total)


def test_cli_train_with_labels_and_frames(street, tmp_path):
    """--labels ground-truth --frames 0:6 trains on frames 0-5 (recorded in the checkpoint); a --labels folder that
    does not exist is one line and exit 2."""
    from frontend_eval.networks.checkpoint import load_checkpoint

    cfg = tmp_path / "c.yaml"
    cfg.write_text("dataset: {height: 64, width: 208}\ntraining: {width: 0.125, batch_size: 2}\n")
    base = ["train", "--config", str(cfg), "--data", str(street), "--quiet"]
    r = CliRunner().invoke(main, base + ["--labels", "ground-truth", "--frames", "0:6", "--epochs", "1",
                                         "--steps-per-epoch", "1", "--out", str(tmp_path / "c")])
    assert r.exit_code == 0, r.output
    saved = load_checkpoint(tmp_path / "c")
    assert saved["training"]["supervision"] == "labels" and saved["data"]["frames"] == 6
    assert saved["data"]["frame_range"] == "0:6"
    r = CliRunner().invoke(main, base + ["--labels", str(tmp_path / "none"), "--out", str(tmp_path / "d")])
    assert r.exit_code == 2 and "--labels" in r.output
