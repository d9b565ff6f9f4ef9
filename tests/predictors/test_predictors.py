"""Predictors: simulated (error levels, mask, semantics, determinism), files (reader and writer), sensor,
AllOnesMask, make_predictor and predictor_params."""

from __future__ import annotations

import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from frontend_eval.datasets import open_dataset
from frontend_eval.datasets.base import Frame, Sequence
from frontend_eval.errors import ConfigError, DataError
from frontend_eval.predictors import (
    AllOnesMask,
    FilesPredictor,
    SensorPredictor,
    SimulatedPredictor,
    SimulatedPredictorParams,
    make_predictor,
    predictor_params,
)
from frontend_eval.predictors.files import frame_files, write_frame
from frontend_eval.predictors.simulated import drawn_scale
from tests.support import KITTI_SAMPLE as SAMPLE

SAMPLE_PRED = SAMPLE / "predictions" / "mvs_gt_poses"

ZERO = dict(scale_sigma=0.0, lowfreq_amplitude=0.0, edge_blur_px=0.0, mask_noise=0.0, mask_blur_px=0.0,
            dynamic_miss_rate=0.0, dynamic_jitter_px=0, semantic_noise=0.0, semantic_blur_px=0.0,
            semantic_confusion=0.0)


# ---------------------------------------------------------------------------------------------------------------
# fixtures


class FakeSequence(Sequence):
    """A hand-made in-memory sequence of frames (depth / semantics / dynamic optional)."""

    kind = "fake"

    def __init__(self, name, depths, root="/nonexistent/fake", class_names=None, semantics=None, hw=None):
        self.name, self.root = name, Path(root)
        self.height, self.width = hw if hw is not None else depths[0].shape
        self.K = np.array([[100.0, 0, self.width / 2], [0, 100.0, self.height / 2], [0, 0, 1]])
        self.timestamps = np.arange(len(depths), dtype=float) * 0.1
        self.poses, self.valid = None, np.ones(len(depths), bool)
        self.depths, self.semantics, self.class_names = depths, semantics, class_names

    @property
    def has_depth(self):
        return self.depths[0] is not None

    @property
    def has_semantics(self):
        return self.semantics is not None

    def _load(self, i):
        g = np.zeros((self.height, self.width), np.float32)
        return Frame(index=i, timestamp=float(i) * 0.1, color=np.repeat(g[:, :, None], 3, 2), gray=g, K=self.K,
                     depth=self.depths[i], semantics=None if self.semantics is None else self.semantics[i],
                     path=self.root / f"{i:06d}.png")


def _generate(tmp_path_factory, scene, frames):
    synthetic = pytest.importorskip("frontend_eval.datasets.synthetic")
    out = tmp_path_factory.mktemp(scene)
    synthetic.generate(scene, out, frames=frames, seed=3)
    return open_dataset(out).sequences()[0]


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    return _generate(tmp_path_factory, "street", 4)


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    return _generate(tmp_path_factory, "room", 2)


def _inv(depth, far=80.0):
    valid = depth > 0
    out = np.full(depth.shape, 1.0 / far)
    out[valid] = 1.0 / depth[valid].astype(np.float64)
    return out, valid


def _auc(score, positive):
    """Mann-Whitney AUC: P(score of a positive > score of a negative), ties counted half (average ranks)."""
    s = score.ravel().astype(np.float64)
    pos = positive.ravel()
    order = np.argsort(s, kind="mergesort")
    ranks = np.empty(len(s))
    ranks[order] = np.arange(1, len(s) + 1)
    _, inv, counts = np.unique(s, return_inverse=True, return_counts=True)
    first = np.cumsum(counts) - counts  # average ranks of ties
    ranks = (first + (counts + 1) / 2.0)[inv]
    n_pos, n_neg = pos.sum(), (~pos).sum()
    return (ranks[pos].sum() - n_pos * (n_pos + 1) / 2.0) / (n_pos * n_neg)


def _miou(gt, pred, c):
    """Mean IoU over the classes present in the ground truth (ignore label 255 skipped)."""
    k = gt != 255
    cm = np.bincount(gt[k].astype(np.int64) * c + pred[k], minlength=c * c).reshape(c, c)
    inter = np.diag(cm)
    union = cm.sum(0) + cm.sum(1) - inter
    present = cm.sum(1) > 0
    return float((inter[present] / union[present]).mean())


# ---------------------------------------------------------------------------------------------------------------
# simulated: inverse depth


def test_auc_formula_sanity():
    rng = np.random.default_rng(0)
    assert _auc(np.array([0.1, 0.2, 0.8, 0.9]), np.array([False, False, True, True])) == 1.0
    assert _auc(np.ones(6), np.array([1, 0, 1, 0, 1, 0], bool)) == 0.5
    x = rng.random(4000)
    assert abs(_auc(x, rng.random(4000) < 0.3) - 0.5) < 0.05


def test_simulated_zero_error_is_exact_inverse_depth(street):
    pred = SimulatedPredictor(SimulatedPredictorParams(**ZERO)).predict(street, [0, 2])
    for b, i in enumerate([0, 2]):
        inv, valid = _inv(street[i].depth)
        got = pred.inv_depth[b].numpy()
        assert np.array_equal(got[valid], inv[valid].astype(np.float32))
        assert (~valid).any() and np.allclose(got[~valid], 1.0 / 80.0)  # the street has sky
    assert pred.inv_depth.dtype == torch.float32 and (pred.inv_depth > 0).all()


def test_simulated_global_scale_matches_configured_sigma(street):
    p = SimulatedPredictorParams(**{**ZERO, "scale_sigma": 0.3, "lowfreq_amplitude": 0.05, "edge_blur_px": 1.5})
    pred = SimulatedPredictor(p).predict(street, [0, 1, 2, 3])
    for b in range(4):
        inv, valid = _inv(street[b].depth)
        ratio = np.median(pred.inv_depth[b].numpy()[valid] / inv[valid])
        assert abs(np.log(ratio) - np.log(drawn_scale(p, street.name, b))) < 0.03
    logs = np.log([drawn_scale(p, street.name, i) for i in range(600)])
    assert abs(logs.mean()) < 0.04 and abs(logs.std() - 0.3) < 0.03


def test_simulated_lowfreq_field_amplitude_and_smoothness(street):
    p = SimulatedPredictorParams(**{**ZERO, "lowfreq_amplitude": 0.1, "lowfreq_cells": 4})
    got = SimulatedPredictor(p).predict(street, [1]).inv_depth[0].numpy().astype(np.float64)
    inv, _ = _inv(street[1].depth)
    err = np.log(got / inv)
    assert abs(err.std() - 0.1) < 0.005
    # low frequency: neighbouring pixels 4 px apart have nearly the same error
    a, b = err[:, :-4].ravel(), err[:, 4:].ravel()
    assert np.corrcoef(a, b)[0, 1] > 0.95


def test_simulated_edge_blur_only_near_discontinuities(street):
    p = SimulatedPredictorParams(**{**ZERO, "edge_blur_px": 2.0})
    got = SimulatedPredictor(p).predict(street, [0]).inv_depth[0].numpy()
    inv, _ = _inv(street[0].depth)
    inv = inv.astype(np.float32)
    k = np.ones((3, 3), np.uint8)
    hi, lo = cv2.dilate(inv, k), cv2.erode(inv, k)
    jump = (hi > 1.15 * lo) & (hi - lo > 0.005)
    far = cv2.distanceTransform((~jump).astype(np.uint8), cv2.DIST_L2, 5) > 12
    assert np.allclose(got[far], inv[far], rtol=1e-3)
    assert np.abs(got[jump] - inv[jump]).mean() > 0.2 * np.abs(hi - lo)[jump].mean() / 2


# ---------------------------------------------------------------------------------------------------------------
# simulated: outlier mask


def test_simulated_mask_low_on_dynamic_objects(street):
    pred = SimulatedPredictor().predict(street, [0, 1, 2, 3])
    masks = pred.inlier_prob.numpy()
    dyn = np.stack([street[i].dynamic for i in range(4)])
    assert dyn.mean() > 0.01
    assert masks.min() >= 0 and masks.max() <= 1
    assert masks[~dyn].mean() - masks[dyn].mean() > 0.4
    assert _auc(1.0 - masks, dyn) > 0.8


def test_simulated_mask_boundaries_thin_and_misses(street):
    p = SimulatedPredictorParams(**ZERO)
    f = street[0]
    m = SimulatedPredictor(p).predict(street, [0]).inlier_prob[0].numpy()
    assert np.allclose(m[f.dynamic], p.dynamic_mask_value)
    pole = f.semantics == street.class_names.index("pole")
    assert pole.any() and np.all(m[pole & ~f.dynamic] <= p.thin_mask_value)
    inv, _ = _inv(f.depth)
    inv = inv.astype(np.float32)
    hi, lo = cv2.dilate(inv, np.ones((3, 3), np.uint8)), cv2.erode(inv, np.ones((3, 3), np.uint8))
    edge = (hi > 1.15 * lo) & (hi - lo > 0.005) & ~f.dynamic
    assert edge.any() and np.all(m[edge] <= p.boundary_mask_value)
    assert np.isclose(np.median(m[~f.dynamic]), p.static_mask_value)
    missed = SimulatedPredictor(SimulatedPredictorParams(**{**ZERO, "dynamic_miss_rate": 1.0}))
    m2 = missed.predict(street, [0]).inlier_prob[0].numpy()
    assert m2[f.dynamic].mean() > 0.5  # every moving object missed


# ---------------------------------------------------------------------------------------------------------------
# simulated: determinism, semantics, checks


def test_simulated_deterministic_and_batch_independent(street):
    a = SimulatedPredictor(SimulatedPredictorParams(seed=7))
    both = a.predict(street, [3, 1])
    one, three = a.predict(street, [1]), a.predict(street, [3])
    again = SimulatedPredictor(SimulatedPredictorParams(seed=7)).predict(street, [3, 1])
    for name in ("inv_depth", "inlier_prob", "class_probs"):
        t = getattr(both, name)
        assert torch.equal(t, torch.cat([getattr(three, name), getattr(one, name)]))
        assert torch.equal(t, getattr(again, name))
    other = SimulatedPredictor(SimulatedPredictorParams(seed=8)).predict(street, [3, 1])
    assert not torch.equal(both.inv_depth, other.inv_depth)


@pytest.mark.parametrize("scene", ["street", "room"])
def test_simulated_semantics_softmax_and_realistic_miou(scene, request):
    seq = request.getfixturevalue(scene)
    c = len(seq.class_names)
    idx = list(range(len(seq)))
    probs = SimulatedPredictor().predict(seq, idx).class_probs
    assert probs.shape == (len(idx), c, seq.height, seq.width)
    assert torch.allclose(probs.sum(1), torch.ones(()), atol=1e-5) and probs.min() >= 0
    miou = np.mean([_miou(seq[i].semantics, probs[b].argmax(0).numpy(), c) for b, i in enumerate(idx)])
    assert 0.45 < miou < 0.85, miou
    exact = SimulatedPredictor(SimulatedPredictorParams(**ZERO)).predict(seq, [0]).class_probs[0].argmax(0).numpy()
    assert _miou(seq[0].semantics, exact, c) == 1.0


def test_simulated_room_has_no_dynamic_gt_but_works(room):
    pred = SimulatedPredictor().predict(room, [0])
    assert pred.inv_depth.shape == (1, room.height, room.width)
    assert pred.inlier_prob.mean() > 0.8  # a static room: mostly inliers


def test_simulated_check_rejects_missing_ground_truth():
    seq = FakeSequence("nogt", [None, None], hw=(8, 8))
    with pytest.raises(DataError, match="depth, semantics"):
        SimulatedPredictor().check(seq)
    nodyn = FakeSequence("nodyn", [np.ones((8, 8), np.float32)], class_names=["a", "b"],
                         semantics=[np.zeros((8, 8), np.uint8)])
    with pytest.raises(DataError, match="dynamic objects"):
        SimulatedPredictor().check(nodyn)
    with pytest.raises(ConfigError, match="bogus"):
        SimulatedPredictorParams.from_dict({"bogus": 1})


# ---------------------------------------------------------------------------------------------------------------
# files


def _write_npy_layout(folder, n, h, w, c=3, with_mask=True, logits=True):
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(1)
    truth = []
    for i in range(n):
        inv = rng.uniform(0.02, 0.5, (h, w)).astype(np.float32)
        np.save(folder / f"{i:06d}_invdepth.npy", inv)
        mask = rng.random((h, w)).astype(np.float32)
        if with_mask:
            np.save(folder / f"{i:06d}_mask.npy", mask)
        scores = rng.normal(0, 2, (c, h, w)).astype(np.float32)
        if not logits:
            scores = np.exp(scores) / np.exp(scores).sum(0, keepdims=True)
        np.save(folder / f"{i:06d}_probs.npy", scores.astype(np.float32))
        truth.append((inv, mask, scores))
    return truth


def test_files_npy_round_trip_and_logits(tmp_path):
    seq = FakeSequence("seqA", [None] * 3, class_names=["a", "b", "c"], hw=(6, 10))
    truth = _write_npy_layout(tmp_path / "seqA", 3, 6, 10)
    pred = FilesPredictor(tmp_path).predict(seq, [2, 0])
    for b, i in enumerate([2, 0]):
        inv, mask, logits = truth[i]
        assert np.array_equal(pred.inv_depth[b].numpy(), inv)
        assert np.array_equal(pred.inlier_prob[b].numpy(), mask)
        e = np.exp(logits - logits.max(0))
        assert np.allclose(pred.class_probs[b].numpy(), e / e.sum(0), atol=1e-6)
    # probabilities are kept as they are; DIR may be the sequence folder itself
    truth = _write_npy_layout(tmp_path / "probs", 3, 6, 10, logits=False)
    p = FilesPredictor(tmp_path / "probs").predict(seq, [1])
    assert np.allclose(p.class_probs[0].numpy(), truth[1][2], atol=1e-6)


def test_files_writer_round_trip(tmp_path):
    """write_frame stores float32 arrays under the names the reader looks for; without probabilities a stale
    _probs.npy of the frame is removed (the reader then serves none)."""
    seq = FakeSequence("seqW", [None] * 2, class_names=["a", "b"], hw=(4, 5))
    rng = np.random.default_rng(0)
    folder = tmp_path / "seqW"
    frames = []
    for i in range(2):
        inv = rng.uniform(0.1, 2.0, (4, 5))
        mask = rng.uniform(0.0, 1.0, (4, 5))
        probs = rng.dirichlet([1.0, 1.0], (4, 5)).transpose(2, 0, 1)
        write_frame(folder, i, inv, mask, probs)
        frames.append((inv, mask, probs))
    assert sorted(p.name for p in folder.iterdir()) == sorted(p.name for i in range(2)
                                                              for p in frame_files(folder, i, True))
    pred = FilesPredictor(tmp_path).predict(seq, [1, 0])
    for b, i in enumerate([1, 0]):
        inv, mask, probs = frames[i]
        assert np.array_equal(pred.inv_depth[b].numpy(), inv.astype(np.float32))
        assert np.array_equal(pred.inlier_prob[b].numpy(), mask.astype(np.float32))
        assert np.allclose(pred.class_probs[b].numpy(), probs, atol=1e-6)
    for i in range(2):
        write_frame(folder, i, frames[i][0], frames[i][1], None)
    assert not any(p.name.endswith("_probs.npy") for p in folder.iterdir())
    assert FilesPredictor(tmp_path).predict(seq, [0]).class_probs is None


def test_files_png_layout(tmp_path):
    seq = FakeSequence("seqP", [None] * 2, hw=(5, 7))
    rng = np.random.default_rng(2)
    vals, masks = [], []
    for i in range(2):
        v = rng.integers(256, 60000, (5, 7)).astype(np.uint16)  # metres x 256
        m = rng.integers(0, 256, (5, 7)).astype(np.uint8)
        cv2.imwrite(str(tmp_path / f"{i:06d}_depth.png"), v)
        cv2.imwrite(str(tmp_path / f"{i:06d}_mask.png"), m)
        vals.append(v)
        masks.append(m)
    pred = FilesPredictor(tmp_path).predict(seq, [0, 1])
    for i in range(2):
        assert np.allclose(pred.inv_depth[i].numpy(), 256.0 / vals[i].astype(np.float64), rtol=1e-6)
        assert np.allclose(pred.inlier_prob[i].numpy(), masks[i] / 255.0)
    assert pred.class_probs is None


def test_files_resize_with_one_warning(tmp_path):
    seq = FakeSequence("seqR", [None] * 2, class_names=["a", "b", "c"], hw=(6, 10))
    _write_npy_layout(tmp_path, 2, 12, 20)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        pred = FilesPredictor(tmp_path).predict(seq, [0, 1])
    assert sum("resized" in str(w.message) for w in rec) == 1
    assert pred.inv_depth.shape == (2, 6, 10) and (pred.inv_depth > 0).all()
    assert torch.allclose(pred.class_probs.sum(1), torch.ones(()), atol=1e-5)


def test_files_missing_mask_gives_ones_with_warning(tmp_path):
    seq = FakeSequence("s", [None], hw=(4, 4))
    np.save(tmp_path / "000000_invdepth.npy", np.full((4, 4), 0.1, np.float32))
    np.save(tmp_path / "000000_conf.npy", np.full((4, 4), 0.2, np.float32))
    with pytest.warns(UserWarning, match="all-ones mask"):
        pred = FilesPredictor(tmp_path).predict(seq, [0])
    assert torch.equal(pred.inlier_prob, torch.ones(1, 4, 4))
    conf = FilesPredictor(tmp_path, mask_from_conf=True).predict(seq, [0])
    assert torch.allclose(conf.inlier_prob, torch.full((1, 4, 4), 0.2))


def test_files_errors_name_the_file(tmp_path):
    seq = FakeSequence("seqE", [None] * 3, class_names=["a", "b", "c"], hw=(6, 10))
    _write_npy_layout(tmp_path, 3, 6, 10)
    (tmp_path / "000001_invdepth.npy").unlink()
    with pytest.raises(DataError) as exc:
        FilesPredictor(tmp_path).check(seq)
    assert exc.value.path == tmp_path / "000001_invdepth.npy"
    bad = np.full((6, 10), 0.1, np.float32)
    bad[2, 3] = np.nan
    np.save(tmp_path / "000001_invdepth.npy", bad)
    with pytest.raises(DataError, match="finite") as exc:
        FilesPredictor(tmp_path).predict(seq, [1])
    assert exc.value.path == tmp_path / "000001_invdepth.npy"
    np.save(tmp_path / "000001_invdepth.npy", np.zeros((6, 10), np.float32))
    with pytest.raises(DataError, match="> 0"):
        FilesPredictor(tmp_path).predict(seq, [1])
    np.save(tmp_path / "000001_invdepth.npy", np.ones((2, 6, 10), np.float32))
    with pytest.raises(DataError, match="shape") as exc:
        FilesPredictor(tmp_path).predict(seq, [1])
    assert exc.value.path == tmp_path / "000001_invdepth.npy"
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no predictions for sequence 'seqE'"):
        FilesPredictor(tmp_path / "empty").check(seq)
    with pytest.raises(DataError, match="does not exist"):
        FilesPredictor(tmp_path / "nowhere").check(seq)


def test_files_reads_shared_sample():
    if not SAMPLE_PRED.is_dir():
        pytest.skip(f"shared KITTI sample predictions not found at {SAMPLE_PRED} (a user's clone has no ../shared)")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        seq = open_dataset(SAMPLE).sequences()[0]
        p = make_predictor(f"files:{SAMPLE_PRED}", seq)
        pred = p.predict(seq, [0, 25, 50])
    for b, i in enumerate([0, 25, 50]):
        stored = np.load(SAMPLE_PRED / seq.name / f"{i:06d}_invdepth.npy")
        assert np.array_equal(pred.inv_depth[b].numpy(), stored)
    assert torch.equal(pred.inlier_prob, torch.ones_like(pred.inlier_prob))  # _conf.npy is not a mask
    assert pred.class_probs is None


# ---------------------------------------------------------------------------------------------------------------
# sensor, AllOnesMask, make_predictor


def test_sensor_fills_holes_and_lowers_their_inlier_prob():
    d = np.full((20, 30), 2.0, np.float32)
    d[:, 15:] = 4.0
    d[5:8, 3:6] = 0.0      # a hole inside the 2 m region
    d[10:12, 25:28] = 0.0  # a hole inside the 4 m region
    seq = FakeSequence("sens", [d])
    pred = SensorPredictor().predict(seq, [0])
    inv, m = pred.inv_depth[0].numpy(), pred.inlier_prob[0].numpy()
    assert np.allclose(inv[5:8, 3:6], 0.5) and np.allclose(inv[10:12, 25:28], 0.25)
    assert np.array_equal(inv[d > 0], (1.0 / d[d > 0]).astype(np.float32))
    assert np.all(m[d == 0] == 0.3) and np.all(m[:, 14:16] == 0.5)  # hole, depth edge
    assert m[0, 0] == 1.0 and m[19, 29] == 1.0
    with pytest.raises(DataError, match="needs depth"):
        SensorPredictor().check(FakeSequence("nodepth", [None], hw=(4, 4)))


def test_all_ones_mask_keeps_depth(street):
    inner = SimulatedPredictor()
    base = inner.predict(street, [0, 2])
    ones = AllOnesMask(inner).predict(street, [0, 2])
    assert torch.equal(ones.inlier_prob, torch.ones_like(base.inlier_prob))
    assert torch.equal(ones.inv_depth, base.inv_depth) and torch.equal(ones.class_probs, base.class_probs)
    assert AllOnesMask(inner).needs_ground_truth


def test_make_predictor_specs(tmp_path, street):
    assert isinstance(make_predictor("simulated", street, {"seed": 2}), SimulatedPredictor)
    assert isinstance(make_predictor("sensor"), SensorPredictor)
    assert isinstance(make_predictor(f"files:{tmp_path}"), FilesPredictor)
    with pytest.raises(DataError, match="model.ckpt: checkpoint file does not exist"):
        make_predictor("network:model.ckpt")
    with pytest.raises(ConfigError, match=r"unknown predictor 'magic'.*simulated.*files:DIR.*sensor"):
        make_predictor("magic")
    with pytest.raises(DataError):
        make_predictor(f"files:{tmp_path}", street)
    with pytest.raises(ConfigError, match=r"empty predictor spec \(use one of: simulated, files:DIR"):
        make_predictor("  ")
    with pytest.raises(ConfigError, match="unknown predictor 'simulated:x'"):
        make_predictor("simulated:x")
    with pytest.raises(ConfigError, match="predictor spec 'files:' needs a folder: files:DIR"):
        make_predictor("files:")
    with pytest.raises(ConfigError, match="predictor spec 'network:' needs a checkpoint"):
        make_predictor("network")


def test_predictor_params_pick_the_configs_section():
    from frontend_eval.config import PredictorConfig
    from frontend_eval.predictors import SensorPredictorParams

    cfg = PredictorConfig(simulated=SimulatedPredictorParams(seed=7), sensor=SensorPredictorParams(edge_width_px=2.0))
    assert predictor_params("simulated", cfg) is cfg.simulated
    assert predictor_params(" sensor ", cfg, "cuda") is cfg.sensor
    assert predictor_params("files:/tmp/x", cfg) is None
    with pytest.raises(ConfigError, match=r"unknown predictor 'magic' \(valid: simulated, files:DIR, sensor, "
                                          r"network:CKPT, constant:METRES, multiview:PREDICTOR\)"):
        predictor_params("magic", cfg)


def test_constant_depth_predictor():
    """constant:METRES: inverse depth 1/15 everywhere at the sequence's working size, mask all ones, no classes;
    a spec without a positive finite depth is refused naming it."""
    from types import SimpleNamespace

    seq = SimpleNamespace(height=4, width=6)
    p = make_predictor("constant:15").predict(seq, [0, 3])
    assert tuple(p.inv_depth.shape) == (2, 4, 6) and p.class_probs is None
    assert torch.all(p.inv_depth == torch.tensor(1.0 / 15.0, dtype=torch.float32))
    assert torch.all(p.inlier_prob == 1.0)
    for bad in ("constant:", "constant:-3", "constant:nan", "constant:far"):
        with pytest.raises(ConfigError, match=r"the depth must be a positive number of metres"):
            make_predictor(bad)
