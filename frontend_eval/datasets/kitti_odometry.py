"""KITTI odometry reader: ``sequences/XX/{image_0,image_2}/NNNNNN.png``, ``calib.txt``, ``times.txt``, ``poses/XX.txt``.

Poses are the file's rows: camera 0 to world. SfMLearner's evaluation uses them unchanged for camera 2's images,
ignoring cam2's ~6 cm offset (P2[0,3]/P2[0,0]); ``apply_camera_offset=True`` right-multiplies each pose by
T_c0_ck = [I | -K⁻¹·Pk[:,3]] to get the chosen camera's own pose instead.

Ground-truth folders our synthetic generator writes are read when present: ``depth_gt/`` (uint16, metres x 256,
0 = none), ``semantic_gt/`` (uint8 Cityscapes trainId, 255 = ignore), ``dynamic_gt/`` (uint8, 255 = moving).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from ..errors import ConfigError, DataError
from ..labels import CITYSCAPES19, IGNORE_LABEL
from ..trajectory_io import read_kitti_poses
from .base import (
    Dataset,
    Frame,
    Sequence,
    SequenceInfo,
    check_intrinsics,
    data_lines,
    frame_size,
    load_color_gray,
    numbered_files,
    parse_float_row,
    read_depth,
    read_label,
    scale_intrinsics,
)

DEFAULT_SIZE = (128, 416)
KITTI_FRAME_PERIOD_S = 0.1  # KITTI records at about 10 Hz


def read_calib(path: Path, text_keys: tuple[str, ...] = ()) -> dict[str, tuple[np.ndarray, int]]:
    """A KITTI calibration file, 'key: numbers' a line -> {key: (values, 1-based line)}; keys in text_keys are
    skipped."""
    path = Path(path)
    out: dict[str, tuple[np.ndarray, int]] = {}
    for k, s in data_lines(path, "calibration file"):
        key, sep, rest = s.partition(":")
        if not sep or not key.strip() or " " in key.strip():
            raise DataError(path, f"expected 'key: numbers', found {s[:60]!r}", k)
        key = key.strip()
        if key in text_keys:
            continue
        out[key] = (parse_float_row(rest, path, k), k)
    return out


def calib_matrix(calib: dict[str, tuple[np.ndarray, int]], key: str, path: Path, shape: tuple[int, int]) -> np.ndarray:
    """calib[key] reshaped row-major to ``shape``; DataError naming the file (and line) when absent or the wrong
    size."""
    if key not in calib:
        raise DataError(path, f"no {key!r} entry (found: {', '.join(calib) or 'none'})")
    vals, line = calib[key]
    n = shape[0] * shape[1]
    if vals.size != n:
        raise DataError(path, f"{key} must have {n} numbers, found {vals.size}", line)
    return vals.reshape(shape)


def projection_matrix(calib: dict[str, tuple[np.ndarray, int]], key: str, path: Path) -> np.ndarray:
    """The 3x4 projection calib[key] after checking its intrinsics (fx, fy > 0; DataError naming file and line)."""
    P = calib_matrix(calib, key, path, (3, 4))
    line = calib[key][1]
    check_intrinsics(P[:3, :3], path, (line, line))
    return P


def camera_offset(P: np.ndarray) -> np.ndarray:
    """T_ck_c0 = [I | t] with t = K⁻¹·P[:,3] for a rectified projection P = K·[I | t] (x_ck = x_c0 + t)."""
    T = np.eye(4)
    T[:3, 3] = np.linalg.solve(P[:3, :3], P[:3, 3])
    return T


def read_times(path: Path, n: int) -> np.ndarray:
    """``times.txt``: one timestamp in seconds a line; DataError naming file/line when unparsable or fewer than n."""
    rows = [(k, parse_float_row(s, path, k, 1)[0]) for k, s in data_lines(path, "timestamp file")]
    if len(rows) < n:
        raise DataError(path, f"{len(rows)} timestamps for {n} frames")
    return np.array([t for _, t in rows[:n]], dtype=np.float64)


def default_timestamps(n: int, path: Path) -> np.ndarray:
    """t_i = 0.1·i (KITTI's ~10 Hz), with a UserWarning naming the absent timestamp file."""
    warnings.warn(f"{path} not found: assuming 10 Hz (t = 0.1 s x frame index)", UserWarning, stacklevel=3)
    return KITTI_FRAME_PERIOD_S * np.arange(n, dtype=np.float64)


def check_size(size) -> tuple[int, int]:
    """Working resolution (height, width) as two positive ints; ConfigError otherwise."""
    try:
        h, w = (int(v) for v in size)
    except (TypeError, ValueError):
        raise ConfigError(f"size must be (height, width), got {size!r}") from None
    if h <= 0 or w <= 0:
        raise ConfigError(f"size must be positive, got {size!r}")
    return h, w


def check_camera(camera) -> str | int:
    """camera option: 'auto' or a KITTI camera number 0..3 (ints or digit strings)."""
    if camera == "auto":
        return camera
    try:
        k = int(camera)
    except (TypeError, ValueError):
        raise ConfigError(f"camera must be 'auto', 0, 1, 2 or 3, got {camera!r}") from None
    if k not in (0, 1, 2, 3):
        raise ConfigError(f"camera must be 'auto', 0, 1, 2 or 3, got {camera!r}")
    return k


def pick_camera(folder: Path, camera: str | int, pattern: str) -> int:
    """'auto' -> colour camera 2 if its folder exists else gray camera 0; an explicit camera must exist."""
    if camera == "auto":
        for k in (2, 0):
            if (folder / pattern.format(k)).is_dir():
                return k
        raise DataError(folder, f"no image folder: expected {pattern.format(2)} or {pattern.format(0)}")
    if not (folder / pattern.format(camera)).is_dir():
        raise DataError(folder / pattern.format(camera), f"camera {camera} requested but its image folder is missing")
    return int(camera)


class GroundTruthFolders:
    """Optional per-frame depth/semantic/dynamic PNGs beside the images, named by the image's stem."""

    def __init__(self, folder: Path, hw: tuple[int, int], depth_divisor: float = 256.0):
        self.hw = hw
        self.depth_divisor = depth_divisor
        self.depth_dir = folder / "depth_gt" if (folder / "depth_gt").is_dir() else None
        self.semantic_dir = folder / "semantic_gt" if (folder / "semantic_gt").is_dir() else None
        self.dynamic_dir = folder / "dynamic_gt" if (folder / "dynamic_gt").is_dir() else None

    def load(self, stem: str) -> dict:
        """depth (float32 m), semantics (uint8 trainId, others -> 255), dynamic (bool) for one frame; None where
        absent."""
        out: dict = {"depth": None, "semantics": None, "dynamic": None}
        if self.depth_dir is not None:
            out["depth"] = read_depth(self.depth_dir / f"{stem}.png", self.depth_divisor, self.hw)
        if self.semantic_dir is not None:
            lab = read_label(self.semantic_dir / f"{stem}.png", self.hw)
            sem = lab.astype(np.uint8)
            sem[(lab >= len(CITYSCAPES19)) & (lab != IGNORE_LABEL)] = IGNORE_LABEL
            out["semantics"] = sem
        if self.dynamic_dir is not None:
            out["dynamic"] = read_label(self.dynamic_dir / f"{stem}.png", self.hw) > 127
        return out


class KittiOdometrySequence(Sequence):
    """One KITTI odometry sequence folder (``sequences/XX``), with its pose file when given."""

    kind = "kitti_odometry"

    def __init__(
        self,
        folder: str | Path,
        pose_file: str | Path | None = None,
        size: tuple[int, int] = DEFAULT_SIZE,
        camera: str | int = "auto",
        apply_camera_offset: bool = False,
    ):
        self.root = Path(folder)
        self.name = self.root.name
        if not self.root.is_dir():
            raise DataError(self.root, "sequence folder does not exist")
        self.height, self.width = check_size(size)
        self.camera = pick_camera(self.root, check_camera(camera), "image_{}")
        self.image_dir = self.root / f"image_{self.camera}"
        self.images = numbered_files(self.image_dir, (".png",), contiguous=True)
        n = len(self.images)

        calib_path = self.root / "calib.txt"
        P = projection_matrix(read_calib(calib_path), f"P{self.camera}", calib_path)
        self.P = P
        self.src_hw = frame_size(self.images)
        self.K = scale_intrinsics(P[:3, :3], self.src_hw, (self.height, self.width))

        times_path = self.root / "times.txt"
        self.timestamps = read_times(times_path, n) if times_path.is_file() else default_timestamps(n, times_path)

        self.pose_file = Path(pose_file) if pose_file is not None else None
        self.poses = None
        if self.pose_file is not None and self.pose_file.is_file():
            poses = read_kitti_poses(self.pose_file)
            if len(poses) < n:
                raise DataError(self.pose_file, f"{len(poses)} pose rows for {n} frames in {self.image_dir}")
            if len(poses) > n:
                warnings.warn(f"{self.pose_file}: {len(poses)} pose rows for {n} frames; using the first {n}",
                              UserWarning, stacklevel=2)
            poses = poses[:n]
            if apply_camera_offset:
                poses = poses @ np.linalg.inv(camera_offset(P))
            self.poses = poses
        self.apply_camera_offset = bool(apply_camera_offset) and self.poses is not None
        self.valid = np.ones(n, dtype=bool)
        self.gt = GroundTruthFolders(self.root, (self.height, self.width), 256.0)
        self.class_names = list(CITYSCAPES19) if self.gt.semantic_dir is not None else None

    @property
    def has_depth(self) -> bool:
        return self.gt.depth_dir is not None

    @property
    def has_semantics(self) -> bool:
        return self.gt.semantic_dir is not None

    def _load(self, i: int) -> Frame:
        path = self.images[i]
        color, gray = load_color_gray(path, (self.height, self.width))
        T = None if self.poses is None else self.poses[i].copy()
        return Frame(index=i, timestamp=float(self.timestamps[i]), color=color, gray=gray, K=self.K.copy(), T_w_c=T,
                     valid=True, path=path, **self.gt.load(path.stem))

    def info(self) -> SequenceInfo:
        inf = super().info()
        inf.extra.update({
            "camera": self.image_dir.name,
            "source_width": int(self.src_hw[1]),
            "source_height": int(self.src_hw[0]),
            "pose_source": str(self.pose_file) if self.poses is not None else None,
            "pose_frame": f"camera {self.camera}" if self.apply_camera_offset else "camera 0 (as in the pose file)",
        })
        return inf


class KittiOdometryDataset(Dataset):
    """A KITTI odometry root: ``sequences/XX/`` and optionally ``poses/XX.txt``."""

    kind = "kitti_odometry"

    def __init__(self, root: str | Path, size: tuple[int, int] = DEFAULT_SIZE, camera: str | int = "auto",
                 apply_camera_offset: bool = False):
        self.root = Path(root)
        if not (self.root / "sequences").is_dir():
            raise DataError(self.root, "not a KITTI odometry root: expected a sequences/ folder")
        self.size = check_size(size)
        self.camera = check_camera(camera)
        self.apply_camera_offset = apply_camera_offset
        self.folders = {p.name: p for p in (self.root / "sequences").iterdir() if p.is_dir()}

    def _open(self, name: str, folder: Path) -> KittiOdometrySequence:
        return KittiOdometrySequence(folder, self.root / "poses" / f"{name}.txt", self.size, self.camera,
                                     self.apply_camera_offset)
