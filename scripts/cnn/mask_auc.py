"""AUC of 1 - the learned outlier mask against the moving-object ground truth (dynamic_gt) over every frame of a
synthetic street, for a trained checkpoint: python scripts/cnn/mask_auc.py CKPT DATA OUT_JSON."""

from __future__ import annotations

import json
import sys

import numpy as np

from frontend_eval.datasets import open_dataset
from frontend_eval.evaluation.auc import roc_auc
from frontend_eval.networks.checkpoint import load_checkpoint
from frontend_eval.predictors import make_predictor


def main(ckpt: str, data: str, out: str) -> None:
    h, w = load_checkpoint(ckpt)["resolution"]
    rows = {}
    ds = open_dataset(data, size=(h, w))
    for seq in ds.sequences():
        pred = make_predictor(f"network:{ckpt}", seq).predict(seq, list(range(len(seq))))
        mask = pred.inlier_prob.numpy()
        dyn = np.stack([f.dynamic for f in seq])
        rows[seq.name] = {"frames": len(seq), "dynamic_fraction": float(dyn.mean()),
                          "auc_1_minus_mask_vs_dynamic": roc_auc(1.0 - mask, dyn),
                          "mask_mean_dynamic": float(mask[dyn].mean()), "mask_mean_static": float(mask[~dyn].mean())}
    with open(out, "w") as f:
        json.dump(rows, f, indent=2)
    print(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main(*sys.argv[1:4])
