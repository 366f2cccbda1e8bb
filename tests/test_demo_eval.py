"""`igev demo` and `igev eval` end to end (RT-IGEV, random weights, tiny images, one iteration), the
dataset loaders on synthetic folders in the three standard layouts, and the official masks/averaging
with an oracle predictor."""

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from PIL import Image

from igevpp import cli, evaluate, figures, io
from igevpp.demo import InputPadder, _output_paths
from igevpp.registry import MODELS

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HEIGHT, WIDTH = 40, 70  # padded to 64 x 96


def stereo_pair(seed: int, shift: int = 4):
    """A random texture and the same shifted ``shift`` px (left/right views of a fronto-parallel plane)."""
    base = np.random.default_rng(seed).integers(0, 256, (HEIGHT, WIDTH + shift, 3)).astype(np.uint8)
    left, right = base[:, shift:].copy(), base[:, :-shift].copy()
    left[0, 0, 0] = seed  # lets the oracle below tell the pairs apart
    return left, right


def ground_truth(seed: int) -> np.ndarray:
    """A disparity ramp 0.5 .. 300 px (crossing the 192 and 768 bounds only with the scale below)."""
    ramp = np.linspace(0.5, 300.0, HEIGHT * WIDTH).reshape(HEIGHT, WIDTH)
    return np.round(ramp * (1 + seed) * 256) / 256  # multiples of 1/256: exact in KITTI PNGs


def make_middlebury(root, n=2, resolution="Q"):
    truths = []
    for i in range(n):
        scene = root / "MiddEval3" / f"training{resolution}" / f"Scene{i}"
        scene.mkdir(parents=True)
        left, right = stereo_pair(i)
        io.write_image(scene / "im0.png", left)
        io.write_image(scene / "im1.png", right)
        gt = ground_truth(i).astype(np.float32)
        gt[0, :5] = np.inf  # unknown: mask 0 there, as in MiddEval3
        nonocc = np.full((HEIGHT, WIDTH), 255, np.uint8)
        nonocc[0, :5], nonocc[1, :7] = 0, 128  # unknown, occluded
        io.write_pfm(scene / "disp0GT.pfm", gt)
        io.write_image(scene / "mask0nocc.png", nonocc)
        truths.append((gt, (nonocc == 255)))
    return truths


def make_sceneflow(root, n=2):
    truths = []
    for i in range(n):
        seq = f"TEST/{'AB'[i % 2]}/{i:04d}"
        for view in ("left", "right"):
            (root / "frames_finalpass" / seq / view).mkdir(parents=True)
        (root / "disparity" / seq / "left").mkdir(parents=True)
        left, right = stereo_pair(i)
        io.write_image(root / "frames_finalpass" / seq / "left" / "0006.png", left)
        io.write_image(root / "frames_finalpass" / seq / "right" / "0006.png", right)
        gt = ground_truth(i).astype(np.float32)
        io.write_pfm(root / "disparity" / seq / "left" / "0006.pfm", gt)
        truths.append((gt, np.ones_like(gt, bool)))
    return truths


def make_kitti(root, n=2):
    truths = []
    for sub in ("image_2", "image_3", "disp_occ_0"):
        (root / "training" / sub).mkdir(parents=True)
    for i in range(n):
        left, right = stereo_pair(i)
        name = f"{i:06d}_10.png"
        io.write_image(root / "training" / "image_2" / name, left)
        io.write_image(root / "training" / "image_3" / name, right)
        io.write_image(root / "training" / "image_2" / f"{i:06d}_11.png", left)  # no ground truth: not a sample
        gt = ground_truth(i)
        gt[::3] = 0  # sparse: 0 = no ground truth
        io.write_kitti_disparity(root / "training" / "disp_occ_0" / name, gt)
        truths.append((gt.astype(np.float32), gt > 0))
    return truths


MAKERS = {"middlebury": make_middlebury, "sceneflow": make_sceneflow, "kitti": make_kitti}


def test_input_padder_matches_the_official_split():
    x = torch.arange(2 * HEIGHT * WIDTH, dtype=torch.float32).reshape(1, 2, HEIGHT, WIDTH)
    padder = InputPadder(x.shape)
    assert padder.padding == (13, 13, 12, 12)  # (96 - 70) and (64 - 40), halves left/top first
    (padded,) = padder.pad(x)
    assert padded.shape == (1, 2, 64, 96)
    assert torch.equal(padded[..., 0, 0], x[..., 0, 0]) and torch.equal(padded[..., -1, -1], x[..., -1, -1])
    assert torch.equal(padder.unpad(padded), x)
    assert InputPadder((33, 63)).padding == (0, 1, 15, 16)


def test_output_paths(tmp_path):
    assert _output_paths(str(tmp_path), "im0") == tuple(str(tmp_path / f"im0_disp{suffix}")
                                                        for suffix in (".png", ".pfm", "_sheet.png"))
    assert _output_paths(str(tmp_path / "new") + "/", "a")[0] == str(tmp_path / "new" / "a_disp.png")
    assert _output_paths(str(tmp_path / "sub" / "x.png"), "a") == (str(tmp_path / "sub" / "x.png"),
                                                                 str(tmp_path / "sub" / "x.pfm"),
                                                                 str(tmp_path / "sub" / "x_sheet.png"))
    assert (tmp_path / "sub").is_dir()


def test_demo_cli_end_to_end(tmp_path):
    left, right = stereo_pair(0)
    io.write_image(tmp_path / "left.png", left)
    io.write_image(tmp_path / "right.png", right)
    io.write_pfm(tmp_path / "gt.pfm", np.full((HEIGHT, WIDTH), 4.0, np.float32))
    out = tmp_path / "out" / "pair"
    result = subprocess.run([sys.executable, "-m", "igevpp", "demo", "--left", str(tmp_path / "left.png"),
                             "--right", str(tmp_path / "right.png"), "--gt", str(tmp_path / "gt.pfm"),
                             "--model", "rt-igev", "--iters", "1", "--device", "cpu", "--out", str(out)],
                            cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert "RANDOM" in result.stdout and "runtime:" in result.stdout
    assert "EPE" in result.stdout and "Bad-2" in result.stdout and f"{HEIGHT * WIDTH} pixels" in result.stdout
    disp = io.read_pfm(str(out) + ".pfm")
    assert disp.shape == (HEIGHT, WIDTH) and np.isfinite(disp).all()
    assert f"disparity: {disp.min():.2f} .. {disp.max():.2f} px" == figures.disparity_panel(disp).title
    # the disparity with its colour bar; the sheet: left image, disparity, error map (figures' layout)
    for suffix, colorbars in ((".png", [True]), ("_sheet.png", [False, True, True])):
        with Image.open(str(out) + suffix) as picture:
            assert picture.format == "PNG" and picture.size == figures.sheet_size(HEIGHT, WIDTH, colorbars)
    assert f"{out}_sheet.png (left image, disparity, error map)" in result.stdout


def test_demo_loads_a_checkpoint_and_refuses_a_mismatched_one(tmp_path, capsys):
    from igevpp.models import RTIGEV

    left, right = stereo_pair(1)
    io.write_image(tmp_path / "l.png", left)
    io.write_image(tmp_path / "r.png", right)
    state = {"module." + k: v for k, v in RTIGEV().state_dict().items()}  # as nn.DataParallel saves it
    torch.save(state, tmp_path / "rt.pth")
    argv = ["demo", "--left", str(tmp_path / "l.png"), "--right", str(tmp_path / "r.png"), "--iters", "1",
            "--device", "cpu", "--checkpoint", str(tmp_path / "rt.pth"), "--out", str(tmp_path / "o")]
    assert cli.main(argv + ["--model", "rt-igev"]) == 0
    out = capsys.readouterr().out
    assert f"weights: {tmp_path / 'rt.pth'} ({len(state)} tensors)" in out and "RANDOM" not in out
    assert (tmp_path / "o.pfm").is_file() and (tmp_path / "o.png").is_file()
    state.pop("module.classifier.weight")
    torch.save(state, tmp_path / "rt.pth")
    assert cli.main(argv + ["--model", "rt-igev"]) == 2
    assert "classifier.weight" in capsys.readouterr().err  # named as missing


def test_demo_refusals(capsys):
    try:
        import skimage  # noqa: F401
    except ImportError:
        assert cli.main(["demo", "--device", "cpu"]) == 2
        assert "scikit-image, which is not installed" in capsys.readouterr().err
    assert cli.main(["demo", "--left", "a.png", "--device", "cpu"]) == 2
    assert "both --left and --right" in capsys.readouterr().err
    assert cli.main(["demo", "--left", "missing.png", "--right", "missing.png", "--device", "cpu"]) == 2
    assert "missing.png" in capsys.readouterr().err
    assert cli.main(["demo", "--left", "a.png", "--right", "b.png", "--device", "cpu", "--cuda-graph"]) == 2
    assert "--cuda-graph needs a CUDA device" in capsys.readouterr().err


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_demo_prediction_with_a_cuda_graph_equals_eager():
    from igevpp.demo import build_model, predict

    generator = np.random.default_rng(0)
    left, right = (generator.integers(0, 256, (50, 90, 3), dtype=np.uint8) for _ in range(2))
    model = build_model("rt-igev", "native", None, torch.device("cuda"), "float32", log=lambda line: None)
    eager, _ = predict(model, left, right, iters=2, warmup=True)
    graphed, seconds = predict(model, left, right, iters=2, warmup=True, cuda_graph=True)
    assert graphed.shape == eager.shape == (50, 90) and seconds > 0
    np.testing.assert_allclose(graphed, eager, rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("dataset", sorted(MAKERS))
def test_eval_cli_end_to_end(tmp_path, capsys, dataset):
    MAKERS[dataset](tmp_path, n=2)
    argv = ["eval", "--dataset", dataset, "--root", str(tmp_path), "--model", "rt-igev", "--iters", "1",
            "--device", "cpu", "--limit", "1"]
    if dataset == "middlebury":
        argv += ["--resolution", "Q"]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    assert f"igev eval: {dataset} (1 pairs, |gt| < 192)" in out and "RANDOM" in out
    headline = {"middlebury": "EPE", "sceneflow": "Bad-1", "kitti": "D1"}[dataset]
    assert f"{dataset}: EPE" in out and headline in out and "(1 images" in out and "runtime:" in out


def test_igev_stereo_demo_and_eval_take_the_official_defaults(tmp_path, capsys):
    """--model igev-stereo: the official demo_imgs.py's and evaluate_stereo.py's 32 iterations and |gt| < 192."""
    left, right = stereo_pair(2)
    io.write_image(tmp_path / "l.png", left)
    io.write_image(tmp_path / "r.png", right)
    assert cli.main(["demo", "--left", str(tmp_path / "l.png"), "--right", str(tmp_path / "r.png"), "--model",
                     "igev-stereo", "--device", "cpu", "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    assert "igev demo: igev-stereo, backend native, device cpu, iters 32" in out and "IGEVStereo" in out
    assert io.read_pfm(str(tmp_path / "o.pfm")).shape == (HEIGHT, WIDTH)
    make_kitti(tmp_path, n=1)
    assert cli.main(["eval", "--dataset", "kitti", "--root", str(tmp_path), "--model", "igev-stereo", "--device",
                     "cpu", "--iters", "1"]) == 0
    assert "igev eval: kitti (1 pairs, |gt| < 192), igev-stereo" in capsys.readouterr().out


def test_eval_save_writes_a_sheet_per_pair(tmp_path, capsys):
    make_sceneflow(tmp_path / "data", n=2)
    argv = ["eval", "--dataset", "sceneflow", "--root", str(tmp_path / "data"), "--model", "rt-igev", "--iters", "1",
            "--device", "cpu", "--save", str(tmp_path / "sheets")]
    assert cli.main(argv) == 0
    assert f"wrote 2 sheets (left image, disparity, error map) into {tmp_path / 'sheets'}" in capsys.readouterr().out
    names = sorted(os.listdir(tmp_path / "sheets"))
    assert names == ["TEST_A_0000_0006.png", "TEST_B_0001_0006.png"]  # one per pair, named by its path
    for name in names:
        with Image.open(tmp_path / "sheets" / name) as sheet:
            assert sheet.format == "PNG" and sheet.size == figures.sheet_size(HEIGHT, WIDTH, [False, True, True])


def test_eval_refuses_a_folder_without_the_layout(tmp_path, capsys):
    assert cli.main(["eval", "--dataset", "kitti", "--root", str(tmp_path), "--device", "cpu"]) == 2
    assert "no kitti2015 samples found (expected training/" in capsys.readouterr().err
    make_kitti(tmp_path, n=1)
    os.remove(tmp_path / "training" / "image_3" / "000000_10.png")
    assert cli.main(["eval", "--dataset", "kitti", "--root", str(tmp_path), "--device", "cpu"]) == 2
    assert "missing" in capsys.readouterr().err


@pytest.mark.parametrize("dataset,model,max_disp", [("middlebury", "igev++", None), ("middlebury", "rt-igev", 192),
                                                    ("sceneflow", "igev++", 768), ("sceneflow", "rt-igev", 192),
                                                    ("kitti", "igev++", 192), ("middlebury", "igev-stereo", 192),
                                                    ("sceneflow", "igev-stereo", 192)])
def test_evaluate_masks_and_averaging_with_an_oracle(tmp_path, dataset, model, max_disp):
    root = tmp_path / "MiddEval3" if dataset == "middlebury" else tmp_path  # either root works for MiddEval3
    truths = MAKERS[dataset](tmp_path, n=3)
    samples = evaluate.find_samples(dataset, str(root), resolution="Q")
    assert [s.left for s in samples] == sorted(s.left for s in samples) and len(samples) == 3
    assert MODELS[model].eval_max_disp[dataset] == max_disp  # the official evaluate_stereo*.py bound
    error = np.tile(np.array([0.0, 0.75, 1.5, 2.5, 3.5, 5.0]), HEIGHT * WIDTH // 6 + 1)[:HEIGHT * WIDTH]
    error = error.reshape(HEIGHT, WIDTH)

    def oracle(left, right):
        gt = truths[int(left[0, 0, 0])][0]
        return np.where(np.isfinite(gt), gt, 0) + error

    summary = evaluate.evaluate(dataset, samples, oracle, max_disp, log=lambda line: None)
    per_image, hits, pixels = [], 0, 0
    for gt, valid in truths:
        mask = valid & np.isfinite(gt) & (np.abs(gt) < (max_disp or np.inf))
        per_image.append((error[mask].mean(), 100 * (error[mask] > 2).mean()))
        hits, pixels = hits + (error[mask] > 1).sum(), pixels + mask.sum()
    assert summary["images"] == 3 and summary["pixels"] == pixels
    assert summary["epe"] == pytest.approx(np.mean([e for e, _ in per_image]))
    if dataset == "middlebury":  # rates: mean of the per-image rates
        assert summary["bad2"] == pytest.approx(np.mean([b for _, b in per_image]))
    else:  # pooled over all pixels
        assert summary["bad1"] == pytest.approx(100 * hits / pixels)
