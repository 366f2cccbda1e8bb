"""The CPU kernels' outputs and gradients bitwise as saved before the op-as-unit redesign (tests/golden_ops.py,
from commit b5c4e21): moving the ops' plumbing kept every bit."""

import pytest
import torch

import igev_ext

from golden_ops import GOLDEN, compute

pytestmark = pytest.mark.skipif(not igev_ext.backend().cpu_kernels, reason="needs the compiled library")


def test_every_op_is_bitwise_as_before_the_redesign():
    saved = torch.load(GOLDEN)
    now = compute()
    assert set(now) == set(saved)
    for key, (outputs, grads) in saved.items():
        got_outputs, got_grads = now[key]
        for kind, got, want in (("output", got_outputs, outputs), ("gradient", got_grads, grads)):
            assert len(got) == len(want), key
            for i, (a, b) in enumerate(zip(got, want)):
                assert a.dtype == b.dtype and a.shape == b.shape, (key, kind, i)
                assert torch.equal(a, b), f"{key} {kind} {i}: max difference {(a.double() - b.double()).abs().max()}"
