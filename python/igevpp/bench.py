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
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import statistics
import time
from typing import Callable, NamedTuple, Optional, Sequence

import torch
from torch.autograd.profiler import record_function

import igev_ext
from igev_ext import reference

from .extras import Progress, require


def _randn(shape, generator, device, dtype, requires_grad=False):
    return torch.randn(shape, generator=generator).to(device, dtype).requires_grad_(requires_grad)


def _forward_backward(op, inputs, grads_of):
    """A closure running ``op`` forward and backward; returns every input gradient (a tuple: flattening them
    into one tensor for the comparison happens outside the timed call, in :func:`run_case`)."""
    def run():
        outputs = op()
        outputs = outputs if isinstance(outputs, tuple) else (outputs,)
        return tuple(torch.autograd.grad(outputs, inputs, grads_of(outputs)))
    return run


def _fixed_grads(device, dtype):
    """Output gradients drawn once per shape, so every call backpropagates the same values."""
    cache = {}

    def grads_of(outputs):
        key = tuple(tuple(o.shape) for o in outputs)
        if key not in cache:
            generator = torch.Generator().manual_seed(1)
            cache[key] = [_randn(o.shape, generator, device, dtype) for o in outputs]
        return cache[key]
    return grads_of


@dataclasses.dataclass(frozen=True)
class GwcCase:
    """A gwc_volume working point (docs/ops.md §6)."""

    name: str
    batch: int
    channels: int
    height: int
    width: int
    max_disp: int
    num_groups: int
    dtype: torch.dtype
    op = "gwc_volume"
    implementations = {"reference": reference.gwc_volume, "native": igev_ext.gwc_volume}

    def runner(self, implementation: str, backward: bool, device: str) -> Callable[[], torch.Tensor]:
        """A closure running one pass of ``implementation`` on fixed inputs; returns what is compared."""
        op = self.implementations[implementation]
        generator = torch.Generator().manual_seed(0)
        shape = (self.batch, self.channels, self.height, self.width)
        left, right = (_randn(shape, generator, device, self.dtype, backward) for _ in range(2))
        forward = lambda: op(left, right, self.max_disp, self.num_groups)  # noqa: E731
        return _forward_backward(forward, (left, right), _fixed_grads(device, self.dtype)) if backward else forward

    def floor_bytes(self) -> int:
        """Bytes a forward must move at least: both inputs read once, the volume written once."""
        element = torch.empty((), dtype=self.dtype).element_size()
        inputs = 2 * self.batch * self.channels * self.height * self.width
        return element * (inputs + self.batch * self.num_groups * self.max_disp * self.height * self.width)

    def describe(self) -> str:
        return (f"B{self.batch} C{self.channels} {self.height}x{self.width} D{self.max_disp} "
                f"G{self.num_groups}")


@dataclasses.dataclass(frozen=True)
class MultiRangeCase:
    """A multi_range_volumes working point: IGEV++'s ranges (48, 96, 192) and 8 groups."""

    name: str
    batch: int
    channels: int
    height: int
    width: int
    dtype: torch.dtype
    backward: tuple = (False, True)
    ranges: tuple = (48, 96, 192)
    num_groups: int = 8
    op = "multi_range_volumes"
    implementations = {"reference": reference.multi_range_volumes, "native": igev_ext.multi_range_volumes}

    def runner(self, implementation: str, backward: bool, device: str) -> Callable[[], torch.Tensor]:
        op = self.implementations[implementation]
        generator = torch.Generator().manual_seed(0)
        shape = (self.batch, self.channels, self.height, self.width)
        left, right = (_randn(shape, generator, device, self.dtype, backward) for _ in range(2))
        # fp32 weights, as the model's parameters are under autocast.
        weights = [_randn((self.num_groups, self.num_groups, r // self.ranges[0], 1, 1), generator, device,
                          torch.float32, backward) for r in self.ranges[1:]]

        def forward():
            return tuple(op(left, right, weights, self.ranges, self.num_groups))

        if backward:
            return _forward_backward(forward, (left, right, *weights), _fixed_grads(device, self.dtype))
        return forward

    def floor_bytes(self) -> int:
        """Both inputs read once, the three 48-bin volumes written once."""
        element = torch.empty((), dtype=self.dtype).element_size()
        inputs = 2 * self.batch * self.channels * self.height * self.width
        outputs = len(self.ranges) * self.batch * self.num_groups * self.ranges[0] * self.height * self.width
        return element * (inputs + outputs)

    def describe(self) -> str:
        return f"B{self.batch} C{self.channels} {self.height}x{self.width} ranges {'/'.join(map(str, self.ranges))}"


@dataclasses.dataclass(frozen=True)
class LookupCase:
    """IGEV++'s geometry encoding at one working point: construction, then ``iterations`` lookups.
    Forward only is inference (each iteration's features freed before the next, as in the network);
    forward+backward keeps them all, as training does.

    ``corr_mode`` picks the native correlation source ("stored" or "features"); the reference always
    stores it, as the official code does. ``per_iteration``: the encoding is built before the timed
    call, which runs one iteration (forward only).
    """

    name: str
    batch: int
    height: int
    width: int
    iterations: int
    dtype: torch.dtype = torch.float32
    channels: int = 96
    corr_mode: str = "stored"
    per_iteration: bool = False
    backward: tuple = (False, True)
    op = "geometry_lookup"

    def runner(self, implementation: str, backward: bool, device: str) -> Callable[[], torch.Tensor]:
        generator = torch.Generator().manual_seed(0)
        shape = (self.batch, 8, 48, self.height, self.width)
        volumes = [_randn(shape, generator, device, self.dtype, backward) for _ in range(3)]
        features = [_randn((self.batch, self.channels, self.height, self.width), generator, device, self.dtype,
                           backward) for _ in range(2)]
        # A smooth disparity field, as the GRU iterations see it.
        ramp = torch.linspace(2, 0.6 * self.width, self.width).view(1, 1, 1, self.width)
        disp = (ramp + torch.rand((self.batch, 1, self.height, self.width), generator=generator)).to(device)

        def build():
            if implementation == "native":
                return igev_ext.CombinedGeoEncoding(volumes, *features, corr_mode=self.corr_mode)
            return reference.CombinedGeoEncodingVolume(volumes, *features)  # the official structure

        if self.per_iteration:
            encoding = build()
            return lambda: tuple(encoding(disp))

        def forward():  # training: every iteration's features stay alive for the backward
            encoding = build()
            return tuple(f for _ in range(self.iterations) for f in encoding(disp))

        def infer():  # inference: each iteration's features are consumed before the next lookup
            encoding = build()
            for _ in range(self.iterations):
                features_now = tuple(encoding(disp))
            return features_now

        if backward:
            return _forward_backward(forward, (*volumes, *features), _fixed_grads(device, torch.float32))
        return infer

    def floor_bytes(self) -> Optional[int]:
        """No single byte floor: construction and iterations mix reads of different reuse."""
        return None

    def describe(self) -> str:
        work = "1 iteration, built" if self.per_iteration else f"build + {self.iterations} iters"
        return f"B{self.batch} {self.height}x{self.width}, {work}" + (
            ", corr from features" if self.corr_mode == "features" else "")


@dataclasses.dataclass(frozen=True)
class ContextUpsampleCase:
    """The convex x4 upsampling of one GRU iteration's disparity (docs/ops.md §5), at 1/4 resolution HxW."""

    name: str
    batch: int
    height: int
    width: int
    dtype: torch.dtype = torch.float32
    backward: tuple = (False, True)
    op = "context_upsample"
    implementations = {"reference": reference.context_upsample, "native": igev_ext.context_upsample}

    def runner(self, implementation: str, backward: bool, device: str) -> Callable[[], torch.Tensor]:
        op = self.implementations[implementation]
        generator = torch.Generator().manual_seed(0)
        disp = _randn((self.batch, 1, self.height, self.width), generator, device, self.dtype, backward)
        logits = torch.randn((self.batch, 9, 4 * self.height, 4 * self.width), generator=generator)
        weights = torch.softmax(logits, 1).to(device, self.dtype).requires_grad_(backward)
        forward = lambda: op(disp, weights)  # noqa: E731
        return _forward_backward(forward, (disp, weights), _fixed_grads(device, self.dtype)) if backward else forward

    def floor_bytes(self) -> int:
        """The weights and the coarse disparity read once, the fine disparity written once."""
        element = torch.empty((), dtype=self.dtype).element_size()
        return element * self.batch * self.height * self.width * (1 + 9 * 16 + 16)

    def describe(self) -> str:
        return f"B{self.batch} {self.height}x{self.width} -> {4 * self.height}x{4 * self.width}"


@dataclasses.dataclass(frozen=True)
class ModelCase:
    """A whole network, native ops against the reference ops: inference (``test_mode``, no grad) or a
    training step (train-mode forward, the official sequence loss on a random ground truth, backward).

    Both backends start from the same weights; the compared result is the final disparity (inference)
    or the loss (training step).
    """

    name: str
    model: str  # a name of igevpp.registry.MODELS
    batch: int
    height: int
    width: int
    iters: int
    train_step: bool = False
    dtype: torch.dtype = torch.float32  # the networks' precision_dtype (autocast when not fp32)
    captured: bool = False  # native inference replayed as one CUDA graph (igevpp.compile_for_inference)
    op = "network"

    @property
    def backward(self) -> tuple:
        return (self.train_step,)

    def runner(self, implementation: str, backward: bool, device: str) -> Callable[[], torch.Tensor]:
        return self.build(implementation, device)[1]

    def build(self, implementation: str, device: str):
        """``(network, call)``: the network and the benchmarked call (an inference or a training step,
        its loss and backward in profiler ranges named "loss" and "backward")."""
        from .registry import MODELS
        from .train import sequence_loss, training_convolutions

        torch.manual_seed(0)
        precision = {"mixed_precision": self.dtype != torch.float32,
                     "precision_dtype": str(self.dtype).replace("torch.", "")}
        spec = MODELS[self.model]
        network = spec.cls(backend=implementation, **precision)
        network = network.to(device).train(self.train_step)
        generator = torch.Generator().manual_seed(0)
        shape = (self.batch, 3, self.height, self.width)
        left, right = (torch.rand(shape, generator=generator).to(device) * 255 for _ in range(2))
        if not self.train_step:
            if self.captured and implementation == "native":
                from .inference import compile_for_inference
                captured = compile_for_inference(network, shape, self.iters)
                return network, lambda: captured(left, right)

            def infer():
                with torch.no_grad():
                    return network(left, right, iters=self.iters, test_mode=True)
            return network, infer
        disp_gt = (torch.rand((self.batch, 1, self.height, self.width), generator=generator) * 64).to(device)
        valid = torch.ones_like(disp_gt)
        limits, max_disp = spec.train.gt_limits["sceneflow"]

        def step():
            network.zero_grad(set_to_none=True)
            with training_convolutions(torch.device(device).type, precision["precision_dtype"]):
                init_disps, iter_preds = network(left, right, iters=self.iters)
                with record_function("loss"):
                    loss, _ = sequence_loss(init_disps, iter_preds, disp_gt, valid, spec.train.init_weights, limits,
                                            max_disp)
                with record_function("backward"):
                    loss.backward()
            return loss.detach()
        return network, step

    def floor_bytes(self) -> Optional[int]:
        return None

    def describe(self) -> str:
        """The network and its input (the table's pass column says inference or training step)."""
        return f"{self.model} B{self.batch} {self.height}x{self.width}, {self.iters} iters" + (
            ", CUDA graph" if self.captured else "")

    def title(self) -> str:
        """:meth:`describe` and the work (training step or inference), for headings outside the table."""
        return f"{self.describe()}, {'train step' if self.train_step else 'inference'}"


SWEEPS = ("quick", "default", "full")
OPS = ("gwc_volume", "multi_range_volumes", "geometry_lookup", "context_upsample", "network")  # --ops names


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
    """The benchmarked (op, working point) pairs of ``sweep`` for ``device``.

    Args:
        device: ``"cpu"`` or ``"cuda"``.
        sweep: ``"quick"`` (small shapes: CI's smoke run), ``"default"`` (every op at the networks'
            working points: kitti on the CPU; training, kitti and Middlebury-F on CUDA) or ``"full"``
            (those, plus small shapes on the CPU and the whole networks).
    """
    if sweep not in SWEEPS:
        raise ValueError(f"cases: sweep must be one of {', '.join(SWEEPS)}, got {sweep!r}")
    if sweep == "quick":
        return [GwcCase("small", 2, 32, 16, 64, 48, 8, torch.float32),
                MultiRangeCase("small", 2, 32, 16, 64, torch.float32),
                LookupCase("small", 1, 16, 48, 2),
                ModelCase("small", "rt-igev", 1, 64, 128, 2)]
    full = sweep == "full"
    if device == "cpu":
        return ([GwcCase("small", 2, 32, 16, 64, 48, 8, torch.float32)] if full else []) + [
            GwcCase("kitti", 1, 96, 96, 312, 192, 8, torch.float32),
            MultiRangeCase("kitti", 1, 96, 96, 312, torch.float32),
            LookupCase("kitti", 1, 96, 312, 32),
            LookupCase("kitti", 1, 96, 312, 1, per_iteration=True, backward=(False,)),
            ContextUpsampleCase("kitti", 1, 96, 312),
        ] + ([ModelCase("small", "igev++", 1, 128, 256, 4), ModelCase("small", "rt-igev", 1, 128, 256, 4),
              ModelCase("small", "igev-stereo", 1, 128, 256, 4),
              ModelCase("small", "igev++", 1, 128, 256, 4, train_step=True),
              ModelCase("small", "igev-stereo", 1, 128, 256, 4, train_step=True)] if full else [])
    networks = [ModelCase("train", "igev++", 8, 256, 768, 22, train_step=True, dtype=torch.bfloat16),
                ModelCase("train", "igev-stereo", 8, 320, 736, 22, train_step=True, dtype=torch.bfloat16),
                ModelCase("kitti", "igev++", 1, 384, 1248, 16), ModelCase("kitti", "rt-igev", 1, 384, 1248, 6),
                ModelCase("kitti", "igev-stereo", 1, 384, 1248, 16),
                ModelCase("kitti", "igev++", 1, 384, 1248, 16, captured=True),
                ModelCase("kitti", "rt-igev", 1, 384, 1248, 6, captured=True),
                ModelCase("kitti", "igev-stereo", 1, 384, 1248, 16, captured=True),
                ModelCase("middlebury-F", "igev++", 1, 1984, 2880, 32)]
    lookups = [LookupCase("train", 8, 64, 192, 22), LookupCase("train", 8, 64, 192, 22, torch.bfloat16),
               LookupCase("kitti", 1, 96, 312, 32, backward=(False,)),
               LookupCase("kitti", 1, 96, 312, 1, per_iteration=True, backward=(False,)),
               LookupCase("middlebury-F", 1, 496, 720, 1, corr_mode="features", backward=(False,))]
    native_lookup = ("geo_volume_lookup", device) in igev_ext.backend().kernels
    return [
        GwcCase("train", 8, 96, 64, 192, 192, 8, torch.float32),
        GwcCase("train", 8, 96, 64, 192, 192, 8, torch.bfloat16),
        GwcCase("kitti", 1, 96, 96, 312, 192, 8, torch.float32),
        MultiRangeCase("train", 8, 96, 64, 192, torch.float32),
        MultiRangeCase("train", 8, 96, 64, 192, torch.bfloat16),
        MultiRangeCase("middlebury-F", 1, 96, 496, 720, torch.float32, backward=(False,)),
        ContextUpsampleCase("train", 8, 64, 192),
    ] + (lookups + (networks if full else []) if native_lookup else [])  # without CUDA lookup kernels: nothing to compare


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


def saved_for_backward(fn: Callable[[], object], exclude=(), where: Callable[[], object] = lambda: None):
    """``(fn's result, {where(): bytes})``: the tensors autograd saves while ``fn`` runs, each storage
    counted once, under what ``where()`` returns when it is first saved; storages of ``exclude``
    (the parameters, say) left out."""
    skip = {t.untyped_storage().data_ptr() for t in exclude}
    seen, totals = set(), {}

    def pack(tensor):
        storage = tensor.untyped_storage()
        key = (storage.data_ptr(), storage.nbytes())
        if key not in seen and key[0] not in skip:
            seen.add(key)
            place = where()
            totals[place] = totals.get(place, 0) + key[1]
        return tensor

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda tensor: tensor):
        result = fn()
    return result, totals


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


def _measure_interleaved(case, backward: bool, row: dict, timing: Timing) -> dict:
    """CPU: both sides timed in turn (:func:`time_interleaved_ms` as ``timing`` says); no peak memory. Returns
    their results."""
    fns = {implementation: case.runner(implementation, backward, "cpu") for implementation in ("reference", "native")}
    times, results = time_interleaved_ms(fns, min_reps=timing.min_rounds,
                                         once=("reference",) if timing.slow_reference_once else ())
    for implementation, ms in times.items():
        row[f"{implementation}_peak_mib"], row[f"{implementation}_ms"] = None, ms
    return {implementation: _flat(result) for implementation, result in results.items()}


def _measure_each(case, backward: bool, device: str, row: dict) -> dict:
    """One side after the other (only one side's memory alive at a time): peak memory, time and result of each;
    a side that runs out of memory is noted in the row and left out of the results."""
    results = {}
    for implementation in ("reference", "native"):
        try:
            fn = case.runner(implementation, backward, device)
            # a captured graph holds its memory from capture on: a replay's peak would read as ~0
            measured = not (getattr(case, "captured", False) and implementation == "native")
            row[f"{implementation}_peak_mib"] = peak_mib(fn, device) if measured else None
            row[f"{implementation}_ms"] = time_ms(fn, device)
            results[implementation] = _flat(fn())
        except torch.cuda.OutOfMemoryError:  # a row, not the end of the run: the other side may fit
            row["note"] = f"{implementation}: out of memory"
        fn = None
        if device == "cuda":
            torch.cuda.empty_cache()
    return results


def passes(case) -> list:
    """``[(backward, label)]``: the passes ``case`` is timed in (``fwd``/``fwd+bwd``; ``infer``/``step`` for networks)."""
    labels = ("step", "infer") if case.op == "network" else ("fwd+bwd", "fwd")
    return [(backward, labels[0] if backward else labels[1]) for backward in getattr(case, "backward", (False, True))]


def _row_head(case, label: str) -> dict:
    return {"op": case.op, "case": case.name, "shape": case.describe(),
            "dtype": str(case.dtype).replace("torch.", ""), "pass": label}


def run_case(case, device: str, bandwidth: Optional[float], timing: Timing = TIMINGS["full"]):
    """Times ``case`` in each of its :func:`passes`; yields one row per pass as it finishes.

    Args:
        case: A case of :func:`cases`.
        device: ``"cpu"`` or ``"cuda"``.
        bandwidth: The copy bandwidth in GB/s (CUDA: the byte floors), or ``None``.
        timing: CPU: how the sides are timed (:data:`TIMINGS`).

    Yields:
        dict: ``op``, ``case``, ``shape``, ``dtype``, ``pass``, ``reference_ms``, ``native_ms``, ``speedup``,
        ``reference_peak_mib``/``native_peak_mib``/``memory_ratio`` (CUDA), ``max_abs_err``, ``floor_ms`` and
        ``native_over_floor`` (CUDA forwards) or ``note``.
    """
    for backward, label in passes(case):
        row = _row_head(case, label)
        results = _measure_interleaved(case, backward, row, timing) if device == "cpu" else _measure_each(
            case, backward, device, row)
        if len(results) < 2:
            yield row
            continue
        row["speedup"] = row["reference_ms"] / row["native_ms"]
        if row["reference_peak_mib"] is not None and row["native_peak_mib"] is not None:
            row["memory_ratio"] = row["native_peak_mib"] / row["reference_peak_mib"]
        row["max_abs_err"] = (results["native"].double() - results["reference"].double()).abs().max().item()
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


COLUMNS = [
    Column("op", "op", "{}"), Column("case", "case", "{}"), Column("shape", "shape", "{}"),
    Column("dtype", "dtype", "{}"), Column("pass", "pass", "{}"),
    Column("ref ms", "reference_ms", "{:.3f}", 9), Column("native ms", "native_ms", "{:.3f}", 9),
    Column("speedup", "speedup", "{:.1f}x", 6), Column("ref MiB", "reference_peak_mib", "{:.0f}", 5, True),
    Column("native MiB", "native_peak_mib", "{:.0f}", 5, True), Column("mem ratio", "memory_ratio", "{:.2f}", 4, True),
    Column("max |err|", "max_abs_err", "{:.1e}", 7), Column("floor ms", "floor_ms", "{:.3f}", 7, True),
    Column("x floor", "native_over_floor", "{:.2f}", 5, True), Column("note", "note", "{}", 0, True),
]
_TEXT_COLUMNS = 5  # op, case, shape, dtype, pass: left-aligned, the rest right-aligned


class Table:
    """The printed table, a row at a time: column widths fixed up front from the cases to run, so each row is
    printed as it finishes (the CPU table, without the CUDA-only columns, fits 120 characters).

    Args:
        selected: The cases that will be run.
        device: ``"cpu"`` drops the CUDA-only columns (peak memory, byte floor, notes).
    """

    def __init__(self, selected: Sequence, device: str):
        self.columns = [c for c in COLUMNS if device == "cuda" or not c.cuda_only]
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
            "torch": torch.__version__, "device": device, "backend": str(igev_ext.backend()),
            "cpu_threads": torch.get_num_threads()}
    if device == "cuda":
        info["device_name"] = torch.cuda.get_device_name()
        info["copy_bandwidth_gbs"] = bandwidth
    return info


def _write_json(path: str, report: dict) -> None:
    with open(path, "w") as f:
        f.write(json.dumps(report, indent=2) + "\n")


def main(device: str = "auto", json_path: Optional[str] = None, sweep: str = "default",
         threads: Optional[int] = None, ops: Optional[Sequence[str]] = None, plot: Optional[str] = None) -> int:
    """``igev bench``: see ``igev bench --help``. Returns the exit status.

    Args:
        device: ``"auto"`` (CUDA when available), ``"cpu"`` or ``"cuda"``.
        json_path: Also write the rows as JSON here (rewritten after every case; ``"-"``: stdout at the end).
        sweep: ``"quick"``, ``"default"`` or ``"full"`` (:func:`cases`).
        threads: CPU threads (``torch.set_num_threads``), at least 1.
        ops: Only the cases of these ops (:data:`OPS`).
        plot: Also draw the speed-up and memory chart here (:func:`igevpp.figures.save_bench_chart`).

    Raises:
        UsageError: A bad argument (checked before anything runs), or CUDA asked for without a GPU.
        igevpp.extras.MissingExtraError: ``plot`` without matplotlib.
    """
    from .demo import UsageError, check_output_path

    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise UsageError("--device cuda asked for, but torch sees no CUDA GPU")
    if threads is not None and threads < 1:
        raise UsageError(f"--threads must be an int >= 1, got {threads}")
    unknown = sorted(set(ops or ()) - set(OPS))
    if unknown:
        raise UsageError(f"--ops: unknown op {', '.join(unknown)} (choose from {', '.join(OPS)})")
    selected = [case for case in cases(device, sweep) if not ops or case.op in ops]
    if not selected:
        offered = sorted({case.op for case in cases(device, sweep)})
        raise UsageError(f"--ops {' '.join(ops)}: the {sweep} sweep has no case of these ops on {device} (it has "
                         f"{', '.join(offered)})")
    if json_path and json_path != "-":
        check_output_path(json_path, "--json")
    if plot:
        check_output_path(plot, "--plot")
        require("matplotlib.figure", "--plot")  # fails now, not after minutes of benchmarks
    if threads is not None:
        torch.set_num_threads(threads)
    bandwidth = copy_bandwidth_gbs(device)
    env = dict(environment(device, bandwidth), sweep=sweep)
    print(" | ".join(f"{k}: {v:.0f}" if isinstance(v, float) else f"{k}: {v}" for k, v in env.items()), flush=True)
    table = Table(selected, device)
    if device == "cpu":
        print("(CPU: no peak-memory or byte-floor columns; both are measured on CUDA only)")
    rows = []
    with Progress(sum(len(passes(case)) for case in selected), "igev bench") as progress:
        progress.write(table.header())
        for case in selected:
            progress.status(f"{case.op} {case.name}")
            for row in run_case(case, device, bandwidth, TIMINGS[sweep]):
                rows.append(row)
                progress.write(table.row(row))
                progress.step()
            if json_path and json_path != "-":  # rewritten after every case: a run cut short keeps its rows
                _write_json(json_path, {"environment": env, "rows": rows})
    if json_path == "-":
        print(json.dumps({"environment": env, "rows": rows}, indent=2))
    if plot:
        from .figures import save_bench_chart

        where = env.get("device_name") or f"{env['cpu_threads']} threads"
        save_bench_chart(plot, rows, f"igev bench, native vs reference: {device} ({where}), {sweep} sweep, {env['date']}")
        print(f"wrote {plot}")
    return 0
