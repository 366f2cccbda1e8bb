import pytest
import torch

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.fixture
def synchronized():
    """Wraps a callable so each timed call ends when its device work does."""
    def wrap(fn, device):
        if device != "cuda":
            return fn

        def timed():
            out = fn()
            torch.cuda.synchronize()
            return out
        return timed
    return wrap
