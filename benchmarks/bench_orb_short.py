"""Seconds per snippet of the ``orb_short`` baseline over consecutive 5-frame snippets (stride 1, as ``frontend-eval
run`` scores them): each snippet detecting its frames' ORB features itself, and from a ``FrameStore`` that reads and
detects each frame once for the snippets that share it (what ``run`` does). On a synthetic street at 370x1226
(KITTI's own image size, at which ``run`` scores this baseline), or on a dataset folder's frames at their own size
(``--data``). The poses of the two paths are checked to be identical.

    python benchmarks/bench_orb_short.py [--json] [--data DIR --sequence NAME] [--snippets 40] [--length 5]

Both paths take the frames from memory (read beforehand, as ``run``'s frame cache holds them), so the figures are
ORB's own work. With --json: {"seconds_detecting", "seconds_from_store" (means per snippet), "speedup",
"snippets", "length", "resolution", "identical", "source"}.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

import numpy as np

from sequences import add_data_arguments, open_sequence

from frontend_eval.baselines import FrameStore, OrbShortParams, orb_short


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_data_arguments(ap)
    ap.add_argument("--snippets", type=int, default=40, help="consecutive snippets timed")
    ap.add_argument("--length", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        seq = open_sequence(args, tmp, args.snippets + args.length - 1, 370, 1226, own_size=True)
        size = (int(seq.height), int(seq.width))
        n = min(args.snippets, len(seq) - args.length + 1)
        grays = {i: seq.gray(i) for i in range(n + args.length - 1)}  # read beforehand: detection alone is timed
        params = OrbShortParams()
        t0 = time.perf_counter()
        plain = [orb_short([grays[i] for i in range(s, s + args.length)], seq.K, params) for s in range(n)]
        t_plain = (time.perf_counter() - t0) / n
        store = FrameStore(grays.__getitem__, params, keep=2 * args.length)
        t0 = time.perf_counter()
        stored = [orb_short([store.uint8(i) for i in range(s, s + args.length)], seq.K, params,
                            features=[store.features(i) for i in range(s, s + args.length)]) for s in range(n)]
        t_store = (time.perf_counter() - t0) / n
    identical = all(np.array_equal(a.T_c0_c, b.T_c0_c, equal_nan=True) for a, b in zip(plain, stored))
    out = {"seconds_detecting": t_plain, "seconds_from_store": t_store, "speedup": t_plain / t_store,
           "snippets": n, "length": args.length, "resolution": list(size), "identical": identical,
           "source": str(args.data or "synthetic street")}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"orb_short, {out['source']} at {size[0]}x{size[1]}: {t_plain:.3f} s per {args.length}-frame snippet "
              f"converting and detecting its own frames, {t_store:.3f} s from the frame store, "
              f"{out['speedup']:.2f}x, {n} snippets; poses identical: {identical}")
    if not identical:
        raise SystemExit("the frame store changed orb_short's poses")


if __name__ == "__main__":
    main()
