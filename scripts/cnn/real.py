"""Issue 16's experiments: train the depth + mask network variants on real KITTI frames, run the front-end with each on
frames none of them trained on, and write results/cnn/real (tables, per-snippet CSVs, figures).

    python scripts/cnn/real.py [--shared ../shared] [--work ~/.cache/frontend-eval/cnn-real] [--out results/cnn/real]
                               [--variants "a;b"] [--shipped] [--multiview] [--merge]

Held out: KITTI 07 frames 100-159 (every 5-frame snippet starting at frame >= 100: 56 snippets) and all of turn_51
(``kitti_odometry_sample``, 47 snippets); the variants train on 07 frames 0-99 only (pseudo-labels: the shared MVS
prior of those frames) and, where named, on synthetic streets (``synth``, exact depth), on the colour city street
(pseudo-labels made here by ``frontend-eval pseudo-labels``: ORB poses, no ground truth) or self-supervised on the
real video (07 frames 0-99, turn_51, the city street). ``--shipped`` also runs the
shipped ``network:kitti-small`` (float16), the model the tables report first; ``--multiview`` runs
``multiview:network:kitti-small`` (the shipped network completed by each keyframe's plane sweep over its neighbours,
ORB poses; on the whole of 07, so the windows of frames 100 and 101 reach back as an online system's would, then
scored on the held-out snippets like the rest), once with the window centred on the keyframe (the default) and once
on the 4 frames before it (``predictor.multiview.window: past``). orb_short, the constant-depth floor and
the MVS prior are read from results/real's per-snippet CSVs (the same code, the same snippets).
Run it alone on the machine: trainings take ~8 min each on 2 cores, each evaluation ~2 min.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402
import yaml  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "scripts" / "real"))
from experiments import md, preset_with, publish, run, snippets, summary  # noqa: E402

from frontend_eval.models.registry import DEFAULT_KITTI, SHIPPED  # noqa: E402

SETTINGS = ("full", "om_dw", "pu_dw", "om_pu", "none")
SHIPPED_ESPNET = "kitti-small + ESPNet movable-class prior"
MULTIVIEW = "kitti-small + multiview sweep (ORB poses)"
MULTIVIEW_PAST = "kitti-small + multiview sweep over the 4 frames before (ORB poses)"
MOVABLE_Q = 0.3  # inlier probability of a movable-class pixel in that variant
HELD_OUT_START = 100  # 07 frames >= this are never trained on
CONFIG = ROOT / "scripts" / "cnn" / "train_kitti_labels.yaml"
CONFIG_SYNTH = ROOT / "scripts" / "cnn" / "train_synthetic_labels.yaml"
CONFIG_NOAUG = ROOT / "scripts" / "cnn" / "train_kitti_labels_noaug.yaml"
CONFIG_ESP = ROOT / "scripts" / "cnn" / "train_kitti_labels_espnet.yaml"
CONFIG_SYNTH_ESP = ROOT / "scripts" / "cnn" / "train_synthetic_labels_espnet.yaml"
ESP_VARIANT = "ESPNet encoder, synthetic x4 (1500 steps), then mvs07+turn51"
X4 = "synthetic x4 (1500 steps), then mvs07+turn51"
MIXED = "synthetic x4 (1500 steps), then mvs07+turn51 mixed with the synthetic streets (2400 steps)"
CITY = "synthetic x4 (1500 steps), then mvs07+turn51+city (ORB-pose pseudo-labels)"
SELFSUP = "synthetic x4 (1500 steps), then mvs07+turn51, then self-supervised on real video (600 steps)"
SHIPPED_SC = ("kitti-small (shipped), then self-supervised on real video with SC-SfMLearner's consistency and a "
              "pose warm-up (600 steps)")
SHIPPED_WARMUP = "kitti-small (shipped), then self-supervised on real video with a pose warm-up (600 steps)"
SHIPPED_GC = ("kitti-small (shipped), then self-supervised on real video with SC-SfMLearner's depth consistency, no "
              "self-discovered mask, and a pose warm-up (600 steps)")
X4_NOAUG = "synthetic x4 (1500 steps), then mvs07+turn51, no augmentation"
CONFIG_SELFSUP = ROOT / "scripts" / "cnn" / "train_kitti_selfsup.yaml"
CONFIG_SELFSUP_SC = ROOT / "scripts" / "cnn" / "train_kitti_selfsup_sc.yaml"
CITY_FOLDER = "kitti_unlabelled_city"
#: (variant, stage) -> (variant, stage) whose checkpoint folder it is: the same command, trained once.
SHARED_STAGES = {(MIXED, 0): (X4, 0), (CITY, 0): (X4, 0), (SELFSUP, 0): (X4, 0), (SELFSUP, 1): (X4, 1),
                 (X4_NOAUG, 0): (X4, 0)}


def stages(shared: Path, work: Path) -> dict[str, list[list[str]]]:
    """Each variant's `frontend-eval train` argument lists, in order (a later stage starts from the one before)."""
    k07, k51 = shared / "data" / "kitti_odometry_07", shared / "data" / "kitti_odometry_sample"
    mvs07 = ["--data", str(k07), "--frames", f"0:{HELD_OUT_START}", "--labels",
             str(k07 / "predictions" / "mvs_gt_poses")]
    both = ["--data", str(k07), "--data", str(k51), "--frames", f"07=0:{HELD_OUT_START}",
            "--labels", str(k07 / "predictions" / "mvs_gt_poses"),
            "--labels", str(k51 / "predictions" / "mvs_gt_poses")]
    synth = ["--data", str(work / "synth_train"), "--sequences", "street_s31,street_s32", "--labels", "ground-truth",
             "--config", str(CONFIG_SYNTH)]
    synth_x4 = ["--data", str(work / "synth_train"), "--labels", "ground-truth", "--epochs", "15"]
    synth4 = [*synth_x4, "--config", str(CONFIG_SYNTH)]
    synth8 = ["--data", str(work / "synth_train"), "--data", str(work / "synth_train_more"), "--labels",
              "ground-truth", "--labels", "ground-truth", "--config", str(CONFIG_SYNTH), "--epochs", "30"]
    city = shared / "data" / CITY_FOLDER
    video = ["--data", str(k07), "--data", str(k51), "--data", str(city), "--frames", f"07=0:{HELD_OUT_START}"]
    return {
        "mvs07": [[*mvs07, "--config", str(CONFIG)]],
        "mvs07+turn51": [[*both, "--config", str(CONFIG)]],
        "synthetic, then mvs07+turn51": [synth, [*both, "--config", str(CONFIG)]],
        X4: [synth4, [*both, "--config", str(CONFIG)]],
        "synthetic x8 (3000 steps), then mvs07+turn51": [synth8, [*both, "--config", str(CONFIG)]],
        "mvs07+turn51, no augmentation": [[*both, "--config", str(CONFIG_NOAUG)]],
        ESP_VARIANT: [[*synth_x4, "--config", str(CONFIG_SYNTH_ESP)],
                      [*both, "--config", str(CONFIG_ESP)]],
        MIXED: [synth4, [*both, "--data", str(work / "synth_train"), "--labels", "ground-truth", "--config",
                         str(CONFIG), "--epochs", "24"]],
        CITY: [synth4, [*both, "--data", str(city), "--labels", str(work / "pseudo_labels_city"), "--config",
                        str(CONFIG)]],
        SELFSUP: [synth4, [*both, "--config", str(CONFIG)], [*video, "--config", str(CONFIG_SELFSUP)]],
        X4_NOAUG: [synth4, [*both, "--config", str(CONFIG_NOAUG)]],
        SHIPPED_SC: from_shipped(video, CONFIG_SELFSUP_SC),
        SHIPPED_WARMUP: from_shipped(video, derived_config(work, CONFIG_SELFSUP_SC, "selfsup_warmup_only",
                                                           geometry_consistency=0.0, self_discovered_mask=False)),
        SHIPPED_GC: from_shipped(video, derived_config(work, CONFIG_SELFSUP_SC, "selfsup_gc_only",
                                                       self_discovered_mask=False)),
    }


#: Variants that train on turn_51's pseudo-labels: their turn_51 numbers are on frames they trained on.
TRAINS_ON_TURN51 = ("mvs07+turn51", "synthetic, then mvs07+turn51", X4,
                    "synthetic x8 (3000 steps), then mvs07+turn51", "mvs07+turn51, no augmentation", ESP_VARIANT,
                    MIXED, CITY, SELFSUP, X4_NOAUG, SHIPPED_SC, SHIPPED_WARMUP, SHIPPED_GC)


def pseudo_labels(shared: Path, work: Path) -> None:
    """Depth pseudo-labels of the colour city street (no ground truth there): `frontend-eval pseudo-labels`, plane
    sweep over each frame's two neighbours with ORB poses (resumes when the folder exists)."""
    subprocess.run(["frontend-eval", "pseudo-labels", "--data", str(shared / "data" / CITY_FOLDER), "--out",
                    str(work / "pseudo_labels_city"), "--quiet"], check=True)


def synth_data(work: Path) -> None:
    """The synthetic training streets, 100 frames each, with traffic: seeds 31-34 in synth_train, 35-38 in
    synth_train_more (only the x8 variant reads them)."""
    for folder, seeds in (("synth_train", (31, 32, 33, 34)), ("synth_train_more", (35, 36, 37, 38))):
        for seed in seeds:
            if not (work / folder / "sequences" / f"street_s{seed}").is_dir():
                subprocess.run(["frontend-eval", "synth", "--scene", "street", "--frames", "100", "--seed",
                                str(seed), str(work / folder)], check=True, stdout=subprocess.DEVNULL)


def slug(name: str) -> str:
    """A variant's name as a folder-name part."""
    return name.replace(", ", "_").replace(" ", "_")


def train_variant(name: str, plan: list[list[str]], work: Path) -> tuple[Path, float]:
    """Train every stage of a variant (kept when done already): -> (last checkpoint folder, wall seconds in all)."""
    prev, seconds = None, 0.0
    for i, args in enumerate(plan):
        owner, k = SHARED_STAGES.get((name, i), (name, i))  # a first stage trained once for several variants
        out = work / f"ckpt_{slug(owner)}_{k}"
        if not (out / "done.json").is_file():
            cmd = ["frontend-eval", "train", *args, "--out", str(out), "--quiet", "--resume"]
            if prev is not None:
                cmd += ["--init", str(prev)]
            print("$", " ".join(cmd), flush=True)
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True)
            (out / "done.json").write_text(json.dumps({"wall_seconds": time.perf_counter() - t0}))
        seconds += json.loads((out / "done.json").read_text())["wall_seconds"]
        prev = out
    return prev, seconds


def from_shipped(video: list[str], config: Path) -> list[list[str]]:
    """A one-stage plan: view synthesis on ``video`` with ``config``, from the shipped checkpoint itself (the shipped
    recipe's last stage, its weights in float16)."""
    return [[*video, "--config", str(config), "--init", str(SHIPPED[DEFAULT_KITTI].path)]]


def derived_config(work: Path, base: Path, name: str, **training) -> Path:
    """``base`` with ``training`` keys replaced, written to ``work/<name>.yaml``."""
    data = yaml.safe_load(base.read_text())
    data["training"].update(training)
    path = work / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def multiview_past_config(work: Path) -> Path:
    """The kitti preset with the multiview predictor's window on the keyframe's past (``window: past``)."""
    return preset_with("kitti", {"predictor": {"multiview": {"window": "past"}}}, work / "multiview_past.yaml")


def espnet_config(work: Path, q: float) -> Path:
    """The kitti preset with the shipped ESPNet as the semantic network and its movable-class prior at q."""
    return preset_with("kitti", {"predictor": {"network": {"semantic": "espnet-cityscapes", "movable_inlier_prob": q}}},
                       work / f"espnet_q{q}.yaml")


def evaluate(predictor: str, label: str, shared: Path, work: Path, settings=SETTINGS,
             config: Path | None = None) -> pd.DataFrame:
    """The settings with ``predictor`` on 07 (held-out snippets only) and turn_51, one row per snippet."""
    parts = []
    for seq, folder in (("07", "kitti_odometry_07"), ("turn_51", "kitti_odometry_sample")):
        out = run(work / f"run_{slug(label)}_{seq}", shared / "data" / folder, predictor, "frontend",
                  ",".join(settings), config)
        d = snippets(out, prior=label)
        if seq == "07":
            d = d[d.start >= HELD_OUT_START]
        d["sequence"] = seq
        parts.append(d)
    return pd.concat(parts, ignore_index=True)


def references() -> pd.DataFrame:
    """orb_short, the MVS prior and the constant floor on the same snippets, from results/real."""
    parts = []
    for seq in ("07", "turn_51"):
        d = pd.read_csv(ROOT / "results" / "real" / f"per_snippet_{seq}.csv", dtype={"reason": str},
                        keep_default_na=False, na_values=[""])
        if seq == "07":
            d = d[d.start >= HELD_OUT_START]
        d["sequence"] = seq
        d.loc[d.method_setting == "orb_short", "prior"] = "orb_short"
        d = d.drop_duplicates(["sequence", "start", "prior", "method_setting"])
        parts.append(d)
    return pd.concat(parts, ignore_index=True)


def trained_on_07(work: Path, label: str) -> pd.DataFrame | None:
    """Table I style for ``label``'s 07 snippets whose five frames all lie in frames 0-99, the frames every variant
    trained on (from its 07 run in ``work``; None when that run is not there)."""
    folder = work / f"run_{slug(label)}_07"
    if not (folder / "snippets.csv").exists():
        return None
    d = snippets(folder, prior=label)
    return table_one(d[d.start + d.snippet_length <= HELD_OUT_START].assign(sequence="07"), "07")


def table_one(d: pd.DataFrame, seq: str) -> pd.DataFrame:
    """Table I style: rows = prior / method_setting, mean ± std, median, failed over the sequence's snippets."""
    s = summary(d[d.sequence == seq], ["prior", "method_setting"], "zhou_ate")
    return s[["prior", "method_setting", "snippets", "failed", "mean", "std", "median", "max"]]


def figure_along(d: pd.DataFrame, seq: str, shipped: str, path: Path) -> None:
    """Per-snippet Zhou ATE along the sequence: the shipped network (five settings), the multiview prior, orb_short,
    the MVS prior and the constant floor (full setting); log scale, failed snippets as x. The trained variants are
    in the tables only (their lines would hide these)."""
    fig, ax = plt.subplots(figsize=(11, 4.8))
    others = {MULTIVIEW, "mvs", "constant 15 m", "orb_short"}
    keep = d[(d.sequence == seq) & ((d.prior == shipped)
                                    | (d.prior.isin(others) & d.method_setting.isin(["orb_short", "frontend/full"])))]
    for (prior, ms), g in keep.groupby(["prior", "method_setting"], sort=False):
        g = g.sort_values("start")
        bold = ms in ("frontend/full", "orb_short")
        line, = ax.plot(g.start, g.zhou_ate, label=f"{ms} ({prior})", lw=1.5 if bold else 0.8,
                        ls="--" if prior.startswith("constant") else "-")
        bad = g[g.failed.astype(bool)]
        ax.plot(bad.start, bad.zhou_ate, "x", color=line.get_color())
    ax.set_yscale("log")
    ax.set_xlabel("snippet start frame")
    ax.set_ylabel("Zhou ATE (m)")
    seen = (f"frames {HELD_OUT_START}-159, which no network trained on" if seq == "07"
            else "frames the shipped network trained on")
    ax.set_title(f"{seq}: per-snippet Zhou ATE, {seen}", fontsize=10)
    ax.legend(fontsize=7, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.14))
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def arguments(description: str) -> argparse.ArgumentParser:
    """The options every scripts/cnn experiment shares: --shared, --work (the cache) and --out (results/cnn/real)."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--shared", default=str(ROOT.parent / "shared"))
    ap.add_argument("--work", default=str(Path.home() / ".cache" / "frontend-eval" / "cnn-real"))
    ap.add_argument("--out", default=str(ROOT / "results" / "cnn" / "real"))
    return ap


def folders(args: argparse.Namespace) -> tuple[Path, Path, Path]:
    """(shared, work, out) of parsed ``arguments``, work and out created."""
    shared, work, out = Path(args.shared), Path(args.work), Path(args.out)
    work.mkdir(parents=True, exist_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    return shared, work, out


def merged(out: Path, rows: list[pd.DataFrame], walls: list[dict], reference_priors: set[str]):
    """``rows`` / ``walls`` of the variants run now, after the other variants' rows already in ``out`` (their
    per-snippet rows and wall times; the references are read afresh): -> (rows, walls)."""
    now = {p for r in rows for p in r.prior.unique()}
    old = pd.read_csv(out / "per_snippet.csv", dtype={"reason": str}, keep_default_na=False, na_values=[""])
    old = old[~old.prior.isin(now | reference_priors)]
    old_walls = pd.read_csv(out / "training_wall_time.csv")
    ran = {w["variant"] for w in walls}
    kept = [w for w in old_walls.to_dict("records") if w["variant"] not in ran]
    return [old, *rows], kept + walls


def main() -> None:
    ap = arguments(__doc__.splitlines()[0])
    ap.add_argument("--variants", default=None,
                    help='semicolon-separated variant names (default: all; "" for none)')
    ap.add_argument("--shipped", action="store_true", help="also evaluate the shipped network:kitti-small")
    ap.add_argument("--multiview", action="store_true",
                    help="also evaluate multiview:network:kitti-small, its window centred and on the past "
                         "(inference only, about 20 min)")
    ap.add_argument("--merge", action="store_true",
                    help="keep the rows of the variants not run now from --out's per_snippet.csv and "
                         "training_wall_time.csv (add or redo one variant without the others' checkpoints)")
    args = ap.parse_args()
    shared, work, out = folders(args)
    plans = stages(shared, work)
    # --variants "" trains nothing (with --shipped / --multiview --merge: only those evaluations)
    names = [n.strip() for n in args.variants.split(";") if n.strip()] if args.variants is not None else list(plans)
    if any("synth_train" in a for n in names for stage in plans[n] for a in stage):
        synth_data(work)
    if CITY in names:
        pseudo_labels(shared, work)
    rows, walls = [], []
    for name in names:
        ckpt, seconds = train_variant(name, plans[name], work)
        walls.append({"variant": name, "stages": len(plans[name]), "wall_seconds": round(seconds, 1),
                      "checkpoint": str(ckpt)})
        rows.append(evaluate(f"network:{ckpt}", name, shared, work))
    shipped = "kitti-small (shipped, float16)"
    if args.shipped:
        rows.insert(0, evaluate("network:kitti-small", shipped, shared, work))
        rows.append(evaluate("network:kitti-small", f"{SHIPPED_ESPNET} (q {MOVABLE_Q})", shared, work,
                             ("full", "om_dw", "om_pu"), espnet_config(work, MOVABLE_Q)))
    if args.multiview:
        rows.append(evaluate("multiview:network:kitti-small", MULTIVIEW, shared, work))
        rows.append(evaluate("multiview:network:kitti-small", MULTIVIEW_PAST, shared, work,
                             config=multiview_past_config(work)))
    refs = references()
    if args.merge:
        rows, walls = merged(out, rows, walls, set(refs.prior))
    d = pd.concat([*rows, refs], ignore_index=True)
    cols = ["sequence", "start", "prior", "method_setting", "zhou_ate", "sim3_ate", "failed", "reason", "valid_ratio",
            "photometric_error", "posterior_shift", "seconds"]
    d[cols].to_csv(out / "per_snippet.csv", index=False)
    pd.DataFrame(walls).to_csv(out / "training_wall_time.csv", index=False)
    report = ["# results/cnn/real (written by scripts/cnn/real.py)", "",
              f"07: the snippets starting at frame >= {HELD_OUT_START}, frames no variant trained on. turn_51: every "
              "snippet; only `mvs07` never trained on it (the column `trained_on`). Zhou ATE (m), 5-frame "
              "snippets; failed snippets are counted, not averaged in. orb_short, the MVS prior and the constant "
              "floor come from results/real on the same snippets.", ""]
    for seq in ("07", "turn_51"):
        t = table_one(d, seq)
        if seq == "turn_51":
            learned = (t.prior.isin([*TRAINS_ON_TURN51, shipped, MULTIVIEW, MULTIVIEW_PAST])
                       | t.prior.str.startswith(SHIPPED_ESPNET))
            t.insert(2, "trained_on", ["yes" if v else ("no" if p in plans else "") for v, p in
                                       zip(learned, t.prior)])
        t.to_csv(out / f"summary_{seq}.csv", index=False)
        report += [f"## {seq}", "", md(t), ""]
        if (d.prior == shipped).any():
            figure_along(d, seq, shipped, out / f"ate_along_{seq}.png")
    seen = trained_on_07(work, shipped)
    if seen is not None:
        seen.to_csv(out / "summary_07_trained_on.csv", index=False)
        report += ["## 07 frames 0-99, trained on (the shipped network)", "",
                   "The 07 snippets whose five frames all lie in frames 0-99, which every variant trained on: how "
                   "well the shipped network does where it has seen the frames, beside the held-out table above.",
                   "", md(seen), ""]
    report += ["## Training wall time (2-core CPU)", "", md(pd.DataFrame(walls).drop(columns="checkpoint")), ""]
    publish(out / "summary.md", report)


if __name__ == "__main__":
    main()
