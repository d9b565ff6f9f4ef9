"""Frames/s of the front-end (tracking + depth search + posterior update + keyframes, prediction excluded) on a
synthetic street at 128x416: single stream (one snippet) and batched (B snippets in one call), per setting.

    python benchmarks/bench_frontend.py [--json] [--batch 16] [--setting full] [--device cpu|cuda] [--threads 2]

Predictions are computed once up front and served from memory, so the figure is the front-end's own. Frames/s
counts tracked frames (4 per 5-frame snippet) over the wall time of the run_snippets call. With --json:
{"single_stream_fps", "batched_fps", "batch", "device", "setting", "threads", "peak_rss_mb"}.
The paper reports 3-5 Hz (Newton's method, TensorFlow, GTX 1070).
"""

from __future__ import annotations

import argparse
import os
import json
import resource
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from frontend_eval import native
from frontend_eval.datasets import open_dataset
from frontend_eval.datasets.synthetic import generate
from frontend_eval.frontend.pipeline import run_snippets
from frontend_eval.frontend.settings import get_setting
from frontend_eval.predictors import make_predictor
from frontend_eval.predictors.base import Predictor
from frontend_eval.runtime import keep_freed_memory_for_reuse


class CachedPredictor(Predictor):
    """Serves precomputed frame predictions from memory (so the benchmark times the front-end alone)."""

    def __init__(self, inner: Predictor, sequence, indices):
        self.name = f"cached {inner.name}"
        self.cache = {int(i): inner.predict_frame(sequence, int(i)) for i in indices}

    def predict_frame(self, sequence, index):
        return self.cache[int(index)]


def timed(seq, windows, predictor, setting, device) -> tuple[float, dict]:
    """Wall time of one batched run_snippets call (CUDA synchronised) and its per-stage host times (whole batch)."""
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    res = run_snippets(seq, windows, predictor, setting, device=device)
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    stages = {k: v * len(windows) for k, v in res[0].stage_seconds.items()}
    return time.perf_counter() - t0, stages


def _ms_per_frame(stages: dict, frames: int) -> dict:
    return {k: round(1000.0 * v / frames, 2) for k, v in stages.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--setting", default="full")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5, help="single-stream snippets timed (the median is kept)")
    ap.add_argument("--batch-repeats", type=int, default=3, help="batched runs timed (the median is kept)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--torch-only", action="store_true",
                    help="run the torch code paths only (no fused C kernels: frontend_eval.native)")
    ap.add_argument("--default-malloc", action="store_true",
                    help="leave glibc's malloc as it is (the CLI tunes it: runtime.keep_freed_memory_for_reuse)")
    args = ap.parse_args()
    if args.torch_only:
        os.environ["FRONTEND_EVAL_NATIVE"] = "0"
    torch.set_num_threads(args.threads)
    malloc_tuned = False if args.default_malloc else keep_freed_memory_for_reuse()
    setting = get_setting(args.setting)
    with tempfile.TemporaryDirectory() as tmp:
        n = args.batch + 4
        generate("street", Path(tmp), frames=n, seed=11)
        seq = open_dataset(tmp).sequence("street_s11")
        predictor = CachedPredictor(make_predictor("simulated", seq), seq, range(n))
        timed(seq, [np.arange(0, 5)], predictor, setting, args.device)  # warm-up
        single = sorted((timed(seq, [np.arange(s, s + 5)], predictor, setting, args.device)
                         for s in range(args.repeats)), key=lambda x: x[0])
        t_single, st_single = single[len(single) // 2]
        single_fps = 4 / t_single
        batched = sorted((timed(seq, [np.arange(s, s + 5) for s in range(args.batch)], predictor, setting,
                                args.device) for _ in range(args.batch_repeats)), key=lambda x: x[0])
        t_batch, st_batch = batched[len(batched) // 2]
        batched_fps = 4 * args.batch / t_batch
    peak_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    out = {"single_stream_fps": single_fps, "batched_fps": batched_fps,
           "single_stream_fps_best": 4 / single[0][0], "batched_fps_best": 4 * args.batch / batched[0][0],
           "batch": args.batch, "device": args.device,
           "setting": setting.name, "threads": torch.get_num_threads(), "peak_rss_mb": peak_rss_mb,
           "torch": torch.__version__, "malloc_tuned": malloc_tuned, "native_kernels": native.status(),
           "single_stage_ms_per_frame": _ms_per_frame(st_single, 4),
           "batched_stage_ms_per_frame": _ms_per_frame(st_batch, 4 * args.batch)}
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"front-end ({setting.name}), 5-frame snippets at 128x416, prediction excluded, device {args.device}, "
          f"{out['threads']} threads; native kernels: {out['native_kernels']}")
    print(f"single stream   {single_fps:8.2f} frames/s (median of {args.repeats}; best "
          f"{out['single_stream_fps_best']:.2f})")
    print(f"batched (B={args.batch:<3}) {batched_fps:8.2f} frames/s (median of {args.batch_repeats}; best "
          f"{out['batched_fps_best']:.2f})")
    print(f"peak RSS        {peak_rss_mb:8.0f} MiB")
    for name in ("single", "batched"):
        st = out[f"{name}_stage_ms_per_frame"]
        print(f"{name:8s} ms/frame: " + ", ".join(f"{k} {v:.1f}" for k, v in st.items()))


if __name__ == "__main__":
    main()
