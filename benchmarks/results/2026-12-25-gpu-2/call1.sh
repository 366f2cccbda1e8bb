set -uo pipefail
cp .gpu_scratch/_C*.so igev_ext/
export PYTHONUNBUFFERED=1 PYTHONPATH=$PWD:$PWD/python TORCHINDUCTOR_CACHE_DIR=$(mktemp -d)
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader; python3 -c "import torch, igev_ext; print(torch.__version__, torch.version.cuda, igev_ext.backend())"; git rev-parse --short HEAD; date -u; } | tee $OUT/environment.txt
for v in reference native native+bm native+cl native+cl+bm native+cu native+cl+bm+cu native+prof; do [ $SECONDS -gt 480 ] && break; timeout 100 python3 .gpu_scratch/train_ab.py $v > $OUT/train_$v.txt 2>&1; echo "$v rc=$?"; grep -E "RESULT|first|Error" $OUT/train_$v.txt; done
[ $SECONDS -lt 470 ] && timeout 100 python3 benchmarks/results/2026-12-25-gpu/mem_peak.py --case middlebury-F > $OUT/mem_peak.txt 2>&1; echo mempeak rc=$?; head -40 $OUT/mem_peak.txt
timeout $((590-SECONDS)) python3 -m igevpp.cli bench --device cuda --full --match 1984x2880 --json $OUT/middlebury.json > $OUT/middlebury.txt 2>&1; echo mb rc=$?; tail -8 $OUT/middlebury.txt
timeout $((585-SECONDS)) python3 benchmarks/profile_ops.py --device cuda --ops geometry_lookup --rows 16 > $OUT/profile_lookup.txt 2>&1; echo prof rc=$?
echo total $SECONDS s
