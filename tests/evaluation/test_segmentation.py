"""Confusion matrix, IoU = TP / (TP + FP + FN), mIoU and pixel accuracy on hand-made label maps."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from frontend_eval.evaluation.segmentation import ConfusionMatrix, iou_from_counts, miou, miou_from_counts

# 3 classes, one ignore pixel (gt 255 at row 2, col 0, where the prediction says 2).
GT = np.array([[0, 0, 1],
               [1, 2, 2],
               [255, 2, 0]], dtype=np.uint8)
PRED = np.array([[0, 1, 1],
                 [1, 2, 0],
                 [2, 2, 0]], dtype=np.uint8)
# Evaluated (gt, pred) pairs: (0,0) (0,1) (1,1) (1,1) (2,2) (2,0) (2,2) (0,0)  -> 8 pixels
# matrix rows gt, cols pred: [[2,1,0],[0,2,0],[1,0,2]]
# IoU0 = 2 / (2 + FP 1 (gt2->0) + FN 1 (0->1)) = 1/2
# IoU1 = 2 / (2 + FP 1 (gt0->1) + FN 0) = 2/3
# IoU2 = 2 / (2 + FP 0 + FN 1 (2->0)) = 2/3
# mIoU = (1/2 + 2/3 + 2/3) / 3 = 11/18; pixel accuracy = 6/8
HAND_MATRIX = np.array([[2, 1, 0], [0, 2, 0], [1, 0, 2]])


def test_hand_made_three_class_example():
    cm = ConfusionMatrix(3).update(GT, PRED)
    np.testing.assert_array_equal(cm.matrix, HAND_MATRIX)
    assert cm.matrix.dtype == np.int64
    np.testing.assert_allclose(cm.iou(), [1 / 2, 2 / 3, 2 / 3], rtol=1e-15)
    assert cm.miou() == pytest.approx(11 / 18, rel=1e-15)
    assert cm.pixel_accuracy() == pytest.approx(6 / 8, rel=1e-15)
    assert cm.total == 8
    assert miou([GT], [PRED], 3) == pytest.approx(11 / 18, rel=1e-15)
    assert miou(GT, PRED, 3) == pytest.approx(11 / 18, rel=1e-15)


def test_counts_of_the_hand_made_example_and_the_ratios_from_them():
    cm = ConfusionMatrix(4).update(GT, PRED)  # class 3 in neither gt nor pred
    tp, fp, fn = cm.counts()
    np.testing.assert_array_equal(tp, [2, 2, 2, 0])
    np.testing.assert_array_equal(fp, [1, 1, 0, 0])
    np.testing.assert_array_equal(fn, [1, 0, 1, 0])
    np.testing.assert_allclose(iou_from_counts(tp, fp, fn)[:3], [1 / 2, 2 / 3, 2 / 3], rtol=1e-15)
    assert math.isnan(iou_from_counts(tp, fp, fn)[3])
    assert miou_from_counts(tp, fp, fn) == pytest.approx(11 / 18, rel=1e-15)
    assert math.isnan(miou_from_counts([0, 0], [0, 0], [0, 0]))


def test_counts_summed_over_images_give_the_one_matrix_miou():
    """Table IV sums each class's tp, fp, fn over the snippets, then takes the ratios: the same as one matrix over
    every label map (here by hand: image A is the example above, image B = all class 1 predicted 0)."""
    b_gt, b_pred = np.ones((2, 2), np.uint8), np.zeros((2, 2), np.uint8)
    a, b = ConfusionMatrix(3).update(GT, PRED), ConfusionMatrix(3).update(b_gt, b_pred)
    summed = [x + y for x, y in zip(a.counts(), b.counts())]
    # B adds FP 4 to class 0 and FN 4 to class 1: IoU0 = 2/(2+5+1), IoU1 = 2/(2+1+4), IoU2 = 2/3
    assert miou_from_counts(*summed) == pytest.approx((2 / 8 + 2 / 7 + 2 / 3) / 3, rel=1e-15)
    assert miou([GT, b_gt], [PRED, b_pred], 3) == pytest.approx((2 / 8 + 2 / 7 + 2 / 3) / 3, rel=1e-15)


def test_absent_class_is_nan_and_left_out_of_the_mean():
    cm = ConfusionMatrix(4).update(GT, PRED)  # class 3 in neither gt nor pred
    iou = cm.iou()
    assert math.isnan(iou[3])
    np.testing.assert_allclose(iou[:3], [1 / 2, 2 / 3, 2 / 3], rtol=1e-15)
    assert cm.miou() == pytest.approx(11 / 18, rel=1e-15)


def test_class_only_predicted_counts_zero_unless_present_only():
    pred = PRED.copy()
    pred[0, 0] = 3  # a gt-0 pixel predicted as class 3 (never in gt)
    cm = ConfusionMatrix(4).update(GT, pred)
    # IoU0 = 1 / (1 + FP 1 + FN 2) = 1/4; IoU1 = 2/3; IoU2 = 2/3; IoU3 = 0 / (0 + 1 + 0) = 0
    np.testing.assert_allclose(cm.iou(), [1 / 4, 2 / 3, 2 / 3, 0.0], rtol=1e-15)
    assert cm.miou() == pytest.approx((1 / 4 + 4 / 3 + 0) / 4, rel=1e-15)
    assert cm.miou(present_only=True) == pytest.approx((1 / 4 + 4 / 3) / 3, rel=1e-15)
    assert miou([GT], [pred], 4, present_only=True) == pytest.approx((1 / 4 + 4 / 3) / 3, rel=1e-15)


def test_out_of_range_prediction_counts_as_wrong():
    gt = np.array([0, 1, 1, 255])
    pred = np.array([0, 7, 255, 1])
    cm = ConfusionMatrix(2).update(gt, pred)
    np.testing.assert_array_equal(cm.matrix, [[1, 0], [0, 0]])
    assert cm.n_invalid_pred == 2
    np.testing.assert_array_equal(cm.invalid_pred, [0, 2])
    # IoU0 = 1/1; IoU1 = 0 / (0 + 0 + FN 2) = 0; accuracy 1/3
    np.testing.assert_allclose(cm.iou(), [1.0, 0.0])
    assert cm.pixel_accuracy() == pytest.approx(1 / 3)


def test_bad_input_raises():
    with pytest.raises(ValueError, match="outside 0..2"):
        ConfusionMatrix(3).update(np.array([0, 5]), np.array([0, 1]))
    with pytest.raises(ValueError, match="shape"):
        ConfusionMatrix(3).update(np.zeros((2, 2), int), np.zeros((2, 3), int))
    with pytest.raises(ValueError, match="integers"):
        ConfusionMatrix(3).update(np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match="ignore_index"):
        ConfusionMatrix(300, ignore_index=255)


def test_empty_is_nan():
    cm = ConfusionMatrix(3).update(np.full((2, 2), 255, np.uint8), np.zeros((2, 2), np.uint8))
    assert cm.total == 0
    assert math.isnan(cm.miou()) and math.isnan(cm.pixel_accuracy())
    assert np.isnan(cm.iou()).all()


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), n=st.integers(1, 6))
def test_matches_brute_force_loop_and_accumulates(seed, n):
    rng = np.random.default_rng(seed)
    maps = []
    for _ in range(3):
        g = rng.integers(0, n, size=(5, 7))
        g[rng.random(g.shape) < 0.2] = 255
        p = rng.integers(0, n + 1, size=(5, 7))  # n = out of range
        maps.append((g, p))
    cm = ConfusionMatrix(n)
    for g, p in maps:
        cm.update(g.astype(np.uint8), p.astype(np.uint8))
    ref = np.zeros((n, n), int)
    tp = np.zeros(n)
    fp = np.zeros(n)
    fn = np.zeros(n)
    for g, p in maps:
        for gv, pv in zip(g.ravel(), p.ravel()):
            if gv == 255:
                continue
            if pv < n:
                ref[gv, pv] += 1
            if gv == pv:
                tp[gv] += 1
            else:
                fn[gv] += 1
                if pv < n:
                    fp[pv] += 1
    np.testing.assert_array_equal(cm.matrix, ref)
    denom = tp + fp + fn
    expect = np.where(denom > 0, tp / np.where(denom > 0, denom, 1), np.nan)
    np.testing.assert_allclose(cm.iou(), expect, rtol=1e-15)
    # one matrix over the concatenation equals the accumulation over updates
    cat = ConfusionMatrix(n).update(np.concatenate([g for g, _ in maps]), np.concatenate([p for _, p in maps]))
    np.testing.assert_array_equal(cat.matrix, cm.matrix)
