#!/usr/bin/env bash
# What it found: docs/findings.md#the-papers-η-collapses-the-policy-at-3000-steps (the rule and runs: docs/ablations.md#presets).
# QT's η on the locomotion bodies at the quick preset's own budget, on the tuning
# seeds 100-102 (no reported table uses them). Every run is the quick sparse-reward table's dense
# medium-replay cell as `ablate` runs it (small network, 3000 steps, evaluated every 1500, 10
# episodes, QT's critic 3×256), QT at the paper's η (hopper 3, walker2d 2) and at η 0.1 beside
# DT, so the quick preset's η is chosen without looking at a reported seed. Rerun to continue:
# finished runs are skipped, an interrupted one resumes from its checkpoint.
#   bash experiments/tuning-quick-eta.sh [JOBS]      (JOBS runs side by side, one thread each; default 2)
#   bash experiments/tuning-quick-eta.sh --list      (print the runs, run nothing)
#   ONLY='REGEX' bash experiments/tuning-quick-eta.sh
# Then: ablate curves results/tuning/quick-eta (curves.md and one SVG per dataset).
set -euo pipefail
source "$(dirname "$0")/tuning-lib.sh"
out=${OUT:-results/tuning/quick-eta}
mazes=()
bodies=(hopper-like-medium-replay-v0 walker2d-like-medium-replay-v0)

runs() {
  local quick="--steps 3000 --eval-every 1500 --eval-episodes 10" variant id seed flags
  # η 0.1 and DT first: the paper's η at this budget has three walker2d tuning runs already
  # (results/tuning/quick-preset/walker2d-like-medium-replay-v0-qt-critic256-s10*).
  for variant in qt-eta0.1 dt qt; do
    for id in "${bodies[@]}"; do
      for seed in 100 101 102; do
        case $variant in
          qt-eta0.1) flags="--method qt --eta 0.1 --set critic_hidden=256" ;;
          qt) flags="--method qt --set critic_hidden=256" ;;
          dt) flags="--method dt" ;;
        esac
        echo "$id-$variant-s$seed $id $flags --seed $seed $quick"
      done
    done
  done
}

tuning_main "$@"
