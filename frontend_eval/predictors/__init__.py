"""Keyframe predictors: inverse depth, outlier mask (expected inlier probability) and class probabilities.

``make_predictor(spec)`` builds one from a spec string:

- ``simulated`` — CNN-like predictions from a synthetic sequence's ground truth (``SimulatedPredictorParams``);
- ``files:DIR`` — precomputed per-frame files in ``DIR/<sequence>/`` (``files`` module doc for the layout);
- ``sensor`` — the dataset's depth sensor (ScanNet, TUM), holes filled;
- ``network:CKPT`` — a trained depth network (a ``frontend-eval train`` checkpoint or folder, or a TorchScript
  module) and optionally a semantic one (``NetworkPredictorParams``; ``network`` module doc for the contract).
"""

from __future__ import annotations

from ..datasets.base import Sequence
from ..errors import ConfigError
from .base import FramePrediction, Prediction, Predictor, stack_predictions
from .files import FilesPredictor
from .network import NetworkPredictor, NetworkPredictorParams
from .overrides import AllOnesMask
from .sensor import SensorPredictor, SensorPredictorParams
from .simulated import SimulatedPredictor, SimulatedPredictorParams

__all__ = [
    "PREDICTOR_SPECS",
    "AllOnesMask",
    "FilesPredictor",
    "FramePrediction",
    "NetworkPredictor",
    "NetworkPredictorParams",
    "Prediction",
    "Predictor",
    "SensorPredictor",
    "SensorPredictorParams",
    "SimulatedPredictor",
    "SimulatedPredictorParams",
    "make_predictor",
    "stack_predictions",
]

PREDICTOR_SPECS = ("simulated", "files:DIR", "sensor", "network:CKPT")


def make_predictor(spec: str, sequence: Sequence | None = None, params=None) -> Predictor:
    """The predictor a spec string names; with ``sequence`` it is checked against it up front (DataError early).

    ``params``: SimulatedPredictorParams / SensorPredictorParams / NetworkPredictorParams or a dict of their
    fields; for files:DIR a dict of FilesPredictor options (``mask_from_conf``).
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ConfigError(f"empty predictor spec (use one of: {', '.join(PREDICTOR_SPECS)})")
    kind, _, arg = spec.strip().partition(":")
    if kind == "simulated" and not arg:
        predictor: Predictor = SimulatedPredictor(params)
    elif kind == "sensor" and not arg:
        predictor = SensorPredictor(params)
    elif kind == "files":
        if not arg:
            raise ConfigError("predictor spec 'files:' needs a folder: files:DIR")
        opts = dict(params or {})
        unknown = sorted(set(opts) - {"mask_from_conf"})
        if unknown:
            raise ConfigError(f"unknown files predictor option(s): {', '.join(unknown)} (allowed: mask_from_conf)")
        predictor = FilesPredictor(arg, **opts)
    elif kind == "network":  # NetworkPredictor rejects an empty path itself
        predictor = NetworkPredictor(arg.strip(), NetworkPredictorParams.from_any(params))
    else:
        raise ConfigError(f"unknown predictor {spec!r} (valid: {', '.join(PREDICTOR_SPECS)})")
    if sequence is not None:
        predictor.check(sequence)
    return predictor
