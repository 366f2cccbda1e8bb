"""geo_volume_lookup: the geometry volumes and their pyramids sampled around the disparity (docs/ops.md §4)."""

import math
from typing import List, Sequence

import torch
import torch.nn.functional as F

from .. import _backend
from .._autograd import contiguous_like, register_autograd, register_fake, zeros_for_unused
from .._checks import (check_disp, check_float_dtype, check_levels, check_lookup_output, check_matches_disp,
                       check_radius, check_scale, check_sequence, shape_of)
from .._lookup import lookup_dtype, lookup_scales, taps
from .._registry import Case, OpSpec, register
from ..export import linear_sample, tap_offsets
from .multi_range_volumes import RANGES, intervals


def check_args(volumes, disp, scales, levels, radius, op: str = "geo_volume_lookup") -> tuple:
    """Checks volumes ``[B, C, D, H, W]`` against ``disp [B, 1, H, W]``; returns ``(volumes, scales, levels,
    radius)`` normalized (tuples of tensors, floats and ints, an int)."""
    check_disp(op, disp)
    volumes = check_sequence(op, "volumes", volumes)
    scales = check_sequence(op, "scales", scales)
    levels = check_sequence(op, "levels", levels)
    if not volumes or not (len(volumes) == len(scales) == len(levels)):
        raise ValueError(f"{op}: volumes, scales and levels must be non-empty and of one length, got "
                         f"{len(volumes)}, {len(scales)} and {len(levels)}")
    radius = check_radius(op, radius)
    batch, _, height, width = disp.shape
    pixels = batch * height * width
    checked_scales, checked_levels = [], []
    for i, (volume, scale, count) in enumerate(zip(volumes, scales, levels)):
        if not isinstance(volume, torch.Tensor) or volume.dim() != 5:
            raise ValueError(f"{op}: volumes[{i}] must be [B, C, D, H, W], got shape {shape_of(volume)}")
        check_float_dtype(op, f"volumes[{i}]", volume)
        b, channels, bins, h, w = volume.shape
        check_matches_disp(op, f"volumes[{i}]", volume, (b, h, w), disp)
        checked_scales.append(check_scale(op, f"scales[{i}]", scale))
        count = check_levels(op, f"levels[{i}]", count, bins, f"volumes[{i}]", pixels)
        checked_levels.append(count)
        check_lookup_output(op, batch, count * channels, height, width, radius)
    return volumes, tuple(checked_scales), tuple(checked_levels), radius


def geo_volume_lookup(volumes: Sequence[torch.Tensor], disp: torch.Tensor, scales: Sequence[float],
                      levels: Sequence[int], radius: int = 4, disp_grad: bool = False) -> List[torch.Tensor]:
    """Samples geometry volumes and their pyramids around the current disparity (docs/ops.md §4).

    For volume ``v`` and level ``l < levels[v]`` (level ``l`` is ``avg_pool`` by 2 along the
    disparity axis, ``l`` times, floor for odd lengths), pixel ``(b, h, w)`` reads its own line
    ``v[b, :, :, h, w]`` at ``disp * scales[v] / 2**l + t``, ``t = -radius..radius``, by linear
    interpolation with zero padding (``grid_sample(align_corners=True)``). IGEV++:
    ``volumes=(small, medium, large), scales=(1, 1/2, 1/4), levels=(2, 1, 1)`` give
    ``geo_feat0, geo_feat1, geo_feat2``; RT-IGEV: one volume, scale 1, 2 levels. Volumes are read
    in place, in any layout and float dtype; no pyramid is stored. The gradient flows to the
    volumes (each pixel owns its line: deterministic), and to ``disp`` only with ``disp_grad``.

    Args:
        volumes (sequence of Tensor[B, C_v, D_v, H, W]): The geometry volumes.
        disp (Tensor[B, 1, H, W]): Current disparity (detached; any float dtype, used in fp32).
        scales (sequence of float): Position scale of each volume (its disparity interval's inverse).
        levels (sequence of int): Pyramid levels of each volume, >= 1.
        radius (int): Taps ``-radius..radius`` (default 4: 9 taps).
        disp_grad (bool): Also differentiate with respect to ``disp`` (the slope of each tap's
            segment, as ``grid_sample``); off by default, as in the models.

    Returns:
        list of Tensor[B, levels_v * C_v * (2r+1), H, W]: fp32 (fp64 for fp64 volumes); channel
        ``(l*C_v + c)*(2r+1) + t + r``.
    """
    volumes, scales, levels, radius = check_args(volumes, disp, scales, levels, radius)
    impl = _backend.implementation("geo_volume_lookup", disp.device)
    return impl.geo_volume_lookup(list(volumes), detach_unless(disp, disp_grad), list(scales), list(levels), radius)


def detach_unless(disp: torch.Tensor, disp_grad: bool) -> torch.Tensor:
    """The lookups' ``disp``: differentiated only with ``disp_grad``."""
    return disp if disp_grad else disp.detach()


@register_fake("geo_volume_lookup", check_args)
def outputs(volumes, disp, scales, levels, radius) -> list:
    """Empty tensors of the op's outputs: its fake kernel, after :func:`check_args`, and the zeros of unused
    outputs' gradients."""
    return [v.new_empty((v.shape[0], count * v.shape[1] * taps(radius), v.shape[3], v.shape[4]),
                        dtype=lookup_dtype(v.dtype)) for v, count in zip(volumes, levels)]


@register_fake("geo_volume_lookup_backward")
def _backward_fake(grads, volumes, disp, scales, levels, radius):
    return [contiguous_like(v) for v in volumes]


@register_fake("geo_volume_lookup_disp_backward")
def _disp_backward_fake(grads, volumes, disp, scales, levels, radius):
    return contiguous_like(disp)


@register_fake("geo_volume_lookup_backward_accumulate")
def _backward_accumulate_fake(grad_volumes, grads, disps, scales, levels, radius):
    return None


def _backward(ctx, grads, volumes, disp, scales, levels, radius):
    grads = zeros_for_unused(grads[0], outputs(volumes, disp, scales, levels, radius))
    grad_volumes = torch.ops.igev_ext.geo_volume_lookup_backward(grads, volumes, disp, scales, levels, radius)
    grad_disp = None
    if ctx.needs_input_grad[1]:
        grad_disp = torch.ops.igev_ext.geo_volume_lookup_disp_backward(grads, volumes, disp, scales, levels, radius)
    return grad_volumes, grad_disp, None, None, None


register_autograd("geo_volume_lookup", _backward)


def export(volumes: Sequence[torch.Tensor], disp: torch.Tensor, scales: Sequence[float], levels: Sequence[int],
           radius: int) -> List[torch.Tensor]:
    """:func:`geo_volume_lookup` in standard operators: each level average-pooled by 2 along D and read by
    :func:`~igev_ext.export.linear_sample` at ``disp * scale / 2**l + t``."""
    result = []
    for volume, scale, count in zip(volumes, scales, levels):
        volume = volume.to(lookup_dtype(volume.dtype))
        batch, channels, _, height, width = volume.shape
        positions = disp.to(volume.dtype).unsqueeze(2)  # [B, 1, 1, H, W]
        offsets = tap_offsets(radius, volume).view(1, 1, -1, 1, 1)
        pyramid = []
        for level in range(count):
            if level:
                volume = F.avg_pool3d(volume, (2, 1, 1), stride=(2, 1, 1))
            sampled = linear_sample(volume, positions * scale / 2**level + offsets, dim=2)
            pyramid.append(sampled.reshape(batch, channels * taps(radius), height, width))
        result.append(torch.cat(pyramid, dim=1))
    return result


def matching(disp: torch.Tensor, source: torch.Tensor) -> torch.Tensor:
    """A verify case's disp in fp64 next to fp64 sources, so float64 reference math samples at exact
    positions."""
    return disp.double() if source.dtype == torch.float64 else disp


def draw_volumes(draw, count: int) -> tuple:
    """A verify case's ``count`` volume sizes (2-30 bins) with their levels and scales (the IGEV++ volumes')."""
    bins = [draw.int(2, 30) for _ in range(count)]
    levels = [draw.int(1, max(1, min(3, int(math.log2(n))))) for n in bins]
    scales = [draw.choice(lookup_scales(intervals(RANGES))) for _ in range(count)]
    return bins, levels, scales


def _verify_case(draw) -> Case:
    count, radius = draw.int(1, 3), draw.int(0, 4)
    b, h, w = draw.int(1, 3), draw.int(1, 3), draw.int(1, 11)
    bins, levels, scales = draw_volumes(draw, count)
    volumes = [draw.tensor(b, draw.int(1, 4), n, h, w) for n in bins]
    disp = draw.disparity(b, h, w, max(bins))
    return Case(f"B{b} H{h} W{w} D{bins} levels {levels} scales {scales} r{radius}", volumes,
                lambda impl, *v: list(impl.geo_volume_lookup(list(v), matching(disp, v[0]), scales, levels, radius)),
                lambda *v: (torch.ops.igev_ext.geo_volume_lookup.default, (list(v), disp, scales, levels, radius)))


register(OpSpec("geo_volume_lookup", geo_volume_lookup, export, _verify_case, order=40, family="lookups"))
