"""The official training datasets in their published layouts, with the official augmentation.

The trainer calls one function::

    from igevpp.datasets import build_training_set
    dataset = build_training_set("kitti", "/data/StereoDatasets/kitti", (256, 768), model="igev++", seed=666)
    print(dataset.describe())
    for epoch in ...:
        dataset.set_epoch(epoch)
        for left, right, disp, valid in DataLoader(dataset, ...): ...

- :mod:`~igevpp.datasets.layouts`: where each dataset keeps its files (also used by ``igev eval``).
- :mod:`~igevpp.datasets.augment`: the official ``FlowAugmentor`` / ``SparseFlowAugmentor``.
- :mod:`~igevpp.datasets.readers`: each dataset's files as tensors (its official disparity decoding).
- :mod:`~igevpp.datasets.training`: :func:`build_training_set`, the datasets read (:data:`SOURCES`), the
  stage mixtures, the valid rules.

Needs Pillow, and for the colour jitter torchvision.transforms.v2 where a torchvision built for this torch
imports, else kornia (``pip install 'igev_ext[datasets]'``); the error names the extra when one is missing.
"""

from .augment import AugmentConfig, DenseAugmentor, SparseAugmentor, resize_sparse
from .layouts import DatasetNotFoundError, StereoPair
from .training import MIX_STAGES, SOURCES, TRAINING_SETS, Source, TrainingSet, build_training_set, mix_folders

__all__ = ["AugmentConfig", "DatasetNotFoundError", "DenseAugmentor", "MIX_STAGES", "SOURCES", "Source",
           "SparseAugmentor", "StereoPair", "TRAINING_SETS", "TrainingSet", "build_training_set", "mix_folders",
           "resize_sparse"]
