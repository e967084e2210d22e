#!/usr/bin/env bash
# The anchors' Python side, outside the project: a venv with PyTorch, transformers 4.27.4 (the
# official QT code's), MuJoCo and Gymnasium, plus checkouts of charleshsc/QT and CORL's cql.py.
#   QT_SOURCE=<clone or git dir of charleshsc/QT> CORL_SOURCE=<clone or git dir of CORL> \
#     bash scripts/anchors/setup.sh            # prints the root (default ~/.cache/qtbench-anchors)
# Idempotent; then: cargo run --release --bin bench -- --anchors <root>/venv/bin/python train
set -euo pipefail
ROOT=${ANCHORS_ROOT:-$HOME/.cache/qtbench-anchors}
mkdir -p "$ROOT"
if [ ! -x "$ROOT/venv/bin/python" ]; then
  python3 -m venv "$ROOT/venv"
  "$ROOT/venv/bin/pip" install -q --upgrade pip
  "$ROOT/venv/bin/pip" install -q torch "transformers==4.27.4" numpy mujoco gymnasium
fi
if [ ! -d "$ROOT/QT" ]; then
  git clone -q "${QT_SOURCE:?set QT_SOURCE to a clone or git dir of charleshsc/QT}" "$ROOT/QT"
  # transformers 4.27 compatibility: two names the official GPT-2 copy uses changed.
  sed -i 's/ *tokenizer_class=_TOKENIZER_FOR_DOC,//' "$ROOT/QT/decision_transformer/models/trajectory_gpt2.py"
  sed -i 's/config\.n_ctx/config.n_positions/g' "$ROOT/QT/decision_transformer/models/trajectory_gpt2.py"
fi
if [ ! -f "$ROOT/CORL/algorithms/offline/cql.py" ]; then
  source=${CORL_SOURCE:?set CORL_SOURCE to a clone or git dir of tinkoff-ai/CORL}
  mkdir -p "$ROOT/CORL/algorithms/offline"
  # Only the one file is needed.
  git --git-dir="$source" show HEAD:algorithms/offline/cql.py > "$ROOT/CORL/algorithms/offline/cql.py" 2>/dev/null ||
    git -C "$source" show HEAD:algorithms/offline/cql.py > "$ROOT/CORL/algorithms/offline/cql.py"
fi
echo "$ROOT"
