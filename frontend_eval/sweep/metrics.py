"""One snippet's row of ``snippets.csv`` and its segmentation counts: the metrics of the paper's tables, computed
against the snippet's ground truth (SfMLearner's Zhou ATE, the true RMSE beside it, evo's sim(3)-aligned ATE RMSE,
mIoU of the keyframes' raw and fused labels)."""

from __future__ import annotations

import math

import numpy as np

from ..evaluation.ate import relative_positions, sim3_ate, zhou_ate, zhou_ate_rmse
from ..evaluation.segmentation import ConfusionMatrix
from ..evaluation.snippets import relative_poses

#: Columns of snippets.csv, in order.
COLUMNS = ("protocol", "dataset", "sequence", "snippet_length", "start", "method", "setting", "zhou_ate",
           "zhou_ate_rmse", "sim3_ate", "valid_ratio", "keyframes", "failed", "reason", "seconds", "miou_raw",
           "miou_fused", "t_rel", "r_rel", "photometric_error", "translation_condition", "posterior_shift",
           "converged_share", "ground_truth")
#: Columns of segmentation.csv (one row per snippet, label kind and class present in the snippet).
SEG_COLUMNS = ("protocol", "sequence", "start", "method", "setting", "labels", "cls", "tp", "fp", "fn")


def trajectory_errors(gt_T_w_c: np.ndarray | None, est_T_c0_c: np.ndarray) -> dict:
    """Zhou ATE (SfMLearner's compute_ate on positions relative to the first frame), its true RMSE, and the sim(3)
    ATE RMSE (evo, Umeyama with scale): NaN where there is no ground truth, a pose is missing or the alignment is
    undefined (with the reason in ``ate_note``)."""
    out = {"zhou_ate": math.nan, "zhou_ate_rmse": math.nan, "sim3_ate": math.nan, "ate_note": ""}
    if gt_T_w_c is None:
        out["ate_note"] = "no ground truth"
        return out
    est = np.asarray(est_T_c0_c, dtype=np.float64)
    if not np.isfinite(est).all():
        out["ate_note"] = "estimate has missing poses"
        return out
    g = relative_positions(gt_T_w_c)
    p = relative_positions(est)
    out["zhou_ate"] = float(zhou_ate(g, p))
    out["zhou_ate_rmse"] = float(zhou_ate_rmse(g, p))
    r = sim3_ate(relative_poses(gt_T_w_c), est)
    if r.ok:
        out["sim3_ate"] = float(r.rmse)
    else:
        out["ate_note"] = f"sim(3) ATE undefined: {r.reason}"
    return out


def keyframe_confusions(keyframes, gt_labels: dict[int, np.ndarray], n_classes: int):
    """(raw, fused) ConfusionMatrix over a snippet's keyframes against the ground-truth labels of their frames
    (every keyframe, the first included; its fused labels are its raw ones): -> (raw, fused) or None."""
    if not keyframes or keyframes[0].raw_labels is None or not gt_labels:
        return None
    raw, fused = ConfusionMatrix(n_classes), ConfusionMatrix(n_classes)
    for kf in keyframes:
        gt = gt_labels.get(kf.index)
        if gt is None:
            continue
        raw.update(gt, kf.raw_labels)
        fused.update(gt, kf.fused_labels)
    return raw, fused


def confusion_rows(cm: ConfusionMatrix, labels: str, base: dict) -> list[dict]:
    """Rows of segmentation.csv for one matrix: ``ConfusionMatrix.counts`` (tp, fp, fn) per class with
    tp + fp + fn > 0, the classes ``miou_from_counts`` averages over."""
    tp, fp, fn = cm.counts()
    return [{**base, "labels": labels, "cls": c, "tp": int(tp[c]), "fp": int(fp[c]), "fn": int(fn[c])}
            for c in range(cm.n_classes) if tp[c] + fp[c] + fn[c] > 0]


def miou_of(cm: ConfusionMatrix | None) -> float:
    """ConfusionMatrix.miou (over the classes with a defined IoU), NaN without a matrix."""
    return math.nan if cm is None else cm.miou()
