"""gwc_volume: the native kernels against the reference and float64 math (docs/ops.md §1)."""

import re

import pytest
import torch

import igev_ext
from igev_ext import reference

from helpers import TOLERANCES, assert_close, features

# (B, C, H, W, D, G): W < D, W = 1, C = G, B > 1, odd sizes, Cg > 16 (several channel chunks), and the
# CUDA kernels' vector paths: W % 4 == 0 (4-wide rows) and W % 8 == 0 (16-byte runs of 2-byte outputs),
# with partial pixel and disparity tiles.
SHAPES = [
    (1, 8, 3, 5, 7, 4),
    (1, 8, 2, 12, 5, 2),
    (2, 16, 3, 72, 70, 4),
    (2, 12, 4, 17, 6, 3),
    (2, 16, 3, 9, 20, 8),
    (1, 4, 2, 1, 3, 4),
    (3, 6, 1, 130, 70, 6),
    (1, 40, 2, 33, 9, 2),
    (2, 96, 3, 41, 48, 8),
]

def oracle(left, right, max_disp, num_groups):
    """float64 formula, independent of the reference's loop: shift right by d, multiply, group-mean."""
    left, right = left.double().cpu(), right.double().cpu()
    batch, channels, height, width = left.shape
    volume = torch.zeros(batch, num_groups, max_disp, height, width, dtype=torch.float64)
    for d in range(min(max_disp, width)):
        shifted = torch.zeros_like(right)
        shifted[..., d:] = right[..., : width - d]
        product = (left * shifted).reshape(batch, num_groups, channels // num_groups, height, width)
        volume[:, :, d, :, d:] = product.mean(dim=2)[..., d:]
    return volume


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("dtype", list(TOLERANCES))
def test_forward_matches_oracle(shape, dtype, device, generator):
    left, right = features(shape, dtype, device, generator)
    max_disp, num_groups = shape[4], shape[5]
    volume = igev_ext.gwc_volume(left, right, max_disp, num_groups)
    assert volume.shape == (shape[0], num_groups, max_disp, shape[2], shape[3])
    assert volume.dtype == dtype and volume.device == left.device and volume.is_contiguous()
    expected = oracle(left, right, max_disp, num_groups)
    assert_close(volume, expected, dtype)
    width = shape[3]
    for d in range(max_disp):  # exact zeros where w < d
        assert torch.all(volume[:, :, d, :, : min(d, width)] == 0)


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("dtype", list(TOLERANCES))
def test_backward_matches_reference(shape, dtype, device, generator):
    left, right = features(shape, dtype, device, generator)
    max_disp, num_groups = shape[4], shape[5]
    grad = torch.randn(shape[0], num_groups, max_disp, shape[2], shape[3], generator=generator,
                       dtype=torch.float64)
    left64, right64 = (t.detach().double().cpu().requires_grad_() for t in (left, right))
    expected = torch.autograd.grad(reference.gwc_volume(left64, right64, max_disp, num_groups),
                                   (left64, right64), grad)
    left.requires_grad_(), right.requires_grad_()
    volume = igev_ext.gwc_volume(left, right, max_disp, num_groups)
    actual = torch.autograd.grad(volume, (left, right), grad.to(device, dtype))
    for name, a, e in zip(("left", "right"), actual, expected):
        assert a.dtype == dtype and a.shape == e.shape, name
        assert_close(a, e, dtype)


@pytest.mark.parametrize("shape", SHAPES)
def test_reference_matches_oracle(shape, generator):
    left, right = features(shape, torch.float64, "cpu", generator)
    assert_close(reference.gwc_volume(left, right, shape[4], shape[5]), oracle(left, right, shape[4], shape[5]),
                 torch.float64)


def test_hand_computed_case(device):
    # C = 2, one group: V[d, w] = (L0[w] R0[w-d] + L1[w] R1[w-d]) / 2.
    left = torch.tensor([[[[1.0, 2.0, 3.0]], [[4.0, 5.0, 6.0]]]], device=device)
    right = torch.tensor([[[[1.0, 0.5, -1.0]], [[2.0, -2.0, 1.0]]]], device=device)
    expected = torch.tensor([[4.5, -4.5, 1.5],    # d = 0: (1*1+4*2)/2, (2*.5-5*2)/2, (3*-1+6*1)/2
                             [0.0, 6.0, -5.25],   # d = 1: w=1 (2*1+5*2)/2, w=2 (3*.5-6*2)/2
                             [0.0, 0.0, 7.5],     # d = 2: w=2 (3*1+6*2)/2
                             [0.0, 0.0, 0.0]])    # d = 3 >= W
    volume = igev_ext.gwc_volume(left, right, 4, 1)
    torch.testing.assert_close(volume[0, 0, :, 0, :].cpu(), expected, rtol=0, atol=1e-6)


def test_fp16_accumulates_in_fp32(device):
    # 12 products of 62500 each: a float16 running sum overflows, the mean (62500) does not.
    left = torch.full((1, 12, 1, 4), 250.0, dtype=torch.float16, device=device)
    volume = igev_ext.gwc_volume(left, left.clone(), 2, 1)
    assert torch.isfinite(volume).all()
    expected = torch.tensor(62500.0, dtype=torch.float16)  # 62496 after rounding to fp16
    assert torch.all(volume[0, 0, 0].cpu() == expected)
    assert torch.all(volume[0, 0, 1, :, 1:].cpu() == expected)


@pytest.mark.parametrize("layout", ["channels_last", "transposed", "sliced"])
def test_non_contiguous_inputs(layout, device, generator):
    left, right = features((2, 8, 5, 23), torch.float32, device, generator)
    if layout == "channels_last":
        left, right = left.to(memory_format=torch.channels_last), right.to(memory_format=torch.channels_last)
    elif layout == "transposed":
        left, right = left.transpose(2, 3).contiguous().transpose(2, 3), right.transpose(2, 3).contiguous().transpose(2, 3)
    else:
        left, right = left[..., 1:-2], right[..., 1:-2]
    assert not left.is_contiguous()
    left.requires_grad_(), right.requires_grad_()
    volume = igev_ext.gwc_volume(left, right, 12, 4)
    assert volume.is_contiguous()
    assert_close(volume, oracle(left.detach(), right.detach(), 12, 4), torch.float32)
    grad = torch.randn_like(volume)
    actual = torch.autograd.grad(volume, (left, right), grad)
    expected = torch.autograd.grad(reference.gwc_volume(left, right, 12, 4), (left, right), grad)
    for a, e in zip(actual, expected):
        assert_close(a, e, torch.float32)


@pytest.mark.parametrize("shape", [(0, 8, 4, 6), (2, 8, 0, 6), (2, 8, 4, 0)])
def test_empty_inputs(shape, device):
    left = torch.randn(shape, device=device, requires_grad=True)
    right = torch.randn(shape, device=device, requires_grad=True)
    volume = igev_ext.gwc_volume(left, right, 5, 4)
    assert volume.shape == (shape[0], 4, 5, shape[2], shape[3])
    grads = torch.autograd.grad(volume.sum(), (left, right))
    assert grads[0].shape == shape and grads[1].shape == shape


def test_gradcheck_float64(device, generator):
    left, right = features((2, 6, 2, 7), torch.float64, device, generator)
    left.requires_grad_(), right.requires_grad_()
    assert torch.autograd.gradcheck(lambda l, r: igev_ext.gwc_volume(l, r, 9, 3), (left, right))


def test_opcheck(device, generator):
    left, right = features((2, 8, 3, 11), torch.float32, device, generator)
    torch.library.opcheck(torch.ops.igev_ext.gwc_volume.default,
                          (left.requires_grad_(), right.requires_grad_(), 6, 4))
    grad = torch.randn(2, 4, 6, 3, 11, device=device)
    torch.library.opcheck(torch.ops.igev_ext.gwc_volume_backward.default,
                          (grad, left.detach(), right.detach(), 6, 4))


def test_torch_compile_fullgraph(device, generator):
    left, right = features((1, 8, 3, 10), torch.float32, device, generator)
    left.requires_grad_(), right.requires_grad_()

    def cost(l, r):
        return (igev_ext.gwc_volume(l * 2.0, r, 7, 2).relu() ** 2).sum()

    compiled = torch.compile(cost, fullgraph=True)
    eager_value = cost(left, right)
    eager_grads = torch.autograd.grad(eager_value, (left, right))
    compiled_value = compiled(left, right)
    compiled_grads = torch.autograd.grad(compiled_value, (left, right))
    torch.testing.assert_close(compiled_value, eager_value)
    for c, e in zip(compiled_grads, eager_grads):
        torch.testing.assert_close(c, e)


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_backward_is_bitwise_repeatable(dtype, device, generator):
    left, right = features((2, 16, 4, 37), dtype, device, generator)
    left.requires_grad_(), right.requires_grad_()
    grad = torch.randn(2, 4, 24, 4, 37, generator=generator).to(device, dtype)
    first = torch.autograd.grad(igev_ext.gwc_volume(left, right, 24, 4), (left, right), grad)
    second = torch.autograd.grad(igev_ext.gwc_volume(left, right, 24, 4), (left, right), grad)
    for a, b in zip(first, second):
        assert torch.equal(a, b)


def test_compat_build_gwc_volume(device, generator):
    from igev_ext.compat import build_gwc_volume

    left, right = features((1, 8, 3, 12), torch.float32, device, generator)
    torch.testing.assert_close(build_gwc_volume(left, right, 10, 4), reference.gwc_volume(left, right, 10, 4))


BAD_INPUTS = [
    # (description, left shape, right shape, dtype, max_disp, num_groups, exception, message fragment)
    ("rank 3", (8, 4, 6), (8, 4, 6), torch.float32, 4, 2, ValueError, "left must be [B, C, H, W], got shape (8, 4, 6)"),
    ("shapes differ", (1, 8, 4, 6), (1, 8, 4, 5), torch.float32, 4, 2, ValueError, "(1, 8, 4, 6) and (1, 8, 4, 5)"),
    ("groups do not divide", (1, 6, 4, 6), (1, 6, 4, 6), torch.float32, 4, 4, ValueError, "C = 6 must be a positive multiple of num_groups = 4"),
    ("max_disp 0", (1, 8, 4, 6), (1, 8, 4, 6), torch.float32, 0, 2, ValueError, "max_disp must be a positive int, got 0"),
    ("num_groups 0", (1, 8, 4, 6), (1, 8, 4, 6), torch.float32, 4, 0, ValueError, "num_groups must be a positive int, got 0"),
    ("integer dtype", (1, 8, 4, 6), (1, 8, 4, 6), torch.int32, 4, 2, TypeError, "must be a floating-point tensor (float16, bfloat16, float32 or float64), got dtype torch.int32"),
]


@pytest.mark.parametrize("case", BAD_INPUTS, ids=[c[0] for c in BAD_INPUTS])
def test_bad_inputs_raise(case, device):
    _, left_shape, right_shape, dtype, max_disp, num_groups, error, message = case
    left = torch.ones(left_shape, dtype=dtype, device=device)
    right = torch.ones(right_shape, dtype=dtype, device=device)
    for op in (igev_ext.gwc_volume, reference.gwc_volume):
        with pytest.raises(error, match=pytest.importorskip("re").escape(message)):
            op(left, right, max_disp, num_groups)


def test_mismatched_dtype_and_device_raise():
    left = torch.ones(1, 8, 4, 6)
    with pytest.raises(TypeError, match="same dtype, got torch.float32 and torch.float64"):
        igev_ext.gwc_volume(left, left.double(), 4, 2)
    with pytest.raises(ValueError, match="same device, got cpu and meta"):
        igev_ext.gwc_volume(left, left.to("meta"), 4, 2)


@pytest.mark.parametrize("case", BAD_INPUTS, ids=[c[0] for c in BAD_INPUTS])
def test_native_op_checks_too(case):
    """Callers of torch.ops.igev_ext directly (C++ users, too) get the public op's error and message."""
    _, left_shape, right_shape, dtype, max_disp, num_groups, error, message = case
    with pytest.raises(error, match=re.escape(message)):
        torch.ops.igev_ext.gwc_volume(torch.ones(left_shape, dtype=dtype), torch.ones(right_shape, dtype=dtype),
                                      max_disp, num_groups)


def test_volume_past_2_pow_31_elements(device):
    """int64 offsets: a bfloat16 volume of 2^31 + 2^23 elements (4.3 GB), checked at its far end."""
    batch, groups, height, width, max_disp = 1, 8, 64, 1024, 4112
    assert batch * groups * max_disp * height * width > 2**31
    generator = torch.Generator().manual_seed(7)
    left = torch.randn(batch, groups, height, width, generator=generator).to(device, torch.bfloat16)
    right = torch.randn(batch, groups, height, width, generator=generator).to(device, torch.bfloat16)
    volume = igev_ext.gwc_volume(left, right, max_disp, groups)
    # The last group's slices d < W (past element 2^31), a slice d >= W, and the last element.
    g, d = groups - 1, width - 5
    expected = (left[0, g, :, d:].float() * right[0, g, :, : width - d].float()).to(torch.bfloat16)
    assert torch.equal(volume[0, g, d, :, d:], expected)
    assert torch.all(volume[0, g, d, :, :d] == 0)
    assert torch.all(volume[0, g, width + 3] == 0) and volume[0, g, -1, -1, -1].item() == 0
    del volume


def test_nan_and_inf_propagate_like_the_reference(device, generator):
    left, right = features((2, 8, 3, 11), torch.float32, device, generator)
    left[0, 1, 1, 4] = float("nan")
    right[1, 5, 2, 2] = float("inf")
    volume = igev_ext.gwc_volume(left, right, 6, 4)
    expected = reference.gwc_volume(left, right, 6, 4)
    torch.testing.assert_close(volume, expected, equal_nan=True)
    assert torch.isnan(volume[0, 0, :5, 1, 4]).all() and torch.all(volume[0, 0, 5, 1, :5] == 0)
