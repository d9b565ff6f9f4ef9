"""Zhou ATE (SfMLearner compute_ate), its true-RMSE variant, snippet tables, and evo's sim(3)/SE(3) ATE, checked
against hand derivations and independent formulas written here."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from frontend_eval.errors import DegenerateTrajectoryError
from frontend_eval.evaluation.ate import (
    AteResult,
    check_same_length,
    relative_positions,
    se3_ate,
    sim3_ate,
    summarise,
    zhou_ate,
    zhou_ate_rmse,
    zhou_ate_snippets,
)
from tests.support import KITTI_SAMPLE, needs

TURN_51 = KITTI_SAMPLE / "poses" / "turn_51.txt"


# ---------------------------------------------------------------------------------------------------------------
# Independent references written for the tests


def sfm_compute_ate_loops(g, p):
    """SfMLearner's formula, from its description, with explicit Python loops (a different operation order)."""
    n = len(g)
    off = [g[0][k] - p[0][k] for k in range(3)]
    q = [[p[i][k] + off[k] for k in range(3)] for i in range(n)]
    num = sum(g[i][k] * q[i][k] for i in range(n) for k in range(3))
    den = sum(q[i][k] ** 2 for i in range(n) for k in range(3))
    s = num / den
    sq = sum((s * q[i][k] - g[i][k]) ** 2 for i in range(n) for k in range(3))
    return math.sqrt(sq) / n


def umeyama_reference(x, y, with_scale):
    """Least-squares y ~ c R x + t (Umeyama 1991), via the SVD of the 3x3 cross-covariance sum (x_c^T y_c)."""
    mx, my = x.mean(0), y.mean(0)
    xc, yc = x - mx, y - my
    H = xc.T @ yc  # sum_i x_i y_i^T
    U, S, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    c = np.trace(np.diag(S) @ D) / np.sum(xc ** 2) if with_scale else 1.0
    t = my - c * R @ mx
    return R, t, c


def aligned_errors_reference(gt_xyz, est_xyz, with_scale):
    R, t, c = umeyama_reference(est_xyz, gt_xyz, with_scale)
    e = np.linalg.norm((c * (R @ est_xyz.T)).T + t - gt_xyz, axis=1)
    return e, c


def rot(axis, angle):
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def poses_from(xyz, rng=None):
    T = np.tile(np.eye(4), (len(xyz), 1, 1))
    T[:, :3, 3] = xyz
    if rng is not None:
        for i in range(len(xyz)):
            T[i, :3, :3] = rot(rng.normal(size=3), rng.uniform(0, math.pi))
    return T


# ---------------------------------------------------------------------------------------------------------------
# Zhou ATE


def test_zhou_ate_hand_derived_three_points():
    # g = (0,0,0), (1,0,0), (2,0,0); p = (0,0,0), (0.5,0,0), (1,0.5,0). Offset g0 - p0 = 0.
    # s = sum(g.p)/sum(p^2) = (0 + 0.5 + 2) / (0 + 0.25 + 1 + 0.25) = 2.5 / 1.5 = 5/3.
    # e1 = (5/6 - 1, 0, 0) = (-1/6, 0, 0); e2 = (5/3 - 2, 5/6, 0) = (-1/3, 5/6, 0).
    # sum ||e||^2 = 1/36 + 1/9 + 25/36 = 30/36 = 5/6  ->  ate = sqrt(5/6) / 3 (N = 3 counts the first frame),
    # true RMSE = sqrt((5/6) / 3) = sqrt(5/18).
    g = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], float)
    p = np.array([[0, 0, 0], [0.5, 0, 0], [1, 0.5, 0]], float)
    assert zhou_ate(g, p) == pytest.approx(math.sqrt(5 / 6) / 3, rel=1e-15)
    assert zhou_ate_rmse(g, p) == pytest.approx(math.sqrt(5 / 18), rel=1e-15)


def test_zhou_ate_scale_after_offset_quirk():
    # g starts away from the origin: g = (1,0,0), (2,0,0), (3,0,0); p = (0,0,0), (2,0,0), (4,0,0).
    # Offset (1,0,0) -> p' x-coords 1, 3, 5. s = (1 + 6 + 15) / (1 + 9 + 25) = 22/35 (about the origin).
    # e = (22/35 - 1, 66/35 - 2, 110/35 - 3) = (-13, -4, 5)/35: the first frame's error is NOT zero.
    # sum e^2 = (169 + 16 + 25)/1225 = 6/35 -> ate = sqrt(6/35) / 3.
    g = np.array([[1, 0, 0], [2, 0, 0], [3, 0, 0]], float)
    p = np.array([[0, 0, 0], [2, 0, 0], [4, 0, 0]], float)
    assert zhou_ate(g, p) == pytest.approx(math.sqrt(6 / 35) / 3, rel=1e-15)


def test_zhou_ate_against_loop_reference_random():
    rng = np.random.default_rng(3)
    for _ in range(20):
        g = rng.normal(size=(5, 3))
        p = rng.normal(size=(5, 3)) * 3 + 1
        assert abs(zhou_ate(g, p) - sfm_compute_ate_loops(g.tolist(), p.tolist())) < 1e-12


def test_zhou_ate_bit_identical_to_vectorised_description():
    # "correct to the last digit": the same numpy reductions as SfMLearner's description give the same bits.
    rng = np.random.default_rng(5)
    for _ in range(50):
        g = rng.normal(size=(5, 3))
        p = rng.normal(size=(5, 3))
        q = p + (g[0] - p[0])[None, :]
        s = np.sum(g * q) / np.sum(q ** 2)
        assert zhou_ate(g, p) == np.sqrt(np.sum((q * s - g) ** 2)) / g.shape[0]


def test_zhou_ate_does_not_mutate_inputs():
    g = np.random.default_rng(0).normal(size=(5, 3))
    p = g * 2 + 0.3
    g0, p0 = g.copy(), p.copy()
    zhou_ate(g, p)
    zhou_ate_rmse(g, p)
    np.testing.assert_array_equal(g, g0)
    np.testing.assert_array_equal(p, p0)


_seed = st.integers(0, 2 ** 32 - 1)


@settings(max_examples=60, deadline=None)
@given(seed=_seed, s=st.floats(1e-3, 1e3), n=st.integers(2, 12))
def test_zhou_ate_invariant_to_prediction_scale(seed, s, n):
    # Snippets start at the origin (g0 = 0), so p' = p - p0 and scaling p scales p' by s, undone by the fit.
    rng = np.random.default_rng(seed)
    g = rng.normal(size=(n, 3))
    g[0] = 0.0
    p = rng.normal(size=(n, 3))
    a, b = zhou_ate(g, p), zhou_ate(g, s * p)
    assert b == pytest.approx(a, rel=1e-9, abs=1e-12)


@settings(max_examples=60, deadline=None)
@given(seed=_seed, n=st.integers(2, 12))
def test_zhou_ate_is_rmse_over_sqrt_n_and_zero_on_itself(seed, n):
    rng = np.random.default_rng(seed)
    g = rng.normal(size=(n, 3))
    p = rng.normal(size=(n, 3))
    assert zhou_ate(g, p) == pytest.approx(zhou_ate_rmse(g, p) / math.sqrt(n), rel=1e-12)
    g[0] = 0.0
    assert zhou_ate(g, g) < 1e-14 * (1 + np.abs(g).max())


def test_zhou_ate_stationary_prediction_is_nan_or_raises():
    g = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], float)
    p = np.full((3, 3), 4.0)  # stationary: p' = 0 everywhere, s = 0/0
    assert math.isnan(zhou_ate(g, p))
    assert math.isnan(zhou_ate_rmse(g, p))
    with pytest.raises(DegenerateTrajectoryError):
        zhou_ate(g, p, raise_on_degenerate=True)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        zhou_ate(g, p[:2])


def test_relative_positions_by_hand():
    T = poses_from(np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 2.0], [2.0, 1.0, 1.0]]))
    T[:, :3, :3] = rot([0, 1, 0], math.pi / 2)  # R_y(90): camera z axis = world x
    # inv(T0) Ti position = R^T (t_i - t_0); R_y(90)^T maps world (0,0,1) -> (-1,0,0), (1,0,0) -> (0,0,1)
    np.testing.assert_allclose(relative_positions(T), [[0, 0, 0], [-1, 0, 0], [0, 0, 1]], atol=1e-15)


# ---------------------------------------------------------------------------------------------------------------
# Snippet table and summary


def _independent_snippet_ates(gt, est, L, rigid_inverse=True):
    """Per window: positions in the first frame, then the loop formula. ``rigid_inverse``: R0^T (t_i - t0) (exact
    for orthonormal R0); otherwise the general inverse via a linear solve, T0 x = [t_i; 1], as inv(T0) @ Ti is
    defined for KITTI's 7-digit (not exactly orthonormal) rotations."""
    out = []
    for k in range(len(gt) - L + 1):
        def rel(T):
            if rigid_inverse:
                R0, t0 = T[k, :3, :3], T[k, :3, 3]
                return [(R0.T @ (T[i, :3, 3] - t0)).tolist() for i in range(k, k + L)]
            return [np.linalg.solve(T[k], T[i, :, 3])[:3].tolist() for i in range(k, k + L)]
        out.append(sfm_compute_ate_loops(rel(gt), rel(est)))
    return np.array(out)


def test_zhou_ate_snippets_counts_and_values():
    rng = np.random.default_rng(7)
    n = 20
    gt = poses_from(np.cumsum(rng.normal(size=(n, 3)), axis=0), rng)
    est = gt.copy()
    est[:, :3, 3] = est[:, :3, 3] * 0.5 + rng.normal(size=(n, 3)) * 0.05
    gt0, est0 = gt.copy(), est.copy()
    df = zhou_ate_snippets(gt, est, length=5, stride=1)
    assert list(df.columns) == ["start", "zhou_ate", "zhou_ate_rmse", "status", "reason"]
    assert (df["status"] == "ok").all()
    assert len(df) == n - 4
    np.testing.assert_array_equal(df["start"], np.arange(n - 4))
    np.testing.assert_allclose(df["zhou_ate"], _independent_snippet_ates(gt, est, 5), rtol=0, atol=1e-12)
    np.testing.assert_allclose(df["zhou_ate"], df["zhou_ate_rmse"] / math.sqrt(5), rtol=1e-12)
    np.testing.assert_array_equal(gt, gt0)
    np.testing.assert_array_equal(est, est0)
    with pytest.raises(ValueError, match="20 poses but the estimate has 19"):
        zhou_ate_snippets(gt, est[:19])


def test_zhou_ate_snippets_skips_non_finite_frames_and_reports_nan():
    n = 12
    gt = poses_from(np.c_[np.arange(n, dtype=float), np.zeros(n), np.zeros(n)])
    est = gt.copy()
    est[3] = np.nan
    df = zhou_ate_snippets(gt, est, length=5)
    assert list(df["start"]) == [4, 5, 6, 7]
    est2 = gt.copy()
    est2[:5, :3, 3] = 0.0  # stationary first window -> undefined
    df2 = zhou_ate_snippets(gt, est2, length=5)
    assert math.isnan(df2["zhou_ate"].iloc[0]) and np.isfinite(df2["zhou_ate"].iloc[1:]).all()


def test_summarise_population_std_and_failures():
    s = summarise([1.0, 2.0, 3.0, np.nan])
    # mean of 1,2,3 = 2; population variance = (1 + 0 + 1)/3 = 2/3
    assert s.mean == pytest.approx(2.0, rel=1e-15)
    assert s.std == pytest.approx(math.sqrt(2 / 3), rel=1e-15)
    assert (s.n, s.n_failed) == (3, 1)
    mean, std = s
    assert (mean, std) == (s.mean, s.std)
    e = summarise([np.nan])
    assert math.isnan(e.mean) and e.n == 0 and e.n_failed == 1


# ---------------------------------------------------------------------------------------------------------------
# evo sim(3) / SE(3) ATE


def _noisy_pair(seed, n=15):
    rng = np.random.default_rng(seed)
    gt_xyz = np.cumsum(rng.normal(size=(n, 3)), axis=0)
    R = rot(rng.normal(size=3), rng.uniform(0, math.pi))
    est_xyz = (0.37 * (R @ gt_xyz.T)).T + [3.0, -1.0, 2.0] + rng.normal(size=(n, 3)) * 0.05
    return poses_from(gt_xyz, rng), poses_from(est_xyz, rng)


def test_sim3_ate_matches_closed_form_umeyama():
    for seed in range(5):
        gt, est = _noisy_pair(seed)
        res = sim3_ate(gt, est)
        e, c = aligned_errors_reference(gt[:, :3, 3], est[:, :3, 3], with_scale=True)
        assert res.status == "ok" and res.reason == ""
        assert res.rmse == pytest.approx(math.sqrt(np.mean(e ** 2)), rel=1e-9)
        assert res.mean == pytest.approx(e.mean(), rel=1e-9)
        assert res.median == pytest.approx(np.median(e), rel=1e-9)
        assert res.max == pytest.approx(e.max(), rel=1e-9)
        assert res.scale == pytest.approx(c, rel=1e-9)
        assert res.scale == pytest.approx(1 / 0.37, rel=0.05)
        assert res.n == len(gt)


def test_se3_ate_matches_horn_without_scale():
    # TUM evaluate_ate: rigid alignment, rmse = sqrt(mean ||R m + t - d||^2)
    for seed in range(5):
        gt, est = _noisy_pair(seed)
        res = se3_ate(gt, est)
        e, _ = aligned_errors_reference(gt[:, :3, 3], est[:, :3, 3], with_scale=False)
        assert res.rmse == pytest.approx(math.sqrt(np.mean(e ** 2)), rel=1e-9)
        assert res.scale == 1.0


def test_sim3_ate_agrees_with_evo_main_ape():
    from evo import main_ape
    from evo.core.metrics import PoseRelation
    from evo.core.trajectory import PosePath3D

    gt, est = _noisy_pair(11)
    r = main_ape.ape(PosePath3D(poses_se3=list(gt)), PosePath3D(poses_se3=list(est)), PoseRelation.translation_part,
                     align=True, correct_scale=True)
    assert sim3_ate(gt, est).rmse == pytest.approx(r.stats["rmse"], rel=1e-12)


def test_aligned_ate_accepts_positions_and_never_mutates():
    gt, est = _noisy_pair(2)
    gt0, est0 = gt.copy(), est.copy()
    a = sim3_ate(gt, est)
    b = sim3_ate(gt[:, :3, 3], est[:, :3, 3])
    assert a.rmse == pytest.approx(b.rmse, rel=1e-12)
    se3_ate(gt, est)
    np.testing.assert_array_equal(gt, gt0)
    np.testing.assert_array_equal(est, est0)


@settings(max_examples=30, deadline=None)
@given(seed=_seed, s=st.floats(0.01, 100.0), angle=st.floats(0.0, math.pi))
def test_sim3_ate_invariant_to_similarity_of_estimate(seed, s, angle):
    gt, est = _noisy_pair(seed % 1000, n=10)
    rng = np.random.default_rng(seed)
    R = rot(rng.normal(size=3), angle)
    t = rng.normal(size=3) * 10
    moved = est.copy()
    moved[:, :3, 3] = (s * (R @ est[:, :3, 3].T)).T + t
    moved[:, :3, :3] = R @ est[:, :3, :3]
    a, b = sim3_ate(gt, est), sim3_ate(gt, moved)
    assert b.rmse == pytest.approx(a.rmse, rel=1e-7, abs=1e-10)
    assert b.scale * s == pytest.approx(a.scale, rel=1e-7)


@settings(max_examples=30, deadline=None)
@given(seed=_seed, angle=st.floats(0.0, math.pi))
def test_se3_ate_invariant_to_rigid_transform_and_zero_on_itself(seed, angle):
    gt, est = _noisy_pair(seed % 1000, n=10)
    rng = np.random.default_rng(seed)
    R = rot(rng.normal(size=3), angle)
    t = rng.normal(size=3) * 10
    moved = est.copy()
    moved[:, :3, 3] = (R @ est[:, :3, 3].T).T + t
    a, b = se3_ate(gt, est), se3_ate(gt, moved)
    assert b.rmse == pytest.approx(a.rmse, rel=1e-7, abs=1e-10)
    assert se3_ate(gt, gt).rmse < 1e-9
    assert sim3_ate(gt, gt).rmse < 1e-9


@pytest.mark.parametrize("case", ["stationary_est", "stationary_gt", "collinear_est", "collinear_gt_axis",
                                  "two_poses", "nan"])
def test_degenerate_inputs_are_reported_not_raised(case):
    rng = np.random.default_rng(0)
    n = 8
    gt_xyz = rng.normal(size=(n, 3))
    est_xyz = rng.normal(size=(n, 3))
    if case == "stationary_est":
        est_xyz[:] = [1.0, 2.0, 3.0]
    elif case == "stationary_gt":
        gt_xyz[:] = 0.0
    elif case == "collinear_est":
        est_xyz = np.outer(np.arange(n, dtype=float), [1.0, 2.0, 3.0]) + [0.5, 0.1, 0.2]
    elif case == "collinear_gt_axis":
        gt_xyz = np.c_[np.arange(n, dtype=float), np.zeros(n), np.zeros(n)]  # evo's own test raises here
    elif case == "two_poses":
        gt_xyz, est_xyz = gt_xyz[:2], est_xyz[:2]
    elif case == "nan":
        est_xyz[3, 1] = np.nan
    for fn in (sim3_ate, se3_ate):
        r = fn(poses_from(gt_xyz), poses_from(est_xyz))
        assert isinstance(r, AteResult)
        assert r.status == "degenerate" and r.reason
        assert math.isnan(r.rmse) and not r.ok


def test_length_mismatch_names_both_lengths():
    with pytest.raises(ValueError, match="10 poses but the estimate has 9"):
        sim3_ate(np.zeros((10, 3)), np.zeros((9, 3)))
    with pytest.raises(ValueError, match="3 poses but the estimate has 4"):
        check_same_length([1, 2, 3], [1, 2, 3, 4])


# ---------------------------------------------------------------------------------------------------------------
# The shared KITTI sample


@needs(TURN_51, "the shared KITTI sample")
def test_turn_51_snippets_against_inline_sfmlearner():
    rows = np.loadtxt(TURN_51)
    assert rows.shape == (51, 12)
    gt = np.tile(np.eye(4), (51, 1, 1))
    gt[:, :3, :] = rows.reshape(51, 3, 4)
    rng = np.random.default_rng(51)
    est = gt.copy()
    for i in range(51):
        est[i, :3, :3] = rot(rng.normal(size=3), 0.01) @ gt[i, :3, :3]
    est[:, :3, 3] = gt[:, :3, 3] * 0.8 + rng.normal(size=(51, 3)) * 0.03
    df = zhou_ate_snippets(gt, est, length=5, stride=1)
    assert len(df) == 47
    assert list(df["start"]) == list(range(47))
    # KITTI rows carry 7 significant digits, so R0 is orthonormal only to ~1e-7: the rigid shortcut R0^T differs
    # from inv(T0) by ~1e-9 in ATE; the definition is the matrix inverse.
    ref = _independent_snippet_ates(gt, est, 5, rigid_inverse=False)
    assert np.max(np.abs(df["zhou_ate"].to_numpy() - ref)) < 1e-12
    summary = summarise(df["zhou_ate"])
    assert summary.n == 47 and summary.n_failed == 0
    assert summary.std == pytest.approx(math.sqrt(np.mean((ref - ref.mean()) ** 2)), rel=1e-9)
