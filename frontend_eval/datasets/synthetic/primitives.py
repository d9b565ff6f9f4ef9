"""Analytic ray-cast primitives: oriented boxes, vertical cylinders, axis-aligned ellipsoids and horizontal planes.

Conventions: the render world is y-down (gravity along +y), rays are ``o + t * D`` with D = R_wc K^-1 [u, v, 1], so
``t`` *is* the camera-frame depth z. ``intersect`` returns t for an array of rays (inf where missed);
``surface`` returns, for hit points, the normal and a metric 2D surface parameterisation (ta, tb) with its tangent
axes (ea, eb), from which materials compute colour and the renderer the pixel footprint.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

NEAR = 0.05  # metres: nothing closer than this is rendered
# Bounding-box corner signs, corner index 4*ix + 2*iy + iz (i = 0 for -, 1 for +).
_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)


@dataclass
class Hit:
    """Surface information at M hit points."""

    p: np.ndarray          # (M, 3) world points
    n: np.ndarray          # (M, 3) unit normals
    ta: np.ndarray         # (M,) surface coordinate along ea, metres
    tb: np.ndarray         # (M,) surface coordinate along eb, metres
    ea: np.ndarray         # (M, 3) tangent direction of ta
    eb: np.ndarray         # (M, 3) tangent direction of tb
    face: np.ndarray       # (M,) int face index (primitive specific)
    aux: dict = field(default_factory=dict)


Material = Callable[[Hit, np.ndarray, np.ndarray, object], np.ndarray]
"""A material maps (hit, footprint along ea, footprint along eb, texture bank) to albedo (M, 3) float32."""


def rot_y(angle: float) -> np.ndarray:
    """Rotation about the (down-pointing) y axis that turns +z towards +x by ``angle`` radians."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_x(angle: float) -> np.ndarray:
    """Rotation about the x axis (camera pitch)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_z(angle: float) -> np.ndarray:
    """Rotation about the z axis (camera roll)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class Primitive:
    """Base class: geometry plus the material, label and motion flags the renderer writes per pixel."""

    material: Material
    label: int = 0
    dynamic: bool = False
    obj_id: int = 0

    def corners(self) -> np.ndarray | None:
        """(8, 3) world corners of a bounding box, or None for unbounded primitives (rendered over the full image)."""
        return None

    def intersect(self, o: np.ndarray, D: np.ndarray) -> np.ndarray:
        """Ray parameter t of the first hit beyond NEAR for rays o + t*D, D shape (..., 3); inf where missed."""
        raise NotImplementedError

    def surface(self, p: np.ndarray) -> Hit:
        """Normal and surface parameterisation at hit points p (M, 3)."""
        raise NotImplementedError

    def labels(self, hit: Hit) -> np.ndarray:
        """Per-pixel class ids at the hits (constant by default)."""
        return np.full(len(hit.ta), self.label, dtype=np.int32)


def _safe(d: np.ndarray) -> np.ndarray:
    """Ray direction components with exact zeros nudged, so slab divisions never produce NaN."""
    return np.where(np.abs(d) < 1e-12, 1e-12, d)


class Box(Primitive):
    """Oriented box: centre c, rotation R (world from local), half sizes h; local y is down, local z is 'forward'.

    Faces: 2*axis + (normal along +axis). Side faces (axis 0 or 2) have ta running along the face and tb = height
    above the box bottom; top and bottom faces have (ta, tb) = (local x, local z).
    """

    def __init__(self, center, half, R=None, *, material: Material, label: int, dynamic: bool = False, obj_id: int = 0):
        self.c = np.asarray(center, dtype=np.float64)
        self.h = np.asarray(half, dtype=np.float64)
        self.R = np.eye(3) if R is None else np.asarray(R, dtype=np.float64)
        self.material, self.label, self.dynamic, self.obj_id = material, label, dynamic, obj_id

    def corners(self) -> np.ndarray:
        return self.c + (_SIGNS * self.h) @ self.R.T

    def intersect(self, o: np.ndarray, D: np.ndarray) -> np.ndarray:
        ol = (o - self.c) @ self.R
        dl = D @ self.R
        tmin, tmax = None, None
        for k in range(3):  # slab test, one local axis at a time
            inv = 1.0 / _safe(dl[..., k])
            t1 = (-self.h[k] - ol[k]) * inv
            t2 = (self.h[k] - ol[k]) * inv
            lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
            tmin = lo if tmin is None else np.maximum(tmin, lo)
            tmax = hi if tmax is None else np.minimum(tmax, hi)
        return np.where((tmax >= tmin) & (tmin > NEAR), tmin, np.inf)

    def surface(self, p: np.ndarray) -> Hit:
        pl = (p - self.c) @ self.R
        q = np.abs(pl) / self.h
        axis = np.argmax(q, axis=1)
        sign = np.sign(pl[np.arange(len(pl)), axis])
        nl = np.zeros_like(pl)
        nl[np.arange(len(pl)), axis] = sign
        side_x, top = axis == 0, axis == 1
        ta = np.where(side_x, pl[:, 2] + self.h[2], pl[:, 0] + self.h[0])
        tb = np.where(top, pl[:, 2] + self.h[2], self.h[1] - pl[:, 1])
        ea_l = np.where(side_x[:, None], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
        eb_l = np.where(top[:, None], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0])
        face = (2 * axis + (sign > 0)).astype(np.int32)
        return Hit(p, nl @ self.R.T, ta, tb, ea_l @ self.R.T, eb_l @ self.R.T, face)


class Cylinder(Primitive):
    """Vertical cylinder (axis along y) without caps: centre (x, z), radius, y range [y_top, y_bottom] (y down).

    ta = arc length around the axis, tb = height above the bottom.
    """

    def __init__(self, x: float, z: float, radius: float, y_top: float, y_bottom: float, *, material: Material,
                 label: int, dynamic: bool = False, obj_id: int = 0):
        self.x, self.z, self.r, self.y0, self.y1 = float(x), float(z), float(radius), float(y_top), float(y_bottom)
        self.material, self.label, self.dynamic, self.obj_id = material, label, dynamic, obj_id

    def corners(self) -> np.ndarray:
        lo = np.array([self.x - self.r, self.y0, self.z - self.r])
        hi = np.array([self.x + self.r, self.y1, self.z + self.r])
        return np.where(_SIGNS > 0, hi, lo)

    def intersect(self, o: np.ndarray, D: np.ndarray) -> np.ndarray:
        ox, oz = o[0] - self.x, o[2] - self.z
        dx, dy, dz = D[..., 0], D[..., 1], D[..., 2]
        a = np.maximum(dx * dx + dz * dz, 1e-18)
        b = 2.0 * (ox * dx + oz * dz)
        c = ox * ox + oz * oz - self.r * self.r
        disc = b * b - 4.0 * a * c
        t = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * a)
        y = o[1] + t * dy
        ok = (disc >= 0) & (t > NEAR) & (y >= self.y0) & (y <= self.y1)
        return np.where(ok, t, np.inf)

    def surface(self, p: np.ndarray) -> Hit:
        nx = (p[:, 0] - self.x) / self.r
        nz = (p[:, 2] - self.z) / self.r
        zeros = np.zeros_like(nx)
        n = np.stack([nx, zeros, nz], axis=1)
        ea = np.stack([-nz, zeros, nx], axis=1)
        eb = np.tile([0.0, -1.0, 0.0], (len(p), 1))
        ta = self.r * np.arctan2(nz, nx)
        return Hit(p, n, ta, self.y1 - p[:, 1], ea, eb, np.zeros(len(p), dtype=np.int32))


class Ellipsoid(Primitive):
    """Axis-aligned ellipsoid: centre c, radii r. ta = azimuthal arc length at the equator, tb = height above bottom."""

    def __init__(self, center, radii, *, material: Material, label: int, dynamic: bool = False, obj_id: int = 0):
        self.c = np.asarray(center, dtype=np.float64)
        self.r = np.asarray(radii, dtype=np.float64)
        self.material, self.label, self.dynamic, self.obj_id = material, label, dynamic, obj_id

    def corners(self) -> np.ndarray:
        return self.c + _SIGNS * self.r

    def intersect(self, o: np.ndarray, D: np.ndarray) -> np.ndarray:
        os_ = (o - self.c) / self.r
        ds = D / self.r
        a = (ds * ds).sum(-1)
        b = 2.0 * (ds @ os_)
        c = os_ @ os_ - 1.0
        disc = b * b - 4.0 * a * c
        t = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * a)
        return np.where((disc >= 0) & (t > NEAR), t, np.inf)

    def surface(self, p: np.ndarray) -> Hit:
        q = (p - self.c) / self.r
        n = q / self.r
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        az = np.arctan2(q[:, 2], q[:, 0])
        ea = np.stack([-np.sin(az), np.zeros_like(az), np.cos(az)], axis=1)
        eb = np.cross(n, ea)
        ta = az * 0.5 * (self.r[0] + self.r[2])
        tb = self.c[1] + self.r[1] - p[:, 1]
        return Hit(p, n, ta, tb, ea, eb, np.zeros(len(p), dtype=np.int32))


class GroundPlane(Primitive):
    """The horizontal plane y = y0 seen from above; ta, tb = world x, z (a subclass may add aux coordinates)."""

    def __init__(self, y0: float = 0.0, *, material: Material, label: int):
        self.y0 = float(y0)
        self.material, self.label = material, label

    def intersect(self, o: np.ndarray, D: np.ndarray) -> np.ndarray:
        dy = D[..., 1]
        t = (self.y0 - o[1]) / np.where(dy > 1e-12, dy, 1e-12)
        return np.where((dy > 1e-12) & (t > NEAR), t, np.inf)

    def surface(self, p: np.ndarray) -> Hit:
        m = len(p)
        return Hit(p, np.tile([0.0, -1.0, 0.0], (m, 1)), p[:, 0], p[:, 2], np.tile([1.0, 0.0, 0.0], (m, 1)),
                   np.tile([0.0, 0.0, 1.0], (m, 1)), np.zeros(m, dtype=np.int32))
