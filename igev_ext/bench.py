"""Benchmarks of the ops: native kernels against the pure-torch reference, side by side.

Every row times one op, case and pass (forward, forward+backward) for both
implementations on the same inputs in the same run, and reports the speed-up,
peak memory (CUDA) and the largest difference between the two results. On CUDA,
forward rows also give the byte floor: inputs read once plus output written once
at the device-to-device copy bandwidth measured in this run, and each side is
event-timed on its own (one side's memory alive at a time); on the CPU the two
sides are called in turn, so a drifting machine slows both: rounds within a 2 s
budget after a warm-up round, at least three in the full sweep, at least one in
the default and quick ones, where a reference call of more than 2 s is timed once
(:data:`TIMINGS`).

With ``compiled``, a third side joins each row: ``torch.compile`` of the reference (the official
formulation), the anchor a user would try instead of the kernels; it is called once (compiled) before
it is measured, and its row gives native's speed-up over it.

The working points are each op's (``bench_cases`` of its :class:`~igev_ext._registry.OpSpec`, classes of
:class:`OpCase`); :func:`cases` gathers them. ``igev bench`` (igevpp.bench) adds the networks' rows and the
command line.
"""

from __future__ import annotations

import datetime
import statistics
import time
from typing import Callable, NamedTuple, Optional, Sequence

import torch

from . import _backend
from ._registry import OPS


def randn(shape, generator, device, dtype, requires_grad=False):
    """Standard normal values drawn on the CPU from ``generator`` (the same on every device)."""
    return torch.randn(shape, generator=generator).to(device, dtype).requires_grad_(requires_grad)


def forward_backward(op, inputs, grads_of):
    """A closure running ``op`` forward and backward; returns every input gradient (a tuple: flattening them
    into one tensor for the comparison happens outside the timed call, in :func:`run_case`)."""
    def run():
        outputs = op()
        outputs = outputs if isinstance(outputs, tuple) else (outputs,)
        return tuple(torch.autograd.grad(outputs, inputs, grads_of(outputs)))
    return run


def fixed_grads(device, dtype):
    """Output gradients drawn once per shape, so every call backpropagates the same values."""
    cache = {}

    def grads_of(outputs):
        key = tuple(tuple(o.shape) for o in outputs)
        if key not in cache:
            generator = torch.Generator().manual_seed(1)
            cache[key] = [randn(o.shape, generator, device, dtype) for o in outputs]
        return cache[key]
    return grads_of


IMPLEMENTATIONS = ("reference", "native", "compiled")  # the sides, in the order each row measures them


def compiled_if(implementation: str, forward: Callable[[], object]) -> Callable[[], object]:
    """``forward`` under ``torch.compile`` (default mode, static shapes) for the ``"compiled"`` side: the
    reference's forward, its backward through AOTAutograd as a compiled network would run it."""
    if implementation not in IMPLEMENTATIONS:
        raise ValueError(f"implementation must be one of {', '.join(IMPLEMENTATIONS)}, got {implementation!r}")
    return torch.compile(forward, dynamic=False) if implementation == "compiled" else forward


class OpCase:
    """The machinery of an op's working point (a frozen dataclass of its sizes, with ``name``, ``batch``,
    ``height``, ``width``, ``dtype`` and the class attribute ``op``): its :meth:`arguments` run through the op's
    public wrapper (``"native"``), its reference (``"reference"``) or the reference under ``torch.compile``
    (``"compiled"``)."""

    labels = ("fwd+bwd", "fwd")  # the table's pass column, with and without the backward

    def arguments(self, generator, device: str, backward: bool) -> tuple:
        """``(arguments of the op, the differentiated tensors among them)`` drawn from ``generator``."""
        raise NotImplementedError

    def runner(self, implementation: str, backward: bool, device: str) -> Callable[[], object]:
        """A closure running one pass of ``implementation`` on fixed inputs; returns what is compared."""
        spec = OPS[self.op]
        op = spec.op if implementation == "native" else spec.reference
        arguments, leaves = self.arguments(torch.Generator().manual_seed(0), device, backward)
        forward = compiled_if(implementation, lambda: op(*arguments))
        return forward_backward(forward, leaves, fixed_grads(device, self.grad_dtype())) if backward else forward

    def grad_dtype(self) -> torch.dtype:
        """The dtype of the output gradients the backward gets."""
        return self.dtype

    def features(self, generator, device: str, backward: bool, count: int = 2) -> list:
        """``count`` feature maps ``[B, C, H, W]`` in the case's dtype."""
        shape = (self.batch, self.channels, self.height, self.width)
        return [randn(shape, generator, device, self.dtype, backward) for _ in range(count)]

    def floor_bytes(self) -> Optional[int]:
        """Bytes a forward must move at least; ``None`` where no single floor applies."""
        return None


SWEEPS = ("quick", "default", "full")


class Timing(NamedTuple):
    """How a sweep times the CPU sides (:func:`time_interleaved_ms`).

    Attributes:
        min_rounds: The fewest timed rounds after the warm-up round.
        slow_reference_once: A reference call that outlasts the 2 s budget is timed by its first call and not
            repeated. Its one-time costs are within its call-to-call noise (kitti forward+backward on this
            2-core machine with other jobs running, first call then two more: gwc 49.2 s / 33.7 / 48.6, multi-range 45.7 / 48.9 / 46.0,
            lookups 26.6 / 23.8 / 19.9 s), while the native side's first call is 3-4x its later ones (gwc
            1.1 s / 0.31, lookups 10.2 / 2.8 s), so the native side keeps its warm-up. The reference's kitti
            backwards take 10-20 s each on a quiet machine (benchmarks/results/2026-12-18-cpu-session7/): a
            warm-up and three rounds of them would take the default run past 3 minutes.
    """

    min_rounds: int
    slow_reference_once: bool


TIMINGS = {"quick": Timing(1, True), "default": Timing(1, True), "full": Timing(3, False)}


def cases(device: str, sweep: str = "default") -> list:
    """The benchmarked (op, working point) pairs of ``sweep`` for ``device``, every op's in turn.

    Args:
        device: ``"cpu"`` or ``"cuda"``.
        sweep: ``"quick"`` (small shapes: CI's smoke run), ``"default"`` (every op at the networks'
            working points: kitti on the CPU; training, kitti and Middlebury-F on CUDA) or ``"full"``
            (those, plus small shapes on the CPU).
    """
    if sweep not in SWEEPS:
        raise ValueError(f"cases: sweep must be one of {', '.join(SWEEPS)}, got {sweep!r}")
    return [case for spec in OPS.values() if spec.bench_cases for case in spec.bench_cases(device, sweep)]


def benchmarked_ops() -> tuple:
    """The ops with working points, in order."""
    return tuple(name for name, spec in OPS.items() if spec.bench_cases)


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


def time_interleaved_ms(fns: dict, budget_s: float = 2.0, max_reps: int = 50, min_reps: int = 3,
                        once: Sequence[str] = ()) -> tuple:
    """CPU: the median wall time in ms of each callable in ``fns``, called in turn (one call of each per round,
    after a warm-up round), so that a machine whose speed drifts, as a shared 2-core VM does by up to 2x
    within minutes, slows every side alike and their ratio holds.

    Args:
        fns: ``{name: callable}``.
        budget_s: Rounds fill about this many seconds (one round's time from the warm-up round) ...
        max_reps, min_reps: ... within these bounds.
        once: Names whose warm-up call, when it outlasts ``budget_s``, is their one sample (they are not
            called again; :class:`Timing`).

    Returns:
        tuple: ``{name: median ms}`` and ``{name: what its last call returned}`` (so the caller compares
        results without another call of the slow side).
    """
    results, first = {}, {}
    for name, fn in fns.items():
        start = time.perf_counter()
        results[name] = fn()
        first[name] = time.perf_counter() - start
    timed = {name for name in once if first[name] > budget_s}
    samples = {name: [first[name] * 1e3] if name in timed else [] for name in fns}
    others = {name: fn for name, fn in fns.items() if name not in timed}
    round_s = sum(first[name] for name in others)
    rounds = max(min_reps, min(max_reps, int(budget_s / max(round_s, 1e-6)))) if others else 0
    for _ in range(rounds):
        for name, fn in others.items():
            results[name] = None  # the previous result freed before the call, as a lone call would run
            start = time.perf_counter()
            results[name] = fn()
            samples[name].append((time.perf_counter() - start) * 1e3)
    return {name: statistics.median(times) for name, times in samples.items()}, results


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


def _flat(result) -> torch.Tensor:
    parts = result if isinstance(result, tuple) else (result,)
    return torch.cat([p.detach().flatten() for p in parts])


def _max_abs_err(got: torch.Tensor, want: torch.Tensor) -> float:
    return (got.double() - want.double()).abs().max().item()


def _sides(compiled: bool) -> tuple:
    return IMPLEMENTATIONS if compiled else IMPLEMENTATIONS[:2]


def _measure_interleaved(case, backward: bool, row: dict, timing: Timing, sides: tuple) -> dict:
    """CPU: the sides timed in turn (:func:`time_interleaved_ms` as ``timing`` says; the compiled one after
    its compiling call); no peak memory. Returns their results."""
    fns = {implementation: case.runner(implementation, backward, "cpu") for implementation in sides}
    if "compiled" in fns:
        fns["compiled"]()
    times, results = time_interleaved_ms(fns, min_reps=timing.min_rounds,
                                         once=("reference",) if timing.slow_reference_once else ())
    for implementation, ms in times.items():
        row[f"{implementation}_peak_mib"], row[f"{implementation}_ms"] = None, ms
    return {implementation: _flat(result) for implementation, result in results.items()}


def _measure_each(case, backward: bool, device: str, row: dict, sides: tuple) -> dict:
    """One side after the other (only one side's memory alive at a time): peak memory, time and result of each
    (the compiled side after its compiling call); a side that runs out of memory is noted in the row and left
    out of the results."""
    results = {}
    for implementation in sides:
        try:
            fn = case.runner(implementation, backward, device)
            if implementation == "compiled":
                fn()
            # a captured graph holds its memory from capture on: a replay's peak would read as ~0
            measured = not (getattr(case, "captured", False) and implementation == "native")
            row[f"{implementation}_peak_mib"] = peak_mib(fn, device) if measured else None
            row[f"{implementation}_ms"] = time_ms(fn, device)
            results[implementation] = _flat(fn())
        except torch.cuda.OutOfMemoryError:  # a row, not the end of the run: the other side may fit
            row["note"] = "; ".join(filter(None, (row.get("note"), f"{implementation}: out of memory")))
        fn = None
        if device == "cuda":
            torch.cuda.empty_cache()
    return results


def passes(case) -> list:
    """``[(backward, label)]``: the passes ``case`` is timed in (``fwd``/``fwd+bwd``; ``infer``/``step`` for networks)."""
    labels = case.labels
    return [(backward, labels[0] if backward else labels[1]) for backward in getattr(case, "backward", (False, True))]


def dtype_name(dtype: torch.dtype) -> str:
    """A dtype as the table's dtype column names it (``torch.bfloat16``: ``"bfloat16"``)."""
    return str(dtype).replace("torch.", "")


def _row_head(case, label: str) -> dict:
    return {"op": case.op, "case": case.name, "shape": case.describe(), "dtype": dtype_name(case.dtype),
            "pass": label}


def run_case(case, device: str, bandwidth: Optional[float], timing: Timing = TIMINGS["full"],
             compiled: bool = False, labels: Optional[Sequence[str]] = None):
    """Times ``case`` in each of its :func:`passes`; yields one row per pass as it finishes.

    Args:
        case: A case of :func:`cases`.
        device: ``"cpu"`` or ``"cuda"``.
        bandwidth: The copy bandwidth in GB/s (CUDA: the byte floors), or ``None``.
        timing: CPU: how the sides are timed (:data:`TIMINGS`).
        compiled: Also time ``torch.compile`` of the reference, for an op's case (``compiled_ms``,
            ``compiled_peak_mib``, ``speedup_over_compiled``, ``compiled_max_abs_err`` against the reference).
        labels: Only the passes of these labels (default: every pass).

    Yields:
        dict: ``op``, ``case``, ``shape``, ``dtype``, ``pass``, ``reference_ms``, ``native_ms``, ``speedup``,
        ``reference_peak_mib``/``native_peak_mib``/``memory_ratio`` (CUDA), ``max_abs_err``, ``floor_ms`` and
        ``native_over_floor`` (CUDA forwards) or ``note``.
    """
    sides = _sides(compiled and isinstance(case, OpCase))  # the networks' cases (igevpp.bench) have two
    for backward, label in passes(case):
        if labels is not None and label not in labels:
            continue
        row = _row_head(case, label)
        results = _measure_interleaved(case, backward, row, timing, sides) if device == "cpu" else _measure_each(
            case, backward, device, row, sides)
        if "compiled" in results and "native" in results:
            row["speedup_over_compiled"] = row["compiled_ms"] / row["native_ms"]
        if "compiled" in results and "reference" in results:
            row["compiled_max_abs_err"] = _max_abs_err(results["compiled"], results["reference"])
        if "native" not in results or "reference" not in results:
            yield row
            continue
        row["speedup"] = row["reference_ms"] / row["native_ms"]
        if row["reference_peak_mib"] is not None and row["native_peak_mib"] is not None:
            row["memory_ratio"] = row["native_peak_mib"] / row["reference_peak_mib"]
        row["max_abs_err"] = _max_abs_err(results["native"], results["reference"])
        if bandwidth is not None and not backward and case.floor_bytes() is not None:
            row["floor_ms"] = case.floor_bytes() / (bandwidth * 1e9) * 1e3
            row["native_over_floor"] = row["native_ms"] / row["floor_ms"]
        del results
        if device == "cuda":
            torch.cuda.empty_cache()
        yield row


class Column(NamedTuple):
    header: str
    key: str
    format: str
    width: int = 0  # numbers: the widest value expected (text columns fit their cases)
    cuda_only: bool = False  # peak memory and byte floors are measured on CUDA only
    compiled_only: bool = False  # the torch.compile side's columns, where it is measured


COLUMNS = [
    Column("op", "op", "{}"), Column("case", "case", "{}"), Column("shape", "shape", "{}"),
    Column("dtype", "dtype", "{}"), Column("pass", "pass", "{}"),
    Column("ref ms", "reference_ms", "{:.3f}", 9), Column("native ms", "native_ms", "{:.3f}", 9),
    Column("speedup", "speedup", "{:.1f}x", 6), Column("ref MiB", "reference_peak_mib", "{:.0f}", 5, True),
    Column("native MiB", "native_peak_mib", "{:.0f}", 5, True), Column("mem ratio", "memory_ratio", "{:.2f}", 4, True),
    Column("max |err|", "max_abs_err", "{:.1e}", 7), Column("floor ms", "floor_ms", "{:.3f}", 7, True),
    Column("x floor", "native_over_floor", "{:.2f}", 5, True),
    Column("compiled ms", "compiled_ms", "{:.3f}", 9, compiled_only=True),
    Column("vs compiled", "speedup_over_compiled", "{:.1f}x", 6, compiled_only=True),
    Column("note", "note", "{}", 0, True),
]
_TEXT_COLUMNS = 5  # op, case, shape, dtype, pass: left-aligned, the rest right-aligned


class Table:
    """The printed table, a row at a time: column widths fixed up front from the cases to run, so each row is
    printed as it finishes (the CPU table, without the CUDA-only columns, fits 120 characters).

    Args:
        selected: The cases that will be run.
        device: ``"cpu"`` drops the CUDA-only columns (peak memory, byte floor, notes).
        compiled: Whether the rows have the ``torch.compile`` side (its time and native's speed-up over it).
    """

    def __init__(self, selected: Sequence, device: str, compiled: bool = False):
        self.columns = [c for c in COLUMNS
                        if (device == "cuda" or not c.cuda_only) and (compiled or not c.compiled_only)]
        heads = [_row_head(case, label) for case in selected for _, label in passes(case)]
        self.widths = [max([len(c.header), c.width] + [len(str(h[c.key])) for h in heads if c.key in h])
                       for c in self.columns]

    def line(self, cells: Sequence[str]) -> str:
        return "  ".join(cell.ljust(width) if i < _TEXT_COLUMNS else cell.rjust(width)
                         for i, (cell, width) in enumerate(zip(cells, self.widths))).rstrip()

    def header(self) -> str:
        head = self.line([c.header for c in self.columns])
        return head + "\n" + "-" * len(head)

    def row(self, row: dict) -> str:
        return self.line([c.format.format(row[c.key]) if row.get(c.key) is not None else "-" for c in self.columns])


def environment(device: str, bandwidth: Optional[float]) -> dict:
    info = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "torch": torch.__version__, "device": device, "backend": str(_backend.backend()),
            "cpu_threads": torch.get_num_threads()}
    if device == "cuda":
        info["device_name"] = torch.cuda.get_device_name()
        info["copy_bandwidth_gbs"] = bandwidth
    return info
