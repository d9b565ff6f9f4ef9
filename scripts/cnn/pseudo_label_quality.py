"""How good are `frontend-eval pseudo-labels`' labels? On KITTI 07 frames 0-99 against the shared MVS prior (made with
the true poses): labels with ORB poses (no ground truth) and with the true poses, 1 and 2 neighbours a side; on the
colour city street, how many frames got a label; and the shipped network's depth error against those city labels
(a street it never trained on). Writes results/cnn/real/pseudo_labels.{md,csv}.

    python scripts/cnn/pseudo_label_quality.py [--shared ../shared] [--work ~/.cache/frontend-eval/cnn-real]

The city labels are the ones scripts/cnn/real.py made (``WORK/pseudo_labels_city``); run that first. About 5 min
on 2 cores, alone.
"""

from __future__ import annotations

import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "scripts" / "real"))
sys.path.insert(0, str(ROOT / "scripts" / "cnn"))
from experiments import md, publish  # noqa: E402
from real import arguments, folders  # noqa: E402

FRAMES = range(2, 100, 6)  # 17 frames of 07's training part


def relative_error(pred: np.ndarray, ref: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """|d / d_ref - 1| on ``mask``, d median-scaled to d_ref (inverse depths in, any scale)."""
    ratio = ref[mask] / pred[mask]
    return np.abs(ratio / np.median(ratio) - 1)


def on_07(shared: Path) -> pd.DataFrame:
    import torch

    from frontend_eval.datasets import open_dataset
    from frontend_eval.mvs.pseudo_labels import PseudoLabelParams, label_frame, window

    torch.set_num_threads(2)
    k07 = shared / "data" / "kitti_odometry_07"
    prior = k07 / "predictions" / "mvs_gt_poses" / "07"
    seq = open_dataset(k07, size=(128, 416)).sequence("07")
    own = open_dataset(k07, size=tuple(seq.src_hw)).sequence("07")
    grays, owns = {}, {}
    rows = []
    for poses in ("orb", "ground-truth"):
        for radius in (1, 2):
            params = PseudoLabelParams(radius=radius, poses=poses)
            errs, shares, failed, start = [], [], 0, time.perf_counter()
            for r in FRAMES:
                for j in window(r, len(seq), radius):
                    if j not in grays:
                        grays[j], owns[j] = seq.gray(j), own.gray(j)
                lab = label_frame(r, seq, grays, owns, np.asarray(own.K, np.float64), params)
                if lab.inv_depth is None:
                    failed += 1
                    continue
                ref = np.load(prior / f"{r:06d}_invdepth.npy")
                both = lab.confident & (np.load(prior / f"{r:06d}_conf.npy") > 0.5)
                errs.append(relative_error(lab.inv_depth, ref, both))
                shares.append(float(lab.confident.mean()))
            e = np.concatenate(errs)
            rows.append({"poses": poses, "neighbours_a_side": radius, "frames": len(FRAMES), "unlabelled": failed,
                         "confident_share": np.mean(shares), "median_error_vs_mvs": float(np.median(e)),
                         "share_over_10pct": float((e > 0.1).mean()),
                         "seconds_per_frame": (time.perf_counter() - start) / len(FRAMES)})
    return pd.DataFrame(rows)


def network_error(shared: Path, labels: Path) -> dict:
    """The shipped network's median depth error on the city labels' confident pixels (and on 07's, for scale)."""
    import torch

    from frontend_eval.datasets import open_dataset
    from frontend_eval.predictors import make_predictor

    torch.set_num_threads(2)
    net = make_predictor("network:kitti-small", None)
    out = {}
    k07 = shared / "data" / "kitti_odometry_07"
    for name, root, seqname, folder, frames in (
            ("city street (never trained on; ORB-pose labels)", shared / "data" / "kitti_unlabelled_city", "city_133",
             labels / "city_133", range(0, 133)),
            ("07 frames 0-99 (trained on; MVS prior)", k07, "07", k07 / "predictions" / "mvs_gt_poses" / "07",
             range(0, 100, 2)),
            ("07 frames 100-159 (held out; MVS prior)", k07, "07", k07 / "predictions" / "mvs_gt_poses" / "07",
             range(100, 160, 2))):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # the city street has no times.txt
            seq = open_dataset(root, size=(128, 416)).sequence(seqname)
        errs = []
        for i in frames:
            if not (folder / f"{i:06d}_invdepth.npy").is_file():
                continue
            conf = np.load(folder / f"{i:06d}_conf.npy") > 0.5
            errs.append(relative_error(net.predict(seq, [i]).inv_depth[0].numpy(),
                                       np.load(folder / f"{i:06d}_invdepth.npy"), conf))
        e = np.concatenate(errs)
        out[name] = {"frames": len(errs), "median": float(np.median(e)), "mean": float(e.mean())}
    return out


def main() -> None:
    shared, work, out = folders(arguments(__doc__.splitlines()[0]).parse_args())
    labels = work / "pseudo_labels_city"
    manifest = json.loads((labels / "city_133" / "pseudo_labels.json").read_text())
    ok = [v for v in manifest["frames"].values() if not v["reason"]]
    missing = {}  # why -> the frames
    for k, v in manifest["frames"].items():
        if v["reason"]:
            why = "its window's ORB poses failed" if v["reason"].startswith("ORB") else "too few confident pixels"
            missing.setdefault(why, []).append(int(k))
    t = on_07(shared)
    t.to_csv(out / "pseudo_labels.csv", index=False)
    errs = network_error(shared, labels)
    report = ["# Pseudo-labels without ground truth (written by scripts/cnn/pseudo_label_quality.py)", "",
              "`frontend-eval pseudo-labels`: plane sweep (128 planes, 7x7 ZNCC, the two sides' choices must agree) "
              "over each frame's neighbours, poses from ORB features on the images at their own resolution.", "",
              f"## Against the shared MVS prior (true poses), KITTI 07, {len(FRAMES)} frames of 0-99", "",
              "Median |d / d_MVS - 1| on the pixels both call confident, depths median-scaled per frame.", "",
              md(t), "",
              "## The colour city street (no ground truth)", "",
              f"{len(ok)} of {len(manifest['frames'])} frames labelled, {np.mean([v['confident'] for v in ok]):.0%} "
              "of their pixels confident on average (the rest inpainted, confidence 0). Unlabelled: "
              + "; ".join(f"{len(v)} frames where {k} ({', '.join(map(str, sorted(v)))})" for k, v in missing.items())
              + ".", "",
              "## The shipped network against labels", "",
              md(pd.DataFrame([{"labels": k, **v} for k, v in errs.items()])),
              ""]
    publish(out / "pseudo_labels.md", report)


if __name__ == "__main__":
    main()
