#!/usr/bin/env bash
# What it found: docs/findings.md#context-length-qt-collapses-at-k-80.
# The diagnosis of the quick horizon table's QT collapse at K 80: the table's QT K 80
# cell (seed 0, walker2d-like medium-replay, quick preset's small network, critic 256 wide,
# η 0.1) to its first evaluation at step 1500, where the table's three seeds already score
# 1.7, 1.6 and 1.1, with one part switched at a time. Seed 0 on purpose: each run repeats the
# table's own run but for the part it switches (nothing here chooses a setting).
#   bash experiments/horizon-k80-diagnosis.sh [JOBS]   (default 2; about 20 minutes a run on one core)
# Finished runs are skipped; an interrupted one resumes from its checkpoint (the tuning
# scripts' `run_one`).
set -euo pipefail
cd "$(dirname "$0")/.."
source experiments/tuning-lib.sh
jobs=${1:-2}
bin="${CARGO_TARGET_DIR:-target}/release"
data=data/quick
out=results/diagnosis/horizon-k80
id=walker2d-like-medium-replay-v0
cargo build --release --bin ablate --bin collect --bin train
[ -f "$data/$id/manifest.json" ] || "$bin/ablate" horizon --collect-only
mkdir -p "$out"
# One line: each run is one line of `runs`.
base="--method qt --preset small --steps 1500 --eval-every 1500 --eval-episodes 10 --seed 0"
base+=" --set critic_hidden=256"
runs() {
  # the table's training, first candidate at inference
  echo "qt-k80-no-infer-q-s0 $id $base --context 80 --eta 0.1 --no-infer-q"
  # no Q term in training, Q at inference
  echo "qt-k80-no-train-q-s0 $id $base --context 80 --eta 0.1 --no-train-q"
  # the Q term at a tenth of the weight
  echo "qt-k80-eta0.01-s0 $id $base --context 80 --eta 0.01"
  # critics on 1-step targets, not the window's n-step
  echo "qt-k80-one-step-s0 $id $base --context 80 --eta 0.1 --target one-step"
  # the table's K 20 and K 40 cells themselves (their step-1500 evaluations are in the table's
  # records), for the critic probe and the evaluation paths the records do not keep
  echo "qt-k20-s0 $id $base --context 20 --eta 0.1"
  echo "qt-k40-s0 $id $base --context 40 --eta 0.1"
}
runs | run_lines "$jobs"
