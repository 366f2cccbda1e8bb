"""patch_volume: one adaptive patch-matching volume, without building the correlation volume (docs/ops.md §2)."""

import torch
import torch.nn.functional as F

from .. import _backend
from .._autograd import contiguous_like, register_autograd, register_fake
from .._checks import check_feature_pair, check_float_dtype, check_groups, check_int, check_output_size, check_tensor
from .._registry import Case, OpSpec, register
from . import gwc_volume as gwc


def check_weight(op: str, weight: torch.Tensor, features: torch.Tensor, num_groups: int, patch_size=None,
                 name: str = "weight") -> None:
    """Checks a patch weight is ``[O, G, k]`` or ``[O, G, k, 1, 1]`` (``k == patch_size`` when given)."""
    check_tensor(op, name, weight)
    shape = tuple(weight.shape)
    if not (weight.dim() == 3 or (weight.dim() == 5 and shape[3:] == (1, 1))):
        raise ValueError(f"{op}: {name} must be [O, G, k] or [O, G, k, 1, 1], got shape {shape}")
    check_float_dtype(op, name, weight)
    if weight.device != features.device:
        raise ValueError(f"{op}: {name} must be on the features' device {features.device}, got {weight.device}")
    if shape[0] < 1 or shape[1] != num_groups or shape[2] < 1:
        raise ValueError(f"{op}: {name} must be [O, num_groups = {num_groups}, k], got shape {shape}")
    if patch_size is not None and shape[2] != patch_size:
        raise ValueError(f"{op}: {name} of shape {shape} has patch size {shape[2]}, its range needs {patch_size}")


def check_args(left, right, weight, max_disp, num_groups) -> tuple:
    """Returns ``(max_disp, num_groups)`` as ints."""
    op = "patch_volume"
    check_feature_pair(op, left, right)
    max_disp = check_int(op, "max_disp", max_disp, 1)
    num_groups = check_groups(op, left.shape[1], num_groups, left.shape)
    check_weight(op, weight, left, num_groups)
    if max_disp % weight.shape[2] != 0:
        raise ValueError(f"{op}: max_disp = {max_disp} must be a multiple of the patch size "
                         f"k = {weight.shape[2]} (weight shape {tuple(weight.shape)})")
    check_output_size(op, output_shape(left, weight, max_disp), left.dtype, f"max_disp = {max_disp}")
    return max_disp, num_groups


def output_shape(left: torch.Tensor, weight: torch.Tensor, max_disp: int) -> tuple:
    """The volume's shape ``[B, O, max_disp // k, H, W]``."""
    batch, _, height, width = left.shape
    return batch, weight.shape[0], max_disp // weight.shape[2], height, width


def patch(volume: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``nn.Conv3d(G, O, (k, 1, 1), stride=(k, 1, 1), bias=False)`` with ``weight`` (``[O, G, k]`` or
    ``[O, G, k, 1, 1]``, cast to the volume's dtype as autocast would) on ``volume``: what the op computes on
    the volume it never builds (the reference and the export formulation apply it to a built one)."""
    out_channels, groups, k = weight.shape[:3]
    return F.conv3d(volume, weight.reshape(out_channels, groups, k, 1, 1).to(volume.dtype), stride=(k, 1, 1))


def patch_volume(left: torch.Tensor, right: torch.Tensor, weight: torch.Tensor, max_disp: int,
                 num_groups: int) -> torch.Tensor:
    """One adaptive patch-matching volume (docs/ops.md §2), without building the correlation volume.

    ``out[b, o, j, h, w] = sum_{c < G} sum_{t < k} weight[o, c, t] * V[b, c, k*j + t, h, w]`` with
    ``V = gwc_volume(left, right, max_disp, num_groups)`` and ``k = weight.shape[2]``: what
    ``nn.Conv3d(G, O, (k, 1, 1), stride=(k, 1, 1), bias=False)`` computes on ``V``. The kernels
    recompute ``V`` from the features in the forward and the backward, so no tensor of
    ``max_disp`` bins is ever allocated.

    Args:
        left (Tensor[B, C, H, W]): Left features.
        right (Tensor[B, C, H, W]): Right features, same shape, dtype and device.
        weight (Tensor[O, G, k] or Tensor[O, G, k, 1, 1]): Patch weights (``patch0.weight`` of
            IGEV++ is ``[8, 8, 2, 1, 1]``), any float dtype; sums run in fp32 (fp64 for fp64
            features).
        max_disp (int): Bins of the implicit volume ``V``; a multiple of ``k``.
        num_groups (int): Channel groups ``G``; ``C`` must be a multiple of ``G``.

    Returns:
        Tensor[B, O, max_disp // k, H, W]: In the features' dtype, contiguous.
    """
    max_disp, num_groups = check_args(left, right, weight, max_disp, num_groups)
    return _backend.implementation("patch_volume", left.device).patch_volume(left, right, weight, max_disp, num_groups)


@register_fake("patch_volume", check_args)
def outputs(left, right, weight, max_disp, num_groups):
    """Empty tensors of the op's outputs: its fake kernel, after :func:`check_args`."""
    return left.new_empty(output_shape(left, weight, max_disp))


@register_fake("patch_volume_backward")
def _backward_fake(grad, left, right, weight, max_disp, num_groups):
    return contiguous_like(left), contiguous_like(right), weight.new_empty(weight.shape)


def _backward(ctx, grads, left, right, weight, max_disp, num_groups):
    grad_left, grad_right, grad_weight = torch.ops.igev_ext.patch_volume_backward(
        grads[0], left, right, weight, max_disp, num_groups)
    return grad_left, grad_right, grad_weight, None, None


register_autograd("patch_volume", _backward)


def export(left: torch.Tensor, right: torch.Tensor, weight: torch.Tensor, max_disp: int,
           num_groups: int) -> torch.Tensor:
    """:func:`patch_volume` in standard operators: :func:`patch` of the exported correlation volume."""
    return patch(gwc.export(left, right, max_disp, num_groups), weight)


def _verify_case(draw) -> Case:
    # k dividing 8 takes the CUDA tiled path, other k the direct one; output channels past a tile's chunk
    groups, k, bins = draw.choice([1, 2, 4]), draw.choice([1, 2, 3, 4, 5, 8]), draw.int(1, 9)
    b, c, h, w = draw.int(1, 2), groups * draw.int(1, 3), draw.int(1, 3), draw.int(1, 80)
    left, right, weight = draw.tensor(b, c, h, w), draw.tensor(b, c, h, w), draw.tensor(draw.int(1, 10), groups, k)
    return Case(f"B{b} C{c} H{h} W{w} k{k} D{k * bins} G{groups}", [left, right, weight],
                lambda impl, l, r, wt: [impl.patch_volume(l, r, wt, k * bins, groups)],
                lambda l, r, wt: (torch.ops.igev_ext.patch_volume.default, (l, r, wt, k * bins, groups)))


register(OpSpec("patch_volume", patch_volume, export, _verify_case, order=30, family="volumes"))
