#!/bin/bash
# Virtual experiments in the paper's protocol (one strike per interface), each reduced and
# fitted with a minimal per-recording study, then reduced again with the noise calibrated
# on that fit (`observe --at`) and fitted again (fit_model), so that the fitted E, alpha
# and every strike's speed can be compared with the truth (README.md in this folder).
#
# usage: studies/protocol/run.sh CONFIG FIRST_SEED COUNT OUT
#   CONFIG  steel_chain, ptfe_chain or nylon_chain (data/reference/synth_setups/CONFIG.toml)
#   OUT     folder for the datasets (reused: existing virtual experiments are kept)
# Run from the repository root after `cargo build --release`. Two jobs at a time.
set -euo pipefail
config=$1 first=$2 count=$3 out=$4
bin=${BEADFIT:-$PWD/target/release/beadfit}
root=$PWD
mkdir -p "$out"
case $config in
  steel_chain) sd=0.102; material=chrome_steel; e0=2.0e11; lo=5.0e10; hi=8.0e11 ;;
  ptfe_chain)  sd=0.110; material=ptfe; e0=1.0e9; lo=1.0e8; hi=1.0e10 ;;
  nylon_chain) sd=0.07;  material=nylon; e0=2.0e9; lo=5.0e8; hi=2.0e10 ;;
  *) echo "unknown configuration $config" >&2; exit 2 ;;
esac
one() {
  d=$out/$config-$1
  if [ ! -f "$d/truth.json" ]; then
    rm -rf "$d"
    "$bin" synth "$root/data/reference/synth_setups/$config.toml" --protocol per-interface \
      --velocity-sd "$sd" --trigger-force 5 --seed "$1" --out "$d" > "$d.synth.log" 2>&1
  fi
  v=$(sed -n 's/^velocity = //p' "$d/setup.toml" | head -1)
  cat > "$d/study.toml" <<TOML
name = "protocol_$config"
setup = "setup.toml"
observations = "observations.csv"
[[parameter]]
target = "material.$material.youngs_modulus"
bounds = [$lo, $hi]
prior = { distribution = "lognormal", median = $e0, sigma = 1.0 }
[[parameter]]
target = "damping.$material.$material.alpha"
bounds = [0.0, 1.0]
prior = { distribution = "uniform" }
[recordings]
mode = "per_recording"
velocity = { distribution = "normal", mean = $v, sd = $sd }
trigger_force = 5.0
TOML
  "$bin" fit "$d/study.toml" --out "$d/fit" > "$d/fit.log" 2>&1 || { echo "fit failed: $d" >&2; return; }
  # Second pass: the noise calibrated on the fitted model (observe --at), fitted again.
  "$bin" observe "$d"/interface_*.csv --setup "$d/setup.toml" --out "$d/obs_model.csv" \
    --at "$d/fit" > "$d/obs_model.log" 2>&1 || { echo "observe --at failed: $d" >&2; return; }
  sed -e 's#^observations = .*#observations = "obs_model.csv"#' "$d/study.toml" > "$d/study_model.toml"
  "$bin" fit "$d/study_model.toml" --out "$d/fit_model" > "$d/fit_model.log" 2>&1 || echo "fit failed: $d (model)" >&2
}
export -f one; export out config sd material e0 lo hi bin root
seq "$first" $((first + count - 1)) | xargs -P2 -I{} bash -c 'one {}'
python3 "$root/studies/protocol/coverage.py" "$out" "$config"
python3 "$root/studies/protocol/coverage.py" "$out" "$config" fit_model
