"""KITTI odometry reader: hand-made layouts, the real 51-frame sample, and named errors for bad input."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from frontend_eval.datasets import (
    DATASET_KINDS,
    default_size,
    detect_kind,
    open_dataset,
)
from frontend_eval.datasets.kitti_odometry import (
    KittiOdometryDataset,
    KittiOdometrySequence,
)
from frontend_eval.errors import ConfigError, DataError
from frontend_eval.labels import CITYSCAPES19
from tests.support import KITTI_SAMPLE
from tests.support.layouts import write_kitti_odometry


def test_gray_only_intrinsics_times_poses(tmp_path):
    write_kitti_odometry(tmp_path, n=4, hw=(40, 60), cameras=(0,))
    ds = open_dataset(tmp_path)
    assert ds.kind == "kitti_odometry" and ds.sequence_names == ["00"]
    seq = ds.sequence("00")
    assert len(seq) == 4 and (seq.height, seq.width) == (128, 416)
    # P0 = (fx 100, fy 110, cx 30, cy 20) at 60x40 -> x by 416/60, y by 128/40
    np.testing.assert_allclose(seq.K, [[100 * 416 / 60, 0, 30 * 416 / 60], [0, 110 * 3.2, 20 * 3.2], [0, 0, 1]])
    np.testing.assert_allclose(seq.timestamps, 0.1036 * np.arange(4))
    f = seq[2]
    assert f.color.shape == (128, 416, 3) and f.gray.shape == (128, 416)
    assert f.color.dtype == np.float32 and 0.0 <= f.gray.min() and f.gray.max() <= 1.0
    np.testing.assert_allclose(f.T_w_c[:3, 3], [2.0, 0.0, 1.0])
    assert f.depth is None and f.semantics is None and f.dynamic is None and f.valid
    assert f.path.name == "000002.png"
    info = seq.info().as_dict()
    assert info["camera"] == "image_0" and info["has_poses"] and not info["has_depth"]
    json.dumps(info)


def test_auto_prefers_colour_camera_2_and_camera_option(tmp_path):
    write_kitti_odometry(tmp_path, n=3, hw=(40, 60), cameras=(0, 2))
    seq = open_dataset(tmp_path).sequence("00")
    assert seq.info().extra["camera"] == "image_2"
    # P2 = (fx 120, fy 125, cx 31, cy 19)
    np.testing.assert_allclose(np.diag(seq.K)[:2], [120 * 416 / 60, 125 * 128 / 40])
    seq0 = open_dataset(tmp_path, camera=0).sequence("00")
    np.testing.assert_allclose(seq0.K[0, 0], 100 * 416 / 60)
    assert seq[0].color.std() > 0  # real colour image, not replicated gray
    assert not np.allclose(seq[0].color[..., 0], seq[0].color[..., 1])


def test_explicit_size_scales_intrinsics(tmp_path):
    write_kitti_odometry(tmp_path, n=2, hw=(40, 60))
    seq = open_dataset(tmp_path, size=(20, 30)).sequence("00")
    np.testing.assert_allclose(seq.K[:2, :], [[50, 0, 15], [0, 55, 10]])
    assert seq[0].gray.shape == (20, 30)


def test_camera_offset_flag(tmp_path):
    write_kitti_odometry(tmp_path, n=2, cameras=(2,), P2=(120.0, 125.0, 31.0, 19.0, -0.06))
    plain = open_dataset(tmp_path).sequence("00")
    np.testing.assert_allclose(plain.poses[0], np.eye(4), atol=1e-12)  # camera-0 pose, as in the file
    shifted = open_dataset(tmp_path, apply_camera_offset=True).sequence("00")
    # P2 = K [I | t], t = (-0.06, 0, 0): x_c2 = x_c0 + t, so camera 2 sits at +0.06 m along camera 0's x.
    np.testing.assert_allclose(shifted.poses[0][:3, 3], [0.06, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(shifted.poses[1][:3, 3], [1.06, 0.0, 0.5], atol=1e-12)
    assert "camera 2" in shifted.info().extra["pose_frame"]


def test_missing_times_warns_10hz(tmp_path):
    folder = write_kitti_odometry(tmp_path, n=3, times=False)
    with pytest.warns(UserWarning, match="10 Hz") as rec:
        seq = open_dataset(tmp_path).sequence("00")
    assert str(folder / "times.txt") in str(rec[0].message)
    np.testing.assert_allclose(seq.timestamps, [0.0, 0.1, 0.2])


def test_no_pose_file_means_no_poses(tmp_path):
    write_kitti_odometry(tmp_path, n=2, n_poses=0)
    seq = open_dataset(tmp_path).sequence("00")
    assert seq.poses is None and not seq.has_poses and seq[0].T_w_c is None


def test_ground_truth_folders(tmp_path):
    write_kitti_odometry(tmp_path, n=2, hw=(40, 60), gt_folders=True)
    seq = open_dataset(tmp_path, size=(40, 60)).sequence("00")
    assert seq.has_depth and seq.has_semantics and seq.class_names == CITYSCAPES19
    f = seq[1]
    assert f.depth.dtype == np.float32 and f.depth[5, 5] == pytest.approx(10.0) and f.depth[0, 5] == 0.0
    assert f.semantics.dtype == np.uint8
    assert f.semantics[5, 5] == CITYSCAPES19.index("road") and f.semantics[5, 50] == CITYSCAPES19.index("car")
    assert f.semantics[0, 0] == 255
    assert f.dynamic.dtype == bool and f.dynamic[5, 50] and not f.dynamic[5, 5]
    small = open_dataset(tmp_path, size=(20, 30)).sequence("00")[0]
    assert small.depth.shape == (20, 30) and set(np.unique(small.semantics)) <= {0, 13, 255}


# ------------------------------------------------------------------------------------------- bad input


def test_pose_file_with_fewer_rows(tmp_path):
    write_kitti_odometry(tmp_path, n=4, n_poses=3)
    with pytest.raises(DataError) as err:
        open_dataset(tmp_path).sequence("00")
    assert str(tmp_path / "poses" / "00.txt") in str(err.value) and "3 pose rows for 4 frames" in str(err.value)


def test_calib_line_that_does_not_parse(tmp_path):
    folder = write_kitti_odometry(tmp_path, n=2)
    lines = (folder / "calib.txt").read_text().splitlines()
    lines[1] = "P1: 7.0e+02 0.0 abc"
    (folder / "calib.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError) as err:
        open_dataset(tmp_path).sequence("00")
    assert f"{folder / 'calib.txt'}:2:" in str(err.value) and err.value.line == 2


def _assert_rejected(folder, name: str, text: str, match: str) -> None:
    """With ``folder / name`` holding ``text``, opening the sequence raises a DataError matching ``match``."""
    (folder / name).write_text(text)
    with pytest.raises(DataError, match=match):
        KittiOdometrySequence(folder)


def test_calib_without_key_and_wrong_count(tmp_path):
    folder = write_kitti_odometry(tmp_path, n=2)
    _assert_rejected(folder, "calib.txt", "7.0e+02 0 600 0 0 700 180 0 0 0 1 0\n",
                     r"calib.txt:1: expected 'key: numbers'")
    _assert_rejected(folder, "calib.txt", "P0: 1 2 3\n", r"calib.txt:1: P0 must have 12 numbers")
    _assert_rejected(folder, "calib.txt", "P1: " + " ".join(["1"] * 12) + "\n", r"no 'P0' entry")


def test_gap_in_image_numbering(tmp_path):
    folder = write_kitti_odometry(tmp_path, n=5)
    (folder / "image_0" / "000002.png").unlink()
    with pytest.raises(DataError) as err:
        open_dataset(tmp_path).sequence("00")
    assert str(folder / "image_0" / "000002.png") in str(err.value)


def test_unreadable_png_is_named_when_the_sequence_opens(tmp_path):
    """Every frame's header is checked when the sequence is opened (before any long work), not when it is read."""
    folder = write_kitti_odometry(tmp_path, n=3)
    bad = folder / "image_0" / "000001.png"
    bad.write_bytes(b"not a png at all")
    with pytest.raises(DataError) as err:
        open_dataset(tmp_path).sequence("00")
    assert str(bad) in str(err.value) and "cannot decode" in str(err.value)


def test_missing_ground_truth_file_named(tmp_path):
    folder = write_kitti_odometry(tmp_path, n=2, gt_folders=True)
    (folder / "depth_gt" / "000001.png").unlink()
    seq = open_dataset(tmp_path).sequence("00")
    with pytest.raises(DataError, match="depth_gt/000001.png"):
        seq[1]


def test_bad_times_line_and_short_times(tmp_path):
    folder = write_kitti_odometry(tmp_path, n=3)
    _assert_rejected(folder, "times.txt", "0.0\n0.1 x\n0.2\n", r"times.txt:2:")
    _assert_rejected(folder, "times.txt", "0.0\n0.1\n", r"times.txt: 2 timestamps for 3 frames")


def test_wrong_folder_and_unknown_sequence(tmp_path):
    with pytest.raises(DataError) as err:
        open_dataset(tmp_path)
    assert str(tmp_path) in str(err.value) and "sequences/" in str(err.value)
    with pytest.raises(DataError, match="does not exist"):
        open_dataset(tmp_path / "nope")
    write_kitti_odometry(tmp_path, n=2)
    with pytest.raises(DataError, match="no sequence '07'"):
        open_dataset(tmp_path).sequence("07")
    with pytest.raises(DataError, match="camera 2 requested"):
        open_dataset(tmp_path, camera=2).sequence("00")


def test_options_and_kinds(tmp_path):
    write_kitti_odometry(tmp_path, n=2)
    assert DATASET_KINDS == ("kitti_odometry", "kitti_raw", "scannet", "tum")
    assert default_size("kitti_odometry") == (128, 416) and default_size("tum") == (240, 320)
    assert detect_kind(tmp_path) == "kitti_odometry"
    with pytest.raises(ConfigError, match="unknown option"):
        open_dataset(tmp_path, colour=True)
    with pytest.raises(ConfigError, match="unknown dataset kind"):
        open_dataset(tmp_path, kind="kitti")
    with pytest.raises(ConfigError):
        open_dataset(tmp_path, camera=5)
    with pytest.raises(IndexError):
        open_dataset(tmp_path).sequence("00")[2]


# ------------------------------------------------------------------------------------------- the real sample


@pytest.fixture(scope="module")
def sample():
    if not KITTI_SAMPLE.is_dir():
        pytest.skip(f"../shared/data/kitti_odometry_sample not found: {KITTI_SAMPLE} "
                    "(../shared is not beside this clone)")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return open_dataset(KITTI_SAMPLE)


def test_real_sample_reads_as_is(sample):
    assert isinstance(sample, KittiOdometryDataset) and sample.sequence_names == ["turn_51"]
    with pytest.warns(UserWarning, match="10 Hz"):
        seq = sample.sequence("turn_51")
    assert len(seq) == 51 and (seq.height, seq.width) == (128, 416)
    assert seq.info().extra["camera"] == "image_0"
    assert seq.K[0, 0] == pytest.approx(718.856 * 416 / 1241) == pytest.approx(240.97, abs=0.01)
    assert seq.K[1, 1] == pytest.approx(718.856 * 128 / 376)
    assert seq.K[0, 2] == pytest.approx(607.1928 * 416 / 1241) and seq.K[1, 2] == pytest.approx(185.2157 * 128 / 376)
    rows = np.loadtxt(KITTI_SAMPLE / "poses" / "turn_51.txt")
    np.testing.assert_allclose(seq.poses[:, :3, :4].reshape(51, 12), rows)
    np.testing.assert_allclose(seq.timestamps[:3], [0.0, 0.1, 0.2])
    f = seq[50]
    assert f.gray.shape == (128, 416) and f.color.shape == (128, 416, 3) and 0.05 < f.gray.mean() < 0.95
    np.testing.assert_allclose(f.T_w_c[:3, :4].ravel(), rows[50])
