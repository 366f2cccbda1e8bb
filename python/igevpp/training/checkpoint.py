"""Checkpoint files of ``igev train``: the weights as the official scripts save them, the training state
``--resume`` continues from, and ``--keep-last``'s pruning of the numbered weights."""

import os
import re
from typing import Dict, List, NamedTuple, Optional

import torch
from torch import nn

from ..checkpoint import _load_file
from .recipe import TrainError

STATE_FORMAT = "igevpp-train-state"


def _plain_state(model: nn.Module) -> Dict[str, torch.Tensor]:
    return {k: v.detach().cpu() for k, v in model.state_dict().items()}


def _save(obj, path: str) -> None:
    """``torch.save`` through a temporary file, so an interrupted save leaves the old file intact."""
    temporary = path + ".tmp"
    torch.save(obj, temporary)
    os.replace(temporary, path)


def weights_path(logdir: str, name: str, step: Optional[int] = None) -> str:
    """``LOGDIR/{step}_{name}.pth`` (the official's periodic weights), or ``LOGDIR/{name}.pth`` (the final)."""
    return os.path.join(logdir, f"{name}.pth" if step is None else f"{step}_{name}.pth")


def state_path(logdir: str, name: str) -> str:
    """``LOGDIR/{name}_state.pth``, the training state ``--resume`` reads by default."""
    return os.path.join(logdir, f"{name}_state.pth")


def save_weights(model: nn.Module, path: str) -> None:
    """The weights as the official scripts save them: ``nn.DataParallel``'s state dict (``module.``)."""
    _save({"module." + k: v for k, v in _plain_state(model).items()}, path)


def _config(args) -> dict:
    return {"model": args.model, "num_steps": args.num_steps, "batch_size": args.batch_size,
            "precision": args.precision}


def save_state(path: str, step: int, model, optimizer, scheduler, scaler, args, world_size: int,
               skipped: int = 0) -> None:
    """Everything ``--resume`` needs to continue at ``step`` (``skipped``: the non-finite steps so far)."""
    _save({"format": STATE_FORMAT, "step": step, "world_size": world_size, "config": _config(args),
           "model": _plain_state(model), "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
           "scaler": scaler.state_dict(), "skipped": skipped}, path)


class Resumed(NamedTuple):
    """What :func:`load_state` restored besides the pieces' states."""

    step: int
    same_batches: bool  # the state ran with this run's processes and batch: the data order continues exactly
    skipped: int  # non-finite steps skipped before ``step``


def read_state(path: str, args) -> dict:
    """Reads a :func:`save_state` file and checks it fits this run's settings; :func:`load_state` restores it.
    Separate, so that ``igev train`` refuses an unusable ``--resume`` before it builds anything.

    Raises:
        TrainError: No such file, not a training state, or one of other settings.
    """
    if not os.path.isfile(path):
        raise TrainError(f"--resume: no training state at {path}")
    try:
        state = _load_file(path, "cpu")  # says what a file that is no checkpoint is, an empty one included
    except (OSError, ValueError) as error:
        raise TrainError(f"--resume: {error}") from None
    if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
        raise TrainError(f"--resume: {path} is not a training state saved by igev train (for weights only, use "
                         f"--restore-ckpt)")
    saved, ours = state["config"], _config(args)
    for key in ("model", "num_steps", "precision"):
        if saved[key] != ours[key]:
            raise TrainError(f"--resume: {path} was trained with {key}={saved[key]!r}, this run has "
                             f"{ours[key]!r}; use the same settings to continue")
    return state


def load_state(path: str, state: dict, model, optimizer, scheduler, scaler, args, world_size: int) -> Resumed:
    """Restores ``state``, what :func:`read_state` read from the file ``path``, into the pieces.

    Raises:
        TrainError: The state is of another architecture.
    """
    saved, ours = state["config"], _config(args)
    same_batches = state["world_size"] == world_size and saved["batch_size"] == ours["batch_size"]
    try:
        model.load_state_dict(state["model"])
    except RuntimeError as error:
        raise TrainError(f"--resume: {path} holds another architecture: {error}") from None
    optimizer.load_state_dict(state["optimizer"])
    scheduler.load_state_dict(state["scheduler"])
    scaler.load_state_dict(state["scaler"])
    return Resumed(int(state["step"]), same_batches, int(state.get("skipped", 0)))


def numbered_weights(logdir: str, name: str) -> List[str]:
    """The ``{step}_{name}.pth`` files in ``logdir``, oldest step first."""
    pattern = re.compile(rf"(\d+)_{re.escape(name)}\.pth")
    found = []
    for entry in os.listdir(logdir):
        match = pattern.fullmatch(entry)
        if match:
            found.append((int(match.group(1)), os.path.join(logdir, entry)))
    return [path for _, path in sorted(found)]


def prune_weights(logdir: str, name: str, keep: int) -> List[str]:
    """``--keep-last``: deletes all but the ``keep`` newest ``{step}_{name}.pth``; returns what it deleted."""
    if keep < 1:
        raise ValueError(f"prune_weights: keep must be >= 1, got {keep}")
    doomed = numbered_weights(logdir, name)[:-keep]
    for path in doomed:
        os.remove(path)
    return doomed
