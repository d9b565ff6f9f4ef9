"""TUM RGB-D reader: associate.py semantics (nearest within 0.02 s, further rejected), intrinsics, depth factor."""

from __future__ import annotations

import math

import numpy as np
import pytest

from frontend_eval.datasets import detect_kind, open_dataset
from frontend_eval.datasets.tum_rgbd import TumRgbdSequence, camera_from_name
from frontend_eval.errors import ConfigError, DataError
from tests.support.layouts import write_tum


def quat_z(theta: float) -> tuple[float, float, float, float]:
    """(qx, qy, qz, qw) of a rotation by theta about z."""
    return 0.0, 0.0, math.sin(theta / 2), math.cos(theta / 2)


GT = [
    (0.990, 9.0, 9.0, 9.0, *quat_z(0.0)),  # 10 ms from frame 0, loses to the 5 ms one
    (1.005, 1.0, 2.0, 3.0, *quat_z(math.pi / 2)),
    (1.130, 7.0, 7.0, 7.0, *quat_z(0.0)),  # 30 ms from frame 1: too far
    (1.210, 4.0, 5.0, 6.0, *quat_z(0.0)),
    (1.300, 0.5, 0.0, 0.0, *quat_z(0.0)),
]


def test_association_nearest_within_20ms(tmp_path):
    write_tum(tmp_path, rgb_ts=(1.0, 1.1, 1.2, 1.3), depth_ts=(1.005, 1.115, 1.225, 1.31), gt=GT)
    ds = open_dataset(tmp_path)
    assert ds.kind == "tum" and ds.sequence_names == ["rgbd_dataset_freiburg1_xyz"]
    seq = ds.sequence("rgbd_dataset_freiburg1_xyz")
    assert len(seq) == 4
    np.testing.assert_allclose(seq.timestamps, [1.0, 1.1, 1.2, 1.3])
    np.testing.assert_array_equal(seq.valid, [True, False, True, True])
    np.testing.assert_allclose(seq.poses[0][:3, 3], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(seq.poses[0][:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-6)
    np.testing.assert_allclose(seq.poses[2][:3, 3], [4.0, 5.0, 6.0])
    np.testing.assert_allclose(seq.poses[3][:3, 3], [0.5, 0.0, 0.0])
    assert np.all(np.isnan(seq.poses[1]))
    f1 = seq[1]
    assert not f1.valid and f1.T_w_c is None
    # depth: frame 0 <- 1.005 (5000 = 1 m), frame 1 <- 1.115 (15 ms, 2 m), frame 2: 1.225 is 25 ms away -> none
    assert seq[0].depth[10, 10] == pytest.approx(1.0)
    assert f1.depth[10, 10] == pytest.approx(2.0)
    assert seq[2].depth.shape == (240, 320) and not seq[2].depth.any()
    assert seq[3].depth[0, 0] == pytest.approx(4.0)
    info = seq.info().extra
    assert info["frames_without_pose"] == 1 and info["frames_without_depth"] == 1


def test_freiburg_defaults_scaled(tmp_path):
    write_tum(tmp_path, name="rgbd_dataset_freiburg3_walking_xyz", hw=(60, 80))
    seq = TumRgbdSequence(tmp_path / "rgbd_dataset_freiburg3_walking_xyz")
    # fr3 (535.4 539.2 320.1 247.6) from 80x60 to 320x240: factor 4 both ways
    np.testing.assert_allclose(seq.K, [[535.4 * 4, 0, 320.1 * 4], [0, 539.2 * 4, 247.6 * 4], [0, 0, 1]])
    assert seq.poses is None and seq[0].T_w_c is None and seq.valid.all()
    assert camera_from_name("rgbd_dataset_freiburg1_desk") == "freiburg1"
    assert camera_from_name("fr2_pioneer") == "freiburg2"
    assert camera_from_name("my_sequence") == "default"
    write_tum(tmp_path, name="office", hw=(60, 80))
    np.testing.assert_allclose(np.diag(TumRgbdSequence(tmp_path / "office").K)[:2], [525 * 4, 525 * 4])


def test_calib_file_and_option_override(tmp_path):
    seq_dir = write_tum(tmp_path, name="rgbd_dataset_freiburg1_xyz", hw=(60, 80))
    (seq_dir / "calib.txt").write_text("# fx fy cx cy d0 d1\n500 510 40 30 0.1 0.2\n")
    seq = TumRgbdSequence(seq_dir, size=(60, 80))
    np.testing.assert_allclose(seq.K, [[500, 0, 40], [0, 510, 30], [0, 0, 1]])
    assert seq.info().extra["intrinsics_source"] == "calib.txt"
    seq = open_dataset(seq_dir, size=(30, 40), intrinsics=(100, 110, 40, 30)).sequence("rgbd_dataset_freiburg1_xyz")
    np.testing.assert_allclose(seq.K, [[50, 0, 20], [0, 55, 15], [0, 0, 1]])
    with pytest.raises(ConfigError):
        TumRgbdSequence(seq_dir, intrinsics=(1, 2))
    (seq_dir / "calib.txt").write_text("500 510\n")
    with pytest.raises(DataError, match=r"calib.txt:1: expected 'fx fy cx cy'"):
        TumRgbdSequence(seq_dir)


def test_bad_lists_are_named_with_line(tmp_path):
    seq_dir = write_tum(tmp_path)
    text = (seq_dir / "rgb.txt").read_text().splitlines()
    text[4] = "1.1x rgb/1.100000.png"
    (seq_dir / "rgb.txt").write_text("\n".join(text) + "\n")
    with pytest.raises(DataError) as err:
        TumRgbdSequence(seq_dir)
    assert f"{seq_dir / 'rgb.txt'}:5:" in str(err.value)
    text[4] = "1.1"
    (seq_dir / "rgb.txt").write_text("\n".join(text) + "\n")
    with pytest.raises(DataError, match=r"rgb.txt:5: expected 'timestamp filename'"):
        TumRgbdSequence(seq_dir)


def test_bad_groundtruth_and_missing_image(tmp_path):
    seq_dir = write_tum(tmp_path, gt=GT)
    lines = (seq_dir / "groundtruth.txt").read_text().splitlines()
    lines[3] = "1.005 1 2 3 0 0 0"
    (seq_dir / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"groundtruth.txt:4: expected 8 numbers"):
        TumRgbdSequence(seq_dir)
    (seq_dir / "groundtruth.txt").unlink()
    (seq_dir / "rgb" / "1.200000.png").unlink()
    seq = TumRgbdSequence(seq_dir)
    with pytest.raises(DataError, match=r"rgb/1.200000.png: image file is missing"):
        seq[2]


def test_detect_and_wrong_folder(tmp_path):
    write_tum(tmp_path / "a")
    assert detect_kind(tmp_path / "a") == "tum"
    assert detect_kind(tmp_path / "a" / "rgbd_dataset_freiburg1_xyz") == "tum"
    with pytest.raises(DataError, match="expected rgb.txt"):
        open_dataset(tmp_path / "a" / "rgbd_dataset_freiburg1_xyz" / "rgb", kind="tum")
