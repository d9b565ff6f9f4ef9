"""Per-image helpers the predictors share: depth discontinuities, nearest-valid hole filling, dilation, smooth noise."""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["depth_discontinuities", "dilate", "fill_nearest", "smooth_noise", "upsampled_noise"]


def depth_discontinuities(inv_depth: np.ndarray, ratio: float, min_jump: float) -> np.ndarray:
    """Pixels whose 3x3 neighbourhood spans an inverse-depth ratio > ``ratio`` and a jump > ``min_jump`` 1/m (bool)."""
    inv = np.ascontiguousarray(inv_depth, dtype=np.float32)
    k = np.ones((3, 3), np.uint8)
    hi = cv2.dilate(inv, k, borderType=cv2.BORDER_REPLICATE)
    lo = cv2.erode(inv, k, borderType=cv2.BORDER_REPLICATE)
    return (hi > ratio * np.maximum(lo, 1e-12)) & (hi - lo > min_jump)


def dilate(mask: np.ndarray, radius_px: float) -> np.ndarray:
    """Binary dilation of a bool map by a disc of ``radius_px`` pixels (unchanged for radius < 0.5)."""
    r = int(round(radius_px))
    if r <= 0:
        return mask.astype(bool)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    return cv2.dilate(mask.astype(np.uint8), k) > 0


def fill_nearest(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``values`` with every invalid pixel replaced by the value of its nearest valid pixel (L2 distance)."""
    if valid.all():
        return values.copy()
    if not valid.any():
        raise ValueError("no valid pixel to fill from")
    # distanceTransformWithLabels labels each pixel by its nearest zero pixel: make the valid pixels the zeros.
    _, labels = cv2.distanceTransformWithLabels((~valid).astype(np.uint8), cv2.DIST_L2, 5,
                                                labelType=cv2.DIST_LABEL_PIXEL)
    lut = np.zeros(labels.max() + 1, dtype=values.dtype)
    lut[labels[valid]] = values[valid]
    return lut[labels]


def upsampled_noise(rng: np.random.Generator, hw: tuple[int, int], cells: int) -> np.ndarray:
    """Low-frequency unit-std noise: a (cells x cells·W/H) standard-normal grid upsampled bicubically to ``hw``."""
    h, w = hw
    ch = max(int(cells), 1)
    cw = max(int(round(cells * w / h)), 1)
    grid = rng.standard_normal((ch + 2, cw + 2)).astype(np.float32)  # a margin so borders are not clamped
    up = cv2.resize(grid, (int(round(w * (cw + 2) / cw)), int(round(h * (ch + 2) / ch))), interpolation=cv2.INTER_CUBIC)
    y0 = (up.shape[0] - h) // 2
    x0 = (up.shape[1] - w) // 2
    f = up[y0:y0 + h, x0:x0 + w]
    return (f - f.mean()) / max(float(f.std()), 1e-6)


def smooth_noise(rng: np.random.Generator, shape: tuple[int, ...], sigma_px: float) -> np.ndarray:
    """Gaussian noise (..., H, W) blurred spatially by ``sigma_px`` and renormalised to unit std per map."""
    n = rng.standard_normal(shape).astype(np.float32)
    if sigma_px <= 0:
        return n
    flat = n.reshape(-1, shape[-2], shape[-1])
    out = np.empty_like(flat)
    for k in range(flat.shape[0]):
        b = cv2.GaussianBlur(flat[k], (0, 0), sigma_px, borderType=cv2.BORDER_REFLECT)
        out[k] = b / max(float(b.std()), 1e-6)
    return out.reshape(shape)
