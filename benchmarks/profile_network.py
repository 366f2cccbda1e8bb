"""Where a whole network's time goes, by op family, on the device (native or reference backend).

    python benchmarks/profile_network.py [--device cuda] [--calls 3] [--backends native reference]

Cases: the IGEV++ training step and IGEV++ / RT-IGEV kitti inference at the working points of
``igev bench``'s network section. Each family's figure is the device time of the kernels launched
inside it (torch.profiler ranges opened by module hooks, and the igev_ext ops by name); "not covered
by kernels" is the wall time (profiled, so a little above igev bench's) minus all kernel time:
launch overhead and idle device. On a CPU the figures are each family's CPU time.
"""

import argparse
import collections
import time

import torch
from torch.autograd import DeviceType
from torch.autograd.profiler import record_function
from torch.profiler import ProfilerActivity, profile

from igev_ext._registry import OPS
from igev_ext.bench import dtype_name
from igevpp.bench import ModelCase

# family -> top-level submodules of the networks (absent names are skipped)
MODULE_FAMILIES = {
    "features (backbone, stems, descriptors)": ["feature", "stem_2", "stem_4", "conv", "desc"],
    "context network": ["cnet", "hnet", "context_zqr_convs", "context_zqr_conv"],
    "3D hourglasses": ["corr_stem", "corr_feature_att", "cost_agg", "cost_agg0", "cost_agg1", "cost_agg2"],
    "regression and selective weights": ["classifier", "disp_conv", "selective_conv"],
    "GRU update block": ["update_block"],
    "upsampling weights (spx convs)": ["spx", "spx_2", "spx_4", "spx_2_gru", "spx_gru"],
}
# igev_ext op -> family; their backward ops are counted under "backward: igev_ext ops"
OP_FAMILIES = {name: f"{spec.family} (igev_ext)" for name, spec in OPS.items()}
CASES = [ModelCase("train", "igev++", 8, 256, 768, 22, train_step=True, dtype=torch.bfloat16),
         ModelCase("kitti", "igev++", 1, 384, 1248, 16), ModelCase("kitti", "rt-igev", 1, 384, 1248, 6)]


def annotate(network):
    """Opens a profiler range named after each family around its modules' forwards."""
    handles = []
    for family, names in MODULE_FAMILIES.items():
        for name in names:
            module = getattr(network, name, None)
            if module is None:
                continue
            ranges = []

            def enter(_module, _inputs, family=family, ranges=ranges):
                ranges.append(record_function(family))
                ranges[-1].__enter__()

            def leave(_module, _inputs, _output, ranges=ranges):
                ranges.pop().__exit__(None, None, None)

            handles += [module.register_forward_pre_hook(enter), module.register_forward_hook(leave)]
    return handles


def _family(name: str):
    """The family an event's range or op stands for, else None."""
    if name in MODULE_FAMILIES or name in ("loss", "backward"):
        return name
    if name.startswith("igev_ext::"):
        op = name.split("::", 1)[1]
        return "backward: igev_ext ops" if op.endswith("_backward") else OP_FAMILIES.get(op, f"igev_ext {op}")
    return None


def _kernels_us(event) -> float:
    """Device time of the kernels ``event`` and its descendants launched. The profiler links each
    range's GPU-side copy (a "gpu_user_annotation" spanning the range's kernels) to the range as if it
    were a kernel, and lists every kernel once more as a device-side event: counting those too gave
    the families and "other kernels" more than the wall time (benchmarks/results/2026-12-21-h100)."""
    own = sum(kernel.duration for kernel in event.kernels if _family(kernel.name) is None)
    return own + sum(_kernels_us(child) for child in event.cpu_children)


def family_times(events, calls: int, wall_ms: float, device: str) -> dict:
    """ms per call of each family (device time of its kernels; on a CPU its inclusive CPU time) from
    the profiler's ``events``: each host event counted once, in its outermost family (an op called by
    another op or inside a module range belongs to that one); igev_ext backward ops are split out of
    the "backward" range."""
    on_device = device != "cpu"
    host = [e for e in events if e.device_type == DeviceType.CPU]
    kernel_ms = sum(_kernels_us(e) for e in host if e.cpu_parent is None) / 1e3 / calls if on_device else wall_ms
    # the autograd engine runs a CUDA backward on its own thread, outside the "backward" range's tree
    windows = [e.time_range for e in host if e.name == "backward"]
    totals = collections.OrderedDict()
    for e in host:
        family = _family(e.name)
        if family is None and e.cpu_parent is None and any(w.start <= e.time_range.start <= w.end
                                                            for w in windows):
            family = "backward"
        if family is None:
            continue
        parent, nested = e.cpu_parent, False
        while parent is not None and not nested:
            outer = _family(parent.name)
            nested = outer is not None and not (outer == "backward" and family == "backward: igev_ext ops")
            parent = parent.cpu_parent
        if not nested:
            time_us = _kernels_us(e) if on_device else e.cpu_time_total
            totals[family] = totals.get(family, 0.0) + time_us / 1e3 / calls
    if "backward" in totals:
        totals["backward: the rest (convs, GRUs, norms)"] = totals.pop("backward") - totals.get(
            "backward: igev_ext ops", 0.0)
    totals["other kernels (outside the families)"] = kernel_ms - sum(totals.values())
    if on_device:
        totals["not covered by kernels (launches, idle)"] = wall_ms - kernel_ms
    return totals


def format_families(totals: dict, wall_ms: float) -> str:
    lines = [f"{'family':<44} {'ms per call':>12} {'share':>7}", "-" * 65]
    for family, ms in sorted(totals.items(), key=lambda item: -item[1]):
        lines.append(f"{family:<44} {ms:>12.2f} {100 * ms / wall_ms:>6.1f}%")
    lines.append(f"{'wall time per call':<44} {wall_ms:>12.2f} {100.0:>6.1f}%")
    return "\n".join(lines)


def profile_families(case: ModelCase, device: str, calls: int, backend: str = "native"):
    """``(family -> ms per call, wall ms per call)`` of the network at ``case`` on ``backend``."""
    network, fn = case.build(backend, device)
    handles = annotate(network)
    for _ in range(2):
        fn()
    sync = torch.cuda.synchronize if device == "cuda" else (lambda: None)
    sync()
    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if device == "cuda" else [])
    with profile(activities=activities) as prof:
        begin = time.perf_counter()
        for _ in range(calls):
            fn()
        sync()
        wall_ms = (time.perf_counter() - begin) * 1e3 / calls
    for handle in handles:
        handle.remove()
    return family_times(prof.events(), calls, wall_ms, device), wall_ms


def profile_case(case: ModelCase, device: str, calls: int, backend: str = "native") -> str:
    totals, wall_ms = profile_families(case, device, calls, backend)
    return f"== {case.title()} ({dtype_name(case.dtype)}, {backend})\n" + format_families(totals, wall_ms)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--calls", type=int, default=3)
    parser.add_argument("--backends", nargs="+", default=["native"], choices=["native", "reference"],
                        help="each case is profiled on each backend in turn (the reference: where the "
                             "official network's time goes)")
    parser.add_argument("--cases", nargs="+", type=int, default=list(range(len(CASES))),
                        help="indices into " + ", ".join(f"{i}: {c.title()}" for i, c in enumerate(CASES)))
    args = parser.parse_args()
    for case in [CASES[i] for i in args.cases]:
        for backend in args.backends:
            try:
                print(profile_case(case, args.device, args.calls, backend), flush=True)
            except torch.cuda.OutOfMemoryError:
                print(f"== {case.title()} ({backend}): out of memory", flush=True)
            if args.device == "cuda":
                torch.cuda.empty_cache()


if __name__ == "__main__":
    main()
