"""Camera models and motion: KITTI/ScanNet-like intrinsics, seeded random streams, smooth random signals,
and the sensor model (per-frame affine exposure, Gaussian noise, 8-bit quantisation).

Randomness: a scene is determined by one integer seed. Each independent part (textures, a 50 m chunk of
scenery, the car streams, the noise of frame i, ...) draws from its own ``numpy.random.Generator`` whose
SeedSequence is (seed, spawn_key=part): no global RNG, and a part never depends on how many frames are rendered or
on the image size, so a 20-frame sequence is a prefix of the 1591-frame one with the same seed.
"""

from __future__ import annotations

import zlib

import numpy as np

# KITTI odometry camera 2 at 1241x376 and ScanNet's colour camera at 1296x968.
KITTI_FX, KITTI_CX, KITTI_CY, KITTI_W, KITTI_H = 718.856, 607.1928, 185.2157, 1241, 376
SCANNET_F, SCANNET_W, SCANNET_H = 1170.0, 1296, 968


def stream(seed: int, *key: int | str) -> np.random.Generator:
    """The independent random stream of one part of a scene: Generator(SeedSequence(seed, spawn_key=key))."""
    ints = tuple(k if isinstance(k, int) else zlib.crc32(k.encode()) for k in key)
    return np.random.default_rng(np.random.SeedSequence(int(seed) & 0xFFFFFFFFFFFFFFFF, spawn_key=ints))


def kitti_intrinsics(height: int, width: int) -> np.ndarray:
    """KITTI odometry camera-2 intrinsics scaled to (height, width): fx, cx by W/1241, fy, cy by H/376."""
    sx, sy = width / KITTI_W, height / KITTI_H
    return np.array([[KITTI_FX * sx, 0.0, KITTI_CX * sx], [0.0, KITTI_FX * sy, KITTI_CY * sy], [0.0, 0.0, 1.0]])


def scannet_intrinsics(height: int, width: int) -> np.ndarray:
    """ScanNet colour intrinsics scaled to (height, width): f = 1170 scaled per axis, principal point at the centre."""
    return np.array([[SCANNET_F * width / SCANNET_W, 0.0, width / 2.0],
                     [0.0, SCANNET_F * height / SCANNET_H, height / 2.0], [0.0, 0.0, 1.0]])


def pixel_rays(K: np.ndarray, height: int, width: int) -> np.ndarray:
    """Camera-frame rays K^-1 [u, v, 1] for every pixel centre (u, v integer), (H, W, 3) float64 with z = 1."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    rays = np.stack([u, v, np.ones_like(u)], axis=-1)
    return rays @ np.linalg.inv(K).T


class SmoothSignal:
    """A smooth random signal in [-1, 1]: a normalised sum of sinusoids with random periods and phases.

    Deterministic in t for any t (no state), so it costs nothing per frame and never depends on sequence length.
    """

    def __init__(self, rng: np.random.Generator, periods: tuple[float, float], components: int = 4,
                 zero_at_start: bool = False):
        self.freq = 2 * np.pi / rng.uniform(periods[0], periods[1], components)
        self.phase = rng.uniform(0, 2 * np.pi, components)
        amp = rng.uniform(0.5, 1.0, components)
        self.amp = amp / amp.sum()
        self.offset = float(self._raw(0.0)) if zero_at_start else 0.0
        self.gain = 0.5 if zero_at_start else 1.0  # keeps |value| <= 1 after removing the start value

    def _raw(self, t):
        """The normalised sum of sinusoids at t, before the start offset is removed."""
        t = np.asarray(t, dtype=np.float64)
        return (self.amp * np.sin(self.freq * t[..., None] + self.phase)).sum(-1)

    def __call__(self, t):
        """Value at time(s) t."""
        return self.gain * (self._raw(t) - self.offset)

    def derivative(self, t):
        """d value / dt at time(s) t."""
        t = np.asarray(t, dtype=np.float64)
        return self.gain * (self.amp * self.freq * np.cos(self.freq * t[..., None] + self.phase)).sum(-1)


class Exposure:
    """Per-frame affine exposure I' = a_i I + b_i with a in [0.85, 1.15] and b in [-0.05, 0.05], varying smoothly."""

    def __init__(self, rng: np.random.Generator, period: tuple[float, float] = (25.0, 120.0)):
        self._a = SmoothSignal(rng, period, 3)
        self._b = SmoothSignal(rng, period, 3)

    def __call__(self, i: int) -> tuple[float, float]:
        """(a_i, b_i) of frame i."""
        return 1.0 + 0.15 * float(self._a(i)), 0.05 * float(self._b(i))


def apply_sensor(color: np.ndarray, a: float, b: float, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Exposure a*I + b, additive Gaussian noise of std sigma, clip to [0, 1] and quantise to uint8 (H, W, 3)."""
    img = a * color + b + rng.normal(0.0, sigma, color.shape)
    return np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)

