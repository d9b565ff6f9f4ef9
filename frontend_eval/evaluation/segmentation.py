"""Semantic segmentation scores from accumulated counts: IoU = TP / (TP + FP + FN) per class, mIoU and pixel
accuracy (ScanNet 2D benchmark / Cityscapes style: the counts are summed over all images first, then the ratios).

``iou_from_counts`` and ``miou_from_counts`` are the one definition; ``ConfusionMatrix`` accumulates the counts of
label maps, and a sweep's per-snippet counts (segmentation.csv) are summed per class before the same ratios.
"""

from __future__ import annotations

import numpy as np

from ..labels import IGNORE_LABEL


def iou_from_counts(tp, fp, fn) -> np.ndarray:
    """Per-class IoU = TP / (TP + FP + FN) (PASCAL VOC / Cityscapes), float64 (n,); NaN where TP + FP + FN = 0 (a
    class absent from both the ground truth and the prediction)."""
    tp, fp, fn = (np.asarray(a, dtype=np.float64) for a in (tp, fp, fn))
    denom = tp + fp + fn
    out = np.full(denom.shape, np.nan)
    np.divide(tp, denom, out=out, where=denom > 0)
    return out


def miou_from_counts(tp, fp, fn) -> float:
    """mIoU: the mean of ``iou_from_counts`` over the classes with TP + FP + FN > 0 (a class only ever predicted
    counts, with IoU 0); NaN when no class has a pixel."""
    iou = iou_from_counts(tp, fp, fn)
    ok = np.isfinite(iou)
    return float(iou[ok].mean()) if ok.any() else float("nan")


class ConfusionMatrix:
    """Pixel counts ``matrix[g, p]`` (rows ground truth, columns prediction), accumulated over ``update`` calls.

    - Ground-truth pixels equal to ``ignore_index`` are skipped; any other ground-truth label outside
      [0, n_classes) is a data error (ValueError).
    - A prediction outside [0, n_classes) (including ``ignore_index``) is counted as wrong: a false negative of its
      ground-truth class, a false positive of no class. Such pixels are kept in ``n_invalid_pred``, per gt class in
      ``invalid_pred``, and count in the pixel-accuracy denominator; ``matrix`` itself stays n x n.
    """

    def __init__(self, n_classes: int, ignore_index: int | None = IGNORE_LABEL):
        if int(n_classes) != n_classes or n_classes < 1:
            raise ValueError(f"n_classes must be a positive integer, got {n_classes!r}")
        self.n_classes = int(n_classes)
        self.ignore_index = None if ignore_index is None else int(ignore_index)
        if self.ignore_index is not None and 0 <= self.ignore_index < self.n_classes:
            raise ValueError(f"ignore_index {self.ignore_index} is a valid class index (0..{self.n_classes - 1})")
        # last column: predictions outside the label range
        self._counts = np.zeros((self.n_classes, self.n_classes + 1), dtype=np.int64)

    def reset(self) -> None:
        self._counts[:] = 0

    def update(self, gt: np.ndarray, pred: np.ndarray) -> ConfusionMatrix:
        """Add one label map pair (any equal shapes; integer labels). Returns self."""
        g = np.asarray(gt)
        p = np.asarray(pred)
        if g.shape != p.shape:
            raise ValueError(f"ground truth shape {g.shape} differs from prediction shape {p.shape}")
        for name, a in (("ground truth", g), ("prediction", p)):
            if a.dtype.kind not in "iub":
                raise ValueError(f"{name} labels must be integers, got dtype {a.dtype}")
        g = g.astype(np.int64).ravel()
        p = p.astype(np.int64).ravel()
        n = self.n_classes
        keep = g != self.ignore_index if self.ignore_index is not None else np.ones(g.shape, dtype=bool)
        g = g[keep]
        p = p[keep]
        bad_gt = (g < 0) | (g >= n)
        if bad_gt.any():
            vals = np.unique(g[bad_gt])[:5].tolist()
            raise ValueError(f"ground-truth labels {vals} are outside 0..{n - 1} and not the ignore index "
                             f"{self.ignore_index}")
        p = np.where((p < 0) | (p >= n), n, p)
        self._counts += np.bincount(g * (n + 1) + p, minlength=n * (n + 1)).reshape(n, n + 1)
        return self

    @property
    def matrix(self) -> np.ndarray:
        """(n, n) int64 counts, rows ground truth, columns prediction (out-of-range predictions not included)."""
        return self._counts[:, : self.n_classes].copy()

    @property
    def invalid_pred(self) -> np.ndarray:
        """(n,) counts of out-of-range predictions per ground-truth class."""
        return self._counts[:, self.n_classes].copy()

    @property
    def n_invalid_pred(self) -> int:
        return int(self._counts[:, self.n_classes].sum())

    @property
    def total(self) -> int:
        """Evaluated (non-ignored) ground-truth pixels."""
        return int(self._counts.sum())

    def counts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(tp, fp, fn) per class, int64 (n,) each; fn includes the out-of-range predictions of the class's pixels."""
        m = self._counts[:, : self.n_classes]
        tp = np.diag(m).copy()
        return tp, m.sum(axis=0) - tp, self._counts.sum(axis=1) - tp

    def iou(self) -> np.ndarray:
        """Per-class IoU (``iou_from_counts``), float64 (n,); NaN for a class absent from both gt and prediction."""
        return iou_from_counts(*self.counts())

    def gt_present(self) -> np.ndarray:
        """(n,) bool: the class has at least one evaluated ground-truth pixel."""
        return self._counts.sum(axis=1) > 0

    def miou(self, present_only: bool = False) -> float:
        """``miou_from_counts`` of the matrix (the mean over classes with a defined IoU); ``present_only`` averages
        only over classes present in the ground truth (classes only ever predicted, IoU 0, are then left out)."""
        counts = self.counts()
        if present_only:
            keep = self.gt_present()
            counts = tuple(c[keep] for c in counts)
        return miou_from_counts(*counts)

    def pixel_accuracy(self) -> float:
        """Correct pixels / evaluated pixels (out-of-range predictions count as wrong); NaN with no pixels."""
        total = self.total
        return float(np.trace(self._counts[:, : self.n_classes]) / total) if total else float("nan")

    def __repr__(self) -> str:
        return f"<ConfusionMatrix {self.n_classes} classes, {self.total} pixels>"


def miou(gts, preds, n_classes: int, ignore_index: int | None = IGNORE_LABEL, present_only: bool = False) -> float:
    """mIoU over a collection of label maps (one confusion matrix accumulated over all of them, then the ratios)."""
    if isinstance(gts, np.ndarray) and isinstance(preds, np.ndarray):
        gts, preds = [gts], [preds]
    gts, preds = list(gts), list(preds)
    if len(gts) != len(preds):
        raise ValueError(f"{len(gts)} ground-truth maps but {len(preds)} predictions")
    cm = ConfusionMatrix(n_classes, ignore_index)
    for g, p in zip(gts, preds):
        cm.update(g, p)
    return cm.miou(present_only=present_only)
