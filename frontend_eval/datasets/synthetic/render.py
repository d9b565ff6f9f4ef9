"""The ray caster: a z-buffer pass over primitives (each only over its projected screen rectangle), then one
shading pass per visible primitive (albedo from its surface material times fixed Lambertian lighting).

Outputs are exact by construction: depth is the camera-frame z of the first hit (rays have z = 1), and the colour
of a surface point depends only on the point (and the pixel footprint, as with a real camera's pixel integration).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .camera import pixel_rays
from .primitives import NEAR, Primitive
from .texture import TextureBank


@dataclass
class RenderOutput:
    """One rendered frame before the sensor model."""

    color: np.ndarray     # (H, W, 3) float32 radiance in [0, 1]
    depth: np.ndarray     # (H, W) float64 camera z in metres, 0 on the background (sky)
    label: np.ndarray     # (H, W) int32 class ids
    dynamic: np.ndarray   # (H, W) bool, True on independently moving objects
    obj_id: np.ndarray    # (H, W) int32 object id (0 = static scenery / background)


# The 12 edges of a box whose 8 corners are indexed 4*ix + 2*iy + iz (Primitive.corners' order).
_BOX_EDGES = np.array([(a, a | bit) for a in range(8) for bit in (1, 2, 4) if not a & bit])

SkyFn = Callable[[np.ndarray], np.ndarray]
"""Maps unit world ray directions (M, 3) of background pixels to colours (M, 3)."""


class Renderer:
    """Renders lists of primitives for one fixed pinhole camera model."""

    def __init__(self, K: np.ndarray, height: int, width: int, textures: TextureBank, sky: SkyFn, sky_label: int,
                 light_dir: np.ndarray, ambient: float = 0.55):
        self.K = np.asarray(K, dtype=np.float64)
        self.h, self.w = int(height), int(width)
        self.rays = pixel_rays(self.K, self.h, self.w)
        self.tex = textures
        self.sky, self.sky_label = sky, sky_label
        self.light = np.asarray(light_dir, dtype=np.float64) / np.linalg.norm(light_dir)
        self.ambient = float(ambient)

    def _rois(self, prims: Sequence[Primitive], R_wc: np.ndarray,
              o: np.ndarray) -> list[tuple[int, int, int, int] | None]:
        """Per primitive, the pixel rectangle (v0, v1, u0, u1) containing the projection of its bounding box clipped
        to z >= NEAR (corners in front plus the box edges' crossings of the near plane), or None when not visible."""
        rois: list = [None] * len(prims)
        bounded = []
        for k, prim in enumerate(prims):
            c = prim.corners()
            if c is None:
                rois[k] = (0, self.h, 0, self.w)
            else:
                bounded.append((k, c))
        if not bounded:
            return rois
        pc = (np.stack([c for _, c in bounded]) - o) @ R_wc  # (P, 8, 3) camera-frame corners
        z = pc[..., 2]
        front = z >= NEAR
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = fx * pc[..., 0] / z + cx
            v = fy * pc[..., 1] / z + cy
        u_lo, u_hi = u.min(1), u.max(1)
        v_lo, v_hi = v.min(1), v.max(1)
        for j, (k, _) in enumerate(bounded):
            if not front[j].any():
                continue
            if front[j].all():
                box = (u_lo[j], u_hi[j], v_lo[j], v_hi[j])
            else:
                a, b = _BOX_EDGES[:, 0], _BOX_EDGES[:, 1]
                cross = front[j, a] != front[j, b]
                a, b = a[cross], b[cross]
                w = (NEAR - z[j, a]) / (z[j, b] - z[j, a])
                pts = np.vstack([pc[j][front[j]], pc[j, a] + w[:, None] * (pc[j, b] - pc[j, a])])
                pu, pv = fx * pts[:, 0] / pts[:, 2] + cx, fy * pts[:, 1] / pts[:, 2] + cy
                box = (pu.min(), pu.max(), pv.min(), pv.max())
            u0, u1 = max(0, int(np.floor(box[0]))), min(self.w, int(np.ceil(box[1])) + 1)
            v0, v1 = max(0, int(np.floor(box[2]))), min(self.h, int(np.ceil(box[3])) + 1)
            if u0 < u1 and v0 < v1:
                rois[k] = (v0, v1, u0, u1)
        return rois

    def footprint(self, hit, D: np.ndarray, t: np.ndarray, R_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel footprint on the surface along ea and eb (metres), from ray differentials on the tangent plane:
        moving one pixel changes the ray by dD and the hit by t * (dD - D (n.dD) / (n.D)); project on ea, eb."""
        nD = np.einsum("ij,ij->i", hit.n, D)
        nD = np.where(np.abs(nD) < 1e-4, np.copysign(1e-4, nD), nD)
        Da = np.einsum("ij,ij->i", D, hit.ea) / nD
        Db = np.einsum("ij,ij->i", D, hit.eb) / nD
        fa = np.zeros(len(t))
        fb = np.zeros(len(t))
        for dD in (R_wc[:, 0] / self.K[0, 0], R_wc[:, 1] / self.K[1, 1]):
            ndD = hit.n @ dD
            fa += np.abs(hit.ea @ dD - Da * ndD)
            fb += np.abs(hit.eb @ dD - Db * ndD)
        return fa * t, fb * t

    def render(self, prims: Sequence[Primitive], R_wc: np.ndarray, o: np.ndarray) -> RenderOutput:
        """Ray-cast the primitives from a camera at centre o with rotation R_wc (camera-to-world)."""
        D = self.rays @ R_wc.T
        zbuf = np.full((self.h, self.w), np.inf)
        pid = np.full((self.h, self.w), -1, dtype=np.int32)
        rois: dict[int, tuple[int, int, int, int]] = {}
        for k, (prim, roi) in enumerate(zip(prims, self._rois(prims, R_wc, o))):
            if roi is None:
                continue
            v0, v1, u0, u1 = roi
            t = prim.intersect(o, D[v0:v1, u0:u1])
            zb = zbuf[v0:v1, u0:u1]
            closer = t < zb
            if closer.any():
                np.copyto(zb, t, where=closer)
                np.copyto(pid[v0:v1, u0:u1], k, where=closer)
                rois[k] = roi

        color = np.zeros((self.h, self.w, 3), dtype=np.float32)
        label = np.full((self.h, self.w), self.sky_label, dtype=np.int32)
        dynamic = np.zeros((self.h, self.w), dtype=bool)
        obj = np.zeros((self.h, self.w), dtype=np.int32)
        for k, (v0, v1, u0, u1) in rois.items():
            mask = pid[v0:v1, u0:u1] == k
            if not mask.any():
                continue
            prim = prims[k]
            t = zbuf[v0:v1, u0:u1][mask]
            Dm = D[v0:v1, u0:u1][mask]
            hit = prim.surface(o + t[:, None] * Dm)
            fa, fb = self.footprint(hit, Dm, t, R_wc)
            albedo = prim.material(hit, fa, fb, self.tex)
            shade = self.ambient + (1.0 - self.ambient) * np.maximum(hit.n @ self.light, 0.0)
            color[v0:v1, u0:u1][mask] = albedo * shade[:, None].astype(np.float32)
            label[v0:v1, u0:u1][mask] = prim.labels(hit)
            if prim.dynamic:
                dynamic[v0:v1, u0:u1][mask] = True
            obj[v0:v1, u0:u1][mask] = prim.obj_id

        sky = pid < 0
        if sky.any():
            d = D[sky]
            color[sky] = self.sky(d / np.linalg.norm(d, axis=1, keepdims=True))
        depth = np.where(sky, 0.0, zbuf)
        return RenderOutput(np.clip(color, 0.0, 1.0), depth, label, dynamic, obj)
