"""File readers of the training sets as tensors: images, KITTI disparities and masks through
:mod:`igevpp.io` (Pillow), PFM disparities through :func:`igevpp.io.read_pfm`.

Images come as the official loaders read them: ``uint8`` RGB (grey repeated, alpha dropped).
"""

import numpy as np
import torch

from .. import io as _io


def read_image(path: str) -> torch.Tensor:
    """An image as ``uint8`` ``[3, H, W]`` RGB (:func:`igevpp.io.read_image`).

    Raises:
        igevpp.extras.MissingExtraError: Pillow is not installed.
        OSError: ``path`` cannot be read as an image.
    """
    return torch.from_numpy(_io.read_image(path)).permute(2, 0, 1).contiguous()


def read_kitti_disparity(path: str) -> torch.Tensor:
    """A KITTI disparity PNG (16-bit grey, disparity = value / 256, 0 = no ground truth) as ``float32``
    ``[H, W]`` (:func:`igevpp.io.read_kitti_disparity`).

    Raises:
        igevpp.extras.MissingExtraError: Pillow is not installed.
        ValueError: The file is not a 16-bit single-channel PNG.
    """
    return torch.from_numpy(_io.read_kitti_disparity(path)[0])


def read_mask(path: str) -> torch.Tensor:
    """A Middlebury / ETH3D ``mask0nocc.png`` as ``bool`` ``[H, W]``: ``True`` where it is 255
    (non-occluded; 128 marks occluded pixels, 0 unknown ones).

    Raises:
        igevpp.extras.MissingExtraError: Pillow is not installed.
    """
    return torch.from_numpy(_io.read_gray(path) == 255)


def read_pfm_disparity(path: str) -> torch.Tensor:
    """A PFM disparity as ``float32`` ``[H, W]`` (a colour PFM's first channel), values as stored
    (Middlebury and ETH3D mark unknown pixels with ``inf``)."""
    disp = _io.read_pfm(path)
    return torch.from_numpy(np.ascontiguousarray(disp[..., 0] if disp.ndim == 3 else disp))
