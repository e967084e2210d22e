#!/usr/bin/env bash
# The anchors' Python side, outside the project: a venv with PyTorch, transformers 4.27.4 (the
# official QT code's), MuJoCo, Gymnasium and imageio (its MuJoCo bodies need it), plus checkouts of charleshsc/QT and CORL's cql.py, td3_bc.py and iql.py.
#   QT_SOURCE=<clone or git dir of charleshsc/QT> CORL_SOURCE=<clone or git dir of CORL> \
#     bash experiments/anchors/setup.sh            # prints the root (default ~/.cache/qtbench-anchors)
# Idempotent; then: cargo run --release --bin bench -- --anchors <root>/venv/bin/python train
set -euo pipefail
ROOT=${ANCHORS_ROOT:-$HOME/.cache/qtbench-anchors}
mkdir -p "$ROOT"
if [ ! -x "$ROOT/venv/bin/python" ]; then
  python3 -m venv "$ROOT/venv"
  "$ROOT/venv/bin/pip" install -q --upgrade pip
fi
# Every run, so that a venv made by an older version of this script gains what it lacked
# (Gymnasium's MuJoCo bodies import imageio; pip skips what is already there).
"$ROOT/venv/bin/pip" install -q torch "transformers==4.27.4" numpy mujoco gymnasium imageio
bash "$(dirname "$0")/sources.sh" "$ROOT"
echo "$ROOT"
