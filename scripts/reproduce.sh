#!/usr/bin/env bash
# Every ablation table at one preset, one after another, each resumable (rerun to continue):
#   bash scripts/reproduce.sh quick
set -euo pipefail
preset=${1:-quick}
cargo build --release --bins
for table in main stitching sparse-reward protocol stitch-data components eta horizon rtg; do
  "${CARGO_TARGET_DIR:-target}/release/ablate" "$table" --preset "$preset"
done
