"""The igev console command: `igev bench` prints its table and writes JSON a machine can read."""

import json
import os
import subprocess
import sys

import pytest
import torch

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_bench_quick_json(tmp_path):
    out = tmp_path / "bench.json"
    result = subprocess.run([sys.executable, "-m", "igevpp", "bench", "--quick", "--device", "cpu", "--json", str(out)],
                            cwd=REPO, capture_output=True, text=True, check=True)
    assert "speedup" in result.stdout and "gwc_volume" in result.stdout and "multi_range_volumes" in result.stdout
    report = json.loads(out.read_text())
    assert report["environment"]["device"] == "cpu" and report["environment"]["torch"]
    rows = report["rows"]
    ops = ("gwc_volume", "multi_range_volumes", "geometry_lookup")
    assert {(r["op"], r["pass"]) for r in rows} == {(op, p) for op in ops for p in ("fwd", "fwd+bwd")} | {
        ("network", "infer")}
    for row in rows:
        assert row["reference_ms"] > 0 and row["native_ms"] > 0
        assert abs(row["speedup"] - row["reference_ms"] / row["native_ms"]) < 1e-9
        assert row["max_abs_err"] < 1e-2  # native and reference agree on the benchmark inputs


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the refusal on a machine without a GPU")
def test_bench_refuses_cuda_without_a_gpu():
    result = subprocess.run([sys.executable, "-m", "igevpp", "bench", "--device", "cuda"], cwd=REPO,
                            capture_output=True, text=True)
    assert result.returncode == 2 and "no CUDA GPU" in result.stderr


def test_igev_verify_command():
    result = subprocess.run([sys.executable, "-m", "igevpp.cli", "verify", "--quick", "--device", "cpu", "--ops",
                             "gwc_volume"], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "gwc_volume" in result.stdout and " PASS" in result.stdout
