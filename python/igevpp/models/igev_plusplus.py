"""IGEV++ (gangweix/IGEV-plusplus ``core/igev_stereo.py: IGEVStereo``) on the igev_ext ops."""

from typing import Sequence, Union

import torch
import torch.nn.functional as F
from torch import nn

from .common import (StereoNetwork, autocast, check_images, check_multi_level, matching_features, multi_level_context,
                     normalize, precision)
from .extractor import MultiBasicEncoder
from .hourglass import Hourglass
from .layers import BasicConv, lean_inference, upcast
from .update import MultiUpdateBlock
from .volumes import CORR_MODES, CombinedGeometry, check_backend, multi_range_volumes


class IGEVPlusPlus(StereoNetwork):
    """IGEV++: multi-range geometry encoding volumes (small/medium/large disparity ranges, built by
    adaptive patch matching) and a three-level ConvGRU that refines the disparity at 1/4 resolution.

    The state dict has exactly the official names and shapes, so released checkpoints load with
    ``strict=True`` (see :func:`igevpp.load_checkpoint` for ``nn.DataParallel`` ones). The keyword
    arguments are the official command-line arguments, with the defaults of its scripts (the
    precision ones are ``evaluate_stereo.py``'s; ``train_stereo.py`` trains with
    ``mixed_precision=True, precision_dtype="float16"``); :meth:`from_args` takes an ``argparse``
    namespace.

    Args:
        hidden_dims (three int): GRU hidden/context channels at 1/16, 1/8, 1/4.
        n_gru_layers (int): GRU levels in use (1, 2 or 3).
        corr_radius (int): Lookup radius.
        corr_levels (int): Correlation pyramid levels; the architecture fixes it to 2 (the official
            model ignores the argument).
        n_downsample (int): Resolution of the disparity field, 1/2**K (the network is built for 2).
        max_disp (int): Disparity range at full resolution; the correlation volume has
            ``max_disp // 4`` bins and the large range volume is ``patch1`` of all of them.
        s_disp_range, m_disp_range, l_disp_range (int): Bins of the three ranges at 1/4 resolution.
        s_disp_interval, m_disp_interval, l_disp_interval (int): Their disparity intervals.
        mixed_precision (bool): Autocast the convolutional parts (as the official ``autocast``
            blocks; the lookups and the final upsampling stay fp32).
        precision_dtype (str or torch.dtype): ``"float16"``, ``"bfloat16"`` or ``"float32"``.
        backend (str): ``"native"`` (igev_ext ops) or ``"reference"`` (their pure-torch references).
        corr_mode (str): ``"stored"`` (the official all-pairs correlation, built once per forward) or
            ``"features"`` (computed per lookup from the features: same values, no ``[B, H, W, W]``
            tensor; native backend only, the reference always stores it).
    """

    def __init__(self, hidden_dims: Sequence[int] = (128, 128, 128), n_gru_layers: int = 3, corr_radius: int = 4,
                 corr_levels: int = 2, n_downsample: int = 2, max_disp: int = 768, s_disp_range: int = 48,
                 m_disp_range: int = 96, l_disp_range: int = 192, s_disp_interval: int = 1, m_disp_interval: int = 2,
                 l_disp_interval: int = 4, mixed_precision: bool = False,
                 precision_dtype: Union[str, torch.dtype] = "float32", backend: str = "native",
                 corr_mode: str = "stored"):
        super().__init__()
        hidden_dims = check_multi_level("IGEVPlusPlus", hidden_dims, n_gru_layers)
        if corr_levels != 2:
            raise ValueError(f"IGEVPlusPlus: corr_levels must be 2 (the update block is built for two levels), "
                             f"got {corr_levels}")
        if corr_mode not in CORR_MODES:
            raise ValueError(f"IGEVPlusPlus: corr_mode must be one of {CORR_MODES}, got {corr_mode!r}")
        for name, rng, interval in (("s", s_disp_range, s_disp_interval), ("m", m_disp_range, m_disp_interval),
                                    ("l", l_disp_range, l_disp_interval)):
            if rng % interval:
                raise ValueError(f"IGEVPlusPlus: {name}_disp_range {rng} must be a multiple of {name}_disp_interval "
                                 f"{interval}")
        precision(precision_dtype)
        self.hidden_dims, self.n_gru_layers = hidden_dims, n_gru_layers
        self.corr_radius, self.corr_levels, self.n_downsample = corr_radius, corr_levels, n_downsample
        self.max_disp = max_disp
        self.s_disp_range, self.m_disp_range, self.l_disp_range = s_disp_range, m_disp_range, l_disp_range
        self.s_disp_interval, self.m_disp_interval, self.l_disp_interval = (s_disp_interval, m_disp_interval,
                                                                            l_disp_interval)
        self.mixed_precision, self.precision_dtype = mixed_precision, precision_dtype
        self.backend, self.corr_mode = check_backend(backend), corr_mode

        context_dims = hidden_dims
        self.cnet = MultiBasicEncoder(output_dim=[hidden_dims, context_dims], norm_fn="batch", downsample=n_downsample)
        self.update_block = MultiUpdateBlock(hidden_dims, n_gru_layers, corr_radius)
        self.context_zqr_convs = nn.ModuleList(
            nn.Conv2d(context_dims[i], hidden_dims[i] * 3, 3, padding=1) for i in range(n_gru_layers))
        self.add_image_modules(spx_channels=64, mask_channels=64, mask_norm="instance")
        self.patch0 = nn.Conv3d(8, 8, kernel_size=(2, 1, 1), stride=(2, 1, 1), bias=False)
        self.patch1 = nn.Conv3d(8, 8, kernel_size=(4, 1, 1), stride=(4, 1, 1), bias=False)
        self.cost_agg0 = Hourglass(8)
        self.cost_agg1 = Hourglass(8)
        self.cost_agg2 = Hourglass(8)
        self.classifier = nn.Conv3d(8, 1, 3, 1, 1, bias=False)
        self.disp_conv = nn.Sequential(BasicConv(3, 64, kernel_size=1, stride=1, padding=0),
                                       BasicConv(64, 64, kernel_size=3, stride=1, padding=1))
        self.selective_conv = nn.Sequential(BasicConv(96 + 64, 128, kernel_size=1, stride=1, padding=0),
                                            BasicConv(128, 128, kernel_size=3, stride=1, padding=1),
                                            nn.Conv2d(128, 3, 3, 1, 1, bias=False))

    def forward(self, image1: torch.Tensor, image2: torch.Tensor, iters: int = 12, test_mode: bool = False):
        """Disparity of ``image1`` (left) against ``image2`` (right), both ``[B, 3, H, W]`` in ``[0, 255]``
        with ``H`` and ``W`` multiples of 32.

        Returns:
            ``test_mode``: the final disparity ``[B, 1, H, W]`` (fp32). Otherwise
            ``([init_s, init_m, init_l], iter_preds)``: the three upsampled initial disparities of the
            small, medium and large range volumes and one upsampled prediction per iteration.
        """
        check_images("IGEVPlusPlus", image1, image2)
        if iters < 1:
            raise ValueError(f"IGEVPlusPlus: iters must be >= 1, got {iters}")
        image1, image2 = normalize(image1), normalize(image2)
        # Native: the context network first, at the lean layering, while no volume is alive (at
        # full resolution its 64-channel trunk is the peak); the reference keeps the official order.
        native = self.backend == "native"
        # Native inference keeps only what comes next: the 1/2 stem is recomputed for the final upsampling,
        # the geometry holds what the iterations use of the matching features.
        lean = lean_inference(native and test_mode)
        with autocast(self, image1.device):
            if native:
                net_list, inp_list = multi_level_context(self, image1, lean=True)
            features_left, stem_2x, match_left, match_right = matching_features(self, image1, image2)
            if lean:
                image2 = stem_2x = None
            volumes = list(multi_range_volumes(match_left, match_right, self.patch0, self.patch1, self.s_disp_range,
                                               self.m_disp_range, self.max_disp // 4, self.backend))
            geo_volumes = []
            for index, cost_agg in enumerate((self.cost_agg0, self.cost_agg1, self.cost_agg2)):
                geo_volumes.append(cost_agg(volumes[index], features_left))
                volumes[index] = None  # without autograd, each input volume is freed once aggregated
            agg_disps = [self.regress(geo_volumes[0], self.s_disp_range, self.s_disp_interval),
                         self.regress(geo_volumes[1], self.m_disp_range, self.m_disp_interval),
                         self.regress(geo_volumes[2], self.l_disp_range, self.l_disp_interval)]

            disp_feature = self.disp_conv(torch.cat(agg_disps, dim=1))
            selective_weights = torch.sigmoid(self.selective_conv(torch.cat([features_left[0], disp_feature], dim=1)))
            if not native:
                net_list, inp_list = multi_level_context(self, image1, lean=False)

        geometry = CombinedGeometry(geo_volumes, match_left, match_right, self.corr_radius, self.backend,
                                    (self.s_disp_interval, self.m_disp_interval, self.l_disp_interval), self.corr_mode)
        if lean:
            match_left = match_right = features_left = None
        disp = agg_disps[0]
        iter_preds = []
        for itr in range(iters):
            disp = disp.detach()
            geo_feat0, geo_feat1, geo_feat2, init_corr = geometry(disp)
            with autocast(self, image1.device):
                net_list, mask_feat_4, delta_disp = self.update_block(
                    net_list, inp_list, geo_feat0, geo_feat1, geo_feat2, init_corr, selective_weights, disp,
                    iter16=self.n_gru_layers == 3, iter08=self.n_gru_layers >= 2, lean=native)
            disp = disp + delta_disp
            if test_mode and itr < iters - 1:
                continue
            if lean:  # the last iteration: only its upsampling remains
                geometry = geo_volumes = net_list = inp_list = geo_feat0 = geo_feat1 = geo_feat2 = init_corr = None
                with autocast(self, image1.device):
                    stem_2x = self.stem_2(image1)
            iter_preds.append(self.upsample_disp(disp, mask_feat_4, stem_2x))

        if test_mode:
            return iter_preds[-1]

        with autocast(self, image1.device):
            spx_pred = F.softmax(upcast(self.spx(self.spx_2(self.spx_4(features_left[0]), stem_2x))), 1)
        init_disps = [self.convex_upsample(d, upcast(spx_pred)) for d in agg_disps]
        return init_disps, iter_preds
