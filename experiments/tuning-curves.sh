#!/usr/bin/env bash
# What it found: docs/journal/2026-12-18.md#tuning-curves-to-20k-steps-2026-12-18 (the quick preset: docs/ablations.md#presets).
# Learning curves on the tuning seeds 100-102 (no reported table uses them): QT and
# DT at the small preset to 20k steps, evaluated every 2.5k, on the sparse mazes and the dense
# medium-replay bodies, with the quick preset's data and evaluation episodes (on the bodies QT
# also at η 0.1 beside the paper's, since the η table shows the paper's collapsing); then config A
# (H 128, 3 layers, K 20) to 10k steps on maze2d-medium and hopper, one seed. Rerun to continue:
# finished runs are skipped, an interrupted one resumes from its checkpoint.
#   bash experiments/tuning-curves.sh [JOBS]        (JOBS runs side by side, one thread each; default 2)
#   bash experiments/tuning-curves.sh --list        (print the runs, run nothing)
#   ONLY='REGEX' bash experiments/tuning-curves.sh  (only the runs whose name matches, e.g. '.*-s100')
# Then: ablate curves results/tuning/curves-20k (curves.md and one SVG per dataset).
set -euo pipefail
source "$(dirname "$0")/tuning-lib.sh"
out=${OUT:-results/tuning/curves-20k}
mazes=(maze2d-umaze-v1 maze2d-medium-v1 maze2d-large-v1)
bodies=(hopper-like-medium-replay-v0 walker2d-like-medium-replay-v0)

runs() {
  local seed id
  for seed in 100 101 102; do
    for id in "${mazes[@]}"; do
      echo "$id-qt-s$seed $id --method qt --seed $seed --steps 20000 --eval-every 2500 --eval-episodes 50"
      echo "$id-dt-s$seed $id --method dt --seed $seed --steps 20000 --eval-every 2500 --eval-episodes 50"
    done
    for id in "${bodies[@]}"; do
      echo "$id-qt-s$seed $id --method qt --seed $seed --steps 20000 --eval-every 2500 --eval-episodes 10 --set critic_hidden=256"
      echo "$id-qt-eta0.1-s$seed $id --method qt --eta 0.1 --seed $seed --steps 20000 --eval-every 2500 --eval-episodes 10 --set critic_hidden=256"
      echo "$id-dt-s$seed $id --method dt --seed $seed --steps 20000 --eval-every 2500 --eval-episodes 10"
    done
  done
  local a="--set hidden=128 --set layers=3 --context 20 --steps 10000 --eval-every 2500 --seed 100"
  echo "maze2d-medium-v1-qt-configA-s100 maze2d-medium-v1 --method qt $a --set critic_hidden=128 --eval-episodes 50"
  echo "maze2d-medium-v1-dt-configA-s100 maze2d-medium-v1 --method dt $a --eval-episodes 50"
  echo "hopper-like-medium-replay-v0-qt-configA-s100 hopper-like-medium-replay-v0 --method qt $a --set critic_hidden=256 --eval-episodes 10"
  echo "hopper-like-medium-replay-v0-dt-configA-s100 hopper-like-medium-replay-v0 --method dt $a --eval-episodes 10"
}

tuning_main "$@"
