"""Drop-in replacements with the official IGEV/IGEV++ names and signatures, backed by the ops.

Swap them into existing IGEV code, e.g. ``from igev_ext.compat import build_gwc_volume``.
"""

import torch

from .ops import gwc_volume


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


__all__ = ["build_gwc_volume"]
