"""The official training sets, their stage mixtures and their ground-truth rules, behind one entry
point: :func:`build_training_set`.

Ground truth and what counts (the official loaders' rules, :data:`SOURCES`): the dense sets (Scene
Flow, TartanAir, CREStereo, FallingThings, CARLA, Virtual KITTI 2: the official ``sparse=False``) count
where ``|disp| < 1024`` after augmentation (IGEV-Stereo: 512), whatever their reader's own mask, as the
official ``StereoDataset``; the sparse sets keep their reader's mask through the sparse augmentation:
KITTI, InStereo2K and Middlebury 2005/2006 where ``disp > 0``; Middlebury 2014 and 2021 where ``disp >
0``, their ``inf`` (unknown) included, as the official keeps it valid through the augmentation: there
an ``inf`` pixel that a downscale lands on a target last takes that target, whose loss's ``|gt| <
max_disp`` then drops it. Here every sparse set's non-finite pixels are dropped after the augmentation,
the same targets. MiddEval3 where ``mask0nocc.png == 255`` (non-occluded only, as the official
``readDispMiddlebury``); Sintel Stereo where its ``occlusions/`` mask is 0 and ``disp > 0``; ETH3D
where ``disp < 1024`` (512) and finite. Invalid disparities are set to 0, so no ``inf`` or NaN reaches
a loss.
"""

import bisect
import dataclasses
import os
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch
from torch.utils.data import Dataset

from ..registry import MODEL_NAMES, MODELS
from . import layouts, readers
from .augment import AugmentConfig, DenseAugmentor, SparseAugmentor

Truth = Tuple[torch.Tensor, Optional[torch.Tensor]]


def _kitti_truth(pair: layouts.StereoPair, bound: float) -> Truth:
    disp = readers.read_kitti_disparity(pair.disparity)
    return disp, disp > 0


def _pfm_positive_truth(pair: layouts.StereoPair, bound: float) -> Truth:
    disp = readers.read_pfm_disparity(pair.disparity)
    return disp, disp > 0  # inf too: see the module's docstring


def _middeval3_truth(pair: layouts.StereoPair, bound: float) -> Truth:
    disp = readers.read_pfm_disparity(pair.disparity)
    return disp, torch.isfinite(disp) & readers.read_mask(pair.nonocc)


def _eth3d_truth(pair: layouts.StereoPair, bound: float) -> Truth:
    disp = readers.read_pfm_disparity(pair.disparity)
    return disp, torch.isfinite(disp) & (disp < bound)


def _png_positive_truth(divisor: float) -> Callable[[layouts.StereoPair, float], Truth]:
    def truth(pair: layouts.StereoPair, bound: float) -> Truth:
        disp = readers.read_scaled_disparity(pair.disparity, divisor)
        return disp, disp > 0

    return truth


def _sintel_truth(pair: layouts.StereoPair, bound: float) -> Truth:
    disp = readers.read_sintel_disparity(pair.disparity)
    return disp, readers.read_visible(pair.occlusion) & (disp > 0)


def _dense(read: Callable[[str], torch.Tensor]) -> Callable[[layouts.StereoPair, float], Truth]:
    """The truth of a dense set whose disparity ``read(pair.disparity)`` decodes."""
    def truth(pair: layouts.StereoPair, bound: float) -> Truth:
        return read(pair.disparity), None

    return truth


def _fallingthings_truth(pair: layouts.StereoPair, bound: float) -> Truth:
    return readers.read_fallingthings_disparity(pair.disparity, pair.camera), None


@dataclasses.dataclass(frozen=True)
class Source:
    """How one dataset is found and read.

    Attributes:
        folder: Its folder below a mix's root (the official ``/data/StereoDatasets/<folder>``).
        layout: ``(root, sceneflow_pass, resolution) -> pairs`` (:mod:`igevpp.datasets.layouts`).
        truth: ``(pair, bound) -> (disp, valid)``; ``valid`` is ``None`` for a dense set.
        dense: The official ``sparse=False``: augmented with :class:`DenseAugmentor`, valid where
            ``|disp| < bound`` after augmentation (its reader's own mask unused, as the official).
        official: The official loader class and disparity reader it follows.
    """

    folder: str
    layout: Callable[[str, str, str], List[layouts.StereoPair]]
    truth: Callable[[layouts.StereoPair, float], Truth]
    dense: bool
    official: str


SOURCES: Dict[str, Source] = {
    "sceneflow": Source("sceneflow", lambda root, flow_pass, _: layouts.sceneflow(root, "TRAIN", flow_pass),
                        _dense(readers.read_pfm_disparity), True, "SceneFlowDatasets: PFM"),
    "kitti2012": Source("kitti", lambda root, *_: layouts.kitti(root, 2012), _kitti_truth, False,
                        "KITTI: readDispKITTI"),
    "kitti2015": Source("kitti", lambda root, *_: layouts.kitti(root, 2015), _kitti_truth, False,
                        "KITTI: readDispKITTI"),
    "middlebury2005": Source("middlebury", lambda root, *_: layouts.middlebury_views(root, 2005),
                             _png_positive_truth(1), False, "Middlebury 2005: readDispMiddlebury (.png)"),
    "middlebury2006": Source("middlebury", lambda root, *_: layouts.middlebury_views(root, 2006),
                             _png_positive_truth(1), False, "Middlebury 2006: readDispMiddlebury (.png)"),
    "middlebury2014": Source("middlebury", lambda root, *_: layouts.middlebury2014(root), _pfm_positive_truth,
                             False, "Middlebury 2014: readDispMiddlebury (.pfm)"),
    "middlebury2021": Source("middlebury", lambda root, *_: layouts.middlebury2021(root), _pfm_positive_truth,
                             False, "Middlebury 2021: readDispMiddlebury (.pfm)"),
    "middeval3": Source("middlebury", lambda root, _, resolution: layouts.middeval3(root, resolution),
                        _middeval3_truth, False, "Middlebury MiddEval3: readDispMiddlebury (disp0GT.pfm)"),
    "eth3d": Source("eth3d", lambda root, *_: layouts.eth3d(root), _eth3d_truth, False, "ETH3D: PFM"),
    "tartanair": Source("tartanair", lambda root, *_: layouts.tartanair(root),
                        _dense(readers.read_tartanair_disparity), True, "TartanAir: readDispTartanAir"),
    "sintel": Source("sintelstereo", lambda root, *_: layouts.sintel_stereo(root), _sintel_truth, False,
                     "SintelStereo: readDispSintelStereo"),
    "instereo2k": Source("instereo2k", lambda root, *_: layouts.instereo2k(root), _png_positive_truth(100),
                         False, "InStereo2K: readDispInStereo2K"),
    "crestereo": Source("crestereo", lambda root, *_: layouts.crestereo(root),
                        _dense(lambda path: readers.read_scaled_disparity(path, 32)), True,
                        "CREStereoDataset: readDispCREStereo"),
    "fallingthings": Source("fallingthings", lambda root, *_: layouts.fallingthings(root), _fallingthings_truth,
                            True, "FallingThings: readDispFallingThings"),
    "carla": Source("carla-highres", lambda root, *_: layouts.carla(root), _dense(readers.read_pfm_disparity),
                    True, "CARLA: PFM"),
    "vkitti2": Source("vkitti2", lambda root, *_: layouts.vkitti2(root), _dense(readers.read_vkitti2_disparity),
                      True, "VKITTI2: readDispVKITTI2"),
}
"""Every dataset this package reads, by name: a part of :data:`TRAINING_SETS` and :data:`MIX_STAGES`, or
a set of its own for :func:`build_training_set`."""

# A part's weight repeats its pairs, as the official ``dataset * weight``; a mix's MiddEval3 parts name
# their resolution after a colon.
TRAINING_SETS = {
    "sceneflow": (("sceneflow", 1),),
    "kitti": (("kitti2012", 1), ("kitti2015", 1)),
    "kitti2012": (("kitti2012", 1),),
    "kitti2015": (("kitti2015", 1),),
    "middlebury": (("middlebury2014", 1), ("middeval3", 1)),
    "middlebury2014": (("middlebury2014", 1),),
    "middeval3": (("middeval3", 1),),
    "eth3d": (("eth3d", 1),),
    "vkitti2": (("vkitti2", 1),),  # the official fetch_dataloader's own choice (not in a mix)
}
"""The ``igev train --dataset`` names but ``mix``: their parts as ``(dataset, weight)``, all read below
the one ``root``."""

MIX_STAGES = {
    "eth3d_train": (("tartanair", 1), ("sceneflow", 1), ("sintel", 50), ("eth3d", 1000), ("instereo2k", 100),
                    ("crestereo", 2)),
    "eth3d_finetune": (("eth3d", 1000), ("instereo2k", 10), ("crestereo", 1)),
    "middlebury_train": (("tartanair", 1), ("sceneflow", 1), ("fallingthings", 1), ("instereo2k", 50),
                         ("carla", 50), ("crestereo", 1), ("middlebury2005", 200), ("middlebury2006", 200),
                         ("middlebury2014", 200), ("middlebury2021", 200), ("middeval3:H", 200)),
    "middlebury_finetune": (("crestereo", 1), ("instereo2k", 50), ("carla", 50), ("middlebury2005", 200),
                            ("middlebury2006", 200), ("middlebury2014", 200), ("middlebury2021", 200),
                            ("middeval3:H", 200), ("middeval3:F", 200), ("fallingthings", 10)),
}
"""``mix`` stages: the official ``fetch_dataloader`` mixtures, every part at its official weight and in
the official order. Each part is read from ``root/<folder>`` (:attr:`Source.folder`) as the official
``/data/StereoDatasets/<folder>``: ``sceneflow/``, ``tartanair/``, ``sintelstereo/``, ``eth3d/``,
``instereo2k/``, ``crestereo/``, ``fallingthings/``, ``carla-highres/``, ``middlebury/`` (``2005/``,
``2006/``, ``2014/``, ``2021/``, ``MiddEval3/``)."""


def mix_folders() -> List[str]:
    """The folders below a ``mix`` root that the stages read (:attr:`Source.folder`), in first-use order."""
    return list(dict.fromkeys(SOURCES[part.partition(":")[0]].folder
                              for stage in MIX_STAGES.values() for part, _ in stage))


@dataclasses.dataclass
class Part:
    """One dataset of a training set.

    Attributes:
        dataset: A name of :data:`SOURCES`.
        label: What logs call it (MiddEval3 with its resolution).
        root: The folder it was read from.
        pairs: Its pairs (:mod:`igevpp.datasets.layouts`).
        weight: How many times its pairs repeat.
        augmentor: :class:`DenseAugmentor` / :class:`SparseAugmentor`, or ``None`` (whole images).
        bound: Dense and ETH3D ground truth counts below this (the model's ``dense_valid_bound``).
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
        disp, valid = SOURCES[self.dataset].truth(pair, self.bound)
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
        else:
            valid = valid & torch.isfinite(disp)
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
    """

    def __init__(self, name: str, parts: Sequence[Part], seed: int = 0):
        if seed < 0:
            raise ValueError(f"TrainingSet: seed must be >= 0, got {seed}")
        self.name, self.parts, self.seed, self.epoch = name, list(parts), int(seed), 0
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
        return "\n".join(lines)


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
    - Any other dataset of :data:`SOURCES` alone (``tartanair``, ``sintel``, ``instereo2k``, ``crestereo``,
      ``fallingthings``, ``carla``, ``middlebury2005``, ``middlebury2006``, ``middlebury2021``,
      ``vkitti2``), ``root`` its folder (see the :mod:`~igevpp.datasets.layouts` function of each).

    The dense sets (:attr:`Source.dense`: Scene Flow, TartanAir, CREStereo, FallingThings, CARLA, Virtual
    KITTI 2) are augmented with :class:`DenseAugmentor`, the others with :class:`SparseAugmentor`.

    Args:
        name: One of :data:`TRAINING_SETS`, ``"mix"`` or a name of :data:`SOURCES`.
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
        yjitter: ``not --noyjitter`` (the dense sets only, as the official).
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
        specs = MIX_STAGES[stage]
    elif name in TRAINING_SETS or name in SOURCES:
        if stage is not None:
            raise ValueError(f"build_training_set: stage goes with mix, not {name!r}")
        specs = TRAINING_SETS.get(name, ((name, 1),))
    else:
        alone = [source for source in SOURCES if source not in TRAINING_SETS]
        raise ValueError(f"build_training_set: name must be one of {', '.join(list(TRAINING_SETS) + ['mix'])}, or "
                         f"a dataset alone: {', '.join(alone)}; got {name!r}")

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
        source = SOURCES[dataset]
        folder = os.path.join(root, source.folder) if name == "mix" else root
        # Only the IGEV++ / RT-IGEV Scene Flow stage leaves scaling off; in a mix Scene Flow scales too.
        scaled = dataset != "sceneflow" or recipe.sceneflow_scaling or name == "mix"
        label = f"{dataset} {resolution}" if dataset == "middeval3" else dataset
        parts.append(Part(dataset, label, folder, source.layout(folder, sceneflow_pass, resolution), weight,
                          augmentor(source.dense, scaled), recipe.dense_valid_bound))
    return TrainingSet(f"mix {stage}" if name == "mix" else name, parts, seed)
