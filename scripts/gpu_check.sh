#!/usr/bin/env bash
# The one GPU job: build the extension with CUDA kernels, run the whole test
# suite (CUDA cases included) and the benchmarks, and write a report.
#   bash scripts/gpu_check.sh [REPORT_DIR]     (default: benchmarks/results/latest)
# Narrower runs (device time is scarce): SKIP_CMAKE / SKIP_TESTS (and verify) / SKIP_BENCH / SKIP_SANITIZER /
# SKIP_PROFILE=1,
# TEST_MARKERS (pytest -m, default "not slow": the CPU-only whole-network compile tests are CI's),
# TEST_SELECT (pytest -k, e.g. "cuda"), BENCH_ARGS (default "--full --compiled": the ops, torch.compile of
# their references, and the networks; e.g.
# "--ops geometry_lookup" for one op at its working points),
# VERIFY_ARGS (default "--quick --device cuda"), SANITIZER_TOOLS (default "memcheck racecheck initcheck"),
# RACECHECK_DTYPES (default "float32 bfloat16"),
# PREBUILT_LIBRARY (an igev_ext/_C*.so built elsewhere against this machine's torch and Python,
# e.g. by scripts/check_cuda_build.sh with IGEV_EXT_CUDA_LIBRARY_OUT: used, without installing,
# when it loads with CUDA kernels; else the usual build).
# Meant for the device machine (device tool: `run`), where $OUT collects the
# report; runs anywhere with a CUDA GPU.
set -uo pipefail
cd "$(dirname "$0")/.."
report=${1:-${OUT:-benchmarks/results/latest}}
mkdir -p "$report"
export PYTHONUNBUFFERED=1 MAX_JOBS=${MAX_JOBS:-16}
status=0

{
  echo "# igev_ext GPU check"
  echo "date: $(date -u +%Y-%m-%dT%H:%M:%SZ)"
  echo "commit: $(git rev-parse --short HEAD 2>/dev/null || echo unknown)$(git diff --quiet 2>/dev/null || echo ' (with uncommitted changes)')"
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | sed 's/^/gpu: /'
  python3 -c "import torch; print('torch:', torch.__version__, 'CUDA', torch.version.cuda)"
  nvcc --version | tail -1 | sed 's/^/nvcc: /'
} | tee "$report/environment.txt"

echo "== build" | tee "$report/build.log"
prebuilt_loads() {
  cp "$PREBUILT_LIBRARY" igev_ext/ &&
    PYTHONPATH=$PWD:$PWD/python python3 -c "import igev_ext, sys; b = igev_ext.backend(); print(b); sys.exit(not b.cuda_kernels)"
}
if [ -n "${PREBUILT_LIBRARY:-}" ] && prebuilt_loads >>"$report/build.log" 2>&1; then
  export PYTHONPATH=$PWD:$PWD/python${PYTHONPATH:+:$PYTHONPATH}
  echo "prebuilt library $(basename "$PREBUILT_LIBRARY") loads with CUDA kernels (not installed: PYTHONPATH)" >>"$report/build.log"
else
  rm -f igev_ext/_C*.so
  bash scripts/setup.sh >>"$report/build.log" 2>&1 || { status=1; tail -40 "$report/build.log"; exit 1; }
fi
tail -1 "$report/build.log"

if [ "${SKIP_CMAKE:-0}" != 1 ]; then
  echo "== CMake library build with CUDA kernels (log appended to build.log)"
  cmake_dir=$(mktemp -d)
  if cmake -S . -B "$cmake_dir" -DIGEV_EXT_WITH_CUDA=ON \
       -DCMAKE_PREFIX_PATH="$(python3 -c 'import torch; print(torch.utils.cmake_prefix_path)')" >>"$report/build.log" 2>&1 &&
     cmake --build "$cmake_dir" -j "$MAX_JOBS" >>"$report/build.log" 2>&1 &&
     IGEV_EXT_BACKEND=reference python3 -c "
import torch, igev_ext
torch.ops.load_library('$cmake_dir/libigev_ext.so')
l, r = torch.randn(2, 8, 3, 9, device='cuda'), torch.randn(2, 8, 3, 9, device='cuda')
torch.testing.assert_close(torch.ops.igev_ext.gwc_volume(l, r, 5, 4), igev_ext.reference.gwc_volume(l, r, 5, 4))
print('CMake CUDA library: loads and matches the reference')" 2>&1 | tee -a "$report/build.log"; then :; else
    status=1; echo "CMake CUDA build failed (see build.log)"; fi
fi

if [ "${SKIP_TESTS:-0}" != 1 ]; then
  echo "== tests"
  select=(-m "${TEST_MARKERS:-not slow}")
  [ -n "${TEST_SELECT:-}" ] && select+=(-k "$TEST_SELECT")
  python3 -m pytest tests "${select[@]}" -q -rfEs -p no:cacheprovider 2>&1 | tee "$report/tests.log" | grep -E "^(FAILED|ERROR)|passed|failed" | tail -25
  [ "${PIPESTATUS[0]}" -eq 0 ] || status=1

  echo "== igev verify (verify.txt)"
  python3 -m igev_ext.verify ${VERIFY_ARGS:---quick --device cuda} > "$report/verify.txt" 2>&1 || status=1
  tail -8 "$report/verify.txt"
fi

if [ "${SKIP_BENCH:-0}" != 1 ]; then
  echo "== benchmarks"
  python3 -m igevpp.cli bench --device cuda ${BENCH_ARGS:---full --compiled} --json "$report/bench.json" 2>&1 | tee "$report/bench.txt"
  [ "${PIPESTATUS[0]}" -eq 0 ] || status=1
fi
if [ "${SKIP_SANITIZER:-0}" != 1 ]; then
  echo "== compute-sanitizer (memcheck, racecheck, initcheck) on scripts/sanitize_kernels.py (sanitizer.txt)"
  for tool in ${SANITIZER_TOOLS:-memcheck racecheck initcheck}; do
    echo "=== $tool" >> "$report/sanitizer.txt"
    # racecheck replays every shared-memory access: fp32 and bf16 cover both tile widths in its time
    dtypes=(); [ "$tool" = racecheck ] && dtypes=(--dtypes ${RACECHECK_DTYPES:-float32 bfloat16})
    compute-sanitizer --tool "$tool" --error-exitcode 3 python3 scripts/sanitize_kernels.py --device cuda "${dtypes[@]}" \
      >> "$report/sanitizer.txt" 2>&1 || { status=1; echo "$tool: findings or failures (see sanitizer.txt)"; }
    tail -2 "$report/sanitizer.txt"
  done
fi

if [ "${SKIP_PROFILE:-0}" != 1 ]; then
  echo "== profiles: networks by op family, then kernels per op (benchmarks/profile_network.py, profile_ops.py: $report/profile.txt)"
  python3 benchmarks/profile_network.py --device cuda --backends native reference 2>&1 | grep -v "^USDT" | tee "$report/profile.txt"
  [ "${PIPESTATUS[0]}" -eq 0 ] || status=1
  python3 benchmarks/profile_ops.py --device cuda >> "$report/profile.txt" 2>&1 || status=1
  grep -E "^==|igev_ext|gwc|patch|correlation" "$report/profile.txt" | cut -c1-160 | head -30
fi
echo "== gpu_check exit status: $status"
exit $status
