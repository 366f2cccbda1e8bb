"""`igev eval` on KITTI 2012 and ETH3D (tiny layouts, predictions with known errors in place of the
network, metrics computed here from their definitions), and `igev eval --submit`'s KITTI files
decoded with Pillow against the predictions."""

import os
import re

import numpy as np
import pytest
from PIL import Image

from dataset_files import make_eth3d, make_kitti, make_sceneflow
from igevpp import cli, evaluate

ERRORS = np.array([0.0, 0.25, 0.75, 1.5, 2.5, 3.5, 4.5, 6.0])  # clear of every threshold, 0.5 to 5 px


def _error_map(index, shape):
    """The error of image ``index``'s prediction: ``ERRORS`` cycled, shifted per image."""
    return np.roll(np.resize(ERRORS, shape[0] * shape[1]), 3 * index).reshape(shape)


def _fake_network(monkeypatch, written, truth):
    """Replaces the network: the prediction for a written left image is ``truth(pair) + its error map``."""
    lefts = [w.left for w in written]

    def predict(net, left, right, iters):
        index = next(i for i, image in enumerate(lefts) if np.array_equal(image, left))
        gt = truth(written[index])
        return (np.where(np.isfinite(gt), gt, 0) + _error_map(index, gt.shape)).astype(np.float32), 0.01

    monkeypatch.setattr(evaluate, "build_model", lambda *args, **kwargs: None)
    monkeypatch.setattr(evaluate, "predict", predict)


def _printed(out, label):
    return float(re.search(re.escape(label) + r" (-?[0-9.]+|nan)", out).group(1))


def test_eval_kitti2012_scores_noc_and_all_as_the_devkit(tmp_path, monkeypatch, capsys):
    written = make_kitti(str(tmp_path), 2012, n=3, height=20, width=30)
    _fake_network(monkeypatch, written, lambda w: w.disp)
    assert cli.main(["eval", "--dataset", "kitti2012", "--root", str(tmp_path), "--device", "cpu"]) == 0
    out = capsys.readouterr().out
    assert "igev eval: kitti2012 (3 pairs, no disparity bound)" in out
    summary = [line for line in out.splitlines() if line.startswith("  all: ")][0]  # every metric, at the end
    # the devkit: per image, the share of ground-truth pixels with error > t px and the mean error, over
    # disp_noc's pixels (noc) and disp_occ's (all); then the mean over the images
    for region, field in (("noc", "disp_noc"), ("all", "disp")):
        rates = {t: [] for t in (1, 2, 3, 4, 5)}
        epes = []
        for i, w in enumerate(written):
            mask = getattr(w, field) > 0
            error = _error_map(i, mask.shape)[mask]
            epes.append(error.mean())
            for t in rates:
                rates[t].append(100 * (error > t).mean())
        assert _printed(summary, f"EPE {region}") == pytest.approx(np.mean(epes), abs=1e-4)
        for t, values in rates.items():
            assert _printed(summary, f"Bad-{t} {region}") == pytest.approx(np.mean(values), abs=1e-4)
    head = out.splitlines()[[line.startswith("kitti2012:") for line in out.splitlines()].index(True)]
    assert re.match(r"kitti2012: Bad-2 noc \S+, Bad-2 all \S+, Bad-3 noc \S+, Bad-3 all \S+, EPE noc \S+, "
                    r"EPE all", head)
    assert "(noc: 3 images" in head and "; all: 3 images" in head


def test_eval_eth3d_scores_non_occluded_pixels_per_image(tmp_path, monkeypatch, capsys):
    written = make_eth3d(str(tmp_path), height=16, width=24)
    _fake_network(monkeypatch, written, lambda w: w.disp)
    argv = ["eval", "--dataset", "eth3d", "--root", str(tmp_path), "--device", "cpu", "--model", "rt-igev"]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    assert "igev eval: eth3d (3 pairs, no disparity bound)" in out
    # the official validate_eth3d: mask0nocc == 255 and gt < 1024; EPE and > 1 px per image, then the mean
    epes, bad1 = [], []
    for i, w in enumerate(written):
        mask = (w.nonocc == 255) & (w.disp < 1024)
        error = _error_map(i, mask.shape)[mask]
        epes.append(error.mean())
        bad1.append(100 * (error > 1.0).mean())
    head = [line for line in out.splitlines() if line.startswith("eth3d:")][0]
    assert _printed(head, "eth3d: EPE") == pytest.approx(np.mean(epes), abs=1e-4)
    assert _printed(head, "Bad-1") == pytest.approx(np.mean(bad1), abs=1e-4)
    assert f"(3 images, {sum(int(((w.nonocc == 255) & (w.disp < 1024)).sum()) for w in written)} pixels" in head


@pytest.mark.parametrize("model,bound", [("rt-igev", 1024), ("igev-stereo", 512)])
def test_eval_eth3d_counts_below_the_models_loader_bound(tmp_path, monkeypatch, capsys, model, bound):
    """IGEV++'s and RT-IGEV's loaders count ETH3D ground truth below 1024, IGEV-Stereo's below 512."""
    from igevpp import io

    written = make_eth3d(str(tmp_path), height=16, width=24)
    scene = sorted(os.listdir(tmp_path / "two_view_training_gt"))[0]
    first = next(w for w in written if np.array_equal(w.left, io.read_image(tmp_path / "two_view_training" / scene
                                                                            / "im0.png")))
    ys, xs = np.nonzero((first.nonocc == 255) & np.isfinite(first.disp) & (first.disp < 512))
    first.disp[ys[0], xs[0]] = 700.0  # between the two bounds
    io.write_pfm(tmp_path / "two_view_training_gt" / scene / "disp0GT.pfm", first.disp)
    _fake_network(monkeypatch, written, lambda w: w.disp)
    assert cli.main(["eval", "--dataset", "eth3d", "--root", str(tmp_path), "--device", "cpu", "--model",
                     model]) == 0
    head = [line for line in capsys.readouterr().out.splitlines() if line.startswith("eth3d:")][0]
    pixels = sum(int(((w.nonocc == 255) & (w.disp < bound)).sum()) for w in written)
    assert f"(3 images, {pixels} pixels" in head


@pytest.mark.parametrize("dataset,year,folder", [("kitti", 2015, "disp_0"), ("kitti2012", 2012, "")])
def test_eval_submit_writes_the_benchmarks_files(tmp_path, monkeypatch, capsys, dataset, year, folder):
    written = make_kitti(str(tmp_path), year, n=3, split="testing", height=10, width=16)
    predictions = []
    for i in range(3):
        disp = np.random.default_rng(i).uniform(0.3, 250.0, (10, 16)).astype(np.float32)
        disp[0, :2] = (-1.0, 0.0)  # no disparity: written as 0 (the devkit then interpolates)
        predictions.append(disp)
    lefts = [w.left for w in written]
    monkeypatch.setattr(evaluate, "build_model", lambda *args, **kwargs: None)
    monkeypatch.setattr(evaluate, "predict", lambda net, left, right, iters: (
        predictions[next(i for i, image in enumerate(lefts) if np.array_equal(image, left))], 0.01))
    out_dir = tmp_path / "submission"
    argv = ["eval", "--dataset", dataset, "--root", str(tmp_path), "--device", "cpu", "--submit", str(out_dir)]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    assert f"igev eval: {dataset} (3 testing pairs, submission to {out_dir})" in out
    assert "wrote 3 disparity PNGs" in out
    target = out_dir / folder if folder else out_dir
    assert sorted(os.listdir(target)) == ["000000_10.png", "000001_10.png", "000002_10.png"]
    for i, prediction in enumerate(predictions):
        with Image.open(target / f"{i:06d}_10.png") as png:
            assert png.mode == "I;16" and png.size == (16, 10)
            decoded = np.asarray(png).astype(np.float64) / 256
        expected = np.where(prediction > 0, prediction, 0)
        assert np.abs(decoded - expected).max() <= 1 / 512 + 1e-9  # rounded to 1/256 px
        assert np.all((decoded > 0) == (prediction > 0))


def test_eval_submit_refuses_what_it_cannot_write(tmp_path, capsys):
    make_eth3d(str(tmp_path))
    argv = ["eval", "--dataset", "eth3d", "--root", str(tmp_path), "--device", "cpu", "--submit", str(tmp_path / "s")]
    assert cli.main(argv) == 2
    assert "--submit writes KITTI benchmark files: --dataset must be kitti or kitti2012, got 'eth3d'" in (
        capsys.readouterr().err)
    make_kitti(str(tmp_path), 2015, n=1)  # training only: nothing to submit
    argv = ["eval", "--dataset", "kitti", "--root", str(tmp_path), "--device", "cpu", "--submit", str(tmp_path / "s")]
    assert cli.main(argv) == 2
    assert "no kitti2015 samples found (expected testing/image_2/*_10.png)" in capsys.readouterr().err


def test_eval_kitti2012_needs_the_non_occluded_ground_truth(tmp_path, capsys):
    make_kitti(str(tmp_path), 2012, n=2)
    os.remove(tmp_path / "training" / "disp_noc" / "000001_10.png")
    assert cli.main(["eval", "--dataset", "kitti2012", "--root", str(tmp_path), "--device", "cpu"]) == 2
    assert "kitti2012: missing" in capsys.readouterr().err


@pytest.mark.parametrize("dataset", ["sceneflow", "kitti"])
def test_eval_skips_a_nan_prediction_on_scene_flow_only(tmp_path, dataset):
    """The official Scene Flow loop skips an image whose EPE is NaN; the KITTI loop keeps it (NaN metrics)."""
    if dataset == "sceneflow":
        make_sceneflow(str(tmp_path), split="TEST")
    else:
        make_kitti(str(tmp_path), 2015, n=3, height=20, width=30)
    samples = evaluate.find_samples(dataset, str(tmp_path))
    calls = []

    def predict(left, right):
        calls.append(left)
        return np.full(left.shape[:2], np.nan if len(calls) == 1 else 1.0, dtype=np.float32)

    summary = evaluate.evaluate(dataset, samples, predict, max_disp=None, log=lambda line: None)
    if dataset == "sceneflow":
        assert (summary["images"], summary["skipped"]) == (len(samples) - 1, 1) and np.isfinite(summary["epe"])
        assert "1 skipped (no pixel counted, or a NaN EPE)" in evaluate.format_summary(dataset, summary)
    else:
        assert (summary["images"], summary["skipped"]) == (len(samples), 0) and np.isnan(summary["epe"])
