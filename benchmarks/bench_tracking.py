"""Frames/s of direct image alignment (frontend_eval.frontend.tracking.track) at 128x416.

    python benchmarks/bench_tracking.py [--json] [--batch B ...] [--device cpu|cuda] [--solver gn|lm] [--repeats N]
                                        [--threads T]

The pair is the analytic ground-plane + wall scene of tests/frontend/test_tracking.py (~1 m forward motion,
a, b != 1, 0); each batch element starts from its own perturbed guess. Frames/s = B / (median wall time of one
track() call); 'best' uses the fastest call (less noise on a shared machine).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository: tests/ is a package

from tests.frontend.test_tracking import K_KITTI, T_KF_F_TRUE, make_pair, pose, pose_errors

from frontend_eval.frontend.tracking import TrackingParams, track


def _inputs(B: int, device: str):
    """B copies of the scene pair with B different initial guesses: -> (I_f, I_kf, mu, K, T_init)."""
    I_kf, I_f, mu, _, _ = make_pair()

    def rep(x):
        return x.float()[None].expand(B, *x.shape).contiguous().to(device)

    T_true = torch.linalg.inv(T_KF_F_TRUE)
    inits = []
    for i in range(B):
        s = (i % 4) / 4.0
        inits.append(pose(0.05 * s, -0.03 * s, -0.3 * s, 0.2 * s, -0.3 * s, 0.1 * s) @ T_true if i else torch.eye(4))
    T_init = torch.stack(inits).float().to(device)
    return rep(I_f), rep(I_kf), rep(mu), K_KITTI.float()[None].expand(B, 3, 3).contiguous().to(device), T_init


def bench(B: int, device: str, params: TrackingParams, repeats: int) -> dict:
    """Median time of track() on B pairs: -> dict of figures."""
    I_f, I_kf, mu, K, T_init = _inputs(B, device)
    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    track(I_f, I_kf, mu, K, T_f_kf_init=T_init, params=params)  # warm-up
    times = []
    for _ in range(repeats):
        sync()
        t0 = time.perf_counter()
        res = track(I_f, I_kf, mu, K, T_f_kf_init=T_init, params=params)
        sync()
        times.append(time.perf_counter() - t0)
    med = statistics.median(times)
    errs = [pose_errors(res.T_f_kf[i].cpu(), T_KF_F_TRUE) for i in range(B)]
    return {
        "batch": B,
        "device": device,
        "solver": params.solver,
        "height": int(I_f.shape[1]),
        "width": int(I_f.shape[2]),
        "median_s_per_call": med,
        "min_s_per_call": min(times),
        "frames_per_s": B / med,
        "frames_per_s_best": B / min(times),
        "mean_iterations": float(res.iterations.double().mean()),
        "failed": int(res.failed.sum()),
        "max_translation_error_m": max(e[0] for e in errs),
        "max_rotation_error_deg": max(e[1] for e in errs),
        "torch_threads": torch.get_num_threads(),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object per batch size")
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 8], help="batch sizes (default 1 8)")
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--solver", default="gn", choices=["gn", "lm"])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.device == "cuda" and not torch.cuda.is_available():
        print("CUDA is not available", file=sys.stderr)
        return 2
    params = TrackingParams(solver=args.solver)
    for B in args.batch:
        r = bench(B, args.device, params, args.repeats)
        if args.json:
            print(json.dumps(r))
        else:
            print(
                f"B={B:2d} {args.device} {args.solver}: {r['frames_per_s']:7.1f} frames/s median, "
                f"{r['frames_per_s_best']:.1f} best ({1e3 * r['median_s_per_call']:.1f} ms/call median, "
                f"{r['mean_iterations']:.1f} iterations, "
                f"max err {1e3 * r['max_translation_error_m']:.2f} mm / {r['max_rotation_error_deg']:.4f} deg, "
                f"{r['failed']} failed, {r['torch_threads']} threads)"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
