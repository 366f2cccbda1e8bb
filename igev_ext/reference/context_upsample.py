"""Pure-torch context (convex) upsampling with the official semantics (docs/ops.md §5)."""

import torch
import torch.nn.functional as F

from ..ops.context_upsample import check_args

__all__ = ["context_upsample"]


def context_upsample(disp_low: torch.Tensor, up_weights: torch.Tensor) -> torch.Tensor:
    """The official ``context_upsample``: the 3x3 unfold of ``disp_low``, nearest-upsampled, weighted and summed.

    For a power-of-two factor (the networks' 4) the nearest upsampling is the official
    ``F.interpolate(mode='nearest')``, exact there (its scale ``1/f`` is), so the backward also sums each
    fine block's gradients in the official order, bit for bit; other whole factors index ``y // f``,
    which stays exact where ``1/f`` is not.

    Args:
        disp_low: ``[B, 1, h, w]``.
        up_weights: ``[B, 9, f*h, f*w]``.

    Returns:
        ``[B, 1, f*h, f*w]`` in the inputs' dtype.
    """
    factor = check_args(disp_low, up_weights)
    batch, _, height, width = disp_low.shape
    if height == 0 or width == 0:  # F.unfold takes no empty side; the product keeps both inputs in the graph
        return (up_weights * disp_low.sum()).sum(dim=1, keepdim=True)
    unfolded = F.unfold(disp_low, 3, 1, 1).reshape(batch, 9, height, width)
    if factor & (factor - 1) == 0:
        upsampled = F.interpolate(unfolded, (factor * height, factor * width), mode="nearest")
    else:
        rows = torch.arange(up_weights.shape[2], device=disp_low.device) // factor
        columns = torch.arange(up_weights.shape[3], device=disp_low.device) // factor
        upsampled = unfolded[:, :, rows][:, :, :, columns]
    return (upsampled * up_weights).sum(dim=1, keepdim=True)
