"""Small hand-made datasets in each real on-disk layout (KITTI odometry, KITTI raw, ScanNet export, TUM RGB-D)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


def gradient_image(hw: tuple[int, int], channels: int = 1, seed: int = 0) -> np.ndarray:
    """A uint8 test image with some texture."""
    h, w = hw
    rng = np.random.default_rng(seed)
    base = (np.add.outer(np.arange(h) * 3, np.arange(w) * 2) % 256).astype(np.uint8)
    noise = rng.integers(0, 20, size=(h, w), dtype=np.uint8)
    img = (base + noise).astype(np.uint8)
    return img if channels == 1 else np.dstack([img, 255 - img, img // 2])


def write_png(path: Path, img: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), img), path
    return path


def p_row(fx: float, fy: float, cx: float, cy: float, tx: float = 0.0) -> list[float]:
    """A rectified 3x4 projection P = K [I | (tx, 0, 0)] as 12 row-major numbers."""
    return [fx, 0.0, cx, fx * tx, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]


def fmt(vals) -> str:
    return " ".join(f"{v:.12e}" for v in vals)


# ---------------------------------------------------------------------------------------------- KITTI odometry

def write_kitti_odometry(root: Path, seq: str = "00", n: int = 4, hw: tuple[int, int] = (40, 60),
                         cameras: tuple[int, ...] = (0,), times: bool = True, n_poses: int | None = None,
                         P0=(100.0, 110.0, 30.0, 20.0), P2=(120.0, 125.0, 31.0, 19.0, -0.06),
                         gt_folders: bool = False) -> Path:
    """sequences/SEQ/image_k/NNNNNN.png, calib.txt (P0..P3), times.txt, poses/SEQ.txt (translation x = i metres)."""
    folder = root / "sequences" / seq
    for k in cameras:
        for i in range(n):
            write_png(folder / f"image_{k}" / f"{i:06d}.png", gradient_image(hw, 3 if k >= 2 else 1, i))
    P = {0: p_row(*P0), 1: p_row(*P0, tx=-0.54), 2: p_row(*P2), 3: p_row(*P2[:4], tx=-0.47)}
    (folder / "calib.txt").write_text("".join(f"P{k}: {fmt(P[k])}\n" for k in range(4))
                                      + f"Tr: {fmt(np.eye(4)[:3].ravel())}\n")
    if times:
        (folder / "times.txt").write_text("".join(f"{0.1036 * i:.6e}\n" for i in range(n)))
    if n_poses is None:
        n_poses = n
    if n_poses:
        rows = []
        for i in range(n_poses):
            T = np.eye(4)
            T[0, 3] = float(i)
            T[2, 3] = 0.5 * i
            rows.append(fmt(T[:3].ravel()))
        (root / "poses").mkdir(parents=True, exist_ok=True)
        (root / "poses" / f"{seq}.txt").write_text("\n".join(rows) + "\n")
    if gt_folders:
        for i in range(n):
            depth = np.full(hw, 2560, np.uint16)  # 10 m
            depth[0, :] = 0
            write_png(folder / "depth_gt" / f"{i:06d}.png", depth)
            sem = np.full(hw, 13, np.uint8)  # car
            sem[:, : hw[1] // 2] = 0  # road
            sem[0, 0] = 200  # out of the label set -> ignore
            write_png(folder / "semantic_gt" / f"{i:06d}.png", sem)
            dyn = np.zeros(hw, np.uint8)
            dyn[:, hw[1] // 2:] = 255
            write_png(folder / "dynamic_gt" / f"{i:06d}.png", dyn)
    return folder


# ---------------------------------------------------------------------------------------------- KITTI raw

def oxts_line(lat: float, lon: float, alt: float, roll: float, pitch: float, yaw: float) -> str:
    """One OXTS packet: 25 floats then 5 integer flags (30 numbers)."""
    vals = [lat, lon, alt, roll, pitch, yaw] + [0.0] * 19
    return " ".join(f"{v:.15g}" for v in vals) + " 4 10 4 4 0\n"


def write_kitti_raw(root: Path, date: str = "2011_09_26", drive: str = "0001", hw: tuple[int, int] = (40, 60),
                    packets: list[tuple] = (), n: int | None = None, cam2_tx: float = 0.06,
                    K=(100.0, 105.0, 30.0, 20.0), timestamps: list[str] | None = None, gray: bool = True) -> Path:
    """DATE/calib_*.txt (identity velo/imu extrinsics, P_rect_02 with x-offset cam2_tx) and one drive with image_02,
    image_00 (gray), oxts/data and timestamps."""
    date_dir = root / date
    date_dir.mkdir(parents=True, exist_ok=True)
    fx, fy, cx, cy = K
    (date_dir / "calib_cam_to_cam.txt").write_text(
        "calib_time: 09-Jan-2012 13:57:47\n"
        "corner_dist: 9.950000e-02\n"
        f"S_rect_00: {hw[1]:.6e} {hw[0]:.6e}\n"
        f"R_rect_00: {fmt(np.eye(3).ravel())}\n"
        f"P_rect_00: {fmt(p_row(fx, fy, cx, cy))}\n"
        f"S_rect_02: {hw[1]:.6e} {hw[0]:.6e}\n"
        f"R_rect_02: {fmt(np.eye(3).ravel())}\n"
        f"P_rect_02: {fmt(p_row(fx, fy, cx, cy, tx=cam2_tx))}\n")
    (date_dir / "calib_velo_to_cam.txt").write_text(
        "calib_time: 15-Mar-2012 11:37:16\n"
        f"R: {fmt(np.eye(3).ravel())}\nT: 0 0 0\n"
        "delta_f: 0.000000e+00 0.000000e+00\ndelta_c: 0.000000e+00 0.000000e+00\n")
    (date_dir / "calib_imu_to_velo.txt").write_text(
        "calib_time: 25-May-2012 16:47:16\n"
        f"R: {fmt(np.eye(3).ravel())}\nT: 0 0 0\n")
    drive_dir = date_dir / f"{date}_drive_{drive}_sync"
    n = len(packets) if n is None else n
    for i in range(n):
        write_png(drive_dir / "image_02" / "data" / f"{i:010d}.png", gradient_image(hw, 3, i))
        if gray:
            write_png(drive_dir / "image_00" / "data" / f"{i:010d}.png", gradient_image(hw, 1, i))
    if packets:
        (drive_dir / "oxts" / "data").mkdir(parents=True, exist_ok=True)
        for i, p in enumerate(packets):
            (drive_dir / "oxts" / "data" / f"{i:010d}.txt").write_text(oxts_line(*p))
    if timestamps is None:
        timestamps = [f"2011-09-26 13:02:{25 + i}.{964389445 - i:09d}" for i in range(n)]
    for cam in ("image_02", "image_00") if gray else ("image_02",):
        (drive_dir / cam).mkdir(parents=True, exist_ok=True)
        (drive_dir / cam / "timestamps.txt").write_text("".join(t + "\n" for t in timestamps))
    return drive_dir


# ---------------------------------------------------------------------------------------------- ScanNet

def matrix_text(M: np.ndarray) -> str:
    return "".join(" ".join(f"{v:.9g}" for v in row) + "\n" for row in M)


def write_scannet_scene(root: Path, name: str = "scene0000_00", ids=(2, 10, 30), color_hw=(80, 120),
                        depth_hw=(40, 60), Kc=(100.0, 100.0, 60.0, 40.0), Kd=(50.0, 50.0, 25.0, 20.0),
                        inf_pose_ids=(10,), labels: np.ndarray | None = None, depth_intrinsics: bool = True) -> Path:
    """color/N.jpg, depth/N.png (mm, value 1000 + 60·v + u), pose/N.txt (translation x = N / 10), intrinsic/*.txt,
    label-filt/N.png (the ``labels`` array, uint16, at colour size) when given."""
    scene = root / name
    for fid in ids:
        write_png(scene / "color" / f"{fid}.jpg", gradient_image(color_hw, 3, fid))
        dh, dw = depth_hw
        depth = (1000 + 60 * np.arange(dh)[:, None] + np.arange(dw)[None, :]).astype(np.uint16)
        write_png(scene / "depth" / f"{fid}.png", depth)
        T = np.eye(4)
        T[0, 3] = fid / 10.0
        if fid in inf_pose_ids:
            T[:] = -np.inf
        (scene / "pose").mkdir(parents=True, exist_ok=True)
        (scene / "pose" / f"{fid}.txt").write_text(matrix_text(T))
        if labels is not None:
            write_png(scene / "label-filt" / f"{fid}.png", labels.astype(np.uint16))
    (scene / "intrinsic").mkdir(parents=True, exist_ok=True)
    for fname, (fx, fy, cx, cy) in (("intrinsic_color.txt", Kc), ("intrinsic_depth.txt", Kd)):
        if fname == "intrinsic_depth.txt" and not depth_intrinsics:
            continue
        K = np.eye(4)
        K[0, 0], K[1, 1], K[0, 2], K[1, 2] = fx, fy, cx, cy
        (scene / "intrinsic" / fname).write_text(matrix_text(K))
    return scene


def write_label_tsv(path: Path, pairs: list[tuple[int, int]]) -> Path:
    """A scannetv2-labels.combined.tsv with the real header's first columns and the given (id, nyu40id) rows."""
    lines = ["id\traw_category\tcategory\tcount\tnyu40id\teigen13id\tnyuClass"]
    lines += [f"{i}\tthing{i}\tthing{i}\t1\t{nyu}\t0\tclass{nyu}" for i, nyu in pairs]
    path.write_text("\n".join(lines) + "\n")
    return path


# ---------------------------------------------------------------------------------------------- TUM RGB-D

def write_tum(root: Path, name: str = "rgbd_dataset_freiburg1_xyz", rgb_ts=(1.0, 1.1, 1.2, 1.3),
              depth_ts=(1.005, 1.115, 1.225, 1.31), gt=(), hw=(60, 80)) -> Path:
    """rgb.txt / depth.txt (with TUM's # header lines), rgb/*.png, depth/*.png (value 5000 = 1 m), groundtruth.txt
    with the given (t, tx, ty, tz, qx, qy, qz, qw) rows."""
    seq = root / name
    seq.mkdir(parents=True, exist_ok=True)
    head = "# color images\n# file: 'rgbd_dataset.bag'\n# timestamp filename\n"
    lines = []
    for i, t in enumerate(rgb_ts):
        write_png(seq / "rgb" / f"{t:.6f}.png", gradient_image(hw, 3, i))
        lines.append(f"{t:.6f} rgb/{t:.6f}.png")
    (seq / "rgb.txt").write_text(head + "\n".join(lines) + "\n")
    lines = []
    for i, t in enumerate(depth_ts):
        write_png(seq / "depth" / f"{t:.6f}.png", np.full(hw, 5000 * (i + 1), np.uint16))
        lines.append(f"{t:.6f} depth/{t:.6f}.png")
    (seq / "depth.txt").write_text(head.replace("color", "depth") + "\n".join(lines) + "\n")
    if gt:
        text = "# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n"
        text += "".join(" ".join(f"{v:.6f}" for v in row) + "\n" for row in gt)
        (seq / "groundtruth.txt").write_text(text)
    return seq
