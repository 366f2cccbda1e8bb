"""The registry of the ops: one :class:`OpSpec` per op, which every consumer reads (the public names of
:mod:`igev_ext`, :mod:`igev_ext.verify`, :mod:`igev_ext.bench`, the export formulations of
:mod:`igev_ext.export`, the tests' parametrisations).

Each op is one module ``igev_ext/ops/<op>.py`` that calls :func:`register` when imported; :func:`discover`
imports every module of that package, so adding an op adds a module and edits no list. The module also marks
the official-name drop-ins built on its op with :func:`drop_in` (:data:`DROP_INS`, which :mod:`igev_ext.compat`
shows and :func:`igev_ext.compat.patch` reads).
"""

from __future__ import annotations

import dataclasses
import importlib
import pkgutil
from typing import Callable, Dict, List, Optional, Sequence, Tuple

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


# the network families of the official-name drop-ins: IGEV++ and RT-IGEV share theirs, IGEV-Stereo has its own
FAMILIES = ("igev++", "igev-stereo")
# family -> {official name: drop-in}, as the op modules mark them with drop_in()
DROP_INS: Dict[str, Dict[str, object]] = {family: {} for family in FAMILIES}
# official name -> its place among the names igev_ext.compat.patch replaces (see drop_in's patch_order)
PATCH_ORDER: Dict[str, int] = {}


def drop_in(*families: str, name: Optional[str] = None, patch_order: Optional[int] = None):
    """Decorator: an object with an official name and signature, built on its module's op, added to
    :data:`DROP_INS` under each of ``families``.

    :mod:`igev_ext.compat` (``"igev++"``) and :mod:`igev_ext.compat.igev_stereo` (``"igev-stereo"``) show a
    family's drop-ins as their names; :func:`igev_ext.compat.patch` puts those with a ``patch_order`` into
    the official modules.

    Args:
        *families (str): The families whose official code it stands for: ``"igev++"`` (IGEV++ and RT-IGEV)
            and/or ``"igev-stereo"``.
        name (str, optional): Its official name, when the module has another object under it (the op
            itself, or the other family's drop-in); it becomes the object's ``__name__`` and
            ``__qualname__``. Default: the object's own name.
        patch_order (int, optional): Its place among the names :func:`igev_ext.compat.patch` replaces
            (:func:`patched_names`; the same for the name in every family); ``None`` for a drop-in that no
            official module defines (``build_multi_range_volumes`` stands for lines of a forward).

    Returns:
        The decorator; it returns the object itself.

    Raises:
        ValueError: An unknown family, or none.
        RuntimeError: A name given twice in a family, or with two patch orders.
    """
    if not families or any(family not in FAMILIES for family in families):
        raise ValueError(f"igev_ext: drop_in takes families among {FAMILIES}, got {families}")

    def mark(obj):
        official = name or obj.__name__
        obj.__name__ = obj.__qualname__ = official
        for family in families:
            if official in DROP_INS[family]:
                raise RuntimeError(f"igev_ext: drop-in {official} registered twice for {family}")
            DROP_INS[family][official] = obj
        if patch_order is not None:
            if PATCH_ORDER.setdefault(official, patch_order) != patch_order:
                raise RuntimeError(f"igev_ext: drop-in {official} has patch orders {PATCH_ORDER[official]} and "
                                   f"{patch_order}")
        return obj

    return mark


def patched_names() -> Tuple[str, ...]:
    """The official names that :func:`igev_ext.compat.patch` replaces, in their ``patch_order``."""
    return tuple(sorted(PATCH_ORDER, key=PATCH_ORDER.__getitem__))


def discover() -> Dict[str, OpSpec]:
    """Imports every module of :mod:`igev_ext.ops` (each registers its op, public names and drop-ins);
    returns :data:`OPS`."""
    from . import ops

    for module in pkgutil.iter_modules(ops.__path__):
        importlib.import_module(f"{ops.__name__}.{module.name}")
    ordered = sorted(OPS.values(), key=lambda spec: spec.order)
    OPS.clear()
    OPS.update((spec.name, spec) for spec in ordered)
    return OPS
