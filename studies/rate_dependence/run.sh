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
# repeated experiments the sampler can be shortened: STEPS and CHAINS replace the models'
# [sample] steps and chains, and LOO_REFIT sets loo_refit (0: PSIS-LOO only, high Pareto k reported). PASSES=2
# reduces the traces a second time with the noise calibrated on the best first-pass fit
# (`observe --at`) and fits and samples every model on those observations.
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
      ${CHAINS:+-e "s#^chains = .*#chains = $CHAINS#"} \
      "$here/models/$model.study.toml" > "$d/$model.toml"
    [ -z "${LOO_REFIT:-}" ] || echo "loo_refit = $LOO_REFIT" >> "$d/$model.toml"
  done
  # PASSES=2: first-pass fits (fit1_<model>, observations.csv), then every model's noise
  # calibration on the best of them (observe --at, observations2.csv; the best is the
  # largest chi-square p-value), so that every model is compared on the same second-pass
  # observations; fit_ and post_ then hold the second pass.
  if [ "${PASSES:-1}" = 2 ]; then
    best= bestp=-1
    for model in $models; do
      [ -f "$d/fit1_$model/fit.json" ] || "$bin" fit "$d/$model.toml" --out "$d/fit1_$model" \
        > "$d/fit1_$model.log" 2>&1 || echo "fit failed: $d $model (first pass)" >&2
      p=$(python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['chi_square_p_value'])" \
        "$d/fit1_$model/fit.json" 2>/dev/null || echo -1)
      if python3 -c "import sys; sys.exit(not float(sys.argv[1]) > float(sys.argv[2]))" "$p" "$bestp"; then
        best=$model bestp=$p
      fi
    done
    if [ ! -f "$d/observations2.csv" ]; then
      "$bin" observe "$d"/v*_interface_*.csv --setup "$d/setup.toml" \
        --out "$d/observations2.csv" --at "$d/fit1_$best" > "$d/observe2.log" 2>&1 \
        || echo "observe --at failed: $d $best" >&2
    fi
    echo "$best" > "$d/second_pass_on"
    for model in $models; do
      sed -i 's#^observations = "observations.csv"#observations = "observations2.csv"#' "$d/$model.toml"
    done
  fi
  for model in $models; do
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
export -f one; export out truth setup bin root here models duration STEPS CHAINS LOO_REFIT PASSES
seq "$first" $((first + count - 1)) | xargs -P"${JOBS:-2}" -I{} bash -c 'one {}'
python3 "$here/summary.py" "$out" "$truth"
