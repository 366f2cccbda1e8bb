"""context_upsample: the convex upsampling of the disparity by a whole factor, saving only its inputs
(docs/ops.md §5), and the official ``context_upsample`` of IGEV++ / RT-IGEV and of IGEV-Stereo."""

import dataclasses

import torch
import torch.nn.functional as F

from .. import _backend, bench
from .._autograd import contiguous_like, register_autograd, register_fake
from .._checks import check_float_dtype, check_tensor
from .._registry import Case, OpSpec, drop_in, register


def check_args(disp_low: torch.Tensor, up_weights: torch.Tensor) -> int:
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
    if h == 0 and w == 0:  # any factor: nothing to upsample
        if height or width:
            raise ValueError(f"{op}: up_weights of shape {tuple(up_weights.shape)} must be empty in H and W for "
                             f"disp_low of shape {tuple(disp_low.shape)}")
        return 1
    factor = height // h if h else width // w  # an empty side takes the other side's factor
    if factor < 1 or height != factor * h or width != factor * w:
        raise ValueError(f"{op}: up_weights of shape {tuple(up_weights.shape)} must be a whole multiple f >= 1 of "
                         f"disp_low of shape {tuple(disp_low.shape)} in both H and W")
    return factor


def context_upsample(disp_low: torch.Tensor, up_weights: torch.Tensor) -> torch.Tensor:
    """Context (convex) upsampling by a whole factor ``f`` (4 in the models), docs/ops.md §5.

    ``out[b, 0, y, x] = sum_k up_weights[b, k, y, x] * disp_low[b, 0, y//f + k//3 - 1, x//f + k%3 - 1]``,
    zero outside ``disp_low``. Equals the official ``context_upsample`` (which the models call with
    ``4 * disp`` and softmax weights); the backward saves only the two inputs, where the official
    saves a ``[B, 9, f*h, f*w]`` tensor, and is deterministic (gathers).

    Args:
        disp_low (Tensor[B, 1, h, w]): Coarse disparity.
        up_weights (Tensor[B, 9, f*h, f*w]): Per-pixel weights of the 3x3 coarse neighbourhood, in
            ``disp_low``'s dtype (:func:`igev_ext.compat.context_upsample` promotes mixed dtypes, as the
            official does).

    Returns:
        Tensor[B, 1, f*h, f*w]: In the inputs' dtype (fp32 accumulation).

    Raises:
        ValueError, TypeError: On a wrong rank or channel count, sizes that are not a whole multiple,
            different devices, different dtypes or a non-float dtype.
    """
    check_args(disp_low, up_weights)
    return _backend.implementation("context_upsample", disp_low.device).context_upsample(disp_low, up_weights)


@drop_in("igev++", name="context_upsample", patch_order=20)
def igevpp_context_upsample(disp_low: torch.Tensor, up_weights: torch.Tensor) -> torch.Tensor:
    """``core/submodule.py: context_upsample`` of IGEV++ / RT-IGEV, computed by :func:`igev_ext.context_upsample`.

    Args:
        disp_low (Tensor[B, 1, h, w]): Coarse disparity (the models pass ``4 * disp``).
        up_weights (Tensor[B, 9, 4*h, 4*w]): Softmax weights of the 3x3 neighbourhood.

    Returns:
        Tensor[B, 1, 4*h, 4*w]: The upsampled disparity, in the inputs' promoted dtype as the official's
        products give it (:func:`igev_ext.context_upsample` itself takes one dtype).
    """
    if all(isinstance(t, torch.Tensor) and t.is_floating_point() for t in (disp_low, up_weights)):
        dtype = torch.promote_types(disp_low.dtype, up_weights.dtype)
        disp_low, up_weights = disp_low.to(dtype), up_weights.to(dtype)
    return context_upsample(disp_low, up_weights)


@drop_in("igev-stereo", name="context_upsample", patch_order=20)
def igev_stereo_context_upsample(disp_low: torch.Tensor, up_weights: torch.Tensor) -> torch.Tensor:
    """IGEV-Stereo's ``core/submodule.py: context_upsample``, computed by :func:`igev_ext.context_upsample`.

    Unlike IGEV++'s it returns no channel axis (the official sums over the neighbourhood without
    ``keepdim``; its callers ``unsqueeze(1)``).

    Args:
        disp_low (Tensor[B, 1, h, w]): Coarse disparity (the model passes ``4 * disp``).
        up_weights (Tensor[B, 9, 4*h, 4*w]): Softmax weights of the 3x3 neighbourhood.

    Returns:
        Tensor[B, 4*h, 4*w]: The upsampled disparity, in the inputs' promoted dtype (as IGEV++'s).
    """
    return igevpp_context_upsample(disp_low, up_weights).squeeze(1)


@register_fake("context_upsample", check_args)
def outputs(disp_low, up_weights):
    """Empty tensors of the op's outputs: its fake kernel, after :func:`check_args`."""
    batch, _, height, width = up_weights.shape
    return up_weights.new_empty((batch, 1, height, width))


@register_fake("context_upsample_backward")
def _backward_fake(grad, disp_low, up_weights):
    return contiguous_like(disp_low), contiguous_like(up_weights)


def _backward(ctx, grads, disp_low, up_weights):
    # The inputs only are saved: the reference keeps a [B, 9, f*h, f*w] product too.
    return tuple(torch.ops.igev_ext.context_upsample_backward(grads[0], disp_low, up_weights))


register_autograd("context_upsample", _backward)


def export(disp_low: torch.Tensor, up_weights: torch.Tensor) -> torch.Tensor:
    """:func:`context_upsample` in standard operators: the 3x3 neighbourhood as nine slices of the zero-padded
    disparity, repeated ``f x f`` with ``Expand`` (instead of ``unfold`` and an index gather), weighted and
    summed."""
    batch, _, height, width = disp_low.shape
    factor = check_args(disp_low, up_weights)
    padded = F.pad(disp_low, (1, 1, 1, 1))
    neighbours = torch.cat([padded[:, :, i:i + height, j:j + width] for i in range(3) for j in range(3)], dim=1)
    repeated = neighbours.reshape(batch, 9, height, 1, width, 1).expand(batch, 9, height, factor, width, factor)
    return (repeated.reshape(up_weights.shape) * up_weights).sum(dim=1, keepdim=True)


def _verify_case(draw) -> Case:
    # Every other case a wide row at the models' factor 4 (4 x 61..70 fine columns): the grids span several CUDA
    # blocks of 256 threads, the backward's over the coarse pixels too (h x w up to 350); not in gradcheck's small
    # draws.
    wide = not draw.small and draw.int(0, 1) == 1
    b, h = draw.int(1, 3), draw.int(1, 5)
    w, f = (draw.int(61, 70), 4) if wide else (draw.int(1, 7), draw.choice([1, 2, 4]))
    disp_low = draw.tensor(b, 1, h, w, scale=10.0)
    up_weights = torch.softmax(draw.tensor(b, 9, f * h, f * w).float(), dim=1).to(draw.dtype)
    return Case(f"B{b} {h}x{w} x{f}", [disp_low, up_weights],
                lambda impl, d, wt: [impl.context_upsample(d, wt)],
                lambda d, wt: (torch.ops.igev_ext.context_upsample.default, (d, wt)))


@dataclasses.dataclass(frozen=True)
class ContextUpsampleCase(bench.OpCase):
    """The convex x4 upsampling of one GRU iteration's disparity (docs/ops.md §5), at 1/4 resolution HxW."""

    name: str
    batch: int
    height: int
    width: int
    dtype: torch.dtype = torch.float32
    backward: tuple = (False, True)
    op = "context_upsample"

    def arguments(self, generator, device: str, backward: bool) -> tuple:
        disp = bench.randn((self.batch, 1, self.height, self.width), generator, device, self.dtype, backward)
        logits = torch.randn((self.batch, 9, 4 * self.height, 4 * self.width), generator=generator)
        weights = torch.softmax(logits, 1).to(device, self.dtype).requires_grad_(backward)
        return (disp, weights), (disp, weights)

    def floor_bytes(self) -> int:
        """The weights and the coarse disparity read once, the fine disparity written once."""
        return self.dtype.itemsize * self.batch * self.height * self.width * (1 + 9 * 16 + 16)

    def describe(self) -> str:
        return f"B{self.batch} {self.height}x{self.width} -> {4 * self.height}x{4 * self.width}"


def _bench_cases(device: str, sweep: str) -> list:
    if sweep == "quick":
        return []
    return [ContextUpsampleCase("kitti", 1, 96, 312) if device == "cpu" else ContextUpsampleCase("train", 8, 64, 192)]


register(OpSpec("context_upsample", context_upsample, export, _verify_case, order=80,
                family="context upsampling", bench_cases=_bench_cases))
