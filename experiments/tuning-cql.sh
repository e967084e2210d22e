#!/usr/bin/env bash
# What it found: docs/findings.md#cql-does-not-learn-the-mazes-at-30k-steps-and-corls-trainer-does-the-same.
# CQL at the quick preset's budget (3 % of CORL's 1M steps: 30k), chosen on the tuning seeds
# 100-102 (no reported table uses them). Every run is a quick table's CQL cell as `ablate` runs
# it (small preset: 3×64 networks, batch 64; evaluated every 5k steps, 50 maze / 10 locomotion
# episodes), on the sparse and dense umaze, medium and large mazes and the dense and delayed
# hopper- and walker2d-like medium-replay data, with two settings:
#   corl    CORL's (maze2d: the Lagrange version, α 10, action gap 5; the bodies: α 10 fixed;
#           policy lr 3e-5)
#   d3rlpy  the QDT authors' CQL stage (their d3rlpy reproduction): policy and temperature lr
#           1e-4, a fixed conservative weight of 5, no Lagrange multiplier
# The rule, written down before any run finished: for the mazes and for the bodies separately,
# take the paired difference d3rlpy − corl of the last evaluation's normalised score for every
# (dataset, tuning seed); the quick preset adopts d3rlpy's settings for that group only if the
# mean difference is above twice its standard error once all three seeds are in, else it keeps
# CORL's. Runs go seed by seed, so a partial sweep has every dataset and setting of a seed.
# Rerun to continue: finished runs are skipped, an interrupted one resumes from its checkpoint.
#   bash experiments/tuning-cql.sh [JOBS]        (JOBS runs side by side, one thread each; default 2)
#   bash experiments/tuning-cql.sh --list        (print the runs, run nothing)
#   ONLY='REGEX' bash experiments/tuning-cql.sh  (only the runs whose name matches, e.g. '.*-s100')
# Then: ablate curves results/tuning/cql-budget --paired cql-corl cql-d3rlpy (curves.md with
# the rule's paired differences, and one SVG per dataset); the script runs it when it ends.
set -euo pipefail
source "$(dirname "$0")/tuning-lib.sh"
out=${OUT:-results/tuning/cql-budget}
# 30k steps log 3000 training lines (1.5 MB a run); every 100th step's is kept.
LOG_EVERY=${LOG_EVERY:-100}
curves_flags=(--paired cql-corl cql-d3rlpy)
mazes=(maze2d-umaze-v1 maze2d-medium-v1 maze2d-large-v1
  maze2d-umaze-dense-v1 maze2d-medium-dense-v1 maze2d-large-dense-v1)
bodies=(hopper-like-medium-replay-v0 walker2d-like-medium-replay-v0
  hopper-like-medium-replay-v0-delayed walker2d-like-medium-replay-v0-delayed)

runs() {
  local budget="--method cql --steps 30000 --eval-every 5000" seed id variant flags episodes
  for seed in 100 101 102; do
    for id in "${mazes[@]}" "${bodies[@]}"; do
      case $id in
        maze2d-*) episodes=50 ;;
        *) episodes=10 ;;
      esac
      for variant in corl d3rlpy; do
        case $variant in
          corl) flags="" ;;
          d3rlpy) flags="--set policy_lr=0.0001 --set cql_alpha=5 --set lagrange=false" ;;
        esac
        # No trailing blank: xargs -L would join the next line to this one.
        echo "$id-cql-$variant-s$seed $id $budget --eval-episodes $episodes --seed $seed${flags:+ $flags}"
      done
    done
  done
}

tuning_main "$@"
