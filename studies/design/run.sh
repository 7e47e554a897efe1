#!/bin/bash
# Virtual experiments of a designed plan: each made with `beadfit synth --plan`, reduced
# and fitted with a minimal per-recording study, reduced again with the noise calibrated
# on that fit (`observe --at`) and fitted again, so that the scatter of the fitted
# parameters about the truth can be set against the design's prediction (check.py;
# README.md in this folder).
#
# usage: studies/design/run.sh DESIGN_OUT FIRST_SEED COUNT OUT
#   DESIGN_OUT  a `beadfit design` output folder (its plan.csv and design.json)
#   OUT         folder for the datasets (reused: existing virtual experiments are kept)
# Run from the repository root after `cargo build --release`. Two jobs at a time.
set -euo pipefail
design=$(cd "$1" && pwd) first=$2 count=$3 out=$4
bin=${BEADFIT:-$PWD/target/release/beadfit}
mkdir -p "$out"
out=$(cd "$out" && pwd)
# The design's setup, parameters and strikes, from its design.json.
eval "$(python3 - "$design/design.json" <<'PY'
import json, os, sys
d = json.load(open(sys.argv[1]))
s = d["spec"]
print(f'scatter={s["strikes"]["scatter"]}')
print(f'trigger={s["strikes"]["trigger_force"]}')
PY
)"
setup=$(python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['setup'])" "$design/design.json")
one() {
  d=$out/exp-$1
  if [ ! -f "$d/truth.json" ]; then
    rm -rf "$d"
    "$bin" synth "$setup" --protocol per-interface --plan "$design/plan.csv" \
      --velocity-sd "$scatter" --trigger-force "$trigger" --seed "$1" --out "$d" > "$d.synth.log" 2>&1
  fi
  # Each strike's speed known as the design assumes: its ramp's nominal, sd = scatter
  # (the recordings observe kept: one without a usable pulse is left out).
  python3 - "$design/plan.csv" "$scatter" "$d/observations.csv" > "$d/strikes.csv" <<'PY'
import csv, sys
kept = {r["recording"] for r in csv.DictReader(open(sys.argv[3]))}
print("recording,velocity,sd")
for r in csv.DictReader(open(sys.argv[1])):
    if r["recording"] in kept:
        print(f'{r["recording"]},{r["speed"]},{sys.argv[2]}')
PY
  python3 - "$design/design.json" "$trigger" > "$d/study.toml" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))
print('name = "designed_plan"\nsetup = "setup.toml"\nobservations = "observations.csv"')
def spec(p):
    return "{ " + ", ".join(f'{k} = {json.dumps(v)}' for k, v in p.items()) + " }"
for p in d["spec"]["parameter"]:
    print("[[parameter]]")
    print(f'target = "{p["target"]}"')
    if "bounds" in p:
        print(f'bounds = {json.dumps(p["bounds"])}')
    print(f'prior = {spec(p["prior"])}')
print('[recordings]\nmode = "per_recording"')
print('velocity = { distribution = "normal", mean = 1.3, sd = 10.0 }')
print(f'trigger_force = {sys.argv[2]}\nmeasured = "strikes.csv"')
PY
  "$bin" fit "$d/study.toml" --out "$d/fit" > "$d/fit.log" 2>&1 || { echo "fit failed: $d" >&2; return; }
  "$bin" observe "$d"/v*_interface_*.csv --setup "$d/setup.toml" --out "$d/obs_model.csv" \
    --at "$d/fit" > "$d/obs_model.log" 2>&1 || { echo "observe --at failed: $d" >&2; return; }
  sed -e 's#^observations = .*#observations = "obs_model.csv"#' "$d/study.toml" > "$d/study_model.toml"
  "$bin" fit "$d/study_model.toml" --out "$d/fit_model" > "$d/fit_model.log" 2>&1 || echo "fit failed: $d (model)" >&2
}
export -f one; export out design setup scatter trigger bin
seq "$first" $((first + count - 1)) | xargs -P2 -I{} bash -c 'one {}'
python3 "$(dirname "$0")/check.py" "$design" "$out"
