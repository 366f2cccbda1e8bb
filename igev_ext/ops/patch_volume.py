from typing import Sequence, Tuple

import torch

from .. import _backend
from .._checks import check_multi_range_args, check_patch_volume_args


def patch_volume(left: torch.Tensor, right: torch.Tensor, weight: torch.Tensor, max_disp: int,
                 num_groups: int) -> torch.Tensor:
    """One adaptive patch-matching volume (docs/ops.md §2), without building the correlation volume.

    ``out[b, o, j, h, w] = sum_{c < G} sum_{t < k} weight[o, c, t] * V[b, c, k*j + t, h, w]`` with
    ``V = gwc_volume(left, right, max_disp, num_groups)`` and ``k = weight.shape[2]``: what
    ``nn.Conv3d(G, O, (k, 1, 1), stride=(k, 1, 1), bias=False)`` computes on ``V``. The kernels
    recompute ``V`` from the features in the forward and the backward, so no tensor of
    ``max_disp`` bins is ever allocated.

    Args:
        left (Tensor[B, C, H, W]): Left features.
        right (Tensor[B, C, H, W]): Right features, same shape, dtype and device.
        weight (Tensor[O, G, k] or Tensor[O, G, k, 1, 1]): Patch weights (``patch0.weight`` of
            IGEV++ is ``[8, 8, 2, 1, 1]``), any float dtype; sums run in fp32 (fp64 for fp64
            features).
        max_disp (int): Bins of the implicit volume ``V``; a multiple of ``k``.
        num_groups (int): Channel groups ``G``; ``C`` must be a multiple of ``G``.

    Returns:
        Tensor[B, O, max_disp // k, H, W]: In the features' dtype, contiguous.
    """
    max_disp, num_groups = check_patch_volume_args(left, right, weight, max_disp, num_groups)
    return _backend.implementation("patch_volume", left.device).patch_volume(left, right, weight, max_disp, num_groups)


def multi_range_volumes(left: torch.Tensor, right: torch.Tensor, weights: Sequence[torch.Tensor],
                        ranges: Sequence[int] = (48, 96, 192), num_groups: int = 8) -> Tuple[torch.Tensor, ...]:
    """IGEV++'s multi-range volumes: ``V[:, :, :48]``, ``patch0(V[:, :, :96])``, ``patch1(V)``.

    The rule: the smallest range ``ranges[0]`` is the number of bins ``J`` of every output; each
    range ``r`` has patch size ``k = r / J``, which must be a whole number. The first range
    (``k = 1``) is the plain slice ``V[:, :, :J]`` and takes no weight; every later range takes one
    weight ``[O, G, k]`` (or ``[O, G, k, 1, 1]``), in order, and gives
    ``conv3d(V[:, :, :r], weight, stride=(k, 1, 1))``. ``V`` (``max(ranges)`` bins) is never built:
    see :func:`patch_volume`. One dispatcher op computes every output: on the CPU each correlation
    line of ``V`` once for all ranges, forward and backward; on CUDA the backward forms the gradient
    of ``V`` from every output's gradient at once and gathers each feature gradient in one pass.

    Args:
        left (Tensor[B, C, H, W]): Left features.
        right (Tensor[B, C, H, W]): Right features.
        weights (sequence of Tensor[O, G, k]): One weight per range after the first
            (IGEV++: ``(patch0.weight, patch1.weight)``).
        ranges (sequence of int): Strictly increasing disparity ranges, each a whole multiple of
            the first. Default ``(48, 96, 192)``.
        num_groups (int): Channel groups ``G``. Default 8.

    Returns:
        tuple of Tensor[B, O, J, H, W]: One volume per range (``O = G`` for the slice).
    """
    weights, ranges, num_groups = check_multi_range_args(left, right, weights, ranges, num_groups)
    return tuple(_backend.implementation("multi_range_volumes", left.device).multi_range_volumes(
        left, right, list(weights), list(ranges), num_groups))
