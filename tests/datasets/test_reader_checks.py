"""Bad inputs the readers and trajectory files must refuse (or warn about) instead of passing silently: frames of
another size, non-finite or non-positive intrinsics, non-orthonormal rotations, repeated and unordered timestamps."""

from __future__ import annotations

import json
import math
import re
import shutil
import struct
import time
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from frontend_eval.cli.main import main

from frontend_eval.datasets import open_dataset
from frontend_eval.datasets.base import frame_size
from frontend_eval.datasets.image_header import header_size, read_header_size
from frontend_eval.datasets.kitti_odometry import KittiOdometrySequence
from frontend_eval.datasets.scannet import ScanNetSequence
from frontend_eval.datasets.synthetic import generate
from frontend_eval.datasets.tum_rgbd import TumRgbdSequence, read_file_list
from frontend_eval.errors import DataError
from frontend_eval.trajectory_io import read_kitti_poses, read_tum_trajectory
from tests.support import KITTI_07, KITTI_SAMPLE, needs
from tests.support.layouts import (
    fmt,
    gradient_image,
    matrix_text,
    p_row,
    write_kitti_odometry,
    write_kitti_raw,
    write_png,
    write_scannet_scene,
    write_tum,
)

needs_07 = needs(KITTI_07)
needs_sample = needs(KITTI_SAMPLE)


def cli(*args) -> object:
    """The CLI's result for these arguments (exceptions are caught, as a user would see them)."""
    return CliRunner().invoke(main, [str(a) for a in args])


def assert_one_error_line(res, *needles: str) -> str:
    """Exit status 2, exactly one non-empty output line, starting 'error:' and holding every needle; no traceback."""
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1, res.output
    assert lines[0].startswith("error: ")
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    assert "Traceback" not in res.output
    return lines[0]


# ------------------------------------------------------------------------------------ 1. image headers, frame sizes

PNG_SIG = b"\x89PNG\r\n\x1a\n"
PNG_IEND = b"\x00\x00\x00\x00IEND\xaeB`\x82"


def png_bytes(width: int, height: int, body: bytes = b"") -> bytes:
    """A PNG's signature, IHDR (8-bit gray) with its CRC, ``body`` and IEND, put together by hand."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    chunk = struct.pack(">I", 13) + b"IHDR" + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    return PNG_SIG + chunk + body + PNG_IEND


def segment(marker: int, payload: bytes) -> bytes:
    """A JPEG marker segment: FF marker, length (payload + 2), payload."""
    return bytes([0xFF, marker]) + struct.pack(">H", len(payload) + 2) + payload


def jpeg_bytes(height: int, width: int, sof: int = 0xC0, app_bytes: int = 14) -> bytes:
    """SOI, APP0 of app_bytes, a DHT whose bytes would read as a bogus size, SOFn, SOS, some data, EOI."""
    app = segment(0xE0, b"JFIF\x00" + bytes(app_bytes - 5))
    dht = segment(0xC4, bytes([0x00, 0x07, 0x07, 0x09, 0x09, 0x01]))
    frame = segment(sof, bytes([8]) + struct.pack(">HH", height, width) + bytes([3]) + bytes(9))
    scan = segment(0xDA, bytes([3]) + bytes(6) + bytes([0, 63, 0]))
    return b"\xff\xd8" + app + dht + b"\xff" + frame + scan + bytes([0x12, 0x34, 0xFF, 0x00, 0x56]) + b"\xff\xd9"


def test_header_size_of_hand_made_png_and_jpeg():
    data = png_bytes(300, 200, body=b"\x00\x00\x00\x00IDAT\x35\xaf\x06\x1e")
    assert header_size(data, data[-12:]) == (200, 300)
    assert header_size(data[:-12], data[-24:-12]) is None  # no closing IEND: truncated
    bad_crc = bytearray(data)
    bad_crc[20] ^= 0x01  # a bit of the width flipped: the IHDR CRC no longer matches
    assert header_size(bytes(bad_crc), data[-12:]) is None
    jpg = jpeg_bytes(480, 640)
    assert header_size(jpg, jpg[-12:]) == (480, 640)  # the DHT before SOF0 is skipped, the fill byte too
    prog = jpeg_bytes(37, 1242, sof=0xC2)
    assert header_size(prog, prog[-2:]) == (37, 1242)  # progressive (SOF2)
    assert header_size(jpg[:-2], jpg[-14:-2]) is None  # no EOI: truncated
    assert header_size(b"BM" + bytes(60), bytes(12)) is None  # BMP: not read from the header
    assert header_size(b"\xff\xd8" + segment(0xDA, bytes(10)) + b"\xff\xd9", b"\xff\xd9") is None  # scan before SOF


def test_read_header_size_reads_a_jpeg_whole_when_its_sof_is_far(tmp_path):
    jpg = jpeg_bytes(123, 456, app_bytes=9000)  # SOF0 starts after byte 9000, beyond the first 4096 read
    assert header_size(jpg[:4096], jpg[-12:]) is None
    path = tmp_path / "far.jpg"
    path.write_bytes(jpg)
    assert read_header_size(path) == (123, 456)
    assert read_header_size(tmp_path / "missing.png") is None


def test_header_size_matches_a_full_decode_of_real_files(tmp_path):
    rng = np.random.default_rng(3)
    for k, (h, w, ch, dtype, ext) in enumerate([(37, 53, 1, np.uint8, "png"), (5, 300, 3, np.uint8, "png"),
                                                (64, 208, 1, np.uint16, "png"), (41, 67, 3, np.uint8, "jpg"),
                                                (480, 640, 1, np.uint8, "jpg")]):
        shape = (h, w) if ch == 1 else (h, w, ch)
        path = tmp_path / f"{k}.{ext}"
        assert cv2.imwrite(str(path), rng.integers(0, 255, size=shape).astype(dtype))
        decoded = cv2.imread(str(path), cv2.IMREAD_UNCHANGED).shape[:2]
        assert decoded == (h, w)
        assert read_header_size(path) == (h, w)


def test_kitti_odometry_frame_of_another_size_is_named(tmp_path):
    folder = write_kitti_odometry(tmp_path, n=4, hw=(40, 60))
    write_png(folder / "image_0" / "000002.png", gradient_image((42, 60)))
    with pytest.raises(DataError,
                       match=re.escape("000002.png: image is 42x60 (HxW) but frame 0 (000000.png) is 40x60")):
        open_dataset(tmp_path).sequence("00")
    res = cli("info", tmp_path)
    assert_one_error_line(res, str(folder / "image_0" / "000002.png"), "42x60", "40x60")


def test_kitti_raw_frame_of_another_size_is_named(tmp_path):
    drive = write_kitti_raw(tmp_path, n=3, hw=(40, 60))
    write_png(drive / "image_02" / "data" / "0000000001.png", gradient_image((40, 62), 3))
    with pytest.raises(DataError,
                       match=re.escape("0000000001.png: image is 40x62 (HxW) but frame 0 (0000000000.png) is 40x60")):
        open_dataset(tmp_path).sequences()


def test_scannet_jpeg_of_another_size_is_named(tmp_path):
    scene = write_scannet_scene(tmp_path, ids=(2, 10, 30), color_hw=(80, 120))
    write_png(scene / "color" / "30.jpg", gradient_image((80, 100), 3))
    with pytest.raises(DataError, match=re.escape("color/30.jpg: image is 80x100 (HxW) but frame 0 (2.jpg) is 80x120")):
        ScanNetSequence(scene)
    assert_one_error_line(cli("info", scene), "color/30.jpg", "80x100")


def test_tum_frame_of_another_size_is_named(tmp_path):
    seq = write_tum(tmp_path, hw=(60, 80))
    write_png(seq / "rgb" / "1.200000.png", gradient_image((48, 64), 3))
    with pytest.raises(DataError,
                       match=re.escape("rgb/1.200000.png: image is 48x64 (HxW) but frame 0 (1.000000.png) is 60x80")):
        TumRgbdSequence(seq)


def test_truncated_or_garbage_png_is_an_error_when_opened(tmp_path):
    folder = write_kitti_odometry(tmp_path, n=3, hw=(40, 60))
    frame1 = folder / "image_0" / "000001.png"
    whole = frame1.read_bytes()
    frame1.write_bytes(whole[:-12])  # everything but the IEND chunk
    with pytest.raises(DataError, match=re.escape("000001.png: cannot decode image (corrupt or not an image)")):
        KittiOdometrySequence(folder)
    frame1.write_bytes(whole[: len(whole) // 2])
    assert_one_error_line(cli("info", tmp_path), f"{frame1}: cannot decode image (corrupt or not an image)")
    frame1.write_bytes(b"not a png at all")
    with pytest.raises(DataError, match=re.escape("000001.png: cannot decode image")):
        KittiOdometrySequence(folder)


def test_other_formats_are_sized_by_decoding(tmp_path):
    folder = write_kitti_odometry(tmp_path, n=3, hw=(40, 60))
    bmp = tmp_path / "x.bmp"
    assert cv2.imwrite(str(bmp), gradient_image((40, 60)))
    shutil.copy(bmp, folder / "image_0" / "000001.png")  # a BMP under a .png name, of the right size: accepted
    assert KittiOdometrySequence(folder).src_hw == (40, 60)
    assert cv2.imwrite(str(bmp), gradient_image((40, 61)))
    shutil.copy(bmp, folder / "image_0" / "000001.png")
    with pytest.raises(DataError,
                       match=re.escape("000001.png: image is 40x61 (HxW) but frame 0 (000000.png) is 40x60")):
        KittiOdometrySequence(folder)


def test_checking_1000_frames_takes_well_under_a_second(tmp_path):
    src = write_png(tmp_path / "0.png", gradient_image((37, 122)))  # the cost does not depend on the size
    jpg = tmp_path / "0.jpg"
    assert cv2.imwrite(str(jpg), gradient_image((97, 130), 3))
    for first in (src, jpg):
        images = [first] + [shutil.copy(first, tmp_path / f"{i}{first.suffix}") for i in range(1, 1000)]
        t0 = time.perf_counter()
        hw = frame_size([Path(p) for p in images])
        elapsed = time.perf_counter() - t0
        assert hw == cv2.imread(str(first), cv2.IMREAD_UNCHANGED).shape[:2]
        assert elapsed < 0.5, f"{elapsed:.3f} s for 1000 {first.suffix} headers"


@needs_07
def test_real_kitti_07_sizes_from_headers_match_decoding():
    images = sorted((KITTI_07 / "sequences" / "07" / "image_0").glob("*.png"))
    assert len(images) == 160
    for p in images[::40]:
        assert read_header_size(p) == cv2.imread(str(p), cv2.IMREAD_UNCHANGED).shape[:2] == (370, 1226)
    seq = open_dataset(KITTI_07).sequence("07")
    assert seq.src_hw == (370, 1226) and len(seq) == 160


# ------------------------------------------------------------------------------------ 2. non-finite, intrinsics

def kitti_calib_with_p0(folder: Path, p0: str) -> None:
    """Replace calib.txt's first line (P0) by 'P0: ' + p0."""
    lines = (folder / "calib.txt").read_text().splitlines()
    lines[0] = "P0: " + p0
    (folder / "calib.txt").write_text("\n".join(lines) + "\n")


def test_kitti_calib_nan_and_nonpositive_focal_are_errors(tmp_path):
    folder = write_kitti_odometry(tmp_path, n=3)
    kitti_calib_with_p0(folder, "nan 0 30 0 0 110 20 0 0 0 1 0")
    with pytest.raises(DataError, match=re.escape("calib.txt:1: non-finite number 'nan' (number 1 of the line)")):
        KittiOdometrySequence(folder)
    assert_one_error_line(cli("info", tmp_path), f"{folder / 'calib.txt'}:1:", "non-finite number 'nan'")
    kitti_calib_with_p0(folder, "-100 0 30 0 0 110 20 0 0 0 1 0")
    with pytest.raises(DataError, match=re.escape("calib.txt:1: intrinsics: fx must be > 0, found -100")):
        KittiOdometrySequence(folder)
    kitti_calib_with_p0(folder, "100 0 30 0 0 0 20 0 0 0 1 0")
    with pytest.raises(DataError, match=re.escape("calib.txt:1: intrinsics: fy must be > 0, found 0")):
        KittiOdometrySequence(folder)


def test_kitti_times_with_inf_is_an_error(tmp_path):
    folder = write_kitti_odometry(tmp_path, n=3)
    (folder / "times.txt").write_text("0.0\n0.1\ninf\n")
    with pytest.raises(DataError, match=re.escape("times.txt:3: non-finite number 'inf'")):
        KittiOdometrySequence(folder)


def test_kitti_raw_calib_checks(tmp_path):
    drive = write_kitti_raw(tmp_path, n=2)
    calib = drive.parent / "calib_cam_to_cam.txt"
    text = calib.read_text()
    lines = text.splitlines()
    assert lines[7].startswith("P_rect_02:")  # line 8 of the file
    lines[7] = "P_rect_02: " + fmt(p_row(100.0, 0.0, 30.0, 20.0, tx=0.06))
    calib.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=re.escape("calib_cam_to_cam.txt:8: intrinsics: fy must be > 0, found 0")):
        open_dataset(tmp_path).sequences()
    lines[2] = "S_rect_00: nan 4.000000e+01"
    lines[7] = text.splitlines()[7]
    calib.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=re.escape("calib_cam_to_cam.txt:3: non-finite number 'nan'")):
        open_dataset(tmp_path).sequences()


def test_scannet_intrinsics_checked_and_inf_poses_still_invalid(tmp_path):
    scene = write_scannet_scene(tmp_path, inf_pose_ids=(10,))
    seq = ScanNetSequence(scene)  # the -inf pose of frame 10 is an invalid frame, not an error
    np.testing.assert_array_equal(seq.valid, [True, False, True])
    assert np.all(np.isnan(seq.poses[1]))
    np.testing.assert_allclose(seq.poses[2][:3, 3], [3.0, 0.0, 0.0])
    path = scene / "intrinsic" / "intrinsic_color.txt"
    K = np.eye(4)
    K[0, 0], K[1, 1], K[0, 2], K[1, 2] = 100.0, np.nan, 60.0, 40.0
    path.write_text(matrix_text(K))
    with pytest.raises(DataError,
                       match=re.escape("intrinsic_color.txt:2: non-finite number 'nan' (number 2 of the line)")):
        ScanNetSequence(scene)
    K[1, 1], K[0, 0] = 100.0, 0.0
    path.write_text(matrix_text(K))
    with pytest.raises(DataError, match=re.escape("intrinsic_color.txt:1: intrinsics: fx must be > 0, found 0")):
        ScanNetSequence(scene)
    assert_one_error_line(cli("info", scene), f"{path}:1:", "fx must be > 0")


def test_tum_calib_and_file_list_checks(tmp_path):
    seq = write_tum(tmp_path)
    (seq / "calib.txt").write_text("# fx fy cx cy\nnan 525.0 319.5 239.5\n")
    with pytest.raises(DataError, match=re.escape("calib.txt:2: non-finite number 'nan' (number 1 of the line)")):
        TumRgbdSequence(seq)
    (seq / "calib.txt").write_text("525.0 -525.0 319.5 239.5\n")
    with pytest.raises(DataError, match=re.escape("calib.txt:1: intrinsics: fy must be > 0, found -525")):
        TumRgbdSequence(seq)
    (seq / "calib.txt").write_text("520.0 521.0 319.5 239.5 0.1 -0.2 0 0 0\n")
    assert TumRgbdSequence(seq).K[0, 0] == pytest.approx(520.0 * 320 / 80)
    lines = (seq / "rgb.txt").read_text().splitlines()
    lines[4] = "inf rgb/1.100000.png"  # line 5
    (seq / "rgb.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=re.escape("rgb.txt:5: non-finite number 'inf'")):
        TumRgbdSequence(seq)


# ------------------------------------------------------------------------------------ 3. orthonormal rotations

def rot_z(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def kitti_pose_lines(rotations: list[np.ndarray], digits: str = ".6e") -> str:
    """KITTI pose rows [R | (i, 0, 0.5 i)] printed with the given format."""
    rows = []
    for i, R in enumerate(rotations):
        T = np.hstack([R, [[float(i)], [0.0], [0.5 * i]]])
        rows.append(" ".join(format(v, digits) for v in T.ravel()))
    return "\n".join(rows) + "\n"


def test_kitti_pose_with_scaled_rotation_is_an_error(tmp_path):
    write_kitti_odometry(tmp_path, n=4)
    Rs = [rot_z(0.1 * i) for i in range(4)]
    (tmp_path / "poses" / "00.txt").write_text(kitti_pose_lines(Rs))  # 7 significant digits: accepted
    seq = open_dataset(tmp_path).sequence("00")
    np.testing.assert_allclose(seq.poses[3][:3, :3], rot_z(0.3), atol=1e-6)
    Rs[2] = 2.0 * Rs[2]  # (2R)^T (2R) - I = 3 I: max deviation 3
    (tmp_path / "poses" / "00.txt").write_text(kitti_pose_lines(Rs))
    msg = "00.txt:3: rotation is not orthonormal: max|R^T R - I| = 3 > tolerance 0.001"
    with pytest.raises(DataError, match=re.escape(msg)):
        open_dataset(tmp_path).sequence("00")
    assert_one_error_line(cli("info", tmp_path), str(tmp_path / "poses" / "00.txt") + ":3:", "max|R^T R - I| = 3")


def test_kitti_pose_reflection_and_small_deviation(tmp_path):
    path = tmp_path / "poses.txt"
    path.write_text(kitti_pose_lines([np.eye(3), np.diag([1.0, 1.0, -1.0])]))
    with pytest.raises(DataError, match=re.escape("poses.txt:2: rotation has det(R) = -1, not > 0")):
        read_kitti_poses(path)
    c, s = math.cos(0.2), math.sin(0.2)
    R = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])  # about x: first row (1, 0, 0)
    R[0] *= 1.0004  # R^T R - I = diag(1.0004^2 - 1, 0, 0): 8.0016e-4 <= 1e-3, within the tolerance
    path.write_text(kitti_pose_lines([np.eye(3), R], ".9e"))
    assert read_kitti_poses(path).shape == (2, 4, 4)
    R[0] *= 1.001 / 1.0004  # 1.001^2 - 1 = 2.001e-3
    path.write_text(kitti_pose_lines([np.eye(3), R], ".9e"))
    with pytest.raises(DataError, match=re.escape("poses.txt:2: rotation is not orthonormal: max|R^T R - I| = 0.002")):
        read_kitti_poses(path)


def test_evaluate_kitti_refuses_a_scaled_rotation(tmp_path):
    Rs = [rot_z(0.05 * i) for i in range(6)]
    (tmp_path / "gt.txt").write_text(kitti_pose_lines(Rs))
    Rs[1] = Rs[1] * 2.0
    (tmp_path / "est.txt").write_text(kitti_pose_lines(Rs))
    res = cli("evaluate", "--gt", tmp_path / "gt.txt", "--est", tmp_path / "est.txt", "--format", "kitti")
    assert_one_error_line(res, f"{tmp_path / 'est.txt'}:2:", "not orthonormal", "tolerance 0.001")


def test_scannet_pose_rotation_and_last_row(tmp_path):
    scene = write_scannet_scene(tmp_path, ids=(2, 10, 30), inf_pose_ids=(10,))
    T = np.eye(4)
    T[:3, :3] = 2.0 * rot_z(0.3)
    (scene / "pose" / "30.txt").write_text(matrix_text(T))
    with pytest.raises(DataError, match=re.escape("pose/30.txt:1: rotation is not orthonormal: "
                                                  "max|R^T R - I| = 3 > tolerance 0.001")):
        ScanNetSequence(scene)
    assert_one_error_line(cli("info", scene), f"{scene / 'pose' / '30.txt'}:1:", "not orthonormal")
    T[:3, :3] = rot_z(0.3)
    T[3] = [0.0, 0.0, 1.0, 1.0]
    (scene / "pose" / "30.txt").write_text(matrix_text(T))
    with pytest.raises(DataError, match=re.escape("pose/30.txt:4: last row must be 0 0 0 1, found 0 0 1 1")):
        ScanNetSequence(scene)
    T[3] = [0.0, 0.0, 0.0, 1.0]
    (scene / "pose" / "30.txt").write_text("# camera to world\n" + matrix_text(T))
    assert ScanNetSequence(scene).valid.tolist() == [True, False, True]


def measured_deviation(rotations: np.ndarray) -> float:
    """max over the rotations of max|R^T R - I|, computed here with plain numpy."""
    return max(float(np.abs(R.T @ R - np.eye(3)).max()) for R in rotations)


@needs_sample
@needs_07
def test_real_kitti_poses_are_far_inside_the_tolerance():
    for f in [*sorted((KITTI_SAMPLE / "poses").glob("*.txt")), KITTI_07 / "poses" / "07.txt"]:
        rows = np.loadtxt(f).reshape(-1, 3, 4)
        assert measured_deviation(rows[:, :, :3]) < 1e-6, f  # measured: 2.0e-7 and 1.6e-7
        assert len(read_kitti_poses(f)) == len(rows)


def test_synthetic_poses_pass(tmp_path):
    street = generate("street", tmp_path / "street", frames=3, seed=0, height=32, width=104)
    room = generate("room", tmp_path / "room", frames=3, seed=0, height=24, width=32)
    rows = np.loadtxt(street.parents[1] / "poses" / f"{street.name}.txt").reshape(-1, 3, 4)
    assert measured_deviation(rows[:, :, :3]) < 1e-8
    assert measured_deviation([np.loadtxt(room / "pose" / f"{i}.txt")[:3, :3] for i in range(3)]) < 1e-8
    assert open_dataset(tmp_path / "street").sequence(street.name).poses.shape == (3, 4, 4)
    assert ScanNetSequence(room).valid.all()


# ------------------------------------------------------------------------------------ 4. repeated timestamps

def tum_rows(times, seed: int = 0) -> list[list[float]]:
    """TUM rows (t x y z qx qy qz qw), rounded to 6 decimals, a smooth random walk with varied rotations."""
    rng = np.random.default_rng(seed)
    pos = np.cumsum(rng.normal(size=(len(times), 3)) * 0.3 + [0.5, 0.0, 0.2], axis=0)
    rows = []
    for t, p in zip(times, pos):
        q = rng.normal(size=4) * [0.1, 0.1, 0.1, 1.0]
        q /= np.linalg.norm(q)
        rows.append([round(float(v), 6) for v in (t, *p, *q)])
    return rows


def write_tum_rows(path: Path, rows, header: bool = True) -> Path:
    text = "# timestamp tx ty tz qx qy qz qw\n" if header else ""
    path.write_text(text + "".join(" ".join(f"{v:.6f}" for v in r) + "\n" for r in rows))
    return path


def test_tum_trajectory_repeated_timestamp_names_both_lines(tmp_path):
    rows = tum_rows([1.0, 1.1, 1.2, 1.3])
    rows[3][0] = 1.1  # line 5 (after the header) repeats line 3's timestamp
    path = write_tum_rows(tmp_path / "gt.tum", rows)
    with pytest.raises(DataError, match=re.escape("gt.tum:5: timestamp 1.100000 repeats the one on line 3")):
        read_tum_trajectory(path)
    est = write_tum_rows(tmp_path / "est.tum", tum_rows([1.0, 1.1, 1.2, 1.3], seed=1))
    res = cli("evaluate", "--gt", path, "--est", est, "--format", "tum", "--snippet-length", "2")
    assert_one_error_line(res, f"{path}:5:", "repeats the one on line 3")


def test_tum_file_lists_repeated_timestamp(tmp_path):
    seq = write_tum(tmp_path)
    lines = (seq / "rgb.txt").read_text().splitlines()  # 3 comment lines, then 1.0 1.1 1.2 1.3 on lines 4-7
    lines[5] = "1.1 rgb/1.200000.png"  # line 6 repeats line 5's 1.100000
    (seq / "rgb.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=re.escape("rgb.txt:6: timestamp 1.1 repeats the one on line 5")):
        read_file_list(seq / "rgb.txt")
    assert_one_error_line(cli("info", tmp_path), f"{seq / 'rgb.txt'}:6:", "repeats the one on line 5")
    seq2 = write_tum(tmp_path / "b", depth_ts=(1.005, 1.115, 1.225, 1.005))
    with pytest.raises(DataError, match=re.escape("depth.txt:7: timestamp 1.005000 repeats the one on line 4")):
        TumRgbdSequence(seq2)


# ------------------------------------------------------------------------------------ 5. unordered ground truth

def zhou_windows(gt_xyz: np.ndarray, est_xyz: np.ndarray, L: int) -> np.ndarray:
    """SfMLearner's compute_ate on every L-window of positions (rotations equal in both: positions relative to the
    window's first frame suffice), written out independently of the package."""
    out = []
    for i in range(len(gt_xyz) - L + 1):
        g = gt_xyz[i:i + L] - gt_xyz[i]
        p = est_xyz[i:i + L] - est_xyz[i]
        s = np.sum(g * p) / np.sum(p ** 2)
        out.append(np.sqrt(np.sum((s * p - g) ** 2)) / L)
    return np.array(out)


def test_unordered_ground_truth_is_sorted_with_one_warning(tmp_path):
    times = [1.0 + 0.1 * i for i in range(12)]
    gt = tum_rows(times)
    rng = np.random.default_rng(5)
    est = [[r[0] + 0.003, *np.round(0.5 * np.array(r[1:4]) + rng.normal(size=3) * 0.05, 6), *r[4:]] for r in gt]
    perm = [0, 1, 2, 5, 3, 4, 8, 6, 7, 11, 9, 10]
    gt_sorted = write_tum_rows(tmp_path / "gt_sorted.tum", gt)
    gt_shuffled = write_tum_rows(tmp_path / "gt_shuffled.tum", [gt[j] for j in perm])
    est_path = write_tum_rows(tmp_path / "est.tum", est)
    # rows in the shuffled file: t = 1.0 1.1 1.2 1.5 1.3 ...; the first earlier than its predecessor is 1.3, on
    # data row 5, i.e. line 6 after the header; its predecessor is line 5 (1.5).
    with pytest.warns(UserWarning) as record:
        ts, poses = read_tum_trajectory(gt_shuffled)
    assert len(record) == 1
    assert str(record[0].message).startswith(f"{gt_shuffled}:6: timestamp 1.300000 is earlier than line 5's 1.500000")
    ts0, poses0 = read_tum_trajectory(gt_sorted)
    np.testing.assert_array_equal(ts, [round(t, 6) for t in times])
    np.testing.assert_array_equal(ts, ts0)
    np.testing.assert_array_equal(poses, poses0)

    a = cli("evaluate", "--gt", gt_sorted, "--est", est_path, "--format", "tum", "--json")
    b = cli("evaluate", "--gt", gt_shuffled, "--est", est_path, "--format", "tum", "--json")
    assert a.exit_code == 0 and b.exit_code == 0, (a.output, b.output)
    ja, jb = json.loads(a.stdout), json.loads(b.stdout)
    assert ja == jb
    assert "warning" not in a.stderr
    warned = [ln for ln in b.stderr.splitlines() if ln.startswith("warning:")]
    assert len(warned) == 1 and f"{gt_shuffled}:6:" in warned[0] and "sorted by timestamp" in warned[0]
    ref = zhou_windows(np.array([r[1:4] for r in gt]), np.array([r[1:4] for r in est]), 5)
    assert jb["n_snippets"] == len(ref) == 8
    assert jb["zhou_ate_mean"] == pytest.approx(float(ref.mean()), rel=1e-9)
    assert jb["zhou_ate_std"] == pytest.approx(float(ref.std()), rel=1e-9)
