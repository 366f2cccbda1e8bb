"""What both networks share: argument handling, autocast, input normalisation, the feature prologue and
the final upsampling (:class:`StereoNetwork`)."""

import argparse
import contextlib
import inspect
from typing import Union

import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.checkpoint import checkpoint

from .layers import lean_training, upcast
from .volumes import context_upsample

PRECISIONS = ("float16", "bfloat16", "float32")


def precision(value: Union[str, torch.dtype]) -> torch.dtype:
    """The autocast dtype of ``precision_dtype``: a name as the official ``getattr(torch, name, float16)``,
    or a dtype."""
    if isinstance(value, torch.dtype):
        dtype = value
    elif isinstance(value, str):
        dtype = getattr(torch, value, torch.float16)
    else:
        raise TypeError(f"precision_dtype must be a str or torch.dtype, got {type(value).__name__}")
    if dtype not in (torch.float16, torch.bfloat16, torch.float32):
        raise ValueError(f"precision_dtype must be one of {PRECISIONS}, got {value!r}")
    return dtype


def autocast(module, device: torch.device):
    """The official ``autocast(enabled=mixed_precision, dtype=precision_dtype)``, for ``device``'s type.

    The official code uses CUDA autocast; here the input's device type is used, so on CUDA it is the
    same, and on CPU ``mixed_precision`` takes effect too. float32 means autocast off (autocasting to
    fp32 changes nothing for fp32 inputs).
    """
    dtype = precision(module.precision_dtype)
    if not module.mixed_precision or dtype == torch.float32:
        return contextlib.nullcontext()
    return torch.autocast(device.type, dtype=dtype)


def normalize(image: torch.Tensor) -> torch.Tensor:
    """``[0, 255]`` images to ``[-1, 1]``, as the official forward."""
    return (2 * (image / 255.0) - 1.0).contiguous()


def check_images(name: str, image1: torch.Tensor, image2: torch.Tensor, multiple: int = 32) -> None:
    for label, image in (("image1", image1), ("image2", image2)):
        if not isinstance(image, torch.Tensor) or image.dim() != 4 or image.shape[1] != 3:
            shape = tuple(image.shape) if isinstance(image, torch.Tensor) else type(image).__name__
            raise ValueError(f"{name}: {label} must be a [B, 3, H, W] tensor, got {shape}")
    if image1.shape != image2.shape:
        raise ValueError(f"{name}: image1 and image2 must have the same shape, got {tuple(image1.shape)} and "
                         f"{tuple(image2.shape)}")
    height, width = image1.shape[-2:]
    if height % multiple or width % multiple:
        raise ValueError(f"{name}: height and width must be multiples of {multiple} (pad the images, e.g. as the "
                         f"official InputPadder(divis_by=32)), got {height}x{width}")


def kwargs_from_args(cls, args, **overrides) -> dict:
    """The constructor arguments of ``cls`` found in an ``argparse.Namespace`` (or a dict)."""
    values = vars(args) if isinstance(args, argparse.Namespace) else dict(args)
    names = [p for p in inspect.signature(cls.__init__).parameters if p != "self"]
    kwargs = {name: values[name] for name in names if name in values}
    kwargs.update(overrides)
    return kwargs


def matching_features(model, image1: torch.Tensor, image2: torch.Tensor):
    """The prologue both official forwards share (run inside their autocast): backbone features of
    both images with the 1/4 stem concatenated to level 0, and the matching descriptors.

    Returns:
        ``(features_left, stem_2x, match_left, match_right)``: the left image's feature list
        (``[0]`` is 1/4 resolution, 96 channels with the stem), its 1/2 stem (for the upsampling
        weights) and the left/right descriptors ``[B, 96, H/4, W/4]``.
    """
    features_left, features_right = model.feature(image1), model.feature(image2)
    # in the official order, which the order of the backward's gradient sums follows
    stem_2x = model.stem_2(image1)
    stem_4x = model.stem_4(stem_2x)
    stem_2y = model.stem_2(image2)
    stem_4y = model.stem_4(stem_2y)
    features_left[0] = torch.cat((features_left[0], stem_4x), 1)
    features_right[0] = torch.cat((features_right[0], stem_4y), 1)
    match_left = model.desc(model.conv(features_left[0]))
    match_right = model.desc(model.conv(features_right[0]))
    return features_left, stem_2x, match_left, match_right


class StereoNetwork(nn.Module):
    """The methods IGEV++ and RT-IGEV share. Subclasses hold the official modules ``spx_2_gru`` and
    ``spx_gru`` and the attributes ``backend``, ``mixed_precision`` and ``precision_dtype``."""

    @classmethod
    def from_args(cls, args, **overrides):
        """Builds the model from the official scripts' ``argparse.Namespace`` (other fields are ignored)."""
        return cls(**kwargs_from_args(cls, args, **overrides))

    def freeze_bn(self) -> None:
        """Puts every ``BatchNorm2d`` in eval mode (the official fine-tuning recipe)."""
        for m in self.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.eval()

    def upsample_disp(self, disp: torch.Tensor, mask_feat_4: torch.Tensor, stem_2x: torch.Tensor) -> torch.Tensor:
        """1/4-resolution disparity to full resolution by the learned convex upsampling.

        Native training recomputes it in the backward instead of keeping its half- and full-resolution
        activations for every iteration (after the GRUs' the largest part of a training step's saved
        memory), where recomputing gives the same values: when none of its BatchNorms updates running
        statistics (which a second forward would update twice).
        """
        if lean_training(self.backend == "native") and not updates_statistics(self.spx_2_gru, self.spx_gru):
            return checkpoint(self._upsample_disp, disp, mask_feat_4, stem_2x, use_reentrant=False,
                              preserve_rng_state=False)
        return self._upsample_disp(disp, mask_feat_4, stem_2x)

    def _upsample_disp(self, disp: torch.Tensor, mask_feat_4: torch.Tensor, stem_2x: torch.Tensor) -> torch.Tensor:
        with autocast(self, disp.device):
            weights = F.softmax(upcast(self.spx_gru(self.spx_2_gru(mask_feat_4, stem_2x))), 1)
        return context_upsample(disp * 4.0, weights, self.backend)


def updates_statistics(*modules: nn.Module) -> bool:
    """Whether a forward of ``modules`` updates BatchNorm running statistics (one in train mode)."""
    return any(isinstance(m, nn.modules.batchnorm._BatchNorm) and m.training and m.track_running_stats
               for module in modules for m in module.modules())
