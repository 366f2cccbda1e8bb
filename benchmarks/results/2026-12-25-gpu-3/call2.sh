set -uo pipefail
export PYTHONUNBUFFERED=1 PYTHONPATH=$PWD:$PWD/python TORCHINDUCTOR_CACHE_DIR=$(mktemp -d)
cp .gpu_scratch/head/_C*.so igev_ext/
python3 -c "import torch, igev_ext; print(torch.__version__, igev_ext.backend())"; date -u
timeout 330 python3 -m pytest tests -m "not slow" -k "cuda or captured or host_syncs or reduce_overhead or past_2_pow" -q -rfEs -p no:cacheprovider -x > $OUT/tests.log 2>&1; echo "tests rc=$?"; grep -E "^(FAILED|ERROR)|passed|failed" $OUT/tests.log | tail -15
for lib in head final; do cp .gpu_scratch/$lib/_C*.so igev_ext/; timeout $(( (580-SECONDS)/2 )) python3 -m igevpp.cli bench --device cuda --ops geometry_lookup --match train --json $OUT/lookup_$lib.json > $OUT/lookup_$lib.txt 2>&1; echo "$lib rc=$?"; grep -E "^geometry" $OUT/lookup_$lib.txt | cut -c1-150; done
echo total $SECONDS s
