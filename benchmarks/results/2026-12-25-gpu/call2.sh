set -uo pipefail
cp .gpu_scratch/_C*.so igev_ext/
export PYTHONUNBUFFERED=1 PYTHONPATH=$PWD:$PWD/python TORCHINDUCTOR_CACHE_DIR=$(mktemp -d)
python3 -c "import igev_ext; print(igev_ext.backend())"; nvidia-smi --query-gpu=name --format=csv,noheader
timeout 100 compute-sanitizer --tool initcheck --check-api-memory-access no --error-exitcode 3 python3 scripts/sanitize_kernels.py --device cuda > $OUT/sanitizer-initcheck-kernels.txt 2>&1; echo "initcheck (device code) rc=$?"; tail -2 $OUT/sanitizer-initcheck-kernels.txt
timeout 90 python3 .gpu_scratch/mem_peak.py --case middlebury-F > $OUT/mem_peak.txt 2>&1; echo mempeak rc=$?; cat $OUT/mem_peak.txt | head -45
timeout $((380-SECONDS)) python3 -m igevpp.cli bench --device cuda --compiled --ops multi_range_volumes --json $OUT/multirange.json > $OUT/multirange.txt 2>&1; echo mr rc=$?; tail -12 $OUT/multirange.txt
