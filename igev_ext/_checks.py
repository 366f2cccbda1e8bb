"""Input checks shared by the op wrappers and the references.

They raise before any kernel runs, with the argument names and shapes in the
message, so the native and the reference paths reject bad input alike.
"""

import torch


def check_feature_pair(op: str, left: torch.Tensor, right: torch.Tensor) -> None:
    """Checks ``left``/``right`` are floating-point ``[B, C, H, W]`` tensors that match."""
    for name, tensor in (("left", left), ("right", right)):
        if not isinstance(tensor, torch.Tensor):
            raise TypeError(f"{op}: {name} must be a torch.Tensor, got {type(tensor).__name__}")
        if tensor.dim() != 4:
            raise ValueError(f"{op}: {name} must be [B, C, H, W], got shape {tuple(tensor.shape)}")
        if not tensor.is_floating_point():
            raise TypeError(f"{op}: {name} must be a floating-point tensor, got dtype {tensor.dtype}")
    if left.shape != right.shape:
        raise ValueError(f"{op}: left and right must have the same shape, got {tuple(left.shape)} "
                         f"and {tuple(right.shape)}")
    if left.dtype != right.dtype:
        raise TypeError(f"{op}: left and right must have the same dtype, got {left.dtype} and {right.dtype}")
    if left.device != right.device:
        raise ValueError(f"{op}: left and right must be on the same device, got {left.device} and "
                         f"{right.device}")


def check_positive_int(op: str, name: str, value) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{op}: {name} must be a positive int, got {value!r}")


def check_groups(op: str, channels: int, num_groups: int, shape) -> None:
    check_positive_int(op, "num_groups", num_groups)
    if channels < 1 or channels % num_groups != 0:
        raise ValueError(f"{op}: channels C = {channels} must be a positive multiple of num_groups = "
                         f"{num_groups} (left shape {tuple(shape)})")


def check_gwc_volume_args(left: torch.Tensor, right: torch.Tensor, max_disp: int, num_groups: int) -> None:
    check_feature_pair("gwc_volume", left, right)
    check_positive_int("gwc_volume", "max_disp", max_disp)
    check_groups("gwc_volume", left.shape[1], num_groups, left.shape)
