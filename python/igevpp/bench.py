"""Benchmarks of the ops: native kernels against the pure-torch reference, side by side.

Every row times one op, case and pass (forward, forward+backward) for both
implementations on the same inputs in the same run, and reports the speed-up,
peak memory (CUDA) and the largest difference between the two results. On CUDA,
forward rows also give the byte floor: inputs read once plus output written once
at the device-to-device copy bandwidth measured in this run.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import statistics
import sys
import time
from typing import Callable, Optional

import torch

import igev_ext
from igev_ext import reference


@dataclasses.dataclass(frozen=True)
class GwcCase:
    """A gwc_volume working point (SPEC.md §6)."""

    name: str
    batch: int
    channels: int
    height: int
    width: int
    max_disp: int
    num_groups: int
    dtype: torch.dtype

    def inputs(self, device: str, requires_grad: bool, seed: int = 0):
        generator = torch.Generator(device="cpu").manual_seed(seed)
        shape = (self.batch, self.channels, self.height, self.width)
        left, right = (torch.randn(shape, generator=generator).to(device, self.dtype).requires_grad_(requires_grad)
                       for _ in range(2))
        return left, right

    def output_shape(self):
        return (self.batch, self.num_groups, self.max_disp, self.height, self.width)

    def floor_bytes(self) -> int:
        """Bytes a forward must move at least: both inputs read once, the volume written once."""
        element = torch.empty((), dtype=self.dtype).element_size()
        inputs = 2 * self.batch * self.channels * self.height * self.width
        return element * (inputs + self.batch * self.num_groups * self.max_disp * self.height * self.width)

    def describe(self) -> str:
        return (f"B{self.batch} C{self.channels} {self.height}x{self.width} D{self.max_disp} "
                f"G{self.num_groups}")


def gwc_cases(device: str, quick: bool) -> list[GwcCase]:
    small = GwcCase("small", 2, 32, 16, 64, 48, 8, torch.float32)
    if quick:
        return [small]
    if device == "cpu":
        return [small, GwcCase("kitti", 1, 96, 96, 312, 192, 8, torch.float32)]
    return [
        GwcCase("train", 8, 96, 64, 192, 192, 8, torch.float32),
        GwcCase("train", 8, 96, 64, 192, 192, 8, torch.bfloat16),
        GwcCase("kitti", 1, 96, 96, 312, 192, 8, torch.float32),
    ]


IMPLEMENTATIONS = {"reference": reference.gwc_volume, "native": igev_ext.gwc_volume}


def gwc_runner(case: GwcCase, implementation: str, backward: bool, device: str) -> Callable[[], torch.Tensor]:
    """A closure running one pass of ``implementation`` on fixed inputs; returns what is compared."""
    op = IMPLEMENTATIONS[implementation]
    left, right = case.inputs(device, requires_grad=backward)
    if not backward:
        return lambda: op(left, right, case.max_disp, case.num_groups)
    grad = torch.randn(case.output_shape(), generator=torch.Generator().manual_seed(1)).to(device, case.dtype)

    def forward_backward():
        volume = op(left, right, case.max_disp, case.num_groups)
        return torch.cat([g.flatten() for g in torch.autograd.grad(volume, (left, right), grad)])

    return forward_backward


def _sync(device: str):
    if device == "cuda":
        torch.cuda.synchronize()


def time_ms(fn: Callable[[], object], device: str, budget_s: float = 1.0, max_reps: int = 50) -> float:
    """Median wall time of ``fn`` in ms after one warm-up call (CUDA: event-timed)."""
    _sync(device)
    start = time.perf_counter()
    fn()
    _sync(device)
    first = time.perf_counter() - start
    reps = max(1, min(max_reps, int(budget_s / max(first, 1e-6))))
    samples = []
    for _ in range(reps):
        if device == "cuda":
            begin, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
            begin.record()
            fn()
            end.record()
            end.synchronize()
            samples.append(begin.elapsed_time(end))
        else:
            start = time.perf_counter()
            fn()
            samples.append((time.perf_counter() - start) * 1e3)
    return statistics.median(samples)


def peak_mib(fn: Callable[[], object], device: str) -> Optional[float]:
    """Peak CUDA memory one call of ``fn`` allocates beyond what was allocated before it, in MiB."""
    if device != "cuda":
        return None
    torch.cuda.synchronize()
    torch.cuda.empty_cache()
    base = torch.cuda.memory_allocated()
    torch.cuda.reset_peak_memory_stats()
    fn()
    torch.cuda.synchronize()
    return (torch.cuda.max_memory_allocated() - base) / 2**20


def copy_bandwidth_gbs(device: str) -> Optional[float]:
    """Device-to-device copy bandwidth (bytes read + written per second) of a 1 GiB copy, in GB/s."""
    if device != "cuda":
        return None
    src = torch.empty(2**30, dtype=torch.uint8, device=device).random_()
    dst = torch.empty_like(src)
    ms = time_ms(lambda: dst.copy_(src), device, budget_s=0.5)
    del src, dst
    return 2 * 2**30 / (ms * 1e-3) / 1e9


def run_gwc_volume(device: str, quick: bool, bandwidth: Optional[float]) -> list[dict]:
    rows = []
    for case in gwc_cases(device, quick):
        for backward in (False, True):
            row = {"op": "gwc_volume", "case": case.name, "shape": case.describe(),
                   "dtype": str(case.dtype).replace("torch.", ""),
                   "pass": "fwd+bwd" if backward else "fwd"}
            results = {}
            for implementation in ("reference", "native"):
                fn = gwc_runner(case, implementation, backward, device)
                row[f"{implementation}_peak_mib"] = peak_mib(fn, device)
                row[f"{implementation}_ms"] = time_ms(fn, device)
                results[implementation] = fn().detach()
                del fn
            row["speedup"] = row["reference_ms"] / row["native_ms"]
            row["max_abs_err"] = (results["native"].double() - results["reference"].double()).abs().max().item()
            if bandwidth is not None and not backward:
                row["floor_ms"] = case.floor_bytes() / (bandwidth * 1e9) * 1e3
                row["native_over_floor"] = row["native_ms"] / row["floor_ms"]
            rows.append(row)
            del results
    return rows


COLUMNS = [  # (header, key, format)
    ("op", "op", "{}"), ("case", "case", "{}"), ("shape", "shape", "{}"), ("dtype", "dtype", "{}"),
    ("pass", "pass", "{}"), ("ref ms", "reference_ms", "{:.3f}"), ("native ms", "native_ms", "{:.3f}"),
    ("speedup", "speedup", "{:.1f}x"), ("ref MiB", "reference_peak_mib", "{:.0f}"),
    ("native MiB", "native_peak_mib", "{:.0f}"), ("max abs err", "max_abs_err", "{:.1e}"),
    ("floor ms", "floor_ms", "{:.3f}"), ("x floor", "native_over_floor", "{:.2f}"),
]


def format_table(rows: list[dict]) -> str:
    cells = [[header for header, _, _ in COLUMNS]]
    for row in rows:
        cells.append([fmt.format(row[key]) if row.get(key) is not None else "-" for _, key, fmt in COLUMNS])
    widths = [max(len(r[i]) for r in cells) for i in range(len(COLUMNS))]
    lines = ["  ".join(c.rjust(w) if i >= 5 else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths)))
             for r in cells]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)


def environment(device: str, bandwidth: Optional[float]) -> dict:
    info = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "torch": torch.__version__, "device": device, "backend": str(igev_ext.backend()),
            "cpu_threads": torch.get_num_threads()}
    if device == "cuda":
        info["device_name"] = torch.cuda.get_device_name()
        info["copy_bandwidth_gbs"] = bandwidth
    return info


def main(device: str = "auto", json_path: Optional[str] = None, quick: bool = False,
         threads: Optional[int] = None) -> int:
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        print("igev bench: --device cuda asked for, but torch sees no CUDA GPU", file=sys.stderr)
        return 2
    if threads is not None:
        torch.set_num_threads(threads)
    bandwidth = copy_bandwidth_gbs(device)
    env = environment(device, bandwidth)
    print(" | ".join(f"{k}: {v:.0f}" if isinstance(v, float) else f"{k}: {v}" for k, v in env.items()))
    rows = run_gwc_volume(device, quick, bandwidth)
    print(format_table(rows))
    if json_path:
        text = json.dumps({"environment": env, "rows": rows}, indent=2)
        if json_path == "-":
            print(text)
        else:
            with open(json_path, "w") as f:
                f.write(text + "\n")
    return 0
