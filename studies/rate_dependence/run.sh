#!/bin/bash
# Is Hertz-Tsuji right for this bead? Virtual experiments of the PTFE chain struck at three
# speeds (0.8, 1.29, 1.8 m/s nominal), every third interface filmed at each, with each
# strike's speed measured to 0.01 m/s; the truth either Kuwabara-Kono's rate-dependent
# damping (TRUTH=kuwabara_kono) or Tsuji's (TRUTH=tsuji). Each is fitted with three models
# (README.md in this folder): Tsuji, Tsuji with E and alpha power laws of the speed
# (tsuji_speed), and Kuwabara-Kono; with SAMPLE=1 each fit is followed by the posterior
# (predictive checks and leave-one-recording-out PSIS-LOO) and `beadfit compare`.
#
# usage: studies/rate_dependence/run.sh TRUTH FIRST_SEED COUNT OUT
# Run from the repository root after `cargo build --release`. JOBS experiments at a time
# (default 2); MODELS picks the models (default "tsuji tsuji_speed kuwabara_kono").
set -euo pipefail
truth=$1 first=$2 count=$3 out=$4
bin=${BEADFIT:-$PWD/target/release/beadfit}
root=$PWD
here=$root/studies/rate_dependence
mkdir -p "$out"
case $truth in
  kuwabara_kono) setup=$root/data/reference/synth_setups/ptfe_chain_kuwabara_kono.toml ;;
  tsuji) setup=$root/data/reference/synth_setups/ptfe_chain.toml ;;
  *) echo "unknown truth $truth" >&2; exit 2 ;;
esac
one() {
  d=$out/$truth-$1
  if [ ! -f "$d/truth.json" ]; then
    rm -rf "$d"
    "$bin" synth "$setup" --protocol per-interface --velocity-sd 0.1 --trigger-force 5 \
      --speeds 0.8,1.29,1.8 --interfaces "$(seq -s, 1 3 46)" --speed-measurement-sd 0.01 \
      --seed "$1" --out "$d" > "$d.synth.log" 2>&1
  fi
  for model in $models; do
    sed -e "s#@MODELS@#$here/models#" "$here/models/$model.study.toml" > "$d/$model.toml"
    [ -f "$d/fit_$model/fit.json" ] || "$bin" fit "$d/$model.toml" --out "$d/fit_$model" \
      > "$d/fit_$model.log" 2>&1 || echo "fit failed: $d $model" >&2
    if [ "${SAMPLE:-0}" = 1 ] && [ ! -f "$d/post_$model/loo.csv" ]; then
      "$bin" sample "$d/$model.toml" --out "$d/post_$model" > "$d/post_$model.log" 2>&1 \
        || echo "sample failed: $d $model" >&2
    fi
  done
  if [ "${SAMPLE:-0}" = 1 ]; then
    "$bin" compare tsuji="$d/post_tsuji" tsuji_speed="$d/post_tsuji_speed" \
      kuwabara_kono="$d/post_kuwabara_kono" --out "$d/compare.csv" > "$d/compare.txt" 2>&1 \
      || echo "compare failed: $d" >&2
  fi
}
models=${MODELS:-tsuji tsuji_speed kuwabara_kono}
export -f one; export out truth setup bin root here models
seq "$first" $((first + count - 1)) | xargs -P"${JOBS:-2}" -I{} bash -c 'one {}'
python3 "$here/summary.py" "$out" "$truth"
