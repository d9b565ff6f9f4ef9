"""TUM RGB-D reader: ``rgb.txt`` / ``depth.txt`` ("timestamp filename" lines), ``groundtruth.txt``
(t tx ty tz qx qy qz qw); depth PNG uint16 / 5000 = metres. Depth and ground truth are associated to each rgb frame
with TUM's associate.py (|Δt| < 0.02 s, greedy by increasing difference, each timestamp used once).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import ConfigError, DataError
from ..trajectory_io import associate, read_tum_trajectory
from .base import (
    Dataset,
    Frame,
    Sequence,
    SequenceInfo,
    check_intrinsics,
    data_lines,
    existing_folder,
    frame_size,
    load_color_gray,
    parse_float_row,
    read_depth,
    scale_intrinsics,
    self_or_subfolders,
)
from .kitti_odometry import check_size

DEFAULT_SIZE = (240, 320)
DEPTH_DIVISOR = 5000.0
MAX_DIFFERENCE_S = 0.02
# TUM's published pinhole intrinsics (fx fy cx cy) at 640x480; ROS default for anything else.
TUM_INTRINSICS = {
    "freiburg1": (517.3, 516.5, 318.6, 255.3),
    "freiburg2": (520.9, 521.0, 325.1, 249.7),
    "freiburg3": (535.4, 539.2, 320.1, 247.6),
    "default": (525.0, 525.0, 319.5, 239.5),
}


def read_file_list(path: Path) -> tuple[np.ndarray, list[str]]:
    """A TUM 'timestamp filename' list (# comments) -> timestamps (N,), filenames; DataError naming file/line when a
    line does not parse or repeats an earlier line's timestamp."""
    ts, names = [], []
    seen: dict[float, int] = {}
    for k, s in data_lines(path, "file list"):
        parts = s.replace(",", " ").split()
        if len(parts) < 2:
            raise DataError(path, f"expected 'timestamp filename', found {s[:60]!r}", k)
        t = float(parse_float_row(parts[0], path, k, 1)[0])
        if t in seen:
            raise DataError(path, f"timestamp {parts[0]} repeats the one on line {seen[t]}", k)
        seen[t] = k
        ts.append(t)
        names.append(parts[1])
    return np.asarray(ts, dtype=np.float64), names


def camera_from_name(name: str) -> str:
    """'freiburg1/2/3' from a folder name containing freiburgN or frN (e.g. rgbd_dataset_freiburg1_xyz), else
    'default'."""
    m = re.search(r"(?:freiburg|fr)([123])(?![0-9])", name.lower())
    return f"freiburg{m.group(1)}" if m else "default"


def read_intrinsics_file(path: Path) -> tuple[float, float, float, float]:
    """calib.txt: first data line 'fx fy cx cy [distortion...]' (finite, fx and fy > 0)."""
    lines = data_lines(path, "calibration file")
    if not lines:
        raise DataError(path, "calibration file is empty (expected 'fx fy cx cy')")
    k, s = lines[0]
    vals = parse_float_row(s, path, k)
    if vals.size < 4:
        raise DataError(path, f"expected 'fx fy cx cy', found {vals.size} numbers", k)
    fx, fy, cx, cy = (float(v) for v in vals[:4])
    check_intrinsics(intrinsic_matrix(fx, fy, cx, cy), path, (k, k))
    return fx, fy, cx, cy


def intrinsic_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """K = [[fx 0 cx] [0 fy cy] [0 0 1]]."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


class TumRgbdSequence(Sequence):
    """One TUM RGB-D sequence folder (with ``rgb.txt``)."""

    kind = "tum"

    def __init__(self, folder: str | Path, size: tuple[int, int] = DEFAULT_SIZE, intrinsics=None,
                 max_difference: float = MAX_DIFFERENCE_S):
        self.root = Path(folder)
        self.name = self.root.name
        if not (self.root / "rgb.txt").is_file():
            raise DataError(self.root, "not a TUM RGB-D sequence: expected rgb.txt")
        self.height, self.width = check_size(size)
        self.timestamps, names = read_file_list(self.root / "rgb.txt")
        if not names:
            raise DataError(self.root / "rgb.txt", "no frames listed")
        self.images = [self.root / f for f in names]
        n = len(self.images)

        if intrinsics is not None:
            try:
                fx, fy, cx, cy = (float(v) for v in intrinsics)
            except (TypeError, ValueError):
                raise ConfigError(f"intrinsics must be (fx, fy, cx, cy), got {intrinsics!r}") from None
            self.intrinsics_source = "option"
        elif (self.root / "calib.txt").is_file():
            fx, fy, cx, cy = read_intrinsics_file(self.root / "calib.txt")
            self.intrinsics_source = "calib.txt"
        else:
            cam = camera_from_name(self.root.name)
            fx, fy, cx, cy = TUM_INTRINSICS[cam]
            self.intrinsics_source = f"{cam} (TUM default)" if cam != "default" else "ROS default"
        self.src_hw = frame_size(self.images)
        self.K = scale_intrinsics(intrinsic_matrix(fx, fy, cx, cy), self.src_hw, (self.height, self.width))

        self.depth_files: list[Path | None] | None = None
        if (self.root / "depth.txt").is_file():
            dts, dnames = read_file_list(self.root / "depth.txt")
            self.depth_files = [None] * n
            for i, j in associate(self.timestamps, dts, max_difference):
                self.depth_files[i] = self.root / dnames[j]

        self.poses = None
        self.valid = np.ones(n, dtype=bool)
        gt = self.root / "groundtruth.txt"
        if gt.is_file():
            gts, gposes = read_tum_trajectory(gt)
            self.poses = np.full((n, 4, 4), np.nan)
            self.valid[:] = False
            for i, j in associate(self.timestamps, gts, max_difference):
                self.poses[i] = gposes[j]
                self.valid[i] = True
        self.class_names = None

    @property
    def has_depth(self) -> bool:
        return self.depth_files is not None

    def _load(self, i: int) -> Frame:
        path = self.images[i]
        hw = (self.height, self.width)
        color, gray = load_color_gray(path, hw)
        depth = None
        if self.depth_files is not None:
            dp = self.depth_files[i]
            depth = read_depth(dp, DEPTH_DIVISOR, hw) if dp is not None else np.zeros(hw, dtype=np.float32)
        valid = bool(self.valid[i])
        T = self.poses[i].copy() if (self.poses is not None and valid) else None
        return Frame(index=i, timestamp=float(self.timestamps[i]), color=color, gray=gray, K=self.K.copy(), T_w_c=T,
                     depth=depth, valid=valid, path=path)

    def info(self) -> SequenceInfo:
        inf = super().info()
        inf.extra.update({
            "source_width": int(self.src_hw[1]),
            "source_height": int(self.src_hw[0]),
            "intrinsics_source": self.intrinsics_source,
            "frames_without_pose": int((~self.valid).sum()),
            "frames_without_depth": (sum(d is None for d in self.depth_files) if self.depth_files is not None
                                     else None),
        })
        return inf


class TumRgbdDataset(Dataset):
    """One TUM RGB-D sequence folder, or a folder of them."""

    kind = "tum"

    def __init__(self, root: str | Path, size: tuple[int, int] = DEFAULT_SIZE, intrinsics=None,
                 max_difference: float = MAX_DIFFERENCE_S):
        self.root = existing_folder(root)
        self.size = check_size(size)
        self.intrinsics = intrinsics
        self.max_difference = float(max_difference)
        self.folders = self_or_subfolders(self.root, lambda p: (p / "rgb.txt").is_file())
        if not self.folders:
            raise DataError(self.root, "not a TUM RGB-D folder: expected rgb.txt here or in sequence subfolders")

    def _open(self, name: str, folder: Path) -> TumRgbdSequence:
        return TumRgbdSequence(folder, self.size, self.intrinsics, self.max_difference)
