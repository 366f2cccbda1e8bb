"""CUDA lookup kernels against the CPU kernels (themselves tested against float64 math), without host
syncs and on a non-default stream. Skipped without a GPU."""

import pytest
import torch

import igev_ext

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")


def _smooth_disparity(batch, height, width, generator, spread):
    """A ramp with noise, some negative and some far-out pixels, as late GRU iterations can produce."""
    ramp = torch.linspace(-3, 0.7 * width, width).view(1, 1, 1, width)
    disp = ramp + spread * torch.randn(batch, 1, height, width, generator=generator)
    disp[..., 0, :3] = torch.tensor([-40.0, 500.0, float(width) + 7.5])
    return disp


def _grads_of(outputs, inputs, generator):
    grads = [torch.randn(o.shape, generator=generator).to(o.device) for o in outputs]
    return torch.autograd.grad(outputs, inputs, grads)


def _cuda_and_cpu(fn, tensors):
    """fn(*tensors) and its gradients on CUDA and on the CPU, from the same values and output gradients."""
    results = []
    for device in ("cuda", "cpu"):
        inputs = [t.detach().to(device).requires_grad_(t.requires_grad) for t in tensors]
        outputs = fn(*inputs)
        differentiable = [t for t in inputs if t.requires_grad]
        results.append((outputs, _grads_of(outputs, differentiable, torch.Generator().manual_seed(7))))
    return results


def _assert_all_close(actual, expected, rtol=1e-5, atol=1e-5):
    for a, e in zip(actual, expected):
        assert not torch.isnan(a).any(), "NaN in a CUDA result: an element was not written"
        torch.testing.assert_close(a.cpu().float(), e.cpu().float(), rtol=rtol, atol=atol)


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_geo_volume_lookup_cuda_matches_cpu(dtype, generator):
    # IGEV++'s three volumes, the medium one in a channels-last-3d layout (read in place).
    volumes = [torch.randn(2, 8, bins, 5, 70, generator=generator).to(dtype) for bins in (48, 24, 12)]
    volumes[1] = volumes[1].to(memory_format=torch.channels_last_3d)
    volumes = [v.requires_grad_() for v in volumes]
    disp = _smooth_disparity(2, 5, 70, generator, 3.0)
    (cuda_out, cuda_grads), (cpu_out, cpu_grads) = _cuda_and_cpu(
        lambda *v: igev_ext.geo_volume_lookup(v[:3], v[3], (1.0, 0.5, 0.25), (2, 1, 1), 4), [*volumes, disp])
    _assert_all_close(cuda_out, cpu_out)  # fp32 math on identical values
    # bf16 gradients: the fp32 sums may differ in their last bit (FMA contraction), then round to bf16.
    tolerance = 1e-5 if dtype == torch.float32 else 2 ** -8
    _assert_all_close(cuda_grads, cpu_grads, rtol=tolerance, atol=tolerance)


@pytest.mark.parametrize("dtype,bins,levels", [(torch.float32, 64, 4), (torch.float64, 48, 2)])
def test_volume_gradient_line_walk_past_48_kib_of_shared_memory(dtype, bins, levels, generator):
    # The line walk's columns (bins, then every level's taps) of 128 threads: (64 + 4 * 9) * 4 B and (48 + 2 * 9) * 8 B
    # a thread are over 48 KiB a block, the launch's opt-in path.
    volume = torch.randn(2, 3, bins, 3, 40, generator=generator, dtype=dtype).requires_grad_()
    disp = _smooth_disparity(2, 3, 40, generator, 3.0)
    (cuda_out, cuda_grads), (cpu_out, cpu_grads) = _cuda_and_cpu(
        lambda v, d: igev_ext.geo_volume_lookup([v], d, (1.0,), (levels,), 4), [volume, disp])
    _assert_all_close(cuda_out, cpu_out)
    _assert_all_close(cuda_grads, cpu_grads)


def test_corr_lookups_cuda_match_cpu(generator):
    left, right = (torch.randn(2, 24, 5, 70, generator=generator).requires_grad_() for _ in range(2))
    disp = _smooth_disparity(2, 5, 70, generator, 3.0)
    stored = _cuda_and_cpu(lambda l, r, d: [igev_ext.corr_lookup(igev_ext.all_pairs_correlation(l, r), d, 2, 4)],
                           [left, right, disp])
    on_the_fly = _cuda_and_cpu(lambda l, r, d: [igev_ext.feature_corr_lookup(l, r, d, 2, 4)], [left, right, disp])
    for (cuda_out, cuda_grads), (cpu_out, cpu_grads) in (stored, on_the_fly):
        _assert_all_close(cuda_out, cpu_out, rtol=1e-4, atol=1e-4)
        _assert_all_close(cuda_grads, cpu_grads, rtol=1e-4, atol=1e-4)


def test_feature_mode_wide_rows_need_more_shared_memory(generator):
    # A 2100-pixel row's sort needs over 48 KiB of shared memory (the opt-in path).
    left = torch.randn(1, 4, 1, 2100, generator=generator).requires_grad_()
    right = torch.randn(1, 4, 1, 2100, generator=generator).requires_grad_()
    disp = _smooth_disparity(1, 1, 2100, generator, 20.0)
    (cuda_out, cuda_grads), (cpu_out, cpu_grads) = _cuda_and_cpu(
        lambda l, r, d: [igev_ext.feature_corr_lookup(l, r, d, 2, 4)], [left, right, disp])
    _assert_all_close(cuda_out, cpu_out, rtol=1e-4, atol=1e-4)
    _assert_all_close(cuda_grads, cpu_grads, rtol=1e-4, atol=1e-4)


def _every_op(volumes, left, right, disp, weights):
    """One forward of each op family, as a training step calls them."""
    gwc = igev_ext.gwc_volume(left, right, 24, 8)
    ranges = igev_ext.multi_range_volumes(left, right, weights, ranges=(12, 24, 48), num_groups=8)
    stored = igev_ext.CombinedGeoEncoding(volumes, left, right)
    on_the_fly = igev_ext.CombinedGeoEncoding(volumes, left, right, corr_mode="features")
    return [gwc, *ranges, *stored(disp), *stored(disp + 1), *on_the_fly(disp)]


def test_no_host_syncs_and_any_stream(generator):
    volumes = [torch.randn(2, 8, bins, 4, 40, generator=generator).cuda().requires_grad_() for bins in (48, 24, 12)]
    left, right = (torch.randn(2, 32, 4, 40, generator=generator).cuda().requires_grad_() for _ in range(2))
    weights = [torch.randn(8, 8, k, 1, 1, generator=generator).cuda().requires_grad_() for k in (2, 4)]
    disp = _smooth_disparity(2, 4, 40, generator, 2.0).cuda()
    inputs = [*volumes, left, right, *weights]
    output_grads = None

    def step():
        outputs = _every_op(volumes, left, right, disp, weights)
        nonlocal output_grads
        if output_grads is None:
            output_grads = [torch.randn(o.shape, generator=generator).cuda() for o in outputs]
        return [*outputs, *torch.autograd.grad(outputs, inputs, output_grads)]

    expected = step()  # warm-up on the default stream: lazy initialisation may sync once
    torch.cuda.synchronize()
    stream = torch.cuda.Stream()
    with torch.cuda.stream(stream):
        torch.cuda.set_sync_debug_mode("error")
        try:
            results = step()
        finally:
            torch.cuda.set_sync_debug_mode("default")
    stream.synchronize()
    for r, e in zip(results, expected):
        assert torch.equal(r, e)
