#!/bin/bash
# Re-reduces every shipped dataset's observations from its shipped traces with the
# commands its README gives (same-strike records: one pass with the synth settings; the
# per-interface campaigns of the shipped studies: a first pass, a fit of the study, and
# observe's second pass at that fit; the nylon and three-speed campaigns: a first pass).
# The traces themselves are not remade. Run from the repository root after
# `cargo build --release`; it takes a few minutes on 2 cores.
set -euo pipefail
bin=${BEADFIT:-$PWD/target/release/beadfit}
ref=data/reference
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
same() { # dataset settings
  "$bin" observe "$ref/$1/traces.csv" --same-strike --setup "$ref/$1/setup.toml" \
    --settings "$ref/$2" --out "$ref/$1/observations.csv"
}
same steel_chain synth_chain.toml
same ptfe_chain synth_chain.toml
same steel_ptfe_impurity synth_impurity.toml
"$bin" observe "$ref"/nylon_per_interface/interface_*.csv --setup "$ref/nylon_per_interface/setup.toml" \
  --out "$ref/nylon_per_interface/observations.csv"
"$bin" observe "$ref"/ptfe_three_speeds/v*_interface_*.csv --setup "$ref/ptfe_three_speeds/setup.toml" \
  --out "$ref/ptfe_three_speeds/observations.csv"
for d in steel_per_interface ptfe_per_interface steel_ptfe_impurity_per_interface; do
  "$bin" observe "$ref/$d"/interface_*.csv --setup "$ref/$d/setup.toml" --out "$ref/$d/observations.csv"
  "$bin" fit "studies/$d.toml" --out "$tmp/$d" > "$tmp/$d.log"
  "$bin" observe "$ref/$d"/interface_*.csv --setup "$ref/$d/setup.toml" \
    --out "$ref/$d/observations.csv" --at "$tmp/$d"
done
