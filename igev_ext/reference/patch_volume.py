"""Pure-torch adaptive patch-matching volumes with the official semantics (docs/ops.md §2)."""

from typing import Sequence, Tuple

import torch
import torch.nn.functional as F

from .._checks import check_multi_range_args, check_patch_volume_args
from .gwc_volume import gwc_volume


def _patch(volume: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``nn.Conv3d(G, O, (k, 1, 1), stride=(k, 1, 1), bias=False)`` with ``weight`` on ``volume``."""
    out_channels, groups, k = weight.shape[:3]
    weight = weight.reshape(out_channels, groups, k, 1, 1).to(volume.dtype)  # as autocast would cast it
    return F.conv3d(volume, weight, stride=(k, 1, 1))


def patch_volume(left: torch.Tensor, right: torch.Tensor, weight: torch.Tensor, max_disp: int,
                 num_groups: int) -> torch.Tensor:
    """``conv3d(gwc_volume(left, right, max_disp, G), weight, stride=(k, 1, 1))``, building the volume."""
    max_disp, num_groups = check_patch_volume_args(left, right, weight, max_disp, num_groups)
    return _patch(gwc_volume(left, right, max_disp, num_groups), weight)


def multi_range_volumes(left: torch.Tensor, right: torch.Tensor, weights: Sequence[torch.Tensor],
                        ranges: Sequence[int] = (48, 96, 192), num_groups: int = 8) -> Tuple[torch.Tensor, ...]:
    """IGEV++'s ``V[:, :, :48]``, ``patch0(V[:, :, :96])``, ``patch1(V)`` from one ``max(ranges)``-bin volume."""
    weights, ranges, num_groups = check_multi_range_args(left, right, weights, ranges, num_groups)
    volume = gwc_volume(left, right, ranges[-1], num_groups)
    outputs = [volume[:, :, : ranges[0]]]
    for value, weight in zip(ranges[1:], weights):
        outputs.append(_patch(volume[:, :, :value], weight))
    return tuple(outputs)
