"""The networks' geometry encodings over :func:`igev_ext.geometry_lookup`: IGEV++'s
:class:`CombinedGeoEncoding`, RT-IGEV's :class:`GeoEncoding` and IGEV-Stereo's :class:`StereoGeoEncoding`
(docs/ops.md §4), and their drop-ins with the official names and signatures (``Combined_Geo_Encoding_Volume``
of IGEV++ and of IGEV-Stereo, ``Geo_Encoding_Volume``)."""

from typing import List, Sequence

import torch

from .._checks import check_feature_pair, check_int, check_radius, check_sequence
from .._lookup import lookup_scales
from .._registry import drop_in, public
from . import geometry_lookup as geometry
from . import multi_range_volumes as multi_range
from .accumulated_lookup import AccumulatedLookup, source_tensors
from .corr_lookup import all_pairs_correlation


class _SourceLookup:
    """:func:`igev_ext.geometry_lookup` over fixed sources, called once per GRU iteration.

    The sources are checked against the first disparity of each (shape, dtype, device) and only that
    is compared afterwards: at kitti size the Python checks cost as much as the kernels. In eager
    training with the native kernels the iterations sum the sources' gradients in place
    (:mod:`.accumulated_lookup`; same values as autograd's sums for fp32 sources).
    """

    def __init__(self, volumes, scales, levels, radius, corr, features, corr_levels):
        self.volumes, self.scales, self.levels = list(volumes), list(scales), list(levels)
        self.radius, self.corr, self.corr_levels = radius, corr, corr_levels
        self.left, self.right = features if features is not None else (None, None)
        self._checked, self._impl, self._accumulated = None, None, None

    def __call__(self, disp: torch.Tensor) -> List[torch.Tensor]:
        signature = (disp.shape, disp.dtype, disp.device) if isinstance(disp, torch.Tensor) else None
        if signature is None or signature != self._checked:
            (self.volumes, _, self.scales, self.levels, self.radius, self.corr, self.left, self.right,
             self.corr_levels) = geometry.check_args(self.volumes, disp, self.scales, self.levels, self.radius,
                                                     self.corr, self.left, self.right, self.corr_levels)
            self.volumes, self.scales, self.levels = list(self.volumes), list(self.scales), list(self.levels)
            self._impl = geometry.implementation(self.volumes, disp, self.corr, self.left)
            self._checked = signature
        if self._accumulates():
            if self._accumulated is None:
                self._accumulated = AccumulatedLookup(self.volumes, self.scales, self.levels, self.radius, self.corr,
                                                      self.left, self.right, self.corr_levels)
            return self._accumulated(disp.detach())
        return self._impl.geometry_lookup(self.volumes, disp.detach(), self.scales, self.levels, self.radius,
                                          self.corr, self.left, self.right, self.corr_levels)

    def _accumulates(self) -> bool:
        """Eager autograd through the native kernels, with a volume or the stored correlation to differentiate."""
        if torch.compiler.is_compiling() or not torch.is_grad_enabled() or self._impl is not torch.ops.igev_ext:
            return False
        return any(s.requires_grad for s in source_tensors(self.volumes, self.corr))


@public
class CombinedGeoEncoding:
    """IGEV++'s geometry encoding: three volumes, two small-volume levels and the correlation.

    Built once per forward (the all-pairs correlation is computed here, in fp32); called once per
    GRU iteration with the current disparity, it returns ``geo_feat0 [B, 144, H, W]``,
    ``geo_feat1 [B, 72, H, W]``, ``geo_feat2 [B, 72, H, W]`` and ``init_corr [B, 18, H, W]`` (for
    8-channel volumes, radius 4), all fp32, with the official positions and channel order.

    Args:
        volumes (three Tensor[B, C, D, H, W]): Small, medium, large geometry volumes, any float dtype,
            read in place.
        left, right (Tensor[B, C, H, W]): Matching features for the all-pairs correlation.
        radius (int): Taps per side (default 4).
        num_levels (int): Levels of the small volume and of the correlation (default 2).
        corr_mode (str): ``"stored"`` builds the ``[B, H, W, W]`` correlation once (fp32 matmul);
            ``"features"`` computes the sampled bins from the features every call and stores nothing
            O(H * W^2) (for large images, e.g. Middlebury full resolution).
        intervals (three int): The volumes' disparity intervals (default IGEV++'s 1, 2, 4); volume ``v`` is
            read at ``disp / intervals[v]``.
    """

    def __init__(self, volumes: Sequence[torch.Tensor], left: torch.Tensor, right: torch.Tensor, radius: int = 4,
                 num_levels: int = 2, corr_mode: str = "stored",
                 intervals: Sequence[int] = multi_range.intervals(multi_range.RANGES)):
        volumes = check_sequence("CombinedGeoEncoding", "volumes", volumes)
        if len(volumes) != 3:
            raise ValueError(f"CombinedGeoEncoding: expected the small, medium and large volumes, got {len(volumes)}")
        self.volumes = volumes
        self.radius, self.num_levels = _check_encoding_ints("CombinedGeoEncoding", radius, num_levels)
        intervals = multi_range.check_intervals("CombinedGeoEncoding", intervals)
        self.corr, self.features = _correlation_source(left, right, corr_mode, "CombinedGeoEncoding")
        self._lookup = _SourceLookup(self.volumes, lookup_scales(intervals), (num_levels, 1, 1), radius, self.corr,
                                     self.features, num_levels)

    def __call__(self, disp: torch.Tensor):
        geo_feat0, geo_feat1, geo_feat2, init_corr = self._lookup(disp)
        return geo_feat0, geo_feat1, geo_feat2, init_corr


def _check_encoding_ints(owner: str, radius, num_levels) -> tuple:
    """An encoding's ``radius`` and ``num_levels``, checked at construction (the levels against the volumes'
    bins at the first call)."""
    return check_radius(owner, radius), check_int(owner, "num_levels", num_levels, 1, 63)


def _correlation_source(left, right, corr_mode: str, owner: str):
    """The stored correlation, or the features for the on-the-fly mode."""
    check_feature_pair(owner, left, right, right_width_free=True)
    if corr_mode == "stored":
        return all_pairs_correlation(left, right), None
    if corr_mode == "features":
        return None, (left, right)
    raise ValueError(f"{owner}: corr_mode must be 'stored' or 'features', got {corr_mode!r}")


@public
class GeoEncoding:
    """RT-IGEV's geometry encoding: one volume and its pyramid; ``(disp) -> [B, levels*C*(2r+1), H, W]``.

    Args:
        volume (Tensor[B, C, D, H, W]): The geometry volume, read in place.
        num_levels (int): Pyramid levels (default 2).
        radius (int): Taps per side (default 4).
    """

    def __init__(self, volume: torch.Tensor, num_levels: int = 2, radius: int = 4):
        self.radius, self.num_levels = _check_encoding_ints("GeoEncoding", radius, num_levels)
        self.volume = volume
        self._lookup = _SourceLookup((volume,), (1.0,), (num_levels,), radius, None, None, num_levels)

    def __call__(self, disp: torch.Tensor) -> torch.Tensor:
        return self._lookup(disp)[0]


@public
class StereoGeoEncoding:
    """IGEV-Stereo's geometry encoding: one volume and the correlation, interleaved per level.

    ``(disp) -> [B, levels * (C*(2r+1) + (2r+1)), H, W]`` fp32, per level ``[volume, correlation]``
    (162 channels for IGEV-Stereo's 8-channel volume, radius 4, 2 levels).

    Args:
        volume (Tensor[B, C, D, H, W]): The geometry volume, read in place.
        left, right (Tensor[B, C', H, W]): Matching features for the all-pairs correlation.
        radius (int): Taps per side (default 4).
        num_levels (int): Levels of the volume and of the correlation (default 2).
        corr_mode (str): ``"stored"`` or ``"features"``, as for :class:`CombinedGeoEncoding`.
    """

    def __init__(self, volume: torch.Tensor, left: torch.Tensor, right: torch.Tensor, radius: int = 4,
                 num_levels: int = 2, corr_mode: str = "stored"):
        self.radius, self.num_levels = _check_encoding_ints("StereoGeoEncoding", radius, num_levels)
        self.volume = volume
        self.corr, self.features = _correlation_source(left, right, corr_mode, "StereoGeoEncoding")
        self._lookup = _SourceLookup((volume,), (1.0,), (num_levels,), radius, self.corr, self.features, num_levels)

    def __call__(self, disp: torch.Tensor) -> torch.Tensor:
        geo, corr = self._lookup(disp)
        per_geo, per_corr = geo.shape[1] // self.num_levels, corr.shape[1] // self.num_levels
        return torch.cat([part for level in range(self.num_levels) for part in (
            geo[:, level * per_geo:(level + 1) * per_geo], corr[:, level * per_corr:(level + 1) * per_corr])], dim=1)


def check_coords(op: str, coords, disp) -> None:
    batch, _, height, width = disp.shape
    if coords.numel() != batch * height * width:
        raise ValueError(f"{op}: coords of shape {tuple(coords.shape)} must hold one x-coordinate per pixel of "
                         f"disp {tuple(disp.shape)}")


def official_corr(fmap1: torch.Tensor, fmap2: torch.Tensor) -> torch.Tensor:
    """The official encodings' static ``corr``: ``[B, H, W1, 1, W2]``, ``sum_c fmap1[b, c, h, w1] * fmap2[b, c, h,
    w2]`` in the features' dtype (and autocast's). The drop-ins carry it because an official class left in
    place calls it by its module's global name, which :func:`igev_ext.compat.patch` rebinds to the drop-in."""
    check_feature_pair("Combined_Geo_Encoding_Volume.corr", fmap1, fmap2, right_width_free=True)
    return torch.matmul(fmap1.permute(0, 2, 3, 1), fmap2.permute(0, 2, 1, 3)).unsqueeze(3)


@drop_in("igev++", patch_order=30)
class Combined_Geo_Encoding_Volume:  # noqa: N801  (the official name)
    """IGEV++'s ``core/geometry.py: Combined_Geo_Encoding_Volume``, backed by the lookup ops.

    Same constructor and call, same outputs (``geo_feat0, geo_feat1, geo_feat2, init_corr``, float32 for
    every input dtype as the official's ``.float()``), without the permuted fp32 copies of the volumes,
    the stored pyramid or the host-syncing assert.
    ``coords`` must be the pixel x-coordinates (``arange(W)``, as IGEV++ passes them); the lookup
    uses each pixel's own column, so its values are not read.
    """

    corr = staticmethod(official_corr)

    def __init__(self, geo_volume0, geo_volume1, geo_volume2, init_fmap1, init_fmap2, radius=4, num_levels=2):
        self._encoding = CombinedGeoEncoding((geo_volume0, geo_volume1, geo_volume2), init_fmap1, init_fmap2,
                                             radius=radius, num_levels=num_levels)

    def __call__(self, disp, coords):
        check_coords("Combined_Geo_Encoding_Volume", coords, disp)
        return tuple(feature.float() for feature in self._encoding(disp))


@drop_in("igev++", patch_order=40)
class Geo_Encoding_Volume:  # noqa: N801  (the official name)
    """RT-IGEV's ``core_rt/geometry.py: Geo_Encoding_Volume``, backed by the lookup op (float32 outputs for
    every input dtype, as the official's ``.float()``)."""

    def __init__(self, geo_volume, num_levels=2, radius=4):
        self._encoding = GeoEncoding(geo_volume, num_levels=num_levels, radius=radius)

    def __call__(self, disp):
        return self._encoding(disp).float()


@drop_in("igev-stereo", name="Combined_Geo_Encoding_Volume", patch_order=30)
class Stereo_Combined_Geo_Encoding_Volume:  # noqa: N801  (IGEV-Stereo's official name, given by drop_in)
    """IGEV-Stereo's ``core/geometry.py: Combined_Geo_Encoding_Volume``: one volume plus the correlation.

    Called as ``(disp, coords)``, it returns ``[B, num_levels * (C*(2r+1) + (2r+1)), H, W]`` float32 for every
    input dtype as the official's ``.float()`` (162
    channels for the model's 8-channel volume), ordered per level ``[volume, correlation]``.
    ``coords`` must be the pixel x-coordinates (``arange(W)``, as IGEV-Stereo passes them).
    """

    corr = staticmethod(official_corr)

    def __init__(self, init_fmap1, init_fmap2, geo_volume, num_levels=2, radius=4):
        self._encoding = StereoGeoEncoding(geo_volume, init_fmap1, init_fmap2, radius=radius, num_levels=num_levels)

    def __call__(self, disp, coords):
        check_coords("Combined_Geo_Encoding_Volume", coords, disp)
        return self._encoding(disp).float()
