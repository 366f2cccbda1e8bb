"""The saved-for-backward tally of a training step (saved_memory.py) covers the network's families."""

import torch

import saved_memory
from igevpp.bench import ModelCase
from profile_network import MODULE_FAMILIES


def test_saved_bytes_by_family():
    torch.manual_seed(0)
    case = ModelCase("small", "igev++", 1, 64, 128, 2, train_step=True)
    native, reference = (saved_memory.saved_bytes(case, backend, "cpu") for backend in ("native", "reference"))
    for totals in (native, reference):
        assert set(MODULE_FAMILIES) | {saved_memory.BODY, "loss"} == set(totals)
        assert all(value > 0 for value in totals.values())
    # The lean GRU step and the recomputed upsampling: less saved in those families.
    assert native["GRU update block"] < reference["GRU update block"]
    assert native["upsampling weights (spx convs)"] < reference["upsampling weights (spx convs)"]
    assert sum(native.values()) < sum(reference.values())
    assert "total saved for the backward" in saved_memory.format_table(native, reference)
