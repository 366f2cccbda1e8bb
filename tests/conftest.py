import os

# Every native op fills its outputs with NaN before its kernel runs (csrc/output_tensor.h),
# so an element a kernel fails to write shows up as NaN in the comparisons.
os.environ.setdefault("IGEV_EXT_POISON_OUTPUTS", "1")

import pytest  # noqa: E402
import torch  # noqa: E402

DEVICES = [
    "cpu",
    pytest.param("cuda", marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")),
]


@pytest.fixture(params=DEVICES)
def device(request):
    return torch.device(request.param)


@pytest.fixture
def generator():
    return torch.Generator().manual_seed(20261212)


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "slow: CPU-heavy whole-network torch.compile tests (minutes); the GPU job deselects them "
        "(scripts/gpu_check.sh), CI runs them")


try:  # the property tests' profiles (tests/test_properties.py); hypothesis is a test extra
    from hypothesis import settings as _hypothesis_settings
except ImportError:
    pass
else:
    # ci: bounded and derandomized (the same examples every run); long: a deeper search, by hand.
    _hypothesis_settings.register_profile("ci", max_examples=150, deadline=None, derandomize=True, database=None)
    _hypothesis_settings.register_profile("long", max_examples=1000, deadline=None)
    _hypothesis_settings.load_profile("ci")
