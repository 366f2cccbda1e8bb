set -uo pipefail
export PYTHONUNBUFFERED=1 PYTHONPATH=$PWD:$PWD/python TORCHINDUCTOR_CACHE_DIR=$(mktemp -d)
cp .gpu_scratch/head/_C*.so igev_ext/
timeout 200 python3 benchmarks/profile_ops.py --device cuda --ops multi_range_volumes geometry_lookup --rows 16 > $OUT/profile_ops.txt 2>&1; echo "prof rc=$? at ${SECONDS}s"
for v in native native+cla native native+cla; do [ $SECONDS -gt 470 ] && break; timeout $((585-SECONDS)) python3 .gpu_scratch/train_ab.py $v > $OUT/train_${v//+/_}_$SECONDS.txt 2>&1; echo "$v rc=$?"; grep -E "RESULT|Error" $OUT/train_${v//+/_}_*.txt | tail -1; done
echo total $SECONDS s
