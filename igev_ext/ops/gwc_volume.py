"""gwc_volume: the group-wise correlation volume (docs/ops.md §1), and the official ``build_gwc_volume``."""

import dataclasses

import torch
import torch.nn.functional as F

from .. import _backend, bench
from .._autograd import contiguous_like, register_autograd, register_fake
from .._checks import check_feature_pair, check_groups, check_int, check_output_size
from .._registry import Case, OpSpec, drop_in, register


def check_args(left: torch.Tensor, right: torch.Tensor, max_disp, num_groups, op: str = "gwc_volume") -> tuple:
    """Checks the features and the volume's size; returns ``(max_disp, num_groups)`` as ints."""
    check_feature_pair(op, left, right)
    max_disp = check_int(op, "max_disp", max_disp, 1)
    num_groups = check_groups(op, left.shape[1], num_groups, left.shape)
    check_output_size(op, output_shape(left, max_disp, num_groups), left.dtype, f"max_disp = {max_disp}")
    return max_disp, num_groups


def output_shape(left: torch.Tensor, max_disp: int, num_groups: int) -> tuple:
    """The volume's shape ``[B, G, D, H, W]``."""
    batch, _, height, width = left.shape
    return batch, num_groups, max_disp, height, width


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
    max_disp, num_groups = check_args(left, right, max_disp, num_groups)
    return _backend.implementation("gwc_volume", left.device).gwc_volume(left, right, max_disp, num_groups)


@drop_in("igev++", "igev-stereo", patch_order=10)
def build_gwc_volume(refimg_fea: torch.Tensor, targetimg_fea: torch.Tensor, maxdisp: int,
                     num_groups: int) -> torch.Tensor:
    """``core/submodule.py: build_gwc_volume`` of IGEV/IGEV++, computed by :func:`igev_ext.gwc_volume`.

    Args:
        refimg_fea (Tensor[B, C, H, W]): Left (reference) features.
        targetimg_fea (Tensor[B, C, H, W]): Right (target) features.
        maxdisp (int): Number of disparity bins.
        num_groups (int): Number of channel groups.

    Returns:
        Tensor[B, num_groups, maxdisp, H, W]: The group-wise correlation volume.
    """
    return gwc_volume(refimg_fea, targetimg_fea, maxdisp, num_groups)


@register_fake("gwc_volume", check_args)
def outputs(left, right, max_disp, num_groups):
    """Empty tensors of the op's outputs: its fake kernel, after :func:`check_args`."""
    return left.new_empty(output_shape(left, max_disp, num_groups))


@register_fake("gwc_volume_backward")
def _backward_fake(grad_volume, left, right, max_disp, num_groups):
    return contiguous_like(left), contiguous_like(right)


def _backward(ctx, grads, left, right, max_disp, num_groups):
    grad_left, grad_right = torch.ops.igev_ext.gwc_volume_backward(grads[0], left, right, max_disp, num_groups)
    return grad_left, grad_right, None, None


register_autograd("gwc_volume", _backward)


DISPARITY_CHUNK = 8  # correlation bins the export formulation computes per graph step: few nodes, a bounded temporary


def export(left: torch.Tensor, right: torch.Tensor, max_disp: int, num_groups: int) -> torch.Tensor:
    """:func:`gwc_volume` in standard operators (igev_ext/export.py), ``[B, G, max_disp, H, W]``.

    Bins are computed :data:`DISPARITY_CHUNK` at a time: ``right``, zero-padded on the left, is
    gathered at ``w - d`` for the chunk's ``d`` (``[B, C, H, chunk, W]``), multiplied by ``left`` and
    averaged over each group's channels, the products and sums of the reference (a product with a padded
    zero is the reference's zero-filled ``w < d``). A chunk's nodes depend only on its bins, so volumes of
    different ``max_disp`` share them after common-subexpression elimination.
    """
    batch, channels, height, width = left.shape
    columns = torch.arange(width, device=left.device).view(1, -1)
    chunks = []
    for start in range(0, max_disp, DISPARITY_CHUNK):
        stop = min(start + DISPARITY_CHUNK, max_disp)
        bins = torch.arange(start, stop, device=left.device).view(-1, 1)
        shifted = F.pad(right, (stop - 1, 0))[..., columns - bins + (stop - 1)]  # [B, C, H, chunk, W]
        product = (left.unsqueeze(3) * shifted).reshape(batch, num_groups, channels // num_groups, height,
                                                         stop - start, width)
        chunks.append(product.mean(dim=2))
    return torch.cat(chunks, dim=3).transpose(2, 3)


def _verify_case(draw) -> Case:
    groups = draw.choice([1, 2, 4, 8])
    # widths and disparities past one 64-wide tile of the CUDA kernels
    b, c, h, w, d = draw.int(1, 3), groups * draw.int(1, 5), draw.int(1, 4), draw.int(1, 80), draw.int(1, 72)
    left, right = draw.tensor(b, c, h, w), draw.tensor(b, c, h, w)
    return Case(f"B{b} C{c} H{h} W{w} D{d} G{groups}", [left, right],
                lambda impl, l, r: [impl.gwc_volume(l, r, d, groups)],
                lambda l, r: (torch.ops.igev_ext.gwc_volume.default, (l, r, d, groups)))


@dataclasses.dataclass(frozen=True)
class GwcCase(bench.OpCase):
    """A gwc_volume working point (docs/ops.md §6)."""

    name: str
    batch: int
    channels: int
    height: int
    width: int
    max_disp: int
    num_groups: int
    dtype: torch.dtype
    op = "gwc_volume"

    def arguments(self, generator, device: str, backward: bool) -> tuple:
        left, right = self.features(generator, device, backward)
        return (left, right, self.max_disp, self.num_groups), (left, right)

    def floor_bytes(self) -> int:
        """Bytes a forward must move at least: both inputs read once, the volume written once."""
        volume = self.num_groups * self.max_disp
        return self.dtype.itemsize * self.batch * self.height * self.width * (2 * self.channels + volume)

    def describe(self) -> str:
        return f"B{self.batch} C{self.channels} {self.height}x{self.width} D{self.max_disp} G{self.num_groups}"


def _bench_cases(device: str, sweep: str) -> list:
    small = [GwcCase("small", 2, 32, 16, 64, 48, 8, torch.float32)]
    if sweep == "quick":
        return small
    if device == "cpu":
        return (small if sweep == "full" else []) + [GwcCase("kitti", 1, 96, 96, 312, 192, 8, torch.float32)]
    return [GwcCase("train", 8, 96, 64, 192, 192, 8, torch.float32),
            GwcCase("train", 8, 96, 64, 192, 192, 8, torch.bfloat16),
            GwcCase("kitti", 1, 96, 96, 312, 192, 8, torch.float32)]


register(OpSpec("gwc_volume", gwc_volume, export, _verify_case, order=10, family="volumes", bench_cases=_bench_cases))
