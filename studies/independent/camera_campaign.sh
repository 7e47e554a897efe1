#!/bin/bash
# Virtual campaigns in the paper's protocol filmed by the independent camera
# (campaign.py + render_frames.py), run through beadfit as a lab runs its own files:
# measure each recording's frames, observe, fit, observe --at the fit, fit. The lab's
# trigger threshold is entered as the lab knows it: its number with a 10 % sd.
#
# usage: studies/independent/camera_campaign.sh MATERIAL FIRST COUNT OUT [campaign.py flags]
#   MATERIAL  brass or nylon (campaign.py's presets)
# Prints the coverage of E and alpha and of every strike's speed (camera_coverage.py).
# Run from the repository root after `cargo build --release`. One campaign at a time
# (campaign.py and the fits use both cores).
set -euo pipefail
material=$1 first=$2 count=$3 out=$4
shift 4
bin=${BEADFIT:-$PWD/target/release/beadfit}
root=$PWD
mkdir -p "$out"
for seed in $(seq "$first" $((first + count - 1))); do
  d=$out/$material-$seed
  [ -f "$d/campaign/campaign.json" ] || python3 "$root/studies/independent/campaign.py" \
    --material "$material" --seed "$seed" --out "$d/campaign" --overwrite "$@" > "$d.campaign.log" 2>&1
  python3 "$root/studies/independent/camera_study.py" "$d/campaign/campaign.json" "$d"
  traces=()
  for rec in "$d"/campaign/rec_*_interface_*/; do
    name=$(basename "$rec")
    n=$((10#${name##*_}))
    [ -f "$d/$name.csv" ] || "$bin" measure "$rec" --interface "$n" --out "$d/$name.csv" > "$d/$name.measure.log" 2>&1
    traces+=("$d/$name.csv")
  done
  "$bin" observe "${traces[@]}" --setup "$d/setup.toml" --out "$d/obs.csv" > "$d/observe1.log" 2>&1
  "$bin" fit "$d/study.toml" --out "$d/fit1" > "$d/fit1.log" 2>&1
  "$bin" observe "${traces[@]}" --setup "$d/setup.toml" --out "$d/obs.csv" --at "$d/fit1" > "$d/observe2.log" 2>&1
  "$bin" fit "$d/study.toml" --out "$d/fit2" > "$d/fit2.log" 2>&1
done
python3 "$root/studies/independent/camera_coverage.py" "$out"
