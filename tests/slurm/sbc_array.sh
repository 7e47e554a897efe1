#!/usr/bin/env bash
# Sharded SBC on a real Slurm: a single-node cluster on this machine (Debian's slurm-wlm
# and munge, started here and stopped at the end), the shipped job-array script run with
# 3 tasks (sbatch --wait --array=0-2), the shards merged, and the merged sbc.json
# compared byte for byte with the unsharded run's. Prints every task's state.
# Needs root and Debian's package archive; where either is missing it says so and runs
# the 3 shards as separate processes instead (the same check without Slurm).
#
# usage: tests/slurm/sbc_array.sh [BEADFIT]   (from the repository root; default
# target/release/beadfit)
set -euo pipefail
root=$PWD
bin=$(realpath "${1:-target/release/beadfit}")
work=$(mktemp -d)
cd "$work"

# A 10-bead steel chain, its virtual experiment and a two-parameter study.
sed -e 's/beads = 47/beads = 10/' -e 's/duration = 2.0e-3/duration = 4.0e-4/' \
  -e 's/\[simulation\]/[simulation]\nrtol = 1e-8\natol = 1e-8/' \
  "$root/data/setups/steel_chain.toml" > setup.toml
"$bin" synth setup.toml --out data --seed 41 > /dev/null
cat > study.toml <<'TOML'
name = "sbc_slurm_check"
setup = "data/setup.toml"
observations = "data/observations.csv"
[[parameter]]
target = "material.chrome_steel.youngs_modulus"
bounds = [1.0e11, 4.0e11]
prior = { distribution = "lognormal", median = 2.0e11, sigma = 0.1 }
[[parameter]]
target = "damping.chrome_steel.chrome_steel.alpha"
bounds = [0.0, 0.05]
prior = { distribution = "uniform" }
[sample]
init = "fit"
chains = 2
walkers = 8
warmup = 50
steps = 60
seed = 3
TOML
opts=(--replications 9 --draws 19 --bins 4)
"$bin" sbc study.toml --out whole "${opts[@]}" > whole.log

pids=()
cleanup() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  rm -rf "$work"
}
trap cleanup EXIT

start_slurm() {
  [ "$(id -u)" = 0 ] || { echo "not root: cannot install and start Slurm"; return 1; }
  command -v apt-get > /dev/null || { echo "no apt-get: cannot install Slurm"; return 1; }
  if ! command -v slurmctld > /dev/null; then
    apt-get update -qq > apt.log 2>&1 && DEBIAN_FRONTEND=noninteractive \
      apt-get install -y -qq slurm-wlm munge >> apt.log 2>&1 \
      || { echo "apt-get could not install slurm-wlm and munge:"; tail -5 apt.log; return 1; }
  fi
  mkdir -p /run/munge /etc/slurm /tmp/slurmd /tmp/slurmctld
  chown munge:munge /run/munge 2>/dev/null || true
  [ -f /etc/munge/munge.key ] || { /usr/sbin/mungekey --create 2>/dev/null || create-munge-key -f; }
  pgrep -x munged > /dev/null || { /usr/sbin/munged --force && sleep 1 && pids+=($(pgrep -x munged)); }
  munge -n | unmunge | grep -q "STATUS: *Success" || { echo "munge does not authenticate"; return 1; }
  local h
  h=$(hostname)
  cat > /etc/slurm/slurm.conf <<CONF
ClusterName=local
SlurmctldHost=$h
NodeName=$h CPUs=$(nproc) RealMemory=4000 State=UNKNOWN
PartitionName=debug Nodes=$h Default=YES MaxTime=INFINITE State=UP
AuthType=auth/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SlurmUser=root
ReturnToService=2
JobAcctGatherType=jobacct_gather/none
SlurmctldPidFile=/tmp/slurmctld.pid
SlurmdPidFile=/tmp/slurmd.pid
SlurmdSpoolDir=/tmp/slurmd
StateSaveLocation=/tmp/slurmctld
SlurmctldLogFile=/tmp/slurmctld.log
SlurmdLogFile=/tmp/slurmd.log
CONF
  ! pgrep -x slurmctld > /dev/null && ! pgrep -x slurmd > /dev/null \
    || { echo "a Slurm is already running here; not starting another"; return 1; }
  /usr/sbin/slurmctld && pids+=($(pgrep -x slurmctld))
  /usr/sbin/slurmd && pids+=($(pgrep -x slurmd))
  for _ in $(seq 30); do
    sinfo -h -o %t 2>/dev/null | grep -q idle && return 0
    sleep 1
  done
  echo "the node did not come up idle:"; sinfo || true; tail -5 /tmp/slurmctld.log /tmp/slurmd.log || true
  return 1
}

if start_slurm > slurm_start.log 2>&1; then
  echo "single-node Slurm up: $(sinfo -h -o '%P %D %t %c')"
  BEADFIT=$bin sbatch --wait --array=0-2 --cpus-per-task=1 --output="$work/slurm-%A_%a.out" \
    "$root/studies/cluster/sbc_array.sbatch" study.toml shards "${opts[@]}" > sbatch.log
  cat sbatch.log
  job=$(grep -o '[0-9]\+' sbatch.log | head -1)
  echo "job array $job, task states:"
  scontrol show job "$job" | grep -o 'JobId=[0-9]* ArrayJobId=[0-9]* ArrayTaskId=[0-9]*\|JobState=[A-Z]*' | paste - - \
    | tee states.log
  [ "$(grep -c 'JobState=COMPLETED' states.log)" = 3 ] || { echo "not every task completed"; exit 1; }
  cat slurm-*.out
else
  echo "SLURM NOT AVAILABLE, running the 3 shards as processes instead: $(cat slurm_start.log)"
  for k in 0 1 2; do "$bin" sbc study.toml --out shards --shard "$k/3" "${opts[@]}"; done
fi
"$bin" merge shards --out merged > merge.log
cmp whole/sbc.json merged/sbc.json
cmp whole/sbc.txt merged/sbc.txt
echo "sharded SBC merged equals the unsharded run byte for byte ($(ls shards | wc -l) shards, 9 replications)"
