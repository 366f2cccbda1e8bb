"""``igev bench``: the ops' benchmarks of :mod:`igev_ext.bench` (native kernels against the pure-torch
reference, side by side, at every op's working points) and the whole networks' rows (:class:`ModelCase`),
with the command line's checks, table, JSON and chart.
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Callable, Optional, Sequence

import torch
from torch.autograd.profiler import record_function

import igev_ext
from igev_ext import bench as op_bench
from igev_ext.bench import TIMINGS, Table, copy_bandwidth_gbs, dtype_name, environment, passes, run_case

from .extras import Progress, require


@dataclasses.dataclass(frozen=True)
class ModelCase:
    """A whole network, native ops against the reference ops: inference (``test_mode``, no grad) or a
    training step (train-mode forward with the batch norms frozen, the official sequence loss on a random
    ground truth, backward, in :func:`igevpp.training.training_convolutions`: the official recipe's step).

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
    # native inference: "eager", replayed as one CUDA graph (igevpp.compile_for_inference), or "torch.compile"
    # (the whole network, fullgraph, mode "reduce-overhead": inductor's kernels replayed as CUDA graphs)
    mode: str = "eager"
    op = "network"
    labels = ("step", "infer")
    modes = ("eager", "CUDA graph", "torch.compile")

    def __post_init__(self):
        if self.mode not in self.modes:
            raise ValueError(f"ModelCase: mode must be one of {', '.join(self.modes)}, got {self.mode!r}")
        if self.mode != "eager" and self.train_step:
            raise ValueError(f"ModelCase: mode {self.mode!r} is for inference, not a training step")

    @property
    def captured(self) -> bool:
        """Native inference runs as recorded graphs, which hold their memory from recording on (no peak)."""
        return self.mode != "eager"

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
                     "precision_dtype": dtype_name(self.dtype)}
        spec = MODELS[self.model]
        network = spec.cls(backend=implementation, **precision)
        network = network.to(device).train(self.train_step)
        if self.train_step:
            network.freeze_bn()  # as the official train_stereo.py and igev train
        generator = torch.Generator().manual_seed(0)
        shape = (self.batch, 3, self.height, self.width)
        left, right = (torch.rand(shape, generator=generator).to(device) * 255 for _ in range(2))
        if not self.train_step:
            if self.mode == "CUDA graph" and implementation == "native":
                from .inference import compile_for_inference
                captured = compile_for_inference(network, shape, self.iters)
                return network, lambda: captured(left, right)
            if self.mode == "torch.compile" and implementation == "native":
                compiled = torch.compile(network, mode="reduce-overhead", fullgraph=True, dynamic=False)

                def infer_compiled():
                    with torch.no_grad():  # a clone: the next replay overwrites the graph's output
                        return compiled(left, right, iters=self.iters, test_mode=True).clone()
                for _ in range(3):  # compiles, then records the graphs after warm-up calls
                    infer_compiled()
                return network, infer_compiled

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
            f", {self.mode}" if self.captured else "")

    def title(self) -> str:
        """:meth:`describe` and the work (training step or inference), for headings outside the table."""
        return f"{self.describe()}, {'train step' if self.train_step else 'inference'}"


OPS = (*op_bench.benchmarked_ops(), "network")  # --ops names


def cases(device: str, sweep: str = "default") -> list:
    """The benchmarked (op, working point) pairs of ``sweep`` for ``device``: every op's
    (:func:`igev_ext.bench.cases`), then the networks'.

    Args:
        device: ``"cpu"`` or ``"cuda"``.
        sweep: ``"quick"`` (small shapes: CI's smoke run), ``"default"`` (every op at the networks'
            working points: kitti on the CPU; training, kitti and Middlebury-F on CUDA) or ``"full"``
            (those, plus small shapes on the CPU and the whole networks).
    """
    ops = op_bench.cases(device, sweep)
    if sweep == "quick":
        return ops + [ModelCase("small", "rt-igev", 1, 64, 128, 2)]
    if sweep != "full":
        return ops
    if device == "cpu":
        return ops + [ModelCase("small", "igev++", 1, 128, 256, 4), ModelCase("small", "rt-igev", 1, 128, 256, 4),
                      ModelCase("small", "igev-stereo", 1, 128, 256, 4),
                      ModelCase("small", "igev++", 1, 128, 256, 4, train_step=True),
                      ModelCase("small", "igev-stereo", 1, 128, 256, 4, train_step=True)]
    if ("geo_volume_lookup", device) not in igev_ext.backend().kernels:
        return ops  # without the device's lookup kernels the networks would compare the reference with itself
    return ops + [ModelCase("train", "igev++", 8, 256, 768, 22, train_step=True, dtype=torch.bfloat16),
                  ModelCase("train", "igev-stereo", 8, 320, 736, 22, train_step=True, dtype=torch.bfloat16),
                  ModelCase("kitti", "igev++", 1, 384, 1248, 16), ModelCase("kitti", "rt-igev", 1, 384, 1248, 6),
                  ModelCase("kitti", "igev-stereo", 1, 384, 1248, 16),
                  ModelCase("kitti", "igev++", 1, 384, 1248, 16, mode="CUDA graph"),
                  ModelCase("kitti", "rt-igev", 1, 384, 1248, 6, mode="CUDA graph"),
                  ModelCase("kitti", "igev-stereo", 1, 384, 1248, 16, mode="CUDA graph"),
                  ModelCase("kitti", "rt-igev", 1, 384, 1248, 6, mode="torch.compile"),
                  ModelCase("kitti", "igev++", 1, 384, 1248, 16, mode="torch.compile"),
                  ModelCase("middlebury-F", "igev++", 1, 1984, 2880, 32)]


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


def _write_json(path: str, report: dict) -> None:
    with open(path, "w") as f:
        f.write(json.dumps(report, indent=2) + "\n")


def main(device: str = "auto", json_path: Optional[str] = None, sweep: str = "default",
         threads: Optional[int] = None, ops: Optional[Sequence[str]] = None, plot: Optional[str] = None,
         compiled: bool = False, match: Optional[Sequence[str]] = None, dtypes: Optional[Sequence[str]] = None,
         pass_labels: Optional[Sequence[str]] = None) -> int:
    """``igev bench``: see ``igev bench --help``. Returns the exit status.

    Args:
        device: ``"auto"`` (CUDA when available), ``"cpu"`` or ``"cuda"``.
        json_path: Also write the rows as JSON here (rewritten after every case; ``"-"``: stdout at the end).
        sweep: ``"quick"``, ``"default"`` or ``"full"`` (:func:`cases`).
        threads: CPU threads (``torch.set_num_threads``), at least 1.
        ops: Only the cases of these ops (:data:`OPS`).
        plot: Also draw the speed-up and memory chart here (:func:`igevpp.figures.save_bench_chart`).
        compiled: Also time ``torch.compile`` of each op's reference (:func:`igev_ext.bench.run_case`).
        match: Only the cases whose name or shape (``case.name``, ``case.describe()``) contains one of these.
        dtypes: Only the cases of these dtypes (``"float32"``, ``"bfloat16"``, ...).
        pass_labels: Only these passes of each case (``"fwd"``, ``"fwd+bwd"``; the networks' ``"infer"``,
            ``"step"``): a compiled reference's backward alone can take most of a GPU session's call.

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
    if match:
        named = selected
        selected = [case for case in named if any(text in f"{case.name} {case.describe()}" for text in match)]
        if not selected:
            offered = "; ".join(f"{case.op} {case.name}: {case.describe()}" for case in named)
            raise UsageError(f"--match {' '.join(match)}: no case of the {sweep} sweep on {device} matches "
                             f"(its cases: {offered})")
    for flag, wanted, of_case in (
            ("--dtype", dtypes, lambda case: [dtype_name(case.dtype)]),
            ("--pass", pass_labels, lambda case: [label for _, label in passes(case)])):
        if not wanted:
            continue
        named = selected
        selected = [case for case in named if set(of_case(case)) & set(wanted)]
        if not selected:
            offered = sorted({value for case in named for value in of_case(case)})
            raise UsageError(f"{flag} {' '.join(wanted)}: none of the {len(named)} selected cases has it (they have "
                             f"{', '.join(offered)})")
    if json_path and json_path != "-":
        check_output_path(json_path, "--json")
    if plot:
        from .figures import chart_formats

        check_output_path(plot, "--plot")
        require("matplotlib.figure", "--plot")  # fails now, not after minutes of benchmarks
        # matplotlib would refuse another extension (or write another file without one) only after the sweep
        if os.path.splitext(plot)[1].lower() not in chart_formats():
            raise UsageError(f"--plot {plot}: the chart's format is its extension, one of matplotlib's "
                             f"{', '.join(chart_formats())}; got {os.path.splitext(plot)[1] or 'no extension'}")
    if threads is not None:
        torch.set_num_threads(threads)
    bandwidth = copy_bandwidth_gbs(device)
    env = dict(environment(device, bandwidth), sweep=sweep, compiled=compiled)
    print(" | ".join(f"{k}: {v:.0f}" if isinstance(v, float) else f"{k}: {v}" for k, v in env.items()), flush=True)
    table = Table(selected, device, compiled)
    if device == "cpu":
        print("(CPU: no peak-memory or byte-floor columns; both are measured on CUDA only)")
    rows = []
    timed = {id(case): [label for _, label in passes(case) if not pass_labels or label in pass_labels]
             for case in selected}
    with Progress(sum(len(labels) for labels in timed.values()), "igev bench") as progress:
        progress.write(table.header())
        for case in selected:
            progress.status(f"{case.op} {case.name}")
            for row in run_case(case, device, bandwidth, TIMINGS[sweep], compiled, timed[id(case)]):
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
