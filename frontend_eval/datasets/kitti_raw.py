"""KITTI raw reader: ``DATE/{calib_cam_to_cam,calib_imu_to_velo,calib_velo_to_cam}.txt`` and drives
``DATE/DATE_drive_XXXX_sync/{image_02,image_00}/data/NNNNNNNNNN.png``, ``oxts/data/NNNNNNNNNN.txt``, timestamps.

Camera poses are derived from OXTS the way pykitti does: Mercator projection with scale cos(lat0) from the first
packet, origin at the first fix, R = Rz(yaw)·Ry(pitch)·Rx(roll); T_w_camk = T_w_imu · inv(T_camk_imu) with
T_camk_imu = Tk · R_rect_00 · T_cam0unrect_velo · T_velo_imu and Tk a translation x = P_rect_0k[0,3]/P_rect_0k[0,0].
"""

from __future__ import annotations

from datetime import datetime, timezone
from importlib import resources
from pathlib import Path

import numpy as np

from ..errors import DataError
from .base import (
    Dataset,
    Frame,
    Sequence,
    SequenceInfo,
    data_lines,
    existing_folder,
    frame_size,
    load_color_gray,
    numbered_files,
    parse_float_row,
    scale_intrinsics,
)
from .kitti_odometry import (
    calib_matrix,
    check_camera,
    check_size,
    default_timestamps,
    pick_camera,
    projection_matrix,
    read_calib,
)

DEFAULT_SIZE = (128, 416)
EARTH_RADIUS_M = 6378137.0
OXTS_FIELDS = 30
CALIB_FILES = ("calib_cam_to_cam.txt", "calib_imu_to_velo.txt", "calib_velo_to_cam.txt")


def rot_x(t: float) -> np.ndarray:
    """Rotation by t radians about x."""
    c, s = np.cos(t), np.sin(t)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(t: float) -> np.ndarray:
    """Rotation by t radians about y."""
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(t: float) -> np.ndarray:
    """Rotation by t radians about z."""
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def mercator_xyz(lat: float, lon: float, alt: float, scale: float) -> np.ndarray:
    """tx = s·lon·π·er/180, ty = s·er·ln(tan((90+lat)·π/360)), tz = alt (er = 6378137 m)."""
    tx = scale * lon * np.pi * EARTH_RADIUS_M / 180.0
    ty = scale * EARTH_RADIUS_M * np.log(np.tan((90.0 + lat) * np.pi / 360.0))
    return np.array([tx, ty, alt], dtype=np.float64)


def oxts_to_poses(packets: np.ndarray) -> np.ndarray:
    """(N, >=6) OXTS rows (lat lon alt roll pitch yaw ...) -> (N, 4, 4) T_w_imu, Mercator scale cos(lat0·π/180),
    translation relative to the first fix, rotation Rz(yaw)·Ry(pitch)·Rx(roll) kept absolute (pykitti)."""
    packets = np.asarray(packets, dtype=np.float64)
    scale = np.cos(packets[0, 0] * np.pi / 180.0)
    origin = mercator_xyz(packets[0, 0], packets[0, 1], packets[0, 2], scale)
    poses = np.tile(np.eye(4), (len(packets), 1, 1))
    for i, p in enumerate(packets):
        poses[i, :3, :3] = rot_z(p[5]) @ rot_y(p[4]) @ rot_x(p[3])
        poses[i, :3, 3] = mercator_xyz(p[0], p[1], p[2], scale) - origin
    return poses


def rigid(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4x4 [R | t]."""
    T = np.eye(4)
    T[:3, :3] = np.reshape(R, (3, 3))
    T[:3, 3] = np.reshape(t, 3)
    return T


def cam_imu_transform(cam_to_cam: Path, velo_to_cam: Path, imu_to_velo: Path, camera: int) -> np.ndarray:
    """T_camk_imu = Tk · R_rect_00 · T_cam0unrect_velo · T_velo_imu,
    Tk = translation x = P_rect_0k[0,3]/P_rect_0k[0,0]."""
    cc = read_calib(cam_to_cam, text_keys=("calib_time",))
    P = calib_matrix(cc, f"P_rect_0{camera}", cam_to_cam, (3, 4))
    R_rect = np.eye(4)
    R_rect[:3, :3] = calib_matrix(cc, "R_rect_00", cam_to_cam, (3, 3))
    vc = read_calib(velo_to_cam, text_keys=("calib_time",))
    T_cam0unrect_velo = rigid(calib_matrix(vc, "R", velo_to_cam, (3, 3)), calib_matrix(vc, "T", velo_to_cam, (3, 1)))
    iv = read_calib(imu_to_velo, text_keys=("calib_time",))
    T_velo_imu = rigid(calib_matrix(iv, "R", imu_to_velo, (3, 3)), calib_matrix(iv, "T", imu_to_velo, (3, 1)))
    Tk = np.eye(4)
    Tk[0, 3] = P[0, 3] / P[0, 0]
    return Tk @ R_rect @ T_cam0unrect_velo @ T_velo_imu


def parse_kitti_timestamp(text: str, path: Path, line: int) -> float:
    """'2011-09-26 13:02:25.964389445' -> POSIX seconds (UTC assumed), nanosecond fraction kept."""
    s = text.strip()
    base, _, frac = s.partition(".")
    try:
        t0 = datetime.strptime(base, "%Y-%m-%d %H:%M:%S").replace(tzinfo=timezone.utc).timestamp()
        f = float("0." + frac) if frac else 0.0
        if frac and not frac.isdigit():
            raise ValueError
    except ValueError:
        raise DataError(path, f"cannot parse timestamp {s[:40]!r} (expected 'YYYY-MM-DD HH:MM:SS.fffffffff')",
                        line) from None
    return t0 + f


def read_kitti_timestamps(path: Path, frame_ids: list[int]) -> np.ndarray:
    """A KITTI raw timestamps.txt (line k = frame k) -> seconds of the given frames; DataError when a line does not
    parse or a frame has no line."""
    rows = [parse_kitti_timestamp(s, path, k) for k, s in data_lines(path, "timestamp file")]
    if frame_ids and max(frame_ids) >= len(rows):
        raise DataError(path, f"{len(rows)} timestamps, but the images go up to frame {max(frame_ids)}")
    return np.array([rows[i] for i in frame_ids], dtype=np.float64)


def read_oxts_packet(path: Path) -> np.ndarray:
    """One oxts/data/NNNNNNNNNN.txt: a line of 30 numbers (lat lon alt roll pitch yaw ...)."""
    lines = data_lines(path, "OXTS file")
    if not lines:
        raise DataError(path, "OXTS file is empty")
    k, s = lines[0]
    vals = parse_float_row(s, path, k, OXTS_FIELDS, finite=False)
    if not np.all(np.isfinite(vals[:6])):
        raise DataError(path, "non-finite position/orientation", k)
    return vals


def eigen_test_drives(sync_suffix: bool = True) -> list[str]:
    """The 28 drives of Eigen et al.'s KITTI test split (697 images), as drive folder names ('..._sync')."""
    text = resources.files("frontend_eval").joinpath("data/eigen_test_drives.txt").read_text()
    names = [s.strip() for s in text.splitlines() if s.strip() and not s.startswith("#")]
    return [n + "_sync" if sync_suffix else n for n in names]


def eigen_test_files() -> list[str]:
    """The 697 test images of Eigen et al.'s split, 'DATE/DRIVE_sync/image_02/data/NNNNNNNNNN.png', in SfMLearner's
    test_files_eigen.txt order."""
    text = resources.files("frontend_eval").joinpath("data/eigen_test_files.txt").read_text()
    return [s.strip() for s in text.splitlines() if s.strip() and not s.startswith("#")]


class KittiRawSequence(Sequence):
    """One KITTI raw drive (``DATE/DATE_drive_XXXX_sync``) with the date folder's calibration."""

    kind = "kitti_raw"

    def __init__(self, folder: str | Path, calib_dir: str | Path | None = None, size: tuple[int, int] = DEFAULT_SIZE,
                 camera: str | int = "auto"):
        self.root = Path(folder)
        self.name = self.root.name
        if not self.root.is_dir():
            raise DataError(self.root, "drive folder does not exist")
        self.calib_dir = Path(calib_dir) if calib_dir is not None else self.root.parent
        self.height, self.width = check_size(size)
        self.camera = pick_camera(self.root, check_camera(camera), "image_0{}")
        self.image_dir = self.root / f"image_0{self.camera}" / "data"
        self.images = numbered_files(self.image_dir, (".png",), contiguous=False)
        n = len(self.images)
        ids = [int(p.stem) for p in self.images]

        cam_to_cam = self.calib_dir / CALIB_FILES[0]
        cc = read_calib(cam_to_cam, text_keys=("calib_time",))
        P = projection_matrix(cc, f"P_rect_0{self.camera}", cam_to_cam)
        self.src_hw = frame_size(self.images)
        self.K = scale_intrinsics(P[:3, :3], self.src_hw, (self.height, self.width))

        ts_img = self.root / f"image_0{self.camera}" / "timestamps.txt"
        ts_oxts = self.root / "oxts" / "timestamps.txt"
        if ts_img.is_file():
            self.timestamps, self.timestamp_source = read_kitti_timestamps(ts_img, ids), ts_img
        elif ts_oxts.is_file():
            self.timestamps, self.timestamp_source = read_kitti_timestamps(ts_oxts, ids), ts_oxts
        else:
            self.timestamps, self.timestamp_source = default_timestamps(n, ts_img), None

        self.poses = None
        oxts_dir = self.root / "oxts" / "data"
        if oxts_dir.is_dir():
            packets = np.stack([read_oxts_packet(oxts_dir / f"{p.stem}.txt") for p in self.images])
            T_w_imu = oxts_to_poses(packets)
            T_cam_imu = cam_imu_transform(cam_to_cam, self.calib_dir / CALIB_FILES[2], self.calib_dir / CALIB_FILES[1],
                                          self.camera)
            self.poses = T_w_imu @ np.linalg.inv(T_cam_imu)
        self.valid = np.ones(n, dtype=bool)
        self.class_names = None

    def _load(self, i: int) -> Frame:
        path = self.images[i]
        color, gray = load_color_gray(path, (self.height, self.width))
        T = None if self.poses is None else self.poses[i].copy()
        return Frame(index=i, timestamp=float(self.timestamps[i]), color=color, gray=gray, K=self.K.copy(), T_w_c=T,
                     valid=True, path=path)

    def info(self) -> SequenceInfo:
        inf = super().info()
        inf.extra.update({
            "camera": f"image_0{self.camera}",
            "source_width": int(self.src_hw[1]),
            "source_height": int(self.src_hw[0]),
            "pose_source": "oxts (pykitti convention, world = first fix)" if self.poses is not None else None,
            "timestamp_source": str(self.timestamp_source) if self.timestamp_source is not None else None,
        })
        return inf


def date_folders(root: Path) -> list[Path]:
    """The root itself when it holds calib_cam_to_cam.txt, else its subfolders that do."""
    if (root / CALIB_FILES[0]).is_file():
        return [root]
    return sorted(p for p in root.iterdir() if p.is_dir() and (p / CALIB_FILES[0]).is_file())


class KittiRawDataset(Dataset):
    """A KITTI raw root: ``DATE/`` folders (or one DATE folder) holding calibration and drive folders."""

    kind = "kitti_raw"

    def __init__(self, root: str | Path, size: tuple[int, int] = DEFAULT_SIZE, camera: str | int = "auto"):
        self.root = existing_folder(root)
        self.size = check_size(size)
        self.camera = check_camera(camera)
        self.folders: dict[str, Path] = {}
        for date in date_folders(self.root):
            for p in date.iterdir():
                if p.is_dir() and "_drive_" in p.name:
                    self.folders[p.name] = p
        if not self.folders:
            raise DataError(self.root, "not a KITTI raw root: expected DATE/calib_cam_to_cam.txt and "
                                       "DATE/DATE_drive_XXXX_sync/ folders")

    def _open(self, name: str, folder: Path) -> KittiRawSequence:
        return KittiRawSequence(folder, folder.parent, self.size, self.camera)
