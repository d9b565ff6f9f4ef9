"""``multiview:PREDICTOR`` and the per-pixel prior width it hands the front-end: ``combine`` on hand-made maps, the
sweep's measurements against a rendered street's depth, the spec and config plumbing, ``sigma_ratio`` from a
prediction (or a ``_sigma.npy`` file) to the keyframe prior's σ0; on real frames, the prior against the shared MVS
prior that was made with the true poses."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from frontend_eval.cli.main import main

from frontend_eval.config import load_config
from frontend_eval.datasets import open_dataset
from frontend_eval.errors import ConfigError, DataError
from frontend_eval.frontend.keyframe_prior import keyframe_prior
from frontend_eval.frontend.keyframes import check_prediction, keyframe_depth_prior
from frontend_eval.frontend.settings import SETTINGS
from frontend_eval.mvs.pseudo_labels import FrameLabel, label_frame, past_window
from frontend_eval.predictors import (
    ConstantDepthPredictor,
    FilesPredictor,
    FramePrediction,
    MultiViewParams,
    MultiViewPredictor,
    Prediction,
    make_predictor,
    predictor_params,
)
from frontend_eval.predictors.files import write_frame
from frontend_eval.predictors.multiview import combine
from frontend_eval.sweep.fingerprint import predictor_fingerprint
from tests.support import KITTI_07, needs

H, W = 128, 416


def _median_scaled_error(inv: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """|d / d_true - 1| with d = 1 / inv scaled by the median ratio (the sweep's scale is ORB's)."""
    d = 1.0 / inv
    d = d * np.median(depth / d)
    return np.abs(d / depth - 1)


def test_combine_puts_the_scaled_sweep_in_where_it_measured():
    """Three measured pixels at 0.1, 0.15, 0.3 (1/step) under an inner prediction of 0.3 (1/m): the ratios 3, 2, 1
    give s = 2, so they become 0.2, 0.3, 0.6; the rest keeps 0.3. Widths 0.03 / 0.2, mask 0.8 / 0.8 x 0.5."""
    inner = FramePrediction(np.full((2, 3), 0.3, np.float32), np.full((2, 3), 0.8, np.float32))
    label_inv = np.array([[0.1, 0.15, 0.3], [1.0, 1.0, 1.0]], np.float32)
    conf = np.array([[True, True, True], [False, False, False]])
    out = combine(inner, FrameLabel(0, label_inv, conf, ""), MultiViewParams())
    assert np.allclose(out.inv_depth, [[0.2, 0.3, 0.6], [0.3, 0.3, 0.3]])
    assert np.allclose(out.sigma_ratio, [[0.03] * 3, [0.2] * 3])
    assert np.allclose(out.inlier_prob, [[0.8] * 3, [0.4] * 3])
    # no label: the inner prediction, wide everywhere
    bare = combine(inner, FrameLabel(0, None, None, "ORB poses failed"), MultiViewParams(sigma_filled=0.25))
    assert np.array_equal(bare.inv_depth, inner.inv_depth) and np.array_equal(bare.inlier_prob, inner.inlier_prob)
    assert np.allclose(bare.sigma_ratio, 0.25)


def test_bad_multiview_options_are_refused_by_name():
    for field, value in (("radius", 0), ("sigma_measured", 0.0), ("sigma_filled", -1.0),
                         ("filled_inlier_scale", 1.5), ("min_confident", 1.0), ("window", "future")):
        with pytest.raises(ValueError, match=field):
            MultiViewParams(**{field: value})


@pytest.fixture(scope="module")
def street_root(street5):
    """The suite's 5-frame synthetic street at 128x416 (depth ground truth; tests/conftest.py)."""
    return street5


@pytest.fixture(scope="module")
def street(street_root):
    ds = open_dataset(street_root, size=(H, W))
    return ds.sequence(ds.sequence_names[0])


def test_the_sweep_turns_a_constant_prior_into_the_streets_depth(street):
    """Around frame 2 (2 neighbours a side, ORB poses): on the measured pixels the prior's median-scaled depth is
    within 5 % (median) of the renderer's, where the constant prior it completes is > 20 % off; the measured
    pixels are narrow (0.03), the others wide (0.2); the batched and the per-frame paths agree."""
    mv = MultiViewPredictor(ConstantDepthPredictor(10.0))
    assert mv.name == "multiview:constant:10"
    pred = mv.predict(street, [2])
    depth = street[2].depth
    measured = (pred.sigma_ratio[0].numpy() == np.float32(0.03)) & (depth > 0)
    assert measured.mean() > 0.1
    assert set(np.unique(pred.sigma_ratio[0].numpy())) == {np.float32(0.03), np.float32(0.2)}
    assert np.median(_median_scaled_error(pred.inv_depth[0].numpy()[measured], depth[measured])) < 0.05
    assert np.median(_median_scaled_error(np.full(measured.sum(), 0.1), depth[measured])) > 0.2
    one = mv.predict_frame(street, 2)
    assert np.array_equal(one.inv_depth, pred.inv_depth[0].numpy())
    assert np.array_equal(one.sigma_ratio, pred.sigma_ratio[0].numpy())


def test_consecutive_keyframes_read_and_detect_each_frame_once(street, street_root, monkeypatch):
    """Keyframes 1, 2, 3 (each window frames 0-4): one predictor detects ORB features on each of the 5 frames once
    (15 detections without its frame store) and predicts exactly what a fresh predictor per keyframe does; another
    sequence gets a store of its own."""
    import importlib

    frame_store = importlib.import_module("frontend_eval.baselines.frame_store")
    orb = importlib.import_module("frontend_eval.baselines.orb_short")  # the package re-exports the function

    calls = []
    real = frame_store.detect

    def counting(img, params):
        calls.append(img.shape)
        return real(img, params)

    monkeypatch.setattr(frame_store, "detect", counting)
    monkeypatch.setattr(orb, "detect", counting)
    mv = MultiViewPredictor(ConstantDepthPredictor(10.0))
    shared = [mv.predict_frame(street, i) for i in (1, 2, 3)]
    assert len(calls) == 5
    for i, got in zip((1, 2, 3), shared):
        fresh = MultiViewPredictor(ConstantDepthPredictor(10.0)).predict_frame(street, i)
        assert np.array_equal(got.inv_depth, fresh.inv_depth) and np.array_equal(got.sigma_ratio, fresh.sigma_ratio)
    assert len(calls) == 5 + 3 * 5
    other = open_dataset(street_root, size=(H, W)).sequence(street.name)
    mv.predict_frame(other, 2)
    assert len(calls) == 5 + 3 * 5 + 5


def test_the_past_window_holds_only_frames_an_online_front_end_has_seen():
    """'past' with radius 2: the keyframe and the 4 frames before it (fewer at the sequence start); 'centred': 2 a
    side, shifted inside the sequence at its ends."""
    assert past_window(10, 2) == [6, 7, 8, 9, 10]
    assert past_window(1, 2) == [0, 1]
    past = MultiViewPredictor(ConstantDepthPredictor(10.0), MultiViewParams(window="past"))
    centred = MultiViewPredictor(ConstantDepthPredictor(10.0))
    assert past.frames(2, 5) == [0, 1, 2] and centred.frames(2, 5) == [0, 1, 2, 3, 4]
    assert past.frames(4, 5) == [0, 1, 2, 3, 4] == centred.frames(4, 5)
    with pytest.raises(ValueError, match="not in its window"):
        label_frame(3, None, {}, {}, None, MultiViewParams().labels(), [0, 1, 2])


def test_the_past_window_measures_the_last_frame_and_falls_back_where_nothing_came_before(street):
    """Frame 4 of the rendered street from frames 0-3 alone (ORB poses): the measured pixels' median-scaled depth is
    within 5 % (median) of the renderer's. Frame 1 has one frame before it: the constant prior, wide everywhere,
    and a warning that names the frame and why."""
    mv = MultiViewPredictor(ConstantDepthPredictor(10.0), MultiViewParams(window="past"))
    pred = mv.predict_frame(street, 4)
    depth = street[4].depth
    measured = (pred.sigma_ratio == np.float32(0.03)) & (depth > 0)
    assert measured.mean() > 0.1
    assert np.median(_median_scaled_error(pred.inv_depth[measured], depth[measured])) < 0.05
    with pytest.warns(UserWarning, match=r"frame 1 of .*window has 2 frames"):
        early = mv.predict_frame(street, 1)
    assert np.allclose(early.inv_depth, 0.1) and np.allclose(early.sigma_ratio, 0.2)


def test_the_spec_the_config_and_the_fingerprint(street):
    cfg = load_config()
    assert cfg.predictor.multiview == MultiViewParams()
    params = predictor_params("multiview:network:kitti-small", cfg.predictor, device="cpu")
    assert params["multiview"] is cfg.predictor.multiview
    assert params["inner"] == dataclasses.replace(cfg.predictor.network, device="cpu")
    p = make_predictor("multiview:constant:7", params={"multiview": {"radius": 1}})
    assert isinstance(p, MultiViewPredictor) and p.params.radius == 1 and p.inner.depth_m == 7.0
    # the sweep's own knobs, nested: they reach the sweep; a wrong or out-of-range one is named
    p = make_predictor("multiview:constant:7", params={"multiview": {"sweep": {"planes": 64, "max_inv_depth": 0.1}}})
    assert p.params.labels().sweep.planes == 64 and p.params.labels().sweep.max_inv_depth == 0.1
    with pytest.raises(ConfigError, match=r"multiview\.sweep\.plane'"):
        make_predictor("multiview:constant:7", params={"multiview": {"sweep": {"plane": 64}}})
    with pytest.raises(ConfigError, match="planes must be >= 8"):
        make_predictor("multiview:constant:7", params={"multiview": {"sweep": {"planes": 4}}})
    for bad, match in (("multiview:", "needs the predictor"), ("multiview:multiview:constant:1", "cannot be multiview"),
                       ("multiview:lidar", "unknown predictor")):
        with pytest.raises(ConfigError, match=match):
            make_predictor(bad)
    with pytest.raises(ConfigError, match="unknown multiview predictor option"):
        make_predictor("multiview:constant:1", params={"radius": 1})
    # the run's identity: the inner predictor's files (none for constant)
    assert predictor_fingerprint("multiview:constant:1", street, {"inner": None}) == {"multiview": None}


def test_the_sweep_runs_on_the_commands_device():
    """--device reaches the multiview predictor's sweep (and its inner network); no device is the CPU; a CUDA device
    that is not there is a ConfigError naming it, before anything runs."""
    cfg = load_config()
    assert predictor_params("multiview:constant:7", cfg.predictor, device="cpu")["device"] == "cpu"
    assert predictor_params("multiview:constant:7", cfg.predictor)["device"] is None
    p = make_predictor("multiview:constant:7", params=predictor_params("multiview:constant:7", cfg.predictor, "cpu"))
    assert p.device == torch.device("cpu")
    assert make_predictor("multiview:constant:7").device == torch.device("cpu")
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="'cuda' asked for but no CUDA device"):
            make_predictor("multiview:constant:7", params={"device": "cuda"})


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device (run the suite with one to check)")
def test_the_prior_swept_on_a_gpu_is_the_cpus(street):
    """The same keyframe's prior with the sweep on CUDA: the same measured pixels to a handful, the same inverse
    depth to float rounding."""
    cpu = MultiViewPredictor(ConstantDepthPredictor(10.0)).predict_frame(street, 2)
    gpu = MultiViewPredictor(ConstantDepthPredictor(10.0), device="cuda").predict_frame(street, 2)
    measured = cpu.sigma_ratio == np.float32(0.03)
    assert (measured == (gpu.sigma_ratio == np.float32(0.03))).mean() > 0.999
    both = measured & (gpu.sigma_ratio == np.float32(0.03))
    assert np.median(np.abs(gpu.inv_depth[both] / cpu.inv_depth[both] - 1)) < 1e-4


def test_a_per_pixel_sigma_ratio_sets_the_keyframe_priors_width():
    """σ0 = r(p)·μ0 pixel by pixel where the prediction has sigma_ratio; the config's one ratio otherwise."""
    mu0 = torch.tensor([[[0.2, 0.5], [1.0, 2.0]]])
    r = torch.tensor([[[0.03, 0.2], [0.1, 0.5]]])
    s = keyframe_prior(mu0, torch.full_like(mu0, 0.7), r, 10.0)
    assert torch.allclose(s.sigma, torch.tensor([[[0.006, 0.1], [0.1, 1.0]]]))
    with pytest.raises(ValueError, match="> 0 at every pixel"):
        keyframe_prior(mu0, torch.ones_like(mu0), torch.zeros_like(mu0), 10.0)
    with pytest.raises(ValueError, match="shape"):
        keyframe_prior(mu0, torch.ones_like(mu0), r[..., :1], 10.0)
    kp = load_config().frontend.keyframe
    with_r = keyframe_depth_prior(Prediction(mu0, torch.ones_like(mu0), None, r), SETTINGS["full"], kp, "cpu")
    assert torch.allclose(with_r.sigma, r * mu0)
    without = keyframe_depth_prior(Prediction(mu0, torch.ones_like(mu0)), SETTINGS["full"], kp, "cpu")
    assert torch.allclose(without.sigma, kp.sigma0_ratio * mu0)


def test_a_bad_sigma_ratio_is_an_error_or_masked(tmp_path, street):
    inv = torch.full((1, H, W), 0.1)
    r = torch.full((1, H, W), 0.1)
    r[0, 3, 4] = 0.0
    pred = Prediction(inv, torch.ones_like(inv), None, r)
    with pytest.raises(DataError, match="sigma_ratio"):
        check_prediction(pred, street, [0], "test")
    masked, counts = check_prediction(pred, street, [0], "test", policy="mask")
    assert counts == [1] and masked.inv_depth[0, 3, 4] == 0 and masked.sigma_ratio[0, 3, 4] > 0
    with pytest.raises(ValueError, match="sigma_ratio has shape"):
        Prediction(inv, torch.ones_like(inv), None, r[:, :2])


def test_files_carry_a_sigma_ratio(tmp_path, street):
    """write_frame's _sigma.npy comes back as the prediction's sigma_ratio; without one a stale file is removed;
    a non-positive value is a DataError naming the file."""
    folder = tmp_path / street.name
    rng = np.random.default_rng(1)
    inv, mask = rng.uniform(0.05, 1.0, (H, W)), rng.uniform(0, 1, (H, W))
    sigma = rng.uniform(0.01, 0.5, (H, W))
    for i in range(len(street)):
        write_frame(folder, i, inv, mask, None, sigma)
    pred = FilesPredictor(tmp_path).predict(street, [1])
    assert np.array_equal(pred.sigma_ratio[0].numpy(), sigma.astype(np.float32))
    bad = sigma.copy()
    bad[0, 0] = 0.0
    np.save(folder / "000002_sigma.npy", bad.astype(np.float32))
    with pytest.raises(DataError, match="000002_sigma.npy"):
        FilesPredictor(tmp_path).predict(street, [2])
    for i in range(len(street)):
        write_frame(folder, i, inv, mask, None)
    assert not list(folder.glob("*_sigma.npy"))
    assert FilesPredictor(tmp_path).predict(street, [2]).sigma_ratio is None


def test_predict_stores_the_prior_width_and_files_serve_it_back(street_root, street, tmp_path):
    """``frontend-eval predict --predictor multiview:constant:10`` writes each frame's _sigma.npy beside its inverse
    depth and mask, records the multiview options and the inner predictor in prediction.json, and files:OUT serves
    the same prediction the predictor gives."""
    out = tmp_path / "pred"
    res = CliRunner().invoke(main, ["predict", "--data", str(street_root), "--predictor", "multiview:constant:10",
                                    "--config", "synthetic", "--out", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    folder = out / street.name
    assert sorted(p.name for p in folder.glob("*_sigma.npy")) == [f"{i:06d}_sigma.npy" for i in range(5)]
    meta = json.loads((folder / "prediction.json").read_text())
    assert meta["source"]["params"]["radius"] == 2 and meta["source"]["inner"] == {"predictor": "constant:10"}
    served = FilesPredictor(out).predict(street, [3])
    direct = MultiViewPredictor(ConstantDepthPredictor(10.0)).predict(street, [3])
    for name in ("inv_depth", "inlier_prob", "sigma_ratio"):
        assert torch.equal(getattr(served, name), getattr(direct, name)), name


@needs(KITTI_07, "KITTI 07")
def test_on_a_real_frame_no_network_saw_the_prior_is_close_to_the_true_pose_mvs_prior():
    """07 frame 130 (held out from the shipped network's training): on the pixels the sweep measured, the multiview
    prior is within 4 % (median) of the shared MVS prior made with the true poses; over every MVS-confident pixel
    it is at most 2/3 of the network's own error (the network alone: about 20 % on these frames)."""
    seq = open_dataset(KITTI_07, size=(H, W)).sequence("07")
    mv = make_predictor("multiview:network:kitti-small")
    pred = mv.predict(seq, [130])
    mvs = KITTI_07 / "predictions" / "mvs_gt_poses" / "07"
    ref = np.load(mvs / "000130_invdepth.npy")
    conf = np.load(mvs / "000130_conf.npy") > 0.5
    measured = (pred.sigma_ratio[0].numpy() == np.float32(0.03)) & conf
    assert measured.mean() > 0.2

    def error(inv, where):
        return np.median(_median_scaled_error(inv[where], 1.0 / ref[where]))

    assert error(pred.inv_depth[0].numpy(), measured) < 0.04
    net = mv.inner.predict(seq, [130]).inv_depth[0].numpy()
    assert error(pred.inv_depth[0].numpy(), conf) < 2 / 3 * error(net, conf)
