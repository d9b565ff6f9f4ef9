"""Surface materials: albedo as a function of metric surface coordinates, built from the shared fractal noise
(a fine and a coarse scale, luminance plus a warm/cool hue shift) and box-filtered analytic patterns."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .primitives import Hit
from .texture import TextureBank, box_stripe, mix, pulse_train

HUE_AXIS = np.array([1.0, 0.1, -0.9], dtype=np.float32)


@dataclass
class Noisy:
    """Base colour modulated by fine and coarse fractal noise: the texture every other material starts from."""

    color: tuple[float, float, float]
    fine: float | tuple[float, float] = 0.01      # metres per texel of the fine scale
    coarse: float | tuple[float, float] = 0.2     # metres per texel of the coarse scale
    c_fine: float = 0.12                          # relative luminance contrast of the fine scale
    c_coarse: float = 0.10
    hue: float = 0.03                             # amplitude of the warm/cool colour variation
    offset: tuple[float, float] = (0.0, 0.0)      # texture offset in tiles (decorrelates objects)

    def at(self, ta: np.ndarray, tb: np.ndarray, fa: np.ndarray, fb: np.ndarray, tex: TextureBank) -> np.ndarray:
        """Albedo (M, 3) at surface coordinates (ta, tb) with footprints (fa, fb)."""
        m = len(ta)
        off_c = (self.offset[1] + 0.37, self.offset[0] + 0.71)
        n = tex.noise_at2(ta, tb, fa, fb, (self.fine, self.coarse), (self.offset, off_c))
        nf, nc = n[:m], n[m:]
        lum = 1.0 + self.c_fine * nf[:, 0] + self.c_coarse * nc[:, 1]
        col = np.asarray(self.color, dtype=np.float32)[None, :] * lum[:, None]
        return col + self.hue * (nc[:, 2:3] + 0.5 * nf[:, 2:3]) * HUE_AXIS

    def __call__(self, hit: Hit, fa: np.ndarray, fb: np.ndarray, tex: TextureBank) -> np.ndarray:
        return self.at(hit.ta, hit.tb, fa, fb, tex)


def flattened(mat: Noisy, share: float) -> Noisy:
    """``mat`` with the share ``share`` of its texture contrast (fine, coarse and hue variation) removed: 1 leaves
    the base colour alone."""
    keep = 1.0 - float(share)
    return replace(mat, c_fine=mat.c_fine * keep, c_coarse=mat.c_coarse * keep, hue=mat.hue * keep)


def rect(ta, tb, fa, fb, a0, a1, b0, b1) -> np.ndarray:
    """Filtered coverage of the rectangle [a0, a1] x [b0, b1] in surface coordinates."""
    return box_stripe(ta, fa, a0, a1) * box_stripe(tb, fb, b0, b1)


@dataclass
class Facade:
    """Building wall: plaster with a grid of framed windows per floor and a darker band between floors."""

    wall: Noisy
    glass: Noisy
    height: float
    floor_h: float = 3.2
    spacing: float = 3.0
    win_w: float = 1.3
    win_h: float = 1.6
    sill: float = 0.9

    def __call__(self, hit: Hit, fa, fb, tex) -> np.ndarray:
        col = self.wall(hit, fa, fb, tex)
        ta, tb = hit.ta, hit.tb
        side = (hit.face != 2) & (hit.face != 3)
        band = pulse_train(tb, fb, self.floor_h, 0.0, 0.18) * side
        col = col * (1.0 - 0.18 * band[:, None])
        below_roof = box_stripe(tb, fb, 0.0, self.height - 0.8)
        frame_cov = (pulse_train(ta, fa, self.spacing, (self.spacing - self.win_w) / 2 - 0.08, self.win_w + 0.16)
                     * pulse_train(tb, fb, self.floor_h, self.sill - 0.08, self.win_h + 0.16) * below_roof * side)
        glass_cov = (pulse_train(ta, fa, self.spacing, (self.spacing - self.win_w) / 2, self.win_w)
                     * pulse_train(tb, fb, self.floor_h, self.sill, self.win_h) * below_roof * side)
        idx = np.nonzero(frame_cov > 0)[0]
        if idx.size:
            frame = np.float32(0.78) * np.ones((idx.size, 3), dtype=np.float32)
            win = mix(frame, self.glass.at(ta[idx], tb[idx], fa[idx], fb[idx], tex),
                      glass_cov[idx] / np.maximum(frame_cov[idx], 1e-6))
            col[idx] = mix(col[idx], win, frame_cov[idx])
        return col


@dataclass
class CarBody:
    """Lower car body: paint, dark tyres and skirt on the sides, lights and a number plate front and back."""

    paint: Noisy
    half: tuple[float, float, float]  # half sizes (x = width, y = height, z = length)

    def __call__(self, hit: Hit, fa, fb, tex) -> np.ndarray:
        col = self.paint(hit, fa, fb, tex)
        ta, tb, face = hit.ta, hit.tb, hit.face
        w, h, ln = 2 * self.half[0], 2 * self.half[1], 2 * self.half[2]
        dark = np.array([0.05, 0.05, 0.055], dtype=np.float32)
        side = face <= 1
        tyre = (rect(ta, tb, fa, fb, 0.45, 1.15, 0.0, 0.62) + rect(ta, tb, fa, fb, ln - 1.15, ln - 0.45, 0.0, 0.62))
        skirt = box_stripe(tb, fb, 0.0, 0.22)
        col = mix(col, np.broadcast_to(dark, col.shape), np.clip(tyre + skirt, 0, 1) * side)
        ends = face >= 4
        lights = (rect(ta, tb, fa, fb, 0.12, 0.45, h - 0.3, h - 0.12)
                  + rect(ta, tb, fa, fb, w - 0.45, w - 0.12, h - 0.3, h - 0.12))
        light_col = np.where((face == 5)[:, None], np.float32([0.92, 0.92, 0.86]), np.float32([0.75, 0.06, 0.05]))
        col = mix(col, light_col.astype(np.float32), lights * ends)
        plate = rect(ta, tb, fa, fb, w / 2 - 0.26, w / 2 + 0.26, 0.25, 0.37) * ends
        col = mix(col, np.broadcast_to(np.float32([0.9, 0.9, 0.88]), col.shape), plate)
        return mix(col, np.broadcast_to(dark, col.shape), skirt * ends)


@dataclass
class _Inset:
    """A box's material with a second one set into its faces: ``outer`` everywhere, ``inner`` blended in by the
    filtered coverage ``coverage`` gives (in [0, 1]); ``half``: the box's half sizes (x, y, z)."""

    outer: Noisy
    inner: Noisy
    half: tuple[float, float, float]

    def coverage(self, hit: Hit, fa, fb) -> np.ndarray:
        raise NotImplementedError

    def __call__(self, hit: Hit, fa, fb, tex) -> np.ndarray:
        col = self.outer(hit, fa, fb, tex)
        cov = self.coverage(hit, fa, fb)
        idx = np.nonzero(cov > 0)[0]
        if idx.size:
            ta, tb = hit.ta, hit.tb
            col[idx] = mix(col[idx], self.inner.at(ta[idx], tb[idx], fa[idx], fb[idx], tex), cov[idx])
        return col


@dataclass
class CarCabin(_Inset):
    """Upper car body: dark, reflective windows (``inner``, the glass) on the four sides, paint (``outer``) on
    pillars and roof."""

    def coverage(self, hit: Hit, fa, fb) -> np.ndarray:
        ta, tb, face = hit.ta, hit.tb, hit.face
        length = np.where(face <= 1, 2 * self.half[2], 2 * self.half[0])
        h = 2 * self.half[1]
        glass_cov = (box_stripe(ta, fa, 0.1, length - 0.1) * box_stripe(tb, fb, 0.04, h - 0.06) * (face != 2)
                     * (face != 3))
        pillar = (face <= 1) * box_stripe(ta, fa, length / 2 - 0.06, length / 2 + 0.06)
        return glass_cov * (1 - pillar)


@dataclass
class Sign:
    """Traffic sign plate: white face with a red border and a dark symbol on face 4 (local -z), grey elsewhere."""

    back: Noisy
    half: tuple[float, float, float]

    def __call__(self, hit: Hit, fa, fb, tex) -> np.ndarray:
        col = self.back(hit, fa, fb, tex)
        ta, tb = hit.ta, hit.tb
        w, h = 2 * self.half[0], 2 * self.half[1]
        front = hit.face == 4
        face = np.broadcast_to(np.float32([0.8, 0.08, 0.07]), col.shape).copy()
        inner = rect(ta, tb, fa, fb, 0.08, w - 0.08, 0.08, h - 0.08)
        face = mix(face, np.broadcast_to(np.float32([0.92, 0.92, 0.9]), col.shape), inner)
        symbol = (rect(ta, tb, fa, fb, 0.35 * w, 0.65 * w, 0.2 * h, 0.8 * h)
                  * (1 - rect(ta, tb, fa, fb, 0.45 * w, 0.55 * w, 0.3 * h, 0.7 * h)))
        face = mix(face, np.broadcast_to(np.float32([0.08, 0.08, 0.1]), col.shape), symbol)
        return mix(col, face, front.astype(np.float32))


@dataclass
class Planks:
    """Floor or wooden surface: boards along ta with per-board tone, anisotropic grain and dark seams."""

    wood: Noisy
    board: float = 0.16
    board_len: float = 1.8
    relief: float = 1.0  # scales the per-board tone and the seams (0: an even surface)

    def __call__(self, hit: Hit, fa, fb, tex) -> np.ndarray:
        ta, tb = hit.ta, hit.tb
        col = self.wood(hit, fa, fb, tex)
        idx = np.floor(tb / self.board)
        tone = tex.noise.sample(idx * 37.0, idx * 11.0, np.zeros_like(idx))[:, 1]
        col = col * (1.0 + (0.12 * self.relief) * tone[:, None])
        seam = pulse_train(tb, fb, self.board, 0.0, 0.008)
        shift = np.mod(idx * 0.61, 1.0) * self.board_len
        seam = np.maximum(seam, pulse_train(ta + shift, fa, self.board_len, 0.0, 0.008))
        return col * (1.0 - (0.45 * self.relief) * seam[:, None])


@dataclass
class Books:
    """Bookshelf front: coloured book spines of varying width in rows, with shelf boards between rows."""

    wood: Noisy
    shelf_h: float = 0.38

    def __call__(self, hit: Hit, fa, fb, tex) -> np.ndarray:
        ta, tb = hit.ta, hit.tb
        col = self.wood(hit, fa, fb, tex)
        front = hit.face == 4
        row = np.floor(tb / self.shelf_h)
        spine = np.floor(ta / 0.045 + 7.0 * row)
        hue = tex.noise.sample(spine * 23.0, row * 51.0, np.full_like(spine, 0.0))
        book = np.clip(0.45 + 0.25 * hue, 0.05, 0.95).astype(np.float32)
        book = book * (1.0 + 0.1 * tex.noise_at(ta, tb, fa, fb, 0.004)[:, 0:1])
        fill = pulse_train(tb, fb, self.shelf_h, 0.03, self.shelf_h - 0.1) * front
        gaps = pulse_train(ta / 0.045 + 7.0 * row, fa / 0.045, 1.0, 0.0, 0.08)
        col = mix(col, book, fill)
        return col * (1.0 - 0.5 * (gaps * fill)[:, None])


@dataclass
class Picture:
    """Framed picture on face 4 (local -z): a colourful high-contrast noise image inside a dark frame."""

    frame: Noisy
    half: tuple[float, float, float]
    offset: tuple[float, float] = (0.0, 0.0)

    def __call__(self, hit: Hit, fa, fb, tex) -> np.ndarray:
        ta, tb = hit.ta, hit.tb
        col = self.frame(hit, fa, fb, tex)
        w, h = 2 * self.half[0], 2 * self.half[1]
        inner = rect(ta, tb, fa, fb, 0.05, w - 0.05, 0.05, h - 0.05) * (hit.face == 4)
        idx = np.nonzero(inner > 0)[0]
        if idx.size:
            n = tex.noise_at(ta[idx], tb[idx], fa[idx], fb[idx], 0.004, self.offset)
            art = np.clip(0.5 + 0.22 * n, 0.03, 0.97).astype(np.float32)
            col[idx] = mix(col[idx], art, inner[idx])
        return col


@dataclass
class Panels:
    """Door or cabinet front: a wooden surface with inset panels (darker outlines) on face 4 (local -z)."""

    wood: Noisy
    half: tuple[float, float, float]
    cols: int = 1
    rows: int = 2
    handle: bool = True

    def __call__(self, hit: Hit, fa, fb, tex) -> np.ndarray:
        ta, tb = hit.ta, hit.tb
        col = self.wood(hit, fa, fb, tex)
        w, h = 2 * self.half[0], 2 * self.half[1]
        front = (hit.face == 4).astype(np.float32)
        pw, ph = w / self.cols, h / self.rows
        outer = pulse_train(ta, fa, pw, 0.06, pw - 0.12) * pulse_train(tb, fb, ph, 0.06, ph - 0.12)
        inner = pulse_train(ta, fa, pw, 0.1, pw - 0.2) * pulse_train(tb, fb, ph, 0.1, ph - 0.2)
        col = col * (1.0 - 0.35 * ((outer - inner) * front)[:, None])
        if self.handle:
            knob = rect(ta, tb, fa, fb, w - 0.14, w - 0.08, h * 0.45, h * 0.5) * front
            col = mix(col, np.broadcast_to(np.float32([0.75, 0.72, 0.6]), col.shape), knob)
        return col


@dataclass
class WindowPane(_Inset):
    """Room window on face 4: a bright, slightly textured view (``inner``) framed by a white cross-bar frame
    (``outer``)."""

    def coverage(self, hit: Hit, fa, fb) -> np.ndarray:
        ta, tb = hit.ta, hit.tb
        w, h = 2 * self.half[0], 2 * self.half[1]
        return (pulse_train(ta, fa, w / 2, 0.05, w / 2 - 0.1) * pulse_train(tb, fb, h / 2, 0.05, h / 2 - 0.1)
                * (hit.face == 4))
