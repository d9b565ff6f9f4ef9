"""The one interface every depth / outlier-mask / semantics source implements (Zhang & Leonard 2021, §IV, Alg. 1
"Predict the depth map, outlier mask, and semantic segmentation for I").

A ``Predictor`` turns keyframes of a ``Sequence`` into a batched ``Prediction``: inverse depth μ0 (1/m), the outlier
mask (expected inlier probability E[ρ] ∈ [0, 1], the Beta prior's mean) and optionally softmax class probabilities.
Predictions are computed frame by frame, so a frame's prediction never depends on which batch it is in.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ..datasets.base import Sequence
from ..validation import Choice

__all__ = ["FramePrediction", "InvalidPrediction", "Prediction", "Predictor", "softmax", "stack_predictions"]


class InvalidPrediction(Choice):
    """What the front-end does with a keyframe prediction that breaks the contract of ``Prediction`` (NaN / inf /
    non-positive inverse depth, a mask outside [0, 1]): stop with a DataError, or mask those pixels out (counted)."""

    ERROR = "error"
    MASK = "mask"


@dataclass(frozen=True)
class FramePrediction:
    """One keyframe's prediction as numpy: inv_depth (H, W), inlier_prob (H, W), class_probs (C, H, W) or None,
    sigma_ratio (H, W) or None (the prior's per-pixel σ0 / μ0; None: the config's frontend.keyframe.sigma0_ratio)."""

    inv_depth: np.ndarray
    inlier_prob: np.ndarray
    class_probs: np.ndarray | None = None
    sigma_ratio: np.ndarray | None = None


@dataclass(frozen=True)
class Prediction:
    """A batch of keyframe predictions, batch-first float32 torch tensors.

    inv_depth (B, H, W) inverse depth in 1/m, finite and > 0; inlier_prob (B, H, W) the outlier mask = expected
    inlier probability in [0, 1]; class_probs (B, C, H, W) softmax probabilities summing to 1 over C, or None;
    sigma_ratio (B, H, W) the predictor's own uncertainty, the prior's standard deviation of inverse depth as a
    fraction of it (σ0 / μ0, finite and > 0), or None: every pixel takes the config's frontend.keyframe.sigma0_ratio.
    """

    inv_depth: Tensor
    inlier_prob: Tensor
    class_probs: Tensor | None = None
    sigma_ratio: Tensor | None = None

    def __post_init__(self) -> None:
        if self.inv_depth.dim() != 3:
            raise ValueError(f"Prediction.inv_depth must be (B, H, W), got shape {tuple(self.inv_depth.shape)}")
        if self.inlier_prob.shape != self.inv_depth.shape:
            raise ValueError(f"Prediction.inlier_prob has shape {tuple(self.inlier_prob.shape)}, "
                             f"expected {tuple(self.inv_depth.shape)} like inv_depth")
        if self.class_probs is not None:
            b, h, w = self.inv_depth.shape
            if self.class_probs.dim() != 4 or self.class_probs.shape[0] != b or self.class_probs.shape[2:] != (h, w):
                raise ValueError(f"Prediction.class_probs must be (B, C, H, W) = ({b}, C, {h}, {w}), "
                                 f"got shape {tuple(self.class_probs.shape)}")
        if self.sigma_ratio is not None and self.sigma_ratio.shape != self.inv_depth.shape:
            raise ValueError(f"Prediction.sigma_ratio has shape {tuple(self.sigma_ratio.shape)}, "
                             f"expected {tuple(self.inv_depth.shape)} like inv_depth")

    def __len__(self) -> int:
        return int(self.inv_depth.shape[0])

    def with_inlier_prob(self, inlier_prob: Tensor) -> Prediction:
        """The same prediction with another outlier mask (B, H, W)."""
        return Prediction(self.inv_depth, inlier_prob, self.class_probs, self.sigma_ratio)


def softmax(logits: np.ndarray, axis: int = 0) -> np.ndarray:
    """Numerically stable softmax of logits along ``axis`` (float32)."""
    z = logits - logits.max(axis=axis, keepdims=True)
    e = np.exp(z, dtype=np.float64)
    return (e / e.sum(axis=axis, keepdims=True)).astype(np.float32)


def stack_predictions(frames: list[FramePrediction]) -> Prediction:
    """Stack per-keyframe numpy predictions into one batch-first Prediction (class probabilities and sigma_ratio
    kept only if all have them)."""
    if not frames:
        raise ValueError("no frames to predict (indices is empty)")
    inv = torch.from_numpy(np.stack([f.inv_depth for f in frames]).astype(np.float32))
    mask = torch.from_numpy(np.stack([f.inlier_prob for f in frames]).astype(np.float32))
    probs = None
    if all(f.class_probs is not None for f in frames):
        probs = torch.from_numpy(np.stack([f.class_probs for f in frames]).astype(np.float32))
    sigma = None
    if all(f.sigma_ratio is not None for f in frames):
        sigma = torch.from_numpy(np.stack([f.sigma_ratio for f in frames]).astype(np.float32))
    return Prediction(inv, mask, probs, sigma)


class Predictor(abc.ABC):
    """A source of keyframe priors. Subclasses set ``name`` and implement ``predict_frame``; ``check`` validates the
    source against a sequence up front (before a long sweep) and raises DataError naming the first bad file."""

    name: str = "predictor"
    needs_ground_truth: bool = False

    def check(self, sequence: Sequence) -> None:
        """Validate that this predictor can serve every frame of ``sequence`` (DataError otherwise)."""

    @abc.abstractmethod
    def predict_frame(self, sequence: Sequence, index: int) -> FramePrediction:
        """Prediction for the one keyframe ``sequence[index]``."""

    def predict(self, sequence: Sequence, indices: list[int]) -> Prediction:
        """Batched prediction for the keyframes ``indices`` of ``sequence`` (one per snippet), (B, ...) tensors."""
        return stack_predictions([self.predict_frame(sequence, int(i)) for i in indices])

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r}>"
