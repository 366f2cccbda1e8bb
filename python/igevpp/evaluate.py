"""``igev eval``: scores a network on Middlebury (MiddEval3), Scene Flow (FlyingThings3D TEST), KITTI
2015 or 2012 (training) or ETH3D (two-view training), as the official ``evaluate_stereo.py`` (IGEV++,
IGEV-Stereo) / ``evaluate_stereo_rt.py`` (KITTI 2012, which they do not evaluate, as the KITTI 2012
devkit), or writes KITTI benchmark submissions (``--submit``).

Layouts (``--root``; :mod:`igevpp.datasets.layouts` finds them):

- ``middlebury``: ``MiddEval3/training{F,H,Q}/<scene>/{im0.png, im1.png, disp0GT.pfm, mask0nocc.png}``
  (``--root`` is ``MiddEval3`` or the folder holding it).
- ``sceneflow``: ``frames_finalpass/TEST/{A,B,C}/<seq>/{left,right}/<frame>.png`` and
  ``disparity/TEST/{A,B,C}/<seq>/left/<frame>.pfm``.
- ``kitti``: ``training/{image_2, image_3, disp_occ_0}/<id>_10.png`` (KITTI 2015).
- ``kitti2012``: ``training/{colored_0, colored_1, disp_occ, disp_noc}/<id>_10.png``.
- ``eth3d``: ``two_view_training/<scene>/{im0.png, im1.png}`` and
  ``two_view_training_gt/<scene>/{disp0GT.pfm, mask0nocc.png}``.

What is counted and averaged follows the official scripts (see :mod:`igevpp.metrics`): the masks of
:attr:`igevpp.registry.ModelSpec.eval_max_disp` and the loaders' valid pixels; EPE as the mean of per-image EPEs; rates
pooled over all pixels for KITTI 2015 and Scene Flow, per-image means for Middlebury, ETH3D
(``mask0nocc == 255`` and ``gt < 1024``) and KITTI 2012 (the devkit's per-image rates of errors
``> 1..5`` px and mean errors, over all ground truth, ``disp_occ``, and the non-occluded,
``disp_noc``, without a disparity bound). One difference: the official Scene Flow loop averages EPE
over batches of 8, here over single images. The official scripts call ">3 px" (KITTI, Scene Flow),
">2 px" (Middlebury) and ">1 px" (ETH3D) "D1"; here those are Bad-3, Bad-2 and Bad-1, and D1 is
KITTI 2015's ">3 px and >5 %". KITTI 2012's Out-Noc / Out-All at ``t`` px are Bad-t noc / all here,
its Avg-Noc / Avg-All EPE noc / all.
"""

import os
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from . import figures, io, metrics
from .datasets import layouts
from .datasets.layouts import StereoPair as Sample
from .demo import UsageError, build_model, check_output_path, model_iters, predict, resolve_device
from .extras import Progress, require
from .registry import MODELS

DATASETS = ("middlebury", "sceneflow", "kitti", "kitti2012", "eth3d")
DENSE_VALID_BOUND = 1024  # IGEV++'s loaders' ``valid = disp < 1024`` (Scene Flow, ETH3D); IGEV-Stereo's: 512
POOL_PIXELS = {"middlebury": False, "sceneflow": True, "kitti": True, "kitti2012": False, "eth3d": False}
SKIP_NAN = ("sceneflow",)  # the official Scene Flow loop skips an image whose EPE is NaN; the others do not
THRESHOLDS = {"kitti2012": (1.0, 2.0, 3.0, 4.0, 5.0)}  # the devkit's; the others metrics.BAD_THRESHOLDS
REGIONS = {"kitti2012": ("noc", "all")}  # scored separately, their keys suffixed "-noc", "-all"; others one, ""
HEADLINE = {  # the metrics the paper reports, first
    "middlebury": ("epe", "bad2"),
    "sceneflow": ("epe", "bad1", "bad3"),
    "kitti": ("epe", "d1", "bad3"),
    "kitti2012": ("bad2-noc", "bad2-all", "bad3-noc", "bad3-all", "epe-noc", "epe-all"),
    "eth3d": ("epe", "bad1"),
}
SUBMISSION_FOLDERS = {"kitti": "disp_0", "kitti2012": ""}  # below --submit, as each benchmark's zip wants them


def region_key(metric: str, region: str) -> str:
    """A metric's key in a summary: ``metric`` suffixed ``-region`` (``bad2-noc``), unsuffixed for ``""``."""
    return f"{metric}-{region}" if region else metric


def metric_label(key: str) -> str:
    """``epe`` -> ``EPE``, ``bad0.5`` -> ``Bad-0.5``, ``d1`` -> ``D1``; a region suffix follows: ``Bad-2 noc``."""
    metric, _, region = key.partition("-")
    name = {"epe": "EPE", "d1": "D1"}.get(metric) or f"Bad-{metric[3:]}"
    return f"{name} {region}" if region else name


def _metric_keys(dataset: str) -> List[str]:
    thresholds = THRESHOLDS.get(dataset, metrics.BAD_THRESHOLDS)
    return [region_key(metric, region) for region in REGIONS.get(dataset, ("",))
            for metric in ["epe"] + [f"bad{t:g}" for t in thresholds] + ["d1"]]


def find_samples(dataset: str, root: str, resolution: str = "F", split: str = "training") -> List[Sample]:
    """The samples of ``dataset`` under ``root``, sorted by path.

    Args:
        dataset: One of :data:`DATASETS`.
        root: The dataset's folder (see the module docstring).
        resolution: MiddEval3's ``F``, ``H`` or ``Q``.
        split: ``"training"``, or ``"testing"`` (KITTI's, without ground truth, for ``--submit``).

    Raises:
        UsageError: Unknown ``dataset``, no such ``root``, no sample found, or a sample missing a file.
    """
    if dataset not in DATASETS:
        raise UsageError(f"--dataset must be one of {', '.join(DATASETS)}, got {dataset!r}")
    if not os.path.isdir(root):
        raise UsageError(f"--root {root} is not a directory")
    if resolution not in layouts.MIDDLEBURY_RESOLUTIONS:
        raise UsageError(f"--resolution must be F, H or Q, got {resolution!r}")
    try:
        if dataset == "middlebury":
            return layouts.middeval3(root, resolution)
        if dataset == "sceneflow":
            return layouts.sceneflow(root, "TEST", "finalpass")
        if dataset == "eth3d":
            return layouts.eth3d(root)
        year = 2012 if dataset == "kitti2012" else 2015
        return layouts.kitti(root, year, split, with_noc=dataset == "kitti2012" and split == "training")
    except layouts.DatasetNotFoundError as error:
        raise UsageError(str(error)) from None


def load_ground_truth(dataset: str, sample: Sample,
                      dense_bound: float = DENSE_VALID_BOUND) -> Dict[str, Tuple[np.ndarray, np.ndarray]]:
    """A sample's ground truth as the official loaders give it, per scored region.

    Args:
        dataset: One of :data:`DATASETS`.
        sample: From :func:`find_samples`.
        dense_bound: The loaders' bound on dense (Scene Flow) and ETH3D ground truth: the model's
            ``igevpp.registry`` ``train.dense_valid_bound`` (1024 for IGEV++ and RT-IGEV, 512 for IGEV-Stereo).

    Returns:
        dict: region (:data:`REGIONS`; ``""`` for a dataset scored once) to ``float32`` ``[H, W]``
        disparity and ``bool`` ``[H, W]`` valid mask: Middlebury ``mask0nocc == 255``; ETH3D also
        ``gt < dense_bound``; Scene Flow ``|gt| < dense_bound``; KITTI ``gt > 0`` (KITTI 2012: ``noc`` from
        ``disp_noc``, ``all`` from ``disp_occ``).
    """
    disp, finite = io.read_disparity(sample.disparity)
    if dataset in ("middlebury", "eth3d"):
        mask = io.read_gray(sample.nonocc)
        if mask.shape != disp.shape:
            raise UsageError(f"{dataset}: {sample.nonocc} is {mask.shape}, {sample.disparity} {disp.shape}")
        valid = finite & (mask == 255)
        return {"": (disp, valid & (disp < dense_bound) if dataset == "eth3d" else valid)}
    if dataset == "sceneflow":
        return {"": (disp, finite & (np.abs(disp) < dense_bound))}
    if dataset == "kitti2012":
        return {"noc": io.read_disparity(sample.disparity_noc), "all": (disp, finite)}
    return {"": (disp, finite)}


def evaluate(dataset: str, samples: Sequence[Sample], predict_fn: Callable[[np.ndarray, np.ndarray], np.ndarray],
             max_disp: Optional[float], log: Optional[Callable[[str], None]] = None, verbose: bool = False,
             save: Optional[str] = None, dense_bound: float = DENSE_VALID_BOUND) -> Dict[str, float]:
    """Scores ``predict_fn`` on ``samples``.

    Args:
        dataset: One of :data:`DATASETS` (ground truth and averaging).
        samples: From :func:`find_samples`.
        predict_fn: ``(left, right) -> disparity``: ``uint8`` ``[H, W, 3]`` images to ``[H, W]``.
        max_disp: Only ``|gt| < max_disp`` counts (``None``: no bound).
        log: Where progress lines go (default: stdout, flushed, under a tqdm bar on a terminal).
        verbose: Log every image (else about ten progress lines).
        save: A folder to write each pair's sheet into (:func:`igevpp.figures.pair_panels`), or ``None``.
        dense_bound: The loaders' bound on Scene Flow and ETH3D ground truth (:func:`load_ground_truth`).

    Returns:
        dict: :meth:`igevpp.metrics.MetricAccumulator.summary` per region of :data:`REGIONS`, its keys
        suffixed ``-<region>`` (e.g. ``bad2-noc``; unsuffixed for a dataset scored once).

    Raises:
        UsageError: A prediction or a ground truth has the wrong shape.
    """
    thresholds = THRESHOLDS.get(dataset, metrics.BAD_THRESHOLDS)
    accumulators = {region: metrics.MetricAccumulator(POOL_PIXELS[dataset], thresholds, dataset in SKIP_NAN)
                    for region in REGIONS.get(dataset, ("",))}

    def summary() -> Dict[str, float]:
        return {region_key(k, region): v for region, a in accumulators.items() for k, v in a.summary().items()}

    every = max(1, len(samples) // 10)
    progress = Progress(len(samples), f"igev eval {dataset}")
    log = log or progress.write
    for i, sample in enumerate(samples, 1):
        progress.status(sample.name)
        left, right = io.read_image(sample.left), io.read_image(sample.right)
        truths = load_ground_truth(dataset, sample, dense_bound)
        for gt, _ in truths.values():
            if gt.shape != left.shape[:2]:
                raise UsageError(f"{dataset}: {sample.disparity} is {gt.shape}, {sample.left} {left.shape[:2]}")
        disp = np.asarray(predict_fn(left, right))
        if disp.shape != left.shape[:2]:
            raise UsageError(f"{dataset}: the prediction for {sample.name} is {disp.shape}, expected {left.shape[:2]}")
        scores = {}
        for region, (gt, valid) in truths.items():
            mask = metrics.valid_mask(gt, valid, max_disp)
            image = accumulators[region].update(disp, gt, mask)
            scores.update({region_key(k, region): v for k, v in image.items()})
        if save is not None:  # the sheet of the last region: all ground truth where there are several
            figures.save_sheet(os.path.join(save, figures.sheet_name(sample.name)),
                               figures.pair_panels(left, disp, gt, mask, image, name=sample.name))
        progress.step()
        if verbose:
            line = ", ".join(f"{metric_label(k)} {scores[k]:.4f}" for k in HEADLINE[dataset])
            log(f"  [{i}/{len(samples)}] {sample.name}: {line}")
        elif i % every == 0 or i == len(samples):
            running = summary()
            line = ", ".join(f"{metric_label(k)} {running[k]:.4f}" for k in HEADLINE[dataset])
            log(f"  [{i}/{len(samples)}] so far: {line}")
    progress.close()
    return summary()


def format_summary(dataset: str, summary: Dict[str, float]) -> str:
    """The result lines: the paper's metrics first, then all of them."""
    head = ", ".join(f"{metric_label(k)} {summary[k]:.4f}" for k in HEADLINE[dataset])
    counts = []
    why = "no pixel counted" + (", or a NaN EPE" if dataset in SKIP_NAN else "")
    for region in REGIONS.get(dataset, ("",)):
        skipped = summary[region_key("skipped", region)]
        counts.append(f"{region + ': ' if region else ''}{summary[region_key('images', region)]} images, "
                      f"{summary[region_key('pixels', region)]} pixels"
                      + (f", {skipped} skipped ({why})" if skipped else ""))
    rest = "  ".join(f"{metric_label(k)} {summary[k]:.4f}" for k in _metric_keys(dataset))
    return f"{dataset}: {head}  ({'; '.join(counts)}; EPE in px, rates in %)\n  all: {rest}"


def write_submission(dataset: str, samples: Sequence[Sample],
                     predict_fn: Callable[[np.ndarray, np.ndarray], np.ndarray], out_dir: str) -> List[str]:
    """Writes a KITTI benchmark submission: each left image's predicted disparity as a 16-bit PNG
    (``round(disp * 256)``, 0 = none; :func:`igevpp.io.write_kitti_disparity`) under its image's
    name, in ``out_dir/disp_0/`` (KITTI 2015) or ``out_dir/`` (KITTI 2012), the folders each
    benchmark's zip must hold.

    Args:
        dataset: ``"kitti"`` or ``"kitti2012"``.
        samples: The testing pairs (:func:`find_samples` with ``split="testing"``).
        predict_fn: As :func:`evaluate`'s.
        out_dir: Where the zip's contents go (created).

    Returns:
        list: The written paths, in ``samples``' order.

    Raises:
        UsageError: A prediction has the wrong shape.
    """
    folder = os.path.join(out_dir, SUBMISSION_FOLDERS[dataset])
    os.makedirs(folder, exist_ok=True)
    paths = []
    for sample in samples:
        left, right = io.read_image(sample.left), io.read_image(sample.right)
        disp = np.asarray(predict_fn(left, right))
        if disp.shape != left.shape[:2]:
            raise UsageError(f"{dataset}: the prediction for {sample.name} is {disp.shape}, expected {left.shape[:2]}")
        paths.append(os.path.join(folder, sample.name))
        io.write_kitti_disparity(paths[-1], disp)
    return paths


def main(dataset: str, root: str, checkpoint: Optional[str] = None, model: str = "igev++",
         iters: Optional[int] = None, backend: str = "native", device: str = "auto", limit: Optional[int] = None,
         resolution: Optional[str] = None, max_disp: Optional[float] = None, precision: str = "float32",
         verbose: bool = False, submit: Optional[str] = None, save: Optional[str] = None) -> int:
    """``igev eval``: see ``igev eval --help``. Returns the exit status.

    Raises:
        UsageError: Bad arguments or dataset files.
    """
    iters = model_iters(model, iters, "eval_iters")
    if limit is not None and limit < 1:
        raise UsageError(f"--limit must be >= 1, got {limit}")
    if submit is not None and dataset not in SUBMISSION_FOLDERS:
        raise UsageError(f"--submit writes KITTI benchmark files: --dataset must be kitti or kitti2012, got "
                         f"{dataset!r}")
    if submit is not None and save is not None:
        raise UsageError("--save draws the training pairs' error maps: it cannot be used with --submit")
    if max_disp is not None and not max_disp > 0:  # NaN too: every metric would be NaN
        raise UsageError(f"--max-disp must be > 0, got {max_disp:g}")
    if resolution is not None and dataset != "middlebury":  # no other layout has resolutions to choose from
        raise UsageError(f"--resolution chooses MiddEval3's F, H or Q: it applies to --dataset middlebury only, "
                         f"not --dataset {dataset}")
    resolution = resolution or "F"
    samples = find_samples(dataset, root, resolution, "training" if submit is None else "testing")[:limit]
    if save is not None:
        check_output_path(save, "--save", folder=True)
        require("matplotlib.figure", "--save")
    if max_disp is None:
        max_disp = MODELS[model].eval_max_disp[dataset]
    torch_device = resolve_device(device)
    if submit is None:
        what = f"{len(samples)} pairs, " + (f"|gt| < {max_disp:g}" if max_disp is not None else "no disparity bound")
    else:
        what = f"{len(samples)} testing pairs, submission to {submit}"
    print(f"igev eval: {dataset} ({what}), {model}, backend {backend}, device {torch_device}, iters {iters}, "
          f"{precision}")
    net = build_model(model, backend, checkpoint, torch_device, precision, log=lambda line: print("  " + line))
    seconds = []

    def predict_fn(left, right):
        disp, elapsed = predict(net, left, right, iters)
        seconds.append(elapsed)
        return disp

    if submit is None:
        print(format_summary(dataset, evaluate(dataset, samples, predict_fn, max_disp, verbose=verbose, save=save,
                                                    dense_bound=MODELS[model].train.dense_valid_bound)))
        if save is not None:
            print(f"  wrote {len(samples)} sheets (left image, disparity, error map) into {save}")
    else:
        paths = write_submission(dataset, samples, predict_fn, submit)
        print(f"  wrote {len(paths)} disparity PNGs (16-bit, disparity x 256) to {os.path.dirname(paths[0])}")
    timed = seconds[1:] or seconds  # the first forward includes the warm-up
    note = "the first left out as warm-up" if len(seconds) > 1 else "one pair, includes warm-up"
    print(f"  runtime: {1e3 * sum(timed) / len(timed):.1f} ms per pair (forward, mean of {len(timed)}; {note})")
    return 0
