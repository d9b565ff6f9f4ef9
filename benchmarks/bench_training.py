"""Steps/s of `frontend-eval train` (frontend_eval.training.train) on a synthetic street at 128x416: the depth task
(self-supervised, photometric) and the semantic task, batches built in the training process (workers 0) or by
DataLoader worker processes.

    python benchmarks/bench_training.py [--json] [--device cpu|cuda] [--no-amp] [--workers 0 2] [--steps 10]
                                        [--batch 4] [--width 0.25] [--threads T]

The street (moving cars, semantic labels) is rendered once into a temporary folder (not timed). Each run trains
2 epochs of --steps steps from the same seed; the figure is the second epoch's ``steps_per_second`` of losses.csv
(optimiser steps over the wall time of the epoch's steps, batches included; the first epoch warms up: cuDNN
autotuning, the frame cache, CUDA's allocator). Workers are started afresh each epoch, so a few steps favour
workers 0. ``--device cuda`` trains with mixed precision (training.amp; the precision used is printed) unless
--no-amp. Keep --steps small on a CPU: a step of the depth task at width 0.25 takes about a second there.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
import time
from pathlib import Path

import torch

from frontend_eval.datasets import open_dataset
from frontend_eval.datasets.synthetic import generate
from frontend_eval.networks.checkpoint import load_checkpoint
from frontend_eval.training import TrainingParams, train

HEIGHT, WIDTH = 128, 416
TASKS = (("depth", "depth (photometric)"), ("semantic", "semantic"))


def bench(model: str, seqs, params: TrainingParams, device: str, out: Path) -> dict:
    """One 2-epoch run: its second epoch's steps/s, the wall time of the whole run and the precision it used."""
    t0 = time.perf_counter()
    res = train(model, seqs, params, out, device=device, progress=False)
    wall = time.perf_counter() - t0
    sps = float(res.log["steps_per_second"].iloc[-1])
    return {"model": model, "workers": params.workers, "steps_per_second": sps, "seconds_per_step": 1.0 / sps,
            "steps": params.steps_per_epoch, "run_seconds": wall, "precision": load_checkpoint(out)["precision"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object with every figure")
    ap.add_argument("--device", default="cpu", help="cpu or cuda (cuda:N)")
    ap.add_argument("--no-amp", dest="amp", action="store_false", help="float32 on CUDA too (training.amp false)")
    ap.add_argument("--workers", type=int, nargs="+", default=[0, 2], help="DataLoader workers (default 0 2)")
    ap.add_argument("--steps", type=int, default=10, help="steps per epoch (2 epochs per run; default 10)")
    ap.add_argument("--batch", type=int, default=4, help="training.batch_size (default 4)")
    ap.add_argument("--width", type=float, default=0.25, help="training.width (default 0.25)")
    ap.add_argument("--frames", type=int, default=16, help="frames of the synthetic street (default 16)")
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print("CUDA is not available", file=sys.stderr)
        return 2
    logging.getLogger("frontend_eval").setLevel(logging.WARNING)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        generate("street", Path(tmp) / "data", frames=args.frames, seed=11, height=HEIGHT, width=WIDTH)
        print(f"rendered {args.frames} frames at {HEIGHT}x{WIDTH} in {time.perf_counter() - t0:.1f} s",
              file=sys.stderr)
        ds = open_dataset(Path(tmp) / "data", size=(HEIGHT, WIDTH))
        seqs = [ds.sequence(n) for n in ds.sequence_names]
        for model, _ in TASKS:
            for workers in args.workers:
                params = TrainingParams(width=args.width, batch_size=args.batch, epochs=2, steps_per_epoch=args.steps,
                                        workers=workers, amp=args.amp)
                rows.append(bench(model, seqs, params, args.device, Path(tmp) / f"{model}_w{workers}"))
    out = {"device": args.device, "resolution": [HEIGHT, WIDTH], "batch": args.batch, "width": args.width,
           "amp": args.amp, "torch_threads": torch.get_num_threads(), "torch": torch.__version__, "runs": rows}
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    precision = ", ".join(sorted({r["precision"] for r in rows}))
    print(f"training steps/s at {HEIGHT}x{WIDTH}, batch {args.batch}, width {args.width}, device {args.device} "
          f"({precision}), {out['torch_threads']} threads, second epoch of {args.steps} steps")
    print(f"{'task':22s} {'workers':>7s} {'steps/s':>9s} {'ms/step':>9s} {'vs 0':>6s}")
    names = dict(TASKS)
    for r in rows:
        base = next((b for b in rows if b["model"] == r["model"] and b["workers"] == 0), None)
        ratio = f"{r['steps_per_second'] / base['steps_per_second']:5.2f}x" if base else "     -"
        print(f"{names[r['model']]:22s} {r['workers']:7d} {r['steps_per_second']:9.2f} "
              f"{1e3 * r['seconds_per_step']:9.1f} {ratio:>6s}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
