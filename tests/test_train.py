"""``igev train`` (igevpp.train, igevpp.data): the official loss, the datasets, CPU training steps,
checkpoints and resume, and a two-process gloo DDP run."""

import argparse
import io
import math
import os
import subprocess
import sys

import pytest
import torch
import torch.nn.functional as F

from igevpp import io as igev_io
from igevpp import load_checkpoint
from igevpp.data import FolderStereo, SyntheticStereo
from igevpp.models import IGEVPlusPlus
from igevpp.train import OFFICIAL, add_train_arguments, iteration_weights, run_train, sequence_loss, train

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY = ["--model", "rt-igev", "--device", "cpu", "--image-size", "32", "64", "--train-iters", "1", "--workers", "0",
        "--synthetic-max-disp", "16", "--synthetic-length", "64"]


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """One intra-op thread: these steps are tiny, and with two threads on a busy 2-core machine
    OpenMP's spin-waiting makes them up to 20x slower."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def parse(*argv):
    return add_train_arguments(argparse.ArgumentParser()).parse_args(list(argv))


def official_loss(init_disps, iter_preds, gt, valid, weights, limits, limit, gamma=0.9):
    """The official ``sequence_loss`` written out: boolean-mask indexing, ``F.smooth_l1_loss`` means,
    the iteration weight ``(gamma ** (15 / (n - 1))) ** (n - i - 1)``."""
    mag = torch.sum(gt ** 2, dim=1).sqrt()
    loss = 0.0
    for pred, weight, lim in zip(init_disps, weights, limits):
        m = ((valid >= 0.5) & (mag < lim)).unsqueeze(1)
        loss = loss + weight * F.smooth_l1_loss(pred[m], gt[m], reduction="mean")
    m = ((valid >= 0.5) & (mag < limit)).unsqueeze(1)
    n = len(iter_preds)
    for i, pred in enumerate(iter_preds):
        loss = loss + (gamma ** (15 / (n - 1))) ** (n - i - 1) * (pred - gt).abs()[m].mean()
    return loss


def test_loss_hand_computed():
    inf = float("inf")
    gt = torch.tensor([[[[1.0, 2.0, 800.0], [inf, 250.0, 500.0]]]])
    valid = torch.tensor([[[1.0, 1.0, 1.0], [0.0, 1.0, 1.0]]])
    # IGEV++ Scene Flow masks: |gt| < 192 -> {1, 2}; < 384 -> {1, 2, 250}; < 700 -> {1, 2, 250, 500}
    init = [gt + 0.5, gt + 2.0, gt - 0.3]  # smooth-L1 0.125, 1.5, 0.045 on every pixel
    offsets = torch.tensor([[[[0.1, -0.2, 5.0], [7.0, 0.3, -0.4]]]])
    preds = [gt + 1.0, gt - 0.5, gt + offsets]  # L1 means 1, 0.5, (0.1 + 0.2 + 0.3 + 0.4) / 4
    loss, metrics = sequence_loss(init, preds, gt, valid)
    adjusted = 0.9 ** (15 / 2)
    expected = 1.0 * 0.125 + 0.5 * 1.5 + 0.2 * 0.045 + adjusted ** 2 * 1.0 + adjusted * 0.5 + 0.25
    assert loss.item() == pytest.approx(expected, abs=1e-4)  # fp32: gt + offset rounds near 500
    assert metrics["epe"].item() == pytest.approx(0.25, abs=1e-4)
    assert metrics["1px"].item() == 1.0 and metrics["3px"].item() == 1.0

    # RT-IGEV: one initial disparity, weight 1, everything masked at 192 -> {1, 2}
    limits, limit = OFFICIAL["rt-igev"]["gt_limits"]["sceneflow"]
    loss, _ = sequence_loss(gt + 2.0, preds, gt, valid, OFFICIAL["rt-igev"]["init_weights"], limits, limit)
    assert loss.item() == pytest.approx(1.5 + adjusted ** 2 + adjusted * 0.5 + 0.15, abs=1e-4)

    assert iteration_weights(22)[0] == pytest.approx(0.9 ** 15) and iteration_weights(22)[-1] == 1.0
    assert iteration_weights(1) == [1.0]  # the official formula divides by zero here
    zero, _ = sequence_loss([gt] * 3, [gt + 1], gt, torch.zeros_like(valid))  # nothing valid: 0, not NaN
    assert zero.item() == 0.0


@pytest.mark.parametrize("model", ["igev++", "rt-igev"])
def test_loss_and_gradients_equal_the_official_formula(model):
    generator = torch.Generator().manual_seed(0)
    gt = torch.rand(2, 1, 8, 16, generator=generator) * 800
    valid = (torch.rand(2, 8, 16, generator=generator) > 0.2).float()
    count = len(OFFICIAL[model]["init_weights"])
    init = [(gt + torch.randn(gt.shape, generator=generator) * 3).requires_grad_() for _ in range(count)]
    preds = [(gt + torch.randn(gt.shape, generator=generator) * 2).requires_grad_() for _ in range(4)]
    for ranges in ("sceneflow", "kitti"):
        limits, limit = OFFICIAL[model]["gt_limits"][ranges]
        ours, _ = sequence_loss(init if count > 1 else init[0], preds, gt, valid, OFFICIAL[model]["init_weights"],
                                limits, limit)
        grads = torch.autograd.grad(ours, init + preds)
        theirs = official_loss(init, preds, gt, valid, OFFICIAL[model]["init_weights"], limits, limit)
        expected = torch.autograd.grad(theirs, init + preds)
        assert ours.item() == pytest.approx(theirs.item(), rel=1e-5)
        assert all(torch.allclose(a, b, rtol=1e-5, atol=1e-9) for a, b in zip(grads, expected))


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
    resumed = train(parse(*common, "--logdir", str(tmp_path / "b"), "--resume"), stream=io.StringIO())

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
    assert result["weights"].endswith("igev-stereo.pth")
    report = load_checkpoint(IGEVPlusPlus(), result["weights"])  # strict: every name and shape
    assert report.stripped_prefix == "module." and report.loaded > 0


@pytest.mark.parametrize("precision", ["bfloat16", "float16"])
@pytest.mark.filterwarnings("ignore:Detected call of `lr_scheduler.step")  # a skipped fp16 step, as officially
def test_mixed_precision_steps(tmp_path, precision):
    result = train(parse(*TINY, "--precision", precision, "--batch-size", "1", "--num-steps", "1", "--log-every", "1",
                         "--logdir", str(tmp_path)), stream=io.StringIO())
    assert all(math.isfinite(record["loss"]) for record in result["history"])
    scaler = torch.load(result["state"], weights_only=True)["scaler"]
    assert bool(scaler) == (precision == "float16")  # a GradScaler for float16 only
    assert precision == "bfloat16" or scaler["scale"] <= 65536.0


def test_bad_settings_are_refused(tmp_path, capsys):
    assert run_train(parse(*TINY, "--image-size", "40", "64", "--logdir", str(tmp_path))) == 2
    assert "multiples of 32" in capsys.readouterr().err
    assert run_train(parse(*TINY, "--dataset", "folder", "--logdir", str(tmp_path))) == 2
    assert "--data-root" in capsys.readouterr().err


def test_ddp_two_processes_gloo(tmp_path):
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
               "-m", "igevpp.train", *TINY, "--batch-size", "1", "--num-steps", "2", "--log-every", "1",
               "--logdir", str(tmp_path)]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    result = subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "on 2 x cpu" in result.stdout and "step 2/2  loss" in result.stdout
    state = torch.load(tmp_path / "rt-igev-stereo_state.pth", weights_only=True)
    assert state["step"] == 2 and state["world_size"] == 2
