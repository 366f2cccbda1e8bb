"""Pure-torch context (convex) upsampling with the official semantics (docs/ops.md §5)."""

import torch
import torch.nn.functional as F

from .._checks import check_context_upsample_args


def context_upsample(disp_low: torch.Tensor, up_weights: torch.Tensor) -> torch.Tensor:
    """The official ``context_upsample``: the 3x3 unfold of ``disp_low``, nearest-upsampled, weighted and summed.

    The nearest upsampling is written as integer indexing ``y // f``, which equals the official
    ``F.interpolate(mode='nearest')`` for its factor 4 and stays exact for any whole factor.

    Args:
        disp_low: ``[B, 1, h, w]``.
        up_weights: ``[B, 9, f*h, f*w]``.

    Returns:
        ``[B, 1, f*h, f*w]`` in the inputs' dtype.
    """
    factor = check_context_upsample_args(disp_low, up_weights)
    batch, _, height, width = disp_low.shape
    unfolded = F.unfold(disp_low, 3, 1, 1).reshape(batch, 9, height, width)
    rows = torch.arange(up_weights.shape[2], device=disp_low.device) // factor
    columns = torch.arange(up_weights.shape[3], device=disp_low.device) // factor
    upsampled = unfolded[:, :, rows][:, :, :, columns]
    return (upsampled * up_weights).sum(dim=1, keepdim=True)
