"""Loading official (and our own) checkpoints into the networks."""

import dataclasses
import os
import pickle
from collections import OrderedDict
from typing import List, Mapping, Tuple, Union

import torch
from torch import nn

_NESTED_KEYS = ("state_dict", "model", "model_state_dict", "net")
_SHOWN = 10  # names listed per kind of mismatch


class CheckpointMismatchError(ValueError):
    """The checkpoint's names or shapes do not match the model's (the message lists them)."""

    def __init__(self, message: str, report: "LoadReport"):
        super().__init__(message)
        self.report = report


@dataclasses.dataclass
class LoadReport:
    """What :func:`load_checkpoint` found.

    Attributes:
        missing: model keys the checkpoint lacks.
        unexpected: checkpoint keys the model lacks.
        mismatched: ``(key, checkpoint shape, model shape)`` for keys in both with different shapes.
        stripped_prefix: the prefix removed from every checkpoint key (``"module."``), or ``""``.
        loaded: how many tensors were copied into the model.
    """

    missing: List[str]
    unexpected: List[str]
    mismatched: List[Tuple[str, Tuple[int, ...], Tuple[int, ...]]]
    stripped_prefix: str = ""
    loaded: int = 0

    @property
    def ok(self) -> bool:
        return not (self.missing or self.unexpected or self.mismatched)

    def describe(self, model_name: str = "model") -> str:
        lines = []
        for title, items in (("missing from the checkpoint", self.missing),
                             ("unexpected in the checkpoint (not in the model)", self.unexpected),
                             ("shape mismatch (checkpoint vs model)", [f"{k}: {tuple(a)} vs {tuple(b)}"
                                                                     for k, a, b in self.mismatched])):
            if items:
                lines.append(f"  {len(items)} {title}:")
                lines += [f"    {item}" for item in items[:_SHOWN]]
                if len(items) > _SHOWN:
                    lines.append(f"    ... and {len(items) - _SHOWN} more")
        head = f"checkpoint does not match {model_name}"
        if self.stripped_prefix:
            head += f" (after stripping the {self.stripped_prefix!r} prefix)"
        return head + ":\n" + "\n".join(lines)


def _state_dict_of(obj, source: str, caller: str = "load_checkpoint",
                   from_file: bool = False) -> Mapping[str, torch.Tensor]:
    """``obj`` as a state dict (a module's, or a wrapped one unwrapped).

    Raises:
        ValueError: ``from_file`` (``obj`` is what ``source``, a file, holds) and ``obj`` is no state dict: a
            file's content is a bad value, as a file that is no checkpoint at all is, so the tools report it
            as one.
        TypeError: Not ``from_file`` and ``obj`` is no state dict (the caller passed the wrong kind of object).
    """
    if isinstance(obj, nn.Module):
        return obj.state_dict()
    if not isinstance(obj, Mapping):
        raise (ValueError if from_file else TypeError)(
            f"{caller}: {source} holds a {type(obj).__name__}, not a state dict")
    if obj and not any(isinstance(v, torch.Tensor) for v in obj.values()):
        for key in _NESTED_KEYS:
            if isinstance(obj.get(key), Mapping):
                return obj[key]
        raise ValueError(f"{caller}: {source} holds no tensors (top-level keys: {sorted(obj)[:_SHOWN]})")
    return obj


def _strip_prefix(state: Mapping[str, torch.Tensor], model_keys) -> Tuple[Mapping[str, torch.Tensor], str]:
    """Removes ``module.`` (``nn.DataParallel`` / DDP, possibly repeated) when every key has it and the
    model's keys do not."""
    prefix = ""
    while state and all(k.startswith("module.") for k in state) and not all(
            k.startswith("module.") for k in model_keys):
        state = OrderedDict((k[len("module."):], v) for k, v in state.items())
        prefix += "module."
    return state, prefix


def _describe(head: bytes) -> str:
    """What a file that is not a checkpoint looks like, from its first bytes: empty, text (its first line) or
    binary."""
    if not head:
        return "an empty file"
    try:
        text = head.decode("utf-8").strip()
    except UnicodeDecodeError:
        return f"binary data starting {head[:8]!r}"
    return f"a text file (first line {text.splitlines()[0][:60] if text else ''!r})"


def _reason(error: BaseException) -> str:
    """``Type: first line of the message``, or the type alone where the message is empty (``EOFError()``)."""
    lines = str(error).splitlines()
    return f"{type(error).__name__}: {lines[0][:100]}" if lines else type(error).__name__


def _load_file(path: str, map_location):
    """``torch.load(path, weights_only=True)``, failing with one line that says what the file is.

    Raises:
        OSError: The file cannot be opened.
        ValueError: It is no ``torch.save`` file, or holds Python objects besides tensors and plain containers
            (which ``weights_only=True`` refuses, rightly: unpickling them could run code).
    """
    not_a_checkpoint = f"{path} is not a PyTorch checkpoint (a torch.save .pth file): it is"
    with open(path, "rb") as f:
        head = f.read(4096)
    # torch.save writes a zip archive (a legacy file: a pickle, whose protocol 2+ header starts with 0x80)
    if not head.startswith((b"PK\x03\x04", b"\x80")):
        raise ValueError(f"{not_a_checkpoint} {_describe(head)}")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except OSError:
        raise
    except Exception as error:  # noqa: BLE001 - torch.load fails on foreign files with several exception types
        if isinstance(error, pickle.UnpicklingError) and "Weights only load failed" in str(error):
            raise ValueError(f"{path} holds Python objects besides tensors, which torch.load(weights_only=True) "
                             f"refuses (unpickling them could run code): save the model's state_dict() instead") \
                from None
        kind = "a zip archive without torch.save's layout" if head.startswith(b"PK") else "a pickle torch.load cannot read"
        raise ValueError(f"{not_a_checkpoint} {kind} ({_reason(error)})") from None


def load_checkpoint(model: nn.Module, path_or_state_dict: Union[str, os.PathLike, Mapping], strict: bool = True,
                    map_location: Union[str, torch.device] = "cpu") -> LoadReport:
    """Loads a checkpoint into ``model``: an official IGEV++ / RT-IGEV ``.pth`` or any state dict.

    The official scripts save ``nn.DataParallel(model).state_dict()``, whose keys start with
    ``module.``; that prefix is removed when every key has it. A checkpoint that wraps its state dict
    (``{"state_dict": ...}``, ``{"model": ...}``) is unwrapped. A model wrapped in ``DataParallel`` /
    ``DistributedDataParallel`` is loaded through its ``.module``.

    Args:
        model: The network (e.g. :class:`igevpp.models.IGEVPlusPlus`).
        path_or_state_dict: A file saved with ``torch.save`` (read with ``weights_only=True``), a
            state dict, or a module to copy from.
        strict: Raise :class:`CheckpointMismatchError` (a ``ValueError``) listing the missing,
            unexpected and wrongly shaped keys unless the names and shapes match exactly. With
            ``strict=False`` the matching tensors are loaded and the rest reported.
        map_location: Where ``torch.load`` puts the tensors.

    Returns:
        LoadReport: What was loaded and what did not match.

    Raises:
        OSError: The file cannot be opened.
        ValueError: The file is no ``torch.save`` checkpoint or holds no state dict (a tensor, a list), or
            (:class:`CheckpointMismatchError`) the names or shapes do not match.
        TypeError: The object given (not a file) is no state dict.
    """
    target = model.module if isinstance(model, (nn.DataParallel, nn.parallel.DistributedDataParallel)) else model
    from_file = isinstance(path_or_state_dict, (str, os.PathLike))
    if from_file:
        source = os.fspath(path_or_state_dict)
        obj = _load_file(source, map_location)
    else:
        source, obj = "the given object", path_or_state_dict
    own = target.state_dict()
    state, prefix = _strip_prefix(_state_dict_of(obj, source, from_file=from_file), own.keys())

    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    mismatched = [(k, tuple(state[k].shape), tuple(own[k].shape)) for k in own
                  if k in state and tuple(state[k].shape) != tuple(own[k].shape)]
    report = LoadReport(missing, unexpected, mismatched, prefix)
    name = type(target).__name__
    if not report.ok and strict:
        raise CheckpointMismatchError(f"load_checkpoint({source}): " + report.describe(name), report)
    bad = {k for k, _, _ in mismatched}
    loadable = OrderedDict((k, v) for k, v in state.items() if k in own and k not in bad)
    target.load_state_dict(loadable, strict=report.ok)
    report.loaded = len(loadable)
    return report
