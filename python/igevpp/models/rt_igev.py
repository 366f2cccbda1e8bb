"""RT-IGEV (gangweix/IGEV-plusplus ``core_rt/rt_igev_stereo.py: IGEVStereo``) on the igev_ext ops."""

from typing import Optional, Sequence, Union

import torch
import torch.nn.functional as F
from torch import nn

from .common import StereoNetwork, autocast, check_images, matching_features, normalize, precision
from .hourglass import Hourglass
from .layers import BasicConv, upcast
from .update import UpdateBlock
from .volumes import Geometry, check_backend, gwc_volume


class RTIGEV(StereoNetwork):
    """RT-IGEV, the real-time IGEV: one 48-bin geometry encoding volume and one ConvGRU at 1/4.

    The state dict has exactly the official names and shapes. Keyword arguments are the official
    command-line arguments with the defaults of its scripts (precision as ``evaluate_stereo_rt.py``;
    ``train_stereo_rt.py`` trains with ``mixed_precision=True, precision_dtype="float16"``).

    Args:
        hidden_dim (int): GRU hidden/context channels (96); a one-element list is accepted.
        corr_levels (int): Pyramid levels of the geometry lookup.
        corr_radius (int): Lookup radius.
        n_downsample (int): Resolution of the disparity field, 1/2**K (the network is built for 2).
        slow_fast_gru (bool): Accepted for compatibility; unused by RT-IGEV (as officially).
        n_gru_layers (int): Accepted for compatibility; RT-IGEV has one GRU (as officially).
        max_disp (int): Disparity range at full resolution (``max_disp // 4`` volume bins).
        mixed_precision (bool), precision_dtype (str or torch.dtype): Autocast, as for IGEV++.
        backend (str): ``"native"`` or ``"reference"``.
    """

    def __init__(self, hidden_dim: Union[int, Sequence[int]] = 96, corr_levels: int = 2, corr_radius: int = 4,
                 n_downsample: int = 2, slow_fast_gru: bool = False, n_gru_layers: int = 1, max_disp: int = 192,
                 mixed_precision: bool = False, precision_dtype: Union[str, torch.dtype] = "float32",
                 backend: str = "native"):
        super().__init__()
        if not isinstance(hidden_dim, int):
            hidden_dim = list(hidden_dim)
            if len(hidden_dim) != 1:
                raise ValueError(f"RTIGEV: hidden_dim must be one int, got {hidden_dim}")
            hidden_dim = int(hidden_dim[0])
        precision(precision_dtype)
        self.hidden_dim, self.corr_levels, self.corr_radius = hidden_dim, corr_levels, corr_radius
        self.n_downsample, self.slow_fast_gru, self.n_gru_layers = n_downsample, slow_fast_gru, n_gru_layers
        self.max_disp = max_disp
        self.mixed_precision, self.precision_dtype = mixed_precision, precision_dtype
        self.backend = check_backend(backend)

        context_dim = hidden_dim
        self.update_block = UpdateBlock(hidden_dim, corr_levels, corr_radius)
        self.hnet = nn.Sequential(BasicConv(96, hidden_dim, norm="batch", kernel_size=3, stride=1, padding=1),
                                  nn.Conv2d(hidden_dim, hidden_dim, 3, 1, 1, bias=False))
        self.cnet = BasicConv(96, context_dim, norm="batch", kernel_size=3, stride=1, padding=1)
        self.context_zqr_conv = nn.Conv2d(context_dim, context_dim * 3, 3, padding=1)
        self.add_image_modules(spx_channels=24, mask_channels=32, mask_norm="batch")
        self.cost_agg = Hourglass(8, widths=(2, 4, 6), norm="batch", first_conv=False, out_channels=8)
        self.classifier = nn.Conv3d(8, 1, 3, 1, 1, bias=False)

    def forward(self, image1: torch.Tensor, image2: torch.Tensor, iters: int = 12,
                flow_init: Optional[torch.Tensor] = None, test_mode: bool = False):
        """Disparity of ``image1`` (left) against ``image2`` (right), ``[B, 3, H, W]`` in ``[0, 255]``,
        ``H`` and ``W`` multiples of 32. ``flow_init`` is in the official signature and unused there too.

        Returns:
            ``test_mode``: the final disparity ``[B, 1, H, W]``. Otherwise ``(init_disp, disp_preds)``:
            the upsampled initial disparity and one upsampled prediction per iteration.
        """
        check_images("RTIGEV", image1, image2)
        if iters < 1:
            raise ValueError(f"RTIGEV: iters must be >= 1, got {iters}")
        image1, image2 = normalize(image1), normalize(image2)
        with autocast(self, image1.device):
            features_left, stem_2x, match_left, match_right = matching_features(self, image1, image2)
            volume = gwc_volume(match_left, match_right, self.max_disp // 4, 8, self.backend)
            geo_volume = self.cost_agg(volume, features_left)
            del volume
            init_disp = self.regress(geo_volume, self.max_disp // 4, 1)

            if not test_mode:
                spx_pred = F.softmax(upcast(self.spx(self.spx_2(self.spx_4(features_left[0]), stem_2x))), 1)
            net = torch.tanh(self.hnet(features_left[0]))
            context = list(self.context_zqr_conv(self.cnet(features_left[0])).split(self.hidden_dim, dim=1))

        geometry = Geometry(geo_volume, self.corr_levels, self.corr_radius, self.backend)
        disp = init_disp
        disp_preds = []
        for itr in range(iters):
            disp = disp.detach()
            geo_feat = geometry(disp)
            with autocast(self, image1.device):
                net, mask_feat_4, delta_disp = self.update_block(net, context, geo_feat, disp,
                                                                  lean=self.backend == "native")
            disp = disp + delta_disp
            if test_mode and itr < iters - 1:
                continue
            disp_preds.append(self.upsample_disp(disp, mask_feat_4, stem_2x))

        if test_mode:
            return disp_preds[-1]
        return self.convex_upsample(init_disp, upcast(spx_pred)), disp_preds
