"""multi_range_volumes: IGEV++'s three range volumes from one pass over the features (docs/ops.md §2), and
``build_multi_range_volumes``, their drop-in for the official forward's lines."""

import dataclasses
from typing import Sequence, Tuple

import torch

from .. import _backend, bench
from .._autograd import contiguous_like, register_autograd, register_fake
from .._checks import check_feature_pair, check_groups, check_int, check_output_size, check_sequence
from .._registry import Case, OpSpec, drop_in, register
from . import gwc_volume as gwc
from .patch_volume import check_weight, patch

RANGES = (48, 96, 192)  # IGEV++'s small, medium and large ranges at 1/4 resolution


def intervals(ranges: Sequence[int]) -> tuple:
    """The disparity interval of each range's volume: every volume has ``ranges[0]`` bins, so range ``r``
    has interval (and patch size) ``r / ranges[0]`` (IGEV++: 1, 2, 4)."""
    return tuple(value // ranges[0] for value in ranges)


def check_intervals(owner: str, intervals) -> tuple:
    """An encoding's three volume intervals (:func:`intervals`): positive ints; returns them."""
    intervals = check_sequence(owner, "intervals", intervals)
    if len(intervals) != 3:
        raise ValueError(f"{owner}: expected an interval per volume (3), got {len(intervals)}")
    return tuple(check_int(owner, f"intervals[{i}]", v, 1) for i, v in enumerate(intervals))


def check_args(left, right, weights, ranges, num_groups) -> tuple:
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
    for i, (k, weight) in enumerate(zip(intervals(ranges)[1:], weights)):
        check_weight(f"{op} (range {ranges[i + 1]})", weight, left, num_groups, patch_size=k, name=f"weights[{i}]")
        check_output_size(op, output_shapes(left, [weight], ranges, num_groups)[1], left.dtype, f"ranges[0] = {bins}")
    check_output_size(op, output_shapes(left, [], ranges, num_groups)[0], left.dtype, f"ranges[0] = {bins}")
    return weights, ranges, num_groups


def output_shapes(left: torch.Tensor, weights, ranges, num_groups: int) -> list:
    """The volumes' shapes ``[B, O, ranges[0], H, W]`` (``O = num_groups`` for the slice)."""
    batch, _, height, width = left.shape
    return [(batch, channels, ranges[0], height, width) for channels in (num_groups, *(w.shape[0] for w in weights))]


def from_volume(volume: torch.Tensor, weights: Sequence[torch.Tensor], ranges: Sequence[int]) -> tuple:
    """The op's outputs from a built volume ``V`` of ``max(ranges)`` bins: ``V[:, :, :ranges[0]]``, then
    :func:`~igev_ext.ops.patch_volume.patch` of ``V[:, :, :r]`` per later range ``r``."""
    return (volume[:, :, : ranges[0]], *(patch(volume[:, :, :value], weight)
                                          for value, weight in zip(ranges[1:], weights)))


def multi_range_volumes(left: torch.Tensor, right: torch.Tensor, weights: Sequence[torch.Tensor],
                        ranges: Sequence[int] = RANGES, num_groups: int = 8) -> Tuple[torch.Tensor, ...]:
    """IGEV++'s multi-range volumes: ``V[:, :, :48]``, ``patch0(V[:, :, :96])``, ``patch1(V)``.

    The rule: the smallest range ``ranges[0]`` is the number of bins ``J`` of every output; each
    range ``r`` has patch size ``k = r / J``, which must be a whole number. The first range
    (``k = 1``) is the plain slice ``V[:, :, :J]`` and takes no weight; every later range takes one
    weight ``[O, G, k]`` (or ``[O, G, k, 1, 1]``), in order, and gives
    ``conv3d(V[:, :, :r], weight, stride=(k, 1, 1))``. ``V`` (``max(ranges)`` bins) is never built:
    see :func:`igev_ext.patch_volume`. One dispatcher op computes every output: on the CPU each correlation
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
    weights, ranges, num_groups = check_args(left, right, weights, ranges, num_groups)
    return tuple(_backend.implementation("multi_range_volumes", left.device).multi_range_volumes(
        left, right, list(weights), list(ranges), num_groups))


@drop_in("igev++")
def build_multi_range_volumes(match_left: torch.Tensor, match_right: torch.Tensor, patch0, patch1,
                              s_disp_range: int = 48, m_disp_range: int = 96, l_disp_range: int = 192):
    """IGEV++'s ``disp_volume0, disp_volume1, disp_volume2`` (``core/igev_stereo.py``), fused.

    Equals ``V = build_gwc_volume(match_left, match_right, l_disp_range, 8)`` followed by
    ``V[:, :, :s_disp_range]``, ``patch0(V[:, :, :m_disp_range])`` and ``patch1(V)``, without
    building ``V``; see :func:`igev_ext.multi_range_volumes`.

    Args:
        match_left (Tensor[B, C, H, W]): Left matching features (C a multiple of 8).
        match_right (Tensor[B, C, H, W]): Right matching features.
        patch0 (nn.Conv3d or Tensor): The model's ``patch0`` (weight ``[8, 8, 2, 1, 1]``) or its weight.
        patch1 (nn.Conv3d or Tensor): The model's ``patch1`` (weight ``[8, 8, 4, 1, 1]``) or its weight.
        s_disp_range, m_disp_range, l_disp_range (int): The model's three ranges.

    Returns:
        tuple of three Tensor[B, 8, s_disp_range, H, W].
    """
    weights = tuple(_patch_weight(p, name) for p, name in ((patch0, "patch0"), (patch1, "patch1")))
    return multi_range_volumes(match_left, match_right, weights, (s_disp_range, m_disp_range, l_disp_range),
                               num_groups=weights[0].shape[1])


def _patch_weight(layer, name: str) -> torch.Tensor:
    if isinstance(layer, torch.Tensor):
        return layer
    if isinstance(layer, torch.nn.Conv3d):
        if layer.bias is not None:
            raise ValueError(f"build_multi_range_volumes: {name} must have no bias (IGEV++'s has bias=False)")
        if tuple(layer.stride) != tuple(layer.kernel_size) or layer.groups != 1:
            raise ValueError(f"build_multi_range_volumes: {name} must have stride == kernel_size and groups 1, got "
                             f"kernel {tuple(layer.kernel_size)}, stride {tuple(layer.stride)}, groups {layer.groups}")
        return layer.weight
    raise TypeError(f"build_multi_range_volumes: {name} must be an nn.Conv3d or a weight tensor, "
                    f"got {type(layer).__name__}")


@register_fake("multi_range_volumes", check_args)
def outputs(left, right, weights, ranges, num_groups):
    """Empty tensors of the op's outputs: its fake kernel, after :func:`check_args`."""
    return [left.new_empty(shape) for shape in output_shapes(left, weights, ranges, num_groups)]


@register_fake("multi_range_volumes_backward")
def _backward_fake(grads, left, right, weights, ranges, num_groups):
    return contiguous_like(left), contiguous_like(right), [weight.new_empty(weight.shape) for weight in weights]


def _backward(ctx, grads, left, right, weights, ranges, num_groups):
    grad_left, grad_right, grad_weights = torch.ops.igev_ext.multi_range_volumes_backward(
        list(grads[0]), left, right, weights, ranges, num_groups)
    return grad_left, grad_right, grad_weights, None, None


register_autograd("multi_range_volumes", _backward)


def export(left: torch.Tensor, right: torch.Tensor, weights: Sequence[torch.Tensor], ranges: Sequence[int],
           num_groups: int) -> list:
    """:func:`multi_range_volumes` in standard operators: :func:`from_volume` of one exported volume."""
    return list(from_volume(gwc.export(left, right, ranges[-1], num_groups), weights, ranges))


def _verify_case(draw) -> Case:
    groups, bins = draw.choice([1, 2, 4, 8]), draw.int(1, 7)
    b, c, h, w = draw.int(1, 2), groups * draw.int(1, 3), draw.int(1, 3), draw.int(1, 70)
    ranges = (bins, 2 * bins, 4 * bins)
    left, right = draw.tensor(b, c, h, w), draw.tensor(b, c, h, w)
    weights = [draw.tensor(draw.int(1, 9), groups, k, scale=0.5) for k in (2, 4)]
    return Case(f"B{b} C{c} H{h} W{w} ranges {ranges} G{groups}", [left, right, *weights],
                lambda impl, l, r, w0, w1: list(impl.multi_range_volumes(l, r, (w0, w1), ranges, groups)),
                lambda l, r, w0, w1: (torch.ops.igev_ext.patch_volume.default, (l, r, w1, ranges[2], groups)))


@dataclasses.dataclass(frozen=True)
class MultiRangeCase(bench.OpCase):
    """A multi_range_volumes working point: IGEV++'s ranges (48, 96, 192) and 8 groups."""

    name: str
    batch: int
    channels: int
    height: int
    width: int
    dtype: torch.dtype
    backward: tuple = (False, True)
    ranges: tuple = RANGES
    num_groups: int = 8
    op = "multi_range_volumes"

    def arguments(self, generator, device: str, backward: bool) -> tuple:
        left, right = self.features(generator, device, backward)
        # fp32 weights, as the model's parameters are under autocast.
        weights = [bench.randn((self.num_groups, self.num_groups, k, 1, 1), generator, device, torch.float32,
                               backward) for k in intervals(self.ranges)[1:]]
        return (left, right, weights, self.ranges, self.num_groups), (left, right, *weights)

    def floor_bytes(self) -> int:
        """Both inputs read once, the three 48-bin volumes written once."""
        outputs = len(self.ranges) * self.num_groups * self.ranges[0]
        return self.dtype.itemsize * self.batch * self.height * self.width * (2 * self.channels + outputs)

    def describe(self) -> str:
        return f"B{self.batch} C{self.channels} {self.height}x{self.width} ranges {'/'.join(map(str, self.ranges))}"


def _bench_cases(device: str, sweep: str) -> list:
    if sweep == "quick":
        return [MultiRangeCase("small", 2, 32, 16, 64, torch.float32)]
    if device == "cpu":
        return [MultiRangeCase("kitti", 1, 96, 96, 312, torch.float32)]
    return [MultiRangeCase("train", 8, 96, 64, 192, torch.float32),
            MultiRangeCase("train", 8, 96, 64, 192, torch.bfloat16),
            MultiRangeCase("middlebury-F", 1, 96, 496, 720, torch.float32, backward=(False,))]


register(OpSpec("multi_range_volumes", multi_range_volumes, export, _verify_case, order=20,
                family="volumes", bench_cases=_bench_cases))
