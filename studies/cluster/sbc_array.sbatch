#!/bin/bash
# A sharded simulation-based calibration as a Slurm job array: one task per shard.
#
#   sbatch --array=0-9 studies/cluster/sbc_array.sbatch STUDY.toml OUT [beadfit sbc options]
#   beadfit merge OUT --out OUT/merged     # once every task is done (or sbatch --wait)
#
# Task K of N runs `beadfit sbc STUDY --shard K/N --out OUT` (replications r with
# r % N == K) and writes OUT/sbc_shard_K_of_N.json atomically; every replication has its
# own random stream, so the merged sbc.json is the unsharded run's, bit for bit, whatever
# the number of tasks. Pass the same options (--replications, --seed, --draws, --bins) to
# every task: `merge` refuses shards of different runs. The array must be 0-based and
# contiguous (0-(N-1)). BEADFIT names the binary (default: beadfit on PATH); each task
# uses the CPUs Slurm gives it (RAYON_NUM_THREADS; results do not depend on it).
#SBATCH --job-name=beadfit-sbc
#SBATCH --cpus-per-task=1
#SBATCH --output=slurm-%A_%a.out
set -euo pipefail
: "${SLURM_ARRAY_TASK_ID:?run as a job array: sbatch --array=0-(N-1) $0 STUDY OUT}"
count=${SLURM_ARRAY_TASK_COUNT:-$((SLURM_ARRAY_TASK_MAX + 1))}
[ $# -ge 2 ] || { echo "usage: sbatch --array=0-(N-1) $0 STUDY.toml OUT [beadfit sbc options]" >&2; exit 2; }
study=$1 out=$2
shift 2
export RAYON_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}
exec "${BEADFIT:-beadfit}" sbc "$study" --out "$out" --shard "$SLURM_ARRAY_TASK_ID/$count" "$@"
