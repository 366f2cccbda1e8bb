"""Pure-torch geometry lookups with the official semantics (docs/ops.md §4).

``disp`` is used as given: the official models pass it detached; a ``disp`` that requires grad
gets ``grid_sample``'s gradient.

``bilinear_sampler`` below is the official one (``core/utils/utils.py``) without its
host-syncing assert: ``F.grid_sample(align_corners=True, padding_mode='zeros')`` on an
``[N, C, 1, len]`` image at pixel positions. On a one-bin line (a pyramid's deepest level at
``levels == D.bit_length()``, or a one-column right image) the official divides by ``len - 1 = 0``
and returns NaN; there the line gets a zero second bin, the term docs/ops.md §4 drops past its end.
"""

from typing import Sequence

import torch
import torch.nn.functional as F

from .._checks import check_feature_pair
from .._lookup import lookup_dtype, lookup_scales, taps
from ..ops import corr_lookup as corr_op
from ..ops import feature_corr_lookup as feature_corr_op
from ..ops import geo_volume_lookup as geo_op
from ..ops import geometry_lookup as geometry_op
from ..ops import multi_range_volumes as multi_range_op

__all__ = ["CombinedGeoEncodingVolume", "all_pairs_correlation", "corr_lookup", "feature_corr_lookup",
           "geo_volume_lookup", "geometry_lookup"]


def bilinear_sampler(img: torch.Tensor, coords: torch.Tensor) -> torch.Tensor:
    """Samples ``img [N, C, 1, len]`` at x pixel positions ``coords[..., 0]`` (``coords [N, 1, T, 2]``)."""
    width = img.shape[-1]
    if width == 1:
        img, width = F.pad(img, (0, 1)), 2
    xgrid, ygrid = coords.split([1, 1], dim=-1)
    xgrid = 2 * xgrid / (width - 1) - 1
    return F.grid_sample(img, torch.cat([xgrid, ygrid], dim=-1), align_corners=True)


def _taps(radius: int, device) -> torch.Tensor:
    return torch.linspace(-radius, radius, taps(radius), device=device).view(1, 1, taps(radius), 1)


def _lookup(line: torch.Tensor, positions: torch.Tensor, batch: int, height: int, width: int) -> torch.Tensor:
    """``line [B*H*W, C, 1, len]`` sampled at ``positions [B*H*W, 1, T, 1]`` -> ``[B, C*T, H, W]``.

    fp32 as the official ``.float()``; fp64 lines stay fp64 (the native ops do the same).
    """
    coords = torch.cat([positions, torch.zeros_like(positions)], dim=-1).to(line.dtype)
    out = bilinear_sampler(line, coords).view(batch, height, width, -1)
    return out.permute(0, 3, 1, 2).contiguous().to(lookup_dtype(line.dtype))


def geo_volume_lookup(volumes: Sequence[torch.Tensor], disp: torch.Tensor, scales: Sequence[float],
                      levels: Sequence[int], radius: int = 4) -> list:
    """Per volume ``[B, C, D, H, W]``: its ``levels`` pyramid (avg-pool 2 along D) sampled at
    ``disp * scale / 2**l + t``, ``t = -radius..radius``; ``[B, levels*C*(2r+1), H, W]`` fp32 each."""
    volumes, scales, levels, radius = geo_op.check_args(volumes, disp, scales, levels, radius)
    batch, _, height, width = disp.shape
    disp = disp.reshape(batch * height * width, 1, 1, 1)  # differentiable, as grid_sample's grid
    disp = disp.to(lookup_dtype(disp.dtype))
    taps = _taps(radius, disp.device).to(disp.dtype)
    outputs = []
    for volume, scale, count in zip(volumes, scales, levels):
        channels, bins = volume.shape[1], volume.shape[2]
        # The official model hands the encoder `.float()` volumes: sample in fp32 (fp64 stays fp64).
        volume = volume.to(lookup_dtype(volume.dtype))
        line = volume.permute(0, 3, 4, 1, 2).reshape(batch * height * width, channels, 1, bins)
        pyramid = []
        for level in range(count):
            if level > 0:
                line = F.avg_pool2d(line, [1, 2], stride=[1, 2])
            pyramid.append(_lookup(line, disp * scale / 2**level + taps, batch, height, width))
        outputs.append(torch.cat(pyramid, dim=1))
    return outputs


def all_pairs_correlation(left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
    """``corr[b, h, w1, w2] = sum_c left[b, c, h, w1] * right[b, c, h, w2]`` in fp32 (fp64 stays fp64)."""
    check_feature_pair("all_pairs_correlation", left, right, right_width_free=True)
    dtype = lookup_dtype(left.dtype)
    return torch.einsum("bchw,bchv->bhwv", left.to(dtype), right.to(dtype)).contiguous()


def corr_lookup(corr: torch.Tensor, disp: torch.Tensor, levels: int, radius: int = 4) -> torch.Tensor:
    """All-pairs correlation ``[B, H, W, W2]`` and its pyramid (avg-pool 2 along W2) sampled at
    ``w / 2**l - disp / 2**l + t``; ``[B, levels*(2r+1), H, W]`` fp32."""
    levels, radius = corr_op.check_args(corr, disp, levels, radius)
    batch, _, height, width = disp.shape
    disp = disp.reshape(batch * height * width, 1, 1, 1)  # differentiable, as grid_sample's grid
    disp = disp.to(lookup_dtype(disp.dtype))
    x = torch.arange(width, device=disp.device, dtype=disp.dtype).view(1, 1, width).expand(batch, height, width)
    x = x.reshape(batch * height * width, 1, 1, 1)
    taps = _taps(radius, disp.device).to(disp.dtype)
    line = corr.reshape(batch * height * width, 1, 1, corr.shape[-1])
    pyramid = []
    for level in range(levels):
        if level > 0:
            line = F.avg_pool2d(line, [1, 2], stride=[1, 2])
        pyramid.append(_lookup(line, x / 2**level - disp / 2**level + taps, batch, height, width))
    return torch.cat(pyramid, dim=1)


def feature_corr_lookup(left: torch.Tensor, right: torch.Tensor, disp: torch.Tensor, levels: int,
                        radius: int = 4) -> torch.Tensor:
    """:func:`corr_lookup` of the stored ``all_pairs_correlation(left, right)``: what the on-the-fly mode equals."""
    levels, radius = feature_corr_op.check_args(left, right, disp, levels, radius)
    return corr_lookup(all_pairs_correlation(left, right), disp, levels, radius)


def geometry_lookup(volumes: Sequence[torch.Tensor], disp: torch.Tensor, scales: Sequence[float],
                    levels: Sequence[int], radius: int = 4, corr=None, left=None, right=None,
                    corr_levels: int = 2) -> list:
    """Every volume lookup, then the correlation lookup (of ``corr``, else of ``left``/``right``)."""
    args = geometry_op.check_args(volumes, disp, scales, levels, radius, corr, left, right, corr_levels)
    return geometry_op.compose((geo_volume_lookup, corr_lookup, feature_corr_lookup), *args)


class CombinedGeoEncodingVolume:
    """IGEV++'s ``Combined_Geo_Encoding_Volume`` as the official code does it: the volumes permuted to
    ``[B*H*W, C, 1, D]`` fp32 copies and the pyramids and correlation built once at construction, then
    ``grid_sample`` per call. ``(disp) -> (geo_feat0, geo_feat1, geo_feat2, init_corr)``. float64 volumes
    stay float64 (a float64 oracle), as in the functions above. Volume ``v`` is read at ``disp / intervals[v]``
    (IGEV++'s 1, 2, 4)."""

    def __init__(self, volumes: Sequence[torch.Tensor], left: torch.Tensor, right: torch.Tensor, radius: int = 4,
                 num_levels: int = 2, intervals: Sequence[int] = multi_range_op.intervals(multi_range_op.RANGES)):
        intervals = multi_range_op.check_intervals("CombinedGeoEncodingVolume", intervals)
        self.radius, self.num_levels, self.scales = radius, num_levels, lookup_scales(intervals)
        batch, _, _, height, width = volumes[0].shape
        self.shape = (batch, height, width)
        self.dtype = lookup_dtype(volumes[0].dtype)
        lines = [v.to(self.dtype).permute(0, 3, 4, 1, 2).reshape(batch * height * width, v.shape[1], 1, v.shape[2])
                 for v in volumes]
        self.small = [lines[0]]
        corr = all_pairs_correlation(left, right).reshape(batch * height * width, 1, 1, -1)
        self.corr = [corr]
        for _ in range(num_levels - 1):
            self.small.append(F.avg_pool2d(self.small[-1], [1, 2], stride=[1, 2]))
            self.corr.append(F.avg_pool2d(self.corr[-1], [1, 2], stride=[1, 2]))
        self.medium, self.large = lines[1], lines[2]
        self.x = torch.arange(width, device=volumes[0].device, dtype=self.dtype).view(1, 1, width).expand(
            batch, height, width).reshape(-1, 1, 1, 1)

    def __call__(self, disp: torch.Tensor):
        batch, height, width = self.shape
        d = disp.to(self.dtype).reshape(batch * height * width, 1, 1, 1)
        taps = _taps(self.radius, disp.device)
        small, medium, large = (d * scale for scale in self.scales)
        geo0 = torch.cat([_lookup(line, small / 2**i + taps, batch, height, width)
                          for i, line in enumerate(self.small)], dim=1)
        geo1 = _lookup(self.medium, medium + taps, batch, height, width)
        geo2 = _lookup(self.large, large + taps, batch, height, width)
        corr = torch.cat([_lookup(line, self.x / 2**i - d / 2**i + taps, batch, height, width)
                          for i, line in enumerate(self.corr)], dim=1)
        return geo0, geo1, geo2, corr
