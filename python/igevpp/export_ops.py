"""Export-friendly formulations of the igev_ext ops, for ONNX (and TensorRT) graphs.

Each function computes what its op computes (the op's pure-torch reference in
:mod:`igev_ext.reference`, to float rounding) with operators every ONNX runtime has: elementwise
arithmetic, ``Pad``, ``Slice``, ``Gather``, ``GatherElements``, ``Expand``, ``Reshape``,
``Transpose``, ``Concat``, ``ReduceMean``/``ReduceSum``, ``Conv``, ``AveragePool`` and ``MatMul``.
Nothing depends on a host value: the loops run over the ops' constant arguments (bins, levels),
never over a size of the input, and nothing asserts on a tensor, so one graph serves every input
size.

- The correlation volume is built a few bins at a time, each bin ``d`` the group-wise mean of
  ``left`` times ``right`` shifted right by ``d`` with zeros (the reference zero-fills
  ``w < d``; a product with a padded zero is that zero). A chunk depends only on its bins, so the
  three IGEV++ volumes (48, 96, 192 bins) share their chunks once the ONNX optimizer has merged
  common subexpressions.
- The lookups use no ``GridSample``: 1-D linear interpolation with zero padding is two
  ``GatherElements`` at ``floor(x)`` and ``floor(x) + 1``, weighted by ``floor(x) + 1 - x`` and
  ``x - floor(x)`` and masked where the bin lies outside the line, which is what
  ``grid_sample(align_corners=True, padding_mode="zeros")`` computes on an ``[N, C, 1, D]`` line.
- The convex upsampling takes its 3x3 neighbourhood as nine slices of the zero-padded disparity
  and repeats it ``f x f`` with ``Expand``, instead of ``unfold`` and an index gather.

:func:`decompositions` maps the ``torch.ops.igev_ext`` overloads to these functions (for
:meth:`torch.export.ExportedProgram.run_decompositions`); :class:`Formulations` substitutes them
while a trace runs.
"""

from typing import List, Optional, Sequence

import torch
import torch.nn.functional as F
from torch.overrides import TorchFunctionMode

from igev_ext.reference.geometry import compose_geometry_lookup


def _lookup_dtype(tensor: torch.Tensor) -> torch.dtype:
    """The lookups compute in fp32 (fp64 stays fp64), as the ops."""
    return torch.float64 if tensor.dtype == torch.float64 else torch.float32


def _taps(radius: int, like: torch.Tensor) -> torch.Tensor:
    """``-radius..radius`` as a float tensor of ``like``'s dtype and device."""
    return torch.arange(-radius, radius + 1, dtype=like.dtype, device=like.device)


def linear_sample(lines: torch.Tensor, positions: torch.Tensor, dim: int) -> torch.Tensor:
    """Samples ``lines`` along ``dim`` at fractional bin ``positions``, linearly, zero outside.

    Equals ``grid_sample(align_corners=True, padding_mode="zeros")`` of each line: position ``x``
    reads ``(floor(x) + 1 - x) * line[floor(x)] + (x - floor(x)) * line[floor(x) + 1]``, a bin
    outside ``0..len-1`` reading zero.

    Args:
        lines: Any shape; ``lines.shape[dim]`` is the line length.
        positions: Same rank; broadcastable to ``lines``' shape except in ``dim``, where its size is
            the number of samples per line.

    Returns:
        ``lines``' shape with ``positions.shape[dim]`` samples along ``dim``, in ``lines``' dtype.
    """
    length = lines.shape[dim]
    shape = list(lines.shape)
    shape[dim] = positions.shape[dim]
    left_bin = torch.floor(positions)
    out = None
    for index, weight in ((left_bin, left_bin + 1 - positions), (left_bin + 1, positions - left_bin)):
        inside = (index >= 0) & (index <= length - 1)
        bins = index.clamp(0, length - 1).to(torch.int64).expand(shape)
        term = torch.gather(lines, dim, bins) * (weight * inside.to(weight.dtype)).to(lines.dtype)
        out = term if out is None else out + term
    return out


DISPARITY_CHUNK = 8  # correlation bins computed per graph step: few nodes, a bounded temporary


def gwc_volume(left: torch.Tensor, right: torch.Tensor, max_disp: int, num_groups: int) -> torch.Tensor:
    """Group-wise correlation volume ``[B, G, max_disp, H, W]`` (``igev_ext.gwc_volume``).

    Bins are computed :data:`DISPARITY_CHUNK` at a time: ``right``, zero-padded on the left, is
    gathered at ``w - d`` for the chunk's ``d`` (``[B, C, H, chunk, W]``), multiplied by ``left`` and
    averaged over each group's channels, the products and sums of the reference. A chunk's nodes
    depend only on its bins, so volumes of different ``max_disp`` share them after common-
    subexpression elimination.

    Args:
        left, right: Features ``[B, C, H, W]``, ``C`` a multiple of ``num_groups``.
        max_disp: Bins ``D``.
        num_groups: Groups ``G``.

    Returns:
        ``[B, G, D, H, W]`` in the features' dtype; bin ``d`` is zero for ``w < d``.
    """
    batch, channels, height, width = left.shape
    columns = torch.arange(width, device=left.device).view(1, -1)
    chunks = []
    for start in range(0, max_disp, DISPARITY_CHUNK):
        stop = min(start + DISPARITY_CHUNK, max_disp)
        bins = torch.arange(start, stop, device=left.device).view(-1, 1)
        shifted = F.pad(right, (stop - 1, 0))[..., columns - bins + (stop - 1)]  # [B, C, H, chunk, W]
        product = (left.unsqueeze(3) * shifted).reshape(batch, num_groups, channels // num_groups, height,
                                                         stop - start, width)
        chunks.append(product.mean(dim=2))
    return torch.cat(chunks, dim=3).transpose(2, 3)


def patch_volume(left: torch.Tensor, right: torch.Tensor, weight: torch.Tensor, max_disp: int,
                 num_groups: int) -> torch.Tensor:
    """``conv3d(gwc_volume(left, right, max_disp, G), weight, stride=(k, 1, 1))`` (``igev_ext.patch_volume``).

    Args:
        left, right: Features ``[B, C, H, W]``.
        weight: ``[O, G, k]`` or ``[O, G, k, 1, 1]``.
        max_disp: Bins of the correlation volume, a multiple of ``k``.
        num_groups: Groups ``G``.

    Returns:
        ``[B, O, max_disp // k, H, W]`` in the features' dtype.
    """
    return _patch_conv(gwc_volume(left, right, max_disp, num_groups), weight)


def _patch_conv(volume: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``conv3d(volume, weight, stride=(k, 1, 1))`` for a weight ``[O, G, k]`` or ``[O, G, k, 1, 1]``."""
    out_channels, groups, k = weight.shape[:3]
    return F.conv3d(volume, weight.reshape(out_channels, groups, k, 1, 1).to(volume.dtype), stride=(k, 1, 1))


def multi_range_volumes(left: torch.Tensor, right: torch.Tensor, weights: Sequence[torch.Tensor],
                        ranges: Sequence[int], num_groups: int) -> List[torch.Tensor]:
    """The slice ``V[:, :, :ranges[0]]``, then ``conv3d(V[:, :, :r], weight, stride=(k, 1, 1))`` per later range
    ``r`` (``igev_ext.multi_range_volumes``), from one volume ``V`` of ``max(ranges)`` bins.

    Args:
        left, right: Features ``[B, C, H, W]``.
        weights: One ``[O, G, k]`` or ``[O, G, k, 1, 1]`` per range after the first, ``k = r / ranges[0]``.
        ranges: Strictly increasing, each a multiple of the first.
        num_groups: Groups ``G``.

    Returns:
        ``[B, O, ranges[0], H, W]`` per range, in the features' dtype.
    """
    volume = gwc_volume(left, right, ranges[-1], num_groups)
    outputs = [volume[:, :, : ranges[0]]]
    return outputs + [_patch_conv(volume[:, :, :value], weight) for value, weight in zip(ranges[1:], weights)]


def geo_volume_lookup(volumes: Sequence[torch.Tensor], disp: torch.Tensor, scales: Sequence[float],
                      levels: Sequence[int], radius: int) -> List[torch.Tensor]:
    """Each volume's ``levels`` pyramid (average-pooled by 2 along D) sampled at
    ``disp * scale / 2**l + t`` (``igev_ext.geo_volume_lookup``).

    Args:
        volumes: ``[B, C, D, H, W]`` each.
        disp: ``[B, 1, H, W]``.
        scales, levels: One per volume.
        radius: Taps ``-radius..radius``.

    Returns:
        ``[B, levels * C * (2r+1), H, W]`` per volume, channel ``(l*C + c)*(2r+1) + t + r``; fp32
        (fp64 for fp64 volumes).
    """
    outputs = []
    for volume, scale, count in zip(volumes, scales, levels):
        volume = volume.to(_lookup_dtype(volume))
        batch, channels, _, height, width = volume.shape
        positions = disp.to(volume.dtype).unsqueeze(2)  # [B, 1, 1, H, W]
        taps = _taps(radius, volume).view(1, 1, -1, 1, 1)
        pyramid = []
        for level in range(count):
            if level:
                volume = F.avg_pool3d(volume, (2, 1, 1), stride=(2, 1, 1))
            sampled = linear_sample(volume, positions * scale / 2**level + taps, dim=2)
            pyramid.append(sampled.reshape(batch, channels * (2 * radius + 1), height, width))
        outputs.append(torch.cat(pyramid, dim=1))
    return outputs


def corr_lookup(corr: torch.Tensor, disp: torch.Tensor, levels: int, radius: int) -> torch.Tensor:
    """The all-pairs correlation ``[B, H, W, W2]`` and its pyramid (average-pooled by 2 along W2)
    sampled at ``w / 2**l - disp / 2**l + t`` (``igev_ext.corr_lookup``).

    Returns:
        ``[B, levels * (2r+1), H, W]``, channel ``l*(2r+1) + t + r``; fp32 (fp64 for fp64).
    """
    corr = corr.to(_lookup_dtype(corr))
    width = corr.shape[2]
    d = disp.to(corr.dtype).permute(0, 2, 3, 1)  # [B, H, W, 1]
    x = torch.arange(width, dtype=corr.dtype, device=corr.device).view(1, 1, -1, 1)
    taps = _taps(radius, corr).view(1, 1, 1, -1)
    pyramid = []
    for level in range(levels):
        if level:
            corr = F.avg_pool2d(corr, (1, 2), stride=(1, 2))
        pyramid.append(linear_sample(corr, x / 2**level - d / 2**level + taps, dim=3).permute(0, 3, 1, 2))
    return torch.cat(pyramid, dim=1)


def all_pairs_correlation(left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
    """``corr[b, h, w1, w2] = sum_c left[b, c, h, w1] * right[b, c, h, w2]``, fp32 (fp64 stays fp64)."""
    dtype = _lookup_dtype(left)
    return torch.matmul(left.to(dtype).permute(0, 2, 3, 1), right.to(dtype).permute(0, 2, 1, 3))


def feature_corr_lookup(left: torch.Tensor, right: torch.Tensor, disp: torch.Tensor, levels: int,
                        radius: int) -> torch.Tensor:
    """``igev_ext.feature_corr_lookup``: :func:`corr_lookup` of the all-pairs correlation. The values
    are the on-the-fly op's; its memory saving is not (the graph stores the ``[B, H, W, W2]`` tensor)."""
    return corr_lookup(all_pairs_correlation(left, right), disp, levels, radius)


def geometry_lookup(volumes: Sequence[torch.Tensor], disp: torch.Tensor, scales: Sequence[float],
                    levels: Sequence[int], radius: int, corr: Optional[torch.Tensor], left: Optional[torch.Tensor],
                    right: Optional[torch.Tensor], corr_levels: int) -> List[torch.Tensor]:
    """``igev_ext.geometry_lookup``: the volume lookups, then the correlation lookup when given one."""
    return compose_geometry_lookup((geo_volume_lookup, corr_lookup, feature_corr_lookup), volumes, disp, scales,
                                   levels, radius, corr, left, right, corr_levels)


def context_upsample(disp_low: torch.Tensor, up_weights: torch.Tensor) -> torch.Tensor:
    """Convex upsampling by the whole factor ``f = up_weights.shape[2] // h`` (``igev_ext.context_upsample``).

    Args:
        disp_low: ``[B, 1, h, w]``.
        up_weights: ``[B, 9, f*h, f*w]``.

    Returns:
        ``[B, 1, f*h, f*w]``: ``sum_k up_weights[:, k] * disp_low[y//f + k//3 - 1, x//f + k%3 - 1]``,
        zero outside ``disp_low``.
    """
    batch, _, height, width = disp_low.shape
    factor = up_weights.shape[2] // height
    padded = F.pad(disp_low, (1, 1, 1, 1))
    neighbours = torch.cat([padded[:, :, i:i + height, j:j + width] for i in range(3) for j in range(3)], dim=1)
    repeated = neighbours.reshape(batch, 9, height, 1, width, 1).expand(batch, 9, height, factor, width, factor)
    return (repeated.reshape(up_weights.shape) * up_weights).sum(dim=1, keepdim=True)


def decompositions() -> dict:
    """``{torch.ops.igev_ext.<op>.default: formulation}`` for every forward op the networks call.

    Raises:
        RuntimeError: The compiled igev_ext library is not loaded, so its ops are not registered.
    """
    import igev_ext

    info = igev_ext.backend()
    if info.active != "native":
        raise RuntimeError(f"the igev_ext ops are not registered ({info}); build the library (bash scripts/setup.sh)")
    ops = torch.ops.igev_ext
    return {ops.gwc_volume.default: gwc_volume, ops.patch_volume.default: patch_volume,
            ops.multi_range_volumes.default: multi_range_volumes,
            ops.geo_volume_lookup.default: geo_volume_lookup, ops.corr_lookup.default: corr_lookup,
            ops.feature_corr_lookup.default: feature_corr_lookup, ops.geometry_lookup.default: geometry_lookup,
            ops.context_upsample.default: context_upsample}


class Formulations(TorchFunctionMode):
    """While active, every call of a ``torch.ops.igev_ext`` op in :func:`decompositions` runs its
    formulation instead, so a trace (``torch.export``) records standard ATen ops in its place.

    The same effect as ``ExportedProgram.run_decompositions(decompositions())`` after the trace,
    without retracing the whole graph (which takes as long as the trace itself).

    Raises:
        RuntimeError: On construction, when the compiled igev_ext library is not loaded.
    """

    def __init__(self):
        super().__init__()
        table = decompositions()
        self.table = {**table, **{op.overloadpacket: function for op, function in table.items()}}

    def __torch_function__(self, func, types, args=(), kwargs=None):
        function = self.table.get(func, func)
        return function(*args, **(kwargs or {}))
