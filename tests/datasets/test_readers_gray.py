"""Sequence.gray(i), the front-end's per-frame read, gives exactly Sequence[i].gray for every reader."""

from __future__ import annotations

import numpy as np
import pytest

from frontend_eval.datasets import open_dataset
from tests.support.layouts import (
    write_kitti_odometry,
    write_kitti_raw,
    write_scannet_scene,
    write_tum,
)


@pytest.mark.parametrize("layout", ["kitti_odometry", "kitti_raw", "scannet", "tum"])
def test_gray_equals_frame_gray(tmp_path, layout):
    writer = {"kitti_odometry": write_kitti_odometry, "kitti_raw": write_kitti_raw, "scannet": write_scannet_scene,
              "tum": write_tum}[layout]
    if layout == "kitti_raw":
        writer(tmp_path, packets=[(49.0, 8.4, 110.0, 0.0, 0.0, 0.0), (49.0, 8.4001, 110.0, 0.0, 0.0, 0.1)])
    else:
        writer(tmp_path)
    ds = open_dataset(tmp_path)
    seq = ds.sequence(ds.sequence_names[0])
    for i in range(len(seq)):
        g = seq.gray(i)
        assert g.dtype == np.float32 and g.shape == (seq.height, seq.width)
        assert np.array_equal(g, seq[i].gray)
    assert np.array_equal(seq.gray(-1), seq[len(seq) - 1].gray)
    with pytest.raises(IndexError):
        seq.gray(len(seq))
