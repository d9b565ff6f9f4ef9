"""Regression tests on the harder synthetic sequences of ``synth`` (datasets.synthetic.Hardness): each names the
failure it guards against and what the code before issue 15 gave on it (measured on the same renders at more
frames; results/real/README.md has the tables)."""

from __future__ import annotations

import numpy as np
import pytest

from frontend_eval.config import preset
from frontend_eval.datasets import open_dataset
from frontend_eval.datasets.synthetic import Hardness, generate
from frontend_eval.frontend.pipeline import run_snippets
from frontend_eval.frontend.settings import SETTINGS
from frontend_eval.predictors.factory import make_predictor, predictor_params
from frontend_eval.sweep.metrics import trajectory_errors

pytestmark = pytest.mark.pipeline


def _run(folder, preset_name: str, spec: str, length: int, stride: int, setting: str):
    """The front-end on every snippet of the one sequence in ``folder`` -> (errors (n,) Zhou ATE or sim(3) ATE,
    failed (n,) bool, the results)."""
    cfg = preset(preset_name)
    seq = open_dataset(folder, size=(cfg.dataset.height, cfg.dataset.width)).sequences()[0]
    pred = make_predictor(spec, seq, predictor_params(spec, cfg.predictor))
    windows = [np.arange(s, s + length) for s in range(0, len(seq) - length + 1, stride)]
    results = run_snippets(seq, windows, pred, SETTINGS[setting], params=cfg.frontend)
    key = "zhou_ate" if length == 5 else "sim3_ate"
    errors = np.array([trajectory_errors(seq.poses[w], r.T_c0_c)[key] for w, r in zip(windows, results)])
    return errors, np.array([r.failed for r in results]), results


@pytest.fixture(scope="module")
def fast_room(tmp_path_factory):
    """A hand-held room turning 8 degrees a frame (median), 60 frames: two 30-frame snippets."""
    out = tmp_path_factory.mktemp("fast_room")
    generate("room", out, frames=60, seed=3, hardness=Hardness(rotation=8.0))
    return out


@pytest.mark.parametrize("setting", ["none", "full"])
def test_fast_hand_held_rotation_is_tracked(fast_room, setting):
    """Fast rotation (8 deg/frame, 20-40 px at 320 px wide) with the room's own depth (`sensor`): before issue 15
    every such snippet failed ("affine gain a = 0.02-0.2 outside [0.25, 4]" or "diverged: translation moved 1.5 m
    from the guess": 25 of 25 on seeds 0-4); the rotation fan of the scannet preset and its stronger affine
    regulariser track them all, within 5 cm."""
    errors, failed, results = _run(fast_room, "scannet", "sensor", 30, 30, setting)
    assert not failed.any(), [r.failure_reason for r in results]
    assert errors.max() < 0.05


@pytest.fixture(scope="module")
def lead_car_street(tmp_path_factory):
    """A street with a van 8-10 m ahead driving at the camera's speed (almost static in the image), 24 frames."""
    out = tmp_path_factory.mktemp("lead_car")
    generate("street", out, frames=24, seed=3, hardness=Hardness(lead_car=True))
    return out


def test_a_car_driving_ahead_does_not_hold_the_camera_back(lead_car_street):
    """The lead car covers 13-15 % of the image and moves with the camera, so a pose with less forward motion fits
    it; the coarse levels' minima lean that way. Before issue 15 the `none` setting (no mask, no posterior) gave a
    median Zhou ATE of 0.028 on these 24 frames (0.093 on 60); with the coarse-level check 0.012."""
    errors, failed, _ = _run(lead_car_street, "synthetic", "simulated", 5, 1, "none")
    assert not failed.any()
    assert np.median(errors) < 0.02


@pytest.mark.parametrize("hardness", [Hardness(exposure_jumps=True), Hardness(motion_blur=0.8),
                                      Hardness(low_texture=0.9)], ids=["exposure_jumps", "motion_blur", "low_texture"])
def test_exposure_jumps_blur_and_low_texture_stay_near_the_plain_street(tmp_path, hardness):
    """Exposure jumps (gain x0.6-0.8 or x1.25-1.6), motion blur over 80 % of the frame interval and 90 % less texture
    on the road, pavement, grass and plaster: the full setting's mean Zhou ATE stays within 2x of the same street
    without them (0.0033 there on 60 frames). These did not fail before issue 15 either (0.0039, 0.0042, 0.0039):
    they guard the affine model and the pyramid against regressions."""
    generate("street", tmp_path / "plain", frames=12, seed=3)
    generate("street", tmp_path / "hard", frames=12, seed=3, hardness=hardness)
    plain, _, _ = _run(tmp_path / "plain", "synthetic", "simulated", 5, 1, "full")
    errors, failed, _ = _run(tmp_path / "hard", "synthetic", "simulated", 5, 1, "full")
    assert not failed.any()
    assert errors.mean() < 2.0 * plain.mean() + 0.002
