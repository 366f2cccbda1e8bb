"""Pure-torch group-wise correlation volume with the official semantics (docs/ops.md §1)."""

import torch

from ..ops.gwc_volume import check_args

__all__ = ["gwc_volume"]


def _groupwise_correlation(left: torch.Tensor, right: torch.Tensor, num_groups: int) -> torch.Tensor:
    batch, channels, height, width = left.shape
    # reshape, not the official view: the product of channels_last slices is not viewable.
    return (left * right).reshape(batch, num_groups, channels // num_groups, height, width).mean(dim=2)


def gwc_volume(left: torch.Tensor, right: torch.Tensor, max_disp: int, num_groups: int) -> torch.Tensor:
    """The official ``build_gwc_volume`` loop: one slice per disparity, products in the input dtype.

    Args:
        left: Left features ``[B, C, H, W]``.
        right: Right features ``[B, C, H, W]``.
        max_disp: Number of disparity bins ``D``.
        num_groups: Number of channel groups ``G``; ``C % G == 0``.

    Returns:
        ``[B, G, D, H, W]`` in the input dtype; slice ``d`` is zero for ``w < d``.
    """
    max_disp, num_groups = check_args(left, right, max_disp, num_groups)
    batch, _, height, width = left.shape
    volume = left.new_zeros((batch, num_groups, max_disp, height, width))
    volume[:, :, 0] = _groupwise_correlation(left, right, num_groups)
    for d in range(1, min(max_disp, width)):
        volume[:, :, d, :, d:] = _groupwise_correlation(left[..., d:], right[..., :-d], num_groups)
    return volume
