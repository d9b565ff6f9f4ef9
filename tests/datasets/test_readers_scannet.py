"""ScanNet export reader: numeric frame order, -inf poses, depth registration, label mapping through the tsv."""

from __future__ import annotations

import numpy as np
import pytest

from frontend_eval.datasets import detect_kind, open_dataset
from frontend_eval.datasets.scannet import ScanNetSequence
from frontend_eval.errors import DataError
from frontend_eval.labels import SCANNET20
from tests.support.layouts import write_label_tsv, write_scannet_scene


def test_frames_sorted_numerically_and_intrinsics(tmp_path):
    write_scannet_scene(tmp_path, ids=(2, 10, 30), color_hw=(80, 120), Kc=(100.0, 90.0, 60.0, 40.0))
    ds = open_dataset(tmp_path)  # a folder of scenes
    assert ds.kind == "scannet" and ds.sequence_names == ["scene0000_00"]
    seq = ds.sequence("scene0000_00")
    assert seq.frame_ids == [2, 10, 30]  # not the lexical 10, 2, 30
    assert (seq.height, seq.width) == (240, 320)
    np.testing.assert_allclose(seq.K, [[100 * 320 / 120, 0, 60 * 320 / 120], [0, 90 * 3, 40 * 3], [0, 0, 1]])
    f = seq[2]
    assert f.path.name == "30.jpg" and f.color.shape == (240, 320, 3)
    np.testing.assert_allclose(f.T_w_c[:3, 3], [3.0, 0.0, 0.0])
    assert open_dataset(tmp_path / "scene0000_00").sequence_names == ["scene0000_00"]  # one scene folder
    assert detect_kind(tmp_path / "scene0000_00") == "scannet"


def test_inf_pose_frame_is_invalid(tmp_path):
    write_scannet_scene(tmp_path, ids=(0, 10, 20), inf_pose_ids=(10,))
    seq = open_dataset(tmp_path / "scene0000_00").sequence("scene0000_00")
    np.testing.assert_array_equal(seq.valid, [True, False, True])
    assert np.all(np.isnan(seq.poses[1])) and np.all(np.isfinite(seq.poses[[0, 2]]))
    f = seq[1]
    assert not f.valid and f.T_w_c is None and f.color.shape == (240, 320, 3)
    assert seq[0].valid and seq.info().extra["invalid_poses"] == 1


def test_depth_resampled_through_depth_intrinsics(tmp_path):
    # colour 80x120 (fx 100, cx 60, cy 40); depth 40x60 with fx 50, cx 25 (shifted centre), cy 20
    write_scannet_scene(tmp_path, ids=(0,), color_hw=(80, 120), depth_hw=(40, 60), Kc=(100.0, 100.0, 60.0, 40.0),
                        Kd=(50.0, 50.0, 25.0, 20.0))
    seq = ScanNetSequence(tmp_path / "scene0000_00", size=(80, 120))
    d = seq[0].depth
    assert d.dtype == np.float32 and d.shape == (80, 120)
    # working pixel (u=10, v=6): u_d = 50 (10 - 60)/100 + 25 = 0, v_d = 50 (6 - 40)/100 + 20 = 3 -> 1000 + 180 + 0 mm
    assert d[6, 10] == pytest.approx(1.180)
    # (u=60, v=40) -> (25, 20) -> 1000 + 1200 + 25 mm
    assert d[40, 60] == pytest.approx(2.225)
    # u = 0 -> u_d = -5: outside the depth image -> no depth
    assert d[6, 0] == 0.0
    assert seq.info().extra["depth_registration"].startswith("K_depth")


def test_depth_without_depth_intrinsics_same_field_of_view(tmp_path):
    write_scannet_scene(tmp_path, ids=(0,), color_hw=(80, 120), depth_hw=(40, 60), depth_intrinsics=False)
    d = ScanNetSequence(tmp_path / "scene0000_00", size=(40, 60))[0].depth
    assert d[3, 5] == pytest.approx((1000 + 180 + 5) / 1000)


def test_labels_through_tsv_to_scannet20(tmp_path):
    labels = np.zeros((80, 120), np.uint16)
    labels[:, :40] = 1234  # -> nyu40 5 (chair)
    labels[:, 40:80] = 7  # -> nyu40 0 (unlabelled) -> ignore
    labels[:, 80:] = 2000  # not in the tsv -> ignore
    scene = write_scannet_scene(tmp_path, ids=(0, 1), labels=labels)
    write_label_tsv(tmp_path / "scannetv2-labels.combined.tsv", [(1234, 5), (7, 0), (40, 39)])  # the scene's parent
    seq = open_dataset(tmp_path).sequence("scene0000_00")
    assert seq.has_semantics and seq.class_names == SCANNET20
    sem = ScanNetSequence(scene, size=(80, 120))[1].semantics
    assert sem.dtype == np.uint8 and sem.shape == (80, 120)
    assert sem[10, 10] == SCANNET20.index("chair") == 4
    assert sem[10, 50] == 255 and sem[10, 100] == 255
    assert seq[0].semantics.shape == (240, 320)


def test_labels_without_tsv_are_nyu40(tmp_path):
    labels = np.zeros((80, 120), np.uint16)
    labels[:, :60] = 39  # otherfurniture -> index 19
    labels[:, 60:] = 13  # blinds: not one of the 20 -> ignore
    write_scannet_scene(tmp_path, ids=(0,), labels=labels)
    sem = ScanNetSequence(tmp_path / "scene0000_00", size=(80, 120))[0].semantics
    assert sem[0, 0] == 19 and sem[0, 100] == 255


def test_label_map_option_and_bad_tsv(tmp_path):
    labels = np.full((80, 120), 3, np.uint16)
    scene = write_scannet_scene(tmp_path, ids=(0,), labels=labels)
    tsv = write_label_tsv(tmp_path / "mine.tsv", [(3, 1)])
    sem = ScanNetSequence(scene, size=(80, 120), label_map=tsv)[0].semantics
    assert sem[0, 0] == SCANNET20.index("wall")
    (tmp_path / "mine.tsv").write_text("id\tnyu40id\n3\twall\n")
    with pytest.raises(DataError) as err:
        ScanNetSequence(scene, label_map=tsv)
    assert f"{tsv}:2:" in str(err.value)
    (tmp_path / "mine.tsv").write_text("raw\tnyu\n3\t1\n")
    with pytest.raises(DataError, match="'id' and 'nyu40id'"):
        ScanNetSequence(scene, label_map=tsv)
    with pytest.raises(DataError, match="does not exist"):
        ScanNetSequence(scene, label_map=tmp_path / "absent.tsv")


def test_missing_pose_file_and_bad_pose(tmp_path):
    scene = write_scannet_scene(tmp_path, ids=(0, 1))
    (scene / "pose" / "1.txt").unlink()
    with pytest.raises(DataError) as err:
        ScanNetSequence(scene)
    assert str(scene / "pose" / "1.txt") in str(err.value)
    (scene / "pose" / "1.txt").write_text("1 0 0 0\n0 1 0\n0 0 1 0\n0 0 0 1\n")
    with pytest.raises(DataError, match=r"pose/1.txt:2: expected 4 numbers"):
        ScanNetSequence(scene)


def test_missing_intrinsics_and_missing_depth_frame(tmp_path):
    scene = write_scannet_scene(tmp_path, ids=(0, 1))
    (scene / "depth" / "1.png").unlink()
    seq = ScanNetSequence(scene)
    with pytest.raises(DataError, match=r"depth/1.png: image file is missing"):
        seq[1]
    (scene / "intrinsic" / "intrinsic_color.txt").unlink()
    with pytest.raises(DataError, match="intrinsic_color.txt: intrinsics file is missing"):
        ScanNetSequence(scene)
    with pytest.raises(DataError, match="expected a color/ folder"):
        ScanNetSequence(tmp_path)
