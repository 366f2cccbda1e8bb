"""The official ``sequence_loss`` and which ground-truth limits it takes for a dataset."""

from typing import Dict, List, NamedTuple, Optional, Sequence, Tuple, Union

import torch
import torch.nn.functional as F

from .recipe import OFFICIAL, TrainError

LOSS_GAMMA = 0.9

# Which of the official script's two limit branches (:data:`igevpp.training.recipe.OFFICIAL`'s
# ``gt_limits``) each training set takes: every ``--dataset`` name and, for ``mix``, every ``--stage``
# (the official ``--train_datasets`` values). The official rule (train_stereo.py's ``sequence_loss``): 192 px
# everywhere when "kitti" or "eth3d" is in the training set's name, else IGEV++ 192/384/700 px. So KITTI 2012
# and 2015 and ETH3D's stages (eth3d_train, eth3d_finetune) are "kitti"; Middlebury's sets and stages
# (middlebury_train, middlebury_finetune) "sceneflow". RT-IGEV and IGEV-Stereo take 192 px in both branches.
DATASET_GT_LIMITS = {
    "sceneflow": "sceneflow",
    "kitti": "kitti",
    "kitti2012": "kitti",
    "kitti2015": "kitti",
    "eth3d": "kitti",
    "eth3d_train": "kitti",
    "eth3d_finetune": "kitti",
    "middlebury": "sceneflow",
    "middlebury2014": "sceneflow",
    "middeval3": "sceneflow",
    "middlebury_train": "sceneflow",
    "middlebury_finetune": "sceneflow",
    "vkitti2": "kitti",  # the official rule: "kitti" is in "vkitti2"
    "synthetic": "sceneflow",  # our smoke-run sets: the official default branch
    "folder": "sceneflow",
}


class LossLimits(NamedTuple):
    """The ground-truth bounds of one run's loss (see :func:`loss_limits`)."""

    branch: str  # "sceneflow" or "kitti", the key of OFFICIAL[model].gt_limits
    init_max_disps: Tuple[float, ...]
    max_disp: float
    note: Optional[str]  # what --gt-limits contradicts, to say at start; None when nothing


def loss_limits(model: str, dataset: str, override: Optional[str] = None, stage: Optional[str] = None,
                max_disp: Optional[int] = None) -> LossLimits:
    """The loss's ground-truth limits for training ``model`` on ``dataset``, as the official script picks
    them, or ``override`` (``--gt-limits``).

    Args:
        model: A name of :data:`igevpp.registry.MODELS`.
        dataset: A ``--dataset`` name: a key of :data:`DATASET_GT_LIMITS`, or ``"mix"`` with ``stage``.
        override: ``"sceneflow"`` or ``"kitti"`` to use that branch whatever the dataset, or ``None``.
        stage: ``mix``'s ``--stage`` (a key of :data:`DATASET_GT_LIMITS`, as the official names the set).
        max_disp: The run's ``--max-disp`` (``None``: the model's default): every bound of a model whose
            official loss takes it (``loss_bound_is_max_disp``, IGEV-Stereo).

    Returns:
        LossLimits: With ``note`` set when ``override`` gives other limits than ``dataset`` would.

    Raises:
        TrainError: ``dataset`` (``mix``: ``stage``) is not in the table and no ``override`` is given, or
            ``override`` is no branch.
    """
    branches = OFFICIAL[model].gt_limits
    if override is not None and override not in branches:
        raise TrainError(f"--gt-limits must be one of {', '.join(sorted(branches))}, got {override!r}")
    named = f"--dataset {dataset}" + (f" --stage {stage}" if dataset == "mix" else "")
    official = DATASET_GT_LIMITS.get(stage if dataset == "mix" else dataset)
    if official is None and override is None:
        raise TrainError(f"{named}: no loss limits are known for it (igevpp.training.loss.DATASET_GT_LIMITS); "
                         f"pass --gt-limits sceneflow or kitti")
    branch = override or official
    limits, bound = branches[branch]
    if OFFICIAL[model].loss_bound_is_max_disp and max_disp is not None:
        limits, bound = (max_disp,) * len(limits), max_disp
    note = None
    if official is not None and branches[official] != branches[branch]:
        note = (f"--gt-limits {branch} ({describe_limits(*branches[branch])}) overrides the official limits of "
                f"{named} ({describe_limits(*branches[official])})")
    return LossLimits(branch, tuple(limits), bound, note)


def describe_limits(init: Sequence[float], last: float) -> str:
    """``initial disparities 192/384/700 px, iterations 700 px``."""
    return f"initial disparities {'/'.join(f'{x:g}' for x in init)} px, iterations {last:g} px"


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
    return _zero_outside(values, mask).sum() / mask.sum().clamp_min(1)


def _zero_outside(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    return torch.where(mask, values, torch.zeros_like(values))


def _smooth_l1(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return F.smooth_l1_loss(pred, target, reduction="none")


def _l1(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return (pred - target).abs()


def _masked_error(error, pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The mean of ``error(pred, gt)`` over ``mask``, where pixels outside ``mask`` add exactly nothing to
    the value and the gradient, NaN or infinity there included.

    Outside the mask both the ground truth and the prediction are replaced (by 0) *before* the error:
    where()'s backward gives those pixels an exact 0, while an error computed everywhere and masked
    afterwards multiplies that 0 by the error's derivative, which is NaN at a NaN prediction.
    """
    target = _zero_outside(gt, mask)
    return _masked_mean(error(torch.where(mask, pred, target), target), mask)


def sequence_loss(init_disps: Union[torch.Tensor, Sequence[torch.Tensor]], iter_preds: Sequence[torch.Tensor],
                  disp_gt: torch.Tensor, valid: torch.Tensor, init_weights: Sequence[float] = (1.0, 0.5, 0.2),
                  init_max_disps: Sequence[float] = (192, 384, 700), max_disp: float = 700,
                  loss_gamma: float = LOSS_GAMMA) -> Tuple[torch.Tensor, Dict[str, torch.Tensor]]:
    """The official ``sequence_loss``; the defaults are IGEV++'s for Scene Flow.

    RT-IGEV's is ``init_weights=(1.0,), init_max_disps=(192,), max_disp=192``;
    :data:`igevpp.training.recipe.OFFICIAL` holds every model's settings, :func:`loss_limits` picks the
    limits for a dataset.

    Pixels outside a term's mask contribute nothing, a NaN or infinite prediction or ground truth there
    included: the loss and its gradient are those of the official, which indexes the masked pixels first.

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
    loss = disp_gt.new_zeros(())
    for pred, weight, limit in zip(init_disps, init_weights, init_max_disps):
        init_mask = is_valid & (magnitude < limit)
        loss = loss + weight * _masked_error(_smooth_l1, pred, disp_gt, init_mask)
    mask = is_valid & (magnitude < max_disp)
    for pred, weight in zip(iter_preds, iteration_weights(len(iter_preds), loss_gamma)):
        loss = loss + weight * _masked_error(_l1, pred, disp_gt, mask)

    with torch.no_grad():
        epe = (iter_preds[-1] - _zero_outside(disp_gt, mask)).abs()
        metrics = {"epe": _masked_mean(epe, mask)}
        for px in (1, 3, 5):
            metrics[f"{px}px"] = _masked_mean((epe < px).float(), mask)
    return loss, metrics
