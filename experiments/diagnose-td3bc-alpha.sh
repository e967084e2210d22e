#!/usr/bin/env bash
# What it found: docs/findings.md#td3bcs-q-term-costs-it-on-the-bodies.
# Why TD3+BC scores below behaviour cloning on the locomotion bodies at the quick preset's
# budget (30k steps, 3 % of CORL's 1M): is it the Q term? A diagnosis, not a tuning: the
# tables keep CORL's α 2.5 whatever this shows, since TD3+BC without its Q term is not TD3+BC.
# Every run is a quick table's TD3+BC cell (small preset: 2×64 networks, batch 64, 10
# evaluation episodes) evaluated every 5k steps instead of 15k, on the dense hopper-,
# walker2d- and halfcheetah-like medium and medium-replay data, on the tuning seeds 100-102,
# with two weights of the Q term:
#   a2.5  CORL's α (the tables' TD3+BC)
#   a0    α 0: the same actor, critic and data with the Q term off, i.e. deterministic
#         behaviour cloning by MSE through TD3+BC's own actor
# The critic probe after each evaluation (Q at the data against the Monte-Carlo return, their
# correlation, the action gap to the data) says what the critic the Q term follows knows.
# Rerun to continue: finished runs are skipped, an interrupted one resumes.
#   bash experiments/diagnose-td3bc-alpha.sh [JOBS]   (default 2)   --list   ONLY=REGEX   BIN=DIR
# It ends with: ablate curves results/tuning/td3bc-alpha --paired td3bc-a0 td3bc-a2.5
set -euo pipefail
source "$(dirname "$0")/tuning-lib.sh"
out=${OUT:-results/tuning/td3bc-alpha}
LOG_EVERY=${LOG_EVERY:-100}
curves_flags=(--paired td3bc-a0 td3bc-a2.5)
mazes=()
bodies=(hopper-like-medium-v0 walker2d-like-medium-v0 halfcheetah-like-medium-v0
  hopper-like-medium-replay-v0 walker2d-like-medium-replay-v0 halfcheetah-like-medium-replay-v0)

runs() {
  local budget="--steps 30000 --eval-every 5000 --eval-episodes 10" seed id alpha
  for seed in 100 101 102; do
    for id in "${bodies[@]}"; do
      for alpha in 2.5 0; do
        echo "$id-td3bc-a$alpha-s$seed $id --method td3bc $budget --set alpha=$alpha --seed $seed"
      done
    done
  done
}

tuning_main "$@"
