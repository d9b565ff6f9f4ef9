"""Depth pseudo-labels for unlabelled video: each frame's inverse depth by plane sweep (``plane_sweep.sweep``) over its
``radius`` neighbours on each side, with the window's poses from ORB features (``orb_short`` on the images at their
own resolution; no ground truth) or from the sequence's ground truth, written in the ``files`` layout that
``frontend-eval train --labels DIR`` reads:

    OUT/<sequence>/NNNNNN_invdepth.npy   float32 (H, W) > 0: confident pixels measured, the rest inpainted
    OUT/<sequence>/NNNNNN_conf.npy       float32 (H, W): 1 where the sweep is confident, 0 where inpainted
    OUT/<sequence>/pseudo_labels.json    how they were made, and every frame it could not label and why

With ORB poses a window's scale is unknown: the translation is normalised so one frame step (the median distance
to the nearest neighbours) is 1, and the inverse depth is in 1/step; with ground-truth poses it is in 1/m. The
scale-invariant depth loss (``silog``) does not see the difference.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..atomic import atomic_write_text
from ..baselines.frame_store import FrameStore
from ..baselines.orb_short import OrbShortParams, orb_short
from ..datasets.base import Sequence
from ..errors import DataError
from ..validation import check_rules
from .plane_sweep import PlaneSweepParams, fill, sweep

__all__ = ["MANIFEST", "POSE_SOURCES", "FrameLabel", "PseudoLabelParams", "label_frame", "label_sequence",
           "orb_resolution", "past_window", "read_manifest", "unlabelled_frames", "window"]

MANIFEST = "pseudo_labels.json"
POSE_SOURCES = ("orb", "ground-truth")

_RULES = [
    ("radius", lambda v: v < 1, ">= 1"),
    ("poses", lambda v: v not in POSE_SOURCES, f"one of {', '.join(POSE_SOURCES)}"),
    ("min_confident", lambda v: not 0 <= v < 1, "in [0, 1)"),
]
_MESSAGE = "pseudo labels: {name} must be {rule} (got {value!r})"


@dataclass(frozen=True)
class PseudoLabelParams:
    """How a frame's pseudo-label is made (the sweep's own knobs in ``sweep``)."""

    radius: int = 1  # neighbours on each side of the labelled frame (a window of 2 radius + 1 frames), count
    poses: str = "orb"  # where the window's poses come from: 'orb' (orb_short on it) or 'ground-truth', -
    min_confident: float = 0.05  # a frame with a smaller share of confident pixels gets no label, fraction
    sweep: PlaneSweepParams = field(default_factory=PlaneSweepParams)
    orb: OrbShortParams = field(default_factory=lambda: OrbShortParams(n_features=4000, fast_threshold=10))

    def __post_init__(self):
        check_rules(self, _RULES, _MESSAGE)

    def as_dict(self) -> dict:
        return json.loads(json.dumps(dataclasses.asdict(self)))


@dataclass
class FrameLabel:
    """One frame's outcome: its label (or None) and what the manifest records."""

    index: int
    inv_depth: np.ndarray | None  # float32 (H, W) > 0, or None when the frame got no label
    confident: np.ndarray | None  # bool (H, W)
    reason: str  # '' when labelled; otherwise one sentence saying why not
    step: float = float("nan")  # the window's frame step in the poses' unit (m with ground truth; 1 with ORB)
    seconds: float = 0.0


def window(index: int, n: int, radius: int) -> list[int]:
    """The 2 radius + 1 frames (or all n when fewer) around ``index``, shifted to stay inside [0, n)."""
    size = min(2 * radius + 1, n)
    start = min(max(index - radius, 0), n - size)
    return list(range(start, start + size))


def past_window(index: int, radius: int) -> list[int]:
    """The keyframe and the 2 radius frames before it (fewer near the sequence start): what an online front-end has
    seen when ``index`` arrives."""
    return list(range(max(index - 2 * radius, 0), index + 1))


def orb_resolution(seq: Sequence) -> tuple[int, int]:
    """(H, W) ORB runs at: the images' own resolution where the sequence knows it (at KITTI's 128x416 working size
    ORB's poses are far worse), else the working one."""
    return tuple(int(v) for v in (getattr(seq, "src_hw", None) or (seq.height, seq.width)))


def _halves(offsets: list[int]) -> tuple[list[int], list[int]]:
    """Neighbour positions split for the consistency check: before / after the frame, or (a window at a sequence
    end) the nearer half / the farther half."""
    before = [i for i, o in enumerate(offsets) if o < 0]
    after = [i for i, o in enumerate(offsets) if o > 0]
    if before and after:
        return before, after
    order = sorted(range(len(offsets)), key=lambda i: abs(offsets[i]))
    h = len(order) // 2
    return order[:h], order[h:]


def _window_poses(frames: list[int], seq: Sequence, orb_images, orb_K, params: PseudoLabelParams,
                  orb_features=None) -> tuple[np.ndarray | None, str]:
    """(camera-to-first-camera poses (L, 4, 4) of the window's frames, '') or (None, why not); orb_features[i]:
    frame i's ORB features, already detected with params.orb (None: detected here)."""
    if params.poses == "ground-truth":
        T = seq.poses[frames] if seq.poses is not None else None
        if T is None or not np.isfinite(T).all():
            return None, "no ground-truth pose for every frame of its window"
        return np.linalg.inv(T[0])[None] @ T, ""
    feats = None if orb_features is None else [orb_features[i] for i in frames]
    res = orb_short([orb_images[i] for i in frames], orb_K, params.orb, features=feats)
    if res.failed:
        return None, f"ORB poses of frames {frames[0]}-{frames[-1]} failed: {res.reason}"
    return res.T_c0_c, ""


def label_frame(index: int, seq: Sequence, grays, orb_images, orb_K, params: PseudoLabelParams,
                frames: list[int] | None = None, orb_features=None, device: torch.device | str = "cpu") -> FrameLabel:
    """Frame ``index``'s pseudo-label: grays[i] are the frames at the label resolution (seq.K), orb_images[i] at
    the resolution of orb_K; ``frames``: the window swept over, ``index`` among them (default: ``window``);
    orb_features[i]: frame i's ORB features, detected with params.orb on orb_images[i] (None: detected here);
    ``device``: where the plane sweep runs (ORB stays on the CPU)."""
    start = time.perf_counter()
    frames = window(index, len(seq), params.radius) if frames is None else list(frames)
    if index not in frames:
        raise ValueError(f"frame {index} is not in its window {frames}")
    if len(frames) < 3:
        return FrameLabel(index, None, None, f"its window has {len(frames)} frames (need 3)")
    T, why = _window_poses(frames, seq, orb_images, orb_K, params, orb_features)
    if T is None:
        return FrameLabel(index, None, None, why, seconds=time.perf_counter() - start)
    r = frames.index(index)
    others = [k for k in range(len(frames)) if k != r]
    T_src_ref = [np.linalg.inv(T[k]) @ T[r] for k in others]
    offsets = [frames[k] - index for k in others]
    near = [np.linalg.norm(t[:3, 3]) for t, o in zip(T_src_ref, offsets) if abs(o) == min(map(abs, offsets))]
    step = float(np.median(near))
    if not step > 0:
        return FrameLabel(index, None, None, "its nearest neighbours did not move", seconds=time.perf_counter() - start)
    T_unit = []
    for t in T_src_ref:
        t = t.copy()
        t[:3, 3] /= step
        T_unit.append(torch.from_numpy(t))
    out = sweep(torch.from_numpy(grays[index]).to(device),
                [torch.from_numpy(grays[frames[k]]).to(device) for k in others],
                torch.from_numpy(np.asarray(seq.K, np.float64)), T_unit, _halves(offsets), params.sweep)
    conf = out.confident.cpu().numpy()
    share = float(conf.mean())
    if share < params.min_confident:
        return FrameLabel(index, None, None, f"only {share:.1%} of its pixels are confident (need "
                                             f"{params.min_confident:.0%})", step, time.perf_counter() - start)
    inv = out.inv_depth.cpu().numpy().astype(np.float64)
    if params.poses == "ground-truth":
        inv = inv / step  # back to 1/m
    return FrameLabel(index, fill(inv.astype(np.float32), conf), conf, "", step, time.perf_counter() - start)


def read_manifest(folder: str | Path) -> dict | None:
    """The ``pseudo_labels.json`` of a sequence's label folder (None without one; DataError when unreadable)."""
    path = Path(folder) / MANIFEST
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(data.get("frames"), dict):
            raise ValueError("no 'frames' table")
        return data
    except (OSError, ValueError) as exc:
        raise DataError(path, f"not a readable pseudo-label manifest ({exc})") from None


def unlabelled_frames(folder: str | Path) -> dict[int, str]:
    """Frame index -> why it got no label, from the folder's manifest ({} without one)."""
    data = read_manifest(folder)
    if data is None:
        return {}
    return {int(k): v["reason"] for k, v in data["frames"].items() if v.get("reason")}


def label_sequence(seq: Sequence, orb_seq: Sequence | None, out: Path, params: PseudoLabelParams,
                   overwrite: bool = False, progress: Callable[[FrameLabel], None] | None = None,
                   device: torch.device | str = "cpu") -> dict:
    """Pseudo-label every valid frame of ``seq`` (``restrict_frames`` narrows them) into ``out`` (the sequence's
    folder) and return the manifest; ``orb_seq``: the same sequence at the resolution ORB runs at (None: ``seq``'s);
    ``device``: where the plane sweeps run. Frames the manifest already records with the same parameters are kept
    unless ``overwrite``; a manifest of other parameters is a DataError naming it (pass overwrite)."""
    from ..predictors.files import save_npy

    out.mkdir(parents=True, exist_ok=True)
    source = {"params": params.as_dict(), "resolution": [int(seq.height), int(seq.width)],
              "orb_resolution": [int((orb_seq or seq).height), int((orb_seq or seq).width)]}
    old = None if overwrite else read_manifest(out)
    if old is not None and old.get("source") != source:
        raise DataError(out / MANIFEST, "holds pseudo-labels made with other parameters or at another resolution: "
                                        "pass --overwrite to replace them, or choose another --out")
    manifest = {"sequence": seq.name, "dataset": str(seq.root), "source": source, "device": str(device),
                "complete": False,
                "frames": dict(old["frames"]) if old else {}}
    todo = [int(i) for i in np.flatnonzero(np.asarray(seq.valid, bool))]
    keep = 2 * (2 * params.radius + 1)  # the window and the next one's
    grays = FrameStore(seq.gray, params.orb, keep)
    orb = grays if orb_seq is None else FrameStore(orb_seq.gray, params.orb, keep)
    for i in todo:
        if str(i) in manifest["frames"] and (manifest["frames"][str(i)]["reason"]
                                             or (out / f"{i:06d}_invdepth.npy").is_file()):
            continue
        t0 = time.perf_counter()
        need = window(i, len(seq), params.radius)
        g = {j: grays.image(j) for j in need}
        if params.poses == "orb":
            o, feats = {j: orb.uint8(j) for j in need}, {j: orb.features(j) for j in need}
        else:
            o, feats = {}, None
        lab = label_frame(i, seq, g, o, np.asarray((orb_seq or seq).K, np.float64), params, orb_features=feats,
                          device=device)
        lab.seconds = time.perf_counter() - t0  # with the reading and ORB detection of the frames new to the store
        if lab.inv_depth is not None:
            save_npy(out / f"{i:06d}_conf.npy", lab.confident.astype(np.float32))
            save_npy(out / f"{i:06d}_invdepth.npy", lab.inv_depth)
        manifest["frames"][str(i)] = {"reason": lab.reason, "step": None if np.isnan(lab.step) else lab.step,
                                      "confident": None if lab.confident is None else float(lab.confident.mean()),
                                      "seconds": round(lab.seconds, 3)}
        atomic_write_text(out / MANIFEST, json.dumps(manifest, indent=2) + "\n")
        if progress is not None:
            progress(lab)
    manifest["complete"] = True
    atomic_write_text(out / MANIFEST, json.dumps(manifest, indent=2) + "\n")
    return manifest
