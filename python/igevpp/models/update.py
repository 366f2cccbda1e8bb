"""The recurrent update blocks (the official ``update.py`` of IGEV++, RT-IGEV and IGEV-Stereo).

Each GRU iteration encodes the looked-up geometry features and the current disparity, updates the
hidden state(s) with convolutional GRUs and predicts a disparity increment and the features of the
convex-upsampling mask.

IGEV++ (:class:`MultiUpdateBlock`, officially ``BasicMultiUpdateBlock``): three GRUs at 1/16, 1/8
and 1/4 exchanging state by pooling and interpolation (:class:`MultiLevelUpdate`); the three
geometry features (small, medium, large range) are each encoded to 96 channels and blended by the
per-pixel ``selective_weights``. IGEV-Stereo (:class:`StereoUpdateBlock`, also ``BasicMultiUpdateBlock``
officially): the same GRUs fed by one motion encoder of the combined geometry. RT-IGEV
(:class:`UpdateBlock`, officially ``BasicUpdateBlock``): one GRU at 1/4.
"""

from typing import Callable, List, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from .gru_training import gru_step
from .layers import lean_inference, lean_training


class DispHead(nn.Module):
    """Two 3x3 convs with a ReLU between: hidden state -> disparity increment."""

    def __init__(self, input_dim: int = 128, hidden_dim: int = 256, output_dim: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(input_dim, hidden_dim, 3, padding=1)
        self.conv2 = nn.Conv2d(hidden_dim, output_dim, 3, padding=1)
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv2(self.relu(self.conv1(x)))


class ConvGRU(nn.Module):
    """Convolutional GRU with context biases: ``forward(h, (cz, cr, cq), *inputs)``.

    ``z = sigmoid(convz([h, x]) + cz)``, ``r = sigmoid(convr([h, x]) + cr)``,
    ``q = tanh(convq([r*h, x]) + cq)``, ``h' = (1 - z) * h + z * q`` with ``x`` the inputs concatenated.
    """

    def __init__(self, hidden_dim: int, input_dim: int, kernel_size: int = 3):
        super().__init__()
        self.convz = nn.Conv2d(hidden_dim + input_dim, hidden_dim, kernel_size, padding=kernel_size // 2)
        self.convr = nn.Conv2d(hidden_dim + input_dim, hidden_dim, kernel_size, padding=kernel_size // 2)
        self.convq = nn.Conv2d(hidden_dim + input_dim, hidden_dim, kernel_size, padding=kernel_size // 2)

    def forward(self, h: torch.Tensor, context: Sequence[torch.Tensor], *inputs: torch.Tensor,
                lean: bool = False) -> torch.Tensor:
        """``lean``: the same values with less memory, in eager mode: without autograd less alive at
        once (:meth:`lean_step`), with autograd less saved for the backward
        (:func:`~igevpp.models.gru_training.gru_step`). Under torch.compile (inductor plans the buffers
        and what to recompute itself, and it reorders the write into a slice of ``[h, x]`` against the
        convolutions that read it) the official sequence runs."""
        if lean_inference(lean):
            return self.lean_step(h, context, list(inputs))
        if lean_training(lean):
            return gru_step(self, h, context, inputs)
        cz, cr, cq = context
        x = torch.cat(inputs, dim=1)
        hx = torch.cat([h, x], dim=1)
        z = torch.sigmoid(self.convz(hx) + cz)
        r = torch.sigmoid(self.convr(hx) + cr)
        q = torch.tanh(self.convq(torch.cat([r * h, x], dim=1)) + cq)
        return (1 - z) * h + z * q

    def lean_step(self, h: torch.Tensor, context: Sequence[torch.Tensor], inputs: List[torch.Tensor]) -> torch.Tensor:
        """The official step's values, eager inference only: each step in place on a temporary of its own,
        ``[h, x]`` overwritten by ``[r*h, x]``, and ``inputs`` emptied once ``[h, x]`` holds them (a caller
        that hands over its only references frees them before the convolutions)."""
        cz, cr, cq = context
        hx = torch.cat([h, *inputs], dim=1)
        inputs.clear()
        z = self.convz(hx).add_(cz).sigmoid_()
        r = self.convr(hx).add_(cr).sigmoid_()
        torch.mul(r, h, out=hx[:, :h.shape[1]])  # hx becomes [r*h, x]
        del r
        q = self.convq(hx).add_(cq).tanh_()
        del hx
        out = torch.rsub(z, 1).mul_(h)
        return out.add_(z.mul_(q))


class GeoEncoder(nn.Module):
    """1x1 conv to 128, ReLU, 3x3 conv to 96: one range's looked-up geometry features."""

    def __init__(self, geo_planes: int):
        super().__init__()
        self.convg1 = nn.Conv2d(geo_planes, 128, 1, padding=0)
        self.convg2 = nn.Conv2d(128, 96, 3, padding=1)
        self.relu = nn.ReLU(inplace=True)

    def forward(self, geo: torch.Tensor) -> torch.Tensor:
        return self.convg2(self.relu(self.convg1(geo)))


class MotionEncoder(nn.Module):
    """Geometry features and disparity -> ``out_dim`` channels, the last one the disparity itself.

    IGEV++'s ``BasicDispEncoder`` (``geo_planes = 96 + 2*(2r+1)``, widths 128/96 and 32, 128 out),
    RT-IGEV's ``BasicMotionEncoder`` (``geo_planes = levels*(2r+1)*8``, widths 64/64 and 64, 96 out) and
    IGEV-Stereo's (``geo_planes = levels*(2r+1)*(8+1)``, widths 64/64 and 64, 128 out).
    """

    def __init__(self, geo_planes: int, corr_dims: Sequence[int], disp_dim: int, out_dim: int):
        super().__init__()
        self.convc1 = nn.Conv2d(geo_planes, corr_dims[0], 1, padding=0)
        self.convc2 = nn.Conv2d(corr_dims[0], corr_dims[1], 3, padding=1)
        self.convd1 = nn.Conv2d(1, disp_dim, 7, padding=3)
        self.convd2 = nn.Conv2d(disp_dim, disp_dim, 3, padding=1)
        self.conv = nn.Conv2d(corr_dims[1] + disp_dim, out_dim - 1, 3, padding=1)

    def forward(self, disp: torch.Tensor, geo: torch.Tensor) -> torch.Tensor:
        cor = F.relu(self.convc2(F.relu(self.convc1(geo))))
        disp_ = F.relu(self.convd2(F.relu(self.convd1(disp))))
        out = F.relu(self.conv(torch.cat([cor, disp_], dim=1)))
        return torch.cat([out, disp], dim=1)


def pool2x(x: torch.Tensor) -> torch.Tensor:
    return F.avg_pool2d(x, 3, stride=2, padding=1)


def interp(x: torch.Tensor, dest: torch.Tensor) -> torch.Tensor:
    """Bilinear (``align_corners=True``) resize of ``x`` to ``dest``'s size, in fp32 outside autocast,
    returned in ``x``'s dtype."""
    with torch.autocast(x.device.type, enabled=False):
        out = F.interpolate(x.float(), dest.shape[2:], mode="bilinear", align_corners=True)
    return out.to(x.dtype)


class MultiLevelUpdate(nn.Module):
    """The three ConvGRUs at 1/16, 1/8 and 1/4 of IGEV++ and IGEV-Stereo (both officially
    ``BasicMultiUpdateBlock``), exchanging state by pooling and interpolation, and their heads.

    Subclasses register their encoders first, then call :meth:`add_grus` (the official state-dict
    order), and run an iteration with :meth:`update`.
    """

    def add_grus(self, hidden_dims: Sequence[int], n_gru_layers: int, mask_channels: int,
                 encoder_output_dim: int = 128) -> None:
        """``gru04``, ``gru08``, ``gru16`` (all three built, as officially), ``disp_head`` and
        ``mask_feat_4`` (``mask_channels`` out)."""
        self.n_gru_layers = n_gru_layers
        self.gru04 = ConvGRU(hidden_dims[2], encoder_output_dim + hidden_dims[1] * (n_gru_layers > 1))
        self.gru08 = ConvGRU(hidden_dims[1], hidden_dims[0] * (n_gru_layers == 3) + hidden_dims[2])
        self.gru16 = ConvGRU(hidden_dims[0], hidden_dims[1])
        self.disp_head = DispHead(hidden_dims[2], hidden_dim=256, output_dim=1)
        self.mask_feat_4 = nn.Sequential(nn.Conv2d(hidden_dims[2], mask_channels, 3, padding=1), nn.ReLU(inplace=True))

    def update(self, net: List[torch.Tensor], inp, encode: Callable[[], torch.Tensor], iter04: bool, iter08: bool,
               iter16: bool, update: bool, lean: bool):
        """Updates ``net`` (the hidden states, 1/4 first) in place; ``encode()`` gives the 1/4 GRU's
        encoded geometry and disparity (called only for ``iter04``). Returns ``net, mask_feat_4,
        delta_disp`` (only ``net`` when ``update`` is off). ``lean``: the GRUs' lean sequence (same values)."""
        if iter16:
            net[2] = self.gru16(net[2], inp[2], pool2x(net[1]), lean=lean)
        if iter08:
            if self.n_gru_layers > 2:
                net[1] = self.gru08(net[1], inp[1], pool2x(net[0]), interp(net[2], net[1]), lean=lean)
            else:
                net[1] = self.gru08(net[1], inp[1], pool2x(net[0]), lean=lean)
        if iter04:
            inputs = [encode()]
            if self.n_gru_layers > 1:
                inputs.append(interp(net[1], net[0]))
            # Lean: the GRU takes the only references to its inputs, freed once concatenated.
            net[0] = self.gru04.lean_step(net[0], inp[0], inputs) if lean_inference(lean) else self.gru04(
                net[0], inp[0], *inputs, lean=lean)
        if not update:
            return net
        # disp_head before mask_feat_4, as officially: the backward adds their gradients of net in that order
        delta_disp = self.disp_head(net[0])
        return net, self.mask_feat_4(net[0]), delta_disp


class MultiUpdateBlock(MultiLevelUpdate):
    """IGEV++'s update block (``core/update.py: BasicMultiUpdateBlock``): the three range features
    encoded and blended by ``selective_weights``, with the correlation, feed the 1/4 GRU.

    Args:
        hidden_dims (three int): Hidden channels at 1/16, 1/8, 1/4.
        n_gru_layers (int): 1, 2 or 3 GRUs in use (all three are built, as officially).
        corr_radius (int): Lookup radius ``r`` (9 taps for 4).
        volume_channels (int): Channels of the geometry volumes (8).
    """

    def __init__(self, hidden_dims: Sequence[int], n_gru_layers: int = 3, corr_radius: int = 4,
                 volume_channels: int = 8):
        super().__init__()
        taps = 2 * corr_radius + 1
        self.geo_encoder0 = GeoEncoder(geo_planes=2 * taps * volume_channels)
        self.geo_encoder1 = GeoEncoder(geo_planes=taps * volume_channels)
        self.geo_encoder2 = GeoEncoder(geo_planes=taps * volume_channels)
        self.encoder = MotionEncoder(taps * 2 + 96, (128, 96), 32, 128)
        self.add_grus(hidden_dims, n_gru_layers, mask_channels=64)

    def forward(self, net: List[torch.Tensor], inp, geo_feat0, geo_feat1, geo_feat2, init_corr, selective_weights,
                disp, iter04: bool = True, iter08: bool = True, iter16: bool = True, update: bool = True,
                lean: bool = False):
        """See :meth:`MultiLevelUpdate.update`."""
        def encode():
            geo_feat = (selective_weights[:, 0:1] * self.geo_encoder0(geo_feat0)
                        + selective_weights[:, 1:2] * self.geo_encoder1(geo_feat1)
                        + selective_weights[:, 2:3] * self.geo_encoder2(geo_feat2))
            return self.encoder(disp, torch.cat([geo_feat, init_corr], dim=1))
        return self.update(net, inp, encode, iter04, iter08, iter16, update, lean)


class StereoUpdateBlock(MultiLevelUpdate):
    """IGEV-Stereo's update block (gangweix/IGEV ``IGEV-Stereo/core/update.py: BasicMultiUpdateBlock``):
    the looked-up geometry (``corr_levels * (C+1) * (2r+1)`` channels: volume and correlation) and the
    disparity feed the 1/4 GRU through RT-IGEV's kind of motion encoder (widths 64, 128 out).

    Args:
        hidden_dims (three int): Hidden channels at 1/16, 1/8, 1/4.
        n_gru_layers (int): 1, 2 or 3 GRUs in use (all three are built, as officially).
        corr_levels, corr_radius (int): Shape of the looked-up features.
        volume_channels (int): Channels of the geometry volume (8).
    """

    def __init__(self, hidden_dims: Sequence[int], n_gru_layers: int = 3, corr_levels: int = 2, corr_radius: int = 4,
                 volume_channels: int = 8):
        super().__init__()
        self.encoder = MotionEncoder(corr_levels * (2 * corr_radius + 1) * (volume_channels + 1), (64, 64), 64, 128)
        self.add_grus(hidden_dims, n_gru_layers, mask_channels=32)

    def forward(self, net: List[torch.Tensor], inp, corr: torch.Tensor, disp: torch.Tensor, iter04: bool = True,
                iter08: bool = True, iter16: bool = True, update: bool = True, lean: bool = False):
        """``corr``: the looked-up geometry ``[B, corr_levels*(C+1)*(2r+1), H/4, W/4]``; see
        :meth:`MultiLevelUpdate.update`."""
        return self.update(net, inp, lambda: self.encoder(disp, corr), iter04, iter08, iter16, update, lean)


class UpdateBlock(nn.Module):
    """RT-IGEV's update block (``BasicUpdateBlock``): ``forward(net, context, geo, disp)`` ->
    ``net, mask_feat_4, delta_disp``.

    Args:
        hidden_dim (int): Hidden channels (96).
        corr_levels, corr_radius (int): Shape of the looked-up geometry features
            (``corr_levels * (2r+1) * 8`` channels).
        volume_channels (int): Channels of the geometry volume (8).
    """

    def __init__(self, hidden_dim: int = 96, corr_levels: int = 2, corr_radius: int = 4, volume_channels: int = 8):
        super().__init__()
        self.encoder = MotionEncoder(corr_levels * (2 * corr_radius + 1) * volume_channels, (64, 64), 64, 96)
        self.gru = ConvGRU(hidden_dim, 96)
        self.disp_head = DispHead(hidden_dim, hidden_dim=128, output_dim=1)
        self.mask_feat_4 = nn.Sequential(nn.Conv2d(hidden_dim, 32, 3, padding=1), nn.ReLU(inplace=True))

    def forward(self, net: torch.Tensor, context: Sequence[torch.Tensor], geo: torch.Tensor, disp: torch.Tensor,
                lean: bool = False):
        """``lean``: the GRU's lean sequence (same values)."""
        net = self.gru(net, context, self.encoder(disp, geo), lean=lean)
        # disp_head before mask_feat_4, as officially: the backward adds their gradients of net in that order
        delta_disp = self.disp_head(net)
        return net, self.mask_feat_4(net), delta_disp
