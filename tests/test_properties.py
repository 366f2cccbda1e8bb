"""Property-based tests (hypothesis) of every op and the three encodings against float64 reference math.

Each example draws shapes, a dtype, a memory layout per input (contiguous, channels-last, strided,
stride-0 expanded along the batch, a storage offset), argument values up to each documented bound (the
README's Input checks) and, in some examples, one past it (then the documented ValueError naming the
argument must come, before any kernel runs), and which inputs the backward asks for. The native op's
outputs and the requested gradients must equal float64 math on float64 copies of the same inputs, to the
dtype's tolerance (tests/helpers.py): the pure-torch references for the volumes and the upsampling, the
float64 sampling oracle of tests/helpers.py for the lookups (the references, as the official
``grid_sample`` normalisation, give NaN on a level of one bin, which the bounds allow).

Profiles (tests/conftest.py): ``ci`` (the default: a bounded, derandomized example count) and ``long``
(``python3 -m pytest tests/test_properties.py --hypothesis-profile=long``).
"""

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import igev_ext
from igev_ext import reference
from igev_ext.ops.geometry_lookup import compose

from helpers import assert_close, oracle_corr, oracle_geo

DTYPES = [torch.float64, torch.float32, torch.float16, torch.bfloat16]
LAYOUTS = ["contiguous", "channels_last", "strided", "expanded", "offset"]
pytestmark = pytest.mark.skipif(not igev_ext.backend().cpu_kernels, reason="needs the compiled library")
_FIXTURE = settings(suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


class Oracle:
    """float64 math with the ops' signatures: the references for the volumes and the upsampling, the sampling
    oracle for the lookups."""

    gwc_volume = staticmethod(reference.gwc_volume)
    patch_volume = staticmethod(reference.patch_volume)
    multi_range_volumes = staticmethod(reference.multi_range_volumes)
    context_upsample = staticmethod(reference.context_upsample)
    all_pairs_correlation = staticmethod(reference.all_pairs_correlation)

    @staticmethod
    def geo_volume_lookup(volumes, disp, scales, levels, radius):
        return [oracle_geo(v, disp, s, n, radius) for v, s, n in zip(volumes, scales, levels)]

    @staticmethod
    def corr_lookup(corr, disp, levels, radius):
        return oracle_corr(corr, disp, levels, radius)

    @staticmethod
    def feature_corr_lookup(left, right, disp, levels, radius):
        return oracle_corr(reference.all_pairs_correlation(left, right), disp, levels, radius)

    @staticmethod
    def geometry_lookup(volumes, disp, scales, levels, radius, corr=None, left=None, right=None, corr_levels=2):
        return compose((Oracle.geo_volume_lookup, Oracle.corr_lookup, Oracle.feature_corr_lookup), volumes, disp,
                       scales, levels, radius, corr, left, right, corr_levels)


def _laid_out(leaf: torch.Tensor, layout: str, batch: int) -> torch.Tensor:
    """``leaf`` (batch 1 for "expanded") as a differentiable tensor of ``batch`` in ``layout``."""
    if layout == "expanded":
        return leaf.expand(batch, *leaf.shape[1:])
    if layout == "channels_last" and leaf.dim() in (4, 5):
        return leaf.contiguous(memory_format=torch.channels_last if leaf.dim() == 4 else torch.channels_last_3d)
    if layout == "strided":  # every other element of a buffer twice as wide
        return torch.stack([leaf, torch.zeros_like(leaf)], dim=-1).flatten(-2)[..., ::2]
    if layout == "offset":
        return torch.cat([leaf.new_zeros(3), leaf.flatten()])[3:].view(leaf.shape)
    return leaf


class Inputs:
    """Leaves drawn in float64, their copies in the case's dtype, and each one's layout."""

    def __init__(self, draw, dtype, device):
        self.draw, self.dtype, self.device = draw, dtype, device
        self.leaves, self.layouts = [], []
        self.generator = torch.Generator().manual_seed(draw(st.integers(0, 2**31)))  # examples replay exactly

    def tensor(self, *shape, scale=1.0, dtype=None, layout=True):
        batch = shape[0]
        kind = self.draw(st.sampled_from(LAYOUTS)) if layout else "contiguous"
        base = torch.randn(1 if kind == "expanded" else batch, *shape[1:], generator=self.generator,
                           dtype=torch.float64) * scale
        self.leaves.append(base.to(self.device, dtype or self.dtype))
        self.layouts.append((kind, batch))
        return len(self.leaves) - 1

    def values(self, precision):
        """The inputs as the op sees them: ``precision`` None for the case's dtypes, else float64 copies;
        the leaves that require grad are returned too."""
        leaves = [leaf if precision is None else leaf.double() for leaf in self.leaves]
        leaves = [leaf.detach().requires_grad_(leaf.is_floating_point()) for leaf in leaves]
        return [_laid_out(leaf, kind, batch) for leaf, (kind, batch) in zip(leaves, self.layouts)], leaves


def _compare(draw, inputs, differentiable, run, output_dtypes=None):
    """Runs ``run(tensors, impl)`` natively and on float64 copies with the reference; compares the outputs
    and the gradients of a drawn subset of the ``differentiable`` input indices."""
    subset = draw(st.lists(st.sampled_from(differentiable), unique=True, max_size=len(differentiable)))
    native_in, native_leaves = inputs.values(None)
    expected_in, expected_leaves = inputs.values(torch.float64)
    outputs = run(native_in, igev_ext)
    expected = run(expected_in, Oracle)
    outputs = list(outputs) if isinstance(outputs, (list, tuple)) else [outputs]
    expected = list(expected) if isinstance(expected, (list, tuple)) else [expected]
    assert len(outputs) == len(expected)
    for i, (out, exp) in enumerate(zip(outputs, expected)):
        dtype = output_dtypes[i] if output_dtypes else inputs.dtype
        assert out.dtype == dtype and out.shape == exp.shape
        assert_close(out, exp, dtype)
    if not subset:
        return
    seeds = torch.Generator().manual_seed(draw(st.integers(0, 2**31)))
    grads = [torch.randn(e.shape, generator=seeds, dtype=torch.float64).to(e.device) for e in expected]
    got = torch.autograd.grad(outputs, [native_leaves[i] for i in subset], [g.to(o.dtype) for g, o in
                                                                              zip(grads, outputs)], allow_unused=True)
    want = torch.autograd.grad(expected, [expected_leaves[i] for i in subset], grads, allow_unused=True)
    for i, g, w in zip(subset, got, want):
        w = torch.zeros_like(expected_leaves[i]) if w is None else w
        g = torch.zeros_like(native_leaves[i]) if g is None else g
        assert g.dtype == native_leaves[i].dtype
        assert_close(g, w, native_leaves[i].dtype)


def _rejects(call, error, argument):
    """A past-the-bound argument: the documented error naming it, from the public op and the reference."""
    for impl in (igev_ext, reference):
        with pytest.raises(error, match=argument):
            call(impl)


dtypes = st.sampled_from(DTYPES)


@_FIXTURE
@given(data=st.data(), dtype=dtypes)
def test_gwc_volume(data, dtype, device):
    draw = data.draw
    groups, per_group = draw(st.integers(1, 3)), draw(st.integers(1, 3))
    batch, height, width, max_disp = draw(st.integers(1, 2)), draw(st.integers(1, 3)), draw(st.integers(1, 8)), \
        draw(st.integers(1, 10))
    inputs = Inputs(draw, dtype, device)
    inputs.tensor(batch, groups * per_group, height, width)
    inputs.tensor(batch, groups * per_group, height, width)
    if draw(st.booleans()):
        left, right = inputs.values(None)[0]
        bad = draw(st.sampled_from([("max_disp", 0, groups), ("num_groups", max_disp, 0),
                                    ("num_groups", max_disp, groups * per_group + 1)]))
        _rejects(lambda m: m.gwc_volume(left, right, bad[1], bad[2]), ValueError, bad[0])
    _compare(draw, inputs, [0, 1], lambda t, m: m.gwc_volume(t[0], t[1], max_disp, groups))


@_FIXTURE
@given(data=st.data(), dtype=dtypes)
def test_patch_volume(data, dtype, device):
    draw = data.draw
    groups, k, bins, outputs = draw(st.integers(1, 3)), draw(st.integers(1, 3)), draw(st.integers(1, 4)), \
        draw(st.integers(1, 3))
    batch, height, width = draw(st.integers(1, 2)), draw(st.integers(1, 2)), draw(st.integers(1, 9))
    five_d = draw(st.booleans())
    inputs = Inputs(draw, dtype, device)
    inputs.tensor(batch, groups * 2, height, width)
    inputs.tensor(batch, groups * 2, height, width)
    weight_shape = (outputs, groups, k, 1, 1) if five_d else (outputs, groups, k)
    inputs.tensor(*weight_shape, layout=False)
    if draw(st.booleans()) and k > 1:
        left, right, weight = inputs.values(None)[0]
        _rejects(lambda m: m.patch_volume(left, right, weight, k * bins + 1, groups), ValueError, "max_disp")
    _compare(draw, inputs, [0, 1, 2], lambda t, m: m.patch_volume(t[0], t[1], t[2], k * bins, groups))


@_FIXTURE
@given(data=st.data(), dtype=dtypes)
def test_multi_range_volumes(data, dtype, device):
    draw = data.draw
    groups, bins = draw(st.integers(1, 2)), draw(st.integers(1, 3))
    sizes = sorted(draw(st.lists(st.integers(2, 4), unique=True, max_size=2)))
    ranges = (bins, *(bins * k for k in sizes))
    batch, height, width = draw(st.integers(1, 2)), draw(st.integers(1, 2)), draw(st.integers(1, 9))
    inputs = Inputs(draw, dtype, device)
    inputs.tensor(batch, groups * 2, height, width)
    inputs.tensor(batch, groups * 2, height, width)
    for k in sizes:
        inputs.tensor(draw(st.integers(1, 3)), groups, k, layout=False)
    if draw(st.booleans()):
        left, right, *weights = inputs.values(None)[0]
        _rejects(lambda m: m.multi_range_volumes(left, right, weights, (0, *ranges[1:]), groups), ValueError,
                 r"ranges\[0\]")
    _compare(draw, inputs, list(range(2 + len(sizes))),
             lambda t, m: m.multi_range_volumes(t[0], t[1], t[2:], ranges, groups))


def _disparity(draw, batch, height, width, reach, device):
    """Positions over and past the line (negative, beyond its end), fp32 as the models pass them."""
    values = draw(st.lists(st.floats(-3.0, reach + 3.0, width=32), min_size=batch * height * width,
                           max_size=batch * height * width))
    return torch.tensor(values, dtype=torch.float32, device=device).view(batch, 1, height, width)


def _levels_past(draw, bins):
    return bins.bit_length() + draw(st.integers(1, 3))


@_FIXTURE
@given(data=st.data(), dtype=dtypes)
def test_geo_volume_lookup(data, dtype, device):
    draw = data.draw
    batch, height, width, radius = draw(st.integers(1, 2)), draw(st.integers(1, 2)), draw(st.integers(1, 6)), \
        draw(st.integers(0, 4))
    count = draw(st.integers(1, 3))
    bins = [draw(st.integers(1, 12)) for _ in range(count)]
    levels = [draw(st.integers(1, b.bit_length())) for b in bins]
    scales = [draw(st.sampled_from([1.0, 0.5, 0.25, 0.7])) for _ in range(count)]
    inputs = Inputs(draw, dtype, device)
    for b in bins:
        inputs.tensor(batch, draw(st.integers(1, 3)), b, height, width)
    disp = _disparity(draw, batch, height, width, max(bins), device)
    if draw(st.booleans()):
        volumes = inputs.values(None)[0]
        past = [*levels[:-1], _levels_past(draw, bins[-1])]
        _rejects(lambda m: m.geo_volume_lookup(volumes, disp, scales, past, radius), ValueError,
                 rf"levels\[{count - 1}\]")
        _rejects(lambda m: m.geo_volume_lookup(volumes, disp, scales, levels, -1), ValueError, "radius")
    _compare(draw, inputs, list(range(count)), lambda t, m: m.geo_volume_lookup(t, disp, scales, levels, radius),
             [torch.float64 if dtype == torch.float64 else torch.float32] * count)


@_FIXTURE
@given(data=st.data(), dtype=dtypes)
def test_corr_lookups(data, dtype, device):
    """The stored correlation's lookup and the on-the-fly one over the same features."""
    draw = data.draw
    batch, channels, height, width, width2 = draw(st.integers(1, 2)), draw(st.integers(1, 4)), \
        draw(st.integers(1, 2)), draw(st.integers(1, 6)), draw(st.integers(1, 10))
    radius, levels = draw(st.integers(0, 4)), draw(st.integers(1, width2.bit_length()))
    inputs = Inputs(draw, dtype, device)
    inputs.tensor(batch, channels, height, width)
    inputs.tensor(batch, channels, height, width2)
    disp = _disparity(draw, batch, height, width, width2, device)
    out_dtype = torch.float64 if dtype == torch.float64 else torch.float32
    if draw(st.booleans()):
        left, right = inputs.values(None)[0]
        _rejects(lambda m: m.feature_corr_lookup(left, right, disp, _levels_past(draw, width2), radius), ValueError,
                 "levels")
    _compare(draw, inputs, [0, 1], lambda t, m: m.feature_corr_lookup(t[0], t[1], disp, levels, radius), [out_dtype])
    _compare(draw, inputs, [0, 1], lambda t, m: m.corr_lookup(m.all_pairs_correlation(t[0], t[1]), disp, levels,
                                                              radius), [out_dtype])


@_FIXTURE
@given(data=st.data(), dtype=dtypes)
def test_geometry_lookup(data, dtype, device):
    draw = data.draw
    batch, height, width, radius = draw(st.integers(1, 2)), draw(st.integers(1, 2)), draw(st.integers(1, 6)), \
        draw(st.integers(0, 3))
    source = draw(st.sampled_from(["none", "stored", "features"]))
    count = draw(st.integers(0 if source != "none" else 1, 2))
    bins = [draw(st.integers(1, 10)) for _ in range(count)]
    levels = [draw(st.integers(1, b.bit_length())) for b in bins]
    scales = [draw(st.sampled_from([1.0, 0.5, 0.25])) for _ in range(count)]
    inputs = Inputs(draw, dtype, device)
    for b in bins:
        inputs.tensor(batch, draw(st.integers(1, 2)), b, height, width)
    width2 = draw(st.integers(1, 8))
    if source != "none":
        inputs.tensor(batch, 3, height, width)
        inputs.tensor(batch, 3, height, width2)
    corr_levels = draw(st.integers(1, width2.bit_length()))
    disp = _disparity(draw, batch, height, width, max(bins + [width2]), device)

    def run(t, m):
        volumes, features = t[:count], t[count:]
        corr = m.all_pairs_correlation(*features) if source == "stored" else None
        left, right = features if source == "features" else (None, None)
        return m.geometry_lookup(volumes, disp, scales, levels, radius, corr=corr, left=left, right=right,
                                 corr_levels=corr_levels)

    out_dtype = torch.float64 if dtype == torch.float64 else torch.float32
    _compare(draw, inputs, list(range(len(inputs.leaves))), run,
             [out_dtype] * (count + (source != "none")))


@_FIXTURE
@given(data=st.data(), dtype=dtypes)
def test_context_upsample(data, dtype, device):
    draw = data.draw
    batch, height, width, factor = draw(st.integers(1, 2)), draw(st.integers(1, 4)), draw(st.integers(1, 4)), \
        draw(st.integers(1, 4))
    inputs = Inputs(draw, dtype, device)
    inputs.tensor(batch, 1, height, width, scale=4.0)
    inputs.tensor(batch, 9, factor * height, factor * width)
    if draw(st.booleans()):
        disp_low, up_weights = inputs.values(None)[0]
        _rejects(lambda m: m.context_upsample(disp_low, up_weights[..., :-1]), ValueError, "up_weights")
    _compare(draw, inputs, [0, 1], lambda t, m: m.context_upsample(t[0], t[1]))


def _reference_encoding(kind, volumes, left, right, radius, levels):
    """The encodings' outputs from the oracle lookups: IGEV++'s four, RT-IGEV's one, IGEV-Stereo's
    interleaving of its volume and correlation per level."""
    if kind == "GeoEncoding":
        return lambda d: Oracle.geo_volume_lookup(volumes[:1], d, (1.0,), (levels,), radius)[0]
    corr = reference.all_pairs_correlation(left, right)
    if kind == "CombinedGeoEncoding":
        return lambda d: Oracle.geometry_lookup(volumes, d, (1.0, 0.5, 0.25), (levels, 1, 1), radius, corr=corr,
                                                corr_levels=levels)

    def stereo(d):
        geo, cor = Oracle.geometry_lookup(volumes[:1], d, (1.0,), (levels,), radius, corr=corr, corr_levels=levels)
        g, c = geo.shape[1] // levels, cor.shape[1] // levels
        return torch.cat([p for i in range(levels) for p in (geo[:, i * g:(i + 1) * g], cor[:, i * c:(i + 1) * c])],
                         dim=1)
    return stereo


@_FIXTURE
@given(data=st.data(), dtype=dtypes, kind=st.sampled_from(["CombinedGeoEncoding", "GeoEncoding",
                                                            "StereoGeoEncoding"]),
       corr_mode=st.sampled_from(["stored", "features"]))
def test_encodings_over_iterations(data, dtype, kind, corr_mode, device):
    """An encoding called over several iterations, as the GRUs do (the native encodings sum the sources'
    gradients in place across them), against the reference lookups with autograd's sums."""
    draw = data.draw
    batch, height, width, radius = draw(st.integers(1, 2)), draw(st.integers(1, 2)), draw(st.integers(2, 6)), \
        draw(st.integers(1, 4))
    bins = draw(st.integers(2, 12))
    levels = draw(st.integers(1, min(bins.bit_length(), width.bit_length())))
    count = 3 if kind == "CombinedGeoEncoding" else 1
    inputs = Inputs(draw, dtype, device)
    channels = draw(st.integers(1, 3))
    for i in range(count):
        inputs.tensor(batch, channels, max(1, bins >> i), height, width)
    inputs.tensor(batch, 4, height, width)
    inputs.tensor(batch, 4, height, width)
    disps = [_disparity(draw, batch, height, width, bins, device) for _ in range(draw(st.integers(1, 3)))]

    def run(t, m):
        volumes, left, right = t[:count], t[count], t[count + 1]
        if m is Oracle:
            step = _reference_encoding(kind, volumes, left, right, radius, levels)
        elif kind == "GeoEncoding":
            step = igev_ext.GeoEncoding(volumes[0], num_levels=levels, radius=radius)
        else:
            step = getattr(igev_ext, kind)(volumes if count == 3 else volumes[0], left, right, radius=radius,
                                           num_levels=levels, corr_mode=corr_mode)
        outputs = [step(d) for d in disps]
        outputs = [o if isinstance(o, (list, tuple)) else [o] for o in outputs]
        return [sum(parts) for parts in zip(*outputs)]

    differentiable = list(range(count)) + ([count, count + 1] if kind != "GeoEncoding" else [])
    out_dtype = torch.float64 if dtype == torch.float64 else torch.float32
    _compare(draw, inputs, differentiable, run, [out_dtype] * (4 if count == 3 else 1))


def test_documented_bounds_are_accepted_by_the_checks():
    """The upper bounds themselves (too large to run here) pass the checks: radius 2**24, and 63 levels
    where no pixel is looked up."""
    volume, disp = torch.zeros(1, 1, 4, 0, 3), torch.zeros(1, 1, 0, 3)
    assert igev_ext._checks.check_radius("op", 2**24) == 2**24
    assert igev_ext.geo_volume_lookup([volume], disp, [1.0], [63], 0)[0].shape == (1, 63, 0, 3)
    with pytest.raises(ValueError, match=r"levels\[0\] must be an int in \[1, 63\], got 64"):
        igev_ext.geo_volume_lookup([volume], disp, [1.0], [64], 0)
