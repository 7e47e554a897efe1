#!/bin/bash
# Repeated virtual experiments of a study script as a Slurm job array: task K runs the
# experiments (seeds) FIRST + K*PER_TASK .. FIRST + (K+1)*PER_TASK - 1.
#
#   sbatch --array=0-9 studies/cluster/experiments_array.sbatch \
#       studies/rate_dependence/run.sh kuwabara_kono 7101 2 OUT
#
# The scripts of studies/observables (run.sh, acceptance.sh) and
# studies/rate_dependence/run.sh take (CONFIG, FIRST_SEED, COUNT, ...): here COUNT is
# the experiments per task. Every experiment is seeded on its own and writes its own
# folder under OUT, so the tasks' results are the unsharded run's; each script's scorer
# (summary.py, zscores.py) reads every folder of OUT once the array is done (the last
# task's own summary may have run before the others finished: run it again then). Submit
# from the repository root after `cargo build --release`.
#SBATCH --job-name=beadfit-experiments
#SBATCH --cpus-per-task=2
#SBATCH --output=slurm-%A_%a.out
set -euo pipefail
: "${SLURM_ARRAY_TASK_ID:?run as a job array: sbatch --array=0-(N-1) $0 SCRIPT CONFIG FIRST PER_TASK ...}"
[ $# -ge 4 ] || { echo "usage: sbatch --array=0-(N-1) $0 SCRIPT CONFIG FIRST_SEED PER_TASK [more arguments]" >&2; exit 2; }
script=$1 config=$2 first=$3 per_task=$4
shift 4
export JOBS=${JOBS:-${SLURM_CPUS_PER_TASK:-1}}
exec "$script" "$config" $((first + SLURM_ARRAY_TASK_ID * per_task)) "$per_task" "$@"
