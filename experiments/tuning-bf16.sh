#!/usr/bin/env bash
# What it found: docs/journal/2026-12-21.md#bf16-products-learn-as-f32-does-at-the-quick-budget-2026-12-21-tuning-seeds-100102.
# The bf16 products' effect on learning (`train --precision bf16`), on the tuning seeds 100-102
# (no reported table uses them): QT's quick stitching cell on maze2d-medium (3000 steps,
# evaluated every 1500, 50 episodes) and its quick sparse-reward table's dense cell on
# walker2d-like medium-replay (η 0.1, critic 3×256, 10 episodes), each at f32 and at bf16 with
# the same seed, so each pair differs only in how the linear layers multiply.
# The rule, written before the runs finished: bf16 counts as learning alike when on both
# datasets its mean last score lies within the larger of the two standard errors (over the
# three seeds) of f32's. It stays off by default either way: a default that changed would
# change every committed table's runs.
#   bash experiments/tuning-bf16.sh [JOBS]      (JOBS runs side by side, one thread each; default 2)
#   bash experiments/tuning-bf16.sh --list      (print the runs, run nothing)
# Then: ablate curves results/tuning/bf16 (curves.md and one SVG per dataset).
set -euo pipefail
source "$(dirname "$0")/tuning-lib.sh"
out=${OUT:-results/tuning/bf16}
mazes=(maze2d-medium-v1)
bodies=(walker2d-like-medium-replay-v0)

runs() {
  local precision seed
  for seed in 100 101 102; do
    for precision in f32 bf16; do
      echo "maze2d-medium-v1-qt-$precision-s$seed maze2d-medium-v1 --method qt" \
        "--precision $precision --seed $seed --steps 3000 --eval-every 1500 --eval-episodes 50"
      echo "walker2d-like-medium-replay-v0-qt-$precision-s$seed walker2d-like-medium-replay-v0" \
        "--method qt --eta 0.1 --set critic_hidden=256 --precision $precision --seed $seed" \
        "--steps 3000 --eval-every 1500 --eval-episodes 10"
    done
  done
}

tuning_main "$@"
