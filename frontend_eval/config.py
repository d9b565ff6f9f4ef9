"""The tool's configuration: dataset, front-end (paper symbols), predictor error levels, evaluation protocol,
training of the CNNs.

``load_config(path)`` reads a YAML file over the defaults; an unknown key anywhere is rejected by its dotted name.
The presets (kitti, scannet, synthetic) live in this module (``PRESET_OVERRIDES``), so an installed package has them
wherever it is installed; the repository's ``configs/*.yaml`` are generated from the same table (with every key's
meaning and unit) by ``python -m frontend_eval.config``, and a test checks they agree.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from .configio import dump_yaml, from_dict, load_yaml
from .errors import ConfigError
from .frontend.params import FrontendParams
from .predictors.multiview import MultiViewParams
from .predictors.network import NetworkPredictorParams
from .predictors.sensor import SensorPredictorParams
from .predictors.simulated import SimulatedPredictorParams
from .training.params import TrainingParams

#: The repository's configs/ folder (the generated copies of the presets); absent in an installed package.
CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"
PRESETS = ("kitti", "scannet", "synthetic")


@dataclass(frozen=True)
class DatasetConfig:
    """How sequences are read."""

    kind: str | None = None  # kitti_odometry | kitti_raw | scannet | tum; None = detect from the folder
    height: int | None = None  # working image height, px (None = the kind's default: KITTI 128, ScanNet 240)
    width: int | None = None  # working image width, px (None = the kind's default: KITTI 416, ScanNet 320)


@dataclass(frozen=True)
class PredictorConfig:
    """Error levels of the predictors that have any, and the network and multiview predictors' options."""

    simulated: SimulatedPredictorParams = field(default_factory=SimulatedPredictorParams)
    sensor: SensorPredictorParams = field(default_factory=SensorPredictorParams)
    network: NetworkPredictorParams = field(default_factory=NetworkPredictorParams)
    multiview: MultiViewParams = field(default_factory=MultiViewParams)


@dataclass(frozen=True)
class EvaluationConfig:
    """The snippet protocol."""

    snippet_length: int = 5  # frames per snippet (KITTI odometry: 5, SfMLearner; ScanNet: 30), frames
    snippet_stride: int | None = None  # frames between snippet starts (None: 1 for L <= 5, else L, non-overlapping)
    batch_size: int = 16  # snippets run through the front-end in one batched call, count

    def __post_init__(self):
        if self.snippet_length < 2:
            raise ValueError(f"snippet_length must be >= 2, got {self.snippet_length}")
        if self.snippet_stride is not None and self.snippet_stride < 1:
            raise ValueError(f"snippet_stride must be >= 1, got {self.snippet_stride}")
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {self.batch_size}")


@dataclass(frozen=True)
class ExecutionConfig:
    """What each task of ``run --executor ray`` asks for (not part of a run's identity: see resolved_config).

    A run may be resumed under another executor, or with other values here: they change where units run, never
    their numbers."""

    cpus_per_task: int = 1  # CPUs a Ray task asks for, and its torch threads, count
    gpus_per_task: float = 1.0  # GPUs a Ray task asks for with --device cuda (a fraction shares one), count
    max_retries: int = 3  # times Ray runs a unit again whose worker process died, count
    connect_timeout_s: float = 30.0  # give up reaching a cluster's --address after this long, s

    def __post_init__(self):
        if self.cpus_per_task < 1:
            raise ValueError(f"cpus_per_task must be >= 1, got {self.cpus_per_task}")
        if self.gpus_per_task < 0:
            raise ValueError(f"gpus_per_task must be >= 0, got {self.gpus_per_task}")
        if self.max_retries < 0:
            raise ValueError(f"max_retries must be >= 0, got {self.max_retries}")
        if self.connect_timeout_s <= 0:
            raise ValueError(f"connect_timeout_s must be > 0, got {self.connect_timeout_s}")


@dataclass(frozen=True)
class Config:
    """Everything a run needs besides its command-line choices (data, setting, predictor, device)."""

    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    frontend: FrontendParams = field(default_factory=FrontendParams)
    predictor: PredictorConfig = field(default_factory=PredictorConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)
    training: TrainingParams = field(default_factory=TrainingParams)
    execution: ExecutionConfig = field(default_factory=ExecutionConfig)


def config_from_dict(data: dict, source: str = "config") -> Config:
    """A Config from a nested mapping over the defaults (unknown keys -> ConfigError by dotted name)."""
    return from_dict(Config, data, source=source)


def load_config(path: str | Path | None = None) -> Config:
    """Read a YAML config file, or a preset by name (kitti, scannet, synthetic: built in, no file needed; a file of
    that name in the working folder wins); None gives the defaults."""
    if path is None:
        return Config()
    p = Path(path)
    if not p.exists() and str(path) in PRESETS:
        return preset(str(path))
    return config_from_dict(load_yaml(p), source=str(p))


def preset_name_for(kind: str) -> str:
    """The preset of a dataset kind when the user gives no --config: scannet for ScanNet / TUM, kitti otherwise."""
    return "scannet" if kind in ("scannet", "tum") else "kitti"


def default_config_for(kind: str) -> Config:
    """The preset for a dataset kind when the user gives no --config (``preset_name_for``), never a silent default."""
    return preset(preset_name_for(kind))


def dump_config(cfg: Config) -> str:
    """The fully resolved configuration as YAML."""
    return dump_yaml(cfg)


# The presets in configs/*.yaml are these overrides of the defaults, written with every field's meaning and unit
# by ``python -m frontend_eval.config`` (a test checks the files and this table agree).
#: At 128x416 the alignment runs on 3 levels (down to 32x104), iterations coarse -> fine; the finest level gets 30:
#: where it restarts from the start pose (solver._checked_start) it has a longer way to go (results/real).
_STREET_PYRAMID = {"tracking": {"pyramid_levels": 3, "iterations": [20, 20, 30]}}
PRESET_OVERRIDES: dict[str, tuple[str, dict]] = {
    "kitti": (
        "KITTI odometry / KITTI raw: 128x416 like SfMLearner, 5-frame snippets (Zhou ATE), constant-motion guess, "
        "a 3-level pyramid (a fourth level, 16x52 pixels, has minima biased toward too little forward motion: "
        "results/real).",
        {"dataset": {"height": 128, "width": 416}, "evaluation": {"snippet_length": 5}, "frontend": _STREET_PYRAMID},
    ),
    "scannet": (
        "ScanNet / TUM RGB-D: 240x320, 30-frame non-overlapping snippets (aligned ATE, mIoU), no constant-motion "
        "guess; hand-held rotation: a fan of starts turned 4 and 8 degrees about each axis, and a 10x stronger "
        "affine regulariser so that a gain near zero cannot explain a wrong pose away, and a frame left with a mean "
        "|residual| above 0.05 counts as failed (results/real).",
        {
            "dataset": {"height": 240, "width": 320},
            "frontend": {"constant_motion": False, "posterior": {"inv_depth_range": 4.0},
                         "rotation_guesses_deg": [4.0, 8.0],
                         "tracking": {"w_affine": 1e-3, "max_photometric_error": 0.05}},
            "evaluation": {"snippet_length": 30, "batch_size": 8},
        },
    ),
    "synthetic": (
        "Synthetic street sequences from `frontend-eval synth` (KITTI layout): the KITTI preset.",
        {"dataset": {"height": 128, "width": 416}, "evaluation": {"snippet_length": 5}, "frontend": _STREET_PYRAMID},
    ),
}


def preset(name: str) -> Config:
    """The preset configuration ``name`` built from PRESET_OVERRIDES."""
    if name not in PRESET_OVERRIDES:
        raise ConfigError(f"unknown preset {name!r} (valid: {', '.join(PRESET_OVERRIDES)})")
    return config_from_dict(PRESET_OVERRIDES[name][1], source=f"preset {name}")


def preset_yaml(name: str) -> str:
    """The text of configs/<name>.yaml."""
    from .configio import annotated_yaml

    title = PRESET_OVERRIDES[name][0]
    head = (f"# {name}.yaml: {title}\n"
            "# Each key is named after the paper's symbol where there is one; the comment gives its meaning and unit.\n"
            "# Unknown keys are rejected by name. Regenerate with: python -m frontend_eval.config\n")
    return head + annotated_yaml(preset(name)) + "\n"


def write_presets(folder: str | Path = CONFIG_DIR) -> list[Path]:
    """Write every preset to ``folder``/<name>.yaml."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for name in PRESET_OVERRIDES:
        p = folder / f"{name}.yaml"
        p.write_text(preset_yaml(name))
        out.append(p)
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m frontend_eval.config [--print NAME | --out DIR]``: print one preset as annotated YAML (a start for
    your own config), or write them all (default: the repository's configs/ folder, in a checkout)."""
    import argparse
    import sys

    ap = argparse.ArgumentParser(prog="python -m frontend_eval.config", description=main.__doc__)
    ap.add_argument("--print", dest="name", choices=list(PRESET_OVERRIDES), help="print this preset's YAML")
    ap.add_argument("--out", default=None, help="folder to write every preset into")
    args = ap.parse_args(argv)
    if args.name:
        sys.stdout.write(preset_yaml(args.name))
        return 0
    out = Path(args.out) if args.out else CONFIG_DIR
    if args.out is None and not (CONFIG_DIR.parent / "pyproject.toml").is_file():
        ap.error("not in a repository checkout: give --out DIR, or --print NAME")
    for p in write_presets(out):
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
