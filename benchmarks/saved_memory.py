"""What a training step keeps for its backward, by module family, native against reference.

    python benchmarks/saved_memory.py [--device cpu] [--batch 1 --height 128 --width 384 --iters 22]
                                      [--dtype bfloat16] [--model igev++]

The tensors autograd saves during the forward and the loss (each storage counted once, in the family
whose module saved it first) are what a training step holds at its peak besides weights and
transients, so their ratio is the step's memory ratio without a GPU (the CUDA peak is ``igev bench
--ops network``). Regions recomputed in the backward (torch.utils.checkpoint) save nothing here;
what keeps their inputs alive is counted where those inputs are saved anyway.
"""

import argparse

import torch

from igevpp.bench import ModelCase, saved_for_backward
from igevpp.registry import DEFAULT_MODEL, MODEL_NAMES
from profile_network import MODULE_FAMILIES

BODY = "network body (volumes, lookups, disparity updates)"


def saved_bytes(case: ModelCase, backend: str, device: str) -> dict:
    """family -> bytes that one training step of ``case`` saves for its backward on ``backend``."""
    network, step = case.build(backend, device)
    family_of = {getattr(network, name): family for family, names in MODULE_FAMILIES.items()
                 for name in names if getattr(network, name, None) is not None}
    current = [BODY]
    handles = []
    for module, family in family_of.items():
        handles.append(module.register_forward_pre_hook(lambda m, i, family=family: current.append(family)))
        handles.append(module.register_forward_hook(lambda m, i, o: current.pop() and None))
    forward = network.forward

    def counted_forward(*args, **kwargs):
        outputs = forward(*args, **kwargs)
        current.append("loss")  # what the step saves after the forward is its loss's
        return outputs

    network.forward = counted_forward
    try:
        _, totals = saved_for_backward(step, exclude=list(network.parameters()), where=lambda: current[-1])
    finally:
        for handle in handles:
            handle.remove()
    return totals


def format_table(native: dict, reference: dict) -> str:
    mib = 2.0 ** 20
    lines = [f"{'family':<52} {'native MiB':>11} {'reference MiB':>14} {'ratio':>6}", "-" * 86]
    for family in sorted(set(native) | set(reference), key=lambda f: -reference.get(f, 0)):
        n, r = native.get(family, 0) / mib, reference.get(family, 0) / mib
        lines.append(f"{family:<52} {n:>11.1f} {r:>14.1f} {n / r if r else float('nan'):>6.2f}")
    n, r = sum(native.values()) / mib, sum(reference.values()) / mib
    lines.append(f"{'total saved for the backward':<52} {n:>11.1f} {r:>14.1f} {n / r:>6.2f}")
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--model", default=DEFAULT_MODEL, choices=MODEL_NAMES)
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--height", type=int, default=128)
    parser.add_argument("--width", type=int, default=384)
    parser.add_argument("--iters", type=int, default=22)
    parser.add_argument("--dtype", default="bfloat16", choices=["float32", "bfloat16", "float16"])
    args = parser.parse_args()
    case = ModelCase("train", args.model, args.batch, args.height, args.width, args.iters, train_step=True,
                     dtype=getattr(torch, args.dtype))
    native, reference = (saved_bytes(case, backend, args.device) for backend in ("native", "reference"))
    print(f"== {case.title()} ({args.dtype}, {args.device}): saved for the backward")
    print(format_table(native, reference))


if __name__ == "__main__":
    main()
