"""``igev export``: the networks (IGEV++, RT-IGEV, IGEV-Stereo) as ONNX graphs of standard operators, checked
with onnxruntime.

The exported graph is the inference network, ``forward(left, right, iters, test_mode=True)``:
inputs ``left`` and ``right`` ``[1, 3, H, W]`` float32 in ``[0, 255]`` (``H``, ``W`` multiples of
32; pad as :class:`igevpp.demo.InputPadder`), output ``disparity [1, 1, H, W]`` float32, with the
``iters`` GRU iterations unrolled.

How: :func:`torch.export.export` traces the network on its native backend while
:class:`igev_ext.export.Formulations` substitutes, for each igev_ext op call, its export-friendly
formulation in standard ATen ops (no ``GridSample``, no loop over a size of the input, no host-side
assert); the ONNX exporter of ``torch.onnx`` (``dynamo=True``, onnxscript's translations) then
writes the graph. ``dynamic`` gives the trace symbolic sizes ``32 * rows`` by ``32 * columns``.

Why not the TorchScript exporter (``dynamo=False``): it is deprecated; the custom ops would need an
ONNX symbolic each; and the reference backend (pure torch) does not trace into a correct graph: it
freezes Python-level sizes (the correlation volume's ``for d in range(1, min(D, W))`` runs to the
traced width, so dynamic sizes cannot be right), and in a trial with torch 2.13 (RT-IGEV, opset 17,
64x128, fixed size) its graph reproduced PyTorch on the traced inputs only, 23-25 % off on others.

Needs the optional packages ``onnx``, ``onnxscript`` and, for the check, ``onnxruntime``
(``pip install .[export]``).
"""

import copy
import os
import sys
import time
from typing import Optional, Tuple

import numpy as np
import torch
from torch import nn

from igev_ext.export import Formulations

from .demo import InputPadder, UsageError, build_model, check_output_path
from .extras import require
from .registry import MODEL_NAMES, MODELS, network_classes

# torch.onnx (dynamo) translates to opset 18 and version-converts upwards; it cannot go lower (ONNX's
# converter has no Pad 18 -> 17 adapter; the exporter then keeps 18 without saying so), hence the floor.
DEFAULT_OPSET = MIN_OPSET = 18
MAX_OPSET = 23  # torch.onnx's newest
MULTIPLE = 32  # the networks need H and W divisible by 32
INPUT_NAMES, OUTPUT_NAME = ("left", "right"), "disparity"
VERIFY_TOLERANCE = 1e-3  # --verify: largest |onnxruntime - PyTorch| over the largest PyTorch disparity


class InferenceNetwork(nn.Module):
    """``(left, right) -> disparity [B, 1, H, W]``: ``network(left, right, iters, test_mode=True)``.

    Args:
        network: An :class:`~igevpp.models.IGEVPlusPlus`, :class:`~igevpp.models.RTIGEV` or
            :class:`~igevpp.models.IGEVStereo`.
        iters: GRU iterations (unrolled in the exported graph).
    """

    def __init__(self, network: nn.Module, iters: int):
        super().__init__()
        self.network, self.iters = network, iters

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        return self.network(left, right, iters=self.iters, test_mode=True)


def _check_size(name: str, value) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < MULTIPLE or value % MULTIPLE:
        raise ValueError(f"{name} must be a positive multiple of {MULTIPLE}, got {value!r} (pad the images, e.g. "
                         f"with igevpp.demo.InputPadder)")


def _check_model(model: nn.Module) -> None:
    classes = network_classes()
    if not isinstance(model, classes):
        names = ", ".join(cls.__name__ for cls in classes)
        raise TypeError(f"model must be an igevpp.models network ({names}), got {type(model).__name__}")
    if model.mixed_precision:
        raise ValueError("model has mixed_precision=True: export the float32 network (mixed_precision=False) and "
                         "let the runtime reduce precision (e.g. TensorRT's --fp16)")


def _check_options(height: int, width: int, iters: int, dynamic: bool, opset: int) -> None:
    _check_size("height", height)
    _check_size("width", width)
    if dynamic and (height < 2 * MULTIPLE or width < 2 * MULTIPLE):
        raise ValueError(f"height and width must be at least {2 * MULTIPLE} with dynamic=True (the sizes of the "
                         f"trace, taken as symbols), got {height}x{width}")
    if isinstance(iters, bool) or not isinstance(iters, int) or iters < 1:
        raise ValueError(f"iters must be an int >= 1, got {iters!r}")
    if isinstance(opset, bool) or not isinstance(opset, int) or not MIN_OPSET <= opset <= MAX_OPSET:
        raise ValueError(f"opset must be an int in {MIN_OPSET}..{MAX_OPSET}, got {opset!r}")


def example_pair(height: int, width: int, seed: int = 0) -> Tuple[torch.Tensor, torch.Tensor]:
    """A random ``[1, 3, H, W]`` pair in ``[0, 255]``: the right image is the left shifted by 4 pixels."""
    generator = torch.Generator().manual_seed(seed)
    scene = torch.rand(1, 3, height, width + 4, generator=generator) * 255
    return scene[..., 4:].contiguous(), scene[..., :-4].contiguous()


def export_onnx(model: nn.Module, path: str, height: int, width: int, iters: int, dynamic: bool = False,
                opset: int = DEFAULT_OPSET) -> str:
    """Exports the inference network of ``model`` to an ONNX file.

    The model is copied to CPU on its native backend (the model itself is left as it is); the
    igev_ext ops become standard ONNX operators (:mod:`igev_ext.export`). The weights are stored in
    the file itself.

    Args:
        model: An :class:`~igevpp.models.IGEVPlusPlus`, :class:`~igevpp.models.RTIGEV` or
            :class:`~igevpp.models.IGEVStereo`, float32 (``mixed_precision=False``), either backend.
        path: The ``.onnx`` file to write (its directory is created).
        height, width: Input size, multiples of 32: the graph's fixed size, or with ``dynamic`` the
            size it is traced at (at least 64).
        iters: GRU iterations, unrolled in the graph.
        dynamic: Make ``H`` and ``W`` dynamic axes (``height``, ``width``); the graph then takes any
            multiples of 32 of at least 64 (others fail in the graph's reshapes).
        opset: ONNX opset of the default domain, 18..23 (default 18).

    Returns:
        ``path``.

    Raises:
        TypeError: ``model`` is not one of the networks.
        ValueError: A bad ``height``, ``width``, ``iters`` or ``opset``, or a mixed-precision model.
        igevpp.extras.MissingExtraError: ``onnx`` or ``onnxscript`` is not installed (an ``ImportError``).
        RuntimeError: The compiled igev_ext library is not loaded.
    """
    _check_model(model)
    _check_options(height, width, iters, dynamic, opset)
    for module in ("onnx", "onnxscript"):
        require(module, "exporting to ONNX")
    formulations = Formulations()
    network = copy.deepcopy(model).cpu().eval()
    network.backend = "native"
    left, right = example_pair(height, width)
    shapes = None
    if dynamic:
        rows = torch.export.Dim("rows", min=2)  # height = 32 * rows, so the network's size checks hold
        columns = torch.export.Dim("columns", min=2)
        shapes = {name: {2: MULTIPLE * rows, 3: MULTIPLE * columns} for name in INPUT_NAMES}
    with torch.no_grad(), formulations:
        program = torch.export.export(InferenceNetwork(network, iters), (left, right), dynamic_shapes=shapes,
                                      strict=False)
    leftover = sorted({str(node.target) for node in program.graph.nodes
                       if node.op == "call_function" and str(node.target).startswith("igev_ext.")})
    if leftover:
        raise RuntimeError(f"export: no export formulation for {', '.join(leftover)}")
    onnx_program = torch.onnx.export(program, input_names=list(INPUT_NAMES), output_names=[OUTPUT_NAME],
                                     opset_version=opset, dynamo=True, optimize=False, verbose=False)
    _optimize(onnx_program.model)
    written = onnx_program.model.opset_imports.get("")
    if written != opset:
        raise RuntimeError(f"export: asked for opset {opset}, torch.onnx produced {written}")
    if dynamic:
        _name_dynamic_axes(onnx_program.model)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    onnx_program.save(path, external_data=False)
    return path


def _optimize(model) -> None:
    """Folds constants, drops the zero biases of bias-free convolutions, merges common subexpressions
    (the IGEV++ volumes' shared correlation slices) and removes dead nodes.

    This is ``torch.onnx``'s optimizer without its pattern rewrites, whose matching takes minutes on
    graphs of thousands of nodes. The zero biases are dropped because onnxscript (0.7) translates a
    bias-free ``conv3d`` with a rank-2 ``[O, 2]`` zero bias, which the ONNX ``Conv`` does not allow
    (microsoft/onnxscript#2931; onnxruntime rejects it on some nodes, TensorRT's parser on all).
    """
    import onnx_ir
    from onnx_ir.passes import common
    from onnxscript.optimizer import fold_constants

    fold_constants(model)
    for node in model.graph:
        bias = node.inputs[2] if node.op_type in ("Conv", "ConvTranspose") and len(node.inputs) == 3 else None
        if bias is not None and bias.const_value is not None and not bias.const_value.numpy().any():
            node.resize_inputs(2)
    onnx_ir.passes.Sequential(
        common.RemoveUnusedNodesPass(),
        common.LiftConstantsToInitializersPass(lift_all_constants=True, size_limit=0),
        common.DeduplicateInitializersPass(),
        common.CommonSubexpressionEliminationPass(),
        common.RemoveUnusedNodesPass(),
        common.RemoveUnusedOpsetsPass(),
    )(model)


def _name_dynamic_axes(model) -> None:
    """Names the symbolic image axes ``height`` and ``width`` on the graph's inputs and output."""
    for value in list(model.graph.inputs) + list(model.graph.outputs):
        dims = list(value.shape)
        value.shape = type(value.shape)(dims[:2] + ["height", "width"])


def onnxruntime_disparity(path: str, left: torch.Tensor, right: torch.Tensor) -> np.ndarray:
    """Runs an exported graph with onnxruntime on CPU; returns the ``[B, 1, H, W]`` disparity."""
    ort = require("onnxruntime", "checking an ONNX export")
    session = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    feeds = {name: image.detach().cpu().float().numpy() for name, image in zip(INPUT_NAMES, (left, right))}
    return session.run([OUTPUT_NAME], feeds)[0]


def compare(path: str, model: nn.Module, left: torch.Tensor, right: torch.Tensor, iters: int) -> dict:
    """onnxruntime's disparity against the PyTorch network's on one pair.

    Args:
        path: An exported graph.
        model: The network it was exported from (run as it is, on its backend and device).
        left, right: ``[1, 3, H, W]`` in ``[0, 255]``, a size the graph takes.
        iters: The iterations it was exported with.

    Returns:
        dict: ``max_abs`` (largest absolute difference, pixels), ``max_rel`` (that over the largest
        PyTorch disparity magnitude), ``torch_s`` and ``onnxruntime_s`` (seconds of one forward).
    """
    device = next(model.parameters()).device
    start = time.perf_counter()
    with torch.no_grad():
        expected = model(left.to(device), right.to(device), iters=iters, test_mode=True).float().cpu()
    torch_s = time.perf_counter() - start
    start = time.perf_counter()
    actual = torch.from_numpy(onnxruntime_disparity(path, left, right))
    ort_s = time.perf_counter() - start
    if actual.shape != expected.shape:
        raise RuntimeError(f"onnxruntime returned shape {tuple(actual.shape)}, PyTorch {tuple(expected.shape)}")
    max_abs = (actual - expected).abs().max().item()
    return {"max_abs": max_abs, "max_rel": max_abs / max(expected.abs().max().item(), 1e-12), "torch_s": torch_s,
            "onnxruntime_s": ort_s}


def _motorcycle_pair() -> Optional[Tuple[torch.Tensor, torch.Tensor, str]]:
    """scikit-image's Motorcycle pair padded to multiples of 32, or ``None`` without scikit-image."""
    try:
        from skimage import data
        left, right, _ = data.stereo_motorcycle()
    except Exception:  # not installed, or its data cannot be read
        return None
    images = [torch.from_numpy(np.ascontiguousarray(x)).permute(2, 0, 1)[None].float() for x in (left, right)]
    padded = InputPadder(images[0].shape).pad(*images)
    return padded[0], padded[1], "skimage.data.stereo_motorcycle()"


def main(height: int, width: int, model: str = "igev++", checkpoint: Optional[str] = None,
         iters: Optional[int] = None, out: str = "model.onnx", dynamic: bool = False, opset: int = DEFAULT_OPSET,
         verify: bool = False) -> int:
    """``igev export``: see ``igev export --help``. Returns the exit status (1: ``verify`` failed).

    Args:
        height, width: Input size (with ``dynamic``, the size of the trace); multiples of 32.
        model: A model of :data:`igevpp.registry.MODEL_NAMES` (the official default architecture).
        checkpoint: Weights to load (default: random, said so).
        iters: GRU iterations (default: the official demo's, 16 for igev++, 8 for rt-igev, 32 for igev-stereo).
        out: The ``.onnx`` file.
        dynamic: Dynamic height and width.
        opset: ONNX opset, 18..23.
        verify: Run the graph with onnxruntime and compare with the PyTorch network: on scikit-image's
            Motorcycle pair when it is installed and the graph takes its size (512x768 padded), else
            on a random pair; fail above :data:`VERIFY_TOLERANCE`.

    Raises:
        UsageError: Bad arguments (checked first, the output path included) or an unreadable checkpoint.
        igevpp.extras.MissingExtraError: onnx, onnxscript or (``verify``) onnxruntime is not installed.
    """
    if model not in MODEL_NAMES:
        raise UsageError(f"--model must be one of {', '.join(MODEL_NAMES)}, got {model!r}")
    iters = MODELS[model].demo_iters if iters is None else iters
    try:
        _check_options(height, width, iters, dynamic, opset)
    except ValueError as error:
        raise UsageError(str(error)) from None
    check_output_path(out, "--out")
    for module in ("onnx", "onnxscript") + (("onnxruntime",) if verify else ()):
        require(module, "--verify" if module == "onnxruntime" else "exporting to ONNX")
    net = build_model(model, "native", checkpoint, torch.device("cpu"), "float32",
                      log=lambda line: print("  " + line))
    kind = "dynamic H, W (multiples of 32, >= 64)" if dynamic else f"fixed {height}x{width}"
    print(f"igev export: {model}, iters {iters}, opset {opset}, {kind}")
    start = time.perf_counter()
    try:
        export_onnx(net, out, height, width, iters, dynamic=dynamic, opset=opset)
    except RuntimeError as error:  # the compiled library is not loaded
        raise UsageError(str(error)) from None
    size = os.path.getsize(out) / 2**20
    print(f"  wrote {out} ({size:.1f} MiB) in {time.perf_counter() - start:.1f} s")
    if verify:
        pair = _motorcycle_pair()
        if pair is None or not (dynamic or tuple(pair[0].shape[2:]) == (height, width)):
            pair = (*example_pair(height, width, seed=1), "a random pair")
        left, right, source = pair
        result = compare(out, net, left, right, iters)
        print(f"  onnxruntime vs PyTorch on {source} ({left.shape[2]}x{left.shape[3]}): max abs diff "
              f"{result['max_abs']:.3g} px, relative {result['max_rel']:.3g} (torch {result['torch_s']:.2f} s, "
              f"onnxruntime {result['onnxruntime_s']:.2f} s)")
        if result["max_rel"] > VERIFY_TOLERANCE:
            print(f"igev export: FAIL: onnxruntime differs by more than {VERIFY_TOLERANCE:g} relative",
                  file=sys.stderr)
            return 1
    return 0
