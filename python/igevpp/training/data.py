"""The training data of ``igev train``: which dataset ``--dataset`` names, and a data order that
``--resume`` continues where it stopped."""

import itertools

from torch.utils.data import DistributedSampler, Sampler


def build_dataset(args):
    """The training set of ``args.dataset``, cropped to ``args.image_size``."""
    from ..data import FolderStereo, SyntheticStereo

    if args.dataset == "folder":
        return FolderStereo(args.data_root, crop_size=args.image_size)
    return SyntheticStereo(size=args.image_size, length=args.synthetic_length, max_disp=args.synthetic_max_disp,
                           seed=args.seed)


class ResumableSampler(Sampler):
    """A ``DistributedSampler`` whose next pass can skip its first ``skip`` indices (a resumed epoch)."""

    def __init__(self, sampler: DistributedSampler):
        self.sampler, self.skip = sampler, 0

    def set_epoch(self, epoch: int, skip: int = 0) -> None:
        self.sampler.set_epoch(epoch)
        self.skip = skip

    def __iter__(self):
        return itertools.islice(iter(self.sampler), self.skip, None)

    def __len__(self) -> int:
        return len(self.sampler) - self.skip
