"""The training data of ``igev train``: which dataset ``--dataset`` names, the held-out validation split,
and a data order that ``--resume`` continues where it stopped, passed on to datasets that draw their
augmentation per epoch."""

import itertools
import os
from typing import Callable, Dict, Optional, Sequence, Tuple

import torch
from torch.utils.data import DataLoader, Dataset, DistributedSampler, Sampler, Subset

from ..datasets import TRAINING_SETS
from .distributed import Distributed
from .recipe import TrainError


def _synthetic(args) -> Dataset:
    from ..data import SyntheticStereo

    return SyntheticStereo(size=args.image_size, length=args.synthetic_length, max_disp=args.synthetic_max_disp,
                           seed=args.seed)


def _folder(args) -> Dataset:
    from ..data import FolderStereo

    if not args.data_root:
        raise TrainError("--dataset folder needs --data-root DIR")
    return FolderStereo(args.data_root, crop_size=args.image_size)


def _training_set(name: str) -> Callable[[object], Dataset]:
    """The builder of :func:`igevpp.datasets.build_training_set`'s set ``name``: ``--data-root`` in the
    published layout, ``--stage`` for ``mix``, the official augmentation of ``--model``'s script."""

    def build(args) -> Dataset:
        from ..datasets import build_training_set, mix_folders

        if not args.data_root:
            raise TrainError(f"--dataset {name} needs --data-root DIR (the dataset's folder"
                             + (", holding " + ", ".join(f"{f}/" for f in mix_folders()) if name == "mix" else "") + ")")
        augmentation = {key: tuple(value) for key, value in (("scale_range", args.spatial_scale),
                                                              ("saturation", args.saturation_range),
                                                              ("gamma", args.img_gamma)) if value is not None}
        return build_training_set(name, args.data_root, args.image_size, model=args.model, stage=args.stage,
                                  seed=args.seed, yjitter=not args.noyjitter, sparse_yjitter=args.sparse_yjitter,
                                  **augmentation)

    return build


# ``--dataset`` NAME -> a builder ``(args) -> Dataset`` of ``(left, right, disp, valid)`` training samples
# cropped to ``args.image_size`` (see igevpp.data and igevpp.datasets). A dataset added here is a ``--dataset``
# choice; its loss limits are igevpp.training.loss.DATASET_GT_LIMITS[NAME] (for mix: [--stage]).
DATASETS: Dict[str, Callable[[object], Dataset]] = {
    "synthetic": _synthetic, "folder": _folder, **{name: _training_set(name) for name in (*TRAINING_SETS, "mix")}}


def build_dataset(args) -> Dataset:
    """The training set ``args.dataset`` names (:data:`DATASETS`).

    Raises:
        TrainError: An unknown name, or the dataset cannot be read (the message says why; a missing optional
            package is named with its extra).
    """
    if args.dataset not in DATASETS:
        raise TrainError(f"--dataset must be one of {', '.join(sorted(DATASETS))}, got {args.dataset!r}")
    try:
        return DATASETS[args.dataset](args)
    except TrainError:
        raise
    except (OSError, ValueError, ImportError) as error:
        raise TrainError(f"--dataset {args.dataset}: {error}") from None


def split_holdout(dataset: Dataset, count: int) -> Tuple[Dataset, Sequence[int]]:
    """``--val-holdout``: the training part (all but the last ``count`` samples) and the held-out indices.

    Raises:
        TrainError: ``count`` leaves no training sample.
    """
    if count == 0:
        return dataset, ()
    if count >= len(dataset):
        raise TrainError(f"--val-holdout {count} leaves nothing to train on: the dataset has {len(dataset)} samples")
    return Subset(dataset, range(len(dataset) - count)), range(len(dataset) - count, len(dataset))


def default_workers(ddp: Distributed) -> int:
    """``--workers``' default: the CPU cores this process may use, shared among this machine's processes."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # no sched_getaffinity (macOS, Windows)
        cores = os.cpu_count() or 1
    return max(1, cores // ddp.local_world_size)


def _epoch_setter(dataset: Dataset) -> Optional[Callable[[int], None]]:
    """The ``set_epoch`` of ``dataset`` (looking through ``Subset``), or ``None`` where it has none."""
    while isinstance(dataset, Subset):
        dataset = dataset.dataset
    return getattr(dataset, "set_epoch", None)


class ResumableSampler(Sampler):
    """A ``DistributedSampler`` whose next pass can skip its first ``skip`` indices (a resumed epoch), and
    that tells the dataset each epoch (``dataset_epoch``: :meth:`igevpp.datasets.TrainingSet.set_epoch`,
    whose augmentation draws per epoch) as it tells the ``DistributedSampler``."""

    def __init__(self, sampler: DistributedSampler, dataset_epoch: Optional[Callable[[int], None]] = None):
        self.sampler, self.dataset_epoch, self.skip = sampler, dataset_epoch, 0

    def set_epoch(self, epoch: int, skip: int = 0) -> None:
        # before the epoch's iteration: the DataLoader's (non-persistent) workers copy the dataset then
        self.sampler.set_epoch(epoch)
        if self.dataset_epoch is not None:
            self.dataset_epoch(epoch)
        self.skip = skip

    def __iter__(self):
        return itertools.islice(iter(self.sampler), self.skip, None)

    def __len__(self) -> int:
        return len(self.sampler) - self.skip


def training_loader(dataset: Dataset, args, ddp: Distributed, device: torch.device) -> Tuple[DataLoader, int]:
    """``(loader, steps_per_epoch)``: this process's shuffled share of ``dataset`` in batches of
    ``args.batch_size`` (the sampler, ``loader.sampler``, is a :class:`ResumableSampler`).

    Raises:
        TrainError: The dataset holds less than one batch per process.
    """
    sampler = ResumableSampler(DistributedSampler(dataset, num_replicas=ddp.world_size, rank=ddp.rank,
                                                  shuffle=True, seed=args.seed, drop_last=True),
                               _epoch_setter(dataset))
    steps_per_epoch = len(sampler.sampler) // args.batch_size
    if steps_per_epoch == 0:
        raise TrainError(f"the dataset has {len(dataset)} training samples, fewer than {ddp.world_size} process(es) "
                         f"x batch {args.batch_size}")
    loader = DataLoader(dataset, batch_size=args.batch_size, sampler=sampler, num_workers=args.workers,
                        pin_memory=device.type == "cuda", drop_last=True)
    return loader, steps_per_epoch
