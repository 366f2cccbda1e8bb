"""Starting a network's MobileNetV2 backbone from timm's ImageNet weights, as the official training does.

The official ``Feature`` (``core/extractor.py``, ``core_rt/extractor.py``) builds its backbone with
``timm.create_model('mobilenetv2_100', pretrained=True, features_only=True)``. Ours is the same network
without timm (:mod:`igevpp.models.backbone`) and starts from random weights, so training needs the
ImageNet weights loaded into it: :func:`load_pretrained_backbone` takes a timm ``mobilenetv2_100``
state dict (the full classifier's or the ``features_only`` one's), a file holding one, or the timm
model, and maps its names onto ``model.feature`` (timm's ``blocks.3.*`` and ``blocks.4.*`` are our
``block3``, and so on). :func:`pretrained_backbone_source` turns ``igev train
--pretrained-backbone timm|PATH`` into such a source; :data:`RANDOM_BACKBONE_WARNING` is the text for a
run that starts from neither.
"""

import dataclasses
import os
import re
from collections import OrderedDict
from typing import List, Mapping, Set, Tuple, Union

import torch
from torch import nn

from .checkpoint import CheckpointMismatchError, LoadReport, _load_file, _reason, _state_dict_of, _strip_prefix
from .models.backbone import MOBILENETV2_STAGES, DepthwiseSeparableConv, InvertedResidual

TIMM_MODEL = "mobilenetv2_100"
# timm's classifier head, which the features_only backbone (and so ours) does not have.
TIMM_HEAD = ("conv_head.", "bn2.", "classifier.")

RANDOM_BACKBONE_WARNING = (
    "WARNING: the MobileNetV2 backbone starts from RANDOM weights and untrained BatchNorm statistics. The official "
    "IGEV++, RT-IGEV and IGEV-Stereo training starts it from timm's ImageNet weights, and freeze_bn keeps its "
    "statistics where they start (here mean 0, variance 1) for the whole run. Pass --pretrained-backbone timm (needs "
    "timm: pip install igev_ext[timm]) or --pretrained-backbone PATH (a timm mobilenetv2_100 state dict, .pth or "
    ".safetensors), or --restore-ckpt with a trained network.")

Source = Union[Mapping[str, torch.Tensor], str, os.PathLike, nn.Module]


@dataclasses.dataclass
class BackboneLoadReport:
    """What :func:`load_pretrained_backbone` did.

    Attributes:
        loaded: how many tensors were copied (weights and BatchNorm buffers, ``num_batches_tracked`` too).
        ignored: the source's entries the backbone has no place for: timm's classifier head and the stages
            after the last one the network builds (``blocks.6`` for IGEV++ and RT-IGEV).
        source: what was read (a path, or a description of the object).
    """

    loaded: int
    ignored: List[str]
    source: str


def _stage_of_block() -> List[Tuple[int, int]]:
    """timm's ``(stage, index in stage)`` of each MobileNetV2 block, in network order."""
    return [(stage, index) for stage, (_, repeats, _, _, _) in enumerate(MOBILENETV2_STAGES)
            for index in range(repeats)]


def timm_names(feature: nn.Module) -> "OrderedDict[str, str]":
    """The timm ``mobilenetv2_100`` name of every backbone tensor of ``feature``, keyed by its name in
    ``feature.state_dict()``.

    ``feature`` holds timm's stem as ``conv_stem`` and ``bn1`` and the MobileNetV2 blocks in network
    order, however they are grouped (the official ``Feature``'s ``block0..4`` hold timm's stages ``[0]``,
    ``[1]``, ``[2]``, ``[3, 4]``, ``[5]``): the n-th block found is timm's n-th block.

    Raises:
        TypeError: ``feature`` has no ``conv_stem`` and ``bn1`` or no MobileNetV2 blocks.
    """
    modules = dict(feature.named_modules())
    stems = [name[:-len("conv_stem")] for name in modules if name.rsplit(".", 1)[-1] == "conv_stem"
             and name[:-len("conv_stem")] + "bn1" in modules]
    blocks = [name for name, m in modules.items() if isinstance(m, (DepthwiseSeparableConv, InvertedResidual))]
    if len(stems) != 1 or not blocks:
        raise TypeError(f"the feature module ({type(feature).__name__}) must hold one MobileNetV2 stem (conv_stem, "
                        f"bn1) and its blocks (igevpp.models.backbone), found {len(stems)} stems and {len(blocks)} "
                        f"blocks")
    layout = _stage_of_block()
    if len(blocks) > len(layout):
        raise TypeError(f"the feature module ({type(feature).__name__}) holds {len(blocks)} MobileNetV2 blocks, "
                        f"mobilenetv2_100 has {len(layout)}")
    pairs = [(stems[0] + "conv_stem", "conv_stem"), (stems[0] + "bn1", "bn1")]
    pairs += [(name, f"blocks.{stage}.{index}") for name, (stage, index) in zip(blocks, layout)]
    names = OrderedDict()
    for ours, theirs in pairs:
        for key in modules[ours].state_dict():
            names[f"{ours}.{key}" if ours else key] = f"{theirs}.{key}"
    return names


def _ignorable(key: str, held: Set[Tuple[int, int]]) -> bool:
    """Whether ``key`` is a timm ``mobilenetv2_100`` entry outside the blocks the network builds (``held``)."""
    if key.startswith(TIMM_HEAD):
        return True
    block = _block_of(key)
    return block is not None and block not in held and block in _stage_of_block()


def _block_of(key: str):
    """``(stage, index)`` of a timm ``blocks.S.I.*`` key, else None."""
    match = re.match(r"blocks\.(\d+)\.(\d+)\.", key)
    return (int(match[1]), int(match[2])) if match else None


def _read(source: Source) -> Tuple[Mapping[str, torch.Tensor], str]:
    caller = "load_pretrained_backbone"
    if isinstance(source, nn.Module):
        return source.state_dict(), f"the {type(source).__name__} module"
    if isinstance(source, (str, os.PathLike)):
        path = os.fspath(source)
        if path.endswith(".safetensors"):
            try:
                from safetensors import SafetensorError
                from safetensors.torch import load_file
            except ImportError:
                raise ImportError(f"{caller}: reading {path} needs the safetensors package: pip install "
                                  f"igev_ext[safetensors] (or save the state dict with torch.save as .pth)") from None
            try:
                return load_file(path), path
            except SafetensorError as error:  # a bad file's content, reported as _load_file reports a .pth's
                raise ValueError(f"{path} is not a safetensors file: {_reason(error)}") from None
        return _state_dict_of(_load_file(path, "cpu"), path, caller, from_file=True), path
    if isinstance(source, Mapping):
        return _state_dict_of(source, "the given state dict", caller), "the given state dict"
    raise TypeError(f"{caller}: source must be a timm {TIMM_MODEL} state dict, the path of a file holding one "
                    f"(.pth, .safetensors) or the timm model, got {type(source).__name__}")


def load_pretrained_backbone(model: nn.Module, source: Source) -> BackboneLoadReport:
    """Loads timm ``mobilenetv2_100`` weights into ``model.feature``'s MobileNetV2 backbone.

    Every backbone tensor is copied: the convolution weights, the BatchNorm weights and biases and its
    buffers (``running_mean``, ``running_var``, ``num_batches_tracked``). The rest of the network (the
    feature decoder included) is left as it is. Nothing is copied unless every backbone tensor is in the
    source with its shape and the source holds nothing else than timm's ``mobilenetv2_100`` entries (its
    classifier head and the stages the network does not build are ignored and reported).

    Args:
        model: A network whose ``feature`` holds the MobileNetV2 of :mod:`igevpp.models.backbone` as the
            official ``Feature`` does (:class:`~igevpp.models.IGEVPlusPlus`, :class:`~igevpp.models.RTIGEV`,
            :class:`~igevpp.models.IGEVStereo`);
            ``nn.DataParallel`` / ``DistributedDataParallel`` wrappers are looked through.
        source: A timm ``mobilenetv2_100`` state dict (``timm.create_model('mobilenetv2_100',
            pretrained=True)``'s, or the ``features_only`` model's; a ``module.`` prefix on every key is
            removed), the path of a file holding one (read with ``torch.load(weights_only=True)``, or
            with the ``safetensors`` package for ``.safetensors``), or the timm model itself.

    Returns:
        BackboneLoadReport: How many tensors were loaded and which source entries were ignored.

    Raises:
        CheckpointMismatchError: (a ``ValueError``) Backbone tensors missing from the source, source
            entries that are not timm ``mobilenetv2_100``'s, or shapes that differ; the message lists them.
        ValueError: The file is no ``torch.save`` file or holds no state dict (as :func:`igevpp.load_checkpoint`).
        OSError: The file cannot be opened.
        TypeError: ``model`` has no such ``feature``, or ``source`` is of another type.
        ImportError: A ``.safetensors`` file without the ``safetensors`` package.
    """
    target = model.module if isinstance(model, (nn.DataParallel, nn.parallel.DistributedDataParallel)) else model
    feature = getattr(target, "feature", None)
    if not isinstance(feature, nn.Module):
        raise TypeError(f"load_pretrained_backbone: model must have a .feature module holding the MobileNetV2 "
                        f"backbone (IGEVPlusPlus, RTIGEV, IGEVStereo), got {type(target).__name__} without one")
    try:
        names = timm_names(feature)
    except TypeError as error:
        raise TypeError(f"load_pretrained_backbone: model ({type(target).__name__}): {error}") from None
    state, description = _read(source)
    state, prefix = _strip_prefix(state, names.values())
    own = feature.state_dict()
    wanted = set(names.values())
    held = {_block_of(key) for key in wanted} - {None}
    missing = [theirs for theirs in names.values() if theirs not in state]
    ignored = [key for key in state if key not in wanted and _ignorable(key, held)]
    unexpected = [key for key in state if key not in wanted and not _ignorable(key, held)]
    mismatched = [(theirs, tuple(state[theirs].shape), tuple(own[ours].shape)) for ours, theirs in names.items()
                  if theirs in state and tuple(state[theirs].shape) != tuple(own[ours].shape)]
    report = LoadReport(missing, unexpected, mismatched, prefix)
    if not report.ok:
        message = (f"load_pretrained_backbone({description}): "
                   + report.describe(f"the MobileNetV2 backbone of {type(target).__name__}.feature (timm "
                                     f"{TIMM_MODEL} names)"))
        if any(key.startswith(("feature.", "module.feature.")) for key in unexpected):
            message += "\n  (a whole-network checkpoint: load it with igevpp.load_checkpoint)"
        raise CheckpointMismatchError(message, report)
    with torch.no_grad():
        for ours, theirs in names.items():
            own[ours].copy_(state[theirs])
    return BackboneLoadReport(loaded=len(names), ignored=ignored, source=description)


def pretrained_backbone_source(spec: str) -> Source:
    """What ``igev train --pretrained-backbone SPEC`` loads, for :func:`load_pretrained_backbone`.

    Args:
        spec: ``"timm"``: ``timm.create_model('mobilenetv2_100', pretrained=True)``, timm's ImageNet
            weights (timm is an optional dependency: ``pip install igev_ext[timm]``; timm downloads the
            weights on first use); else the path of a file holding a timm ``mobilenetv2_100`` state dict
            (``.pth`` or ``.safetensors``).

    Returns:
        The timm model, or the path.

    Raises:
        ImportError: ``"timm"`` without timm installed.
        FileNotFoundError: No file at the path.
    """
    if spec == "timm":
        try:
            import timm
        except ImportError as error:
            raise ImportError(f"pretrained backbone 'timm' needs the timm package ({error}): pip install "
                              f"igev_ext[timm], or pass the path of a saved {TIMM_MODEL} state dict") from None
        return timm.create_model(TIMM_MODEL, pretrained=True)
    if not os.path.isfile(spec):
        raise FileNotFoundError(f"pretrained backbone: spec must be 'timm' or the path of a timm {TIMM_MODEL} state "
                                f"dict (.pth or .safetensors), got {spec!r}: no such file")
    return spec
