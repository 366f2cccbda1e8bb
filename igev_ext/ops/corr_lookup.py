"""corr_lookup: the stored all-pairs correlation and its pyramid sampled around each pixel's match
(docs/ops.md §4)."""

import torch
import torch.nn.functional as F

from .. import _backend
from .._autograd import contiguous_like, register_autograd, register_fake
from .._checks import (check_disp, check_feature_pair, check_float_dtype, check_levels, check_lookup_output,
                       check_matches_disp, check_radius, shape_of)
from .._lookup import lookup_dtype, taps
from .._registry import Case, OpSpec, public, register
from ..export import linear_sample, tap_offsets
from .geo_volume_lookup import detach_unless, matching


def check_args(corr, disp, levels, radius, op: str = "corr_lookup", name: str = "levels") -> tuple:
    """Checks a stored all-pairs correlation ``[B, H, W, W2]`` against ``disp [B, 1, H, W]``; returns
    ``(levels, radius)`` as ints."""
    check_disp(op, disp)
    if not isinstance(corr, torch.Tensor) or corr.dim() != 4:
        raise ValueError(f"{op}: corr must be [B, H, W, W2], got shape {shape_of(corr)}")
    check_float_dtype(op, "corr", corr)
    check_matches_disp(op, "corr", corr, corr.shape[:3], disp)
    batch, _, height, width = disp.shape
    levels = check_levels(op, name, levels, corr.shape[3], "corr", batch * height * width)
    radius = check_radius(op, radius)
    check_lookup_output(op, batch, levels, height, width, radius)
    return levels, radius


@public
def all_pairs_correlation(left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
    """``corr[b, h, w1, w2] = sum_c left[b, c, h, w1] * right[b, c, h, w2]``, fp32 batched matmul: the stored
    source of :func:`corr_lookup`.

    Args:
        left (Tensor[B, C, H, W]): Left features.
        right (Tensor[B, C, H, W2]): Right features.

    Returns:
        Tensor[B, H, W, W2]: fp32 (fp64 for fp64 features), contiguous.
    """
    check_feature_pair("all_pairs_correlation", left, right, right_width_free=True)
    with torch.autocast(left.device.type, enabled=False):  # fp32 even under AMP (docs/ops.md §4)
        return matmul_correlation(left, right)


def matmul_correlation(left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
    """:func:`all_pairs_correlation` in the autocast state of the caller: its export formulation."""
    dtype = lookup_dtype(left.dtype)
    return torch.matmul(left.to(dtype).permute(0, 2, 3, 1), right.to(dtype).permute(0, 2, 1, 3))


def corr_lookup(corr: torch.Tensor, disp: torch.Tensor, levels: int = 2, radius: int = 4,
                disp_grad: bool = False) -> torch.Tensor:
    """Samples the stored all-pairs correlation and its pyramid around the match of each pixel.

    Level ``l`` pools ``corr[b, h, w, :]`` by 2, ``l`` times; pixel ``(b, h, w)`` reads it at
    ``w / 2**l - disp / 2**l + t`` (IGEV++'s ``init_corr``, IGEV-Stereo's correlation features).

    Args:
        corr (Tensor[B, H, W, W2]): From :func:`igev_ext.all_pairs_correlation` (fp32).
        disp (Tensor[B, 1, H, W]): Current disparity (detached).
        levels (int): Pyramid levels (default 2).
        radius (int): Taps ``-radius..radius`` (default 4).
        disp_grad (bool): Also differentiate with respect to ``disp`` (off by default).

    Returns:
        Tensor[B, levels * (2r+1), H, W]: fp32; channel ``l*(2r+1) + t + r``.
    """
    levels, radius = check_args(corr, disp, levels, radius)
    impl = _backend.implementation("corr_lookup", disp.device)
    return impl.corr_lookup(corr, detach_unless(disp, disp_grad), levels, radius)


@register_fake("corr_lookup", check_args)
def output(corr, disp, levels, radius) -> torch.Tensor:
    """An empty tensor of the op's output: its fake kernel, after :func:`check_args`."""
    batch, height, width, _ = corr.shape
    return corr.new_empty((batch, levels * taps(radius), height, width), dtype=lookup_dtype(corr.dtype))


@register_fake("corr_lookup_backward")
def _backward_fake(grad, corr, disp, levels, radius):
    return contiguous_like(corr)


@register_fake("corr_lookup_disp_backward")
def _disp_backward_fake(grad, corr, disp, levels, radius):
    return contiguous_like(disp)


@register_fake("corr_lookup_backward_accumulate")
def _backward_accumulate_fake(grad_corr, grads, disps, levels, radius):
    return None


def _backward(ctx, grads, corr, disp, levels, radius):
    grad_disp = None
    if ctx.needs_input_grad[1]:
        grad_disp = torch.ops.igev_ext.corr_lookup_disp_backward(grads[0], corr, disp, levels, radius)
    return torch.ops.igev_ext.corr_lookup_backward(grads[0], corr, disp, levels, radius), grad_disp, None, None


register_autograd("corr_lookup", _backward)


def export(corr: torch.Tensor, disp: torch.Tensor, levels: int, radius: int) -> torch.Tensor:
    """:func:`corr_lookup` in standard operators: each level average-pooled by 2 along W2 and read by
    :func:`~igev_ext.export.linear_sample` at ``w / 2**l - disp / 2**l + t``."""
    corr = corr.to(lookup_dtype(corr.dtype))
    width = corr.shape[2]
    d = disp.to(corr.dtype).permute(0, 2, 3, 1)  # [B, H, W, 1]
    x = torch.arange(width, dtype=corr.dtype, device=corr.device).view(1, 1, -1, 1)
    offsets = tap_offsets(radius, corr).view(1, 1, 1, -1)
    pyramid = []
    for level in range(levels):
        if level:
            corr = F.avg_pool2d(corr, (1, 2), stride=(1, 2))
        pyramid.append(linear_sample(corr, x / 2**level - d / 2**level + offsets, dim=3).permute(0, 3, 1, 2))
    return torch.cat(pyramid, dim=1)


def draw_pair(draw) -> tuple:
    """A verify case's sizes of a feature pair ``[B, C, H, W]`` / ``[B, C, H, W2]``, its levels and radius."""
    b, c, h, w, w2 = draw.int(1, 3), draw.int(1, 9), draw.int(1, 3), draw.int(2, 13), draw.int(2, 13)
    levels, radius = draw.int(1, 2 if min(w2, w) < 4 else 3), draw.int(0, 4)
    return b, c, h, w, w2, levels, radius


def _verify_case(draw) -> Case:
    b, c, h, w, w2, levels, radius = draw_pair(draw)
    left, right = draw.tensor(b, c, h, w), draw.tensor(b, c, h, w2)
    disp = draw.disparity(b, h, w, w2) / 2
    return Case(f"B{b} C{c} H{h} W{w} W2 {w2} levels {levels} r{radius}", [left, right],
                lambda impl, l, r: [impl.corr_lookup(impl.all_pairs_correlation(l, r), matching(disp, l), levels,
                                                     radius)],
                lambda l, r: (torch.ops.igev_ext.corr_lookup.default,
                              (all_pairs_correlation(l, r).detach().requires_grad_(), disp, levels, radius)))


register(OpSpec("corr_lookup", corr_lookup, export, _verify_case, order=50, family="lookups"))
