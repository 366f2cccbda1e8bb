"""The parts of the networks the official code builds with Python loops, on the igev_ext ops.

``backend="native"`` runs :mod:`igev_ext`'s ops (compiled kernels where the build has them for the
device, else their reference, with one warning); ``backend="reference"`` runs the pure-torch
references of :mod:`igev_ext.reference`, which follow the official code step by step (the
correlation volume loop, the permuted fp32 copies of the volumes and their pyramids, ``grid_sample``).

Dtypes: the volumes come out in the features' dtype (fp16/bf16 under autocast, with fp32 sums in the
native kernels where the official multiplies in half precision); every lookup returns fp32, as the
official encoders that receive ``.float()`` volumes. The native lookups read the half-precision
volumes in place instead of copying them to fp32.
"""

from typing import Sequence

import torch
import torch.nn.functional as F
from torch import nn

import igev_ext
from igev_ext import reference
from igev_ext._lookup import lookup_dtype, lookup_scales, taps
from igev_ext.reference.geometry import bilinear_sampler

BACKENDS = ("native", "reference")
CORR_MODES = ("stored", "features")


def check_backend(backend: str) -> str:
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    return backend


def ops(backend: str):
    """The namespace whose ops run: :mod:`igev_ext` (``"native"``) or :mod:`igev_ext.reference`."""
    return igev_ext if check_backend(backend) == "native" else reference


def gwc_volume(left: torch.Tensor, right: torch.Tensor, max_disp: int, num_groups: int, backend: str) -> torch.Tensor:
    """Group-wise correlation volume ``[B, G, max_disp, H, W]`` (official ``build_gwc_volume``)."""
    return ops(backend).gwc_volume(left, right, max_disp, num_groups)


def multi_range_volumes(left: torch.Tensor, right: torch.Tensor, patch0: nn.Conv3d, patch1: nn.Conv3d,
                        s_disp_range: int, m_disp_range: int, full_range: int, backend: str, num_groups: int = 8):
    """IGEV++'s ``V[:, :, :s]``, ``patch0(V[:, :, :m])``, ``patch1(V)`` with ``V`` of ``full_range`` bins.

    The fused op (which never stores ``V``) needs ``m = k0 * s`` and ``full_range = k1 * s`` for the
    patch sizes ``k0``, ``k1`` of ``patch0``/``patch1`` (the defaults 48, 96, 192 with 2 and 4);
    other configurations build ``V`` with the correlation-volume op and apply the convs to it.
    """
    k0, k1 = patch0.kernel_size[0], patch1.kernel_size[0]
    fused = m_disp_range == k0 * s_disp_range and full_range == k1 * s_disp_range
    if fused:
        weights = (patch0.weight, patch1.weight)
        ranges = (s_disp_range, m_disp_range, full_range)
        return ops(backend).multi_range_volumes(left, right, weights, ranges, num_groups)
    volume = gwc_volume(left, right, full_range, num_groups, backend)
    return volume[:, :, :s_disp_range], patch0(volume[:, :, :m_disp_range]), patch1(volume)


class CombinedGeometry:
    """IGEV++'s per-iteration lookup (official ``Combined_Geo_Encoding_Volume``):
    ``(disp) -> geo_feat0 [B, 144, H, W], geo_feat1 [B, 72, H, W], geo_feat2 [B, 72, H, W],
    init_corr [B, 18, H, W]``, all fp32 (radius 4, 8-channel volumes).

    Native: :class:`igev_ext.CombinedGeoEncoding`, reading the volumes in place;
    ``corr_mode="features"`` correlates on the fly instead of storing the ``[B, H, W, W]`` all-pairs
    correlation (same values, less memory on large images). Reference: the official structure
    (:class:`igev_ext.reference.CombinedGeoEncodingVolume`: fp32 copies and pyramids built once,
    ``grid_sample`` per call; always the stored correlation), or for fp64 volumes the functional
    :func:`igev_ext.reference.geometry_lookup`, which keeps fp64.
    """

    def __init__(self, volumes: Sequence[torch.Tensor], left: torch.Tensor, right: torch.Tensor, radius: int,
                 backend: str, intervals: Sequence[int], corr_mode: str = "stored"):
        self.native = check_backend(backend) == "native"
        self.radius, self.scales = radius, lookup_scales(intervals)
        if self.native:
            self._lookup = igev_ext.CombinedGeoEncoding(volumes, left, right, radius=radius, num_levels=2,
                                                        corr_mode=corr_mode, intervals=intervals)
        elif lookup_dtype(volumes[0].dtype) == torch.float64:
            self.volumes, self.corr = list(volumes), reference.all_pairs_correlation(left, right)
            self._lookup = None
        else:
            self._lookup = reference.CombinedGeoEncodingVolume([v.float() for v in volumes], left.float(),
                                                               right.float(), radius=radius, num_levels=2,
                                                               intervals=intervals)

    def __call__(self, disp: torch.Tensor):
        disp = disp.detach()
        if self._lookup is not None:
            return self._lookup(disp)
        return tuple(reference.geometry_lookup(self.volumes, disp, self.scales, (2, 1, 1), self.radius,
                                               corr=self.corr, corr_levels=2))


def _lines(tensor: torch.Tensor, channels: int, length: int) -> torch.Tensor:
    """``tensor`` (``[B, C, D, H, W]`` volume or ``[B, H, W, W2]`` correlation) as the official
    ``[B*H*W, C, 1, D]`` lines, in the lookups' dtype."""
    if tensor.dim() == 5:
        tensor = tensor.permute(0, 3, 4, 1, 2)
    return tensor.to(lookup_dtype(tensor.dtype)).reshape(-1, channels, 1, length)


def _pyramid(line: torch.Tensor, num_levels: int) -> list:
    """``line`` and its ``num_levels - 1`` halvings along the last axis (the official avg-pool pyramids)."""
    pyramid = [line]
    for _ in range(num_levels - 1):
        pyramid.append(F.avg_pool2d(pyramid[-1], [1, 2], stride=[1, 2]))
    return pyramid


def _sample(line: torch.Tensor, x: torch.Tensor, shape) -> torch.Tensor:
    """The official ``bilinear_sampler`` of ``line [B*H*W, C, 1, D]`` at positions ``x [B*H*W, 1, T, 1]``,
    viewed as ``[B, H, W, C*T]``."""
    return bilinear_sampler(line, torch.cat([x, torch.zeros_like(x)], dim=-1)).view(*shape, -1)


def _taps(radius: int, like: torch.Tensor) -> torch.Tensor:
    """The official ``linspace(-r, r, 2r+1)`` offsets ``[1, 1, 2r+1, 1]`` in ``like``'s dtype."""
    return torch.linspace(-radius, radius, taps(radius), device=like.device).view(1, 1, -1, 1).to(like.dtype)


class Geometry:
    """RT-IGEV's per-iteration lookup (official ``Geo_Encoding_Volume``):
    ``(disp) -> [B, levels * C * (2r+1), H, W]`` fp32.

    Native: :class:`igev_ext.GeoEncoding`. Reference: the official structure (the volume copied to
    ``[B*H*W, C, 1, D]`` fp32 and its pyramid built once, ``grid_sample`` per call).
    """

    def __init__(self, volume: torch.Tensor, num_levels: int, radius: int, backend: str):
        self.native = check_backend(backend) == "native"
        self.num_levels, self.radius = num_levels, radius
        if self.native:
            self._lookup = igev_ext.GeoEncoding(volume, num_levels=num_levels, radius=radius)
            return
        self.pyramid = _pyramid(_lines(volume, volume.shape[1], volume.shape[2]), num_levels)

    def __call__(self, disp: torch.Tensor) -> torch.Tensor:
        disp = disp.detach()
        if self.native:
            return self._lookup(disp)
        batch, _, height, width = disp.shape
        taps = _taps(self.radius, self.pyramid[0])
        d = disp.reshape(batch * height * width, 1, 1, 1).to(taps.dtype)
        out = [_sample(line, taps + d / 2**level, (batch, height, width)) for level, line in enumerate(self.pyramid)]
        return torch.cat(out, dim=-1).permute(0, 3, 1, 2).contiguous()


class StereoGeometry:
    """IGEV-Stereo's per-iteration lookup (official ``core/geometry.py: Combined_Geo_Encoding_Volume``):
    ``(disp) -> [B, levels * (C+1) * (2r+1), H, W]`` fp32, per level ``[volume, correlation]`` (162
    channels for the 8-channel volume, radius 4, 2 levels).

    Native: :class:`igev_ext.StereoGeoEncoding`, reading the volume in place (``corr_mode`` as for
    :class:`CombinedGeometry`). Reference: the official structure (the volume copied to
    ``[B*H*W, C, 1, D]`` fp32, the all-pairs correlation ``[B*H*W, 1, 1, W]``, their pyramids built
    once, ``grid_sample`` per call; always the stored correlation).
    """

    def __init__(self, volume: torch.Tensor, left: torch.Tensor, right: torch.Tensor, num_levels: int, radius: int,
                 backend: str, corr_mode: str = "stored"):
        self.native = check_backend(backend) == "native"
        self.radius = radius
        if self.native:
            self._lookup = igev_ext.StereoGeoEncoding(volume, left, right, radius=radius, num_levels=num_levels,
                                                      corr_mode=corr_mode)
            return
        batch, _, height, width = left.shape
        self.volume = _pyramid(_lines(volume, volume.shape[1], volume.shape[2]), num_levels)
        self.corr = _pyramid(_lines(reference.all_pairs_correlation(left, right), 1, right.shape[-1]), num_levels)
        # The official pixel x-coordinates (``coords``), one per line.
        self.x = torch.arange(width, device=left.device, dtype=self.volume[0].dtype).view(1, 1, width).expand(
            batch, height, width).reshape(-1, 1, 1, 1)

    def __call__(self, disp: torch.Tensor) -> torch.Tensor:
        disp = disp.detach()
        if self.native:
            return self._lookup(disp)
        batch, _, height, width = disp.shape
        shape = (batch, height, width)
        taps, d = _taps(self.radius, self.x), disp.reshape(batch * height * width, 1, 1, 1).to(self.x.dtype)
        out = []
        for level, (volume, corr) in enumerate(zip(self.volume, self.corr)):
            out.append(_sample(volume, taps + d / 2**level, shape))
            out.append(_sample(corr, self.x / 2**level - d / 2**level + taps, shape))
        return torch.cat(out, dim=-1).permute(0, 3, 1, 2).contiguous()
