"""One training step: the forward and the loss, and an optimizer step that leaves the weights and the
optimizer state untouched when the gradients are not finite, decided on the device (no host sync)."""

from typing import Dict, Optional, Sequence, Tuple

import torch
from torch import nn

from .loss import LossLimits, sequence_loss
from .recipe import TrainError


def forward_loss(model: nn.Module, batch: Sequence[torch.Tensor], iters: int, init_weights: Sequence[float],
                 limits: LossLimits) -> Tuple[torch.Tensor, Dict[str, torch.Tensor]]:
    """The train-mode forward of ``batch = (image1, image2, disp_gt, valid)`` and its
    :func:`igevpp.training.loss.sequence_loss` (run it inside :func:`igevpp.training.recipe.training_convolutions`)."""
    image1, image2, disp_gt, valid = batch
    init_disps, iter_preds = model(image1, image2, iters=iters)
    return sequence_loss(init_disps, iter_preds, disp_gt, valid, init_weights, limits.init_max_disps,
                         limits.max_disp)


def optimizer_step(parameters: Sequence[torch.Tensor], optimizer: torch.optim.Optimizer, scheduler,
                   scaler: torch.amp.GradScaler, grad_clip: float) -> torch.Tensor:
    """Unscales (float16), clips the gradient norm to ``grad_clip`` and steps the optimizer and the
    schedule, as the official; a step whose gradient norm is not finite changes neither the weights nor the
    optimizer's state, in every precision.

    The official's GradScaler (always enabled: its ``--mixed_precision`` cannot be turned off) skips such
    steps on CUDA in every precision, with a host sync per step; ours scales float16 only (scaling the
    others changes nothing but their overflow), so the skip is decided here: the flag stays on the device
    and goes to the fused AdamW as ``found_inf`` (the GradScaler's own channel to fused optimizers), which
    then leaves weights, moments and step count as they were. The schedule advances either way, as the
    official's does on a skipped step.

    Args:
        parameters: The model's parameters (their ``.grad`` hold the step's gradients).
        optimizer: From :func:`igevpp.training.recipe.build_optimizer` (a fused AdamW).
        scheduler: Its learning-rate schedule.
        scaler: The GradScaler (enabled for float16 only; its inf check also lowers its scale).
        grad_clip: The gradient norm's clip.

    Returns:
        torch.Tensor: 0-d bool on the gradients' device, ``True`` where the step was skipped.
    """
    scaler.unscale_(optimizer)
    norm = nn.utils.clip_grad_norm_(parameters, grad_clip)
    skipped = ~torch.isfinite(norm)
    optimizer.found_inf = skipped.float()
    try:
        optimizer.step()
    finally:
        del optimizer.found_inf
    scheduler.step()
    scaler.update()
    return skipped


class NonFiniteSteps:
    """Counts skipped (non-finite) steps on the device, undoes what their forward did to the BatchNorm
    statistics, and stops a run after ``limit`` in a row.

    A non-finite forward also updates the running statistics of the BatchNorms that train (RT-IGEV's),
    NaN included, which would then spoil every eval-mode forward; :meth:`begin` keeps a copy of them (a few
    channels each) and :meth:`update` puts it back where the step was skipped, on the device.

    The count and the longest streak stay on the device; :meth:`check` reads them (a host sync), so the
    loop calls it every ``limit`` steps: a streak of ``limit`` is then seen at most ``limit - 1`` steps
    after it is complete.

    Args:
        limit: The streak that stops the run (``--max-nonfinite-steps``).
        model: The network (its train-mode BatchNorms' buffers are restored after a skipped step).
        device: The gradients' device.
        before: Steps skipped before this run (a resumed state's count).
    """

    def __init__(self, limit: int, model: nn.Module, device: torch.device, before: int = 0):
        self.limit, self.before = limit, before
        self.buffers = [b for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm) and m.training
                        for b in m.buffers()]
        self.saved = []
        self.count = torch.zeros((), dtype=torch.int64, device=device)
        self.streak = torch.zeros_like(self.count)
        self.longest = torch.zeros_like(self.count)

    def begin(self) -> None:
        """Before a step's forward: keeps the BatchNorm statistics it may have to restore."""
        self.saved = [b.clone() for b in self.buffers]

    def update(self, skipped: torch.Tensor) -> None:
        """After the step (``skipped`` from :func:`optimizer_step`): restores the statistics if it was
        skipped, and counts it."""
        with torch.no_grad():
            for buffer, saved in zip(self.buffers, self.saved):
                buffer.copy_(torch.where(skipped, saved, buffer))
        self.count += skipped
        self.streak = (self.streak + 1) * skipped  # back to 0 at a finite step
        self.longest = torch.maximum(self.longest, self.streak)

    def total(self) -> int:
        """Steps skipped so far, those before a resume included (a host sync)."""
        return self.before + int(self.count)

    def check(self, step: int, last_checkpoint: Optional[str]) -> None:
        """Raises when a streak of ``limit`` non-finite steps happened (a host sync).

        Raises:
            TrainError: Saying how many, by which step, and where the last checkpoint is.
        """
        if int(self.longest) >= self.limit:
            raise TrainError(f"{int(self.longest)} non-finite steps in a row by step {step} (NaN or infinite loss or "
                             f"gradients; those steps changed neither the weights nor the optimizer state), "
                             f"--max-nonfinite-steps {self.limit}; stopped ("
                             + (f"the last checkpoint is {last_checkpoint}" if last_checkpoint else "nothing saved yet")
                             + "). Check the data for NaN or infinity, or lower --lr")
