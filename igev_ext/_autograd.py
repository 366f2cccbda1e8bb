"""What every op module registers on top of the compiled library's schemas and CPU/CUDA kernels: its fake
(meta) kernels, which torch.compile and opcheck need, and its autograd (:func:`register_autograd`).

Every op saves its inputs for the backward. Its backward kernels are linear in the output gradient but are
not differentiable themselves; a backward that builds a graph (``create_graph=True``, for a second-order
gradient) therefore differentiates the op's pure-torch reference instead (:func:`differentiable_gradients`),
which autograd differentiates to any order.

Without the compiled library there are no ``torch.ops.igev_ext`` schemas to register on: both helpers then
do nothing (every op runs its reference, which autograd differentiates).
"""

import torch
from torch.utils import _pytree as pytree

from . import _backend, reference


def flat(values) -> list:
    """A tensor, or a list / tuple of (optional) tensors, as a list."""
    return list(values) if isinstance(values, (list, tuple)) else [values]


def differentiable_gradients(fn, inputs, grads, needs_input_grad):
    """The gradients of ``fn(*inputs)`` (with output gradients ``grads``, one per output, None where unused)
    with respect to the inputs that need one, as a graph (``create_graph=True``).

    Returns one entry per input: None, a tensor, or for a list of tensors a list (None where unneeded).
    """
    wanted = [(i, j, t) for i, (x, need) in enumerate(zip(inputs, needs_input_grad))
              for j, (t, n) in enumerate(zip(flat(x), flat(need))) if n and isinstance(t, torch.Tensor)]
    with torch.enable_grad():
        outputs = flat(fn(*inputs))
    pairs = [(o, g) for o, g in zip(outputs, grads) if g is not None and o.requires_grad]
    found = torch.autograd.grad([o for o, _ in pairs], [t for _, _, t in wanted], [g for _, g in pairs],
                                create_graph=True, allow_unused=True) if pairs and wanted else [None] * len(wanted)
    # A list of tensors gets a list of gradients; any other argument (an int list too) gets None.
    result = [[None] * len(x) if isinstance(x, (list, tuple)) and all(isinstance(t, torch.Tensor) for t in x)
              else None for x in inputs]
    for (i, j, t), g in zip(wanted, found):
        g = torch.zeros_like(t) if g is None else g
        if isinstance(result[i], list):
            result[i][j] = g
        else:
            result[i] = g
    return tuple(result)


def register_fake(op: str, check=None):
    """Decorator: registers the function as the fake kernel of ``igev_ext::op`` (when the library is loaded),
    after ``check`` (the op's input checks, same arguments) where given; returns the function unchanged."""
    def register(outputs):
        def fake(*args):
            check(*args)
            return outputs(*args)

        if _backend.native():
            torch.library.register_fake(f"igev_ext::{op}", outputs if check is None else fake)
        return outputs
    return register


def register_autograd(op: str, backward) -> None:
    """Registers ``backward(ctx, grads, *inputs) -> input gradients`` as ``igev_ext::op``'s autograd.

    ``grads`` holds the gradient of each output (a list output's as one list). The inputs are saved as
    they are (tensors through ``save_for_backward``); under ``create_graph=True`` the reference of the op
    (``igev_ext.reference.<op>``, the same arguments) is differentiated instead, so second-order gradients
    are exact.
    """
    if not _backend.native():
        return

    def setup_context(ctx, inputs, output):
        values, ctx.input_spec = pytree.tree_flatten(inputs)
        ctx.tensor_slots = [i for i, x in enumerate(values) if isinstance(x, torch.Tensor)]
        ctx.constants = [None if isinstance(x, torch.Tensor) else x for x in values]
        ctx.save_for_backward(*(values[i] for i in ctx.tensor_slots))

    def run_backward(ctx, *grads):
        values = list(ctx.constants)
        for slot, tensor in zip(ctx.tensor_slots, ctx.saved_tensors):
            values[slot] = tensor
        inputs = pytree.tree_unflatten(values, ctx.input_spec)
        if torch.is_grad_enabled():
            return differentiable_gradients(getattr(reference, op), inputs,
                                            flat(grads[0]) if len(grads) == 1 else grads, ctx.needs_input_grad)
        # An empty list input (no volumes, hence no scales and levels) is an empty list of tensors to autograd:
        # its gradient must be [] too.
        return tuple([] if isinstance(x, (list, tuple)) and not x else g
                     for x, g in zip(inputs, backward(ctx, grads, *inputs)))

    torch.library.register_autograd(f"igev_ext::{op}", run_backward, setup_context=setup_context)


def contiguous_like(tensor: torch.Tensor) -> torch.Tensor:
    """An empty tensor of ``tensor``'s shape, dtype and device, contiguous: a backward kernel's input gradient."""
    return torch.empty_like(tensor, memory_format=torch.contiguous_format)


def zeros_for_unused(grads, outputs):
    """The output gradients, zeros where autograd passes None (an output that was not used)."""
    return [g if g is not None else torch.zeros_like(o) for g, o in zip(grads, outputs)]
