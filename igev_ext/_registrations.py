"""Fake (meta) kernels and autograd of the native ops, registered with torch.library.

The schemas and the CPU/CUDA kernels are registered by the compiled library
(csrc/ops.cpp and the per-device files); this module adds what torch.compile,
opcheck and autograd need on top of them.

Every op saves its inputs for the backward (:func:`_register_autograd`). Its backward kernels are linear
in the output gradient but are not differentiable themselves; a backward that builds a graph
(``create_graph=True``, for a second-order gradient) therefore differentiates the op's pure-torch
reference instead, which autograd differentiates to any order.
"""

import torch
from torch.utils import _pytree as pytree

from . import _checks, reference
from ._second_order import differentiable_gradients, flat


def _register_autograd(op: str, backward) -> None:
    """Registers ``backward(ctx, grads, *inputs) -> input gradients`` as ``igev_ext::op``'s autograd.

    ``grads`` holds the gradient of each output (a list output's as one list). The inputs are saved as
    they are (tensors through ``save_for_backward``); under ``create_graph=True`` the reference of the op
    (``igev_ext.reference.<op>``, the same arguments) is differentiated instead, so second-order gradients
    are exact.
    """
    reference_fn = getattr(reference, op)

    def setup_context(ctx, inputs, output):
        values, ctx.input_spec = pytree.tree_flatten(inputs)
        ctx.tensor_slots = [i for i, x in enumerate(values) if isinstance(x, torch.Tensor)]
        ctx.constants = [None if isinstance(x, torch.Tensor) else x for x in values]
        ctx.save_for_backward(*(values[i] for i in ctx.tensor_slots))

    def run_backward(ctx, *grads):
        values = list(ctx.constants)
        for slot, tensor in zip(ctx.tensor_slots, ctx.saved_tensors):
            values[slot] = tensor
        inputs = pytree.tree_unflatten(values, ctx.input_spec)
        if torch.is_grad_enabled():
            return differentiable_gradients(reference_fn, inputs, flat(grads[0]) if len(grads) == 1 else grads,
                                            ctx.needs_input_grad)
        # An empty list input (no volumes, hence no scales and levels) is an empty list of tensors to autograd:
        # its gradient must be [] too.
        return tuple([] if isinstance(x, (list, tuple)) and not x else g
                     for x, g in zip(inputs, backward(ctx, grads, *inputs)))

    torch.library.register_autograd(f"igev_ext::{op}", run_backward, setup_context=setup_context)


def _lookup_dtype(source):
    """Lookups are fp32, fp64 for fp64 sources."""
    return torch.float64 if source.dtype == torch.float64 else torch.float32


def _contiguous_like(tensor):
    return torch.empty_like(tensor, memory_format=torch.contiguous_format)


# gwc_volume

@torch.library.register_fake("igev_ext::gwc_volume")
def _gwc_volume_fake(left, right, max_disp, num_groups):
    _checks.check_gwc_volume_args(left, right, max_disp, num_groups)
    batch, _, height, width = left.shape
    return left.new_empty((batch, num_groups, max_disp, height, width))


@torch.library.register_fake("igev_ext::gwc_volume_backward")
def _gwc_volume_backward_fake(grad_volume, left, right, max_disp, num_groups):
    return _contiguous_like(left), _contiguous_like(right)


def _gwc_volume_backward(ctx, grads, left, right, max_disp, num_groups):
    grad_left, grad_right = torch.ops.igev_ext.gwc_volume_backward(grads[0], left, right, max_disp, num_groups)
    return grad_left, grad_right, None, None


_register_autograd("gwc_volume", _gwc_volume_backward)


# patch_volume

@torch.library.register_fake("igev_ext::patch_volume")
def _patch_volume_fake(left, right, weight, max_disp, num_groups):
    _checks.check_patch_volume_args(left, right, weight, max_disp, num_groups)
    batch, _, height, width = left.shape
    return left.new_empty((batch, weight.shape[0], max_disp // weight.shape[2], height, width))


@torch.library.register_fake("igev_ext::patch_volume_backward")
def _patch_volume_backward_fake(grad, left, right, weight, max_disp, num_groups):
    return _contiguous_like(left), _contiguous_like(right), weight.new_empty(weight.shape)


def _patch_volume_backward(ctx, grads, left, right, weight, max_disp, num_groups):
    grad_left, grad_right, grad_weight = torch.ops.igev_ext.patch_volume_backward(
        grads[0], left, right, weight, max_disp, num_groups)
    return grad_left, grad_right, grad_weight, None, None


_register_autograd("patch_volume", _patch_volume_backward)


# multi_range_volumes

@torch.library.register_fake("igev_ext::multi_range_volumes")
def _multi_range_volumes_fake(left, right, weights, ranges, num_groups):
    _checks.check_multi_range_args(left, right, weights, ranges, num_groups)
    batch, _, height, width = left.shape
    return [left.new_empty((batch, channels, ranges[0], height, width))
            for channels in (num_groups, *(weight.shape[0] for weight in weights))]


@torch.library.register_fake("igev_ext::multi_range_volumes_backward")
def _multi_range_volumes_backward_fake(grads, left, right, weights, ranges, num_groups):
    return _contiguous_like(left), _contiguous_like(right), [weight.new_empty(weight.shape) for weight in weights]


def _multi_range_volumes_backward(ctx, grads, left, right, weights, ranges, num_groups):
    grad_left, grad_right, grad_weights = torch.ops.igev_ext.multi_range_volumes_backward(
        list(grads[0]), left, right, weights, ranges, num_groups)
    return grad_left, grad_right, grad_weights, None, None


_register_autograd("multi_range_volumes", _multi_range_volumes_backward)


# geo_volume_lookup

def _geo_volume_lookup_outputs(volumes, disp, scales, levels, radius):
    return [v.new_empty((v.shape[0], count * v.shape[1] * (2 * radius + 1), v.shape[3], v.shape[4]),
                        dtype=_lookup_dtype(v)) for v, count in zip(volumes, levels)]


@torch.library.register_fake("igev_ext::geo_volume_lookup")
def _geo_volume_lookup_fake(volumes, disp, scales, levels, radius):
    _checks.check_geometry_args(volumes, disp, scales, levels, radius)
    return _geo_volume_lookup_outputs(volumes, disp, scales, levels, radius)


@torch.library.register_fake("igev_ext::geo_volume_lookup_backward")
def _geo_volume_lookup_backward_fake(grads, volumes, disp, scales, levels, radius):
    return [_contiguous_like(v) for v in volumes]


@torch.library.register_fake("igev_ext::geo_volume_lookup_disp_backward")
def _geo_volume_lookup_disp_backward_fake(grads, volumes, disp, scales, levels, radius):
    return _contiguous_like(disp)


@torch.library.register_fake("igev_ext::corr_lookup_disp_backward")
def _corr_lookup_disp_backward_fake(grad, corr, disp, levels, radius):
    return _contiguous_like(disp)


@torch.library.register_fake("igev_ext::feature_corr_lookup_disp_backward")
def _feature_corr_lookup_disp_backward_fake(grad, left, right, disp, levels, radius):
    return _contiguous_like(disp)


def _zeros_for_unused(grads, outputs):
    return [g if g is not None else torch.zeros_like(o) for g, o in zip(grads, outputs)]


def _geo_volume_lookup_backward(ctx, grads, volumes, disp, scales, levels, radius):
    grads = _zeros_for_unused(grads[0], _geo_volume_lookup_outputs(volumes, disp, scales, levels, radius))
    grad_volumes = torch.ops.igev_ext.geo_volume_lookup_backward(grads, volumes, disp, scales, levels, radius)
    grad_disp = None
    if ctx.needs_input_grad[1]:
        grad_disp = torch.ops.igev_ext.geo_volume_lookup_disp_backward(grads, volumes, disp, scales, levels, radius)
    return grad_volumes, grad_disp, None, None, None


_register_autograd("geo_volume_lookup", _geo_volume_lookup_backward)


@torch.library.register_fake("igev_ext::geo_volume_lookup_backward_accumulate")
def _geo_volume_lookup_backward_accumulate_fake(grad_volumes, grads, disp, scales, levels, radius):
    return None


@torch.library.register_fake("igev_ext::corr_lookup_backward_accumulate")
def _corr_lookup_backward_accumulate_fake(grad_corr, grad, disp, levels, radius):
    return None


@torch.library.register_fake("igev_ext::gradient_sum_buffers")
def _gradient_sum_buffers_fake(sources):
    return [s.new_empty(s.shape, dtype=_lookup_dtype(s)) for s in sources]


# corr_lookup

@torch.library.register_fake("igev_ext::corr_lookup")
def _corr_lookup_fake(corr, disp, levels, radius):
    _checks.check_corr_args(corr, disp, levels, radius)
    batch, height, width, _ = corr.shape
    return corr.new_empty((batch, levels * (2 * radius + 1), height, width), dtype=_lookup_dtype(corr))


@torch.library.register_fake("igev_ext::corr_lookup_backward")
def _corr_lookup_backward_fake(grad, corr, disp, levels, radius):
    return _contiguous_like(corr)


def _corr_lookup_backward(ctx, grads, corr, disp, levels, radius):
    grad_disp = None
    if ctx.needs_input_grad[1]:
        grad_disp = torch.ops.igev_ext.corr_lookup_disp_backward(grads[0], corr, disp, levels, radius)
    return torch.ops.igev_ext.corr_lookup_backward(grads[0], corr, disp, levels, radius), grad_disp, None, None


_register_autograd("corr_lookup", _corr_lookup_backward)


# feature_corr_lookup

@torch.library.register_fake("igev_ext::feature_corr_lookup")
def _feature_corr_lookup_fake(left, right, disp, levels, radius):
    _checks.check_feature_corr_args(left, right, disp, levels, radius)
    batch, _, height, width = left.shape
    return left.new_empty((batch, levels * (2 * radius + 1), height, width), dtype=_lookup_dtype(left))


@torch.library.register_fake("igev_ext::feature_corr_lookup_backward")
def _feature_corr_lookup_backward_fake(grad, left, right, disp, levels, radius):
    return _contiguous_like(left), _contiguous_like(right)


def _feature_corr_lookup_backward(ctx, grads, left, right, disp, levels, radius):
    grad_left, grad_right = torch.ops.igev_ext.feature_corr_lookup_backward(grads[0], left, right, disp, levels,
                                                                            radius)
    grad_disp = None
    if ctx.needs_input_grad[2]:
        grad_disp = torch.ops.igev_ext.feature_corr_lookup_disp_backward(grads[0], left, right, disp, levels, radius)
    return grad_left, grad_right, grad_disp, None, None


_register_autograd("feature_corr_lookup", _feature_corr_lookup_backward)


# geometry_lookup

def _geometry_lookup_outputs(volumes, disp, scales, levels, radius, corr, left, right, corr_levels):
    outputs = _geo_volume_lookup_outputs(volumes, disp, scales, levels, radius) if volumes else []
    if corr is not None:
        outputs.append(_corr_lookup_fake(corr, disp, corr_levels, radius))
    elif left is not None and right is not None:
        outputs.append(_feature_corr_lookup_fake(left, right, disp, corr_levels, radius))
    return outputs


@torch.library.register_fake("igev_ext::geometry_lookup")
def _geometry_lookup_fake(volumes, disp, scales, levels, radius, corr, left, right, corr_levels):
    _checks.check_geometry_lookup_args(volumes, disp, scales, levels, radius, corr, left, right, corr_levels)
    return _geometry_lookup_outputs(volumes, disp, scales, levels, radius, corr, left, right, corr_levels)


@torch.library.register_fake("igev_ext::geometry_lookup_backward")
def _geometry_lookup_backward_fake(grads, volumes, disp, scales, levels, radius, corr, left, right, corr_levels):
    sources = [corr] if corr is not None else [left, right] if left is not None and right is not None else []
    return [_contiguous_like(v) for v in volumes], [_contiguous_like(t) for t in sources]


def _geometry_lookup_disp_backward(grads, volumes, disp, scales, levels, radius, corr, left, right, corr_levels):
    """The gradient with respect to disp (``disp_grad=True`` only): the components' disparity passes."""
    grads = _zeros_for_unused(grads, _geometry_lookup_outputs(volumes, disp, scales, levels, radius, corr, left, right,
                                                              corr_levels))
    grad_disp = torch.zeros_like(disp)
    if volumes:
        grad_disp = grad_disp + torch.ops.igev_ext.geo_volume_lookup_disp_backward(
            grads[:len(volumes)], volumes, disp, scales, levels, radius)
    if corr is not None:
        grad_disp = grad_disp + torch.ops.igev_ext.corr_lookup_disp_backward(grads[-1], corr, disp, corr_levels,
                                                                             radius)
    elif left is not None:
        grad_disp = grad_disp + torch.ops.igev_ext.feature_corr_lookup_disp_backward(
            grads[-1], left, right, disp, corr_levels, radius)
    return grad_disp


def _geometry_lookup_backward(ctx, grads, volumes, disp, scales, levels, radius, corr, left, right, corr_levels):
    args = (volumes, disp, scales, levels, radius, corr, left, right, corr_levels)
    grad_volumes, grad_sources = torch.ops.igev_ext.geometry_lookup_backward(list(grads[0]), *args)
    grad_corr = grad_sources[0] if corr is not None else None
    grad_left, grad_right = grad_sources if corr is None and left is not None else (None, None)
    grad_disp = _geometry_lookup_disp_backward(grads[0], *args) if ctx.needs_input_grad[1] else None
    return grad_volumes, grad_disp, None, None, None, grad_corr, grad_left, grad_right, None


_register_autograd("geometry_lookup", _geometry_lookup_backward)


# context_upsample

@torch.library.register_fake("igev_ext::context_upsample")
def _context_upsample_fake(disp_low, up_weights):
    _checks.check_context_upsample_args(disp_low, up_weights)
    batch, _, height, width = up_weights.shape
    return up_weights.new_empty((batch, 1, height, width))


@torch.library.register_fake("igev_ext::context_upsample_backward")
def _context_upsample_backward_fake(grad, disp_low, up_weights):
    return _contiguous_like(disp_low), _contiguous_like(up_weights)


def _context_upsample_backward(ctx, grads, disp_low, up_weights):
    # The inputs only are saved: the reference keeps a [B, 9, f*h, f*w] product too.
    return tuple(torch.ops.igev_ext.context_upsample_backward(grads[0], disp_low, up_weights))


_register_autograd("context_upsample", _context_upsample_backward)
