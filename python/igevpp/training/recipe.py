"""The official recipe's settings and pieces: per-model defaults, the network, AdamW with the one-cycle
schedule, and the context a training step's convolutions run in."""

import contextlib
import inspect
from typing import Mapping

import torch
from torch import nn

from ..registry import MODELS, TrainDefaults

PRECISIONS = ("float16", "bfloat16", "float32")

# Per model: the official train script's experiment name, crop size and loss settings, read from the one
# table (igevpp.registry.TrainDefaults). ``gt_limits`` maps the official script's two branches
# (``sequence_loss`` in train_stereo.py: Scene Flow-like sets and KITTI/ETH3D) to ``(limits of the initial
# disparities, limit of the iterations)``; which branch a dataset takes is
# :data:`igevpp.training.loss.DATASET_GT_LIMITS`.
OFFICIAL: Mapping[str, TrainDefaults] = {name: spec.train for name, spec in MODELS.items()}


class TrainError(ValueError):
    """A training setting or a checkpoint cannot be used (the message says why)."""


def checkpoint_name(model: str) -> str:
    """``--name``'s default, in the checkpoint file names: the official script's experiment name, or the
    model's name where two models' official scripts use one name (IGEV++'s ``train_stereo.py`` and
    IGEV-Stereo's both say ``igev-stereo``), so that their runs in one ``--logdir`` keep apart."""
    name = OFFICIAL[model].name
    return name if [spec.name for spec in OFFICIAL.values()].count(name) == 1 else model


def multi_level(model: str) -> bool:
    """Whether ``model``'s network has the official multi-level GRUs (IGEV++, IGEV-Stereo: ``hidden_dims``
    of three levels and ``n_gru_layers``) rather than RT-IGEV's one GRU (``hidden_dim``)."""
    return "hidden_dims" in inspect.signature(MODELS[model].cls).parameters


def build_model(args) -> nn.Module:
    """The network of ``args.model`` (:data:`igevpp.registry.MODELS`) with ``args``'s architecture and
    precision settings.

    Raises:
        TrainError: The network refuses the architecture options (the message names them and says why).
    """
    options = {"max_disp": args.max_disp, "n_gru_layers": args.n_gru_layers,
               # the multi-level networks' constructor takes hidden_dims, RT-IGEV's hidden_dim
               "hidden_dims": args.hidden_dims, "hidden_dim": args.hidden_dims}
    settings = {"backend": args.backend, "mixed_precision": args.precision != "float32",
                "precision_dtype": args.precision}
    settings.update((key, value) for key, value in options.items() if value is not None)
    try:
        return MODELS[args.model].cls.from_args(settings)
    except ValueError as error:
        raise TrainError(f"--model {args.model} with --max-disp, --hidden-dims, --n-gru-layers: {error}") from None


def build_optimizer(model: nn.Module, lr: float = 2e-4, wdecay: float = 1e-5, num_steps: int = 200000):
    """The official ``fetch_optimizer``: AdamW and a linear one-cycle schedule over ``num_steps + 100``.

    The AdamW is torch's fused implementation: it takes a device-side ``found_inf`` flag and then leaves
    the weights and its state (moments and step count) untouched, which :func:`igevpp.training.step.
    optimizer_step` uses to skip non-finite steps without a host sync. Its arithmetic is the official
    (foreach) AdamW's to rounding: weights differ by an ulp or so after a step.
    """
    optimizer = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=wdecay, eps=1e-8, fused=True)
    scheduler = torch.optim.lr_scheduler.OneCycleLR(optimizer, lr, num_steps + 100, pct_start=0.01,
                                                    cycle_momentum=False, anneal_strategy="linear")
    return optimizer, scheduler


def training_convolutions(device_type: str, precision: str):
    """The context a training step (forward and backward) runs in: cuDNN's autotuner on CUDA, oneDNN off
    for bfloat16 on the CPU.

    - CUDA: ``torch.backends.cudnn.benchmark``, which times cuDNN's algorithms for each convolution shape
      once and keeps the fastest; a training run's crops keep one shape. The official ``train_stereo.py``
      leaves it off. On an H100 (IGEV++, B8 256x768, bf16, 22 iterations, one call) the native step took
      603-617 ms with it against 666 ms without, at the same peak memory
      (``benchmarks/results/2026-12-25-gpu-2``).
    - CPU, bfloat16: torch 2.13's oneDNN transposed-convolution backward in bfloat16 corrupts the heap on
      AVX-512 CPUs (glibc aborts with "double free or corruption" in ``mkldnn_convolution_transpose_backward``,
      with or without the igev_ext library loaded); torch's own CPU convolutions run those steps instead.

    ``igev train`` and the benchmarked training steps (:class:`igevpp.bench.ModelCase`, both backends)
    run in it.
    """
    if device_type == "cuda":
        return _cudnn_autotuned()
    if device_type == "cpu" and precision == "bfloat16":
        # only the enabled flag: the others' setters warn (TF32) or would change the step's numerics
        return torch.backends.mkldnn.flags(enabled=False, deterministic=None, allow_tf32=None, fp32_precision=None)
    return contextlib.nullcontext()


@contextlib.contextmanager
def _cudnn_autotuned():
    """``torch.backends.cudnn.benchmark`` on, restored after (only that flag: the others stay the caller's)."""
    before = torch.backends.cudnn.benchmark
    torch.backends.cudnn.benchmark = True
    try:
        yield
    finally:
        torch.backends.cudnn.benchmark = before
