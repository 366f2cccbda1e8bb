"""geometry_lookup: everything one GRU iteration looks up, in one op call (docs/ops.md §4)."""

import dataclasses
from typing import List, Optional, Sequence

import torch

from .. import _backend, bench, reference
from .._autograd import contiguous_like, register_autograd, register_fake, zeros_for_unused
from .._checks import check_int, check_sequence
from .._registry import Case, OpSpec, register
from . import corr_lookup as corr
from . import feature_corr_lookup as feature_corr
from . import geo_volume_lookup as geo
from .geo_volume_lookup import detach_unless, matching


def check_args(volumes, disp, scales, levels, radius, corr_source, left, right, corr_levels) -> tuple:
    """Checks :func:`igev_ext.geometry_lookup`'s arguments; returns them normalized, in order."""
    op = "geometry_lookup"
    volumes = check_sequence(op, "volumes", volumes)
    if corr_source is not None and (left is not None or right is not None):
        raise ValueError(f"{op}: give one correlation source, corr or left and right, not both")
    if (left is None) != (right is None):
        given, missing = ("left", "right") if right is None else ("right", "left")
        raise ValueError(f"{op}: the on-the-fly correlation needs both left and right, got {given} without {missing}")
    if not volumes and corr_source is None and left is None:
        raise ValueError(f"{op}: nothing to look up: no volumes and no correlation source")
    if volumes:
        volumes, scales, levels, radius = geo.check_args(volumes, disp, scales, levels, radius, op)
    else:
        scales, levels = check_sequence(op, "scales", scales), check_sequence(op, "levels", levels)
        if scales or levels:
            raise ValueError(f"{op}: volumes, scales and levels must be of one length, got 0, {len(scales)} and "
                             f"{len(levels)}")
    if corr_source is not None:
        corr_levels, radius = corr.check_args(corr_source, disp, corr_levels, radius, op, "corr_levels")
    elif left is not None:
        corr_levels, radius = feature_corr.check_args(left, right, disp, corr_levels, radius, op, "corr_levels")
    else:
        corr_levels = check_int(op, "corr_levels", corr_levels, 1, 63)
    return volumes, disp, scales, levels, radius, corr_source, left, right, corr_levels


def compose(parts, volumes, disp, scales, levels, radius, corr_source, left, right, corr_levels) -> list:
    """The fused lookup's outputs from its parts ``(geo_volume_lookup, corr_lookup, feature_corr_lookup)``
    (the references, the export formulations or a test's oracle), in its order: every volume, then the
    correlation of ``corr_source``, else of ``left``/``right``."""
    volume_lookup, stored_corr_lookup, features_corr_lookup = parts
    result = volume_lookup(volumes, disp, scales, levels, radius) if len(volumes) else []
    if corr_source is not None:
        result.append(stored_corr_lookup(corr_source, disp, corr_levels, radius))
    elif left is not None and right is not None:
        result.append(features_corr_lookup(left, right, disp, corr_levels, radius))
    return result


def geometry_lookup(volumes: Sequence[torch.Tensor], disp: torch.Tensor, scales: Sequence[float],
                    levels: Sequence[int], radius: int = 4, corr: Optional[torch.Tensor] = None,
                    left: Optional[torch.Tensor] = None, right: Optional[torch.Tensor] = None, corr_levels: int = 2,
                    disp_grad: bool = False) -> List[torch.Tensor]:
    """Everything one GRU iteration looks up, in one op call: the volumes, then the correlation.

    Returns :func:`igev_ext.geo_volume_lookup` of ``volumes`` followed, when a correlation source is given,
    by :func:`igev_ext.corr_lookup` of the stored ``corr`` or :func:`igev_ext.feature_corr_lookup` of ``left``
    and ``right`` (on the fly), all with the same ``disp`` and ``radius``. The op composes those
    kernels (a device without them runs the reference).

    Args:
        volumes (sequence of Tensor[B, C_v, D_v, H, W]): Geometry volumes (may be empty).
        disp (Tensor[B, 1, H, W]): Current disparity.
        scales, levels: Per volume, as in :func:`igev_ext.geo_volume_lookup`.
        radius (int): Taps per side (default 4).
        corr (Tensor[B, H, W, W2], optional): Stored all-pairs correlation.
        left, right (Tensor[B, C, H, W], optional): Features for the on-the-fly correlation.
        corr_levels (int): Correlation pyramid levels (default 2).
        disp_grad (bool): Also differentiate with respect to ``disp`` (off by default).

    Returns:
        list of Tensor: one per volume, then one for the correlation if a source was given.
    """
    volumes, _, scales, levels, radius, corr, left, right, corr_levels = check_args(
        volumes, disp, scales, levels, radius, corr, left, right, corr_levels)
    return implementation(volumes, disp, corr, left).geometry_lookup(
        list(volumes), detach_unless(disp, disp_grad), list(scales), list(levels), radius, corr, left, right,
        corr_levels)


def implementation(volumes, disp, corr_source, left):
    """The namespace that runs :func:`geometry_lookup` (native where every component op has a kernel)."""
    needed = (["geo_volume_lookup"] if volumes else []) + (
        ["corr_lookup"] if corr_source is not None else ["feature_corr_lookup"] if left is not None else [])
    native = all(_backend.implementation(op, disp.device) is torch.ops.igev_ext for op in needed)
    return torch.ops.igev_ext if native else reference


@register_fake("geometry_lookup", check_args)
def _outputs(volumes, disp, scales, levels, radius, corr_source, left, right, corr_levels) -> list:
    """Empty tensors of the op's outputs: its fake kernel, after :func:`check_args`, and the zeros of unused
    outputs' gradients."""
    result = geo.outputs(volumes, disp, scales, levels, radius) if volumes else []
    if corr_source is not None:
        result.append(corr.output(corr_source, disp, corr_levels, radius))
    elif left is not None and right is not None:
        result.append(feature_corr.output(left, right, disp, corr_levels, radius))
    return result


@register_fake("geometry_lookup_backward")
def _backward_fake(grads, volumes, disp, scales, levels, radius, corr_source, left, right, corr_levels):
    sources = [corr_source] if corr_source is not None else [left, right] if left is not None and right is not None \
        else []
    return [contiguous_like(v) for v in volumes], [contiguous_like(t) for t in sources]


def _disp_backward(grads, volumes, disp, scales, levels, radius, corr_source, left, right, corr_levels):
    """The gradient with respect to disp (``disp_grad=True`` only): the components' disparity passes."""
    grads = zeros_for_unused(grads, _outputs(volumes, disp, scales, levels, radius, corr_source, left, right,
                                             corr_levels))
    grad_disp = torch.zeros_like(disp)
    if volumes:
        grad_disp = grad_disp + torch.ops.igev_ext.geo_volume_lookup_disp_backward(
            grads[:len(volumes)], volumes, disp, scales, levels, radius)
    if corr_source is not None:
        grad_disp = grad_disp + torch.ops.igev_ext.corr_lookup_disp_backward(grads[-1], corr_source, disp,
                                                                             corr_levels, radius)
    elif left is not None:
        grad_disp = grad_disp + torch.ops.igev_ext.feature_corr_lookup_disp_backward(
            grads[-1], left, right, disp, corr_levels, radius)
    return grad_disp


def _backward(ctx, grads, volumes, disp, scales, levels, radius, corr_source, left, right, corr_levels):
    args = (volumes, disp, scales, levels, radius, corr_source, left, right, corr_levels)
    grad_volumes, grad_sources = torch.ops.igev_ext.geometry_lookup_backward(list(grads[0]), *args)
    grad_corr = grad_sources[0] if corr_source is not None else None
    grad_left, grad_right = grad_sources if corr_source is None and left is not None else (None, None)
    grad_disp = _disp_backward(grads[0], *args) if ctx.needs_input_grad[1] else None
    return grad_volumes, grad_disp, None, None, None, grad_corr, grad_left, grad_right, None


register_autograd("geometry_lookup", _backward)


def export(volumes: Sequence[torch.Tensor], disp: torch.Tensor, scales: Sequence[float], levels: Sequence[int],
           radius: int, corr_source: Optional[torch.Tensor], left: Optional[torch.Tensor],
           right: Optional[torch.Tensor], corr_levels: int) -> List[torch.Tensor]:
    """:func:`geometry_lookup` in standard operators: :func:`compose` of the components' formulations."""
    return compose((geo.export, corr.export, feature_corr.export), volumes, disp, scales, levels, radius,
                   corr_source, left, right, corr_levels)


def _verify_case(draw) -> Case:
    """The fused per-iteration lookup: volumes, then the stored or the on-the-fly correlation (either)."""
    count, radius, stored = draw.int(1, 3), draw.int(0, 4), draw.choice([True, False])
    b, c, h, w, w2 = draw.int(1, 3), draw.int(1, 9), draw.int(1, 3), draw.int(2, 11), draw.int(2, 13)
    bins, levels, scales = geo.draw_volumes(draw, count)
    corr_levels = draw.int(1, 2 if min(w2, w) < 4 else 3)
    volumes = [draw.tensor(b, draw.int(1, 4), n, h, w) for n in bins]
    left, right = draw.tensor(b, c, h, w), draw.tensor(b, c, h, w2)
    disp = draw.disparity(b, h, w, max(max(bins), w2))

    def run(impl, *inputs):
        *v, l, r = inputs
        sources = {"corr": impl.all_pairs_correlation(l, r)} if stored else {"left": l, "right": r}
        return list(impl.geometry_lookup(list(v), matching(disp, l), scales, levels, radius,
                                         corr_levels=corr_levels, **sources))

    def kernel(*inputs):
        *v, l, r = inputs
        corr_source = corr.all_pairs_correlation(l, r).detach().requires_grad_() if stored else None
        features = (None, None) if stored else (l, r)
        return (torch.ops.igev_ext.geometry_lookup.default,
                (list(v), disp, scales, levels, radius, corr_source, *features, corr_levels))

    return Case(f"B{b} C{c} H{h} W{w} W2 {w2} D{bins} levels {levels} scales {scales} r{radius} "
                f"{'stored' if stored else 'on-the-fly'} corr, {corr_levels} levels", [*volumes, left, right], run,
                kernel)


@dataclasses.dataclass(frozen=True)
class LookupCase(bench.OpCase):
    """IGEV++'s geometry encoding at one working point: construction, then ``iterations`` lookups.
    Forward only is inference (each iteration's features freed before the next, as in the network);
    forward+backward keeps them all, as training does.

    ``corr_mode`` picks the native correlation source ("stored" or "features"); the reference always
    stores it, as the official code does. ``per_iteration``: the encoding is built before the timed
    call, which runs one iteration (forward only).
    """

    name: str
    batch: int
    height: int
    width: int
    iterations: int
    dtype: torch.dtype = torch.float32
    channels: int = 96
    corr_mode: str = "stored"
    per_iteration: bool = False
    backward: tuple = (False, True)
    op = "geometry_lookup"

    def runner(self, implementation: str, backward: bool, device: str):
        from .encodings import CombinedGeoEncoding

        generator = torch.Generator().manual_seed(0)
        shape = (self.batch, 8, 48, self.height, self.width)
        volumes = [bench.randn(shape, generator, device, self.dtype, backward) for _ in range(3)]
        features = self.features(generator, device, backward)
        # A smooth disparity field, as the GRU iterations see it.
        ramp = torch.linspace(2, 0.6 * self.width, self.width).view(1, 1, 1, self.width)
        disp = (ramp + torch.rand((self.batch, 1, self.height, self.width), generator=generator)).to(device)

        def build():
            if implementation == "native":
                return CombinedGeoEncoding(volumes, *features, corr_mode=self.corr_mode)
            return reference.CombinedGeoEncodingVolume(volumes, *features)  # the official structure

        if self.per_iteration:
            encoding = build()
            return bench.compiled_if(implementation, lambda: tuple(encoding(disp)))

        def iterate(keep: bool) -> tuple:
            # Each iteration's disparity follows from the previous one's features (detached, as the networks
            # pass it), as the GRU's update makes it: torch.compile then can neither drop the iterations whose
            # features go unused nor merge the identical lookups of one disparity into one.
            encoding, current, kept = build(), disp, []
            for _ in range(self.iterations):
                features_now = tuple(encoding(current))
                if not keep:
                    # The GRU's convolutions read all of an iteration's features, so the compiled side must
                    # write them out: without this break inductor computed only the channel the next
                    # disparity reads, for every iteration but the last (benchmarks/NOTES.md).
                    torch._dynamo.graph_break()
                kept.extend(features_now if keep else ())
                current = (current + 1e-3 * features_now[0][:, :1].to(current.dtype)).detach()
            return tuple(kept) if keep else features_now

        def forward():  # training: every iteration's features stay alive for the backward
            return iterate(keep=True)

        def infer():  # inference: each iteration's features are consumed before the next lookup
            return iterate(keep=False)

        if backward:
            return bench.forward_backward(bench.compiled_if(implementation, forward), (*volumes, *features),
                                          bench.fixed_grads(device, torch.float32))
        return bench.compiled_if(implementation, infer)

    def describe(self) -> str:
        work = "1 iteration, built" if self.per_iteration else f"build + {self.iterations} iters"
        return f"B{self.batch} {self.height}x{self.width}, {work}" + (
            ", corr from features" if self.corr_mode == "features" else "")


def _bench_cases(device: str, sweep: str) -> list:
    if sweep == "quick":
        return [LookupCase("small", 1, 16, 48, 2)]
    if device == "cpu":
        return [LookupCase("kitti", 1, 96, 312, 32),
                LookupCase("kitti", 1, 96, 312, 1, per_iteration=True, backward=(False,))]
    if ("geo_volume_lookup", device) not in _backend.backend().kernels:
        return []  # without the device's lookup kernels: nothing to compare
    return [LookupCase("train", 8, 64, 192, 22), LookupCase("train", 8, 64, 192, 22, torch.bfloat16),
            LookupCase("kitti", 1, 96, 312, 32, backward=(False,)),
            LookupCase("kitti", 1, 96, 312, 1, per_iteration=True, backward=(False,)),
            LookupCase("middlebury-F", 1, 496, 720, 1, corr_mode="features", backward=(False,))]


register(OpSpec("geometry_lookup", geometry_lookup, export, _verify_case, order=70,
                family="lookups", bench_cases=_bench_cases))
