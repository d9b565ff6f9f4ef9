"""Procedural textures: periodic multi-scale (fractal) noise images with mip pyramids, trilinear sampling in
metric surface coordinates, and box-filtered analytic patterns (stripes, pulse trains).

Every texture is defined *on a surface*, as a function of two metric surface coordinates (ta, tb), so a 3D point
keeps its colour from any viewpoint. The only view-dependent part is the filter width (the pixel footprint on the
surface, as a real camera integrates over a pixel): it selects the mip level and blurs analytic pattern edges,
which keeps distant textures free of aliasing and makes bilinear interpolation of a rendered image a faithful
stand-in for rendering at sub-pixel positions.
"""

from __future__ import annotations

import cv2
import numpy as np

TEX_SIZE = 512
LOD_BIAS = 0.5  # levels of extra blur: a slightly smooth image keeps sub-pixel resampling accurate


def fractal_noise(rng: np.random.Generator, size: int, alphas: tuple[float, ...]) -> np.ndarray:
    """Periodic spectral fractal noise (amplitude ~ f^-alpha, one channel per alpha), zero mean, unit std,
    (size, size, C)."""
    fy = np.fft.fftfreq(size)[:, None]
    fx = np.fft.fftfreq(size)[None, :]
    f = np.hypot(fx, fy)
    f[0, 0] = 1.0
    channels = []
    for alpha in alphas:
        spec = (rng.standard_normal((size, size)) + 1j * rng.standard_normal((size, size))) * f ** (-alpha)
        spec[0, 0] = 0.0
        img = np.fft.ifft2(spec).real
        img = (img - img.mean()) / img.std()
        channels.append(np.clip(img, -3.0, 3.0))
    return np.stack(channels, axis=-1).astype(np.float32)


def mip_pyramid(img: np.ndarray) -> list[np.ndarray]:
    """Box-filtered mip levels of a periodic power-of-two image, down to 1x1 (level L texel = 2^L level-0 texels)."""
    levels = [img]
    while levels[-1].shape[0] > 1:
        a = levels[-1]
        levels.append(0.25 * (a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2]))
    return levels


def _wrap(x: np.ndarray, period: float) -> np.ndarray:
    """x modulo period in [0, period] (floor-based: much faster than np.mod on floats)."""
    return x - np.floor(x * (1.0 / period)) * period


def _remap_points(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear sample (cv2.remap) of an image at M pixel coordinates (texel centres at integers), (M, C)."""
    m, w = x.size, 512
    rows = max(1, -(-m // w))
    mx = np.zeros(rows * w, dtype=np.float32)
    my = np.zeros(rows * w, dtype=np.float32)
    mx[:m], my[:m] = x, y
    out = cv2.remap(img, mx.reshape(rows, w), my.reshape(rows, w), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(rows * w, -1)[:m]


class MipTexture:
    """A periodic multi-channel texture with a mip pyramid, sampled trilinearly.

    All levels live in one atlas (level 0 on the left, the others stacked in a column to its right), each with a
    one-texel wrapped border on every side, so one cv2.remap call samples any mix of levels with exact periodic
    wrap-around.
    """

    def __init__(self, img: np.ndarray):
        levels = mip_pyramid(np.asarray(img, dtype=np.float32))
        n = self.size = img.shape[0]
        self.channels = img.shape[2]
        self.max_level = len(levels) - 1
        column = sum(lev.shape[0] + 2 for lev in levels[1:])
        self.atlas = np.zeros((max(n + 2, column), n + 2 + n // 2 + 2, self.channels), dtype=np.float32)
        origin = np.zeros((len(levels), 2))
        y = 0
        for k, lev in enumerate(levels):
            x0, y0 = (0, 0) if k == 0 else (n + 2, y)
            s = lev.shape[0]
            self.atlas[y0:y0 + s + 2, x0:x0 + s + 2] = np.pad(lev, ((1, 1), (1, 1), (0, 0)), mode="wrap")
            origin[k] = (x0 + 1, y0 + 1)
            if k > 0:
                y += s + 2
        self._inv_scale = (2.0 ** -np.arange(len(levels) + 1)).astype(np.float32)
        self._ox = np.append(origin[:, 0], 0).astype(np.float32) - 0.5
        self._oy = np.append(origin[:, 1], 0).astype(np.float32) - 0.5

    def sample(self, x: np.ndarray, y: np.ndarray, level: np.ndarray) -> np.ndarray:
        """Trilinear sample at level-0 texel coordinates (x, y) and fractional mip level, (M, C) float32."""
        x = np.asarray(x, dtype=np.float64).ravel()
        m, n = x.size, self.size
        # Wrap once at level 0 (the periods of all levels divide n), then work in float32.
        xm = _wrap(x + 0.5, n).astype(np.float32)
        ym = _wrap(np.asarray(y, dtype=np.float64).ravel() + 0.5, n).astype(np.float32)
        level = np.clip(np.broadcast_to(np.asarray(level, dtype=np.float32), (m,)), 0.0, self.max_level)
        l0 = np.minimum(level.astype(np.int64), self.max_level - 1)
        frac = (level - l0)[:, None]
        inv = self._inv_scale[l0]
        xx = np.empty(2 * m, dtype=np.float32)
        yy = np.empty(2 * m, dtype=np.float32)
        np.add(xm * inv, self._ox[l0], out=xx[:m])
        np.add(ym * inv, self._oy[l0], out=yy[:m])
        inv *= 0.5
        np.add(xm * inv, self._ox[l0 + 1], out=xx[m:])
        np.add(ym * inv, self._oy[l0 + 1], out=yy[m:])
        val = _remap_points(self.atlas, xx, yy)
        return val[:m] + (val[m:] - val[:m]) * frac


class TextureBank:
    """The noise images every material draws from: 3 independent fractal channels (rough, blotchy, medium)."""

    def __init__(self, rng: np.random.Generator, size: int = TEX_SIZE):
        self.noise = MipTexture(fractal_noise(rng, size, (0.9, 1.4, 1.15)))
        self.size = size

    def noise_at(self, ta: np.ndarray, tb: np.ndarray, fa: np.ndarray, fb: np.ndarray,
                 texel: float | tuple[float, float], offset: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
        """Noise (M, 3) at metric surface coords with ``texel`` metres per texel (or (ta, tb) texels), filtered to the
        footprint."""
        tx, ty = _texel_pair(texel)
        level = np.log2(np.maximum(np.maximum(fa / tx, fb / ty), 1e-9)) + LOD_BIAS
        return self.noise.sample(ta / tx + offset[0] * self.size, tb / ty + offset[1] * self.size, level)

    def noise_at2(self, ta: np.ndarray, tb: np.ndarray, fa: np.ndarray, fb: np.ndarray, texels: tuple,
                  offsets: tuple) -> np.ndarray:
        """``noise_at`` at two scales in one texture lookup: (2M, 3), the first M rows at texels[0]."""
        (ax, ay), (bx, by) = _texel_pair(texels[0]), _texel_pair(texels[1])
        (oa, ob) = offsets
        big = np.log2(np.maximum(np.maximum(fa / ax, fb / ay), 1e-9))
        big_b = (big + np.log2(max(ax / bx, ay / by)) if (ax / bx == ay / by)
                 else np.log2(np.maximum(np.maximum(fa / bx, fb / by), 1e-9)))
        x = np.concatenate([ta / ax + oa[0] * self.size, ta / bx + ob[0] * self.size])
        y = np.concatenate([tb / ay + oa[1] * self.size, tb / by + ob[1] * self.size])
        return self.noise.sample(x, y, np.concatenate([big, big_b]) + LOD_BIAS)


def _texel_pair(texel) -> tuple[float, float]:
    """(ta, tb) texel sizes from a scalar or a pair."""
    return (texel, texel) if np.isscalar(texel) else texel


def box_stripe(x: np.ndarray, w: np.ndarray, a: float | np.ndarray, b: float | np.ndarray) -> np.ndarray:
    """Fraction of a box filter of width w centred at x that falls inside the interval [a, b]."""
    w = np.maximum(w, 1e-6)
    return np.clip((np.minimum(x + w / 2, b) - np.maximum(x - w / 2, a)) / w, 0.0, 1.0)


def pulse_train(x: np.ndarray, w: np.ndarray, period: float | np.ndarray, start: float | np.ndarray,
                length: float | np.ndarray) -> np.ndarray:
    """Box-filtered coverage of the periodic pattern 'on in [k*period + start, k*period + start + length)'."""
    w = np.maximum(w, 1e-6)

    def integral(t):
        """Integral of the pattern's indicator from 0 to t."""
        k = np.floor(t / period)
        return k * length + np.clip(t - k * period - start, 0.0, length)

    return np.clip((integral(x + w / 2) - integral(x - w / 2)) / w, 0.0, 1.0)


def mix(a: np.ndarray, b: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Per-pixel blend a*(1-m) + b*m of (M, 3) colours with (M,) weights."""
    m = np.asarray(m, dtype=np.float32)[:, None]
    return a * (1 - m) + b * m
