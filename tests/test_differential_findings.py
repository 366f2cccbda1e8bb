"""Regressions of the differential-testing findings against the official code (each failed on f06dabe):
doubled gradients after a partial backward, level counts past the kernels' shifts, silent zero second-order
gradients, error types for float8 and out-of-range ints, and the compat classes' output dtype."""

import subprocess
import sys

import pytest
import torch

import igev_ext
import igev_ext.compat.igev_stereo
from igev_ext import reference
from igev_ext._registry import OPS

DT = torch.float64


def _encoding_inputs(generator, bins=(8, 4, 2), width=9):
    volumes = [torch.randn(1, 2, d, 2, width, generator=generator, dtype=DT).requires_grad_() for d in bins]
    left, right = (torch.randn(1, 4, 2, width, generator=generator, dtype=DT).requires_grad_() for _ in range(2))
    disps = [torch.rand(1, 1, 2, width, generator=generator, dtype=DT) * 6 for _ in range(3)]
    return volumes, left, right, disps


def _loss(encoding, disps, weights):
    """Three GRU-like iterations, each output weighted: a loss that reaches every source."""
    return sum((w * out).sum() for disp in disps for w, out in zip(weights, encoding(disp)))


def _reference_loss(volumes, left, right, disps, weights, radius=4, levels=2):
    """The same loss through the pure-torch reference lookup, with autograd's own gradients."""
    corr = reference.all_pairs_correlation(left, right)
    outputs = [reference.geometry_lookup(volumes, d, (1.0, 0.5, 0.25), (levels, 1, 1), radius, corr=corr,
                                         corr_levels=levels) for d in disps]
    return sum((w * out).sum() for outs in outputs for w, out in zip(weights, outs))


def _weights(encoding, disps, generator):
    return [torch.randn(o.shape, generator=generator, dtype=DT) for o in encoding(disps[0])]


@pytest.mark.parametrize("corr_mode", ["stored", "features"])
@pytest.mark.parametrize("how", ["autograd.grad", "backward(inputs=)"])
def test_partial_backward_then_volumes_gives_autograds_gradient(corr_mode, how, generator):
    volumes, left, right, disps = _encoding_inputs(generator)
    encoding = igev_ext.CombinedGeoEncoding(volumes, left, right, corr_mode=corr_mode)
    weights = _weights(encoding, disps, generator)
    loss = _loss(encoding, disps, weights)
    expected = torch.autograd.grad(_reference_loss(volumes, left, right, disps, weights), [*volumes, left, right])
    if how == "autograd.grad":
        features = torch.autograd.grad(loss, [left, right], retain_graph=True)
        got = torch.autograd.grad(loss, volumes, retain_graph=True)
        again = torch.autograd.grad(loss, volumes)  # a graph backwarded twice
    else:
        loss.backward(inputs=[left, right], retain_graph=True)
        features = (left.grad, right.grad)
        loss.backward(inputs=volumes, retain_graph=True)
        got = [v.grad.clone() for v in volumes]
        for v in volumes:
            v.grad = None
        loss.backward(inputs=volumes)
        again = [v.grad for v in volumes]
    for a, e in zip([*got, *features], expected):
        torch.testing.assert_close(a, e, rtol=1e-10, atol=1e-10)
    for a, b in zip(again, got):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


@pytest.mark.parametrize("corr_mode", ["stored", "features"])
def test_every_input_subset_gets_autograds_gradient(corr_mode, generator):
    volumes, left, right, disps = _encoding_inputs(generator)
    encoding = igev_ext.CombinedGeoEncoding(volumes, left, right, corr_mode=corr_mode)
    weights = _weights(encoding, disps, generator)
    loss = _loss(encoding, disps, weights)
    inputs = [*volumes, left, right]
    expected = torch.autograd.grad(_reference_loss(volumes, left, right, disps, weights), inputs)
    for subset in ([0], [3, 4], [1, 4], [0, 1, 2], [2, 3], list(range(5))):
        got = torch.autograd.grad(loss, [inputs[i] for i in subset], retain_graph=True)
        for i, g in zip(subset, got):
            torch.testing.assert_close(g, expected[i], rtol=1e-10, atol=1e-10)


def test_levels_past_the_pyramid_raise_before_any_kernel():
    volume, disp = torch.randn(1, 2, 8, 2, 9), torch.rand(1, 1, 2, 9) * 6
    for lookup in (igev_ext.geo_volume_lookup, torch.ops.igev_ext.geo_volume_lookup):
        with pytest.raises(ValueError, match=r"levels\[0\] must be an int in \[1, 4\]"):
            lookup([volume], disp, [1.0], [65], 4)
    left, right = torch.randn(1, 3, 1, 8, requires_grad=True), torch.randn(1, 3, 1, 8, requires_grad=True)
    with pytest.raises(ValueError, match=r"levels must be an int in \[1, 4\]"):
        igev_ext.feature_corr_lookup(left, right, torch.rand(1, 1, 1, 8), levels=65, radius=1)


def test_levels_65_on_the_native_op_does_not_crash():
    """The finding's segfault, in a subprocess so that a crash fails this test, not the run."""
    code = ("import torch, igev_ext\n"
            "l, r = torch.randn(1, 3, 1, 8, requires_grad=True), torch.randn(1, 3, 1, 8, requires_grad=True)\n"
            "try:\n"
            "    torch.ops.igev_ext.feature_corr_lookup(l, r, torch.rand(1, 1, 1, 8), 65, 1).sum().backward()\n"
            "except ValueError as error:\n"
            "    print('ValueError:', error)\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "ValueError: feature_corr_lookup: levels must be an int in [1, 4]" in result.stdout


def _second_order(fn, inputs, generator):
    """d/dinputs <v, d fn / dinputs . u>: the second-order gradient a gradient penalty takes."""
    out = fn(*inputs)
    outs = out if isinstance(out, (list, tuple)) else [out]
    us = [torch.randn(o.shape, generator=generator, dtype=DT) for o in outs]
    firsts = torch.autograd.grad(outs, inputs, us, create_graph=True)
    vs = [torch.randn(f.shape, generator=generator, dtype=DT) for f in firsts]
    return torch.autograd.grad(sum((f * v).sum() for f, v in zip(firsts, vs)), inputs, allow_unused=True)


def _double_backward_cases(generator):
    left = torch.randn(1, 4, 2, 6, generator=generator, dtype=DT).requires_grad_()
    right = torch.randn(1, 4, 2, 6, generator=generator, dtype=DT).requires_grad_()
    weight = torch.randn(3, 2, 2, generator=generator, dtype=DT).requires_grad_()
    volume = torch.randn(1, 2, 8, 2, 6, generator=generator, dtype=DT).requires_grad_()
    corr = torch.randn(1, 2, 6, 6, generator=generator, dtype=DT).requires_grad_()
    disp = torch.rand(1, 1, 2, 6, generator=generator, dtype=DT) * 5
    disp_low = torch.randn(1, 1, 2, 3, generator=generator, dtype=DT).requires_grad_()
    up_weights = torch.randn(1, 9, 8, 12, generator=generator, dtype=DT).requires_grad_()
    return {
        "gwc_volume": (lambda m: lambda l, r: m.gwc_volume(l, r, 4, 2), (left, right)),
        "patch_volume": (lambda m: lambda l, r, w: m.patch_volume(l, r, w, 4, 2), (left, right, weight)),
        "multi_range_volumes": (lambda m: lambda l, r, w: m.multi_range_volumes(l, r, [w], (2, 4), 2),
                                (left, right, weight)),
        "geo_volume_lookup": (lambda m: lambda v, d: m.geo_volume_lookup([v], d, [1.0], [2], 1),
                              (volume, disp.clone().requires_grad_())),
        "corr_lookup": (lambda m: lambda c, d: m.corr_lookup(c, d, 2, 1), (corr, disp.clone().requires_grad_())),
        "feature_corr_lookup": (lambda m: lambda l, r: m.feature_corr_lookup(l, r, disp, 2, 1), (left, right)),
        "geometry_lookup": (lambda m: lambda v, l, r: m.geometry_lookup([v], disp, [1.0], [2], 1, None, l, r, 2),
                            (volume, left, right)),
        "context_upsample": (lambda m: lambda d, w: m.context_upsample(d, w), (disp_low, up_weights)),
    }


@pytest.mark.parametrize("op", list(OPS))
def test_double_backward_equals_the_references(op, generator):
    """Was exactly 0 (with a UserWarning) for every op; now the reference's second-order gradient."""
    make, inputs = _double_backward_cases(generator)[op]
    native = make(torch.ops.igev_ext)  # the dispatcher ops take disp as given (the public ops detach it)
    got = _second_order(native, inputs, torch.Generator().manual_seed(7))
    expected = _second_order(make(reference), inputs, torch.Generator().manual_seed(7))
    assert any(e is not None and e.abs().max() > 0 for e in expected)
    for g, e in zip(got, expected):
        if e is None:
            assert g is None or g.abs().max() == 0
        else:
            torch.testing.assert_close(g, e, rtol=1e-10, atol=1e-10)
    assert torch.autograd.gradgradcheck(native, inputs, fast_mode=True)


@pytest.mark.parametrize("corr_mode", ["stored", "features"])
def test_encoding_double_backward(corr_mode, generator):
    volumes, left, right, disps = _encoding_inputs(generator, bins=(4, 2, 2), width=5)

    def iterations(*sources):
        encoding = igev_ext.CombinedGeoEncoding(sources[:3], sources[3], sources[4], radius=1, corr_mode=corr_mode)
        return [sum(parts) for parts in zip(*(encoding(d) for d in disps[:2]))]

    assert torch.autograd.gradgradcheck(iterations, (*volumes, left, right), fast_mode=True)


def test_float8_and_huge_ints_raise_the_documented_errors():
    left = torch.randn(1, 4, 2, 6)
    with pytest.raises(TypeError, match=r"gwc_volume: left must be a floating-point tensor \(float16, bfloat16, "
                                        r"float32 or float64\), got dtype torch.float8_e4m3fn"):
        igev_ext.gwc_volume(left.to(torch.float8_e4m3fn), left.to(torch.float8_e4m3fn), 3, 2)
    with pytest.raises(ValueError, match=r"gwc_volume: max_disp must be a positive int of at most 2\*\*63 - 1, got "
                                         r"9223372036854775808"):
        igev_ext.gwc_volume(left, left, 2**63, 2)


def test_compat_classes_return_float32_as_the_official(generator):
    volumes, left, right, disps = _encoding_inputs(generator)
    coords = torch.arange(9, dtype=DT).view(1, 1, 1, 9).expand(1, 1, 2, 9)
    combined = igev_ext.compat.Combined_Geo_Encoding_Volume(*volumes, left, right)(disps[0], coords)
    assert [f.dtype for f in combined] == [torch.float32] * 4
    expected = igev_ext.CombinedGeoEncoding(volumes, left, right)(disps[0])
    for got, want in zip(combined, expected):
        assert want.dtype == DT  # the clean-named encoding keeps float64 (documented)
        torch.testing.assert_close(got, want.float())
    assert igev_ext.compat.Geo_Encoding_Volume(volumes[0])(disps[0]).dtype == torch.float32
    stereo = igev_ext.compat.igev_stereo.Combined_Geo_Encoding_Volume(left, right, volumes[0])
    assert stereo(disps[0], coords).dtype == torch.float32
