"""Keyframe predictors: inverse depth, outlier mask (expected inlier probability) and class probabilities.

``make_predictor(spec)`` builds one from a spec string:

- ``simulated`` — CNN-like predictions from a synthetic sequence's ground truth (``SimulatedPredictorParams``);
- ``files:DIR`` — precomputed per-frame files in ``DIR/<sequence>/`` (``files`` module doc for the layout);
- ``sensor`` — the dataset's depth sensor (ScanNet, TUM), holes filled;
- ``network:CKPT`` — reserved: the network predictor arrives with the CNN issue.
"""

from __future__ import annotations

from ..datasets.base import Sequence
from ..errors import ConfigError
from .base import FramePrediction, Prediction, Predictor, stack_predictions
from .files import FilesPredictor
from .overrides import AllOnesMask
from .sensor import SensorPredictor, SensorPredictorParams
from .simulated import SimulatedPredictor, SimulatedPredictorParams

__all__ = [
    "PREDICTOR_SPECS",
    "AllOnesMask",
    "FilesPredictor",
    "FramePrediction",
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

    ``params``: SimulatedPredictorParams / SensorPredictorParams or a dict of their fields; for files:DIR a dict
    of FilesPredictor options (``mask_from_conf``).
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
    elif kind == "network":
        raise ConfigError(f"predictor {spec!r}: not implemented yet: network predictor arrives with the CNN issue "
                          f"(use simulated, files:DIR or sensor for now)")
    else:
        raise ConfigError(f"unknown predictor {spec!r} (valid: {', '.join(PREDICTOR_SPECS)})")
    if sequence is not None:
        predictor.check(sequence)
    return predictor
