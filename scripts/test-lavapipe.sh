#!/usr/bin/env bash
# The off-host test on a machine without a GPU: agent/tests/devices.rs on Mesa's lavapipe
# (a software Vulkan driver) through burn's wgpu backend with WGSL shaders (`--device wgpu:cpu`).
# On 2 cores a first run needs a ~20 min build of burn's wgpu stack, then the three tests take
# ~2 min with Debian 12's Mesa 22.3.6 (far longer with 25.0.7 from backports; README,
# "Devices").
# .ci/run calls it when the rest of CI leaves the time.
#   bash scripts/test-lavapipe.sh            (installs mesa-vulkan-drivers with apt when run as root)
# Exit status 3: lavapipe is missing and cannot be installed here.
# `vulkan:cpu` (SPIR-V kernels) is not used here: lavapipe crashes compiling cubecl's matmul
# pipeline (Mesa 22.3.6 and 25.0.7). QTBENCH_TEST_DEVICE picks another device, e.g. wgpu:0.
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/qtbench-target}"

if ! ls /usr/share/vulkan/icd.d/lvp_icd.*.json >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "== installing Mesa's lavapipe (Debian's mesa-vulkan-drivers)"
    if ! { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mesa-vulkan-drivers; }; then
      echo "could not install mesa-vulkan-drivers" >&2
      exit 3
    fi
  else
    echo "lavapipe is not installed and this shell cannot install it:" >&2
    echo "  install Debian's mesa-vulkan-drivers (or your system's lavapipe) and rerun" >&2
    exit 3
  fi
fi

# Fewer autotune candidates: each one is a kernel lavapipe must compile with LLVM.
export CUBECL_AUTOTUNE_LEVEL="${CUBECL_AUTOTUNE_LEVEL:-minimal}"
export QTBENCH_TEST_DEVICE="${QTBENCH_TEST_DEVICE:-wgpu:cpu}"
# wgpu's Vulkan loader warns without it; lavapipe needs no display.
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-$(mktemp -d)}"
echo "== cargo test --release -p qtbench-agent --features wgpu --test devices ($QTBENCH_TEST_DEVICE)"
cargo test --release -p qtbench-agent --features wgpu --test devices -- --test-threads 1
