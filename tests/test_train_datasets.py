"""``igev train --dataset NAME --data-root DIR [--stage STAGE]`` on the official training sets
(igevpp.datasets through igevpp.training.data.DATASETS): two steps on tiny copies of every published
layout (tests/dataset_files.py), the loss limits the official rule gives each name, and the epoch reaching
the sets' augmentation, in the DataLoader's workers too."""

import json
import math
import os

import pytest
import torch

from dataset_files import (OFFICIAL_MIX_STAGES, make_eth3d, make_kitti, make_middeval3, make_middlebury2014,
                           make_mix_parts, make_sceneflow, make_vkitti2)
from helpers import one_thread, parse_train  # noqa: F401 (one_thread: a fixture)
from igevpp import cli, load_checkpoint
from igevpp.datasets import MIX_STAGES, build_training_set
from igevpp.models import RTIGEV
from igevpp.training import DATASETS, data, loss_limits, run_train
from igevpp.training.distributed import Distributed
from igevpp.training.validation import Validation

pytest.importorskip("PIL", reason="the dataset layouts are written with Pillow (pip install .[datasets])")
pytest.importorskip("kornia", reason="the official augmentation needs kornia (pip install .[datasets])")
pytestmark = pytest.mark.usefixtures("one_thread")

SIZE = {"height": 40, "width": 72}  # above the 32x64 crop plus the dense augmentor's 5 px (no scaling)
TRAIN = ["train", "--model", "rt-igev", "--device", "cpu", "--image-size", "32", "64", "--train-iters", "1",
         "--workers", "0", "--batch-size", "1", "--num-steps", "2", "--log-every", "1", "--save-every", "1"]


def sceneflow(root):
    return len(make_sceneflow(root, **SIZE))


def kitti(root, year):
    return len(make_kitti(root, year, **SIZE))


def middlebury2014(root):
    return len(make_middlebury2014(root, **SIZE))


def middeval3(root, resolution="H"):
    return len(make_middeval3(root, resolution, **SIZE))


def eth3d(root):
    return len(make_eth3d(root, **SIZE))


def mix(stage):
    """Writes every mixture's parts below root/<the official /data/StereoDatasets folder>; returns the size of
    ``stage``'s (the official weights)."""
    def write(root):
        parts = make_mix_parts(root, **SIZE)
        return sum(len(parts[label]) * weight for label, weight in OFFICIAL_MIX_STAGES[stage])

    return write


# Per name: writes the layout below root and returns how many samples the set has (pairs x the official
# fetch_dataloader's weights).
LAYOUTS = {
    "sceneflow": sceneflow,
    "kitti": lambda root: kitti(os.path.join(root, "2012"), 2012) + kitti(os.path.join(root, "2015"), 2015),
    "kitti2012": lambda root: kitti(root, 2012),
    "kitti2015": lambda root: kitti(root, 2015),
    "middlebury": lambda root: middlebury2014(root) + middeval3(root),  # MiddEval3 at H by default
    "middlebury2014": middlebury2014,
    "middeval3": middeval3,
    "eth3d": eth3d,
    "vkitti2": lambda root: len(make_vkitti2(root, **SIZE)),
    **{f"mix {stage}": mix(stage) for stage in OFFICIAL_MIX_STAGES},
}


def official_branch(name):
    """train_stereo.py's ``sequence_loss`` rule on its training set's name (a mix: the stage, its
    ``--train_datasets``): KITTI-style 192 px where "kitti" or "eth3d" is in it, else Scene Flow's."""
    return "kitti" if "kitti" in name or "eth3d" in name else "sceneflow"


def test_every_dataset_name_is_a_choice_with_the_official_loss_limits():
    names = [key for key in LAYOUTS if not key.startswith("mix ")]
    stages = [key[len("mix "):] for key in LAYOUTS if key.startswith("mix ")]
    assert set(DATASETS) == {"synthetic", "folder", "mix", *names} and set(MIX_STAGES) == set(stages)
    for name in names + ["synthetic", "folder"]:
        assert loss_limits("igev++", name).branch == official_branch(name), name
    for stage in stages:
        assert loss_limits("igev++", "mix", stage=stage).branch == official_branch(stage), stage


@pytest.mark.parametrize("name", list(LAYOUTS))
def test_two_steps_on_each_training_set(tmp_path, capsys, name):
    dataset, _, stage = name.partition(" ")
    samples = LAYOUTS[name](str(tmp_path / "data"))
    logdir = tmp_path / "run"
    argv = TRAIN + ["--dataset", dataset, "--data-root", str(tmp_path / "data"), "--logdir", str(logdir)]
    assert cli.main(argv + (["--stage", stage] if stage else [])) == 0
    out = capsys.readouterr().out
    assert f"; {samples} samples ({dataset}, 0 data workers)" in out
    assert f"igev train: data: {name}: {samples} samples" in out  # describe()'s first line
    assert f"igev train: loss limits: {official_branch(stage or dataset)} (" in out
    rows = [json.loads(line) for line in open(logdir / "rt-igev-stereo_curves.jsonl")]
    assert [r["step"] for r in rows if r["split"] == "train"] == [1, 2]
    assert all(math.isfinite(r["loss"]) and r["loss"] > 0 for r in rows)
    for step in (1, 2):  # the checkpoints: the official format, every name and shape of the network
        assert load_checkpoint(RTIGEV(), str(logdir / f"{step}_rt-igev-stereo.pth")).loaded > 0
    assert torch.load(logdir / "rt-igev-stereo_state.pth", weights_only=True)["step"] == 2


def test_dataset_errors_name_the_option(tmp_path, capsys):
    common = TRAIN + ["--logdir", str(tmp_path / "run")]
    assert run_train(parse_train(*common[1:], "--dataset", "kitti")) == 2
    assert "igev train: error: --dataset kitti needs --data-root DIR" in capsys.readouterr().err
    assert cli.main(common + ["--dataset", "eth3d", "--data-root", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("igev train: error: --dataset eth3d: ") and "two_view_training" in err
    assert cli.main(common + ["--dataset", "mix", "--data-root", str(tmp_path)]) == 2
    assert "--dataset mix needs --stage (one of the official mixtures: eth3d_train, " in capsys.readouterr().err
    assert cli.main(common + ["--dataset", "kitti", "--stage", "eth3d_train", "--data-root", str(tmp_path)]) == 2
    assert "--stage goes with --dataset mix, not --dataset kitti" in capsys.readouterr().err


def test_the_official_augmentation_options_reach_the_set(tmp_path, monkeypatch, capsys):
    """--spatial-scale, --saturation-range, --img-gamma, --noyjitter (the official script's options) and
    --sparse-yjitter go to build_training_set; the defaults are the model's script's; other sets refuse them."""
    import igevpp.datasets

    seen = []
    monkeypatch.setattr(igevpp.datasets, "build_training_set", lambda *a, **k: seen.append(k))
    common = TRAIN[1:] + ["--dataset", "kitti", "--data-root", str(tmp_path)]
    DATASETS["kitti"](parse_train(*common))
    DATASETS["kitti"](parse_train(*common, "--spatial_scale", "-0.2", "0.4", "--saturation-range", "0.5", "1.2",
                                  "--img-gamma", "0.9", "1.1", "0.8", "1.2", "--noyjitter", "--sparse-yjitter"))
    assert seen[0] == {"model": "rt-igev", "stage": None, "seed": 666, "yjitter": True, "sparse_yjitter": False}
    assert seen[1] == dict(seen[0], yjitter=False, sparse_yjitter=True, scale_range=(-0.2, 0.4),
                           saturation=(0.5, 1.2), gamma=(0.9, 1.1, 0.8, 1.2))
    for extra, message in ((["--dataset", "synthetic", "--sparse-yjitter"],
                            "--sparse-yjitter: the official augmentation is for the official sets"),
                           (common[-4:] + ["--spatial-scale", "0.5", "0.1"],
                            "--spatial-scale must be LO HI with LO <= HI, got 0.5 0.1"),
                           (common[-4:] + ["--img-gamma", "1", "0.5", "1", "1"], "--img-gamma must be GAMMA_LO")):
        assert run_train(parse_train(*TRAIN[1:], "--logdir", str(tmp_path / "run"), *extra)) == 2
        assert message in capsys.readouterr().err


def test_each_epoch_reaches_the_augmentation_in_the_workers(tmp_path):
    """Sample i of epoch e, from the trainer's loader in a worker process, is that of an independently
    built set at epoch e; epochs draw differently."""
    make_kitti(str(tmp_path), 2015, n=3, **SIZE)
    args = parse_train("--model", "rt-igev", "--dataset", "kitti2015", "--data-root", str(tmp_path), "--image-size",
                       "32", "64", "--batch-size", "1", "--workers", "1", "--seed", "5")
    loader, _ = data.training_loader(data.build_dataset(args), args, Distributed(), torch.device("cpu"))
    fresh = build_training_set("kitti2015", str(tmp_path), (32, 64), seed=5)
    drawn = {}
    for epoch in (0, 1):
        loader.sampler.set_epoch(epoch)
        order = list(loader.sampler)
        fresh.set_epoch(epoch)
        for index, batch in zip(order, loader):
            expected = fresh[index]
            assert all(torch.equal(got[0], want) for got, want in zip(batch, expected)), (epoch, index)
            drawn[epoch, index] = expected[0]
    assert not torch.equal(drawn[0, 0], drawn[1, 0])


def test_held_out_samples_are_the_same_at_every_epoch(tmp_path):
    make_kitti(str(tmp_path), 2015, n=2, **SIZE)
    dataset = build_training_set("kitti2015", str(tmp_path), (32, 64), seed=1)
    torch.manual_seed(0)
    model = RTIGEV().eval()
    validation = Validation.holdout(dataset, [1], 192, seed=1)
    first = validation.run(model, 1, Distributed())
    before = dataset[1][0]
    dataset.set_epoch(3)  # as the trainer does at the next epoch
    assert not torch.equal(dataset[1][0], before)  # the training draws move on
    assert validation.run(model, 1, Distributed()) == first
