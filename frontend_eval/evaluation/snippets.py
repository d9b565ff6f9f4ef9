"""Snippets: windows of consecutive valid frames, SfMLearner's unit of pose evaluation (Zhou et al., CVPR 2017).

SfMLearner evaluates every window of 5 consecutive frames (stride 1: N - 4 snippets for N frames), each named by its
first frame and with ground truth expressed relative to that frame: ``T_c0_ci = inv(T_w_c0) @ T_w_ci``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Longest snippet for which the default stride is 1 (every window, SfMLearner); longer snippets do not overlap.
MAX_OVERLAPPING_LENGTH = 5


@dataclass
class Snippet:
    """``length`` consecutive valid frames of one sequence, and their ground-truth poses (camera-to-world) if any."""

    sequence: str
    start: int
    indices: np.ndarray
    T_w_c: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.indices)

    @property
    def name(self) -> str:
        """The first frame's index, zero-padded to 6 digits as SfMLearner names its snippet files."""
        return f"{int(self.start):06d}"

    @property
    def T_c0_c(self) -> np.ndarray | None:
        """Ground truth relative to the snippet's first frame: inv(T_w_c0) @ T_w_ci, (L, 4, 4); None without poses."""
        if self.T_w_c is None:
            return None
        return relative_poses(self.T_w_c)


def relative_poses(T_w_c: np.ndarray) -> np.ndarray:
    """inv(T_w_c[0]) @ T_w_c[i] for every i: a trajectory re-expressed in its first camera's frame, (N, 4, 4)."""
    T = np.asarray(T_w_c, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"poses must have shape (N, 4, 4), got {T.shape}")
    if len(T) == 0:
        raise ValueError("poses are empty")
    return np.matmul(np.linalg.inv(T[0]), T)


def default_stride(length: int) -> int:
    """1 for length <= 5 (every window, SfMLearner), else ``length`` (non-overlapping windows)."""
    return 1 if length <= MAX_OVERLAPPING_LENGTH else int(length)


def _check_length_stride(length: int, stride: int | None) -> tuple[int, int]:
    if isinstance(length, bool) or int(length) != length:
        raise ValueError(f"snippet length must be an integer, got {length!r}")
    length = int(length)
    if length < 2:
        raise ValueError(f"snippet length must be at least 2 frames, got {length}")
    if stride is None:
        return length, default_stride(length)
    if isinstance(stride, bool) or int(stride) != stride:
        raise ValueError(f"snippet stride must be an integer, got {stride!r}")
    stride = int(stride)
    if stride < 1:
        raise ValueError(f"snippet stride must be at least 1 frame, got {stride}")
    return length, stride


def valid_runs(valid: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs of consecutive True entries as half-open (start, stop) index pairs, in order."""
    v = np.asarray(valid).astype(bool).ravel()
    edges = np.diff(np.concatenate(([0], v.astype(np.int8), [0])))
    starts = np.flatnonzero(edges == 1)
    stops = np.flatnonzero(edges == -1)
    return [(int(a), int(b)) for a, b in zip(starts, stops)]


def snippet_windows(valid: np.ndarray, length: int, stride: int | None = None) -> list[np.ndarray]:
    """Index arrays of ``length`` consecutive valid frames, laid every ``stride`` frames from each valid run's start.

    An invalid frame never enters a window; a run shorter than ``length`` gives none. For an all-valid sequence of N
    frames and length 5 (stride 1) this is SfMLearner's N - 4 snippets.
    """
    length, stride = _check_length_stride(length, stride)
    v = np.asarray(valid)
    if v.ndim != 1:
        raise ValueError(f"valid must be a 1-D boolean array, got shape {v.shape}")
    windows = []
    offsets = np.arange(length)
    for a, b in valid_runs(v):
        for s in range(a, b - length + 1, stride):
            windows.append(s + offsets)
    return windows


def frame_validity(sequence) -> np.ndarray:
    """``sequence.valid``, and also False wherever a ground-truth pose row is not finite (NaN rows of invalid
    frames)."""
    valid = np.asarray(sequence.valid, dtype=bool).copy()
    if sequence.poses is not None:
        poses = np.asarray(sequence.poses)
        if len(poses) != len(valid):
            raise ValueError(f"sequence {sequence.name!r}: {len(poses)} poses but {len(valid)} validity flags")
        valid &= np.isfinite(poses.reshape(len(poses), -1)).all(axis=1)
    return valid


def make_snippets(sequence, length: int, stride: int | None = None) -> list:
    """Snippets of a Sequence (see ``snippet_windows``), with their ground-truth poses when the sequence has them."""
    valid = frame_validity(sequence)
    poses = None if sequence.poses is None else np.asarray(sequence.poses, dtype=np.float64)
    out = []
    for idx in snippet_windows(valid, length, stride):
        T = None if poses is None else poses[idx].copy()
        out.append(Snippet(sequence=str(sequence.name), start=int(idx[0]), indices=idx, T_w_c=T))
    return out
