"""Trajectory files: KITTI pose rows and TUM (t x y z qx qy qz qw), read with line-accurate errors, and
TUM's timestamp association (associate.py)."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from .atomic import atomic_write, atomic_write_text
from .datasets.base import check_rotations, data_lines, parse_float_row, pose_from_3x4_row
from .errors import DataError

TRAJECTORY_FORMATS = ("kitti", "tum")


def _format_hint(n: int) -> str:
    if n == 12:
        return " (12 numbers a row: this looks like a KITTI pose file; use --format kitti)"
    if n == 8:
        return " (8 numbers a row: this looks like a TUM trajectory; use --format tum)"
    return ""


def read_kitti_poses(path: str | Path) -> np.ndarray:
    """Read a KITTI pose file: one row-major 3x4 camera-to-world matrix (12 numbers) a line -> (N, 4, 4); DataError
    naming file and line for a row that does not parse or whose rotation is not orthonormal with det > 0."""
    path = Path(path)
    rows, lines = [], []
    for k, s in data_lines(path, "trajectory file"):
        vals = parse_float_row(s, path, k, finite=False)
        if vals.size != 12:
            raise DataError(path, f"expected 12 numbers (KITTI pose row), found {vals.size}"
                                  f"{_format_hint(vals.size)}", k)
        if not np.all(np.isfinite(vals)):
            raise DataError(path, "pose row has non-finite values", k)
        rows.append(pose_from_3x4_row(vals))
        lines.append(k)
    if not rows:
        raise DataError(path, "no poses in file")
    poses = np.stack(rows)
    check_rotations(poses[:, :3, :3], path, lines)
    return poses


def quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z); normalises first."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def read_tum_trajectory(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory (timestamp tx ty tz qx qy qz qw a line) -> timestamps (N,), poses (N, 4, 4), sorted by
    timestamp (a UserWarning names the first line out of order); DataError naming the line of a repeated timestamp."""
    path = Path(path)
    ts, poses, lines, texts = [], [], [], []
    seen: dict[float, int] = {}
    for k, s in data_lines(path, "trajectory file"):
        vals = parse_float_row(s.replace(",", " "), path, k, finite=False)
        if vals.size != 8:
            raise DataError(path, f"expected 8 numbers (TUM: t tx ty tz qx qy qz qw), found {vals.size}"
                                  f"{_format_hint(vals.size)}", k)
        if not np.all(np.isfinite(vals)):
            raise DataError(path, "trajectory row has non-finite values", k)
        q = vals[[7, 4, 5, 6]]
        if np.linalg.norm(q) < 1e-9:
            raise DataError(path, "quaternion has zero norm", k)
        t, text = float(vals[0]), s.replace(",", " ").split()[0]
        if t in seen:
            raise DataError(path, f"timestamp {text} repeats the one on line {seen[t]}", k)
        seen[t] = k
        T = np.eye(4)
        T[:3, :3] = quat_wxyz_to_matrix(q)
        T[:3, 3] = vals[1:4]
        ts.append(t)
        poses.append(T)
        lines.append(k)
        texts.append(text)
    if not poses:
        raise DataError(path, "no poses in file")
    ts, poses = np.asarray(ts), np.stack(poses)
    later = np.flatnonzero(np.diff(ts) < 0)
    if later.size:
        i = int(later[0]) + 1
        warnings.warn(f"{path}:{lines[i]}: timestamp {texts[i]} is earlier than line {lines[i - 1]}'s {texts[i - 1]}: "
                      "rows are not in time order; sorted by timestamp", UserWarning, stacklevel=2)
        order = np.argsort(ts, kind="stable")
        ts, poses = ts[order], poses[order]
    return ts, poses


def read_trajectory(path: str | Path, fmt: str) -> tuple[np.ndarray | None, np.ndarray]:
    """Read a trajectory in ``fmt`` ('kitti' -> timestamps None, or 'tum')."""
    if fmt == "kitti":
        return None, read_kitti_poses(path)
    if fmt == "tum":
        return read_tum_trajectory(path)
    raise ValueError(f"unknown trajectory format {fmt!r} (use one of {TRAJECTORY_FORMATS})")


def write_kitti_poses(path: str | Path, poses: np.ndarray) -> None:
    """Write (N, 4, 4) camera-to-world poses as KITTI rows (12 numbers, %.9e), atomically."""
    rows = np.asarray(poses)[:, :3, :4].reshape(len(poses), 12)
    atomic_write(path, lambda f: np.savetxt(f, rows, fmt="%.9e"))


def write_tum_trajectory(path: str | Path, timestamps: np.ndarray, poses: np.ndarray) -> None:
    """Write a TUM trajectory (t tx ty tz qx qy qz qw), readable by evo, atomically."""
    lines = []
    for t, T in zip(np.asarray(timestamps, dtype=np.float64), poses):
        w, x, y, z = matrix_to_quat_wxyz(T[:3, :3])
        p = T[:3, 3]
        lines.append(f"{t:.6f} {p[0]:.9f} {p[1]:.9f} {p[2]:.9f} {x:.9f} {y:.9f} {z:.9f} {w:.9f}")
    atomic_write_text(path, "\n".join(lines) + "\n")


def associate(t_first: np.ndarray, t_second: np.ndarray, max_difference: float = 0.02,
              offset: float = 0.0) -> list[tuple[int, int]]:
    """TUM associate.py: all pairs with |a - (b + offset)| < max_difference, taken greedily by increasing
    difference, each timestamp used once; returned as index pairs sorted by the first timestamp."""
    a = np.asarray(t_first, dtype=np.float64)
    b = np.asarray(t_second, dtype=np.float64) + offset
    if a.size == 0 or b.size == 0:
        return []
    # Candidates within the window, found by sorting b and scanning a window around each a (O(n log n)).
    order = np.argsort(b, kind="stable")
    bs = b[order]
    lo = np.searchsorted(bs, a - max_difference, side="left")
    hi = np.searchsorted(bs, a + max_difference, side="right")
    cand = []
    for i in range(a.size):
        for jj in range(lo[i], hi[i]):
            d = abs(a[i] - bs[jj])
            if d < max_difference:
                cand.append((d, i, int(order[jj])))
    cand.sort()
    used_a, used_b, matches = set(), set(), []
    for d, i, j in cand:
        if i in used_a or j in used_b:
            continue
        used_a.add(i)
        used_b.add(j)
        matches.append((i, j))
    matches.sort()
    return matches
