"""Where the GPU waits in one call of an op case: the gaps between its kernels, and what the host ran in each.

    python benchmarks/timeline.py [--ops geometry_lookup] [--match train] [--pass fwd+bwd] [--gaps 12]
                                  [--trace PATH]

For each selected case (the working points of ``igev bench``, native side), after two warm-up calls, one
call runs under torch.profiler. It prints the call's wall time, the time some kernel was running, the idle
total, and the longest idle gaps. Each gap is listed with the host's outermost ops that overlap it, on any
thread (the autograd engine runs the backward on its own), and the time of each inside the gap. A gap with no
host op listed is Python between ops, or the dispatcher. ``--trace`` also writes the call's Chrome trace.
Needs CUDA: on the CPU the host runs the kernels, so there is nothing to wait for.
"""

import argparse
from typing import List, Sequence, Tuple

import torch
from torch.autograd import DeviceType
from torch.profiler import ProfilerActivity, profile, record_function

from igevpp.bench import cases

Interval = Tuple[float, float]
CALL = "timeline: one call"  # the record_function range around the profiled call


def idle_gaps(kernels: Sequence[Interval], start: float, end: float) -> List[Interval]:
    """The parts of ``[start, end]`` in which none of ``kernels`` (``(start, end)`` pairs, any order, overlapping
    or not: several streams) runs, in time order."""
    gaps, cursor = [], start
    for k_start, k_end in sorted(kernels):
        if k_start > cursor:
            gaps.append((cursor, min(k_start, end)))
        cursor = max(cursor, k_end)
        if cursor >= end:
            break
    if cursor < end:
        gaps.append((cursor, end))
    return [(a, b) for a, b in gaps if b > a]


def host_activity(gap: Interval, host_ops: Sequence[Tuple[str, Interval]]) -> List[Tuple[str, float]]:
    """The host ops (``(name, (start, end))``) that overlap ``gap``, with the time of each inside it, longest
    first."""
    inside = [(name, min(end, gap[1]) - max(start, gap[0])) for name, (start, end) in host_ops]
    return sorted(((name, t) for name, t in inside if t > 0), key=lambda item: -item[1])


def call_timeline(events) -> dict:
    """The device's busy and idle time in the profiled call (the :data:`CALL` range of ``events``, torch.profiler's
    events, to the end of its last kernel), and its gaps with the host ops in each."""
    call = next(e for e in events if e.name == CALL and e.device_type == DeviceType.CPU)
    start = call.time_range.start
    # The range's own GPU-side copy (a user annotation spanning its kernels) is no kernel.
    kernels = [(e.time_range.start, e.time_range.end) for e in events
               if e.device_type == DeviceType.CUDA and e.name != CALL and e.time_range.end > start]
    end = max([call.time_range.end] + [k_end for _, k_end in kernels])
    # The call's children on its thread, and every other thread's outermost ops (the autograd engine's).
    host_ops = [(e.name, (e.time_range.start, e.time_range.end)) for e in events
                if e.device_type == DeviceType.CPU and e is not call
                and (e.cpu_parent is call or (e.cpu_parent is None and e.thread != call.thread))]
    gaps = idle_gaps(kernels, start, end)
    idle = sum(b - a for a, b in gaps)
    return {"wall_us": end - start, "busy_us": end - start - idle, "idle_us": idle,
            "gaps": [(a - start, b - a, host_activity((a, b), host_ops)) for a, b in gaps]}


def format_timeline(timeline: dict, rows: int) -> str:
    """The summary and the ``rows`` longest gaps (offset into the call, length, the host ops in it)."""
    wall, busy = timeline["wall_us"], timeline["busy_us"]
    lines = [f"call {wall / 1e3:.3f} ms: kernels running {busy / 1e3:.3f} ms ({100 * busy / wall:.0f} %), "
             f"idle {timeline['idle_us'] / 1e3:.3f} ms in {len(timeline['gaps'])} gaps"]
    for offset, length, ops in sorted(timeline["gaps"], key=lambda gap: -gap[1])[:rows]:
        host = ", ".join(f"{name[:60]} {t:.0f} us" for name, t in ops[:3]) or "-"
        lines.append(f"  at {offset / 1e3:8.3f} ms  idle {length:8.1f} us  host: {host}")
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ops", nargs="+", metavar="OP", help="only these ops (e.g. geometry_lookup network)")
    parser.add_argument("--match", nargs="+", metavar="TEXT", help="only cases whose name or shape has one")
    parser.add_argument("--pass", dest="passes", nargs="+", choices=("fwd", "fwd+bwd"), default=["fwd", "fwd+bwd"])
    parser.add_argument("--gaps", type=int, default=12, help="how many of the longest gaps to list")
    parser.add_argument("--trace", metavar="PATH", help="also write each call's Chrome trace to PATH-<n>.json")
    args = parser.parse_args()
    if not torch.cuda.is_available():
        parser.error("the timeline needs CUDA: it measures where the GPU waits for the host")
    written = 0
    for case in cases("cuda", "full"):
        label = f"{case.op} {case.name} {case.describe()} {case.dtype}"
        if (args.ops and case.op not in args.ops) or (args.match and not any(m in label for m in args.match)):
            continue
        for backward in getattr(case, "backward", (False, True)):
            if ("fwd+bwd" if backward else "fwd") not in args.passes:
                continue
            fn = case.runner("native", backward, "cuda")
            for _ in range(2):
                fn()
            torch.cuda.synchronize()
            with profile(activities=[ProfilerActivity.CPU, ProfilerActivity.CUDA]) as prof:
                with record_function(CALL):
                    fn()
                torch.cuda.synchronize()
            print(f"== {label} {'fwd+bwd' if backward else 'fwd'}")
            print(format_timeline(call_timeline(prof.events()), args.gaps))
            if args.trace:
                prof.export_chrome_trace(f"{args.trace}-{written}.json")
                written += 1


if __name__ == "__main__":
    main()
