#!/usr/bin/env bash
# The sources the anchor harnesses import, into ROOT: a checkout of charleshsc/QT with the two
# renames transformers 4.27 needs, and CORL's algorithms/offline/cql.py, td3_bc.py and iql.py (the files used).
# Used by setup.sh and by scripts/gpu-kit.sh. Idempotent.
#   QT_SOURCE=<clone or git dir of charleshsc/QT> CORL_SOURCE=<clone or git dir of CORL> \
#     bash experiments/anchors/sources.sh ROOT
set -euo pipefail
ROOT=${1:?usage: sources.sh ROOT}
mkdir -p "$ROOT"
if [ ! -d "$ROOT/QT" ]; then
  git clone -q "${QT_SOURCE:?set QT_SOURCE to a clone or git dir of charleshsc/QT}" "$ROOT/QT"
  # transformers 4.27 compatibility: two names the official GPT-2 copy uses changed.
  sed -i 's/ *tokenizer_class=_TOKENIZER_FOR_DOC,//' "$ROOT/QT/decision_transformer/models/trajectory_gpt2.py"
  sed -i 's/config\.n_ctx/config.n_positions/g' "$ROOT/QT/decision_transformer/models/trajectory_gpt2.py"
fi
for file in cql.py td3_bc.py iql.py; do
  if [ ! -f "$ROOT/CORL/algorithms/offline/$file" ]; then
    source=${CORL_SOURCE:?set CORL_SOURCE to a clone or git dir of tinkoff-ai/CORL}
    mkdir -p "$ROOT/CORL/algorithms/offline"
    # A bare git dir or a clone: read its HEAD either way.
    git --git-dir="$source" show "HEAD:algorithms/offline/$file" > "$ROOT/CORL/algorithms/offline/$file" 2>/dev/null ||
      git -C "$source" show "HEAD:algorithms/offline/$file" > "$ROOT/CORL/algorithms/offline/$file"
  fi
done
