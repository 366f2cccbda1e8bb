"""The igev console command: `igev bench` prints its table a row at a time, writes JSON a machine can read
and draws its chart; `igev verify` prints each op as it finishes."""

import json
import os
import subprocess
import sys

import pytest
import torch

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def streamed(command, timeout=600):
    """Runs ``command``, reading stdout a line at a time: ``(lines, lines read while it still ran, stderr, status)``."""
    process = subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines, early = [], []
    for line in process.stdout:
        lines.append(line.rstrip("\n"))
        if process.poll() is None:
            early.append(lines[-1])
    return lines, early, process.stderr.read(), process.wait(timeout)


def test_bench_quick_prints_rows_as_they_finish_and_writes_json(tmp_path):
    out = tmp_path / "bench.json"
    lines, early, err, status = streamed([sys.executable, "-m", "igevpp", "bench", "--quick", "--device", "cpu",
                                          "--json", str(out)])
    assert status == 0, err
    header = next(i for i, line in enumerate(lines) if line.startswith("op "))
    assert lines[header].split() == ["op", "case", "shape", "dtype", "pass", "ref", "ms", "native", "ms", "speedup",
                                     "max", "|err|"]  # the CPU table: no empty memory or byte-floor columns
    rows = lines[header + 2:header + 9]
    assert [r.split()[0] for r in rows] == ["gwc_volume"] * 2 + ["multi_range_volumes"] * 2 + ["geometry_lookup"] * 2 \
        + ["network"]
    assert all(len(line) <= 120 for line in lines[header:header + 9])
    assert rows[0] in early  # the first row was out while the network (the last case) still ran
    report = json.loads(out.read_text())
    assert report["environment"]["device"] == "cpu" and report["environment"]["sweep"] == "quick"
    rows = report["rows"]
    ops = ("gwc_volume", "multi_range_volumes", "geometry_lookup")
    assert {(r["op"], r["pass"]) for r in rows} == {(op, p) for op in ops for p in ("fwd", "fwd+bwd")} | {
        ("network", "infer")}
    for row in rows:
        assert row["reference_ms"] > 0 and row["native_ms"] > 0
        assert abs(row["speedup"] - row["reference_ms"] / row["native_ms"]) < 1e-9
        assert row["max_abs_err"] < 1e-2  # native and reference agree on the benchmark inputs


def test_bench_sweeps():
    from igev_ext.bench import Table, _row_head, passes
    from igevpp.bench import OPS, cases

    default, full = cases("cpu"), cases("cpu", "full")
    assert {c.op for c in default} == set(OPS) - {"network"}  # every op, at kitti
    assert {c.name for c in default} == {"kitti"} and set(default) < set(full)
    assert {c.op for c in full} == set(OPS)
    widest = {"reference_ms": 99999.999, "native_ms": 99999.999, "speedup": 999.9, "max_abs_err": 1e-3}
    for sweep in ("quick", "default", "full"):  # the CPU table fits 120 characters, whatever the sweep
        table = Table(cases("cpu", sweep), "cpu")
        rows = [table.row(dict(widest, **head)) for head in (_row_head(c, p) for c in cases("cpu", sweep)
                                                             for _, p in passes(c))]
        assert max(len(line) for line in table.header().splitlines() + rows) <= 120
    with pytest.raises(ValueError, match="sweep must be one of quick, default, full"):
        cases("cpu", "huge")


def test_bench_match_keeps_the_cases_named(tmp_path):
    """``--match``: only the cases whose name or shape contains one of the texts (here the quick sweep's
    lookup case, by its shape)."""
    from igevpp import cli

    assert cli.main(["bench", "--quick", "--device", "cpu", "--match", "build + 2 iters", "--json",
                     str(tmp_path / "bench.json")]) == 0
    rows = json.loads((tmp_path / "bench.json").read_text())["rows"]
    assert {(r["op"], r["shape"]) for r in rows} == {("geometry_lookup", "B1 16x48, build + 2 iters")}


def test_interleaved_timing_times_a_slow_reference_by_its_one_call():
    import time

    from igev_ext.bench import time_interleaved_ms

    calls = {"reference": 0, "native": 0}

    def side(name, seconds):
        def call():
            calls[name] += 1
            time.sleep(seconds)
            return calls[name]
        return call

    fns = {"reference": side("reference", 0.06), "native": side("native", 0.001)}
    times, results = time_interleaved_ms(fns, budget_s=0.05, max_reps=5, min_reps=1, once=("reference",))
    assert calls["reference"] == 1 and results["reference"] == 1  # its warm-up call was its sample
    assert calls["native"] == 1 + 5 and results["native"] == 6  # warm-up, then rounds (up to max_reps)
    assert times["reference"] >= 60 and times["native"] < 60
    calls.update(reference=0, native=0)
    time_interleaved_ms(fns, budget_s=0.05, min_reps=3)  # the full sweep: everyone warms up, then 3 rounds
    assert calls == {"reference": 4, "native": 4}


def test_bench_plot(tmp_path, capsys):
    from PIL import Image

    from igevpp import cli

    assert cli.main(["bench", "--quick", "--device", "cpu", "--ops", "gwc_volume", "--plot",
                     str(tmp_path / "chart.png")]) == 0
    assert f"wrote {tmp_path / 'chart.png'}" in capsys.readouterr().out
    with Image.open(tmp_path / "chart.png") as chart:  # 2 rows: fwd, fwd+bwd (igevpp.figures.save_bench_chart)
        assert chart.format == "PNG" and chart.size == (1200, 150 + 28 * 2)


def test_bench_compiled_side(tmp_path, capsys):
    """``--compiled``: torch.compile of the reference as a third side, compiled before it is timed; native's
    speed-up over it in the row and the table (context_upsample's kitti case: a cheap compile)."""
    from igev_ext.bench import compiled_if

    from igevpp import cli

    frames = torch._dynamo.utils.counters["stats"]["unique_graphs"]
    assert cli.main(["bench", "--device", "cpu", "--ops", "context_upsample", "--compiled",
                     "--json", str(tmp_path / "bench.json")]) == 0
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] > frames  # the reference really was compiled
    out = capsys.readouterr().out
    header = next(line for line in out.splitlines() if line.startswith("op "))
    assert header.split()[-4:] == ["compiled", "ms", "vs", "compiled"]
    report = json.loads((tmp_path / "bench.json").read_text())
    assert report["environment"]["compiled"] is True
    assert {r["pass"] for r in report["rows"]} == {"fwd", "fwd+bwd"}
    for row in report["rows"]:
        assert row["compiled_ms"] > 0
        assert abs(row["speedup_over_compiled"] - row["compiled_ms"] / row["native_ms"]) < 1e-9
        assert row["compiled_max_abs_err"] < 1e-4  # the compiled reference computes what the reference does
    with pytest.raises(ValueError, match="implementation must be one of reference, native, compiled, got 'jit'"):
        compiled_if("jit", lambda: None)


def test_bench_lookup_iterations_chain():
    """The lookup cases' iterations depend on one another as a GRU's do (each disparity follows from the
    previous features), so torch.compile can neither drop the unused iterations of the inference loop nor merge
    the identical lookups of one disparity: an H100 run of 2026-12-21 timed the compiled reference's 22
    iterations as one. Two iterations end on other features than one."""
    from igev_ext.ops.geometry_lookup import LookupCase

    last = {n: LookupCase("small", 1, 8, 24, n, backward=(False,)).runner("reference", False, "cpu")() for n in (1, 2)}
    assert len(last[1]) == len(last[2]) == 4  # the three volumes' features and the correlation's
    assert not any(torch.equal(one, two) for one, two in zip(last[1], last[2]))


def test_bench_compiled_lookup_inference_writes_every_iteration(monkeypatch):
    """The compiled side of the lookup inference loop writes each iteration's features in full, as the GRU's
    convolutions need them: with only the next disparity's channel read, inductor computed just that channel for
    all but the last iteration. Counted at the compiled graphs' outputs, run by a recording backend."""
    from igev_ext.ops.geometry_lookup import LookupCase

    written = []

    def recording(graph, example_inputs):
        def run(*args):
            outputs = graph(*args)
            written.append(sum(t.numel() for t in outputs if isinstance(t, torch.Tensor)))
            return outputs
        return run

    compile_ = torch.compile
    monkeypatch.setattr(torch, "compile", lambda fn, **kw: compile_(fn, backend=recording, **kw))
    iterations = 3
    torch._dynamo.reset()
    features = LookupCase("small", 1, 8, 24, iterations, backward=(False,)).runner("compiled", False, "cpu")()
    torch._dynamo.reset()
    assert sum(written) >= iterations * sum(f.numel() for f in features)


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the refusal on a machine without a GPU")
def test_bench_refuses_cuda_without_a_gpu():
    result = subprocess.run([sys.executable, "-m", "igevpp", "bench", "--device", "cuda"], cwd=REPO,
                            capture_output=True, text=True)
    assert result.returncode == 2 and "no CUDA GPU" in result.stderr


def test_igev_verify_command_prints_each_op_as_it_finishes():
    lines, early, err, status = streamed([sys.executable, "-m", "igevpp.cli", "verify", "--quick", "--device", "cpu",
                                          "--ops", "gwc_volume", "context_upsample"])
    assert status == 0, "\n".join(lines) + err
    first = next(line for line in lines if line.startswith("gwc_volume"))
    assert " PASS" in first and first in early  # out before the second op was checked
    assert any(line.startswith("context_upsample") and " PASS" in line for line in lines)


def test_bench_dtype_and_pass_keep_the_rows_named(tmp_path, capsys):
    """``--pass`` times only the passes named, ``--dtype`` only the cases of those dtypes; a filter that leaves
    nothing is refused with what the selection has."""
    from igevpp import cli

    assert cli.main(["bench", "--quick", "--device", "cpu", "--match", "build + 2 iters", "--pass", "fwd+bwd",
                     "--dtype", "float32", "--json", str(tmp_path / "bench.json")]) == 0
    rows = json.loads((tmp_path / "bench.json").read_text())["rows"]
    assert [(r["op"], r["dtype"], r["pass"]) for r in rows] == [("geometry_lookup", "float32", "fwd+bwd")]
    assert cli.main(["bench", "--quick", "--device", "cpu", "--dtype", "bfloat16"]) == 2
    assert "--dtype bfloat16: none of the" in capsys.readouterr().err
