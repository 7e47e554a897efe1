#!/bin/bash
# `beadfit reproduce` as a Slurm job array: one task per shard of the studies.
#
#   sbatch --array=0-3 studies/cluster/reproduce_array.sbatch [beadfit reproduce options]
#   beadfit merge reports --out reports     # once every task is done (or sbatch --wait)
#
# Task K of N runs the studies of index i % N == K (file-name order) into their own
# report and runs folders and writes reports/index_shard_K_of_N.json; `merge` then
# writes reports/index.md. Every study's outputs are those of the unsharded run (each
# is seeded on its own). Submit from the repository root (the studies' paths are
# relative to it); pass the same options (--studies, --reports, --runs, --quick) to
# every task. BEADFIT names the binary (default: beadfit on PATH).
#SBATCH --job-name=beadfit-reproduce
#SBATCH --cpus-per-task=2
#SBATCH --output=slurm-%A_%a.out
set -euo pipefail
: "${SLURM_ARRAY_TASK_ID:?run as a job array: sbatch --array=0-(N-1) $0}"
count=${SLURM_ARRAY_TASK_COUNT:-$((SLURM_ARRAY_TASK_MAX + 1))}
export RAYON_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}
exec "${BEADFIT:-beadfit}" reproduce --shard "$SLURM_ARRAY_TASK_ID/$count" "$@"
