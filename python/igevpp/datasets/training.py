"""The official training sets, their stage mixtures and their ground-truth rules, behind one entry
point: :func:`build_training_set`.

Ground truth and what counts (the official loaders' rules): Scene Flow is dense, valid where
``|disp| < 1024`` after augmentation (IGEV-Stereo: 512); KITTI where ``disp > 0``; Middlebury 2014
where ``disp > 0`` and finite (the official keeps its ``inf`` as valid and its loss's ``|gt| <
max_disp`` drops it: the same pixels); MiddEval3 where ``mask0nocc.png == 255`` (non-occluded only,
as the official ``readDispMiddlebury``); ETH3D where ``disp < 1024`` (512) and finite. Invalid
disparities are set to 0, so no ``inf`` or NaN reaches a loss.
"""

import bisect
import dataclasses
import os
from typing import Callable, List, Optional, Sequence, Tuple

import numpy as np
import torch
from torch.utils.data import Dataset

from ..registry import MODEL_NAMES, MODELS
from . import layouts, readers
from .augment import AugmentConfig, DenseAugmentor, SparseAugmentor


# A part's weight repeats its pairs, as the official ``dataset * weight``; a mix's MiddEval3 parts name
# their resolution after a colon. In a mix, each dataset is read from root/<its folder here>.
_FOLDERS = {"sceneflow": "sceneflow", "kitti2012": "kitti", "kitti2015": "kitti", "middlebury2014": "middlebury",
            "middeval3": "middlebury", "eth3d": "eth3d"}
TRAINING_SETS = {
    "sceneflow": (("sceneflow", 1),),
    "kitti": (("kitti2012", 1), ("kitti2015", 1)),
    "kitti2012": (("kitti2012", 1),),
    "kitti2015": (("kitti2015", 1),),
    "middlebury": (("middlebury2014", 1), ("middeval3", 1)),
    "middlebury2014": (("middlebury2014", 1),),
    "middeval3": (("middeval3", 1),),
    "eth3d": (("eth3d", 1),),
}
"""Every name but ``mix``: its parts as ``(dataset, weight)``, all read below the one ``root``."""

MIX_STAGES = {
    "eth3d_train": (("sceneflow", 1), ("eth3d", 1000)),
    "eth3d_finetune": (("eth3d", 1000),),
    "middlebury_train": (("sceneflow", 1), ("middlebury2014", 200), ("middeval3:H", 200)),
    "middlebury_finetune": (("middlebury2014", 200), ("middeval3:H", 200), ("middeval3:F", 200)),
}
"""``mix`` stages: the official ``fetch_dataloader`` mixtures with the parts this package reads, at
their official weights. Each part is read from ``root/<folder>`` as the official
``/data/StereoDatasets/<folder>``: ``sceneflow/``, ``eth3d/``, ``middlebury/`` (``2014/``,
``MiddEval3/``), ``kitti/`` (``2012/``, ``2015/``)."""

MIX_OMITTED = {  # the official mixtures' other parts (datasets without a loader here)
    "eth3d_train": "TartanAir, Sintel Stereo x50, InStereo2K x100, CREStereo x2",
    "eth3d_finetune": "InStereo2K x10, CREStereo",
    "middlebury_train": "TartanAir, FallingThings, InStereo2K x50, CARLA x50, CREStereo, "
                        "Middlebury 2005/2006/2021 x200",
    "middlebury_finetune": "CREStereo, InStereo2K x50, CARLA x50, Middlebury 2005/2006/2021 x200, FallingThings x10",
}
_DENSE = ("sceneflow",)


def _truth(dataset: str, pair: layouts.StereoPair, bound: float) -> Tuple[torch.Tensor, Optional[torch.Tensor]]:
    """A pair's disparity and valid mask (``None`` for dense sets: decided after augmentation)."""
    if dataset in ("kitti2012", "kitti2015"):
        disp = readers.read_kitti_disparity(pair.disparity)
        return disp, disp > 0
    disp = readers.read_pfm_disparity(pair.disparity)
    if dataset == "sceneflow":
        return disp, None
    finite = torch.isfinite(disp)
    if dataset == "middlebury2014":
        return disp, finite & (disp > 0)
    if dataset == "middeval3":
        return disp, finite & readers.read_mask(pair.nonocc)
    return disp, finite & (disp < bound)  # eth3d


@dataclasses.dataclass
class Part:
    """One dataset of a training set.

    Attributes:
        dataset: ``sceneflow``, ``kitti2012``, ``kitti2015``, ``middlebury2014``, ``middeval3`` or ``eth3d``.
        label: What logs call it (MiddEval3 with its resolution).
        root: The folder it was read from.
        pairs: Its pairs (:mod:`igevpp.datasets.layouts`).
        weight: How many times its pairs repeat.
        augmentor: :class:`DenseAugmentor` / :class:`SparseAugmentor`, or ``None`` (whole images).
        bound: Dense and ETH3D ground truth counts below this.
    """

    dataset: str
    label: str
    root: str
    pairs: List[layouts.StereoPair]
    weight: int
    augmentor: Optional[Callable]
    bound: float

    def __len__(self) -> int:
        return len(self.pairs) * self.weight

    def load(self, index: int):
        """Sample ``index`` (``< len(self)``), augmented with torch's global generator.

        Returns:
            tuple: See :meth:`TrainingSet.__getitem__`.
        """
        pair = self.pairs[index % len(self.pairs)]
        left, right = readers.read_image(pair.left), readers.read_image(pair.right)
        disp, valid = _truth(self.dataset, pair, self.bound)
        if left.shape != right.shape or left.shape[1:] != disp.shape:
            raise ValueError(f"{self.dataset}: sizes differ: {pair.left} {tuple(left.shape[1:])}, {pair.right} "
                             f"{tuple(right.shape[1:])}, {pair.disparity} {tuple(disp.shape)}")
        if self.augmentor is not None:
            if valid is None:
                left, right, disp = self.augmentor(left, right, disp)
            else:
                left, right, disp, valid = self.augmentor(left, right, disp, valid)
        if valid is None:
            valid = disp.abs() < self.bound  # NaN compares False
        disp = torch.where(valid, disp, torch.zeros_like(disp))
        return left.float(), right.float(), disp[None].contiguous(), valid.float()


def sample_seed(seed: int, epoch: int, index: int) -> int:
    """The seed of one sample's augmentation: a well-mixed 64-bit function of its arguments."""
    return int(np.random.SeedSequence([seed, epoch, index]).generate_state(1, np.uint64)[0])


class TrainingSet(Dataset):
    """The concatenated parts of a training set (each repeated by its weight), augmented per sample.

    Sample ``index`` of epoch ``e`` is a function of ``(seed, e, index)`` only: its augmentation runs
    on torch's global generator seeded with :func:`sample_seed` inside ``torch.random.fork_rng``, so it
    is the same in any worker or process, and the caller's generator is left as it was. Call
    :meth:`set_epoch` before each epoch for new draws (the ``DataLoader``'s workers copy the dataset
    when an epoch's iteration starts, unless ``persistent_workers=True``).

    Args:
        name: What :meth:`describe` calls it.
        parts: The datasets, in order.
        seed: Seed of the augmentation (>= 0).
        note: Appended to :meth:`describe` (e.g. the official parts a mix leaves out).
    """

    def __init__(self, name: str, parts: Sequence[Part], seed: int = 0, note: str = ""):
        if seed < 0:
            raise ValueError(f"TrainingSet: seed must be >= 0, got {seed}")
        self.name, self.parts, self.seed, self.note, self.epoch = name, list(parts), int(seed), note, 0
        self._ends = np.cumsum([len(part) for part in self.parts]).tolist()

    def __len__(self) -> int:
        return self._ends[-1] if self._ends else 0

    def set_epoch(self, epoch: int) -> None:
        """Draw epoch ``epoch``'s augmentation from now on."""
        self.epoch = int(epoch)

    def __getitem__(self, index: int):
        """One sample, as :class:`igevpp.data.FolderStereo`'s.

        Returns:
            tuple: ``left``, ``right`` ``float32`` ``[3, H, W]`` in ``[0, 255]``, ``disp`` ``float32``
            ``[1, H, W]`` (0 where invalid) and ``valid`` ``float32`` ``[H, W]`` (1 where the ground truth
            counts); ``H, W`` the crop size, or the image's without one.
        """
        if not 0 <= index < len(self):
            raise IndexError(f"TrainingSet {self.name}: index {index} out of range [0, {len(self)})")
        which = bisect.bisect_right(self._ends, index)
        start = self._ends[which - 1] if which else 0
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(sample_seed(self.seed, self.epoch, index))
            return self.parts[which].load(index - start)

    def describe(self) -> str:
        """Lines for a training log: the set, its size, and each part's pairs, weight and folder."""
        lines = [f"{self.name}: {len(self)} samples"]
        for part in self.parts:
            lines.append(f"  {part.label}: {len(part.pairs)} pairs x {part.weight} ({part.root})")
        if self.note:
            lines.append(f"  {self.note}")
        return "\n".join(lines)


def _pairs(dataset: str, root: str, sceneflow_pass: str, resolution: str) -> List[layouts.StereoPair]:
    if dataset == "sceneflow":
        return layouts.sceneflow(root, "TRAIN", sceneflow_pass)
    if dataset in ("kitti2012", "kitti2015"):
        return layouts.kitti(root, int(dataset[5:]))
    if dataset == "middlebury2014":
        return layouts.middlebury2014(root)
    if dataset == "middeval3":
        return layouts.middeval3(root, resolution)
    return layouts.eth3d(root)


def build_training_set(name: str, root: str, crop_size: Optional[Sequence[int]], *, model: str = "igev++",
                       stage: Optional[str] = None, seed: int = 0, sceneflow_pass: str = "finalpass",
                       middlebury_resolution: str = "H", scale_range: Optional[Sequence[float]] = None,
                       saturation: Sequence[float] = (0.0, 1.4), gamma: Sequence[float] = (1.0, 1.0, 1.0, 1.0),
                       yjitter: bool = True, sparse_yjitter: bool = False) -> TrainingSet:
    """A training set in its published layout, with the official augmentation of ``model``'s script.

    Names and roots (the folder rules of :mod:`igevpp.datasets.layouts`):

    - ``sceneflow``: FlyingThings3D, Monkaa and Driving TRAIN (``root`` holds ``frames_finalpass/`` and
      ``disparity/``). IGEV++ / RT-IGEV train it without spatial scaling, as the official stage.
    - ``kitti``: KITTI 2012 + 2015 training (``root`` holds ``2012/`` and ``2015/``); ``kitti2012``,
      ``kitti2015``: one of them (``root`` is the year's folder or holds it).
    - ``middlebury``: Middlebury 2014 (3 pairs per scene) + MiddEval3 at ``middlebury_resolution``
      (``root`` holds ``2014/`` and ``MiddEval3/``); ``middlebury2014``, ``middeval3``: one of them.
    - ``eth3d``: ETH3D two-view training (``root`` holds ``two_view_training/`` and ``_gt/``).
    - ``mix``: the official ``stage`` mixture (:data:`MIX_STAGES`), parts below ``root/<folder>``.

    Scene Flow is augmented with :class:`DenseAugmentor`, the others with :class:`SparseAugmentor`.

    Args:
        name: One of :data:`TRAINING_SETS` or ``"mix"``.
        root: The dataset folder (see above).
        crop_size: ``(height, width)`` of the random crops (the official ``--image_size``), or ``None``
            for whole, unaugmented images.
        model: ``"igev++"``, ``"rt-igev"`` or ``"igev-stereo"``: whose official script's settings
            (:attr:`igevpp.registry.ModelSpec.train`: ``spatial_scale``, ``sceneflow_scaling``,
            ``dense_valid_bound``).
        stage: With ``mix``: one of :data:`MIX_STAGES`.
        seed: Seed of the augmentation (see :class:`TrainingSet`).
        sceneflow_pass: ``"finalpass"`` (official) or ``"cleanpass"``.
        middlebury_resolution: MiddEval3's resolution for ``middlebury`` / ``middeval3`` (official: H).
        scale_range: ``--spatial_scale``; default the model's.
        saturation: ``--saturation_range``.
        gamma: ``--img_gamma`` as ``(gamma_lo, gamma_hi, gain_lo, gain_hi)``.
        yjitter: ``not --noyjitter`` (Scene Flow only, as the official).
        sparse_yjitter: Y-jitter the sparse sets' right views too (not official; :class:`AugmentConfig`).

    Returns:
        TrainingSet: A ``Dataset`` of ``(left, right, disp, valid)`` (:meth:`TrainingSet.__getitem__`);
        :meth:`TrainingSet.describe` says what it holds; call :meth:`TrainingSet.set_epoch` per epoch.

    Raises:
        ValueError: An unknown ``name``, ``model``, ``stage`` or setting.
        ImportError: Pillow or kornia (the ``datasets`` extra) is missing.
        igevpp.datasets.DatasetNotFoundError: A folder holds none of the layout's files (the message
            names the patterns), or a pair lacks a file.
    """
    if model not in MODELS:
        raise ValueError(f"build_training_set: model must be one of {', '.join(MODEL_NAMES)}, got {model!r}")
    recipe = MODELS[model].train
    if name == "mix":
        if stage not in MIX_STAGES:
            raise ValueError(f"build_training_set: mix needs stage, one of {', '.join(MIX_STAGES)}; got {stage!r}")
        specs, note = MIX_STAGES[stage], f"left out of the official {stage}: {MIX_OMITTED[stage]}"
    elif name in TRAINING_SETS:
        if stage is not None:
            raise ValueError(f"build_training_set: stage goes with mix, not {name!r}")
        specs, note = TRAINING_SETS[name], ""
    else:
        raise ValueError(f"build_training_set: name must be one of {', '.join(list(TRAINING_SETS) + ['mix'])}, got "
                         f"{name!r}")

    def augmentor(dense: bool, scaled: bool):
        if crop_size is None:
            return None
        config = AugmentConfig(tuple(int(s) for s in crop_size), tuple(scale_range or recipe.spatial_scale)
                               if scaled else None, tuple(saturation), tuple(gamma), yjitter, sparse_yjitter)
        return DenseAugmentor(config) if dense else SparseAugmentor(config)

    parts = []
    for spec, weight in specs:
        dataset, _, resolution = spec.partition(":")
        resolution = resolution or middlebury_resolution
        folder = os.path.join(root, _FOLDERS[dataset]) if name == "mix" else root
        # Only the IGEV++ / RT-IGEV Scene Flow stage leaves scaling off; in a mix Scene Flow scales too.
        dense = dataset in _DENSE
        scaled = not dense or recipe.sceneflow_scaling or name == "mix"
        label = f"{dataset} {resolution}" if dataset == "middeval3" else dataset
        parts.append(Part(dataset, label, folder, _pairs(dataset, folder, sceneflow_pass, resolution), weight,
                          augmentor(dense, scaled), recipe.dense_valid_bound))
    return TrainingSet(f"mix {stage}" if name == "mix" else name, parts, seed, note)
