"""Dataset readers: one module per layout (kitti_odometry, kitti_raw, scannet, tum_rgbd), all behind ``Sequence``.

``open_dataset(root)`` detects the layout from the folder; readers are imported lazily so that importing this
package (which ``trajectory_io`` does through ``datasets.base``) stays cheap and free of import cycles.
"""

from __future__ import annotations

import importlib
from pathlib import Path

from ..errors import ConfigError, DataError
from .base import Dataset, Frame, Sequence, SequenceInfo

DATASET_KINDS = ("kitti_odometry", "kitti_raw", "scannet", "tum")

_DEFAULT_SIZES = {
    "kitti_odometry": (128, 416),
    "kitti_raw": (128, 416),
    "scannet": (240, 320),
    "tum": (240, 320),
}
_READERS = {
    "kitti_odometry": ("kitti_odometry", "KittiOdometryDataset", ("camera", "apply_camera_offset")),
    "kitti_raw": ("kitti_raw", "KittiRawDataset", ("camera",)),
    "scannet": ("scannet", "ScanNetDataset", ("label_map",)),
    "tum": ("tum_rgbd", "TumRgbdDataset", ("intrinsics", "max_difference")),
}
_LAZY = {
    "KittiOdometryDataset": "kitti_odometry", "KittiOdometrySequence": "kitti_odometry",
    "KittiRawDataset": "kitti_raw", "KittiRawSequence": "kitti_raw", "eigen_test_drives": "kitti_raw",
    "eigen_test_files": "kitti_raw",
    "ScanNetDataset": "scannet", "ScanNetSequence": "scannet",
    "TumRgbdDataset": "tum_rgbd", "TumRgbdSequence": "tum_rgbd",
}

__all__ = ["DATASET_KINDS", "Dataset", "Frame", "Sequence", "SequenceInfo", "default_size", "detect_kind",
           "open_dataset", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def default_size(kind: str) -> tuple[int, int]:
    """Working resolution (height, width) of a kind: KITTI 128x416 (SfMLearner), ScanNet and TUM 240x320."""
    if kind not in _DEFAULT_SIZES:
        raise ConfigError(f"unknown dataset kind {kind!r} (use one of {', '.join(DATASET_KINDS)})")
    return _DEFAULT_SIZES[kind]


def _is_kitti_raw_date(p: Path) -> bool:
    return (p / "calib_cam_to_cam.txt").is_file() and any(c.is_dir() and "_drive_" in c.name for c in p.iterdir())


def _subdirs(root: Path) -> list[Path]:
    return sorted(p for p in root.iterdir() if p.is_dir())


def detect_kind(root: str | Path) -> str:
    """The layout of a dataset folder: sequences/ -> kitti_odometry; DATE/calib_cam_to_cam.txt + drives -> kitti_raw;
    color/ -> scannet; rgb.txt -> tum (each here or one level down); DataError naming the folder otherwise."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(root, "dataset folder does not exist")
    if (root / "sequences").is_dir():
        return "kitti_odometry"
    if _is_kitti_raw_date(root):
        return "kitti_raw"
    if (root / "color").is_dir():
        return "scannet"
    if (root / "rgb.txt").is_file():
        return "tum"
    subs = _subdirs(root)
    if any(_is_kitti_raw_date(p) for p in subs):
        return "kitti_raw"
    if any((p / "color").is_dir() for p in subs):
        return "scannet"
    if any((p / "rgb.txt").is_file() for p in subs):
        return "tum"
    raise DataError(root, "cannot tell the dataset layout: expected sequences/ (KITTI odometry), "
                          "DATE/calib_cam_to_cam.txt with DATE_drive_XXXX_sync/ (KITTI raw), color/ (ScanNet scene) "
                          "or rgb.txt (TUM RGB-D), here or in its subfolders")


def open_dataset(root: str | Path, kind: str | None = None, size: tuple[int, int] | None = None, **options) -> Dataset:
    """Open a dataset folder as ``kind`` (detected when None) at working resolution ``size`` = (height, width)
    (default_size(kind) when None); options go to the reader (unknown ones raise ConfigError)."""
    root = Path(root)
    if kind is None:
        kind = detect_kind(root)
    if kind not in _READERS:
        raise ConfigError(f"unknown dataset kind {kind!r} (use one of {', '.join(DATASET_KINDS)})")
    if not root.is_dir():
        raise DataError(root, "dataset folder does not exist")
    module, cls, allowed = _READERS[kind]
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ConfigError(f"unknown option(s) for {kind}: {', '.join(unknown)} "
                          f"(allowed: {', '.join(allowed) or 'none'})")
    reader = getattr(importlib.import_module(f".{module}", __name__), cls)
    return reader(root, size=default_size(kind) if size is None else size, **options)
