"""Baselines measured on the same snippets as the front-end: ``orb_short``, a feature-based ORB + essential-matrix +
PnP estimate of each short snippet from its images alone (the paper's "ORB-SLAM (short)" row, here with OpenCV)."""

from __future__ import annotations

from .frame_store import FrameStore
from .orb_short import BaselineResult, OrbShortParams, orb_short

__all__ = ["BaselineResult", "FrameStore", "OrbShortParams", "orb_short"]
