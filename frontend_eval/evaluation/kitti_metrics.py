"""KITTI odometry devkit metrics (evaluate_odometry.cpp): segment errors over 100..800 m and their averages
t_rel (%) and r_rel (deg / 100 m).

Per first frame (every ``step`` = 10 frames) and segment length ``len``: last = first frame whose ground-truth path
distance exceeds dist[first] + len (strictly); E = inv(inv(est_f) est_l) @ (inv(gt_f) gt_l);
r_err = acos(clip((trace(R_E) - 1) / 2, -1, 1)) / len, t_err = ||t_E|| / len, speed = len / (0.1 (last - first + 1)).
t_rel = 100 mean(t_err), r_rel = 100 (180 / pi) mean(r_err) over all segments, as the devkit averages them.

The devkit keeps distances, segment lengths and errors in single precision (``float``) and pose products in double.
By default everything here is double; ``float32=True`` reproduces the devkit's single-precision steps (distance
accumulation, the segment-end comparison, the errors and their running sums).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

KITTI_LENGTHS = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
KITTI_STEP = 10
KITTI_FRAME_PERIOD_S = 0.1  # the devkit's speed assumes 10 Hz


def as_se3_array(poses: np.ndarray, name: str = "poses") -> np.ndarray:
    """(N, 4, 4) float64 from (N, 4, 4), (N, 3, 4) or (N, 12) KITTI rows (row-major 3x4)."""
    a = np.asarray(poses, dtype=np.float64)
    if a.ndim == 2 and a.shape[1] == 12:
        a = a.reshape(-1, 3, 4)
    if a.ndim == 3 and a.shape[1:] == (3, 4):
        T = np.tile(np.eye(4), (len(a), 1, 1))
        T[:, :3, :] = a
        return T
    if a.ndim == 3 and a.shape[1:] == (4, 4):
        return a
    raise ValueError(f"{name} must be (N, 4, 4), (N, 3, 4) or (N, 12), got shape {a.shape}")


def trajectory_distances(poses: np.ndarray, float32: bool = False) -> np.ndarray:
    """devkit trajectoryDistances: dist[0] = 0, dist[i] = dist[i-1] + ||t_i - t_{i-1}|| (ground truth path length)."""
    T = as_se3_array(poses)
    d = T[:-1, :3, 3] - T[1:, :3, 3]
    if float32:
        d = d.astype(np.float32)
        step = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
        return np.cumsum(np.concatenate(([np.float32(0)], step)), dtype=np.float32)
    step = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
    return np.cumsum(np.concatenate(([0.0], step)))


def last_frame_from_segment_length(dist: np.ndarray, first_frame: int, length: float) -> int:
    """devkit lastFrameFromSegmentLength: first i >= first_frame with dist[i] > dist[first_frame] + length, else -1."""
    thr = dist[first_frame] + dist.dtype.type(length)
    i = int(np.searchsorted(dist, thr, side="right"))  # dist is non-decreasing
    i = max(i, int(first_frame))
    return i if i < len(dist) else -1


def rotation_error(pose_error: np.ndarray) -> np.ndarray:
    """devkit rotationError: acos(max(min(0.5 (trace(R) - 1), 1), -1)) radians, batched over (..., 4, 4)."""
    d = 0.5 * (pose_error[..., 0, 0] + pose_error[..., 1, 1] + pose_error[..., 2, 2] - 1.0)
    return np.arccos(np.clip(d, -1.0, 1.0))


def translation_error(pose_error: np.ndarray) -> np.ndarray:
    """devkit translationError: ||t|| of the error transform, batched over (..., 4, 4)."""
    t = pose_error[..., :3, 3]
    return np.sqrt(t[..., 0] * t[..., 0] + t[..., 1] * t[..., 1] + t[..., 2] * t[..., 2])


def kitti_segment_errors(gt: np.ndarray, est: np.ndarray, lengths=KITTI_LENGTHS, step: int = KITTI_STEP,
                         float32: bool = False) -> pd.DataFrame:
    """devkit calcSequenceErrors: one row per (first_frame, length) segment that fits in the ground truth.

    Columns: first_frame, length (m), r_err (rad/m), t_err (m/m), speed (m/s at 10 Hz), in the devkit's order
    (first frames ascending, then lengths in the given order).
    """
    G = as_se3_array(gt, "gt")
    E = as_se3_array(est, "est")
    if len(G) != len(E):
        raise ValueError(f"ground truth has {len(G)} poses but the estimate has {len(E)}: they must pair by index")
    if int(step) != step or step < 1:
        raise ValueError(f"step must be a positive integer, got {step!r}")
    lengths = [float(L) for L in lengths]
    if any(not L > 0 for L in lengths):
        raise ValueError(f"segment lengths must be positive, got {lengths}")
    dist = trajectory_distances(G, float32=float32)
    first, last, seg_len = [], [], []
    for f in range(0, len(G), int(step)):
        for L in lengths:
            l_ = last_frame_from_segment_length(dist, f, L)
            if l_ == -1:
                continue
            first.append(f)
            last.append(l_)
            seg_len.append(L)
    first = np.asarray(first, dtype=np.int64)
    last = np.asarray(last, dtype=np.int64)
    seg = np.asarray(seg_len, dtype=np.float64)
    if len(first) == 0:
        return pd.DataFrame({"first_frame": first, "length": seg, "r_err": seg.copy(), "t_err": seg.copy(),
                             "speed": seg.copy()})
    delta_gt = np.linalg.inv(G[first]) @ G[last]
    delta_est = np.linalg.inv(E[first]) @ E[last]
    pose_error = np.linalg.inv(delta_est) @ delta_gt
    r = rotation_error(pose_error)
    t = translation_error(pose_error)
    n_frames = (last - first + 1).astype(np.float64)
    if float32:
        seg32 = seg.astype(np.float32)
        r_err = (r.astype(np.float32) / seg32).astype(np.float64)
        tt = pose_error[:, :3, 3].astype(np.float32)
        t32 = np.sqrt(tt[:, 0] * tt[:, 0] + tt[:, 1] * tt[:, 1] + tt[:, 2] * tt[:, 2])
        t_err = (t32 / seg32).astype(np.float64)
        speed = (seg / (KITTI_FRAME_PERIOD_S * n_frames)).astype(np.float32).astype(np.float64)
    else:
        r_err = r / seg
        t_err = t / seg
        speed = seg / (KITTI_FRAME_PERIOD_S * n_frames)
    return pd.DataFrame({"first_frame": first, "length": seg, "r_err": r_err, "t_err": t_err, "speed": speed})


@dataclass(frozen=True)
class KittiRelResult:
    """t_rel (%) and r_rel (deg/100 m) over ``n_segments`` segments; unpacks as (t_rel, r_rel). NaN with a reason
    when no segment fits (ground-truth path shorter than the shortest length) or the input is not finite."""

    t_rel: float
    r_rel: float
    n_segments: int
    reason: str = ""

    def __iter__(self):
        return iter((self.t_rel, self.r_rel))


def kitti_t_rel_r_rel(gt: np.ndarray, est: np.ndarray, lengths=KITTI_LENGTHS, step: int = KITTI_STEP,
                      float32: bool = False) -> KittiRelResult:
    """devkit averages: t_rel = 100 mean(t_err) %, r_rel = 100 (180/pi) mean(r_err) deg/100 m over all segments."""
    G = as_se3_array(gt, "gt")
    E = as_se3_array(est, "est")
    if len(G) != len(E):
        raise ValueError(f"ground truth has {len(G)} poses but the estimate has {len(E)}: they must pair by index")
    for name, a in (("ground truth", G), ("estimate", E)):
        if not np.isfinite(a).all():
            return KittiRelResult(math.nan, math.nan, 0, f"the {name} has non-finite poses")
    errs = kitti_segment_errors(G, E, lengths=lengths, step=step, float32=float32)
    if len(errs) == 0:
        total = float(trajectory_distances(G)[-1]) if len(G) else 0.0
        return KittiRelResult(math.nan, math.nan, 0,
                              f"ground-truth path is {total:.1f} m, shorter than the shortest segment "
                              f"({min(float(L) for L in lengths):g} m): no segment to evaluate")
    if float32:
        # the devkit's running float sums, then division by the float count
        t_mean = float(np.cumsum(errs["t_err"].to_numpy(np.float32), dtype=np.float32)[-1] / np.float32(len(errs)))
        r_mean = float(np.cumsum(errs["r_err"].to_numpy(np.float32), dtype=np.float32)[-1] / np.float32(len(errs)))
    else:
        t_mean = float(np.mean(errs["t_err"].to_numpy()))
        r_mean = float(np.mean(errs["r_err"].to_numpy()))
    return KittiRelResult(t_rel=100.0 * t_mean, r_rel=100.0 * r_mean * 180.0 / math.pi, n_segments=len(errs))
