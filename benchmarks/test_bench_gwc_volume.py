"""pytest-benchmark of gwc_volume, reference vs native, at the working points of igevpp.bench.

    python -m pytest benchmarks --benchmark-group-by=group --benchmark-columns=median,iqr,rounds

Groups pair the two implementations of each case and pass; `igev bench` prints
the same comparison as one table with speed-ups and peak memory.
"""

import pytest
import torch

from igevpp.bench import gwc_cases, gwc_runner, peak_mib

from conftest import DEVICES

CASES = [(device, case) for device in DEVICES for case in gwc_cases(device, quick=False)]


@pytest.mark.parametrize("implementation", ["reference", "native"])
@pytest.mark.parametrize("backward", [False, True], ids=["fwd", "fwd+bwd"])
@pytest.mark.parametrize("device,case", CASES,
                         ids=[f"{d}-{c.name}-{str(c.dtype).replace('torch.', '')}" for d, c in CASES])
def test_gwc_volume(benchmark, synchronized, device, case, implementation, backward):
    fn = gwc_runner(case, implementation, backward, device)
    benchmark.group = f"gwc_volume {device} {case.name} {case.dtype} {'fwd+bwd' if backward else 'fwd'}"
    benchmark.extra_info["shape"] = case.describe()
    if device == "cuda":
        benchmark.extra_info["peak_mib"] = peak_mib(fn, device)
    # The reference takes seconds at full size on the CPU: a few rounds, not pytest-benchmark's calibration.
    benchmark.pedantic(synchronized(fn, device), rounds=3, warmup_rounds=1)
