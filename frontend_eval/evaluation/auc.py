"""Area under the ROC curve of a per-pixel score against a binary label (how well the learned outlier mask, as the
score 1 - W(p), separates dynamic from static pixels)."""

from __future__ import annotations

import numpy as np

__all__ = ["roc_auc"]


def _average_ranks(x: np.ndarray) -> np.ndarray:
    """1-based ranks of x with ties given their average rank (float64)."""
    order = np.argsort(x, kind="mergesort")
    xs = x[order]
    starts = np.flatnonzero(np.r_[True, xs[1:] != xs[:-1]])
    ends = np.r_[starts[1:], len(xs)]
    avg = (starts + ends + 1) / 2.0  # mean of the ranks start+1 .. end
    ranks = np.empty(len(x), dtype=np.float64)
    ranks[order] = np.repeat(avg, ends - starts)
    return ranks


def roc_auc(score, label) -> float:
    """AUC = (R_pos - n_pos (n_pos + 1) / 2) / (n_pos n_neg) (Mann-Whitney U; ties count one half), NaN-free inputs.

    ``score``, ``label``: arrays of the same size (label bool or 0/1); raises ValueError when either class is empty."""
    s = np.asarray(score, dtype=np.float64).ravel()
    y = np.asarray(label).ravel().astype(bool)
    if s.shape != y.shape:
        raise ValueError(f"roc_auc: score has {s.size} values, label {y.size}")
    if not np.isfinite(s).all():
        raise ValueError("roc_auc: scores must be finite")
    n_pos = int(y.sum())
    n_neg = y.size - n_pos
    if n_pos == 0 or n_neg == 0:
        raise ValueError(f"roc_auc: needs both classes, got {n_pos} positive and {n_neg} negative")
    r = _average_ranks(s)
    return float((r[y].sum() - n_pos * (n_pos + 1) / 2.0) / (n_pos * n_neg))
