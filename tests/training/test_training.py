"""Training (`frontend-eval train`): windows from readers, the loop's files, determinism and resume, bad input, and
the acceptance test of the issue: a tiny network trained on a synthetic street with moving cars learns a mask that
separates dynamic from static pixels (AUC of 1 - mask against the ground-truth dynamic mask)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest
import torch
from click.testing import CliRunner
from frontend_eval.cli.main import main

from frontend_eval.datasets import open_dataset, synthetic
from frontend_eval.errors import ConfigError, DataError
from frontend_eval.evaluation.auc import roc_auc
from frontend_eval.networks.checkpoint import build_network, build_posenet, load_checkpoint
from frontend_eval.training import TrainingParams, TrainingWindows, epoch_order, train
from frontend_eval.training.windows import flip_intrinsics

H, W = 64, 208
STRIDE = 2  # the acceptance test's window stride (frames t-2, t, t+2)
TINY = TrainingParams(width=0.125, batch_size=2, steps_per_epoch=2, epochs=2, learning_rate=1e-3)


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    """A 12-frame synthetic street (moving cars) rendered at 64x208, KITTI layout."""
    root = tmp_path_factory.mktemp("train_street")
    synthetic.generate("street", root, frames=12, seed=4, height=H, width=W)
    return root


def _seqs(root, size=(H, W)):
    ds = open_dataset(root, size=size)
    return [ds.sequence(n) for n in ds.sequence_names]


# -- windows ---------------------------------------------------------------------------------------------------


def test_windows_count_and_layout(street):
    """n - (window-1)*stride windows, each centred on its target, the sources on either side."""
    seqs = _seqs(street)
    n = len(seqs[0])
    for window, stride in ((3, 1), (5, 1), (3, 2)):
        w = TrainingWindows(seqs, window, stride)
        assert len(w) == n - (window - 1) * stride
        first = w.windows[0]
        assert first.frames == tuple(range(0, (window - 1) * stride + 1, stride))
        assert first.target == (window - 1) // 2 * stride
        assert len(first.sources) == window - 1 and first.target not in first.sources
    tgt, srcs, K = TrainingWindows(seqs, 3, 1).batch([0, 4])
    assert tgt.shape == (2, 3, H, W) and len(srcs) == 2 and K.shape == (2, 3, 3)
    np.testing.assert_allclose(tgt[1].permute(1, 2, 0).numpy(), seqs[0][5].color)  # window 4 = frames 4, 5, 6
    np.testing.assert_allclose(srcs[1][1].permute(1, 2, 0).numpy(), seqs[0][6].color)


def test_flip_mirrors_image_and_principal_point(street):
    """A flipped window is the mirrored image with cx -> W - 1 - cx (a pixel (u, v) maps to (W - 1 - u, v))."""
    seqs = _seqs(street)
    w = TrainingWindows(seqs, 3, 1)
    (t0, _, K0), (t1, _, K1) = w.batch([2]), w.batch([2], [True])
    np.testing.assert_array_equal(t1.numpy(), t0.numpy()[..., ::-1])
    cx = float(seqs[0].K[0, 2])
    assert float(K1[0, 0, 2]) == pytest.approx(W - 1 - cx)
    assert float(K1[0, 1, 2]) == pytest.approx(float(K0[0, 1, 2]))
    # a point seen at u in the original image is seen at W - 1 - u in the mirrored one: u' = fx (-X)/Z + cx'
    Kf = flip_intrinsics(seqs[0].K, W)
    X = np.array([1.5, -0.3, 7.0])
    u = (seqs[0].K @ X / X[2])[0]
    u_m = (Kf @ (X * [-1, 1, 1]) / X[2])[0]
    assert u_m == pytest.approx(W - 1 - u)


def test_too_few_frames_for_a_window_is_named(tmp_path):
    """A sequence shorter than one window: DataError naming its folder; the CLI exits 2 with one error line."""
    synthetic.generate("street", tmp_path, frames=2, seed=1, height=32, width=104)
    seqs = _seqs(tmp_path, (32, 104))
    with pytest.raises(DataError, match="fewer than one training window") as e:
        TrainingWindows(seqs, 3, 1)
    assert str(seqs[0].root) in str(e.value)
    res = CliRunner().invoke(main, ["train", "--data", str(tmp_path), "--out", str(tmp_path / "ckpt"), "--quiet"])
    assert res.exit_code == 2
    assert "fewer than one training window" in res.output and str(seqs[0].root) in res.output
    assert not (tmp_path / "ckpt" / "last.pt").exists()


def test_epoch_order_is_a_seeded_sequence_of_permutations():
    """Every run of n samples appears once per permutation; the same (seed, epoch) gives the same order."""
    a, fa = epoch_order(7, 5, 3, seed=1, epoch=2, flip=True)
    b, fb = epoch_order(7, 5, 3, seed=1, epoch=2, flip=True)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(fa, fb)
    flat = a.ravel()
    assert sorted(flat[:7]) == list(range(7)) and sorted(flat[7:14]) == list(range(7))
    c, _ = epoch_order(7, 5, 3, seed=1, epoch=3, flip=True)
    assert not np.array_equal(a, c)
    assert not epoch_order(7, 5, 3, 1, 2, flip=False)[1].any()


# -- the loop's files, resume, determinism ------------------------------------------------------------------------


def _state(path):
    return {k: v.clone() for k, v in build_network(load_checkpoint(path)).state_dict().items()}


def test_loop_writes_checkpoints_log_and_samples(street, tmp_path):
    """Per epoch: epoch_NNNN.pt, last.pt (with optimiser), a losses.csv row, a sample PNG; the checkpoint rebuilds
    the trained networks."""
    out = tmp_path / "run"
    res = train("depth", _seqs(street), TINY, out, progress=False)
    assert res.epochs == 2 and res.steps == 4
    for name in ("epoch_0001.pt", "epoch_0002.pt", "last.pt", "losses.csv", "samples/epoch_0001.png",
                 "samples/epoch_0002.png"):
        assert (out / name).is_file(), name
    log = pd.read_csv(out / "losses.csv")
    assert list(log["epoch"]) == [1, 2] and list(log["step"]) == [2, 4]
    for col in ("total", "photometric", "mask", "smooth", "eval_photometric_unweighted", "eval_mask_auc_dynamic"):
        assert np.isfinite(log[col]).all(), col
    last = load_checkpoint(out)
    assert last["model"] == "depth" and last["resolution"] == [H, W] and last["epoch"] == 2
    assert "optimizer" in last and "optimizer" not in load_checkpoint(out / "epoch_0001.pt")
    assert last["training"]["width"] == 0.125
    build_posenet(last)
    # epoch 2's file holds the same weights as last.pt
    for k, v in _state(out / "epoch_0002.pt").items():
        assert torch.equal(v, _state(out / "last.pt")[k])


def test_resume_continues_exactly_and_is_deterministic(street, tmp_path):
    """3 epochs straight == 2 epochs then --resume to 3 (weights and log), and a second straight run is identical."""
    seqs = _seqs(street)
    p3 = dataclasses.replace(TINY, epochs=3)
    train("depth", seqs, p3, tmp_path / "a", progress=False)
    train("depth", seqs, p3, tmp_path / "b", progress=False)
    train("depth", seqs, TINY, tmp_path / "c", progress=False)
    train("depth", seqs, p3, tmp_path / "c", progress=False, resume=True)
    sa, sb, sc = (_state(tmp_path / x / "last.pt") for x in "abc")
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k
        assert torch.allclose(sa[k], sc[k], atol=1e-6, rtol=0), k
    la, lc = pd.read_csv(tmp_path / "a" / "losses.csv"), pd.read_csv(tmp_path / "c" / "losses.csv")
    np.testing.assert_allclose(la["total"], lc["total"], rtol=1e-5)


def test_existing_run_needs_resume_and_matching_settings(street, tmp_path):
    """An existing run is not overwritten; --resume with other training settings is refused, naming them."""
    seqs = _seqs(street)
    train("depth", seqs, dataclasses.replace(TINY, epochs=1), tmp_path, progress=False)
    with pytest.raises(ConfigError, match="--resume"):
        train("depth", seqs, TINY, tmp_path, progress=False)
    with pytest.raises(ConfigError, match="training.learning_rate"):
        train("depth", seqs, dataclasses.replace(TINY, learning_rate=5e-4), tmp_path, progress=False, resume=True)
    with pytest.raises(ConfigError, match="model depth vs semantic"):
        train("semantic", seqs, TINY, tmp_path, progress=False, resume=True)


def test_init_starts_from_a_checkpoints_weights(street, tmp_path):
    """--init: the new run starts at the checkpoint's weights (one Adam step later every weight is within about
    one learning rate of them, unlike a fresh random start), records where it came from, and counts epochs from 1;
    resuming it with another --init, or starting from another architecture or model, is refused, naming the file."""
    seqs = _seqs(street)
    one = dataclasses.replace(TINY, epochs=1, steps_per_epoch=1)
    train("depth", seqs, one, tmp_path / "pre", progress=False)
    res = train("depth", seqs, dataclasses.replace(one, seed=7), tmp_path / "ft", init=tmp_path / "pre",
                progress=False)
    assert res.epochs == 1 and res.steps == 1
    pre, ft = _state(tmp_path / "pre" / "last.pt"), _state(tmp_path / "ft" / "last.pt")
    train("depth", seqs, dataclasses.replace(one, seed=7), tmp_path / "scratch", progress=False)
    scratch = _state(tmp_path / "scratch" / "last.pt")
    lr = one.learning_rate
    for k, v in pre.items():
        if v.dtype.is_floating_point and v.numel() > 16:
            assert (ft[k] - v).abs().max() <= 1.01 * lr, k  # Adam's first step moves each weight by <= lr
            if v.dim() > 1:  # conv kernels start random (biases start at 0 in both)
                assert (scratch[k] - v).abs().max() > 10 * lr, k
    saved = load_checkpoint(tmp_path / "ft")
    assert saved["init"]["path"] == str(tmp_path / "pre" / "last.pt") and saved["init"]["step"] == 1
    assert load_checkpoint(tmp_path / "scratch")["init"] is None
    with pytest.raises(ConfigError, match="cannot resume with --init"):
        train("depth", seqs, dataclasses.replace(one, seed=7, epochs=2), tmp_path / "ft", init=tmp_path / "scratch",
              resume=True, progress=False)
    with pytest.raises(DataError, match="pre.*architecture"):
        train("depth", seqs, dataclasses.replace(one, width=0.25), tmp_path / "w", init=tmp_path / "pre",
              progress=False)
    with pytest.raises(DataError, match="a depth checkpoint, but a semantic network"):
        train("semantic", seqs, one, tmp_path / "s", init=tmp_path / "pre", progress=False)


def test_a_label_trained_depth_network_initialises_view_synthesis_training(street, tmp_path, caplog):
    """--init from a label-supervised checkpoint (no PoseNet): the depth network starts at its weights (within
    one Adam step), the PoseNet from random weights, and the log says so; monodepth2's losses train too."""
    import logging

    seqs = _seqs(street)
    labelled = dataclasses.replace(TINY, epochs=1, steps_per_epoch=1, supervision="labels")
    from frontend_eval.training.labels import GroundTruthDepthLabels

    train("depth", seqs, labelled, tmp_path / "lab", progress=False, labels=GroundTruthDepthLabels())
    assert load_checkpoint(tmp_path / "lab").get("pose_state_dict") is None
    one = dataclasses.replace(TINY, epochs=1, steps_per_epoch=1, ssim_weight=0.85, min_reprojection=True,
                              automask=True)
    with caplog.at_level(logging.INFO, logger="frontend_eval"):
        res = train("depth", seqs, one, tmp_path / "ft", init=tmp_path / "lab", progress=False)
    assert res.steps == 1 and "has no pose network: that network starts from random weights" in caplog.text
    pre, ft = _state(tmp_path / "lab" / "last.pt"), _state(tmp_path / "ft" / "last.pt")
    for k, v in pre.items():
        if v.dtype.is_floating_point and v.numel() > 16:
            assert (ft[k] - v).abs().max() <= 1.01 * one.learning_rate, k
    build_posenet(load_checkpoint(tmp_path / "ft"))
    with pytest.raises(ValueError, match="automask needs training.min_reprojection"):
        TrainingParams(automask=True)


def test_sc_sfmlearner_terms_train_and_the_pose_warmup_holds_the_depth_network(street, tmp_path):
    """SC-SfMLearner's geometry consistency and self-discovered mask train (losses.csv logs the geometry term); in
    the pose warm-up steps the depth network keeps its --init weights exactly while the PoseNet learns, after them
    it moves."""
    from frontend_eval.training.labels import GroundTruthDepthLabels

    seqs = _seqs(street)
    labelled = dataclasses.replace(TINY, epochs=1, steps_per_epoch=1, supervision="labels")
    train("depth", seqs, labelled, tmp_path / "lab", progress=False, labels=GroundTruthDepthLabels())
    sc = dataclasses.replace(TINY, epochs=1, steps_per_epoch=2, geometry_consistency=0.5, self_discovered_mask=True,
                             min_reprojection=True, pose_warmup_steps=2)
    train("depth", seqs, sc, tmp_path / "warm", init=tmp_path / "lab", progress=False)
    log = pd.read_csv(tmp_path / "warm" / "losses.csv")
    assert np.isfinite(log["geometry"]).all() and (log["geometry"] > 0).all()
    pre, warm = _state(tmp_path / "lab" / "last.pt"), _state(tmp_path / "warm" / "last.pt")
    assert all(torch.equal(pre[k], warm[k]) for k in pre)
    train("depth", seqs, dataclasses.replace(sc, steps_per_epoch=1), tmp_path / "one", init=tmp_path / "lab",
          progress=False)
    poses = [load_checkpoint(tmp_path / name)["pose_state_dict"] for name in ("one", "warm")]
    assert any(not torch.equal(poses[0][k], poses[1][k]) for k in poses[0])  # the second step moved the PoseNet
    train("depth", seqs, dataclasses.replace(sc, pose_warmup_steps=1), tmp_path / "after", init=tmp_path / "lab",
          progress=False)
    after = _state(tmp_path / "after" / "last.pt")
    assert any(not torch.equal(pre[k], after[k]) for k in pre)
    for bad, match in ((dict(geometry_consistency=-0.5), "geometry_consistency"),
                       (dict(pose_warmup_steps=True), "pose_warmup_steps"),
                       (dict(self_discovered_mask=1), "self_discovered_mask")):
        with pytest.raises(ValueError, match=match):
            TrainingParams(**bad)


def test_bad_training_config_is_named(tmp_path, street):
    """A bad training value in the YAML: exit 2 naming the key."""
    cfg = tmp_path / "c.yaml"
    cfg.write_text("dataset: {height: 64, width: 208}\ntraining: {window: 4}\n")
    res = CliRunner().invoke(main, ["train", "--config", str(cfg), "--data", str(street), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "window" in res.output


def test_cli_train_then_resume(street, tmp_path):
    """`frontend-eval train` writes the run; a second call with --resume and more epochs continues it."""
    cfg = tmp_path / "c.yaml"
    cfg.write_text("dataset: {height: 64, width: 208}\n"
                   "training: {width: 0.125, batch_size: 2, steps_per_epoch: 2, learning_rate: 0.001}\n")
    args = ["train", "--config", str(cfg), "--data", str(street), "--out", str(tmp_path / "o"), "--quiet"]
    res = CliRunner().invoke(main, args + ["--epochs", "1"])
    assert res.exit_code == 0, res.output
    res = CliRunner().invoke(main, args + ["--epochs", "1"])
    assert res.exit_code == 2 and "--resume" in res.output
    res = CliRunner().invoke(main, args + ["--epochs", "2", "--resume"])
    assert res.exit_code == 0, res.output
    assert list(pd.read_csv(tmp_path / "o" / "losses.csv")["epoch"]) == [1, 2]
    more = ["train", "--config", str(cfg), "--data", str(street), "--quiet", "--epochs", "1"]
    res = CliRunner().invoke(main, more + ["--init", str(tmp_path / "o"), "--out", str(tmp_path / "ft")])
    assert res.exit_code == 0, res.output
    assert load_checkpoint(tmp_path / "ft")["init"]["epoch"] == 2
    res = CliRunner().invoke(main, more + ["--init", str(tmp_path / "nothing.pt"), "--out", str(tmp_path / "x")])
    assert res.exit_code == 2 and "nothing.pt" in res.output and "--init checkpoint does not exist" in res.output


# -- semantic ---------------------------------------------------------------------------------------------------


def test_semantic_training_learns_the_labels(street, tmp_path):
    """Supervised cross-entropy on the street's semantic_gt falls, and the training-frame pixel accuracy ends well
    above the share of the most frequent class (recomputed here from the label maps)."""
    seqs = _seqs(street)
    p = TrainingParams(width=0.25, batch_size=4, steps_per_epoch=15, epochs=4, learning_rate=2e-3, flip=False)
    res = train("semantic", seqs, p, tmp_path, progress=False)
    log = res.log
    assert log["cross_entropy"].iloc[-1] < 0.7 * log["cross_entropy"].iloc[0]
    labels = np.stack([f.semantics for f in seqs[0]]).ravel()
    labels = labels[labels != 255]
    majority = np.bincount(labels).max() / labels.size
    assert log["eval_pixel_accuracy"].iloc[-1] > majority + 0.1
    data = load_checkpoint(tmp_path, model="semantic")
    assert data["class_names"] == list(seqs[0].class_names)


# -- the acceptance test ------------------------------------------------------------------------------------------


def test_auc_formula_matches_pairwise_count():
    """roc_auc = P(score_pos > score_neg) + 0.5 P(tie), counted over all pairs; a known small case gives 0.75."""
    assert roc_auc([0.1, 0.4, 0.35, 0.8], [0, 0, 1, 1]) == pytest.approx(0.75)
    rng = np.random.default_rng(0)
    s = rng.integers(0, 5, 60).astype(float)  # many ties
    y = rng.random(60) < 0.3
    pos, neg = s[y], s[~y]
    pairs = (pos[:, None] > neg[None]).sum() + 0.5 * (pos[:, None] == neg[None]).sum()
    assert roc_auc(s, y) == pytest.approx(pairs / (len(pos) * len(neg)))
    with pytest.raises(ValueError):
        roc_auc([1.0, 2.0], [1, 1])


def test_trained_folder_serves_the_network_predictor(street, tmp_path):
    """`network:OUT` on a training folder predicts what the checkpoint's DispNet gives on the frame (eval mode)."""
    from frontend_eval.predictors import make_predictor

    seqs = _seqs(street)
    train("depth", seqs, dataclasses.replace(TINY, epochs=1), tmp_path, progress=False)
    pred = make_predictor(f"network:{tmp_path}", seqs[0]).predict_frame(seqs[0], 3)
    net = build_network(load_checkpoint(tmp_path))
    with torch.no_grad():
        out = net(torch.from_numpy(seqs[0][3].color).permute(2, 0, 1)[None])
    np.testing.assert_allclose(pred.inv_depth, out["disp"][0, 0].numpy(), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(pred.inlier_prob, out["mask"][0, 0].numpy(), rtol=1e-6, atol=1e-7)


@pytest.fixture(scope="module")
def street40(tmp_path_factory):
    """40 frames of the synthetic street, seed 1, at 64x208: a lead car, oncoming and overtaking traffic."""
    root = tmp_path_factory.mktemp("train_street40")
    synthetic.generate("street", root, frames=40, seed=1, height=H, width=W)
    return root


@pytest.fixture(scope="module")
def static_streets(tmp_path_factory):
    """Two other 40-frame streets (seeds 2 and 3) at 64x208 with nothing moving: the depth pretraining data."""
    root = tmp_path_factory.mktemp("train_static")
    for seed in (2, 3):
        synthetic.generate("street", root, frames=40, seed=seed, height=H, width=W, traffic=False)
    return root


def test_tiny_network_learns_view_synthesis_and_a_dynamic_mask(street40, static_streets, tmp_path):
    """The issue's acceptance test, trained as the paper trains (its depth network starts from vid2depth's weights
    and trains on to learn the mask): 300 steps of the tiny DispNet (width 0.25) + PoseNet on two streets where
    nothing moves, then 400 steps (--init) on the street with moving cars. The photometric error of view synthesis
    with W = 1 falls in both stages, and the AUC of 1 - mask against the dynamic-object ground truth, recomputed
    here from the checkpoint over every pixel of all 40 frames (not the loop's 16 windows), is at least 0.7.

    Measured on the 2-core machine (2 min 20 s): AUC 0.744 (0.80 with training seed 1); the pretraining's
    view-synthesis error 0.064 -> 0.045. From random weights, 400 steps on the traffic street alone reach 0.69 with
    this stride and 0.65 with consecutive frames: the car driving ahead at the camera's speed is explained by
    infinite depth (monocular self-supervision's degenerate solution), so its error and mask look like the
    background's. It stays the limit after pretraining too (mean mask 0.82 on the cars within 25 px of the centre
    column vs 0.78 static; 0.34 on the other moving cars)."""
    seqs = _seqs(street40)
    p = TrainingParams(width=0.25, batch_size=4, epochs=3, steps_per_epoch=100, learning_rate=1e-3, mask_weight=0.05,
                       translation_scale=1.0, window_stride=STRIDE)
    pre = train("depth", _seqs(static_streets), p, tmp_path / "pre", progress=False).log
    assert pre["eval_photometric_unweighted"].iloc[-1] < 0.9 * pre["eval_photometric_unweighted"].iloc[0]
    ft = dataclasses.replace(p, epochs=8, steps_per_epoch=50)
    log = train("depth", seqs, ft, tmp_path / "ft", init=tmp_path / "pre", progress=False).log
    err = log["eval_photometric_unweighted"]
    assert err.iloc[-1] < 0.95 * err.iloc[0]
    net = build_network(load_checkpoint(tmp_path / "ft"))
    with torch.no_grad():
        img = torch.stack([torch.from_numpy(f.color).permute(2, 0, 1) for f in seqs[0]])
        mask = net(img)["mask"][:, 0].numpy()
    dynamic = np.stack([f.dynamic for f in seqs[0]])
    assert 0.05 < dynamic.mean() < 0.3
    auc = roc_auc(1.0 - mask, dynamic)
    print(f"AUC of 1 - mask vs dynamic after {int(log['step'].iloc[-1])} fine-tuning steps: {auc:.3f}")
    assert auc >= 0.7


def test_semantic_training_reads_scannet_label_filt(tmp_path):
    """The semantic network trains on a ScanNet-layout scene (label-filt mapped to the 20 benchmark classes) and
    its checkpoint carries that label set; ignored pixels (255) do not enter the loss."""
    from frontend_eval.labels import SCANNET20
    from frontend_eval.training.semantic import multiscale_cross_entropy

    synthetic.generate("room", tmp_path / "data", frames=3, seed=2, height=48, width=64)
    seqs = _seqs(tmp_path / "data", (48, 64))
    p = TrainingParams(width=0.125, batch_size=2, steps_per_epoch=2, epochs=1)
    train("semantic", seqs, p, tmp_path / "ckpt", progress=False)
    data = load_checkpoint(tmp_path / "ckpt", model="semantic")
    assert data["class_names"] == list(SCANNET20) and data["architecture"]["heads"] == {"logits": 20}
    # cross-entropy by hand: uniform logits give log(C) on labelled pixels whatever the ignored ones hold
    logits = [torch.zeros(1, 20, 4, 4), torch.zeros(1, 20, 2, 2)]
    labels = torch.full((1, 4, 4), 255, dtype=torch.long)
    labels[0, 0, 0], labels[0, 2, 2] = 3, 7
    assert float(multiscale_cross_entropy(logits, labels)) == pytest.approx(np.log(20))
