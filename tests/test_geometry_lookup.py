"""Geometry lookups (docs/ops.md §4): native CPU kernels against float64 math and the reference."""

import re

import pytest
import torch

import igev_ext
from igev_ext import reference
from igev_ext.compat import Combined_Geo_Encoding_Volume, Geo_Encoding_Volume
from helpers import oracle_corr, oracle_geo

# CUDA tensors with a build that lacks CUDA kernels run the reference (and warn).
pytestmark = pytest.mark.filterwarnings("ignore:igev_ext. no native")


def disparities(shape, generator, kind):
    batch, _, height, width = shape
    if kind == "in range":
        return torch.rand(shape, generator=generator) * 40
    if kind == "negative":
        return -torch.rand(shape, generator=generator) * 6
    if kind == "integer":
        return torch.randint(0, 40, shape, generator=generator).float()
    if kind == "far":
        return 4 * 48 + 10 + torch.rand(shape, generator=generator) * 50
    raise ValueError(kind)


@pytest.mark.parametrize("kind", ["in range", "negative", "integer", "far"])
@pytest.mark.parametrize("width", [5, 13])
def test_geo_volume_lookup_matches_float64_math(kind, width, device, generator):
    shape = (2, 1, 3, width)
    volumes = [torch.randn(2, 8, bins, 3, width, generator=generator).to(device) for bins in (48, 24, 12)]
    disp = disparities(shape, generator, kind).to(device)
    outputs = igev_ext.geo_volume_lookup(volumes, disp, (1.0, 0.5, 0.25), (2, 1, 1), 4)
    assert [tuple(o.shape) for o in outputs] == [(2, 144, 3, width), (2, 72, 3, width), (2, 72, 3, width)]
    for out, volume, scale, levels in zip(outputs, volumes, (1.0, 0.5, 0.25), (2, 1, 1)):
        assert out.dtype == torch.float32 and out.is_contiguous()
        expected = oracle_geo(volume.cpu(), disp.cpu(), scale, levels, 4)
        torch.testing.assert_close(out.cpu().double(), expected, rtol=0, atol=2e-5)
    if kind == "far":
        assert torch.all(outputs[0][:, :72] == 0)


@pytest.mark.parametrize("kind", ["in range", "negative", "integer", "far"])
def test_corr_lookup_matches_float64_math(kind, device, generator):
    left, right = (torch.randn(2, 16, 3, 7, generator=generator).to(device) for _ in range(2))
    corr = igev_ext.all_pairs_correlation(left, right)
    torch.testing.assert_close(corr, reference.all_pairs_correlation(left, right), rtol=1e-5, atol=1e-5)
    disp = disparities((2, 1, 3, 7), generator, kind).to(device) / 8
    out = igev_ext.corr_lookup(corr, disp, 2, 4)
    assert out.shape == (2, 18, 3, 7) and out.dtype == torch.float32
    torch.testing.assert_close(out.cpu().double(), oracle_corr(corr.cpu(), disp.cpu(), 2, 4), rtol=0, atol=2e-5)


def test_reference_is_the_official_grid_sample_path(generator):
    volume = torch.randn(2, 8, 48, 3, 11, generator=generator)
    disp = torch.rand(2, 1, 3, 11, generator=generator) * 50 - 3
    out = reference.geo_volume_lookup([volume], disp, (1.0,), (2,), 4)[0]
    torch.testing.assert_close(out.double(), oracle_geo(volume, disp, 1.0, 2, 4), rtol=0, atol=2e-5)


def test_one_bin_lines_match_float64_math_on_both_backends(generator):
    """A pyramid's deepest level at ``levels == D.bit_length()`` and a one-column right image have one bin a
    line, where the official sampler divides by ``len - 1 = 0`` (docs/ops.md §4 keeps the one-bin ramp)."""
    disp = torch.rand(1, 1, 3, 5, generator=generator, dtype=torch.float64) * 4 - 1
    volume = torch.randn(1, 2, 12, 3, 5, generator=generator, dtype=torch.float64)  # bins 12, 6, 3, 1
    corr = torch.randn(1, 3, 5, 1, generator=generator, dtype=torch.float64)
    left, right = (torch.randn(1, 4, 3, w, generator=generator, dtype=torch.float64) for w in (5, 7))  # 7, 3, 1
    feature_corr = reference.all_pairs_correlation(left, right)
    for module in (igev_ext, reference):
        torch.testing.assert_close(module.geo_volume_lookup([volume], disp, [1.0], [4], 2)[0],
                                   oracle_geo(volume, disp, 1.0, 4, 2), rtol=0, atol=1e-12)
        torch.testing.assert_close(module.corr_lookup(corr, disp, 1, 2), oracle_corr(corr, disp, 1, 2), rtol=0,
                                   atol=1e-12)
        torch.testing.assert_close(module.feature_corr_lookup(left, right, disp, 3, 2),
                                   oracle_corr(feature_corr, disp, 3, 2), rtol=0, atol=1e-12)
    # Hand-computed: a one-bin line S is (1 - |x|) * S[0] for |x| < 1, zero beyond.
    out = reference.corr_lookup(corr, torch.zeros(1, 1, 3, 5, dtype=torch.float64), 1, 0)
    assert out[0, 0, :, 0].tolist() == corr[0, :, 0, 0].tolist() and out[0, 0, :, 1:].abs().max() == 0


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16, torch.float32])
def test_half_volumes_are_read_in_place(dtype, device, generator):
    volume = torch.randn(2, 8, 48, 3, 9, generator=generator).to(device, dtype)
    strided = volume.permute(0, 3, 4, 1, 2).contiguous().permute(0, 3, 4, 1, 2)  # a non-contiguous layout
    disp = torch.rand(2, 1, 3, 9, generator=generator).to(device) * 40
    out = igev_ext.geo_volume_lookup([strided], disp, (1.0,), (2,), 4)[0]
    assert out.dtype == torch.float32
    torch.testing.assert_close(out.cpu().double(), oracle_geo(volume.cpu().double(), disp.cpu(), 1.0, 2, 4),
                               rtol=0, atol=1e-5)


def test_compat_classes_over_several_iterations(device, generator):
    """IGEV++ and RT-IGEV call patterns: one object, several iterations, gradients accumulate. The oracle is
    the official structure in float64 on the CPU (on CUDA its fp32 grid_sample rounds by more than ours)."""
    volumes = [torch.randn(2, 8, bins, 4, 6, generator=generator).to(device).requires_grad_()
               for bins in (48, 48, 48)]
    left, right = (torch.randn(2, 16, 4, 6, generator=generator).to(device).requires_grad_() for _ in range(2))
    inputs = (*volumes, left, right)
    exact = [t.detach().double().cpu().requires_grad_() for t in inputs]
    coords = torch.arange(6, device=device).float().reshape(1, 1, 6, 1).repeat(2, 4, 1, 1)
    native = Combined_Geo_Encoding_Volume(*volumes, left, right, radius=4)
    rt_native = Geo_Encoding_Volume(volumes[0], num_levels=2, radius=4)
    official = reference.CombinedGeoEncodingVolume(exact[:3], *exact[3:], radius=4)
    disp = torch.rand(2, 1, 4, 6, generator=generator).to(device) * 30
    native_loss, reference_loss = 0, 0
    for iteration in range(3):
        feats = native(disp, coords)
        expected = official(disp.double().cpu())
        for f, e in zip(feats, expected):
            torch.testing.assert_close(f.cpu().double(), e, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(rt_native(disp).cpu().double(), expected[0], rtol=1e-5, atol=1e-5)
        native_loss = native_loss + sum((f * (k + 1)).sum() for k, f in enumerate(feats))
        reference_loss = reference_loss + sum((e * (k + 1)).sum() for k, e in enumerate(expected))
        disp = disp + torch.randn(disp.shape, generator=generator).to(device)
    for g, e in zip(torch.autograd.grad(native_loss, inputs), torch.autograd.grad(reference_loss, exact)):
        torch.testing.assert_close(g.cpu().double(), e, rtol=1e-4, atol=1e-4)


def test_gradcheck_float64(device, generator):
    volume = torch.randn(2, 3, 20, 2, 5, generator=generator, dtype=torch.float64).to(device).requires_grad_()
    corr = torch.randn(2, 2, 5, 9, generator=generator, dtype=torch.float64).to(device).requires_grad_()
    disp = (torch.rand(2, 1, 2, 5, generator=generator, dtype=torch.float64) * 16 - 2).to(device)
    assert torch.autograd.gradcheck(lambda v: igev_ext.geo_volume_lookup([v], disp, (0.5,), (2,), 3)[0], (volume,))
    assert torch.autograd.gradcheck(lambda c: igev_ext.corr_lookup(c, disp / 4, 2, 2), (corr,))


def test_opcheck(device, generator):
    volumes = [torch.randn(1, 4, 16, 2, 5, generator=generator).to(device).requires_grad_() for _ in range(2)]
    disp = (torch.rand(1, 1, 2, 5, generator=generator) * 10).to(device)
    torch.library.opcheck(torch.ops.igev_ext.geo_volume_lookup.default, (volumes, disp, [1.0, 0.5], [2, 1], 4))
    corr = torch.randn(1, 2, 5, 8, generator=generator).to(device).requires_grad_()
    torch.library.opcheck(torch.ops.igev_ext.corr_lookup.default, (corr, disp, 2, 4))


def test_torch_compile_fullgraph(device, generator):
    volume = torch.randn(1, 8, 24, 3, 7, generator=generator).to(device).requires_grad_()
    corr = torch.randn(1, 3, 7, 7, generator=generator).to(device).requires_grad_()
    disp = (torch.rand(1, 1, 3, 7, generator=generator) * 20).to(device)

    def loss(v, c, d):
        geo = igev_ext.geo_volume_lookup([v], d, (1.0,), (2,), 4)[0]
        return (geo.tanh().sum() + igev_ext.corr_lookup(c, d / 4, 2, 4).square().sum())

    compiled = torch.compile(loss, fullgraph=True)
    value, eager = compiled(volume, corr, disp), loss(volume, corr, disp)
    torch.testing.assert_close(value, eager)
    for g, e in zip(torch.autograd.grad(value, (volume, corr)), torch.autograd.grad(eager, (volume, corr))):
        torch.testing.assert_close(g, e)


def test_backward_is_bitwise_repeatable(device, generator):
    volume = torch.randn(2, 8, 48, 3, 9, generator=generator, dtype=torch.bfloat16).to(device).requires_grad_()
    disp = (torch.rand(2, 1, 3, 9, generator=generator) * 40).to(device)
    grad = torch.randn(2, 144, 3, 9, generator=generator).to(device)
    first = torch.autograd.grad(igev_ext.geo_volume_lookup([volume], disp, (1.0,), (2,), 4)[0], volume, grad)[0]
    second = torch.autograd.grad(igev_ext.geo_volume_lookup([volume], disp, (1.0,), (2,), 4)[0], volume, grad)[0]
    assert torch.equal(first, second)
    # The on-the-fly correlation's right-feature gradient gathers many pixels per bin: wide rows,
    # a disparity field that sends many pixels to the same bins.
    left, right = (torch.randn(2, 40, 3, 150, generator=generator).to(device).requires_grad_() for _ in range(2))
    disp = (torch.rand(2, 1, 3, 150, generator=generator) * 150).to(device)
    grad = torch.randn(2, 18, 3, 150, generator=generator).to(device)
    runs = [torch.autograd.grad(igev_ext.feature_corr_lookup(left, right, disp, 2, 4), (left, right), grad)
            for _ in range(2)]
    assert all(torch.equal(a, b) for a, b in zip(*runs))


BAD = [
    ("disp rank", lambda v, d: igev_ext.geo_volume_lookup([v], d[0], (1.0,), (2,), 4), ValueError,
     "disp must be [B, 1, H, W], got shape (1, 3, 5)"),
    ("volume B/H/W", lambda v, d: igev_ext.geo_volume_lookup([v[..., :4]], d, (1.0,), (2,), 4), ValueError,
     "does not match disp of shape (2, 1, 3, 5) in B, H, W"),
    ("radius", lambda v, d: igev_ext.geo_volume_lookup([v], d, (1.0,), (2,), -1), ValueError,
     "radius must be an int in [0, 16777216], got -1"),
    ("levels", lambda v, d: igev_ext.geo_volume_lookup([v], d, (1.0,), (0,), 4), ValueError,
     "levels[0] must be a positive int, got 0"),
    ("lengths", lambda v, d: igev_ext.geo_volume_lookup([v, v], d, (1.0,), (2,), 4), ValueError,
     "must be non-empty and of one length, got 2, 1 and 1"),
    ("volume rank", lambda v, d: igev_ext.geo_volume_lookup([v[0]], d, (1.0,), (2,), 4), ValueError,
     "volumes[0] must be [B, C, D, H, W]"),
    ("corr shape", lambda v, d: igev_ext.corr_lookup(torch.ones(2, 3, 4, 5), d, 2, 4), ValueError,
     "corr of shape (2, 3, 4, 5) does not match disp of shape (2, 1, 3, 5)"),
    ("corr levels", lambda v, d: igev_ext.corr_lookup(torch.ones(2, 3, 5, 5), d, 0, 4), ValueError,
     "levels must be a positive int, got 0"),
]


@pytest.mark.parametrize("case", BAD, ids=[c[0] for c in BAD])
def test_bad_inputs_raise(case):
    _, call, error, message = case
    with pytest.raises(error, match=re.escape(message)):
        call(torch.ones(2, 8, 12, 3, 5), torch.ones(2, 1, 3, 5))


def test_native_lookup_checks_too():
    with pytest.raises(ValueError, match=re.escape("geo_volume_lookup: volumes[0] of shape (2, 8, 12, 3, 4) does not "
                                                   "match disp of shape (2, 1, 3, 5) in B, H, W")):
        torch.ops.igev_ext.geo_volume_lookup([torch.ones(2, 8, 12, 3, 4)], torch.ones(2, 1, 3, 5), [1.0], [2], 4)
    with pytest.raises(ValueError, match=re.escape("corr_lookup: radius must be an int in [0, 16777216], got -1")):
        torch.ops.igev_ext.corr_lookup(torch.ones(2, 3, 5, 5), torch.ones(2, 1, 3, 5), 2, -1)


@pytest.mark.parametrize("kind", ["in range", "negative", "far"])
@pytest.mark.parametrize("widths", [(7, 7), (6, 11), (13, 5)])
def test_feature_mode_equals_stored_mode(kind, widths, device, generator):
    width, width2 = widths
    left = torch.randn(2, 16, 3, width, generator=generator).to(device).requires_grad_()
    right = torch.randn(2, 16, 3, width2, generator=generator).to(device).requires_grad_()
    disp = disparities((2, 1, 3, width), generator, kind).to(device) / 8
    on_the_fly = igev_ext.feature_corr_lookup(left, right, disp, 2, 4)
    stored = igev_ext.corr_lookup(igev_ext.all_pairs_correlation(left, right), disp, 2, 4)
    torch.testing.assert_close(on_the_fly, stored, rtol=1e-5, atol=1e-5)
    expected = oracle_corr(reference.all_pairs_correlation(left, right).detach().cpu(), disp.cpu(), 2, 4)
    torch.testing.assert_close(on_the_fly.detach().cpu().double(), expected, rtol=0, atol=5e-5)
    grad = torch.randn(on_the_fly.shape, generator=generator).to(device)
    for a, b in zip(torch.autograd.grad(on_the_fly, (left, right), grad),
                    torch.autograd.grad(stored, (left, right), grad)):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)


def test_feature_mode_gradcheck_opcheck_and_compile(device, generator):
    left = torch.randn(2, 5, 2, 6, generator=generator, dtype=torch.float64).to(device).requires_grad_()
    right = torch.randn(2, 5, 2, 9, generator=generator, dtype=torch.float64).to(device).requires_grad_()
    disp = (torch.rand(2, 1, 2, 6, generator=generator, dtype=torch.float64) * 5 - 1).to(device)
    assert torch.autograd.gradcheck(lambda l, r: igev_ext.feature_corr_lookup(l, r, disp, 2, 2), (left, right))
    torch.library.opcheck(torch.ops.igev_ext.feature_corr_lookup.default, (left.float(), right.float(),
                                                                           disp.float(), 2, 4))
    compiled = torch.compile(lambda l, r, d: igev_ext.feature_corr_lookup(l, r, d, 2, 4).sum(), fullgraph=True)
    torch.testing.assert_close(compiled(left.float(), right.float(), disp.float()),
                               igev_ext.feature_corr_lookup(left.float(), right.float(), disp.float(), 2, 4).sum())


def test_combined_encoding_feature_mode_matches_stored(device, generator):
    volumes = [torch.randn(1, 8, 48, 4, 10, generator=generator).to(device) for _ in range(3)]
    left, right = (torch.randn(1, 16, 4, 10, generator=generator).to(device) for _ in range(2))
    disp = torch.rand(1, 1, 4, 10, generator=generator).to(device) * 30
    stored = igev_ext.CombinedGeoEncoding(volumes, left, right)(disp)
    on_the_fly = igev_ext.CombinedGeoEncoding(volumes, left, right, corr_mode="features")(disp)
    for a, b in zip(stored, on_the_fly):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="corr_mode must be 'stored' or 'features', got 'lazy'"):
        igev_ext.CombinedGeoEncoding(volumes, left, right, corr_mode="lazy")


def test_feature_mode_bad_inputs():
    disp = torch.ones(2, 1, 3, 5)
    with pytest.raises(ValueError, match=re.escape("left (2, 8, 3, 5) and right (2, 4, 3, 5) must agree in B, C, H")):
        igev_ext.feature_corr_lookup(torch.ones(2, 8, 3, 5), torch.ones(2, 4, 3, 5), disp)
    with pytest.raises(ValueError, match=re.escape("left of shape (2, 8, 3, 6) does not match disp")):
        igev_ext.feature_corr_lookup(torch.ones(2, 8, 3, 6), torch.ones(2, 8, 3, 6), disp)
    with pytest.raises(TypeError, match="left and right must have the same dtype"):
        igev_ext.feature_corr_lookup(torch.ones(2, 8, 3, 5), torch.ones(2, 8, 3, 5).double(), disp)
    with pytest.raises(ValueError, match="feature_corr_lookup: levels must be a positive int, got 0"):
        torch.ops.igev_ext.feature_corr_lookup(torch.ones(2, 8, 3, 5), torch.ones(2, 8, 3, 5), disp, 0, 4)


@pytest.mark.parametrize("corr_mode", ["stored", "features"])
def test_encodings_check_their_features_and_intervals_when_built(corr_mode):
    """Before this check the stored mode met a mismatch in the matmul (a raw RuntimeError) and took integer
    features; a zero interval divided by zero."""
    volume, left = torch.ones(1, 2, 8, 3, 5), torch.ones(1, 16, 3, 5)
    with pytest.raises(ValueError, match=re.escape("StereoGeoEncoding: left (1, 16, 3, 5) and right (1, 8, 3, 5) "
                                                   "must agree in B, C, H")):
        igev_ext.StereoGeoEncoding(volume, left, torch.ones(1, 8, 3, 5), corr_mode=corr_mode)
    with pytest.raises(TypeError, match="CombinedGeoEncoding: left must be a floating-point tensor"):
        igev_ext.CombinedGeoEncoding([volume] * 3, left.long(), left.long(), corr_mode=corr_mode)
    with pytest.raises(ValueError, match=re.escape("CombinedGeoEncoding: intervals[0] must be a positive int, got 0")):
        igev_ext.CombinedGeoEncoding([volume] * 3, left, left, corr_mode=corr_mode, intervals=(0, 2, 4))
    with pytest.raises(ValueError, match=re.escape("CombinedGeoEncoding: expected an interval per volume (3), got 2")):
        igev_ext.CombinedGeoEncoding([volume] * 3, left, left, corr_mode=corr_mode, intervals=(1, 2))
    with pytest.raises(ValueError, match=re.escape("CombinedGeoEncodingVolume: intervals[0] must be a positive int")):
        reference.CombinedGeoEncodingVolume([volume] * 3, left, left, intervals=(0, 2, 4))  # the official structure


@pytest.mark.parametrize("corr_mode", ["stored", "features"])
def test_igev_stereo_encoding_order(corr_mode, device, generator):
    from igev_ext.compat.igev_stereo import Combined_Geo_Encoding_Volume as StereoCompat

    volume = torch.randn(2, 8, 48, 3, 7, generator=generator).to(device)
    left, right = (torch.randn(2, 16, 3, 7, generator=generator).to(device) for _ in range(2))
    disp = torch.rand(2, 1, 3, 7, generator=generator).to(device) * 30
    coords = torch.arange(7, device=device).float().reshape(1, 1, 7, 1).repeat(2, 3, 1, 1)
    out = igev_ext.StereoGeoEncoding(volume, left, right, corr_mode=corr_mode)(disp)
    assert out.shape == (2, 162, 3, 7)
    geo = reference.geo_volume_lookup([volume], disp, (1.0,), (2,), 4)[0]
    corr = reference.corr_lookup(reference.all_pairs_correlation(left, right), disp, 2, 4)
    expected = torch.cat([geo[:, :72], corr[:, :9], geo[:, 72:], corr[:, 9:]], dim=1)  # [geo L0, corr L0, geo L1, corr L1]
    torch.testing.assert_close(out, expected, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(StereoCompat(left, right, volume)(disp, coords), expected, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="coords of shape"):
        StereoCompat(left, right, volume)(disp, coords[:, :, :3])


def test_disp_gradient_when_asked(device, generator):
    """Off by default (the models detach disp); when on, gradchecked and equal to grid_sample's."""
    volume = torch.randn(2, 3, 20, 2, 5, generator=generator, dtype=torch.float64).to(device)
    left = torch.randn(2, 4, 2, 5, generator=generator, dtype=torch.float64).to(device)
    right = torch.randn(2, 4, 2, 8, generator=generator, dtype=torch.float64).to(device)
    corr = reference.all_pairs_correlation(left, right)
    # Fractional positions away from bin edges, where the lookups are differentiable.
    disp = (torch.randint(0, 12, (2, 1, 2, 5), generator=generator) + 0.3 +
            0.4 * torch.rand(2, 1, 2, 5, generator=generator)).double().to(device).requires_grad_()
    lookups = {
        "geo": lambda d, **k: igev_ext.geo_volume_lookup([volume], d, (0.5,), (2,), 3, **k)[0],
        "corr": lambda d, **k: igev_ext.corr_lookup(corr, d / 4, 2, 2, **k),
        "features": lambda d, **k: igev_ext.feature_corr_lookup(left, right, d / 4, 2, 2, **k),
    }
    references = {
        "geo": lambda d: reference.geo_volume_lookup([volume], d, (0.5,), (2,), 3)[0],
        "corr": lambda d: reference.corr_lookup(corr, d / 4, 2, 2),
        "features": lambda d: reference.feature_corr_lookup(left, right, d / 4, 2, 2),
    }
    for name, lookup in lookups.items():
        assert not lookup(disp).requires_grad, name  # detached by default
        assert torch.autograd.gradcheck(lambda d: lookup(d, disp_grad=True), (disp,)), name
        grad = torch.randn(lookup(disp).shape, generator=generator, dtype=torch.float64).to(device)
        native = torch.autograd.grad(lookup(disp, disp_grad=True), disp, grad)[0]
        expected = torch.autograd.grad(references[name](disp), disp, grad)[0]
        torch.testing.assert_close(native, expected, rtol=1e-6, atol=1e-6, msg=name)


@pytest.mark.parametrize("source", ["stored", "features", "none"])
def test_geometry_lookup_is_one_call_per_iteration(source, device, generator):
    volumes = [torch.randn(1, 8, 48, 3, 7, generator=generator).to(device).requires_grad_() for _ in range(3)]
    left, right = (torch.randn(1, 16, 3, 7, generator=generator).to(device).requires_grad_() for _ in range(2))
    disp = torch.rand(1, 1, 3, 7, generator=generator).to(device) * 30
    def sources(all_pairs):  # each side builds its own graph from the features
        return {"stored": lambda: dict(corr=all_pairs(left, right)), "features": lambda: dict(left=left, right=right),
                "none": dict}[source]()

    outputs = igev_ext.geometry_lookup(volumes, disp, (1.0, 0.5, 0.25), (2, 1, 1), 4,
                                       **sources(igev_ext.all_pairs_correlation))
    expected = reference.geometry_lookup(volumes, disp, (1.0, 0.5, 0.25), (2, 1, 1), 4,
                                         **sources(reference.all_pairs_correlation))
    assert len(outputs) == (3 if source == "none" else 4)
    for out, exp in zip(outputs, expected):
        torch.testing.assert_close(out, exp, rtol=1e-5, atol=1e-5)
    inputs = [*volumes, left, right]
    native = torch.autograd.grad(sum(o.sum() for o in outputs), inputs, allow_unused=True)
    oracle = torch.autograd.grad(sum(e.sum() for e in expected), inputs, allow_unused=True)
    for a, b in zip(native, oracle):
        assert (a is None) == (b is None)
        if a is not None:
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="nothing to look up"):
        igev_ext.geometry_lookup([], disp, (), (), 4)


def test_geometry_lookup_compiles(device, generator):
    volumes = [torch.randn(1, 8, 24, 3, 7, generator=generator).to(device).requires_grad_()]
    left, right = (torch.randn(1, 16, 3, 7, generator=generator).to(device) for _ in range(2))
    disp = (torch.rand(1, 1, 3, 7, generator=generator) * 20).to(device)

    def loss(v, l, r, d):
        return sum(o.sum() for o in igev_ext.geometry_lookup([v], d, (1.0,), (2,), 4, left=l, right=r))

    compiled = torch.compile(loss, fullgraph=True)
    torch.testing.assert_close(compiled(volumes[0], left, right, disp), loss(volumes[0], left, right, disp))
    torch.library.opcheck(torch.ops.igev_ext.geometry_lookup.default,
                          (volumes, disp, [1.0], [2], 4, None, left, right, 2))


def test_nan_and_inf_propagate_like_the_reference(device, generator):
    """A NaN in a source reaches the taps that read it; a NaN or infinite disparity makes its pixel's
    taps NaN (grid_sample's behaviour), a finite far one zeros: no silent zeros, no crash."""
    volume = torch.randn(2, 3, 12, 2, 4, generator=generator).to(device)
    volume[0, 1, 5, 0, 2] = float("nan")
    left, right = (torch.randn(2, 5, 2, 4, generator=generator).to(device) for _ in range(2))
    right[1, 2, 1, 1] = float("nan")
    disp = (torch.rand(2, 1, 2, 4, generator=generator) * 6).to(device)
    disp[0, 0, 0, 2] = 5.3
    disp[0, 0, 1, 0], disp[1, 0, 0, 3], disp[1, 0, 1, 2] = float("nan"), float("inf"), 1e20
    corr = igev_ext.all_pairs_correlation(left, right)
    pairs = [(igev_ext.geo_volume_lookup([volume], disp, (1.0,), (2,), 2)[0],
              reference.geo_volume_lookup([volume], disp, (1.0,), (2,), 2)[0]),
             (igev_ext.corr_lookup(corr, disp, 2, 2), reference.corr_lookup(corr, disp, 2, 2)),
             (igev_ext.feature_corr_lookup(left, right, disp, 2, 2), reference.corr_lookup(corr, disp, 2, 2))]
    for native, expected in pairs:
        assert torch.isnan(native).any()
        assert torch.equal(torch.isnan(native), torch.isnan(expected))
        finite = ~torch.isnan(expected)
        torch.testing.assert_close(native[finite], expected[finite], rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("layout", ["contiguous", "channels_last"])
def test_wide_rows_match_float64_math(dtype, layout, device, generator):
    """Rows of 16+ pixels take the CPU's vectorised window gather (AVX-512 or AVX2 where the CPU has it, for
    contiguous fp32/fp64 rows at radius 4); smooth, ragged, negative and far disparities."""
    volume = torch.randn(2, 8, 48, 3, 120, generator=generator, dtype=torch.float64)
    disp = torch.linspace(-3, 50, 120, dtype=torch.float64).view(1, 1, 1, 120) + torch.rand(
        2, 1, 3, 120, generator=generator, dtype=torch.float64) * torch.tensor([0.5, 12.0]).view(2, 1, 1, 1)
    disp[0, 0, 1, 40:50] = torch.tensor([1e4, -1e4, 7.0, 7.0, 0.0, 47.0, 48.0, -1.0, 23.5, 23.5])
    source = volume.to(dtype)
    if layout == "channels_last":
        source = source.to(memory_format=torch.channels_last_3d)
    source = source.to(device).requires_grad_()
    out = igev_ext.geo_volume_lookup([source], disp.float().to(device), (1.0,), (2,), 4)[0]
    expected = oracle_geo(volume, disp.float().double(), 1.0, 2, 4)
    torch.testing.assert_close(out.cpu().double(), expected, rtol=0, atol=2e-5 if dtype == torch.float32 else 1e-10)
    grad = torch.randn(out.shape, generator=generator, dtype=torch.float64)
    exact = volume.clone().requires_grad_()
    expected_grad = torch.autograd.grad(reference.geo_volume_lookup([exact], disp.float().double(), (1.0,), (2,), 4)[0],
                                        exact, grad)[0]
    native_grad = torch.autograd.grad(out, source, grad.to(device, out.dtype))[0]
    torch.testing.assert_close(native_grad.cpu().double(), expected_grad, rtol=0,
                               atol=2e-5 if dtype == torch.float32 else 1e-10)


def test_volume_past_2_pow_31_elements(device):
    """int64 offsets: a bfloat16 volume of 2^31 + 2^23 elements (4.3 GB) read in place; the last rows,
    whose bins lie past element 2^31, equal the reference lookup of those rows alone."""
    batch, channels, bins, height, width = 1, 8, 48, 2048, 2752
    assert batch * channels * bins * height * width > 2**31
    generator = torch.Generator().manual_seed(3)
    rows = torch.randn(batch, channels, bins, 2, width, generator=generator).to(device, torch.bfloat16)
    volume = torch.empty(batch, channels, bins, height, width, dtype=torch.bfloat16, device=device)
    volume.copy_(rows[:, :, :, :1].expand_as(volume))  # only the tested rows need their own values
    volume[:, :, :, -2:] = rows
    disp = (torch.rand(batch, 1, 2, width, generator=generator) * (bins + 8) - 4).to(device)
    full_disp = torch.zeros(batch, 1, height, width, device=device)
    full_disp[:, :, -2:] = disp
    out = igev_ext.geo_volume_lookup([volume], full_disp, (0.5,), (2,), 3)[0]
    del volume
    expected = reference.geo_volume_lookup([rows.float()], disp, (0.5,), (2,), 3)[0]
    assert out.shape == (batch, channels * 2 * 7, height, width)
    torch.testing.assert_close(out[:, :, -2:], expected, rtol=1e-5, atol=1e-5)


def _training_gradients(encoding_of, sources, disparities, unused=()):
    """Gradients of every source through several iterations of one encoding (fixed output gradients;
    the outputs whose index is in `unused` take no part)."""
    encoding = encoding_of()
    outputs = [o for d in disparities for i, o in enumerate(encoding(d)) if i not in unused]
    grads = [torch.randn(o.shape, generator=torch.Generator().manual_seed(i)).to(o.device)
             for i, o in enumerate(outputs)]
    return encoding, torch.autograd.grad(outputs, sources, grads, allow_unused=True)


@pytest.mark.parametrize("corr_mode", ["stored", "features"])
@pytest.mark.parametrize("unused", [(), (1, 3)], ids=["all outputs", "some unused"])
def test_training_sums_source_gradients_in_place_as_autograd(corr_mode, unused, device, generator):
    """Eager training through the encodings adds the iterations' source gradients in place: bitwise the
    sums autograd makes of the functional op's per-iteration gradients (fp32)."""
    volumes = [torch.randn(2, 4, 24, 3, 11, generator=generator).to(device).requires_grad_() for _ in range(3)]
    left, right = (torch.randn(2, 8, 3, 11, generator=generator).to(device).requires_grad_() for _ in range(2))
    disparities = [(torch.rand(2, 1, 3, 11, generator=generator) * 40 - 5).to(device) for _ in range(5)]
    sources = [*volumes, left, right]

    def encoding():
        return igev_ext.CombinedGeoEncoding(volumes, left, right, corr_mode=corr_mode)

    encoding_in_place, in_place = _training_gradients(encoding, sources, disparities, unused)
    assert encoding_in_place._lookup._accumulated is not None  # the in-place path ran
    functional = encoding()
    functional._lookup._accumulates = lambda: False
    _, expected = _training_gradients(lambda: functional, sources, disparities, unused)
    assert functional._lookup._accumulated is None
    for got, want in zip(in_place, expected):
        assert torch.equal(got, want)


def test_in_place_sums_restart_for_every_backward_pass(device, generator):
    """retain_graph: a second backward pass sums afresh; a pass over one iteration's graph sums that one."""
    volume = torch.randn(1, 4, 24, 2, 9, generator=generator).to(device).requires_grad_()
    disparities = [(torch.rand(1, 1, 2, 9, generator=generator) * 20).to(device) for _ in range(3)]
    encoding = igev_ext.GeoEncoding(volume)
    outputs = [encoding(d) for d in disparities]
    loss = sum(o.square().sum() for o in outputs)
    first = torch.autograd.grad(loss, volume, retain_graph=True)[0]
    assert torch.equal(torch.autograd.grad(loss, volume, retain_graph=True)[0], first)
    one = torch.autograd.grad(outputs[0].sum(), volume)[0]
    expected = torch.autograd.grad(igev_ext.geo_volume_lookup([volume], disparities[0], (1.0,), (2,), 4)[0].sum(),
                                   volume)[0]
    assert torch.equal(one, expected)


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
def test_in_place_sums_of_half_volumes_are_fp32(dtype, device, generator):
    """Half-precision volumes: the iterations' gradients are summed in fp32 and rounded once, so they are
    at least as close to the float64 sum as autograd's sums in the volume's dtype."""
    volume = torch.randn(1, 4, 24, 2, 9, generator=generator).to(device, dtype).requires_grad_()
    disparities = [(torch.rand(1, 1, 2, 9, generator=generator) * 20).to(device) for _ in range(8)]
    grads = [torch.randn(1, 72, 2, 9, generator=generator).to(device) for _ in disparities]
    encoding = igev_ext.GeoEncoding(volume)
    in_place = torch.autograd.grad([encoding(d) for d in disparities], volume, grads)[0]
    functional = torch.autograd.grad([igev_ext.geo_volume_lookup([volume], d, (1.0,), (2,), 4)[0]
                                      for d in disparities], volume, grads)[0]
    volume64 = volume.detach().double().requires_grad_()
    exact = torch.autograd.grad([reference.geo_volume_lookup([volume64], d.double(), (1.0,), (2,), 4)[0]
                                 for d in disparities], volume64, [g.double() for g in grads])[0]
    assert in_place.dtype == dtype
    assert (in_place.double() - exact).abs().max() <= (functional.double() - exact).abs().max()


def test_accumulate_ops_opcheck(device, generator):
    disp = (torch.rand(1, 1, 2, 5, generator=generator) * 10).to(device)
    buffers = [torch.zeros(1, 4, 16, 2, 5, device=device), torch.zeros(1, 4, 8, 2, 5, device=device)]
    grads = [torch.randn(1, 72, 2, 5, generator=generator).to(device),
             torch.randn(1, 36, 2, 5, generator=generator).to(device)]
    other = (torch.rand(1, 1, 2, 5, generator=generator) * 10).to(device)
    more = [torch.randn(g.shape, generator=generator).to(device) for g in grads]
    torch.library.opcheck(torch.ops.igev_ext.geo_volume_lookup_backward_accumulate.default,
                          (buffers, grads + more, [disp, other], [1.0, 0.5], [2, 1], 4))
    with pytest.raises(ValueError, match=r"expected len\(disps\) \* len\(grad_volumes\) = 2 \* 2 gradients, got 2"):
        torch.ops.igev_ext.geo_volume_lookup_backward_accumulate(buffers, grads, [disp, other], [1.0, 0.5], [2, 1], 4)
    with pytest.raises(ValueError, match="disps must be non-empty"):
        torch.ops.igev_ext.geo_volume_lookup_backward_accumulate(buffers, [], [], [1.0, 0.5], [2, 1], 4)
    with pytest.raises(RuntimeError, match=r"grads\[2\] must have shape \[1, 72, 2, 5\]"):
        torch.ops.igev_ext.geo_volume_lookup_backward_accumulate(buffers, grads + grads[::-1], [disp, other],
                                                                 [1.0, 0.5], [2, 1], 4)
    corr_buffer = torch.zeros(1, 2, 5, 8, device=device)
    corr_grads = [torch.randn(1, 18, 2, 5, generator=generator).to(device) for _ in range(2)]
    torch.library.opcheck(torch.ops.igev_ext.corr_lookup_backward_accumulate.default,
                          (corr_buffer, corr_grads, [disp, other], 2, 4))
    with pytest.raises(RuntimeError, match="accumulation buffer 0 must be a contiguous float32 or float64"):
        torch.ops.igev_ext.corr_lookup_backward_accumulate(corr_buffer.half(), corr_grads[:1], [disp], 2, 4)
    with pytest.raises(ValueError, match="grads and disps must be non-empty and of one length, got 2 and 1"):
        torch.ops.igev_ext.corr_lookup_backward_accumulate(corr_buffer, corr_grads, [disp], 2, 4)
    with pytest.raises(RuntimeError, match=r"grads\[1\] must have shape \[1, 18, 2, 5\], got \[1, 9, 2, 5\]"):
        torch.ops.igev_ext.corr_lookup_backward_accumulate(corr_buffer, [corr_grads[0], corr_grads[1][:, :9]],
                                                           [disp, other], 2, 4)


def test_gradient_sum_buffers(device):
    """Zeroed contiguous buffers of the sources' shapes: fp64 for fp64 sources, fp32 for every other dtype,
    on the sources' device; large CPU ones too (they are allocated on huge pages)."""
    sources = [torch.randn(2, 3, 4, 5, 6, device=device).transpose(1, 2), torch.randn(1, 2, 3, device=device).half(),
               torch.randn(2, 3, device=device, dtype=torch.float64), torch.randn(0, 3, device=device).bfloat16(),
               torch.full((1, 8, 48, 40, 100), float("nan"), device=device)]  # 6 MiB: the huge-page path on CPU
    buffers = torch.ops.igev_ext.gradient_sum_buffers(sources)
    assert [b.shape for b in buffers] == [s.shape for s in sources]
    assert [b.dtype for b in buffers] == [torch.float32, torch.float32, torch.float64, torch.float32, torch.float32]
    assert all(b.is_contiguous() and b.device == s.device and (b == 0).all() for b, s in zip(buffers, sources))
    torch.library.opcheck(torch.ops.igev_ext.gradient_sum_buffers.default, (sources[:4],))
