"""The argument fuzz (tests/fuzz_args.py): every op, every argument, wrong types and past-the-bound values,
each op in its own process. Zero crashes, zero hangs, and every call rejected with a ValueError or TypeError
whose message names the argument, by the public op and by torch.ops.igev_ext.<op> alike."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

import igev_ext
from igev_ext._registry import OPS

FUZZ = Path(__file__).with_name("fuzz_args.py")


@pytest.mark.skipif(not igev_ext.backend().cpu_kernels, reason="needs the compiled library")
@pytest.mark.parametrize("op", list(OPS))
def test_every_bad_argument_is_rejected_by_name(op):
    result = subprocess.run([sys.executable, str(FUZZ), op], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, f"the fuzz process ended with {result.returncode}: {result.stderr[-2000:]}"
    calls = [json.loads(line) for line in result.stdout.splitlines()]
    assert len(calls) >= 20 and {c["impl"] for c in calls} == {"op", "torch.ops"}
    wrong = [c for c in calls if c["outcome"] not in ("ValueError", "TypeError") or c["name"] not in c["message"]
             or not c["message"].startswith(op)]
    assert not wrong, "\n".join(f"{c['impl']} {c['argument']}={c['value']}: {c['outcome']}: {c['message']}"
                                for c in wrong[:20])
