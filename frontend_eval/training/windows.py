"""Training samples drawn from any reader's sequences: windows of frames for self-supervised depth + mask training,
labelled frames for the semantic network, and the batches (images, intrinsics, labels) built from them."""

from __future__ import annotations

import functools
from collections.abc import Sequence as Seq
from dataclasses import dataclass

import numpy as np
import torch

from ..datasets.base import Sequence
from ..errors import DataError

__all__ = ["FrameCache", "LabelledFrames", "TrainingWindows", "Window", "flip_intrinsics"]


@dataclass(frozen=True)
class Window:
    """One training window: ``frames`` of sequence ``sequence`` (an index), the middle one the target."""

    sequence: int
    frames: tuple[int, ...]

    @property
    def target(self) -> int:
        return self.frames[len(self.frames) // 2]

    @property
    def sources(self) -> tuple[int, ...]:
        mid = len(self.frames) // 2
        return self.frames[:mid] + self.frames[mid + 1:]


def flip_intrinsics(K: np.ndarray, width: int) -> np.ndarray:
    """K of the left-right mirrored image: cx -> (W - 1) - cx (pixel centres at integer u)."""
    out = np.array(K, dtype=np.float64, copy=True)
    out[0, 2] = (width - 1) - out[0, 2]
    return out


class FrameCache:
    """Colour images (and labels) of training frames, least recently used out after ``capacity`` frames.

    Pickles without its cached frames (a DataLoader worker started by spawn reads its own)."""

    def __init__(self, sequences: Seq[Sequence], capacity: int = 1024):
        self.sequences = list(sequences)
        self.capacity = int(capacity)
        self.get = functools.lru_cache(maxsize=self.capacity)(self._read)

    def __getstate__(self) -> dict:
        return {"sequences": self.sequences, "capacity": self.capacity}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["sequences"], state["capacity"])

    def _read(self, si: int, fi: int):
        """The Frame ``fi`` of sequence ``si``, from disk (``get`` is its cached form)."""
        return self.sequences[si][fi]

    def color(self, si: int, fi: int, flip: bool = False) -> np.ndarray:
        """(3, H, W) float32 RGB in [0, 1], mirrored left-right when ``flip``."""
        c = self.get(si, fi).color.transpose(2, 0, 1)
        return np.ascontiguousarray(c[:, :, ::-1] if flip else c, dtype=np.float32)


def _check_sizes(sequences: Seq[Sequence]) -> tuple[int, int]:
    """The one working resolution of all sequences (DataError naming the odd one out)."""
    if not sequences:
        raise DataError(None, "no sequences to train on")
    hw = (int(sequences[0].height), int(sequences[0].width))
    for s in sequences[1:]:
        if (int(s.height), int(s.width)) != hw:
            raise DataError(s.root, f"working resolution {s.height}x{s.width} differs from {sequences[0].name}'s "
                                    f"{hw[0]}x{hw[1]}")
    return hw


class TrainingWindows:
    """Every window of ``window`` frames, ``stride`` apart, of valid frames in ``sequences`` (the target in the middle).

    A sequence too short for one window is a DataError naming its folder: training on it would be silently
    skipping data the user named."""

    def __init__(self, sequences: Seq[Sequence], window: int = 3, stride: int = 1, cache_capacity: int = 1024):
        if window < 3 or window % 2 == 0:
            raise ValueError(f"window must be an odd number >= 3, got {window}")
        self.sequences = list(sequences)
        self.size = _check_sizes(self.sequences)
        self.window, self.stride = int(window), int(stride)
        span = (self.window - 1) * self.stride + 1
        self.windows: list[Window] = []
        for si, seq in enumerate(self.sequences):
            n = len(seq)
            if n < span:
                raise DataError(seq.root, f"sequence {seq.name!r} has {n} frame(s), fewer than one training window "
                                          f"of {self.window} frames {self.stride} apart ({span} frames)")
            valid = np.asarray(getattr(seq, "valid", np.ones(n, bool)), dtype=bool)
            for start in range(0, n - span + 1):
                frames = tuple(range(start, start + span, self.stride))
                if valid[list(frames)].all():
                    self.windows.append(Window(si, frames))
        if not self.windows:
            raise DataError(self.sequences[0].root, "no training window of valid frames in these sequences")
        self.cache = FrameCache(self.sequences, cache_capacity)

    def __len__(self) -> int:
        return len(self.windows)

    def batch(self, indices: Seq[int],
              flips: Seq[bool] | None = None) -> tuple[torch.Tensor, list[torch.Tensor], torch.Tensor]:
        """(target (B,3,H,W), sources [window-1 of (B,3,H,W)], K (B,3,3)) float32 for windows ``indices``."""
        flips = [False] * len(indices) if flips is None else list(flips)
        tgt, srcs, Ks = [], [[] for _ in range(self.window - 1)], []
        w = self.size[1]
        for i, f in zip(indices, flips):
            win = self.windows[int(i)]
            tgt.append(self.cache.color(win.sequence, win.target, f))
            for j, fi in enumerate(win.sources):
                srcs[j].append(self.cache.color(win.sequence, fi, f))
            K = self.sequences[win.sequence].K
            Ks.append(flip_intrinsics(K, w) if f else np.asarray(K, dtype=np.float64))
        return (torch.from_numpy(np.stack(tgt)), [torch.from_numpy(np.stack(s)) for s in srcs],
                torch.from_numpy(np.stack(Ks).astype(np.float32)))


class LabelledFrames:
    """Every frame with a semantic label map in ``sequences`` (ScanNet label-filt, the synthetic semantic_gt, ...)."""

    def __init__(self, sequences: Seq[Sequence], cache_capacity: int = 1024):
        self.sequences = list(sequences)
        self.size = _check_sizes(self.sequences)
        names = self.sequences[0].class_names
        for s in self.sequences:
            if not s.class_names:
                raise DataError(s.root, f"sequence {s.name!r} has no semantic label set: a semantic network needs "
                                        "labelled frames (ScanNet label-filt/, the synthetic semantic_gt/)")
            if list(s.class_names) != list(names):
                raise DataError(s.root, f"label set of {s.name!r} ({len(s.class_names)} classes) differs from "
                                        f"{self.sequences[0].name!r}'s ({len(names)} classes)")
        self.class_names = list(names)
        self.cache = FrameCache(self.sequences, cache_capacity)
        self.frames: list[tuple[int, int]] = []
        for si, seq in enumerate(self.sequences):
            if not seq.has_semantics:
                raise DataError(seq.root, f"sequence {seq.name!r} has no label maps to train a semantic network on")
            valid = np.asarray(getattr(seq, "valid", np.ones(len(seq), bool)), dtype=bool)
            self.frames.extend((si, fi) for fi in range(len(seq)) if valid[fi])
        if not self.frames:
            raise DataError(self.sequences[0].root, "no labelled frames in these sequences")

    def __len__(self) -> int:
        return len(self.frames)

    def batch(self, indices: Seq[int], flips: Seq[bool] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(images (B,3,H,W) float32, labels (B,H,W) int64 with 255 = ignore) for frames ``indices``."""
        flips = [False] * len(indices) if flips is None else list(flips)
        imgs, labels = [], []
        for i, f in zip(indices, flips):
            si, fi = self.frames[int(i)]
            frame = self.cache.get(si, fi)
            if frame.semantics is None:
                raise DataError(frame.path or self.sequences[si].root, f"frame {fi} of {self.sequences[si].name!r} "
                                                                       "has no label map")
            imgs.append(self.cache.color(si, fi, f))
            lab = frame.semantics[:, ::-1] if f else frame.semantics
            labels.append(np.ascontiguousarray(lab).astype(np.int64))
        return torch.from_numpy(np.stack(imgs)), torch.from_numpy(np.stack(labels))
