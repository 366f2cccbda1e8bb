"""Convolution blocks shared by IGEV++, RT-IGEV and IGEV-Stereo (their ``submodule.py``), and a few small
functions.

The official code has two flavours of its conv-norm-activation block: IGEV++'s ``BasicConv`` and
RT-IGEV's and IGEV-Stereo's ``BasicConv_IN`` normalise with ``InstanceNorm`` (no parameters, attribute
``IN``), RT-IGEV's and IGEV-Stereo's ``BasicConv`` with ``BatchNorm`` (attribute ``bn``, kept in the
state dict even where the block does not apply it). :class:`BasicConv` is both, chosen by ``norm``.

Among the small functions: the predicates of the native networks' memory-lean sequences
(:func:`lean_inference`, :func:`lean_training`), which several modules consult.
"""

import torch
import torch.nn.functional as F
from torch import nn

LEAKY_SLOPE = 0.01  # nn.LeakyReLU's default, which the official blocks use


class BasicConv(nn.Module):
    """Conv (or transposed conv), 2-D or 3-D, without bias; then the norm if ``use_norm``; then LeakyReLU.

    Args:
        in_channels, out_channels (int): Channels.
        deconv (bool): Transposed convolution.
        is_3d (bool): 3-D (cost volumes) instead of 2-D.
        norm (str): ``"instance"`` (module ``IN``, no parameters) or ``"batch"`` (module ``bn``).
        use_norm (bool): Apply the norm (the module exists either way, as in the official code).
        relu (bool): Apply LeakyReLU(0.01).
        **conv_args: ``kernel_size``, ``stride``, ``padding``, ``dilation`` of the convolution.
    """

    def __init__(self, in_channels: int, out_channels: int, deconv: bool = False, is_3d: bool = False,
                 norm: str = "instance", use_norm: bool = True, relu: bool = True, **conv_args):
        super().__init__()
        if is_3d:
            conv = nn.ConvTranspose3d if deconv else nn.Conv3d
            norm_cls = {"instance": nn.InstanceNorm3d, "batch": nn.BatchNorm3d}[norm]
        else:
            conv = nn.ConvTranspose2d if deconv else nn.Conv2d
            norm_cls = {"instance": nn.InstanceNorm2d, "batch": nn.BatchNorm2d}[norm]
        self.conv = conv(in_channels, out_channels, bias=False, **conv_args)
        self.norm_name = "IN" if norm == "instance" else "bn"
        setattr(self, self.norm_name, norm_cls(out_channels))
        self.use_norm, self.relu = use_norm, relu

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.conv(x)
        if self.use_norm:
            x = getattr(self, self.norm_name)(x)
        if self.relu:
            x = F.leaky_relu(x, LEAKY_SLOPE)
        return x


class Conv2x(nn.Module):
    """Up- (``deconv``) or down-sampling block by 2 that merges a skip tensor ``rem``.

    ``conv1`` resamples ``x`` (kernel 4 transposed, or 3, stride 2, padding 1; normalised and
    activated), nearest-resizes it to ``rem``'s size when they differ, concatenates ``rem`` (or adds
    it when ``concat`` is off) and ``conv2`` (3x3) mixes the result, to ``2*out_channels`` channels
    when ``keep_concat``.

    Args:
        norm (str): ``"instance"`` or ``"batch"`` for both convs.
        use_norm, relu (bool): For ``conv2`` (``conv1`` always normalises and activates).
        keep_dispc (bool): 3-D transposed conv that keeps the disparity axis (kernel (1, 4, 4)).
    """

    def __init__(self, in_channels: int, out_channels: int, deconv: bool = False, is_3d: bool = False,
                 concat: bool = True, keep_concat: bool = True, norm: str = "instance", use_norm: bool = True,
                 relu: bool = True, keep_dispc: bool = False):
        super().__init__()
        self.concat = concat
        if deconv and is_3d and keep_dispc:
            geometry = dict(kernel_size=(1, 4, 4), stride=(1, 2, 2), padding=(0, 1, 1))
        else:
            kernel = ((4, 4, 4) if is_3d else 4) if deconv else 3
            geometry = dict(kernel_size=kernel, stride=2, padding=1)
        self.conv1 = BasicConv(in_channels, out_channels, deconv, is_3d, norm=norm, **geometry)
        mixed_in = out_channels * 2 if concat else out_channels
        mixed_out = out_channels * (2 if concat and keep_concat else 1)
        self.conv2 = BasicConv(mixed_in, mixed_out, False, is_3d, norm=norm, use_norm=use_norm, relu=relu,
                               kernel_size=3, stride=1, padding=1)

    def forward(self, x: torch.Tensor, rem: torch.Tensor) -> torch.Tensor:
        x = self.conv1(x)
        if x.shape != rem.shape:
            x = F.interpolate(x, size=rem.shape[-2:], mode="nearest")
        x = torch.cat((x, rem), 1) if self.concat else x + rem
        return self.conv2(x)


class FeatureAtt(nn.Module):
    """Guides a cost volume ``[B, C, D, H, W]`` by image features: ``sigmoid(att(feat))[:, :, None] * cv``."""

    def __init__(self, cv_channels: int, feat_channels: int, norm: str = "instance"):
        super().__init__()
        self.feat_att = nn.Sequential(
            BasicConv(feat_channels, feat_channels // 2, norm=norm, kernel_size=1, stride=1, padding=0),
            nn.Conv2d(feat_channels // 2, cv_channels, 1))

    def forward(self, cv: torch.Tensor, feat: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.feat_att(feat).unsqueeze(2)) * cv


def disparity_regression(prob: torch.Tensor, max_disp: int, interval: int) -> torch.Tensor:
    """Soft-argmin (docs/ops.md §3): ``sum_j prob[:, j] * j * interval`` over ``max_disp // interval`` bins."""
    if prob.dim() != 4:
        raise ValueError(f"disparity_regression: prob must be [B, D, H, W], got shape {tuple(prob.shape)}")
    values = torch.arange(0, max_disp, interval, dtype=prob.dtype, device=prob.device)
    return torch.sum(prob * values.view(1, -1, 1, 1), 1, keepdim=True)


def conv_block(in_channels: int, out_channels: int, stride: int = 1) -> nn.Sequential:
    """The stems' block: ``BasicConv`` 3x3 (instance norm, LeakyReLU), then 3x3 conv without bias,
    ``InstanceNorm2d`` and ReLU (IGEV++'s and RT-IGEV's ``stem_2``, ``stem_4``, ``spx_4``)."""
    return nn.Sequential(BasicConv(in_channels, out_channels, kernel_size=3, stride=stride, padding=1),
                         nn.Conv2d(out_channels, out_channels, 3, 1, 1, bias=False),
                         nn.InstanceNorm2d(out_channels), nn.ReLU())


def upcast(x: torch.Tensor) -> torch.Tensor:
    """fp16/bf16 to fp32, other dtypes as they are: what CUDA autocast does to the inputs of the ops
    it runs in fp32 (softmax), done explicitly so CPU autocast gives the same dtypes."""
    return x.float() if x.dtype in (torch.float16, torch.bfloat16) else x


def lean_inference(lean: bool) -> bool:
    """Whether the lean inference sequences run: asked for, without autograd, outside torch.compile."""
    return lean and not torch.is_grad_enabled() and not torch.compiler.is_compiling()


def lean_training(lean: bool) -> bool:
    """Whether the lean training sequences run: asked for, with autograd, outside torch.compile (whose
    partitioner chooses what to save and what to recompute itself)."""
    return lean and torch.is_grad_enabled() and not torch.compiler.is_compiling()
