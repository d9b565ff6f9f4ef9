"""How far is a network's depth from the MVS prior, and is it flatter? For the shipped network and the self-supervised
fine-tunings of scripts/cnn/real.py, on KITTI 07's training frames (0-99) and its held-out ones (100-159): the median
depth error against the shared MVS prior (made with the true poses), and the slope of the network's log inverse depth
regressed on the prior's (1: the same shape up to scale; below 1: flatter, the near and the far pulled together; 0:
one depth everywhere); and the error once each frame's log inverse depth is stretched about its median by 1 / its
own slope (an oracle, with the MVS prior: does undoing the flattening help?). Writes
results/cnn/real/depth_shape.{md,csv}.

    python scripts/cnn/depth_shape.py [--shared ../shared] [--work ~/.cache/frontend-eval/cnn-real]

The fine-tuned checkpoints are the ones scripts/cnn/real.py trained under --work (a variant not trained there is
left out, and the script says so). About 2 min on 2 cores, alone.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "scripts" / "real"))
sys.path.insert(0, str(ROOT / "scripts" / "cnn"))
from experiments import md, publish  # noqa: E402
from pseudo_label_quality import relative_error  # noqa: E402
from real import SELFSUP, SHIPPED_GC, SHIPPED_SC, SHIPPED_WARMUP, arguments, folders, slug, stages  # noqa: E402

FRAMES = {"07 frames 0-99 (trained on)": range(0, 100, 4), "07 frames 100-159 (held out)": range(100, 160, 4)}


def log_slope(pred: np.ndarray, ref: np.ndarray, mask: np.ndarray) -> float:
    """Least-squares slope b of log pred = a + b log ref on ``mask`` (inverse depths in, any scale)."""
    return float(np.polyfit(np.log(ref[mask]), np.log(pred[mask]), 1)[0])


def stretched(pred: np.ndarray, slope: float) -> np.ndarray:
    """exp(m + (log pred - m) / slope), m the median of log pred: the depth range widened by 1 / slope."""
    log = np.log(pred)
    m = np.median(log)
    return np.exp(m + (log - m) / slope)


def networks(shared: Path, work: Path) -> dict[str, str]:
    """name -> predictor spec: the shipped network, then each fine-tuning whose last checkpoint is under ``work``."""
    plans = stages(shared, work)
    out = {"kitti-small (shipped, float16)": "network:kitti-small"}
    for name in (SELFSUP, SHIPPED_WARMUP, SHIPPED_GC, SHIPPED_SC):
        ckpt = work / f"ckpt_{slug(name)}_{len(plans[name]) - 1}"
        if (ckpt / "done.json").is_file():
            out[name] = f"network:{ckpt}"
        else:
            print(f"left out (not trained under {work}): {name}")
    return out


def main() -> None:
    ap = arguments(__doc__.splitlines()[0])
    args = ap.parse_args()
    shared, work, out = folders(args)
    import torch

    from frontend_eval.datasets import open_dataset
    from frontend_eval.predictors import make_predictor

    torch.set_num_threads(2)
    k07 = shared / "data" / "kitti_odometry_07"
    labels = k07 / "predictions" / "mvs_gt_poses" / "07"
    seq = open_dataset(k07, size=(128, 416)).sequence("07")
    rows = []
    for name, spec in networks(shared, work).items():
        net = make_predictor(spec, None)
        for part, frames in FRAMES.items():
            errs, slopes, inlier, widened = [], [], [], []
            for i in frames:
                conf = np.load(labels / f"{i:06d}_conf.npy") > 0.5
                ref = np.load(labels / f"{i:06d}_invdepth.npy")
                pred = net.predict(seq, [i])
                d = pred.inv_depth[0].numpy()
                errs.append(relative_error(d, ref, conf))
                slopes.append(log_slope(d, ref, conf))
                widened.append(relative_error(stretched(d, slopes[-1]), ref, conf))
                inlier.append(float(pred.inlier_prob[0].mean()))
            e = np.concatenate(errs)
            rows.append({"network": name, "frames": part, "median_depth_error": float(np.median(e)),
                         "log_slope_median": float(np.median(slopes)),
                         "median_depth_error_stretched": float(np.median(np.concatenate(widened))),
                         "mask_mean": float(np.mean(inlier))})
    t = pd.DataFrame(rows)
    t.to_csv(out / "depth_shape.csv", index=False)
    report = ["# depth_shape (written by scripts/cnn/depth_shape.py)", "",
              "Against the shared MVS prior of KITTI 07 (made with the true poses), on its confident pixels, every "
              "4th frame. median_depth_error: median |d / d_MVS - 1|, d median-scaled per frame. log_slope_median: "
              "the per-frame slope of log d on log d_MVS, median over frames (1 = the same shape, 0 = flat). "
              "median_depth_error_stretched: the error once each frame's log d is stretched about its median by "
              "1 / its slope (an oracle). "
              "mask_mean: the network's mean inlier probability.", "", md(t), ""]
    publish(out / "depth_shape.md", report)


if __name__ == "__main__":
    main()
