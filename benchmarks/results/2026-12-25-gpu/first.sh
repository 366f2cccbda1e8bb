#!/usr/bin/env bash
# First call of 2026-12-25: build on the device (no prebuilt yet), keep the library, run the CUDA tests.
set -uo pipefail
export PYTHONUNBUFFERED=1 PYTHONPATH=$PWD:$PWD/python TORCHINDUCTOR_CACHE_DIR=$(mktemp -d)
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader; python3 -c "import torch; print(torch.__version__, torch.version.cuda)"; git rev-parse --short HEAD; date -u; } | tee $OUT/environment.txt
start=$SECONDS
FORCE_CUDA=1 TORCH_CUDA_ARCH_LIST=9.0 MAX_JOBS=16 timeout 380 python3 setup.py -q build_ext --inplace > $OUT/build.log 2>&1; echo "build rc=$? in $((SECONDS-start)) s" | tee -a $OUT/environment.txt
cp igev_ext/_C*.so $OUT/ 2>/dev/null && strip --strip-debug $OUT/_C*.so
python3 -c "import igev_ext; print(igev_ext.backend())" | tee -a $OUT/environment.txt
timeout $((560-SECONDS)) python3 -m pytest tests -m "not slow" -k "cuda or captured or host_syncs or reduce_overhead or past_2_pow" -q -x -p no:cacheprovider -rfE > $OUT/tests.log 2>&1; echo "tests rc=$?"; tail -15 $OUT/tests.log
