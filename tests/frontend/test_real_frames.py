"""Regression tests of issue 15's causes on real KITTI frames (../shared; skipped without it): each test fails on
the code before its fix and passes after it (results/real/README.md has the per-snippet numbers)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from frontend_eval.config import preset
from frontend_eval.datasets import open_dataset
from frontend_eval.frontend.pyramid import build_levels
from frontend_eval.frontend.solver import _checked_start
from frontend_eval.frontend.tracking import track
from frontend_eval.predictors.factory import make_predictor
from tests.support import KITTI_SAMPLE, needs

pytestmark = needs(KITTI_SAMPLE, "the real KITTI excerpt turn_51")


@pytest.fixture(scope="module")
def turn_51():
    """turn_51 at 128x416 with its MVS prior: (sequence, inverse depth of frame 0 (1,H,W), K (1,3,3))."""
    seq = open_dataset(KITTI_SAMPLE, size=(128, 416)).sequences()[0]
    with pytest.warns(UserWarning):  # the prior has no outlier masks
        pred = make_predictor(f"files:{KITTI_SAMPLE}/predictions/mvs_gt_poses", seq)
    mu = torch.as_tensor(pred.predict(seq, [0]).inv_depth[:1]).float()
    return seq, mu, torch.as_tensor(seq.K).float()[None]


def _true_T_f_kf(seq, f: int, kf: int = 0) -> torch.Tensor:
    return torch.from_numpy(np.linalg.inv(seq.poses[f]) @ seq.poses[kf]).float()[None]


def _position_error(T_f_kf: torch.Tensor, T_true: torch.Tensor) -> float:
    """Distance between the camera centres of two keyframe -> frame poses, m."""
    c = torch.linalg.inv(T_f_kf.double())[0, :3, 3]
    c_true = torch.linalg.inv(T_true.double())[0, :3, 3]
    return float((c - c_true).norm())


@pytest.mark.parametrize("frame,unchecked_error", [(3, 0.08), (4, 0.5)])
def test_tracking_started_at_the_truth_stays_there(turn_51, frame, unchecked_error):
    """Cause 2 (fails without the coarse-level check): frames 3 and 4 of turn_51 against keyframe 0 (3 and 4 m of
    forward motion through a turn), started at the true pose. The 32x104 level's minimum lies off the truth, and
    without the check the finer levels stay in that basin (0.10 and 0.79 m away with the preset's iterations); with
    it they restart from the start, whose fine-level cost is lower, and the estimate stays within 5 cm."""
    seq, mu, K = turn_51
    I_kf, I_f = (torch.from_numpy(seq.gray(i))[None] for i in (0, frame))
    T_true = _true_T_f_kf(seq, frame)
    params = preset("kitti").frontend.tracking
    fixed = track(I_f, I_kf, mu, K, T_f_kf_init=T_true, params=params)
    unchecked = track(I_f, I_kf, mu, K, T_f_kf_init=T_true,
                      params=dataclasses.replace(params, check_coarse_levels=False))
    assert _position_error(fixed.T_f_kf, T_true) < 0.05
    assert _position_error(unchecked.T_f_kf, T_true) > unchecked_error  # the cause, still there without the check


def test_checked_start_picks_the_cheaper_pose_per_element(turn_51):
    """_checked_start against eq. (5) at full resolution: element 0 comes from the true pose (cheaper) and keeps
    it, element 1 comes from a pose 1 m short with the truth as the pyramid's start and gets the truth back; with
    the check off both keep what they came with."""
    seq, mu, K = turn_51
    I_kf, I_f = (torch.from_numpy(seq.gray(i))[None].repeat(2, 1, 1) for i in (0, 2))
    T_true = _true_T_f_kf(seq, 2).double().numpy()[0]
    short = T_true.copy()
    short[2, 3] += 1.0  # the camera 1 m less far forward
    lv = build_levels(I_f, I_kf, mu.repeat(2, 1, 1), K.repeat(2, 1, 1), torch.ones_like(I_kf), 1)[0]
    ab = np.array([[0.97, 0.0], [0.97, 0.0]])
    T = np.stack([T_true, short])
    T_in = np.stack([short, T_true])
    params = preset("kitti").frontend.tracking
    got, ab_out = _checked_start(lv, T, ab, T_in, params)
    np.testing.assert_array_equal(got, np.stack([T_true, T_true]))
    np.testing.assert_array_equal(ab_out, ab)
    off, _ = _checked_start(lv, T, ab, T_in, dataclasses.replace(params, check_coarse_levels=False))
    np.testing.assert_array_equal(off, T)
