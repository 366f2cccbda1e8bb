"""context_upsample (docs/ops.md §5): native kernels against the official formula, a hand-computed case,
gradients, dispatcher integration, memory saved for backward and bad inputs."""

import re

import pytest
import torch
import torch.nn.functional as F

import igev_ext
from igev_ext import reference
from igev_ext.compat import context_upsample as compat_context_upsample

from helpers import assert_close


def official_context_upsample(disp_low, up_weights):
    """The official formula (core/submodule.py), factor 4: unfold, nearest interpolation, weighted sum."""
    b, c, h, w = disp_low.shape
    unfolded = F.unfold(disp_low.reshape(b, c, h, w), 3, 1, 1).reshape(b, -1, h, w)
    unfolded = F.interpolate(unfolded, (h * 4, w * 4), mode="nearest").reshape(b, 9, h * 4, w * 4)
    return (unfolded * up_weights).sum(dim=1, keepdim=True)


def inputs(batch, height, width, factor, dtype, device, generator):
    disp_low = (torch.randn(batch, 1, height, width, generator=generator, dtype=torch.float64) * 20).to(device, dtype)
    logits = torch.randn(batch, 9, factor * height, factor * width, generator=generator, dtype=torch.float64)
    return disp_low, torch.softmax(logits, dim=1).to(device, dtype)


def test_reference_equals_the_official_formula(generator):
    """Values and gradients bitwise (the backward sums each fine block's gradients in the official order)."""
    disp_low, up_weights = (t.requires_grad_() for t in inputs(2, 5, 7, 4, torch.float32, "cpu", generator))
    out, expected = reference.context_upsample(disp_low, up_weights), official_context_upsample(disp_low, up_weights)
    assert torch.equal(out, expected)
    grad = torch.randn(out.shape, generator=generator)
    got = torch.autograd.grad(out, (disp_low, up_weights), grad)
    official = torch.autograd.grad(expected, (disp_low, up_weights), grad)
    assert all(torch.equal(g, e) for g, e in zip(got, official))


def test_hand_computed_case(device):
    disp_low = torch.tensor([[[[1.0, 2.0], [3.0, 4.0]]]], device=device)
    up_weights = torch.zeros(1, 9, 4, 4, device=device)
    up_weights[0, 4] = 1.0                 # the centre: each fine pixel copies its coarse pixel
    up_weights[0, 5, 0, 0] = 10.0          # pixel (0, 0) also reads its right neighbour 10 times
    up_weights[0, 0, 3, 3] = 100.0         # pixel (3, 3) (coarse (1, 1)) reads its upper-left neighbour
    up_weights[0, 8, 3, 3] = 1000.0        # ... and its lower-right one, outside: zero
    expected = torch.tensor([[1.0, 1, 2, 2], [1, 1, 2, 2], [3, 3, 4, 4], [3, 3, 4, 4]], device=device)
    expected[0, 0] += 10 * 2.0
    expected[3, 3] += 100 * 1.0
    assert torch.equal(igev_ext.context_upsample(disp_low, up_weights)[0, 0], expected)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.float16, torch.bfloat16])
@pytest.mark.parametrize("shape", [(2, 5, 7, 4), (1, 1, 1, 4), (3, 2, 9, 1), (1, 4, 3, 3)])
def test_forward_and_backward_match_the_reference(shape, dtype, device, generator):
    disp_low, up_weights = (t.requires_grad_() for t in inputs(*shape, dtype, device, generator))
    out = igev_ext.context_upsample(disp_low, up_weights)
    grad = torch.randn(out.shape, generator=generator, dtype=torch.float64).to(device, dtype)
    grads = torch.autograd.grad(out, (disp_low, up_weights), grad)
    exact = [t.detach().double().requires_grad_() for t in (disp_low, up_weights)]
    expected = reference.context_upsample(*exact)
    expected_grads = torch.autograd.grad(expected, exact, grad.double())
    assert out.dtype == dtype and out.shape == expected.shape
    assert_close(out, expected, dtype)
    for g, e in zip(grads, expected_grads):
        assert g.dtype == dtype
        assert_close(g, e, dtype)


def test_non_contiguous_and_mixed_dtype_inputs(device, generator):
    disp_low, up_weights = inputs(2, 3, 5, 4, torch.float32, device, generator)
    strided = torch.empty(2, 1, 3, 10, device=device)[..., ::2]
    strided.copy_(disp_low)
    channels_last = up_weights.to(memory_format=torch.channels_last)
    torch.testing.assert_close(igev_ext.context_upsample(strided, channels_last),
                               reference.context_upsample(disp_low, up_weights))
    with pytest.raises(TypeError, match="disp_low and up_weights must have the same dtype, got torch.float16 and "
                                        "torch.float32"):
        igev_ext.context_upsample(disp_low.half(), up_weights)
    mixed = igev_ext.compat.context_upsample(disp_low.half(), up_weights)  # promoted, as the official product
    assert mixed.dtype == torch.float32
    torch.testing.assert_close(mixed, reference.context_upsample(disp_low.half().float(), up_weights))


def test_empty_batch(device):
    out = igev_ext.context_upsample(torch.empty(0, 1, 3, 4, device=device), torch.empty(0, 9, 12, 16, device=device))
    assert out.shape == (0, 1, 12, 16)


@pytest.mark.parametrize("low,high", [((0, 5), (0, 20)), ((3, 0), (12, 0)), ((0, 0), (0, 0))])
def test_empty_rows_or_columns_keep_the_other_sides_factor(low, high, device):
    disp_low = torch.zeros(2, 1, *low, device=device, requires_grad=True)
    up_weights = torch.zeros(2, 9, *high, device=device, requires_grad=True)
    for op in (igev_ext.context_upsample, reference.context_upsample, torch.ops.igev_ext.context_upsample):
        out = op(disp_low, up_weights)
        assert out.shape == (2, 1, *high)
        grads = torch.autograd.grad(out.sum(), (disp_low, up_weights), allow_unused=True)
        assert [tuple(g.shape) for g in grads] == [tuple(disp_low.shape), tuple(up_weights.shape)]
    message = "up_weights of shape (2, 9, 0, 4) must be empty in H and W for disp_low of shape (2, 1, 0, 0)"
    for op in (igev_ext.context_upsample, reference.context_upsample, torch.ops.igev_ext.context_upsample):
        with pytest.raises(ValueError, match=re.escape(message)):
            op(torch.zeros(2, 1, 0, 0, device=device), torch.zeros(2, 9, 0, 4, device=device))
        with pytest.raises(ValueError, match="must be a whole multiple f >= 1"):
            op(torch.zeros(2, 1, 0, 5, device=device), torch.zeros(2, 9, 0, 18, device=device))


def test_gradcheck_opcheck_compile_repeatable(device, generator):
    disp_low, up_weights = (t.requires_grad_() for t in inputs(2, 3, 4, 2, torch.float64, device, generator))
    assert torch.autograd.gradcheck(igev_ext.context_upsample, (disp_low, up_weights))
    single = [t.detach().float().requires_grad_() for t in (disp_low, up_weights)]
    torch.library.opcheck(torch.ops.igev_ext.context_upsample.default, tuple(single))
    compiled = torch.compile(lambda d, w: igev_ext.context_upsample(d, w).square().sum(), fullgraph=True)
    value = compiled(*single)
    torch.testing.assert_close(value, igev_ext.context_upsample(*single).square().sum())
    first, second = (torch.autograd.grad(igev_ext.context_upsample(*single).square().sum(), single) for _ in range(2))
    assert all(torch.equal(a, b) for a, b in zip(first, second))


def test_backward_saves_only_the_inputs(device, generator):
    disp_low, up_weights = (t.requires_grad_() for t in inputs(2, 8, 8, 4, torch.float32, device, generator))

    def saved_bytes(fn):
        saved = []
        with torch.autograd.graph.saved_tensors_hooks(lambda t: saved.append(t) or t, lambda t: t):
            fn(disp_low, up_weights)
        return sum(t.numel() * t.element_size() for t in saved)

    inputs_bytes = sum(t.numel() * t.element_size() for t in (disp_low, up_weights))
    assert saved_bytes(igev_ext.context_upsample) == inputs_bytes
    assert saved_bytes(compat_context_upsample) == inputs_bytes
    assert saved_bytes(official_context_upsample) > inputs_bytes  # the [B, 9, 4h, 4w] unfolded disparity too


def test_nan_propagates_like_the_reference(device, generator):
    disp_low, up_weights = inputs(1, 3, 3, 4, torch.float32, device, generator)
    disp_low[0, 0, 1, 1] = float("nan")
    native, expected = igev_ext.context_upsample(disp_low, up_weights), reference.context_upsample(disp_low, up_weights)
    assert torch.equal(torch.isnan(native), torch.isnan(expected)) and torch.isnan(native).any()


BAD = [
    ("disp rank", lambda d, w: (d[0], w), ValueError, r"disp_low must be \[B, 1, h, w\], got shape \(1, 3, 4\)"),
    ("disp channels", lambda d, w: (d.repeat(1, 2, 1, 1), w), ValueError, "disp_low must be"),
    ("weights channels", lambda d, w: (d, w[:, :8]), ValueError, r"up_weights must be \[B, 9, f\*h, f\*w\]"),
    ("not a multiple", lambda d, w: (d, w[..., :-1]), ValueError, "must be a whole multiple f >= 1"),
    ("different factors", lambda d, w: (d, w[:, :, :6]), ValueError, "must be a whole multiple f >= 1"),
    ("integer dtype", lambda d, w: (d.long(), w), TypeError, "disp_low must be a floating-point tensor"),
    ("batch", lambda d, w: (d.repeat(2, 1, 1, 1), w), ValueError, "up_weights must be"),
]


@pytest.mark.parametrize("case", BAD, ids=[c[0] for c in BAD])
def test_bad_inputs_raise(case):
    _, change, error, message = case
    args = change(torch.zeros(1, 1, 3, 4), torch.zeros(1, 9, 12, 16))
    for op in (igev_ext.context_upsample, reference.context_upsample):
        with pytest.raises(error, match=message):
            op(*args)


def test_native_op_checks_too():
    with pytest.raises(ValueError, match="must be a whole multiple f >= 1"):
        torch.ops.igev_ext.context_upsample(torch.zeros(1, 1, 3, 4), torch.zeros(1, 9, 12, 15))
