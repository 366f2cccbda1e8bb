import torch

from .. import _backend
from .._checks import check_gwc_volume_args


def gwc_volume(left: torch.Tensor, right: torch.Tensor, max_disp: int, num_groups: int) -> torch.Tensor:
    """Group-wise correlation volume (GwcNet style), docs/ops.md §1.

    ``V[b, g, d, h, w] = mean_{c in group g} left[b, c, h, w] * right[b, c, h, w - d]`` for
    ``w >= d``, exactly 0 otherwise. Equals the official ``build_gwc_volume``; the kernels
    accumulate in fp32 for fp16/bf16 inputs, and the backward is deterministic.

    Args:
        left (Tensor[B, C, H, W]): Left features, any float dtype, any memory layout.
        right (Tensor[B, C, H, W]): Right features, same shape, dtype and device.
        max_disp (int): Number of disparity bins ``D >= 1``; ``D > W`` is allowed.
        num_groups (int): Number of channel groups ``G``; ``C`` must be a multiple of ``G``.

    Returns:
        Tensor[B, G, D, H, W]: The volume, contiguous, in the input dtype.

    Raises:
        ValueError, TypeError: On a wrong rank, mismatched shapes/dtypes/devices, a
            non-float dtype, ``C % num_groups != 0`` or a non-positive ``max_disp``/``num_groups``.
    """
    max_disp, num_groups = check_gwc_volume_args(left, right, max_disp, num_groups)
    return _backend.implementation("gwc_volume", left.device).gwc_volume(left, right, max_disp, num_groups)
