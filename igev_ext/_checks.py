"""Input checks shared by the op wrappers, the references and the fake kernels.

They raise before any kernel runs, with the argument names and shapes in the message, so the native
and the reference paths reject bad input alike: ``TypeError`` for a wrong type or dtype,
``ValueError`` for a wrong shape, device or value. The compiled ops check the same conditions with the
same messages (``csrc/*_checks.h``). Integer arguments are returned as Python ints (numpy and 0-dim
integer tensors are accepted), so the callers pass normalized values on.
"""

import operator

import torch

# The dtypes the kernels are built for (float8 and complex are not).
FLOAT_DTYPES = (torch.float16, torch.bfloat16, torch.float32, torch.float64)
INT64_MAX = 2**63 - 1
# Taps -radius..radius sit at fp32 positions: beyond 2**24 neighbouring taps round to one position.
MAX_RADIUS = 2**24


def _shape(value):
    return tuple(value.shape) if isinstance(value, torch.Tensor) else type(value).__name__


def check_tensor(op: str, name: str, value) -> None:
    if not isinstance(value, torch.Tensor):
        raise TypeError(f"{op}: {name} must be a torch.Tensor, got {type(value).__name__}")


def check_float_dtype(op: str, name: str, tensor: torch.Tensor) -> None:
    if tensor.dtype not in FLOAT_DTYPES:
        raise TypeError(f"{op}: {name} must be a floating-point tensor (float16, bfloat16, float32 or float64), "
                        f"got dtype {tensor.dtype}")


def check_int(op: str, name: str, value, low: int, high: int = INT64_MAX, why: str = "") -> int:
    """Checks ``value`` is an int (not a bool) in ``[low, high]``; returns it as a Python int.

    ``why`` explains a data-dependent ``high`` in the message.
    """
    if isinstance(value, bool) or not hasattr(type(value), "__index__"):
        raise TypeError(f"{op}: {name} must be an int, got {type(value).__name__}")
    try:
        value = operator.index(value)
    except TypeError:  # a tensor that is not an integer scalar
        raise TypeError(f"{op}: {name} must be an int, got {type(value).__name__} of shape {_shape(value)}") from None
    if low <= value <= high:
        return value
    if high == INT64_MAX:
        expected = "a positive int" if low == 1 else f"an int >= {low}"
        if value > high:
            expected += " of at most 2**63 - 1"
    else:
        expected = f"an int in [{low}, {high}]"
    raise ValueError(f"{op}: {name} must be {expected}{why}, got {value}")


def check_sequence(op: str, name: str, value) -> tuple:
    """Checks ``value`` is a list or tuple (a tensor is not taken for a sequence of its rows)."""
    if not isinstance(value, (list, tuple)):
        raise TypeError(f"{op}: {name} must be a list or tuple, got {type(value).__name__}")
    return tuple(value)


def check_output_size(op: str, shape, dtype: torch.dtype, cause: str) -> None:
    """Checks an output of ``shape`` is addressable (its byte count in int64); ``cause`` names the argument that
    sized it."""
    numel = 1
    for size in shape:
        numel = numel * size  # no int(): symbolic sizes under torch.compile stay symbolic
    if numel * dtype.itemsize > INT64_MAX:
        raise ValueError(f"{op}: {cause} gives an output of shape {tuple(shape)}, more than 2**63 - 1 bytes")


def check_feature_pair(op: str, left: torch.Tensor, right: torch.Tensor) -> None:
    """Checks ``left``/``right`` are floating-point ``[B, C, H, W]`` tensors that match."""
    for name, tensor in (("left", left), ("right", right)):
        check_tensor(op, name, tensor)
        if tensor.dim() != 4:
            raise ValueError(f"{op}: {name} must be [B, C, H, W], got shape {tuple(tensor.shape)}")
        check_float_dtype(op, name, tensor)
    if left.shape != right.shape:
        raise ValueError(f"{op}: left and right must have the same shape, got {tuple(left.shape)} "
                         f"and {tuple(right.shape)}")
    if left.dtype != right.dtype:
        raise TypeError(f"{op}: left and right must have the same dtype, got {left.dtype} and {right.dtype}")
    if left.device != right.device:
        raise ValueError(f"{op}: left and right must be on the same device, got {left.device} and "
                         f"{right.device}")


def check_groups(op: str, channels: int, num_groups, shape) -> int:
    num_groups = check_int(op, "num_groups", num_groups, 1)
    if channels < 1 or channels % num_groups != 0:
        raise ValueError(f"{op}: channels C = {channels} must be a positive multiple of num_groups = "
                         f"{num_groups} (left shape {tuple(shape)})")
    return num_groups


def check_gwc_volume_args(left: torch.Tensor, right: torch.Tensor, max_disp, num_groups) -> tuple:
    """Returns ``(max_disp, num_groups)`` as ints."""
    op = "gwc_volume"
    check_feature_pair(op, left, right)
    max_disp = check_int(op, "max_disp", max_disp, 1)
    num_groups = check_groups(op, left.shape[1], num_groups, left.shape)
    batch, _, height, width = left.shape
    check_output_size(op, (batch, num_groups, max_disp, height, width), left.dtype, f"max_disp = {max_disp}")
    return max_disp, num_groups


def check_patch_weight(op: str, weight: torch.Tensor, features: torch.Tensor, num_groups: int,
                       patch_size=None, name: str = "weight") -> None:
    """Checks a patch weight is ``[O, G, k]`` or ``[O, G, k, 1, 1]`` (``k == patch_size`` when given)."""
    check_tensor(op, name, weight)
    shape = tuple(weight.shape)
    if not (weight.dim() == 3 or (weight.dim() == 5 and shape[3:] == (1, 1))):
        raise ValueError(f"{op}: {name} must be [O, G, k] or [O, G, k, 1, 1], got shape {shape}")
    check_float_dtype(op, name, weight)
    if weight.device != features.device:
        raise ValueError(f"{op}: {name} must be on the features' device {features.device}, got {weight.device}")
    if shape[0] < 1 or shape[1] != num_groups or shape[2] < 1:
        raise ValueError(f"{op}: {name} must be [O, num_groups = {num_groups}, k], got shape {shape}")
    if patch_size is not None and shape[2] != patch_size:
        raise ValueError(f"{op}: {name} of shape {shape} has patch size {shape[2]}, its range needs {patch_size}")


def check_patch_volume_args(left, right, weight, max_disp, num_groups) -> tuple:
    """Returns ``(max_disp, num_groups)`` as ints."""
    op = "patch_volume"
    check_feature_pair(op, left, right)
    max_disp = check_int(op, "max_disp", max_disp, 1)
    num_groups = check_groups(op, left.shape[1], num_groups, left.shape)
    check_patch_weight(op, weight, left, num_groups)
    if max_disp % weight.shape[2] != 0:
        raise ValueError(f"{op}: max_disp = {max_disp} must be a multiple of the patch size "
                         f"k = {weight.shape[2]} (weight shape {tuple(weight.shape)})")
    batch, _, height, width = left.shape
    check_output_size(op, (batch, weight.shape[0], max_disp // weight.shape[2], height, width), left.dtype,
                      f"max_disp = {max_disp}")
    return max_disp, num_groups


def check_multi_range_args(left, right, weights, ranges, num_groups) -> tuple:
    """Checks the multi-range arguments; returns ``(weights, ranges, num_groups)`` normalized."""
    op = "multi_range_volumes"
    check_feature_pair(op, left, right)
    num_groups = check_groups(op, left.shape[1], num_groups, left.shape)
    ranges = check_sequence(op, "ranges", ranges)
    if not ranges:
        raise ValueError(f"{op}: ranges must not be empty")
    ranges = tuple(check_int(op, f"ranges[{i}]", value, 1) for i, value in enumerate(ranges))
    if any(b <= a for a, b in zip(ranges, ranges[1:])):
        raise ValueError(f"{op}: ranges must be strictly increasing, got {ranges}")
    bins = ranges[0]
    for value in ranges:
        if value % bins != 0:
            raise ValueError(f"{op}: range {value} is not a whole multiple of the smallest range {bins} "
                             f"(ranges {ranges}): its patch size would be {value / bins:g}")
    weights = check_sequence(op, "weights", weights)
    if len(weights) != len(ranges) - 1:
        raise ValueError(f"{op}: expected one weight per range after the first ({len(ranges) - 1} for ranges "
                         f"{ranges}), got {len(weights)}")
    batch, _, height, width = left.shape
    for i, (value, weight) in enumerate(zip(ranges[1:], weights)):
        check_patch_weight(f"{op} (range {value})", weight, left, num_groups, patch_size=value // bins,
                           name=f"weights[{i}]")
        check_output_size(op, (batch, weight.shape[0], bins, height, width), left.dtype, f"ranges[0] = {bins}")
    check_output_size(op, (batch, num_groups, bins, height, width), left.dtype, f"ranges[0] = {bins}")
    return weights, ranges, num_groups


def check_disp(op: str, disp) -> None:
    if not isinstance(disp, torch.Tensor) or disp.dim() != 4 or disp.shape[1] != 1:
        raise ValueError(f"{op}: disp must be [B, 1, H, W], got shape {_shape(disp)}")
    check_float_dtype(op, "disp", disp)


def check_levels(op: str, name: str, value, bins, source: str, pixels) -> int:
    """Checks a pyramid level count: each level halves the ``bins`` of ``source`` (floor, as ``avg_pool``
    does) and must keep at least one, so ``1 <= levels <= bins.bit_length()`` where anything is sampled
    (``pixels > 0``); with nothing to sample, up to 63 (the kernels shift by the level)."""
    value = check_int(op, name, value, 1)
    if value <= 63 and (pixels == 0 or bins >= 2 ** (value - 1)):
        return value
    if pixels == 0:
        check_int(op, name, value, 1, 63)
    if bins == 0:
        raise ValueError(f"{op}: {source} has no bins to look up in ({name} = {value})")
    return check_int(op, name, value, 1, int(bins).bit_length(),
                     f" ({source} has {bins} bins; each level halves them and needs at least one)")


def check_radius(op: str, radius) -> int:
    return check_int(op, "radius", radius, 0, MAX_RADIUS)


def check_matches_disp(op: str, name: str, tensor: torch.Tensor, bhw, disp: torch.Tensor) -> None:
    """Checks ``tensor``'s (B, H, W) sizes ``bhw`` and device against ``disp [B, 1, H, W]``."""
    batch, _, height, width = disp.shape
    if tuple(bhw) != (batch, height, width):
        raise ValueError(f"{op}: {name} of shape {tuple(tensor.shape)} does not match disp of shape "
                         f"{tuple(disp.shape)} in B, H, W")
    if tensor.device != disp.device:
        raise ValueError(f"{op}: {name} is on {tensor.device}, disp on {disp.device}")


def _check_scale(op: str, name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) and not hasattr(type(value), "__float__"):
        raise TypeError(f"{op}: {name} must be a float, got {type(value).__name__}")
    value = float(value)
    if value != value or value in (float("inf"), float("-inf")):
        raise ValueError(f"{op}: {name} must be finite, got {value}")
    return value


def _lookup_output_check(op: str, batch: int, channels: int, height: int, width: int, radius: int) -> None:
    check_output_size(op, (batch, channels, height, width), torch.float64, f"radius = {radius}")


def check_geometry_args(volumes, disp, scales, levels, radius, op: str = "geo_volume_lookup") -> tuple:
    """Checks volumes ``[B, C, D, H, W]`` against ``disp [B, 1, H, W]``; returns ``(volumes, scales, levels,
    radius)`` normalized (tuples of tensors, floats and ints, an int)."""
    check_disp(op, disp)
    volumes = check_sequence(op, "volumes", volumes)
    scales = check_sequence(op, "scales", scales)
    levels = check_sequence(op, "levels", levels)
    if not volumes or not (len(volumes) == len(scales) == len(levels)):
        raise ValueError(f"{op}: volumes, scales and levels must be non-empty and of one length, got "
                         f"{len(volumes)}, {len(scales)} and {len(levels)}")
    radius = check_radius(op, radius)
    batch, _, height, width = disp.shape
    pixels = batch * height * width
    checked_scales, checked_levels = [], []
    for i, (volume, scale, count) in enumerate(zip(volumes, scales, levels)):
        if not isinstance(volume, torch.Tensor) or volume.dim() != 5:
            raise ValueError(f"{op}: volumes[{i}] must be [B, C, D, H, W], got shape {_shape(volume)}")
        check_float_dtype(op, f"volumes[{i}]", volume)
        b, channels, bins, h, w = volume.shape
        check_matches_disp(op, f"volumes[{i}]", volume, (b, h, w), disp)
        checked_scales.append(_check_scale(op, f"scales[{i}]", scale))
        count = check_levels(op, f"levels[{i}]", count, bins, f"volumes[{i}]", pixels)
        checked_levels.append(count)
        _lookup_output_check(op, batch, count * channels * (2 * radius + 1), height, width, radius)
    return volumes, tuple(checked_scales), tuple(checked_levels), radius


def check_corr_args(corr, disp, levels, radius, op: str = "corr_lookup", name: str = "levels") -> tuple:
    """Checks a stored all-pairs correlation ``[B, H, W, W2]`` against ``disp [B, 1, H, W]``; returns
    ``(levels, radius)`` as ints."""
    check_disp(op, disp)
    if not isinstance(corr, torch.Tensor) or corr.dim() != 4:
        raise ValueError(f"{op}: corr must be [B, H, W, W2], got shape {_shape(corr)}")
    check_float_dtype(op, "corr", corr)
    check_matches_disp(op, "corr", corr, corr.shape[:3], disp)
    batch, _, height, width = disp.shape
    levels = check_levels(op, name, levels, corr.shape[3], "corr", batch * height * width)
    radius = check_radius(op, radius)
    _lookup_output_check(op, batch, levels * (2 * radius + 1), height, width, radius)
    return levels, radius


def check_feature_corr_args(left, right, disp, levels, radius, op: str = "feature_corr_lookup",
                            name: str = "levels") -> tuple:
    """Checks features ``[B, C, H, W]`` / ``[B, C, H, W2]`` for an on-the-fly correlation lookup; returns
    ``(levels, radius)`` as ints."""
    check_disp(op, disp)
    for side, tensor in (("left", left), ("right", right)):
        if not isinstance(tensor, torch.Tensor) or tensor.dim() != 4:
            raise ValueError(f"{op}: {side} must be [B, C, H, W], got shape {_shape(tensor)}")
        check_float_dtype(op, side, tensor)
    if left.dtype != right.dtype:
        raise TypeError(f"{op}: left and right must have the same dtype, got {left.dtype} and {right.dtype}")
    if tuple(left.shape[:3]) != tuple(right.shape[:3]):
        raise ValueError(f"{op}: left {tuple(left.shape)} and right {tuple(right.shape)} must agree in B, C, H")
    check_matches_disp(op, "left", left, (left.shape[0], left.shape[2], left.shape[3]), disp)
    check_matches_disp(op, "right", right, (right.shape[0], right.shape[2], left.shape[3]), disp)
    batch, _, height, width = disp.shape
    levels = check_levels(op, name, levels, right.shape[3], "right", batch * height * width)
    radius = check_radius(op, radius)
    _lookup_output_check(op, batch, levels * (2 * radius + 1), height, width, radius)
    return levels, radius


def check_geometry_lookup_args(volumes, disp, scales, levels, radius, corr, left, right, corr_levels) -> tuple:
    """Checks :func:`igev_ext.geometry_lookup`'s arguments; returns them normalized, in order."""
    op = "geometry_lookup"
    volumes = check_sequence(op, "volumes", volumes)
    if corr is not None and (left is not None or right is not None):
        raise ValueError(f"{op}: give one correlation source, corr or left and right, not both")
    if (left is None) != (right is None):
        given, missing = ("left", "right") if right is None else ("right", "left")
        raise ValueError(f"{op}: the on-the-fly correlation needs both left and right, got {given} without {missing}")
    if not volumes and corr is None and left is None:
        raise ValueError(f"{op}: nothing to look up: no volumes and no correlation source")
    if volumes:
        volumes, scales, levels, radius = check_geometry_args(volumes, disp, scales, levels, radius, op)
    else:
        scales, levels = check_sequence(op, "scales", scales), check_sequence(op, "levels", levels)
        if scales or levels:
            raise ValueError(f"{op}: volumes, scales and levels must be of one length, got 0, {len(scales)} and "
                             f"{len(levels)}")
    if corr is not None:
        corr_levels, radius = check_corr_args(corr, disp, corr_levels, radius, op, "corr_levels")
    elif left is not None:
        corr_levels, radius = check_feature_corr_args(left, right, disp, corr_levels, radius, op, "corr_levels")
    else:
        corr_levels = check_int(op, "corr_levels", corr_levels, 1, 63)
    return volumes, disp, scales, levels, radius, corr, left, right, corr_levels


def check_context_upsample_args(disp_low: torch.Tensor, up_weights: torch.Tensor) -> int:
    """Checks ``disp_low [B, 1, h, w]`` and ``up_weights [B, 9, f*h, f*w]``; returns the factor ``f``."""
    op = "context_upsample"
    for name, tensor in (("disp_low", disp_low), ("up_weights", up_weights)):
        check_tensor(op, name, tensor)
        check_float_dtype(op, name, tensor)
    if disp_low.dim() != 4 or disp_low.shape[1] != 1:
        raise ValueError(f"{op}: disp_low must be [B, 1, h, w], got shape {tuple(disp_low.shape)}")
    if up_weights.dim() != 4 or up_weights.shape[1] != 9 or up_weights.shape[0] != disp_low.shape[0]:
        raise ValueError(f"{op}: up_weights must be [B, 9, f*h, f*w] for disp_low of shape "
                         f"{tuple(disp_low.shape)}, got shape {tuple(up_weights.shape)}")
    if disp_low.dtype != up_weights.dtype:
        raise TypeError(f"{op}: disp_low and up_weights must have the same dtype, got {disp_low.dtype} and "
                        f"{up_weights.dtype}")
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
