"""Seconds per keyframe of the ``multiview:PREDICTOR`` prior (ORB poses over the keyframe's window + the plane
sweep + combine; the inner prediction excluded: ``constant:10``), on a synthetic street at 128x416, or on a dataset
folder's frames (``--data``: KITTI images at their own 370x1226 for ORB, as the predictor runs them).

    python benchmarks/bench_multiview.py [--json] [--data DIR --sequence NAME] [--frames 8] [--radius 2]
                                         [--threads 2] [--device cpu|cuda]

With --json: {"seconds_per_keyframe" (median), "min", "max", "keyframes", "radius", "measured_share" (mean share
of pixels the sweep measured), "source", "threads", "device"}. With --device cuda the plane sweep runs on the GPU
(ORB stays on the CPU; each keyframe's maps come back to the CPU, so the times include the transfer). The
front-end itself runs at about 20-30 frames/s batched on the same CPU (bench_frontend.py), so at one keyframe per
5-frame snippet this prior is what a run spends its time on.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time

import torch
from sequences import add_data_arguments, open_sequence

from frontend_eval.predictors import ConstantDepthPredictor, MultiViewParams, MultiViewPredictor


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_data_arguments(ap)
    ap.add_argument("--frames", type=int, default=8, help="keyframes timed")
    ap.add_argument("--radius", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--device", default="cpu", help="where the plane sweep runs: cpu or cuda")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        seq = open_sequence(args, tmp, args.frames + 2 * args.radius, 128, 416)
        mv = MultiViewPredictor(ConstantDepthPredictor(10.0), MultiViewParams(radius=args.radius), args.device)
        first = args.radius
        times, shares = [], []
        for i in range(first, min(first + args.frames, len(seq) - args.radius)):
            t0 = time.perf_counter()
            pred = mv.predict_frame(seq, i)
            times.append(time.perf_counter() - t0)
            shares.append(float((pred.sigma_ratio == mv.params.sigma_measured).mean()))
    out = {"seconds_per_keyframe": statistics.median(times), "min": min(times), "max": max(times),
           "keyframes": len(times), "radius": args.radius, "measured_share": statistics.fmean(shares),
           "source": str(args.data or "synthetic street 128x416"), "threads": args.threads,
           "device": str(mv.device)}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"multiview prior, {out['source']}: {out['seconds_per_keyframe']:.2f} s per keyframe (median of "
              f"{out['keyframes']}; {out['min']:.2f}-{out['max']:.2f}), radius {args.radius}, "
              f"{out['measured_share']:.0%} of the pixels measured, {args.threads} threads, sweep on {out['device']}")


if __name__ == "__main__":
    main()
