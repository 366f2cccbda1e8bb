"""Checks the native kernels on this machine against the pure-torch references.

    python -m igev_ext.verify [--quick] [--json PATH|-] [--device cpu|cuda] [--seed N]
    igev verify ...                                     (the same, from the console command)

For every op of the registry (``igev_ext._registry.OPS``: each op's module gives its randomized case) and
every device with native kernels: the forward and backward of randomized cases
(shapes with W < D, W = 1, H = 1, odd sizes, B > 1; contiguous, channels-last and strided
inputs; every float dtype) against float64 reference math on the same input values; a float64
``gradcheck``; ``torch.library.opcheck``; a bitwise-repeatable backward; the same bits under
``torch.use_deterministic_algorithms(True)``. One line per op and device with the worst error and
PASS/FAIL; exit status 1 on any failure. A failing case names its seed, so
``--seed N --cases 1 --ops OP`` replays it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
import traceback
from typing import List, Optional, Sequence

import torch

from . import _backend, reference
from ._output_path import check_writable
from ._registry import OPS, Case
from .ops.corr_lookup import all_pairs_correlation

DTYPES = (torch.float32, torch.float64, torch.float16, torch.bfloat16)
# Worst |native - float64 reference| allowed, relative to the reference's largest magnitude: fp32
# accumulation, then one rounding to the output dtype (fp16 11 bits, bf16 8 bits); the lookups
# also round their sampling positions to fp32.
TOLERANCES = {torch.float64: 1e-10, torch.float32: 5e-5, torch.float16: 2e-3, torch.bfloat16: 1e-2}
LAYOUTS = ("contiguous", "channels_last", "strided")


def _layout(tensor: torch.Tensor, layout: str) -> torch.Tensor:
    """The same values in another memory layout: channels-last (4-D and 5-D), or a strided view of a
    wider tensor."""
    if layout == "channels_last" and tensor.dim() in (4, 5):
        return tensor.to(memory_format=torch.channels_last if tensor.dim() == 4 else torch.channels_last_3d)
    if layout == "strided":
        wide = torch.empty(*tensor.shape[:-1], 2 * tensor.shape[-1], dtype=tensor.dtype, device=tensor.device)
        wide[..., ::2] = tensor
        return wide[..., ::2]
    return tensor


class _Draw:
    """Random sizes, values and layouts from one seeded generator (CPU, so every device sees the same).
    ``small``: sizes near their lower bounds, for gradcheck's numerical Jacobians."""

    def __init__(self, seed: int, device: torch.device, dtype: torch.dtype, small: bool = False):
        self.generator = torch.Generator().manual_seed(seed)
        self.device, self.dtype, self.small = device, dtype, small
        self.layout = LAYOUTS[self.int(0, len(LAYOUTS) - 1)]

    def int(self, low: int, high: int) -> int:
        high = min(high, low + 3) if self.small else high
        return int(torch.randint(low, high + 1, (), generator=self.generator))

    def choice(self, options):
        return options[self.int(0, len(options) - 1)]

    def tensor(self, *shape, scale: float = 1.0) -> torch.Tensor:
        values = torch.randn(shape, generator=self.generator, dtype=torch.float64) * scale
        return _layout(values.to(self.device, self.dtype), self.layout)

    def disparity(self, batch: int, height: int, width: int, reach: float) -> torch.Tensor:
        """In range, negative, whole numbers and far out, mixed (fp32, as the models pass it)."""
        disp = torch.rand(batch, 1, height, width, generator=self.generator, dtype=torch.float64) * (reach + 8) - 4
        disp = torch.where(torch.rand(disp.shape, generator=self.generator) < 0.15, disp.round(), disp)
        disp.view(-1)[0] = 8 * reach + 5
        return disp.float().to(self.device)


class _Native:
    """The public ops (native kernels where built), under the reference's names."""

    all_pairs_correlation = staticmethod(all_pairs_correlation)


for _name, _spec in OPS.items():
    setattr(_Native, _name, staticmethod(_spec.op))


def _output_grads(outputs, seed):
    generator = torch.Generator().manual_seed(seed)
    return [torch.randn(o.shape, generator=generator, dtype=torch.float64).to(o.device, o.dtype) for o in outputs]


def _forward_backward(case: Case, impl, inputs: List[torch.Tensor], seed: int):
    outputs = case.run(impl, *inputs)
    grads = torch.autograd.grad(outputs, inputs, _output_grads(outputs, seed), allow_unused=True)
    return list(outputs), [torch.zeros_like(x) if g is None else g for x, g in zip(inputs, grads)]


def _relative_error(actual: torch.Tensor, expected: torch.Tensor) -> float:
    if expected.numel() == 0:
        return 0.0
    if torch.isnan(actual).any() != torch.isnan(expected).any():
        return math.inf
    difference = (actual.double().cpu() - expected.double().cpu()).abs().nan_to_num(0.0).max().item()
    return difference / max(expected.double().abs().nan_to_num(0.0).max().item(), 1.0)


@dataclasses.dataclass
class OpReport:
    op: str
    device: str
    cases: int = 0
    worst_error: float = 0.0
    worst_case: str = ""
    failures: List[str] = dataclasses.field(default_factory=list)
    seconds: float = 0.0

    @property
    def passed(self) -> bool:
        return not self.failures


def check_differential(op: str, device: torch.device, seed: int, report: OpReport) -> None:
    """One randomized case in one dtype: native forward and backward against float64 reference math."""
    dtype = DTYPES[seed % len(DTYPES)]
    case = OPS[op].verify_case(_Draw(seed, device, dtype))
    label = f"seed {seed} {str(dtype).replace('torch.', '')} {case.description}"
    inputs = [x.detach().requires_grad_() for x in case.inputs]
    outputs, grads = _forward_backward(case, _Native, inputs, seed)
    exact = [x.detach().double().requires_grad_() for x in case.inputs]
    expected, expected_grads = _forward_backward(case, reference, exact, seed)
    if any(torch.isnan(o).any() for o in expected):  # grid_sample's W - 1 normalisation at W = 1: no oracle
        return
    report.cases += 1
    for kind, got, want in (("output", outputs, expected), ("gradient", grads, expected_grads)):
        for index, (a, b) in enumerate(zip(got, want)):
            error = _relative_error(a, b)
            if error > report.worst_error:
                report.worst_error, report.worst_case = error, label
            if not error <= TOLERANCES[dtype]:
                report.failures.append(f"{label}: {kind} {index} error {error:.2e} > {TOLERANCES[dtype]:.0e}")


def check_structure(op: str, device: torch.device, seed: int, report: OpReport) -> None:
    """float64 gradcheck, opcheck, a bitwise-repeatable backward, the deterministic-algorithms mode."""
    case = OPS[op].verify_case(_Draw(seed, device, torch.float64, small=True))
    label = f"seed {seed} (small) {case.description}"
    exact = [x.detach().contiguous().requires_grad_() for x in case.inputs]
    single = [x.detach().float().requires_grad_() for x in exact]
    checks = {
        "gradcheck": lambda: torch.autograd.gradcheck(lambda *x: tuple(case.run(_Native, *x)), exact),
        "opcheck": lambda: torch.library.opcheck(*case.kernel(*single)),
    }
    for name, check in checks.items():
        try:
            check()
        except Exception as error:  # noqa: BLE001 - reported, not raised: verify lists every failure
            report.failures.append(f"{label}: {name}: {str(error).strip().splitlines()[0]}")
    first, second = (_forward_backward(case, _Native, single, seed) for _ in range(2))
    if not all(torch.equal(a, b) for a, b in zip(first[0] + first[1], second[0] + second[1])):
        report.failures.append(f"{label}: backward is not bitwise repeatable")
    previous = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(True)
    try:
        third = _forward_backward(case, _Native, single, seed)
        if not all(torch.equal(a, b) for a, b in zip(third[0] + third[1], first[0] + first[1])):
            report.failures.append(f"{label}: other bits under use_deterministic_algorithms(True)")
    except RuntimeError as error:
        report.failures.append(f"{label}: fails under use_deterministic_algorithms(True): {error}")
    finally:
        torch.use_deterministic_algorithms(previous)


def native_devices() -> List[torch.device]:
    """The devices this build has native kernels for, and this machine has."""
    devices = [torch.device("cpu")] if ("gwc_volume", "cpu") in _backend.backend().kernels else []
    if ("gwc_volume", "cuda") in _backend.backend().kernels and torch.cuda.is_available():
        devices.append(torch.device("cuda"))
    return devices


def verify_op(op: str, device: torch.device, seed: int, cases: int) -> OpReport:
    """``cases`` randomized differential cases of ``op`` (seeds ``seed``, ``seed + 1``, ...) and the
    structural checks on the first seed."""
    report = OpReport(op, device.type)
    start = time.perf_counter()
    for case_seed in range(seed, seed + cases):
        try:
            check_differential(op, device, case_seed, report)
        except Exception:  # noqa: BLE001
            report.failures.append(f"seed {case_seed}: raised {traceback.format_exc().strip().splitlines()[-1]}")
    try:
        check_structure(op, device, seed, report)
    except Exception:  # noqa: BLE001
        report.failures.append(f"seed {seed}: raised {traceback.format_exc().strip().splitlines()[-1]}")
    report.seconds = time.perf_counter() - start
    return report


def _case_count(text: str) -> int:
    """``--cases``: a whole number >= 1 (0 cases would pass every op without a check)."""
    try:
        count = int(text)
    except ValueError:
        count = 0
    if count < 1:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1 (cases per op and device), got {text!r}")
    return count


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="few cases per op (4)")
    parser.add_argument("--cases", type=_case_count, default=None,
                        help="randomized cases per op and device, >= 1 (default 24, --quick 4)")
    parser.add_argument("--seed", type=int, default=0, help="first seed (a failure names the seed to replay)")
    parser.add_argument("--device", choices=("cpu", "cuda"), action="append",
                        help="only this device (repeatable; default: every device with native kernels)")
    parser.add_argument("--ops", nargs="+", choices=sorted(OPS), help="only these ops")
    parser.add_argument("--json", metavar="PATH", help="also write the results as JSON ('-': stdout)")


def run(args: argparse.Namespace) -> int:
    if args.json and args.json != "-":
        try:
            check_writable(args.json, "--json")  # before minutes of checks, not after them
        except ValueError as error:
            print(f"igev verify: {error}", file=sys.stderr)
            return 2
    info = _backend.backend()
    print(f"igev verify: torch {torch.__version__}, {info}")
    devices = [d for d in native_devices() if not args.device or d.type in args.device]
    if not devices:
        print("igev verify: no native kernels to verify for the devices asked for (see the backend line)",
              file=sys.stderr)
        return 1
    cases = args.cases if args.cases is not None else (4 if args.quick else 24)
    ops = args.ops or list(OPS)
    print(f"{len(ops) * len(devices)} op/device checks, {cases} randomized cases each; a line as each finishes",
          flush=True)
    reports = []
    for device in devices:
        for op in ops:
            r = verify_op(op, device, args.seed, cases)
            reports.append(r)
            verdict = "PASS" if r.passed else "FAIL"
            # printed (and flushed) as each finishes: a full run takes minutes, a pipe or a log shows progress
            print(f"{r.op:20s} {r.device:4s} {r.cases:3d} cases  worst error {r.worst_error:.1e}  {r.seconds:5.1f} s  "
                  f"{verdict}" + (f"  (worst: {r.worst_case})" if r.worst_case else ""), flush=True)
            for failure in r.failures:
                print(f"    {failure}", flush=True)
    if args.json:
        text = json.dumps({"torch": torch.__version__, "backend": str(info),
                           "reports": [dict(dataclasses.asdict(r), passed=r.passed) for r in reports]}, indent=2)
        if args.json == "-":
            print(text)
        else:
            with open(args.json, "w") as f:
                f.write(text + "\n")
    failed = sum(not r.passed for r in reports)
    print(f"igev verify: {len(reports) - failed} of {len(reports)} op/device checks passed")
    return 1 if failed else 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m igev_ext.verify", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
