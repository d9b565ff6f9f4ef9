"""Keyframe predictors: inverse depth, outlier mask (expected inlier probability) and class probabilities.

``make_predictor(spec)`` (``factory``) builds one from a spec string, with the configuration's parameters from
``predictor_params(spec, config)``:

- ``simulated`` — CNN-like predictions from a synthetic sequence's ground truth (``SimulatedPredictorParams``);
- ``files:DIR`` — precomputed per-frame files in ``DIR/<sequence>/`` (``files`` module doc for the layout);
- ``sensor`` — the dataset's depth sensor (ScanNet, TUM), holes filled;
- ``network:CKPT`` — a trained depth network (a ``frontend-eval train`` checkpoint or folder, or a TorchScript
  module) and optionally a semantic one (``NetworkPredictorParams``; ``network`` module doc for the contract);
- ``constant:METRES`` — every pixel at one depth, the floor a learned prior must beat;
- ``multiview:PREDICTOR`` — PREDICTOR's prediction with the keyframe's plane sweep over its neighbours (ORB poses)
  put in where the sweep is confident, and a per-pixel prior width (``MultiViewParams``; ``multiview`` module doc).
"""

from __future__ import annotations

from .base import FramePrediction, InvalidPrediction, Prediction, Predictor, stack_predictions
from .constant import ConstantDepthPredictor
from .factory import PREDICTOR_SPECS, PredictorKind, make_predictor, predictor_params
from .files import FilesPredictor
from .multiview import MultiViewParams, MultiViewPredictor
from .network import NetworkPredictor, NetworkPredictorParams
from .overrides import AllOnesMask
from .sensor import SensorPredictor, SensorPredictorParams
from .simulated import SimulatedPredictor, SimulatedPredictorParams

__all__ = [
    "PREDICTOR_SPECS",
    "AllOnesMask",
    "ConstantDepthPredictor",
    "FilesPredictor",
    "FramePrediction",
    "MultiViewParams",
    "MultiViewPredictor",
    "InvalidPrediction",
    "NetworkPredictor",
    "NetworkPredictorParams",
    "Prediction",
    "Predictor",
    "PredictorKind",
    "SensorPredictor",
    "SensorPredictorParams",
    "SimulatedPredictor",
    "SimulatedPredictorParams",
    "make_predictor",
    "predictor_params",
    "stack_predictions",
]
