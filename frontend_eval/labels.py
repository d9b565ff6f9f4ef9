"""Semantic label sets: Cityscapes' 19 training classes (driving), NYU40 and ScanNet's 20 benchmark classes (indoor).

Every label map inside the package holds a class *index* into one of these lists, 255 = ignore.
"""

from __future__ import annotations

import numpy as np

IGNORE_LABEL = 255

# Cityscapes trainIds 0..18 (the 19 evaluated classes).
CITYSCAPES19 = [
    "road", "sidewalk", "building", "wall", "fence", "pole", "traffic light", "traffic sign", "vegetation",
    "terrain", "sky", "person", "rider", "car", "truck", "bus", "train", "motorcycle", "bicycle",
]
CITYSCAPES_ID = {name: i for i, name in enumerate(CITYSCAPES19)}

# NYU40 ids 1..40 (0 = unlabelled).
NYU40 = [
    "wall", "floor", "cabinet", "bed", "chair", "sofa", "table", "door", "window", "bookshelf", "picture",
    "counter", "blinds", "desk", "shelves", "curtain", "dresser", "pillow", "mirror", "floor mat", "clothes",
    "ceiling", "books", "refridgerator", "television", "paper", "towel", "shower curtain", "box", "whiteboard",
    "person", "night stand", "toilet", "sink", "lamp", "bathtub", "bag", "otherstructure", "otherfurniture",
    "otherprop",
]
NYU40_ID = {name: i + 1 for i, name in enumerate(NYU40)}

# ScanNet's 2D/3D semantic benchmark: 20 NYU40 ids, evaluated in this order.
SCANNET20_NYU40_IDS = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 14, 16, 24, 28, 33, 34, 36, 39]
SCANNET20 = [NYU40[i - 1] for i in SCANNET20_NYU40_IDS]

LABEL_SETS = {"cityscapes19": CITYSCAPES19, "scannet20": SCANNET20, "nyu40": NYU40}


def nyu40_to_scannet20(nyu40: np.ndarray) -> np.ndarray:
    """Map NYU40 ids (0..40) to ScanNet-20 class indices 0..19; every other id becomes IGNORE_LABEL."""
    lut = np.full(256, IGNORE_LABEL, dtype=np.uint8)
    for k, nyu in enumerate(SCANNET20_NYU40_IDS):
        lut[nyu] = k
    ids = np.asarray(nyu40)
    out = np.full(ids.shape, IGNORE_LABEL, dtype=np.uint8)
    inside = (ids >= 0) & (ids < 256)
    out[inside] = lut[ids[inside].astype(np.int64)]
    return out
