"""The CUDA volume kernels (gwc, patch and multi-range volumes), run on the CPU, against float64 math.

These kernels share data between a block's threads (shared-memory tiles, barriers, warp shuffles), so
``tests/cuda_emulation/emulation.h`` runs each thread of a block as a coroutine that waits at
``__syncthreads`` and at every shuffle as on the GPU (a barrier reached at different lines, a shuffle
in a broken warp or a deadlock stops the run). ``volume_kernels.cpp`` launches the kernels of the
device code of ``csrc/cuda/gwc_volume_cuda.cu`` and of ``patch_volume_kernels.cuh`` with the host
entries' grids and vector-access choices, in float64 and in bfloat16 with float accumulation (the
2-byte paths, such as the gwc forward's 16-byte row-pair stores). Outputs are poisoned with NaN and bounded by guard zones that must stay intact; inputs sit
between NaN guards, so a read past them shows; shared memory is poisoned before each block; UBSan
watches the kernels (``helpers.EmulatedKernels``). Every launch runs under three thread schedules whose
results must agree bitwise (a race between a block's threads would make them differ). Values and gradients are compared with ``igev_ext.reference`` and its autograd gradients.
"""

import ctypes
import math
import subprocess

import pytest
import torch

from igev_ext import reference
from helpers import EMULATION, assert_close, compile_emulated_kernels, emulator_compiler, int64s

pytestmark = pytest.mark.skipif(emulator_compiler() is None, reason="no C++ compiler")

GUARD = 64  # elements each side of a buffer: keeps the 64-byte alignment of the allocation
SENTINEL = 1234.5


@pytest.fixture(scope="module")
def kernels(tmp_path_factory):
    return compile_emulated_kernels(["volume_kernels.cpp"], tmp_path_factory.mktemp("emulated_volumes"))


@pytest.fixture(scope="module")
def selftest(tmp_path_factory):
    program = tmp_path_factory.mktemp("emulator") / "selftest"
    subprocess.run([emulator_compiler(), "-std=c++17", "-O1", "-I", str(EMULATION),
                    str(EMULATION / "emulator_selftest.cpp"), "-o", str(program)], check=True)
    return program


def test_emulator_runs_block_reductions(selftest):
    """Shared memory, __syncthreads and shuffles give each block's sum of 1..64 (2080)."""
    result = subprocess.run([selftest, "reduce"], capture_output=True, text=True, check=True)
    assert result.stdout.split() == ["2080"] * 3


def test_emulator_schedules_expose_races(selftest):
    """A read racing a write sees the write under thread order and misses it under the reverse order."""
    result = subprocess.run([selftest, "race"], capture_output=True, text=True, check=True)
    assert result.stdout.split() == ["1", "0"]


@pytest.mark.parametrize("case,message", [
    ("divergent_barrier", "barrier reached at different lines"),
    ("broken_warp", "warp shuffle in a warp that is not whole"),
    ("shuffle_after_exit", "warp shuffle after a lane of the warp exited"),
    ("deadlock", "deadlock"),
])
def test_emulator_stops_on_misuse(selftest, case, message):
    """What would hang or be undefined on the GPU stops the emulated run with a message."""
    result = subprocess.run([selftest, case], capture_output=True, text=True)
    assert result.returncode != 0 and message in result.stderr


class Guarded:
    """A tensor placed ``offset`` elements into its own buffer, between guard zones of ``fill``."""

    def __init__(self, shape, dtype, fill, offset=0):
        self.numel, self.offset = math.prod(shape), GUARD + offset
        self.buffer = torch.full((self.numel + 2 * GUARD + offset,), fill, dtype=dtype)
        self.tensor = self.buffer[self.offset:self.offset + self.numel].view(shape)

    @classmethod
    def input(cls, tensor, offset=0):
        placed = cls(tensor.shape, tensor.dtype, float("nan"), offset)
        placed.tensor.copy_(tensor)
        return placed

    @classmethod
    def output(cls, shape, dtype, offset=0):
        placed = cls(shape, dtype, SENTINEL, offset)
        placed.tensor.fill_(float("nan"))
        return placed

    @property
    def pointer(self):
        return ctypes.c_void_p(self.tensor.data_ptr())

    def assert_guards_intact(self):
        outside = torch.cat([self.buffer[:self.offset], self.buffer[self.offset + self.numel:]])
        assert (outside == SENTINEL).all(), "a kernel wrote outside its output"


def _inputs(shape, dtype, seed, offset=0):
    generator = torch.Generator().manual_seed(seed)
    left, right = (torch.randn(*shape, generator=generator, dtype=torch.float64).to(dtype) for _ in range(2))
    return left, right, Guarded.input(left, offset), Guarded.input(right, offset), generator


def _call(kernels, name, *args):
    """kernels.name(*args), Python ints passed as int64."""
    getattr(kernels, name)(*(ctypes.c_int64(a) if isinstance(a, int) else a for a in args))


# Thread order, reverse, shuffled afresh each round (emulation.h): a race between a block's threads makes
# the result depend on the schedule.
SCHEDULES = (0, 1, 7)


def _launch(kernels, name, outputs, *args):
    """kernels.name(*args, *outputs), the outputs ((shape, dtype[, offset]) each) poisoned and guarded,
    under every schedule: the guards must hold and the results agree bitwise. Returns the first."""
    results = []
    try:
        for schedule in SCHEDULES:
            kernels.emulation_set_schedule(schedule)
            placed = [Guarded.output(*output) for output in outputs]
            _call(kernels, name, *args, *(p.pointer for p in placed))
            for p in placed:
                p.assert_guards_intact()
            results.append([p.tensor for p in placed])
    finally:
        kernels.emulation_set_schedule(0)
    for schedule, result in zip(SCHEDULES[1:], results[1:]):
        for first, other in zip(results[0], result):
            assert torch.equal(first.view(torch.uint8), other.view(torch.uint8)), \
                f"{name}: schedule {schedule} changed the result: threads of a block race"
    return results[0]


def _suffix(dtype):
    return "bf16" if dtype == torch.bfloat16 else "f64"


def _accumulation(dtype):
    """The kernels' accumulation type, in which the host entries pass the patch weights."""
    return torch.float32 if dtype == torch.bfloat16 else torch.float64


# (B, C, G, H, W, D, offset): two disparity tiles with D > W and W % 8 == 0 (bf16: the row-pair stores);
# odd W (scalar stores); Cg = 20 > 16 channels staged per pass and W % 8 == 4 (4-wide, no row pairs);
# W = 1 and Cg = 1; features and outputs one element off their alignment (no vector access); four off
# (bf16: 8-byte but not 16-byte aligned, so 4-wide stores without row pairs); odd D with row pairs (the
# last pair's odd row is outside); a row of IGEV++'s training point (C 96, G 8, 1/4 of 256 x 768, D 192).
GWC_CASES = [
    (2, 8, 2, 3, 72, 80, 0),
    (1, 6, 3, 2, 37, 20, 0),
    (1, 40, 2, 2, 68, 70, 0),
    (2, 4, 4, 1, 1, 3, 0),
    (1, 8, 2, 2, 64, 48, 1),
    (1, 8, 2, 2, 64, 48, 4),
    (1, 8, 2, 2, 64, 79, 0),
    (1, 96, 8, 1, 192, 192, 0),
]


@pytest.mark.parametrize("dtype", [torch.float64, torch.bfloat16])
@pytest.mark.parametrize("batch,channels,groups,height,width,bins,offset", GWC_CASES)
def test_gwc_volume_kernels(kernels, dtype, batch, channels, groups, height, width, bins, offset):
    shape = (batch, channels, height, width)
    left, right, left_in, right_in, generator = _inputs(shape, dtype, channels * 100 + width, offset)
    left_ref, right_ref = (t.double().requires_grad_() for t in (left, right))
    expected = reference.gwc_volume(left_ref, right_ref, bins, groups)

    volume, = _launch(kernels, f"gwc_forward_{_suffix(dtype)}", [(expected.shape, dtype, offset)], left_in.pointer,
                      right_in.pointer, int64s(shape), bins, groups)
    assert_close(volume, expected.detach(), dtype)

    grad = torch.randn(expected.shape, generator=generator, dtype=torch.float64).to(dtype)
    grad_left_ref, grad_right_ref = torch.autograd.grad(expected, [left_ref, right_ref], grad.double())
    grad_in = Guarded.input(grad, offset)  # held: its pointer alone would not keep the buffer alive
    grad_left, grad_right = _launch(kernels, f"gwc_backward_{_suffix(dtype)}", [(shape, dtype, offset)] * 2,
                                    grad_in.pointer, left_in.pointer, right_in.pointer, int64s(shape), bins, groups)
    assert_close(grad_left, grad_left_ref, dtype)
    assert_close(grad_right, grad_right_ref, dtype)


# (B, C, G, H, W, O, k, J, offset): the tiled patch sizes 1, 2, 4, 8 (two disparity tiles with W % 4 != 0;
# fewer outputs than a block's chunk; Cg = 17 > 16; D > W; features and outputs off their alignment) and the
# direct path (k = 3, O = 9 > 8 per thread).
PATCH_CASES = [
    (1, 8, 2, 2, 70, 8, 2, 40, 0),
    (2, 4, 4, 2, 36, 5, 4, 12, 0),
    (1, 34, 2, 1, 64, 3, 8, 9, 0),
    (1, 4, 2, 2, 20, 4, 1, 24, 0),
    (1, 8, 2, 2, 64, 8, 4, 12, 1),
    (1, 6, 3, 2, 19, 9, 3, 8, 0),
]


@pytest.mark.parametrize("dtype", [torch.float64, torch.bfloat16])
@pytest.mark.parametrize("batch,channels,groups,height,width,outputs,k,patches,offset", PATCH_CASES)
def test_patch_volume_kernels(kernels, dtype, batch, channels, groups, height, width, outputs, k, patches, offset):
    shape, max_disp = (batch, channels, height, width), k * patches
    left, right, left_in, right_in, generator = _inputs(shape, dtype, outputs * 10 + k, offset)
    weight = torch.randn(outputs, groups, k, generator=generator, dtype=torch.float64).to(_accumulation(dtype))
    left_ref, right_ref, weight_ref = (t.double().requires_grad_() for t in (left, right, weight))
    expected = reference.patch_volume(left_ref, right_ref, weight_ref, max_disp, groups)
    weight_in = Guarded.input(weight)
    sizes = (int64s(shape), outputs, k, max_disp, groups)

    out, = _launch(kernels, f"patch_forward_{_suffix(dtype)}", [(expected.shape, dtype, offset)], left_in.pointer,
                   right_in.pointer, weight_in.pointer, *sizes)
    assert_close(out, expected.detach(), dtype)

    grad = torch.randn(expected.shape, generator=generator, dtype=torch.float64).to(dtype)
    expected_grads = torch.autograd.grad(expected, [left_ref, right_ref, weight_ref], grad.double())
    grad_in = Guarded.input(grad, offset)
    grads = _launch(kernels, f"patch_backward_{_suffix(dtype)}", [(shape, dtype, offset), (shape, dtype, offset),
                                                                  (weight.shape, weight.dtype)],
                    grad_in.pointer, left_in.pointer, right_in.pointer, weight_in.pointer, *sizes)
    for actual, reference_grad in zip(grads, expected_grads):
        assert_close(actual, reference_grad, dtype)


# (B, C, G, H, W, ranges, outputs per patch range, the outputs that get a gradient): IGEV++'s ranges
# scaled down over 10 image rows (chunks of one row); two ranges over 17 rows with W < the
# bins, no gradient for the slice; two rows of IGEV++'s training point (C 96, G 8, 48 / 96 / 192 bins).
MULTI_RANGE_CASES = [
    (1, 8, 2, 10, 52, (12, 24, 48), (8, 8), (0, 1, 2)),
    (2, 6, 3, 17, 13, (8, 16), (5,), (1,)),
    (1, 96, 8, 2, 192, (48, 96, 192), (8, 8), (0, 1, 2)),
]


@pytest.mark.parametrize("dtype", [torch.float64, torch.bfloat16])
@pytest.mark.parametrize("batch,channels,groups,height,width,ranges,outputs,with_grad", MULTI_RANGE_CASES)
def test_multi_range_volume_gradient_kernels(kernels, dtype, batch, channels, groups, height, width, ranges, outputs,
                                             with_grad):
    shape = (batch, channels, height, width)
    left, right, left_in, right_in, generator = _inputs(shape, dtype, height * 100 + width)
    weights = [torch.randn(o, groups, r // ranges[0], generator=generator, dtype=torch.float64).to(_accumulation(dtype))
               for o, r in zip(outputs, ranges[1:])]
    left_ref, right_ref = left.double().requires_grad_(), right.double().requires_grad_()
    expected = reference.multi_range_volumes(left_ref, right_ref, [w.double() for w in weights], ranges, groups)
    grads = [torch.randn(e.shape, generator=generator, dtype=torch.float64).to(dtype) if i in with_grad else None
             for i, e in enumerate(expected)]
    used = [(e, g.double()) for e, g in zip(expected, grads) if g is not None]
    grad_left_ref, grad_right_ref = torch.autograd.grad([e for e, _ in used], [left_ref, right_ref],
                                                        [g for _, g in used])

    grads_in = [Guarded.input(g) if g is not None else None for g in grads]
    weights_in = [Guarded.input(w) for w in weights]
    grad_pointers = (ctypes.c_void_p * len(ranges))(*(g.tensor.data_ptr() if g else None for g in grads_in))
    weight_pointers = (ctypes.c_void_p * len(weights))(*(w.tensor.data_ptr() for w in weights_in))
    grad_left, grad_right = _launch(kernels, f"multi_range_backward_{_suffix(dtype)}", [(shape, dtype)] * 2,
                                    grad_pointers, left_in.pointer, right_in.pointer, weight_pointers,
                                    int64s(outputs), int64s(ranges), len(ranges), int64s(shape), groups)
    assert_close(grad_left, grad_left_ref, dtype)
    assert_close(grad_right, grad_right_ref, dtype)
