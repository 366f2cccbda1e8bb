set -uo pipefail
cp .gpu_scratch/final/_C*.so igev_ext/
export PYTHONUNBUFFERED=1 PYTHONPATH=$PWD:$PWD/python TORCHINDUCTOR_CACHE_DIR=$(mktemp -d)
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader; python3 -c "import torch, igev_ext; print(torch.__version__, torch.version.cuda, igev_ext.backend())"; date -u; } | tee $OUT/environment.txt
timeout 150 python3 -m igevpp.cli bench --device cuda --full --match "B8 256x768" --json $OUT/train.json > $OUT/train.txt 2>&1; echo "bench rc=$?"; grep -E "^network" $OUT/train.txt | cut -c1-175
timeout $((225-SECONDS)) python3 .gpu_scratch/train_ab.py reference+nobm > $OUT/train_official_nobm.txt 2>&1; echo "official rc=$?"; grep RESULT $OUT/train_official_nobm.txt
echo total $SECONDS
