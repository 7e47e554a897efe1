#!/bin/bash
# Is Hertz-Tsuji right for this bead? Virtual experiments of the PTFE chain struck at three
# speeds (0.8, 1.29, 1.8 m/s nominal), every third interface filmed at each, with each
# strike's speed measured to 0.01 m/s; the truth Kuwabara-Kono's rate-dependent damping
# (TRUTH=kuwabara_kono), a standard-linear-solid contact (TRUTH=sls) or Tsuji's
# (TRUTH=tsuji). Each is fitted with the models (README.md in this folder): Tsuji, Tsuji
# with E and alpha power laws of the speed (tsuji_speed), Kuwabara-Kono and the standard
# linear solid (sls); with SAMPLE=1 each fit is followed by the posterior
# (predictive checks and leave-one-recording-out PSIS-LOO) and `beadfit compare`.
#
# usage: studies/rate_dependence/run.sh TRUTH FIRST_SEED COUNT OUT
# Run from the repository root after `cargo build --release`. JOBS experiments at a time
# (default 2); MODELS picks the models (default "tsuji tsuji_speed kuwabara_kono sls"). For
# repeated experiments the sampler can be shortened: STEPS replaces the models' [sample]
# steps and LOO_REFIT sets loo_refit (0: PSIS-LOO only, high Pareto k reported).
set -euo pipefail
truth=$1 first=$2 count=$3 out=$4
bin=${BEADFIT:-$PWD/target/release/beadfit}
root=$PWD
here=$root/studies/rate_dependence
mkdir -p "$out"
# The sls truth's slower wave is recorded for 12 ms; every model then simulates as long.
duration=
case $truth in
  kuwabara_kono) setup=$root/data/reference/synth_setups/ptfe_chain_kuwabara_kono.toml ;;
  tsuji) setup=$root/data/reference/synth_setups/ptfe_chain.toml ;;
  sls) setup=$root/data/reference/synth_setups/ptfe_chain_sls.toml; duration=0.012 ;;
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
    models_dir=$here/models
    if [ -n "$duration" ]; then
      models_dir=$d/models
      mkdir -p "$models_dir"
      sed -e "s#^duration = .*#duration = $duration#" "$here/models/${model}_setup.toml" \
        > "$models_dir/${model}_setup.toml"
    fi
    sed -e "s#@MODELS@#$models_dir#" ${STEPS:+-e "s#^steps = .*#steps = $STEPS#"} \
      "$here/models/$model.study.toml" > "$d/$model.toml"
    [ -z "${LOO_REFIT:-}" ] || echo "loo_refit = $LOO_REFIT" >> "$d/$model.toml"
    [ -f "$d/fit_$model/fit.json" ] || "$bin" fit "$d/$model.toml" --out "$d/fit_$model" \
      > "$d/fit_$model.log" 2>&1 || echo "fit failed: $d $model" >&2
    if [ "${SAMPLE:-0}" = 1 ] && [ ! -f "$d/post_$model/loo.csv" ]; then
      "$bin" sample "$d/$model.toml" --out "$d/post_$model" > "$d/post_$model.log" 2>&1 \
        || echo "sample failed: $d $model" >&2
    fi
  done
  if [ "${SAMPLE:-0}" = 1 ]; then
    set -- ; for model in $models; do set -- "$@" "$model=$d/post_$model"; done
    "$bin" compare "$@" --out "$d/compare.csv" > "$d/compare.txt" 2>&1 \
      || echo "compare failed: $d" >&2
  fi
}
models=${MODELS:-tsuji tsuji_speed kuwabara_kono sls}
export -f one; export out truth setup bin root here models duration STEPS LOO_REFIT
seq "$first" $((first + count - 1)) | xargs -P"${JOBS:-2}" -I{} bash -c 'one {}'
python3 "$here/summary.py" "$out" "$truth"
