"""What ``igev train`` writes and says (igevpp.training.logs, checkpoint, memory, validation): the curves
in TensorBoard event files and JSON lines (read back, a resume purging what its state does not hold),
--keep-last, validation rows on held-out samples and on an ``igev eval`` set, the memory estimate and
its refusal, the default number of workers."""

import importlib.util
import io
import json
import os
import sys

import pytest
import torch

from dataset_files import make_eth3d, make_kitti
from helpers import TINY_TRAIN, one_thread, parse_train  # noqa: F401 (one_thread: a fixture)
from igevpp import evaluate
from igevpp import load_checkpoint
from igevpp.bench import saved_for_backward
from igevpp.data import SyntheticStereo
from igevpp.demo import predict
from igevpp.models import RTIGEV
from igevpp.training import Distributed, OFFICIAL, data, forward_loss, loss_limits, memory, run_train, train
from igevpp.training.logs import CurveLog
from igevpp.training.validation import combine

pytestmark = pytest.mark.usefixtures("one_thread")
needs_tensorboard = pytest.mark.skipif(importlib.util.find_spec("tensorboard") is None,
                                       reason="the TensorBoard curves need tensorboard: pip install .[tools]")


def rows(path, split="train"):
    return [row for row in map(json.loads, open(path)) if row["split"] == split]


@needs_tensorboard
def test_curves_in_tensorboard_and_json_lines_and_a_resume_drops_what_its_state_lacks(tmp_path):
    from tensorboard.backend.event_processing import event_accumulator

    common = [*TINY_TRAIN, "--batch-size", "1", "--num-steps", "4", "--log-every", "1", "--logdir", str(tmp_path)]
    first = train(parse_train(*common, "--stop-at", "2"), stream=io.StringIO())
    older = tmp_path / "step2_state.pth"
    os.replace(first["state"], older)
    ahead = train(parse_train(*common, "--resume", str(older), "--stop-at", "3"), stream=io.StringIO())
    assert [r["step"] for r in rows(ahead["curves"])] == [1, 2, 3]
    resumed = train(parse_train(*common, "--resume", str(older)), stream=io.StringIO())  # from step 2 again
    logged = rows(resumed["curves"])
    assert [r["step"] for r in logged] == [1, 2, 3, 4]  # the second run's step 3 is gone, this one's is in
    assert logged[2:] == [dict(r, split="train") for r in resumed["history"]]
    assert {"loss", "epe", "1px", "3px", "lr", "skipped"} <= set(logged[0])

    events = event_accumulator.EventAccumulator(str(tmp_path))
    events.Reload()
    for key in ("loss", "epe", "1px", "3px", "lr"):
        scalars = events.Scalars(f"train/{key}")
        assert [s.step for s in scalars] == [1, 2, 3, 4], key  # TensorBoard purged the second run's step 3
        assert [s.value for s in scalars] == pytest.approx([r[key] for r in logged], rel=1e-6)


def test_without_tensorboard_the_curves_are_json_lines_and_the_extra_is_named(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # what a missing tensorboard gives
    curves = CurveLog(str(tmp_path), "run", 0)
    curves.write("train", 5, {"loss": 1.5, "epe": float("nan")})
    curves.close()
    assert curves.writer is None and "pip install 'igev_ext[tools]' (or pip install tensorboard)" in curves.note and curves.path in curves.note
    assert [json.loads(line) for line in open(curves.path)] == [{"split": "train", "step": 5, "loss": 1.5, "epe": None}]
    assert os.listdir(tmp_path) == ["run_curves.jsonl"]


def test_keep_last_prunes_the_oldest_numbered_weights(tmp_path):
    (tmp_path / "7_other-run.pth").write_bytes(b"not ours")
    out = io.StringIO()
    train(parse_train(*TINY_TRAIN, "--batch-size", "1", "--num-steps", "6", "--save-every", "2", "--keep-last", "2",
                      "--log-every", "6", "--logdir", str(tmp_path)), stream=out)
    pth = sorted(name for name in os.listdir(tmp_path) if name.endswith(".pth"))
    assert pth == ["4_rt-igev-stereo.pth", "6_rt-igev-stereo.pth", "7_other-run.pth", "rt-igev-stereo.pth",
                   "rt-igev-stereo_state.pth"]
    assert f"removed {tmp_path / '2_rt-igev-stereo.pth'} (--keep-last 2)" in out.getvalue()


def test_validation_on_held_out_samples_is_logged_and_scores_the_trained_weights(tmp_path):
    out = io.StringIO()
    result = train(parse_train(*TINY_TRAIN, "--batch-size", "2", "--num-steps", "4", "--val-holdout", "3",
                               "--validate-every", "2", "--valid-iters", "2", "--log-every", "2",
                               "--logdir", str(tmp_path)), stream=out)
    assert "61 samples (synthetic" in out.getvalue()  # 64 less the 3 held out
    logged = rows(result["curves"], "val")
    assert [r["step"] for r in logged] == [2, 4] and [r["images"] for r in logged] == [3, 3]
    assert logged == [dict(r, split="val") for r in result["validation"]]
    assert "validation on held-out (3 training samples): EPE" in out.getvalue()

    # oracle: the final weights in eval mode on samples 61..63, float64 means by hand over |gt| < 192
    model = RTIGEV()
    load_checkpoint(model, result["weights"])
    model.eval()
    dataset = SyntheticStereo((32, 64), 64, 16, seed=666)
    epes, bad3, pixels = [], 0, 0
    with torch.no_grad():
        for index in (61, 62, 63):
            left, right, disp, valid = dataset[index]
            pred = model(left[None], right[None], iters=2, test_mode=True)[0].double()
            mask = (valid[None] >= 0.5) & (disp.abs() < OFFICIAL["rt-igev"].gt_limits["sceneflow"][1])
            error = (pred - disp.double()).abs()[mask]
            epes.append(error.mean().item())
            bad3, pixels = bad3 + (error > 3).sum().item(), pixels + error.numel()
    assert logged[-1]["epe"] == pytest.approx(sum(epes) / 3, rel=1e-5)
    assert logged[-1]["bad3"] == pytest.approx(100 * bad3 / pixels, rel=1e-5, abs=1e-9)


def test_validation_on_an_igev_eval_set(tmp_path):
    make_kitti(str(tmp_path / "kitti"), 2015, height=40, width=70)
    result = train(parse_train(*TINY_TRAIN, "--batch-size", "1", "--num-steps", "2", "--val-dataset", "kitti",
                               "--val-root", str(tmp_path / "kitti"), "--validate-every", "2", "--valid-iters", "1",
                               "--log-every", "2", "--logdir", str(tmp_path / "run")), stream=io.StringIO())
    (row,) = rows(result["curves"], "val")
    model = RTIGEV()
    load_checkpoint(model, result["weights"])
    model.eval()
    with torch.no_grad():  # what igev eval gives for the final weights
        expected = evaluate.evaluate("kitti", evaluate.find_samples("kitti", str(tmp_path / "kitti")),
                                     lambda left, right: predict(model, left, right, 1)[0], 192, log=lambda _: None)
    assert row["step"] == 2 and row["images"] == 2
    for key in ("epe", "bad1", "bad3", "d1"):
        assert row[key] == pytest.approx(expected[key], rel=1e-6), key


@pytest.mark.parametrize("dataset", ["kitti2012", "eth3d"])
def test_validation_on_kitti2012_and_eth3d_scores_as_igev_eval(tmp_path, dataset):
    """--val-dataset takes every igev eval set: KITTI 2012 per region (noc, all), ETH3D per image, the line
    naming the metrics igev eval reports first."""
    if dataset == "kitti2012":
        make_kitti(str(tmp_path / "data"), 2012, n=3, height=40, width=70)
    else:
        make_eth3d(str(tmp_path / "data"), height=40, width=70)
    out = io.StringIO()
    result = train(parse_train(*TINY_TRAIN, "--batch-size", "1", "--num-steps", "2", "--val-dataset", dataset,
                               "--val-root", str(tmp_path / "data"), "--validate-every", "2", "--valid-iters", "1",
                               "--log-every", "2", "--logdir", str(tmp_path / "run")), stream=out)
    (row,) = rows(result["curves"], "val")
    model = RTIGEV()
    load_checkpoint(model, result["weights"])
    model.eval()
    with torch.no_grad():
        expected = evaluate.evaluate(dataset, evaluate.find_samples(dataset, str(tmp_path / "data")),
                                     lambda left, right: predict(model, left, right, 1)[0], None, log=lambda _: None)
    assert row["step"] == 2
    for key, value in expected.items():
        assert row[key] == pytest.approx(value, rel=1e-6, nan_ok=True), key
    line = next(text for text in out.getvalue().splitlines() if "validation on" in text)
    assert line.split(": ", 3)[-1].split(", ")[0].split(" ")[:-1] == evaluate.metric_label(
        evaluate.HEADLINE[dataset][0]).split(" ")


def test_validation_shards_combine_per_region_as_one_accumulator():
    """KITTI 2012's summaries hold two regions' metrics (keys suffixed -noc, -all): each combines on its own."""
    from igevpp.metrics import MetricAccumulator

    generator = torch.Generator().manual_seed(1)
    whole = {region: MetricAccumulator(False) for region in ("noc", "all")}
    shards = [{region: MetricAccumulator(False) for region in ("noc", "all")} for _ in range(3)]
    for i, size in enumerate((30, 50, 20, 70, 40)):
        gt = torch.rand(size, generator=generator) * 10
        pred = gt + torch.randn(size, generator=generator) * 2
        for region, keep in (("noc", 0.5), ("all", 0.2)):
            valid = torch.rand(size, generator=generator) > keep
            whole[region].update(pred, gt, valid)
            shards[i % 3][region].update(pred, gt, valid)

    def suffixed(accumulators):
        return {evaluate.region_key(k, r): v for r, a in accumulators.items() for k, v in a.summary().items()}

    combined, expected = combine([suffixed(s) for s in shards], False, ("noc", "all")), suffixed(whole)
    assert combined.keys() == expected.keys()
    for key in expected:
        assert combined[key] == pytest.approx(expected[key], rel=1e-12), key


@pytest.mark.parametrize("pool_pixels", [True, False])
def test_validation_shards_combine_as_one_accumulator(pool_pixels):
    from igevpp.metrics import MetricAccumulator

    generator = torch.Generator().manual_seed(0)
    images = []
    for size in (30, 50, 20, 70, 40):
        gt = torch.rand(size, generator=generator) * 10
        images.append((gt + torch.randn(size, generator=generator) * 2, gt, torch.rand(size, generator=generator) > 0.3))
    images.append((torch.zeros(4), torch.ones(4), torch.zeros(4, dtype=torch.bool)))  # nothing counted: skipped
    whole, shards = MetricAccumulator(pool_pixels), [MetricAccumulator(pool_pixels) for _ in range(2)]
    for i, image in enumerate(images):
        whole.update(*image)
        shards[i % 2].update(*image)
    combined, expected = combine([s.summary() for s in shards], pool_pixels), whole.summary()
    assert combined.keys() == expected.keys()
    for key in expected:
        assert combined[key] == pytest.approx(expected[key], rel=1e-12), key


def test_the_memory_estimate_extrapolates_the_saved_bytes():
    torch.manual_seed(0)
    model = RTIGEV().train()
    model.freeze_bn()
    limits = loss_limits("rt-igev", "synthetic")
    weights = OFFICIAL["rt-igev"].init_weights
    estimate = memory.estimate_step_memory(model, 2, (64, 128), 2, weights, limits, "float32", torch.device("cpu"))
    generator = torch.Generator().manual_seed(1)
    batch = [torch.rand(2, 3, 64, 128, generator=generator) * 255 for _ in range(2)]
    batch += [torch.rand(2, 1, 64, 128, generator=generator) * 64, torch.ones(2, 64, 128)]
    _, direct = saved_for_backward(lambda: forward_loss(model, batch, 2, weights, limits),
                                   exclude=list(model.parameters()))
    assert estimate.saved == pytest.approx(sum(direct.values()), rel=0.02)  # measured at 8x fewer pixels
    assert estimate.optimizer == 12 * sum(p.numel() for p in model.parameters())
    assert estimate.total == pytest.approx(memory.PEAK_PER_SAVED * estimate.saved + estimate.optimizer)


def test_settings_that_will_not_fit_are_refused_or_with_the_flag_warned(tmp_path, capsys, monkeypatch):
    huge = [*TINY_TRAIN, "--batch-size", "64", "--image-size", "4096", "8192", "--logdir", str(tmp_path)]
    assert run_train(parse_train(*huge)) == 2
    error = capsys.readouterr().err.splitlines()[-1]  # after the random-backbone warning
    assert error.startswith("igev train: error: these settings will not fit: a step needs about ")
    assert "GiB of RAM available" in error and "--ignore-memory-check" in error and "--batch-size" in error
    needed = float(error.split("needs about ")[1].split(" GiB")[0])
    available = float(error.split("the machine has ")[1].split(" GiB")[0])
    assert needed > available

    monkeypatch.setattr(memory, "available_memory", lambda device, processes: (1.0, "the test allows 1 byte"))
    tiny = [*TINY_TRAIN, "--batch-size", "1", "--num-steps", "1", "--logdir", str(tmp_path)]
    assert run_train(parse_train(*tiny)) == 2
    assert "the test allows 1 byte" in capsys.readouterr().err
    assert train(parse_train(*tiny, "--ignore-memory-check"), stream=io.StringIO())["step"] == 1
    assert "igev train: warning: these settings may not fit" in capsys.readouterr().err


def test_workers_default_to_the_cores_shared_by_the_local_processes():
    cores = len(os.sched_getaffinity(0))
    assert data.default_workers(Distributed()) == cores
    assert data.default_workers(Distributed(0, 4, 0, 2)) == max(1, cores // 2)
    args = parse_train(*TINY_TRAIN)
    assert args.workers == 0 and parse_train("--model", "rt-igev").workers is None  # None: resolved at start
