"""Randomized differential tests: every op's native forward and backward against float64 reference
math over seeded random cases (W < D, W = 1, H = 1, odd sizes, B > 1, contiguous / channels-last /
strided inputs, every float dtype: the seed picks the dtype). A failure names its seed; replay it with
``python -m igev_ext.verify --seed N --cases 1 --ops OP``."""

import json

import pytest
import torch

from igev_ext import verify

SEEDS_PER_OP = 24  # six of each dtype


@pytest.mark.parametrize("op", sorted(verify.OPS))
def test_native_matches_float64_reference_on_random_cases(op, device):
    report = verify.OpReport(op, device.type)
    for seed in range(1000, 1000 + SEEDS_PER_OP):
        verify.check_differential(op, device, seed, report)
    assert report.cases >= SEEDS_PER_OP * 3 // 4  # cases the reference can evaluate (not W = 1 lookups)
    assert report.passed, "\n".join(report.failures)


@pytest.mark.parametrize("op", sorted(verify.OPS))
def test_structure_gradcheck_opcheck_repeatable_deterministic(op, device):
    report = verify.OpReport(op, device.type)
    verify.check_structure(op, device, 7, report)
    assert report.passed, "\n".join(report.failures)


def test_verify_catches_a_wrong_kernel(monkeypatch):
    correct = verify._Native.gwc_volume
    monkeypatch.setattr(verify._Native, "gwc_volume", staticmethod(lambda l, r, d, g: correct(l, r, d, g) * 1.001))
    report = verify.verify_op("gwc_volume", torch.device("cpu"), 0, 2)
    assert not report.passed and "seed 0" in report.failures[0] and "output 0 error 1.00e-03" in report.failures[0]


def test_verify_command_quick_json(tmp_path, capsys):
    path = tmp_path / "verify.json"
    assert verify.main(["--quick", "--device", "cpu", "--ops", "corr_lookup", "patch_volume",
                        "--json", str(path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert any(line.startswith("corr_lookup") and " PASS" in line for line in lines)
    reports = json.loads(path.read_text())["reports"]
    assert [(r["op"], r["device"], r["passed"]) for r in reports] == [("corr_lookup", "cpu", True),
                                                                      ("patch_volume", "cpu", True)]
