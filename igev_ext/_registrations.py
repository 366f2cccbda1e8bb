"""Fake (meta) kernels and autograd of the native ops, registered with torch.library.

The schemas and the CPU/CUDA kernels are registered by the compiled library
(csrc/ops.cpp and the per-device files); this module adds what torch.compile,
opcheck and autograd need on top of them.
"""

import torch


@torch.library.register_fake("igev_ext::gwc_volume")
def _gwc_volume_fake(left, right, max_disp, num_groups):
    batch, _, height, width = left.shape
    return left.new_empty((batch, num_groups, max_disp, height, width))


@torch.library.register_fake("igev_ext::gwc_volume_backward")
def _gwc_volume_backward_fake(grad_volume, left, right, max_disp, num_groups):
    return (torch.empty_like(left, memory_format=torch.contiguous_format),
            torch.empty_like(right, memory_format=torch.contiguous_format))


def _gwc_volume_setup_context(ctx, inputs, output):
    left, right, max_disp, num_groups = inputs
    ctx.save_for_backward(left, right)
    ctx.max_disp, ctx.num_groups = max_disp, num_groups


def _gwc_volume_backward(ctx, grad_volume):
    left, right = ctx.saved_tensors
    grad_left, grad_right = torch.ops.igev_ext.gwc_volume_backward(
        grad_volume, left, right, ctx.max_disp, ctx.num_groups)
    return grad_left, grad_right, None, None


torch.library.register_autograd("igev_ext::gwc_volume", _gwc_volume_backward,
                                setup_context=_gwc_volume_setup_context)


@torch.library.register_fake("igev_ext::patch_volume")
def _patch_volume_fake(left, right, weight, max_disp, num_groups):
    batch, _, height, width = left.shape
    return left.new_empty((batch, weight.shape[0], max_disp // weight.shape[2], height, width))


@torch.library.register_fake("igev_ext::patch_volume_backward")
def _patch_volume_backward_fake(grad, left, right, weight, max_disp, num_groups):
    return (torch.empty_like(left, memory_format=torch.contiguous_format),
            torch.empty_like(right, memory_format=torch.contiguous_format),
            weight.new_empty(weight.shape))


def _patch_volume_setup_context(ctx, inputs, output):
    left, right, weight, max_disp, num_groups = inputs
    ctx.save_for_backward(left, right, weight)
    ctx.max_disp, ctx.num_groups = max_disp, num_groups


def _patch_volume_backward(ctx, grad):
    left, right, weight = ctx.saved_tensors
    grad_left, grad_right, grad_weight = torch.ops.igev_ext.patch_volume_backward(
        grad, left, right, weight, ctx.max_disp, ctx.num_groups)
    return grad_left, grad_right, grad_weight, None, None


torch.library.register_autograd("igev_ext::patch_volume", _patch_volume_backward,
                                setup_context=_patch_volume_setup_context)


@torch.library.register_fake("igev_ext::multi_range_volumes")
def _multi_range_volumes_fake(left, right, weights, ranges, num_groups):
    batch, _, height, width = left.shape
    return [left.new_empty((batch, channels, ranges[0], height, width))
            for channels in (num_groups, *(weight.shape[0] for weight in weights))]


@torch.library.register_fake("igev_ext::multi_range_volumes_backward")
def _multi_range_volumes_backward_fake(grads, left, right, weights, ranges, num_groups):
    return (torch.empty_like(left, memory_format=torch.contiguous_format),
            torch.empty_like(right, memory_format=torch.contiguous_format),
            [weight.new_empty(weight.shape) for weight in weights])


def _multi_range_volumes_setup_context(ctx, inputs, output):
    left, right, weights, ranges, num_groups = inputs
    ctx.save_for_backward(left, right, *weights)
    ctx.ranges, ctx.num_groups = ranges, num_groups


def _multi_range_volumes_backward(ctx, grads):
    left, right, *weights = ctx.saved_tensors
    grad_left, grad_right, grad_weights = torch.ops.igev_ext.multi_range_volumes_backward(
        list(grads), left, right, weights, ctx.ranges, ctx.num_groups)
    return grad_left, grad_right, grad_weights, None, None


torch.library.register_autograd("igev_ext::multi_range_volumes", _multi_range_volumes_backward,
                                setup_context=_multi_range_volumes_setup_context)


def _lookup_dtype(source):
    """Lookups are fp32, fp64 for fp64 sources."""
    return torch.float64 if source.dtype == torch.float64 else torch.float32


@torch.library.register_fake("igev_ext::geo_volume_lookup")
def _geo_volume_lookup_fake(volumes, disp, scales, levels, radius):
    return [v.new_empty((v.shape[0], count * v.shape[1] * (2 * radius + 1), v.shape[3], v.shape[4]),
                        dtype=_lookup_dtype(v)) for v, count in zip(volumes, levels)]


@torch.library.register_fake("igev_ext::geo_volume_lookup_backward")
def _geo_volume_lookup_backward_fake(grads, volumes, disp, scales, levels, radius):
    return [torch.empty_like(v, memory_format=torch.contiguous_format) for v in volumes]


@torch.library.register_fake("igev_ext::geo_volume_lookup_disp_backward")
def _geo_volume_lookup_disp_backward_fake(grads, volumes, disp, scales, levels, radius):
    return torch.empty_like(disp, memory_format=torch.contiguous_format)


@torch.library.register_fake("igev_ext::corr_lookup_disp_backward")
def _corr_lookup_disp_backward_fake(grad, corr, disp, levels, radius):
    return torch.empty_like(disp, memory_format=torch.contiguous_format)


@torch.library.register_fake("igev_ext::feature_corr_lookup_disp_backward")
def _feature_corr_lookup_disp_backward_fake(grad, left, right, disp, levels, radius):
    return torch.empty_like(disp, memory_format=torch.contiguous_format)


def _geo_volume_lookup_setup_context(ctx, inputs, output):
    volumes, disp, scales, levels, radius = inputs
    ctx.save_for_backward(disp, *volumes)
    ctx.scales, ctx.levels, ctx.radius = scales, levels, radius


def _geo_volume_lookup_backward(ctx, grads):
    disp, *volumes = ctx.saved_tensors
    grads = [g if g is not None else torch.zeros_like(o)
             for g, o in zip(grads, _geo_volume_lookup_fake(volumes, disp, ctx.scales, ctx.levels, ctx.radius))]
    grad_volumes = torch.ops.igev_ext.geo_volume_lookup_backward(grads, volumes, disp, ctx.scales, ctx.levels,
                                                                 ctx.radius)
    grad_disp = None
    if ctx.needs_input_grad[1]:
        grad_disp = torch.ops.igev_ext.geo_volume_lookup_disp_backward(grads, volumes, disp, ctx.scales, ctx.levels,
                                                                       ctx.radius)
    return grad_volumes, grad_disp, None, None, None


torch.library.register_autograd("igev_ext::geo_volume_lookup", _geo_volume_lookup_backward,
                                setup_context=_geo_volume_lookup_setup_context)


@torch.library.register_fake("igev_ext::geo_volume_lookup_backward_accumulate")
def _geo_volume_lookup_backward_accumulate_fake(grad_volumes, grads, disp, scales, levels, radius):
    return None


@torch.library.register_fake("igev_ext::corr_lookup_backward_accumulate")
def _corr_lookup_backward_accumulate_fake(grad_corr, grad, disp, levels, radius):
    return None


@torch.library.register_fake("igev_ext::gradient_sum_buffers")
def _gradient_sum_buffers_fake(sources):
    return [s.new_empty(s.shape, dtype=_lookup_dtype(s)) for s in sources]


@torch.library.register_fake("igev_ext::corr_lookup")
def _corr_lookup_fake(corr, disp, levels, radius):
    batch, height, width, _ = corr.shape
    return corr.new_empty((batch, levels * (2 * radius + 1), height, width), dtype=_lookup_dtype(corr))


@torch.library.register_fake("igev_ext::corr_lookup_backward")
def _corr_lookup_backward_fake(grad, corr, disp, levels, radius):
    return torch.empty_like(corr, memory_format=torch.contiguous_format)


def _corr_lookup_setup_context(ctx, inputs, output):
    corr, disp, levels, radius = inputs
    ctx.save_for_backward(corr, disp)
    ctx.levels, ctx.radius = levels, radius


def _corr_lookup_backward(ctx, grad):
    corr, disp = ctx.saved_tensors
    grad_disp = None
    if ctx.needs_input_grad[1]:
        grad_disp = torch.ops.igev_ext.corr_lookup_disp_backward(grad, corr, disp, ctx.levels, ctx.radius)
    return torch.ops.igev_ext.corr_lookup_backward(grad, corr, disp, ctx.levels, ctx.radius), grad_disp, None, None


torch.library.register_autograd("igev_ext::corr_lookup", _corr_lookup_backward, setup_context=_corr_lookup_setup_context)


@torch.library.register_fake("igev_ext::feature_corr_lookup")
def _feature_corr_lookup_fake(left, right, disp, levels, radius):
    batch, _, height, width = left.shape
    return left.new_empty((batch, levels * (2 * radius + 1), height, width), dtype=_lookup_dtype(left))


@torch.library.register_fake("igev_ext::feature_corr_lookup_backward")
def _feature_corr_lookup_backward_fake(grad, left, right, disp, levels, radius):
    return (torch.empty_like(left, memory_format=torch.contiguous_format),
            torch.empty_like(right, memory_format=torch.contiguous_format))


def _feature_corr_lookup_setup_context(ctx, inputs, output):
    left, right, disp, levels, radius = inputs
    ctx.save_for_backward(left, right, disp)
    ctx.levels, ctx.radius = levels, radius


def _feature_corr_lookup_backward(ctx, grad):
    left, right, disp = ctx.saved_tensors
    grad_left, grad_right = torch.ops.igev_ext.feature_corr_lookup_backward(grad, left, right, disp, ctx.levels,
                                                                            ctx.radius)
    grad_disp = None
    if ctx.needs_input_grad[2]:
        grad_disp = torch.ops.igev_ext.feature_corr_lookup_disp_backward(grad, left, right, disp, ctx.levels,
                                                                         ctx.radius)
    return grad_left, grad_right, grad_disp, None, None


torch.library.register_autograd("igev_ext::feature_corr_lookup", _feature_corr_lookup_backward,
                                setup_context=_feature_corr_lookup_setup_context)


@torch.library.register_fake("igev_ext::geometry_lookup")
def _geometry_lookup_fake(volumes, disp, scales, levels, radius, corr, left, right, corr_levels):
    outputs = _geo_volume_lookup_fake(volumes, disp, scales, levels, radius) if volumes else []
    if corr is not None:
        outputs.append(_corr_lookup_fake(corr, disp, corr_levels, radius))
    elif left is not None and right is not None:
        outputs.append(_feature_corr_lookup_fake(left, right, disp, corr_levels, radius))
    return outputs


@torch.library.register_fake("igev_ext::geometry_lookup_backward")
def _geometry_lookup_backward_fake(grads, volumes, disp, scales, levels, radius, corr, left, right, corr_levels):
    sources = [corr] if corr is not None else [left, right] if left is not None and right is not None else []
    return ([torch.empty_like(v, memory_format=torch.contiguous_format) for v in volumes],
            [torch.empty_like(t, memory_format=torch.contiguous_format) for t in sources])


def _geometry_lookup_setup_context(ctx, inputs, output):
    volumes, disp, scales, levels, radius, corr, left, right, corr_levels = inputs
    ctx.save_for_backward(disp, corr, left, right, *volumes)
    ctx.scales, ctx.levels, ctx.radius, ctx.corr_levels = scales, levels, radius, corr_levels


def _geometry_lookup_disp_backward(ctx, grads, volumes, disp, corr, left, right):
    """The gradient with respect to disp (``disp_grad=True`` only): the components' disparity passes."""
    outputs = _geometry_lookup_fake(volumes, disp, ctx.scales, ctx.levels, ctx.radius, corr, left, right,
                                    ctx.corr_levels)
    grads = [g if g is not None else torch.zeros_like(o) for g, o in zip(grads, outputs)]
    grad_disp = torch.zeros_like(disp)
    if volumes:
        grad_disp = grad_disp + torch.ops.igev_ext.geo_volume_lookup_disp_backward(
            grads[:len(volumes)], volumes, disp, ctx.scales, ctx.levels, ctx.radius)
    if corr is not None:
        grad_disp = grad_disp + torch.ops.igev_ext.corr_lookup_disp_backward(grads[-1], corr, disp, ctx.corr_levels,
                                                                             ctx.radius)
    elif left is not None:
        grad_disp = grad_disp + torch.ops.igev_ext.feature_corr_lookup_disp_backward(
            grads[-1], left, right, disp, ctx.corr_levels, ctx.radius)
    return grad_disp


def _geometry_lookup_backward(ctx, grads):
    disp, corr, left, right, *volumes = ctx.saved_tensors
    grad_volumes, grad_sources = torch.ops.igev_ext.geometry_lookup_backward(
        list(grads), volumes, disp, ctx.scales, ctx.levels, ctx.radius, corr, left, right, ctx.corr_levels)
    grad_corr = grad_sources[0] if corr is not None else None
    grad_left, grad_right = grad_sources if corr is None and left is not None else (None, None)
    grad_disp = None
    if ctx.needs_input_grad[1]:
        grad_disp = _geometry_lookup_disp_backward(ctx, grads, volumes, disp, corr, left, right)
    return grad_volumes, grad_disp, None, None, None, grad_corr, grad_left, grad_right, None


torch.library.register_autograd("igev_ext::geometry_lookup", _geometry_lookup_backward,
                                setup_context=_geometry_lookup_setup_context)


@torch.library.register_fake("igev_ext::context_upsample")
def _context_upsample_fake(disp_low, up_weights):
    batch, _, height, width = up_weights.shape
    return up_weights.new_empty((batch, 1, height, width))


@torch.library.register_fake("igev_ext::context_upsample_backward")
def _context_upsample_backward_fake(grad, disp_low, up_weights):
    return (torch.empty_like(disp_low, memory_format=torch.contiguous_format),
            torch.empty_like(up_weights, memory_format=torch.contiguous_format))


def _context_upsample_setup_context(ctx, inputs, output):
    ctx.save_for_backward(*inputs)  # the inputs only: the reference keeps a [B, 9, f*h, f*w] product too


def _context_upsample_backward(ctx, grad):
    return tuple(torch.ops.igev_ext.context_upsample_backward(grad, *ctx.saved_tensors))


torch.library.register_autograd("igev_ext::context_upsample", _context_upsample_backward,
                                setup_context=_context_upsample_setup_context)
