"""The op registry (igev_ext._registry.OPS): every op module registered itself, and every consumer finds the
op under one name: the public op, its reference, its dispatcher op, its export formulation, its verify case."""

import pkgutil

import pytest
import torch

import igev_ext
import igev_ext.ops
from igev_ext import _lookup, reference, verify
from igev_ext._registry import OPS
from igev_ext.bench import benchmarked_ops
from igev_ext.ops import multi_range_volumes


def test_every_op_module_registered_its_op_in_order():
    modules = {m.name for m in pkgutil.iter_modules(igev_ext.ops.__path__)}
    assert set(OPS) == modules - {"accumulated_lookup", "encodings"}
    assert [spec.order for spec in OPS.values()] == sorted(spec.order for spec in OPS.values())
    assert list(verify.OPS) == list(OPS) and benchmarked_ops() == (
        "gwc_volume", "multi_range_volumes", "geometry_lookup", "context_upsample")


@pytest.mark.parametrize("name", list(OPS))
def test_an_op_is_one_name_everywhere(name):
    spec = OPS[name]
    assert getattr(igev_ext, name) is spec.op and name in igev_ext.__all__
    assert getattr(reference, name) is spec.reference and name in reference.__all__
    assert getattr(verify._Native, name) is spec.op
    if igev_ext.backend().active == "native":
        from igev_ext.export import decompositions

        assert decompositions()[getattr(torch.ops.igev_ext, name).default] is spec.export


def test_the_lookup_rules_are_derived_once():
    assert [_lookup.taps(r) for r in (0, 1, 4)] == [1, 3, 9]
    assert _lookup.lookup_dtype(torch.float64) == torch.float64
    assert {_lookup.lookup_dtype(d) for d in (torch.float16, torch.bfloat16, torch.float32)} == {torch.float32}
    intervals = multi_range_volumes.intervals(multi_range_volumes.RANGES)
    assert intervals == (1, 2, 4) and _lookup.lookup_scales(intervals) == (1.0, 0.5, 0.25)
