"""Synthetic sequences with exact ground truth, rendered by ray casting analytic primitives, written in the real
dataset layouts so that the ordinary readers load them unchanged.

``generate(scene, out, frames, seed)`` renders and writes one sequence and returns its folder:

- ``street``: KITTI odometry layout, 128x416 by default, KITTI-like intrinsics scaled to that size.
  ``OUT/sequences/NAME/{image_2 (RGB), image_0 (gray of the same camera)}/NNNNNN.png``, ``calib.txt``,
  ``times.txt`` (0.1 s a frame), ``OUT/poses/NAME.txt`` (camera-to-world 3x4 rows, first pose identity, KITTI
  camera convention x right, y down, z forward). calib.txt: P0 = P2 = [K | 0] are the one rendered camera;
  P1 = P3 = [K | (-fx * 0.54, 0, 0)] describe a stereo partner with KITTI's 0.54 m baseline that is *not*
  rendered (no image_1 / image_3); Tr is the identity. Ground truth next to them: ``depth_gt/`` (uint16 =
  round(z * 256), 0 = sky or beyond the uint16 range, 255.99 m), ``semantic_gt/`` (uint8 Cityscapes trainIds),
  ``dynamic_gt/`` (uint8, 255 on independently moving cars), ``exposure_gt.txt`` (a_i b_i),
  ``dynamic_objects_gt.json`` (per frame object-to-world poses of the moving cars) and ``synthetic.json`` (generator
  settings, ground plane).
- ``room``: ScanNet export layout in ``OUT/NAME``, 240x320 by default, ScanNet-like intrinsics:
  ``color/N.jpg`` (JPEG quality 95), ``depth/N.png`` (uint16 mm), ``pose/N.txt`` (4x4 camera-to-world, z-up
  world), ``intrinsic/intrinsic_{color,depth}.txt`` (same K: depth is rendered on the colour grid),
  ``label-filt/N.png`` (uint16 NYU40 ids directly, not raw ScanNet ids), ``exposure_gt.txt``, ``synthetic.json``.

Images follow I = clip(a_i * radiance + b_i + noise) quantised to 8 bits, with smooth a_i in [0.85, 1.15],
b_i in [-0.05, 0.05] and Gaussian noise of std 1.5/255. Depth is camera-frame z, exact to the quantisation.
Deterministic by seed (see ``camera.stream``); a shorter sequence is a prefix of a longer one with the same seed.

Harder sequences: ``generate(..., hardness=Hardness(...))`` (``frontend-eval synth`` flags in brackets), every
option off by default, when the output is byte-identical to a render without them:

- ``rotation=DEG`` (``--rotation``, 0 < DEG <= 12): fast hand-held rotation, the inter-frame rotation angle of
  median DEG degrees (a smooth speed profile within about +-25 % of DEG, never above 15 degrees), yaw sweeping back
  and forth, pitch and roll bounded, jitter about all three axes. Room: the centre wanders in the same free box
  (>= 0.4 m from furniture, so every pixel still has depth), 1 + DEG/4 times faster (2-9 cm a frame at 8 degrees);
  street: on top of the car's own orientation, the centre's path unchanged.
- ``exposure_jumps=True`` (``--exposure-jumps``): every 8-20 frames (seeded) a_i jumps by a factor in [0.6, 0.8] or
  [1.25, 1.6] and b_i by +-0.03, on top of the smooth drift; a_i stays in [0.45, 2.0], b_i in [-0.11, 0.11].
  exposure_gt.txt holds the true a_i b_i.
- ``motion_blur=S`` (``--motion-blur``, 0 <= S <= 1, the shutter's share of the frame interval): each image is the
  mean radiance of n renders (3 to 8, about 2 pixels of motion apart) at poses interpolated from frame i's pose to
  frame i+1's (slerp of the rotation, centre on the line) at t = S k / (n - 1), k = 0..n-1, moving cars moved to
  the same times; the noise is added once to that mean. Depth, semantics, moving-object masks, object poses and the
  written pose are those of the exposure start (t = 0, frame i's pose).
- ``lead_car=True`` (``--lead-car``, street): a high-roof van (labelled car) in the camera's lane, its centre
  8-10 m ahead at the camera's speed and lateral offset: nearly still in the image, about 10-18 % of its pixels
  (its rear 5.0-7.2 m away: a saloon 8-14 m ahead covers only 2-5 % at KITTI's field of view), in dynamic_gt and
  dynamic_objects_gt.json like the other moving cars (in place of the usual lead car, with its id). With
  ``traffic=False`` it is the one moving object.
- ``low_texture=F`` (``--low-texture``, 0 <= F <= 1): the share F of texture contrast removed from large surfaces
  (street: asphalt, curb, pavers, grass, facade plaster; room: walls, floor, ceiling); F = 1 leaves them
  flat-shaded.

With any option on, synthetic.json's ``hardness`` holds the options, the exposure-jump frames, the sub-frame count
of every blurred frame and the lead car's id (with all off there is no ``hardness`` entry: the file is as before).
"""

from __future__ import annotations

import multiprocessing
import os
import shutil
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from ...atomic import nearest_existing
from ...errors import ConfigError
from ...labels import CITYSCAPES_ID
from .camera import Exposure, apply_sensor, kitti_intrinsics, scannet_intrinsics, stream
from .hardness import ExposureJumps, Hardness, HardnessError, interpolate_pose, shutter_motion_px, subframe_count
from .render import Renderer, RenderOutput
from .room import RoomScene
from .street import CAM_HEIGHT, StreetScene, sky_color
from .texture import TextureBank
from .writers import FrameRecord, KittiWriter, ScanNetWriter

SCENES = ("street", "room")
DEFAULT_SIZE = {"street": (128, 416), "room": (240, 320)}
NOISE_SIGMA = 1.5 / 255.0

# Render world (y down) -> written room world (z up): x' = x, y' = z, z' = -y.
_Y_DOWN_TO_Z_UP = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0], [0, -1.0, 0, 0], [0, 0, 0, 1.0]])

__all__ = ["DEFAULT_SIZE", "MAX_FRAMES", "SCENES", "Hardness", "HardnessError", "check_disk_space", "check_frames",
           "estimated_disk_bytes", "generate"]

#: Disk one rendered frame takes: (fixed bytes, bytes per pixel), fitted (least squares, within 5 %) to what
#: renders wrote per frame (allocated blocks on ext4 with 4 KiB blocks, frames 4..12 of seed 3):
#: street 68.1 KB at 64x208, 195.6 KB at 128x416, 670.7 KB at 256x832 (5 PNGs a frame, about 2 KB of poses, times
#: and moving-object JSON); room 32.8 KB at 120x160, 89.6 KB at 240x320, 282.1 KB at 480x640 (JPEG, 2 PNGs, a
#: pose file). The fixed part is mostly the small files' block rounding.
DISK_PER_FRAME = {"street": (31_400, 3.0), "room": (19_600, 0.86)}

#: Memory generate holds per frame until the end, where it writes the poses and metadata of all frames at once
#: (measured with tracemalloc): street about 17 KB (the pose record with about 11 moving cars' poses, 4.1 KB, the
#: scene's per-frame camera path and road table, 0.3 KB, and the moving-object JSON built by the writer, 11.7 KB at
#: its peak); room about 0.9 KB (the pose record and the pose files' text).
MEMORY_PER_FRAME = {"street": 17_000, "room": 900}

#: Most frames one render may have: memory grows with the frame count (MEMORY_PER_FRAME; 1.7 GB for a street at
#: this cap), and so does the time spent before the first frame is written (the street's path is laid out frame by
#: frame, about 0.12 ms a frame). KITTI odometry's longest sequence has 4661 frames.
MAX_FRAMES = 100_000


def estimated_disk_bytes(scene: str, frames: int, height: int, width: int) -> int:
    """Bytes a render of ``frames`` frames at height x width writes: frames * (fixed + per-pixel * H * W)."""
    fixed, per_px = DISK_PER_FRAME[scene]
    return int(frames * (fixed + per_px * height * width))


def mount_point(folder: str | Path) -> Path:
    """The mount point of the file system holding the existing ``folder``."""
    p = Path(os.path.realpath(folder))
    while not os.path.ismount(p) and p != p.parent:
        p = p.parent
    return p


def _gb(n: float) -> str:
    """Bytes as GB: 3 significant digits, whole GB with thousands separators from 1000 GB on."""
    v = n / 1e9
    return f"{v:,.0f} GB" if v >= 1000 else f"{v:.3g} GB"


def check_frames(scene: str, frames: int, height: int, width: int) -> None:
    """ConfigError when ``frames`` is over MAX_FRAMES, saying why the cap is there."""
    if frames > MAX_FRAMES:
        per = MEMORY_PER_FRAME[scene]
        raise ConfigError(f"--frames {frames} is over the maximum of {MAX_FRAMES} frames: rendering keeps about "
                          f"{per / 1e3:.3g} KB per {scene} frame in memory until it writes every frame's pose at the "
                          f"end ({_gb(per * frames)} for {frames} frames, {_gb(per * MAX_FRAMES)} at the cap) and "
                          f"would write about {_gb(estimated_disk_bytes(scene, frames, height, width))} at "
                          f"{height}x{width}; render several shorter sequences (--seed, --name) instead")


def check_disk_space(scene: str, out: str | Path, frames: int, height: int, width: int) -> None:
    """ConfigError when the render would need more disk than is free where OUT is (or would be) created."""
    need = estimated_disk_bytes(scene, frames, height, width)
    folder = nearest_existing(out)
    free = shutil.disk_usage(folder).free
    if need > free:
        raise ConfigError(f"{out}: would need about {_gb(need)} for {frames} frames at {height}x{width}; "
                          f"{_gb(free)} free on {mount_point(folder)}")


def _pose(R: np.ndarray, c: np.ndarray) -> np.ndarray:
    """4x4 camera-to-world of rotation R and centre c."""
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, c
    return T


class _Job:
    """Everything needed to render and write any frame of one sequence (rebuilt identically in each worker)."""

    def __init__(self, scene: str, out: Path, name: str, frames: int, seed: int, h: int, w: int, create: bool,
                 traffic: bool = True, hardness: Hardness | None = None):
        self.scene, self.seed = scene, seed
        self.hard = hard = hardness or Hardness()
        self.textures = TextureBank(stream(seed, "textures"))
        self.exposure = Exposure(stream(seed, "exposure"))
        if hard.exposure_jumps:
            self.exposure = ExposureJumps(stream(seed, "exposure-jumps"), self.exposure)
        if scene == "street":
            self.K = kitti_intrinsics(h, w)
            self.sc = StreetScene(seed, frames, traffic=traffic, rotation=hard.rotation, lead_car=hard.lead_car,
                                  low_texture=hard.low_texture)
            self.renderer = Renderer(self.K, h, w, self.textures, lambda d: sky_color(d, self.textures),
                                     CITYSCAPES_ID["sky"], light_dir=np.array([0.45, -0.8, 0.35]))
            self.writer = KittiWriter(out, name, self.K, create=create)
            self.world = np.linalg.inv(_pose(*self.sc.camera(0)))  # KITTI: world = camera 0
        else:
            self.K = scannet_intrinsics(h, w)
            self.sc = RoomScene(seed, frames, rotation=hard.rotation, low_texture=hard.low_texture)
            self.renderer = Renderer(self.K, h, w, self.textures, lambda d: np.zeros((len(d), 3), np.float32),
                                     0, light_dir=np.array([0.3, -1.0, 0.2]), ambient=0.72)
            self.writer = ScanNetWriter(out, name, self.K, create=create)
            self.world = _Y_DOWN_TO_Z_UP

    def frame(self, i: int) -> FrameRecord:
        """Render frame i, write its images, return its pose, exposure and moving objects."""
        R, c = self.sc.camera(i)
        r = self.renderer.render(self.sc.primitives(i), R, c)
        color, subframes = r.color, 1
        if self.hard.motion_blur > 0:
            color, subframes = self.shutter(i, r, R, c)
        a, b = self.exposure(i)
        self.writer.write_frame(i, apply_sensor(color, a, b, NOISE_SIGMA, stream(self.seed, "sensor", i)), r)
        objects = []
        if self.scene == "street":
            objects = [(car.obj_id, self.world @ _pose(Rc, cc), car.dims) for car, Rc, cc in self.sc.moving(i)]
        return FrameRecord(self.world @ _pose(R, c), (a, b), objects, subframes)

    def shutter(self, i: int, start: RenderOutput, R0: np.ndarray, c0: np.ndarray) -> tuple[np.ndarray, int]:
        """(radiance averaged over the open shutter, sub-frame count): ``start`` (the render at frame i's pose) and
        n - 1 more renders at the poses from frame i's to frame i+1's at t = S k / (n - 1)."""
        S = self.hard.motion_blur
        R1, c1 = self.sc.camera(i + 1)
        n = subframe_count(shutter_motion_px(self.K, start.depth, R0, c0, *interpolate_pose(R0, c0, R1, c1, S)))
        total = start.color.astype(np.float64)
        for k in range(1, n):
            t = S * k / (n - 1)
            Rk, ck = interpolate_pose(R0, c0, R1, c1, t)
            total += self.renderer.render(self.sc.primitives(i, t), Rk, ck).color
        return (total / n).astype(np.float32), n


def _worker(args: tuple) -> list[FrameRecord]:
    """Worker process: render and write the frames ``indices`` of a sequence."""
    scene, out, name, frames, seed, h, w, traffic, hardness, indices = args
    cv2.setNumThreads(1)
    job = _Job(scene, out, name, frames, seed, h, w, create=False, traffic=traffic, hardness=hardness)
    return [job.frame(i) for i in indices]


def generate(scene: str, out: str | Path, frames: int, seed: int, height: int | None = None, width: int | None = None,
             name: str | None = None, workers: int | None = None, traffic: bool = True,
             hardness: Hardness | None = None) -> Path:
    """Render ``frames`` frames of ``scene`` ('street' or 'room') with ``seed`` into ``out``; return the sequence
    folder.

    ``traffic=False`` (street only) leaves out the moving cars: the same road, scenery, parked cars and camera path
    in a static world (``dynamic_gt`` all 0), e.g. for pretraining self-supervised depth where nothing moves.

    ``hardness`` (a ``Hardness``; default all off) makes the sequence harder: fast hand-held rotation, exposure
    jumps, motion blur, a lead car at the camera's speed (street), low-texture surfaces (see the module docstring).
    Out-of-range options raise HardnessError (a ValueError) naming the option when the Hardness is built.

    ``workers`` > 1 renders frames in that many spawned processes (the output is byte-identical; a script using it
    needs the usual ``if __name__ == "__main__":`` guard). Default 1: no subprocesses.

    Refused up front (ConfigError) before anything is written: more than ``MAX_FRAMES`` frames, or more disk
    (``estimated_disk_bytes``) than is free where ``out`` is or would be created.
    """
    if scene not in SCENES:
        raise ValueError(f"unknown scene {scene!r} (use one of {', '.join(SCENES)})")
    if int(frames) < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    if not traffic and scene != "street":
        raise ValueError(f"traffic=False applies to the street scene only, not {scene!r}")
    hardness = hardness or Hardness()
    if not isinstance(hardness, Hardness):
        raise ValueError(f"hardness must be a Hardness, got {hardness!r}")
    if hardness.lead_car and scene != "street":
        raise HardnessError("lead_car", f"applies to the street scene only, not {scene!r}")
    frames, seed, traffic = int(frames), int(seed), bool(traffic)
    h0, w0 = DEFAULT_SIZE[scene]
    h, w = int(height or h0), int(width or w0)
    check_frames(scene, frames, h, w)
    check_disk_space(scene, out, frames, h, w)
    name = name or f"{scene}_s{seed}"
    out = Path(out)
    workers = 1 if workers is None else max(1, int(workers))
    job = _Job(scene, out, name, frames, seed, h, w, create=True, traffic=traffic, hardness=hardness)
    if workers == 1:
        records = [job.frame(i) for i in range(frames)]
    else:
        parts = [list(range(k, frames, workers)) for k in range(workers)]
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(workers, mp_context=ctx) as pool:
            jobs = [(scene, out, name, frames, seed, h, w, traffic, hardness, idx) for idx in parts]
            results = list(pool.map(_worker, jobs))
        records = [None] * frames
        for idx, recs in zip(parts, results):
            for i, rec in zip(idx, recs):
                records[i] = rec
    meta = {"generator": "frontend_eval.datasets.synthetic", "scene": scene, "seed": seed, "frames": frames,
            "height": h, "width": w, "noise_sigma": NOISE_SIGMA}
    if scene == "street":
        meta.update(traffic=traffic, camera_height=CAM_HEIGHT,
                    ground_plane={"normal": [0.0, -1.0, 0.0], "point": [0.0, CAM_HEIGHT, 0.0],
                                  "frame": "the poses' world frame (= camera 0)"})
    else:
        meta.update(room_size_m=[job.sc.W, job.sc.D, job.sc.H], floor_plane={"normal": [0.0, 0.0, 1.0],
                                                                              "point": [0.0, 0.0, 0.0]})
    if hardness.active:
        meta["hardness"] = hardness_meta(job, records)
    return job.writer.finish(records, meta)


def hardness_meta(job: _Job, records: list[FrameRecord]) -> dict:
    """synthetic.json's record of the hardness options: their values, the exposure-jump frames, the sub-frames."""
    hard = job.hard
    meta: dict = hard.as_dict()
    if hard.rotation > 0:
        meta["rotation_unit"] = "median inter-frame rotation angle, degrees a frame (at most 15)"
    if hard.exposure_jumps:
        meta["exposure_jump_frames"] = job.exposure.jump_frames(len(records))
    if hard.motion_blur > 0:
        meta["motion_blur_subframes"] = [rec.subframes for rec in records]
        meta["motion_blur_ground_truth"] = ("depth, semantics, moving-object masks and poses of the exposure start "
                                            "(frame i's pose); the image averages poses from frame i's to frame "
                                            "i+1's at t = S k / (n - 1), k = 0..n-1")
    if hard.lead_car:
        meta["lead_car_id"] = job.sc.traffic.lead.obj_id
    return meta
