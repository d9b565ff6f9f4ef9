#!/usr/bin/env bash
# Issue 16, item 2: does down-weighting by the label-trained mask pay on a synthetic street no network trained on?
# The network is the first stage of the shipped recipe (scripts/cnn/real.py: 1500 steps on the exact depth of the
# synthetic streets s31-s34, with traffic); the street is s2 (60 frames, 56 five-frame snippets), as in results/cnn §1.
#   bash scripts/cnn/synthetic_heldout.sh [STAGE1_CHECKPOINT] [WORK]
# Writes results/cnn/synthetic_labels/ (tables, snippets.csv, mask_auc.json). Run it alone on the machine (~1 min).
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
WORK=${2:-$HOME/.cache/frontend-eval/cnn-real}
CKPT=${1:-"$WORK/ckpt_synthetic_x4_(1500_steps)_then_mvs07+turn51_0"}
OUT=$ROOT/results/cnn/synthetic_labels
[ -e "$CKPT" ] || { echo "$CKPT: not found (python scripts/cnn/real.py --work $WORK trains it)" >&2; exit 2; }
[ -d "$WORK/test_street/sequences/street_s2" ] || frontend-eval synth --scene street --frames 60 --seed 2 "$WORK/test_street"
rm -rf "$WORK/run_synthetic_labels"
frontend-eval run --config "$ROOT/scripts/cnn/train_synthetic_labels.yaml" --data "$WORK/test_street" --methods frontend \
  --predictor "network:$CKPT" --out "$WORK/run_synthetic_labels" --quiet > /dev/null
mkdir -p "$OUT/network"
cp -r "$WORK/run_synthetic_labels"/{tables,snippets.csv,config.yaml,versions.json} "$OUT/network/"
python "$ROOT/scripts/cnn/mask_auc.py" "$CKPT" "$WORK/test_street" "$OUT/mask_auc.json" > /dev/null
python - "$OUT/network/snippets.csv" <<'PY' | tee "$OUT/paired.md"
import sys
import numpy as np
import pandas as pd
p = pd.read_csv(sys.argv[1]).pivot_table(index="start", columns="setting", values="zhou_ate")
print("| full minus | mean difference | standard error | snippets where full is lower |\n|---|---|---|---|")
for other in ("om_pu", "pu_dw", "om_dw", "none"):
    d = p["full"] - p[other]
    print(f"| {other} | {d.mean():+.5f} | {d.std(ddof=1) / np.sqrt(len(d)):.5f} | {(d < 0).sum()} of {len(d)} |")
PY
