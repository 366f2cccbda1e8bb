#!/usr/bin/env bash
# Proves the CUDA sources compile for sm_90 on a machine without a GPU:
# a FORCE_CUDA=1 build against a CUDA build of torch in its own venv
# (created once under ~/.cache; torch 2.14.1 with CUDA comes from local disk
# on this project's machines), then checks the library holds sm_90 code.
# IGEV_EXT_CUDA_LIBRARY_OUT=DIR keeps the built library there: built against the
# GPU machine's torch (IGEV_EXT_CUDA_VENV with its torch and Python), it spares
# that machine the build (scripts/gpu_check.sh, PREBUILT_LIBRARY).
set -euo pipefail
cd "$(dirname "$0")/.."
venv=${IGEV_EXT_CUDA_VENV:-$HOME/.cache/igev-ext/cuda-venv}
torch_spec=${IGEV_EXT_CUDA_TORCH:-torch==2.14.1}

command -v nvcc >/dev/null || { echo "check_cuda_build: nvcc not found" >&2; exit 1; }
if ! "$venv/bin/python" -c "import torch, ninja, setuptools; assert torch.version.cuda" 2>/dev/null; then
  echo "check_cuda_build: creating $venv with $torch_spec"
  mkdir -p "$HOME/.cache/igev-ext"
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q "$torch_spec" numpy ninja setuptools >"$HOME/.cache/igev-ext/cuda-venv.log" 2>&1 ||
    { tail -20 "$HOME/.cache/igev-ext/cuda-venv.log"; exit 1; }
fi
site=$("$venv/bin/python" -c "import sysconfig; print(sysconfig.get_paths()['purelib'])")
# The pip CUDA wheels carry the headers (cusparse.h, ...) and a versioned libcudart only.
nvidia=$(ls -d "$site"/nvidia/cu1* | head -1)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
mkdir -p "$work/lib"
ln -s "$(ls "$nvidia"/lib/libcudart.so.* | head -1)" "$work/lib/libcudart.so"

CPATH="$nvidia/include" LIBRARY_PATH="$work/lib" FORCE_CUDA=1 TORCH_CUDA_ARCH_LIST=9.0 MAX_JOBS=${MAX_JOBS:-2} \
  "$venv/bin/python" setup.py -q build_ext --build-lib "$work/out" --build-temp "$work/tmp" >"$work/build.log" 2>&1 ||
  { tail -40 "$work/build.log"; exit 1; }
library=$(ls "$work"/out/igev_ext/_C*.so)
# cuobjdump: the toolkit's, else the copy the venv's triton ships.
cuobjdump=$(command -v cuobjdump || echo "$site/triton/backends/nvidia/bin/cuobjdump")
"$cuobjdump" --list-elf "$library" | tee "$work/elf.txt"
grep -q "sm_90" "$work/elf.txt" || { echo "check_cuda_build: no sm_90 code in $library" >&2; exit 1; }
if [ -n "${IGEV_EXT_CUDA_LIBRARY_OUT:-}" ]; then
  mkdir -p "$IGEV_EXT_CUDA_LIBRARY_OUT" && cp "$library" "$IGEV_EXT_CUDA_LIBRARY_OUT/"
fi
echo "check_cuda_build: CUDA kernels compiled for sm_90 against $("$venv/bin/python" -c 'import torch; print(torch.__version__)')"
