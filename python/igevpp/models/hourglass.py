"""The 3-D hourglass that turns a correlation volume into a geometry encoding volume.

Three stride-2 stages down (each two 3x3x3 convs), two transposed-conv stages up with skip
concatenation and aggregation, and a last transposed conv back to the input resolution. After
every stage the volume is gated by the left image features of the same scale (:class:`FeatureAtt`).

IGEV++ (``core/igev_stereo.py: hourglass``): instance norm, widths ``C*(2, 4, 8)``, a first 3x3x3 conv
``conv0`` gated by the 1/4-scale features, output ``C`` channels. RT-IGEV
(``core_rt/rt_igev_stereo.py: hourglass``) and IGEV-Stereo (its ``core/igev_stereo.py: hourglass``, the
same): batch norm, widths ``C*(2, 4, 6)``, no ``conv0``, output 8.
"""

from typing import Sequence

import torch
from torch import nn

from .layers import BasicConv, FeatureAtt

# Channels of the left features at 1/4, 1/8, 1/16 and 1/32 (feature.x4 with the stem, x8, x16, x32).
FEATURE_CHANNELS = (96, 64, 192, 160)


class Hourglass(nn.Module):
    """3-D hourglass; ``forward(volume [B, C, D, H, W], features)`` -> ``[B, out, D, H, W]``.

    ``D``, ``H`` and ``W`` must be multiples of 8.

    Args:
        in_channels (int): ``C``.
        widths (three int): Channel multipliers of the 1/2, 1/4 and 1/8 stages.
        norm (str): ``"instance"`` (IGEV++) or ``"batch"`` (RT-IGEV).
        first_conv (bool): IGEV++'s ``conv0`` (and ``feature_att_4``) before going down.
        out_channels (int, optional): Output channels (default ``in_channels``).
        feature_channels (four int): Channels of the 1/4..1/32 features.
    """

    def __init__(self, in_channels: int, widths: Sequence[int] = (2, 4, 8), norm: str = "instance",
                 first_conv: bool = True, out_channels: int = None, feature_channels=FEATURE_CHANNELS):
        super().__init__()
        c = in_channels
        c1, c2, c3 = (c * w for w in widths)
        out_channels = c if out_channels is None else out_channels
        f4, f8, f16, f32 = feature_channels

        def conv3d(cin, cout, **args):
            return BasicConv(cin, cout, is_3d=True, norm=norm, **args)

        def down(cin, cout):
            return nn.Sequential(conv3d(cin, cout, kernel_size=3, padding=1, stride=2, dilation=1),
                                 conv3d(cout, cout, kernel_size=3, padding=1, stride=1, dilation=1))

        def up(cin, cout, **args):
            return conv3d(cin, cout, deconv=True, kernel_size=(4, 4, 4), padding=(1, 1, 1), stride=(2, 2, 2), **args)

        def aggregate(cin, cout):
            return nn.Sequential(conv3d(cin, cout, kernel_size=1, padding=0, stride=1),
                                 conv3d(cout, cout, kernel_size=3, padding=1, stride=1),
                                 conv3d(cout, cout, kernel_size=3, padding=1, stride=1))

        self.first_conv = first_conv
        if first_conv:
            self.conv0 = conv3d(c, c, kernel_size=3, stride=1, padding=1)
        self.conv1 = down(c, c1)
        self.conv2 = down(c1, c2)
        self.conv3 = down(c2, c3)
        self.conv3_up = up(c3, c2)
        self.conv2_up = up(c2, c1)
        self.conv1_up = up(c1, out_channels, use_norm=False, relu=False)
        self.agg_0 = aggregate(2 * c2, c2)
        self.agg_1 = aggregate(2 * c1, c1)
        if first_conv:
            self.feature_att_4 = FeatureAtt(c, f4, norm)
        self.feature_att_8 = FeatureAtt(c1, f8, norm)
        self.feature_att_16 = FeatureAtt(c2, f16, norm)
        self.feature_att_32 = FeatureAtt(c3, f32, norm)
        self.feature_att_up_16 = FeatureAtt(c2, f16, norm)
        self.feature_att_up_8 = FeatureAtt(c1, f8, norm)

    def forward(self, x: torch.Tensor, features: Sequence[torch.Tensor]) -> torch.Tensor:
        if self.first_conv:
            x = self.feature_att_4(self.conv0(x), features[0])
        conv1 = self.feature_att_8(self.conv1(x), features[1])
        conv2 = self.feature_att_16(self.conv2(conv1), features[2])
        conv3 = self.feature_att_32(self.conv3(conv2), features[3])

        conv2 = self.agg_0(torch.cat((self.conv3_up(conv3), conv2), dim=1))
        conv2 = self.feature_att_up_16(conv2, features[2])
        conv1 = self.agg_1(torch.cat((self.conv2_up(conv2), conv1), dim=1))
        conv1 = self.feature_att_up_8(conv1, features[1])
        return self.conv1_up(conv1)
