"""Precomputed keyframe predictions read from disk (``files:DIR``).

Layout: ``DIR/<sequence name>/`` (or ``DIR`` itself when it holds the frame files), one set of files per frame,
named by the frame's position in the sequence, zero-padded to six digits (``000000`` is ``sequence[0]``):

- inverse depth, the first of these that exists for frame 0 (every frame must then have the same kind):
  ``<frame>_invdepth.npy`` float32 (H, W) 1/m, finite and > 0; ``<frame>_depth.npy`` float32 (H, W) metres, > 0;
  ``<frame>_depth.png`` uint16 (H, W), depth = value / 256 metres (KITTI's convention), no zeros allowed
  (a prior must be dense);
- outlier mask (expected inlier probability), optional: ``<frame>_mask.npy`` float32 (H, W) in [0, 1] or
  ``<frame>_mask.png`` uint8 (value / 255) or uint16 (value / 65535). Missing → all ones, with a warning.
  ``<frame>_conf.npy`` (a depth confidence, as the shared KITTI sample has) is *not* a mask and is ignored unless
  ``mask_from_conf=True``;
- class scores, optional: ``<frame>_probs.npy`` float32 (C, H, W): taken as probabilities when every value is in
  [0, 1] and every pixel sums to 1 (±1e-3), otherwise as logits and passed through a softmax;
- the prediction's own uncertainty, optional: ``<frame>_sigma.npy`` float32 (H, W), finite and > 0, the prior's
  standard deviation of inverse depth as a fraction of it (σ0 / μ0 per pixel); it replaces the config's single
  ``frontend.keyframe.sigma0_ratio`` (a prior that knows where it is good: a sweep's measured pixels beside
  inpainted ones).

Files stored at another size than the sequence's working resolution are resized (bilinear for inverse depth and
mask, bilinear per class then renormalised for probabilities) with a one-time warning; a different aspect ratio
(beyond 2 %) or a wrong number of dimensions is a DataError naming the file.

``write_frame`` writes one frame in this layout (``_invdepth.npy``, ``_mask.npy``, ``_probs.npy`` and
``_sigma.npy``, float32, each file atomically), as ``frontend-eval predict`` stores a network's predictions.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import cv2
import numpy as np

from ..atomic import atomic_write
from ..datasets.base import Sequence
from ..errors import DataError
from .base import FramePrediction, Predictor, softmax

__all__ = ["DEPTH_KINDS", "FilesPredictor", "SIGMA_KIND", "frame_files", "read_class_probs", "read_inv_depth",
           "read_mask", "read_sigma_ratio", "resize_map", "save_npy", "write_frame"]

DEPTH_KINDS = ("_invdepth.npy", "_depth.npy", "_depth.png")
MASK_KINDS = ("_mask.npy", "_mask.png")
PROBS_KIND = "_probs.npy"
SIGMA_KIND = "_sigma.npy"
PNG_DEPTH_DIVISOR = 256.0


def _load_npy(path: Path) -> np.ndarray:
    """np.load of one array; DataError naming the file when missing or unreadable."""
    if not path.is_file():
        raise DataError(path, "prediction file is missing")
    try:
        return np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise DataError(path, f"cannot read as a .npy array ({exc.__class__.__name__}: {exc})") from None


def _load_png(path: Path) -> np.ndarray:
    """A single-channel 8/16-bit PNG as stored; DataError naming the file otherwise."""
    if not path.is_file():
        raise DataError(path, "prediction file is missing")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DataError(path, "cannot decode image (corrupt or not an image)")
    if img.ndim != 2 or img.dtype not in (np.uint8, np.uint16):
        raise DataError(path, f"expected a single-channel uint8/uint16 PNG, found {img.dtype} with shape {img.shape}")
    return img


def _check_2d(a: np.ndarray, path: Path) -> np.ndarray:
    """The array as float32 (H, W) (a leading or trailing singleton axis is dropped); DataError otherwise."""
    a = np.asarray(a)
    if a.ndim == 3 and 1 in (a.shape[0], a.shape[-1]):
        a = a.reshape(a.shape[:2] if a.shape[-1] == 1 else a.shape[1:])
    if a.ndim != 2 or a.size == 0:
        raise DataError(path, f"expected an (H, W) array, found shape {a.shape}")
    if not np.issubdtype(a.dtype, np.number):
        raise DataError(path, f"expected a numeric array, found dtype {a.dtype}")
    return a.astype(np.float32)


def read_inv_depth(path: Path) -> np.ndarray:
    """Inverse depth (H, W) float32 1/m from an _invdepth.npy, _depth.npy or _depth.png file (value/256 m)."""
    path = Path(path)
    if path.name.endswith(".png"):
        depth = _load_png(path).astype(np.float32) / np.float32(PNG_DEPTH_DIVISOR)
        if (depth <= 0).any():
            raise DataError(path, f"{int((depth <= 0).sum())} pixels hold 0 (no depth): a depth prior must be dense")
        return (1.0 / depth).astype(np.float32)
    a = _check_2d(_load_npy(path), path)
    what = "inverse depth" if path.name.endswith("_invdepth.npy") else "depth"
    bad = ~np.isfinite(a) | (a <= 0)
    if bad.any():
        raise DataError(path, f"{what} must be finite and > 0; {int(bad.sum())} pixels are not "
                              f"(e.g. {float(a[bad].flat[0])!r})")
    return a if what == "inverse depth" else (1.0 / a).astype(np.float32)


def read_mask(path: Path) -> np.ndarray:
    """Outlier mask (H, W) float32 in [0, 1] from a _mask.npy (or _conf.npy) or _mask.png (uint8/255, uint16/65535)."""
    path = Path(path)
    if path.name.endswith(".png"):
        img = _load_png(path)
        return (img.astype(np.float32) / (255.0 if img.dtype == np.uint8 else 65535.0)).astype(np.float32)
    a = _check_2d(_load_npy(path), path)
    if not np.isfinite(a).all() or a.min() < 0 or a.max() > 1:
        raise DataError(path, f"an outlier mask must be finite and in [0, 1]; found range "
                              f"[{np.nanmin(a):.4g}, {np.nanmax(a):.4g}]")
    return a


def read_sigma_ratio(path: Path) -> np.ndarray:
    """The prior's per-pixel σ0 / μ0 (H, W) float32, finite and > 0, from a _sigma.npy."""
    path = Path(path)
    a = _check_2d(_load_npy(path), path)
    bad = ~np.isfinite(a) | (a <= 0)
    if bad.any():
        raise DataError(path, f"a sigma ratio (σ0 / μ0) must be finite and > 0; {int(bad.sum())} pixels are not "
                              f"(e.g. {float(a[bad].flat[0])!r})")
    return a


def read_class_probs(path: Path, num_classes: int | None = None) -> np.ndarray:
    """Class probabilities (C, H, W) float32 from a _probs.npy of probabilities or logits (softmax when not
    normalised)."""
    path = Path(path)
    a = np.asarray(_load_npy(path))
    if a.ndim != 3 or a.size == 0:
        raise DataError(path, f"expected class scores of shape (C, H, W), found {a.shape}")
    if num_classes is not None and a.shape[0] != num_classes:
        raise DataError(path, f"{a.shape[0]} classes stored, the sequence's label set has {num_classes}")
    a = a.astype(np.float32)
    if not np.isfinite(a).all():
        raise DataError(path, "class scores must be finite")
    is_probs = a.min() >= 0 and a.max() <= 1 and np.abs(a.sum(axis=0) - 1).max() <= 1e-3
    return a / a.sum(axis=0, keepdims=True) if is_probs else softmax(a, axis=0)


def resize_map(a: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """Bilinear resize of (H, W) or (C, H, W) float32 to ``hw``."""
    h, w = hw
    if a.shape[-2:] == (h, w):
        return a
    if a.ndim == 2:
        return cv2.resize(a, (w, h), interpolation=cv2.INTER_LINEAR)
    return np.stack([cv2.resize(c, (w, h), interpolation=cv2.INTER_LINEAR) for c in a])


class FilesPredictor(Predictor):
    """Reads per-frame inverse depth, outlier mask and class probabilities from ``directory`` (module doc: layout)."""

    def __init__(self, directory: str | Path, mask_from_conf: bool = False):
        self.directory = Path(directory)
        self.mask_from_conf = bool(mask_from_conf)
        self.name = f"files:{self.directory}"
        self._warned: set[str] = set()
        self._layout: dict[str, tuple[Path, str, str | None, bool, bool]] = {}

    def _warn_once(self, key: str, message: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            warnings.warn(message, UserWarning, stacklevel=3)

    def folder(self, sequence: Sequence) -> Path:
        """The folder holding ``sequence``'s files: DIR/<name>/ when it exists, else DIR when it holds frame files."""
        sub = self.directory / sequence.name
        if sub.is_dir():
            return sub
        if self.directory.is_dir() and any(self.directory.glob("000000_*")):
            return self.directory
        if not self.directory.is_dir():
            raise DataError(self.directory, "predictions folder does not exist")
        raise DataError(sub, f"no predictions for sequence {sequence.name!r}: expected this folder, "
                             f"or frame files (000000_invdepth.npy, ...) directly in {self.directory}")

    def layout(self, sequence: Sequence) -> tuple[Path, str, str | None, bool, bool]:
        """(folder, depth suffix, mask suffix or None, has probs, has sigma), decided from frame 0's files (from the
        first frame that has any, in a pseudo-label folder whose first frames got no label)."""
        if sequence.name in self._layout:
            return self._layout[sequence.name]
        folder = self.folder(sequence)
        stem = "000000"
        depth = next((s for s in DEPTH_KINDS if (folder / f"{stem}{s}").is_file()), None)
        if depth is None:
            found = sorted(p.name for s in DEPTH_KINDS for p in folder.glob(f"[0-9][0-9][0-9][0-9][0-9][0-9]{s}"))
            if not found:
                raise DataError(folder / f"000000{DEPTH_KINDS[0]}",
                                "prediction file is missing (also looked for "
                                f"{', '.join('000000' + s for s in DEPTH_KINDS[1:])})")
            stem = found[0][:6]
            depth = next(s for s in DEPTH_KINDS if found[0].endswith(s))
        mask_kinds = MASK_KINDS + (("_conf.npy",) if self.mask_from_conf else ())
        mask = next((s for s in mask_kinds if (folder / f"{stem}{s}").is_file()), None)
        probs = (folder / f"{stem}{PROBS_KIND}").is_file()
        sigma = (folder / f"{stem}{SIGMA_KIND}").is_file()
        self._layout[sequence.name] = (folder, depth, mask, probs, sigma)
        return self._layout[sequence.name]

    def files(self, sequence: Sequence, index: int) -> list[Path]:
        """The files frame ``index`` must have under the layout decided from frame 0."""
        folder, depth, mask, probs, sigma = self.layout(sequence)
        stem = folder / f"{int(index):06d}"
        out = [Path(f"{stem}{depth}")]
        if mask is not None:
            out.append(Path(f"{stem}{mask}"))
        if probs:
            out.append(Path(f"{stem}{PROBS_KIND}"))
        if sigma:
            out.append(Path(f"{stem}{SIGMA_KIND}"))
        return out

    def check(self, sequence: Sequence) -> None:
        """Every frame's files exist (DataError naming the first missing one) and frame 0 reads cleanly."""
        for i in range(len(sequence)):
            for path in self.files(sequence, i):
                if not path.is_file():
                    raise DataError(path, f"prediction file is missing (frame {i} of {len(sequence)} in "
                                          f"{sequence.name!r})")
        if len(sequence):
            self.predict_frame(sequence, 0)

    def predict_frame(self, sequence: Sequence, index: int) -> FramePrediction:
        """Inverse depth, outlier mask, class probabilities and sigma ratio of frame ``index`` at the working
        resolution."""
        folder, depth_kind, mask_kind, has_probs, has_sigma = self.layout(sequence)
        paths = self.files(sequence, index)
        stem = folder / f"{int(index):06d}"
        probs_path, sigma_path = Path(f"{stem}{PROBS_KIND}"), Path(f"{stem}{SIGMA_KIND}")
        hw = (int(sequence.height), int(sequence.width))
        inv = read_inv_depth(paths[0])
        self._check_size(paths[0], inv.shape, hw)
        if mask_kind is None:
            self._warn_once("mask", f"{folder}: no <frame>_mask.npy/.png outlier masks; using an all-ones mask"
                                    + ("" if self.mask_from_conf or not (folder / "000000_conf.npy").is_file()
                                       else " (_conf.npy is a depth confidence, not a mask: pass mask_from_conf=True "
                                            "to use it as one)"))
            mask = np.ones(inv.shape, dtype=np.float32)
        else:
            mask = _like_inv_depth(read_mask(paths[1]), "mask", paths[1], inv, paths[0])
        probs = None
        if has_probs:
            probs = read_class_probs(probs_path, len(sequence.class_names) if sequence.class_names else None)
            if probs.shape[1:] != inv.shape:
                raise DataError(probs_path, f"class scores of size {probs.shape[1:]} differ from the inverse depth's "
                                           f"{inv.shape}")
        sigma = None
        if has_sigma:
            sigma = _like_inv_depth(read_sigma_ratio(sigma_path), "sigma ratio", sigma_path, inv, paths[0])
        if inv.shape != hw:
            inv = resize_map(inv, hw)  # bilinear of values > 0 stays > 0
            mask = np.clip(resize_map(mask, hw), 0.0, 1.0)
            if sigma is not None:
                sigma = resize_map(sigma, hw)
            if probs is not None:
                probs = resize_map(probs, hw)
                probs = probs / probs.sum(axis=0, keepdims=True)
        return FramePrediction(inv.astype(np.float32), mask.astype(np.float32),
                               None if probs is None else probs.astype(np.float32),
                               None if sigma is None else sigma.astype(np.float32))

    def _check_size(self, path: Path, stored: tuple[int, int], hw: tuple[int, int]) -> None:
        """DataError on a different aspect ratio; a one-time warning when only the size differs."""
        if stored == hw:
            return
        if abs((stored[1] / stored[0]) / (hw[1] / hw[0]) - 1.0) > 0.02:
            raise DataError(path, f"stored size {stored[0]}x{stored[1]} has another aspect ratio than the working "
                                  f"resolution {hw[0]}x{hw[1]}")
        self._warn_once("resize", f"{path.parent}: predictions stored at {stored[0]}x{stored[1]}, resized bilinearly "
                                  f"to the working resolution {hw[0]}x{hw[1]}")


def _like_inv_depth(a: np.ndarray, what: str, path: Path, inv: np.ndarray, inv_path: Path) -> np.ndarray:
    """``a`` when it has the inverse depth's shape; DataError naming ``path`` (and the depth file) otherwise."""
    if a.shape != inv.shape:
        raise DataError(path, f"{what} shape {a.shape} differs from the inverse depth's {inv.shape} ({inv_path.name})")
    return a


def frame_files(folder: Path, index: int, probs: bool) -> list[Path]:
    """The files ``write_frame`` gives frame ``index``: _invdepth.npy, _mask.npy (and _probs.npy)."""
    stem = f"{int(index):06d}"
    out = [folder / f"{stem}{DEPTH_KINDS[0]}", folder / f"{stem}{MASK_KINDS[0]}"]
    return out + [folder / f"{stem}{PROBS_KIND}"] if probs else out


def save_npy(path: Path, array) -> None:
    """np.save ``array`` (float32) to ``path`` atomically."""
    atomic_write(path, lambda f: np.save(f, np.ascontiguousarray(array, dtype=np.float32), allow_pickle=False))


def write_frame(folder: Path, index: int, inv_depth, inlier_prob, class_probs, sigma_ratio=None) -> None:
    """Write one frame's inverse depth (H, W) 1/m, outlier mask (H, W), class probabilities (C, H, W) or None and
    sigma ratio (H, W) or None, each file atomically, inverse depth last (a frame whose inverse depth exists is
    complete); a stale _probs.npy or _sigma.npy of the frame is removed when there is none."""
    paths = frame_files(folder, index, class_probs is not None)
    stem = folder / f"{int(index):06d}"
    for kind, array in ((PROBS_KIND, class_probs), (SIGMA_KIND, sigma_ratio)):
        path = Path(f"{stem}{kind}")
        if array is not None:
            save_npy(path, array)
        elif path.exists():
            path.unlink()
    save_npy(paths[1], inlier_prob)
    save_npy(paths[0], inv_depth)
