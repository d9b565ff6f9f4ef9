"""Wall time of a KITTI-09-sized ablation sweep end to end: a synthetic street of 1591 frames (KITTI 09's length),
its 1587 five-frame snippets under the five settings, through ``frontend_eval.sweep`` exactly as
``frontend-eval run`` does it (predictions, batched front-end, metrics, trajectory files, tables and plots).

    python benchmarks/bench_sweep.py [--json] [--frames 1591] [--workers 1] [--methods frontend] [--threads 2]
                                     [--executor local|ray] [--address ADDR]

The street is rendered once into the cache folder (not timed; its render time is printed when it happens).
Target: under 15 minutes on 2 cores. With --json: {"frames", "snippets", "settings", "seconds", "minutes",
"snippets_per_second", "frames_per_second", "workers", "threads", "peak_rss_mb" (this process),
"peak_rss_worker_mb" (the largest worker process), "failed", "units", "units_per_second", "executor"}. With
``--executor ray`` the units run as tasks of a local Ray instance (all this machine's CPUs, one per task) or of the
cluster at ``--address``; its start-up and shut-down are timed too (the README's cost model subtracts them).
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

import torch

from frontend_eval.config import load_config
from frontend_eval.frontend.settings import SETTINGS
from frontend_eval.runtime import cache_root, keep_freed_memory_for_reuse
from frontend_eval.sweep.plan import Source, parse_methods
from frontend_eval.sweep.sweep import SweepOptions, run_sweep

def street(frames: int) -> Path:
    """The benchmark street (seed 9), rendered once into the cache folder."""
    from frontend_eval.datasets.synthetic import generate

    root = cache_root() / "bench" / f"street_{frames}"
    if not (root / ".complete").is_file():
        t0 = time.perf_counter()
        generate("street", root, frames=frames, seed=9, workers=2)
        (root / ".complete").write_text("ok\n")
        print(f"rendered {frames} frames in {time.perf_counter() - t0:.0f} s into {root}", file=sys.stderr)
    return root


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1591)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--methods", default="frontend")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--executor", default="local", choices=["local", "ray"])
    ap.add_argument("--address", default=None)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    keep_freed_memory_for_reuse()
    root = street(args.frames)
    src = Source(str(root), "kitti_odometry", load_config("synthetic"), "simulated", label="bench")
    opts = SweepOptions(tuple(SETTINGS.values()), tuple(parse_methods(args.methods)), workers=args.workers,
                        quiet=args.json, executor=args.executor, address=args.address)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        snip, _, units = run_sweep([src], opts, Path(tmp) / "run")
        seconds = time.perf_counter() - t0
    n = len(snip)
    out = {"frames": args.frames, "snippets": int(n // len(SETTINGS)), "settings": len(SETTINGS),
           "seconds": seconds, "minutes": seconds / 60, "snippets_per_second": n / seconds,
           "frames_per_second": 4 * n / seconds, "workers": args.workers, "threads": args.threads,
           "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
           "peak_rss_worker_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0,
           "failed": int(snip["failed"].sum()), "methods": args.methods, "units": units,
           "units_per_second": units / seconds, "executor": args.executor}
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"sweep of {out['snippets']} five-frame snippets x {len(SETTINGS)} settings ({args.frames}-frame street, "
          f"{args.methods}, {args.executor} executor, {args.workers} worker(s), {args.threads} threads): "
          f"{seconds / 60:.1f} min, {units / seconds:.2f} units/s "
          f"({out['frames_per_second']:.0f} tracked frames/s, {out['failed']} failed snippets, peak RSS "
          f"{out['peak_rss_mb']:.0f} MiB, workers {out['peak_rss_worker_mb']:.0f} MiB); target < 15 min")


if __name__ == "__main__":
    main()
