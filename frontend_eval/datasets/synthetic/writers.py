"""Writers of the two real layouts the readers load: KITTI odometry (street) and the ScanNet export (room),
plus the synthetic-only ground truth (depth, semantics, moving-object masks and poses, exposure)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ...trajectory_io import write_kitti_poses
from .render import RenderOutput

KITTI_BASELINE = 0.54  # metres, KITTI's stereo baseline (camera 0 to camera 1)


@dataclass
class FrameRecord:
    """The small per-frame ground truth gathered after rendering: pose, exposure, moving objects."""

    T_w_c: np.ndarray
    exposure: tuple[float, float]
    objects: list = field(default_factory=list)  # (id, 4x4 object-to-world, (W, H, L))
    subframes: int = 1  # renders averaged into the image (motion blur)


def _write_png(path: Path, img: np.ndarray) -> None:
    """cv2.imwrite that raises when the file cannot be written."""
    if not cv2.imwrite(str(path), img):
        raise OSError(f"cannot write {path}")


def _matrix_lines(M: np.ndarray) -> str:
    """A matrix as text, one row a line, numbers separated by spaces."""
    return "\n".join(" ".join(f"{v:.9g}" for v in row) for row in np.asarray(M)) + "\n"


class KittiWriter:
    """OUT/sequences/NAME/{image_0, image_2, depth_gt, semantic_gt, dynamic_gt, calib.txt, times.txt, ...} and
    OUT/poses/NAME.txt."""

    def __init__(self, out: Path, name: str, K: np.ndarray, create: bool = True):
        self.seq = Path(out) / "sequences" / name
        self.pose_file = Path(out) / "poses" / f"{name}.txt"
        if create:
            self._create(K)

    def _create(self, K: np.ndarray) -> None:
        """Make the folders and write calib.txt."""
        for sub in ("image_0", "image_2", "depth_gt", "semantic_gt", "dynamic_gt"):
            (self.seq / sub).mkdir(parents=True, exist_ok=True)
        self.pose_file.parent.mkdir(parents=True, exist_ok=True)
        P0 = np.hstack([K, np.zeros((3, 1))])
        P1 = P0.copy()
        P1[0, 3] = -K[0, 0] * KITTI_BASELINE
        lines = [f"{k}: " + " ".join(f"{v:.12e}" for v in P.ravel()) for k, P in
                 (("P0", P0), ("P1", P1), ("P2", P0), ("P3", P1), ("Tr", np.eye(4)[:3]))]
        (self.seq / "calib.txt").write_text("\n".join(lines) + "\n")

    def write_frame(self, i: int, rgb: np.ndarray, r: RenderOutput) -> None:
        """Write frame i's images: colour and gray, depth (uint16 m*256), trainIds, moving-object mask."""
        stem = f"{i:06d}.png"
        _write_png(self.seq / "image_2" / stem, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        _write_png(self.seq / "image_0" / stem, cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
        scaled = np.rint(r.depth * 256.0)
        depth = np.where((r.depth > 0) & (scaled <= 65535), scaled, 0).astype(np.uint16)  # 0 beyond 255.99 m
        _write_png(self.seq / "depth_gt" / stem, depth)
        _write_png(self.seq / "semantic_gt" / stem, r.label.astype(np.uint8))
        _write_png(self.seq / "dynamic_gt" / stem, np.where(r.dynamic, 255, 0).astype(np.uint8))

    def finish(self, records: list[FrameRecord], meta: dict) -> Path:
        """Write poses, times, exposure and the moving-object and generator metadata; return the sequence folder."""
        write_kitti_poses(self.pose_file, np.stack([rec.T_w_c for rec in records]))
        (self.seq / "times.txt").write_text("".join(f"{0.1 * i:e}\n" for i in range(len(records))))
        _write_exposure(self.seq / "exposure_gt.txt", [rec.exposure for rec in records])
        sizes, frames = {}, []
        for rec in records:
            frames.append([{"id": int(k), "T_w_o": [float(v) for v in T[:3, :4].ravel()]} for k, T, _ in rec.objects])
            sizes.update({int(k): [float(v) for v in size] for k, _, size in rec.objects})
        objects = {"convention": "T_w_o: object-to-world 3x4 row-major in the poses' world frame; object origin at "
                                 "the car's ground centre, x right, y down, z forward; "
                                 "size = (width, height, length) m",
                   "objects": [{"id": k, "size": v} for k, v in sorted(sizes.items())],
                   "frames": frames}
        (self.seq / "dynamic_objects_gt.json").write_text(json.dumps(objects))
        (self.seq / "synthetic.json").write_text(json.dumps(meta, indent=1))
        return self.seq


class ScanNetWriter:
    """OUT/NAME/{color/N.jpg, depth/N.png, pose/N.txt, intrinsic/*.txt, label-filt/N.png, exposure_gt.txt}."""

    def __init__(self, out: Path, name: str, K: np.ndarray, create: bool = True, jpeg_quality: int = 95):
        self.seq = Path(out) / name
        self.quality = int(jpeg_quality)
        if create:
            self._create(K)

    def _create(self, K: np.ndarray) -> None:
        """Make the folders and write the intrinsics."""
        for sub in ("color", "depth", "pose", "intrinsic", "label-filt"):
            (self.seq / sub).mkdir(parents=True, exist_ok=True)
        K4 = np.eye(4)
        K4[:3, :3] = K
        for fname, M in (("intrinsic_color.txt", K4), ("intrinsic_depth.txt", K4), ("extrinsic_color.txt", np.eye(4)),
                         ("extrinsic_depth.txt", np.eye(4))):
            (self.seq / "intrinsic" / fname).write_text(_matrix_lines(M))

    def write_frame(self, i: int, rgb: np.ndarray, r: RenderOutput) -> None:
        """Write frame i's images: JPEG colour, uint16 depth in mm, uint16 NYU40 labels."""
        ok = cv2.imwrite(str(self.seq / "color" / f"{i}.jpg"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                         [cv2.IMWRITE_JPEG_QUALITY, self.quality])
        if not ok:
            raise OSError(f"cannot write {self.seq / 'color' / f'{i}.jpg'}")
        scaled = np.rint(r.depth * 1000.0)
        depth = np.where((r.depth > 0) & (scaled <= 65535), scaled, 0).astype(np.uint16)
        _write_png(self.seq / "depth" / f"{i}.png", depth)
        _write_png(self.seq / "label-filt" / f"{i}.png", r.label.astype(np.uint16))

    def finish(self, records: list[FrameRecord], meta: dict) -> Path:
        """Write the per-frame poses, exposure and generator metadata; return the sequence folder."""
        for i, rec in enumerate(records):
            (self.seq / "pose" / f"{i}.txt").write_text(_matrix_lines(rec.T_w_c))
        _write_exposure(self.seq / "exposure_gt.txt", [rec.exposure for rec in records])
        (self.seq / "synthetic.json").write_text(json.dumps(meta, indent=1))
        return self.seq


def _write_exposure(path: Path, exposure: list[tuple[float, float]]) -> None:
    """exposure_gt.txt: 'a_i b_i' per frame, with I_written = a_i * I + b_i (+ noise) on [0, 1] intensities."""
    path.write_text("".join(f"{a:.9f} {b:.9f}\n" for a, b in exposure))
