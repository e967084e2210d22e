#!/usr/bin/env bash
# One shard of an ablation table per Slurm array task; the shards together run every
# (cell, seed) exactly once, and a rerun skips finished runs. Submit from the repository root:
#   cargo build --release --bins
#   target/release/ablate stitching --preset paper --collect-only   # datasets, once
#   sbatch --array=1-16 scripts/slurm-ablate.sh stitching paper
# then, when all tasks are done: target/release/ablate report stitching --preset paper
#SBATCH --job-name=qtbench-ablate
#SBATCH --cpus-per-task=2
#SBATCH --time=24:00:00
set -euo pipefail
table=${1:?usage: sbatch --array=1-N slurm-ablate.sh TABLE [PRESET]}
preset=${2:-quick}
count=${SLURM_ARRAY_TASK_COUNT:?run as a Slurm job array}
index=$(( SLURM_ARRAY_TASK_ID - ${SLURM_ARRAY_TASK_MIN:-1} + 1 ))
exec "${CARGO_TARGET_DIR:-target}/release/ablate" "$table" --preset "$preset" --shard "$index/$count" \
  --jobs "${SLURM_CPUS_PER_TASK:-1}"
