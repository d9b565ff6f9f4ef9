#!/usr/bin/env bash
# The package as a user gets it: a wheel built from this checkout, installed (not editable) into a fresh virtual
# environment, used from a folder outside the repository. Catches what an editable install hides: files that the
# wheel does not ship (presets, kernels' C source), modules outside our namespace (nothing named `cli` may land in
# site-packages), and a default that silently differs (a ScanNet folder must get the ScanNet protocol).
# Then the README quickstart's main job, `frontend-eval run`, from that install.
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
export FRONTEND_EVAL_CACHE="$work/cache" MPLBACKEND=Agg
step() { echo "[wheel smoke $(date +%H:%M:%S)] $*"; }

step "building the wheel"
# from a copy of the checkout's files (tracked, and untracked but not ignored): setuptools' build/ scratch folder
# then never holds stale modules, and the repository is left untouched
src="$repo"
if git -C "$repo" rev-parse --is-inside-work-tree > /dev/null 2>&1; then
    src="$work/src"
    mkdir -p "$src"
    git -C "$repo" ls-files -z --cached --others --exclude-standard \
        | tar -C "$repo" --null --ignore-failed-read -T - -cf - 2> /dev/null | tar -C "$src" -xf -
fi
python3 -m pip wheel --quiet --no-deps --wheel-dir "$work/dist" "$src"
step "installing it into a fresh virtual environment"
python3 -m venv "$work/venv"
py="$work/venv/bin/python"
fe="$work/venv/bin/frontend-eval"
"$py" -m pip install --quiet torch==2.13.0
"$py" -m pip install --quiet "$work"/dist/frontend_eval-*.whl
cd "$work"

step "what the wheel installed"
"$py" - <<'EOF'
import importlib.metadata as md
import importlib.util
import pathlib
import sys
import sysconfig

site = pathlib.Path(sysconfig.get_paths()["purelib"])
dist = md.distribution("frontend-eval")
top = {pathlib.Path(f).parts[0] for f in dist.files if not str(f).startswith(("frontend_eval-", "../"))}
assert top == {"frontend_eval"}, f"the wheel installs top-level names besides frontend_eval: {sorted(top)}"
assert not (site / "cli").exists() and importlib.util.find_spec("cli") is None, "a top-level 'cli' is importable"
import frontend_eval
import frontend_eval.cli.main

root = pathlib.Path(frontend_eval.__file__).parent
assert str(root).startswith(str(site)), f"frontend_eval imported from {root}, not the fresh environment"
assert all((root / "native" / f).is_file() for f in ("kernels.c", "kernels.h")) and (root / "data" / "eigen_test_files.txt").is_file()
assert dist.metadata["License-Expression"] == "GPL-3.0-or-later", dist.metadata["License-Expression"]
assert any("LICENSE" in str(f) for f in dist.files), "the licence text is not in the wheel"
from frontend_eval.config import default_config_for, load_config, preset

assert load_config("kitti") == preset("kitti") and load_config("scannet").evaluation.snippet_length == 30
assert default_config_for("scannet").evaluation.snippet_length == 30
assert default_config_for("tum").dataset.width == 320 and default_config_for("kitti_odometry").dataset.width == 416
print("ok: only frontend_eval installed, the presets and kernel sources inside it, licence GPL-3.0-or-later")
EOF

check_protocol() {  # RUN expected-protocol expected-length
    "$py" - "$@" <<'EOF'
import json, sys
import pandas as pd
run, proto, length = sys.argv[1], sys.argv[2], int(sys.argv[3])
df = pd.read_csv(f"{run}/snippets.csv")
assert set(df.protocol) == {proto} and set(df.snippet_length) == {length}, (run, set(df.protocol), set(df.snippet_length))
doc = json.load(open(f"{run}/manifest.json"))
assert doc["status"] == "complete", (run, doc["status"])
print(f"ok: {run}: {len(df)} rows, protocol {proto}, {length}-frame snippets, run complete")
EOF
}

step "info, synth, run with the presets"
"$fe" --version
"$fe" synth --scene room --frames 31 --seed 1 room
"$fe" info room
"$fe" synth --scene street --frames 7 --seed 1 street
"$fe" info street --json > /dev/null
"$fe" run --data room --config scannet --settings full --methods frontend --quiet --out run_scannet > run_scannet.txt
check_protocol run_scannet scannet_snippets 30
"$fe" run --data room --settings full --methods frontend --quiet --out run_room_default > run_room_default.txt  # preset by kind
check_protocol run_room_default scannet_snippets 30
"$fe" run --data street --config kitti --settings full --quiet --out run_kitti > run_kitti.txt
check_protocol run_kitti kitti_snippets 5
"$fe" track --data street --config synthetic --setting full --predictor simulated --frames 3 --out track > /dev/null
test -s track/poses.txt

step "the README quickstart's main job: frontend-eval run"
"$fe" run --quiet > quickstart.txt
for t in "Table I:" "Table II:" "Table III:" "Table IV:"; do
    grep -q "$t" quickstart.txt || { echo "quickstart output lacks $t"; exit 1; }
done
"$py" -c "import json; d = json.load(open('runs/embedded/manifest.json')); assert d['status'] == 'complete', d; \
print('ok: runs/embedded complete,', d['units_done'], 'units')"
step "passed"
