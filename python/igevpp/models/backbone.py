"""MobileNetV2 (width 1.0) with the module and parameter names of timm's ``mobilenetv2_100``.

IGEV++ and RT-IGEV take their feature backbone from ``timm.create_model('mobilenetv2_100',
features_only=True)`` and keep its stem (``conv_stem``, ``bn1``, ``act1``) and its first six
stages. This module rebuilds that network with plain ``torch.nn`` so checkpoints keep their
names (``conv_stem.weight``, ``blocks.1.0.conv_pw.weight``, ``...bn3.running_var``) and no timm
or torchvision is needed. It has no pretrained weights: a model starts from the timm-style
random initialisation (:func:`init_weights`) until a checkpoint or timm's ImageNet weights
(:func:`igevpp.load_pretrained_backbone`) are loaded.

The architecture (timm's ``ds_r1_k3_s1_c16``, ``ir_r2_k3_s2_e6_c24``, ``ir_r3_k3_s2_e6_c32``,
``ir_r4_k3_s2_e6_c64``, ``ir_r3_k3_s1_e6_c96``, ``ir_r3_k3_s2_e6_c160``, ``ir_r1_k3_s1_e6_c320``):
a 3x3 stride-2 stem to 32 channels, then stages of blocks given by repeats, stride of the first
block, expansion ratio and output channels below. Every convolution has symmetric padding
``k // 2`` and no bias, every normalisation is ``BatchNorm2d`` (eps 1e-5), activations are ReLU6.
"""

import math
from typing import List, Sequence, Tuple

import torch
from torch import nn

STEM_CHANNELS = 32

# (kind, repeats, stride of the first block, expansion ratio, output channels) per stage.
MOBILENETV2_STAGES: Tuple[Tuple[str, int, int, int, int], ...] = (
    ("ds", 1, 1, 1, 16),
    ("ir", 2, 2, 6, 24),
    ("ir", 3, 2, 6, 32),
    ("ir", 4, 2, 6, 64),
    ("ir", 3, 1, 6, 96),
    ("ir", 3, 2, 6, 160),
    ("ir", 1, 1, 6, 320),
)


def _conv(in_channels: int, out_channels: int, kernel_size: int, stride: int = 1, groups: int = 1) -> nn.Conv2d:
    return nn.Conv2d(in_channels, out_channels, kernel_size, stride=stride, padding=kernel_size // 2,
                     groups=groups, bias=False)


class DepthwiseSeparableConv(nn.Module):
    """timm's ``DepthwiseSeparableConv``: depthwise 3x3, BN, ReLU6, pointwise 1x1, BN (no activation).

    A residual connection is added when the block keeps the shape (stride 1, same channels).
    """

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1):
        super().__init__()
        self.has_residual = stride == 1 and in_channels == out_channels
        self.conv_dw = _conv(in_channels, in_channels, 3, stride, groups=in_channels)
        self.bn1 = nn.BatchNorm2d(in_channels)
        self.act1 = nn.ReLU6(inplace=True)
        self.conv_pw = _conv(in_channels, out_channels, 1)
        self.bn2 = nn.BatchNorm2d(out_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.bn2(self.conv_pw(self.act1(self.bn1(self.conv_dw(x)))))
        return y + x if self.has_residual else y


class InvertedResidual(nn.Module):
    """timm's ``InvertedResidual``: 1x1 expansion, depthwise 3x3, 1x1 linear projection, each with BN.

    ReLU6 after the first two; a residual connection when the block keeps the shape.
    """

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1, expansion: int = 6):
        super().__init__()
        mid = in_channels * expansion
        self.has_residual = stride == 1 and in_channels == out_channels
        self.conv_pw = _conv(in_channels, mid, 1)
        self.bn1 = nn.BatchNorm2d(mid)
        self.act1 = nn.ReLU6(inplace=True)
        self.conv_dw = _conv(mid, mid, 3, stride, groups=mid)
        self.bn2 = nn.BatchNorm2d(mid)
        self.act2 = nn.ReLU6(inplace=True)
        self.conv_pwl = _conv(mid, out_channels, 1)
        self.bn3 = nn.BatchNorm2d(out_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.act1(self.bn1(self.conv_pw(x)))
        y = self.act2(self.bn2(self.conv_dw(y)))
        y = self.bn3(self.conv_pwl(y))
        return y + x if self.has_residual else y


def make_stages(stages: Sequence[Tuple[str, int, int, int, int]] = MOBILENETV2_STAGES,
                in_channels: int = STEM_CHANNELS) -> List[nn.Sequential]:
    """One ``nn.Sequential`` of blocks per stage (timm's ``blocks[i]``)."""
    out = []
    for kind, repeats, stride, expansion, channels in stages:
        blocks = []
        for index in range(repeats):
            block_stride = stride if index == 0 else 1
            if kind == "ds":
                blocks.append(DepthwiseSeparableConv(in_channels, channels, block_stride))
            else:
                blocks.append(InvertedResidual(in_channels, channels, block_stride, expansion))
            in_channels = channels
        out.append(nn.Sequential(*blocks))
    return out


def init_weights(module: nn.Module) -> None:
    """timm's EfficientNet-family initialisation: conv weights ``N(0, sqrt(2 / fan_out))`` with
    ``fan_out = k*k*out_channels / groups``, zero biases; BatchNorm weight 1 and bias 0."""
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            fan_out = m.kernel_size[0] * m.kernel_size[1] * m.out_channels // m.groups
            nn.init.normal_(m.weight, 0.0, math.sqrt(2.0 / fan_out))
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)


class MobileNetV2(nn.Module):
    """The ``features_only`` MobileNetV2 of timm (``conv_stem``, ``bn1``, ``act1``, ``blocks``).

    ``forward`` returns the output of every stage (strides 2, 4, 8, 16, 16, 32, 32). A state dict of
    ``timm.create_model('mobilenetv2_100', features_only=True)`` loads into it with ``strict=True``.

    Args:
        num_stages (int): How many of the seven stages to build (IGEV++ and RT-IGEV use six).
    """

    def __init__(self, num_stages: int = len(MOBILENETV2_STAGES)):
        super().__init__()
        self.conv_stem = _conv(3, STEM_CHANNELS, 3, stride=2)
        self.bn1 = nn.BatchNorm2d(STEM_CHANNELS)
        self.act1 = nn.ReLU6(inplace=True)
        self.blocks = nn.Sequential(*make_stages(MOBILENETV2_STAGES[:num_stages]))
        init_weights(self)

    def forward(self, x: torch.Tensor) -> List[torch.Tensor]:
        x = self.act1(self.bn1(self.conv_stem(x)))
        outputs = []
        for stage in self.blocks:
            x = stage(x)
            outputs.append(x)
        return outputs
