#!/bin/bash
# Calibration study of the observables: many independent virtual experiments of one
# reference configuration, each reduced and fitted exactly as the shipped study does,
# so the fitted parameters can be compared with the truth (README.md in this folder).
#
# usage: studies/observables/run.sh CONFIG FIRST_SEED COUNT HALF_WIDTH OUT
#   CONFIG      ptfe_chain or steel_chain
#   HALF_WIDTH  [observables] crossing_fit_half_width of the reduction and the fit
#   OUT         folder for the datasets (reused: existing virtual experiments are kept)
# Run from the repository root after `cargo build --release`. Two jobs at a time.
set -euo pipefail
config=$1 first=$2 count=$3 h=$4 out=$5
bin=${BEADFIT:-$PWD/target/release/beadfit}
root=$PWD
mkdir -p "$out"
one() {
  d=$out/$config-$1
  if [ ! -f "$d/truth.json" ]; then
    "$bin" synth "$root/data/reference/synth_setups/$config.toml" --out "$d" --seed "$1" \
      --settings "$root/data/reference/synth_chain.toml" > "$d.synth.log" 2>&1
  fi
  # The nominal setup with the crossing half-width under study, for reduction and fit.
  sed -e "/^crossing_fit_half_width/d" -e "s/^\[observables\]/[observables]\ncrossing_fit_half_width = $h/" \
    "$d/setup.toml" > "$d/setup_h$h.toml"
  "$bin" observe "$d/traces.csv" --setup "$d/setup_h$h.toml" \
    --settings "$root/data/reference/synth_chain.toml" --out "$d/obs_h$h.csv" > /dev/null
  sed -e "s#^setup = .*#setup = \"setup_h$h.toml\"#" -e "s#^observations = .*#observations = \"obs_h$h.csv\"#" \
    -e "/^\[report\]/,\$d" "$root/studies/$config.toml" > "$d/study_h$h.toml"
  "$bin" fit "$d/study_h$h.toml" --out "$d/fit_h$h" > "$d/fit_h$h.log" 2>&1
}
export -f one; export out config h bin root
seq "$first" $((first + count - 1)) | xargs -P2 -I{} bash -c 'one {}'
python3 "$root/studies/observables/bias.py" "$out" "$config" "$h"
