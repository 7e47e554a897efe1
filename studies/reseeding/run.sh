#!/bin/bash
# Reseeding the bootstrap: the same data observed and fitted with `[reduce] seed` 1 to 8,
# both passes (observe, fit, observe --at the first fit, fit). Nothing informative
# changes, so the fitted parameters and their sds should not move beyond the bootstrap's
# Monte Carlo error (README.md in this folder).
#
# usage: studies/reseeding/run.sh CASE OUT
#   CASE  ptfe_chain (the shipped same-strike PTFE record) or nylon_per_interface (the
#         shipped 29-recording nylon campaign in the paper's protocol)
#   OUT   folder for the runs
# STUDY (environment) replaces the nylon case's study, e.g. with a free trigger threshold;
# REPLICAS sets `[reduce] bootstrap` (default: observe's own, max(1000, 40 p)).
# Run from the repository root after `cargo build --release`. Two jobs at a time.
set -euo pipefail
case=$1 out=$2
bin=${BEADFIT:-$PWD/target/release/beadfit}
root=$PWD
data=$root/data/reference/$case
mkdir -p "$out"
case $case in
  ptfe_chain) study=$root/studies/ptfe_chain.toml ;;
  nylon_per_interface) study=${STUDY:-$root/studies/templates/paper_protocol.toml} ;;
  *) echo "unknown case $case" >&2; exit 2 ;;
esac
one() {
  s=$1 d=$out/seed$1
  if [ "$case" = ptfe_chain ]; then
    files=("$data/traces.csv"); extra=(--same-strike)
  else
    files=("$data"/interface_*.csv); extra=()
  fi
  mkdir -p "$d"
  printf '[reduce]\nseed = %s\n' "$s" > "$d/settings.toml"
  [ -z "${REPLICAS:-}" ] || printf 'bootstrap = %s\n' "$REPLICAS" >> "$d/settings.toml"
  sed -e "s#^setup = .*#setup = \"$data/setup.toml\"#" -e "s#^observations = .*#observations = \"obs.csv\"#" \
    -e "/^\[report\]/,\$d" "$study" > "$d/study.toml"
  "$bin" observe "${files[@]}" "${extra[@]}" --setup "$data/setup.toml" --settings "$d/settings.toml" \
    --out "$d/obs.csv" > "$d/observe1.log" 2>&1
  "$bin" fit "$d/study.toml" --out "$d/fit1" > "$d/fit1.log" 2>&1
  cp "$d/obs.csv" "$d/obs1.csv"
  "$bin" observe "${files[@]}" "${extra[@]}" --setup "$data/setup.toml" --settings "$d/settings.toml" \
    --out "$d/obs.csv" --at "$d/fit1" > "$d/observe2.log" 2>&1
  "$bin" fit "$d/study.toml" --out "$d/fit2" > "$d/fit2.log" 2>&1
}
export -f one; export out bin data study root case REPLICAS
seq 1 8 | xargs -P2 -I{} bash -c 'one {}'
python3 "$root/studies/reseeding/spread.py" "$out"
