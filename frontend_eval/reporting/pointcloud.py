"""Dense keyframe point clouds: back-projection of each keyframe's posterior inverse depth, written as binary PLY."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..atomic import atomic_write
from ..labels import CITYSCAPES19

# Cityscapes' official colours of its 19 training classes (RGB).
CITYSCAPES_COLORS = np.array([
    (128, 64, 128), (244, 35, 232), (70, 70, 70), (102, 102, 156), (190, 153, 153), (153, 153, 153),
    (250, 170, 30), (220, 220, 0), (107, 142, 35), (152, 251, 152), (70, 130, 180), (220, 20, 60),
    (255, 0, 0), (0, 0, 142), (0, 0, 70), (0, 60, 100), (0, 80, 100), (0, 0, 230), (119, 11, 32),
], dtype=np.uint8)


def class_palette(class_names: list[str] | None) -> np.ndarray:
    """(C, 3) uint8 RGB colours of a label set: Cityscapes' own for its 19 classes, tab20 otherwise."""
    if class_names == CITYSCAPES19:
        return CITYSCAPES_COLORS
    import matplotlib

    n = len(class_names) if class_names else 20
    cmap = matplotlib.colormaps["tab20"]
    return (np.array([cmap(i % 20)[:3] for i in range(n)]) * 255).round().astype(np.uint8)


def keyframe_points(mu: np.ndarray, K: np.ndarray, T_w_kf: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """World points X_w = T_w_kf (K^-1 [u, v, 1] / mu) of the pixels ``keep`` (H, W) bool -> (N, 3)."""
    H, W = mu.shape
    v, u = np.nonzero(keep)
    rho = mu[v, u].astype(np.float64)
    Kinv = np.linalg.inv(K)
    rays = Kinv @ np.stack([u, v, np.ones_like(u)]).astype(np.float64)
    X = rays / rho[None, :]
    Xw = T_w_kf[:3, :3] @ X + T_w_kf[:3, 3:4]
    return Xw.T


def select_pixels(mu: np.ndarray, sigma2: np.ndarray, inlier_prob: np.ndarray, min_inlier_prob: float = 0.5,
                  max_depth: float = 60.0, max_rel_sigma: float = 0.2) -> np.ndarray:
    """Pixels worth drawing: finite, positive inverse depth nearer than max_depth, inlier probability at least
    min_inlier_prob, and sigma/mu at most max_rel_sigma -> (H, W) bool."""
    ok = np.isfinite(mu) & (mu > 1.0 / max_depth) & np.isfinite(sigma2)
    rel = np.sqrt(np.where(ok, sigma2, np.inf)) / np.where(ok, mu, 1.0)
    return ok & (inlier_prob >= min_inlier_prob) & (rel <= max_rel_sigma)


def write_ply(path: str | Path, points: np.ndarray, colors: np.ndarray, labels: np.ndarray | None = None) -> None:
    """Binary little-endian PLY of points (N, 3) float32 with uchar RGB (N, 3) and an optional uchar label."""
    n = len(points)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
    if labels is not None:
        fields.append(("label", "u1"))
    data = np.empty(n, dtype=fields)
    data["x"], data["y"], data["z"] = points[:, 0], points[:, 1], points[:, 2]
    data["red"], data["green"], data["blue"] = colors[:, 0], colors[:, 1], colors[:, 2]
    if labels is not None:
        data["label"] = labels
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {n}",
              "property float x", "property float y", "property float z",
              "property uchar red", "property uchar green", "property uchar blue"]
    if labels is not None:
        header.append("property uchar label")
    header.append("end_header")

    def write(f) -> None:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(data.tobytes())

    atomic_write(path, write)


def read_ply(path: str | Path) -> dict[str, np.ndarray]:
    """Read back a PLY written by write_ply: {'points', 'colors', 'labels'?}."""
    raw = Path(path).read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    header = raw[:end].decode("ascii").splitlines()
    n = int(next(h for h in header if h.startswith("element vertex")).split()[-1])
    has_label = "property uchar label" in header
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
    if has_label:
        fields.append(("label", "u1"))
    data = np.frombuffer(raw[end:], dtype=fields, count=n)
    out = {"points": np.stack([data["x"], data["y"], data["z"]], 1),
           "colors": np.stack([data["red"], data["green"], data["blue"]], 1)}
    if has_label:
        out["labels"] = data["label"].copy()
    return out
