"""Checkpoints of the tool's networks: one ``torch.save`` file per epoch, self-describing, loaded without pickle.

A checkpoint is a dict of tensors, numbers, strings, lists and dicts (``torch.load(weights_only=True)`` reads it):

- ``format`` = ``CHECKPOINT_FORMAT``, ``version`` = ``CHECKPOINT_VERSION``;
- ``model``: ``"depth"`` (DispNet with ``disp`` + ``mask`` heads, trained self-supervised, with its PoseNet) or
  ``"semantic"`` (DispNet with a ``logits`` head, trained supervised);
- ``architecture``: ``DispNet.config``; ``state_dict``: its weights;
- ``pose_architecture`` / ``pose_state_dict``: the PoseNet's (depth checkpoints only; the front-end never uses it);
- ``resolution``: [H, W], the working resolution the network was trained at (the predictor refuses another);
- ``class_names``: the label set of a semantic network (None for depth);
- ``epoch`` (epochs completed), ``step`` (optimiser steps), ``optimizer`` (its state, for ``--resume``);
- ``training``: the training parameters; ``data``: where the windows came from; ``frontend_eval_version``.
"""

from __future__ import annotations

import pickle
import re
import zipfile
from pathlib import Path
from typing import Any

import torch

from ..atomic import atomic_write
from ..errors import DataError, describe
from .dispnet import DispNet
from .espdepth import ESPDepthNet
from .posenet import PoseNet

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "MODELS",
    "build_network",
    "build_posenet",
    "file_format",
    "load_checkpoint",
    "network_from_config",
    "resolve_checkpoint",
    "save_checkpoint",
]

CHECKPOINT_FORMAT = "frontend-eval/checkpoint"
CHECKPOINT_VERSION = 1
MODELS = ("depth", "semantic")
LAST = "last.pt"
REQUIRED = ("model", "architecture", "state_dict", "resolution", "epoch", "step")


def resolve_checkpoint(path: str | Path) -> Path:
    """The checkpoint file ``path`` names: the file itself, or ``last.pt`` inside a training output folder."""
    p = Path(path)
    if p.is_dir():
        if not (p / LAST).is_file():
            raise DataError(p, f"no {LAST} in this folder: not a `frontend-eval train` output folder")
        return p / LAST
    if not p.is_file():
        raise DataError(p, "checkpoint file does not exist (a network needs a checkpoint file, a `frontend-eval "
                           "train` output folder or a TorchScript module)")
    return p


#: What a zip archive starts with (torch.save since PyTorch 1.6, and torch.jit.save).
ZIP_MAGIC = b"PK\x03\x04"
#: What a legacy torch.save file (``_use_new_zipfile_serialization=False``) starts with: torch's magic number
#: pickled with protocol 2..5 (torch.save's default is 2).
LEGACY_MAGICS = tuple(pickle.dumps(torch.serialization.MAGIC_NUMBER, protocol=p) for p in range(2, 6))
#: Formats the network loaders know.
FORMATS = ("torchscript", "torch_zip", "torch_legacy")


def file_format(path: str | Path) -> str:
    """'torchscript', 'torch_zip' (torch.save) or 'torch_legacy' (torch.save, pre-1.6 format), told by the file's
    magic bytes and, for a zip archive, its entries; DataError naming the file when it is none of them."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(max(len(m) for m in LEGACY_MAGICS))
    except OSError as exc:
        raise DataError(path, f"cannot read ({describe(exc)})") from None
    if any(head.startswith(m) for m in LEGACY_MAGICS):
        return "torch_legacy"
    if head.startswith(ZIP_MAGIC):
        try:
            with zipfile.ZipFile(path) as z:
                names = z.namelist()
        except (zipfile.BadZipFile, OSError) as exc:
            raise DataError(path, f"not a checkpoint or TorchScript file: a damaged zip archive ({describe(exc)})") \
                from None
        if any(n.endswith("/constants.pkl") for n in names) and any("/code/" in n for n in names):
            return "torchscript"
        if any(n.endswith("/data.pkl") or n == "data.pkl" for n in names):
            return "torch_zip"
        raise DataError(path, "not a checkpoint or TorchScript file: a zip archive without torch's data.pkl "
                              f"({len(names)} entries, e.g. {names[0] if names else 'none'})")
    shown = head[:8]
    raise DataError(path, f"not a checkpoint or TorchScript file (cannot read as a checkpoint: it begins {shown!r}, "
                          "neither the zip archive torch.save and torch.jit.save write nor a legacy torch.save pickle)")


def load_failure_reason(exc: BaseException) -> str:
    """Why torch.load (weights-only) refused a file, in our words: never torch's advice to load it unsafely."""
    text = str(exc)
    if "weights_only" not in text and "WeightsUnpickler" not in text:
        return f"cannot read as a checkpoint ({describe(exc)})"
    m = re.search(r"Unsupported global: GLOBAL ([\w.]+)", text)
    if m:
        return (f"holds pickled objects other than tensors, numbers, strings, lists and dicts ({m.group(1)}): "
                "only weights-only checkpoints are loaded (as `frontend-eval train` writes them)")
    m = re.search(r"WeightsUnpickler error:\s*(.*?)\s*(?:Check the documentation|$)", text, re.S)
    detail = " ".join(m.group(1).split()) if m and m.group(1).strip() else "unreadable pickle"
    return (f"cannot read as a weights-only checkpoint ({detail}): the pickle inside is damaged or is not one; "
            "only weights-only checkpoints are loaded")


def save_checkpoint(path: str | Path, content: dict[str, Any]) -> Path:
    """Write ``content`` (with format and version added) through a temporary file and a rename: -> the path."""
    data = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, **content}
    return atomic_write(path, lambda f: torch.save(data, f))


def load_checkpoint(path: str | Path, model: str | None = None) -> dict[str, Any]:
    """Read and validate a checkpoint (DataError naming the file when it is not one of ours, or not ``model``)."""
    path = resolve_checkpoint(path)
    if file_format(path) == "torchscript":
        raise DataError(path, "this is a TorchScript module, not a frontend-eval training checkpoint")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises many types for a bad file
        raise DataError(path, load_failure_reason(exc)) from None
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise DataError(path, f"not a frontend-eval checkpoint (no format={CHECKPOINT_FORMAT!r} entry); "
                              "a TorchScript module must be saved with torch.jit.save")
    if data.get("version") != CHECKPOINT_VERSION:
        raise DataError(path, f"checkpoint version {data.get('version')!r}; this frontend-eval reads version "
                              f"{CHECKPOINT_VERSION}")
    missing = [k for k in REQUIRED if k not in data]
    if missing:
        raise DataError(path, f"checkpoint lacks {', '.join(missing)}")
    if data["model"] not in MODELS:
        raise DataError(path, f"unknown model kind {data['model']!r} (expected one of {', '.join(MODELS)})")
    if model is not None and data["model"] != model:
        raise DataError(path, f"a {data['model']} checkpoint, but a {model} network is needed here")
    res = data["resolution"]
    if not (isinstance(res, (list, tuple)) and len(res) == 2 and all(isinstance(v, int) and v > 0 for v in res)):
        raise DataError(path, f"bad resolution entry {res!r} (expected [H, W])")
    data["path"] = str(path)
    return data


def _load_state(net: torch.nn.Module, state: dict, path: str, what: str) -> None:
    """load_state_dict with a DataError listing missing / unexpected / mis-shaped weights."""
    own = net.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    shapes = [k for k in own if k in state and tuple(state[k].shape) != tuple(own[k].shape)]
    if missing or unexpected or shapes:
        parts = []
        if missing:
            parts.append(f"missing {len(missing)} (e.g. {missing[0]})")
        if unexpected:
            parts.append(f"unexpected {len(unexpected)} (e.g. {unexpected[0]})")
        if shapes:
            k = shapes[0]
            parts.append(f"{len(shapes)} of another shape (e.g. {k}: {tuple(state[k].shape)} vs {tuple(own[k].shape)})")
        raise DataError(path, f"{what} weights do not fit the architecture recorded in the checkpoint: "
                        + "; ".join(parts))
    net.load_state_dict(state)


def network_from_config(architecture: dict[str, Any]) -> DispNet | ESPDepthNet:
    """A freshly initialised network of the checkpoint's ``architecture``: ESPDepthNet when it names the ESPNet
    ``backbone``, DispNet otherwise (TypeError / ValueError when the entry is bad)."""
    arch = dict(architecture)
    if arch.get("backbone") is not None:
        return ESPDepthNet.from_config(arch)
    return DispNet.from_config(arch)


def build_network(data: dict[str, Any]) -> DispNet | ESPDepthNet:
    """The checkpoint's network (DispNet, or the ESPNet-encoder depth network) with its weights, in eval mode
    (DataError when they do not fit)."""
    path = data.get("path", "checkpoint")
    try:
        net = network_from_config(data["architecture"])
    except (TypeError, ValueError) as exc:
        raise DataError(path, f"bad architecture entry: {exc}") from None
    heads = set(net.heads)
    need = {"depth": {"disp", "mask"}, "semantic": {"logits"}}[data["model"]]
    if not need <= heads:
        raise DataError(path, f"a {data['model']} checkpoint needs heads {sorted(need)}, this one has {sorted(heads)}")
    first = data["state_dict"].get("conv1.0.weight")
    if first is not None and first.dim() == 4 and first.shape[1] != 3:
        raise DataError(path, f"the network takes {first.shape[1]} input channels, but frames reach it as 3 (RGB; "
                              "gray frames as 3 equal channels): use a network trained on 3-channel images")
    _load_state(net, data["state_dict"], path, type(net).__name__)
    return net.eval()


def build_posenet(data: dict[str, Any]) -> PoseNet:
    """The checkpoint's PoseNet with its weights (depth checkpoints only)."""
    path = data.get("path", "checkpoint")
    if "pose_architecture" not in data or "pose_state_dict" not in data:
        raise DataError(path, "checkpoint has no pose network")
    try:
        net = PoseNet.from_config(dict(data["pose_architecture"]))
    except (TypeError, ValueError) as exc:
        raise DataError(path, f"bad pose_architecture entry: {exc}") from None
    _load_state(net, data["pose_state_dict"], path, "PoseNet")
    return net
