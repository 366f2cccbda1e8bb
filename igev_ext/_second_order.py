"""Second-order gradients of the native ops: their backward kernels are not differentiable, so a backward
that builds a graph (``create_graph=True``) differentiates the op's pure-torch reference instead."""

import torch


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
