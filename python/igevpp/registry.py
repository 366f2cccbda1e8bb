"""The networks by name, with what the official scripts do for each: the one table the tools read.

``igev demo``, ``igev eval``, ``igev export``, ``igev bench`` and their command-line choices take the
model names, classes, iteration counts, evaluation bounds and training recipe from :data:`MODELS`.
This module imports neither torch nor the networks (the command line builds its parser from it);
:attr:`ModelSpec.cls` imports the class when asked for.

Sources, per model: the demo iterations of the official ``demo_imgs.py`` (IGEV++, IGEV-Stereo) and
``save_disp_rt.py`` (RT-IGEV); the evaluation iterations (``--valid_iters``) and the ``|gt| <`` bounds
of ``evaluate_stereo.py`` / ``evaluate_stereo_rt.py``; the training crop, the experiment name, the
loss settings and the augmentation's per-model settings of ``train_stereo.py`` / ``train_stereo_rt.py``
and their loaders (``core/stereo_datasets.py``).
"""

import dataclasses
import importlib
from typing import Mapping, Optional, Tuple


@dataclasses.dataclass(frozen=True)
class TrainDefaults:
    """The official training script's settings.

    Attributes:
        name: Its experiment name (``--name``: the checkpoint file names; ``igev train``'s default where no
            other model's script uses it, :func:`igevpp.training.recipe.checkpoint_name`).
        image_size: Its crop ``(height, width)`` (``--image_size``).
        init_weights: The smooth-L1 weight of each initial disparity the network returns.
        gt_limits: Per ground-truth set (``"sceneflow"``, ``"kitti"``): ``(init_max_disps, max_disp)``,
            the ``|gt| <`` bound of each initial disparity's loss and of the iteration losses.
        spatial_scale: Its default ``--spatial_scale`` (log2 range of the augmentation's random scale).
        sceneflow_scaling: Whether its Scene Flow stage scales (IGEV++'s scripts turn it off).
        dense_valid_bound: Its loaders' dense (and ETH3D) ground truth counts below this disparity.
        loss_bound_is_max_disp: Whether its loss counts ``|gt| < --max_disp`` in every term and branch
            (IGEV-Stereo's ``sequence_loss(max_disp=args.max_disp)``); ``gt_limits`` then hold the default's.
    """

    name: str
    image_size: Tuple[int, int]
    init_weights: Tuple[float, ...]
    gt_limits: Mapping[str, Tuple[Tuple[float, ...], float]]
    spatial_scale: Tuple[float, float]
    sceneflow_scaling: bool
    dense_valid_bound: float
    loss_bound_is_max_disp: bool = False


@dataclasses.dataclass(frozen=True)
class ModelSpec:
    """One network and the official scripts' settings for it.

    Attributes:
        name: The tools' ``--model`` value.
        class_name: Its class in :mod:`igevpp.models`.
        official: The official network it rebuilds.
        demo_iters: GRU iterations of the official demo.
        eval_iters: GRU iterations of the official evaluation (``--valid_iters``).
        eval_max_disp: Per dataset of ``igev eval`` (``"middlebury"``, ``"sceneflow"``, ``"kitti"``,
            ``"kitti2012"``, ``"eth3d"``): the official evaluation counts ``|gt| <`` this (``None``: no bound;
            KITTI 2012, which the official scripts do not evaluate, as its devkit: none).
        train: The official training recipe.
    """

    name: str
    class_name: str
    official: str
    demo_iters: int
    eval_iters: int
    eval_max_disp: Mapping[str, Optional[float]]
    train: TrainDefaults

    @property
    def cls(self) -> type:
        """The network class (imported on first use: it imports igev_ext)."""
        return getattr(importlib.import_module("igevpp.models"), self.class_name)


_SPECS = (
    ModelSpec("igev++", "IGEVPlusPlus", "gangweix/IGEV-plusplus core/igev_stereo.py", demo_iters=16, eval_iters=32,
              eval_max_disp={"middlebury": None, "sceneflow": 768, "kitti": 192, "kitti2012": None, "eth3d": None},
              train=TrainDefaults("igev-stereo", (256, 768), (1.0, 0.5, 0.2),
                                  {"sceneflow": ((192, 384, 700), 700), "kitti": ((192, 192, 192), 192)},
                                  spatial_scale=(-0.4, 0.8), sceneflow_scaling=False, dense_valid_bound=1024.0)),
    ModelSpec("rt-igev", "RTIGEV", "gangweix/IGEV-plusplus core_rt/rt_igev_stereo.py", demo_iters=8, eval_iters=8,
              eval_max_disp={"middlebury": 192, "sceneflow": 192, "kitti": 192, "kitti2012": None, "eth3d": None},
              train=TrainDefaults("rt-igev-stereo", (320, 768), (1.0,),
                                  {"sceneflow": ((192,), 192), "kitti": ((192,), 192)},
                                  spatial_scale=(-0.4, 0.8), sceneflow_scaling=False, dense_valid_bound=1024.0)),
    ModelSpec("igev-stereo", "IGEVStereo", "gangweix/IGEV IGEV-Stereo/core/igev_stereo.py", demo_iters=32,
              eval_iters=32, eval_max_disp={"middlebury": 192, "sceneflow": 192, "kitti": 192, "kitti2012": None,
                                            "eth3d": None},
              train=TrainDefaults("igev-stereo", (320, 736), (1.0,),
                                  {"sceneflow": ((192,), 192), "kitti": ((192,), 192)},
                                  spatial_scale=(-0.2, 0.4), sceneflow_scaling=True, dense_valid_bound=512.0,
                                  loss_bound_is_max_disp=True)),
)
MODELS: Mapping[str, ModelSpec] = {spec.name: spec for spec in _SPECS}
MODEL_NAMES: Tuple[str, ...] = tuple(MODELS)
DEFAULT_MODEL = "igev++"


def network_classes() -> Tuple[type, ...]:
    """Every registered network class (imports the networks)."""
    return tuple(s.cls for s in _SPECS)
