"""Frames/s of the whole front-end (Algorithm 1: tracking + depth search + posterior update + keyframes) on
5-frame snippets of a synthetic street at 128x416, per setting and batch size.

    python benchmarks/bench_frontend.py [--json] [--batch 1 8 32] [--settings full,none] [--device cpu|cuda] [--threads T]

Frames/s counts tracked frames (4 per 5-frame snippet) of all snippets of a batch over the wall time of the
run_snippets call, predictions included. The paper reports 3-5 Hz with Newton's method in TensorFlow on a GTX 1070.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from frontend_eval.datasets import open_dataset
from frontend_eval.datasets.synthetic import generate
from frontend_eval.frontend.pipeline import run_snippets
from frontend_eval.frontend.settings import SETTINGS
from frontend_eval.predictors import make_predictor


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 8, 32])
    ap.add_argument("--settings", default="full,none")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        n = max(args.batch) + 4
        generate("street", Path(tmp), frames=n, seed=11)
        seq = open_dataset(tmp).sequence("street_s11")
        predictor = make_predictor("simulated", seq)
        rows = []
        run_snippets(seq, [np.arange(0, 5)], predictor, SETTINGS["full"], device=args.device)  # warm-up
        for name in args.settings.split(","):
            for B in args.batch:
                windows = [np.arange(s, s + 5) for s in range(B)]
                if args.device.startswith("cuda"):
                    torch.cuda.synchronize()
                t0 = time.perf_counter()
                results = run_snippets(seq, windows, predictor, SETTINGS[name], device=args.device)
                if args.device.startswith("cuda"):
                    torch.cuda.synchronize()
                dt = time.perf_counter() - t0
                frames = 4 * B
                rows.append({"setting": name, "batch": B, "seconds": dt, "frames_per_second": frames / dt,
                             "failed_snippets": sum(r.failed for r in results)})
    info = {"device": args.device, "threads": torch.get_num_threads(), "torch": torch.__version__, "rows": rows}
    if args.json:
        print(json.dumps(info, indent=2))
        return
    print(f"front-end on 5-frame snippets, 128x416, device {args.device}, {info['threads']} threads")
    print(f"{'setting':<8} {'batch':>5} {'seconds':>8} {'frames/s':>9}")
    for r in rows:
        print(f"{r['setting']:<8} {r['batch']:>5} {r['seconds']:>8.2f} {r['frames_per_second']:>9.2f}")


if __name__ == "__main__":
    main()
