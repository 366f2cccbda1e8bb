"""Every bad usage of the tools ends in one line naming the argument and what is expected (exit status 2; 1
for a missing optional package), never a traceback or a vacuous pass; and igev_ext imports without the
tools' optional packages."""

import argparse
import importlib.util
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from helpers import TINY_TRAIN, parse_train
from igevpp import cli, io, load_checkpoint
from igevpp.training import check_args

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def refusal(capsys, argv, status=2, main=cli.main) -> str:
    """Runs ``igev ARGV`` (or another entry's ``main``), checks the exit status and that stderr is one line without
    a traceback; returns it."""
    try:
        code = main(argv)
    except SystemExit as exit_:  # argparse's own refusals
        code = exit_.code
    err = capsys.readouterr().err
    assert code == status, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    return err.strip()


def tiny_pair(tmp_path):
    image = np.random.default_rng(0).integers(0, 256, (40, 70, 3)).astype(np.uint8)
    for name in ("l.png", "r.png"):
        io.write_image(tmp_path / name, image)
    return ["--left", str(tmp_path / "l.png"), "--right", str(tmp_path / "r.png"), "--model", "rt-igev", "--iters",
            "1", "--device", "cpu", "--out", str(tmp_path / "out") + "/"]


def test_a_file_that_is_no_checkpoint(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("my notes on the run\nsecond line\n")
    line = refusal(capsys, ["demo", "--checkpoint", str(tmp_path / "notes.txt")] + tiny_pair(tmp_path))
    assert line == (f"igev demo: --checkpoint: {tmp_path / 'notes.txt'} is not a PyTorch checkpoint (a torch.save "
                    f".pth file): it is a text file (first line 'my notes on the run')")
    (tmp_path / "empty.pth").write_bytes(b"")
    assert refusal(capsys, ["demo", "--checkpoint", str(tmp_path / "empty.pth")] + tiny_pair(tmp_path)).endswith(
        "it is an empty file")
    torch.save({"args": argparse.Namespace(lr=1e-4), "weights": torch.zeros(2)}, tmp_path / "objects.pth")
    assert refusal(capsys, ["demo", "--checkpoint", str(tmp_path / "objects.pth")] + tiny_pair(tmp_path)) == (
        f"igev demo: --checkpoint: {tmp_path / 'objects.pth'} holds Python objects besides tensors, which "
        f"torch.load(weights_only=True) refuses (unpickling them could run code): save the model's state_dict() "
        f"instead")


def test_a_checkpoint_holding_no_state_dict(tmp_path, capsys):
    """A file of a tensor or a list: one line from every tool that loads weights (as a file that is no
    checkpoint)."""
    torch.save(torch.zeros(2), tmp_path / "tens.pth")
    torch.save([1, 2], tmp_path / "list.pth")
    tens, listed = str(tmp_path / "tens.pth"), str(tmp_path / "list.pth")
    assert refusal(capsys, ["demo", "--checkpoint", tens] + tiny_pair(tmp_path)) == (
        f"igev demo: --checkpoint: load_checkpoint: {tens} holds a Tensor, not a state dict")
    train = ["train", *TINY_TRAIN, "--num-steps", "1", "--logdir", str(tmp_path / "run")]
    assert refusal(capsys, train + ["--restore-ckpt", listed]) == (
        f"igev train: error: --restore-ckpt: load_checkpoint: {listed} holds a list, not a state dict")
    assert refusal(capsys, train + ["--pretrained-backbone", tens]) == (
        f"igev train: error: --pretrained-backbone {tens}: load_pretrained_backbone: {tens} holds a Tensor, not a "
        f"state dict")
    if all(importlib.util.find_spec(name) for name in ("onnx", "onnxscript")):  # export needs them first
        assert refusal(capsys, ["export", "--model", "rt-igev", "--height", "64", "--width", "64", "--checkpoint",
                                tens, "--out", str(tmp_path / "m.onnx")]) == (
            f"igev export: --checkpoint: load_checkpoint: {tens} holds a Tensor, not a state dict")
    with pytest.raises(TypeError, match="load_checkpoint: the given object holds a Tensor, not a state dict"):
        load_checkpoint(torch.nn.Linear(2, 2), torch.zeros(2))  # an object of the wrong type stays a TypeError


def test_train_refuses_unusable_numbers_before_building(tmp_path, capsys):
    """--lr, --wdecay, --grad-clip and --max-disp are checked with the other options: one line, before the
    network is built (no warning about its random backbone)."""
    train = ["train", *TINY_TRAIN, "--num-steps", "1", "--logdir", str(tmp_path / "run")]
    for option, value, message in (
            ("--grad-clip", "-1", "--grad-clip must be > 0, got -1"),
            ("--grad-clip", "0", "--grad-clip must be > 0, got 0"),
            ("--grad-clip", "nan", "--grad-clip must be > 0, got nan"),
            ("--lr", "-1", "--lr must be > 0 and finite, got -1"),
            ("--lr", "nan", "--lr must be > 0 and finite, got nan"),
            ("--lr", "inf", "--lr must be > 0 and finite, got inf"),
            ("--wdecay", "-1", "--wdecay must be >= 0 and finite, got -1")):
        assert refusal(capsys, train + [option, value]) == f"igev train: error: {message}", (option, value)
    hourglass = ("--max-disp must have max_disp // 4 (the cost volume's bins) a positive multiple of 8 for {} (its "
                 "hourglass halves the volume three times), e.g. 32, 64 or 192; got {}")
    for model, value in (("rt-igev", 0), ("rt-igev", 7), ("rt-igev", 48), ("igev-stereo", 100)):
        assert refusal(capsys, train + ["--model", model, "--max-disp", str(value)]) == (
            "igev train: error: " + hourglass.format(model, value))
    assert refusal(capsys, train + ["--model", "igev++", "--max-disp", "100"]) == (
        "igev train: error: --max-disp must be 768 for igev++ (its large-range volume has max_disp // 16 bins, which "
        "must be the 48 of its l_disp_range; 768 to 783 give the same network), got 100")
    for model, value in (("rt-igev", 32), ("rt-igev", 35), ("igev-stereo", 96), ("igev++", 768), ("igev++", 783)):
        check_args(parse_train(*TINY_TRAIN, "--model", model, "--max-disp", str(value)))  # values the check accepts


def test_train_checks_its_logdir_and_resume_state_first(tmp_path, capsys):
    train = ["train", *TINY_TRAIN, "--num-steps", "1"]
    assert refusal(capsys, train + ["--logdir", "/proc/x"]) == (
        "igev train: error: --logdir /proc/x: cannot write to /proc/x (No such file or directory)")
    (tmp_path / "notes.txt").write_text("my notes on the run\n")
    notes = str(tmp_path / "notes.txt")
    assert refusal(capsys, train + ["--logdir", notes]) == (
        f"igev train: error: --logdir {notes} is a file, expected a directory to write into")
    assert refusal(capsys, train + ["--logdir", str(tmp_path / "run"), "--resume", notes]) == (
        f"igev train: error: --resume: {notes} is not a PyTorch checkpoint (a torch.save .pth file): it is a text "
        f"file (first line 'my notes on the run')")
    (tmp_path / "empty.pth").write_bytes(b"")
    assert refusal(capsys, train + ["--logdir", str(tmp_path / "run"), "--resume", str(tmp_path / "empty.pth")]) == (
        f"igev train: error: --resume: {tmp_path / 'empty.pth'} is not a PyTorch checkpoint (a torch.save .pth "
        f"file): it is an empty file")


def test_export_checks_its_output_path_first(capsys):
    line = refusal(capsys, ["export", "--height", "64", "--width", "64", "--out", "/proc/x.onnx"])
    assert line.startswith("igev export: --out /proc/x.onnx: cannot write to /proc (")
    assert capsys.readouterr().out == ""  # refused before the network was built


def test_bench_threads_ops_and_outputs(tmp_path, capsys):
    assert refusal(capsys, ["bench", "--threads", "0"]) == "igev bench: --threads must be an int >= 1, got 0"
    assert refusal(capsys, ["bench", "--ops", "foo", "gwc_volume"]) == (
        "igev bench: --ops: unknown op foo (choose from gwc_volume, multi_range_volumes, geometry_lookup, "
        "context_upsample, network)")
    assert refusal(capsys, ["bench", "--quick", "--ops", "context_upsample"]) == (
        "igev bench: --ops context_upsample: the quick sweep has no case of these ops on cpu (it has "
        "geometry_lookup, gwc_volume, multi_range_volumes, network)")
    line = refusal(capsys, ["bench", "--quick", "--ops", "network", "--match", "kitti", "train"])
    assert line == ("igev bench: --match kitti train: no case of the quick sweep on cpu matches (its cases: network "
                    "small: rt-igev B1 64x128, 2 iters)")
    assert refusal(capsys, ["bench", "--json", str(tmp_path)]).endswith("is a directory, expected a file to write")
    for plot, suffix in (("x.foo", ".foo"), ("chart", "no extension")):  # matplotlib's refusal came after the sweep
        line = refusal(capsys, ["bench", "--quick", "--ops", "gwc_volume", "--plot", str(tmp_path / plot)])
        assert line.startswith(f"igev bench: --plot {tmp_path / plot}: the chart's format is its extension, one of "
                               f"matplotlib's ") and ".jpg, " in line and ".png, " in line
        assert line.endswith(f"; got {suffix}")
    assert refusal(capsys, ["bench", "--quick", "--ops", "gwc_volume", "--plot", "/proc/x/chart.png"]).startswith(
        "igev bench: --plot /proc/x/chart.png: cannot write to /proc/x (")
    assert refusal(capsys, ["bench", "--quick", "--full"]) == (
        "igev bench: argument --full: not allowed with argument --quick (see igev bench --help)")


def test_verify_refuses_zero_cases_and_takes_every_op(capsys):
    line = refusal(capsys, ["verify", "--cases", "0"])
    assert line == ("igev verify: argument --cases: must be a whole number >= 1 (cases per op and device), got '0' "
                    "(see igev verify --help)")
    from igev_ext import verify

    with pytest.raises(SystemExit):
        verify.main(["--cases", "-3"])
    assert "--cases: must be a whole number >= 1" in capsys.readouterr().err
    for main, argv in ((cli.main, ["verify"]), (verify.main, [])):  # before the checks, not after them
        line = refusal(capsys, argv + ["--quick", "--ops", "context_upsample", "--json", "/proc/x/y.json"], main=main)
        assert line == "igev verify: --json /proc/x/y.json: cannot write to /proc/x (No such file or directory)"
    args = cli.build_parser().parse_args(["verify", "--ops", "geometry_lookup", "gwc_volume"])
    assert args.ops == ["geometry_lookup", "gwc_volume"] and "geometry_lookup" in verify.OPS


def test_eval_max_disp_and_resolution(tmp_path, capsys):
    """Checked first (no dataset needed): a bound that would make every metric NaN, and a resolution that only
    MiddEval3 has."""
    argv = ["eval", "--dataset", "kitti", "--root", str(tmp_path), "--device", "cpu"]
    for value in ("0", "-1", "nan"):
        assert refusal(capsys, argv + ["--max-disp", value]) == f"igev eval: --max-disp must be > 0, got {value}"
    for resolution in ("Q", "F"):
        assert refusal(capsys, argv + ["--resolution", resolution]) == (
            "igev eval: --resolution chooses MiddEval3's F, H or Q: it applies to --dataset middlebury only, not "
            "--dataset kitti")


def test_float16_on_the_cpu_is_said_once(tmp_path, capsys):
    assert cli.main(["demo", "--precision", "float16"] + tiny_pair(tmp_path)) == 0
    err = capsys.readouterr().err
    assert err.count("--precision float16 on the CPU is slow") == 1 and "--precision bfloat16" in err
    assert cli.main(["demo", "--precision", "bfloat16"] + tiny_pair(tmp_path)) == 0
    assert "float16 on the CPU" not in capsys.readouterr().err


def test_a_tool_without_its_extra_names_it(tmp_path, capsys, monkeypatch):
    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")] + ["matplotlib"]:
        monkeypatch.setitem(sys.modules, name, None)  # as if matplotlib were not installed
    line = refusal(capsys, ["bench", "--quick", "--plot", str(tmp_path / "chart.png")], status=1)
    assert line == ("igev bench: --plot needs matplotlib, which is not installed: pip install 'igev_ext[tools]' "
                    "(or pip install matplotlib)")
    line = refusal(capsys, ["demo"] + tiny_pair(tmp_path), status=1)
    assert line == ("igev demo: drawing the disparity and the sheet needs matplotlib, which is not installed: "
                    "pip install 'igev_ext[tools]' (or pip install matplotlib)")


def test_igev_ext_imports_without_the_tools_extras():
    blocked = ("PIL", "tqdm", "matplotlib", "tensorboard", "onnx", "onnxscript", "onnxruntime", "skimage")
    script = (f"import sys\nfor name in {blocked!r}:\n    sys.modules[name] = None\n"
              "import igev_ext, igev_ext.verify, igevpp, igevpp.cli, igevpp.bench, igevpp.io\n"
              "print(igev_ext.backend().active)")
    result = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() in ("native", "reference")
