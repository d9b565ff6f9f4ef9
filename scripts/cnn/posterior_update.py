"""Does the posterior update (P.U.) improve the keyframe's depth, and why does it not pay in tracking with an accurate
prior? On KITTI 07's 56 held-out snippets (starts 100-155), for the shipped network, the multiview prior and the
shared MVS prior (made with the true poses; a reference): the keyframe's median depth error against the MVS prior
before the update (the prior) and after the snippet's four updates (the posterior), and full against O.M.+D.W.
paired snippet by snippet. Then, for each prior, the update of one factor only (``frontend.posterior.parts``: the
inlier ratio's Beta, or the inverse depth's Gaussian), and the depth the snippet's four updates give with the true
relative poses (scaled to the tracker's) in place of the tracked ones: whether tracking errors spoil the measurements.
For the multiview prior, the same pairing under the update's knobs; and its own depth error with its window centred
on the keyframe and on the 4 frames before it (``predictor.multiview.window``), on every 6th held-out frame. Writes
results/cnn/real/posterior_update.{md,csv}.

    python scripts/cnn/posterior_update.py [--shared ../shared] [--out results/cnn/real]

The depth error is per keyframe the median of |d / d_mvs - 1| over the MVS prior's confident pixels, d median-scaled
(the MVS prior's own row measures how far the update moves a prior that is the reference itself). Every number comes
from the library's run_snippets and zhou_ate, the code `frontend-eval run` uses (its full / O.M.+D.W. means on these
snippets are those of scripts/cnn/real.py); the true-pose check runs the same search and update functions on the
snippets' keyframes. Run alone on the machine: about 4 min on 2 cores.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "scripts" / "real"))
sys.path.insert(0, str(ROOT / "scripts" / "cnn"))
from experiments import md, publish  # noqa: E402
from pseudo_label_quality import relative_error  # noqa: E402
from real import HELD_OUT_START, arguments, folders  # noqa: E402

from frontend_eval.predictors.base import Predictor  # noqa: E402

LENGTH = 5
PRIORS = {"kitti-small (shipped network)": "network:kitti-small",
          "multiview:network:kitti-small": "multiview:network:kitti-small",
          "MVS prior (true poses; a reference)": "files:{mvs}"}
#: (row label, frontend overrides {section: {field: value}}, multiview prior widths (measured, filled) or None)
KNOBS = [
    ("defaults", {}, None),
    ("no failed-match penalty", {"posterior": {"failed_match_penalty": False}}, None),
    ("tau_lambda_px 2", {"depth_search": {"tau_lambda_px": 2.0}}, None),
    ("tau_lambda_px 3", {"depth_search": {"tau_lambda_px": 3.0}}, None),
    ("ncc_threshold 0.7", {"depth_search": {"ncc_threshold": 0.7}}, None),
    ("inv_depth_range 0.5", {"posterior": {"inv_depth_range": 0.5}}, None),
    ("sigma_measured 0.015", {}, (0.015, None)),
    ("sigma_measured 0.001 (measured pixels frozen)", {}, (0.001, None)),
    ("sigma_filled 0.1", {}, (None, 0.1)),
    ("sigma_filled 0.001 (filled pixels frozen)", {}, (None, 0.001)),
]


class Cached(Predictor):
    """A predictor serving precomputed keyframe predictions (FramePrediction by frame index)."""

    def __init__(self, name: str, frames: dict):
        self.name, self.frames = name, frames

    def predict_frame(self, sequence, index: int):
        return self.frames[int(index)]


def zhou(seq, results) -> np.ndarray:
    """Each snippet's Zhou ATE against the sequence's ground truth, expressed in its first frame."""
    from frontend_eval.evaluation.ate import zhou_ate

    out = []
    for r in results:
        gt = seq.poses[r.indices]
        gt = np.linalg.inv(gt[0])[None] @ gt
        out.append(zhou_ate(gt[:, :3, 3], r.T_c0_c[:, :3, 3]))
    return np.array(out)


def paired(full: np.ndarray, om_dw: np.ndarray) -> dict:
    """full - O.M.+D.W. per snippet: its mean, standard error, and the snippets where full is lower."""
    d = full - om_dw
    return {"full_mean": full.mean(), "full_median": float(np.median(full)), "om_dw_mean": om_dw.mean(),
            "full_minus_om_dw": d.mean(), "standard_error": d.std(ddof=1) / np.sqrt(len(d)),
            "full_lower_in": f"{int((d < 0).sum())}/{len(d)}"}


def motion_errors(seq, results) -> dict:
    """Per tracked frame j = 1..4 of the snippets: the mean angle (degrees) between the tracked and the true
    translation from the first frame, and the mean of (|t_j| / |t_j true|) / (|t_1| / |t_1 true|), the scale
    relative to frame 1's: {'direction_deg': [...], 'scale': [...]}."""
    angles, scales = [], []
    for r in results:
        gt = np.linalg.inv(seq.poses[r.indices[0]])[None] @ seq.poses[r.indices]
        t_true, t = gt[1:, :3, 3], r.T_c0_c[1:, :3, 3]
        n_true, n = np.linalg.norm(t_true, axis=1), np.linalg.norm(t, axis=1)
        angles.append(np.degrees(np.arccos(np.clip((t * t_true).sum(1) / (n * n_true), -1.0, 1.0))))
        scales.append((n / n_true) / (n[0] / n_true[0]))
    return {"direction_deg": np.mean(angles, 0).tolist(), "scale": np.mean(scales, 0).tolist()}


def true_pose_depth(seq, frames: dict, tracked: list, refs: dict, fe) -> dict:
    """The keyframe's depth error after the snippet's four updates (discrete_depth_search, update_posterior with
    the config's options, settings full) measured with the tracked relative poses and with the true ones, the true
    translations scaled to the tracked snippet's (least squares): {'tracked': median, 'true': median}."""
    import torch

    from frontend_eval.frontend.depth_filter import update_posterior
    from frontend_eval.frontend.depth_search import discrete_depth_search
    from frontend_eval.frontend.keyframes import keyframe_depth_prior, predict_keyframes
    from frontend_eval.frontend.settings import SETTINGS

    starts = [r.start for r in tracked]
    pred, _ = predict_keyframes(Cached("cached", frames), [seq] * len(starts), starts)
    K = torch.tensor(seq.K, dtype=torch.float32).expand(len(starts), 3, 3)
    I_kf = torch.stack([torch.from_numpy(seq.gray(s)) for s in starts])
    poses = {"tracked": np.stack([r.T_c0_c for r in tracked])}
    true = np.stack([np.linalg.inv(seq.poses[r.indices[0]]) @ seq.poses[r.indices] for r in tracked])
    scale = (true[:, :, :3, 3] * poses["tracked"][:, :, :3, 3]).sum((1, 2)) / (true[:, :, :3, 3] ** 2).sum((1, 2))
    true[:, :, :3, 3] *= scale[:, None, None]
    poses["true"] = true
    post = fe.posterior
    out = {}
    for name, T_c0_c in poses.items():
        st = keyframe_depth_prior(pred, SETTINGS["full"], fe.keyframe, "cpu")
        for j in range(1, LENGTH):
            T = torch.from_numpy(np.linalg.inv(T_c0_c[:, j]) @ T_c0_c[:, 0]).float()
            I_f = torch.stack([torch.from_numpy(seq.gray(s + j)) for s in starts])
            found = discrete_depth_search(I_kf, I_f, st.mu, st.sigma, T, K, **fe.depth_search.search_options())
            st = update_posterior(st, found.measurement, found.tau2, found.has_measurement, post.inv_depth_range,
                                  failed_match=found.failed_match, svo_failed_match_penalty=post.failed_match_penalty,
                                  min_sigma2=post.min_sigma2)
        out[name] = float(np.median([np.median(relative_error(st.mu[b].numpy(), *refs[s]))
                                     for b, s in enumerate(starts)]))
    return out


def widened(frames: dict, measured: float, widths: tuple) -> dict:
    """The multiview prior with the measured / filled pixels' sigma0/mu0 replaced (None: kept)."""
    out = {}
    for i, p in frames.items():
        is_measured = p.sigma_ratio == np.float32(measured)
        m = widths[0] if widths[0] is not None else p.sigma_ratio
        f = widths[1] if widths[1] is not None else p.sigma_ratio
        out[i] = dataclasses.replace(p, sigma_ratio=np.where(is_measured, m, f).astype(np.float32))
    return out


def window_quality(seq, refs: dict, frames: list[int]) -> list[dict]:
    """The multiview prior's median depth error against the MVS prior, centred and past windows: on the pixels the
    sweep measured and on every MVS-confident pixel, and the share measured (medians / means over ``frames``)."""
    from frontend_eval.predictors import MultiViewParams, MultiViewPredictor, make_predictor

    net = make_predictor("network:kitti-small")
    rows = []
    for window in ("centred", "past"):
        mv = MultiViewPredictor(net, MultiViewParams(window=window))
        measured_err, whole_err, share = [], [], []
        for i in frames:
            p = mv.predict_frame(seq, i)
            ref, conf = refs[i]
            measured = p.sigma_ratio == np.float32(mv.params.sigma_measured)
            measured_err.append(np.median(relative_error(p.inv_depth, ref, conf & measured)))
            whole_err.append(np.median(relative_error(p.inv_depth, ref, conf)))
            share.append(measured.mean())
        rows.append({"part": "window", "prior": f"multiview:network:kitti-small, window {window}",
                     "measured_depth_error": float(np.median(measured_err)),
                     "prior_depth_error": float(np.median(whole_err)), "measured_share": float(np.mean(share))})
        print(rows[-1], flush=True)
    return rows


def main() -> None:
    import torch

    from frontend_eval.config import load_config
    from frontend_eval.datasets import open_dataset
    from frontend_eval.frontend.pipeline import run_snippets
    from frontend_eval.frontend.settings import SETTINGS
    from frontend_eval.predictors import make_predictor

    shared, _, out = folders(arguments(__doc__.splitlines()[0]).parse_args())
    torch.set_num_threads(2)
    k07 = shared / "data" / "kitti_odometry_07"
    mvs = k07 / "predictions" / "mvs_gt_poses"
    seq = open_dataset(k07, size=(128, 416)).sequence("07")
    cfg = load_config(ROOT / "configs" / "kitti.yaml")
    starts = list(range(HELD_OUT_START, len(seq) - LENGTH + 1))
    windows = [np.arange(s, s + LENGTH) for s in starts]
    refs = {s: (np.load(mvs / "07" / f"{s:06d}_invdepth.npy"), np.load(mvs / "07" / f"{s:06d}_conf.npy") > 0.5)
            for s in starts}
    rows, priors = [], {}
    for label, spec in PRIORS.items():
        p = make_predictor(spec.format(mvs=mvs))
        priors[label] = {s: p.predict_frame(seq, s) for s in starts}
        cached = Cached(label, priors[label])
        full = run_snippets(seq, windows, cached, SETTINGS["full"], cfg.frontend, keep_maps=True)
        om_dw = run_snippets(seq, windows, cached, SETTINGS["om_dw"], cfg.frontend)
        before, after = [], []
        for r in full:
            kf, (ref, conf) = r.keyframes[0], refs[r.start]
            before.append(np.median(relative_error(kf.prior_mu, ref, conf)))
            after.append(np.median(relative_error(kf.mu, ref, conf)))
        rows.append({"part": "depth", "prior": label, "knob": "defaults",
                     "prior_depth_error": float(np.median(before)), "posterior_depth_error": float(np.median(after)),
                     **paired(zhou(seq, full), zhou(seq, om_dw))})
        print(rows[-1], flush=True)
        for setting, results in (("O.M.+D.W.", om_dw), ("full", full)):
            m = motion_errors(seq, results)
            rows.append({"part": "motion", "prior": label, "setting": setting,
                         **{f"direction_deg_{j + 1}": v for j, v in enumerate(m["direction_deg"])},
                         **{f"scale_{j + 1}": v for j, v in enumerate(m["scale"][1:], 1)}})
        poses = true_pose_depth(seq, priors[label], full, refs, cfg.frontend)
        for parts in ("inlier_ratio", "inverse_depth"):
            fe = dataclasses.replace(cfg.frontend, posterior=dataclasses.replace(cfg.frontend.posterior, parts=parts))
            one = run_snippets(seq, windows, cached, SETTINGS["full"], fe)
            rows.append({"part": "factors", "prior": label, "knob": parts, **paired(zhou(seq, one), zhou(seq, om_dw))})
            print(rows[-1], flush=True)
        rows.append({"part": "poses", "prior": label, "prior_depth_error": float(np.median(before)),
                     "tracked_pose_depth_error": poses["tracked"], "true_pose_depth_error": poses["true"]})
        print(rows[-1], flush=True)
    mv_label = "multiview:network:kitti-small"
    mv_params = cfg.predictor.multiview
    om_dw = zhou(seq, run_snippets(seq, windows, Cached(mv_label, priors[mv_label]), SETTINGS["om_dw"], cfg.frontend))
    for knob, overrides, widths in KNOBS:
        fe = cfg.frontend
        for section, values in overrides.items():
            fe = dataclasses.replace(fe, **{section: dataclasses.replace(getattr(fe, section), **values)})
        frames = priors[mv_label] if widths is None else widened(priors[mv_label], mv_params.sigma_measured, widths)
        full = zhou(seq, run_snippets(seq, windows, Cached(mv_label, frames), SETTINGS["full"], fe))
        rows.append({"part": "knobs", "prior": mv_label, "knob": knob, **paired(full, om_dw)})
        print(rows[-1], flush=True)
    rows += window_quality(seq, refs, starts[::6])
    d = pd.DataFrame(rows)
    d.to_csv(out / "posterior_update.csv", index=False, float_format="%.6g")
    depth = d[d.part == "depth"][["prior", "prior_depth_error", "posterior_depth_error", "full_mean", "om_dw_mean",
                                  "full_minus_om_dw", "standard_error", "full_lower_in"]]
    windows = d[d.part == "window"][["prior", "measured_depth_error", "prior_depth_error", "measured_share"]]
    knobs = d[d.part == "knobs"][["knob", "full_mean", "full_median", "full_minus_om_dw", "standard_error",
                                  "full_lower_in"]]
    factors = d[d.part == "factors"][["prior", "knob", "full_mean", "full_minus_om_dw", "standard_error",
                                      "full_lower_in"]].rename(columns={"knob": "parts", "full_mean": "mean"})
    factors = factors.rename(columns={"full_minus_om_dw": "minus_om_dw", "full_lower_in": "lower_in"})
    poses = d[d.part == "poses"][["prior", "prior_depth_error", "tracked_pose_depth_error", "true_pose_depth_error"]]
    motion = d[d.part == "motion"][["prior", "setting", *[f"direction_deg_{j}" for j in range(1, LENGTH)],
                                    *[f"scale_{j}" for j in range(2, LENGTH)]]]
    text = ["# The posterior update on KITTI 07's held-out snippets (written by scripts/cnn/posterior_update.py)", "",
            f"{len(starts)} snippets of {LENGTH} frames, starts {starts[0]}-{starts[-1]}, Zhou ATE (m). Depth error: "
            "per keyframe the median |d / d_mvs - 1| over the MVS prior's confident pixels (d median-scaled), then "
            "the median over the keyframes; prior = before the update, posterior = after the snippet's four "
            "updates. full - O.M.+D.W.: the mean of the per-snippet differences and its standard error.", "",
            "## Depth before and after the update, and what it does to tracking", "", md(depth), "",
            "## One factor of the update at a time (`frontend.posterior.parts`)", "",
            "inlier_ratio: the Beta is updated, the depth stays the prior's; inverse_depth: the Gaussian is updated, "
            "the inlier ratio stays the prior's. minus_om_dw: paired against O.M.+D.W., as above.", "", md(factors),
            "",
            "## The depth after the four updates, measured with the tracked and with the true relative poses", "",
            "The same search and update on each snippet's keyframe, with the poses the full setting tracked or with "
            "the true relative poses (translations scaled to the tracked snippet's by least squares). Equal errors "
            "say the tracking errors do not spoil the measurements' depth.", "", md(poses), "",
            "## What the update does to the tracked motion", "",
            "Per tracked frame j of the snippets, the mean angle (degrees) between the tracked and the true "
            "translation from the first frame, and the mean scale relative to frame 1's, (|t_j| / |t_j true|) / "
            "(|t_1| / |t_1 true|) (frame 1 is tracked against the prior in both settings).", "", md(motion), "",
            f"## The update's knobs, with the multiview prior (O.M.+D.W.: {om_dw.mean():.6f} mean)", "", md(knobs), "",
            f"## The multiview prior's window (frames {', '.join(map(str, starts[::6]))})", "",
            "measured: the pixels the sweep measured (and the MVS prior is confident on); whole: every MVS-confident "
            "pixel.", "", md(windows), ""]
    publish(out / "posterior_update.md", text)


if __name__ == "__main__":
    main()
