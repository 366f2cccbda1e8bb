"""Kernel-level profile of each op's forward+backward at its largest working point on the device.

    python benchmarks/profile_ops.py [--device cuda] [--rows 12] [--ops geometry_lookup ...]

Prints torch.profiler's table of device kernels (CUDA) or CPU ops, per op case,
for the native implementation: where the time of each pass goes.
"""

import argparse

import torch
from torch.profiler import ProfilerActivity, profile

from igevpp.bench import cases


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--rows", type=int, default=12)
    parser.add_argument("--ops", nargs="+", metavar="OP", help="only these ops (e.g. geometry_lookup network)")
    args = parser.parse_args()
    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if args.device == "cuda" else [])
    sort = "self_cuda_time_total" if args.device == "cuda" else "self_cpu_time_total"
    seen = set()
    for case in cases(args.device, "full"):
        if (case.op, case.name) in seen or (args.ops and case.op not in args.ops):
            continue
        seen.add((case.op, case.name))
        for backward in getattr(case, "backward", (False, True)):
            fn = case.runner("native", backward, args.device)
            for _ in range(2):
                fn()
            if args.device == "cuda":
                torch.cuda.synchronize()
            with profile(activities=activities) as prof:
                for _ in range(5):
                    fn()
                if args.device == "cuda":
                    torch.cuda.synchronize()
            print(f"== {case.op} {case.name} {case.describe()} {case.dtype} "
                  f"{'fwd+bwd' if backward else 'fwd'} (5 calls)")
            print(prof.key_averages().table(sort_by=sort, row_limit=args.rows, max_name_column_width=60))


if __name__ == "__main__":
    main()
