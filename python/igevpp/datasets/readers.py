"""File readers of the training sets as tensors: images, PNG disparities, depths and masks through
:mod:`igevpp.io` (Pillow), PFM disparities through :func:`igevpp.io.read_pfm`, ``.npy`` depths through
numpy, camera settings through :mod:`json`.

Images come as the official loaders read them: ``uint8`` RGB (grey repeated, alpha dropped). Each
dataset's ground truth is decoded as the official ``core/utils/frame_utils.py`` reader named in its
function's docstring (the valid rules are :mod:`igevpp.datasets.training`'s).
"""

import json

import numpy as np
import torch

from .. import io as _io

# Virtual KITTI 2's camera (the official readDispVKITTI2): disparity = baseline * focal / depth.
VKITTI2_FOCAL, VKITTI2_BASELINE = 725.0087, 0.532725
VKITTI2_FAR = 655.0  # metres: its depth PNGs store 655.35 (65535 cm) for the sky
TARTANAIR_FOCAL_BASELINE = 80.0  # 320 px x 0.25 m
FALLINGTHINGS_BASELINE = 6.0  # cm; its depth PNGs hold 1e-4 m units, so disparity = fx * 6 * 100 / value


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


def read_visible(path: str) -> torch.Tensor:
    """A Sintel Stereo ``occlusions/`` PNG as ``bool`` ``[H, W]``: ``True`` where it is 0 (seen by both
    views; the official ``readDispSintelStereo``'s ``mask == 0``).

    Raises:
        igevpp.extras.MissingExtraError: Pillow is not installed.
    """
    return torch.from_numpy(_io.read_gray(path) == 0)


def read_pfm_disparity(path: str) -> torch.Tensor:
    """A PFM disparity as ``float32`` ``[H, W]`` (a colour PFM's first channel), values as stored
    (Middlebury and ETH3D mark unknown pixels with ``inf``)."""
    disp = _io.read_pfm(path)
    return torch.from_numpy(np.ascontiguousarray(disp[..., 0] if disp.ndim == 3 else disp))


def read_png_values(path: str) -> np.ndarray:
    """The integers a single-channel 8- or 16-bit PNG stores, as the official ``np.array(Image.open(path))``
    reads them (``uint8`` / ``uint16`` / ``int32`` ``[H, W]``).

    Raises:
        igevpp.extras.MissingExtraError: Pillow is not installed.
        ValueError: The image has colour channels (or floating-point samples).
    """
    image = _io._open(path)
    if image.mode not in ("L", "I") and not image.mode.startswith("I;16"):
        raise ValueError(f"{path}: expected an 8- or 16-bit single-channel PNG, got Pillow mode {image.mode}")
    return np.array(image)


def read_scaled_disparity(path: str, divisor: float) -> torch.Tensor:
    """A PNG disparity stored as ``disparity * divisor`` (CREStereo: 32, the official ``readDispCREStereo``;
    InStereo2K: 100, ``readDispInStereo2K``; Middlebury 2005/2006: 1, ``readDispMiddlebury``'s ``.png``) as
    ``float32`` ``[H, W]``."""
    return torch.from_numpy(read_png_values(path).astype(np.float32) / np.float32(divisor))


def read_sintel_disparity(path: str) -> torch.Tensor:
    """A Sintel Stereo disparity PNG (RGB: disparity = R * 4 + G / 2**6 + B / 2**14) as ``float32``
    ``[H, W]`` (the official ``readDispSintelStereo``; computed in float64 as the Sintel SDK's
    ``disparity_read``, where the official's ``uint8`` ``R * 4`` wraps disparities of 256 and more)."""
    rgb = _io.read_image(path).astype(np.float64)
    return torch.from_numpy((rgb[..., 0] * 4 + rgb[..., 1] / 2 ** 6 + rgb[..., 2] / 2 ** 14).astype(np.float32))


def read_tartanair_disparity(path: str) -> torch.Tensor:
    """A TartanAir ``depth_left/*_depth.npy`` (metres) as disparity ``80 / depth``, ``float32`` ``[H, W]``
    (the official ``readDispTartanAir``).

    Raises:
        ValueError: The array is not ``[H, W]``.
    """
    depth = np.load(path)
    if depth.ndim != 2:
        raise ValueError(f"{path}: expected an [H, W] depth array, got shape {depth.shape}")
    with np.errstate(divide="ignore"):
        return torch.from_numpy(np.ascontiguousarray(TARTANAIR_FOCAL_BASELINE / depth).astype(np.float32))


def read_fallingthings_disparity(path: str, camera: str) -> torch.Tensor:
    """A FallingThings ``*.left.depth.png`` (16-bit, 1e-4 m) as disparity ``fx * 6 * 100 / value`` with
    ``fx`` from the folder's ``_camera_settings.json`` (its first camera's ``intrinsic_settings``),
    ``float32`` ``[H, W]``, ``inf`` where the depth is 0 (the official ``readDispFallingThings``).

    Raises:
        ValueError: The JSON lacks ``camera_settings[0].intrinsic_settings.fx``.
    """
    with open(camera) as file:
        settings = json.load(file)
    try:
        fx = float(settings["camera_settings"][0]["intrinsic_settings"]["fx"])
    except (KeyError, IndexError, TypeError, ValueError):
        raise ValueError(f"{camera}: no camera_settings[0].intrinsic_settings.fx") from None
    with np.errstate(divide="ignore"):
        disp = np.float32(fx * FALLINGTHINGS_BASELINE * 100) / read_png_values(path).astype(np.float32)
    return torch.from_numpy(disp)


def read_vkitti2_disparity(path: str) -> torch.Tensor:
    """A Virtual KITTI 2 depth PNG (16-bit, centimetres) as disparity ``0.532725 * 725.0087 / depth``,
    ``float32`` ``[H, W]``, 0 where the depth is 0 or 655 m and more (the sky), as the official
    ``readDispVKITTI2``."""
    depth = (read_png_values(path) / 100).astype(np.float32)
    near = (depth > 0) & (depth < VKITTI2_FAR)
    with np.errstate(divide="ignore"):
        disp = np.float32(VKITTI2_BASELINE * VKITTI2_FOCAL) / depth
    return torch.from_numpy(np.where(near, disp, np.float32(0)).astype(np.float32))
