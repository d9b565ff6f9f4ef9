"""How good must a depth prior be for the front-end to reach orb_short on KITTI 07's held-out frames? Priors between
the shipped network and the shared MVS prior (made with the true poses), blended in log inverse depth, against the
front-end's Zhou ATE; and how far the prior's standard deviation (frontend.keyframe.sigma0_ratio) can make up for
the shipped network's error. Writes results/cnn/real/prior_quality.{md,csv,png}.

    python scripts/cnn/prior_quality.py [--shared ../shared] [--work ~/.cache/frontend-eval/cnn-real]

The blend for alpha in (0, 1): inv = exp(alpha log(s n) + (1 - alpha) log m), n the network's inverse depth scaled
by s (the median ratio to m on m's confident pixels) and m the MVS prior; its error is the median over 07 frames
100-159 of |d / d_m - 1| on m's confident pixels, d median-scaled per frame. The network's mask is kept. alpha = 0
(the MVS prior) and alpha = 1 (the shipped network) are the runs of scripts/cnn/real.py and results/real. Run alone
on the machine: about 10 min on 2 cores.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "scripts" / "real"))
sys.path.insert(0, str(ROOT / "scripts" / "cnn"))
from experiments import md, publish, run, snippets, write_config  # noqa: E402
from real import HELD_OUT_START, SETTINGS, arguments, folders, references, slug  # noqa: E402

ALPHAS = (0.25, 0.5, 0.75)
#: (frontend.keyframe.sigma0_ratio, frontend.depth_search.n_samples): 0.2 is the shipped network's median depth
#: error on a street it never saw (the city street's pseudo-labels: 0.23); the samples keep the search's step at 5%
#: of the prediction.
SIGMAS = ((0.2, 16), (0.3, 24))


def relative_error(pred: np.ndarray, ref: np.ndarray, conf: np.ndarray) -> np.ndarray:
    """|d / d_ref - 1| on the confident pixels, d median-scaled to d_ref (inverse depths in, any scale)."""
    ratio = ref[conf] / pred[conf]  # d / d_ref
    return np.abs(ratio / np.median(ratio) - 1)


def blends(shared: Path, work: Path) -> pd.DataFrame:
    """Write the blended priors of every 07 frame (files layout) and return each alpha's median depth error."""
    import torch

    from frontend_eval.datasets import open_dataset
    from frontend_eval.predictors import make_predictor
    from frontend_eval.predictors.files import write_frame

    torch.set_num_threads(2)
    k07 = shared / "data" / "kitti_odometry_07"
    mvs = k07 / "predictions" / "mvs_gt_poses" / "07"
    seq = open_dataset(k07, size=(128, 416)).sequence("07")
    net = make_predictor("network:kitti-small", None)
    rows, errs = [], {a: [] for a in (0.0, *ALPHAS, 1.0)}
    todo = [a for a in ALPHAS if not (work / f"blend_{a}" / "07" / f"{len(seq) - 1:06d}_invdepth.npy").is_file()]
    for i in range(len(seq)):
        pred = net.predict(seq, [i])
        n, mask = pred.inv_depth[0].numpy(), pred.inlier_prob[0].numpy()
        m = np.load(mvs / f"{i:06d}_invdepth.npy")
        conf = np.load(mvs / f"{i:06d}_conf.npy") > 0.5
        n = n * np.median(m[conf] / n[conf])
        for a in (0.0, *ALPHAS, 1.0):
            b = np.exp(a * np.log(n) + (1 - a) * np.log(m)).astype(np.float32)
            if i >= HELD_OUT_START:
                errs[a].append(relative_error(b, m, conf))
            if a in todo:
                write_frame(work / f"blend_{a}" / "07", i, b, mask, None)
    for a, e in errs.items():
        e = np.concatenate(e)
        rows.append({"alpha": a, "median_depth_error": float(np.median(e)), "mean_depth_error": float(e.mean())})
    return pd.DataFrame(rows)


def held_out(folder: Path, label: str) -> pd.DataFrame:
    d = snippets(folder, prior=label)
    return d[d.start >= HELD_OUT_START]


def sigma_config(work: Path, sigma: float, samples: int) -> Path:
    return write_config("kitti", {"keyframe": {"sigma0_ratio": sigma}, "depth_search": {"n_samples": samples}},
                        work / f"kitti_sigma{sigma}_n{samples}.yaml")


def table(d: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for (prior, setting), g in d.groupby(["prior", "method_setting"], sort=False):
        ok = g[~g.failed.astype(bool)].zhou_ate
        rows.append({"prior": prior, "setting": setting, "snippets": len(g), "failed": int(g.failed.sum()),
                     "mean": ok.mean(), "median": ok.median()})
    return pd.DataFrame(rows)


def main() -> None:
    shared, work, out = folders(arguments(__doc__.splitlines()[0]).parse_args())
    k07 = shared / "data" / "kitti_odometry_07"
    errors = blends(shared, work)
    parts = []
    for a in ALPHAS:
        folder = run(work / f"run_blend_{a}", k07, f"files:{work / f'blend_{a}'}", "frontend", "full,om_dw")
        parts.append(held_out(folder, f"blend alpha {a}"))
    shipped = run(work / f"run_{slug('kitti-small (shipped, float16)')}_07", k07, "network:kitti-small", "frontend",
                  ",".join(SETTINGS))
    parts.append(held_out(shipped, "kitti-small, sigma0_ratio 0.1 (default)"))
    for sigma, n in SIGMAS:
        folder = run(work / f"run_kitti-small_sigma{sigma}_n{n}_07", k07, "network:kitti-small", "frontend",
                     ",".join(SETTINGS), sigma_config(work, sigma, n))
        parts.append(held_out(folder, f"kitti-small, sigma0_ratio {sigma}, {n} samples"))
    ref = references()
    ref = ref[(ref.sequence == "07") & (ref.start >= HELD_OUT_START)]
    d = pd.concat([*parts, ref], ignore_index=True)
    t = table(d)
    t.to_csv(out / "prior_quality.csv", index=False)
    full = {a: t[(t.prior == f"blend alpha {a}") & (t.setting == "frontend/full")].iloc[0] for a in ALPHAS}
    pick = {0.0: t[(t.prior == "mvs") & (t.setting == "frontend/full")],
            1.0: t[t.prior.str.endswith("(default)") & (t.setting == "frontend/full")]}
    curve = errors.copy()
    curve["full_mean"] = [float(pick[a]["mean"].iloc[0]) if a in pick else float(full[a]["mean"])
                          for a in curve.alpha]
    curve["full_median"] = [float(pick[a]["median"].iloc[0]) if a in pick else float(full[a]["median"])
                            for a in curve.alpha]
    curve.to_csv(out / "prior_quality_curve.csv", index=False)
    orb = t[t.setting == "orb_short"].iloc[0]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(curve.median_depth_error, curve.full_mean, "o-", label="full setting, mean")
    ax.plot(curve.median_depth_error, curve.full_median, "s--", label="full setting, median")
    ax.axhline(orb["mean"], color="k", lw=1, label=f"orb_short mean ({orb['mean']:.4f})")
    ax.set_xlabel("prior's median relative depth error on 07 frames 100-159 (vs the MVS prior)")
    ax.set_ylabel("Zhou ATE (m)")
    ax.set_title("KITTI 07 held out: front-end accuracy against prior quality", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "prior_quality.png", dpi=120)
    plt.close(fig)
    report = ["# How good a prior the bar needs (written by scripts/cnn/prior_quality.py)", "",
              f"KITTI 07, the {int(t.snippets.iloc[0])} snippets starting at frame >= {HELD_OUT_START} (no variant "
              "trained on them). Priors blended in log inverse depth between the MVS prior (alpha 0, made with the "
              "true poses) and the shipped network (alpha 1); depth error: median |d / d_MVS - 1| on the MVS "
              "prior's confident pixels, median-scaled per frame.", "", md(curve), "",
              "Every run (Zhou ATE, m):", "", md(t), ""]
    publish(out / "prior_quality.md", report)


if __name__ == "__main__":
    main()
