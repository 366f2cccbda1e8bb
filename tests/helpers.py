"""Shared test helpers: seeded inputs, per-dtype comparisons, the float64 lookup oracle, the build of
the CUDA-kernel emulation, tiny ``igev train`` settings."""

import argparse
import ctypes
import os
import shutil
import subprocess
from pathlib import Path

import pytest
import torch

TOLERANCES = {  # max abs error allowed, relative to the expected tensor's largest magnitude
    torch.float64: 1e-12,
    torch.float32: 1e-5,
    torch.float16: 2e-3,
    torch.bfloat16: 1.6e-2,
}


def features(shape, dtype, device, generator):
    """Left and right features ``[B, C, H, W]`` of ``shape[:4]``, standard normal."""
    batch, channels, height, width = shape[:4]
    left = torch.randn(batch, channels, height, width, generator=generator, dtype=torch.float64)
    right = torch.randn(batch, channels, height, width, generator=generator, dtype=torch.float64)
    return left.to(device, dtype), right.to(device, dtype)


def assert_close(actual, expected, dtype, tolerance=None):
    scale = max(expected.abs().max().item(), 1.0) if expected.numel() else 1.0
    assert not torch.isnan(actual).any(), "NaN in output: an element was not written"
    error = (actual.double().cpu() - expected.double().cpu()).abs().max().item() if actual.numel() else 0.0
    allowed = (tolerance or TOLERANCES[dtype]) * scale
    assert error <= allowed, f"max abs error {error} > {allowed}"


def oracle_level(line: torch.Tensor, level: int, x: torch.Tensor) -> torch.Tensor:
    """float64 docs/ops.md §4 sampling. line [N, C, L]; x [N, T] -> [N, C, T]."""
    line = line.double()
    for _ in range(level):
        length = line.shape[-1] // 2
        line = (line[..., 0:2 * length:2] + line[..., 1:2 * length:2]) / 2
    length = line.shape[-1]
    x = x.double()
    i0 = torch.floor(x)
    a = x - i0
    out = torch.zeros(line.shape[0], line.shape[1], x.shape[1], dtype=torch.float64, device=line.device)
    for offset, weight in ((0, 1 - a), (1, a)):
        index = (i0 + offset).long()
        valid = (index >= 0) & (index < length)
        gathered = torch.gather(line, 2, index.clamp(0, max(length - 1, 0)).unsqueeze(1).expand(-1, line.shape[1], -1)) \
            if length > 0 else torch.zeros_like(out)
        out += torch.where(valid.unsqueeze(1), gathered * weight.unsqueeze(1), torch.zeros_like(out))
    return out


def oracle_geo(volume, disp, scale, levels, radius):
    batch, channels, bins, height, width = volume.shape
    lines = volume.double().permute(0, 3, 4, 1, 2).reshape(-1, channels, bins)
    taps = torch.arange(-radius, radius + 1, dtype=torch.float64, device=volume.device)
    base = disp.double().reshape(-1, 1) * scale
    outs = [oracle_level(lines, level, base / 2**level + taps) for level in range(levels)]
    out = torch.cat([o.reshape(batch, height, width, -1) for o in outs], dim=-1)
    return out.permute(0, 3, 1, 2)


def oracle_corr(corr, disp, levels, radius):
    batch, height, width, width2 = corr.shape
    lines = corr.double().reshape(-1, 1, width2)
    taps = torch.arange(-radius, radius + 1, dtype=torch.float64, device=corr.device)
    x = torch.arange(width, dtype=torch.float64, device=corr.device).view(1, 1, width).expand(batch, height, width).reshape(-1, 1)
    d = disp.double().reshape(-1, 1)
    outs = [oracle_level(lines, level, x / 2**level - d / 2**level + taps) for level in range(levels)]
    return torch.cat([o.reshape(batch, height, width, -1) for o in outs], dim=-1).permute(0, 3, 1, 2)


EMULATION = Path(__file__).resolve().parent / "cuda_emulation"


def emulator_compiler():
    """The C++ compiler that builds the CUDA-kernel emulation ($CXX, else c++), or None."""
    return shutil.which(os.environ.get("CXX", "c++"))


def int64s(values):
    """``values`` as a ctypes int64 array: the emulation entries' shapes and strides."""
    return (ctypes.c_int64 * len(values))(*values)


class EmulatedKernels:
    """The emulation library, each call checked: a launch the emulator stopped (emulation.h) or undefined
    behaviour that UBSan saw in the kernels (a misaligned vector access, an index past a fixed-size array
    such as a shared-memory tile, a signed overflow) raises AssertionError with the message."""

    def __init__(self, library, ubsan_log):
        self._library, self._ubsan_log = library, Path(ubsan_log)
        library.emulation_take_failure.restype = ctypes.c_char_p

    def __getattr__(self, name):
        function = getattr(self._library, name)

        def checked(*args):
            result = function(*args)
            failure = self._library.emulation_take_failure().decode()
            reports = sorted(self._ubsan_log.parent.glob(self._ubsan_log.name + ".*"))
            text = "".join(report.read_text() for report in reports)
            for report in reports:
                report.unlink()
            assert not failure and not text, f"{name}: {failure}{text}"
            return result

        return checked


def compile_emulated_kernels(sources, directory):
    """``tests/cuda_emulation`` sources compiled with ``csrc/cuda`` and UBSan into one library, loaded with
    ctypes as :class:`EmulatedKernels`."""
    directory = Path(directory)
    library = directory / "emulated_kernels.so"
    subprocess.run([emulator_compiler(), "-std=c++17", "-O1", "-shared", "-fPIC", "-fsanitize=undefined",
                    "-fno-sanitize=vptr", "-DIGEV_EXT_DEVICE_CODE_ONLY", "-I", str(EMULATION.parents[1] / "csrc" / "cuda"), "-I", str(EMULATION),
                    *(str(EMULATION / source) for source in sources), "-o", str(library)], check=True)
    # UBSan reads its options when the library loads it, and then reports to <log>.<pid>.
    ubsan_log = directory / "ubsan"
    os.environ["UBSAN_OPTIONS"] = f"log_path={ubsan_log}:print_stacktrace=1"
    return EmulatedKernels(ctypes.CDLL(str(library)), ubsan_log)


# ``igev train`` at its smallest: RT-IGEV, 32x64 crops, one GRU iteration, synthetic pairs, no workers.
TINY_TRAIN = ["--model", "rt-igev", "--device", "cpu", "--image-size", "32", "64", "--train-iters", "1",
              "--workers", "0", "--synthetic-max-disp", "16", "--synthetic-length", "64"]


def parse_train(*argv):
    """``igev train``'s options parsed from ``argv``."""
    from igevpp.training import add_train_arguments

    return add_train_arguments(argparse.ArgumentParser()).parse_args(list(argv))


@pytest.fixture(scope="module")
def one_thread():
    """One intra-op thread: training steps in tests are tiny, and with two threads on a busy 2-core
    machine OpenMP's spin-waiting makes them up to 20x slower. Use with ``pytestmark``."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
