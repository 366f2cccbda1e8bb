"""The CUDA kernels of the lookups and the context upsampling, run on the CPU, against float64 math.

CI has no GPU, so the CUDA kernels' own indexing and arithmetic would otherwise go untested there.
``csrc/cuda/geometry_lookup_kernels.cuh`` and the device code of ``feature_corr_lookup_cuda.cu`` and
``context_upsample_cuda.cu`` have no ATen in them; ``tests/cuda_emulation`` compiles them as plain
C++ and runs every thread of their real launch geometry, in float64: a thread after another where
threads share nothing, as cooperative threads where they share memory or barriers (the volume gradient's
line walk, the correlation gradient's warps, the on-the-fly correlation's dR with a row's counting sort in
shared memory and warp scans; see ``test_cuda_volume_kernels_emulated.py``). Outputs are poisoned
with NaN first; values and gradients are compared with the docs/ops.md §4 oracle or the §5 reference and
their autograd gradients.
"""

import ctypes

import pytest
import torch

from igev_ext import reference
from helpers import assert_close, compile_emulated_kernels, emulator_compiler, int64s, oracle_corr, oracle_geo

pytestmark = pytest.mark.skipif(emulator_compiler() is None, reason="no C++ compiler")


@pytest.fixture(scope="module")
def kernels(tmp_path_factory):
    return compile_emulated_kernels(["geometry_lookup_kernels.cpp", "feature_corr_lookup_kernels.cpp",
                                     "context_upsample_kernels.cpp"], tmp_path_factory.mktemp("emulated"))


def _pointer(tensor):
    return ctypes.c_void_p(tensor.data_ptr())


def _lookups(grads, disps):
    """The (grads, disps, count) arguments of the emulated volume backward: pointer arrays of its lookups."""
    pointers = ctypes.c_void_p * len(grads)
    return (pointers(*(t.data_ptr() for t in grads)), pointers(*(t.data_ptr() for t in disps)),
            ctypes.c_int(len(grads)))


def _check_in_place_sums(generator, source, grad, disp, grad_ref, draw_disp, oracle, accumulate):
    """A training step's in-place sums: an existing buffer gains exactly the gradients of every lookup (``grad`` at
    ``disp``, whose oracle gradient is ``grad_ref``, and two more drawn), and one launch over the lookups adds what
    one launch per lookup adds, bit for bit (the order of the additions). ``accumulate(lookups, buffer)`` runs the
    accumulating kernel."""
    disps = [disp, draw_disp(), draw_disp()]
    grads = [grad] + [torch.randn(grad.shape, generator=generator, dtype=torch.float64) for _ in disps[1:]]
    expected = grad_ref.clone()
    for g, d in zip(grads[1:], disps[1:]):
        finite, keep = _finite(d)
        leaf = source.clone().requires_grad_()
        expected += torch.autograd.grad(oracle(leaf, finite), leaf, g * keep)[0]
    buffer = torch.randn(source.shape, generator=generator, dtype=torch.float64)
    summed, chained = buffer.clone(), buffer.clone()
    accumulate(_lookups(grads, disps), summed)
    assert_close(summed, buffer + expected, torch.float64)
    for g, d in zip(grads, disps):
        accumulate(_lookups([g], [d]), chained)
    assert torch.equal(summed, chained)


def _nan_like(shape):
    return torch.full(shape, float("nan"), dtype=torch.float64)


def _disparity(generator, batch, height, width, extent):
    """Disparities across and beyond [0, extent); pixels 0, 1, 2 at NaN, inf and far out (1e20)."""
    disp = torch.rand(batch, 1, height, width, generator=generator, dtype=torch.float64) * (extent + 8) - 4
    disp.view(-1)[:3] = torch.tensor([float("nan"), float("inf"), 1e20], dtype=torch.float64)
    return disp


def _check_special_pixels(out):
    """A NaN or inf position reads NaN at every tap (as grid_sample); one far out reads zero padding."""
    taps = out.permute(0, 2, 3, 1).reshape(-1, out.shape[1])
    assert torch.isnan(taps[:2]).all() and (taps[2] == 0).all()


def _finite(disp):
    """The disparity with the special pixels at 0: the oracle's input; their output gradient is 0."""
    keep = torch.isfinite(disp) & (disp.abs() < 1e6)
    return disp.where(keep, 0.0), keep


# (B, C, D, H, W, levels, radius, scale, layout): odd D (the sample pooling drops), D = 1, a 1-bin
# top level, W = 1, a volume with bins fastest in memory (as the networks' permuted volumes), the line walk's
# most levels.
VOLUME_CASES = [
    (2, 3, 48, 3, 37, 2, 4, 1.0, "contiguous"),
    (1, 2, 13, 2, 300, 3, 2, 0.5, "bins fastest"),
    (2, 1, 7, 1, 5, 3, 1, 0.25, "contiguous"),
    (3, 2, 1, 2, 9, 1, 3, 2.0, "contiguous"),
    (1, 4, 20, 5, 1, 2, 4, 1.0, "bins fastest"),
    (1, 2, 40, 2, 33, 4, 6, 1.0, "contiguous"),  # four levels, a window wider than the top level's 5 bins
]


@pytest.mark.parametrize("walk", ["chunks", "line"])
@pytest.mark.parametrize("batch,channels,bins,height,width,levels,radius,scale,layout", VOLUME_CASES)
def test_volume_lookup_kernels(kernels, batch, channels, bins, height, width, levels, radius, scale, layout, walk):
    """The forward and the disparity gradient, and the volume gradient by either walk of its line (the host entry's
    choice: ``volume_line_walk_fits``); the line walk's sums equal the chunk walk's bit for bit."""
    generator = torch.Generator().manual_seed(batch * 1000 + bins)
    volume = torch.randn(batch, channels, bins, height, width, generator=generator, dtype=torch.float64)
    if layout == "bins fastest":
        volume = volume.permute(0, 3, 4, 1, 2).contiguous().permute(0, 3, 4, 1, 2)
    disp = _disparity(generator, batch, height, width, bins / scale)
    shape, strides = int64s(volume.shape), int64s(volume.stride())
    scale_, levels_, radius_ = ctypes.c_double(scale), ctypes.c_int64(levels), ctypes.c_int64(radius)

    out = _nan_like((batch, levels * channels * (2 * radius + 1), height, width))
    kernels.volume_forward(_pointer(volume), shape, strides, _pointer(disp), scale_, levels_, radius_, _pointer(out))
    _check_special_pixels(out)
    finite, keep = _finite(disp)
    volume_ref = volume.clone().requires_grad_()
    disp_ref = finite.clone().requires_grad_()
    expected = oracle_geo(volume_ref, disp_ref, scale, levels, radius)
    assert_close(out.where(keep, 0.0), expected.detach().where(keep, 0.0), torch.float64)

    grad = torch.randn(out.shape, generator=generator, dtype=torch.float64) * keep
    grad_volume_ref, grad_disp_ref = torch.autograd.grad(expected, [volume_ref, disp_ref], grad)
    backward = kernels.volume_backward if walk == "chunks" else kernels.volume_line_backward
    assert kernels.volume_line_walk_fits_double(ctypes.c_int64(bins), levels_, radius_)  # every case fits the line walk too
    grad_volume = _nan_like(volume.shape)  # contiguous, as the host entry allocates it
    backward(*_lookups([grad], [disp]), shape, scale_, levels_, radius_, _pointer(grad_volume), 0)
    assert_close(grad_volume, grad_volume_ref, torch.float64)
    if walk == "line":  # one lookup into a fresh gradient, three added to a buffer: the chunk walk's bits
        by_chunks = _nan_like(volume.shape)
        kernels.volume_backward(*_lookups([grad], [disp]), shape, scale_, levels_, radius_, _pointer(by_chunks), 0)
        assert torch.equal(grad_volume, by_chunks)
        disps = [disp] + [_disparity(generator, batch, height, width, bins / scale) for _ in range(2)]
        grads = [grad] + [torch.randn(grad.shape, generator=generator, dtype=torch.float64) for _ in range(2)]
        by_line = torch.randn(volume.shape, generator=generator, dtype=torch.float64)
        by_chunks = by_line.clone()
        kernels.volume_line_backward(*_lookups(grads, disps), shape, scale_, levels_, radius_, _pointer(by_line), 1)
        kernels.volume_backward(*_lookups(grads, disps), shape, scale_, levels_, radius_, _pointer(by_chunks), 1)
        assert torch.equal(by_line, by_chunks)

    _check_in_place_sums(generator, volume, grad, disp, grad_volume_ref, lambda: _disparity(
        generator, batch, height, width, bins / scale), lambda source, d: oracle_geo(source, d, scale, levels, radius),
        lambda lookups, buffer: backward(*lookups, shape, scale_, levels_, radius_, _pointer(buffer), 1))

    grad_disp = torch.zeros_like(disp)  # the host entry zeroes it, then each volume adds its share
    kernels.volume_disp_backward(_pointer(grad), _pointer(volume), shape, strides, _pointer(disp), scale_, levels_,
                                 radius_, _pointer(grad_disp))
    assert_close(grad_disp.where(keep, 0.0), grad_disp_ref, torch.float64)


# (B, H, W, W2, levels, radius, layout): W2 = 1, W != W2, a correlation with w fastest in memory, more taps than the
# gradient's warp stages (3 * 25 > kCorrStagedTaps: the rest read in place)
CORR_CASES = [
    (2, 3, 40, 40, 2, 4, "contiguous"),
    (1, 2, 9, 300, 3, 2, "transposed"),
    (2, 1, 2, 1, 1, 1, "contiguous"),
    (1, 2, 30, 70, 3, 12, "contiguous"),
]


@pytest.mark.parametrize("batch,height,width,width2,levels,radius,layout", CORR_CASES)
def test_corr_lookup_kernels(kernels, batch, height, width, width2, levels, radius, layout):
    generator = torch.Generator().manual_seed(width2)
    corr = torch.randn(batch, height, width, width2, generator=generator, dtype=torch.float64)
    if layout == "transposed":
        corr = corr.transpose(2, 3).contiguous().transpose(2, 3)
    disp = _disparity(generator, batch, height, width, width)
    shape, strides = int64s(corr.shape), int64s(corr.stride())
    levels_, radius_ = ctypes.c_int64(levels), ctypes.c_int64(radius)

    out = _nan_like((batch, levels * (2 * radius + 1), height, width))
    kernels.corr_forward(_pointer(corr), shape, strides, _pointer(disp), levels_, radius_, _pointer(out))
    _check_special_pixels(out)
    finite, keep = _finite(disp)
    corr_ref = corr.clone().requires_grad_()
    disp_ref = finite.clone().requires_grad_()
    expected = oracle_corr(corr_ref, disp_ref, levels, radius)
    assert_close(out.where(keep, 0.0), expected.detach().where(keep, 0.0), torch.float64)

    grad = torch.randn(out.shape, generator=generator, dtype=torch.float64) * keep
    grad_corr_ref, grad_disp_ref = torch.autograd.grad(expected, [corr_ref, disp_ref], grad)
    grad_corr = _nan_like(corr.shape)
    kernels.corr_backward(*_lookups([grad], [disp]), shape, levels_, radius_, _pointer(grad_corr), 0)
    assert_close(grad_corr, grad_corr_ref, torch.float64)
    _check_in_place_sums(generator, corr, grad, disp, grad_corr_ref, lambda: _disparity(
        generator, batch, height, width, width), lambda source, d: oracle_corr(source, d, levels, radius),
        lambda lookups, buffer: kernels.corr_backward(*lookups, shape, levels_, radius_, _pointer(buffer), 1))

    grad_disp = _nan_like(disp.shape)
    kernels.corr_disp_backward(_pointer(grad), _pointer(corr), shape, strides, _pointer(disp), levels_, radius_,
                               _pointer(grad_disp))
    assert_close(grad_disp.where(keep, 0.0), grad_disp_ref, torch.float64)


# (B, C, H, W, W2, levels, radius, layout): W != W2 with channels_last features; C = 40 (two blocks of 32
# channels for dR) over 33 pixels (two 32-pixel chunks in the row sort); W = W2 = 1.
FEATURE_CORR_CASES = [
    (2, 5, 2, 40, 40, 2, 4, "contiguous"),
    (1, 3, 2, 9, 70, 3, 2, "channels_last"),
    (1, 40, 1, 33, 33, 2, 4, "contiguous"),
    (2, 2, 3, 1, 1, 1, 1, "contiguous"),
]


@pytest.mark.parametrize("dtype", [torch.float64, torch.bfloat16])
@pytest.mark.parametrize("batch,channels,height,width,width2,levels,radius,layout", FEATURE_CORR_CASES)
def test_feature_corr_lookup_kernels(kernels, dtype, batch, channels, height, width, width2, levels, radius, layout):
    """bfloat16 features: the lookups, the disparity and their gradients in fp32, as the host entries pass them;
    the features' gradients in bfloat16."""
    lookup = torch.float32 if dtype == torch.bfloat16 else torch.float64
    suffix = "bf16" if dtype == torch.bfloat16 else "f64"
    generator = torch.Generator().manual_seed(channels * 100 + width2)
    left = torch.randn(batch, channels, height, width, generator=generator, dtype=torch.float64).to(dtype)
    right = torch.randn(batch, channels, height, width2, generator=generator, dtype=torch.float64).to(dtype)
    if layout == "channels_last":
        left, right = (t.contiguous(memory_format=torch.channels_last) for t in (left, right))
    disp = _disparity(generator, batch, height, width, width2).to(lookup)
    features = (_pointer(left), int64s(left.stride()), _pointer(right), int64s(right.stride()),
                int64s([batch, channels, height, width, width2]))
    levels_, radius_ = ctypes.c_int64(levels), ctypes.c_int64(radius)

    out = _nan_like((batch, levels * (2 * radius + 1), height, width)).to(lookup)
    getattr(kernels, f"feature_corr_forward_{suffix}")(*features, _pointer(disp), levels_, radius_, _pointer(out))
    _check_special_pixels(out)
    finite, keep = _finite(disp.double())
    left_ref, right_ref, disp_ref = (t.double().requires_grad_() for t in (left, right, finite))
    expected = oracle_corr(reference.all_pairs_correlation(left_ref, right_ref), disp_ref, levels, radius)
    assert_close(out.where(keep, 0.0), expected.detach().where(keep, 0.0), lookup)

    grad = (torch.randn(out.shape, generator=generator, dtype=torch.float64) * keep).to(lookup)
    grad_left_ref, grad_right_ref, grad_disp_ref = torch.autograd.grad(expected, [left_ref, right_ref, disp_ref],
                                                                       grad.double())
    backward = getattr(kernels, f"feature_corr_backward_{suffix}")

    def feature_grads():
        grad_left = _nan_like((batch, channels, height, width)).to(dtype)
        grad_right = _nan_like((batch, channels, height, width2)).to(dtype)
        backward(_pointer(grad), *features[:4], features[4], _pointer(disp), levels_, radius_, _pointer(grad_left),
                 _pointer(grad_right))
        return grad_left, grad_right

    grad_left, grad_right = feature_grads()
    assert_close(grad_left, grad_left_ref, dtype)
    assert_close(grad_right, grad_right_ref, dtype)
    try:  # dR's blocks share a row sort: other thread schedules must give the same bits (no race)
        for schedule in (1, 7):
            kernels.emulation_set_schedule(schedule)
            again = feature_grads()[1]
            assert torch.equal(again.view(torch.uint8), grad_right.view(torch.uint8)), f"schedule {schedule}"
    finally:
        kernels.emulation_set_schedule(0)

    grad_disp = _nan_like(disp.shape).to(lookup)
    getattr(kernels, f"feature_corr_disp_backward_{suffix}")(_pointer(grad), *features, _pointer(disp), levels_,
                                                             radius_, _pointer(grad_disp))
    assert_close(grad_disp.where(keep, 0.0), grad_disp_ref, lookup)


# (B, h, w, factor): the networks' x4, a 1x1 coarse image (every neighbour but the centre outside), x1, x3
UPSAMPLE_CASES = [(2, 3, 5, 4), (1, 1, 1, 4), (1, 4, 2, 1), (3, 2, 3, 3)]


@pytest.mark.parametrize("batch,height,width,factor", UPSAMPLE_CASES)
def test_context_upsample_kernels(kernels, batch, height, width, factor):
    generator = torch.Generator().manual_seed(height * 10 + width)
    disp_low = torch.randn(batch, 1, height, width, generator=generator, dtype=torch.float64).requires_grad_()
    logits = torch.randn(batch, 9, factor * height, factor * width, generator=generator, dtype=torch.float64)
    weights = logits.softmax(1).requires_grad_()
    shape = int64s([batch, height, width, factor * height, factor * width, factor])

    out = _nan_like((batch, 1, factor * height, factor * width))
    kernels.upsample_forward(_pointer(disp_low), _pointer(weights), shape, _pointer(out))
    expected = reference.context_upsample(disp_low, weights)
    assert_close(out, expected.detach(), torch.float64)

    grad = torch.randn(out.shape, generator=generator, dtype=torch.float64)
    grad_disp_ref, grad_weights_ref = torch.autograd.grad(expected, [disp_low, weights], grad)
    grad_disp, grad_weights = _nan_like(disp_low.shape), _nan_like(weights.shape)
    kernels.upsample_backward(_pointer(grad), _pointer(disp_low), _pointer(weights), shape, _pointer(grad_disp),
                              _pointer(grad_weights))
    assert_close(grad_disp, grad_disp_ref, torch.float64)
    assert_close(grad_weights, grad_weights_ref, torch.float64)
