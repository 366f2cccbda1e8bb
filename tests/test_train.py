"""``igev train`` (igevpp.training, igevpp.data): the datasets, CPU training steps, checkpoints and
resume, and a two-process gloo DDP run through ``python -m igevpp.train``."""

import argparse
import io
import json
import math
import os
import subprocess
import sys

import pytest
import torch
import torch.nn.functional as F

from helpers import TINY_TRAIN as TINY, one_thread, parse_train as parse  # noqa: F401 (one_thread: a fixture)
from igevpp import io as igev_io
from igevpp import load_checkpoint
from igevpp.data import FolderStereo, SyntheticStereo
from igevpp.models import IGEVPlusPlus, IGEVStereo
from igevpp.training import TrainError, build_model, check_args, run_train, train, training_convolutions

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
pytestmark = pytest.mark.usefixtures("one_thread")


def test_synthetic_pairs_match_at_the_ground_truth():
    dataset = SyntheticStereo(size=(64, 128), length=6, max_disp=24, seed=1)
    left, right, disp, valid = dataset[3]
    assert left.shape == right.shape == (3, 64, 128) and disp.shape == (1, 64, 128) and valid.shape == (64, 128)
    assert 0 <= left.min() and left.max() <= 255 and 0 <= disp.min() and disp.max() <= 24 and valid.all()
    assert all(torch.equal(a, b) for a, b in zip(dataset[3], SyntheticStereo((64, 128), 6, 24, seed=1)[3]))
    assert not torch.equal(dataset[3][2], dataset[4][2])

    height, width = 64, 128
    x = torch.arange(width, dtype=torch.float32).expand(height, width)
    grid_y = torch.linspace(-1, 1, height).view(height, 1).expand(height, width)
    for index in range(len(dataset)):
        left, right, disp, _ = dataset[index]

        def matched(d):  # fraction of left pixels whose colour the right view has at x - d
            grid = torch.stack([2 * (x - d) / (width - 1) - 1, grid_y], -1)[None]
            warped = F.grid_sample(right[None], grid, align_corners=True)[0]
            return ((warped - left).abs().mean(0) < 10)[x - d >= 0].float().mean().item()

        assert matched(disp[0]) > 0.75 > 0.5 > matched(disp[0] + 3)  # occlusions and noise aside, it matches


def test_folder_dataset(tmp_path):
    generator = torch.Generator().manual_seed(0)
    for sub in ("left", "right", "disp"):
        (tmp_path / sub).mkdir()
    images = {}
    for name in ("a", "b"):
        left = (torch.rand(40, 72, 3, generator=generator) * 255).to(torch.uint8)
        right = (torch.rand(40, 72, 3, generator=generator) * 255).to(torch.uint8)
        disp = torch.rand(40, 72, generator=generator) * 50
        disp[0, 0] = float("inf")
        igev_io.write_image(tmp_path / "left" / f"{name}.png", left)
        igev_io.write_image(tmp_path / "right" / f"{name}.png", right)
        igev_io.write_pfm(tmp_path / "disp" / f"{name}.pfm", disp)
        images[name] = left, right, disp
    dataset = FolderStereo(str(tmp_path))
    left, right, disp, valid = dataset[1]
    assert torch.equal(left, images["b"][0].permute(2, 0, 1).float())
    assert torch.equal(right, images["b"][1].permute(2, 0, 1).float())
    assert disp[0, 0, 0] == 0 and valid[0, 0] == 0 and valid.sum() == 40 * 72 - 1
    assert torch.equal(disp[0, 1:], images["b"][2][1:])

    cropped = FolderStereo(str(tmp_path), crop_size=(32, 64))
    torch.manual_seed(0)
    left, right, disp, valid = cropped[0]
    assert left.shape == (3, 32, 64) and disp.shape == (1, 32, 64) and valid.shape == (32, 64)
    full_left = images["a"][0].permute(2, 0, 1).float()
    offsets = [(y, x) for y in range(9) for x in range(9) if torch.equal(full_left[:, y:y + 32, x:x + 64], left)]
    assert len(offsets) == 1  # a window of the image, the same one in all maps
    (y, x), = offsets
    assert torch.equal(disp[0][valid > 0], images["a"][2][y:y + 32, x:x + 64][valid > 0])

    with pytest.raises(ValueError, match="smaller than the crop"):
        FolderStereo(str(tmp_path), crop_size=(64, 64))[0]
    (tmp_path / "right" / "b.png").unlink()
    with pytest.raises(ValueError, match="1 name.*: b"):
        FolderStereo(str(tmp_path))


def test_cpu_steps_reduce_the_loss(tmp_path):
    out = io.StringIO()
    result = train(parse(*TINY, "--batch-size", "2", "--num-steps", "12", "--lr", "1e-3", "--log-every", "4",
                         "--save-every", "100", "--logdir", str(tmp_path)), stream=out)
    losses = [record["loss"] for record in result["history"]]
    assert [record["step"] for record in result["history"]] == [4, 8, 12] and all(map(math.isfinite, losses))
    assert losses[-1] < 0.7 * losses[0], out.getvalue()
    assert "step 12/12  loss" in out.getvalue() and "it/s" in out.getvalue()
    assert result["step"] == 12 and os.path.isfile(tmp_path / "rt-igev-stereo.pth")


def test_resume_continues_the_schedule(tmp_path):
    common = [*TINY, "--batch-size", "1", "--num-steps", "4", "--save-every", "2", "--log-every", "1"]
    straight = train(parse(*common, "--logdir", str(tmp_path / "a")), stream=io.StringIO())
    first = train(parse(*common, "--logdir", str(tmp_path / "b"), "--stop-at", "2"), stream=io.StringIO())
    assert first["step"] == 2 and first["weights"] is None and os.path.isfile(tmp_path / "b" / "2_rt-igev-stereo.pth")
    out = io.StringIO()
    resumed = train(parse(*common, "--logdir", str(tmp_path / "b"), "--resume"), stream=out)

    state = tmp_path / "b" / "rt-igev-stereo_state.pth"
    assert f"igev train: resumed from step 2 ({state})" in out.getvalue()
    closing = out.getvalue().splitlines()[-1]  # steps, time, final loss (the last step's: a line per step here)
    assert closing.startswith("igev train: done: steps 3..4 (2 steps, 0 skipped) in ")
    assert closing.endswith(f" s, final loss {resumed['history'][-1]['loss']:.4f}; checkpoint {resumed['weights']}")
    assert resumed["step"] == 4 and [r["step"] for r in resumed["history"]] == [3, 4]
    assert [r["lr"] for r in resumed["history"]] == [r["lr"] for r in straight["history"][2:]]
    assert [r["loss"] for r in resumed["history"]] == pytest.approx([r["loss"] for r in straight["history"][2:]],
                                                                    rel=1e-5)
    a = torch.load(straight["state"], weights_only=True)
    b = torch.load(resumed["state"], weights_only=True)
    assert a["step"] == b["step"] == 4 and a["scheduler"]["last_epoch"] == b["scheduler"]["last_epoch"] == 4
    assert all(torch.allclose(a["model"][k], b["model"][k], rtol=1e-5, atol=1e-7) for k in a["model"])
    weights = torch.load(resumed["weights"], weights_only=True)  # the official format: DataParallel names
    assert all(k.startswith("module.") for k in weights)

    assert run_train(parse(*common, "--logdir", str(tmp_path / "b"), "--resume")) == 2  # already at step 4
    assert run_train(parse(*TINY, "--num-steps", "8", "--logdir", str(tmp_path / "b"), "--resume")) == 2


def test_igevpp_steps_and_official_format_weights(tmp_path):
    result = train(parse(*TINY, "--model", "igev++", "--train-iters", "2", "--gt-limits", "kitti", "--batch-size", "1",
                         "--num-steps", "2", "--log-every", "1", "--logdir", str(tmp_path)), stream=io.StringIO())
    assert [r["step"] for r in result["history"]] == [1, 2] and all(math.isfinite(r["loss"]) for r in result["history"])
    assert os.path.basename(result["weights"]) == "igev++.pth"  # not the official igev-stereo: IGEV-Stereo's too
    report = load_checkpoint(IGEVPlusPlus(), result["weights"])  # strict: every name and shape
    assert report.stripped_prefix == "module." and report.loaded > 0


def test_igev_stereo_steps_beside_igevpp_in_one_logdir(tmp_path):
    """IGEV-Stereo trains with its official recipe (one initial disparity, 192 px limits); its checkpoints
    and IGEV++'s, whose official scripts both name them igev-stereo, keep apart in one --logdir."""
    common = [*TINY, "--train-iters", "2", "--batch-size", "1", "--num-steps", "2", "--log-every", "1", "--logdir",
              str(tmp_path)]
    out = io.StringIO()
    stereo = train(parse(*common, "--model", "igev-stereo"), stream=out)
    assert [r["step"] for r in stereo["history"]] == [1, 2] and all(math.isfinite(r["loss"]) for r in stereo["history"])
    assert "igev train: igev-stereo (" in out.getvalue()
    assert "loss limits: sceneflow (initial disparities 192 px, iterations 192 px)" in out.getvalue()
    plusplus = train(parse(*common, "--model", "igev++"), stream=io.StringIO())
    assert {os.path.basename(r["weights"]) for r in (stereo, plusplus)} == {"igev-stereo.pth", "igev++.pth"}
    assert load_checkpoint(IGEVStereo(), stereo["weights"]).loaded > 0  # strict: every name and shape
    assert load_checkpoint(IGEVPlusPlus(), plusplus["weights"]).loaded > 0
    for path in (stereo["state"], plusplus["state"]):  # each run's own state, which --resume reads
        assert torch.load(path, weights_only=True)["config"]["model"] in path


def test_architecture_options_per_model():
    """--n-gru-layers and --hidden-dims reach IGEV++ and IGEV-Stereo (three levels), not RT-IGEV (one GRU)."""
    for model in ("igev++", "igev-stereo"):
        args = parse(*TINY, "--model", model, "--precision", "float32", "--n-gru-layers", "2", "--hidden-dims", "64",
                     "64", "64")
        check_args(args)
        network = build_model(args)
        assert network.n_gru_layers == 2 and list(network.hidden_dims) == [64, 64, 64]
        assert len(network.update_block.gru04.convz.weight) == 64  # the 1/4 GRU's hidden state
        with pytest.raises(TrainError, match=r"--hidden-dims.*hidden_dims must have three entries"):
            build_model(parse(*TINY, "--model", model, "--precision", "float32", "--hidden-dims", "64"))
    with pytest.raises(TrainError, match=r"--n-gru-layers is an option of the multi-level GRU networks \(igev\+\+, "
                                         r"igev-stereo\); rt-igev has one GRU"):
        check_args(parse(*TINY, "--n-gru-layers", "2"))


@pytest.mark.parametrize("precision", ["bfloat16", "float16"])
def test_mixed_precision_steps(tmp_path, precision):
    result = train(parse(*TINY, "--precision", precision, "--batch-size", "1", "--num-steps", "1", "--log-every", "1",
                         "--logdir", str(tmp_path)), stream=io.StringIO())
    assert all(math.isfinite(record["loss"]) for record in result["history"])
    scaler = torch.load(result["state"], weights_only=True)["scaler"]
    assert bool(scaler) == (precision == "float16")  # a GradScaler for float16 only
    assert precision == "bfloat16" or scaler["scale"] <= 65536.0


@pytest.mark.parametrize("autotuned", [False, True])
def test_training_steps_autotune_cudnn_on_cuda_only(autotuned):
    """A CUDA step runs with cuDNN's autotuner and leaves the caller's setting as it was; other devices keep it."""
    before = torch.backends.cudnn.benchmark
    torch.backends.cudnn.benchmark = autotuned
    try:
        with training_convolutions("cuda", "bfloat16"):
            assert torch.backends.cudnn.benchmark
        assert torch.backends.cudnn.benchmark == autotuned
        for precision in ("float32", "bfloat16"):
            with training_convolutions("cpu", precision):
                assert torch.backends.cudnn.benchmark == autotuned
    finally:
        torch.backends.cudnn.benchmark = before


def test_bad_settings_are_refused(tmp_path, capsys):
    assert run_train(parse(*TINY, "--image-size", "40", "64", "--logdir", str(tmp_path))) == 2
    assert "multiples of 32" in capsys.readouterr().err
    assert run_train(parse(*TINY, "--dataset", "folder", "--logdir", str(tmp_path))) == 2
    assert "--data-root" in capsys.readouterr().err


def test_help_gives_every_models_defaults_from_the_registry():
    """--image-size, --spatial-scale and --gt-limits name each model's official values (igevpp.registry)."""
    from igevpp.training import add_train_arguments

    helps = {action.dest: action.help for action in add_train_arguments(argparse.ArgumentParser())._actions}
    assert helps["image_size"].endswith("(default: the official script's, 256 768 for igev++, 320 768 for rt-igev, "
                                        "320 736 for igev-stereo)")
    assert helps["spatial_scale"].endswith("(default: --model's script's, -0.4 0.8 for igev++, -0.4 0.8 for rt-igev, "
                                           "-0.2 0.4 for igev-stereo)")
    assert helps["gt_limits"].endswith("in px: igev++: sceneflow 192/384/700 for the initial disparities and 700 for "
                                       "the iterations, kitti 192; rt-igev: 192 in both; igev-stereo: --max-disp "
                                       "(192 by default) in both")


def test_ddp_two_processes_gloo(tmp_path):
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
               "-m", "igevpp.train", *TINY, "--batch-size", "1", "--num-steps", "2", "--log-every", "1",
               "--val-holdout", "3", "--validate-every", "2", "--valid-iters", "1", "--logdir", str(tmp_path)]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    result = subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "on 2 x cpu" in result.stdout and "step 2/2  loss" in result.stdout
    # the held-out samples are shared out (2 and 1) and scored as one set
    assert "step 2: validation on held-out (3 training samples)" in result.stdout
    (row,) = [r for r in map(json.loads, open(tmp_path / "rt-igev-stereo_curves.jsonl")) if r["split"] == "val"]
    assert row["images"] == 3 and row["pixels"] == 3 * 32 * 64
    state = torch.load(tmp_path / "rt-igev-stereo_state.pth", weights_only=True)
    assert state["step"] == 2 and state["world_size"] == 2
