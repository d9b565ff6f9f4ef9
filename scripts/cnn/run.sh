#!/usr/bin/env bash
# Issue 5's experiments: train the depth + outlier-mask network self-supervised, then run the front-end with it.
#   1. synthetic: train on two streets (seeds 11, 12), evaluate the five settings on street seed 2 (Table I style);
#   1b. synthetic, pretrained as the paper does: depth first on two streets with nothing moving (seeds 21, 22,
#      synth --no-traffic), then --init from it on the streets with traffic (11, 12); evaluate as in 1;
#   2. KITTI: train on the 51 real frames of ../shared/data/kitti_odometry_sample (no ground truth used), then run
#      the front-end on them with the learned predictor, orb_short side by side.
# The outputs are under results/cnn, the training configs beside this script.
# Usage: bash scripts/cnn/run.sh   (from anywhere; CPU; WORK holds the bulky files)
#        SECTIONS="pretrained" bash scripts/cnn/run.sh   runs only the named sections (synthetic pretrained kitti)
set -euo pipefail
cd "$(dirname "$0")/../.."
HERE=results/cnn
SCRIPTS=scripts/cnn
WORK=${WORK:-$HOME/.cache/frontend-eval/cnn-experiments}
SHARED=${SHARED:-../shared/data/kitti_odometry_sample}
SECTIONS=${SECTIONS:-"synthetic pretrained kitti"}
mkdir -p "$WORK"
on() { [[ " $SECTIONS " == *" $1 "* ]]; }

keep() {  # copy what a training run measured into results/
  mkdir -p "$2"
  cp "$1/losses.csv" "$2/"
  cp "$(ls "$1"/samples/*.png | tail -1)" "$2/sample_last_epoch.png"
  cp "$(ls "$1"/samples/*.png | head -1)" "$2/sample_first_epoch.png"
}

# -- 1. synthetic streets ---------------------------------------------------------------------------------------
for seed in 11 12; do
  [ -d "$WORK/train_street/sequences/street_s$seed" ] || frontend-eval synth --scene street --frames 100 --seed $seed "$WORK/train_street"
done
[ -d "$WORK/test_street/sequences/street_s2" ] || frontend-eval synth --scene street --frames 60 --seed 2 "$WORK/test_street"
if on synthetic; then
/usr/bin/time -v frontend-eval train --config $SCRIPTS/train_synthetic.yaml --data "$WORK/train_street" \
  --out "$WORK/ckpt_synthetic" --quiet --resume 2> "$WORK/train_synthetic.log" || { tail "$WORK/train_synthetic.log"; exit 1; }
grep -E "^epoch|Maximum resident|Elapsed" "$WORK/train_synthetic.log" > $HERE/synthetic/train_log.txt || true
keep "$WORK/ckpt_synthetic" $HERE/synthetic
python $SCRIPTS/mask_auc.py "$WORK/ckpt_synthetic" "$WORK/test_street" $HERE/synthetic/mask_auc.json
rm -rf "$WORK/run_synthetic"
frontend-eval run --config $SCRIPTS/train_synthetic.yaml --data "$WORK/test_street" --methods frontend \
  --predictor "network:$WORK/ckpt_synthetic" --out "$WORK/run_synthetic" --quiet
mkdir -p $HERE/synthetic/network && cp -r "$WORK/run_synthetic"/{tables,snippets.csv,config.yaml,versions.json} $HERE/synthetic/network/
rm -rf "$WORK/run_synthetic_simulated"
frontend-eval run --config $SCRIPTS/train_synthetic.yaml --data "$WORK/test_street" --methods frontend \
  --predictor simulated --out "$WORK/run_synthetic_simulated" --quiet
mkdir -p $HERE/synthetic/simulated && cp -r "$WORK/run_synthetic_simulated"/{tables,snippets.csv} $HERE/synthetic/simulated/
fi

# -- 1b. synthetic streets, depth pretrained where nothing moves ------------------------------------------------
if on pretrained; then
for seed in 21 22; do
  [ -d "$WORK/static_street/sequences/street_s$seed" ] || frontend-eval synth --scene street --no-traffic --frames 100 --seed $seed "$WORK/static_street"
done
CFG=$SCRIPTS/train_synthetic_pretrained.yaml
/usr/bin/time -v frontend-eval train --config $CFG --data "$WORK/static_street" --out "$WORK/ckpt_static" --quiet \
  --resume 2> "$WORK/train_static.log" || { tail "$WORK/train_static.log"; exit 1; }
/usr/bin/time -v frontend-eval train --config $CFG --data "$WORK/train_street" --init "$WORK/ckpt_static" \
  --out "$WORK/ckpt_pretrained" --quiet --resume 2> "$WORK/train_pretrained.log" || { tail "$WORK/train_pretrained.log"; exit 1; }
mkdir -p $HERE/synthetic_pretrained
cat "$WORK/train_static.log" "$WORK/train_pretrained.log" | grep -E "^epoch|^initialised|Maximum resident|Elapsed" \
  > $HERE/synthetic_pretrained/train_log.txt || true
keep "$WORK/ckpt_static" $HERE/synthetic_pretrained/pretraining
keep "$WORK/ckpt_pretrained" $HERE/synthetic_pretrained
python $SCRIPTS/mask_auc.py "$WORK/ckpt_pretrained" "$WORK/test_street" $HERE/synthetic_pretrained/mask_auc.json
rm -rf "$WORK/run_pretrained"
frontend-eval run --config $CFG --data "$WORK/test_street" --methods frontend \
  --predictor "network:$WORK/ckpt_pretrained" --out "$WORK/run_pretrained" --quiet
mkdir -p $HERE/synthetic_pretrained/network
cp -r "$WORK/run_pretrained"/{tables,snippets.csv,config.yaml,versions.json} $HERE/synthetic_pretrained/network/
fi

# -- 2. the 51 real KITTI frames ----------------------------------------------------------------------------------
if ! on kitti; then
  :
elif [ -d "$SHARED" ]; then
  /usr/bin/time -v frontend-eval train --config $SCRIPTS/train_kitti.yaml --data "$SHARED" --out "$WORK/ckpt_kitti" \
    --quiet --resume 2> "$WORK/train_kitti.log" || { tail "$WORK/train_kitti.log"; exit 1; }
  grep -E "^epoch|Maximum resident|Elapsed" "$WORK/train_kitti.log" > $HERE/kitti/train_log.txt || true
  keep "$WORK/ckpt_kitti" $HERE/kitti
  rm -rf "$WORK/run_kitti"
  frontend-eval run --config $SCRIPTS/train_kitti.yaml --data "$SHARED" --methods frontend,orb_short \
    --predictor "network:$WORK/ckpt_kitti" --out "$WORK/run_kitti" --quiet
  mkdir -p $HERE/kitti/network && cp -r "$WORK/run_kitti"/{tables,snippets.csv,config.yaml,versions.json} $HERE/kitti/network/
  rm -rf "$WORK/run_kitti_files"
  frontend-eval run --config $SCRIPTS/train_kitti.yaml --data "$SHARED" --methods frontend \
    --predictor "files:$SHARED/predictions/mvs_gt_poses" --out "$WORK/run_kitti_files" --quiet
  mkdir -p $HERE/kitti/files_prior && cp -r "$WORK/run_kitti_files"/{tables,snippets.csv} $HERE/kitti/files_prior/
else
  echo "skipping the KITTI experiment: $SHARED is not there" >&2
fi
python $SCRIPTS/summarise.py
