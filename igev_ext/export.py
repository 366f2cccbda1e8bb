"""The ops in standard operators, for ONNX (and TensorRT) graphs: what every op's ``export`` formulation
(``igev_ext/ops/<op>.py``, :attr:`~igev_ext._registry.OpSpec.export`) shares, and the table that substitutes
them for the ops in a trace.

Each formulation computes what its op computes (the op's pure-torch reference in
:mod:`igev_ext.reference`, to float rounding) with operators every ONNX runtime has: elementwise
arithmetic, ``Pad``, ``Slice``, ``Gather``, ``GatherElements``, ``Expand``, ``Reshape``,
``Transpose``, ``Concat``, ``ReduceMean``/``ReduceSum``, ``Conv``, ``AveragePool`` and ``MatMul``.
Nothing depends on a host value: the loops run over the ops' constant arguments (bins, levels),
never over a size of the input, and nothing asserts on a tensor, so one graph serves every input
size.

- The correlation volume is built a few bins at a time, each bin ``d`` the group-wise mean of
  ``left`` times ``right`` shifted right by ``d`` with zeros (the reference zero-fills
  ``w < d``; a product with a padded zero is that zero). A chunk depends only on its bins, so the
  three IGEV++ volumes (48, 96, 192 bins) share their chunks once the ONNX optimizer has merged
  common subexpressions.
- The lookups use no ``GridSample``: 1-D linear interpolation with zero padding is two
  ``GatherElements`` at ``floor(x)`` and ``floor(x) + 1``, weighted by ``floor(x) + 1 - x`` and
  ``x - floor(x)`` and masked where the bin lies outside the line, which is what
  ``grid_sample(align_corners=True, padding_mode="zeros")`` computes on an ``[N, C, 1, D]`` line.
- The convex upsampling takes its 3x3 neighbourhood as nine slices of the zero-padded disparity
  and repeats it ``f x f`` with ``Expand``, instead of ``unfold`` and an index gather.

:func:`decompositions` maps the ``torch.ops.igev_ext`` overloads to the formulations (for
:meth:`torch.export.ExportedProgram.run_decompositions`); :class:`Formulations` substitutes them
while a trace runs.
"""

import torch
from torch.overrides import TorchFunctionMode

from . import _backend
from ._registry import OPS


def tap_offsets(radius: int, like: torch.Tensor) -> torch.Tensor:
    """``-radius..radius`` as a float tensor of ``like``'s dtype and device."""
    return torch.arange(-radius, radius + 1, dtype=like.dtype, device=like.device)


def linear_sample(lines: torch.Tensor, positions: torch.Tensor, dim: int) -> torch.Tensor:
    """Samples ``lines`` along ``dim`` at fractional bin ``positions``, linearly, zero outside.

    Equals ``grid_sample(align_corners=True, padding_mode="zeros")`` of each line: position ``x``
    reads ``(floor(x) + 1 - x) * line[floor(x)] + (x - floor(x)) * line[floor(x) + 1]``, a bin
    outside ``0..len-1`` reading zero.

    Args:
        lines: Any shape; ``lines.shape[dim]`` is the line length.
        positions: Same rank; broadcastable to ``lines``' shape except in ``dim``, where its size is
            the number of samples per line.

    Returns:
        ``lines``' shape with ``positions.shape[dim]`` samples along ``dim``, in ``lines``' dtype.
    """
    length = lines.shape[dim]
    shape = list(lines.shape)
    shape[dim] = positions.shape[dim]
    left_bin = torch.floor(positions)
    out = None
    for index, weight in ((left_bin, left_bin + 1 - positions), (left_bin + 1, positions - left_bin)):
        inside = (index >= 0) & (index <= length - 1)
        bins = index.clamp(0, length - 1).to(torch.int64).expand(shape)
        term = torch.gather(lines, dim, bins) * (weight * inside.to(weight.dtype)).to(lines.dtype)
        out = term if out is None else out + term
    return out


def decompositions() -> dict:
    """``{torch.ops.igev_ext.<op>.default: formulation}`` for every op of :data:`~igev_ext._registry.OPS`.

    Raises:
        RuntimeError: The compiled igev_ext library is not loaded, so its ops are not registered.
    """
    info = _backend.backend()
    if info.active != "native":
        raise RuntimeError(f"the igev_ext ops are not registered ({info}); build the library (bash scripts/setup.sh)")
    return {getattr(torch.ops.igev_ext, name).default: spec.export for name, spec in OPS.items()}


class Formulations(TorchFunctionMode):
    """While active, every call of a ``torch.ops.igev_ext`` op in :func:`decompositions` runs its
    formulation instead, so a trace (``torch.export``) records standard ATen ops in its place.

    The same effect as ``ExportedProgram.run_decompositions(decompositions())`` after the trace,
    without retracing the whole graph (which takes as long as the trace itself).

    Raises:
        RuntimeError: On construction, when the compiled igev_ext library is not loaded.
    """

    def __init__(self):
        super().__init__()
        table = decompositions()
        self.table = {**table, **{op.overloadpacket: function for op, function in table.items()}}

    def __torch_function__(self, func, types, args=(), kwargs=None):
        function = self.table.get(func, func)
        return function(*args, **(kwargs or {}))
