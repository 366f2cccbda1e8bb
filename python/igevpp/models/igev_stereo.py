"""IGEV-Stereo (CVPR 2023, gangweix/IGEV ``IGEV-Stereo/core/igev_stereo.py: IGEVStereo``) on the igev_ext ops."""

from typing import Optional, Sequence, Union

import torch
import torch.nn.functional as F
from torch import nn

from .common import (StereoNetwork, autocast, check_images, check_multi_level, matching_features, multi_level_context,
                     normalize, precision)
from .extractor import MultiBasicEncoder
from .hourglass import Hourglass
from .layers import BasicConv, FeatureAtt, upcast
from .update import StereoUpdateBlock
from .volumes import CORR_MODES, StereoGeometry, check_backend, gwc_volume


class IGEVStereo(StereoNetwork):
    """IGEV-Stereo: one 48-bin geometry encoding volume, combined with the all-pairs correlation, and
    a three-level ConvGRU that refines the disparity at 1/4 resolution.

    Its parts are RT-IGEV's (features, stems, the batch-norm hourglass, the upsampling weights) with
    ``corr_stem`` and ``corr_feature_att`` before the hourglass, and IGEV++'s context network and GRUs
    (:class:`~igevpp.models.update.StereoUpdateBlock`). The state dict has exactly the official
    names and shapes, so released checkpoints load with ``strict=True``
    (:func:`igevpp.load_checkpoint`). Keyword arguments are the official command-line arguments
    with the defaults of its scripts (precision as ``evaluate_stereo.py`` and ``demo_imgs.py``;
    ``train_stereo.py`` trains with ``mixed_precision=True, precision_dtype="float16"``);
    :meth:`from_args` takes an ``argparse`` namespace.

    Args:
        hidden_dims (three int): GRU hidden/context channels at 1/16, 1/8, 1/4.
        n_gru_layers (int): GRU levels in use (1, 2 or 3).
        corr_radius (int): Lookup radius.
        corr_levels (int): Pyramid levels of the volume and correlation lookups.
        n_downsample (int): Resolution of the disparity field, 1/2**K (the network is built for 2).
        max_disp (int): Disparity range at full resolution (``max_disp // 4`` volume bins, a multiple of 8
            for the hourglass).
        mixed_precision (bool), precision_dtype (str or torch.dtype): Autocast, as for IGEV++.
        backend (str): ``"native"`` (igev_ext ops) or ``"reference"`` (their pure-torch references).
        corr_mode (str): ``"stored"`` (the official all-pairs correlation) or ``"features"`` (computed per
            lookup, no ``[B, H, W, W]`` tensor; native backend only), as for IGEV++.
    """

    def __init__(self, hidden_dims: Sequence[int] = (128, 128, 128), n_gru_layers: int = 3, corr_radius: int = 4,
                 corr_levels: int = 2, n_downsample: int = 2, max_disp: int = 192, mixed_precision: bool = False,
                 precision_dtype: Union[str, torch.dtype] = "float32", backend: str = "native",
                 corr_mode: str = "stored"):
        super().__init__()
        hidden_dims = check_multi_level("IGEVStereo", hidden_dims, n_gru_layers)
        if isinstance(corr_levels, bool) or not isinstance(corr_levels, int) or corr_levels < 1:
            raise ValueError(f"IGEVStereo: corr_levels must be an int >= 1, got {corr_levels!r}")
        if corr_mode not in CORR_MODES:
            raise ValueError(f"IGEVStereo: corr_mode must be one of {CORR_MODES}, got {corr_mode!r}")
        precision(precision_dtype)
        self.hidden_dims, self.n_gru_layers = hidden_dims, n_gru_layers
        self.corr_radius, self.corr_levels, self.n_downsample = corr_radius, corr_levels, n_downsample
        self.max_disp = max_disp
        self.mixed_precision, self.precision_dtype = mixed_precision, precision_dtype
        self.backend, self.corr_mode = check_backend(backend), corr_mode

        context_dims = hidden_dims
        self.cnet = MultiBasicEncoder(output_dim=[hidden_dims, context_dims], norm_fn="batch", downsample=n_downsample)
        self.update_block = StereoUpdateBlock(hidden_dims, n_gru_layers, corr_levels, corr_radius)
        self.context_zqr_convs = nn.ModuleList(
            nn.Conv2d(context_dims[i], hidden_dims[i] * 3, 3, padding=1) for i in range(n_gru_layers))
        self.add_image_modules(spx_channels=24, mask_channels=32, mask_norm="batch")
        self.corr_stem = BasicConv(8, 8, is_3d=True, norm="batch", kernel_size=3, stride=1, padding=1)
        self.corr_feature_att = FeatureAtt(8, 96, norm="batch")
        self.cost_agg = Hourglass(8, widths=(2, 4, 6), norm="batch", first_conv=False, out_channels=8)
        self.classifier = nn.Conv3d(8, 1, 3, 1, 1, bias=False)

    def forward(self, image1: torch.Tensor, image2: torch.Tensor, iters: int = 12,
                flow_init: Optional[torch.Tensor] = None, test_mode: bool = False):
        """Disparity of ``image1`` (left) against ``image2`` (right), ``[B, 3, H, W]`` in ``[0, 255]``,
        ``H`` and ``W`` multiples of 32. ``flow_init`` is in the official signature and unused there too.

        Returns:
            ``test_mode``: the final disparity ``[B, 1, H, W]`` (fp32). Otherwise ``(init_disp, disp_preds)``:
            the upsampled initial disparity ``[B, 1, H, W]`` and one upsampled prediction per iteration.
        """
        check_images("IGEVStereo", image1, image2)
        if iters < 1:
            raise ValueError(f"IGEVStereo: iters must be >= 1, got {iters}")
        image1, image2 = normalize(image1), normalize(image2)
        native = self.backend == "native"
        with autocast(self, image1.device):
            features_left, stem_2x, match_left, match_right = matching_features(self, image1, image2)
            volume = gwc_volume(match_left, match_right, self.max_disp // 4, 8, self.backend)
            volume = self.corr_feature_att(self.corr_stem(volume), features_left[0])
            geo_volume = self.cost_agg(volume, features_left)
            del volume
            init_disp = self.regress(geo_volume, self.max_disp // 4, 1)

            if not test_mode:
                spx_pred = F.softmax(upcast(self.spx(self.spx_2(self.spx_4(features_left[0]), stem_2x))), 1)
            net_list, inp_list = multi_level_context(self, image1, lean=native)

        geometry = StereoGeometry(geo_volume, match_left, match_right, self.corr_levels, self.corr_radius,
                                  self.backend, self.corr_mode)
        disp = init_disp
        disp_preds = []
        for itr in range(iters):
            disp = disp.detach()
            geo_feat = geometry(disp)
            with autocast(self, image1.device):
                net_list, mask_feat_4, delta_disp = self.update_block(
                    net_list, inp_list, geo_feat, disp, iter16=self.n_gru_layers == 3, iter08=self.n_gru_layers >= 2,
                    lean=native)
            disp = disp + delta_disp
            if test_mode and itr < iters - 1:
                continue
            disp_preds.append(self.upsample_disp(disp, mask_feat_4, stem_2x))

        if test_mode:
            return disp_preds[-1]
        return self.convex_upsample(init_disp, upcast(spx_pred)), disp_preds
