"""Pure-torch adaptive patch-matching volumes with the official semantics (docs/ops.md §2)."""

from typing import Sequence, Tuple

import torch

from ..ops import multi_range_volumes as multi_range
from ..ops import patch_volume as patch
from .gwc_volume import gwc_volume

__all__ = ["multi_range_volumes", "patch_volume"]


def patch_volume(left: torch.Tensor, right: torch.Tensor, weight: torch.Tensor, max_disp: int,
                 num_groups: int) -> torch.Tensor:
    """``conv3d(gwc_volume(left, right, max_disp, G), weight, stride=(k, 1, 1))``, building the volume."""
    max_disp, num_groups = patch.check_args(left, right, weight, max_disp, num_groups)
    return patch.patch(gwc_volume(left, right, max_disp, num_groups), weight)


def multi_range_volumes(left: torch.Tensor, right: torch.Tensor, weights: Sequence[torch.Tensor],
                        ranges: Sequence[int] = multi_range.RANGES, num_groups: int = 8) -> Tuple[torch.Tensor, ...]:
    """IGEV++'s ``V[:, :, :48]``, ``patch0(V[:, :, :96])``, ``patch1(V)`` from one ``max(ranges)``-bin volume."""
    weights, ranges, num_groups = multi_range.check_args(left, right, weights, ranges, num_groups)
    return multi_range.from_volume(gwc_volume(left, right, ranges[-1], num_groups), weights, ranges)
