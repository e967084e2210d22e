#!/usr/bin/env bash
# Builds, on this machine, what scripts/gpu-check.sh runs on a GPU machine that can neither
# build qtbench nor download anything: `bench` and the device tests built with a GPU
# backend, the official QT and CORL sources the anchors import, the two pure-Python packages the
# official QT code needs beside a newer PyTorch (transformers 4.27.4 cut to GPT-2,
# huggingface_hub 0.13.4) and Debian's Vulkan loader. It all lands in one folder, ignored by
# git, compressed to travel with the tree (the device machines take 64 MiB in all).
#
#   QT_SOURCE=<clone or git dir of charleshsc/QT> CORL_SOURCE=<clone or git dir of tinkoff-ai/CORL> \
#     bash scripts/gpu-kit.sh [KIT]          # KIT defaults to .gpu-kit
#
# GPU_KIT_FEATURES picks the backend (default vulkan: SPIR-V kernels, burn's path on Vulkan
# GPUs). One backend per kit: with `vulkan` compiled in, cubecl compiles SPIR-V for `wgpu` on
# Vulkan adapters too, so the two together add size and no second path; a `wgpu` kit is what
# runs on lavapipe, whose driver crashes on cubecl's SPIR-V. `cuda` builds only where the build
# can download: burn 0.22's CUDA backend (cubecl-cuda 0.11 → cubecl-llvm) fetches a prebuilt
# LLVM in its build script, which a machine limited to the package registries cannot. Cold,
# the build is another full burn build (~20–25 min on 2 cores); rerun, seconds.
set -euo pipefail
cd "$(dirname "$0")/.."
KIT=${1:-.gpu-kit}
FEATURES=${GPU_KIT_FEATURES:-vulkan}
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/qtbench-target}"
: "${QT_SOURCE:?set QT_SOURCE to a clone or git dir of charleshsc/QT}"
: "${CORL_SOURCE:?set CORL_SOURCE to a clone or git dir of tinkoff-ai/CORL}"

rm -rf "$KIT.new"
mkdir -p "$KIT.new/bin" "$KIT.new/debs"
KIT_NEW=$(realpath "$KIT.new")

echo "== cargo build --release --features $FEATURES --bin bench"
cargo build --release --features "$FEATURES" --bin bench
strip -o "$KIT.new/bin/bench" "$CARGO_TARGET_DIR/release/bench"

echo "== the device tests, built with --features $FEATURES"
tests=$(cargo test --release -p qtbench-agent --features "$FEATURES" --test devices --no-run 2>&1 |
  tee /dev/stderr | sed -n 's/.*Executable tests\/devices\.rs (\(.*\))$/\1/p')
[ -x "$tests" ] || { echo "gpu-kit: no test executable in cargo's output" >&2; exit 1; }
strip -o "$KIT.new/bin/devices" "$tests"
# ~100 MiB each, mostly the same burn and cubecl code: one archive whose dictionary spans both
# compresses the pair to ~27 MiB, against ~35 MiB for the two compressed alone.
echo "== compressing the binaries (a few minutes)"
tar -c -C "$KIT.new/bin" bench devices | xz -T2 --lzma2=preset=9,dict=256MiB > "$KIT.new/bin.tar.xz"
rm -r "$KIT.new/bin"

echo "== official QT and CORL's cql.py (experiments/anchors/sources.sh)"
bash experiments/anchors/sources.sh "$KIT.new/anchors"

echo "== transformers 4.27.4 and huggingface_hub 0.13.4, installed as pure Python"
site=$(mktemp -d)
python3 -m pip download -q --no-deps --only-binary=:all: -d "$site/wheels" \
  transformers==4.27.4 huggingface_hub==0.13.4
python3 -m pip install -q --no-index --no-deps --no-compile --target "$site/lib" "$site"/wheels/*.whl
# The official code uses GPT-2 alone; the other 190 models are 5.5 of the wheel's 6.5 MB.
find "$site/lib/transformers/models" -mindepth 1 -maxdepth 1 -type d \
  ! -name gpt2 ! -name auto -exec rm -r {} +
echo "from . import auto, gpt2" > "$site/lib/transformers/models/__init__.py"
tar -c -C "$site/lib" . | xz -9 > "$KIT.new/python-site.tar.xz"
rm -r "$site"

echo "== Debian's Vulkan loader (libvulkan1), for an image without one"
(cd /tmp && apt-get download libvulkan1 && mv libvulkan1_*.deb "$KIT_NEW/debs/")

rm -rf "$KIT"
mv "$KIT.new" "$KIT"
du -sh "$KIT" "$KIT"/*
size=$(du -sm "$KIT" | cut -f1)
tracked=$(git ls-files -z | xargs -0 du -cm | tail -1 | cut -f1)
if [ $((size + tracked)) -gt 62 ]; then
  echo "gpu-kit: $KIT ($size MiB) and the tracked tree ($tracked MiB) are over the 64 MiB a device machine takes" >&2
  exit 1
fi
echo "$KIT"
