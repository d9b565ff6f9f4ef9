"""The dataset's depth sensor (ScanNet, TUM RGB-D: ``Frame.depth``) as the keyframe prior.

Inverse depth is 1/depth where the sensor measured (finite, > 0), and holes take the inverse depth of their nearest
measured pixel (L2 distance transform). The outlier mask is 1 on measured pixels, ``hole_mask_value`` on filled
holes (their depth is a guess) and ``edge_mask_value`` on depth discontinuities dilated by ``edge_width_px``
(occlusion boundaries, where the sensor and the colour image disagree most). No class probabilities.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ..datasets.base import Sequence
from ..errors import DataError
from .base import FramePrediction, Predictor
from .maps import depth_discontinuities, dilate, fill_nearest

__all__ = ["SensorPredictor", "SensorPredictorParams", "sensor_prior"]


@dataclass(frozen=True)
class SensorPredictorParams:
    """How sensor depth becomes a prior."""

    hole_mask_value: float = 0.3          # inlier probability of filled holes, probability
    edge_mask_value: float = 0.5          # inlier probability on depth discontinuities, probability
    edge_width_px: float = 1.0            # dilation radius of the depth discontinuities, px
    discontinuity_ratio: float = 1.15     # inverse-depth max/min over a 3x3 window that marks a discontinuity, ratio
    discontinuity_min_jump: float = 0.02  # and the least inverse-depth jump across it, 1/m
    empty_depth_m: float = 10.0           # depth given to a frame with no measurement at all, m


def sensor_prior(depth: np.ndarray, p: SensorPredictorParams) -> tuple[np.ndarray, np.ndarray]:
    """(inverse depth, inlier probability) (H, W) from sensor depth in metres, holes filled by nearest neighbour."""
    valid = np.isfinite(depth) & (depth > 0)
    inv = np.zeros(depth.shape, dtype=np.float32)
    inv[valid] = 1.0 / depth[valid]
    if not valid.any():
        return (np.full(depth.shape, 1.0 / p.empty_depth_m, dtype=np.float32),
                np.full(depth.shape, p.hole_mask_value, dtype=np.float32))
    inv = fill_nearest(inv, valid)
    mask = np.ones(depth.shape, dtype=np.float32)
    edges = dilate(depth_discontinuities(inv, p.discontinuity_ratio, p.discontinuity_min_jump), p.edge_width_px)
    mask[edges] = p.edge_mask_value
    mask[~valid] = p.hole_mask_value
    return inv, mask


class SensorPredictor(Predictor):
    """Keyframe prior from the sequence's depth sensor, holes filled, inlier probability lowered at holes and edges."""

    needs_ground_truth = False

    def __init__(self, params: SensorPredictorParams | dict | None = None):
        self.params = params if isinstance(params, SensorPredictorParams) else SensorPredictorParams(**(params or {}))
        self.name = "sensor"

    def check(self, sequence: Sequence) -> None:
        """DataError unless the sequence has a depth sensor (depth images)."""
        if not sequence.has_depth:
            raise DataError(sequence.root, f"the sensor predictor needs depth images; sequence {sequence.name!r} "
                                           f"({sequence.kind}) has none")

    def predict_frame(self, sequence: Sequence, index: int) -> FramePrediction:
        """Hole-filled sensor inverse depth and its inlier probability for keyframe ``index``."""
        frame = sequence[index]
        if frame.depth is None:
            raise DataError(frame.path or sequence.root, "the sensor predictor needs depth for this frame; it has none")
        if not (np.isfinite(frame.depth) & (frame.depth > 0)).any():
            warnings.warn(f"{frame.path}: depth image has no valid pixel; using {self.params.empty_depth_m} m "
                          f"with inlier probability {self.params.hole_mask_value}", UserWarning, stacklevel=2)
        inv, mask = sensor_prior(frame.depth, self.params)
        return FramePrediction(inv, mask, None)
