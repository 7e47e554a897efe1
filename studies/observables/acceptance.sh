#!/bin/bash
# The calibration of the likelihood (README.md, "Acceptance"): COUNT same-strike virtual
# experiments of one configuration at one camera read noise, each reduced by
# `beadfit observe` (bootstrap sigmas, bias correction and correlations, the defaults)
# and fitted with the configuration's study: treating the observations as independent
# (`correlations = false`: fit_indep), with the correlations (fit_corr), and then
# reduced again with the noise calibrated on the model fitted there
# (`observe --at fit_corr`) and fitted again (fit_model). Scored by zscores.py in units
# of each fit's own sd.
#
# usage: studies/observables/acceptance.sh CONFIG FIRST_SEED COUNT READ_NOISE OUT
#   CONFIG: a setup of data/reference/synth_setups; its study is studies/CONFIG.toml or
#   studies/observables/CONFIG.toml. READ_NOISE: grey levels (the paper's camera: 2).
# Run from the repository root after `cargo build --release`. Two jobs at a time.
set -euo pipefail
config=$1 first=$2 count=$3 noise=$4 out=$5
bin=${BEADFIT:-$PWD/target/release/beadfit}
root=$PWD
study=$root/studies/$config.toml
[ -f "$study" ] || study=$root/studies/observables/$config.toml
mkdir -p "$out"
one() {
  d=$out/$config-n$noise-$1
  mkdir -p "$d"
  if [ ! -f "$d/truth.json" ]; then
    { cat "$root/data/reference/synth_chain.toml"; printf '[camera]\nread_noise = %s\n' "$noise"; } \
      > "$d.settings.toml"
    "$bin" synth "$root/data/reference/synth_setups/$config.toml" --out "$d" --seed "$1" \
      --settings "$d.settings.toml" > /dev/null 2>&1
  fi
  "$bin" observe "$d/traces.csv" --setup "$d/setup.toml" --settings "$d.settings.toml" \
    --out "$d/obs.csv" > /dev/null 2>&1
  for v in indep corr; do
    sed -e "s#^setup = .*#setup = \"setup.toml\"#" -e "s#^observations = .*#observations = \"obs.csv\"#" \
      -e "/^\[report\]/,\$d" "$study" > "$d/study_$v.toml"
    if [ $v = indep ]; then sed -i "/^observations = /a correlations = false" "$d/study_$v.toml"; fi
    "$bin" fit "$d/study_$v.toml" --out "$d/fit_$v" > "$d/fit_$v.log" 2>&1
  done
  "$bin" observe "$d/traces.csv" --setup "$d/setup.toml" --settings "$d.settings.toml" \
    --out "$d/obs_m.csv" --at "$d/fit_corr" > "$d/obs_m.log" 2>&1
  sed -e 's#^observations = .*#observations = "obs_m.csv"#' "$d/study_corr.toml" > "$d/study_model.toml"
  "$bin" fit "$d/study_model.toml" --out "$d/fit_model" > "$d/fit_model.log" 2>&1
}
export -f one; export out config bin root noise study
seq "$first" $((first + count - 1)) | xargs -P2 -I{} bash -c 'one {}'
python3 "$root/studies/observables/zscores.py" "$out" "$config-n$noise" indep corr model
