"""What ESPNet's movable-class prior adds on the colour city street, which has pedestrians, cyclists and moving cars
but no ground truth, measured against ORB's poses; the same measure on 07's held-out frames checks it against the
ground truth. Writes results/cnn/real/city_movable.{md,csv}.

The reference on the city street is orb_short's trajectory of each snippet (ORB features at full resolution,
essential matrix, PnP; independent of the dense front-end and of both priors), scaled to unit length (its frame 4
one unit from frame 0). Each estimate is scored against it with Zhou's ATE (SfMLearner's formula), so the numbers
are fractions of the snippet's length, and the two priors are compared snippet by snippet. Snippets where ORB failed
are left out and counted. On 07 frames 100-159 the same proxy stands beside the true Zhou ATE, to show whether it
ranks the two priors as the ground truth does. Where the car stands still (12 city snippets, at a crossing with
people and a car passing; orb_short sees no parallax there), the truth is known without ground truth: no motion.
There any tracked translation is error, and the two priors are compared by it.

    python scripts/cnn/city_movable.py [--shared ../shared] [--out results/cnn/real]

The priors are `network:kitti-small` as configured in configs/kitti.yaml, and the same with
`predictor.network.semantic: espnet-cityscapes` and `movable_inlier_prob` q = 0.3 (w' = w (1 - P_movable (1 - q))),
the variant of results/cnn/real's tables. Run alone on the machine: about 4 min on 2 cores.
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
from real import HELD_OUT_START, MOVABLE_Q, arguments, espnet_config, folders  # noqa: E402

from frontend_eval.predictors.base import Predictor  # noqa: E402

LENGTH = 5
SETTINGS = (("full", "full"), ("om_dw", "O.M.+D.W."), ("om_pu", "O.M.+P.U."))
PRIORS = ("network", "network + ESPNet movable prior")
MOVABLE = 0.5  # a pixel counts as movable where P_movable exceeds this
STATIC = "no parallax"  # orb_short's reason where its matches move only as a pure rotation would: a static camera


class Memo(Predictor):
    """A predictor's keyframe predictions, each computed once (both priors serve three settings)."""

    def __init__(self, inner: Predictor):
        self.inner, self.name, self.frames = inner, inner.name, {}

    def predict_frame(self, sequence, index: int):
        if int(index) not in self.frames:
            self.frames[int(index)] = self.inner.predict_frame(sequence, int(index))
        return self.frames[int(index)]


def unit_length(positions: np.ndarray) -> np.ndarray:
    """A snippet's positions (L, 3) relative to its first, scaled so that the last is one unit from the first."""
    p = positions - positions[0]
    return p / np.linalg.norm(p[-1])


def movable_probability(plain, espnet) -> np.ndarray:
    """P_movable recovered from the two masks, w' = w (1 - P (1 - q)) -> P = (1 - w' / w) / (1 - q)."""
    w, w2 = plain.inlier_prob.astype(np.float64), espnet.inlier_prob.astype(np.float64)
    ratio = np.divide(w2, w, out=np.ones_like(w), where=w > 1e-6)
    return np.clip((1.0 - ratio) / (1.0 - MOVABLE_Q), 0.0, 1.0)


def track(seq, starts, predictors: dict, frontend) -> dict:
    """(prior, setting) -> per snippet the camera-to-first-camera poses (L, 4, 4), None where tracking failed."""
    from frontend_eval.frontend.pipeline import run_snippets
    from frontend_eval.frontend.settings import SETTINGS as ALL

    windows = [np.arange(s, s + LENGTH) for s in starts]
    out = {}
    for prior, predictor in predictors.items():
        for setting, _ in SETTINGS:
            results = run_snippets(seq, windows, predictor, ALL[setting], frontend)
            out[(prior, setting)] = [None if r.failed else r.T_c0_c for r in results]
            print(seq.name, prior, setting, "done", flush=True)
    return out


def scores(seq, starts, tracked: dict, orb: dict, has_gt: bool) -> pd.DataFrame:
    """One row per snippet, prior and setting: the proxy (Zhou ATE against ORB's unit-length trajectory) and, with
    ground truth, the true Zhou ATE (m)."""
    from frontend_eval.evaluation.ate import zhou_ate

    rows = []
    for (prior, setting), poses in tracked.items():
        for s, T in zip(starts, poses):
            ref = orb[s]
            row = {"sequence": seq.name, "start": s, "prior": prior, "setting": setting, "failed": T is None,
                   "orb_failed": ref is None, "proxy": np.nan, "zhou_ate": np.nan}
            if T is not None and ref is not None:
                row["proxy"] = zhou_ate(unit_length(ref[:, :3, 3]), T[:, :3, 3])
            if T is not None and has_gt:
                gt = np.linalg.inv(seq.poses[s])[None] @ seq.poses[s:s + LENGTH]
                row["zhou_ate"] = zhou_ate(gt[:, :3, 3], T[:, :3, 3])
            rows.append(row)
    return pd.DataFrame(rows)


def stationary(name: str, starts, static: list, tracked: dict, orb: dict) -> pd.DataFrame:
    """Where the camera stood still (orb_short: no parallax beyond a pure rotation), any tracked motion is error.
    Per prior and setting over those snippets: the mean |t_j| over frames 1-4 (the network's roughly metric
    scale, m) and the mean rotation angle of frame 4 (deg); beside it, the median |t_4| where ORB worked (the
    moving snippets), for scale."""
    from frontend_eval.evaluation.kitti_metrics import rotation_error

    rows = []
    for (prior, setting), poses in tracked.items():
        by_start = dict(zip(starts, poses))
        still = [by_start[s] for s in static if by_start[s] is not None]
        moving = [by_start[s] for s in starts if orb[s] is not None and by_start[s] is not None]
        t = [np.linalg.norm(T[1:, :3, 3], axis=1).mean() for T in still]
        angle = [np.degrees(rotation_error(T[-1])) for T in still]
        rows.append({"sequence": name, "prior": prior, "setting": dict(SETTINGS)[setting],
                     "static_snippets": len(still), "static_failed": len(static) - len(still),
                     "mean_translation_m": np.mean(t) if t else np.nan, "max_translation_m": max(t, default=np.nan),
                     "rotation_deg": np.mean(angle) if angle else np.nan,
                     "moving_median_t4_m": np.median([np.linalg.norm(T[-1, :3, 3]) for T in moving])})
    return pd.DataFrame(rows)


def movable_share(seq, starts, plain: Memo, espnet: Memo) -> dict:
    """Over the keyframes: the mean share of pixels with P_movable > MOVABLE, and the share of keyframes with any
    (at least 1 % of the frame)."""
    shares = np.array([(movable_probability(plain.predict_frame(seq, s), espnet.predict_frame(seq, s)) > MOVABLE)
                       .mean() for s in starts])
    return {"movable_pixels": shares.mean(), "keyframes_with_movable": (shares >= 0.01).mean()}


def paired(d: pd.DataFrame, metric: str) -> list[dict]:
    """Per setting: both priors' means over the snippets both scored, and ESPNet - network paired per snippet."""
    rows = []
    for setting, label in SETTINGS:
        p = d[d.setting == setting].pivot_table(index="start", columns="prior", values=metric).dropna()
        x = p[PRIORS[1]] - p[PRIORS[0]]
        rows.append({"setting": label, "metric": metric, "snippets": len(x), PRIORS[0]: p[PRIORS[0]].mean(),
                     PRIORS[1]: p[PRIORS[1]].mean(), "espnet_minus_network": x.mean(),
                     "standard_error": x.std(ddof=1) / np.sqrt(len(x)), "relative": x.mean() / p[PRIORS[0]].mean(),
                     "espnet_lower_in": f"{int((x < 0).sum())}/{len(x)}"})
    return rows


def main() -> None:
    import torch

    from frontend_eval.baselines.orb_short import OrbShortParams, orb_short
    from frontend_eval.config import load_config
    from frontend_eval.datasets import open_dataset
    from frontend_eval.datasets.base import image_size
    from frontend_eval.predictors import make_predictor
    from frontend_eval.predictors.factory import predictor_params

    shared, work, out = folders(arguments(__doc__.splitlines()[0]).parse_args())
    torch.set_num_threads(2)
    cfg = load_config(ROOT / "configs" / "kitti.yaml")
    cfg_esp = load_config(espnet_config(work, MOVABLE_Q))
    spec = "network:kitti-small"
    tables, shares, counts, stills, static_starts = [], [], [], [], {}
    for folder, name, first in (("kitti_odometry_07", "07", HELD_OUT_START), ("kitti_unlabelled_city", "city_133", 0)):
        root = shared / "data" / folder
        seq = open_dataset(root, size=(128, 416)).sequence(name)
        nat = open_dataset(root, size=image_size(seq.images[0])).sequence(name)
        starts = list(range(first, len(seq) - LENGTH + 1))
        plain = Memo(make_predictor(spec, params=predictor_params(spec, cfg.predictor)))
        espnet = Memo(make_predictor(spec, params=predictor_params(spec, cfg_esp.predictor)))
        runs = {s: orb_short([nat.gray(i) for i in range(s, s + LENGTH)], nat.K, OrbShortParams()) for s in starts}
        orb = {s: None if r.failed else r.T_c0_c for s, r in runs.items()}
        static = [s for s, r in runs.items() if r.failed and STATIC in r.reason]
        tracked = track(seq, starts, dict(zip(PRIORS, (plain, espnet))), cfg.frontend)
        d = scores(seq, starts, tracked, orb, seq.poses is not None)
        tables.append(d)
        stills.append(stationary(name, starts, static, tracked, orb))
        shares.append({"sequence": name, **movable_share(seq, starts, plain, espnet)})
        static_starts[name] = ", ".join(map(str, static)) or "none"
        counts.append({"sequence": name, "snippets": len(starts), "orb_failed": sum(orb[s] is None for s in starts),
                       **{f"failed: {prior}, {label}": int(d[(d.prior == prior) & (d.setting == setting)].failed.sum())
                          for prior in PRIORS for setting, label in SETTINGS},
                       "failed where ORB also failed": int((d.failed & d.orb_failed).sum()),
                       "failed in all": int(d.failed.sum())})
    d = pd.concat(tables, ignore_index=True)
    d.to_csv(out / "city_movable.csv", index=False, float_format="%.6g")
    pairs = []
    for name, g in d.groupby("sequence", sort=False):
        for metric in ("proxy", "zhou_ate"):
            if g[metric].notna().any():
                pairs += [{"sequence": name, **r} for r in paired(g, metric)]
    pairs = pd.DataFrame(pairs)
    g07 = d[(d.sequence == "07") & d.proxy.notna()]
    rho = g07[["proxy", "zhou_ate"]].corr(method="spearman").iloc[0, 1]
    publish(out / "city_movable.md", [
        "# ESPNet's movable-class prior on the colour city street, against ORB's poses "
        "(written by scripts/cnn/city_movable.py)", "",
        f"Priors: `{spec}` and the same with ESPNet's movable-class prior (q = {MOVABLE_Q}). 5-frame snippets: "
        f"07 starts {HELD_OUT_START}-155 (held out), city_133 every start. proxy: Zhou's ATE against orb_short's "
        "trajectory of the snippet scaled to unit length (a fraction of the snippet's length); zhou_ate: against "
        "the ground truth (m, 07 only). ESPNet - network: paired per snippet over the snippets both priors and ORB "
        "scored.", "",
        "## Snippets", "", "orb_failed: snippets where orb_short failed (no proxy there); failed: snippets where "
        "the front-end failed (tracking diverged or too few valid pixels), per prior and setting.", "",
        md(pd.DataFrame(counts)), "",
        "## How much of each keyframe ESPNet calls movable", "",
        f"movable_pixels: the mean share of a keyframe's pixels with P_movable > {MOVABLE}; keyframes_with_movable: "
        "the share of keyframes where that is at least 1 %.", "", md(pd.DataFrame(shares)), "",
        "## ESPNet - network, per setting", "", md(pairs), "",
        "## Where the camera stood still", "",
        f"The snippets where orb_short failed with '{STATIC}' (its matches move as a pure rotation would, under 2 px "
        "beyond it at the 90th percentile): the car stands, so any tracked translation or rotation is error. "
        "mean_translation_m: the mean |t_j| over frames 1-4, in the network's roughly metric scale; rotation_deg: "
        "frame 4's rotation angle; moving_median_t4_m: for scale, the median |t_4| over the snippets where ORB "
        f"worked. Static snippets: {', '.join(f'{n}: {v}' for n, v in static_starts.items())}.", "",
        md(pd.concat(stills, ignore_index=True).query("static_snippets > 0")), "",
        f"On 07 the proxy and the true Zhou ATE rank the snippets alike: Spearman {rho:.3f} over "
        f"{len(g07)} scored (snippet, prior, setting) rows.", ""])
    print(pairs.to_string())


if __name__ == "__main__":
    main()
