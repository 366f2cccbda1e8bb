"""Reading and writing stereo data: images through Pillow (any format it reads, KITTI's 16-bit
disparity PNGs included), PFM (written here, as the official ``readPFM`` is: Pillow reads only
single-channel PFM), and ground-truth disparities in either.

Pillow is an optional package of the tools (``pip install 'igev_ext[tools]'``); PFM needs only numpy.

Conventions: images are ``uint8`` arrays ``[H, W, 3]`` (what the official data loaders feed the
networks, as ``float`` 0..255 after ``permute(2, 0, 1)``); disparities are ``float32`` ``[H, W]``,
top row first.
"""

import os
import re
from typing import Tuple, Union

import numpy as np

from .extras import require

PathLike = Union[str, os.PathLike]


# ---------------------------------------------------------------------------------------------- PFM

def read_pfm(path: PathLike) -> np.ndarray:
    """Reads a PFM file (``Pf`` grayscale or ``PF`` colour, either byte order).

    Args:
        path: The ``.pfm`` file.

    Returns:
        np.ndarray: ``float32`` ``[H, W]`` (``Pf``) or ``[H, W, 3]`` (``PF``), top row first (PFM stores
        the bottom row first; this flips it, as the official ``readPFM``). Values are as stored
        (Middlebury marks unknown disparities with ``inf``).

    Raises:
        ValueError: ``path`` is not a well-formed PFM file.
    """
    with open(path, "rb") as f:
        data = f.read()
    # Header: "Pf"/"PF", width, height, scale, each separated by whitespace, then one whitespace byte.
    match = re.match(rb"(P[Ff])\s+(\d+)\s+(\d+)\s+([-+0-9.eE]+)\s", data)
    if match is None:
        raise ValueError(f"read_pfm: {os.fspath(path)!r} is not a PFM file (header {data[:20]!r})")
    channels = 3 if match.group(1) == b"PF" else 1
    width, height, scale = int(match.group(2)), int(match.group(3)), float(match.group(4))
    count = width * height * channels
    payload = data[match.end():]
    if len(payload) < 4 * count:
        raise ValueError(f"read_pfm: {os.fspath(path)!r} is truncated: {width}x{height}x{channels} needs "
                         f"{4 * count} bytes, found {len(payload)}")
    dtype = "<f4" if scale < 0 else ">f4"
    array = np.frombuffer(payload, dtype=dtype, count=count).astype(np.float32)
    shape = (height, width, 3) if channels == 3 else (height, width)
    return np.ascontiguousarray(array.reshape(shape)[::-1])


def write_pfm(path: PathLike, array) -> None:
    """Writes a little-endian PFM file.

    Args:
        path: Where to write.
        array: ``[H, W]`` (written as ``Pf``) or ``[H, W, 3]`` (``PF``), any float or int dtype (stored
            as ``float32``), top row first; a numpy array or a tensor. ``inf``/``nan`` are kept.

    Raises:
        ValueError: ``array`` has another shape.
    """
    array = np.asarray(_to_numpy(array), dtype=np.float32)
    if array.ndim == 3 and array.shape[2] == 1:
        array = array[..., 0]
    if not (array.ndim == 2 or (array.ndim == 3 and array.shape[2] == 3)):
        raise ValueError(f"write_pfm: array must be [H, W] or [H, W, 3], got shape {array.shape}")
    kind = b"PF" if array.ndim == 3 else b"Pf"
    height, width = array.shape[:2]
    with open(path, "wb") as f:
        f.write(kind + b"\n" + f"{width} {height}\n-1\n".encode())
        f.write(np.ascontiguousarray(array[::-1], dtype="<f4").tobytes())


# ------------------------------------------------------------------------------------------- images

def _open(path: PathLike):
    """``PIL.Image.open(path)``, fully read (the file is closed on return).

    Raises:
        OSError: ``path`` is missing or not an image Pillow can decode (``PIL.UnidentifiedImageError``
            is an ``OSError``).
        igevpp.extras.MissingExtraError: Pillow is not installed.
    """
    image_module = require("PIL.Image", "reading images")
    with image_module.open(path) as image:
        image.load()
        return image


def _is_16_bit(image) -> bool:
    # Pillow opens 16-bit grey PNGs as "I;16" ("I", 32-bit, in older releases and for some writers)
    return image.mode.startswith("I")


def read_image(path: PathLike) -> np.ndarray:
    """Reads a stereo image as the official loaders do: ``uint8`` RGB, alpha dropped, grey tiled.

    Any format Pillow reads (PNG, JPEG, PPM, TIFF, WebP, ...). 16-bit grey keeps its high byte (the
    official ``np.array(...).astype(np.uint8)`` would wrap it); other modes go through Pillow's
    ``convert("RGB")`` (16-bit colour PNGs are opened as 8-bit RGB by Pillow itself).

    Args:
        path: The image file.

    Returns:
        np.ndarray: ``uint8`` ``[H, W, 3]``.

    Raises:
        OSError: The file is missing or not an image.
        ValueError: The image holds floating-point samples (mode ``F``), not an image to look at.
        igevpp.extras.MissingExtraError: Pillow is not installed.
    """
    image = _open(path)
    if image.mode == "F":
        raise ValueError(f"read_image: {os.fspath(path)!r} holds 32-bit float samples (mode F), not an 8-bit image")
    if _is_16_bit(image):
        grey = (np.clip(np.asarray(image, dtype=np.int64), 0, 65535) >> 8).astype(np.uint8)
        return np.repeat(grey[..., None], 3, axis=2)
    return np.array(image.convert("RGB"))  # a copy: Pillow's array view is read-only


def read_gray(path: PathLike) -> np.ndarray:
    """Reads an 8-bit single-channel image (a mask such as Middlebury's ``mask0nocc.png``) as the official
    evaluation does: Pillow's ``convert("L")``.

    Args:
        path: The image file.

    Returns:
        np.ndarray: ``uint8`` ``[H, W]``.

    Raises:
        OSError: The file is missing or not an image.
        igevpp.extras.MissingExtraError: Pillow is not installed.
    """
    return np.array(_open(path).convert("L"))


def write_image(path: PathLike, array) -> None:
    """Writes an image in the format of ``path``'s extension (``.png``, ``.jpg``, ...) through Pillow.

    Args:
        path: Where to write.
        array: ``uint8`` ``[H, W]`` / ``[H, W, 1]`` (grey), ``[H, W, 2]`` (grey + alpha), ``[H, W, 3]``
            (RGB) or ``[H, W, 4]`` (RGBA); ``uint16`` ``[H, W]`` (16-bit grey, e.g. PNG); bool ``[H, W]``
            (written as 0/255); a numpy array or a tensor.

    Raises:
        TypeError: ``array`` has another dtype.
        ValueError: ``array`` has another shape, or the extension names no format Pillow writes.
        OSError: The format cannot hold this array (e.g. RGBA as JPEG) or the file cannot be written.
        igevpp.extras.MissingExtraError: Pillow is not installed.
    """
    image_module = require("PIL.Image", "writing images")
    array = np.asarray(_to_numpy(array))
    if array.dtype == np.bool_:
        array = array.astype(np.uint8) * np.uint8(255)
    if array.ndim == 3 and array.shape[2] == 1:
        array = array[..., 0]
    if array.dtype == np.uint16:
        if array.ndim != 2:
            raise ValueError(f"write_image: uint16 arrays must be [H, W] (16-bit grey), got shape {array.shape}")
    elif array.dtype != np.uint8:
        raise TypeError(f"write_image: array must be uint8, uint16 or bool, got {array.dtype}")
    if not (array.ndim == 2 or (array.ndim == 3 and array.shape[2] in (2, 3, 4))) or 0 in array.shape:
        raise ValueError(f"write_image: array must be [H, W] or [H, W, C] with C in 1-4, got shape {array.shape}")
    image_module.fromarray(np.ascontiguousarray(array)).save(path)


# -------------------------------------------------------------------------------- KITTI disparities

def read_kitti_disparity(path: PathLike) -> Tuple[np.ndarray, np.ndarray]:
    """Reads a KITTI disparity PNG (16-bit grey, disparity = value / 256, 0 = no ground truth).

    Args:
        path: e.g. ``training/disp_occ_0/000000_10.png``.

    Returns:
        tuple: ``disp`` ``float32`` ``[H, W]`` and ``valid`` ``bool`` ``[H, W]`` (``disp > 0``).

    Raises:
        OSError: The file is missing or not an image.
        ValueError: The image is not 16-bit grey.
        igevpp.extras.MissingExtraError: Pillow is not installed.
    """
    image = _open(path)
    if not _is_16_bit(image):
        raise ValueError(f"read_kitti_disparity: {os.fspath(path)!r} must be a 16-bit grayscale PNG, got Pillow "
                         f"mode {image.mode}")
    disp = np.asarray(image).astype(np.float32) / 256.0
    return disp, disp > 0


def write_kitti_disparity(path: PathLike, disp, valid=None) -> None:
    """Writes a KITTI disparity PNG: ``round(disp * 256)`` as 16-bit grey, 0 where invalid.

    Args:
        path: Where to write (``.png``).
        disp: ``[H, W]`` disparities (numpy or tensor); values are clipped to ``[1/256, 65535/256]``
            where valid, so a valid pixel never reads back as invalid.
        valid: Optional ``[H, W]`` bool mask; pixels outside it, non-finite or ``<= 0`` are stored as 0.

    Raises:
        ValueError: ``disp`` is not ``[H, W]`` or ``valid`` has another shape.
        igevpp.extras.MissingExtraError: Pillow is not installed.
    """
    disp = np.asarray(_to_numpy(disp), dtype=np.float64)
    if disp.ndim != 2:
        raise ValueError(f"write_kitti_disparity: disp must be [H, W], got shape {disp.shape}")
    keep = np.isfinite(disp) & (disp > 0)
    if valid is not None:
        valid = np.asarray(_to_numpy(valid), dtype=bool)
        if valid.shape != disp.shape:
            raise ValueError(f"write_kitti_disparity: valid must have disp's shape {disp.shape}, got {valid.shape}")
        keep &= valid
    value = np.clip(np.round(np.where(keep, disp, 0) * 256.0), 1, 65535).astype(np.uint16)
    write_image(path, np.where(keep, value, 0).astype(np.uint16))


def read_disparity(path: PathLike) -> Tuple[np.ndarray, np.ndarray]:
    """Reads a ground-truth disparity: ``.pfm`` (Middlebury, Scene Flow) or a KITTI 16-bit ``.png``.

    Args:
        path: The file; the format is taken from the extension.

    Returns:
        tuple: ``disp`` ``float32`` ``[H, W]`` (a colour PFM's first channel) and ``valid`` ``bool``
        ``[H, W]``: finite for PFM (Middlebury stores ``inf`` where unknown), ``> 0`` for KITTI.

    Raises:
        ValueError: Another extension, or a malformed file.
    """
    extension = os.path.splitext(os.fspath(path))[1].lower()
    if extension == ".pfm":
        disp = read_pfm(path)
        disp = disp[..., 0] if disp.ndim == 3 else disp
        return disp, np.isfinite(disp)
    if extension == ".png":
        return read_kitti_disparity(path)
    raise ValueError(f"read_disparity: {os.fspath(path)!r} is neither .pfm nor a KITTI .png")


def _to_numpy(array):
    """A tensor (any device, detached) or array-like as numpy."""
    if hasattr(array, "detach"):
        return array.detach().cpu().numpy()
    return array
