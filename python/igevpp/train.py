"""``igev train``: the official IGEV++ / RT-IGEV training recipe (gangweix/IGEV-plusplus
``train_stereo.py``, ``train_stereo_rt.py``) on the igev_ext networks.

The recipe, as the official:

- Loss (:func:`sequence_loss`): smooth-L1 on the upsampled initial disparities (IGEV++: the small,
  medium and large range ones weighted 1.0, 0.5, 0.2; RT-IGEV: its one initial disparity, weight 1.0)
  plus the L1 loss of every iteration's prediction ``i`` of ``n`` weighted
  ``(gamma ** (15 / (n - 1))) ** (n - i - 1)``, ``gamma = 0.9``. Pixels count where ``valid >= 0.5``
  and ``|gt|`` is below a limit: IGEV++ 192 / 384 / 700 px for the three initial disparities and
  700 px for the iterations (``--gt-limits sceneflow``, the official default) or 192 px everywhere
  (``--gt-limits kitti``, the official for KITTI and ETH3D training); RT-IGEV 192 px everywhere.
- AdamW (``lr`` 2e-4, ``weight_decay`` 1e-5, ``eps`` 1e-8); OneCycleLR over ``num_steps + 100``
  steps (``pct_start`` 0.01, linear annealing, no momentum cycling), stepped after every optimizer
  step; gradient norm clipped to 1.0 after unscaling; BatchNorm2d layers frozen (eval mode).
- Mixed precision as the official's ``mixed_precision`` / ``precision_dtype`` (the network
  autocasts its convolutional parts; the loss is fp32). A GradScaler runs for float16 only. On the
  CPU, bfloat16 steps run torch's own convolutions instead of oneDNN's (:func:`training_convolutions`).
- Defaults: batch 8, 200000 steps, 22 iterations, crops 256x768 (IGEV++) / 320x768 (RT-IGEV), seed
  666, weights saved every 10000 steps as ``{step}_{name}.pth`` and at the end as ``{name}.pth``,
  with ``nn.DataParallel``'s ``module.`` prefix as the official (so the official scripts and
  :func:`igevpp.load_checkpoint` load them).

Beyond the official script: ``--resume`` (model, optimizer, scheduler, GradScaler and step, saved to
``{name}_state.pth`` at every checkpoint; the data order continues where it stopped), ``--stop-at``
(end a run early, resumable), multi-process training through ``torch.distributed`` (launch with
``torchrun``; DDP, gloo on CPU, nccl on CUDA, a ``DistributedSampler``; ``--batch-size`` is per
process), a folder dataset (:class:`igevpp.data.FolderStereo`) and a synthetic one
(:class:`igevpp.data.SyntheticStereo`) for smoke runs. Differences: the official runs
``num_steps + 1`` steps, this runs ``num_steps``; an empty valid mask makes a loss term 0 instead
of NaN; a single iteration (``--train-iters 1``) gets weight 1 (the official formula divides by 0).

Run it as ``igev train ...``, ``python -m igevpp.train ...`` or
``torchrun --nproc_per_node N -m igevpp.train ...``.
"""

import argparse
import contextlib
import dataclasses
import itertools
import os
import pickle
import sys
import time
from typing import Dict, List, Sequence, Tuple, Union

import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch import nn
from torch.utils.data import DataLoader, DistributedSampler, Sampler

LOSS_GAMMA = 0.9
STATE_FORMAT = "igevpp-train-state"
PRECISIONS = ("float16", "bfloat16", "float32")

# Per model: the official train script's experiment name, crop size and loss settings.
OFFICIAL = {
    "igev++": {"name": "igev-stereo", "image_size": (256, 768), "init_weights": (1.0, 0.5, 0.2),
               "gt_limits": {"sceneflow": ((192, 384, 700), 700), "kitti": ((192, 192, 192), 192)}},
    "rt-igev": {"name": "rt-igev-stereo", "image_size": (320, 768), "init_weights": (1.0,),
                "gt_limits": {"sceneflow": ((192,), 192), "kitti": ((192,), 192)}},
}


class TrainError(ValueError):
    """A training setting or a checkpoint cannot be used (the message says why)."""


# ---------------------------------------------------------------------------------------------- loss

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


# --------------------------------------------------------------------------------------- optimizer

def build_optimizer(model: nn.Module, lr: float = 2e-4, wdecay: float = 1e-5, num_steps: int = 200000):
    """The official ``fetch_optimizer``: AdamW and a linear one-cycle schedule over ``num_steps + 100``."""
    optimizer = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=wdecay, eps=1e-8)
    scheduler = torch.optim.lr_scheduler.OneCycleLR(optimizer, lr, num_steps + 100, pct_start=0.01,
                                                    cycle_momentum=False, anneal_strategy="linear")
    return optimizer, scheduler


# ------------------------------------------------------------------------------------- distributed

@dataclasses.dataclass
class Distributed:
    """This process's place in a ``torchrun`` launch (rank 0 of 1 without one)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @classmethod
    def from_env(cls) -> "Distributed":
        """Reads ``RANK``, ``WORLD_SIZE`` and ``LOCAL_RANK`` (set by ``torchrun``)."""
        try:
            return cls(int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1)),
                       int(os.environ.get("LOCAL_RANK", 0)))
        except ValueError as error:
            raise TrainError(f"bad torchrun environment (RANK, WORLD_SIZE, LOCAL_RANK): {error}") from None


def _device(requested: str, ddp: Distributed) -> torch.device:
    """``--device``: ``auto``, ``cpu``, ``cuda`` (under torchrun: GPU ``LOCAL_RANK``) or ``cuda:N``."""
    if requested == "auto":
        requested = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        device = torch.device(requested)
    except RuntimeError:
        raise TrainError(f"--device must be auto, cpu, cuda or cuda:N, got {requested!r}") from None
    if device.type == "cpu":
        return torch.device("cpu")
    if device.type != "cuda":
        raise TrainError(f"--device must be auto, cpu, cuda or cuda:N, got {requested!r}")
    if not torch.cuda.is_available():
        raise TrainError(f"--device {requested}: no CUDA GPU is available")
    if ddp.enabled and device.index is not None:
        raise TrainError(f"--device {requested}: under torchrun each process takes GPU LOCAL_RANK; pass --device cuda")
    index = ddp.local_rank if device.index is None else device.index
    if index >= torch.cuda.device_count():
        raise TrainError(f"--device {requested}: GPU {index} asked for, {torch.cuda.device_count()} present")
    torch.cuda.set_device(index)
    return torch.device("cuda", index)


class _ResumableSampler(Sampler):
    """A ``DistributedSampler`` whose next pass can skip its first ``skip`` indices (a resumed epoch)."""

    def __init__(self, sampler: DistributedSampler):
        self.sampler, self.skip = sampler, 0

    def set_epoch(self, epoch: int, skip: int = 0) -> None:
        self.sampler.set_epoch(epoch)
        self.skip = skip

    def __iter__(self):
        return itertools.islice(iter(self.sampler), self.skip, None)

    def __len__(self) -> int:
        return len(self.sampler) - self.skip


# ---------------------------------------------------------------------------------------- progress

class Progress:
    """Training progress on rank 0: a line every ``every`` steps and at step ``last`` (loss, EPE,
    learning rate, it/s, averaged over the steps since the previous line and over the processes),
    and on a terminal a bar towards ``total`` between the lines, redrawn at most twice a second.

    Every process must call :meth:`update` at every step (the line's averages are all-reduced).
    """

    def __init__(self, total: int, last: int, start: int, every: int, ddp: Distributed, stream=None):
        self.total, self.last, self.every, self.ddp = total, last, every, ddp
        self.stream = stream if stream is not None else sys.stdout
        self.tty = ddp.is_main and self.stream.isatty()
        self.history: List[Dict[str, float]] = []
        self._reset(start)
        self._drawn = 0.0

    def _reset(self, step: int) -> None:
        self._since, self._count, self._sums = step, 0, None
        self._clock = time.perf_counter()

    def update(self, step: int, loss: torch.Tensor, metrics: Dict[str, torch.Tensor], lr: float) -> None:
        values = torch.stack([loss.detach().float()] + [metrics[k].float() for k in ("epe", "1px", "3px", "5px")])
        self._sums = values if self._sums is None else self._sums + values
        self._count += 1
        if step % self.every == 0 or step == self.last:
            self._line(step, lr)
        elif self.tty and time.perf_counter() - self._drawn > 0.5:
            self._bar(step, lr)

    def _rate(self, step: int) -> float:
        return (step - self._since) / max(time.perf_counter() - self._clock, 1e-9)

    def _bar(self, step: int, lr: float) -> None:
        means = (self._sums / self._count).tolist()
        filled = int(30 * step / self.total)
        self.stream.write(f"\r\033[K[{'#' * filled}{'.' * (30 - filled)}] {step}/{self.total}  loss {means[0]:.4f}  "
                          f"epe {means[1]:.4f}  lr {lr:.2e}  {self._rate(step):.2f} it/s")
        self.stream.flush()
        self._drawn = time.perf_counter()

    def _line(self, step: int, lr: float) -> None:
        sums = torch.cat([self._sums, self._sums.new_tensor([self._count])])
        if self.ddp.enabled:
            dist.all_reduce(sums)
        means = (sums[:-1] / sums[-1]).tolist()
        record = dict(zip(("loss", "epe", "1px", "3px", "5px"), means), step=step, lr=lr, it_s=self._rate(step))
        self.history.append(record)
        if self.ddp.is_main:
            self.stream.write(("\r\033[K" if self.tty else "") +
                              f"step {step}/{self.total}  loss {record['loss']:.4f}  epe {record['epe']:.4f}  "
                              f"3px {record['3px']:.3f}  lr {lr:.2e}  {record['it_s']:.2f} it/s\n")
            self.stream.flush()
        self._reset(step)

    def message(self, text: str) -> None:
        """A line of text from rank 0 (clearing the bar first)."""
        if self.ddp.is_main:
            self.stream.write(("\r\033[K" if self.tty else "") + text + "\n")
            self.stream.flush()


# -------------------------------------------------------------------------------------- arguments

def add_train_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Adds ``igev train``'s options to ``parser`` (the official scripts' names work too, e.g.
    ``--batch_size``) and returns it."""
    model = parser.add_argument_group("model")
    model.add_argument("--model", choices=sorted(OFFICIAL), default="igev++", help="network (default igev++)")
    model.add_argument("--backend", choices=["native", "reference"], default="native",
                       help="igev_ext ops or their pure-torch references (default native)")
    model.add_argument("--max-disp", "--max_disp", type=int, default=None, metavar="D",
                       help="the network's disparity range (default: the model's, 768 / 192)")
    model.add_argument("--hidden-dims", "--hidden_dims", "--hidden_dim", type=int, nargs="+", default=None,
                       metavar="N", help="GRU hidden dims (IGEV++: three, RT-IGEV: one; default: the model's)")
    model.add_argument("--n-gru-layers", "--n_gru_layers", type=int, default=None, metavar="N",
                       help="IGEV++ GRU levels (default 3)")
    model.add_argument("--restore-ckpt", "--restore_ckpt", metavar="PATH",
                       help="start from these weights (an official .pth or ours; not the optimizer state)")

    data = parser.add_argument_group("data")
    data.add_argument("--dataset", choices=["synthetic", "folder"], default="synthetic",
                      help="synthetic: procedural textured layers (smoke runs; the default); folder: --data-root "
                           "holding left/NAME.png, right/NAME.png and disp/NAME.pfm (or a KITTI disparity .png)")
    data.add_argument("--data-root", metavar="DIR", help="the folder of --dataset folder")
    data.add_argument("--image-size", "--image_size", type=int, nargs=2, metavar=("H", "W"), default=None,
                      help="random crop, multiples of 32 (default: the official 256 768 / 320 768)")
    data.add_argument("--synthetic-length", type=int, default=10000, metavar="N",
                      help="synthetic samples per epoch (default %(default)s)")
    data.add_argument("--synthetic-max-disp", type=float, default=64.0, metavar="D",
                      help="largest synthetic disparity in pixels (default %(default)s)")
    data.add_argument("--workers", type=int, default=4, metavar="N",
                      help="DataLoader worker processes per training process (default %(default)s)")

    optim = parser.add_argument_group("optimisation (defaults: the official)")
    optim.add_argument("--batch-size", "--batch_size", type=int, default=8, metavar="N",
                       help="batch per process; the global batch is this times the processes (default %(default)s)")
    optim.add_argument("--lr", type=float, default=2e-4, help="peak one-cycle learning rate (default %(default)s)")
    optim.add_argument("--wdecay", type=float, default=1e-5, help="AdamW weight decay (default %(default)s)")
    optim.add_argument("--num-steps", "--num_steps", type=int, default=200000, metavar="N",
                       help="length of the schedule (default %(default)s)")
    optim.add_argument("--train-iters", "--train_iters", type=int, default=22, metavar="N",
                       help="GRU iterations per forward (default %(default)s)")
    optim.add_argument("--grad-clip", type=float, default=1.0, metavar="NORM",
                       help="gradient norm clip (default %(default)s)")
    optim.add_argument("--gt-limits", choices=["sceneflow", "kitti"], default="sceneflow",
                       help="the loss's ground-truth bounds: sceneflow (IGEV++ 192/384/700 px; the default) or kitti "
                            "(192 px, the official for KITTI/ETH3D); RT-IGEV always 192")
    optim.add_argument("--precision", "--precision_dtype", choices=("auto",) + PRECISIONS, default="auto",
                       help="autocast dtype (default auto: float16 on CUDA as the official, float32 on CPU)")
    optim.add_argument("--seed", type=int, default=666, help="seed of the weights and the data order (default 666)")

    run = parser.add_argument_group("run")
    run.add_argument("--device", default="auto",
                     help="auto (cuda when available), cpu, cuda (under torchrun: GPU LOCAL_RANK) or cuda:N")
    run.add_argument("--name", default=None,
                     help="experiment name, in the file names (default: the official igev-stereo / rt-igev-stereo)")
    run.add_argument("--logdir", default="./checkpoints", metavar="DIR",
                     help="folder of the checkpoints (default %(default)s)")
    run.add_argument("--save-every", type=int, default=10000, metavar="N",
                     help="save weights and the training state every N steps (default %(default)s)")
    run.add_argument("--log-every", type=int, default=100, metavar="N",
                     help="print a progress line every N steps (default %(default)s)")
    run.add_argument("--resume", nargs="?", const="", default=None, metavar="STATE",
                     help="continue from a training state (default: LOGDIR/NAME_state.pth)")
    run.add_argument("--stop-at", type=int, default=None, metavar="STEP",
                     help="end this run after STEP steps, resumable (for time-limited jobs)")
    return parser


def _check_args(args) -> None:
    for name in ("batch_size", "num_steps", "train_iters", "save_every", "log_every", "synthetic_length"):
        if getattr(args, name) < 1:
            raise TrainError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.workers < 0:
        raise TrainError(f"--workers must be >= 0, got {args.workers}")
    height, width = args.image_size
    if height < 32 or width < 32 or height % 32 or width % 32:
        raise TrainError(f"--image-size must be multiples of 32 (the networks need it), got {height} {width}")
    if args.stop_at is not None and not 1 <= args.stop_at <= args.num_steps:
        raise TrainError(f"--stop-at must be in [1, --num-steps={args.num_steps}], got {args.stop_at}")
    if args.dataset == "folder" and not args.data_root:
        raise TrainError("--dataset folder needs --data-root DIR")
    if args.n_gru_layers is not None and args.model != "igev++":
        raise TrainError("--n-gru-layers is an IGEV++ option (RT-IGEV has one GRU)")


# ------------------------------------------------------------------------------------------ pieces

def build_model(args) -> nn.Module:
    """The network of ``args.model`` with ``args``'s architecture and precision settings."""
    from .models import IGEVPlusPlus, RTIGEV

    kwargs = {"backend": args.backend, "mixed_precision": args.precision != "float32",
              "precision_dtype": args.precision}
    if args.max_disp is not None:
        kwargs["max_disp"] = args.max_disp
    if args.model == "igev++":
        if args.hidden_dims is not None:
            kwargs["hidden_dims"] = args.hidden_dims
        if args.n_gru_layers is not None:
            kwargs["n_gru_layers"] = args.n_gru_layers
        return IGEVPlusPlus(**kwargs)
    if args.hidden_dims is not None:
        kwargs["hidden_dim"] = args.hidden_dims
    return RTIGEV(**kwargs)


def build_dataset(args):
    """The training set of ``args.dataset``, cropped to ``args.image_size``."""
    from .data import FolderStereo, SyntheticStereo

    if args.dataset == "folder":
        return FolderStereo(args.data_root, crop_size=args.image_size)
    return SyntheticStereo(size=args.image_size, length=args.synthetic_length, max_disp=args.synthetic_max_disp,
                           seed=args.seed)


def _plain_state(model: nn.Module) -> Dict[str, torch.Tensor]:
    return {k: v.detach().cpu() for k, v in model.state_dict().items()}


def _save(obj, path: str) -> None:
    """``torch.save`` through a temporary file, so an interrupted save leaves the old file intact."""
    temporary = path + ".tmp"
    torch.save(obj, temporary)
    os.replace(temporary, path)


def save_weights(model: nn.Module, path: str) -> None:
    """The weights as the official scripts save them: ``nn.DataParallel``'s state dict (``module.``)."""
    _save({"module." + k: v for k, v in _plain_state(model).items()}, path)


def _config(args) -> dict:
    return {"model": args.model, "num_steps": args.num_steps, "batch_size": args.batch_size,
            "precision": args.precision}


def save_state(path: str, step: int, model, optimizer, scheduler, scaler, args, world_size: int) -> None:
    """Everything ``--resume`` needs to continue at ``step``."""
    _save({"format": STATE_FORMAT, "step": step, "world_size": world_size, "config": _config(args),
           "model": _plain_state(model), "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
           "scaler": scaler.state_dict()}, path)


def load_state(path: str, model, optimizer, scheduler, scaler, args, world_size: int) -> Tuple[int, bool]:
    """Restores a :func:`save_state` file into the pieces.

    Returns:
        ``(step, same_batches)``: the state's step, and whether it ran with this run's number of
        processes and batch size (then the data order continues exactly where it stopped).
    """
    if not os.path.isfile(path):
        raise TrainError(f"--resume: no training state at {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, EOFError, pickle.UnpicklingError) as error:
        raise TrainError(f"--resume: cannot read {path}: {error}") from None
    if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
        raise TrainError(f"--resume: {path} is not a training state saved by igev train (for weights only, use "
                         f"--restore-ckpt)")
    saved, ours = state["config"], _config(args)
    for key in ("model", "num_steps", "precision"):
        if saved[key] != ours[key]:
            raise TrainError(f"--resume: {path} was trained with {key}={saved[key]!r}, this run has "
                             f"{ours[key]!r}; use the same settings to continue")
    same_batches = state["world_size"] == world_size and saved["batch_size"] == ours["batch_size"]
    try:
        model.load_state_dict(state["model"])
    except RuntimeError as error:
        raise TrainError(f"--resume: {path} holds another architecture: {error}") from None
    optimizer.load_state_dict(state["optimizer"])
    scheduler.load_state_dict(state["scheduler"])
    scaler.load_state_dict(state["scaler"])
    return int(state["step"]), same_batches


# ------------------------------------------------------------------------------------------- train

def train(args, stream=None) -> dict:
    """Trains as ``args`` says, in this process (one rank of a ``torchrun`` launch, or alone).

    Args:
        args: The namespace of a parser given :func:`add_train_arguments`.
        stream: Where rank 0 prints its progress (default ``sys.stdout``).

    Returns:
        dict: ``step`` (the last step done), ``history`` (one record per progress line: ``step``,
        ``loss``, ``epe``, ``1px``, ``3px``, ``5px``, ``lr``, ``it_s``), ``weights`` (the final
        weights file, or ``None`` when stopped early) and ``state`` (the training state file).

    Raises:
        TrainError: A setting or checkpoint cannot be used.
    """
    ddp = Distributed.from_env()
    official = OFFICIAL[args.model]
    args.image_size = tuple(args.image_size or official["image_size"])
    args.name = args.name or official["name"]
    device = _device(args.device, ddp)
    if args.precision == "auto":
        args.precision = "float16" if device.type == "cuda" else "float32"
    _check_args(args)
    stop = args.stop_at or args.num_steps

    own_group = ddp.enabled and not dist.is_initialized()
    if own_group:
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    try:
        torch.manual_seed(args.seed)
        model = build_model(args).to(device)
        if args.restore_ckpt:
            from .checkpoint import load_checkpoint
            try:
                load_checkpoint(model, args.restore_ckpt)
            except (OSError, ValueError) as error:
                raise TrainError(f"--restore-ckpt: {error}") from None
        optimizer, scheduler = build_optimizer(model, args.lr, args.wdecay, args.num_steps)
        scaler = torch.amp.GradScaler(device.type, enabled=args.precision == "float16")
        state_path = os.path.join(args.logdir, f"{args.name}_state.pth")
        step, same_batches = 0, True
        if args.resume is not None:
            step, same_batches = load_state(args.resume or state_path, model, optimizer, scheduler, scaler, args,
                                            ddp.world_size)
            if step >= stop:
                raise TrainError(f"--resume: the state is at step {step}, nothing left to do up to step {stop}")
            if not same_batches and ddp.is_main:
                print("igev train: warning: the state ran with another number of processes or batch size; the data "
                      "order restarts at the beginning of its epoch", file=sys.stderr)

        try:
            dataset = build_dataset(args)
        except (OSError, ValueError) as error:
            raise TrainError(str(error)) from None
        sampler = _ResumableSampler(DistributedSampler(dataset, num_replicas=ddp.world_size, rank=ddp.rank,
                                                       shuffle=True, seed=args.seed, drop_last=True))
        loader = DataLoader(dataset, batch_size=args.batch_size, sampler=sampler, num_workers=args.workers,
                            pin_memory=device.type == "cuda", drop_last=True)
        steps_per_epoch = len(sampler.sampler) // args.batch_size
        if steps_per_epoch == 0:
            raise TrainError(f"the dataset has {len(dataset)} samples, fewer than {ddp.world_size} process(es) x "
                             f"batch {args.batch_size}")

        core = model
        if ddp.enabled:  # static graph: RT-IGEV has parameters no output uses, the same ones every step
            model = nn.parallel.DistributedDataParallel(
                core, device_ids=[device.index] if device.type == "cuda" else None, static_graph=True)
        model.train()
        core.freeze_bn()  # the official keeps BatchNorm frozen

        progress = Progress(args.num_steps, stop, step, args.log_every, ddp, stream)
        if ddp.is_main:
            os.makedirs(args.logdir, exist_ok=True)
        parameters = sum(p.numel() for p in core.parameters())
        progress.message(f"igev train: {args.model} ({parameters:,} parameters, backend {args.backend}) on "
                         f"{ddp.world_size} x {device.type}, {args.precision}; {len(dataset)} samples "
                         f"({args.dataset}), batch {ddp.world_size} x {args.batch_size}, "
                         f"{args.image_size[0]}x{args.image_size[1]}, {args.train_iters} GRU iteration(s); steps "
                         f"{step + 1}..{stop} of {args.num_steps}")

        epoch, done = divmod(step, steps_per_epoch)
        sampler.set_epoch(epoch, skip=done * args.batch_size if same_batches else 0)
        weights_path = None
        while step < stop:
            for image1, image2, disp_gt, valid in loader:
                image1, image2, disp_gt, valid = (t.to(device, non_blocking=True)
                                                  for t in (image1, image2, disp_gt, valid))
                optimizer.zero_grad(set_to_none=True)
                with training_convolutions(device.type, args.precision):
                    init_disps, iter_preds = model(image1, image2, iters=args.train_iters)
                    loss, metrics = sequence_loss(init_disps, iter_preds, disp_gt, valid, official["init_weights"],
                                                  *official["gt_limits"][args.gt_limits])
                    scaler.scale(loss).backward()
                scaler.unscale_(optimizer)
                nn.utils.clip_grad_norm_(model.parameters(), args.grad_clip)
                scaler.step(optimizer)
                scheduler.step()
                scaler.update()
                step += 1
                progress.update(step, loss, metrics, scheduler.get_last_lr()[0])

                if ddp.is_main and (step % args.save_every == 0 or step == stop):
                    saved = []
                    if step % args.save_every == 0:
                        saved.append(os.path.join(args.logdir, f"{step}_{args.name}.pth"))
                    if step == args.num_steps:
                        weights_path = os.path.join(args.logdir, f"{args.name}.pth")
                        saved.append(weights_path)
                    for path in saved:
                        save_weights(core, path)
                    save_state(state_path, step, core, optimizer, scheduler, scaler, args, ddp.world_size)
                    progress.message(f"igev train: step {step}: saved {', '.join(saved + [state_path])}")
                if step == stop:
                    break
            epoch += 1
            sampler.set_epoch(epoch)
        if ddp.enabled:
            dist.barrier()  # rank 0's files are written before any process returns
        return {"step": step, "history": progress.history, "weights": weights_path, "state": state_path}
    finally:
        if own_group:
            dist.destroy_process_group()


def training_convolutions(device_type: str, precision: str):
    """The context a training step (forward and backward) runs in: oneDNN off for bfloat16 on the CPU.

    torch 2.13's oneDNN transposed-convolution backward in bfloat16 corrupts the heap on AVX-512
    CPUs (glibc aborts with "double free or corruption" in ``mkldnn_convolution_transpose_backward``,
    with or without the igev_ext library loaded); torch's own CPU convolutions run those steps instead.
    ``igev train`` and the benchmarked training steps (:class:`igevpp.bench.ModelCase`) run in it.
    """
    if device_type == "cpu" and precision == "bfloat16":
        # only the enabled flag: the others' setters warn (TF32) or would change the step's numerics
        return torch.backends.mkldnn.flags(enabled=False, deterministic=None, allow_tf32=None, fp32_precision=None)
    return contextlib.nullcontext()


def run_train(args) -> int:
    """``igev train``: trains and returns the exit status (2 for an unusable setting, with the reason
    on stderr)."""
    try:
        train(args)
    except TrainError as error:
        print(f"igev train: error: {error}", file=sys.stderr)
        return 2
    return 0


def main(argv=None) -> int:
    """``python -m igevpp.train`` (and ``torchrun ... -m igevpp.train``)."""
    parser = argparse.ArgumentParser(prog="python -m igevpp.train",
                                     description="Train IGEV++ / RT-IGEV with the official recipe.")
    return run_train(add_train_arguments(parser).parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
