"""The reference backend runs the networks' modules in the official order.

The backward of a step runs its nodes in reverse order of creation (among those ready), and a tensor
used more than once (a hidden state, a module's weights under autocast) adds its gradients in that
order: in bf16 the forward's order decides the bits of the parameter gradients. In the official order
the reference backend's bf16 parameter gradients are bitwise the official code's (CPU autocast, train
mode; checked against the official code, which is not needed here). ``tests/data/official_call_order.json``
records the official models' order of calls to their modules with parameters or buffers (see its
``about``). The native backend runs IGEV++'s context network first, for memory, so only the reference
is compared.
"""

import json
import os

import pytest
import torch

from igevpp.models import IGEVPlusPlus, RTIGEV

DATA = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data")
NETWORKS = {"igev++": IGEVPlusPlus, "rt-igev": RTIGEV}


@pytest.mark.parametrize("name", sorted(NETWORKS))
def test_reference_backend_calls_modules_in_the_official_order(name):
    with open(os.path.join(DATA, "official_call_order.json")) as f:
        expected = json.load(f)[name]
    images = torch.load(os.path.join(DATA, "official_outputs.pt"), weights_only=True)["images"]
    torch.manual_seed(0)
    model = NETWORKS[name](backend="reference").train()
    order = []
    for module_name, module in model.named_modules():
        if module_name and (list(module.parameters(recurse=False)) or list(module.buffers(recurse=False))):
            module.register_forward_hook(lambda *_, module_name=module_name: order.append(module_name))
    with torch.no_grad():
        model(*(image.float() for image in images), iters=2)
    assert order == expected
