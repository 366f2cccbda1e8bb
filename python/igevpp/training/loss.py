"""The official ``sequence_loss``."""

from typing import Dict, List, Sequence, Tuple, Union

import torch
import torch.nn.functional as F

LOSS_GAMMA = 0.9


def iteration_weights(n: int, gamma: float = LOSS_GAMMA) -> List[float]:
    """Weights of the ``n`` per-iteration losses: ``(gamma ** (15 / (n - 1))) ** (n - i - 1)``, so the
    first prediction always weighs ``gamma ** 15`` and the last 1 (``[1.0]`` for ``n = 1``)."""
    if n < 1:
        raise ValueError(f"iteration_weights: need at least one prediction, got {n}")
    if n == 1:
        return [1.0]
    adjusted = gamma ** (15 / (n - 1))
    return [adjusted ** (n - i - 1) for i in range(n)]


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The mean of ``values`` over ``mask`` (0 for an empty mask), without a host sync."""
    return torch.where(mask, values, torch.zeros_like(values)).sum() / mask.sum().clamp_min(1)


def sequence_loss(init_disps: Union[torch.Tensor, Sequence[torch.Tensor]], iter_preds: Sequence[torch.Tensor],
                  disp_gt: torch.Tensor, valid: torch.Tensor, init_weights: Sequence[float] = (1.0, 0.5, 0.2),
                  init_max_disps: Sequence[float] = (192, 384, 700), max_disp: float = 700,
                  loss_gamma: float = LOSS_GAMMA) -> Tuple[torch.Tensor, Dict[str, torch.Tensor]]:
    """The official ``sequence_loss``; the defaults are IGEV++'s for Scene Flow.

    RT-IGEV's is ``init_weights=(1.0,), init_max_disps=(192,), max_disp=192``; :data:`OFFICIAL` holds
    every model's settings.

    Args:
        init_disps: The initial disparities ``[B, 1, H, W]`` (IGEV++: a list of three; RT-IGEV: one
            tensor), what the network returns first in train mode.
        iter_preds: One ``[B, 1, H, W]`` prediction per iteration.
        disp_gt: Ground-truth disparity ``[B, 1, H, W]``.
        valid: ``[B, H, W]`` or ``[B, 1, H, W]``; a pixel counts where ``valid >= 0.5``.
        init_weights: Weight of each initial disparity's smooth-L1 loss.
        init_max_disps: Each initial disparity's loss counts pixels with ``|gt| <`` this.
        max_disp: The iteration losses and the metrics count pixels with ``|gt| <`` this.
        loss_gamma: The iteration weights' ``gamma`` (see :func:`iteration_weights`).

    Returns:
        ``(loss, metrics)``: the scalar loss and detached 0-d tensors ``epe`` (mean end-point error of
        the last prediction) and ``1px``, ``3px``, ``5px`` (fractions with error below 1, 3, 5 px).
        Means are over the masked pixels; an empty mask gives 0 (the official gives NaN).
    """
    if isinstance(init_disps, torch.Tensor):
        init_disps = [init_disps]
    if len(init_disps) != len(init_weights) or len(init_weights) != len(init_max_disps):
        raise ValueError(f"sequence_loss: {len(init_disps)} initial disparities, {len(init_weights)} weights and "
                         f"{len(init_max_disps)} limits must agree")
    if disp_gt.dim() != 4 or disp_gt.shape[1] != 1:
        raise ValueError(f"sequence_loss: disp_gt must be [B, 1, H, W], got {tuple(disp_gt.shape)}")
    if valid.dim() == 3:
        valid = valid.unsqueeze(1)
    if valid.shape != disp_gt.shape:
        raise ValueError(f"sequence_loss: valid {tuple(valid.shape)} does not match disp_gt {tuple(disp_gt.shape)}")
    for pred in list(init_disps) + list(iter_preds):
        if pred.shape != disp_gt.shape:
            raise ValueError(f"sequence_loss: prediction {tuple(pred.shape)} does not match disp_gt "
                             f"{tuple(disp_gt.shape)}")

    magnitude = disp_gt.abs()  # the official sqrt(sum(gt ** 2, dim=1)) of a one-channel disparity
    is_valid = valid >= 0.5
    mask = is_valid & (magnitude < max_disp)
    disp_gt = torch.where(mask, disp_gt, torch.zeros_like(disp_gt))  # a NaN outside the mask stays out

    loss = disp_gt.new_zeros(())
    for pred, weight, limit in zip(init_disps, init_weights, init_max_disps):
        init_mask = is_valid & (magnitude < limit)
        loss = loss + weight * _masked_mean(F.smooth_l1_loss(pred, disp_gt, reduction="none"), init_mask)
    for pred, weight in zip(iter_preds, iteration_weights(len(iter_preds), loss_gamma)):
        loss = loss + weight * _masked_mean((pred - disp_gt).abs(), mask)

    with torch.no_grad():
        epe = (iter_preds[-1] - disp_gt).abs()
        metrics = {"epe": _masked_mean(epe, mask)}
        for px in (1, 3, 5):
            metrics[f"{px}px"] = _masked_mean((epe < px).float(), mask)
    return loss, metrics
