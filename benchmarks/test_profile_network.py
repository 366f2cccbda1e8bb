"""The by-family profile of a network (profile_network.py) attributes time to every family it names."""

import math

import torch

import profile_network
from igevpp.bench import ModelCase


def test_family_times_cover_the_network():
    torch.manual_seed(0)
    case = ModelCase("small", "igev++", 1, 64, 128, 2, train_step=True)
    totals, wall_ms = profile_network.profile_families(case, "cpu", 1)
    for family in list(profile_network.MODULE_FAMILIES) + ["volumes (igev_ext)", "lookups (igev_ext)",
                                                           "context upsampling (igev_ext)", "backward: igev_ext ops",
                                                           "backward: the rest (convs, GRUs, norms)", "loss"]:
        assert totals[family] > 0, family
    assert totals["other kernels (outside the families)"] >= 0  # nested ops and ranges are not counted twice
    assert math.isclose(sum(totals.values()), wall_ms, rel_tol=1e-9)  # every ms in exactly one row
    assert "wall time per call" in profile_network.format_families(totals, wall_ms)


def test_reference_network_time_has_no_igev_ext_families():
    torch.manual_seed(0)
    case = ModelCase("small", "igev++", 1, 64, 128, 2)
    totals, wall_ms = profile_network.profile_families(case, "cpu", 1, backend="reference")
    for family in profile_network.MODULE_FAMILIES:
        assert totals[family] > 0, family
    assert not [family for family in totals if "igev_ext" in family]  # the reference calls none of our ops
    assert math.isclose(sum(totals.values()), wall_ms, rel_tol=1e-9)
