"""File readers of the training sets: images and KITTI disparities through Pillow, PFM through
:func:`igevpp.io.read_pfm`, as tensors.

Images come as the official loaders read them: ``uint8`` RGB (grey repeated, alpha dropped).
"""

import numpy as np
import torch

from .. import io as _io

EXTRA_HINT = "pip install 'igev_ext[datasets]'"


def _pillow():
    try:
        from PIL import Image
    except ImportError:
        raise ImportError(f"igevpp.datasets reads images with Pillow, which is not installed ({EXTRA_HINT}, or "
                          f"pip install pillow)") from None
    return Image


def read_image(path: str) -> torch.Tensor:
    """An image as ``uint8`` ``[3, H, W]`` RGB.

    Raises:
        ImportError: Pillow is not installed.
        OSError: ``path`` cannot be read as an image.
    """
    with _pillow().open(path) as image:
        rgb = np.asarray(image.convert("RGB"))
    return torch.from_numpy(rgb.copy()).permute(2, 0, 1).contiguous()


def read_kitti_disparity(path: str) -> torch.Tensor:
    """A KITTI disparity PNG (16-bit grey, disparity = value / 256, 0 = no ground truth) as ``float32``
    ``[H, W]``.

    Raises:
        ImportError: Pillow is not installed.
        ValueError: The file is not a 16-bit single-channel PNG.
    """
    with _pillow().open(path) as image:
        mode, value = image.mode, np.asarray(image)
    if not mode.startswith("I;16"):
        raise ValueError(f"read_kitti_disparity: {path} must be a 16-bit grey PNG, Pillow reads it as mode {mode}")
    return torch.from_numpy(value.astype(np.float32) / 256.0)


def read_mask(path: str) -> torch.Tensor:
    """A Middlebury / ETH3D ``mask0nocc.png`` as ``bool`` ``[H, W]``: ``True`` where it is 255
    (non-occluded; 128 marks occluded pixels, 0 unknown ones).

    Raises:
        ImportError: Pillow is not installed.
    """
    with _pillow().open(path) as image:
        return torch.from_numpy(np.asarray(image.convert("L")) == 255)


def read_pfm_disparity(path: str) -> torch.Tensor:
    """A PFM disparity as ``float32`` ``[H, W]`` (a colour PFM's first channel), values as stored
    (Middlebury and ETH3D mark unknown pixels with ``inf``)."""
    disp = _io.read_pfm(path)
    return torch.from_numpy(np.ascontiguousarray(disp[..., 0] if disp.ndim == 3 else disp))
