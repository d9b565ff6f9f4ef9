"""Photometric augmentation of training images (gain, gamma, sensor noise, defocus blur), the augmentations that
narrow the gap between rendered and real frames (Monodepth2's colour jitter; Tobin et al. 2017's domain
randomisation). Deterministic: every draw comes from the ``torch.Generator`` passed in."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

__all__ = ["gaussian_kernel", "photometric_augment"]

GAIN = 0.25  # log-uniform gain factor in [1/(1+GAIN), 1+GAIN] at strength 1
GAMMA = 0.25  # gamma exponent in [1-GAMMA, 1+GAMMA] at strength 1
NOISE = 0.02  # additive Gaussian noise sigma up to this at strength 1, intensity
BLUR_P = 0.3  # probability of a defocus blur at strength 1
BLUR_SIGMA = (0.4, 1.2)  # blur sigma range, px


def gaussian_kernel(sigma: float) -> torch.Tensor:
    """Normalised 1-D Gaussian g(x) = exp(-x^2 / 2 sigma^2) / sum, radius ceil(2.5 sigma)."""
    r = max(1, int(math.ceil(2.5 * sigma)))
    x = torch.arange(-r, r + 1, dtype=torch.float32)
    g = torch.exp(-0.5 * (x / sigma) ** 2)
    return g / g.sum()


def _blur(img: torch.Tensor, sigma: float) -> torch.Tensor:
    """Separable Gaussian blur of one (C, H, W) image, borders replicated."""
    g = gaussian_kernel(sigma).to(img)
    r = g.numel() // 2
    c = img.shape[0]
    x = F.pad(img[None], (r, r, r, r), mode="replicate")
    x = F.conv2d(x, g.view(1, 1, 1, -1).expand(c, 1, 1, -1), groups=c)
    x = F.conv2d(x, g.view(1, 1, -1, 1).expand(c, 1, -1, 1), groups=c)
    return x[0]


def _draw(shape, strength: float, generator: torch.Generator, dtype: torch.dtype):
    """One image's draws, in order: (gain, gamma, blur sigma or None, noise sigma, noise (H, W) or None)."""
    u = torch.rand(5, generator=generator).tolist()
    g = math.exp((2 * u[0] - 1) * math.log1p(GAIN * strength))
    gamma = 1.0 + (2 * u[1] - 1) * GAMMA * strength
    sigma_n = u[2] * NOISE * strength
    blur = BLUR_SIGMA[0] + u[4] * (BLUR_SIGMA[1] - BLUR_SIGMA[0]) if u[3] < BLUR_P * strength else None
    noise = torch.randn(shape, generator=generator, dtype=dtype) if sigma_n > 0 else None
    return g, gamma, blur, sigma_n, noise


def photometric_augment(images: torch.Tensor, strength: float, generator: torch.Generator,
                        skip: int = 0) -> torch.Tensor:
    """x' = clip(gain * blur(x)^gamma + n, 0, 1) per image of (B, 3, H, W) in [0, 1], n ~ N(0, s^2); the same draw
    for every channel (gray frames stay gray). ``strength`` 0 returns ``images`` unchanged. ``skip``: first draw
    (and drop) what ``skip`` images of the same size before these would, so that a process's share of a batch
    (DDP) is augmented as the whole batch is in one process."""
    if strength <= 0:
        return images
    for _ in range(skip):
        _draw(images.shape[2:], strength, generator, images.dtype)
    out = []
    for img in images:
        g, gamma, blur, sigma_n, noise = _draw(img.shape[1:], strength, generator, img.dtype)
        x = img
        if blur is not None:
            x = _blur(x, blur)
        x = g * x.clamp_min(0.0) ** gamma
        if noise is not None:
            x = x + sigma_n * noise.to(x.device)
        out.append(x.clamp(0.0, 1.0))
    return torch.stack(out)
