"""A constant-depth prior (``constant:METRES``): every pixel at the same depth, all ones as the outlier mask, no
class probabilities. The floor a learned prior must beat (issue 15: what is left of the front-end when the prior
knows nothing about the scene)."""

from __future__ import annotations

import math

import numpy as np

from ..datasets.base import Sequence
from ..errors import ConfigError
from .base import FramePrediction, Predictor

__all__ = ["ConstantDepthPredictor", "parse_depth"]


def parse_depth(arg: str) -> float:
    """The metres of ``constant:METRES``: a finite number > 0, else ConfigError naming the spec."""
    try:
        depth = float(arg)
    except ValueError:
        depth = math.nan
    if not (math.isfinite(depth) and depth > 0):
        raise ConfigError(f"predictor spec 'constant:{arg}': the depth must be a positive number of metres, "
                          f"e.g. constant:15")
    return depth


class ConstantDepthPredictor(Predictor):
    """Inverse depth 1 / depth_m everywhere, inlier probability 1."""

    needs_ground_truth = False

    def __init__(self, depth_m: float):
        if not (math.isfinite(depth_m) and depth_m > 0):
            raise ValueError(f"depth_m must be a positive number of metres, got {depth_m!r}")
        self.depth_m = float(depth_m)
        self.name = f"constant:{self.depth_m:g}"

    def predict_frame(self, sequence: Sequence, index: int) -> FramePrediction:
        shape = (int(sequence.height), int(sequence.width))
        return FramePrediction(np.full(shape, 1.0 / self.depth_m, dtype=np.float32), np.ones(shape, np.float32))
