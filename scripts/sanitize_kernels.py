"""Runs every native op's passes once on small, awkward shapes: the workload for compute-sanitizer.

    compute-sanitizer --tool memcheck python3 scripts/sanitize_kernels.py --device cuda

Shapes include W < D, W = 1, odd widths, several channel chunks and B > 1; every dtype. Exits
non-zero if an output differs from the reference, so a run also checks the values it touched.
"""

import argparse
import sys

import torch

import igev_ext
from igev_ext import reference

SHAPES = [(1, 8, 3, 5, 7, 4), (2, 12, 2, 1, 6, 3), (2, 40, 3, 67, 20, 2), (1, 16, 1, 130, 70, 8)]
DTYPES = [torch.float32, torch.float64, torch.float16, torch.bfloat16]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = parser.parse_args()
    generator = torch.Generator().manual_seed(0)
    failures = 0
    for batch, channels, height, width, max_disp, groups in SHAPES:
        for dtype in DTYPES:
            def make(*shape):
                return torch.randn(shape, generator=generator).to(args.device, dtype).requires_grad_()

            left, right = make(batch, channels, height, width), make(batch, channels, height, width)
            weight = make(groups, groups, 2)
            outputs = (igev_ext.gwc_volume(left, right, max_disp, groups),
                       igev_ext.patch_volume(left, right, weight, 2 * max_disp, groups))
            grads = torch.autograd.grad(outputs, (left, right, weight), [torch.ones_like(o) for o in outputs])
            with torch.no_grad():
                expected = (reference.gwc_volume(left.double(), right.double(), max_disp, groups),
                            reference.patch_volume(left.double(), right.double(), weight.double(), 2 * max_disp,
                                                   groups))
            tolerance = {torch.float64: 1e-9, torch.float32: 1e-4}.get(dtype, 5e-2)
            for out, exp in zip(outputs, expected):
                error = (out.double() - exp).abs().max().item() / max(exp.abs().max().item(), 1.0)
                if not error <= tolerance:
                    failures += 1
                    print(f"FAIL shape {(batch, channels, height, width, max_disp, groups)} {dtype}: error {error}")
            assert all(torch.isfinite(g).all() for g in grads)
    if args.device == "cuda":
        torch.cuda.synchronize()
    print(f"sanitize_kernels: {len(SHAPES) * len(DTYPES)} cases on {args.device}, {failures} failures")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
