"""The ``orb_short`` baseline against independent truth: the synthetic street's exact poses (also with extra camera
rotations applied as exact image homographies, to pin the pose convention), the real KITTI sample's ground truth,
and data on which it must fail (black, noise, identical frames, a pure rotation, a frame that cannot be tracked).

Numbers quoted in comments were measured on this checkout (OpenCV 5.1, 2 CPU cores) with the default parameters.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from frontend_eval.baselines import BaselineResult, OrbShortParams, orb_short
from frontend_eval.datasets import open_dataset
from frontend_eval.datasets.base import image_size
from frontend_eval.datasets.synthetic import generate
from frontend_eval.evaluation.ate import zhou_ate, zhou_scale
from tests.support import KITTI_SAMPLE

L = 5  # SfMLearner's snippet length


def gt_relative(T_w_c: np.ndarray) -> np.ndarray:
    """inv(T_w_c0) @ T_w_ci, written out here rather than taken from the package (independent truth)."""
    return np.stack([np.linalg.inv(T_w_c[0]) @ T for T in T_w_c])


def rotation_error_deg(T_a: np.ndarray, T_b: np.ndarray) -> float:
    """Angle of R_a^T R_b in degrees."""
    R = T_a[:3, :3].T @ T_b[:3, :3]
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def yaw(deg: float) -> np.ndarray:
    """Rotation about the camera's y axis (down) by ``deg`` degrees."""
    a = np.radians(deg)
    return np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])


def assert_failed(res: BaselineResult, n: int, *words: str) -> None:
    """A failed result: a reason (with each of ``words``), frame 0 the identity and every other pose NaN."""
    assert res.failed
    assert res.reason
    for w in words:
        assert w in res.reason, res.reason
    assert res.T_c0_c.shape == (n, 4, 4) and res.T_c0_c.dtype == np.float64
    np.testing.assert_array_equal(res.T_c0_c[0], np.eye(4))
    assert np.isnan(res.T_c0_c[1:]).all()


@pytest.fixture(scope="module")
def street(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("street")
    generate("street", root, frames=6, seed=1)
    return root


def open_street(root: Path, size=None):
    ds = open_dataset(root, size=size) if size else open_dataset(root)
    return ds.sequence(ds.sequence_names[0])


@pytest.fixture(scope="module")
def street_256(street):
    """Frames 0..4 of the street at 256x832 (gray float32), its K and the ground-truth relative poses."""
    seq = open_street(street, (256, 832))
    return [seq.gray(i) for i in range(L)], seq.K, gt_relative(seq.poses[:L])


# ---------------------------------------------------------------------------------------------------------------
# Synthetic street: exact ground truth


def test_street_256x832_matches_ground_truth(street_256):
    images, K, gt = street_256
    res = orb_short(images, K)
    assert not res.failed, res.reason
    assert res.reason == ""
    T = res.T_c0_c
    assert T.shape == (L, 4, 4) and T.dtype == np.float64
    np.testing.assert_array_equal(T[0], np.eye(4))
    np.testing.assert_allclose(np.linalg.norm(T[1, :3, 3]), 1.0, rtol=1e-9)  # the first pair's unit translation
    for Ti in T:
        np.testing.assert_allclose(Ti[:3, :3] @ Ti[:3, :3].T, np.eye(3), atol=1e-9)
        np.testing.assert_array_equal(Ti[3], [0, 0, 0, 1])
    ate = zhou_ate(gt[:, :3, 3], T[:, :3, 3])
    assert ate < 0.08  # measured 0.030 m (the camera moves 0.93 m a frame)
    # camera-to-first-camera: the car drives forward, so camera i lies ahead (+z) of camera 0 in camera-0 coordinates
    # (the inverse convention would put it behind); the fitted scale is then positive, about GT |t_1| = 0.93 m
    assert np.all(np.diff(T[:, 2, 3]) > 0.5)
    assert 0.8 < zhou_scale(gt[:, :3, 3], T[:, :3, 3]) < 1.1  # measured 0.966
    rot = [rotation_error_deg(gt[i], T[i]) for i in range(L)]
    assert max(rot) < 0.5, rot  # measured at most 0.14 deg
    assert res.n_points >= 100  # measured 447
    assert res.seconds > 0


def test_convention_with_exact_extra_rotations(street_256):
    """Frame i re-rendered as seen by its camera turned by yaw(1.5 i deg) about the optical centre, which is exactly
    the homography K R K^-1: X_ci' = R X_ci, so the truth is T_c0_ci' = T_c0_ci @ [R^T | 0]. With 1.4-5.8 deg of true
    rotation the inverse convention (world-to-camera poses) would be off by 2.9-11.4 deg."""
    images, K, gt = street_256
    H, W = images[0].shape
    warped, truth = [np.round(images[0] * 255).astype(np.uint8)], [np.eye(4)]
    for i in range(1, L):
        R = yaw(1.5 * i)
        img = np.round(images[i] * 255).astype(np.uint8)
        warped.append(cv2.warpPerspective(img, K @ R @ np.linalg.inv(K), (W, H), flags=cv2.INTER_LINEAR))
        turn = np.eye(4)
        turn[:3, :3] = R.T
        truth.append(gt[i] @ turn)
    truth = np.stack(truth)
    res = orb_short(warped, K)
    assert not res.failed, res.reason
    T = res.T_c0_c
    for i in range(1, L):
        assert rotation_error_deg(truth[i], T[i]) < 0.5  # measured at most 0.12 deg
        assert rotation_error_deg(truth[i], np.linalg.inv(T[i])) > 2.5  # the wrong convention is far off
    assert zhou_ate(truth[:, :3, 3], T[:, :3, 3]) < 0.08  # measured 0.026 m
    assert zhou_scale(truth[:, :3, 3], T[:, :3, 3]) > 0  # same direction of travel


def test_street_at_working_resolution_128x416_works(street):
    """At the front-end's 128x416 this snippet still initialises and tracks (206 points; works, no failure); its ATE
    is 0.035 m, but over the 26 snippets of each of two 30-frame streets (seeds 1, 2) the mean was 0.14 / 0.17 m with
    8 / 12 of 26 above 0.1 m (256x832: 0.03 / 0.11 m, 1 / 7 above 0.1 m): ORB finds few, coarse corners there."""
    seq = open_street(street)
    assert (seq.height, seq.width) == (128, 416)
    res = orb_short([seq.gray(i) for i in range(L)], seq.K)
    assert not res.failed, res.reason
    gt = gt_relative(seq.poses[:L])
    assert zhou_ate(gt[:, :3, 3], res.T_c0_c[:, :3, 3]) < 0.1  # measured 0.035 m
    assert max(rotation_error_deg(gt[i], res.T_c0_c[i]) for i in range(L)) < 0.5  # measured 0.14 deg


def test_float_and_uint8_input_agree_and_calls_are_deterministic(street_256):
    images, K, _ = street_256
    a = orb_short(images, K)
    b = orb_short(images, K)
    c = orb_short([np.round(im * 255).astype(np.uint8) for im in images], K)
    np.testing.assert_array_equal(a.T_c0_c, b.T_c0_c)  # bit-identical
    np.testing.assert_array_equal(a.T_c0_c, c.T_c0_c)
    assert a.n_points == b.n_points == c.n_points


def test_two_frames_only(street_256):
    images, K, gt = street_256
    res = orb_short(images[:2], K)
    assert not res.failed, res.reason
    assert res.T_c0_c.shape == (2, 4, 4)
    t_true = gt[1, :3, 3] / np.linalg.norm(gt[1, :3, 3])
    angle = np.degrees(np.arccos(np.clip(res.T_c0_c[1, :3, 3] @ t_true, -1, 1)))
    assert angle < 5.0  # direction of travel; measured 2.6 deg
    assert rotation_error_deg(gt[1], res.T_c0_c[1]) < 0.5  # measured 0.04 deg


# ---------------------------------------------------------------------------------------------------------------
# Real KITTI frames


@pytest.mark.filterwarnings("ignore:.*times.txt not found")
def test_kitti_sample_snippets():
    """5 snippets of the real KITTI sample (turning 2.7 deg a frame at first) at its native 376x1241. Over all 47
    snippets of the sample: 0 failed, Zhou ATE mean 0.014 m (std 0.006, max 0.034; without bundle adjustment mean
    0.080, max 0.27), rotation error at most 0.20 deg; 0.5 s a snippet on average (at most 1.0 s) on 2 cores."""
    if not KITTI_SAMPLE.is_dir():
        pytest.skip(f"{KITTI_SAMPLE} not found: the shared KITTI sample is not beside this checkout")
    ds0 = open_dataset(KITTI_SAMPLE)
    name = ds0.sequence_names[0]
    hw = image_size(ds0.sequence(name).images[0])
    seq = open_dataset(KITTI_SAMPLE, size=hw).sequence(name)
    assert (seq.height, seq.width) == (376, 1241)
    ates, failures = [], 0
    for start in (0, 10, 20, 30, 40):
        res = orb_short([seq.gray(start + i) for i in range(L)], seq.K)
        if res.failed:
            failures += 1
            assert res.reason and np.isnan(res.T_c0_c[1:]).all()
            continue
        gt = gt_relative(seq.poses[start:start + L])
        ates.append(zhou_ate(gt[:, :3, 3], res.T_c0_c[:, :3, 3]))
        assert zhou_scale(gt[:, :3, 3], res.T_c0_c[:, :3, 3]) > 0
        rot = [rotation_error_deg(gt[i], res.T_c0_c[i]) for i in range(L)]
        assert max(rot) < 0.5, (start, rot)  # measured at most 0.13 deg (true rotation up to 10.9 deg)
    assert failures == 0  # measured 0 of 5 (0 of all 47)
    assert max(ates) < 0.06, ates  # measured 0.028, 0.009, 0.013, 0.025, 0.012 m
    assert np.mean(ates) < 0.035  # measured 0.018 m


# ---------------------------------------------------------------------------------------------------------------
# Data it must fail on: failed, a reason, NaN poses


def test_black_images_fail(street_256):
    _, K, _ = street_256
    res = orb_short([np.zeros((256, 832), np.uint8)] * L, K)
    assert_failed(res, L, "frame 0", "ORB features")
    assert res.n_points == 0


def test_noise_images_fail(street_256):
    _, K, _ = street_256
    rng = np.random.default_rng(0)
    res = orb_short([rng.random((256, 832)) for _ in range(L)], K)
    assert_failed(res, L, "ORB matches")  # measured: 4 matches between independent noise images (need 30)


def test_identical_frames_fail_for_lack_of_parallax(street_256):
    images, K, _ = street_256
    res = orb_short([images[0]] * L, K)
    assert_failed(res, L, f"frame {L - 1}", "no parallax")  # waited for parallax up to the last frame
    res = orb_short([images[0]] * L, K, OrbShortParams(wait_for_parallax=False))
    assert_failed(res, L, "frame 1", "no parallax")


def test_waits_for_parallax_like_orb_slam(street_256):
    """A camera that stands still for its first frame (frame 1 = frame 0), then moves: initialised from frames 0 and
    2, every pose against the ground truth (frame 1's is frame 0's); without waiting the snippet fails."""
    images, K, gt = street_256
    imgs = [images[0], images[0], images[1], images[2], images[3]]
    truth = np.stack([gt[0], gt[0], gt[1], gt[2], gt[3]])
    res = orb_short(imgs, K)
    assert not res.failed, res.reason
    assert zhou_ate(truth[:, :3, 3], res.T_c0_c[:, :3, 3]) < 0.02
    np.testing.assert_allclose(res.T_c0_c[1], np.eye(4), atol=0.02)  # the still frame sits on frame 0
    assert orb_short(imgs, K, OrbShortParams(wait_for_parallax=False)).failed


def test_pure_rotation_fails_for_lack_of_parallax(street_256):
    """Frame 1 = frame 0 seen by the camera turned by 3 deg (an exact homography): no translation, no structure."""
    images, K, _ = street_256
    img = np.round(images[0] * 255).astype(np.uint8)
    H, W = img.shape
    rotated = cv2.warpPerspective(img, K @ yaw(3.0) @ np.linalg.inv(K), (W, H))
    res = orb_short([img, rotated, rotated], K)
    assert_failed(res, 3, "frame 2", "no parallax")  # measured 1.47 px beyond a pure rotation (need 2)


def test_untrackable_later_frame_fails_whole_snippet(street_256):
    images, K, _ = street_256
    res = orb_short([images[0], images[1], np.zeros_like(images[2]), images[3]], K)
    assert_failed(res, 4, "frame 2")  # frame 1 was solved, but is NaN too: never a partial snippet
    assert res.n_points > 0


# ---------------------------------------------------------------------------------------------------------------
# Malformed input: ValueError naming what is wrong


@pytest.mark.parametrize("images, K, match", [
    ([np.zeros((64, 64), np.uint8)], np.eye(3), "at least 2"),
    ([], np.eye(3), "at least 2"),
    ([np.zeros((64, 64, 3), np.uint8)] * 2, np.eye(3), "image 0 must be a 2-D"),
    ([np.zeros((64, 64), np.uint8), np.zeros((64, 65), np.uint8)], np.eye(3), "image 1 has shape"),
    ([np.zeros((64, 64), np.int16)] * 2, np.eye(3), "uint8 or float"),
    ([np.zeros((64, 64)), np.full((64, 64), 2.0)], np.eye(3), r"float image 1 must lie in \[0, 1\]"),
    ([np.zeros((64, 64)), np.full((64, 64), np.nan)], np.eye(3), "non-finite"),
    ([np.zeros((0, 64), np.uint8)] * 2, np.eye(3), "empty"),
    ([np.zeros((64, 64), np.uint8)] * 2, np.eye(4), "3x3"),
    ([np.zeros((64, 64), np.uint8)] * 2, np.eye(3)[:2], "3x3"),
    ([np.zeros((64, 64), np.uint8)] * 2, np.diag([1.0, np.nan, 1.0]), "non-finite"),
    ([np.zeros((64, 64), np.uint8)] * 2, np.diag([-1.0, 1.0, 1.0]), "focal"),
    (np.zeros((64, 64), np.uint8), np.eye(3), "sequence"),
])
def test_malformed_input_raises(images, K, match):
    with pytest.raises(ValueError, match=match):
        orb_short(images, K)


def test_bad_parameters_raise():
    with pytest.raises(ValueError, match="ratio"):
        OrbShortParams(ratio=1.5)
    with pytest.raises(ValueError, match="essential_method"):
        OrbShortParams(essential_method="lmeds")
    with pytest.raises(ValueError, match="init_frame"):
        OrbShortParams(init_frame=0)
    with pytest.raises(ValueError, match="init_frame 5"):
        orb_short([np.zeros((64, 64), np.uint8)] * 5, np.eye(3), OrbShortParams(init_frame=5))
