"""feature_corr_lookup: :func:`igev_ext.corr_lookup` with the correlation computed on the fly from the features
(docs/ops.md §4)."""

import torch

from .. import _backend
from .._autograd import contiguous_like, register_autograd, register_fake
from .._checks import (check_disp, check_feature_pair, check_levels, check_lookup_output, check_matches_disp,
                       check_radius)
from .._lookup import lookup_dtype, taps
from .._registry import Case, OpSpec, register
from . import corr_lookup as corr
from .geo_volume_lookup import detach_unless, matching


def check_args(left, right, disp, levels, radius, op: str = "feature_corr_lookup", name: str = "levels") -> tuple:
    """Checks features ``[B, C, H, W]`` / ``[B, C, H, W2]`` for an on-the-fly correlation lookup; returns
    ``(levels, radius)`` as ints."""
    check_disp(op, disp)
    check_feature_pair(op, left, right, right_width_free=True)
    check_matches_disp(op, "left", left, (left.shape[0], left.shape[2], left.shape[3]), disp)
    batch, _, height, width = disp.shape
    levels = check_levels(op, name, levels, right.shape[3], "right", batch * height * width)
    radius = check_radius(op, radius)
    check_lookup_output(op, batch, levels, height, width, radius)
    return levels, radius


def feature_corr_lookup(left: torch.Tensor, right: torch.Tensor, disp: torch.Tensor, levels: int = 2,
                        radius: int = 4, disp_grad: bool = False) -> torch.Tensor:
    """:func:`igev_ext.corr_lookup` with the correlation computed on the fly from the features.

    Equals ``corr_lookup(all_pairs_correlation(left, right), disp, levels, radius)`` but never
    stores anything O(H * W * W2): each pixel correlates its left feature with the 2r + 2 right
    bins its taps touch, level ``l`` against ``right`` average-pooled ``l`` times along width.
    Gradients flow to both feature maps (deterministic: one fixed-order pass per image row).

    Args:
        left (Tensor[B, C, H, W]): Left matching features.
        right (Tensor[B, C, H, W2]): Right matching features.
        disp (Tensor[B, 1, H, W]): Current disparity (detached).
        levels (int): Pyramid levels (default 2).
        radius (int): Taps ``-radius..radius`` (default 4).
        disp_grad (bool): Also differentiate with respect to ``disp`` (off by default).

    Returns:
        Tensor[B, levels * (2r+1), H, W]: fp32 (fp64 for fp64 features).
    """
    levels, radius = check_args(left, right, disp, levels, radius)
    impl = _backend.implementation("feature_corr_lookup", disp.device)
    return impl.feature_corr_lookup(left, right, detach_unless(disp, disp_grad), levels, radius)


@register_fake("feature_corr_lookup", check_args)
def output(left, right, disp, levels, radius) -> torch.Tensor:
    """An empty tensor of the op's output: its fake kernel, after :func:`check_args`."""
    batch, _, height, width = left.shape
    return left.new_empty((batch, levels * taps(radius), height, width), dtype=lookup_dtype(left.dtype))


@register_fake("feature_corr_lookup_backward")
def _backward_fake(grad, left, right, disp, levels, radius):
    return contiguous_like(left), contiguous_like(right)


@register_fake("feature_corr_lookup_disp_backward")
def _disp_backward_fake(grad, left, right, disp, levels, radius):
    return contiguous_like(disp)


def _backward(ctx, grads, left, right, disp, levels, radius):
    grad_left, grad_right = torch.ops.igev_ext.feature_corr_lookup_backward(grads[0], left, right, disp, levels,
                                                                            radius)
    grad_disp = None
    if ctx.needs_input_grad[2]:
        grad_disp = torch.ops.igev_ext.feature_corr_lookup_disp_backward(grads[0], left, right, disp, levels, radius)
    return grad_left, grad_right, grad_disp, None, None


register_autograd("feature_corr_lookup", _backward)


def export(left: torch.Tensor, right: torch.Tensor, disp: torch.Tensor, levels: int, radius: int) -> torch.Tensor:
    """:func:`feature_corr_lookup` in standard operators: the stored lookup of the all-pairs correlation. The
    values are the on-the-fly op's; its memory saving is not (the graph stores the ``[B, H, W, W2]`` tensor)."""
    return corr.export(corr.matmul_correlation(left, right), disp, levels, radius)


def _verify_case(draw) -> Case:
    b, c, h, w, w2, levels, radius = corr.draw_pair(draw)
    left, right = draw.tensor(b, c, h, w), draw.tensor(b, c, h, w2)
    disp = draw.disparity(b, h, w, w2) / 2
    return Case(f"B{b} C{c} H{h} W{w} W2 {w2} levels {levels} r{radius}", [left, right],
                lambda impl, l, r: [impl.feature_corr_lookup(l, r, matching(disp, l), levels, radius)],
                lambda l, r: (torch.ops.igev_ext.feature_corr_lookup.default, (l, r, disp, levels, radius)))


register(OpSpec("feature_corr_lookup", feature_corr_lookup, export, _verify_case, order=60, family="lookups"))
