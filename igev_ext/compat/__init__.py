"""Drop-in replacements with the official IGEV++ / RT-IGEV names and signatures, backed by the ops.

Swap them into existing code, e.g. ``from igev_ext.compat import build_gwc_volume``, or all at once
into a module of the official code with :func:`patch` (:mod:`igev_ext.compat.patching`). IGEV-Stereo's
``Combined_Geo_Encoding_Volume`` (same name, another signature) and ``context_upsample`` (no channel
axis) are in :mod:`igev_ext.compat.igev_stereo`.
"""

import torch

from ..ops.context_upsample import context_upsample as _context_upsample
from ..ops.encodings import CombinedGeoEncoding, GeoEncoding
from ..ops.gwc_volume import gwc_volume
from ..ops.multi_range_volumes import multi_range_volumes
from .patching import Patch, patch


def build_gwc_volume(refimg_fea: torch.Tensor, targetimg_fea: torch.Tensor, maxdisp: int,
                     num_groups: int) -> torch.Tensor:
    """``core/submodule.py: build_gwc_volume`` of IGEV/IGEV++, computed by :func:`igev_ext.gwc_volume`.

    Args:
        refimg_fea (Tensor[B, C, H, W]): Left (reference) features.
        targetimg_fea (Tensor[B, C, H, W]): Right (target) features.
        maxdisp (int): Number of disparity bins.
        num_groups (int): Number of channel groups.

    Returns:
        Tensor[B, num_groups, maxdisp, H, W]: The group-wise correlation volume.
    """
    return gwc_volume(refimg_fea, targetimg_fea, maxdisp, num_groups)


def context_upsample(disp_low: torch.Tensor, up_weights: torch.Tensor) -> torch.Tensor:
    """``core/submodule.py: context_upsample`` of IGEV++ / RT-IGEV, computed by :func:`igev_ext.context_upsample`.

    Args:
        disp_low (Tensor[B, 1, h, w]): Coarse disparity (the models pass ``4 * disp``).
        up_weights (Tensor[B, 9, 4*h, 4*w]): Softmax weights of the 3x3 neighbourhood.

    Returns:
        Tensor[B, 1, 4*h, 4*w]: The upsampled disparity, in the inputs' promoted dtype as the official's
        products give it (:func:`igev_ext.context_upsample` itself takes one dtype).
    """
    if all(isinstance(t, torch.Tensor) and t.is_floating_point() for t in (disp_low, up_weights)):
        dtype = torch.promote_types(disp_low.dtype, up_weights.dtype)
        disp_low, up_weights = disp_low.to(dtype), up_weights.to(dtype)
    return _context_upsample(disp_low, up_weights)


def build_multi_range_volumes(match_left: torch.Tensor, match_right: torch.Tensor, patch0, patch1,
                              s_disp_range: int = 48, m_disp_range: int = 96, l_disp_range: int = 192):
    """IGEV++'s ``disp_volume0, disp_volume1, disp_volume2`` (``core/igev_stereo.py``), fused.

    Equals ``V = build_gwc_volume(match_left, match_right, l_disp_range, 8)`` followed by
    ``V[:, :, :s_disp_range]``, ``patch0(V[:, :, :m_disp_range])`` and ``patch1(V)``, without
    building ``V``; see :func:`igev_ext.multi_range_volumes`.

    Args:
        match_left (Tensor[B, C, H, W]): Left matching features (C a multiple of 8).
        match_right (Tensor[B, C, H, W]): Right matching features.
        patch0 (nn.Conv3d or Tensor): The model's ``patch0`` (weight ``[8, 8, 2, 1, 1]``) or its weight.
        patch1 (nn.Conv3d or Tensor): The model's ``patch1`` (weight ``[8, 8, 4, 1, 1]``) or its weight.
        s_disp_range, m_disp_range, l_disp_range (int): The model's three ranges.

    Returns:
        tuple of three Tensor[B, 8, s_disp_range, H, W].
    """
    weights = tuple(_patch_weight(p, name) for p, name in ((patch0, "patch0"), (patch1, "patch1")))
    return multi_range_volumes(match_left, match_right, weights, (s_disp_range, m_disp_range, l_disp_range),
                               num_groups=weights[0].shape[1])


def check_coords(op: str, coords, disp) -> None:
    batch, _, height, width = disp.shape
    if coords.numel() != batch * height * width:
        raise ValueError(f"{op}: coords of shape {tuple(coords.shape)} must hold one x-coordinate per pixel of "
                         f"disp {tuple(disp.shape)}")


def _patch_weight(patch, name: str) -> torch.Tensor:
    if isinstance(patch, torch.Tensor):
        return patch
    if isinstance(patch, torch.nn.Conv3d):
        if patch.bias is not None:
            raise ValueError(f"build_multi_range_volumes: {name} must have no bias (IGEV++'s has bias=False)")
        if tuple(patch.stride) != tuple(patch.kernel_size) or patch.groups != 1:
            raise ValueError(f"build_multi_range_volumes: {name} must have stride == kernel_size and groups 1, got "
                             f"kernel {tuple(patch.kernel_size)}, stride {tuple(patch.stride)}, groups {patch.groups}")
        return patch.weight
    raise TypeError(f"build_multi_range_volumes: {name} must be an nn.Conv3d or a weight tensor, "
                    f"got {type(patch).__name__}")


class Combined_Geo_Encoding_Volume:  # noqa: N801  (the official name)
    """IGEV++'s ``core/geometry.py: Combined_Geo_Encoding_Volume``, backed by the lookup ops.

    Same constructor and call, same outputs (``geo_feat0, geo_feat1, geo_feat2, init_corr``, float32 for
    every input dtype as the official's ``.float()``), without the permuted fp32 copies of the volumes,
    the stored pyramid or the host-syncing assert.
    ``coords`` must be the pixel x-coordinates (``arange(W)``, as IGEV++ passes them); the lookup
    uses each pixel's own column, so its values are not read.
    """

    def __init__(self, geo_volume0, geo_volume1, geo_volume2, init_fmap1, init_fmap2, radius=4, num_levels=2):
        self._encoding = CombinedGeoEncoding((geo_volume0, geo_volume1, geo_volume2), init_fmap1, init_fmap2,
                                             radius=radius, num_levels=num_levels)

    def __call__(self, disp, coords):
        check_coords("Combined_Geo_Encoding_Volume", coords, disp)
        return tuple(feature.float() for feature in self._encoding(disp))


class Geo_Encoding_Volume:  # noqa: N801  (the official name)
    """RT-IGEV's ``core_rt/geometry.py: Geo_Encoding_Volume``, backed by the lookup op (float32 outputs for
    every input dtype, as the official's ``.float()``)."""

    def __init__(self, geo_volume, num_levels=2, radius=4):
        self._encoding = GeoEncoding(geo_volume, num_levels=num_levels, radius=radius)

    def __call__(self, disp):
        return self._encoding(disp).float()


__all__ = ["Combined_Geo_Encoding_Volume", "Geo_Encoding_Volume", "Patch", "build_gwc_volume",
           "build_multi_range_volumes", "context_upsample", "patch"]
