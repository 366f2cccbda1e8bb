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
