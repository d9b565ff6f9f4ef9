"""ScanNet export reader: ``color/N.jpg``, ``depth/N.png`` (uint16 mm), ``pose/N.txt`` (4x4 camera-to-world, some
all -inf), ``intrinsic/intrinsic_{color,depth}.txt`` (4x4), ``label-filt/N.png`` (ScanNet ids -> NYU40 through
``scannetv2-labels.combined.tsv`` -> ScanNet-20 indices). Frame numbers are unpadded and sorted numerically.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..labels import SCANNET20, nyu40_to_scannet20
from .base import (
    HOMOGENEOUS_ROW_TOLERANCE,
    Dataset,
    Frame,
    Sequence,
    SequenceInfo,
    check_intrinsics,
    check_rotations,
    data_lines,
    existing_folder,
    frame_size,
    load_color_gray,
    numbered_files,
    parse_float_row,
    read_image,
    read_label,
    resize_nearest,
    scale_intrinsics,
    self_or_subfolders,
)
from .kitti_odometry import check_size

DEFAULT_SIZE = (240, 320)
DEPTH_DIVISOR = 1000.0  # uint16 millimetres
LABEL_TSV = "scannetv2-labels.combined.tsv"


def read_matrix_rows(path: Path, rows: int, cols: int, what: str = "matrix file",
                     finite: bool = True) -> tuple[np.ndarray, list[int]]:
    """read_matrix and the 1-based line of each row."""
    lines = data_lines(path, what)
    if len(lines) != rows:
        raise DataError(path, f"expected {rows} rows of {cols} numbers, found {len(lines)} rows")
    return np.stack([parse_float_row(s, path, k, cols, finite=finite) for k, s in lines]), [k for k, _ in lines]


def read_matrix(path: Path, rows: int, cols: int, what: str = "matrix file", finite: bool = True) -> np.ndarray:
    """A whitespace-separated rows x cols matrix (one row a line); DataError naming file/line when it does not parse
    or (with ``finite``) holds nan/inf."""
    return read_matrix_rows(path, rows, cols, what, finite)[0]


def read_intrinsics(path: Path) -> np.ndarray:
    """intrinsic_{color,depth}.txt (4x4, finite) -> its 3x3 K; DataError naming file and line when fx or fy <= 0."""
    M, lines = read_matrix_rows(path, 4, 4, "intrinsics file")
    return check_intrinsics(M, path, (lines[0], lines[1]))


def read_pose(path: Path) -> np.ndarray | None:
    """pose/N.txt (4x4 camera-to-world) -> the matrix, or None for ScanNet's invalid poses (any -inf/nan); a valid one
    must end with the row 0 0 0 1 and hold an orthonormal rotation with det > 0 (DataError naming file and line)."""
    T, lines = read_matrix_rows(path, 4, 4, "pose file", finite=False)
    if not np.all(np.isfinite(T)):
        return None
    dev = float(np.abs(T[3] - [0.0, 0.0, 0.0, 1.0]).max())
    if not dev <= HOMOGENEOUS_ROW_TOLERANCE:
        raise DataError(path, f"last row must be 0 0 0 1, found {' '.join(f'{v:g}' for v in T[3])}", lines[3])
    check_rotations(T[None, :3, :3], path, [lines[0]])
    return T


def read_label_map(path: Path) -> np.ndarray:
    """scannetv2-labels.combined.tsv -> LUT raw ScanNet id -> NYU40 id (columns 'id', 'nyu40id'; unknown ids -> 0)."""
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "label mapping file is missing")
    try:
        with path.open(newline="") as fh:
            rows = list(csv.reader(fh, delimiter="\t"))
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(path, f"cannot read label mapping ({exc.__class__.__name__})") from None
    if not rows or "id" not in rows[0] or "nyu40id" not in rows[0]:
        raise DataError(path, "header must name the columns 'id' and 'nyu40id'", 1)
    ci, cn = rows[0].index("id"), rows[0].index("nyu40id")
    pairs = []
    for k, row in enumerate(rows[1:], start=2):
        if not row or not any(c.strip() for c in row):
            continue
        try:
            raw, nyu = int(row[ci]), int(row[cn] or 0)
        except (ValueError, IndexError):
            raise DataError(path, "'id' and 'nyu40id' must be integers", k) from None
        if raw < 0 or not 0 <= nyu <= 40:
            raise DataError(path, f"id {raw} -> nyu40id {nyu} out of range (ids >= 0, nyu40id 0..40)", k)
        pairs.append((raw, nyu))
    lut = np.zeros(max([r for r, _ in pairs], default=0) + 1, dtype=np.uint8)
    for raw, nyu in pairs:
        lut[raw] = nyu
    return lut


def map_labels(raw: np.ndarray, lut: np.ndarray | None) -> np.ndarray:
    """Raw ScanNet ids -> NYU40 (through lut; ids beyond it -> 0; lut None = already NYU40) -> ScanNet-20 indices."""
    ids = raw.astype(np.int64)
    if lut is not None:
        nyu = np.zeros(ids.shape, dtype=np.int64)
        inside = ids < lut.size
        nyu[inside] = lut[ids[inside]]
        ids = nyu
    return nyu40_to_scannet20(ids)


def depth_sample_grid(K_work: np.ndarray, hw: tuple[int, int], K_depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest depth-image pixel (u_d, v_d) = round(K_depth·K_work⁻¹·[u, v, 1]) of every working-res pixel."""
    h, w = hw
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    q = K_depth[:3, :3] @ np.linalg.solve(K_work, pix)
    ud = np.rint(q[0] / q[2]).astype(np.int64).reshape(h, w)
    vd = np.rint(q[1] / q[2]).astype(np.int64).reshape(h, w)
    return ud, vd


def sample_nearest(img: np.ndarray, ud: np.ndarray, vd: np.ndarray) -> np.ndarray:
    """img[vd, ud], 0 where the index falls outside the image."""
    out = np.zeros(ud.shape, dtype=img.dtype)
    inside = (ud >= 0) & (ud < img.shape[1]) & (vd >= 0) & (vd < img.shape[0])
    out[inside] = img[vd[inside], ud[inside]]
    return out


def find_label_tsv(scene: Path, option: str | Path | None) -> Path | None:
    """The label mapping: the option's path (must exist), else the scene folder's or its parent's tsv, else None."""
    if option is not None:
        p = Path(option)
        if not p.is_file():
            raise DataError(p, "label mapping file given as an option does not exist")
        return p
    for p in (scene / LABEL_TSV, scene.parent / LABEL_TSV):
        if p.is_file():
            return p
    return None


class ScanNetSequence(Sequence):
    """One ScanNet scene export folder (``sceneXXXX_YY`` with ``color/``)."""

    kind = "scannet"

    def __init__(self, folder: str | Path, size: tuple[int, int] = DEFAULT_SIZE, label_map: str | Path | None = None):
        self.root = Path(folder)
        self.name = self.root.name
        if not (self.root / "color").is_dir():
            raise DataError(self.root, "not a ScanNet scene: expected a color/ folder")
        self.height, self.width = check_size(size)
        hw = (self.height, self.width)
        self.images = numbered_files(self.root / "color", (".jpg", ".jpeg", ".png"), contiguous=False)
        self.frame_ids = [int(p.stem) for p in self.images]
        n = len(self.images)

        Kc = read_intrinsics(self.root / "intrinsic" / "intrinsic_color.txt")
        self.src_hw = frame_size(self.images)
        self.K = scale_intrinsics(Kc[:3, :3], self.src_hw, hw)
        self.timestamps = np.array(self.frame_ids, dtype=np.float64) / 30.0  # frame number at ScanNet's 30 Hz

        self.depth_dir = self.root / "depth" if (self.root / "depth").is_dir() else None
        kd_path = self.root / "intrinsic" / "intrinsic_depth.txt"
        self.K_depth = read_intrinsics(kd_path) if kd_path.is_file() else None
        self._grid = None

        self.poses = None
        self.valid = np.ones(n, dtype=bool)
        if (self.root / "pose").is_dir():
            poses = np.empty((n, 4, 4))
            for i, fid in enumerate(self.frame_ids):
                T = read_pose(self.root / "pose" / f"{fid}.txt")
                if T is not None:
                    poses[i] = T
                else:
                    poses[i] = np.nan
                    self.valid[i] = False
            self.poses = poses

        self.label_dir = self.root / "label-filt" if (self.root / "label-filt").is_dir() else None
        self.label_tsv = None
        self.label_lut = None
        self.class_names = None
        if self.label_dir is not None:
            self.label_tsv = find_label_tsv(self.root, label_map)
            self.label_lut = read_label_map(self.label_tsv) if self.label_tsv is not None else None
            self.class_names = list(SCANNET20)

    @property
    def has_depth(self) -> bool:
        return self.depth_dir is not None

    @property
    def has_semantics(self) -> bool:
        return self.label_dir is not None

    def _depth(self, fid: int) -> np.ndarray:
        """Depth in metres on the working colour grid: resampled through K_depth·K⁻¹ when intrinsic_depth is known."""
        path = self.depth_dir / f"{fid}.png"
        img = read_image(path)
        if img.ndim != 2 or img.dtype not in (np.uint16, np.uint8):
            raise DataError(path, f"depth image must be single-channel uint16, found {img.dtype} with shape "
                                  f"{img.shape}")
        if self.K_depth is None:
            d = resize_nearest(img, (self.height, self.width))
        else:
            if self._grid is None:
                self._grid = depth_sample_grid(self.K, (self.height, self.width), self.K_depth)
            d = sample_nearest(img, *self._grid)
        return d.astype(np.float32) / np.float32(DEPTH_DIVISOR)

    def _load(self, i: int) -> Frame:
        path = self.images[i]
        fid = self.frame_ids[i]
        color, gray = load_color_gray(path, (self.height, self.width))
        valid = bool(self.valid[i])
        T = self.poses[i].copy() if (self.poses is not None and valid) else None
        depth = self._depth(fid) if self.depth_dir is not None else None
        sem = None
        if self.label_dir is not None:
            sem = map_labels(read_label(self.label_dir / f"{fid}.png", (self.height, self.width)), self.label_lut)
        return Frame(index=i, timestamp=float(self.timestamps[i]), color=color, gray=gray, K=self.K.copy(), T_w_c=T,
                     depth=depth, semantics=sem, valid=valid, path=path)

    def info(self) -> SequenceInfo:
        inf = super().info()
        inf.extra.update({
            "source_width": int(self.src_hw[1]),
            "source_height": int(self.src_hw[0]),
            "invalid_poses": int((~self.valid).sum()),
            "depth_registration": "K_depth·K_color⁻¹" if self.K_depth is not None else "same field of view (resized)",
            "label_map": (str(self.label_tsv) if self.label_tsv is not None
                          else ("nyu40 ids" if self.label_dir else None)),
            "timestamps": "frame number / 30 Hz",
        })
        return inf


class ScanNetDataset(Dataset):
    """One ScanNet scene folder, or a folder of scene folders."""

    kind = "scannet"

    def __init__(self, root: str | Path, size: tuple[int, int] = DEFAULT_SIZE, label_map: str | Path | None = None):
        self.root = existing_folder(root)
        self.size = check_size(size)
        self.label_map = label_map
        self.folders = self_or_subfolders(self.root, lambda p: (p / "color").is_dir())
        if not self.folders:
            raise DataError(self.root, "not a ScanNet folder: expected color/ here or in scene subfolders")

    def _open(self, name: str, folder: Path) -> ScanNetSequence:
        return ScanNetSequence(folder, self.size, self.label_map)
