"""Checkpoint files of ``igev train``: the weights as the official scripts save them, and the training
state ``--resume`` continues from."""

import os
import pickle
from typing import Dict, Tuple

import torch
from torch import nn

from .recipe import TrainError

STATE_FORMAT = "igevpp-train-state"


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
