"""scripts/sanitize_kernels.py, compute-sanitizer's workload, on the CPU kernels: every targeted case and
every registry op's verify cases agree with the float64 references, and a wrong kernel is reported."""

import importlib.util
from pathlib import Path

import pytest

import igev_ext
from igev_ext import verify

_PATH = Path(__file__).resolve().parents[1] / "scripts" / "sanitize_kernels.py"
_SPEC = importlib.util.spec_from_file_location("sanitize_kernels", _PATH)
sanitize_kernels = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(sanitize_kernels)
pytestmark = pytest.mark.skipif(not igev_ext.backend().cpu_kernels, reason="needs the compiled library")


def test_the_workload_passes_on_the_cpu_kernels(capsys):
    assert sanitize_kernels.main(["--device", "cpu", "--dtypes", "float32", "float64"]) == 0
    assert capsys.readouterr().out.strip().endswith("registry cases of 8 ops, 0 failures")


def test_a_wrong_op_fails_the_workload(monkeypatch, capsys):
    """A 1 % error in gwc_volume (the targeted part) and in context_upsample (the registry part)."""
    gwc_volume, context_upsample = igev_ext.gwc_volume, igev_ext.context_upsample
    monkeypatch.setattr(igev_ext, "gwc_volume", lambda *args: gwc_volume(*args) * 1.01)
    monkeypatch.setattr(verify._Native, "context_upsample", staticmethod(lambda *args: context_upsample(*args) * 1.01))
    assert sanitize_kernels.main(["--device", "cpu", "--dtypes", "float64", "--verify-cases", "1"]) == 1
    lines = capsys.readouterr().out.splitlines()
    assert sum(line.startswith("FAIL shape") for line in lines) == len(sanitize_kernels.SHAPES)  # gwc, each shape
    assert any(line.startswith("FAIL context_upsample seed 1 float64") for line in lines)
    assert not any(line.startswith(("FAIL gwc_volume", "FAIL patch_volume")) for line in lines)
