set -uo pipefail
export PYTHONUNBUFFERED=1 PYTHONPATH=$PWD:$PWD/python TORCHINDUCTOR_CACHE_DIR=$(mktemp -d)
cp .gpu_scratch/c64fbd8/_C*.so igev_ext/
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader; python3 -c "import torch, igev_ext; print(torch.__version__, torch.version.cuda, igev_ext.backend())"; git log -1 --format=%h 2>/dev/null; date -u; } | tee $OUT/environment.txt
timeout 200 python3 -m pytest tests -m "not slow" -k "cuda or captured or host_syncs or reduce_overhead or past_2_pow" -q -rfEs -p no:cacheprovider > $OUT/tests.log 2>&1; echo "tests rc=$? at ${SECONDS}s"; grep -E "^(FAILED|ERROR)|passed|failed" $OUT/tests.log | tail -12
for lib in c64fbd8 f3ab795 c64fbd8; do cp .gpu_scratch/$lib/_C*.so igev_ext/; timeout 100 python3 -m igevpp.cli bench --device cuda --ops geometry_lookup --match train kitti --json $OUT/lookup_${lib}_$SECONDS.json > $OUT/lookup_${lib}_$SECONDS.txt 2>&1; echo "$lib rc=$? at ${SECONDS}s"; grep -hE "^geometry" $OUT/lookup_${lib}_*.txt | tail -6 | cut -c1-150; done
cp .gpu_scratch/c64fbd8/_C*.so igev_ext/
for tool in memcheck racecheck initcheck; do
  [ $SECONDS -gt 500 ] && break
  extra=(); [ $tool = racecheck ] && extra=(--dtypes float32 bfloat16)
  api=(); [ $tool = initcheck ] && api=(--check-api-memory-access no)
  timeout $((585-SECONDS)) compute-sanitizer --tool $tool "${api[@]}" --error-exitcode 3 python3 scripts/sanitize_kernels.py --device cuda "${extra[@]}" > $OUT/sanitizer_$tool.txt 2>&1; echo "$tool rc=$? at ${SECONDS}s"; tail -1 $OUT/sanitizer_$tool.txt
done
echo total $SECONDS s
