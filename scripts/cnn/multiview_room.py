"""Does ``multiview:PREDICTOR`` help in a room? Synthetic rooms (``frontend-eval synth --scene room``, ScanNet layout,
30-frame snippets, sim(3)-aligned ATE): the front-end with a constant 2 m prior, with the same prior completed by the
keyframes' plane sweep (``multiview:constant:2``; once more with the planes' range narrowed to 0.002-0.1 per frame
step, ``predictor.multiview.sweep.max_inv_depth``, which a probe on room_s4 had tried), and with the simulated
CNN-grade predictor (a reference), full and O.M.+D.W.; and the sweep itself on every 20th frame: its median depth
error against the rendered depth on the pixels it measured, their share, and how many of its planes the measured
inverse depths span (2nd-98th percentile). Writes results/cnn/multiview_room.{md,csv}.

    python scripts/cnn/multiview_room.py [--work ~/.cache/frontend-eval/multiview-room] [--out results/cnn]

Rooms: seed 4 at the scene's own hand-held motion and seed 5 with fast rotation (``--rotation 6``), 240 frames each
(8 snippets). There is no real ScanNet or TUM sequence in this world, so these are the only rooms it is measured on.
Run alone on the machine: about 4 min on 2 cores (the runs are kept under --work).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "scripts" / "real"))
sys.path.insert(0, str(ROOT / "scripts" / "cnn"))
from experiments import md, preset_with, publish, run, snippets, summary  # noqa: E402
from pseudo_label_quality import relative_error  # noqa: E402

ROOMS = {"room_s4": ["--seed", "4"], "room_s5_rotation6": ["--seed", "5", "--rotation", "6"]}
#: (label, predictor spec, predictor.multiview.sweep overrides or None)
PRIORS = [("constant:2", "constant:2", None), ("multiview:constant:2", "multiview:constant:2", None),
          ("multiview:constant:2, planes 0.002-0.1", "multiview:constant:2", {"max_inv_depth": 0.1}),
          ("simulated", "simulated", None)]
FRAMES = 240


def sweep_config(work: Path, sweep: dict) -> Path:
    """The scannet preset with ``predictor.multiview.sweep`` overridden."""
    name = "sweep_" + "_".join(f"{k}{v}" for k, v in sweep.items()) + ".yaml"
    return preset_with("scannet", {"predictor": {"multiview": {"sweep": sweep}}}, work / name)


def sweep_quality(data: Path, room: str) -> dict:
    """The multiview sweep on every 20th frame of a room: median depth error (median-scaled) on its measured pixels,
    the share measured, and the planes its measured inverse depths span (2nd-98th percentile)."""
    import warnings

    import numpy as np
    import torch

    from frontend_eval.datasets import open_dataset
    from frontend_eval.predictors import ConstantDepthPredictor, MultiViewPredictor

    torch.set_num_threads(2)
    seq = open_dataset(data).sequence(room)
    mv = MultiViewPredictor(ConstantDepthPredictor(2.0))
    sweep = mv.params.labels().sweep
    spacing = (sweep.max_inv_depth - sweep.min_inv_depth) / (sweep.planes - 1)
    errors, shares, spans = [], [], []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for i in range(20, len(seq) - 20, 20):
            label = mv.sweep(seq, i)
            if label.inv_depth is None:
                shares.append(0.0)
                continue
            depth = seq[i].depth
            m = label.confident & (depth > 0)
            errors.append(float(np.median(relative_error(label.inv_depth, 1.0 / np.where(m, depth, 1.0), m))))
            shares.append(float(m.mean()))
            lo, hi = np.percentile(label.inv_depth[m], [2, 98])
            spans.append(float((hi - lo) / spacing))
    return {"room": room, "frames": len(shares), "sweep_depth_error": float(np.median(errors)),
            "measured_share": float(np.mean(shares)), "planes_spanned": float(np.median(spans))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", default=str(Path.home() / ".cache" / "frontend-eval" / "multiview-room"))
    ap.add_argument("--out", default=str(ROOT / "results" / "cnn"))
    args = ap.parse_args()
    work, out = Path(args.work), Path(args.out)
    work.mkdir(parents=True, exist_ok=True)
    parts = []
    for room, opts in ROOMS.items():
        data = work / room
        if not (data / room).is_dir():
            subprocess.run(["frontend-eval", "synth", "--scene", "room", "--frames", str(FRAMES), *opts, "--name",
                            room, str(data)], check=True, stdout=subprocess.DEVNULL)
        for label, spec, sweep in PRIORS:
            config = None if sweep is None else sweep_config(work, sweep)
            name = label.replace(":", "_").replace(", ", "_").replace(" ", "_")
            folder = run(work / f"run_{room}_{name}", data, spec, "frontend", "full,om_dw", config)
            d = snippets(folder, prior=label)
            d["room"] = room
            parts.append(d)
    quality = pd.DataFrame([sweep_quality(work / room, room) for room in ROOMS])
    d = pd.concat(parts, ignore_index=True)
    d[["room", "start", "prior", "method_setting", "sim3_ate", "zhou_ate", "failed", "reason"]].to_csv(
        out / "multiview_room.csv", index=False)
    s = summary(d, ["room", "prior", "method_setting"], "sim3_ate")
    text = ["# multiview:PREDICTOR in synthetic rooms (written by scripts/cnn/multiview_room.py)", "",
            f"{FRAMES}-frame synthetic rooms, 30-frame snippets, sim(3)-aligned ATE RMSE (m, evo); failed snippets "
            "are counted, not averaged in.", "", md(s), "",
            "## The sweep (multiview's measurements) on every 20th frame", "",
            "sweep_depth_error: median |d / d_true - 1| on the measured pixels (d median-scaled); planes_spanned: "
            "the 2nd-98th percentile range of their inverse depth, in plane spacings (of 128 planes).", "",
            md(quality), ""]
    publish(out / "multiview_room.md", text)


if __name__ == "__main__":
    main()
