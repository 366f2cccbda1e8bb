"""Feature and context encoders (the official ``extractor.py``).

:class:`Feature`: the MobileNetV2 backbone (timm names) and a U-Net style decoder giving the left or
right image features at 1/4, 1/8, 1/16 and 1/32 (48, 64, 192, 160 channels; the networks append the
48-channel stem to the 1/4 features). :class:`MultiBasicEncoder`: IGEV++'s (and IGEV-Stereo's) residual
context network, hidden state and context at 1/4, 1/8 and 1/16.
"""

from typing import List, Sequence

import torch
from torch import nn

from .backbone import MobileNetV2
from .layers import BasicConv, Conv2x, lean_inference

# MobileNetV2 stages taken by each backbone block (the official ``layers = [1, 2, 3, 5, 6]``).
BACKBONE_SPLITS = (0, 1, 2, 3, 5, 6)
BACKBONE_CHANNELS = (16, 24, 32, 96, 160)


class Feature(nn.Module):
    """Multi-scale image features: ``[x4 (48), x8 (64), x16 (192), x32 (160)]``.

    Submodule names follow the official ``Feature``: the timm stem ``conv_stem``, ``bn1``,
    ``act1``; ``block0..4`` holding MobileNetV2 stages ``[0]``, ``[1]``, ``[2]``, ``[3, 4]``, ``[5]``;
    the decoder ``deconv32_16``, ``deconv16_8``, ``deconv8_4``, ``conv4`` (instance norm).
    """

    def __init__(self):
        super().__init__()
        backbone = MobileNetV2(num_stages=BACKBONE_SPLITS[-1])
        self.conv_stem, self.bn1, self.act1 = backbone.conv_stem, backbone.bn1, backbone.act1
        stages = list(backbone.blocks)
        for index, (start, stop) in enumerate(zip(BACKBONE_SPLITS[:-1], BACKBONE_SPLITS[1:])):
            setattr(self, f"block{index}", nn.Sequential(*stages[start:stop]))
        c2, c4, c8, c16, c32 = BACKBONE_CHANNELS
        self.deconv32_16 = Conv2x(c32, c16, deconv=True, concat=True)
        self.deconv16_8 = Conv2x(c16 * 2, c8, deconv=True, concat=True)
        self.deconv8_4 = Conv2x(c8 * 2, c4, deconv=True, concat=True)
        self.conv4 = BasicConv(c4 * 2, c4 * 2, kernel_size=3, stride=1, padding=1)

    def backbone(self, x: torch.Tensor) -> List[torch.Tensor]:
        """The MobileNetV2 part: ``[x2 (16), x4 (24), x8 (32), x16 (96), x32 (160)]`` at 1/2 .. 1/32.

        The first four are timm's ``features_only`` outputs of ``mobilenetv2_100`` (its fifth comes from
        the seventh stage, which the networks do not build); ``x32`` is the output of timm's ``blocks[5]``.
        """
        x = self.act1(self.bn1(self.conv_stem(x)))
        x2 = self.block0(x)
        x4 = self.block1(x2)
        x8 = self.block2(x4)
        x16 = self.block3(x8)
        return [x2, x4, x8, x16, self.block4(x16)]

    def forward(self, x: torch.Tensor) -> List[torch.Tensor]:
        _, x4, x8, x16, x32 = self.backbone(x)
        x16 = self.deconv32_16(x32, x16)
        x8 = self.deconv16_8(x16, x8)
        x4 = self.conv4(self.deconv8_4(x8, x4))
        return [x4, x8, x16, x32]


def _norm(norm_fn: str, channels: int) -> nn.Module:
    if norm_fn == "group":
        return nn.GroupNorm(num_groups=channels // 8, num_channels=channels)
    if norm_fn == "batch":
        return nn.BatchNorm2d(channels)
    if norm_fn == "instance":
        return nn.InstanceNorm2d(channels)
    if norm_fn == "none":
        return nn.Sequential()
    raise ValueError(f"norm_fn must be 'group', 'batch', 'instance' or 'none', got {norm_fn!r}")


class ResidualBlock(nn.Module):
    """Two 3x3 convs with norm and ReLU, plus the input (through a strided 1x1 conv and norm when the
    shape changes). As in the official block, that norm is both ``norm3`` and ``downsample.1``."""

    def __init__(self, in_planes: int, planes: int, norm_fn: str = "group", stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(in_planes, planes, kernel_size=3, padding=1, stride=stride)
        self.conv2 = nn.Conv2d(planes, planes, kernel_size=3, padding=1)
        self.relu = nn.ReLU(inplace=True)
        self.norm1 = _norm(norm_fn, planes)
        self.norm2 = _norm(norm_fn, planes)
        if stride == 1 and in_planes == planes:
            self.downsample = None
        else:
            self.norm3 = _norm(norm_fn, planes)
            self.downsample = nn.Sequential(nn.Conv2d(in_planes, planes, kernel_size=1, stride=stride), self.norm3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # One step per statement, as the official block: a nested call would keep conv1's output alive
        # through norm1, and y1 through conv2 and norm2 (at full resolution, IGEV++'s peak memory).
        y = self.conv1(x)
        y = self.norm1(y)
        y = self.relu(y)
        y = self.conv2(y)
        y = self.norm2(y)
        y = self.relu(y)
        if self.downsample is not None:
            x = self.downsample(x)
        return self.relu(x + y)


class MultiBasicEncoder(nn.Module):
    """IGEV++'s and IGEV-Stereo's context network: per output, features at 1/4, 1/8 and 1/16 (for
    ``downsample=2``).

    ``forward(x, num_layers)`` returns ``num_layers`` lists (1/4 first), each holding one tensor per
    entry of ``output_dim``; ``output_dim[i]`` gives the channels at 1/16, 1/8, 1/4 (in that order,
    as the official ``hidden_dims``).

    Args:
        output_dim (sequence of three-int sequences): Channels per output.
        norm_fn (str): ``"batch"`` (the networks), ``"group"``, ``"instance"`` or ``"none"``.
        dropout (float): ``Dropout2d`` probability (0: none; never applied in ``forward``, as officially).
        downsample (int): Stride exponent of the 1/4 trunk (``n_downsample``).

    ``forward(x, num_layers, lean=True)`` runs the trunk's residual blocks in one loop, so no caller
    keeps a block's input alive once the next block has it (the official layering keeps one more
    full-resolution activation during ``layer1``: the networks' peak at large images); same values.
    Without autograd and with pointwise norms (eval-mode batch norm, or none), it also runs the
    stem and ``layer1`` in bands of rows once their activation passes ``band_bytes``
    (:meth:`banded_stem`): at Middlebury-F that stage held three 64-channel full-resolution
    activations and a convolution workspace twice their size at once, the network's peak
    (benchmarks/results/2026-12-25-gpu/README.md).
    """

    # lean inference bands the stem and layer1 when their activation ([B, 64, H, W] at the stem's
    # stride) is larger than this; smaller images (kitti's 122 MiB in fp32) run in one piece
    band_bytes = 128 * 2**20

    def __init__(self, output_dim: Sequence[Sequence[int]] = ((128, 128, 128),), norm_fn: str = "batch",
                 dropout: float = 0.0, downsample: int = 3):
        super().__init__()
        self.norm_fn, self.downsample = norm_fn, downsample
        self.norm1 = _norm(norm_fn, 64)
        self.conv1 = nn.Conv2d(3, 64, kernel_size=7, stride=1 + (downsample > 2), padding=3)
        self.relu1 = nn.ReLU(inplace=True)
        self.in_planes = 64
        self.layer1 = self._make_layer(64, stride=1)
        self.layer2 = self._make_layer(96, stride=1 + (downsample > 1))
        self.layer3 = self._make_layer(128, stride=1 + (downsample > 0))
        self.layer4 = self._make_layer(128, stride=2)
        self.layer5 = self._make_layer(128, stride=2)
        self.outputs04 = nn.ModuleList(
            nn.Sequential(ResidualBlock(128, 128, norm_fn, stride=1), nn.Conv2d(128, dims[2], 3, padding=1))
            for dims in output_dim)
        self.outputs08 = nn.ModuleList(
            nn.Sequential(ResidualBlock(128, 128, norm_fn, stride=1), nn.Conv2d(128, dims[1], 3, padding=1))
            for dims in output_dim)
        self.outputs16 = nn.ModuleList(nn.Conv2d(128, dims[0], 3, padding=1) for dims in output_dim)
        self.dropout = nn.Dropout2d(p=dropout) if dropout > 0 else None
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, (nn.BatchNorm2d, nn.InstanceNorm2d, nn.GroupNorm)):
                if m.weight is not None:
                    nn.init.constant_(m.weight, 1)
                if m.bias is not None:
                    nn.init.constant_(m.bias, 0)

    def _make_layer(self, dim: int, stride: int = 1) -> nn.Sequential:
        layers = nn.Sequential(ResidualBlock(self.in_planes, dim, self.norm_fn, stride=stride),
                               ResidualBlock(dim, dim, self.norm_fn, stride=1))
        self.in_planes = dim
        return layers

    def stem(self, x: torch.Tensor) -> torch.Tensor:
        x = self.conv1(x)
        x = self.norm1(x)
        return self.relu1(x)

    def stem_size(self, size: int) -> int:
        """The stem's output rows (or columns) for an image of ``size`` rows (or columns)."""
        return (size + 2 * self.conv1.padding[0] - self.conv1.kernel_size[0]) // self.conv1.stride[0] + 1

    def band_rows(self, x: torch.Tensor) -> int:
        """Rows of the stem's output per band of :meth:`banded_stem` for the image ``x``: 0 when the
        stage runs in one piece (a norm over rows, an empty image, or an activation within ``band_bytes``);
        ``forward`` asks only without autograd (:func:`lean_inference`)."""
        pointwise = all(not isinstance(m, (nn.GroupNorm, nn.InstanceNorm2d))
                        and not (isinstance(m, nn.BatchNorm2d) and m.training)
                        for m in (self.norm1, *self.layer1.modules()))
        row_bytes = x.shape[0] * self.conv1.out_channels * self.stem_size(x.shape[3]) * x.element_size()
        if not pointwise or row_bytes <= 0:  # an empty image has nothing to band
            return 0
        per_band = max(1, self.band_bytes // row_bytes)
        return per_band if per_band < self.stem_size(x.shape[2]) else 0

    def banded_stem(self, x: torch.Tensor, rows: int) -> torch.Tensor:
        """``layer1(stem(x))`` computed ``rows`` output rows at a time, each band from a slice of the
        image with a margin of rows on either side, so only a band's activations and convolution
        workspace are alive besides the output. Each band runs the modules as they are (their zero
        padding at the slice's cut edges); the margin is what those zeros can reach: the stem's
        ``ceil(padding / stride)`` rows plus one row per padding of each ``layer1`` convolution (all of
        stride 1), so the rows kept are the unbanded ones."""
        stride = self.conv1.stride[0]
        margin = -(-self.conv1.padding[0] // stride) + sum(
            m.padding[0] for m in self.layer1.modules() if isinstance(m, nn.Conv2d))
        total = self.stem_size(x.shape[2])
        out = None
        for start in range(0, total, rows):
            stop = min(start + rows, total)
            low, high = max(start - margin, 0), min(stop + margin, total)
            # stem output row r reads image rows stride * r - padding .. stride * r + padding, so the
            # slice from image row stride * low gives rows low .. high - 1 (rows low + j at its row j)
            band = self.layer1(self.stem(x[:, :, stride * low:min(stride * high, x.shape[2])]))
            if out is None:
                out = band.new_empty((band.shape[0], band.shape[1], total, band.shape[3]))
            out[:, :, start:stop] = band[:, :, start - low:stop - low]
            del band
        return out

    def forward(self, x: torch.Tensor, num_layers: int = 3, lean: bool = False):
        if lean:
            rows = self.band_rows(x) if lean_inference(lean) else 0
            blocks = (*self.layer2, *self.layer3)
            if rows:
                x = self.banded_stem(x, rows)
            else:
                x, blocks = self.stem(x), (*self.layer1, *blocks)
            for block in blocks:
                x = block(x)
        else:
            x = self.stem(x)
            x = self.layer1(x)
            x = self.layer2(x)
            x = self.layer3(x)
        outputs = [[f(x) for f in self.outputs04]]
        if num_layers >= 2:
            y = self.layer4(x)
            outputs.append([f(y) for f in self.outputs08])
        if num_layers >= 3:
            z = self.layer5(y)
            outputs.append([f(z) for f in self.outputs16])
        return tuple(outputs)
