"""Algorithm 1 end to end (frontend/pipeline.py) on synthetic sequences, each test against an independent truth:
the rendered depth / semantics / dynamic masks / camera poses of the generator, or the same run done another way.

Measured on the fixtures below (street 24 frames seed 3, 128x416; room 12 frames seed 3, 240x320), CPU:
- depth fusion (full, scale_sigma 0, lowfreq 0.1): median relative inverse-depth error on static measured pixels
  prior 0.0789 -> L=2 0.0582, L=4 0.0467, L=6 0.0411;
- inlier probability (pu_dw, all-ones prior 0.999, failed matches count as outlier evidence): mean on dynamic
  pixels 0.948 / static textured 0.983 (start 0), 30-38% of dynamic pixels end below the prior;
- semantics (full, max_frames 2, 2 x 12 frames, 10 keyframes): mIoU raw 0.3035 -> fused 0.3298, pixel accuracy
  0.876 -> 0.923;
- Zhou ATE over the 10 five-frame snippets (stride 2): mean full 0.0039 / none 0.0059, median 0.0034 / 0.0056;
  no snippet above 10x the median (multi-start on the first tracked frame).
"""

from __future__ import annotations

import dataclasses
import math
import os

import numpy as np
import pytest
import torch

from frontend_eval.datasets import open_dataset
from frontend_eval.errors import DataError
from frontend_eval.evaluation.ate import relative_positions, zhou_ate
from frontend_eval.evaluation.segmentation import ConfusionMatrix
from frontend_eval.frontend import pipeline
from frontend_eval.frontend.backend import Backend
from frontend_eval.frontend.batch_state import BatchState
from frontend_eval.frontend.keyframe_prior import keyframe_prior
from frontend_eval.frontend.keyframes import keyframe_due
from frontend_eval.frontend.params import FrontendParams, KeyframeParams, PosteriorParams
from frontend_eval.frontend.pipeline import run_snippets, track_frame
from frontend_eval.frontend.settings import SETTINGS
from frontend_eval.frontend.tracking import TrackingResult
from frontend_eval.predictors import (
    FramePrediction,
    Predictor,
    SimulatedPredictorParams,
    make_predictor,
)

pytestmark = pytest.mark.pipeline  # end to end: CI runs these again with FRONTEND_EVAL_NATIVE=0

synthetic = pytest.importorskip("frontend_eval.datasets.synthetic")

STREET_FRAMES = 24
ROOM_FRAMES = 12


# ---------------------------------------------------------------------------------------------------------- fixtures
def _render(tmp_path_factory, scene: str, frames: int):
    """Generate the synthetic ``scene`` (seed 3) with ``frames`` frames and open its one sequence."""
    out = tmp_path_factory.mktemp(f"pipeline_{scene}")
    synthetic.generate(scene, out, frames=frames, seed=3)
    seq = open_dataset(out).sequences()[0]
    assert len(seq) == frames
    return seq


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    return _render(tmp_path_factory, "street", STREET_FRAMES)


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    return _render(tmp_path_factory, "room", ROOM_FRAMES)


@pytest.fixture(scope="module")
def street_pred(street):
    return make_predictor("simulated", street)


# ------------------------------------------------------------------------------------------------------------ helpers
def _gt_inv_depth(frame) -> tuple[np.ndarray, np.ndarray]:
    """1/depth_gt and the mask of valid static pixels (depth measured, not on a moving object)."""
    valid = np.isfinite(frame.depth) & (frame.depth > 0)
    if frame.dynamic is not None:
        valid &= ~frame.dynamic
    inv = np.where(valid, 1.0 / np.where(valid, frame.depth, 1.0), np.nan)
    return inv, valid


def _textured(gray: np.ndarray, min_std: float = 0.02) -> np.ndarray:
    """Pixels whose 3x3 neighbourhood has an intensity std above ``min_std`` (independent of the library)."""
    g = np.pad(gray.astype(np.float64), 1, mode="edge")
    h, w = gray.shape
    stack = np.stack([g[dy:dy + h, dx:dx + w] for dy in range(3) for dx in range(3)])
    return stack.std(0) > min_std


def _rel_err(mu: np.ndarray, inv_gt: np.ndarray, mask: np.ndarray) -> float:
    return float(np.median(np.abs(mu[mask] - inv_gt[mask]) / inv_gt[mask]))


def _rot_angle(R: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


# ------------------------------------------------------------------------ 0. the torch path on --device, end to end
def test_torch_path_on_device_matches_the_cpu_default(street, street_pred, device):
    """Algorithm 1 on ``--device`` with the torch backend (the GPU path under ``pytest --device cuda``) against
    the CPU default (the C kernels where they load): the same keyframes and failures, poses within a millimetre."""
    windows = [np.arange(0, 5), np.arange(7, 12)]
    ref = run_snippets(street, windows, street_pred, SETTINGS["full"])
    dev = run_snippets(street, windows, street_pred, SETTINGS["full"], device=device,
                       backend=Backend("torch", "the device under test"))
    for a, b in zip(ref, dev):
        assert b.backend.startswith("torch") and a.failed == b.failed
        np.testing.assert_array_equal(a.is_keyframe, b.is_keyframe)
        np.testing.assert_allclose(b.T_c0_c[:, :3, 3], a.T_c0_c[:, :3, 3], atol=1e-3)


# ------------------------------------------------------------------------------ 1. depth fusion converges to the truth
def test_posterior_inverse_depth_error_falls_with_more_frames(street):
    # scale_sigma 0: a global scale error cannot be corrected by multi-view measurements with poses tracked at that
    # scale; the low-frequency multiplicative error (10 %) can.
    pred = make_predictor("simulated", street, params=SimulatedPredictorParams(scale_sigma=0.0, lowfreq_amplitude=0.1))
    params = FrontendParams(keyframe=KeyframeParams(max_frames=100, min_valid_ratio=0.0))
    inv_gt, static = _gt_inv_depth(street[0])
    errs, prior_errs, mask = {}, {}, None
    for L in (2, 4, 6):
        (r,) = run_snippets(street, [np.arange(L)], pred, SETTINGS["full"], params, keep_maps=True)
        assert not r.failed, r.failure_reason
        assert len(r.keyframes) == 1 and r.n_keyframes == 1
        kf = r.keyframes[0]
        if mask is None:  # pixels measured by the first tracked frame (the same pixels every run: same first step)
            mask = static & (kf.sigma2 < 0.999 * (0.1 * kf.prior_mu) ** 2)
            assert mask.sum() > 0.3 * static.sum()
        errs[L] = _rel_err(kf.mu, inv_gt, mask)
        prior_errs[L] = _rel_err(kf.prior_mu, inv_gt, mask)
    print(f"\n[depth] prior {prior_errs[2]:.4f}  L=2 {errs[2]:.4f}  L=4 {errs[4]:.4f}  L=6 {errs[6]:.4f}  "
          f"({int(mask.sum())} px)")
    # the prior is the same prediction in every run
    assert prior_errs[2] == prior_errs[4] == prior_errs[6]
    assert 0.05 < prior_errs[2] < 0.12  # ~ lowfreq_amplitude * 0.67 (median |N(0, 0.1)|) + edge blur
    assert errs[2] < prior_errs[2]
    assert errs[4] < 0.95 * errs[2]
    assert errs[6] < 0.97 * errs[4]
    assert errs[6] < 0.75 * prior_errs[2]


def test_posterior_parts_update_only_the_named_factors(street, street_pred):
    # one tracked frame: one update from the same state, so each partial run carries one factor of the full run's
    maps = {}
    for parts in ("both", "inlier_ratio", "inverse_depth"):
        params = FrontendParams(keyframe=KeyframeParams(max_frames=100, min_valid_ratio=0.0),
                                posterior=PosteriorParams(parts=parts))
        (r,) = run_snippets(street, [np.arange(2)], street_pred, SETTINGS["full"], params, keep_maps=True)
        assert not r.failed, r.failure_reason
        maps[parts] = r.keyframes[0]
    both, inlier, depth = maps["both"], maps["inlier_ratio"], maps["inverse_depth"]
    sigma0 = KeyframeParams().sigma0_ratio * both.prior_mu
    np.testing.assert_array_equal(inlier.mu, inlier.prior_mu)
    np.testing.assert_allclose(inlier.sigma2, sigma0**2, rtol=1e-5)
    np.testing.assert_array_equal(inlier.inlier_prob, both.inlier_prob)
    np.testing.assert_array_equal(depth.mu, both.mu)
    np.testing.assert_allclose(depth.inlier_prob, depth.prior_inlier_prob, atol=1e-6)
    moved = np.abs(both.mu - both.prior_mu) > 1e-6
    assert moved.mean() > 0.2 and (np.abs(both.inlier_prob - both.prior_inlier_prob) > 1e-3).mean() > 0.2


# ------------------------------------------------------------------------ 2. outliers and the inlier probability
@pytest.fixture(scope="module")
def pu_dw_maps(street, street_pred):
    params = FrontendParams(keyframe=KeyframeParams(max_frames=100, min_valid_ratio=0.0))
    starts = (0, 12)
    rs = run_snippets(street, [np.arange(s, s + 6) for s in starts], street_pred, SETTINGS["pu_dw"], params,
                      keep_maps=True)
    out = []
    for s, r in zip(starts, rs):
        assert not r.failed, r.failure_reason
        kf = r.keyframes[0]
        f = street[s]
        dyn = f.dynamic
        stat = ~dyn & (f.depth > 0) & _textured(f.gray)
        assert dyn.sum() > 1000 and stat.sum() > 5000
        out.append((s, kf, dyn, stat))
    return out


def test_pu_dw_prior_is_all_ones(pu_dw_maps):
    eps = KeyframeParams().mask_eps
    for _, kf, _, _ in pu_dw_maps:
        np.testing.assert_allclose(kf.prior_inlier_prob, 1.0 - eps, atol=1e-6)


def test_inlier_probability_lower_on_moving_objects_than_static(pu_dw_maps):
    for s, kf, dyn, stat in pu_dw_maps:
        gain_dyn = float((kf.inlier_prob - kf.prior_inlier_prob)[dyn].mean())
        gain_stat = float((kf.inlier_prob - kf.prior_inlier_prob)[stat].mean())
        print(f"\n[inlier] start {s}: mean E[rho] dynamic {kf.inlier_prob[dyn].mean():.6f} static textured "
              f"{kf.inlier_prob[stat].mean():.6f} prior {kf.prior_inlier_prob[dyn].mean():.6f}; "
              f"below prior: dynamic {(kf.inlier_prob < kf.prior_inlier_prob - 1e-7)[dyn].mean():.4f}")
        assert kf.inlier_prob[dyn].mean() < kf.inlier_prob[stat].mean()
        assert gain_dyn < 0.5 * gain_stat


def test_outlier_measurements_lower_inlier_probability_below_prior(pu_dw_maps):
    for _, kf, dyn, _ in pu_dw_maps:
        assert kf.inlier_prob[dyn].mean() < kf.prior_inlier_prob[dyn].mean()


# ------------------------------------------------------------------------------------- 3. semantic fusion helps
def test_semantic_fusion_improves_miou(street, street_pred):
    params = FrontendParams(keyframe=KeyframeParams(max_frames=2))
    rs = run_snippets(street, [np.arange(0, 12), np.arange(12, 24)], street_pred, SETTINGS["full"], params)
    n = len(street.class_names)
    raw, fused = ConfusionMatrix(n), ConfusionMatrix(n)
    n_kf = 0
    for r in rs:
        assert not r.failed, r.failure_reason
        assert len(r.keyframes) >= 5
        assert [k.frame for k in r.keyframes] == list(np.flatnonzero(r.is_keyframe))
        for kf in r.keyframes[1:]:
            gt = street[kf.index].semantics
            raw.update(gt, kf.raw_labels)
            fused.update(gt, kf.fused_labels)
            n_kf += 1
    # the first keyframe has nothing to fuse with: its fused labels are its raw ones
    for r in rs:
        np.testing.assert_array_equal(r.keyframes[0].raw_labels, r.keyframes[0].fused_labels)
    print(f"\n[semantics] {n_kf} keyframes: mIoU raw {raw.miou():.4f} fused {fused.miou():.4f}; "
          f"pixel acc raw {raw.pixel_accuracy():.4f} fused {fused.pixel_accuracy():.4f}")
    assert fused.miou() > raw.miou() + 0.01
    assert fused.pixel_accuracy() > raw.pixel_accuracy() + 0.02


# ----------------------------------------------------------------------------- 4. batched == one at a time
def test_batched_equals_one_at_a_time(street, street_pred):
    # keyframe criteria chosen so that the snippets switch keyframes at different frames (valid ratio vs count)
    params = FrontendParams(keyframe=KeyframeParams(max_frames=5, min_valid_ratio=0.6))
    windows = [np.arange(s, s + 5) for s in (0, 7, 15)]
    batch = run_snippets(street, windows, street_pred, SETTINGS["full"], params)
    alone = [run_snippets(street, [w], street_pred, SETTINGS["full"], params)[0] for w in windows]
    flags = [tuple(int(i) for i in np.flatnonzero(r.is_keyframe)) for r in batch]
    print(f"\n[batch] keyframes per snippet {flags}")
    assert len(set(flags)) > 1, "the snippets should switch keyframes at different frames"
    for rb, ra in zip(batch, alone):
        np.testing.assert_array_equal(rb.indices, ra.indices)
        np.testing.assert_array_equal(rb.is_keyframe, ra.is_keyframe)
        np.testing.assert_array_equal(rb.frame_failed, ra.frame_failed)
        assert rb.reasons == ra.reasons
        assert np.isfinite(rb.T_c0_c).all()
        dt = np.linalg.norm(rb.T_c0_c[:, :3, 3] - ra.T_c0_c[:, :3, 3], axis=-1).max()
        dr = max(_rot_angle(a[:3, :3].T @ b[:3, :3]) for a, b in zip(rb.T_c0_c, ra.T_c0_c))
        assert dt < 1e-4 and dr < 1e-4, (rb.start, dt, dr)
        for kb, ka in zip(rb.keyframes, ra.keyframes):
            assert kb.frame == ka.frame
            assert (kb.fused_labels != ka.fused_labels).mean() < 1e-3


# --------------------------------------------------------------------------- 5. full beats none on the street
ATE_STRIDE = 2  # starts 0, 2, ..., 18 (PIPELINE_TEST_OM_DW=1 also runs O.M.+D.W.)


@pytest.fixture(scope="module")
def ate_runs(street, street_pred):
    """Zhou ATE of every 5-frame snippet (stride ATE_STRIDE) per setting, with the default simulated predictor."""
    windows = [np.arange(s, s + 5) for s in range(0, STREET_FRAMES - 4, ATE_STRIDE)]
    gt = [relative_positions(street.poses[w]) for w in windows]
    out = {}
    # om_dw (O.M.+D.W.) only on request: it adds ~25 % to the runtime (measured: mean 0.01439, median 0.00624)
    names = ("full", "none", "om_dw") if os.environ.get("PIPELINE_TEST_OM_DW") else ("full", "none")
    for name in names:
        rs = run_snippets(street, windows, street_pred, SETTINGS[name])
        out[name] = (rs, np.array([zhou_ate(g, r.T_c0_c[:, :3, 3]) for g, r in zip(gt, rs)]))
    return windows, out


def test_full_beats_none(ate_runs):
    windows, runs = ate_runs
    ate = {k: v[1] for k, v in runs.items()}
    for name, (rs, a) in runs.items():
        assert not any(r.failed for r in rs), [r.failure_reason for r in rs if r.failed]
        assert np.isfinite(a).all(), name
    print("\n[ATE] mean " + "  ".join(f"{k} {v.mean():.5f}" for k, v in ate.items())
          + " | median " + "  ".join(f"{k} {np.median(v):.5f}" for k, v in ate.items())
          + f" | n={len(windows)}; full<none on {(ate['full'] < ate['none']).sum()} snippets")
    print("[ATE] per snippet: " + "; ".join(f"{int(w[0])}: " + "/".join(f"{ate[k][i]:.4f}" for k in ate)
                                             for i, w in enumerate(windows)))
    assert ate["full"].mean() < ate["none"].mean()
    assert np.median(ate["full"]) < 0.8 * np.median(ate["none"])  # the typical snippet, robust to the outliers below


def test_grossly_wrong_snippets_are_flagged(ate_runs):
    windows, runs = ate_runs
    rs, a = runs["full"]
    typical = np.median(a)
    gross = [int(w[0]) for w, x in zip(windows, a) if x > 10 * typical]
    print(f"\n[gross] full: snippets with ATE > 10 x median ({typical:.4f}): {gross}")
    for w, r, x in zip(windows, rs, a):
        if x > 10 * typical:
            assert r.failed, f"snippet {int(w[0])}: ATE {x:.3f} m (median {typical:.4f}) but not flagged"


# ------------------------------------------------------------------------------------------------ 6. determinism
def test_same_run_twice_is_identical(room):
    pred = make_predictor("simulated", room)
    windows = [np.arange(0, 3), np.arange(5, 8)]
    a = run_snippets(room, windows, pred, SETTINGS["full"], keep_maps=True)
    b = run_snippets(room, windows, pred, SETTINGS["full"], keep_maps=True)
    for ra, rb in zip(a, b):
        assert not ra.failed, ra.failure_reason
        np.testing.assert_array_equal(ra.T_c0_c, rb.T_c0_c)
        np.testing.assert_array_equal(ra.is_keyframe, rb.is_keyframe)
        for ka, kb in zip(ra.keyframes, rb.keyframes):
            np.testing.assert_array_equal(ka.mu, kb.mu)
            np.testing.assert_array_equal(ka.inlier_prob, kb.inlier_prob)
            np.testing.assert_array_equal(ka.fused_labels, kb.fused_labels)


# -------------------------------------------------------------------------------------- 7. garbage is flagged
class _GarbageDepth(Predictor):
    """The simulated prediction with its inverse depth replaced by ``value`` everywhere."""

    def __init__(self, inner: Predictor, value: float):
        self.inner, self.value, self.name = inner, value, f"garbage({value})"

    def predict_frame(self, sequence, index):
        f = self.inner.predict_frame(sequence, index)
        return FramePrediction(np.full_like(f.inv_depth, self.value), f.inlier_prob, f.class_probs)


@pytest.mark.parametrize("value", [float("nan"), 0.0, float("inf")])
def test_garbage_keyframe_prediction_is_an_error_naming_the_frame(room, value):
    pred = _GarbageDepth(make_predictor("simulated", room), value)
    with pytest.raises(DataError, match=r"garbage.*frame 2 with non-finite or non-positive"):
        run_snippets(room, [np.arange(2, 6)], pred, SETTINGS["full"])


@pytest.mark.parametrize("value", [float("nan"), 0.0])
def test_garbage_keyframe_prediction_masked_is_counted_and_flagged(room, value):
    pred = _GarbageDepth(make_predictor("simulated", room), value)
    params = FrontendParams(invalid_prediction="mask")
    (r,) = run_snippets(room, [np.arange(0, 4)], pred, SETTINGS["full"], params)
    assert r.invalid_prediction_pixels >= room.height * room.width  # every pixel of (at least) the first keyframe
    print(f"\n[garbage {value}] failed {r.frame_failed.tolist()} reason {r.failure_reason!r}")
    assert r.failed
    assert r.frame_failed[1:].all()
    assert all(r.reasons[1:]) and not r.reasons[0]
    assert r.failure_reason.startswith("frame 1:")
    # no tracking result is passed off as a pose: every failed frame carries the constant-motion guess, which from
    # a failed frame 1 on is the first pose (stationary). NB: scored, such a snippet gets a *finite* Zhou ATE (the
    # ground truth's first position is 2e-16, not 0, after inv(T0) @ T0), so only ``failed`` keeps it out of a mean.
    np.testing.assert_array_equal(r.T_c0_c, np.broadcast_to(np.eye(4), r.T_c0_c.shape))
    assert not r.is_keyframe[-1] and r.is_keyframe[1:-1].all()  # each failure re-inserts a keyframe (Alg. 1)


class _BlackFrame:
    """A sequence whose frame ``black`` is all black (the sensor gave nothing); everything else delegated."""

    def __init__(self, seq, black: int):
        self._seq, self._black = seq, black

    def __getattr__(self, name):
        return getattr(self._seq, name)

    def __len__(self):
        return len(self._seq)

    def __getitem__(self, i):
        f = self._seq[i]
        if i == self._black:
            f = dataclasses.replace(f, gray=np.zeros_like(f.gray), color=np.zeros_like(f.color))
        return f

    def gray(self, i):
        return self[i].gray


def test_black_frame_is_flagged(street, street_pred):
    seq = _BlackFrame(street, black=3)
    (r,) = run_snippets([seq], [np.arange(0, 5)], street_pred, SETTINGS["full"])
    print(f"\n[black frame] failed {r.frame_failed.tolist()} reasons {r.reasons}")
    assert r.frame_failed[3]
    assert r.reasons[3]
    assert not r.frame_failed[:3].any()


# ------------------------------------------------------------------------- 8. the steps of Algorithm 1, by hand
def test_keyframe_due_each_criterion_alone_and_none():
    params = KeyframeParams(max_frames=10, min_valid_ratio=0.5)
    cases = [  # (frames since the keyframe, |V| ratio, tracking failed) -> due
        ((10, 0.9, False), True),   # N frames since the keyframe, alone
        ((3, 0.49, False), True),   # |V| ratio below the threshold, alone
        ((3, 0.9, True), True),     # tracking failed, alone
        ((9, 0.5, False), False),   # none: one frame short of N, the ratio at (not below) the threshold
        ((0, 1.0, False), False),   # none
        ((12, 0.1, True), True),    # all three
    ]
    since = torch.tensor([c[0][0] for c in cases])
    ratio = torch.tensor([c[0][1] for c in cases])
    failed = torch.tensor([c[0][2] for c in cases])
    assert keyframe_due(since, ratio, failed, params).tolist() == [c[1] for c in cases]


def _pose(theta: float, t) -> torch.Tensor:
    """Rotation by theta about the camera's y axis and translation t, (4,4) float64."""
    c, s = np.cos(theta), np.sin(theta)
    T = np.eye(4)
    T[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    T[:3, 3] = t
    return torch.from_numpy(T)


def _failed_tracking(calls):
    """A stand-in for tracking.track that records its initial pose and fails (so the guess becomes the pose)."""
    def stub(I_f, I_kf, mu, K, T_f_kf_init=None, extra_guesses=None, **_):
        calls.append((T_f_kf_init.clone(), extra_guesses))
        B = I_f.shape[0]
        nan = torch.full((B,), float("nan"))
        return TrackingResult(T_f_kf=torch.full((B, 4, 4), float("nan")), a=nan, b=nan, valid_ratio=torch.zeros(B),
                              n_valid=torch.zeros(B, dtype=torch.int64), photometric_error=torch.zeros(B),
                              cost=torch.full((B,), float("inf")), iterations=torch.zeros(B, dtype=torch.int64),
                              translation_condition=nan.double(), failed=torch.ones(B, dtype=torch.bool),
                              reasons=["stub"] * B)
    return stub


@pytest.mark.parametrize("constant_motion", [True, False])
def test_track_frame_starts_from_the_constant_motion_guess(monkeypatch, constant_motion):
    # the camera turns by 4 degrees and moves by t (in its own frame) every frame: T_w_c(k) = M^k, M = [R(θ), t].
    # Constant motion predicts T_w_c(2) = T_w_c(1) (T_w_c(0)^-1 T_w_c(1)) = M^2, by hand: R(2θ), t + R(θ) t;
    # and T_w_c(3) = M^3 = [R(3θ), t + R(θ) t + R(2θ) t].
    theta, t = np.deg2rad(4.0), np.array([0.05, -0.01, 0.8])

    def rot(a):
        return _pose(a, np.zeros(3))[:3, :3].numpy()

    M = _pose(theta, t)
    M2 = _pose(2 * theta, t + rot(theta) @ t)
    M3 = _pose(3 * theta, t + rot(theta) @ t + rot(2 * theta) @ t)
    calls = []
    monkeypatch.setattr(pipeline, "track", _failed_tracking(calls))
    h = w = 16
    K = torch.tensor([[[20.0, 0, 7.5], [0, 20.0, 7.5], [0, 0, 1]]])
    prior = keyframe_prior(torch.full((1, h, w), 0.5), torch.ones(1, h, w), 0.1, 10.0)
    st = BatchState.start([None], [np.arange(4)], K, torch.rand(1, h, w), prior, prior.mu, None, [0])
    st.T_w_c[0, 1] = M  # frame 1 tracked
    params = FrontendParams(constant_motion=constant_motion, initial_forward_guesses=(0.1,),
                            retry_rotation_guesses_deg=())  # no retry: one call per frame
    image = torch.rand(1, h, w)
    for i in (2, 3):
        tracked = track_frame(st, i, image, SETTINGS["none"], params, Backend("torch", "test"))
        assert not bool(tracked.ok[0]) and st.failed[0, i] and st.reasons[0][i] == "stub"
    expected = (M2, M3) if constant_motion else (M, M)  # without the model: the last pose
    for (T_init, guesses), T_w_c, exp in zip(calls, (st.T_w_c[0, 2], st.T_w_c[0, 3]), expected):
        torch.testing.assert_close(T_w_c, exp, atol=1e-12, rtol=0)  # a failed frame keeps the guess
        # tracking starts from the guess against the keyframe (frame 0, the identity): T_f_kf = T_w_c^-1
        torch.testing.assert_close(T_init[0].double(), torch.linalg.inv(exp), atol=1e-6, rtol=0)
        assert (guesses is None) == constant_motion  # forward guesses only without a motion history
    assert int(st.frames_since_kf[0]) == 2


def test_backend_is_recorded(room):
    pred = make_predictor("simulated", room)
    (r,) = run_snippets(room, [np.arange(0, 3)], pred, SETTINGS["none"], backend=Backend("torch", "chosen by the test"))
    assert r.backend == "torch (chosen by the test)"


def test_rotation_guesses_turn_the_guess_about_each_camera_axis():
    """_rotation_guesses: for each angle six starts R_δ T with R_δ a turn by ±angle about the current camera's x, y,
    z axes (Rodrigues by hand: about y by θ, R = [[c, 0, s], [0, 1, 0], [−s, 0, c]]); none without angles."""
    from frontend_eval.frontend.pipeline import _extra_guesses, _rotation_guesses

    T = torch.eye(4, dtype=torch.float64)[None].repeat(2, 1, 1)
    T[1, :3, 3] = torch.tensor([0.5, -0.2, 1.0], dtype=torch.float64)
    g = _rotation_guesses(T, (4.0, 8.0))
    assert g.shape == (12, 2, 4, 4)
    th = math.radians(8.0)
    c, s = math.cos(th), math.sin(th)
    R_y = torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=torch.float64)
    torch.testing.assert_close(g[6 + 2, 1, :3, :3], R_y)  # second angle, +y
    torch.testing.assert_close(g[6 + 2, 1, :3, 3], R_y @ T[1, :3, 3])  # R_δ T: the translation turns too
    angles = torch.rad2deg(torch.arccos(((g[..., 0, 0] + g[..., 1, 1] + g[..., 2, 2]) - 1) / 2))
    torch.testing.assert_close(angles, torch.tensor([4.0] * 6 + [8.0] * 6, dtype=torch.float64)[:, None].expand(12, 2))
    assert _rotation_guesses(T, ()) is None
    assert _extra_guesses(T, torch.ones(2, 4, 4), True, FrontendParams()) is None  # history, no fan: no extras


def test_a_failed_frame_is_retried_from_more_starts(monkeypatch):
    """_retry_failed: a pair that diverged is tracked again (one pair, from the guess, the last pose and 6 turns per
    retry angle, multistart over 2 levels, a = 1, b = 0) and its result replaces the failure with the iterations
    of both tries; a pair that failed for its data ("no texture") is not retried and stays failed."""
    calls = []

    def stub(I_f, I_kf, mu, K, T_f_kf_init=None, extra_guesses=None, params=None, **kw):
        calls.append((I_f.shape[0], extra_guesses.shape[0] if extra_guesses is not None else 0, params, kw))
        B = I_f.shape[0]
        first = len(calls) == 1
        T = torch.full((B, 4, 4), float("nan")) if first else T_f_kf_init + 1.0
        return TrackingResult(T_f_kf=T, a=torch.ones(B), b=torch.zeros(B), valid_ratio=torch.full((B,), 0.5),
                              n_valid=torch.full((B,), 10, dtype=torch.int64), photometric_error=torch.zeros(B),
                              cost=torch.ones(B), iterations=torch.full((B,), 7 if first else 5, dtype=torch.int64),
                              translation_condition=torch.ones(B, dtype=torch.float64),
                              failed=torch.full((B,), first), reasons=(["diverged: test", "current frame has no "
                                                                        "texture (test)"] if first else [""] * B))

    monkeypatch.setattr(pipeline, "track", stub)
    h = w = 16
    K = torch.tensor([[[20.0, 0, 7.5], [0, 20.0, 7.5], [0, 0, 1]]]).repeat(2, 1, 1)
    prior = keyframe_prior(torch.full((2, h, w), 0.5), torch.ones(2, h, w), 0.1, 10.0)
    st = BatchState.start([None, None], [np.arange(3)] * 2, K, torch.rand(2, h, w), prior, prior.mu, None, [0, 0])
    st.T_w_c[:, 1] = torch.eye(4, dtype=torch.float64)
    params = FrontendParams(retry_rotation_guesses_deg=(3.0, 6.0))
    tracked = track_frame(st, 2, torch.rand(2, h, w), SETTINGS["none"], params, Backend("torch", "test"))
    assert len(calls) == 2
    assert calls[1][0] == 1 and calls[1][1] == 1 + 12  # one pair: the last pose and 2 x 6 turns
    assert calls[1][2].multistart_levels == 2
    assert tracked.ok.tolist() == [True, False]
    assert tracked.result.reasons == ["", "current frame has no texture (test)"]
    assert tracked.result.iterations.tolist() == [12, 7]
    assert st.reasons[0][2] == "" and st.reasons[1][2].startswith("current frame")
