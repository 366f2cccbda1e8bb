"""Reading and writing stereo data: PFM, PNG (a small codec of our own), KITTI disparity PNGs, and
disparity colourisation.

Only numpy and the standard library (``zlib``, ``struct``) are used; PNG needs no Pillow. Pillow,
when installed, is used for JPEG and other formats in :func:`read_image` only.

Conventions: images are ``uint8`` arrays ``[H, W, 3]`` (what the official data loaders feed the
networks, as ``float`` 0..255 after ``permute(2, 0, 1)``); disparities are ``float32`` ``[H, W]``,
top row first.
"""

import os
import re
import struct
import zlib
from typing import Optional, Tuple, Union

import numpy as np

PathLike = Union[str, os.PathLike]

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# colour type -> samples per pixel
_PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}
_PNG_DEPTHS = {0: (1, 2, 4, 8, 16), 2: (8, 16), 3: (1, 2, 4, 8), 4: (8, 16), 6: (8, 16)}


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


# ---------------------------------------------------------------------------------------------- PNG

def _png_chunks(data: bytes, source: str):
    if not data.startswith(_PNG_SIGNATURE):
        raise ValueError(f"read_png: {source} is not a PNG file")
    pos = len(_PNG_SIGNATURE)
    while pos + 8 <= len(data):
        length, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + length]
        crc = data[pos + 8 + length:pos + 12 + length]
        if len(body) != length or len(crc) != 4:
            raise ValueError(f"read_png: {source} is truncated in a {kind!r} chunk")
        if struct.unpack(">I", crc)[0] != zlib.crc32(kind + body):
            raise ValueError(f"read_png: {source} has a bad CRC in its {kind!r} chunk")
        yield kind, body
        if kind == b"IEND":
            return
        pos += 12 + length
    raise ValueError(f"read_png: {source} ends without an IEND chunk")


def _unfilter(raw: np.ndarray, height: int, stride: int, bpp: int) -> np.ndarray:
    """Undoes the PNG row filters (None, Sub, Up, Average, Paeth).

    Each filtered byte depends on its left, upper and upper-left neighbours, so the bytes are
    reconstructed one anti-diagonal of "pixels" (``bpp`` bytes) at a time, vectorised over all rows:
    ``units + height`` numpy steps instead of one Python step per byte.

    Args:
        raw: The inflated image data, ``height * (1 + stride)`` bytes (a filter type byte per row).
        height: Rows.
        stride: Bytes per row (without the filter type byte).
        bpp: Bytes per complete pixel (1 for bit depths below 8).

    Returns:
        np.ndarray: ``uint8`` ``[height, stride]``.
    """
    rows = raw.reshape(height, 1 + stride)
    types = rows[:, 0].astype(np.int32)
    if types.max(initial=0) > 4:
        raise ValueError(f"read_png: unknown filter type {types.max()} (PNG defines 0-4)")
    units = stride // bpp
    filtered = rows[:, 1:].reshape(height, units, bpp)
    if not types.any():
        return filtered.reshape(height, stride).copy()
    # Skewed layout: pixel (y, x) lives at [y + 1, x + y + 1]; row 0 and the cells left of each row
    # stay zero, which is what the filters read outside the image.
    rows_ix = np.arange(height)[:, None]
    skew = rows_ix + np.arange(units)[None, :] + 1
    data = np.zeros((height + 1, units + height + 1, bpp), np.int16)
    data[rows_ix + 1, skew] = filtered
    out = np.zeros_like(data)
    masks = [np.broadcast_to((types == k)[:, None], (height, bpp)) for k in (1, 2, 3, 4)]
    used = [bool(m.any()) for m in masks]
    for j in range(1, units + height):
        lo, hi = max(0, j - units), min(height, j)  # rows y with 0 <= x = j - 1 - y < units
        a = out[lo + 1:hi + 1, j - 1]  # left
        b = out[lo:hi, j - 1]  # up
        c = out[lo:hi, j - 2]  # up-left (column -1 is zero too when j = 1)
        value = data[lo + 1:hi + 1, j].copy()
        if used[0]:
            value += np.where(masks[0][lo:hi], a, 0)
        if used[1]:
            value += np.where(masks[1][lo:hi], b, 0)
        if used[2]:
            value += np.where(masks[2][lo:hi], (a + b) >> 1, 0)
        if used[3]:
            pa, pb, pc = np.abs(b - c), np.abs(a - c), np.abs(a + b - 2 * c)
            paeth = np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, c))
            value += np.where(masks[3][lo:hi], paeth, 0)
        out[lo + 1:hi + 1, j] = value & 0xFF
    return out[rows_ix + 1, skew].reshape(height, stride).astype(np.uint8)


def read_png(path: PathLike) -> np.ndarray:
    """Reads a non-interlaced PNG: grayscale (1-16 bit), gray+alpha, RGB, RGBA (8/16 bit), palette.

    Args:
        path: The ``.png`` file.

    Returns:
        np.ndarray: ``[H, W]`` (gray), ``[H, W, 2]`` (gray+alpha), ``[H, W, 3]`` (RGB, palette) or
        ``[H, W, 4]`` (RGBA, palette with transparency); ``uint16`` for 16-bit files, else ``uint8``.
        Gray below 8 bits is scaled to 0..255; palette images are expanded to their colours.

    Raises:
        ValueError: ``path`` is not a PNG, is corrupt, or is interlaced (not supported).
    """
    source = repr(os.fspath(path))
    with open(path, "rb") as f:
        data = f.read()
    header, palette, alpha, idat = None, None, None, []
    for kind, body in _png_chunks(data, source):
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"PLTE":
            palette = np.frombuffer(body, np.uint8).reshape(-1, 3)
        elif kind == b"tRNS":
            alpha = np.frombuffer(body, np.uint8)
        elif kind == b"IDAT":
            idat.append(body)
    if header is None or not idat:
        raise ValueError(f"read_png: {source} lacks an IHDR or IDAT chunk")
    width, height, depth, color, _, _, interlace = header
    if color not in _PNG_CHANNELS or depth not in _PNG_DEPTHS[color]:
        raise ValueError(f"read_png: {source} has an invalid colour type {color} / bit depth {depth}")
    if interlace:
        raise ValueError(f"read_png: {source} is interlaced (Adam7), which this reader does not support")
    channels = _PNG_CHANNELS[color]
    stride = (width * channels * depth + 7) // 8
    raw = np.frombuffer(zlib.decompress(b"".join(idat)), np.uint8)
    if raw.size != height * (stride + 1):
        raise ValueError(f"read_png: {source} holds {raw.size} bytes of image data, expected "
                         f"{height * (stride + 1)} for {width}x{height}")
    bytes_ = _unfilter(raw, height, stride, max(1, channels * depth // 8))

    if depth == 16:
        image = bytes_.view(">u2").astype(np.uint16).reshape(height, width, channels)
    elif depth == 8:
        image = bytes_.reshape(height, width, channels)
    else:  # 1, 2, 4 bits: gray or palette, one sample per pixel
        bits = np.unpackbits(bytes_, axis=1).reshape(height, -1, depth)
        weights = (1 << np.arange(depth - 1, -1, -1)).astype(np.uint8)
        image = (bits * weights).sum(axis=2, dtype=np.uint8)[:, :width, None]
        if color == 0:
            image = image * np.uint8(255 // ((1 << depth) - 1))
    if color == 3:
        if palette is None:
            raise ValueError(f"read_png: {source} is a palette image without a PLTE chunk")
        index = image[..., 0]
        if index.max(initial=0) >= len(palette):
            raise ValueError(f"read_png: {source} indexes past its {len(palette)}-entry palette")
        if alpha is not None:
            table = np.full(len(palette), 255, np.uint8)
            table[:len(alpha)] = alpha[:len(palette)]
            return np.concatenate([palette[index], table[index][..., None]], axis=2)
        return palette[index]
    return image[..., 0] if channels == 1 else image


def _png_chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def write_png(path: PathLike, array, compression: int = 6) -> None:
    """Writes a PNG (every row with the Up filter, deflate at ``compression``).

    Args:
        path: Where to write.
        array: ``uint8`` or ``uint16`` ``[H, W]`` / ``[H, W, 1]`` (gray), ``[H, W, 2]`` (gray+alpha),
            ``[H, W, 3]`` (RGB) or ``[H, W, 4]`` (RGBA); a numpy array or a tensor. Bool arrays are
            written as 8-bit 0/255.
        compression: zlib level, 0-9.

    Raises:
        ValueError, TypeError: ``array`` has another shape or dtype.
    """
    array = np.asarray(_to_numpy(array))
    if array.dtype == np.bool_:
        array = array.astype(np.uint8) * np.uint8(255)
    if array.dtype not in (np.uint8, np.uint16):
        raise TypeError(f"write_png: array must be uint8 or uint16, got {array.dtype}")
    if array.ndim == 2:
        array = array[..., None]
    if array.ndim != 3 or array.shape[2] not in (1, 2, 3, 4) or 0 in array.shape:
        raise ValueError(f"write_png: array must be [H, W] or [H, W, C] with C in 1-4, got shape {array.shape}")
    height, width, channels = array.shape
    color = {1: 0, 2: 4, 3: 2, 4: 6}[channels]
    depth = 16 if array.dtype == np.uint16 else 8
    rows = np.ascontiguousarray(array, dtype=">u2" if depth == 16 else np.uint8).view(np.uint8).reshape(height, -1)
    up = np.diff(rows, axis=0, prepend=np.zeros((1, rows.shape[1]), np.uint8))  # uint8 arithmetic wraps mod 256
    filtered = np.concatenate([np.full((height, 1), 2, np.uint8), up], axis=1)
    ihdr = struct.pack(">IIBBBBB", width, height, depth, color, 0, 0, 0)
    with open(path, "wb") as f:
        f.write(_PNG_SIGNATURE + _png_chunk(b"IHDR", ihdr)
                + _png_chunk(b"IDAT", zlib.compress(filtered.tobytes(), compression)) + _png_chunk(b"IEND", b""))


# ------------------------------------------------------------------------------------------- images

def read_image(path: PathLike) -> np.ndarray:
    """Reads a stereo image as the official loaders do: ``uint8`` RGB, alpha dropped, gray tiled.

    PNG goes through :func:`read_png` (16-bit samples keep their high byte); other formats (JPEG, ...)
    need Pillow.

    Args:
        path: The image file.

    Returns:
        np.ndarray: ``uint8`` ``[H, W, 3]``.

    Raises:
        ValueError: The file is not PNG and Pillow is not installed, or it cannot be decoded.
    """
    with open(path, "rb") as f:
        is_png = f.read(len(_PNG_SIGNATURE)) == _PNG_SIGNATURE
    if is_png:
        image = read_png(path)
        if image.dtype == np.uint16:
            image = (image >> 8).astype(np.uint8)
    else:
        try:
            from PIL import Image
        except ImportError:
            raise ValueError(f"read_image: {os.fspath(path)!r} is not a PNG; other formats need Pillow "
                             f"(pip install pillow), which is not installed") from None
        with Image.open(path) as pil:
            image = np.asarray(pil.convert("RGB"))
    if image.ndim == 2:
        image = image[..., None]
    if image.shape[2] in (1, 2):  # gray (+ alpha)
        image = np.repeat(image[..., :1], 3, axis=2)
    return np.ascontiguousarray(image[..., :3])


# -------------------------------------------------------------------------------- KITTI disparities

def read_kitti_disparity(path: PathLike) -> Tuple[np.ndarray, np.ndarray]:
    """Reads a KITTI disparity PNG (16-bit gray, disparity = value / 256, 0 = no ground truth).

    Args:
        path: e.g. ``training/disp_occ_0/000000_10.png``.

    Returns:
        tuple: ``disp`` ``float32`` ``[H, W]`` and ``valid`` ``bool`` ``[H, W]`` (``disp > 0``).

    Raises:
        ValueError: The file is not a 16-bit single-channel PNG.
    """
    value = read_png(path)
    if value.dtype != np.uint16 or value.ndim != 2:
        raise ValueError(f"read_kitti_disparity: {os.fspath(path)!r} must be a 16-bit grayscale PNG, got "
                         f"{value.dtype} with shape {value.shape}")
    disp = value.astype(np.float32) / 256.0
    return disp, disp > 0


def write_kitti_disparity(path: PathLike, disp, valid=None) -> None:
    """Writes a KITTI disparity PNG: ``round(disp * 256)`` as 16-bit gray, 0 where invalid.

    Args:
        path: Where to write.
        disp: ``[H, W]`` disparities (numpy or tensor); values are clipped to ``[1/256, 65535/256]``
            where valid, so a valid pixel never reads back as invalid.
        valid: Optional ``[H, W]`` bool mask; pixels outside it, non-finite or ``<= 0`` are stored as 0.

    Raises:
        ValueError: ``disp`` is not ``[H, W]`` or ``valid`` has another shape.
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
    write_png(path, np.where(keep, value, 0).astype(np.uint16))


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


# ----------------------------------------------------------------------------------- colourisation

# A turbo-like rainbow, dark blue -> cyan -> green -> yellow -> red -> dark red, as (position, RGB)
# control points, interpolated linearly into a 256-entry table.
_COLORMAP_POINTS = np.array([
    (0.00, 48, 18, 59), (0.10, 68, 76, 192), (0.20, 66, 129, 247), (0.30, 36, 183, 233),
    (0.40, 26, 228, 182), (0.50, 100, 253, 106), (0.60, 171, 248, 55), (0.70, 228, 208, 53),
    (0.80, 252, 148, 41), (0.90, 226, 73, 14), (1.00, 122, 4, 3),
], dtype=np.float64)
COLORMAP = np.stack([np.interp(np.linspace(0, 1, 256), _COLORMAP_POINTS[:, 0], _COLORMAP_POINTS[:, c])
                     for c in (1, 2, 3)], axis=1).round().astype(np.uint8)
"""``uint8`` ``[256, 3]``: the colour table :func:`colorize_disparity` uses (low = blue, high = red)."""


def colorize_disparity(disp, vmin: Optional[float] = None, vmax: Optional[float] = None, valid=None,
                       invalid_color: Tuple[int, int, int] = (0, 0, 0)) -> np.ndarray:
    """Colours a disparity map with :data:`COLORMAP` (near = red, far = blue).

    Args:
        disp: ``[H, W]`` (or ``[1, H, W]``, ``[1, 1, H, W]``) disparities, numpy or tensor.
        vmin, vmax: The range mapped to the ends of the table; default the minimum and maximum of the
            valid pixels (values outside are clipped).
        valid: Optional ``[H, W]`` bool mask; pixels outside it, and non-finite ones, get
            ``invalid_color``.
        invalid_color: RGB of invalid pixels.

    Returns:
        np.ndarray: ``uint8`` ``[H, W, 3]``.

    Raises:
        ValueError: ``disp`` is not one map, or ``valid`` has another shape.
    """
    disp = np.asarray(_to_numpy(disp), dtype=np.float64)
    while disp.ndim > 2 and disp.shape[0] == 1:
        disp = disp[0]
    if disp.ndim != 2:
        raise ValueError(f"colorize_disparity: disp must be one [H, W] map, got shape {disp.shape}")
    keep = np.isfinite(disp)
    if valid is not None:
        valid = np.asarray(_to_numpy(valid), dtype=bool)
        if valid.shape != disp.shape:
            raise ValueError(f"colorize_disparity: valid must have disp's shape {disp.shape}, got {valid.shape}")
        keep &= valid
    values = disp[keep]
    if vmin is None:
        vmin = float(values.min()) if values.size else 0.0
    if vmax is None:
        vmax = float(values.max()) if values.size else vmin + 1.0
    lo, hi = float(vmin), float(vmax)
    scaled = (np.where(keep, disp, lo) - lo) / max(hi - lo, 1e-12)
    index = np.clip(np.round(scaled * 255), 0, 255).astype(np.intp)
    image = COLORMAP[index]
    image[~keep] = np.asarray(invalid_color, np.uint8)
    return image


def _to_numpy(array):
    """A tensor (any device, detached) or array-like as numpy."""
    if hasattr(array, "detach"):
        return array.detach().cpu().numpy()
    return array
