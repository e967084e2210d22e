#!/usr/bin/env bash
# An ablation table spread over N local processes with GNU parallel (one shard each):
#   bash scripts/parallel-ablate.sh stitching quick 4
set -euo pipefail
table=${1:?usage: parallel-ablate.sh TABLE [PRESET] [SHARDS]}
preset=${2:-quick}
shards=${3:-$(nproc)}
cargo build --release --bins
ablate=${CARGO_TARGET_DIR:-target}/release/ablate
# Datasets first, once (shards would otherwise race to collect the same one).
"$ablate" "$table" --preset "$preset" --collect-only
seq 1 "$shards" | parallel --line-buffer \
  "$ablate" "$table" --preset "$preset" --shard {}/"$shards" --jobs 1
"$ablate" report "$table" --preset "$preset"
