"""``igev eval``: scores a network on Middlebury (MiddEval3), Scene Flow (FlyingThings3D TEST) or KITTI
2015 (training), as the official ``evaluate_stereo.py`` / ``evaluate_stereo_rt.py``.

Layouts (``--root``):

- ``middlebury``: ``MiddEval3/training{F,H,Q}/<scene>/{im0.png, im1.png, disp0GT.pfm, mask0nocc.png}``
  (``--root`` is ``MiddEval3`` or the folder holding it).
- ``sceneflow``: ``frames_finalpass/TEST/{A,B,C}/<seq>/{left,right}/<frame>.png`` and
  ``disparity/TEST/{A,B,C}/<seq>/left/<frame>.pfm``.
- ``kitti``: ``training/{image_2, image_3, disp_occ_0}/<id>_10.png`` (KITTI 2015).

What is counted and averaged follows the official scripts (see :mod:`igevpp.metrics`): the masks of
:data:`OFFICIAL_MAX_DISP` and the loaders' valid pixels; EPE as the mean of per-image EPEs; rates
pooled over all pixels for KITTI and Scene Flow, per-image means for Middlebury. One difference: the
official Scene Flow loop averages EPE over batches of 8, here over single images. The official
scripts call ">3 px" (KITTI, Scene Flow) and ">2 px" (Middlebury) "D1"; here those are Bad-3 and
Bad-2, and D1 is KITTI's ">3 px and >5 %".
"""

import dataclasses
import glob
import os
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from . import figures, io, metrics
from .demo import UsageError, build_model, check_output_path, predict, resolve_device
from .extras import Progress, require

DATASETS = ("middlebury", "sceneflow", "kitti")
EVAL_ITERS = {"igev++": 32, "rt-igev": 8}  # official valid_iters
OFFICIAL_MAX_DISP = {  # |gt| < bound counts; None: no bound
    "middlebury": {"igev++": None, "rt-igev": 192},
    "sceneflow": {"igev++": 768, "rt-igev": 192},
    "kitti": {"igev++": 192, "rt-igev": 192},
}
POOL_PIXELS = {"middlebury": False, "sceneflow": True, "kitti": True}
HEADLINE = {  # the metrics the paper reports, first
    "middlebury": ("epe", "bad2"),
    "sceneflow": ("epe", "bad1", "bad3"),
    "kitti": ("epe", "d1", "bad3"),
}
_LABELS = {"epe": "EPE", "d1": "D1", "bad0.5": "Bad-0.5", "bad1": "Bad-1", "bad2": "Bad-2", "bad3": "Bad-3",
           "bad4": "Bad-4"}


@dataclasses.dataclass
class Sample:
    """One stereo pair with ground truth.

    Attributes:
        name: Shown in the log (the path below the dataset root).
        left, right: The images.
        disparity: The ground truth (``.pfm`` or KITTI ``.png``).
        nonocc: Middlebury's ``mask0nocc.png`` (255 = non-occluded with ground truth), else ``None``.
    """

    name: str
    left: str
    right: str
    disparity: str
    nonocc: Optional[str] = None


def _require(paths: Sequence[str], dataset: str) -> None:
    for path in paths:
        if not os.path.isfile(path):
            raise UsageError(f"{dataset}: missing {path}")


def middlebury_samples(root: str, resolution: str = "F") -> List[Sample]:
    """The MiddEval3 training scenes at ``resolution`` (``F``, ``H`` or ``Q``), sorted by name."""
    if resolution not in ("F", "H", "Q"):
        raise UsageError(f"--resolution must be F, H or Q, got {resolution!r}")
    base = os.path.join(root, "MiddEval3") if os.path.isdir(os.path.join(root, "MiddEval3")) else root
    samples = []
    for left in sorted(glob.glob(os.path.join(base, f"training{resolution}", "*", "im0.png"))):
        scene = os.path.dirname(left)
        sample = Sample(os.path.relpath(scene, base), left, os.path.join(scene, "im1.png"),
                        os.path.join(scene, "disp0GT.pfm"), os.path.join(scene, "mask0nocc.png"))
        _require((sample.right, sample.disparity, sample.nonocc), "middlebury")
        samples.append(sample)
    return samples


def sceneflow_samples(root: str) -> List[Sample]:
    """The FlyingThings3D TEST frames (finalpass), sorted by path."""
    samples = []
    pattern = os.path.join(root, "frames_finalpass", "TEST", "*", "*", "left", "*.png")
    for left in sorted(glob.glob(pattern)):
        sequence_dir, frame = os.path.split(os.path.dirname(left))[0], os.path.basename(left)
        rel = os.path.relpath(sequence_dir, os.path.join(root, "frames_finalpass"))  # TEST/<A|B|C>/<seq>
        sample = Sample(os.path.join(rel, frame), left, os.path.join(sequence_dir, "right", frame),
                        os.path.join(root, "disparity", rel, "left", os.path.splitext(frame)[0] + ".pfm"))
        _require((sample.right, sample.disparity), "sceneflow")
        samples.append(sample)
    return samples


def kitti_samples(root: str) -> List[Sample]:
    """The KITTI 2015 training pairs with ground truth (``*_10.png``), sorted by name."""
    training = os.path.join(root, "training")
    samples = []
    for left in sorted(glob.glob(os.path.join(training, "image_2", "*_10.png"))):
        name = os.path.basename(left)
        sample = Sample(name, left, os.path.join(training, "image_3", name),
                        os.path.join(training, "disp_occ_0", name))
        _require((sample.right, sample.disparity), "kitti")
        samples.append(sample)
    return samples


_LAYOUTS = {
    "middlebury": "MiddEval3/training<F|H|Q>/<scene>/{im0.png,im1.png,disp0GT.pfm,mask0nocc.png}",
    "sceneflow": "frames_finalpass/TEST/<A|B|C>/<seq>/{left,right}/<frame>.png + disparity/TEST/.../left/<frame>.pfm",
    "kitti": "training/{image_2,image_3,disp_occ_0}/<id>_10.png",
}


def find_samples(dataset: str, root: str, resolution: str = "F") -> List[Sample]:
    """The samples of ``dataset`` under ``root``.

    Raises:
        UsageError: Unknown ``dataset``, no such ``root``, no sample found, or a sample missing a file.
    """
    if dataset not in DATASETS:
        raise UsageError(f"--dataset must be one of {', '.join(DATASETS)}, got {dataset!r}")
    if not os.path.isdir(root):
        raise UsageError(f"--root {root} is not a directory")
    if dataset == "middlebury":
        samples = middlebury_samples(root, resolution)
    elif dataset == "sceneflow":
        samples = sceneflow_samples(root)
    else:
        samples = kitti_samples(root)
    if not samples:
        raise UsageError(f"--root {root}: no {dataset} samples found (expected {_LAYOUTS[dataset]})")
    return samples


def load_ground_truth(dataset: str, sample: Sample) -> Tuple[np.ndarray, np.ndarray]:
    """A sample's ground truth as the official loaders give it.

    Returns:
        tuple: ``float32`` ``[H, W]`` disparity and ``bool`` ``[H, W]`` valid mask: Middlebury
        ``mask0nocc == 255``; Scene Flow ``|gt| < 1024`` (dense); KITTI ``gt > 0``.
    """
    disp, finite = io.read_disparity(sample.disparity)
    if dataset == "middlebury":
        mask = io.read_gray(sample.nonocc)
        if mask.shape != disp.shape:
            raise UsageError(f"middlebury: {sample.nonocc} is {mask.shape}, {sample.disparity} {disp.shape}")
        return disp, finite & (mask == 255)
    if dataset == "sceneflow":
        return disp, finite & (np.abs(disp) < 1024)
    return disp, finite


def evaluate(dataset: str, samples: Sequence[Sample], predict_fn: Callable[[np.ndarray, np.ndarray], np.ndarray],
             max_disp: Optional[float], log: Optional[Callable[[str], None]] = None, verbose: bool = False,
             save: Optional[str] = None) -> Dict[str, float]:
    """Scores ``predict_fn`` on ``samples``.

    Args:
        dataset: ``"middlebury"``, ``"sceneflow"`` or ``"kitti"`` (ground truth and averaging).
        samples: From :func:`find_samples`.
        predict_fn: ``(left, right) -> disparity``: ``uint8`` ``[H, W, 3]`` images to ``[H, W]``.
        max_disp: Only ``|gt| < max_disp`` counts (``None``: no bound).
        log: Where progress lines go (default: stdout, flushed, under a tqdm bar on a terminal).
        verbose: Log every image (else about ten progress lines).
        save: A folder to write each pair's sheet into (:func:`igevpp.figures.pair_panels`), or ``None``.

    Returns:
        dict: :meth:`igevpp.metrics.MetricAccumulator.summary`.

    Raises:
        UsageError: A prediction or a ground truth has the wrong shape.
    """
    accumulator = metrics.MetricAccumulator(pool_pixels=POOL_PIXELS[dataset])
    every = max(1, len(samples) // 10)
    progress = Progress(len(samples), f"igev eval {dataset}")
    log = log or progress.write
    for i, sample in enumerate(samples, 1):
        progress.status(sample.name)
        left, right = io.read_image(sample.left), io.read_image(sample.right)
        gt, valid = load_ground_truth(dataset, sample)
        if gt.shape != left.shape[:2]:
            raise UsageError(f"{dataset}: {sample.disparity} is {gt.shape}, {sample.left} {left.shape[:2]}")
        disp = np.asarray(predict_fn(left, right))
        if disp.shape != gt.shape:
            raise UsageError(f"{dataset}: the prediction for {sample.name} is {disp.shape}, expected {gt.shape}")
        mask = metrics.valid_mask(gt, valid, max_disp)
        scores = accumulator.update(disp, gt, mask)
        if save is not None:
            figures.save_sheet(os.path.join(save, figures.sheet_name(sample.name)),
                               figures.pair_panels(left, disp, gt, mask, scores, name=sample.name))
        progress.step()
        if verbose:
            line = ", ".join(f"{_LABELS[k]} {scores[k]:.4f}" for k in HEADLINE[dataset])
            log(f"  [{i}/{len(samples)}] {sample.name}: {line}")
        elif i % every == 0 or i == len(samples):
            running = accumulator.summary()
            line = ", ".join(f"{_LABELS[k]} {running[k]:.4f}" for k in HEADLINE[dataset])
            log(f"  [{i}/{len(samples)}] so far: {line}")
    progress.close()
    return accumulator.summary()


def format_summary(dataset: str, summary: Dict[str, float]) -> str:
    """The result lines: the paper's metrics first, then all of them."""
    head = ", ".join(f"{_LABELS[k]} {summary[k]:.4f}" for k in HEADLINE[dataset])
    rest = "  ".join(f"{_LABELS[k]} {summary[k]:.4f}" for k in _LABELS)
    skipped = f", {summary['skipped']} skipped (no pixel counted)" if summary["skipped"] else ""
    return (f"{dataset}: {head}  ({summary['images']} images, {summary['pixels']} pixels{skipped}; EPE in px, "
            f"rates in %)\n  all: {rest}")


def main(dataset: str, root: str, checkpoint: Optional[str] = None, model: str = "igev++",
         iters: Optional[int] = None, backend: str = "native", device: str = "auto", limit: Optional[int] = None,
         resolution: str = "F", max_disp: Optional[float] = None, precision: str = "float32",
         verbose: bool = False, save: Optional[str] = None) -> int:
    """``igev eval``: see ``igev eval --help``. Returns the exit status.

    Raises:
        UsageError: Bad arguments or dataset files.
    """
    if model not in EVAL_ITERS:
        raise UsageError(f"--model must be one of {', '.join(EVAL_ITERS)}, got {model!r}")
    if iters is None:
        iters = EVAL_ITERS[model]
    if iters < 1:
        raise UsageError(f"--iters must be >= 1, got {iters}")
    if limit is not None and limit < 1:
        raise UsageError(f"--limit must be >= 1, got {limit}")
    samples = find_samples(dataset, root, resolution)[:limit]
    if save is not None:
        check_output_path(save, "--save", folder=True)
        require("matplotlib.figure", "--save")
    if max_disp is None:
        max_disp = OFFICIAL_MAX_DISP[dataset][model]
    torch_device = resolve_device(device)
    bound = f"|gt| < {max_disp:g}" if max_disp is not None else "no disparity bound"
    print(f"igev eval: {dataset} ({len(samples)} pairs, {bound}), {model}, backend {backend}, device {torch_device}, "
          f"iters {iters}, {precision}")
    net = build_model(model, backend, checkpoint, torch_device, precision, log=lambda line: print("  " + line))
    seconds = []

    def predict_fn(left, right):
        disp, elapsed = predict(net, left, right, iters)
        seconds.append(elapsed)
        return disp

    summary = evaluate(dataset, samples, predict_fn, max_disp, verbose=verbose, save=save)
    print(format_summary(dataset, summary))
    if save is not None:
        print(f"  wrote {len(samples)} sheets (left image, disparity, error map) into {save}")
    timed = seconds[1:] or seconds  # the first forward includes the warm-up
    note = "the first left out as warm-up" if len(seconds) > 1 else "one pair, includes warm-up"
    print(f"  runtime: {1e3 * sum(timed) / len(timed):.1f} ms per pair (forward, mean of {len(timed)}; {note})")
    return 0
