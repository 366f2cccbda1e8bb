"""IGEV-Stereo's drop-ins (``gangweix/IGEV: IGEV-Stereo/core``), backed by the ops."""

import torch

from ..ops.context_upsample import context_upsample as _context_upsample
from ..ops.encodings import StereoGeoEncoding
from . import build_gwc_volume, check_coords


def context_upsample(disp_low: torch.Tensor, up_weights: torch.Tensor) -> torch.Tensor:
    """IGEV-Stereo's ``core/submodule.py: context_upsample``, computed by :func:`igev_ext.context_upsample`.

    Unlike IGEV++'s it returns no channel axis (the official sums over the neighbourhood without
    ``keepdim``; its callers ``unsqueeze(1)``).

    Args:
        disp_low (Tensor[B, 1, h, w]): Coarse disparity (the model passes ``4 * disp``).
        up_weights (Tensor[B, 9, 4*h, 4*w]): Softmax weights of the 3x3 neighbourhood.

    Returns:
        Tensor[B, 4*h, 4*w]: The upsampled disparity.
    """
    return _context_upsample(disp_low, up_weights).squeeze(1)


class Combined_Geo_Encoding_Volume:  # noqa: N801  (the official name)
    """IGEV-Stereo's ``core/geometry.py: Combined_Geo_Encoding_Volume``: one volume plus the correlation.

    Called as ``(disp, coords)``, it returns ``[B, num_levels * (C*(2r+1) + (2r+1)), H, W]`` float32 for every
    input dtype as the official's ``.float()`` (162
    channels for the model's 8-channel volume), ordered per level ``[volume, correlation]``.
    ``coords`` must be the pixel x-coordinates (``arange(W)``, as IGEV-Stereo passes them).
    """

    def __init__(self, init_fmap1, init_fmap2, geo_volume, num_levels=2, radius=4):
        self._encoding = StereoGeoEncoding(geo_volume, init_fmap1, init_fmap2, radius=radius, num_levels=num_levels)

    def __call__(self, disp, coords):
        check_coords("Combined_Geo_Encoding_Volume", coords, disp)
        return self._encoding(disp).float()


__all__ = ["Combined_Geo_Encoding_Volume", "build_gwc_volume", "context_upsample"]
