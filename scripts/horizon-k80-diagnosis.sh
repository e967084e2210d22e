#!/usr/bin/env bash
# Issue 13's diagnosis of the quick horizon table's QT collapse at K 80: the table's QT K 80
# cell (seed 0, walker2d-like medium-replay, quick preset's small network, critic 256 wide,
# η 0.1) to its first evaluation at step 1500, where the table's three seeds already score
# 1.7, 1.6 and 1.1, with one part switched at a time. Seed 0 on purpose: each run repeats the
# table's own run but for the part it switches (nothing here chooses a setting).
#   bash scripts/horizon-k80-diagnosis.sh [JOBS]   (default 2; about 20 minutes a run on one core)
# Finished runs are skipped; an interrupted one resumes from its checkpoint.
set -euo pipefail
cd "$(dirname "$0")/.."
jobs=${1:-2}
bin="${CARGO_TARGET_DIR:-target}/release"
data=data/quick/walker2d-like-medium-replay-v0
out=results/issue13/k80
cargo build --release --bin ablate --bin collect --bin train
[ -f "$data/manifest.json" ] || "$bin/ablate" horizon --collect-only
mkdir -p "$out"
base="--dataset $data --method qt --preset small --steps 1500 --eval-every 1500 --eval-episodes 10
  --seed 0 --set critic_hidden=256"
runs() {
  # the table's training, first candidate at inference
  echo "qt-k80-no-infer-q-s0 --context 80 --eta 0.1 --no-infer-q"
  # no Q term in training, Q at inference
  echo "qt-k80-no-train-q-s0 --context 80 --eta 0.1 --no-train-q"
  # the Q term at a tenth of the weight
  echo "qt-k80-eta0.01-s0 --context 80 --eta 0.01"
  # critics on 1-step targets, not the window's n-step
  echo "qt-k80-one-step-s0 --context 80 --eta 0.1 --target one-step"
  # the table's K 20 and K 40 cells themselves (their step-1500 evaluations are in the table's
  # records), for the critic probe and the evaluation paths the records do not keep
  echo "qt-k20-s0 --context 20 --eta 0.1"
  echo "qt-k40-s0 --context 40 --eta 0.1"
}
run_one() {
  local name=$1
  shift
  [ -f "$out/$name/result.json" ] && { echo "done already: $name"; return 0; }
  echo "$(date -u +%H:%M:%S) start $name"
  # shellcheck disable=SC2086
  RAYON_NUM_THREADS=1 "$bin/train" $base "$@" --out "$out/$name" > "$out/$name.log" 2>&1 \
    || { echo "FAILED $name (see $out/$name.log)"; return 1; }
  rm -rf "$out/$name/checkpoint" "$out/$name.log"
  echo "$(date -u +%H:%M:%S) done $name"
}
export -f run_one
export bin out base
runs | xargs -P "$jobs" -L 1 bash -c 'run_one "$@"' _
