"""KITTI odometry devkit t_rel / r_rel on synthetic trajectories with errors derived by hand, and an independent
loop implementation of calcSequenceErrors written from the devkit's description."""

from __future__ import annotations

import math

import numpy as np
import pytest

from frontend_eval.evaluation.kitti_metrics import (
    kitti_segment_errors,
    kitti_t_rel_r_rel,
    last_frame_from_segment_length,
    trajectory_distances,
)

LENGTHS = [100, 200, 300, 400, 500, 600, 700, 800]


def straight(n=1001, spacing=1.0):
    """Identity orientations, camera moving along +z, ``spacing`` metres a frame."""
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 2, 3] = np.arange(n) * spacing
    return T


def rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


# Hand count for the 1001-frame, 1 m/frame straight line (dist[i] = i exactly):
# a segment of length L from first frame f ends at the first i with i > f + L, i.e. i = f + L + 1, so it exists iff
# f + L + 1 <= 1000; first frames are multiples of 10, so there are n_L = 100 - L/10 of them (90, 80, ..., 20),
# 440 segments in all, each spanning d = L + 1 metres and L + 2 frames.
N_L = {L: 100 - L // 10 for L in LENGTHS}
N_SEG = sum(N_L.values())  # 440
# mean over segments of (L + 1) / L = 1 + (sum_L n_L / L) / 440
F = 1.0 + sum(N_L[L] / L for L in LENGTHS) / N_SEG


def test_hand_counts():
    assert N_SEG == 440
    df = kitti_segment_errors(straight(), straight())
    assert len(df) == 440
    assert list(df.columns) == ["first_frame", "length", "r_err", "t_err", "speed"]
    for L in LENGTHS:
        assert (df["length"] == L).sum() == N_L[L]
    row = df.iloc[0]
    assert (row["first_frame"], row["length"]) == (0, 100)
    assert row["speed"] == pytest.approx(100 / (0.1 * 102))  # len / (0.1 * (last - first + 1))
    assert (df["r_err"] == 0).all() and (df["t_err"] == 0).all()


def test_constant_scale_error_one_percent():
    # est = 1.01 x gt: pose_error = translation of (d - 1.01 d) along z, ||t|| = 0.01 d = 0.01 (L + 1),
    # t_err = 0.01 (L + 1) / L, rotation identity -> r_err = 0.
    # t_rel = 100 * 0.01 * F = F % = 1.00436 %: the "1.000 %" of a pure 1 % scale error, inflated by the devkit's
    # segment ending at the first frame strictly beyond L (here exactly 1 m beyond).
    gt = straight()
    est = gt.copy()
    est[:, :3, 3] *= 1.01
    res = kitti_t_rel_r_rel(gt, est)
    assert res.n_segments == 440 and res.reason == ""
    assert res.t_rel == pytest.approx(F, rel=1e-12)
    assert res.t_rel == pytest.approx(1.0043588, abs=1e-7)
    assert res.r_rel == 0.0
    t_rel, r_rel = res
    assert (t_rel, r_rel) == (res.t_rel, res.r_rel)
    df = kitti_segment_errors(gt, est)
    np.testing.assert_allclose(df["t_err"], 0.01 * (df["length"] + 1) / df["length"], rtol=1e-12)


def test_fine_spacing_approaches_one_percent():
    # At 0.05 m a frame the segment overshoots L by at most one frame: t_rel -> 1.000 % (to 3 decimals).
    gt = straight(n=20001, spacing=0.05)
    est = gt.copy()
    est[:, :3, 3] *= 1.01
    res = kitti_t_rel_r_rel(gt, est)
    assert round(res.t_rel, 3) == 1.000
    assert res.r_rel == 0.0


def test_constant_heading_offset():
    # est positions = R_y(theta) gt positions, orientations identity: delta_est = translation R_y(theta) (0,0,d),
    # pose_error = translation (0,0,d) - R_y(theta)(0,0,d), norm 2 sin(theta/2) d with d = L + 1; no rotation error.
    theta = math.radians(2.0)
    gt = straight()
    est = gt.copy()
    est[:, :3, 3] = (rot_y(theta) @ gt[:, :3, 3].T).T
    res = kitti_t_rel_r_rel(gt, est)
    assert res.t_rel == pytest.approx(100 * 2 * math.sin(theta / 2) * F, rel=1e-12)
    assert res.r_rel == 0.0


def test_constant_yaw_drift_rotation_error():
    # est orientations R_y(w i), positions exact: the relative rotation over a segment is R_y(w (L + 1)), so
    # r_err = w (L + 1) / L and r_rel = 100 (180/pi) w F deg / 100 m.
    w = 1e-3
    gt = straight()
    est = gt.copy()
    for i in range(len(est)):
        est[i, :3, :3] = rot_y(w * i)
    res = kitti_t_rel_r_rel(gt, est)
    assert res.r_rel == pytest.approx(100 * 180 / math.pi * w * F, rel=1e-9)


def test_shorter_than_100_m_is_nan_with_reason():
    gt = straight(n=90)
    res = kitti_t_rel_r_rel(gt, gt)
    assert math.isnan(res.t_rel) and math.isnan(res.r_rel)
    assert res.n_segments == 0 and "shorter" in res.reason
    assert len(kitti_segment_errors(gt, gt)) == 0


def test_non_finite_and_mismatch():
    gt = straight()
    est = gt.copy()
    est[5, 0, 3] = np.nan
    res = kitti_t_rel_r_rel(gt, est)
    assert math.isnan(res.t_rel) and "non-finite" in res.reason
    with pytest.raises(ValueError, match="1001 poses but the estimate has 1000"):
        kitti_t_rel_r_rel(gt, est[:-1])


def test_last_frame_is_strictly_beyond():
    dist = np.array([0.0, 50.0, 100.0, 100.5, 250.0])
    assert last_frame_from_segment_length(dist, 0, 100) == 3  # 100.0 is not > 100
    assert last_frame_from_segment_length(dist, 1, 100) == 4
    assert last_frame_from_segment_length(dist, 2, 200) == -1
    np.testing.assert_allclose(trajectory_distances(straight(5, 2.0)), [0, 2, 4, 6, 8])


def test_float32_devkit_mode_close_to_double():
    gt = straight()
    est = gt.copy()
    est[:, :3, 3] *= 1.01
    a = kitti_t_rel_r_rel(gt, est)
    b = kitti_t_rel_r_rel(gt, est, float32=True)
    assert b.n_segments == a.n_segments
    assert b.t_rel == pytest.approx(a.t_rel, rel=1e-5)


def _random_drive(n, rng):
    """A planar-ish random drive of ~1.2 m a frame with smooth yaw and small pitch/roll, rigid poses."""
    yaw = np.cumsum(rng.normal(0, 0.02, n))
    T = np.tile(np.eye(4), (n, 1, 1))
    pos = np.zeros(3)
    for i in range(n):
        R = rot_y(yaw[i])
        T[i, :3, :3] = R
        T[i, :3, 3] = pos
        pos = pos + R @ np.array([rng.normal(0, 0.02), rng.normal(0, 0.01), 1.2 + rng.normal(0, 0.1)])
    return T


def _devkit_loop(gt, est, lengths, step):
    """calcSequenceErrors written from the devkit's description with Python loops and rigid inverses."""
    def inv(T):
        R, t = T[:3, :3], T[:3, 3]
        out = np.eye(4)
        out[:3, :3] = R.T
        out[:3, 3] = -R.T @ t
        return out
    dist = [0.0]
    for i in range(1, len(gt)):
        d = gt[i - 1, :3, 3] - gt[i, :3, 3]
        dist.append(dist[-1] + math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2))
    rows = []
    for f in range(0, len(gt), step):
        for L in lengths:
            last = next((i for i in range(f, len(dist)) if dist[i] > dist[f] + L), -1)
            if last == -1:
                continue
            E = inv(inv(est[f]) @ est[last]) @ (inv(gt[f]) @ gt[last])
            c = max(min(0.5 * (E[0, 0] + E[1, 1] + E[2, 2] - 1.0), 1.0), -1.0)
            rows.append((f, L, math.acos(c) / L, float(np.linalg.norm(E[:3, 3])) / L))
    return rows


def test_against_independent_loop_on_a_random_drive():
    rng = np.random.default_rng(42)
    gt = _random_drive(900, rng)
    est = gt.copy()
    for i in range(len(est)):
        est[i, :3, :3] = rot_y(rng.normal(0, 0.01)) @ est[i, :3, :3]
    est[:, :3, 3] = est[:, :3, 3] * 0.98 + np.cumsum(rng.normal(0, 0.05, (900, 3)), axis=0)
    gt0, est0 = gt.copy(), est.copy()
    df = kitti_segment_errors(gt, est)
    ref = _devkit_loop(gt, est, LENGTHS, 10)
    assert len(df) == len(ref) > 100
    np.testing.assert_array_equal(df["first_frame"], [r[0] for r in ref])
    np.testing.assert_array_equal(df["length"], [r[1] for r in ref])
    np.testing.assert_allclose(df["t_err"], [r[3] for r in ref], rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(df["r_err"], [r[2] for r in ref], rtol=1e-7, atol=1e-12)
    res = kitti_t_rel_r_rel(gt, est)
    assert res.t_rel == pytest.approx(100 * np.mean([r[3] for r in ref]), rel=1e-9)
    assert res.r_rel == pytest.approx(100 * 180 / math.pi * np.mean([r[2] for r in ref]), rel=1e-7)
    # the caller's arrays are untouched and (N, 12) KITTI rows give the same table
    np.testing.assert_array_equal(gt, gt0)
    np.testing.assert_array_equal(est, est0)
    rows_gt = gt[:, :3, :].reshape(-1, 12)
    rows_est = est[:, :3, :].reshape(-1, 12)
    df12 = kitti_segment_errors(rows_gt, rows_est)
    np.testing.assert_array_equal(df12.to_numpy(), df.to_numpy())
