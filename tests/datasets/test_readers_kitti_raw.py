"""KITTI raw reader: OXTS -> camera-2 poses (pykitti convention) against hand-derived metres/rotations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from frontend_eval.datasets import (
    detect_kind,
    eigen_test_drives,
    eigen_test_files,
    open_dataset,
)
from frontend_eval.datasets.kitti_raw import KittiRawSequence
from frontend_eval.errors import DataError
from tests.support.layouts import oxts_line, write_kitti_raw

ER = 6378137.0
LAT0, LON0, ALT0 = 49.0, 8.4, 110.0
# longitude step that is exactly 10 m east at the first fix's Mercator scale cos(lat0)
DLON_10M = 10.0 * 180.0 / (math.pi * ER * math.cos(math.radians(LAT0)))


def test_two_fixes_10m_east_with_quarter_turn(tmp_path):
    packets = [(LAT0, LON0, ALT0, 0.0, 0.0, 0.0), (LAT0, LON0 + DLON_10M, ALT0 + 2.0, 0.0, 0.0, math.pi / 2)]
    write_kitti_raw(tmp_path, packets=packets, cam2_tx=0.0)
    ds = open_dataset(tmp_path)
    assert ds.kind == "kitti_raw" and ds.sequence_names == ["2011_09_26_drive_0001_sync"]
    seq = ds.sequence("2011_09_26_drive_0001_sync")
    # identity extrinsics, no cam2 offset -> T_w_cam2 = T_w_imu: origin at the first fix, 10 m east, 2 m up
    np.testing.assert_allclose(seq.poses[0], np.eye(4), atol=1e-9)
    np.testing.assert_allclose(seq.poses[1][:3, 3], [10.0, 0.0, 2.0], atol=1e-6)
    np.testing.assert_allclose(seq.poses[1][:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)


def test_cam2_offset_is_applied_as_pykitti_does(tmp_path):
    packets = [(LAT0, LON0, ALT0, 0.0, 0.0, 0.0), (LAT0, LON0 + DLON_10M, ALT0, 0.0, 0.0, math.pi / 2)]
    write_kitti_raw(tmp_path, packets=packets, cam2_tx=0.06)
    seq = open_dataset(tmp_path).sequence("2011_09_26_drive_0001_sync")
    # T_cam2_imu = translation (+0.06, 0, 0) -> camera 2 at -0.06 m along the IMU's x
    np.testing.assert_allclose(seq.poses[0][:3, 3], [-0.06, 0.0, 0.0], atol=1e-9)
    # after a +90 degree yaw the IMU's x points north: camera at (10, -0.06, 0)
    np.testing.assert_allclose(seq.poses[1][:3, 3], [10.0, -0.06, 0.0], atol=1e-6)
    gray = open_dataset(tmp_path, camera=0).sequence("2011_09_26_drive_0001_sync")
    np.testing.assert_allclose(gray.poses[0][:3, 3], [0.0, 0.0, 0.0], atol=1e-9)


def test_scale_from_first_latitude_and_euler_order(tmp_path):
    dlat = 1e-4  # about 11.1 m north
    roll, pitch, yaw = 0.1, 0.2, 0.3
    packets = [(LAT0, LON0, ALT0, 0.0, 0.0, 0.0), (LAT0 + dlat, LON0 + DLON_10M, ALT0, roll, pitch, yaw)]
    write_kitti_raw(tmp_path, packets=packets, cam2_tx=0.0)
    seq = open_dataset(tmp_path).sequence("2011_09_26_drive_0001_sync")
    x, y, _ = seq.poses[1][:3, 3]
    assert x == pytest.approx(10.0, abs=1e-6)  # east uses the FIRST fix's scale, not cos(lat1)
    assert y == pytest.approx(ER * math.radians(dlat), abs=1e-3)  # Mercator north ~ er·dlat near lat0
    # R = Rz(yaw) Ry(pitch) Rx(roll): the body x axis maps to (cos p cos y, cos p sin y, -sin p)
    R = seq.poses[1][:3, :3]
    expect = [math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), -math.sin(pitch)]
    np.testing.assert_allclose(R[:, 0], expect, atol=1e-12)
    # body y axis: Rz Ry (0, cos r, sin r) = (cy sp sr - sy cr, sy sp sr + cy cr, cp sr)
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    np.testing.assert_allclose(R[:, 1], [cy * sp * sr - sy * cr, sy * sp * sr + cy * cr, cp * sr], atol=1e-12)


def test_intrinsics_timestamps_and_frames(tmp_path):
    packets = [(LAT0, LON0, ALT0, 0, 0, 0)] * 3
    ts = ["2011-09-26 13:02:25.964389445", "2011-09-26 13:02:26.068389445", "2011-09-26 13:02:26.172000000"]
    write_kitti_raw(tmp_path, packets=packets, hw=(40, 60), K=(100.0, 105.0, 30.0, 20.0), timestamps=ts)
    seq = open_dataset(tmp_path).sequence("2011_09_26_drive_0001_sync")
    assert len(seq) == 3 and seq.info().extra["camera"] == "image_02"
    np.testing.assert_allclose(seq.K, [[100 * 416 / 60, 0, 30 * 416 / 60], [0, 105 * 3.2, 20 * 3.2], [0, 0, 1]])
    np.testing.assert_allclose(np.diff(seq.timestamps), [0.104, 0.103610555], atol=1e-6)
    f = seq[1]
    assert f.color.shape == (128, 416, 3) and f.T_w_c.shape == (4, 4) and f.path.name == "0000000001.png"


def test_without_oxts_no_poses_and_date_folder_root(tmp_path):
    write_kitti_raw(tmp_path, n=2)
    seq = open_dataset(tmp_path / "2011_09_26").sequence("2011_09_26_drive_0001_sync")
    assert seq.poses is None and seq[0].T_w_c is None
    assert detect_kind(tmp_path) == "kitti_raw" and detect_kind(tmp_path / "2011_09_26") == "kitti_raw"


def test_bad_oxts_and_timestamps_are_named(tmp_path):
    drive = write_kitti_raw(tmp_path, packets=[(LAT0, LON0, ALT0, 0, 0, 0)] * 2)
    bad = drive / "oxts" / "data" / "0000000001.txt"
    bad.write_text("49.0 8.4 110.0\n")
    with pytest.raises(DataError) as err:
        KittiRawSequence(drive)
    assert f"{bad}:1:" in str(err.value) and "expected 30 numbers" in str(err.value)
    bad.unlink()
    with pytest.raises(DataError, match="0000000001.txt: OXTS file is missing"):
        KittiRawSequence(drive)
    bad.write_text(oxts_line(LAT0, LON0, ALT0, 0, 0, 0))
    (drive / "image_02" / "timestamps.txt").write_text("2011-09-26 13:02:25.964389445\n2011-09-26 25:99\n")
    with pytest.raises(DataError, match=r"image_02/timestamps.txt:2: cannot parse timestamp"):
        KittiRawSequence(drive)
    (drive / "image_02" / "timestamps.txt").write_text("2011-09-26 13:02:25.964389445\n")
    with pytest.raises(DataError, match=r"timestamps.txt: 1 timestamps"):
        KittiRawSequence(drive)


def test_missing_calibration_is_named(tmp_path):
    drive = write_kitti_raw(tmp_path, packets=[(LAT0, LON0, ALT0, 0, 0, 0)] * 2)
    (drive.parent / "calib_imu_to_velo.txt").unlink()
    with pytest.raises(DataError, match="calib_imu_to_velo.txt: calibration file is missing"):
        KittiRawSequence(drive)
    text = (drive.parent / "calib_cam_to_cam.txt").read_text().replace("P_rect_02:", "P_rect_2:")
    (drive.parent / "calib_cam_to_cam.txt").write_text(text)
    with pytest.raises(DataError, match="calib_cam_to_cam.txt: no 'P_rect_02' entry"):
        KittiRawSequence(drive)


def test_eigen_split_lists():
    drives = eigen_test_drives()
    assert len(drives) == 28 and len(set(drives)) == 28
    assert "2011_09_26_drive_0002_sync" in drives and "2011_10_03_drive_0047_sync" in drives
    assert eigen_test_drives(sync_suffix=False)[0] == "2011_09_26_drive_0002"
    files = eigen_test_files()
    assert len(files) == 697 and len(set(files)) == 697
    assert files[0] == "2011_09_26/2011_09_26_drive_0002_sync/image_02/data/0000000000.png"
    assert {f.split("/")[1] for f in files} == set(drives)


def test_timestamp_fallbacks(tmp_path):
    drive = write_kitti_raw(tmp_path, n=2, gray=False)
    (drive / "image_02" / "timestamps.txt").unlink()
    (drive / "oxts").mkdir()
    (drive / "oxts" / "timestamps.txt").write_text("2011-09-26 13:02:25.5\n2011-09-26 13:02:25.75\n")
    seq = KittiRawSequence(drive)
    np.testing.assert_allclose(np.diff(seq.timestamps), [0.25], atol=1e-6)
    assert seq.info().extra["timestamp_source"].endswith("oxts/timestamps.txt")
    (drive / "oxts" / "timestamps.txt").unlink()
    with pytest.warns(UserWarning, match="10 Hz"):
        seq = KittiRawSequence(drive)
    np.testing.assert_allclose(seq.timestamps, [0.0, 0.1])
