"""The one Sequence interface every reader implements, and the image helpers the readers share.

Conventions (the whole package keeps them):
- images are resized to a *working resolution* ``(height, width)``; intrinsics ``K`` are scaled to it the way
  SfMLearner's data preparation does (fx, cx by W/W0; fy, cy by H/H0);
- ``color`` is float32 RGB in [0, 1], shape (H, W, 3); ``gray`` is float32 in [0, 1], shape (H, W);
- poses are camera-to-world 4x4 float64 (``T_w_c``); a frame without a ground-truth pose has ``T_w_c = None``;
- ``depth`` is float32 metres, 0 where there is no measurement; ``semantics`` is uint8 class index in the
  sequence's label set (``class_names``), 255 = ignore; ``dynamic`` is bool, True on independently moving objects.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..errors import DataError
from ..labels import IGNORE_LABEL  # noqa: F401  (re-exported for the readers)
from .image_header import read_header_size

# Largest max|R^T R - I| accepted for a pose's rotation. Measured: KITTI ground truth, printed with 6-7 significant
# digits, reaches 2.0e-7 (kitti_odometry_sample/poses/turn_51.txt) and 1.6e-7 (kitti_odometry_07/poses/07.txt);
# the synthetic generator's poses 1.1e-10 (street, %.9e) and 1.2e-9 (room, %.9g). 1e-3 leaves a margin of 5000x
# over the real files and still rejects any real mistake (a row scaled by 1.001 gives 2e-3, a scale of 2 gives 3).
ROTATION_TOLERANCE = 1e-3
# Largest deviation of a 4x4 pose's last row from 0 0 0 1 (every writer prints those numbers exactly).
HOMOGENEOUS_ROW_TOLERANCE = 1e-6


@dataclass(frozen=True)
class Frame:
    """One frame at the working resolution, with whatever ground truth the dataset has."""

    index: int
    timestamp: float
    color: np.ndarray
    gray: np.ndarray
    K: np.ndarray
    T_w_c: np.ndarray | None = None
    depth: np.ndarray | None = None
    semantics: np.ndarray | None = None
    dynamic: np.ndarray | None = None
    valid: bool = True
    path: Path | None = None


@dataclass
class SequenceInfo:
    """What ``frontend-eval info`` reports for one sequence."""

    name: str
    frames: int
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    has_poses: bool
    has_depth: bool
    has_semantics: bool
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        d = {
            "name": self.name,
            "frames": int(self.frames),
            "width": int(self.width),
            "height": int(self.height),
            "fx": float(self.fx),
            "fy": float(self.fy),
            "cx": float(self.cx),
            "cy": float(self.cy),
            "has_poses": bool(self.has_poses),
            "has_depth": bool(self.has_depth),
            "has_semantics": bool(self.has_semantics),
        }
        d.update(self.extra)
        return d


class Sequence(abc.ABC):
    """A sequence of frames read lazily from disk; metadata (intrinsics, poses, timestamps) is parsed once.

    Subclasses set, in ``__init__``: ``name``, ``kind``, ``root`` (the sequence folder), ``height``, ``width``,
    ``K`` (3x3 at the working resolution), ``timestamps`` (N,), ``poses`` ((N, 4, 4) camera-to-world or None;
    rows of an invalid frame are NaN), ``valid`` ((N,) bool), ``class_names`` (list or None), and implement
    ``_load(i) -> Frame``.
    """

    name: str
    kind: str
    root: Path
    height: int
    width: int
    K: np.ndarray
    timestamps: np.ndarray
    poses: np.ndarray | None
    valid: np.ndarray
    class_names: list[str] | None = None

    def __len__(self) -> int:
        return len(self.timestamps)

    def __getitem__(self, i: int) -> Frame:
        n = len(self)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"frame {i} out of range for sequence {self.name!r} with {n} frames")
        return self._load(i)

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]

    def gray(self, i: int) -> np.ndarray:
        """Only the gray image of frame ``i`` (float32 in [0, 1], working size; equal to ``self[i].gray``): what the
        front-end reads per frame, without decoding the colour image's RGB copy or any ground truth."""
        n = len(self)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"frame {i} out of range for sequence {self.name!r} with {n} frames")
        images = getattr(self, "images", None)
        if images is None:
            return self._load(i).gray
        return load_gray(images[i], (self.height, self.width))

    @abc.abstractmethod
    def _load(self, i: int) -> Frame:
        """Read frame ``i`` from disk."""

    @property
    def has_poses(self) -> bool:
        return self.poses is not None

    @property
    def has_depth(self) -> bool:
        return False

    @property
    def has_semantics(self) -> bool:
        return False

    def info(self) -> SequenceInfo:
        return SequenceInfo(
            name=self.name,
            frames=len(self),
            width=self.width,
            height=self.height,
            fx=float(self.K[0, 0]),
            fy=float(self.K[1, 1]),
            cx=float(self.K[0, 2]),
            cy=float(self.K[1, 2]),
            has_poses=self.has_poses,
            has_depth=self.has_depth,
            has_semantics=self.has_semantics,
        )

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r}: {len(self)} frames at {self.height}x{self.width}>"


class Dataset(abc.ABC):
    """A dataset folder: one or more named sequences of one kind, each in its own folder (``folders``, found once
    by the subclass's __init__); ``_open`` makes the Sequence of one of them."""

    kind: str
    root: Path
    folders: dict[str, Path]

    @property
    def sequence_names(self) -> list[str]:
        """Names of the sequences under the root, sorted."""
        return sorted(self.folders)

    def sequence(self, name: str) -> Sequence:
        """Open one sequence by name (raises DataError naming the folder when it does not exist)."""
        if name not in self.folders:
            raise self._unknown(name)
        return self._open(name, self.folders[name])

    @abc.abstractmethod
    def _open(self, name: str, folder: Path) -> Sequence:
        """The Sequence in ``folder``."""

    def sequences(self) -> list[Sequence]:
        return [self.sequence(n) for n in self.sequence_names]

    def _unknown(self, name: str) -> DataError:
        return DataError(self.root, f"no sequence {name!r} here (found: {', '.join(self.sequence_names) or 'none'})")


# ----------------------------------------------------------------------------------------------------------------
# Shared helpers for the readers


def existing_folder(root: str | Path) -> Path:
    """``root`` as a Path; DataError naming it when it is not a folder."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(root, "folder does not exist")
    return root


def self_or_subfolders(root: Path, is_sequence) -> dict[str, Path]:
    """{root.name: root} when ``is_sequence(root)``, else every direct subfolder for which it holds, by name."""
    if is_sequence(root):
        return {root.name: root}
    return {p.name: p for p in root.iterdir() if p.is_dir() and is_sequence(p)}


def scale_intrinsics(K: np.ndarray, src_hw: tuple[int, int], dst_hw: tuple[int, int]) -> np.ndarray:
    """K at the working resolution: fx, cx scaled by W/W0 and fy, cy by H/H0 (SfMLearner's convention)."""
    sy = dst_hw[0] / src_hw[0]
    sx = dst_hw[1] / src_hw[1]
    K2 = np.array(K, dtype=np.float64, copy=True)[:3, :3]
    K2[0, 0] *= sx
    K2[0, 2] *= sx
    K2[1, 1] *= sy
    K2[1, 2] *= sy
    K2[0, 1] *= sx
    return K2


def read_image(path: Path, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    """cv2.imread that raises DataError naming the file when it is missing or unreadable."""
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "image file is missing")
    img = cv2.imread(str(path), flags)
    if img is None:
        raise DataError(path, "cannot decode image (corrupt or not an image)")
    return img


def _read_8bit_resized(path: Path, hw: tuple[int, int]) -> np.ndarray:
    """An 8-bit image (gray or BGR, alpha dropped) at ``hw`` (INTER_AREA when shrinking both ways)."""
    img = read_image(path, cv2.IMREAD_UNCHANGED)
    if img.dtype != np.uint8:
        if img.dtype == np.uint16:
            img = (img / 257.0).round().astype(np.uint8)
        else:
            raise DataError(path, f"unsupported image dtype {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[:, :, :3]
    h, w = hw
    if img.shape[0] != h or img.shape[1] != w:
        interp = cv2.INTER_AREA if (img.shape[0] > h and img.shape[1] > w) else cv2.INTER_LINEAR
        img = cv2.resize(img, (w, h), interpolation=interp)
    return img


def _gray_of(img: np.ndarray) -> np.ndarray:
    """float32 gray in [0, 1] of an 8-bit gray or BGR image."""
    g = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    return g.astype(np.float32) / 255.0


def load_color_gray(path: Path, hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Read an 8-bit image (colour or gray) and return RGB and gray float32 in [0, 1] at ``hw`` (INTER_AREA)."""
    img = _read_8bit_resized(path, hw)
    gray = _gray_of(img)
    if img.ndim == 2:
        color = np.repeat(gray[:, :, None], 3, axis=2)
    else:
        color = cv2.cvtColor(img, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0
    return color, gray


def load_gray(path: Path, hw: tuple[int, int]) -> np.ndarray:
    """The gray image of load_color_gray alone (the same numbers, without the colour copy)."""
    return _gray_of(_read_8bit_resized(path, hw))


def resize_nearest(arr: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize for depth and label maps (never blends values across edges)."""
    h, w = hw
    if arr.shape[0] == h and arr.shape[1] == w:
        return arr
    return cv2.resize(arr, (w, h), interpolation=cv2.INTER_NEAREST)


def image_size(path: Path) -> tuple[int, int]:
    """(height, width) of an image file, read once (raises DataError naming the file)."""
    img = read_image(path, cv2.IMREAD_UNCHANGED)
    return int(img.shape[0]), int(img.shape[1])


def header_or_decoded_size(path: Path) -> tuple[int, int]:
    """(height, width) from the PNG/JPEG header when it is sound, else from one full decode (DataError naming the
    file when it is missing or does not decode)."""
    hw = read_header_size(path)
    return hw if hw is not None else image_size(path)


def frame_size(images: list[Path]) -> tuple[int, int]:
    """(height, width) of frame 0, after checking (from headers) that every frame's image has that size; DataError
    naming the first frame of another size with both sizes. Missing files other than frame 0's are left to the
    frame's read."""
    hw0 = header_or_decoded_size(images[0])
    for path in images[1:]:
        hw = read_header_size(path)
        if hw is None:
            if not Path(path).is_file():
                continue
            hw = image_size(path)
        if hw != hw0:
            raise DataError(path, f"image is {hw[0]}x{hw[1]} (HxW) but frame 0 ({Path(images[0]).name}) is "
                                  f"{hw0[0]}x{hw0[1]}: every frame of a sequence must have one size")
    return hw0


def parse_float_row(text: str, path: Path, line: int, n: int | None = None, finite: bool = True) -> np.ndarray:
    """Parse whitespace-separated floats; DataError naming file and line when it does not parse, count != n, or
    (with ``finite``, the default) a number is nan/inf."""
    tokens = text.split()
    try:
        vals = np.array([float(t) for t in tokens], dtype=np.float64)
    except ValueError:
        raise DataError(path, f"cannot parse numbers from {text.strip()[:60]!r}", line) from None
    if n is not None and vals.size != n:
        raise DataError(path, f"expected {n} numbers, found {vals.size}", line)
    if finite and not np.all(np.isfinite(vals)):
        j = int(np.flatnonzero(~np.isfinite(vals))[0])
        raise DataError(path, f"non-finite number {tokens[j]!r} (number {j + 1} of the line)", line)
    return vals


def check_intrinsics(K: np.ndarray, path: Path, lines: tuple[int | None, int | None] = (None, None)) -> np.ndarray:
    """K[:3, :3] when its focal lengths fx = K[0,0] and fy = K[1,1] are positive; DataError naming the file and
    the line (``lines``: of fx, of fy) otherwise."""
    K = np.asarray(K, dtype=np.float64)[:3, :3]
    for name, value, line in (("fx", K[0, 0], lines[0]), ("fy", K[1, 1], lines[1])):
        if not value > 0:
            raise DataError(path, f"intrinsics: {name} must be > 0, found {value:g}", line)
    return K


def rotation_deviation(R: np.ndarray) -> np.ndarray:
    """max|R^T R - I| of each 3x3 matrix in R (..., 3, 3)."""
    R = np.asarray(R, dtype=np.float64)
    return np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-2, -1))


def check_rotations(R: np.ndarray, path: Path, lines: list[int | None], tol: float = ROTATION_TOLERANCE) -> None:
    """DataError naming the file and line of the first of the rotations R (N, 3, 3) with max|R^T R - I| > tol or
    det(R) <= 0 (``lines[i]``: the line of R[i])."""
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    dev = rotation_deviation(R)
    det = np.linalg.det(R)
    bad = np.flatnonzero(~(dev <= tol) | ~(det > 0))
    if bad.size:
        i = int(bad[0])
        if not dev[i] <= tol:
            raise DataError(path, f"rotation is not orthonormal: max|R^T R - I| = {dev[i]:.3g} > tolerance {tol:g}",
                            lines[i])
        raise DataError(path, f"rotation has det(R) = {det[i]:.6g}, not > 0 (a reflection)", lines[i])


def pose_from_3x4_row(row: np.ndarray) -> np.ndarray:
    """A KITTI pose row (12 numbers, row-major 3x4) as a 4x4 matrix."""
    T = np.eye(4)
    T[:3, :4] = row.reshape(3, 4)
    return T


def data_lines(path: Path, what: str = "file"):
    """(1-based line number, stripped text) of every non-empty, non-'#' line; DataError naming the file when
    unreadable."""
    path = Path(path)
    if not path.is_file():
        raise DataError(path, f"{what} is missing")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(path, f"cannot read {what} as text ({exc.__class__.__name__})") from None
    return [(k, s.strip()) for k, s in enumerate(text.splitlines(), start=1)
            if s.strip() and not s.strip().startswith("#")]


def numbered_files(folder: Path, suffixes: tuple[str, ...] = (".png",), contiguous: bool = True) -> list[Path]:
    """Files named by an integer (NNNNNN.png) in ``folder``, sorted numerically; with ``contiguous`` a gap in
    0..max raises DataError naming the first missing file (zero-padded like its neighbours)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DataError(folder, "image folder is missing")
    found = {}
    for p in folder.iterdir():
        if p.suffix.lower() in suffixes and p.stem.isdigit() and p.is_file():
            found[int(p.stem)] = p
    if not found:
        raise DataError(folder, f"no numbered {'/'.join(suffixes)} files in folder")
    ids = sorted(found)
    if contiguous and len(ids) != ids[-1] + 1:
        missing = next(k for k in range(ids[-1] + 1) if k not in found)
        ref = found[ids[0]]
        raise DataError(folder / f"{missing:0{len(ref.stem)}d}{ref.suffix}",
                        f"image missing from the numbering 0..{ids[-1]}")
    return [found[k] for k in ids]


def read_depth(path: Path, divisor: float, hw: tuple[int, int]) -> np.ndarray:
    """A single-channel integer depth PNG as float32 metres (value / divisor, 0 = no depth) at ``hw`` (nearest)."""
    img = read_image(path, cv2.IMREAD_UNCHANGED)
    if img.ndim != 2 or img.dtype not in (np.uint16, np.uint8):
        raise DataError(path, f"depth image must be single-channel uint16, found {img.dtype} with shape {img.shape}")
    return resize_nearest(img, hw).astype(np.float32) / np.float32(divisor)


def read_label(path: Path, hw: tuple[int, int]) -> np.ndarray:
    """A single-channel integer label PNG (uint8 or uint16) at ``hw``, resized nearest, dtype kept."""
    img = read_image(path, cv2.IMREAD_UNCHANGED)
    if img.ndim != 2 or img.dtype not in (np.uint16, np.uint8):
        raise DataError(path, f"label image must be single-channel uint8/uint16, found {img.dtype} with shape "
                              f"{img.shape}")
    return resize_nearest(img, hw)
