"""The one place a predictor spec string (``--predictor``) becomes a Predictor, with the parameters the
configuration gives it; ``track``, ``predict`` and every sweep build their predictors here."""

from __future__ import annotations

import dataclasses

from ..configio import from_dict
from ..datasets.base import Sequence
from ..errors import ConfigError
from ..validation import Choice
from .base import Predictor
from .constant import ConstantDepthPredictor, parse_depth
from .files import FilesPredictor
from .multiview import MultiViewParams, MultiViewPredictor
from .network import NetworkPredictor, NetworkPredictorParams
from .sensor import SensorPredictor
from .simulated import SimulatedPredictor

__all__ = ["PREDICTOR_SPECS", "PredictorKind", "make_predictor", "predictor_params"]


class PredictorKind(Choice):
    """The part of a predictor spec before the colon."""

    SIMULATED = "simulated"
    FILES = "files"
    SENSOR = "sensor"
    NETWORK = "network"
    CONSTANT = "constant"
    MULTIVIEW = "multiview"


#: What follows the colon for the kinds that take an argument (the others are the kind alone).
_ARGUMENT = {PredictorKind.FILES: "DIR", PredictorKind.NETWORK: "CKPT", PredictorKind.CONSTANT: "METRES",
             PredictorKind.MULTIVIEW: "PREDICTOR"}
#: The spec forms, as messages list them: simulated, files:DIR, sensor, network:CKPT, constant:METRES,
#: multiview:PREDICTOR.
PREDICTOR_SPECS = tuple(f"{k}:{_ARGUMENT[k]}" if k in _ARGUMENT else k.value for k in PredictorKind)


def _parse(spec: str) -> tuple[PredictorKind, str]:
    """(kind, argument) of a spec string; ConfigError naming it and the valid specs otherwise."""
    if not isinstance(spec, str) or not spec.strip():
        raise ConfigError(f"empty predictor spec (use one of: {', '.join(PREDICTOR_SPECS)})")
    kind, _, arg = spec.strip().partition(":")
    if kind in PredictorKind.values() and (kind in _ARGUMENT or not arg):  # an empty DIR / CKPT is named later
        return PredictorKind(kind), arg
    raise ConfigError(f"unknown predictor {spec!r} (valid: {', '.join(PREDICTOR_SPECS)})")


def predictor_params(spec: str, config, device: str | None = None, network: dict | None = None):
    """The parameters the predictor of ``spec`` takes from ``config`` (a ``PredictorConfig``): the error levels of
    simulated / sensor, the network options of network:CKPT (with the fields in ``network`` replaced, and running
    on ``device`` where they name no device), for multiview:PREDICTOR {"multiview": its options, "inner": the inner
    predictor's, "device": ``device``, where its plane sweep runs}, else None. ConfigError on a bad spec."""
    kind, arg = _parse(spec)
    if kind == PredictorKind.MULTIVIEW:
        return {"multiview": config.multiview, "inner": predictor_params(_inner(arg), config, device, network),
                "device": None if device is None else str(device)}
    if kind == PredictorKind.SIMULATED:
        return config.simulated
    if kind == PredictorKind.SENSOR:
        return config.sensor
    if kind == PredictorKind.NETWORK:
        params = dataclasses.replace(config.network, **(network or {}))
        if device is not None and params.device is None:
            params = dataclasses.replace(params, device=str(device))
        return params
    return None


def _network(arg: str, params: NetworkPredictorParams) -> NetworkPredictor:
    """network:CKPT, where CKPT may name a shipped network (``models.registry``) instead of a file."""
    from ..models.registry import is_model_name, resolve_shipped

    if not is_model_name(arg):
        return NetworkPredictor(arg, params)
    predictor = NetworkPredictor(resolve_shipped(arg), params)
    predictor.name = f"network:{arg}"
    return predictor


def _inner(arg: str) -> str:
    """The inner spec of multiview:PREDICTOR (ConfigError when empty or itself multiview)."""
    arg = arg.strip()
    if not arg:
        raise ConfigError("predictor spec 'multiview:' needs the predictor it completes: multiview:PREDICTOR, "
                          "e.g. multiview:network:kitti-small")
    if _parse(arg)[0] == PredictorKind.MULTIVIEW:
        raise ConfigError(f"predictor spec 'multiview:{arg}': the inner predictor cannot be multiview itself")
    return arg


def make_predictor(spec: str, sequence: Sequence | None = None, params=None) -> Predictor:
    """The predictor a spec string names; with ``sequence`` it is checked against it up front (DataError early).

    ``params``: SimulatedPredictorParams / SensorPredictorParams / NetworkPredictorParams or a dict of their
    fields (``predictor_params`` gives the configuration's); for files:DIR a dict of FilesPredictor options
    (``mask_from_conf``); for multiview:PREDICTOR a dict {"multiview": MultiViewParams or a dict of its fields,
    "inner": the inner predictor's params, "device": where the plane sweep runs (cpu, cuda, cuda:N; None: cpu)}.
    """
    kind, arg = _parse(spec)
    if kind == PredictorKind.SIMULATED:
        predictor: Predictor = SimulatedPredictor(params)
    elif kind == PredictorKind.SENSOR:
        predictor = SensorPredictor(params)
    elif kind == PredictorKind.FILES:
        if not arg:
            raise ConfigError("predictor spec 'files:' needs a folder: files:DIR")
        opts = dict(params or {})
        unknown = sorted(set(opts) - {"mask_from_conf"})
        if unknown:
            raise ConfigError(f"unknown files predictor option(s): {', '.join(unknown)} (allowed: mask_from_conf)")
        predictor = FilesPredictor(arg, **opts)
    elif kind == PredictorKind.CONSTANT:
        predictor = ConstantDepthPredictor(parse_depth(arg.strip()))
    elif kind == PredictorKind.MULTIVIEW:
        inner_spec, opts = _inner(arg), dict(params or {})
        unknown = sorted(set(opts) - {"multiview", "inner", "device"})
        if unknown:
            raise ConfigError(f"unknown multiview predictor option(s): {', '.join(unknown)} (allowed: multiview, "
                              "inner, device)")
        mv = opts.get("multiview") or MultiViewParams()
        if isinstance(mv, dict):
            mv = from_dict(MultiViewParams, mv, source="multiview predictor options", prefix="multiview.")
        predictor = MultiViewPredictor(make_predictor(inner_spec, None, params=opts.get("inner")), mv,
                                       opts.get("device"))
    else:  # NetworkPredictor rejects an empty path itself
        predictor = _network(arg.strip(), NetworkPredictorParams.from_any(params))
    if sequence is not None:
        predictor.check(sequence)
    return predictor
