#!/usr/bin/env bash
# The GPU checks as one command, for a machine with an NVIDIA GPU and PyTorch that can
# neither build nor download (the device machines lent to some sessions). Run from the
# repository root with the kit from scripts/gpu-kit.sh beside it:
#
#   bash scripts/gpu-check.sh [KIT] [LOGS]      # KIT: .gpu-kit; LOGS: $OUT, else gpu-check/
#
# In order, while its time budget lasts (GPU_CHECK_BUDGET seconds, default 480, so that one
# 10-minute command holds it): the device tests (agent/tests/devices.rs) on each device in
# GPU_CHECK_DEVICES (default vulkan:0), then `bench train` on the first device that passed them
# for each config in GPU_CHECK_CONFIGS (default: the paper preset, config A, config B, CQL),
# each measurement interleaved with the official PyTorch step on GPU_CHECK_TORCH_DEVICE
# (default cuda:0: the same GPU through CUDA). A step that would start with too little time
# left is skipped and says so. Everything is logged as it runs to LOGS/gpu-check.log.
# (GPU_CHECK_DEVICES=wgpu:cpu GPU_CHECK_TORCH_DEVICE=cpu GPU_CHECK_CONFIGS=b tries the flow on
# a CPU with lavapipe; GPU_CHECK_PYTHON names a Python with PyTorch other than python3.)
set -uo pipefail
cd "$(dirname "$0")/.."
KIT=$(realpath "${1:-.gpu-kit}")
LOGS=${2:-${OUT:-gpu-check}}
BUDGET=${GPU_CHECK_BUDGET:-480}
DEVICES=${GPU_CHECK_DEVICES:-vulkan:0}
CONFIGS=${GPU_CHECK_CONFIGS:-paper a b cql}
TORCH_DEVICE=${GPU_CHECK_TORCH_DEVICE:-cuda:0}
PYTHON=${GPU_CHECK_PYTHON:-python3}
mkdir -p "$LOGS"
exec > >(tee -a "$LOGS/gpu-check.log") 2>&1

left() { echo $((BUDGET - SECONDS)); }
# Runs "${@:3}" if at least $1 seconds remain, under a timeout of what remains or $2 s, if less.
step() {
  local need=$1 cap=$2 limit
  shift 2
  if [ "$(left)" -lt "$need" ]; then
    echo "skipped (only $(left) s of the budget left): $*"
    return 125
  fi
  limit=$(left)
  [ "$limit" -le "$cap" ] || limit=$cap
  echo "== [$SECONDS s, at most $limit s] $*"
  timeout "$limit" "$@"
}
# xz -dc, or Python's lzma where the image has no xz.
unxz() {
  if command -v xz >/dev/null; then
    xz -dc "$1"
  else
    "$PYTHON" -c 'import lzma, shutil, sys; shutil.copyfileobj(lzma.open(sys.argv[1]), sys.stdout.buffer)' "$1"
  fi
}

echo "== the machine"
nvidia-smi --query-gpu=name,driver_version,memory.total,clocks.max.sm --format=csv || true
"$PYTHON" -c 'import torch; print("torch", torch.__version__, torch.cuda.get_device_name(0))' || true

# The Vulkan loader, if the image lacks it; NVIDIA's driver from where the runtime mounts it.
if ! ldconfig -p | grep -q 'libvulkan.so.1 '; then
  for deb in "$KIT"/debs/*.deb; do dpkg -x "$deb" /; done
  ldconfig
fi
# wgpu's Vulkan loader warns without it (as in scripts/test-lavapipe.sh); no display is needed.
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-$(mktemp -d)}"
if [ -z "${VK_DRIVER_FILES:-}" ] && [ -f /usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json ]; then
  export VK_DRIVER_FILES=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
fi

# The official QT code wants transformers 4.27 and a huggingface_hub before 1.0.
mkdir -p /tmp/qtbench-site /tmp/qtbench-bin
unxz "$KIT/python-site.tar.xz" | tar -x -C /tmp/qtbench-site || exit 1
export PYTHONPATH=/tmp/qtbench-site
bin=/tmp/qtbench-bin
unxz "$KIT/bin.tar.xz" | tar -x -C "$bin" || exit 1

passed=""
for device in $DEVICES; do
  # The tests compile every kernel they use once; autotuning them would only add more.
  if CUBECL_AUTOTUNE_LEVEL=minimal QTBENCH_TEST_DEVICE=$device \
    step 60 240 "$bin/devices" --test-threads 1; then
    passed=${passed:-$device}
  else
    echo "device tests on $device: failed or not run"
  fi
done
[ -n "$passed" ] || { echo "no device passed the tests: no benchmark"; exit 1; }

for config in $CONFIGS; do
  step 60 "$BUDGET" "$bin/bench" --device "$passed" --anchors "$PYTHON" --anchor-device "$TORCH_DEVICE" \
    --anchor-root "$KIT/anchors" --anchor-scripts experiments/anchors \
    train --threads 1 --configs "$config"
done
echo "== done in $SECONDS s"
