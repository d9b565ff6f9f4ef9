"""Issue 15's real-frame experiments, end to end: every number and figure in results/real comes from this script.

    python scripts/real/experiments.py [--shared ../shared] [--work /tmp/frontend_eval_real] [--out results/real]

Runs ``frontend-eval run`` (the CLI a user runs) on
- turn_51 and KITTI 07 with the shared MVS prior (all five settings and orb_short) and with a constant 15 m prior
  (the floor);
- the same two sequences under the tracking changes of issue 15 switched on one at a time (full and none);
- synthetic hand-held rooms turning 8 deg/frame (seeds 0-4, 150 frames: 25 thirty-frame snippets, `sensor` depth)
  and 12 deg/frame (seeds 0-1), under the room changes switched on one at a time;
- the harder synthetic streets of `synth` (exposure jumps, motion blur, a lead car, low texture);
then writes the per-snippet CSVs, the summary tables (summary.md), the health-signal separation and the figures of
per-snippet ATE along each sequence. Run it alone on the machine (it times nothing, but takes ~15 min on 2 cores).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402
import yaml  # noqa: E402

from frontend_eval.config import preset_yaml  # noqa: E402

SETTINGS = ("full", "om_dw", "pu_dw", "om_pu", "none")
HEALTH = ("photometric_error", "translation_condition", "posterior_shift", "converged_share", "valid_ratio")

#: Street variants, each adding one change of issue 15 to the one before (the last is the kitti preset).
_TEN = {"iterations": [20, 15, 10]}
STREET_VARIANTS = {
    "before": {"tracking": {"normalisation": "valid", "check_coarse_levels": False, **_TEN},
               "retry_rotation_guesses_deg": []},
    "+depth normalisation": {"tracking": {"check_coarse_levels": False, **_TEN}, "retry_rotation_guesses_deg": []},
    "+coarse-level check": {"tracking": _TEN, "retry_rotation_guesses_deg": []},
    "+retry": {"tracking": _TEN},
    "+20/20/30 iterations (preset)": {},
}
#: Room variants, the same way (the last is the scannet preset).
ROOM_VARIANTS = {
    "before": {"tracking": {"normalisation": "valid", "check_coarse_levels": False, "w_affine": 1e-4,
                            "max_photometric_error": float("inf")},
               "rotation_guesses_deg": [], "retry_rotation_guesses_deg": []},
    "+street fixes": {"tracking": {"w_affine": 1e-4, "max_photometric_error": float("inf")},
                      "rotation_guesses_deg": [], "retry_rotation_guesses_deg": []},
    "+rotation fan": {"tracking": {"w_affine": 1e-4, "max_photometric_error": float("inf")},
                      "retry_rotation_guesses_deg": []},
    "+affine regulariser x10": {"tracking": {"max_photometric_error": float("inf")}, "retry_rotation_guesses_deg": []},
    "+photometric check, retry (preset)": {},
}


def _merge(base: dict, over: dict) -> dict:
    """base with the nested dict over written into it."""
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(base[k], v) if isinstance(v, dict) else v
    return out


def preset_with(preset: str, overrides: dict, path: Path) -> Path:
    """The preset with these (nested) fields replaced, as a YAML config file."""
    data = _merge(yaml.safe_load(preset_yaml(preset)), overrides)
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def write_config(preset: str, frontend_overrides: dict, path: Path) -> Path:
    """The preset with these front-end fields replaced, as a YAML config file."""
    return preset_with(preset, {"frontend": frontend_overrides}, path)


def run(out: Path, data: Path, predictor: str, methods: str, settings: str, config: Path | None = None) -> Path:
    """``frontend-eval run`` into out (kept when it already finished: rerunning the script reuses it)."""
    if (out / "snippets.csv").exists():
        return out
    cmd = ["frontend-eval", "run", "--data", str(data), "--predictor", predictor, "--methods", methods, "--out",
           str(out), "--quiet"]
    if "frontend" in methods:
        cmd += ["--settings", settings]
    if config is not None:
        cmd += ["--config", str(config)]
    print("$", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return out


def snippets(folder: Path, **labels) -> pd.DataFrame:
    """A run's snippets.csv with label columns added."""
    d = pd.read_csv(folder / "snippets.csv", dtype={"reason": str}, keep_default_na=False, na_values=[""])
    d["reason"] = d["reason"].fillna("")
    d["method_setting"] = [m if m == "orb_short" else f"{m}/{s}" for m, s in zip(d.method, d.setting.fillna(""))]
    for k, v in labels.items():
        d[k] = v
    return d


def summary(d: pd.DataFrame, by: list[str], metric: str, ref_median: float | None = None) -> pd.DataFrame:
    """Per group: snippets, failed, mean ± std and median of the metric over the non-failed ones, and (with
    ref_median) how many non-failed snippets exceed 3x it."""
    rows = []
    for key, g in d.groupby(by, sort=False):
        ok = g[~g.failed.astype(bool)][metric]
        row = dict(zip(by, key if isinstance(key, tuple) else (key,)))
        row.update(snippets=len(g), failed=int(g.failed.astype(bool).sum()), mean=ok.mean(), std=ok.std(),
                   median=ok.median(), max=ok.max())
        if ref_median is not None:
            row["over_3x_orb_median"] = int((ok > 3 * ref_median).sum())
        rows.append(row)
    return pd.DataFrame(rows)


def figure_along(d: pd.DataFrame, title: str, path: Path) -> None:
    """Per-snippet Zhou ATE along the sequence (snippet start) for each method, log scale; failed snippets as x."""
    fig, ax = plt.subplots(figsize=(11, 4.2))
    for (prior, ms), g in d.groupby(["prior", "method_setting"], sort=False):
        g = g.sort_values("start")
        label = f"{ms} ({prior})" if prior != "mvs" or ms == "orb_short" else ms
        style = dict(lw=1.4 if ms in ("frontend/full", "orb_short") else 0.8,
                     ls="--" if prior == "constant 15 m" else "-")
        line, = ax.plot(g.start, g.zhou_ate, label=label, **style)
        bad = g[g.failed.astype(bool)]
        ax.plot(bad.start, bad.zhou_ate, "x", color=line.get_color())
    ax.set_yscale("log")
    ax.set_xlabel("snippet start frame")
    ax.set_ylabel("Zhou ATE (m)")
    ax.set_title(title)
    ax.legend(fontsize=7, ncol=4)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def publish(path: Path, lines: list[str]) -> None:
    """Write a report's markdown lines to ``path`` and print them."""
    text = "\n".join(lines)
    path.write_text(text)
    print(text)


def md(df: pd.DataFrame) -> str:
    """A table as markdown, numbers to 4 significant digits."""
    def cell(v):
        return f"{v:.4g}" if isinstance(v, float) else str(v)
    lines = ["| " + " | ".join(map(str, df.columns)) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines)


def streets(shared: Path, work: Path, out: Path, report: list[str]) -> None:
    """turn_51 and 07: MVS prior (five settings, orb_short), the constant floor, the street variants."""
    datasets = {"turn_51": shared / "data" / "kitti_odometry_sample", "07": shared / "data" / "kitti_odometry_07"}
    for name, root in datasets.items():
        mvs = f"files:{root}/predictions/mvs_gt_poses"
        main = snippets(run(work / f"{name}_mvs", root, mvs, "frontend,orb_short", ",".join(SETTINGS)),
                        dataset=name, prior="mvs")
        floor = snippets(run(work / f"{name}_constant", root, "constant:15", "frontend", ",".join(SETTINGS)),
                         dataset=name, prior="constant 15 m")
        both = pd.concat([main, floor])
        both.to_csv(out / f"per_snippet_{name}.csv", index=False)
        orb_median = main[(main.method == "orb_short") & ~main.failed.astype(bool)].zhou_ate.median()
        table = summary(both, ["prior", "method_setting"], "zhou_ate", orb_median)
        table.to_csv(out / f"summary_{name}.csv", index=False)
        report += [f"### {name}: MVS prior and the constant-depth floor (Zhou ATE, m)", "",
                   f"orb_short median: {orb_median:.4g}; 3x: {3 * orb_median:.4g}", "", md(table), ""]
        figure_along(both, f"{name}: per-snippet Zhou ATE along the sequence", out / f"ate_along_{name}.png")
        variants = []
        for i, (vname, over) in enumerate(STREET_VARIANTS.items()):
            cfg = write_config("kitti", over, work / f"street_variant_{i}.yaml")
            v = snippets(run(work / f"{name}_variant_{i}", root, mvs, "frontend", "full,none", cfg),
                         dataset=name, prior="mvs", variant=vname)
            variants.append(v)
        var = pd.concat(variants)
        var.to_csv(out / f"causes_per_snippet_{name}.csv", index=False)
        t = summary(var, ["variant", "method_setting"], "zhou_ate", orb_median)
        report += [f"### {name}: the changes of issue 15 one at a time (MVS prior, Zhou ATE, m)", "", md(t), ""]
        health = main[main.method == "frontend"]
        corr = health.groupby("setting")[["zhou_ate", *HEALTH]].corr(method="spearman")["zhou_ate"].unstack()
        report += [f"### {name}: health signals, Spearman correlation with Zhou ATE per setting", "",
                   corr.drop(columns="zhou_ate").reset_index().pipe(md), ""]
        worst = health.sort_values("zhou_ate", ascending=False).head(6)[["setting", "start", "zhou_ate", *HEALTH]]
        ranges = health[list(HEALTH)].describe().loc[["min", "50%", "max"]].reset_index(names="stat")
        report += [f"{name}: the six worst front-end snippets and the range of each signal", "", md(worst), "",
                   md(ranges), ""]


def rooms(work: Path, out: Path, report: list[str]) -> None:
    """Synthetic hand-held rooms at 8 and 12 deg/frame, sensor depth, the room variants."""
    rows = []
    for deg, seeds in ((8, range(5)), (12, range(2))):
        folder = work / f"rooms_rot{deg}"
        for s in seeds:
            if not (folder / f"room_s{s}").exists():
                subprocess.run(["frontend-eval", "synth", "--scene", "room", "--frames", "150", "--seed", str(s),
                                "--rotation", str(deg), str(folder)], check=True, stdout=subprocess.DEVNULL)
        for i, (vname, over) in enumerate(ROOM_VARIANTS.items()):
            cfg = write_config("scannet", over, work / f"room_variant_{i}.yaml")
            methods = "frontend,orb_short" if i == len(ROOM_VARIANTS) - 1 else "frontend"
            rows.append(snippets(run(work / f"rooms_rot{deg}_variant_{i}", folder, "sensor", methods, "full,none",
                                     cfg), dataset=f"rooms {deg} deg/frame", prior="sensor", variant=vname))
    d = pd.concat(rows)
    d.to_csv(out / "fast_rotation_per_snippet.csv", index=False)
    t = summary(d, ["dataset", "variant", "method_setting"], "sim3_ate")
    t.to_csv(out / "fast_rotation_summary.csv", index=False)
    report += ["### Synthetic hand-held rooms, fast rotation (sim(3) ATE RMSE, m; 30-frame snippets, sensor depth)",
               "", md(t), ""]
    reasons = d[d.failed.astype(bool)].assign(reason=lambda x: x.reason.str.replace(r"^frame \d+: ", "", regex=True)
                                              .str.replace(r"[-\d.]+", "#", regex=True))
    counts = reasons.groupby(["dataset", "variant", "reason"]).size().reset_index(name="snippets")
    report += ["Failure reasons (numbers replaced by #)", "", md(counts), ""]


#: The harder synthetic streets (synth options), 60 frames of seed 3 each.
HARD_STREETS = {"plain": [], "exposure jumps": ["--exposure-jumps"], "motion blur 0.8": ["--motion-blur", "0.8"],
                "lead car": ["--lead-car"], "low texture 0.9": ["--low-texture", "0.9"]}


def hard_streets(work: Path, out: Path, report: list[str]) -> None:
    """The front-end (simulated prior, full and none) on each harder synthetic street."""
    rows = []
    for i, (name, flags) in enumerate(HARD_STREETS.items()):
        folder = work / f"hard_street_{i}"
        if not folder.exists():
            subprocess.run(["frontend-eval", "synth", "--scene", "street", "--frames", "60", "--seed", "3", *flags,
                            str(folder)], check=True, stdout=subprocess.DEVNULL)
        rows.append(snippets(run(work / f"hard_street_{i}_run", folder, "simulated", "frontend", "full,none"),
                             dataset=name))
    d = pd.concat(rows)
    d.to_csv(out / "hard_streets_per_snippet.csv", index=False)
    t = summary(d, ["dataset", "method_setting"], "zhou_ate")
    t.to_csv(out / "hard_streets_summary.csv", index=False)
    report += ["### Harder synthetic streets (`synth` options, seed 3, 60 frames; simulated prior; Zhou ATE, m)", "",
               md(t), ""]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--shared", type=Path, default=Path("../shared"))
    ap.add_argument("--work", type=Path, default=Path("/tmp/frontend_eval_real"))
    ap.add_argument("--out", type=Path, default=Path("results/real"))
    args = ap.parse_args(argv)
    if not (args.shared / "data" / "kitti_odometry_sample").is_dir():
        print(f"{args.shared}/data/kitti_odometry_sample not found: these experiments need ../shared", file=sys.stderr)
        return 2
    args.work.mkdir(parents=True, exist_ok=True)
    args.out.mkdir(parents=True, exist_ok=True)
    report = ["# Generated by scripts/real/experiments.py: do not edit by hand", ""]
    streets(args.shared, args.work, args.out, report)
    rooms(args.work, args.out, report)
    hard_streets(args.work, args.out, report)
    (args.out / "summary.md").write_text("\n".join(report))
    print(f"wrote {args.out}/summary.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
