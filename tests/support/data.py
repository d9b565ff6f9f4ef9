"""Small data sets several test modules build: a tiny synthetic street for training, and a predictions folder (the
``files:DIR`` layout) with one bad frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def tiny_street(root: Path, height: int, width: int, frames: int = 6):
    """A ``frames``-frame synthetic street (moving cars, semantic labels, depth) at height x width, KITTI layout:
    -> (root, its sequences opened at that size)."""
    from frontend_eval.datasets import open_dataset, synthetic

    synthetic.generate("street", root, frames=frames, seed=4, height=height, width=width)
    ds = open_dataset(root, size=(height, width))
    return root, [ds.sequence(n) for n in ds.sequence_names]


def predictions_with_nan(seq, folder: Path, bad_frame: int) -> Path:
    """The simulated predictor's inverse depth and mask of every frame of ``seq`` under folder/<sequence>, with a
    5x5 block of NaN in frame ``bad_frame``'s inverse depth: -> folder (for ``--predictor files:folder``)."""
    from frontend_eval.predictors import make_predictor

    sim = make_predictor("simulated", seq)
    pred = folder / seq.name
    pred.mkdir(parents=True)
    for i in range(len(seq)):
        p = sim.predict_frame(seq, i)
        inv = p.inv_depth.copy()
        if i == bad_frame:
            inv[5:10, 5:10] = np.nan
        np.save(pred / f"{i:06d}_invdepth.npy", inv)
        np.save(pred / f"{i:06d}_mask.npy", p.inlier_prob)
    return folder
