"""The image pyramid the alignment runs on: per level the current frame (+ gradients) and the keyframe's
intensity, inverse depth μ, weight W and their validity, as one Level.

Pyramids: 2x2 means of the images and of W; μ is the mean over the valid children (invalid where none is); the
intrinsics follow geometry.pyramid_intrinsics. The C kernels build the same levels in one pass (native.pyramid).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import torch
from torch import Tensor

from .. import geometry as G
from .. import native
from .backend import Backend, select_backend

__all__ = ["Level", "build_levels", "masked_downsample", "median_depth", "pyramid_cameras", "valid_inverse_depth"]


def valid_inverse_depth(inv_depth: Tensor) -> Tensor:
    """Mask of usable keyframe inverse depth μ > 0 and finite: (B,H,W) -> bool (B,H,W)."""
    return torch.isfinite(inv_depth) & (inv_depth > 0)


def masked_downsample(x: Tensor, mask: Tensor):
    """2x2 average of x over the masked pixels only, and the mask 'any of the 4 valid': (B,H,W) -> 2 x (B,H/2,W/2)."""
    m = mask.to(x.dtype)
    num = G.downsample(torch.where(mask, x, torch.zeros_like(x)))
    den = G.downsample(m)
    ok = den > 0
    return torch.where(ok, num / den.clamp_min(1e-12), torch.zeros_like(num)), ok


def median_depth(mu: Tensor, ok: Tensor) -> Tensor:
    """Lower median (torch.nanmedian) of keyframe depth 1/μ over valid pixels, NaN where none: (B,H,W) -> (B,)."""
    depth = torch.where(ok, 1.0 / torch.where(ok, mu, torch.ones_like(mu)), torch.full_like(mu, float("nan")))
    return torch.nanmedian(depth.reshape(mu.shape[0], -1), dim=-1).values


@dataclass
class Level:
    """Keyframe data at one pyramid level, per-level constants, and buffers reused across iterations."""

    X: Tensor  # (B,3,N) keyframe points X = K⁻¹(u, v, 1)/μ (zeros where the depth is invalid)
    I_kf: Tensor  # (B,H,W) keyframe intensity
    W: Tensor  # (B,H,W) pixel weight W(p), 0 where the depth is invalid
    depth_ok: Tensor  # (B,H,W) bool, μ valid
    K: Tensor  # (B,3,3) intrinsics at this level
    I_f_stack: Tensor  # (B,3,H,W) current frame [I, fx·∂I/∂u, fy·∂I/∂v]
    J: Tensor | None  # (B,H,9,W) Jacobian buffer of the torch path (made on first use); rows 6, 7 constant
    J_weighted: Tensor | None  # (B,H,9,W) buffer of Ω·J for the normal equations (made on first use)
    skew_ratio: Tensor  # (B,1,1) s / fx
    grid_scale: Tensor  # (B,1,1,2) (x/z, y/z) -> grid_sample coordinates (align_corners=True): scale ...
    grid_offset: Tensor  # (B,1,1,2) ... and offset
    grid_skew: Tensor | None  # (B,1,1) skew term of the grid x coordinate (None when every skew is 0)
    ok_f: Tensor  # (B,H,W) float32 1.0 where μ is valid (the kernels' layout)
    cam: Tensor  # (B,5) float64 (fx, s, cx, fy, cy) at this level (the kernels' layout)

    @property
    def shape(self):
        return self.I_kf.shape

    def narrow(self, start: int, length: int) -> Level:
        """Batch elements start .. start + length − 1 (views)."""
        return Level(*(None if getattr(self, f.name) is None else getattr(self, f.name)[start : start + length]
                       for f in fields(self)))

    def take(self, idx: Tensor) -> Level:
        """Batch elements idx (copies; the buffers are made anew on first use)."""
        return Level(*(None if getattr(self, f.name) is None or f.name in _BUFFERS
                       else getattr(self, f.name).index_select(0, idx.to(getattr(self, f.name).device))
                       for f in fields(self)))

    def repeat(self, C: int) -> Level:
        """The level with every batch element repeated C times (block-wise: element c·B + i is i; no buffers)."""
        def rep(x):
            return None if x is None else x.repeat(C, *([1] * (x.dim() - 1)))

        return Level(*(None if f.name in _BUFFERS else rep(getattr(self, f.name)) for f in fields(self)))


_BUFFERS = ("J", "J_weighted")  # scratch space of the torch path, not data


def _camera(K_l: Tensor) -> Tensor:
    """(fx, s, cx, fy, cy) of K (B,3,3): -> (B,5) float64 on the CPU."""
    return torch.stack([K_l[:, 0, 0], K_l[:, 0, 1], K_l[:, 0, 2], K_l[:, 1, 1], K_l[:, 1, 2]], 1).double().cpu()


def pyramid_cameras(K: Tensor, levels: int) -> np.ndarray:
    """(fx, s, cx, fy, cy) of geometry.pyramid_intrinsics(K, l) for every level (its float32 arithmetic):
    K (B,3,3) -> (L,B,5) float64."""
    k = K.detach().cpu().numpy().astype(np.float32)
    half, out = np.float32(0.5), []
    for lvl in range(levels):
        s = np.float32(2.0**lvl)
        out.append(np.stack([k[:, 0, 0] / s, k[:, 0, 1] / s, (k[:, 0, 2] + half) / s - half, k[:, 1, 1] / s,
                             (k[:, 1, 2] + half) / s - half], 1))
    return np.stack(out).astype(np.float64)


def _make_level(I_f_l, I_kf_l, mu_l, ok_l, W_l, K_l, prepared=None, cam=None) -> Level:
    """One Level from the images, μ, its validity and W at that level (prepared: (X, I_stack, W·ok, ok 0/1) from
    the native kernel, else computed here; cam: _camera(K_l) when already at hand)."""
    B, H, W = I_kf_l.shape
    sx, sy = 2.0 / max(W - 1, 1), 2.0 / max(H - 1, 1)
    fx, s, cx, fy, cy = K_l[:, 0, 0], K_l[:, 0, 1], K_l[:, 0, 2], K_l[:, 1, 1], K_l[:, 1, 2]
    if prepared is None:
        X = G.backproject_planar(torch.where(ok_l, mu_l, torch.ones_like(mu_l)), K_l)
        ok_l = ok_l & torch.isfinite(X).all(1)  # μ so small that 1/μ overflows
        X = torch.where(ok_l[:, None], X, torch.zeros_like(X)).reshape(B, 3, -1)
        gx, gy = G.image_gradients(I_f_l)
        stack = torch.stack([I_f_l, gx * fx.view(B, 1, 1), gy * fy.view(B, 1, 1)], dim=1)
        W_ok, ok_f = torch.where(ok_l, W_l, torch.zeros_like(W_l)).contiguous(), ok_l.to(I_kf_l.dtype)
    else:
        X, stack, W_ok, ok_f = prepared
        ok_l = ok_f > 0
    return Level(
        X=X,
        I_kf=I_kf_l.contiguous(),
        W=W_ok,
        depth_ok=ok_l,
        K=K_l,
        I_f_stack=stack,
        J=None,
        J_weighted=None,
        skew_ratio=(s / fx).view(B, 1, 1),
        grid_scale=torch.stack([fx * sx, fy * sy], 1).view(B, 1, 1, 2),
        grid_offset=torch.stack([cx * sx - 1.0, cy * sy - 1.0], 1).view(B, 1, 1, 2),
        grid_skew=(s * sx).view(B, 1, 1) if bool((s != 0).any()) else None,
        ok_f=ok_f,
        cam=_camera(K_l) if cam is None else cam,
    )


def build_levels(I_f, I_kf, inv_depth, K, weights, levels: int, backend: Backend | None = None) -> list[Level]:
    """Pyramids of the current frame (+ gradients) and keyframe (intensity, μ, W, validity), one Level each, finest
    first: images (B,H,W), K (B,3,3). The pixel work runs in one native call where ``backend``'s kernels apply
    (default: select_backend(device of I_f))."""
    backend = backend or select_backend(I_f.device)
    if backend.kernels_apply(I_f, I_kf, inv_depth, weights):
        cams = pyramid_cameras(K, levels)
        return [_make_level(lv.I_f, lv.I_kf, None, None, None, G.pyramid_intrinsics(K, lvl),
                            (lv.X, lv.I_stack, lv.W, lv.ok), torch.from_numpy(lv.cam))
                for lvl, lv in enumerate(native.pyramid(I_f, I_kf, inv_depth, weights, cams)[0])]
    out = []
    I_f_l, I_kf_l, mu_l, W_l = I_f, I_kf, inv_depth, weights
    ok_l = valid_inverse_depth(inv_depth)
    mu_l = torch.where(ok_l, mu_l, torch.zeros_like(mu_l))
    for lvl in range(levels):
        if lvl > 0:
            I_f_l, I_kf_l = G.downsample(I_f_l), G.downsample(I_kf_l)
            W_l, _ = masked_downsample(W_l, ok_l)
            mu_l, ok_l = masked_downsample(mu_l, ok_l)
        out.append(_make_level(I_f_l, I_kf_l, mu_l, ok_l, W_l, G.pyramid_intrinsics(K, lvl)))
    return out
