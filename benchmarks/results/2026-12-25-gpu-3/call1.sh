set -uo pipefail
cp .gpu_scratch/final/_C*.so igev_ext/
export PYTHONUNBUFFERED=1 PYTHONPATH=$PWD:$PWD/python TORCHINDUCTOR_CACHE_DIR=$(mktemp -d)
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader; python3 -c "import torch, igev_ext; print(torch.__version__, torch.version.cuda, igev_ext.backend())"; date -u; } | tee $OUT/environment.txt
timeout 240 python3 -m igevpp.cli bench --device cuda --ops multi_range_volumes --json $OUT/multi_range.json > $OUT/multi_range.txt 2>&1; echo "mr rc=$?"; cut -c1-170 $OUT/multi_range.txt | tail -14
for v in native+prof native+cla+prof native+cla; do [ $SECONDS -gt 480 ] && break; timeout $((585-SECONDS)) python3 .gpu_scratch/train_ab.py $v > $OUT/train_${v//+/_}.txt 2>&1; echo "$v rc=$?"; grep -E "RESULT|first|Error|KERNELS" $OUT/train_${v//+/_}.txt; done
echo total $SECONDS s
