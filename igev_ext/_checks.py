"""The primitives of every op's input checks; each op's own checks sit in its module (igev_ext/ops/<op>.py) and
are shared by its wrapper, its reference and its fake kernel.

They raise before any kernel runs, with the argument names and shapes in the message, so the native
and the reference paths reject bad input alike: ``TypeError`` for a wrong type or dtype,
``ValueError`` for a wrong shape, device or value. The compiled ops check the same conditions with the
same messages (tests/test_input_checks.py holds both to the README's table). Integer arguments are
returned as Python ints (numpy and 0-dim integer tensors are accepted), so the callers pass normalized
values on.
"""

import operator

import torch

from ._lookup import taps

# The dtypes the kernels are built for (float8 and complex are not).
FLOAT_DTYPES = (torch.float16, torch.bfloat16, torch.float32, torch.float64)
INT64_MAX = 2**63 - 1
# Taps -radius..radius sit at fp32 positions: beyond 2**24 neighbouring taps round to one position.
MAX_RADIUS = 2**24


def shape_of(value):
    """A tensor's (or numpy array's) shape as a tuple, else the value's type name."""
    return tuple(value.shape) if isinstance(getattr(value, "shape", None), tuple) else type(value).__name__


def check_tensor(op: str, name: str, value) -> None:
    if not isinstance(value, torch.Tensor):
        raise TypeError(f"{op}: {name} must be a torch.Tensor, got {type(value).__name__}")


def check_float_dtype(op: str, name: str, tensor: torch.Tensor) -> None:
    if tensor.dtype not in FLOAT_DTYPES:
        raise TypeError(f"{op}: {name} must be a floating-point tensor (float16, bfloat16, float32 or float64), "
                        f"got dtype {tensor.dtype}")


def _check_scalar_tensor(op: str, name: str, value, kind: str) -> None:
    """A tensor for a number must be 0-dim and not bool: torch converts a one-element tensor of any rank, and a bool
    one, to an int or a float."""
    if isinstance(value, torch.Tensor) and (value.dim() != 0 or value.dtype == torch.bool):
        raise TypeError(f"{op}: {name} must be {kind}, got Tensor of shape {tuple(value.shape)} and dtype "
                        f"{value.dtype}")


def check_int(op: str, name: str, value, low: int, high: int = INT64_MAX, why: str = "") -> int:
    """Checks ``value`` is an int (not a bool) in ``[low, high]``; returns it as a Python int.

    ``why`` explains a data-dependent ``high`` in the message.
    """
    if isinstance(value, bool) or not hasattr(type(value), "__index__"):
        raise TypeError(f"{op}: {name} must be an int, got {type(value).__name__}")
    _check_scalar_tensor(op, name, value, "an int")
    try:
        value = operator.index(value)
    except TypeError:  # a tensor that is not an integer scalar
        raise TypeError(f"{op}: {name} must be an int, got {type(value).__name__} of shape {shape_of(value)}") from None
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


def check_feature_pair(op: str, left: torch.Tensor, right: torch.Tensor, right_width_free: bool = False) -> None:
    """Checks ``left``/``right`` are floating-point ``[B, C, H, W]`` tensors of one dtype and device and one shape,
    or with ``right_width_free`` (an all-pairs correlation's ``[B, C, H, W2]`` right) one B, C and H."""
    for name, tensor in (("left", left), ("right", right)):
        check_tensor(op, name, tensor)
        if tensor.dim() != 4:
            raise ValueError(f"{op}: {name} must be [B, C, H, W], got shape {tuple(tensor.shape)}")
        check_float_dtype(op, name, tensor)
    if right_width_free and left.shape[:3] != right.shape[:3]:
        raise ValueError(f"{op}: left {tuple(left.shape)} and right {tuple(right.shape)} must agree in B, C, H")
    if not right_width_free and left.shape != right.shape:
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


def check_disp(op: str, disp) -> None:
    if not isinstance(disp, torch.Tensor) or disp.dim() != 4 or disp.shape[1] != 1:
        raise ValueError(f"{op}: disp must be [B, 1, H, W], got shape {shape_of(disp)}")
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


def check_scale(op: str, name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) and not hasattr(type(value), "__float__"):
        raise TypeError(f"{op}: {name} must be a float, got {type(value).__name__}")
    _check_scalar_tensor(op, name, value, "a float")
    value = float(value)
    if value != value or value in (float("inf"), float("-inf")):
        raise ValueError(f"{op}: {name} must be finite, got {value}")
    return value


def check_lookup_output(op: str, batch: int, channels: int, height: int, width: int, radius: int) -> None:
    """Checks a lookup output of ``channels`` groups of taps per pixel is addressable (in fp64, the widest
    lookup dtype)."""
    check_output_size(op, (batch, channels * taps(radius), height, width), torch.float64, f"radius = {radius}")
