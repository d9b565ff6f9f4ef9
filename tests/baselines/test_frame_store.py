"""``FrameStore``: each frame read and ORB-detected once while it is among the most recently used; its features are
OpenCV's ORB on the frame as ``orb_short`` converts it (checked against cv2 directly), and ``orb_short`` given them
returns exactly what it returns detecting them itself."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from frontend_eval.baselines import FrameStore, OrbShortParams, orb_short
from frontend_eval.datasets import open_dataset

L = 5


@pytest.fixture(scope="module")
def street(street5):
    """The 5 frames of the suite's synthetic street (gray float32 at 128x416) and its K."""
    ds = open_dataset(street5)
    seq = ds.sequence(ds.sequence_names[0])
    return [seq.gray(i) for i in range(L)], seq.K


class CountingLoader:
    """frames[i], counting the reads of each frame."""

    def __init__(self, frames):
        self.frames, self.reads = frames, {}

    def __call__(self, i: int) -> np.ndarray:
        self.reads[i] = self.reads.get(i, 0) + 1
        return self.frames[i]


def test_overlapping_windows_read_each_frame_once(street):
    """Windows 0-2, 1-3, 2-4 (9 frame uses) with keep = 6: each of the 5 frames read once; the stored image is
    the loader's array itself."""
    images, _ = street
    load = CountingLoader(images)
    store = FrameStore(load, keep=6)
    for s in range(3):
        for i in range(s, s + 3):
            assert store.image(i) is images[i]
            store.features(i)
    assert load.reads == {0: 1, 1: 1, 2: 1, 3: 1, 4: 1}


def test_the_least_recently_used_frame_is_dropped_first(street):
    """keep = 2: after 0, 1, 0 (0 used last), reading 2 drops 1, not 0; reading 1 again reads it anew."""
    images, _ = street
    load = CountingLoader(images)
    store = FrameStore(load, keep=2)
    for i in (0, 1, 0, 2):
        store.image(i)
    assert 0 in store and 2 in store and 1 not in store and len(store) == 2
    store.image(1)
    assert load.reads == {0: 1, 1: 2, 2: 1}
    with pytest.raises(ValueError, match="at least 1 frame"):
        FrameStore(load, keep=0)


def test_the_features_are_orbs_on_the_uint8_frame(street):
    """A float frame in [0, 1]: the store's keypoints and descriptors are cv2.ORB's on round(255 x frame) with the
    params' settings, computed here directly."""
    images, _ = street
    params = OrbShortParams(n_features=500, fast_threshold=15)
    store = FrameStore(lambda i: images[i], params)
    feats = store.features(1)
    assert store.uint8(1).dtype == np.uint8
    np.testing.assert_array_equal(store.uint8(1), np.round(images[1].astype(np.float64) * 255).astype(np.uint8))
    orb = cv2.ORB_create(nfeatures=500, scaleFactor=params.scale_factor, nlevels=params.n_levels, fastThreshold=15)
    kps, desc = orb.detectAndCompute(np.round(images[1].astype(np.float64) * 255).astype(np.uint8), None)
    assert len(feats) == len(kps) > 100
    np.testing.assert_array_equal(feats.pts, np.array([k.pt for k in kps]))
    np.testing.assert_array_equal(feats.desc, desc)


def test_orb_short_with_the_stores_features_is_orb_short(street):
    """The same poses to the bit from features detected by the store (and its uint8 images) as from orb_short
    detecting them on the float frames; features for the wrong number of images are refused."""
    images, K = street
    store = FrameStore(lambda i: images[i])
    feats = [store.features(i) for i in range(L)]
    a, b = orb_short(images, K), orb_short(images, K, features=feats)
    c = orb_short([store.uint8(i) for i in range(L)], K, features=feats)
    assert not a.failed
    np.testing.assert_array_equal(a.T_c0_c, b.T_c0_c)
    np.testing.assert_array_equal(a.T_c0_c, c.T_c0_c)
    assert a.n_points == b.n_points == c.n_points
    with pytest.raises(ValueError, match=r"one Features per image \(5\), got 4"):
        orb_short(images, K, features=feats[:4])
