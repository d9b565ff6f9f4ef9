"""Why the posterior update (P.U.) loses in Zhou's ATE with an accurate prior and wins in the sim(3)-aligned ATE: the
direction of travel the images give and the one KITTI's ground truth gives disagree, in the same way for the dense
tracker and for ORB features, and Zhou's ATE (scale aligned only) counts that disagreement while the sim(3) alignment
removes it. Writes results/cnn/real/direction_bias.{md,csv}:

1. full - O.M.+D.W. paired per snippet in both metrics, for every prior of results/cnn/real/per_snippet.csv (07
   frames 100-159 and turn_51; read, not rerun).
2. The error of the direction of travel against the ground truth, as a vector in the camera frame (x right, y
   down, in degrees: the difference of the unit directions), per frame of the snippet, for orb_short and for the
   front-end (O.M.+D.W. and full) with the multiview prior and the MVS prior (made with the true poses), on the same
   snippets.
3. orb_short's direction error along the whole of 07 and turn_51, per stretch of 40 frames (every other snippet).

    python scripts/cnn/direction_bias.py [--shared ../shared] [--out results/cnn/real]

Every number comes from the library's run_snippets, orb_short, zhou_ate and sim3_ate (evo), the code `frontend-eval
run` uses. Run alone on the machine: about 3 min on 2 cores.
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
from posterior_update import Cached  # noqa: E402
from real import HELD_OUT_START, MULTIVIEW, MULTIVIEW_PAST, arguments, folders  # noqa: E402

LENGTH = 5
STRETCH = 40  # frames per row of part 3
PAIRED_PRIORS = {"kitti-small (shipped, float16)": "the shipped network",
                 MULTIVIEW: "multiview, window centred",
                 MULTIVIEW_PAST: "multiview, window past",
                 "mvs": "MVS prior (true poses; a reference)"}


def paired_metrics(per_snippet: Path) -> pd.DataFrame:
    """Part 1: per sequence and prior, the full and O.M.+D.W. means and full - O.M.+D.W. (mean, standard error,
    relative, snippets lower) in Zhou's ATE and the sim(3)-aligned ATE; orb_short's means beside them."""
    d = pd.read_csv(per_snippet)
    d = d[(d.sequence != "07") | (d.start >= HELD_OUT_START)]
    rows = []
    for seq in ("07", "turn_51"):
        orb = d[(d.sequence == seq) & (d.method_setting == "orb_short")].drop_duplicates("start")
        for prior, label in PAIRED_PRIORS.items():
            g = d[(d.sequence == seq) & (d.prior == prior)]
            row = {"sequence": seq, "prior": label}
            for metric, short in (("zhou_ate", "zhou"), ("sim3_ate", "sim3")):
                p = g.pivot_table(index="start", columns="method_setting", values=metric)
                x = (p["frontend/full"] - p["frontend/om_dw"]).dropna()
                row |= {f"{short}_full": p["frontend/full"].mean(), f"{short}_om_dw": p["frontend/om_dw"].mean(),
                        f"{short}_diff": x.mean(), f"{short}_se": x.std(ddof=1) / np.sqrt(len(x)),
                        f"{short}_rel": x.mean() / p["frontend/om_dw"].mean(),
                        f"{short}_lower": f"{int((x < 0).sum())}/{len(x)}"}
            row |= {"orb_zhou": orb.zhou_ate.mean(), "orb_sim3": orb.sim3_ate.mean()}
            rows.append(row)
    return pd.DataFrame(rows)


def direction_error(T_est_c0_c: np.ndarray, T_gt_c0_c: np.ndarray) -> np.ndarray:
    """The error of the direction of travel from frame 0 to frame c, expressed in frame c's camera (−t of T_c_c0):
    the estimated minus the true unit direction in degrees (x, y, z), and the angle between them (deg)."""
    t_est = -np.linalg.inv(T_est_c0_c)[:3, 3]
    t_gt = -np.linalg.inv(T_gt_c0_c)[:3, 3]
    u, v = t_est / np.linalg.norm(t_est), t_gt / np.linalg.norm(t_gt)
    angle = np.degrees(np.arccos(np.clip(u @ v, -1.0, 1.0)))
    return np.append(np.degrees(u - v), angle)


def snippet_directions(seq, starts, trajectories: dict) -> list[dict]:
    """Part 2's rows for one sequence: per estimator and frame j of the snippet, the mean direction error."""
    rows = []
    for name, T in trajectories.items():
        for j in range(1, LENGTH):
            errs = []
            for s, T_c0_c in zip(starts, T):
                if T_c0_c is None:
                    continue
                gt = np.linalg.inv(seq.poses[s]) @ seq.poses[s + j]
                errs.append(direction_error(T_c0_c[j], gt))
            e = np.array(errs)
            rows.append({"estimator": name, "frame": j, "x_deg": e[:, 0].mean(), "y_deg": e[:, 1].mean(),
                         "x_std": e[:, 0].std(), "y_std": e[:, 1].std(), "angle_deg": e[:, 3].mean(),
                         "snippets": len(e)})
    return rows


def orb_poses(nat, start: int, cache: dict):
    """orb_short's camera-to-first-camera poses (L,4,4) of the snippet at ``start`` on the native-resolution frames,
    None where it failed; kept in ``cache`` (start -> poses) so parts 2 and 3 run it once per snippet."""
    from frontend_eval.baselines.orb_short import OrbShortParams, orb_short

    if start not in cache:
        r = orb_short([nat.gray(i) for i in range(start, start + LENGTH)], nat.K, OrbShortParams())
        cache[start] = None if r.failed else r.T_c0_c
    return cache[start]


def run_estimators(seq, nat, starts, priors: dict, frontend, orb: dict) -> dict:
    """Each estimator's camera-to-first-camera poses (L,4,4) per snippet (None where it failed): orb_short
    (orb_poses, cache ``orb``), then the front-end's O.M.+D.W. and full settings with each prior."""
    from frontend_eval.frontend.pipeline import run_snippets
    from frontend_eval.frontend.settings import SETTINGS

    out = {"orb_short": [orb_poses(nat, s, orb) for s in starts]}
    windows = [np.arange(s, s + LENGTH) for s in starts]
    for label, frames in priors.items():
        for setting, name in (("om_dw", "O.M.+D.W."), ("full", "full")):
            results = run_snippets(seq, windows, Cached(label, frames), SETTINGS[setting], frontend)
            out[f"{label}, {name}"] = [None if r.failed else r.T_c0_c for r in results]
            print(label, setting, "done", flush=True)
    return out


def along(nat, name: str, orb: dict) -> list[dict]:
    """Part 3: orb_short's direction error (frame 4 against frame 0) on every other snippet of the whole sequence,
    the median per stretch of STRETCH frames (orb_poses, cache ``orb``)."""
    errs = []
    for s in range(0, len(nat) - LENGTH + 1, 2):
        T_c0_c = orb_poses(nat, s, orb)
        gt = np.linalg.inv(nat.poses[s]) @ nat.poses[s + LENGTH - 1]
        if T_c0_c is not None:
            errs.append((s, *direction_error(T_c0_c[LENGTH - 1], gt)))
    e = pd.DataFrame(errs, columns=["start", "x", "y", "z", "angle"])
    rows = []
    for lo in range(0, len(nat), STRETCH):
        g = e[(e.start >= lo) & (e.start < lo + STRETCH)]
        if len(g):
            rows.append({"sequence": name, "starts": f"{lo}-{min(lo + STRETCH, len(nat)) - 1}",
                         "x_deg": g.x.median(), "y_deg": g.y.median(), "angle_deg": g.angle.median(),
                         "snippets": len(g)})
    return rows


def main() -> None:
    import torch

    from frontend_eval.config import load_config
    from frontend_eval.datasets import open_dataset
    from frontend_eval.datasets.base import image_size
    from frontend_eval.predictors import make_predictor

    shared, _, out = folders(arguments(__doc__.splitlines()[0]).parse_args())
    torch.set_num_threads(2)
    cfg = load_config(ROOT / "configs" / "kitti.yaml")
    paired = paired_metrics(out / "per_snippet.csv")
    print(paired.to_string(), flush=True)
    direction, stretches = [], []
    for folder, name in (("kitti_odometry_07", "07"), ("kitti_odometry_sample", "turn_51")):
        root = shared / "data" / folder
        seq = open_dataset(root, size=(128, 416)).sequence(name)
        nat = open_dataset(root, size=image_size(seq.images[0])).sequence(name)
        first = HELD_OUT_START if name == "07" else 0
        starts = list(range(first, len(seq) - LENGTH + 1))
        mv = make_predictor("multiview:network:kitti-small")
        mvs = make_predictor(f"files:{root / 'predictions' / 'mvs_gt_poses'}")
        priors = {"multiview": {s: mv.predict_frame(seq, s) for s in starts},
                  "MVS prior": {s: mvs.predict_frame(seq, s) for s in starts}}
        orb = {}
        rows = snippet_directions(seq, starts, run_estimators(seq, nat, starts, priors, cfg.frontend, orb))
        direction += [{"sequence": name, **r} for r in rows]
        stretches += along(nat, name, orb)
    direction, stretches = pd.DataFrame(direction), pd.DataFrame(stretches)
    pd.concat([paired.assign(part="paired"), direction.assign(part="direction"), stretches.assign(part="along")],
              ignore_index=True).to_csv(out / "direction_bias.csv", index=False, float_format="%.6g")
    pooled = direction.groupby(["sequence", "estimator"], sort=False).apply(
        lambda g: pd.Series({"x_deg": g.x_deg.mean(), "y_deg": g.y_deg.mean(), "x_std": g.x_std.mean(),
                             "y_std": g.y_std.mean(), "angle_deg": g.angle_deg.mean()}),
        include_groups=False).reset_index()
    show = paired.copy()
    for m in ("zhou", "sim3"):
        show[f"{m}: full - O.M.+D.W."] = [f"{d:+.5f} ± {s:.5f} ({r:+.1%}; lower in {lo})" for d, s, r, lo in
                                          zip(show[f"{m}_diff"], show[f"{m}_se"], show[f"{m}_rel"],
                                              show[f"{m}_lower"])]
    show = show[["sequence", "prior", "zhou_full", "zhou_om_dw", "zhou: full - O.M.+D.W.", "sim3_full", "sim3_om_dw",
                 "sim3: full - O.M.+D.W.", "orb_zhou", "orb_sim3"]]
    publish(out / "direction_bias.md", [
        "# The direction of travel: images against ground truth (written by scripts/cnn/direction_bias.py)", "",
        "07: the 56 held-out snippets (starts 100-155); turn_51: its 47 snippets. Zhou's ATE aligns the scale only "
        "(SfMLearner's formula); the sim(3)-aligned ATE (evo, Umeyama) also removes a rotation and a translation.",
        "", "## full - O.M.+D.W. in both metrics (from per_snippet.csv)", "", md(show), "",
        "## The error of the direction of travel against the ground truth, frames 1-4 pooled", "",
        "The estimated minus the true unit direction of travel from frame 0 to frame j, in frame j's camera (x "
        "right, y down), in degrees; x_std, y_std: its spread over the snippets; angle_deg: the mean angle between "
        "them.",
        "", md(pooled), "", "## The same per frame of the snippet", "", md(direction), "",
        "## orb_short's direction error along each whole sequence (frame 4 against frame 0, every other snippet, "
        "medians per stretch)", "", md(stretches), ""])


if __name__ == "__main__":
    main()
