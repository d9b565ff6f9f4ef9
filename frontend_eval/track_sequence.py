"""``frontend-eval track``: the front-end over a run of frames of one sequence, and everything it writes.

DIR/poses.txt        KITTI rows, camera-to-world, one per frame (first pose from the ground truth, else identity)
DIR/status.csv       per frame: keyframe flag, valid ratio, photometric error, iterations, a, b, failed, reason
DIR/keyframes/NNNNNN.npz   per keyframe: inverse depth mu, variance sigma2, inlier probability (and the priors),
                     raw and fused labels, pose T_w_kf, intrinsics K
DIR/pointcloud.ply   dense point cloud of all keyframes, RGB; pointcloud_semantic.ply coloured by fused class
DIR/summary.json     setting, predictor, counts, timings, and the ATE against the ground truth where there is one
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from .atomic import atomic_write
from .config import Config
from .datasets.base import Sequence
from .errors import ConfigError
from .evaluation.ate import se3_ate, sim3_ate
from .frontend.keyframes import KeyframeMap
from .frontend.pipeline import SnippetResult, run_snippets
from .frontend.settings import Setting
from .predictors.base import Predictor
from .reporting.pointcloud import (
    class_palette,
    keyframe_points,
    select_pixels,
    write_ply,
)
from .trajectory_io import write_kitti_poses


@dataclass
class TrackOutput:
    result: SnippetResult
    T_w_c: np.ndarray
    summary: dict
    out_dir: Path


def frame_range(sequence: Sequence, start: int, frames: int | None) -> np.ndarray:
    """Frame indices start..start+frames-1 (to the end when frames is None), checked against the sequence."""
    n = len(sequence)
    if not 0 <= start < n:
        raise ConfigError(f"--start {start} is outside sequence {sequence.name!r} with {n} frames")
    stop = n if frames is None else start + frames
    if frames is not None and (frames < 2 or stop > n):
        raise ConfigError(f"--frames {frames} from --start {start} does not fit sequence {sequence.name!r} "
                          f"({n} frames)")
    idx = np.arange(start, stop)
    if not sequence.valid[idx].all():
        bad = int(idx[~sequence.valid[idx]][0])
        raise ConfigError(f"frame {bad} of {sequence.name!r} is invalid (no pose): choose a range without it")
    return idx


def _write_keyframe(folder: Path, kf: KeyframeMap, T_w_c0: np.ndarray, K: np.ndarray) -> None:
    """One keyframe's maps as NNNNNN.npz (frame index in the sequence)."""
    arrays = {"mu": kf.mu, "sigma2": kf.sigma2, "inlier_prob": kf.inlier_prob,
              "prior_inlier_prob": kf.prior_inlier_prob, "prior_mu": kf.prior_mu, "T_w_kf": T_w_c0 @ kf.T_c0_kf,
              "K": K, "index": np.int64(kf.index)}
    if kf.raw_labels is not None:
        arrays["raw_labels"] = kf.raw_labels
        arrays["fused_labels"] = kf.fused_labels
    atomic_write(folder / f"{kf.index:06d}.npz", lambda f: np.savez_compressed(f, **arrays))


def track_sequence(sequence: Sequence, setting: Setting, predictor: Predictor, cfg: Config, out_dir: str | Path,
                   start: int = 0, frames: int | None = None, device: str = "cpu",
                   progress=None) -> TrackOutput:
    """Run Algorithm 1 over one stretch of a sequence and write the outputs listed in the module docstring."""
    out = Path(out_dir)
    (out / "keyframes").mkdir(parents=True, exist_ok=True)
    idx = frame_range(sequence, start, frames)
    predictor.check(sequence)
    T_w_c0 = sequence.poses[idx[0]] if sequence.has_poses else np.eye(4)

    palette = class_palette(sequence.class_names)
    clouds: list[tuple[np.ndarray, np.ndarray, np.ndarray | None]] = []

    def on_keyframe(b: int, kf: KeyframeMap) -> None:
        _write_keyframe(out / "keyframes", kf, T_w_c0, sequence.K)
        keep = select_pixels(kf.mu, kf.sigma2, kf.inlier_prob)
        pts = keyframe_points(kf.mu, sequence.K, T_w_c0 @ kf.T_c0_kf, keep)
        color = (sequence[kf.index].color[keep] * 255).round().astype(np.uint8)
        labels = kf.fused_labels[keep] if kf.fused_labels is not None else None
        clouds.append((pts, color, labels))
        if progress is not None:
            progress(kf)

    t0 = time.perf_counter()
    (res,) = run_snippets(sequence, [idx], predictor, setting, cfg.frontend, device=device, on_keyframe=on_keyframe)
    seconds = time.perf_counter() - t0

    T_w_c = T_w_c0[None] @ res.T_c0_c
    write_kitti_poses(out / "poses.txt", T_w_c)
    status = pd.DataFrame({
        "frame": idx, "keyframe": res.is_keyframe, "valid_ratio": res.valid_ratio,
        "photometric_error": res.photometric_error, "iterations": res.iterations, "a": res.a, "b": res.b,
        "failed": res.frame_failed, "reason": res.reasons,
    })
    status.to_csv(out / "status.csv", index=False, float_format="%.6g")

    pts = np.concatenate([c[0] for c in clouds]) if clouds else np.zeros((0, 3))
    col = np.concatenate([c[1] for c in clouds]) if clouds else np.zeros((0, 3), np.uint8)
    write_ply(out / "pointcloud.ply", pts, col)
    if clouds and clouds[0][2] is not None:
        lab = np.concatenate([c[2] for c in clouds])
        write_ply(out / "pointcloud_semantic.ply", pts, palette[np.minimum(lab, len(palette) - 1)], labels=lab)

    summary = {
        "sequence": sequence.name, "setting": setting.name, "predictor": predictor.name, "device": str(device),
        "start": int(idx[0]), "frames": len(idx), "keyframes": int(res.n_keyframes),
        "failed_frames": int(res.frame_failed.sum()), "first_failure": res.failure_reason or None,
        "seconds": seconds, "frames_per_second": (len(idx) - 1) / seconds if seconds > 0 else None,
        "points": len(pts), "torch_threads": torch.get_num_threads(),
    }
    if sequence.has_poses:
        gt = sequence.poses[idx]
        for key, r in (("sim3_ate", sim3_ate(gt, T_w_c)), ("se3_ate", se3_ate(gt, T_w_c))):
            summary[f"{key}_rmse"] = r.rmse if r.status == "ok" else None
            summary[f"{key}_status"] = r.status if r.status == "ok" else f"{r.status}: {r.reason}"
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return TrackOutput(res, T_w_c, summary, out)
