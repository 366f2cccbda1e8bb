"""pytest-benchmark of every op, reference vs native, at the working points of igevpp.bench.

    python -m pytest benchmarks --benchmark-group-by=group --benchmark-columns=median,iqr,rounds

Groups pair the two implementations of each op, case and pass; `igev bench` prints
the same comparison as one table with speed-ups and peak memory.
"""

import pytest

from igev_ext.bench import peak_mib
from igevpp.bench import cases

from conftest import DEVICES

CASES = [(device, case, backward) for device in DEVICES for case in cases(device, "full")
         for backward in getattr(case, "backward", (False, True))]


def case_id(device, case, backward):
    return f"{case.op}-{device}-{case.name}-{str(case.dtype).replace('torch.', '')}-{'fwd+bwd' if backward else 'fwd'}"


@pytest.mark.parametrize("implementation", ["reference", "native"])
@pytest.mark.parametrize("device,case,backward", CASES, ids=[case_id(*c) for c in CASES])
def test_op(benchmark, synchronized, device, case, backward, implementation):
    fn = case.runner(implementation, backward, device)
    benchmark.group = case_id(device, case, backward)
    benchmark.extra_info["shape"] = case.describe()
    if device == "cuda":
        benchmark.extra_info["peak_mib"] = peak_mib(fn, device)
    # The reference takes seconds at full size on the CPU: a few rounds, not pytest-benchmark's calibration.
    benchmark.pedantic(synchronized(fn, device), rounds=3, warmup_rounds=1)
