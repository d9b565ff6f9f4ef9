"""Absolute trajectory errors: SfMLearner's snippet ATE ("Zhou ATE") and evo's Umeyama-aligned sim(3)/SE(3) ATE.

- ``zhou_ate``: SfMLearner's ``compute_ate`` (kitti_eval/eval_pose.py), operation for operation, quirks included.
- ``sim3_ate`` / ``se3_ate``: evo 1.38's Umeyama alignment (with / without scale) and ``APE(translation_part)``;
  ``se3_ate`` is TUM RGB-D ``evaluate_ate`` (Horn without scale, rmse = sqrt(mean e^2)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..errors import DegenerateTrajectoryError
from .snippets import relative_poses, snippet_windows

# ----------------------------------------------------------------------------------------------------------------
# Input checks


def check_same_length(gt, est, what: str = "poses") -> None:
    """ValueError naming both lengths when two trajectories are not matched one to one."""
    if len(gt) != len(est):
        raise ValueError(f"ground truth has {len(gt)} {what} but the estimate has {len(est)}: they must pair by index")


def as_positions(x: np.ndarray) -> np.ndarray:
    """(N, 3) float64 positions from (N, 3) positions, (N, 4, 4) / (N, 3, 4) poses or (N, 12) KITTI rows (no copy
    when already (N, 3) float64)."""
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 2 and a.shape[1] == 3:
        return a
    if a.ndim == 3 and a.shape[1:] in ((4, 4), (3, 4)):
        return a[:, :3, 3]
    if a.ndim == 2 and a.shape[1] == 12:
        return a[:, [3, 7, 11]]
    raise ValueError(f"expected (N, 3) positions or (N, 4, 4) poses, got shape {a.shape}")


def relative_positions(T_w_c: np.ndarray) -> np.ndarray:
    """Positions of inv(T_w_c0) @ T_w_ci: a trajectory in its first camera's frame (SfMLearner's snippet GT), (N, 3)."""
    return relative_poses(T_w_c)[:, :3, 3]


# ----------------------------------------------------------------------------------------------------------------
# SfMLearner's snippet ATE


def _zhou_aligned_error(gt_xyz: np.ndarray, pred_xyz: np.ndarray) -> tuple[np.ndarray, float]:
    """SfMLearner's alignment: p' = p + (g0 - p0); s = sum(g . p') / sum(p'^2); e = s p' - g. Returns (e, s)."""
    g = np.asarray(gt_xyz, dtype=np.float64)
    p = np.asarray(pred_xyz, dtype=np.float64)
    if g.ndim != 2 or g.shape[1] != 3 or p.shape != g.shape:
        raise ValueError(f"gt_xyz and pred_xyz must both be (N, 3); got {g.shape} and {p.shape}")
    if len(g) == 0:
        raise ValueError("empty trajectories")
    offset = g[0] - p[0]
    p = p + offset[None, :]  # a new array: the caller's prediction is never modified
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.sum(g * p) / np.sum(p ** 2)
        err = p * scale - g
    return err, float(scale)


def zhou_ate(gt_xyz: np.ndarray, pred_xyz: np.ndarray, *, raise_on_degenerate: bool = False) -> float:
    """SfMLearner's compute_ate: sqrt(sum ||s p' - g||^2) / N with p' = p + (g0 - p0), s = sum(g.p')/sum(p'^2).

    Quirks kept on purpose (they define the numbers in the paper's Table I):
    - it is not an RMSE: it equals the RMSE / sqrt(N) (``zhou_ate_rmse`` is the true RMSE);
    - N counts the first frame, whose error is zero when g0 = 0 (snippets expressed in their first frame);
    - the scale is fitted after the offset, about the origin (not the centroid), so when g0 != 0 the first frame's
      error is (s - 1) g0, not zero;
    - no rotation is fitted: both snippets are assumed to start at the origin in the same camera frame.
    Undefined when sum(p'^2) = 0 (p' all zero: a stationary prediction of a snippet starting at the origin).
    SfMLearner then divides 0 by 0 and gets NaN; so does this function (no warning), or it raises
    ``DegenerateTrajectoryError`` when ``raise_on_degenerate``. Non-finite input gives NaN likewise.
    """
    err, _ = _zhou_aligned_error(gt_xyz, pred_xyz)
    ate = float(np.sqrt(np.sum(err ** 2)) / err.shape[0])
    if raise_on_degenerate and not math.isfinite(ate):
        raise DegenerateTrajectoryError(
            "Zhou ATE undefined: stationary prediction (offset-aligned positions all zero, scale 0/0) "
            "or non-finite positions")
    return ate


def zhou_ate_rmse(gt_xyz: np.ndarray, pred_xyz: np.ndarray, *, raise_on_degenerate: bool = False) -> float:
    """The true RMSE after SfMLearner's alignment: sqrt(mean_i ||s p'_i - g_i||^2) = zhou_ate * sqrt(N)."""
    err, _ = _zhou_aligned_error(gt_xyz, pred_xyz)
    rmse = float(np.sqrt(np.mean(np.sum(err ** 2, axis=1))))
    if raise_on_degenerate and not math.isfinite(rmse):
        raise DegenerateTrajectoryError("Zhou ATE undefined: stationary prediction (scale 0/0) or non-finite positions")
    return rmse


def zhou_scale(gt_xyz: np.ndarray, pred_xyz: np.ndarray) -> float:
    """SfMLearner's least-squares scale s = sum(g . p') / sum(p'^2) after the first-frame offset (NaN if undefined)."""
    return _zhou_aligned_error(gt_xyz, pred_xyz)[1]


def zhou_ate_snippets(gt_poses: np.ndarray, est_poses: np.ndarray, length: int = 5, stride: int = 1) -> pd.DataFrame:
    """Zhou ATE of every ``length``-frame window of two index-paired trajectories (SfMLearner: length 5, stride 1).

    Both trajectories (N, 4, 4) camera-to-world are re-expressed relative to each window's first frame
    (inv(T_w_c0) @ T_w_ci) and only positions are compared. Windows are laid over the runs of frames where both
    poses are finite. Columns: ``start`` (first frame index), ``zhou_ate``, ``zhou_ate_rmse`` (NaN where undefined),
    ``status`` ("ok" / "degenerate") and ``reason`` ("" where ok).
    A window over which the estimate is stationary (``is_stationary`` of its world-frame positions) is degenerate:
    SfMLearner's scale fit is then 0/0, or a fit to the round-off of inv(T0) @ Ti, so its values are NaN.
    Every other window is scored by its own ``zhou_ate`` call so every number is bit-identical to SfMLearner's
    reductions.
    """
    gt = np.asarray(gt_poses, dtype=np.float64)
    est = np.asarray(est_poses, dtype=np.float64)
    check_same_length(gt, est)
    for name, a in (("gt_poses", gt), ("est_poses", est)):
        if a.ndim != 3 or a.shape[1:] != (4, 4):
            raise ValueError(f"{name} must have shape (N, 4, 4), got {a.shape}")
    finite = np.isfinite(gt.reshape(len(gt), -1)).all(axis=1) & np.isfinite(est.reshape(len(est), -1)).all(axis=1)
    starts, ates, rmses, statuses, reasons = [], [], [], [], []
    for idx in snippet_windows(finite, length, stride):
        starts.append(int(idx[0]))
        if is_stationary(est[idx, :3, 3]):
            ates.append(math.nan)
            rmses.append(math.nan)
            statuses.append("degenerate")
            reasons.append(f"the estimate is stationary: its positions agree to a relative {STATIONARY_RTOL:g}, "
                           "so the scale fit is undefined")
            continue
        g = relative_positions(gt[idx])
        p = relative_positions(est[idx])
        ate, rmse = zhou_ate(g, p), zhou_ate_rmse(g, p)
        ates.append(ate)
        rmses.append(rmse)
        ok = math.isfinite(ate) and math.isfinite(rmse)
        statuses.append("ok" if ok else "degenerate")
        reasons.append("" if ok else "non-finite result (scale 0/0 or overflow)")
    return pd.DataFrame({
        "start": np.asarray(starts, dtype=np.int64),
        "zhou_ate": np.asarray(ates, dtype=np.float64),
        "zhou_ate_rmse": np.asarray(rmses, dtype=np.float64),
        "status": pd.Series(statuses, dtype=object),
        "reason": pd.Series(reasons, dtype=object),
    })


@dataclass(frozen=True)
class Summary:
    """Mean and population std (ddof 0, as SfMLearner reports) over the finite values; unpacks as (mean, std).

    ``n`` values were averaged; ``n_failed`` were NaN/inf (undefined snippets) and left out, never silently.
    """

    mean: float
    std: float
    n: int
    n_failed: int

    def __iter__(self):
        return iter((self.mean, self.std))


def summarise(values) -> Summary:
    """mean and np.std(ddof=0) of the finite values (SfMLearner's "mean ± std"); non-finite ones counted apart."""
    v = np.asarray(values, dtype=np.float64).ravel()
    ok = np.isfinite(v)
    good = v[ok]
    if good.size == 0:
        return Summary(math.nan, math.nan, 0, int(v.size))
    return Summary(float(np.mean(good)), float(np.std(good, ddof=0)), int(good.size), int(v.size - good.size))


# ----------------------------------------------------------------------------------------------------------------
# Umeyama-aligned ATE (evo)


@dataclass(frozen=True)
class AteResult:
    """ATE statistics of the aligned translation errors (metres); status "degenerate" with a reason if undefined."""

    rmse: float
    mean: float
    median: float
    max: float
    n: int
    scale: float
    status: str = "ok"
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def _degenerate(n: int, reason: str) -> AteResult:
    nan = math.nan
    return AteResult(rmse=nan, mean=nan, median=nan, max=nan, n=int(n), scale=nan, status="degenerate", reason=reason)


#: Relative tolerance on the singular values of centred positions below which they count as collinear.
COLLINEAR_RTOL = 1e-10


def is_collinear(xyz: np.ndarray, rtol: float = COLLINEAR_RTOL) -> bool:
    """True when centred positions have rank <= 1 to a relative tolerance: sigma_2 <= rtol * sigma_1 (or all equal).

    evo's Umeyama test is absolute (covariance singular values > machine eps), so exactly collinear input whose
    covariance picks up rounding noise can pass it and get an arbitrary rotation about the line; this test does not
    depend on rounding or on the trajectory's units.
    """
    c = np.asarray(xyz, dtype=np.float64)
    c = c - c.mean(axis=0)
    sv = np.linalg.svd(c, compute_uv=False)
    return bool(sv[0] == 0 or sv[1] <= rtol * sv[0])


#: Relative tolerance on the spread of positions below which a trajectory counts as stationary.
STATIONARY_RTOL = 1e-10


def is_stationary(xyz: np.ndarray, rtol: float = STATIONARY_RTOL) -> bool:
    """True when positions coincide to a relative tolerance: max_i |p_i - p_0| <= rtol * max_i |p_i| (all zero too).

    Measured against the positions' own magnitude, so the test does not depend on the units, nor on the rounding
    that re-expressing far-from-origin positions in another frame adds (about 1e-16 of their magnitude).
    """
    p = np.asarray(xyz, dtype=np.float64)
    if len(p) == 0:
        return True
    spread = float(np.max(np.linalg.norm(p - p[0], axis=1)))
    size = float(np.max(np.linalg.norm(p, axis=1)))
    return bool(spread <= rtol * size)


def _poses_for_evo(x: np.ndarray) -> list[np.ndarray]:
    """evo PosePath3D input: the given SE(3) matrices, or identity rotations for bare positions (APE's translation
    part reads positions only)."""
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 3 and a.shape[1:] == (4, 4):
        return list(a)  # views: evo's align builds new matrices and never writes into these
    xyz = as_positions(a)
    T = np.tile(np.eye(4), (len(xyz), 1, 1))
    T[:, :3, 3] = xyz
    return list(T)


def aligned_ate(gt_poses: np.ndarray, est_poses: np.ndarray, correct_scale: bool) -> AteResult:
    """evo: est.align(ref, correct_scale) (Umeyama 1991) then APE(translation_part) statistics; never raises on
    degenerate input (fewer than 3 poses, non-finite values, stationary or collinear positions)."""
    from evo.core import metrics
    from evo.core.geometry import GeometryException
    from evo.core.trajectory import PosePath3D

    gt_xyz = as_positions(gt_poses)
    est_xyz = as_positions(est_poses)
    check_same_length(gt_xyz, est_xyz)
    n = len(gt_xyz)
    if n < 3:
        return _degenerate(n, f"{n} poses: an alignment needs at least 3")
    for name, xyz, T in (("ground truth", gt_xyz, gt_poses), ("estimate", est_xyz, est_poses)):
        if not np.isfinite(np.asarray(T, dtype=np.float64)).all():
            return _degenerate(n, f"the {name} has non-finite values")
        if np.all(xyz == xyz[0]):
            return _degenerate(n, f"the {name} is stationary (all positions equal): alignment undefined")
        if is_collinear(xyz):
            return _degenerate(n, f"the {name}'s positions are collinear: rotation about the line undefined "
                                  "(rank-deficient covariance)")
    try:
        ref = PosePath3D(poses_se3=_poses_for_evo(gt_poses))
        est = PosePath3D(poses_se3=_poses_for_evo(est_poses))
        _, _, s = est.align(ref, correct_scale=correct_scale)
        ape = metrics.APE(metrics.PoseRelation.translation_part)
        ape.process_data((ref, est))
    except GeometryException as exc:
        return _degenerate(n, f"Umeyama alignment impossible ({exc}): positions collinear or stationary")
    except (np.linalg.LinAlgError, ValueError) as exc:
        return _degenerate(n, f"alignment failed: {exc}")
    st = metrics.StatisticsType
    vals = {k: float(ape.get_statistic(getattr(st, k))) for k in ("rmse", "mean", "median", "max")}
    if not all(math.isfinite(v) for v in vals.values()) or not math.isfinite(float(s)):
        return _degenerate(n, "alignment gave non-finite errors")
    return AteResult(n=n, scale=float(s), status="ok", reason="", **vals)


def sim3_ate(gt_poses: np.ndarray, est_poses: np.ndarray) -> AteResult:
    """ATE after a sim(3) Umeyama alignment of the estimate to the ground truth (evo ``--align --correct_scale``)."""
    return aligned_ate(gt_poses, est_poses, correct_scale=True)


def se3_ate(gt_poses: np.ndarray, est_poses: np.ndarray) -> AteResult:
    """ATE after a rigid SE(3) alignment, no scale (TUM evaluate_ate / evo ``--align``); rmse = sqrt(mean e^2)."""
    return aligned_ate(gt_poses, est_poses, correct_scale=False)
