import torch

from .. import _backend
from .._checks import check_context_upsample_args


def context_upsample(disp_low: torch.Tensor, up_weights: torch.Tensor) -> torch.Tensor:
    """Context (convex) upsampling by a whole factor ``f`` (4 in the models), docs/ops.md §5.

    ``out[b, 0, y, x] = sum_k up_weights[b, k, y, x] * disp_low[b, 0, y//f + k//3 - 1, x//f + k%3 - 1]``,
    zero outside ``disp_low``. Equals the official ``context_upsample`` (which the models call with
    ``4 * disp`` and softmax weights); the backward saves only the two inputs, where the official
    saves a ``[B, 9, f*h, f*w]`` tensor, and is deterministic (gathers).

    Args:
        disp_low (Tensor[B, 1, h, w]): Coarse disparity.
        up_weights (Tensor[B, 9, f*h, f*w]): Per-pixel weights of the 3x3 coarse neighbourhood, in
            ``disp_low``'s dtype (:func:`igev_ext.compat.context_upsample` promotes mixed dtypes, as the
            official does).

    Returns:
        Tensor[B, 1, f*h, f*w]: In the inputs' dtype (fp32 accumulation).

    Raises:
        ValueError, TypeError: On a wrong rank or channel count, sizes that are not a whole multiple,
            different devices, different dtypes or a non-float dtype.
    """
    check_context_upsample_args(disp_low, up_weights)
    return _backend.implementation("context_upsample", disp_low.device).context_upsample(disp_low, up_weights)
