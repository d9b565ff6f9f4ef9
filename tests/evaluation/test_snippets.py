"""Snippet windows (SfMLearner's N - 4 five-frame snippets), invalid frames, non-overlapping windows, Snippet.T_c0_c;
the scoring protocol a snippet length implies and the unit keys of a run folder."""

from __future__ import annotations

import numpy as np
import pytest

from frontend_eval.datasets.base import Sequence
from frontend_eval.evaluation.snippets import (
    Snippet,
    default_stride,
    make_snippets,
    snippet_windows,
)


class _FakeSequence(Sequence):
    """The attributes make_snippets reads, no images."""

    def __init__(self, poses, valid, name="fake"):
        self.name = name
        self.kind = "fake"
        self.timestamps = np.arange(len(valid), dtype=float)
        self.poses = poses
        self.valid = np.asarray(valid, dtype=bool)

    def _load(self, i):  # pragma: no cover - never called
        raise NotImplementedError


def _translations(xyz):
    T = np.tile(np.eye(4), (len(xyz), 1, 1))
    T[:, :3, 3] = xyz
    return T


def test_sfmlearner_counts_every_window():
    # SfMLearner: length 5, stride 1, every window fully inside: N - 4 snippets.
    assert len(snippet_windows(np.ones(51, bool), 5)) == 47
    assert len(snippet_windows(np.ones(1591, bool), 5)) == 1587  # KITTI 09
    assert len(snippet_windows(np.ones(1201, bool), 5)) == 1197  # KITTI 10
    w = snippet_windows(np.ones(7, bool), 5)
    assert [list(x) for x in w] == [[0, 1, 2, 3, 4], [1, 2, 3, 4, 5], [2, 3, 4, 5, 6]]


def test_default_stride():
    assert default_stride(2) == 1 and default_stride(5) == 1
    assert default_stride(6) == 6 and default_stride(30) == 30


def test_non_overlapping_30_frame_windows():
    w = snippet_windows(np.ones(100, bool), 30)
    assert [(int(x[0]), int(x[-1])) for x in w] == [(0, 29), (30, 59), (60, 89)]
    assert all(len(x) == 30 for x in w)


def test_invalid_frames_never_enter_a_snippet():
    valid = np.ones(20, bool)
    valid[[6, 13]] = False
    # runs: 0..5 (6 frames: 2 windows), 7..12 (6 frames: 2 windows), 14..19 (6 frames: 2 windows)
    w = snippet_windows(valid, 5)
    assert [int(x[0]) for x in w] == [0, 1, 7, 8, 14, 15]
    for x in w:
        assert valid[x].all()
        assert np.all(np.diff(x) == 1)
    # non-overlapping windows restart at each run's first frame
    valid = np.ones(50, bool)
    valid[10] = False
    w = snippet_windows(valid, 8)
    assert [int(x[0]) for x in w] == [0, 11, 19, 27, 35]  # run 11..49 has 39 frames: 4 full windows of 8 + 7 left
    assert len(snippet_windows(np.zeros(10, bool), 2)) == 0
    assert len(snippet_windows(np.ones(4, bool), 5)) == 0


def test_explicit_stride():
    w = snippet_windows(np.ones(12, bool), 5, stride=3)
    assert [int(x[0]) for x in w] == [0, 3, 6]


@pytest.mark.parametrize("length,stride,match", [(1, None, "at least 2"), (0, 1, "at least 2"),
                                                  (5, 0, "at least 1"), (5, -2, "at least 1"),
                                                  (2.5, None, "integer")])
def test_bad_length_or_stride(length, stride, match):
    with pytest.raises(ValueError, match=match):
        snippet_windows(np.ones(10, bool), length, stride)


def test_snippet_name_and_relative_ground_truth():
    # Every camera rotated 90 degrees about z (R_w_c = Rz); relative positions derived by hand below.
    Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, :3, :3] = Rz
    T[:, :3, 3] = [[1.0, 2.0, 3.0], [1.0, 3.0, 3.0], [2.0, 2.0, 3.0]]
    s = Snippet(sequence="09", start=12, indices=np.array([12, 13, 14]), T_w_c=T)
    assert s.name == "000012"
    rel = s.T_c0_c
    assert rel.shape == (3, 4, 4)
    np.testing.assert_allclose(rel[0], np.eye(4), atol=1e-15)
    # position of frame i in frame 0: Rz^T (t_i - t_0). Rz^T = [[0,1,0],[-1,0,0],[0,0,1]].
    # t_1 - t_0 = (0, 1, 0) -> (1, 0, 0); t_2 - t_0 = (1, 0, 0) -> (0, -1, 0)
    np.testing.assert_allclose(rel[1, :3, 3], [1.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(rel[2, :3, 3], [0.0, -1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(rel[1:, :3, :3], np.tile(np.eye(3), (2, 1, 1)), atol=1e-15)
    assert Snippet("x", 0, np.arange(3), None).T_c0_c is None


def test_make_snippets_uses_valid_and_poses():
    n = 12
    poses = _translations(np.c_[np.arange(n, dtype=float), np.zeros(n), np.zeros(n)])
    valid = np.ones(n, bool)
    valid[7] = False
    poses[7] = np.nan  # the reader's NaN row of an invalid frame
    seq = _FakeSequence(poses, valid, name="seq")
    snips = make_snippets(seq, 5)
    # run 0..6 (7 frames: 3 windows), run 8..11 (4 frames: none)
    assert [s.start for s in snips] == [0, 1, 2]
    assert all(s.sequence == "seq" for s in snips)
    np.testing.assert_array_equal(snips[2].indices, [2, 3, 4, 5, 6])
    np.testing.assert_allclose(snips[2].T_c0_c[:, 0, 3], [0, 1, 2, 3, 4])
    # a NaN pose on a frame flagged valid is still kept out
    valid2 = np.ones(n, bool)
    seq2 = _FakeSequence(poses, valid2)
    assert all(7 not in s.indices for s in make_snippets(seq2, 5))
    # without poses
    seq3 = _FakeSequence(None, np.ones(n, bool))
    s3 = make_snippets(seq3, 6)
    assert [s.start for s in s3] == [0, 6] and s3[0].T_w_c is None


def test_scoring_protocol_follows_the_snippet_length():
    from frontend_eval.evaluation.protocols import Protocol, Scoring, scoring_of

    assert scoring_of(Protocol.SNIPPETS, 5) == "kitti_snippets" == Scoring.KITTI_SNIPPETS  # Table I
    assert scoring_of(Protocol.SNIPPETS, 6) == "scannet_snippets"  # Table III
    assert scoring_of(Protocol.SEQUENCE, 3) == "sequence"


def test_unit_keys_are_the_names_run_folders_already_have():
    """A unit's key names its files under RUN/parts: the strings of earlier runs, so those still resume."""
    from frontend_eval.evaluation.protocols import Method, Scoring
    from frontend_eval.frontend.settings import SETTINGS
    from frontend_eval.sweep.plan import Unit

    full = Unit(0, Scoring.KITTI_SNIPPETS, "street", "street_s1", Method.FRONTEND, SETTINGS["om_dw"], 5, (16, 17))
    assert full.key == "kitti_snippets__street__street_s1__frontend-om_dw__000016"
    orb = Unit(1, Scoring.SCANNET_SNIPPETS, "my room", "s/1", Method.ORB_SHORT, None, 30, (0,))
    assert orb.key == "scannet_snippets__my_room__s_1__orb_short__000000"
