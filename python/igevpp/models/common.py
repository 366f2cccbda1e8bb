"""What the networks share: argument handling, autocast, input normalisation, the feature prologue, the
multi-level GRU context and the final upsampling (:class:`StereoNetwork`)."""

import argparse
import contextlib
import inspect
from typing import Union

import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.checkpoint import checkpoint

from .extractor import Feature
from .layers import BasicConv, Conv2x, conv_block, disparity_regression, lean_training, upcast
from .volumes import ops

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


def check_multi_level(name: str, hidden_dims, n_gru_layers: int) -> list:
    """The three-level GRU arguments of IGEV++ and IGEV-Stereo; returns ``hidden_dims`` as a list."""
    hidden_dims = list(hidden_dims)
    if len(hidden_dims) != 3:
        raise ValueError(f"{name}: hidden_dims must have three entries (1/16, 1/8, 1/4), got {hidden_dims}")
    if n_gru_layers not in (1, 2, 3):
        raise ValueError(f"{name}: n_gru_layers must be 1, 2 or 3, got {n_gru_layers}")
    return hidden_dims


def multi_level_context(model, image1: torch.Tensor, lean: bool):
    """IGEV++'s and IGEV-Stereo's GRU start (run inside their autocast): the hidden states
    ``tanh(cnet)`` and the context inputs ``context_zqr_convs(relu(cnet))`` split into their z, r, q
    parts, one per GRU level in use, 1/4 first. ``lean``: the context trunk's lean layering (same values)."""
    cnet_list = model.cnet(image1, num_layers=model.n_gru_layers, lean=lean)
    net_list = [torch.tanh(x[0]) for x in cnet_list]
    inp_list = [torch.relu(x[1]) for x in cnet_list]
    inp_list = [list(conv(i).split(conv.out_channels // 3, dim=1))
                for i, conv in zip(inp_list, model.context_zqr_convs)]
    return net_list, inp_list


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
    """The methods the networks share. Subclasses declare their image modules with
    :meth:`add_image_modules` and hold the attributes ``backend``, ``mixed_precision`` and ``precision_dtype``."""

    def add_image_modules(self, spx_channels: int, mask_channels: int, mask_norm: str) -> None:
        """The official image-side modules, in the order all three networks declare them: ``feature``,
        the stems, the initial upsampling weights (``spx_4`` to ``spx_channels``, ``spx_2``, ``spx``), the
        GRU upsampling weights (``spx_2_gru`` from the ``mask_channels`` of ``mask_feat_4``, normalised by
        ``mask_norm``; ``spx_gru``) and the matching descriptors (``conv``, ``desc``)."""
        self.feature = Feature()
        self.stem_2 = conv_block(3, 32, stride=2)
        self.stem_4 = conv_block(32, 48, stride=2)
        self.spx = nn.Sequential(nn.ConvTranspose2d(2 * 32, 9, kernel_size=4, stride=2, padding=1))
        self.spx_2 = Conv2x(spx_channels, 32, True)
        self.spx_4 = conv_block(96, spx_channels)
        self.spx_2_gru = Conv2x(mask_channels, 32, True, norm=mask_norm)
        self.spx_gru = nn.Sequential(nn.ConvTranspose2d(2 * 32, 9, kernel_size=4, stride=2, padding=1))
        self.conv = BasicConv(96, 96, kernel_size=3, padding=1, stride=1)
        self.desc = nn.Conv2d(96, 96, kernel_size=1, padding=0, stride=1)

    @classmethod
    def from_args(cls, args, **overrides):
        """Builds the model from the official scripts' ``argparse.Namespace`` (other fields are ignored)."""
        return cls(**kwargs_from_args(cls, args, **overrides))

    def regress(self, geo_volume: torch.Tensor, disp_range: int, interval: int) -> torch.Tensor:
        """The initial disparity ``[B, 1, H, W]`` (fp32) of a geometry volume: soft-argmin over
        ``disp_range // interval`` bins of the softmax of ``classifier(geo_volume)``."""
        prob = F.softmax(upcast(self.classifier(geo_volume).squeeze(1)), dim=1)  # fp32, as autocast's softmax
        return disparity_regression(prob, disp_range, interval)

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
        return self.convex_upsample(disp, weights)

    def convex_upsample(self, disp: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
        """The official ``context_upsample(disp * 4, weights)``: the 1/4-resolution ``disp [B, 1, h, w]`` at full
        resolution ``[B, 1, 4h, 4w]``, each pixel the ``weights [B, 9, 4h, 4w]`` sum of its 3x3 coarse
        neighbourhood (docs/ops.md §5); the native op saves only its inputs for the backward."""
        return ops(self.backend).context_upsample(disp * 4.0, weights)


def updates_statistics(*modules: nn.Module) -> bool:
    """Whether a forward of ``modules`` updates BatchNorm running statistics (one in train mode)."""
    return any(isinstance(m, nn.modules.batchnorm._BatchNorm) and m.training and m.track_running_stats
               for module in modules for m in module.modules())
