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


def check_patch_weight(op: str, weight: torch.Tensor, features: torch.Tensor, num_groups: int,
                       patch_size=None) -> None:
    """Checks a patch weight is ``[O, G, k]`` or ``[O, G, k, 1, 1]`` (``k == patch_size`` when given)."""
    if not isinstance(weight, torch.Tensor):
        raise TypeError(f"{op}: weight must be a torch.Tensor, got {type(weight).__name__}")
    shape = tuple(weight.shape)
    if not (weight.dim() == 3 or (weight.dim() == 5 and shape[3:] == (1, 1))):
        raise ValueError(f"{op}: weight must be [O, G, k] or [O, G, k, 1, 1], got shape {shape}")
    if not weight.is_floating_point():
        raise TypeError(f"{op}: weight must be a floating-point tensor, got dtype {weight.dtype}")
    if weight.device != features.device:
        raise ValueError(f"{op}: weight must be on the features' device {features.device}, got {weight.device}")
    if shape[0] < 1 or shape[1] != num_groups or shape[2] < 1:
        raise ValueError(f"{op}: weight must be [O, num_groups = {num_groups}, k], got shape {shape}")
    if patch_size is not None and shape[2] != patch_size:
        raise ValueError(f"{op}: weight of shape {shape} has patch size {shape[2]}, its range needs {patch_size}")


def check_patch_volume_args(left, right, weight, max_disp: int, num_groups: int) -> None:
    check_gwc_volume_args(left, right, max_disp, num_groups)
    check_patch_weight("patch_volume", weight, left, num_groups)
    if max_disp % weight.shape[2] != 0:
        raise ValueError(f"patch_volume: max_disp = {max_disp} must be a multiple of the patch size "
                         f"k = {weight.shape[2]} (weight shape {tuple(weight.shape)})")


def check_multi_range_args(left, right, weights, ranges, num_groups: int) -> list:
    """Checks the multi-range arguments; returns each range's patch size ``k = range / ranges[0]``."""
    op = "multi_range_volumes"
    check_feature_pair(op, left, right)
    check_groups(op, left.shape[1], num_groups, left.shape)
    ranges = tuple(ranges)
    if not ranges:
        raise ValueError(f"{op}: ranges must not be empty")
    for value in ranges:
        check_positive_int(op, "each range", value)
    if any(b <= a for a, b in zip(ranges, ranges[1:])):
        raise ValueError(f"{op}: ranges must be strictly increasing, got {ranges}")
    bins = ranges[0]
    for value in ranges:
        if value % bins != 0:
            raise ValueError(f"{op}: range {value} is not a whole multiple of the smallest range {bins} "
                             f"(ranges {ranges}): its patch size would be {value / bins:g}")
    sizes = [value // bins for value in ranges]
    weights = tuple(weights)
    if len(weights) != len(ranges) - 1:
        raise ValueError(f"{op}: expected one weight per range after the first ({len(ranges) - 1} for ranges "
                         f"{ranges}), got {len(weights)}")
    for value, k, weight in zip(ranges[1:], sizes[1:], weights):
        check_patch_weight(f"{op} (range {value})", weight, left, num_groups, patch_size=k)
    return sizes


def _shape(value):
    return tuple(value.shape) if isinstance(value, torch.Tensor) else type(value).__name__


def check_disp(op: str, disp) -> None:
    if not isinstance(disp, torch.Tensor) or disp.dim() != 4 or disp.shape[1] != 1:
        raise ValueError(f"{op}: disp must be [B, 1, H, W], got shape {_shape(disp)}")
    if not disp.is_floating_point():
        raise TypeError(f"{op}: disp must be a floating-point tensor, got dtype {disp.dtype}")


def check_level_count(op: str, name: str, value) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{op}: {name} must be an int >= 1, got {value!r}")


def check_radius(op: str, radius) -> None:
    if isinstance(radius, bool) or not isinstance(radius, int) or radius < 0:
        raise ValueError(f"{op}: radius must be an int >= 0, got {radius!r}")


def check_matches_disp(op: str, name: str, tensor: torch.Tensor, bhw, disp: torch.Tensor) -> None:
    """Checks ``tensor``'s (B, H, W) sizes ``bhw`` and device against ``disp [B, 1, H, W]``."""
    batch, _, height, width = disp.shape
    if tuple(bhw) != (batch, height, width):
        raise ValueError(f"{op}: {name} of shape {tuple(tensor.shape)} does not match disp of shape "
                         f"{tuple(disp.shape)} in B, H, W")
    if tensor.device != disp.device:
        raise ValueError(f"{op}: {name} is on {tensor.device}, disp on {disp.device}")


def check_geometry_args(volumes, disp, scales, levels, radius) -> None:
    """Checks the geometry lookup's volumes ``[B, C, D, H, W]`` against ``disp [B, 1, H, W]``."""
    op = "geo_volume_lookup"
    check_disp(op, disp)
    volumes, scales, levels = tuple(volumes), tuple(scales), tuple(levels)
    if not volumes or not (len(volumes) == len(scales) == len(levels)):
        raise ValueError(f"{op}: volumes, scales and levels must be non-empty and of one length, got "
                         f"{len(volumes)}, {len(scales)} and {len(levels)}")
    check_radius(op, radius)
    for i, (volume, count) in enumerate(zip(volumes, levels)):
        if not isinstance(volume, torch.Tensor) or volume.dim() != 5:
            raise ValueError(f"{op}: volumes[{i}] must be [B, C, D, H, W], got shape {_shape(volume)}")
        if not volume.is_floating_point():
            raise TypeError(f"{op}: volumes[{i}] must be floating point, got dtype {volume.dtype}")
        b, _, _, h, w = volume.shape
        check_matches_disp(op, f"volumes[{i}]", volume, (b, h, w), disp)
        check_level_count(op, f"levels[{i}]", count)


def check_corr_args(corr, disp, levels, radius) -> None:
    """Checks a stored all-pairs correlation ``[B, H, W, W2]`` against ``disp [B, 1, H, W]``."""
    op = "corr_lookup"
    check_disp(op, disp)
    if not isinstance(corr, torch.Tensor) or corr.dim() != 4:
        raise ValueError(f"{op}: corr must be [B, H, W, W2], got shape {_shape(corr)}")
    if not corr.is_floating_point():
        raise TypeError(f"{op}: corr must be floating point, got dtype {corr.dtype}")
    check_matches_disp(op, "corr", corr, corr.shape[:3], disp)
    check_level_count(op, "levels", levels)
    check_radius(op, radius)


def check_feature_corr_args(left, right, disp, levels, radius) -> None:
    """Checks features ``[B, C, H, W]`` / ``[B, C, H, W2]`` for an on-the-fly correlation lookup."""
    op = "feature_corr_lookup"
    check_disp(op, disp)
    for name, tensor in (("left", left), ("right", right)):
        if not isinstance(tensor, torch.Tensor) or tensor.dim() != 4:
            raise ValueError(f"{op}: {name} must be [B, C, H, W], got shape {_shape(tensor)}")
        if not tensor.is_floating_point():
            raise TypeError(f"{op}: {name} must be floating point, got dtype {tensor.dtype}")
    if left.dtype != right.dtype:
        raise TypeError(f"{op}: left and right must have the same dtype, got {left.dtype} and {right.dtype}")
    if tuple(left.shape[:3]) != tuple(right.shape[:3]):
        raise ValueError(f"{op}: left {tuple(left.shape)} and right {tuple(right.shape)} must agree in B, C, H")
    check_matches_disp(op, "left", left, (left.shape[0], left.shape[2], left.shape[3]), disp)
    check_matches_disp(op, "right", right, (right.shape[0], right.shape[2], left.shape[3]), disp)
    check_level_count(op, "levels", levels)
    check_radius(op, radius)


def check_context_upsample_args(disp_low: torch.Tensor, up_weights: torch.Tensor) -> int:
    """Checks ``disp_low [B, 1, h, w]`` and ``up_weights [B, 9, f*h, f*w]``; returns the factor ``f``."""
    op = "context_upsample"
    for name, tensor in (("disp_low", disp_low), ("up_weights", up_weights)):
        if not isinstance(tensor, torch.Tensor):
            raise TypeError(f"{op}: {name} must be a torch.Tensor, got {type(tensor).__name__}")
        if not tensor.is_floating_point():
            raise TypeError(f"{op}: {name} must be a floating-point tensor, got dtype {tensor.dtype}")
    if disp_low.dim() != 4 or disp_low.shape[1] != 1:
        raise ValueError(f"{op}: disp_low must be [B, 1, h, w], got shape {tuple(disp_low.shape)}")
    if up_weights.dim() != 4 or up_weights.shape[1] != 9 or up_weights.shape[0] != disp_low.shape[0]:
        raise ValueError(f"{op}: up_weights must be [B, 9, f*h, f*w] for disp_low of shape "
                         f"{tuple(disp_low.shape)}, got shape {tuple(up_weights.shape)}")
    if disp_low.device != up_weights.device:
        raise ValueError(f"{op}: disp_low and up_weights must be on one device, got {disp_low.device} and "
                         f"{up_weights.device}")
    (h, w), (height, width) = disp_low.shape[2:], up_weights.shape[2:]
    if h == 0 or w == 0:
        if height or width:
            raise ValueError(f"{op}: up_weights of shape {tuple(up_weights.shape)} for an empty disp_low")
        return 1
    factor = height // h
    if factor < 1 or height != factor * h or width != factor * w:
        raise ValueError(f"{op}: up_weights of shape {tuple(up_weights.shape)} must be a whole multiple f >= 1 of "
                         f"disp_low of shape {tuple(disp_low.shape)} in both H and W")
    return factor
