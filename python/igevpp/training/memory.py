"""Whether a training step of these settings fits the device's memory, told before the run starts.

A step's memory is what autograd saves for the backward (the activations), the gradients and AdamW's two
moments besides the weights, and transients. The saved bytes are measured, not tabled: the network's
train-mode forward and loss run at two small crops under :func:`igevpp.bench.saved_for_backward` (the
tally ``benchmarks/saved_memory.py`` prints), and the count is fitted as ``fixed + per pixel x B x H x W``
(in float32 the fixed part is 0; autocast's casts of the weights are the fixed part in float16 and
bfloat16), so it follows the model, its options, the precision, the iterations and the device's autocast.
"""

import copy
import os
from typing import NamedTuple, Optional, Sequence, Tuple

import torch
from torch import nn

from .loss import LossLimits
from .recipe import training_convolutions
from .step import forward_loss

# The two probe crops (batch 1): the smallest the networks take, and twice its area.
PROBE_SIZES = ((32, 64), (64, 64))
# Peak over saved bytes, measured on this project's 2-core CPU machine (float32, one step of igev train,
# the rise of the peak RSS as batch and crop grow): 1.04-1.07 x for IGEV++ and RT-IGEV from batch 1 to 4
# at 128x256, 1.2 x for RT-IGEV from batch 2 to 4; rounded up.
PEAK_PER_SAVED = 1.25
# Per parameter beyond the weights: its gradient and AdamW's two moments, float32.
OPTIMIZER_BYTES_PER_PARAMETER = 3 * 4
GIB = 2.0 ** 30


class MemoryEstimate(NamedTuple):
    """A step's memory beyond what the process holds before training, in bytes."""

    saved: float  # saved for the backward
    optimizer: float  # gradients and AdamW moments

    @property
    def total(self) -> float:
        return PEAK_PER_SAVED * self.saved + self.optimizer


def _saved_at(model: nn.Module, size: Tuple[int, int], iters: int, init_weights: Sequence[float],
              limits: LossLimits, precision: str, device: torch.device) -> int:
    from ..bench import saved_for_backward

    generator = torch.Generator().manual_seed(0)
    height, width = size
    images = [(torch.rand(1, 3, height, width, generator=generator) * 255).to(device) for _ in range(2)]
    disp_gt = (torch.rand(1, 1, height, width, generator=generator) * 64).to(device)
    batch = (*images, disp_gt, torch.ones(1, height, width, device=device))
    with training_convolutions(device.type, precision):
        _, totals = saved_for_backward(lambda: forward_loss(model, batch, iters, init_weights, limits),
                                       exclude=list(model.parameters()))
    return sum(totals.values())


def estimate_step_memory(model: nn.Module, batch_size: int, image_size: Sequence[int], iters: int,
                         init_weights: Sequence[float], limits: LossLimits, precision: str,
                         device: torch.device) -> MemoryEstimate:
    """What one training step of ``model`` (on ``device``, in train mode as the run has it) needs.

    Runs two small train-mode forwards of a copy of ``model`` (its BatchNorm statistics stay as they are).
    """
    probe = copy.deepcopy(model)
    (p1, s1), (p2, s2) = ((h * w, _saved_at(probe, (h, w), iters, init_weights, limits, precision, device))
                          for h, w in PROBE_SIZES)
    per_pixel = (s2 - s1) / (p2 - p1)
    fixed = max(0.0, s1 - per_pixel * p1)
    saved = fixed + per_pixel * batch_size * image_size[0] * image_size[1]
    parameters = sum(p.numel() for p in model.parameters() if p.requires_grad)
    return MemoryEstimate(saved, float(OPTIMIZER_BYTES_PER_PARAMETER * parameters))


def _meminfo_available() -> Optional[int]:
    try:
        with open("/proc/meminfo") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):
        return None


def available_memory(device: torch.device, processes_here: int = 1) -> Tuple[Optional[float], str]:
    """``(bytes, what)``: the memory one training process may take on ``device`` and where that comes from.

    CPU: the machine's available RAM (``MemAvailable``), shared by this launch's ``processes_here``
    processes. CUDA: the card's free memory plus what torch holds cached there. ``None`` when unknown.
    """
    if device.type == "cuda":
        free, total = torch.cuda.mem_get_info(device)
        free += torch.cuda.memory_reserved(device) - torch.cuda.memory_allocated(device)
        return float(free), f"{torch.cuda.get_device_name(device)} has {free / GIB:.1f} GiB free of {total / GIB:.1f}"
    available = _meminfo_available()
    if available is None:
        return None, "the available RAM is unknown here"
    share = f", shared by {processes_here} processes" if processes_here > 1 else ""
    return available / processes_here, f"the machine has {available / GIB:.1f} GiB of RAM available{share}"


def describe(estimate: MemoryEstimate) -> str:
    """``about X GiB (Y saved for the backward x 1.25, Z gradients and AdamW moments)``."""
    return (f"about {estimate.total / GIB:.2f} GiB ({estimate.saved / GIB:.2f} GiB saved for the backward x "
            f"{PEAK_PER_SAVED:g}, {estimate.optimizer / GIB:.2f} GiB gradients and AdamW moments)")
