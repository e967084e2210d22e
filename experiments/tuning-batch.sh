#!/usr/bin/env bash
# What it found: docs/journal/2026-12-21.md#td3bc-and-iql-against-corls-trainers-2026-12-21 (no change of batch).
# TD3+BC's and IQL's batch at the quick preset's budget (3 % of CORL's 1M steps: 30k), chosen
# on the tuning seeds 100-102 (no reported table uses them). Every run is what a quick table's
# cell of either method would train (small preset: 2×64 networks; evaluated every 15k steps,
# 50 maze / 10 locomotion episodes), on the sparse umaze, medium and large mazes and the dense
# hopper- and walker2d-like medium-replay data, at two batches:
#   b64   the small preset's (as CQL's quick cells)
#   b256  CORL's (its configs' batch_size for both methods)
# The rule, written down before any run finished: for each method and for the mazes and the
# bodies separately, take the paired difference b256 − b64 of the last evaluation's normalised
# score for every (dataset, tuning seed); the quick preset trains that method on that group at
# batch 256 only if the mean difference is above twice its standard error once all three seeds
# are in, else at the small preset's 64. (On the end-to-end tests' dense umaze TD3+BC at batch
# 64 stayed at behaviour cloning to 60k steps, which is why the question is asked.)
# Runs go seed by seed, so a partial sweep has every dataset and setting of a seed. Rerun to
# continue: finished runs are skipped, an interrupted one resumes from its checkpoint.
#   bash experiments/tuning-batch.sh [JOBS]        (JOBS runs side by side, one thread each; default 2)
#   bash experiments/tuning-batch.sh --list        (print the runs, run nothing)
#   ONLY='REGEX' bash experiments/tuning-batch.sh  (only the runs whose name matches, e.g. '.*-s100')
# It ends with: ablate curves results/tuning/batch --paired td3bc-b64 td3bc-b256
#   --paired iql-b64 iql-b256 (curves.md with the rule's paired differences, one SVG per dataset).
set -euo pipefail
source "$(dirname "$0")/tuning-lib.sh"
out=${OUT:-results/tuning/batch}
LOG_EVERY=${LOG_EVERY:-100}
curves_flags=(--paired td3bc-b64 td3bc-b256 --paired iql-b64 iql-b256)
mazes=(maze2d-umaze-v1 maze2d-medium-v1 maze2d-large-v1)
bodies=(hopper-like-medium-replay-v0 walker2d-like-medium-replay-v0)

runs() {
  local budget="--steps 30000 --eval-every 15000" seed id method batch episodes
  for seed in 100 101 102; do
    for id in "${mazes[@]}" "${bodies[@]}"; do
      case $id in
        maze2d-*) episodes=50 ;;
        *) episodes=10 ;;
      esac
      for method in td3bc iql; do
        for batch in 64 256; do
          echo "$id-$method-b$batch-s$seed $id --method $method $budget --batch-size $batch --eval-episodes $episodes --seed $seed"
        done
      done
    done
  done
}

tuning_main "$@"
