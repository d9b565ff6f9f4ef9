"""Wrappers that change one output of another predictor (the paper's ablation settings, Table I)."""

from __future__ import annotations

import numpy as np
import torch

from ..datasets.base import Sequence
from .base import FramePrediction, Prediction, Predictor

__all__ = ["AllOnesMask"]


class AllOnesMask(Predictor):
    """``predictor`` with its outlier mask replaced by all ones (P.U.+D.W. and 'none' settings); depth unchanged."""

    def __init__(self, predictor: Predictor):
        self.inner = predictor
        self.name = f"{predictor.name}+ones_mask"
        self.needs_ground_truth = predictor.needs_ground_truth

    def check(self, sequence: Sequence) -> None:
        """The wrapped predictor's check."""
        self.inner.check(sequence)

    def predict_frame(self, sequence: Sequence, index: int) -> FramePrediction:
        """The wrapped prediction of keyframe ``index`` with inlier probability 1 everywhere."""
        f = self.inner.predict_frame(sequence, index)
        return FramePrediction(f.inv_depth, np.ones_like(f.inlier_prob), f.class_probs, f.sigma_ratio)

    def predict(self, sequence: Sequence, indices: list[int]) -> Prediction:
        """The wrapped batch prediction with inlier probability 1 everywhere."""
        pred = self.inner.predict(sequence, indices)
        return pred.with_inlier_prob(torch.ones_like(pred.inv_depth))
