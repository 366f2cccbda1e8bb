"""Eager training: the GRU iterations of one encoding sum their sources' gradients in place.

Through the functional op, every iteration's backward returns a full-size gradient of each volume
(and of the stored correlation) and autograd adds the 22 of a training step: at the train point
about 0.5 GB written and 1.5 GB read per iteration. Here the sums go into one fp32 (fp64) buffer per
source, only where taps touched, and one node (:class:`_SourceSink`, which every iteration's lookup
depends on) hands them to autograd once, after all of them ran. The iterations' output gradients are
kept until then (in place of the features the GRU's backward frees) and summed there in one pass per
source: each element written once instead of read and written by every iteration.
For fp32 sources the values are autograd's: the same additions in the order autograd makes them
(latest iteration first). Half-precision sources are summed in fp32 (autograd would sum in their
dtype) and cast once. Eager only: under ``torch.compile`` the functional op runs (its graph must not
mutate state across backward nodes).

The buffers are never observable: an iteration adds to them only in a backward pass that will run the
sink (one asking only for the features' gradients does not: ``torch._C._will_engine_execute_node``, what
``torch.autograd.graph.register_multi_grad_hook`` asks too), and the sink takes them. A backward that builds
a graph (``create_graph=True``) differentiates the reference lookup instead and the sink sums those
gradients, so second-order gradients are exact.
"""

from typing import List, Optional

import torch

from .. import reference
from .._autograd import differentiable_gradients, register_fake
from .._lookup import lookup_dtype


def source_tensors(volumes, corr) -> List[torch.Tensor]:
    """The tensors an encoding's lookups differentiate in place: the volumes, then the stored correlation."""
    return [*volumes, *([corr] if corr is not None else [])]


@register_fake("gradient_sum_buffers")
def _gradient_sum_buffers_fake(sources):
    return [s.new_empty(s.shape, dtype=lookup_dtype(s.dtype)) for s in sources]


class SourceGradients:
    """The gradient sums of one encoding's sources (volumes, then the stored correlation): the iterations'
    output gradients, kept until :meth:`take` sums them."""

    def __init__(self, volumes, scales, levels, radius, corr, corr_levels):
        self.volumes, self.scales, self.levels, self.radius = volumes, scales, levels, radius
        self.corr, self.corr_levels = corr, corr_levels
        self.lookups: List[tuple] = []  # per iteration: (its output gradients, its disparity)
        self.graphs: List[List[Optional[torch.Tensor]]] = []  # per iteration, create_graph=True only

    def sources(self) -> List[torch.Tensor]:
        return source_tensors(self.volumes, self.corr)

    def add(self, grads, disp: torch.Tensor) -> None:
        """Keeps one iteration's gradient: ``grads`` are its outputs' (volumes', then the correlation's;
        None where unused), kept contiguous (one copy now, not one per sum)."""
        kept = [g if g is None else g.contiguous() for g in grads[:len(self.sources())]]
        if any(g is not None for g in kept):
            self.lookups.append((kept, disp))

    def _sums(self) -> List[Optional[torch.Tensor]]:
        """Each source's fp32 (fp64) buffer with the kept iterations' gradients added in the order they came (None
        where none came); the iterations then let go."""
        lookups, self.lookups = self.lookups, []
        sums = []
        for i, source in enumerate(self.sources()):
            used = [(grads[i], disp) for grads, disp in lookups if grads[i] is not None]
            if not used:
                sums.append(None)
                continue
            buffer = torch.ops.igev_ext.gradient_sum_buffers([source])[0]
            grads, disps = [g for g, _ in used], [d for _, d in used]
            if i < len(self.volumes):
                torch.ops.igev_ext.geo_volume_lookup_backward_accumulate([buffer], grads, disps, [self.scales[i]],
                                                                         [self.levels[i]], self.radius)
            else:
                torch.ops.igev_ext.corr_lookup_backward_accumulate(buffer, grads, disps, self.corr_levels,
                                                                   self.radius)
            sums.append(buffer)
        return sums

    def take(self) -> List[Optional[torch.Tensor]]:
        """The sums in the sources' dtypes (None each if no iteration added), and a fresh start for the
        next backward pass (``retain_graph``)."""
        graphs, self.graphs = self.graphs, []
        if graphs:
            return [None if all(g is None for g in column) else sum(g for g in column if g is not None)
                    for column in zip(*graphs)]
        return [b if b is None or b.dtype == s.dtype else b.to(s.dtype) for b, s in zip(self._sums(), self.sources())]


class _SourceSink(torch.autograd.Function):
    """``(gradients, *sources) -> token``: the iterations' lookups take the token, so this node's backward,
    which returns the summed source gradients, runs after every one of theirs."""

    @staticmethod
    def forward(ctx, gradients: SourceGradients, *sources):
        ctx.gradients = gradients
        return sources[0].new_empty(0)

    @staticmethod
    def backward(ctx, _token_grad):
        return (None, *ctx.gradients.take())


class _AccumulatedLookup(torch.autograd.Function):
    """One iteration's :func:`igev_ext.geometry_lookup` whose backward adds the sources' gradient to the buffers
    (the features of the on-the-fly correlation get theirs through autograd, as usual)."""

    @staticmethod
    def forward(ctx, token, gradients: SourceGradients, disp, left, right):
        ctx.gradients, ctx.token_like, ctx.sink = gradients, token, token.grad_fn
        ctx.save_for_backward(disp, left, right)
        g = gradients
        return tuple(torch.ops.igev_ext.geometry_lookup(g.volumes, disp, g.scales, g.levels, g.radius, g.corr, left,
                                                        right, g.corr_levels))

    @staticmethod
    def backward(ctx, *grads):
        disp, left, right = ctx.saved_tensors
        g = ctx.gradients
        if torch.is_grad_enabled():
            return _AccumulatedLookup._differentiable_backward(ctx, grads, disp, left, right)
        if torch._C._will_engine_execute_node(ctx.sink):
            g.add(grads, disp)
        grad_left = grad_right = None
        if left is not None and grads[-1] is not None and any(ctx.needs_input_grad[3:5]):
            grad_left, grad_right = torch.ops.igev_ext.feature_corr_lookup_backward(grads[-1], left, right, disp,
                                                                                    g.corr_levels, g.radius)
        return torch.zeros_like(ctx.token_like), None, None, grad_left, grad_right

    @staticmethod
    def _differentiable_backward(ctx, grads, disp, left, right):
        """``create_graph=True``: the reference lookup's gradients as a graph; the sources' go to the sink."""
        g = ctx.gradients
        sources = g.sources()
        volumes, corr = sources[:len(g.volumes)], sources[-1] if g.corr is not None else None
        inputs = (volumes, disp, g.scales, g.levels, g.radius, corr, left, right, g.corr_levels)
        needs = ([v.requires_grad for v in volumes], False, False, False, False,
                 corr is not None and corr.requires_grad, *ctx.needs_input_grad[3:5], False)
        found = differentiable_gradients(reference.geometry_lookup, inputs, grads, needs)
        g.graphs.append([*found[0], *([found[5]] if corr is not None else [])])
        return torch.zeros_like(ctx.token_like), None, None, found[6], found[7]


class AccumulatedLookup:
    """``(disp) -> outputs`` of :func:`igev_ext.geometry_lookup` over fixed sources, with in-place gradient sums."""

    def __init__(self, volumes, scales, levels, radius, corr, left, right, corr_levels):
        self.gradients = SourceGradients(volumes, scales, levels, radius, corr, corr_levels)
        self.left, self.right = left, right
        self._token = None

    def __call__(self, disp: torch.Tensor) -> List[torch.Tensor]:
        if self._token is None:
            self._token = _SourceSink.apply(self.gradients, *self.gradients.sources())
        return list(_AccumulatedLookup.apply(self._token, self.gradients, disp, self.left, self.right))
