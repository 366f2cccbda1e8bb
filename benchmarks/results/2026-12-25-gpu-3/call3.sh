set -uo pipefail
export PYTHONUNBUFFERED=1 PYTHONPATH=$PWD:$PWD/python
cp .gpu_scratch/head/_C*.so igev_ext/
for tool in memcheck racecheck initcheck; do
  extra=(); [ $tool = racecheck ] && extra=(--dtypes float32 bfloat16)
  api=(); [ $tool = initcheck ] && api=(--check-api-memory-access no)
  timeout $((585-SECONDS)) compute-sanitizer --tool $tool "${api[@]}" --error-exitcode 3 python3 scripts/sanitize_kernels.py --device cuda "${extra[@]}" > $OUT/sanitizer_$tool.txt 2>&1; echo "$tool rc=$? at ${SECONDS}s"; tail -3 $OUT/sanitizer_$tool.txt
done
