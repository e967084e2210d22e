#!/usr/bin/env bash
# One shard of an ablation table per Slurm array task; the shards together run every
# (cell, seed) exactly once, and a rerun skips finished runs. `ablate slurm TABLE` prints a
# script sized for the table (array size and time from the cost model); this is the generic
# one. Submit from the repository root, every option after the preset passed to ablate:
#   cargo build --release --bins
#   target/release/ablate stitching --preset paper --collect-only --data /scratch/data   # once
#   sbatch --array=1-16 scripts/slurm-ablate.sh stitching paper --data /scratch/data \
#     --results /scratch/results --set seeds=[0,1,2]
# then, when all tasks are done: target/release/ablate report stitching --preset paper ...
# A task near its time limit requeues itself (USR1 below) and resumes where it stopped.
#SBATCH --job-name=qtbench-ablate
#SBATCH --cpus-per-task=2
#SBATCH --time=24:00:00
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --signal=B:USR1@600
set -uo pipefail
table=${1:?usage: sbatch --array=1-N slurm-ablate.sh TABLE [PRESET] [ablate options]}
preset=${2:-quick}
shift $(( $# < 2 ? $# : 2 ))
count=${SLURM_ARRAY_TASK_COUNT:?run as a Slurm job array}
index=$(( SLURM_ARRAY_TASK_ID - ${SLURM_ARRAY_TASK_MIN:-1} + 1 ))
ablate=${QTBENCH_ABLATE:-${CARGO_TARGET_DIR:-target}/release/ablate}
# As many runs side by side as the task has CPUs, unless the options say otherwise.
jobs=(--jobs "${SLURM_CPUS_PER_TASK:-1}")
for arg in "$@"; do
  case $arg in --jobs|--jobs=*) jobs=() ;; esac
done
requeue() {
  echo "qtbench: task $index of $count near its time limit: requeued" >&2
  scontrol requeue "$SLURM_JOB_ID"
}
trap requeue USR1
"$ablate" "$table" --preset "$preset" --shard "$index/$count" "${jobs[@]}" "$@" &
child=$!
# `wait` returns when a signal arrives; wait again until ablate itself ends.
while :; do
  wait "$child"; status=$?
  kill -0 "$child" 2>/dev/null || exit "$status"
done
