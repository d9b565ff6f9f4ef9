"""A sequence's frames as a run of overlapping windows uses them, each read and ORB-detected once.

Consecutive 5-frame snippets share four frames, and the multiview prior sweeps each keyframe against a window that
overlaps the next keyframe's. Without a store every window decodes its frames again, and ``orb_short`` converts them
to uint8 and detects their ORB features again: four times in five for nothing. A ``FrameStore`` keeps the most
recently used frames' gray images, their uint8 form and their ORB features (``keep`` of them, the least recently used
dropped first), so memory stays bounded over a whole sequence. The conversion and ``detect`` are deterministic, so
what the store hands ``orb_short`` gives the poses it would find on its own.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable

import numpy as np

from .orb_short import Features, OrbShortParams, _as_uint8, detect

__all__ = ["FrameStore"]


class FrameStore:
    """Frame i's gray image (``load(i)``), its uint8 form and its ORB features (``detect`` with ``params``), each
    computed once while the frame is among the ``keep`` most recently used."""

    def __init__(self, load: Callable[[int], np.ndarray], params: OrbShortParams | None = None, keep: int = 16):
        if keep < 1:
            raise ValueError(f"a frame store keeps at least 1 frame, got keep={keep}")
        self.load, self.params, self.keep = load, params or OrbShortParams(), int(keep)
        self._frames: OrderedDict[int, dict] = OrderedDict()

    def _entry(self, i: int) -> dict:
        i = int(i)
        entry = self._frames.get(i)
        if entry is None:
            entry = self._frames[i] = {"image": self.load(i)}
            while len(self._frames) > self.keep:
                self._frames.popitem(last=False)
        else:
            self._frames.move_to_end(i)
        return entry

    def image(self, i: int) -> np.ndarray:
        """Frame i's gray image, as ``load`` returns it."""
        return self._entry(i)["image"]

    def uint8(self, i: int) -> np.ndarray:
        """Frame i's image as ``orb_short`` converts it (uint8; a float image in [0, 1] scaled by 255 and rounded):
        what to hand ``orb_short``, which then skips the conversion."""
        entry = self._entry(i)
        if "uint8" not in entry:
            entry["uint8"] = _as_uint8(entry["image"], i)
        return entry["uint8"]

    def features(self, i: int) -> Features:
        """Frame i's ORB keypoints and descriptors: ``detect`` on ``uint8(i)``."""
        entry = self._entry(i)
        if "features" not in entry:
            entry["features"] = detect(self.uint8(i), self.params)
        return entry["features"]

    def __contains__(self, i: int) -> bool:
        return int(i) in self._frames

    def __len__(self) -> int:
        return len(self._frames)
