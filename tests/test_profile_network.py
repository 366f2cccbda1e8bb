"""benchmarks/profile_network.py's family accounting on hand-built profiler events shaped as torch's
CUDA profiler reports them (a range's GPU-side copy linked to it as a kernel, every kernel listed once
more as a device-side event, the backward on the autograd engine's own thread): each kernel counted
once, in its outermost family."""

import importlib.util
from pathlib import Path

import pytest
from torch.autograd import DeviceType
from torch.autograd.profiler_util import FunctionEvent

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "profile_network.py"
_SPEC = importlib.util.spec_from_file_location("profile_network", _PATH)
profile_network = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(profile_network)

GRU = "GRU update block"


def _event(ident, name, start, end, thread=1, parent=None, kernels=(), device=DeviceType.CPU):
    event = FunctionEvent(ident, name, thread, start, end, use_device="cuda", device_type=device)
    for kernel, duration in kernels:
        event.append_kernel(kernel, 0, duration)
    if parent is not None:
        parent.append_cpu_child(event)
        event.set_cpu_parent(parent)
    return event


def test_each_kernel_counts_once_in_its_outermost_family():
    gru = _event(1, GRU, 0, 100, kernels=[(GRU, 40.0)])  # the range's GPU-side copy, spanning its kernels
    conv = _event(2, "aten::conv2d", 10, 30, parent=gru)
    launch = _event(3, "cudaLaunchKernel", 11, 12, parent=conv, kernels=[("implicit_gemm", 25.0)])
    lookup = _event(4, "igev_ext::geo_volume_lookup", 40, 50, parent=gru, kernels=[("lookup_kernel", 6.0)])
    backward = _event(5, "backward", 200, 400)
    # the autograd engine's thread: its events are no descendants of the "backward" range
    engine = _event(6, "autograd::engine::evaluate_function: ConvolutionBackward0", 210, 260, thread=2)
    grad_launch = _event(7, "cudaLaunchKernel", 211, 212, thread=2, parent=engine, kernels=[("dgrad", 30.0)])
    engine_lookup = _event(10, "autograd::engine::evaluate_function: GeoVolumeLookupBackward", 265, 290, thread=2)
    lookup_grad = _event(8, "igev_ext::geo_volume_lookup_backward", 270, 280, thread=2, parent=engine_lookup,
                         kernels=[("lookup_backward_kernel", 8.0)])
    outside = _event(9, "aten::add", 500, 510, kernels=[("add_kernel", 2.0)])
    device_side = [_event(20 + i, name, 0, duration, device=DeviceType.CUDA)
                   for i, (name, duration) in enumerate([(GRU, 40.0), ("implicit_gemm", 25.0), ("dgrad", 30.0)])]
    events = [gru, conv, launch, lookup, backward, engine, grad_launch, engine_lookup, lookup_grad, outside,
              *device_side]

    totals = profile_network.family_times(events, calls=2, wall_ms=0.1, device="cuda")
    ms = 1e-3 / 2  # microseconds over two calls -> ms per call
    assert totals[GRU] == pytest.approx(31.0 * ms)  # the gemm and the lookup it contains, not its 40 us copy
    assert totals["backward: igev_ext ops"] == pytest.approx(8.0 * ms)
    assert totals["backward: the rest (convs, GRUs, norms)"] == pytest.approx(30.0 * ms)
    assert totals["other kernels (outside the families)"] == pytest.approx(2.0 * ms)
    assert totals["not covered by kernels (launches, idle)"] == pytest.approx(0.1 - 71.0 * ms)
    assert "lookups (igev_ext)" not in totals  # inside the GRU's range: counted there
