"""benchmarks/timeline.py's gaps on hand-built intervals and on profiler events shaped as torch's CUDA profiler
reports them (kernels as device-side events, the backward's ops on the autograd engine's thread)."""

import importlib.util
from pathlib import Path

import pytest
from torch.autograd import DeviceType
from torch.autograd.profiler_util import FunctionEvent

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "timeline.py"
_SPEC = importlib.util.spec_from_file_location("timeline", _PATH)
timeline = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(timeline)


def test_idle_gaps_of_overlapping_kernels_in_any_order():
    # two streams: [10, 30] and [20, 40] overlap, [50, 60] follows; the window is [0, 100]
    kernels = [(50, 60), (20, 40), (10, 30)]
    assert timeline.idle_gaps(kernels, 0, 100) == [(0, 10), (40, 50), (60, 100)]
    assert timeline.idle_gaps(kernels, 15, 55) == [(40, 50)]  # clipped to the window
    assert timeline.idle_gaps([], 5, 9) == [(5, 9)]
    assert timeline.idle_gaps([(0, 10), (10, 20)], 0, 20) == []  # back to back: no gap


def test_host_activity_is_the_time_inside_the_gap_longest_first():
    ops = [("a", (0, 15)), ("b", (12, 40)), ("c", (41, 45)), ("d", (0, 5))]
    assert timeline.host_activity((10, 30), ops) == [("b", 18), ("a", 5)]


def _event(ident, name, start, end, thread=1, parent=None, device=DeviceType.CPU):
    event = FunctionEvent(ident, name, thread, start, end, use_device="cuda", device_type=device)
    if parent is not None:
        parent.append_cpu_child(event)
        event.set_cpu_parent(parent)
    return event


def test_call_timeline_attributes_gaps_to_the_host_ops_of_every_thread():
    before = _event(1, "aten::zeros", 0, 90)  # outside the call: not counted
    call = _event(2, timeline.CALL, 100, 300)
    forward = _event(3, "igev_ext::geometry_lookup", 105, 120, parent=call)
    nested = _event(4, "aten::empty", 106, 107, parent=forward)  # inside forward: not listed twice
    grad = _event(5, "autograd::grad", 120, 300, parent=call)
    engine = _event(6, "autograd::engine::evaluate_function: _AccumulatedLookupBackward", 200, 260, thread=2)
    kernels = [_event(10 + i, f"kernel{i}", start, end, thread=0, device=DeviceType.CUDA)
               for i, (start, end) in enumerate([(110, 150), (140, 190), (260, 320)])]
    kernels.append(_event(20, timeline.CALL, 110, 320, thread=0, device=DeviceType.CUDA))  # the range's GPU copy
    found = timeline.call_timeline([before, call, forward, nested, grad, engine, *kernels])
    # the call spans [100, 320] (its last kernel ends after the range); kernels busy [110, 190] and [260, 320]
    assert found["wall_us"] == 220 and found["busy_us"] == 140 and found["idle_us"] == 80
    assert [(offset, length) for offset, length, _ in found["gaps"]] == [(0, 10), (90, 70)]
    assert found["gaps"][0][2] == [("igev_ext::geometry_lookup", 5)]
    assert found["gaps"][1][2] == [("autograd::grad", 70),
                                   ("autograd::engine::evaluate_function: _AccumulatedLookupBackward", 60)]
    text = timeline.format_timeline(found, rows=1)
    assert "idle 0.080 ms in 2 gaps" in text and "at    0.090 ms  idle     70.0 us" in text
    assert text.count("\n") == 1  # rows=1: the longest gap only


def test_main_refuses_without_cuda(monkeypatch, capsys):
    monkeypatch.setattr(timeline.torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr("sys.argv", ["timeline.py"])
    with pytest.raises(SystemExit):
        timeline.main()
    assert "needs CUDA" in capsys.readouterr().err
