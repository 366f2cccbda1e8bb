"""The registry of the ops: one :class:`OpSpec` per op, which every consumer reads (the public names of
:mod:`igev_ext`, :mod:`igev_ext.verify`, :mod:`igev_ext.bench`, the export formulations of
:mod:`igev_ext.export`, the tests' parametrisations).

Each op is one module ``igev_ext/ops/<op>.py`` that calls :func:`register` when imported; :func:`discover`
imports every module of that package, so adding an op adds a module and edits no list.
"""

from __future__ import annotations

import dataclasses
import importlib
import pkgutil
from typing import Callable, Dict, List, Sequence

import torch


@dataclasses.dataclass
class Case:
    """One randomized call of an op, for :mod:`igev_ext.verify`: ``run(impl, *inputs)`` gives the outputs
    (``impl`` is ``igev_ext.reference`` or the public ops under the same names); ``inputs`` is what
    differentiates; ``kernel(*inputs)`` is the dispatcher op the kernels register and its arguments (for
    opcheck)."""

    description: str
    inputs: List[torch.Tensor]
    run: Callable[..., Sequence[torch.Tensor]]
    kernel: Callable[..., tuple]


@dataclasses.dataclass(frozen=True)
class OpSpec:
    """One op, as its module describes it.

    Attributes:
        name: The op's name: ``igev_ext.<name>``, ``igev_ext.reference.<name>``, ``torch.ops.igev_ext.<name>``.
        op: The public wrapper.
        export: The op in standard ATen operators, for ONNX graphs (:mod:`igev_ext.export`).
        verify_case: ``(draw) -> Case``: a randomized case from the generator of :mod:`igev_ext.verify`.
        order: Its place in the listings (verify, bench): the order the networks call the ops in.
        family: What it computes for the networks: ``"volumes"``, ``"lookups"`` or ``"context upsampling"``
            (benchmarks/profile_network.py sums a network's time by family).
        bench_cases: ``(device, sweep) -> cases`` of :mod:`igev_ext.bench`; ``None`` when the op has no
            benchmark of its own.
    """

    name: str
    op: Callable
    export: Callable
    verify_case: Callable[..., Case]
    order: int
    family: str
    bench_cases: Callable[[str, str], list] | None = None

    @property
    def reference(self) -> Callable:
        """The pure-torch reference ``igev_ext.reference.<name>``."""
        from . import reference

        return getattr(reference, self.name)


# op name -> its spec, in ``order`` once discover() has run
OPS: Dict[str, OpSpec] = {}
# the public names of igev_ext that the op modules give: every op, and what public() marks
PUBLIC: Dict[str, object] = {}


def register(spec: OpSpec) -> OpSpec:
    """Adds an op to :data:`OPS` and its wrapper to the public names."""
    if spec.name in OPS:
        raise RuntimeError(f"igev_ext: op {spec.name} registered twice")
    OPS[spec.name] = spec
    PUBLIC[spec.name] = spec.op
    return spec


def public(obj):
    """Decorator: a public name of :mod:`igev_ext` that is not an op (the encodings, the correlation)."""
    PUBLIC[obj.__name__] = obj
    return obj


def discover() -> Dict[str, OpSpec]:
    """Imports every module of :mod:`igev_ext.ops` (each registers what it holds); returns :data:`OPS`."""
    from . import ops

    for module in pkgutil.iter_modules(ops.__path__):
        importlib.import_module(f"{ops.__name__}.{module.name}")
    ordered = sorted(OPS.values(), key=lambda spec: spec.order)
    OPS.clear()
    OPS.update((spec.name, spec) for spec in ordered)
    return OPS
