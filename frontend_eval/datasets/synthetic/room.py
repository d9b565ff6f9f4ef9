"""The room scene: a ~6 x 5 x 3 m room (textured walls, wooden floor, ceiling) with a table and chairs, a sofa,
a cabinet, a bookshelf, pictures, a door and a window, seen by a hand-held camera wandering in the free middle.

Render world: y down, floor y = 0, ceiling y = -height, room x in [0, W], z in [0, D]. Walls are slabs just
outside the room, so every ray hits something (no background). The camera stays in a central box that keeps at
least ~0.4 m from all furniture; it moves 1-3 cm a frame with slow yaw sweeps and high-frequency jitter.

Harder variants (``hardness.Hardness``): ``rotation`` replaces the camera's orientation by a fast hand-held one
(``hardness.HandHeldRotation``: median ``rotation`` degrees a frame, yaw sweeping +-100 degrees, pitch 1-24 degrees
down, some roll) and runs the same wandering of the centre faster (time scaled by 1 + rotation / 4: 2-9 cm a frame at
8 degrees), still inside the same central box; ``low_texture`` removes that share of texture contrast from walls,
floor and ceiling.
"""

from __future__ import annotations

import numpy as np

from ...labels import NYU40_ID as N
from .camera import SmoothSignal, stream
from .hardness import ROOM_SWEEPS, HandHeldRotation
from .materials import Books, Noisy, Panels, Picture, Planks, WindowPane, flattened
from .primitives import Box, Primitive, rot_x, rot_y, rot_z

WALL_T = 0.2


def _uniform(rng, lo, hi) -> float:
    """One uniform draw in [lo, hi) as a Python float."""
    return float(rng.uniform(lo, hi))


class RoomScene:
    """Static room geometry and the hand-held camera trajectory."""

    name = "room"

    def __init__(self, seed: int, frames: int, rotation: float = 0.0, low_texture: float = 0.0):
        rng = stream(seed, "room-layout")
        self.W, self.D, self.H = _uniform(rng, 5.6, 6.4), _uniform(rng, 4.8, 5.4), _uniform(rng, 2.7, 3.1)
        self.prims: list[Primitive] = []
        self.low_texture = float(low_texture)
        self._shell(rng)
        self._furniture(rng)
        crng = stream(seed, "room-camera")
        self.pos = [SmoothSignal(crng, (60.0, 180.0), 3) for _ in range(3)]
        self.pos_j = [SmoothSignal(crng, (2.5, 7.0), 5) for _ in range(3)]
        self.yaw = SmoothSignal(crng, (250.0, 600.0), 3)
        self.yaw0 = _uniform(crng, -np.pi, np.pi)
        self.pitch = SmoothSignal(crng, (80.0, 250.0), 3)
        self.roll = SmoothSignal(crng, (60.0, 200.0), 3)
        self.ang_j = [SmoothSignal(crng, (2.5, 7.0), 5) for _ in range(3)]
        self.turn = None
        self.pace = 1.0  # time scale of the centre's wandering
        if rotation > 0:
            self.turn = HandHeldRotation(seed, rotation, lambda i: np.eye(3), ROOM_SWEEPS, self.yaw0)
            self.pace = 1.0 + rotation / 4.0

    # -- geometry ------------------------------------------------------------------------------------------
    def _shell(self, rng) -> None:
        """Floor, ceiling and four walls (slabs just outside the room)."""
        W, D, H, t = self.W, self.D, self.H, WALL_T
        tone = np.array([0.80, 0.77, 0.70]) * rng.uniform(0.85, 1.05) + rng.uniform(-0.05, 0.05, 3)
        paint = Noisy(tuple(np.clip(tone, 0, 1)), fine=0.004, coarse=0.08, c_fine=0.11, c_coarse=0.08, hue=0.015)
        floor = Planks(Noisy((0.52, 0.36, 0.22), fine=(0.02, 0.003), coarse=0.25, c_fine=0.25, c_coarse=0.12,
                             hue=0.04), board=_uniform(rng, 0.12, 0.2))
        ceiling = Noisy((0.88, 0.88, 0.86), fine=0.004, coarse=0.1, c_fine=0.08, c_coarse=0.08, hue=0.01)
        if self.low_texture > 0:
            f = self.low_texture
            paint, ceiling = flattened(paint, f), flattened(ceiling, f)
            floor = Planks(flattened(floor.wood, f), board=floor.board, relief=1.0 - f)
        self.prims += [
            Box((W / 2, t / 2, D / 2), (W / 2 + t, t / 2, D / 2 + t), material=floor, label=N["floor"]),
            Box((W / 2, -H - t / 2, D / 2), (W / 2 + t, t / 2, D / 2 + t), material=ceiling, label=N["ceiling"]),
            Box((-t / 2, -H / 2, D / 2), (t / 2, H / 2, D / 2), material=paint, label=N["wall"]),
            Box((W + t / 2, -H / 2, D / 2), (t / 2, H / 2, D / 2), material=paint, label=N["wall"]),
            Box((W / 2, -H / 2, -t / 2), (W / 2, H / 2, t / 2), material=paint, label=N["wall"]),
            Box((W / 2, -H / 2, D + t / 2), (W / 2, H / 2, t / 2), material=paint, label=N["wall"]),
        ]

    def _walls(self) -> list[tuple[np.ndarray, np.ndarray, float]]:
        """(origin on the floor at the wall's left end seen from inside, along-wall unit vector, length) per wall."""
        W, D = self.W, self.D
        return [(np.array([W, 0.0, D]), np.array([-1.0, 0.0, 0.0]), W),   # far wall z = D
                (np.array([0.0, 0.0, D]), np.array([0.0, 0.0, -1.0]), D),  # wall x = 0
                (np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]), W),  # near wall z = 0
                (np.array([W, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), D)]   # wall x = W

    def _on_wall(self, wall, a: float, size, y_bottom: float, material_fn, label: int, gap: float = 0.0) -> None:
        """Add a box of size (w, h, d) against a wall: centre a metres along it, bottom y_bottom above the floor.

        Its local -z face (face 4) looks into the room, local x runs along the wall from left to right.
        """
        origin, along, _ = wall
        inward = np.array([-along[2], 0.0, along[0]])  # along rotated by -90 deg about y: into the room
        w, h, d = size
        R = rot_y(np.arctan2(-inward[0], -inward[2]))
        c = origin + along * a + inward * (gap + d / 2)
        c[1] = -(y_bottom + h / 2)
        half = (w / 2, h / 2, d / 2)
        self.prims.append(Box(c, half, R, material=material_fn(half), label=label))

    def _furniture(self, rng) -> None:
        """Sofa, pictures, bookshelf, door, cabinet, window, table and chairs along the walls."""
        walls = self._walls()
        shift = int(rng.integers(4))  # a cyclic shift keeps the corner layout collision-free
        far, left, near, right = (walls[(k + shift) % 4] for k in range(4))
        wood = Noisy((0.45, 0.30, 0.18), fine=(0.015, 0.003), coarse=0.2, c_fine=0.22, c_coarse=0.12, hue=0.04,
                     offset=tuple(rng.uniform(0, 1, 2)))
        light_wood = Noisy((0.70, 0.58, 0.42), fine=(0.015, 0.003), coarse=0.2, c_fine=0.2, c_coarse=0.1, hue=0.03,
                           offset=tuple(rng.uniform(0, 1, 2)))
        fabric = Noisy(tuple(rng.uniform(0.2, 0.6, 3)), fine=0.003, coarse=0.08, c_fine=0.25, c_coarse=0.15, hue=0.05,
                       offset=tuple(rng.uniform(0, 1, 2)))
        frame = Noisy((0.12, 0.10, 0.09), fine=0.005, coarse=0.1, c_fine=0.1, c_coarse=0.1)
        white = Noisy((0.92, 0.92, 0.9), fine=0.005, coarse=0.1, c_fine=0.05, c_coarse=0.05)
        sky = Noisy((0.65, 0.75, 0.85), fine=0.01, coarse=0.2, c_fine=0.15, c_coarse=0.25, hue=0.06)

        # Sofa on the far wall, pictures above it.
        a = _uniform(rng, 1.7, far[2] - 1.7)
        self._on_wall(far, a, (2.0, 0.42, 0.9), 0.0, lambda h: fabric, N["sofa"])
        self._on_wall(far, a, (2.0, 0.5, 0.22), 0.42, lambda h: fabric, N["sofa"])
        for da in (-1.1, 1.1):
            self._on_wall(far, a + da, (0.2, 0.22, 0.9), 0.42, lambda h: fabric, N["sofa"])
        for da in (-0.55, 0.55):
            size = (_uniform(rng, 0.4, 0.8), _uniform(rng, 0.35, 0.6), 0.03)
            off = tuple(rng.uniform(0, 1, 2))
            self._on_wall(far, a + da, size, _uniform(rng, 1.3, 1.6), lambda h, o=off: Picture(frame, h, o),
                          N["picture"])
        # Bookshelf and door on the left wall.
        a = _uniform(rng, 0.8, 1.6)
        self._on_wall(left, a, (1.0, 2.0, 0.35), 0.0, lambda h: Books(wood), N["bookshelf"])
        self._on_wall(left, _uniform(rng, a + 1.3, left[2] - 0.7), (0.9, 2.05, 0.04), 0.0,
                      lambda h: Panels(light_wood, h, 1, 2), N["door"])
        # Cabinet and window on the right wall, a picture in between.
        a = _uniform(rng, 0.8, 1.5)
        self._on_wall(right, a, (1.0, 0.95, 0.45), 0.0, lambda h: Panels(wood, h, 2, 2), N["cabinet"])
        aw = _uniform(rng, a + 1.6, right[2] - 1.0)
        self._on_wall(right, aw, (1.3, 1.2, 0.04), 0.95, lambda h: WindowPane(white, sky, h), N["window"])
        off = tuple(rng.uniform(0, 1, 2))
        self._on_wall(right, a, (0.6, 0.45, 0.03), 1.5, lambda h, o=off: Picture(frame, h, o), N["picture"])
        # Table with two chairs near the left end of the near wall, a picture on that wall.
        self._table_set(near, _uniform(rng, 1.0, 1.4), wood, fabric)
        off = tuple(rng.uniform(0, 1, 2))
        self._on_wall(near, near[2] - _uniform(rng, 1.2, 2.0), (0.8, 0.6, 0.03), _uniform(rng, 1.3, 1.6),
                      lambda h, o=off: Picture(frame, h, o), N["picture"])

    def _table_set(self, wall, a: float, wood: Noisy, fabric: Noisy) -> None:
        """A 1.4 x 0.8 m table 0.3 m from the wall, a chair at its right end and one pushed under its front edge."""
        self._on_wall(wall, a, (1.4, 0.04, 0.8), 0.71, lambda h: wood, N["table"], gap=0.3)
        for da in (-0.65, 0.65):
            for gap in (0.33, 1.03):
                self._on_wall(wall, a + da, (0.05, 0.71, 0.05), 0.0, lambda h: wood, N["table"], gap=gap)
        self._chair(wall, a + 1.0, 0.5, facing=1, wood=wood, fabric=fabric)
        self._chair(wall, a, 1.0, facing=2, wood=wood, fabric=fabric)

    def _chair(self, wall, a: float, gap: float, facing: int, wood: Noisy, fabric: Noisy) -> None:
        """A chair (seat, back, four legs) with its front edge at (a, gap); back away from the table."""
        self._on_wall(wall, a, (0.45, 0.05, 0.45), 0.43, lambda h: fabric, N["chair"], gap=gap)
        if facing == 1:
            self._on_wall(wall, a + 0.2, (0.05, 0.5, 0.45), 0.48, lambda h: wood, N["chair"], gap=gap)
        else:
            self._on_wall(wall, a, (0.45, 0.5, 0.05), 0.48, lambda h: wood, N["chair"], gap=gap + 0.4)
        for da in (-0.2, 0.2):
            for dg in (0.0, 0.4):
                self._on_wall(wall, a + da, (0.04, 0.43, 0.04), 0.0, lambda h: wood, N["chair"], gap=gap + dg)

    # -- camera --------------------------------------------------------------------------------------------
    def camera(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(R_wc, centre) of frame i: smooth wandering in the free middle of the room plus hand-held jitter."""
        amp = np.array([0.65, 0.18, 0.35])
        centre = np.array([self.W / 2, -1.45, self.D / 2])
        t = i if self.turn is None else self.pace * i
        c = (centre + amp * np.array([float(p(t)) for p in self.pos])
             + 0.003 * np.array([float(p(i)) for p in self.pos_j]))
        if self.turn is not None:
            return self.turn(i), c
        jit = np.radians(0.35) * np.array([float(j(i)) for j in self.ang_j])
        yaw = self.yaw0 + 2.4 * float(self.yaw(i)) + jit[0]
        pitch = -0.22 + 0.15 * float(self.pitch(i)) + jit[1]
        roll = 0.05 * float(self.roll(i)) + jit[2]
        return rot_y(yaw) @ rot_x(pitch) @ rot_z(roll), c

    def primitives(self, i: int, dt: float = 0.0) -> list[Primitive]:
        """The (static) primitives to render at frame i (and at any time dt frames after it)."""
        return self.prims
