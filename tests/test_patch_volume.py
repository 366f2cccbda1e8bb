"""patch_volume / multi_range_volumes: the fused kernels against the reference (docs/ops.md §2)."""

import re

import pytest
import torch

import igev_ext
from igev_ext import reference

from helpers import TOLERANCES, assert_close, features

# (B, C, H, W, G, ranges, O): the IGEV++ ranges with W < 192 and W % 4 != 0, B > 1; other patch sizes
# (the CUDA gather's rows of four for k = 2, 4, 8, single rows for k = 3, 5); O != G; Cg > 16; four ranges.
CASES = [
    (2, 16, 3, 37, 8, (48, 96, 192), 8),
    (1, 8, 2, 50, 8, (48, 96, 192), 8),
    (2, 12, 2, 13, 4, (4, 12, 20), 5),
    (1, 40, 2, 9, 2, (3, 6), 3),
    (3, 8, 1, 1, 8, (8, 16, 32), 8),
    (1, 8, 2, 70, 4, (5, 10, 40), 3),
    (1, 8, 2, 19, 2, (3, 6, 12, 24), 2),
]


def make_weights(case, dtype, device, generator):
    _, _, _, _, groups, ranges, out_channels = case
    return [torch.randn(out_channels, groups, value // ranges[0], 1, 1, generator=generator, dtype=torch.float64)
            .to(device, dtype) for value in ranges[1:]]


def reference_outputs(left, right, weights, ranges, groups, grads=None):
    """float64 reference on the CPU: outputs, and (with grads) the gradients of features and weights."""
    inputs = [t.detach().double().cpu().requires_grad_() for t in (left, right, *weights)]
    outputs = reference.multi_range_volumes(inputs[0], inputs[1], inputs[2:], ranges, groups)
    if grads is None:
        return outputs
    return outputs, torch.autograd.grad(outputs, inputs, [g.double().cpu() for g in grads])


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("dtype", list(TOLERANCES))
def test_forward_matches_reference(case, dtype, device, generator):
    left, right = features(case, dtype, device, generator)
    weights = make_weights(case, dtype, device, generator)
    groups, ranges = case[4], case[5]
    outputs = igev_ext.multi_range_volumes(left, right, weights, ranges, groups)
    expected = reference_outputs(left, right, weights, ranges, groups)
    assert len(outputs) == len(ranges)
    for out, exp in zip(outputs, expected):
        assert out.shape == exp.shape and out.dtype == dtype and out.is_contiguous()
        assert_close(out, exp, dtype, tolerance=4 * TOLERANCES[dtype])


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("dtype", list(TOLERANCES))
def test_backward_matches_reference(case, dtype, device, generator):
    left, right = features(case, dtype, device, generator)
    weights = [w.requires_grad_() for w in make_weights(case, dtype, device, generator)]
    left.requires_grad_(), right.requires_grad_()
    groups, ranges = case[4], case[5]
    outputs = igev_ext.multi_range_volumes(left, right, weights, ranges, groups)
    grads = [torch.randn(o.shape, generator=generator, dtype=torch.float64).to(device, dtype) for o in outputs]
    actual = torch.autograd.grad(outputs, (left, right, *weights), grads)
    _, expected = reference_outputs(left, right, weights, ranges, groups, grads)
    for name, a, e in zip(["left", "right"] + [f"weight{i}" for i in range(len(weights))], actual, expected):
        assert a.shape == e.shape and a.dtype == dtype, name
        # Weight gradients sum B*J*H*W products: allow for the longer sums in the half types.
        assert_close(a, e, dtype, tolerance=8 * TOLERANCES[dtype])


# (k, max_disp, W, O): every patch size of the CUDA tiled path (k divides 8) and one of the direct path,
# rows wider than a 64-pixel strip and not a multiple of 4, output channels not a multiple of the chunk.
PATCH_SIZES = [(1, 40, 70, 3), (2, 96, 131, 5), (4, 192, 67, 9), (8, 136, 150, 8), (6, 72, 66, 4)]


@pytest.mark.parametrize("k,max_disp,width,out_channels", PATCH_SIZES)
def test_patch_volume_every_patch_size(k, max_disp, width, out_channels, device, generator):
    left, right = features((2, 24, 2, width), torch.float32, device, generator)
    weight = torch.randn(out_channels, 4, k, generator=generator, dtype=torch.float64).to(device, torch.float32)
    inputs = [t.requires_grad_() for t in (left, right, weight)]
    out = igev_ext.patch_volume(*inputs, max_disp, 4)
    grad = torch.randn(out.shape, generator=generator, dtype=torch.float64).to(device, torch.float32)
    actual = torch.autograd.grad(out, inputs, grad)
    exact = [t.detach().double().cpu().requires_grad_() for t in inputs]
    expected_out = reference.patch_volume(*exact, max_disp, 4)
    expected = torch.autograd.grad(expected_out, exact, grad.double().cpu())
    assert out.shape == (2, out_channels, max_disp // k, 2, width)
    assert_close(out, expected_out, torch.float32, tolerance=4 * TOLERANCES[torch.float32])
    for a, e in zip(actual, expected):  # left, right, weight
        assert_close(a, e, torch.float32, tolerance=8 * TOLERANCES[torch.float32])


def test_weight_layouts_and_dtypes_agree(generator):
    left, right = features((1, 16, 2, 21), torch.float32, "cpu", generator)
    weight5 = torch.randn(8, 8, 4, 1, 1, generator=generator)
    from_5d = igev_ext.patch_volume(left, right, weight5, 32, 8)
    from_3d = igev_ext.patch_volume(left, right, weight5.flatten(2), 32, 8)
    from_double = igev_ext.patch_volume(left, right, weight5.double(), 32, 8)
    assert torch.equal(from_5d, from_3d) and torch.equal(from_5d, from_double)
    assert from_5d.shape == (1, 8, 8, 2, 21)
    assert_close(from_5d, reference.patch_volume(left.double(), right.double(), weight5.double(), 32, 8),
                 torch.float32)


def test_gradcheck_float64_with_weights(device, generator):
    case = (2, 8, 2, 11, 4, (4, 8, 16), 3)
    left, right = features(case, torch.float64, device, generator)
    weights = make_weights(case, torch.float64, device, generator)
    inputs = [t.requires_grad_() for t in (left, right, *weights)]
    assert torch.autograd.gradcheck(
        lambda l, r, *w: igev_ext.multi_range_volumes(l, r, w, case[5], case[4]), inputs)


def test_opcheck(device, generator):
    left, right = features((2, 8, 3, 13), torch.float32, device, generator)
    weight = torch.randn(8, 4, 2, 1, 1, generator=generator).to(device)
    torch.library.opcheck(torch.ops.igev_ext.patch_volume.default,
                          (left.requires_grad_(), right.requires_grad_(), weight.requires_grad_(), 12, 4))
    grad = torch.randn(2, 8, 6, 3, 13, generator=generator).to(device)
    torch.library.opcheck(torch.ops.igev_ext.patch_volume_backward.default,
                          (grad, left.detach(), right.detach(), weight.detach(), 12, 4))


def test_opcheck_multi_range(device, generator):
    case = (2, 8, 3, 13, 4, (3, 6, 12), 5)
    left, right = features(case, torch.float32, device, generator)
    weights = [w.requires_grad_() for w in make_weights(case, torch.float32, device, generator)]
    torch.library.opcheck(torch.ops.igev_ext.multi_range_volumes.default,
                          (left.requires_grad_(), right.requires_grad_(), weights, [3, 6, 12], 4))
    outputs = reference.multi_range_volumes(left, right, weights, (3, 6, 12), 4)
    grads = [torch.randn(o.shape, generator=generator).to(device) for o in outputs]
    for used in (grads, [None, grads[1], None]):
        torch.library.opcheck(torch.ops.igev_ext.multi_range_volumes_backward.default,
                              (used, left.detach(), right.detach(), [w.detach() for w in weights], [3, 6, 12], 4))


@pytest.mark.parametrize("used", [(0,), (1,), (2,), (0, 2)])
def test_backward_with_unused_outputs(used, device, generator):
    """Outputs that reach no loss get no gradient (None to the backward op): the rest match float64 math."""
    case = (2, 16, 2, 70, 8, (8, 16, 32), 6)
    left, right = features(case, torch.float32, device, generator)
    weights = make_weights(case, torch.float32, device, generator)
    inputs = [t.requires_grad_() for t in (left, right, *weights)]
    outputs = igev_ext.multi_range_volumes(left, right, weights, case[5], case[4])
    grads = [torch.randn(o.shape, generator=generator, dtype=torch.float64) for o in outputs]
    actual = torch.autograd.grad([outputs[i] for i in used], inputs, [grads[i].to(device, torch.float32) for i in used])
    exact = [t.detach().double().cpu().requires_grad_() for t in inputs]
    expected = torch.autograd.grad([reference.multi_range_volumes(exact[0], exact[1], exact[2:], case[5], case[4])[i]
                                    for i in used], exact, [grads[i] for i in used], allow_unused=True)
    for a, e, t in zip(actual, expected, exact):
        assert_close(a, torch.zeros_like(t) if e is None else e, torch.float32,
                     tolerance=8 * TOLERANCES[torch.float32])


def test_torch_compile_fullgraph(device, generator):
    case = (1, 16, 2, 21, 8, (8, 16, 32), 8)
    left, right = features(case, torch.float32, device, generator)
    weights = make_weights(case, torch.float32, device, generator)
    inputs = [t.requires_grad_() for t in (left, right, *weights)]

    def loss(l, r, w0, w1):
        small, medium, large = igev_ext.multi_range_volumes(l, r, (w0, w1), case[5], case[4])
        return (small.tanh() * medium).sum() + large.square().sum()

    compiled = torch.compile(loss, fullgraph=True)
    eager = loss(*inputs)
    eager_grads = torch.autograd.grad(eager, inputs)
    value = compiled(*inputs)
    grads = torch.autograd.grad(value, inputs)
    torch.testing.assert_close(value, eager)
    for g, e in zip(grads, eager_grads):
        torch.testing.assert_close(g, e)


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_backward_is_bitwise_repeatable(dtype, device, generator):
    case = (2, 16, 3, 45, 8, (16, 32, 64), 8)
    left, right = features(case, dtype, device, generator)
    weights = make_weights(case, dtype, device, generator)
    inputs = [t.requires_grad_() for t in (left, right, *weights)]
    outputs = igev_ext.multi_range_volumes(left, right, weights, case[5], case[4])
    grads = [torch.randn(o.shape, generator=generator).to(device, dtype) for o in outputs]
    first = torch.autograd.grad(igev_ext.multi_range_volumes(left, right, weights, case[5], case[4]), inputs, grads)
    second = torch.autograd.grad(igev_ext.multi_range_volumes(left, right, weights, case[5], case[4]), inputs, grads)
    for a, b in zip(first, second):
        assert torch.equal(a, b)


def test_compat_with_the_official_modules(device, generator):
    from igev_ext.compat import build_gwc_volume, build_multi_range_volumes

    torch.manual_seed(0)
    torch.backends.cudnn.allow_tf32 = False  # the oracle's conv3d in true fp32 (cuDNN defaults to TF32)
    patch0 = torch.nn.Conv3d(8, 8, kernel_size=(2, 1, 1), stride=(2, 1, 1), bias=False).to(device)
    patch1 = torch.nn.Conv3d(8, 8, kernel_size=(4, 1, 1), stride=(4, 1, 1), bias=False).to(device)
    left, right = features((2, 16, 3, 29), torch.float32, device, generator)
    volume = build_gwc_volume(left, right, 192, 8)  # the official model's steps
    expected = (volume[:, :, :48], patch0(volume[:, :, :96]), patch1(volume))
    torch.backends.cudnn.allow_tf32 = True
    for module_form in (True, False):
        args = (patch0, patch1) if module_form else (patch0.weight, patch1.weight)
        for out, exp in zip(build_multi_range_volumes(left, right, *args), expected):
            torch.testing.assert_close(out, exp, rtol=1e-5, atol=1e-5)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_cuda_never_allocates_the_full_volume(dtype, generator):
    """Forward allocates its outputs only; backward the feature gradients, an fp32 chunk of V's gradient over 1/8
    of the rows and a few per-row partials."""
    left, right = features((2, 96, 32, 96), dtype, "cuda", generator)
    weights = make_weights((0, 0, 0, 0, 8, (48, 96, 192), 8), dtype, "cuda", generator)
    inputs = [t.requires_grad_() for t in (left, right, *weights)]
    full_volume_bytes = 2 * 8 * 192 * 32 * 96 * left.element_size()
    feature_bytes = left.numel() * left.element_size()

    torch.cuda.synchronize()
    base = torch.cuda.memory_allocated()
    torch.cuda.reset_peak_memory_stats()
    outputs = igev_ext.multi_range_volumes(left, right, weights)
    torch.cuda.synchronize()
    outputs_bytes = sum(o.numel() * o.element_size() for o in outputs)
    assert torch.cuda.max_memory_allocated() - base <= outputs_bytes + 2**20

    grads = [torch.ones_like(o) for o in outputs]
    torch.cuda.synchronize()
    base = torch.cuda.memory_allocated()
    torch.cuda.reset_peak_memory_stats()
    torch.autograd.grad(outputs, inputs, grads)
    torch.cuda.synchronize()
    extra = torch.cuda.max_memory_allocated() - base
    # The feature gradients (2 F), the fp32 chunk (2 * 8 * 192 * 4 * 96 * 4 bytes: 2 F in fp32, 4 F in bf16) and the
    # weight partials.
    assert extra <= 8 * feature_bytes + 2**20 < full_volume_bytes, (extra, full_volume_bytes)


BAD = [
    ("weight rank", dict(weights=[torch.ones(8, 8)], ranges=(4, 8)), ValueError,
     "weights[0] must be [O, G, k] or [O, G, k, 1, 1], got shape (8, 8)"),
    ("weight groups", dict(weights=[torch.ones(8, 4, 2)], ranges=(4, 8)), ValueError,
     "weights[0] must be [O, num_groups = 8, k], got shape (8, 4, 2)"),
    ("weight patch size", dict(weights=[torch.ones(8, 8, 3)], ranges=(4, 8)), ValueError,
     "has patch size 3, its range needs 2"),
    ("range not divisible", dict(weights=[torch.ones(8, 8, 2)], ranges=(4, 10)), ValueError,
     "range 10 is not a whole multiple of the smallest range 4"),
    ("ranges not increasing", dict(weights=[torch.ones(8, 8, 1)], ranges=(8, 8)), ValueError,
     "ranges must be strictly increasing, got (8, 8)"),
    ("weight count", dict(weights=[], ranges=(4, 8)), ValueError, "expected one weight per range after the first"),
    ("integer weight", dict(weights=[torch.ones(8, 8, 2, dtype=torch.int64)], ranges=(4, 8)), TypeError,
     "weights[0] must be a floating-point tensor"),
    ("groups do not divide", dict(weights=[torch.ones(8, 8, 2)], ranges=(4, 8), channels=12), ValueError,
     "C = 12 must be a positive multiple of num_groups = 8"),
]


@pytest.mark.parametrize("case", BAD, ids=[c[0] for c in BAD])
def test_bad_inputs_raise(case):
    _, args, error, message = case
    left = torch.ones(1, args.get("channels", 16), 2, 9)
    for op in (igev_ext.multi_range_volumes, reference.multi_range_volumes):
        with pytest.raises(error, match=re.escape(message)):
            op(left, left, args["weights"], args["ranges"], 8)


def test_multi_range_op_checks():
    """The dispatcher ops check their arguments themselves (for callers of torch.ops.igev_ext), with the public
    op's errors and messages; the backward's gradient checks are the kernels' own."""
    left = torch.ones(1, 16, 2, 9)
    op = torch.ops.igev_ext.multi_range_volumes
    with pytest.raises(ValueError, match=re.escape("ranges must be strictly increasing, got (4, 4)")):
        op(left, left, [torch.ones(8, 8, 1)], [4, 4], 8)
    with pytest.raises(ValueError, match=re.escape("range 10 is not a whole multiple of the smallest range 4")):
        op(left, left, [torch.ones(8, 8, 2)], [4, 10], 8)
    with pytest.raises(ValueError, match=re.escape("expected one weight per range after the first (1 for ranges")):
        op(left, left, [], [4, 8], 8)
    with pytest.raises(ValueError, match=re.escape("multi_range_volumes (range 8): weights[0] of shape (8, 8, 4) has "
                                                   "patch size 4, its range needs 2")):
        op(left, left, [torch.ones(8, 8, 4)], [4, 8], 8)
    backward = torch.ops.igev_ext.multi_range_volumes_backward
    with pytest.raises(RuntimeError, match=re.escape("grads[1] must have shape [1, 8, 4, 2, 9], got [1, 8, 5, 2, 9]")):
        backward([None, torch.ones(1, 8, 5, 2, 9)], left, left, [torch.ones(8, 8, 2)], [4, 8], 8)
    with pytest.raises(RuntimeError, match=re.escape("expected one gradient per range (2), got 1")):
        backward([None], left, left, [torch.ones(8, 8, 2)], [4, 8], 8)


def test_patch_volume_checks():
    left = torch.ones(1, 16, 2, 9)
    with pytest.raises(ValueError, match=re.escape("max_disp = 10 must be a multiple of the patch size k = 4")):
        igev_ext.patch_volume(left, left, torch.ones(8, 8, 4), 10, 8)
    with pytest.raises(ValueError, match="patch_volume: max_disp = 10 must be a multiple"):
        torch.ops.igev_ext.patch_volume(left, left, torch.ones(8, 8, 4), 10, 8)
    with pytest.raises(ValueError, match="weight must be on the features' device cpu, got meta"):
        igev_ext.patch_volume(left, left, torch.ones(8, 8, 4, device="meta"), 8, 8)


@pytest.mark.parametrize("shape", [(0, 16, 2, 9), (2, 16, 0, 9), (2, 16, 2, 0)])
def test_empty_inputs(shape, device):
    left = torch.randn(shape, device=device, requires_grad=True)
    right = torch.randn(shape, device=device, requires_grad=True)
    weights = [torch.randn(8, 8, 2, device=device, requires_grad=True)]
    outputs = igev_ext.multi_range_volumes(left, right, weights, (4, 8), 8)
    assert [tuple(o.shape) for o in outputs] == [(shape[0], 8, 4, shape[2], shape[3])] * 2
    grads = torch.autograd.grad(sum(o.sum() for o in outputs), (left, right, *weights))
    assert grads[2].shape == (8, 8, 2) and torch.all(grads[2] == 0)


def test_nan_propagates_like_the_reference(device, generator):
    left, right = features((1, 16, 2, 13), torch.float32, device, generator)
    left[0, 3, 1, 7] = float("nan")
    weights = make_weights((0, 0, 0, 0, 8, (4, 8, 16), 8), torch.float32, device, generator)
    outputs = igev_ext.multi_range_volumes(left, right, weights, (4, 8, 16), 8)
    expected = reference.multi_range_volumes(left, right, weights, (4, 8, 16), 8)
    for out, exp in zip(outputs, expected):
        torch.testing.assert_close(out, exp, equal_nan=True, rtol=1e-5, atol=1e-5)
        assert torch.isnan(out).any()


@pytest.mark.parametrize("k", [2, 3])  # the CUDA tiled and direct paths
def test_inf_gradient_where_the_volume_is_zero_by_definition(k, device, generator):
    """An output gradient of inf at a pixel w < k*j (whose volume bins are 0 by definition, not by value)
    reaches no gradient: all of them equal float64 math with that entry 0 (conv3d's backward, the
    reference, would give inf * 0 = NaN in the weight gradient)."""
    left, right = features((1, 8, 2, 70), torch.float32, device, generator)
    weight = torch.randn(5, 4, k, generator=generator, dtype=torch.float64).to(device, torch.float32)
    inputs = [t.requires_grad_() for t in (left, right, weight)]
    out = igev_ext.patch_volume(*inputs, 10 * k, 4)
    grad = torch.randn(out.shape, generator=generator, dtype=torch.float64)
    grad[0, 2, 9, 1, 3] = float("inf")  # w = 3 < k * 9
    actual = torch.autograd.grad(out, inputs, grad.to(device, torch.float32))
    exact = [t.detach().double().cpu().requires_grad_() for t in inputs]
    finite = grad.clone()
    finite[0, 2, 9, 1, 3] = 0.0
    expected = torch.autograd.grad(reference.patch_volume(*exact, 10 * k, 4), exact, finite)
    for a, e in zip(actual, expected):  # left, right, weight
        assert torch.isfinite(a).all()
        assert_close(a, e, torch.float32, tolerance=8 * TOLERANCES[torch.float32])


def test_output_past_2_pow_31_elements(device):
    """int64 offsets: a bfloat16 patch volume of 2.4e9 elements (4.9 GB); the last output channel lies past
    element 2^31 and equals float64 math on the features. Bins d >= W (j >= W / 2) are zero."""
    batch, groups, height, width, out_channels, max_disp = 1, 8, 64, 1024, 9, 8224
    bins = max_disp // 2
    assert batch * out_channels * bins * height * width > 2**31
    generator = torch.Generator().manual_seed(5)
    left = torch.randn(batch, groups, height, width, generator=generator)
    right = torch.randn(batch, groups, height, width, generator=generator)
    weight = torch.randn(out_channels, groups, 2, generator=generator)
    out = igev_ext.patch_volume(left.to(device, torch.bfloat16), right.to(device, torch.bfloat16),
                                weight.to(device), max_disp, groups)
    assert out.shape == (batch, out_channels, bins, height, width)
    l64, r64 = left.bfloat16().double(), right.bfloat16().double()  # the kernel's inputs, exactly
    for j in (0, 301, width // 2 - 1):
        expected = torch.zeros(batch, height, width, dtype=torch.float64)
        for t in range(2):
            d = 2 * j + t
            correlation = torch.zeros(batch, groups, height, width, dtype=torch.float64)
            correlation[..., d:] = l64[..., d:] * r64[..., : width - d]
            expected += torch.einsum("c,bchw->bhw", weight[-1, :, t].double(), correlation)
        torch.testing.assert_close(out[:, -1, j].double().cpu(), expected, rtol=1e-2, atol=2e-2)
    assert torch.all(out[:, -1, width // 2:] == 0)
    del out
