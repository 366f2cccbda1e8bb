"""``igev demo``: runs IGEV++, RT-IGEV or IGEV-Stereo on one stereo pair, writes the disparity, scores it against
ground truth when there is some.

Also the inference helpers ``igev eval`` shares: :class:`InputPadder`, :func:`resolve_device`,
:func:`build_model`, :func:`predict`.
"""

import os
import sys
import time
from typing import Callable, List, Optional, Sequence, Tuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from igev_ext._output_path import check_writable

from . import figures, io, metrics
from .extras import require
from .registry import MODEL_NAMES, MODELS

BACKENDS = ("native", "reference")
PRECISIONS = ("float32", "float16", "bfloat16")


class UsageError(ValueError):
    """A bad command-line argument or input file; the CLI prints the message and exits with status 2."""


def check_output_path(path: str, argument: str, folder: bool = False) -> None:
    """Checks, before any work, that a tool can write ``path`` (:func:`igev_ext._output_path.check_writable`).

    Raises:
        UsageError: ``path`` is a folder where a file is expected (or the other way round), or its folder
            cannot be made or written (e.g. ``/proc``, a read-only mount, a missing permission).
    """
    try:
        check_writable(path, argument, folder)
    except ValueError as error:
        raise UsageError(str(error)) from None


def model_iters(model: str, iters: Optional[int], default: str) -> int:
    """``--model`` checked, and ``--iters`` or, when ``None``, the model's official count ``default`` (an
    attribute of :class:`igevpp.registry.ModelSpec`: ``"demo_iters"`` or ``"eval_iters"``).

    Raises:
        UsageError: An unknown model, or fewer than one iteration.
    """
    if model not in MODEL_NAMES:
        raise UsageError(f"--model must be one of {', '.join(MODEL_NAMES)}, got {model!r}")
    iters = getattr(MODELS[model], default) if iters is None else iters
    if iters < 1:
        raise UsageError(f"--iters must be >= 1, got {iters}")
    return iters


class InputPadder:
    """Pads images to multiples of ``multiple`` by replicating their edges, as the official
    ``InputPadder(dims, divis_by=32)``: half the padding (rounded down) left and top, the rest right and
    bottom; :meth:`unpad` crops it off again.

    Args:
        shape: The images' shape, ``[..., H, W]``.
        multiple: What ``H`` and ``W`` are padded to a multiple of.
    """

    def __init__(self, shape: Sequence[int], multiple: int = 32):
        self.height, self.width = int(shape[-2]), int(shape[-1])
        pad_h, pad_w = -self.height % multiple, -self.width % multiple
        self.padding = (pad_w // 2, pad_w - pad_w // 2, pad_h // 2, pad_h - pad_h // 2)  # F.pad order

    def pad(self, *images: torch.Tensor) -> List[torch.Tensor]:
        """``[B, C, H, W]`` tensors to ``[B, C, H', W']`` (replicate padding)."""
        return [F.pad(x, self.padding, mode="replicate") for x in images]

    def unpad(self, x: torch.Tensor) -> torch.Tensor:
        """``[..., H', W']`` back to ``[..., H, W]``."""
        left, _, top, _ = self.padding
        return x[..., top:top + self.height, left:left + self.width]


def resolve_device(name: str) -> torch.device:
    """``"auto"`` (CUDA when available, else CPU), ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.

    Raises:
        UsageError: CUDA is asked for but torch sees no GPU, or ``name`` is no device.
    """
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError:
        raise UsageError(f"--device {name!r} is not a device (auto, cpu, cuda, cuda:N)") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise UsageError(f"--device {name} asked for, but torch sees no CUDA GPU")
    if device.type not in ("cpu", "cuda"):
        raise UsageError(f"--device {name!r}: only cpu and cuda are supported")
    return device


def build_model(name: str, backend: str = "native", checkpoint: Optional[str] = None,
                device: torch.device = torch.device("cpu"), precision: str = "float32",
                log: Callable[[str], None] = print) -> nn.Module:
    """The network in eval mode on ``device``, with ``checkpoint``'s weights or random ones.

    Args:
        name: A model of :data:`igevpp.registry.MODEL_NAMES` (``"igev++"``, ``"rt-igev"``,
            ``"igev-stereo"``), with the official default architecture.
        backend: ``"native"`` (igev_ext ops) or ``"reference"`` (their pure-torch references).
        checkpoint: An official (or our own) ``.pth``; ``None`` leaves the weights random (seed 0) and
            says so through ``log``.
        device: Where the model runs.
        precision: ``"float32"``, or ``"float16"`` / ``"bfloat16"`` for the official mixed precision.
        log: Where the one-line note on the weights goes.

    Raises:
        UsageError: An unknown ``name``/``backend``/``precision``, or a checkpoint that cannot be read
            or does not match the network.
    """
    from . import load_checkpoint

    for label, value, allowed in (("--model", name, MODEL_NAMES), ("--backend", backend, BACKENDS),
                                  ("--precision", precision, PRECISIONS)):
        if value not in allowed:
            raise UsageError(f"{label} must be one of {', '.join(allowed)}, got {value!r}")
    if precision == "float16" and device.type == "cpu":
        # said once per run: nothing else shows why the run crawls (README, Demo and evaluation: measured)
        print("igev: note: --precision float16 on the CPU is slow: torch's CPU convolutions have no fast float16 "
              "path (RT-IGEV at 256x384: 30x the time of bfloat16 on a 2-core machine, IGEV++ more); --precision "
              "bfloat16 is the CPU's fast half precision", file=sys.stderr)
    cls = MODELS[name].cls
    torch.manual_seed(0)
    model = cls(backend=backend, mixed_precision=precision != "float32", precision_dtype=precision)
    if checkpoint is None:
        log(f"weights: RANDOM (no --checkpoint given): the {cls.__name__} output is meaningless")
    else:
        try:
            report = load_checkpoint(model, checkpoint)
        except (OSError, ValueError, RuntimeError) as error:
            raise UsageError(f"--checkpoint: {error}") from None  # every message names the file
        log(f"weights: {checkpoint} ({report.loaded} tensors)")
    return model.to(device).eval()


def image_tensor(image: np.ndarray, device: torch.device) -> torch.Tensor:
    """``uint8`` ``[H, W, 3]`` to the networks' input: float 0..255 ``[1, 3, H, W]`` on ``device``."""
    return torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1)[None].float().to(device)


@torch.no_grad()
def predict(model: nn.Module, left: np.ndarray, right: np.ndarray, iters: int,
            warmup: bool = False, cuda_graph: bool = False) -> Tuple[np.ndarray, float]:
    """The disparity of ``left`` against ``right``, padded to multiples of 32 and cropped back.

    Args:
        model: A network from :func:`build_model`.
        left, right: ``uint8`` ``[H, W, 3]`` (:func:`igevpp.io.read_image`), one shape.
        iters: GRU iterations.
        warmup: Run the network once untimed first (so the timing leaves out CUDA's start-up).
        cuda_graph: Record the forward for this padded shape as a CUDA graph
            (:func:`igevpp.compile_for_inference`) and time a replay.

    Returns:
        tuple: ``float32`` ``[H, W]`` disparity and the seconds the (timed) forward took.

    Raises:
        UsageError: The images differ in shape, or ``cuda_graph`` without a CUDA model.
    """
    if left.shape != right.shape:
        raise UsageError(f"the left and right images must have one shape, got {left.shape} and {right.shape}")
    device = next(model.parameters()).device
    if cuda_graph and device.type != "cuda":
        raise UsageError(f"--cuda-graph needs a CUDA device, the model is on {device}")
    image1, image2 = image_tensor(left, device), image_tensor(right, device)
    padder = InputPadder(image1.shape)
    image1, image2 = padder.pad(image1, image2)
    def run(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        return model(a, b, iters=iters, test_mode=True)

    if cuda_graph:
        from .inference import compile_for_inference
        run = compile_for_inference(model, image1.shape, iters)
    if warmup:
        run(image1, image2)
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    start = time.perf_counter()
    disp = run(image1, image2)
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    seconds = time.perf_counter() - start
    return padder.unpad(disp.float())[0, 0].cpu().numpy(), seconds


def _default_pair():
    try:
        from skimage import data
    except ImportError:
        raise UsageError("--left and --right are required: the default pair (skimage.data.stereo_motorcycle) "
                         "needs scikit-image, which is not installed (pip install scikit-image)") from None
    try:
        left, right, disp = data.stereo_motorcycle()
    except Exception as error:  # e.g. its ground truth is fetched on first use and the network is down
        raise UsageError(f"skimage.data.stereo_motorcycle() failed ({error}); give --left and --right") from None
    disp = np.asarray(disp, np.float32)
    return left, right, disp, np.isfinite(disp), "motorcycle"


def _output_paths(out: str, stem: str) -> Tuple[str, str, str]:
    """``--out`` as a directory (existing, or ending in a separator) or a file prefix: the disparity picture,
    its values and the sheet, ``<prefix>.png``, ``<prefix>.pfm`` and ``<prefix>_sheet.png``; checked writable.

    Raises:
        UsageError: They cannot be written there.
    """
    if out.endswith(("/", os.sep)) or os.path.isdir(out):
        prefix = os.path.join(out, f"{stem}_disp")
    else:
        prefix = out[:-4] if out.lower().endswith((".png", ".pfm")) else out
    check_output_path(prefix + ".png", "--out")
    return prefix + ".png", prefix + ".pfm", prefix + "_sheet.png"


def main(left: Optional[str] = None, right: Optional[str] = None, gt: Optional[str] = None,
         checkpoint: Optional[str] = None, model: str = "igev++", iters: Optional[int] = None,
         backend: str = "native", device: str = "auto", out: str = "demo_output/",
         precision: str = "float32", cuda_graph: bool = False) -> int:
    """``igev demo``: see ``igev demo --help``. Returns the exit status.

    Raises:
        UsageError: Bad arguments or input files.
    """
    if (left is None) != (right is None):
        raise UsageError("give both --left and --right (or neither, for the scikit-image Motorcycle pair)")
    iters = model_iters(model, iters, "demo_iters")
    torch_device = resolve_device(device)
    if cuda_graph and torch_device.type != "cuda":
        raise UsageError(f"--cuda-graph needs a CUDA device, got --device {device} ({torch_device})")
    if left is None:
        left_image, right_image, gt_disp, gt_valid, stem = _default_pair()
        source = "skimage.data.stereo_motorcycle() (Middlebury 2014 Motorcycle, 1/4 resolution)"
    else:
        try:
            left_image, right_image = io.read_image(left), io.read_image(right)
        except (OSError, ValueError) as error:
            raise UsageError(f"--left/--right: {error}") from None
        stem, source = os.path.splitext(os.path.basename(left))[0], f"{left}, {right}"
        gt_disp = gt_valid = None
    if gt is not None:
        try:
            gt_disp, gt_valid = io.read_disparity(gt)
        except (OSError, ValueError) as error:
            raise UsageError(f"--gt {gt}: {error}") from None
    if gt_disp is not None and gt_disp.shape != left_image.shape[:2]:
        raise UsageError(f"the ground truth is {gt_disp.shape}, the images {left_image.shape[:2]}")
    png_path, pfm_path, sheet_path = _output_paths(out, stem)
    require("matplotlib.figure", "drawing the disparity and the sheet")  # fails now, not after the forward

    print(f"igev demo: {model}, backend {backend}, device {torch_device}, iters {iters}, {precision}"
          + (", CUDA graph" if cuda_graph else ""))
    net = build_model(model, backend, checkpoint, torch_device, precision, log=lambda line: print("  " + line))
    height, width = left_image.shape[:2]
    padder = InputPadder((height, width))
    print(f"  pair: {source}: {height}x{width}, run at {height + sum(padder.padding[2:])}x"
          f"{width + sum(padder.padding[:2])}")
    disp, seconds = predict(net, left_image, right_image, iters, warmup=torch_device.type == "cuda",
                            cuda_graph=cuda_graph)
    timing = "after one warm-up run" if torch_device.type == "cuda" else "one run, no warm-up"
    if cuda_graph:
        timing = "a CUDA-graph replay, " + timing
    print(f"  runtime: {seconds * 1e3:.1f} ms per forward ({timing})")
    mask = scores = None
    if gt_disp is not None:
        mask = metrics.valid_mask(gt_disp, gt_valid, positive=True)
        scores = metrics.stereo_metrics(disp, gt_disp, mask)
        print(f"  EPE {scores['epe']:.3f} px, Bad-2 {scores['bad2']:.2f} % ({scores['pixels']} pixels with "
              f"ground truth)")
    io.write_pfm(pfm_path, disp)
    figures.save_sheet(png_path, [figures.disparity_panel(disp)])
    figures.save_sheet(sheet_path, figures.pair_panels(left_image, disp, gt_disp, mask, scores, name=stem))
    print(f"  wrote {png_path} (disparity, colour bar), {pfm_path} (values) and {sheet_path} (left image, "
          f"disparity" + (", error map)" if gt_disp is not None else ")"))
    return 0
