"""Keyframe predictions from a trained network (``network:PATH``): inverse depth, outlier mask and, with a
semantic network, class probabilities (Zhang & Leonard 2021, §III-B, Alg. 1 line "Predict ... for I").

``PATH`` is either

- one of this tool's checkpoints (``frontend_eval.networks.checkpoint``): a ``.pt`` file, or a
  ``frontend-eval train`` output folder (its ``last.pt``), of model kind ``depth`` (DispNet with ``disp`` + ``mask``
  heads). The checkpoint's ``resolution`` [H, W] must equal the sequence's working resolution (set
  ``dataset.height`` / ``dataset.width`` in the config to it otherwise); or
- a TorchScript module file (``torch.jit.save``), under the contract below.

A semantic network is optional (``NetworkPredictorParams.semantic``): a ``semantic`` checkpoint (DispNet with a
``logits`` head, its ``class_names`` must be the sequence's label set), a TorchScript module returning logits, or
ESPNet (Mehta et al. 2018, p = 2, q = 8; ``networks.espnet``) with Cityscapes weights: ``espnet-cityscapes`` (the
weights shipped in the package, ``frontend_eval/models/espnet_cityscapes.pth``, MIT, ``LICENSE.espnet`` beside it) or
``espnet:PATH`` (an ESPNet state dict). ESPNet runs on the frame's own image file, read at its
recorded resolution and resized (area) to ``semantic_height`` x ``semantic_width`` (the working-resolution image
upsampled bilinearly where a frame has no image file) (near its training resolution); its logits are resized
(bilinear) back to the working resolution and the softmax is taken there. Its 20 classes are Cityscapes' 19 + "none":
on a sequence whose label set is Cityscapes' 19 the "none" channel is dropped (the softmax over the 19), on one without
a label set (KITTI odometry) all 20 probabilities are returned, and any other label set is a DataError.

With ``movable_inlier_prob`` = q set, the inlier probability is the mask combined with the semantics,
w' = w (1 - P_movable (1 - q)) (``semantic_prior``), P_movable the semantic network's probability of the
``movable_classes`` (for ESPNet: of its full 20-class softmax, "none" included).

TorchScript contract:

- loaded with ``torch.jit.load`` onto the predictor's device and put in eval mode;
- called, under no grad, with one float32 (B, 3, H, W) RGB tensor in [0, 1] at the sequence's working
  resolution (H, W), on the predictor's device;
- a depth module returns either a dict with the keys
  ``inv_depth`` (alias ``disp``): (B, 1, H, W) or (B, H, W), finite and > 0, inverse depth in 1/m;
  ``inlier_prob`` (alias ``mask``), optional: same shape, in [0, 1], the outlier mask (expected inlier
  probability); missing -> an all-ones mask, with a one-time warning;
  ``class_logits`` (alias ``logits``), optional: (B, C, H, W) class logits, turned into probabilities by a softmax
  over C;
  or a tuple / list ``(inv_depth, inlier_prob)`` or ``(inv_depth, inlier_prob, class_logits)`` of those shapes;
- a semantic module returns (B, C, H, W) class logits, as a tensor or as a dict
  ``{"class_logits": ...}`` (alias ``logits``); the semantic network's logits take precedence over a depth
  module's own ``class_logits``;
- C must equal the number of classes of the sequence's label set when it has one.

Any other output (another type, rank, batch size or image size, non-finite values, inverse depth <= 0, a mask
outside [0, 1], another class count) is a DataError naming the module file, the output key and the shape found vs
expected; a file that cannot be loaded is a DataError naming it. The file's format is told by its magic bytes before
anything is loaded (``networks.checkpoint.file_format``): anything but a torch.save / torch.jit.save file is refused
as "not a checkpoint or TorchScript file", and checkpoints are only ever loaded weights-only.

Frames are run through the network ``batch_size`` at a time (one batched forward). A frame's prediction does not
depend on its batch beyond floating-point rounding: CPU convolution kernels may accumulate in another order for
another batch size, so batched and single-frame predictions agree to ~1e-6, not necessarily bitwise. There is no
randomness at inference: the same frames on the same device and batch size give identical predictions.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ..datasets.base import Sequence
from ..errors import ConfigError, DataError, describe
from ..labels import CITYSCAPES19
from .base import FramePrediction, Prediction, Predictor
from .semantic_prior import (
    MOVABLE_CLASSES,
    check_movable_classes,
    movable_indices,
    movable_inlier_prior,
    movable_probability,
)

__all__ = ["NetworkPredictor", "NetworkPredictorParams", "load_torchscript"]

DEPTH_KEYS = (("inv_depth", "disp"), ("inlier_prob", "mask"), ("class_logits", "logits"))
#: ``semantic`` values naming ESPNet: the shipped Cityscapes weights, or an ESPNet state dict at PATH.
ESPNET_SHIPPED, ESPNET_PREFIX = "espnet-cityscapes", "espnet:"


def semantic_source(spec: str | Path) -> tuple[str, Path]:
    """What a ``semantic`` value names: ("espnet", weights) for espnet-cityscapes / espnet:PATH, else ("file", PATH)."""
    text = str(spec)
    if text == ESPNET_SHIPPED:
        from ..models import ESPNET_CITYSCAPES

        return "espnet", ESPNET_CITYSCAPES
    if text.startswith(ESPNET_PREFIX):
        rest = text[len(ESPNET_PREFIX):].strip()
        if not rest:
            raise ConfigError(f"network predictor semantic {text!r} needs a path: espnet:PATH (an ESPNet state dict), "
                              f"or {ESPNET_SHIPPED} for the weights shipped with the package")
        return "espnet", Path(rest)
    return "file", Path(text)


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


@dataclass(frozen=True)
class NetworkPredictorParams:
    """Options of the network predictor."""

    semantic: str | None = None  # semantic network: espnet-cityscapes (the shipped ESPNet), espnet:PATH, a semantic
    # checkpoint or a TorchScript module (None: no class probabilities)
    batch_size: int = 8  # frames per batched forward pass, count
    device: str | None = None  # cpu, cuda or cuda:N (None: the command's --device)
    semantic_height: int = 312  # ESPNet's input height (the colour image is resized to it, bilinear), px, multiple of 8
    semantic_width: int = 1024  # ESPNet's input width (its logits are resized back, bilinear), px, multiple of 8
    movable_inlier_prob: float | None = None  # q: inlier probability of a movable-class pixel, w' = w (1 - P_movable
    # (1 - q)), prob. (None: off, the mask alone; needs a semantic network)
    movable_classes: tuple[str, ...] = MOVABLE_CLASSES  # Cityscapes classes whose probabilities sum to P_movable, names

    def __post_init__(self):
        if not _is_int(self.batch_size) or self.batch_size < 1:
            raise ConfigError(f"network predictor batch_size must be a positive integer, got {self.batch_size!r}")
        if self.device is not None and (not isinstance(self.device, str) or not self.device):
            raise ConfigError(f"network predictor device must be a string (cpu, cuda, cuda:N), got {self.device!r}")
        if self.semantic is not None:
            if not isinstance(self.semantic, (str, Path)) or not str(self.semantic):
                raise ConfigError(f"network predictor semantic must be a path, {ESPNET_SHIPPED} or espnet:PATH, "
                                  f"got {self.semantic!r}")
            semantic_source(self.semantic)
        for name in ("semantic_height", "semantic_width"):
            v = getattr(self, name)
            if not _is_int(v) or v < 8 or v % 8:
                raise ConfigError(f"network predictor {name} must be a positive multiple of 8 (ESPNet's input), "
                                  f"got {v!r}")
        self._check_movable()

    def _check_movable(self) -> None:
        """movable_inlier_prob in [0, 1] (or None), movable_classes known Cityscapes names (stored as a tuple)."""
        q = self.movable_inlier_prob
        if q is not None:
            if isinstance(q, bool) or not isinstance(q, (int, float)) or not 0.0 <= float(q) <= 1.0:
                raise ConfigError(f"network predictor movable_inlier_prob must be a probability in [0, 1] or null "
                                  f"(off), got {q!r}")
            object.__setattr__(self, "movable_inlier_prob", float(q))
        object.__setattr__(self, "movable_classes", check_movable_classes(self.movable_classes))

    @classmethod
    def from_any(cls, params: Any) -> NetworkPredictorParams:
        """Parameters from None, an instance, another dataclass or a mapping; unknown keys raise ConfigError."""
        if params is None:
            return cls()
        if isinstance(params, cls):
            return params
        if dataclasses.is_dataclass(params) and not isinstance(params, type):
            params = {f.name: getattr(params, f.name) for f in fields(params)}
        if not isinstance(params, dict):
            raise ConfigError(f"network predictor parameters must be NetworkPredictorParams or a mapping, "
                              f"got {type(params).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(params) - known)
        if unknown:
            raise ConfigError(f"unknown network predictor parameter(s): {', '.join(map(str, unknown))} "
                              f"(allowed: {', '.join(sorted(known))})")
        d = dict(params)
        if d.get("semantic") is not None:
            d["semantic"] = str(d["semantic"])
        if isinstance(d.get("movable_classes"), list):
            d["movable_classes"] = tuple(d["movable_classes"])
        return cls(**d)

    def as_dict(self) -> dict:
        """The parameters as a plain dict."""
        return dataclasses.asdict(self)


def load_torchscript(path: Path, device: torch.device) -> torch.jit.ScriptModule:
    """torch.jit.load of ``path`` onto ``device`` in eval mode (DeprecationWarning silenced); DataError on failure."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # torch.jit is deprecated in favour of torch.export
            module = torch.jit.load(str(path), map_location=device)
    except Exception as exc:  # noqa: BLE001 - torch raises many types for a bad archive
        from ..networks.checkpoint import load_failure_reason

        reason = load_failure_reason(exc)
        if reason.startswith("cannot read as a checkpoint"):
            reason = f"cannot load as a TorchScript module ({describe(exc)})"
        raise DataError(path, reason) from None
    return module.eval()


class _Net:
    """One loaded network (checkpoint DispNet or TorchScript module) and what is known about it."""

    def __init__(self, path: Path, role: str, device: torch.device):
        from ..networks.checkpoint import (
            build_network,
            file_format,
            load_checkpoint,
            resolve_checkpoint,
        )

        self.path = resolve_checkpoint(path)
        self.role = role  # depth | semantic
        self.torchscript = file_format(self.path) == "torchscript"  # DataError first when it is neither format
        self.resolution: tuple[int, int] | None = None
        self.class_names: list[str] | None = None
        self.info: dict[str, Any] = {"path": str(self.path.resolve()), "format": "torchscript" if self.torchscript
                                     else "checkpoint"}
        if self.torchscript:
            self.module: torch.nn.Module = load_torchscript(self.path, device)
            return
        data = load_checkpoint(self.path, model=role)
        self.module = build_network(data).to(device).eval()
        self.resolution = (int(data["resolution"][0]), int(data["resolution"][1]))
        if role == "semantic":
            names = data.get("class_names")
            if not isinstance(names, (list, tuple)) or not names:
                raise DataError(self.path, f"a semantic checkpoint needs a class_names list, found {names!r}")
            self.class_names = [str(n) for n in names]
            c = self.module.heads.get("logits")
            if c != len(self.class_names):
                raise DataError(self.path, f"the logits head has {c} channels but class_names lists "
                                           f"{len(self.class_names)} classes")
        self.info.update({"model": data["model"], "resolution": list(self.resolution), "epoch": data.get("epoch"),
                          "step": data.get("step"), "architecture": dict(data["architecture"])})
        if self.class_names is not None:
            self.info["class_names"] = list(self.class_names)

    def check(self, sequence: Sequence) -> None:
        """DataError when a checkpoint's resolution or label set is not the sequence's."""
        hw = (int(sequence.height), int(sequence.width))
        if self.resolution is not None and self.resolution != hw:
            rh, rw = self.resolution
            raise DataError(self.path, f"{self.role} network trained at {rh}x{rw} (HxW), but sequence "
                                       f"{sequence.name!r} is read at the working resolution {hw[0]}x{hw[1]}: "
                                       f"set dataset.height: {rh} and dataset.width: {rw} in the config")
        if self.class_names is not None and sequence.class_names:
            seq_names = [str(n) for n in sequence.class_names]
            if self.class_names != seq_names:
                if len(self.class_names) != len(seq_names):
                    what = f"{len(self.class_names)} classes, the sequence's label set has {len(seq_names)}"
                else:
                    k = next(i for i, (a, b) in enumerate(zip(self.class_names, seq_names)) if a != b)
                    what = (f"another label set than the sequence's (class {k} is {self.class_names[k]!r} here, "
                            f"{seq_names[k]!r} in the sequence)")
                raise DataError(self.path, f"semantic network predicts {what}")

    def __call__(self, x: Tensor) -> Any:
        """The module's raw output on ``x``; DataError naming the file when the forward pass itself fails."""
        try:
            return self.module(x)
        except (RuntimeError, ValueError, TypeError, IndexError) as exc:
            raise DataError(self.path, f"{self.role} network failed on a {tuple(x.shape)} float32 input "
                                       f"({describe(exc)})") from None


def espnet_output_names(sequence: Sequence, path: Path) -> list[str]:
    """The classes of ESPNet's class probabilities on ``sequence``: Cityscapes' 19 when that is its label set, the 20
    (19 + "none") when it has none; DataError naming the semantic network and the mismatch for any other label set."""
    from ..networks.espnet import CITYSCAPES_CLASSES

    if not sequence.class_names:
        return list(CITYSCAPES_CLASSES)
    seq_names = [str(n) for n in sequence.class_names]
    if seq_names == CITYSCAPES19:
        return list(CITYSCAPES19)
    if len(seq_names) != len(CITYSCAPES19):
        what = f"the sequence's label set has {len(seq_names)} classes ({', '.join(seq_names[:3])}, ...)"
    else:
        k = next(i for i, (a, b) in enumerate(zip(CITYSCAPES19, seq_names)) if a != b)
        what = f"another label set than the sequence's (class {k} is {CITYSCAPES19[k]!r} here, {seq_names[k]!r} there)"
    raise DataError(path, f"semantic network ESPNet (Cityscapes) predicts the 19 Cityscapes classes + 'none', "
                          f"{what}: sequence {sequence.name!r} needs a semantic network for its own label set")


class _ESPNet:
    """ESPNet with Cityscapes weights as the semantic network: run on the colour image at its own input resolution."""

    role = "semantic"
    torchscript = False
    resolution = None  # any working resolution: the input is resized to ``size``

    def __init__(self, path: Path, shipped: bool, size: tuple[int, int], device: torch.device):
        from ..networks.espnet import CITYSCAPES_CLASSES, ESPNET_CITYSCAPES_SHA256, load_espnet_cityscapes

        self.path = Path(path)
        self.size = (int(size[0]), int(size[1]))
        self.module = load_espnet_cityscapes(self.path).to(device).eval()  # DataError: missing / not ESPNet
        from ..models.registry import sha256_of

        digest = sha256_of(self.path)
        if shipped and digest != ESPNET_CITYSCAPES_SHA256:
            raise DataError(self.path, f"the ESPNet Cityscapes weights shipped with the package have sha256 {digest}, "
                                       f"expected {ESPNET_CITYSCAPES_SHA256}: the installation is damaged (reinstall)")
        self.class_names = list(CITYSCAPES_CLASSES)  # the network's 20 channels
        self.info: dict[str, Any] = {
            "path": str(self.path.resolve()), "format": "espnet",
            "model": ESPNET_SHIPPED if shipped else "espnet", "architecture": {"p": 2, "q": 8},
            "sha256": digest, "class_names": list(CITYSCAPES_CLASSES), "input_resolution": list(self.size)}

    def check(self, sequence: Sequence) -> None:
        """DataError unless the sequence's label set is Cityscapes' 19 or none."""
        espnet_output_names(sequence, self.path)

    def native_input(self, paths: list[Path | None], like: Tensor) -> Tensor | None:
        """The frames' own image files read at their recorded resolution and resized (area) to ``size``, as a
        (B, 3, h, w) RGB batch in [0, 1] on ``like``'s device; None when a frame has no readable image file (then the
        working-resolution image is upsampled instead). Upsampling the 128x416 working image blurs what ESPNet sees
        (road found on 0.58 of a bottom patch instead of 0.85 on a KITTI city frame)."""
        import cv2

        out = []
        for p in paths:
            if p is None or Path(p).suffix.lower() not in (".png", ".jpg", ".jpeg"):
                return None
            img = cv2.imread(str(p), cv2.IMREAD_COLOR)
            if img is None:
                return None
            img = cv2.resize(img, (self.size[1], self.size[0]), interpolation=cv2.INTER_AREA)
            out.append(img[:, :, ::-1].transpose(2, 0, 1).astype(np.float32) / 255.0)
        return torch.from_numpy(np.ascontiguousarray(np.stack(out))).to(like.device)

    def __call__(self, x: Tensor, native: Tensor | None = None) -> Tensor:
        """(B, C, H, W) logits on (B, 3, H, W) RGB in [0, 1]: ``native`` (the frames at ``size``, see
        ``native_input``) or x resized to ``size``, normalised, run, resized back to x's size."""
        import torch.nn.functional as F

        from ..networks.espnet import espnet_normalise

        h, w = int(x.shape[2]), int(x.shape[3])
        try:
            y = native if native is not None else F.interpolate(x, size=self.size, mode="bilinear",
                                                                 align_corners=False)
            logits = self.module(espnet_normalise(y))
            return F.interpolate(logits, size=(h, w), mode="bilinear", align_corners=False)
        except (RuntimeError, ValueError) as exc:
            raise DataError(self.path, f"semantic network ESPNet failed on a {tuple(x.shape)} float32 input resized "
                                       f"to {self.size[0]}x{self.size[1]} ({describe(exc)})") from None


def _load_semantic(params: NetworkPredictorParams, device: torch.device) -> _Net | _ESPNet | None:
    """The semantic network ``params.semantic`` names (None: none)."""
    if params.semantic is None:
        return None
    kind, path = semantic_source(params.semantic)
    if kind == "espnet":
        return _ESPNet(path, str(params.semantic) == ESPNET_SHIPPED, (params.semantic_height, params.semantic_width),
                       device)
    return _Net(path, "semantic", device)


def _pick(out: dict, keys: tuple[str, str]) -> tuple[str | None, Any]:
    """(key, value) of the first of ``keys`` present in ``out``, else (None, None)."""
    for k in keys:
        if k in out:
            return k, out[k]
    return None, None


class NetworkPredictor(Predictor):
    """Inverse depth, outlier mask (and class probabilities) from a depth network and an optional semantic network."""

    needs_ground_truth = False

    def __init__(self, path: str | Path, params: NetworkPredictorParams | dict | None = None):
        from ..runtime import resolve_device

        if path is None or not str(path).strip():
            raise ConfigError("predictor spec 'network:' needs a checkpoint: network:CKPT "
                              "(a .pt checkpoint, a `frontend-eval train` folder or a TorchScript module)")
        self.params = NetworkPredictorParams.from_any(params)
        self.device = resolve_device(self.params.device or "cpu")
        self.batch_size = int(self.params.batch_size)
        self.path = Path(path)
        self.name = f"network:{path}"
        self.movable_q = self.params.movable_inlier_prob
        if self.movable_q is not None and self.params.semantic is None:
            raise ConfigError(f"network predictor movable_inlier_prob ({self.movable_q}) needs a semantic network: set "
                              f"semantic to {ESPNET_SHIPPED}, espnet:PATH or a semantic checkpoint / TorchScript "
                              f"module (or movable_inlier_prob: null)")
        self.depth = _Net(self.path, "depth", self.device)
        self.semantic = _load_semantic(self.params, self.device)
        if self.movable_q is not None and self.semantic is not None and self.semantic.class_names is not None:
            self._movable_indices(self.semantic.class_names)  # a checkpoint's classes are known now: fail early
        self._warned: set[str] = set()

    def _warn_once(self, key: str, message: str) -> None:
        """warnings.warn ``message`` the first time ``key`` comes up for this predictor."""
        if key not in self._warned:
            self._warned.add(key)
            warnings.warn(message, UserWarning, stacklevel=4)

    def provenance(self) -> dict[str, Any]:
        """What produced the predictions: spec, network files (resolved) and their recorded training metadata."""
        movable = None if self.movable_q is None else {"inlier_prob": self.movable_q,
                                                       "classes": list(self.params.movable_classes)}
        return {"predictor": self.name, "depth": dict(self.depth.info),
                "semantic": None if self.semantic is None else dict(self.semantic.info),
                "movable_prior": movable, "batch_size": self.batch_size, "device": str(self.device)}

    def check(self, sequence: Sequence) -> None:
        """Resolution and label set fit the sequence, and frame 0 runs through with valid outputs (DataError)."""
        self.depth.check(sequence)
        if self.semantic is not None:
            self.semantic.check(sequence)
        if len(sequence):
            self.predict(sequence, [0])

    def predict_frame(self, sequence: Sequence, index: int) -> FramePrediction:
        """Prediction for the one keyframe ``sequence[index]`` (a batch of one)."""
        p = self.predict(sequence, [int(index)])
        return FramePrediction(p.inv_depth[0].numpy(), p.inlier_prob[0].numpy(),
                               None if p.class_probs is None else p.class_probs[0].numpy())

    def predict(self, sequence: Sequence, indices: list[int]) -> Prediction:
        """Batched prediction of keyframes ``indices``: ``batch_size`` frames per forward pass, CPU float32 tensors."""
        indices = [int(i) for i in indices]
        if not indices:
            raise ValueError("no frames to predict (indices is empty)")
        inv, mask, probs = [], [], []
        for s in range(0, len(indices), self.batch_size):
            a, b, c = self._run(sequence, indices[s : s + self.batch_size])
            inv.append(a)
            mask.append(b)
            probs.append(c)
        class_probs = None if any(c is None for c in probs) else torch.cat(probs)
        return Prediction(torch.cat(inv), torch.cat(mask), class_probs)

    # -- one batch ----------------------------------------------------------------------------------------------
    def _run(self, sequence: Sequence, indices: list[int]) -> tuple[Tensor, Tensor, Tensor | None]:
        """One batched forward: (inv_depth (B,H,W), inlier_prob (B,H,W), class_probs (B,C,H,W) or None) on CPU."""
        hw = (int(sequence.height), int(sequence.width))
        colors, paths = [], []
        for i in indices:
            frame = sequence[i]
            c = np.asarray(frame.color, dtype=np.float32)
            if c.shape != (*hw, 3):
                raise DataError(getattr(frame, "path", None) or sequence.root,
                                f"frame {i} has colour shape {c.shape}, expected ({hw[0]}, {hw[1]}, 3)")
            colors.append(c)
            paths.append(getattr(frame, "path", None))
        x = torch.from_numpy(np.stack(colors)).permute(0, 3, 1, 2).contiguous().to(self.device)
        n_classes = len(sequence.class_names) if sequence.class_names else None
        with torch.no_grad():
            inv, mask, logits = self._depth_outputs(self.depth(x), len(indices), hw, n_classes)
            probs, p_movable = self._class_probs(x, sequence, logits, hw, n_classes, paths)
            if mask is None:
                self._warn_once("mask", f"{self.depth.path}: the network returns no inlier_prob (mask) output; "
                                        f"using an all-ones outlier mask")
                mask = torch.ones_like(inv)
            if p_movable is not None:
                mask = movable_inlier_prior(mask, p_movable, self.movable_q)
            return (inv.to("cpu", torch.float32).contiguous(), mask.to("cpu", torch.float32).contiguous(),
                    None if probs is None else probs.to("cpu", torch.float32).contiguous())

    def _class_probs(self, x: Tensor, sequence: Sequence, logits: Tensor | None, hw: tuple[int, int],
                     n_classes: int | None, paths: list | None = None) -> tuple[Tensor | None, Tensor | None]:
        """(class_probs (B, C, H, W) or None, P_movable (B, H, W) or None when the movable prior is off)."""
        b = int(x.shape[0])
        if isinstance(self.semantic, _ESPNet):
            names = espnet_output_names(sequence, self.semantic.path)
            native = self.semantic.native_input(paths, x) if paths else None
            raw = self._logits("output", self.semantic(x, native), b, hw, len(self.semantic.class_names),
                               self.semantic.path)
            full = torch.softmax(raw, dim=1)  # the network's own 20-class distribution, "none" included
            probs = full if len(names) == len(self.semantic.class_names) else torch.softmax(raw[:, :len(names)], 1)
            source, source_names = full, self.semantic.class_names
        else:
            if self.semantic is not None:
                logits = self._semantic_outputs(self.semantic(x), b, hw, n_classes)
            probs = None if logits is None else torch.softmax(logits.float(), dim=1)
            source = probs
            source_names = (self.semantic.class_names if self.semantic is not None else None) or sequence.class_names
        if self.movable_q is None or source is None:
            return probs, None
        if source_names is None:
            raise DataError(self.semantic.path, "movable_inlier_prob needs to know which class each channel of the "
                                                "semantic network is, and neither it (a TorchScript module) nor "
                                                f"sequence {sequence.name!r} (no label set) names them")
        return probs, movable_probability(source, self._movable_indices(source_names))

    def _movable_indices(self, names: list[str]) -> list[int]:
        """Channel indices of ``movable_classes`` among ``names``; DataError naming the semantic network otherwise."""
        try:
            return movable_indices(names, self.params.movable_classes)
        except KeyError as exc:
            raise DataError(self.semantic.path, f"movable_classes {exc.args[0]} are not among the semantic "
                                                f"network's classes ({', '.join(map(str, names))})") from None

    def _depth_outputs(self, out: Any, b: int, hw: tuple[int, int], n_classes: int | None):
        """(inv_depth, inlier_prob or None, class_logits or None) of a depth network's output, validated."""
        net = self.depth
        if isinstance(out, dict):
            names = ("inv_depth", "inlier_prob", "class_logits")
            picked = [_pick(out, keys) for keys in DEPTH_KEYS]
            if picked[0][0] is None:
                raise DataError(net.path, f"depth network output dict has keys {sorted(map(str, out))}; "
                                          f"expected 'inv_depth' (or 'disp'), optional 'inlier_prob' (or 'mask') "
                                          f"and 'class_logits' (or 'logits')")
            keyed = [(k or n, v) for (k, v), n in zip(picked, names)]
        elif isinstance(out, (tuple, list)):
            if len(out) not in (2, 3):
                raise DataError(net.path, f"depth network returned a {type(out).__name__} of {len(out)} items; "
                                          f"expected (inv_depth, inlier_prob[, class_logits])")
            keyed = [("output[0] (inv_depth)", out[0]), ("output[1] (inlier_prob)", out[1]),
                     ("output[2] (class_logits)", out[2] if len(out) == 3 else None)]
        else:
            raise DataError(net.path, f"depth network returned a {type(out).__name__}; expected a dict with "
                                      f"'inv_depth' (or 'disp') or a tuple (inv_depth, inlier_prob[, class_logits])")
        inv = self._map(keyed[0][0], keyed[0][1], b, hw, net.path)
        bad = ~torch.isfinite(inv) | (inv <= 0)
        if bool(bad.any()):
            raise DataError(net.path, f"output {keyed[0][0]!r} must be finite and > 0 (inverse depth, 1/m); "
                                      f"{int(bad.sum())} of {inv.numel()} values are not "
                                      f"(e.g. {float(inv[bad].flatten()[0])!r})")
        mask = None
        if keyed[1][1] is not None:
            mask = self._map(keyed[1][0], keyed[1][1], b, hw, net.path)
            if not bool(torch.isfinite(mask).all()) or float(mask.min()) < 0.0 or float(mask.max()) > 1.0:
                raise DataError(net.path, f"output {keyed[1][0]!r} (outlier mask) must be finite and in [0, 1]; "
                                          f"found range [{float(mask.min()):.4g}, {float(mask.max()):.4g}]")
        logits = None
        if keyed[2][1] is not None:
            logits = self._logits(keyed[2][0], keyed[2][1], b, hw, n_classes, net.path)
        return inv, mask, logits

    def _semantic_outputs(self, out: Any, b: int, hw: tuple[int, int], n_classes: int | None) -> Tensor:
        """The (B, C, H, W) logits of the semantic network's output, validated."""
        net = self.semantic
        assert net is not None
        key = "output"
        if isinstance(out, dict):
            key, out = _pick(out, DEPTH_KEYS[2])
            if key is None:
                raise DataError(net.path, "semantic network output dict has no 'class_logits' (or 'logits') key")
        elif not isinstance(out, Tensor):
            raise DataError(net.path, f"semantic network returned a {type(out).__name__}; expected a (B, C, H, W) "
                                      f"logits tensor or a dict with 'class_logits' (or 'logits')")
        return self._logits(key, out, b, hw, n_classes, net.path)

    @staticmethod
    def _map(key: str, t: Any, b: int, hw: tuple[int, int], path: Path) -> Tensor:
        """A (B, 1, H, W) or (B, H, W) output as float32 (B, H, W); DataError naming key and shapes otherwise."""
        h, w = hw
        if not isinstance(t, Tensor):
            raise DataError(path, f"output {key!r} is a {type(t).__name__}, expected a tensor of shape "
                                  f"({b}, 1, {h}, {w}) or ({b}, {h}, {w})")
        ok = tuple(t.shape) in ((b, 1, h, w), (b, h, w))
        if not ok:
            raise DataError(path, f"output {key!r} has shape {tuple(t.shape)}, expected (B, 1, H, W) = "
                                  f"({b}, 1, {h}, {w}) or (B, H, W) = ({b}, {h}, {w})")
        if not t.is_floating_point():
            raise DataError(path, f"output {key!r} has dtype {t.dtype}, expected a floating-point tensor")
        return t.reshape(b, h, w).float()

    @staticmethod
    def _logits(key: str, t: Any, b: int, hw: tuple[int, int], n_classes: int | None, path: Path) -> Tensor:
        """(B, C, H, W) float32 class logits, finite, C = n_classes when given; DataError otherwise."""
        h, w = hw
        c = "C" if n_classes is None else str(n_classes)
        if not isinstance(t, Tensor):
            raise DataError(path, f"output {key!r} is a {type(t).__name__}, expected a ({b}, {c}, {h}, {w}) tensor")
        if t.dim() != 4 or t.shape[0] != b or tuple(t.shape[2:]) != (h, w) or t.shape[1] < 1:
            raise DataError(path, f"output {key!r} has shape {tuple(t.shape)}, expected class logits (B, C, H, W) = "
                                  f"({b}, {c}, {h}, {w})")
        if n_classes is not None and t.shape[1] != n_classes:
            raise DataError(path, f"output {key!r} has {t.shape[1]} classes (shape {tuple(t.shape)}), the "
                                  f"sequence's label set has {n_classes}: expected ({b}, {n_classes}, {h}, {w})")
        if not t.is_floating_point():
            raise DataError(path, f"output {key!r} has dtype {t.dtype}, expected a floating-point tensor")
        if not bool(torch.isfinite(t).all()):
            raise DataError(path, f"output {key!r} (class logits) must be finite; "
                                  f"{int((~torch.isfinite(t)).sum())} values are not")
        return t.float()
