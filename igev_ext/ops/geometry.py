from typing import List, Optional, Sequence

import torch

from .. import _backend, reference
from .accumulated_lookup import AccumulatedLookup, source_tensors
from .._checks import (check_corr_args, check_feature_corr_args, check_geometry_args, check_geometry_lookup_args,
                       check_int, check_radius, check_sequence)


def _disp(disp: torch.Tensor, disp_grad: bool) -> torch.Tensor:
    return disp if disp_grad else disp.detach()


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
    volumes, scales, levels, radius = check_geometry_args(volumes, disp, scales, levels, radius)
    impl = _backend.implementation("geo_volume_lookup", disp.device)
    return impl.geo_volume_lookup(list(volumes), _disp(disp, disp_grad), list(scales), list(levels), radius)


def corr_lookup(corr: torch.Tensor, disp: torch.Tensor, levels: int = 2, radius: int = 4,
                disp_grad: bool = False) -> torch.Tensor:
    """Samples the stored all-pairs correlation and its pyramid around the match of each pixel.

    Level ``l`` pools ``corr[b, h, w, :]`` by 2, ``l`` times; pixel ``(b, h, w)`` reads it at
    ``w / 2**l - disp / 2**l + t`` (IGEV++'s ``init_corr``, IGEV-Stereo's correlation features).

    Args:
        corr (Tensor[B, H, W, W2]): From :func:`all_pairs_correlation` (fp32).
        disp (Tensor[B, 1, H, W]): Current disparity (detached).
        levels (int): Pyramid levels (default 2).
        radius (int): Taps ``-radius..radius`` (default 4).
        disp_grad (bool): Also differentiate with respect to ``disp`` (off by default).

    Returns:
        Tensor[B, levels * (2r+1), H, W]: fp32; channel ``l*(2r+1) + t + r``.
    """
    levels, radius = check_corr_args(corr, disp, levels, radius)
    impl = _backend.implementation("corr_lookup", disp.device)
    return impl.corr_lookup(corr, _disp(disp, disp_grad), levels, radius)


def feature_corr_lookup(left: torch.Tensor, right: torch.Tensor, disp: torch.Tensor, levels: int = 2,
                        radius: int = 4, disp_grad: bool = False) -> torch.Tensor:
    """:func:`corr_lookup` with the correlation computed on the fly from the features.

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
    levels, radius = check_feature_corr_args(left, right, disp, levels, radius)
    impl = _backend.implementation("feature_corr_lookup", disp.device)
    return impl.feature_corr_lookup(left, right, _disp(disp, disp_grad), levels, radius)


def geometry_lookup(volumes: Sequence[torch.Tensor], disp: torch.Tensor, scales: Sequence[float],
                    levels: Sequence[int], radius: int = 4, corr: Optional[torch.Tensor] = None,
                    left: Optional[torch.Tensor] = None, right: Optional[torch.Tensor] = None, corr_levels: int = 2,
                    disp_grad: bool = False) -> List[torch.Tensor]:
    """Everything one GRU iteration looks up, in one op call: the volumes, then the correlation.

    Returns :func:`geo_volume_lookup` of ``volumes`` followed, when a correlation source is given,
    by :func:`corr_lookup` of the stored ``corr`` or :func:`feature_corr_lookup` of ``left`` and
    ``right`` (on the fly), all with the same ``disp`` and ``radius``. The op composes those
    kernels (a device without them runs the reference).

    Args:
        volumes (sequence of Tensor[B, C_v, D_v, H, W]): Geometry volumes (may be empty).
        disp (Tensor[B, 1, H, W]): Current disparity.
        scales, levels: Per volume, as in :func:`geo_volume_lookup`.
        radius (int): Taps per side (default 4).
        corr (Tensor[B, H, W, W2], optional): Stored all-pairs correlation.
        left, right (Tensor[B, C, H, W], optional): Features for the on-the-fly correlation.
        corr_levels (int): Correlation pyramid levels (default 2).
        disp_grad (bool): Also differentiate with respect to ``disp`` (off by default).

    Returns:
        list of Tensor: one per volume, then one for the correlation if a source was given.
    """
    volumes, _, scales, levels, radius, corr, left, right, corr_levels = check_geometry_lookup_args(
        volumes, disp, scales, levels, radius, corr, left, right, corr_levels)
    impl = _implementation(volumes, disp, corr, left)
    return impl.geometry_lookup(list(volumes), _disp(disp, disp_grad), list(scales), list(levels), radius, corr, left,
                                right, corr_levels)


def _implementation(volumes, disp, corr, left):
    """The namespace that runs :func:`geometry_lookup` (native where every component op has a kernel)."""
    needed = (["geo_volume_lookup"] if volumes else []) + (
        ["corr_lookup"] if corr is not None else ["feature_corr_lookup"] if left is not None else [])
    native = all(_backend.implementation(op, disp.device) is torch.ops.igev_ext for op in needed)
    return torch.ops.igev_ext if native else reference


class _SourceLookup:
    """:func:`geometry_lookup` over fixed sources, called once per GRU iteration.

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
             self.corr_levels) = check_geometry_lookup_args(self.volumes, disp, self.scales, self.levels, self.radius,
                                                            self.corr, self.left, self.right, self.corr_levels)
            self.volumes, self.scales, self.levels = list(self.volumes), list(self.scales), list(self.levels)
            self._impl = _implementation(self.volumes, disp, self.corr, self.left)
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


def all_pairs_correlation(left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
    """``corr[b, h, w1, w2] = sum_c left[b, c, h, w1] * right[b, c, h, w2]``, fp32 batched matmul.

    Args:
        left (Tensor[B, C, H, W]): Left features.
        right (Tensor[B, C, H, W2]): Right features.

    Returns:
        Tensor[B, H, W, W2]: fp32 (fp64 for fp64 features), contiguous.
    """
    dtype = torch.float64 if left.dtype == torch.float64 else torch.float32
    with torch.autocast(left.device.type, enabled=False):  # fp32 even under AMP (docs/ops.md §4)
        return torch.matmul(left.to(dtype).permute(0, 2, 3, 1), right.to(dtype).permute(0, 2, 1, 3))


class CombinedGeoEncoding:
    """IGEV++'s geometry encoding: three volumes, two small-volume levels and the correlation.

    Built once per forward (the all-pairs correlation is computed here, in fp32); called once per
    GRU iteration with the current disparity, it returns ``geo_feat0 [B, 144, H, W]``,
    ``geo_feat1 [B, 72, H, W]``, ``geo_feat2 [B, 72, H, W]`` and ``init_corr [B, 18, H, W]`` (for
    8-channel volumes, radius 4), all fp32, with the official positions and channel order.

    Args:
        volumes (three Tensor[B, C, D, H, W]): Small, medium, large geometry volumes (intervals
            1, 2, 4), any float dtype, read in place.
        left, right (Tensor[B, C, H, W]): Matching features for the all-pairs correlation.
        radius (int): Taps per side (default 4).
        num_levels (int): Levels of the small volume and of the correlation (default 2).
        corr_mode (str): ``"stored"`` builds the ``[B, H, W, W]`` correlation once (fp32 matmul);
            ``"features"`` computes the sampled bins from the features every call and stores nothing
            O(H * W^2) (for large images, e.g. Middlebury full resolution).
    """

    def __init__(self, volumes: Sequence[torch.Tensor], left: torch.Tensor, right: torch.Tensor, radius: int = 4,
                 num_levels: int = 2, corr_mode: str = "stored"):
        volumes = check_sequence("CombinedGeoEncoding", "volumes", volumes)
        if len(volumes) != 3:
            raise ValueError(f"CombinedGeoEncoding: expected the small, medium and large volumes, got {len(volumes)}")
        self.volumes = volumes
        self.radius, self.num_levels = _check_encoding_ints("CombinedGeoEncoding", radius, num_levels)
        self.corr, self.features = _correlation_source(left, right, corr_mode, "CombinedGeoEncoding")
        self._lookup = _SourceLookup(self.volumes, (1.0, 0.5, 0.25), (num_levels, 1, 1), radius, self.corr,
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
    if corr_mode == "stored":
        return all_pairs_correlation(left, right), None
    if corr_mode == "features":
        return None, (left, right)
    raise ValueError(f"{owner}: corr_mode must be 'stored' or 'features', got {corr_mode!r}")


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
