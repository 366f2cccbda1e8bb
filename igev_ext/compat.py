"""Drop-in replacements with the official IGEV/IGEV++ names and signatures, backed by the ops.

Swap them into existing IGEV code, e.g. ``from igev_ext.compat import build_gwc_volume``.
"""

import torch

from .ops import gwc_volume, multi_range_volumes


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


__all__ = ["build_gwc_volume", "build_multi_range_volumes"]
