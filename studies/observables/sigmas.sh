#!/bin/bash
# Honest sigmas: many same-strike virtual experiments of one reference configuration,
# each reduced by `beadfit observe` with and without the bootstrap's bias correction and
# fitted with the shipped study, scored in units of each fit's own sd (README.md).
#
# usage: studies/observables/sigmas.sh CONFIG FIRST_SEED COUNT OUT
# Run from the repository root after `cargo build --release`. Two jobs at a time.
set -euo pipefail
config=$1 first=$2 count=$3 out=$4
bin=${BEADFIT:-$PWD/target/release/beadfit}
root=$PWD
mkdir -p "$out"
one() {
  d=$out/$config-$1
  if [ ! -f "$d/truth.json" ]; then
    "$bin" synth "$root/data/reference/synth_setups/$config.toml" --out "$d" --seed "$1" \
      --settings "$root/data/reference/synth_chain.toml" > /dev/null 2>&1
  fi
  for v in plain bc; do
    cp "$root/data/reference/synth_chain.toml" "$d/set_$v.toml"
    if [ $v = plain ]; then printf 'bias_correction = false\n' >> "$d/set_$v.toml"; fi
    "$bin" observe "$d/traces.csv" --setup "$d/setup.toml" --settings "$d/set_$v.toml" \
      --out "$d/obs_$v.csv" > /dev/null 2>&1
    sed -e "s#^setup = .*#setup = \"setup.toml\"#" -e "s#^observations = .*#observations = \"obs_$v.csv\"#" \
      -e "/^\[report\]/,\$d" "$root/studies/$config.toml" > "$d/study_$v.toml"
    "$bin" fit "$d/study_$v.toml" --out "$d/fit_$v" > "$d/fit_$v.log" 2>&1
  done
}
export -f one; export out config bin root
seq "$first" $((first + count - 1)) | xargs -P2 -I{} bash -c 'one {}'
python3 "$root/studies/observables/zscores.py" "$out" "$config"
