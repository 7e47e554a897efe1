#!/bin/bash
# Coverage on traces beadfit did not make: PTFE same-strike records from the independent
# chain model (chain_traces.py), white displacement noise of NOISE m, RECORD s long,
# COUNT fresh noise seeds from FIRST; each observed and fitted in two passes (observe,
# fit, observe --at, fit) with the PTFE study's parameters and priors. Prints the
# coverage table of coverage.py.
#
# usage: studies/independent/noise_coverage.sh FIRST COUNT NOISE RECORD OUT
# Run from the repository root after `cargo build --release`. Two jobs at a time.
set -euo pipefail
first=$1 count=$2 noise=$3 record=$4 out=$5
bin=${BEADFIT:-$PWD/target/release/beadfit}
root=$PWD
mkdir -p "$out"
one() {
  d=$out/seed$1
  mkdir -p "$d"
  setup=$root/data/reference/ptfe_chain/setup.toml
  [ -f "$d/traces.csv" ] || python3 "$root/studies/independent/chain_traces.py" --material ptfe \
    --density 2151 --record "$record" --noise "$noise" --seed "$1" --out "$d/traces.csv" > /dev/null
  sed -e "s#^setup = .*#setup = \"$setup\"#" -e "s#^observations = .*#observations = \"obs.csv\"#" \
    -e "/^\[report\]/,\$d" "$root/studies/ptfe_chain.toml" > "$d/study.toml"
  "$bin" observe "$d/traces.csv" --same-strike --setup "$setup" --out "$d/obs.csv" > "$d/observe1.log" 2>&1
  "$bin" fit "$d/study.toml" --out "$d/fit1" > "$d/fit1.log" 2>&1
  "$bin" observe "$d/traces.csv" --same-strike --setup "$setup" --out "$d/obs.csv" --at "$d/fit1" \
    > "$d/observe2.log" 2>&1
  "$bin" fit "$d/study.toml" --out "$d/fit2" > "$d/fit2.log" 2>&1
}
export -f one; export out bin root noise record
seq "$first" $((first + count - 1)) | xargs -P2 -I{} bash -c 'one {}'
python3 "$root/studies/independent/coverage.py" "$out" material.ptfe.youngs_modulus=856.4e6 \
  damping.ptfe.ptfe.alpha=0.30 striker.velocity=1.29
