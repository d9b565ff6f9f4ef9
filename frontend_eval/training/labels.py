"""Per-frame inverse-depth labels a depth network can learn from (``training.supervision: labels``): the dataset's own
depth ground truth (synthetic streets and rooms, ScanNet's sensor depth) or pseudo-labels stored in the ``files``
predictor layout (the shared MVS priors of the KITTI excerpts, with their ``_conf.npy`` confidence), and the
labelled frames (image, inverse depth, confidence) built from them.

A label is two (H, W) float32 maps at the working resolution: inverse depth in 1/m (0 = no label at that pixel) and
a confidence in [0, 1] (how far the loss trusts it: ``TrainingParams.unconfident_weight`` weights pixels <= 0.5).
"""

from __future__ import annotations

import functools
import re
from collections.abc import Sequence as Seq
from pathlib import Path

import numpy as np
import torch

from ..datasets.base import Sequence
from ..errors import ConfigError, DataError
from .windows import FrameCache, _check_sizes

__all__ = ["GROUND_TRUTH", "DepthLabelFrames", "FileDepthLabels", "GroundTruthDepthLabels", "frame_range",
           "make_depth_labels", "restrict_frames", "restrict_sequences"]

GROUND_TRUTH = "ground-truth"  # the --labels value naming the dataset's own depth


class GroundTruthDepthLabels:
    """Labels from the frames' depth ground truth: 1/depth where depth > 0, confidence 1 there, no label elsewhere."""

    name = GROUND_TRUTH

    def check(self, sequence: Sequence) -> None:
        """DataError when the sequence has no depth ground truth."""
        if not sequence.has_depth:
            raise DataError(sequence.root, f"sequence {sequence.name!r} has no depth ground truth to train on "
                                           f"(use --labels DIR with per-frame inverse-depth files instead)")

    def read(self, sequence: Sequence, index: int) -> tuple[np.ndarray, np.ndarray]:
        """(inverse depth, confidence) (H, W) float32 of frame ``index``."""
        depth = sequence[index].depth
        if depth is None:
            raise DataError(sequence.root, f"frame {index} of {sequence.name!r} has no depth map")
        ok = np.isfinite(depth) & (depth > 0)
        inv = np.where(ok, 1.0 / np.where(ok, depth, 1.0), 0.0).astype(np.float32)
        return inv, ok.astype(np.float32)

    def labelled(self, sequence: Sequence) -> np.ndarray:
        """(N,) bool: the valid frames (every frame with depth has a label)."""
        return np.asarray(sequence.valid, bool)


class FileDepthLabels:
    """Labels from ``files`` predictor folders: ``<frame>_invdepth.npy`` (or _depth.npy/.png) and, when present,
    ``<frame>_conf.npy`` as the confidence (1 everywhere otherwise); resized to the working resolution like the
    predictor does."""

    def __init__(self, directory: str | Path):
        from ..predictors.files import FilesPredictor

        self.directory = Path(directory)
        self.name = str(self.directory)
        self._files = FilesPredictor(self.directory)

    def _conf_path(self, sequence: Sequence, index: int) -> Path:
        return self._files.folder(sequence) / f"{int(index):06d}_conf.npy"

    def unlabelled(self, sequence: Sequence) -> dict[int, str]:
        """Frame -> why it has no label, as the folder's pseudo-label manifest records it (``frontend-eval
        pseudo-labels``: frames whose poses or plane sweep failed); {} for other folders, where every frame has one."""
        from ..mvs.pseudo_labels import unlabelled_frames

        return unlabelled_frames(self._files.folder(sequence))

    def labelled(self, sequence: Sequence) -> np.ndarray:
        """(N,) bool: the valid frames that have a label."""
        keep = np.asarray(sequence.valid, bool).copy()
        skip = [i for i in self.unlabelled(sequence) if 0 <= i < len(keep)]
        keep[skip] = False
        return keep

    def check(self, sequence: Sequence) -> None:
        """DataError naming the first missing label file of the sequence's labelled frames (or saying that none is
        labelled); the first one is read."""
        valid = np.flatnonzero(self.labelled(sequence))
        if not len(valid):
            raise DataError(self._files.folder(sequence), f"no valid frame of {sequence.name!r} has a label "
                                                          f"(its pseudo-label manifest says why)")
        has_conf = self._conf_path(sequence, int(valid[0])).is_file()
        for i in valid:
            paths = self._files.files(sequence, int(i))[:1] + ([self._conf_path(sequence, int(i))] if has_conf else [])
            for path in paths:
                if not path.is_file():
                    raise DataError(path, f"depth label file is missing (frame {int(i)} of {sequence.name!r})")
        self.read(sequence, int(valid[0]))

    def read(self, sequence: Sequence, index: int) -> tuple[np.ndarray, np.ndarray]:
        """(inverse depth, confidence) (H, W) float32 of frame ``index``."""
        import warnings

        from ..predictors.files import read_mask, resize_map

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "no mask: all-ones": the mask is not read here
            inv = self._files.predict_frame(sequence, index).inv_depth
        path = self._conf_path(sequence, index)
        if not path.is_file():
            return inv, np.ones_like(inv)
        conf = read_mask(path)  # float32 in [0, 1], DataError naming the file otherwise
        return inv, np.clip(resize_map(conf, inv.shape), 0.0, 1.0).astype(np.float32)


def make_depth_labels(spec: str | Path):
    """The labels ``--labels`` names: ``ground-truth`` or a folder in the files layout; ConfigError otherwise."""
    if str(spec) == GROUND_TRUTH:
        return GroundTruthDepthLabels()
    if not Path(spec).is_dir():
        raise ConfigError(f"--labels {spec}: not a folder of per-frame inverse-depth files (files predictor layout) "
                          f"and not {GROUND_TRUTH!r}")
    return FileDepthLabels(spec)


def frame_range(text: str) -> tuple[int, int | None]:
    """(start, stop) of a ``START:STOP`` frame range (either end may be empty); ConfigError when malformed."""
    m = re.fullmatch(r"\s*(\d*)\s*:\s*(\d*)\s*", str(text))
    if not m:
        raise ConfigError(f"frame range {text!r} must be START:STOP (e.g. 0:100, 100:), frame indices")
    start = int(m.group(1)) if m.group(1) else 0
    stop = int(m.group(2)) if m.group(2) else None
    if stop is not None and stop <= start:
        raise ConfigError(f"frame range {text!r} is empty (STOP must be greater than START)")
    return start, stop


def restrict_frames(sequence: Sequence, start: int, stop: int | None) -> Sequence:
    """A shallow copy of ``sequence`` whose frames outside [start, stop) are marked invalid (training skips them;
    frame indices stay the sequence's own). DataError when no valid frame is left."""
    import copy

    out = copy.copy(sequence)
    n = len(sequence)
    keep = np.zeros(n, bool)
    keep[start: n if stop is None else min(stop, n)] = True
    out.valid = np.asarray(sequence.valid, bool) & keep
    if not out.valid.any():
        raise DataError(sequence.root, f"no valid frame of {sequence.name!r} ({n} frames) in [{start}, "
                                       f"{'end' if stop is None else stop})")
    return out


def restrict_sequences(sequences: list[Sequence], ranges: Seq[str]) -> list[Sequence]:
    """The sequences with the ``--frames`` ranges applied: ``START:STOP`` to every sequence, ``SEQ=START:STOP`` to the
    one named SEQ (ConfigError naming a sequence that is not there, or two ranges for one sequence)."""
    every, named = None, {}
    for text in ranges:
        name, sep, span = str(text).rpartition("=")
        if sep:
            if name in named:
                raise ConfigError(f"--frames: two ranges for sequence {name!r}")
            named[name] = frame_range(span)
        else:
            if every is not None:
                raise ConfigError("--frames: two ranges for every sequence (use SEQ=START:STOP to name one)")
            every = frame_range(span)
    unknown = sorted(set(named) - {s.name for s in sequences})
    if unknown:
        raise ConfigError(f"--frames names sequence(s) {', '.join(unknown)} that are not trained on (found: "
                          f"{', '.join(s.name for s in sequences)})")
    out = []
    for s in sequences:
        span = named.get(s.name, every)
        out.append(s if span is None else restrict_frames(s, *span))
    return out


class DepthLabelFrames:
    """Every valid frame of ``sequences`` with its inverse-depth label, and the batches built from them. ``labels``: one
    label source for every sequence, or a list of them, one per sequence."""

    def __init__(self, sequences: Seq[Sequence], labels, cache_capacity: int = 1024):
        self.sequences = list(sequences)
        self.size = _check_sizes(self.sequences)
        self.labels = list(labels) if isinstance(labels, (list, tuple)) else [labels] * len(self.sequences)
        if len(self.labels) != len(self.sequences):
            raise ValueError(f"{len(self.labels)} label sources for {len(self.sequences)} sequences")
        for s, lab in zip(self.sequences, self.labels):
            lab.check(s)
        self.frames: list[tuple[int, int]] = [(si, int(fi)) for si, (s, lab) in
                                              enumerate(zip(self.sequences, self.labels))
                                              for fi in np.flatnonzero(lab.labelled(s))]
        if not self.frames:
            raise DataError(self.sequences[0].root, "no valid frames to train on")
        self.cache = FrameCache(self.sequences, cache_capacity)
        self.label = functools.lru_cache(maxsize=int(cache_capacity))(self._read_label)

    def _read_label(self, si: int, fi: int) -> tuple[np.ndarray, np.ndarray]:
        inv, conf = self.labels[si].read(self.sequences[si], fi)
        hw = tuple(self.size)
        if inv.shape != hw or conf.shape != hw:
            raise DataError(self.sequences[si].root, f"label of frame {fi} has shape {inv.shape}, expected {hw}")
        return inv, conf

    def __len__(self) -> int:
        return len(self.frames)

    def batch(self, indices: Seq[int], flips: Seq[bool] | None = None) -> tuple[torch.Tensor, ...]:
        """(images (B,3,H,W), inverse depth (B,1,H,W), confidence (B,1,H,W)) float32 CPU tensors of ``indices``."""
        flips = [False] * len(indices) if flips is None else list(flips)
        imgs, invs, confs = [], [], []
        for i, f in zip(indices, flips):
            si, fi = self.frames[int(i)]
            imgs.append(self.cache.color(si, fi, f))
            inv, conf = self.label(si, fi)
            invs.append(inv[:, ::-1] if f else inv)
            confs.append(conf[:, ::-1] if f else conf)
        return (torch.from_numpy(np.stack(imgs)), torch.from_numpy(np.ascontiguousarray(np.stack(invs)[:, None])),
                torch.from_numpy(np.ascontiguousarray(np.stack(confs)[:, None])))
