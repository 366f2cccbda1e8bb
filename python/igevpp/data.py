"""Training data for ``igev train``: a folder of stereo pairs and a procedural synthetic generator.

Both datasets return what the official loaders return for training, without the file names:
``(left, right, disp, valid)`` with ``left``/``right`` ``[3, H, W]`` float32 in ``[0, 255]``,
``disp`` ``[1, H, W]`` float32 (left-view disparity in pixels) and ``valid`` ``[H, W]`` float32
(1 where the ground truth is usable). Disparities that are not valid are set to 0, so no NaN or
infinity reaches the loss.
"""

import math
import os
from typing import List, Optional, Sequence, Tuple

import torch
import torch.nn.functional as F
from torch.utils.data import Dataset

from . import io as _io
from .extras import require

DISPARITY_EXTENSIONS = (".pfm", ".png")
MAX_VALID_DISP = 1024.0  # the official loaders' ``valid = |disp| < 1024`` for dense ground truth


def read_image(path: str) -> torch.Tensor:
    """An image as ``[3, H, W]`` float32 in ``[0, 255]`` (:func:`igevpp.io.read_image`: grey is
    repeated, alpha dropped)."""
    return torch.tensor(_io.read_image(path)).permute(2, 0, 1).float().contiguous()


def read_disparity(path: str) -> Tuple[torch.Tensor, torch.Tensor]:
    """A disparity map and its validity, ``[H, W]`` float32 each.

    ``.pfm``: dense, valid where ``|disp| < 1024`` as the official dense loaders (this also rejects
    NaN and infinity); a colour PFM gives its first channel, as the official reader. ``.png``: a KITTI
    16-bit disparity PNG, valid where non-zero. Invalid disparities are set to 0.
    """
    if os.path.splitext(path)[1].lower() == ".png":
        disp, valid = (torch.tensor(a) for a in _io.read_kitti_disparity(path))
    else:
        disp = torch.tensor(_io.read_pfm(path)).float()
        if disp.dim() == 3:
            disp = disp[..., 0]
        valid = disp.abs() < MAX_VALID_DISP
    return torch.where(valid, disp, torch.zeros_like(disp)).contiguous(), valid.float()


def image_extensions() -> Tuple[str, ...]:
    """The file extensions of every image format Pillow opens, ``.png`` first (it wins over another format of
    the same name); ``.pfm`` left out, as PFM files here are disparities."""
    image_module = require("PIL.Image", "reading folder datasets")
    image_module.init()  # registers every plugin, not only the common ones
    opened = sorted(ext for ext, kind in image_module.registered_extensions().items()
                    if kind in image_module.OPEN and ext != ".pfm")
    return (".png",) + tuple(ext for ext in opened if ext != ".png")


def _stems(folder: str, extensions: Sequence[str]) -> dict:
    """``{name: path}`` of the files in ``folder`` with one of ``extensions`` (earlier ones win)."""
    if not os.path.isdir(folder):
        raise FileNotFoundError(f"FolderStereo: no folder {folder}")
    found, names = {}, sorted(os.listdir(folder))
    for extension in extensions:
        for name in names:
            stem, ext = os.path.splitext(name)
            if ext.lower() == extension:
                found.setdefault(stem, os.path.join(folder, name))
    return found


def _random_crop_offsets(height: int, width: int, crop: Sequence[int], what: str) -> Tuple[int, int]:
    """Top-left corner of a uniformly random ``crop = (h, w)`` window (torch's RNG)."""
    crop_h, crop_w = crop
    if height < crop_h or width < crop_w:
        raise ValueError(f"{what} is {height}x{width}, smaller than the crop {crop_h}x{crop_w}")
    y0 = int(torch.randint(height - crop_h + 1, ()))
    x0 = int(torch.randint(width - crop_w + 1, ()))
    return y0, x0


class FolderStereo(Dataset):
    """Stereo pairs with ground truth in a folder, matched by file name::

        root/left/NAME.png    left image (8-bit grey, RGB or RGBA; .jpg or any format Pillow reads)
        root/right/NAME.png   right image, same size (any format Pillow reads)
        root/disp/NAME.pfm    left-view disparity in pixels, same size (or NAME.png: KITTI 16-bit)

    Every ``NAME`` must be in all three folders (a disparity ``.pfm`` is preferred to a ``.png`` of
    the same name). See :func:`read_disparity` for what counts as valid. Samples are randomly cropped to ``crop_size`` (the
    same window in the three maps) with torch's RNG, which the ``DataLoader`` seeds per worker.

    Args:
        root: The folder holding ``left/``, ``right/`` and ``disp/``.
        crop_size: ``(height, width)`` of the random crop, or ``None`` for whole images.
    """

    def __init__(self, root: str, crop_size: Optional[Sequence[int]] = None):
        self.root, self.crop_size = root, None if crop_size is None else tuple(crop_size)
        extensions = image_extensions()
        lefts = _stems(os.path.join(root, "left"), extensions)
        rights = _stems(os.path.join(root, "right"), extensions)
        disps = _stems(os.path.join(root, "disp"), DISPARITY_EXTENSIONS)
        names = sorted(set(lefts) | set(rights) | set(disps))
        incomplete = [n for n in names if not (n in lefts and n in rights and n in disps)]
        if incomplete:
            shown = ", ".join(incomplete[:5]) + (" ..." if len(incomplete) > 5 else "")
            raise ValueError(f"FolderStereo: {len(incomplete)} name(s) in {root} lack a left image, right image or "
                             f"disp .pfm/.png: {shown}")
        if not names:
            raise ValueError(f"FolderStereo: no samples in {root} (expected left/*.png, right/*.png (or any image "
                             f"format Pillow reads), disp/*.pfm)")
        self.samples: List[Tuple[str, str, str]] = [(lefts[n], rights[n], disps[n]) for n in names]

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int):
        left_path, right_path, disp_path = self.samples[index]
        left, right = read_image(left_path), read_image(right_path)
        disp, valid = read_disparity(disp_path)
        if left.shape != right.shape or left.shape[1:] != disp.shape:
            raise ValueError(f"FolderStereo: sizes differ: {left_path} {tuple(left.shape[1:])}, {right_path} "
                             f"{tuple(right.shape[1:])}, {disp_path} {tuple(disp.shape)}")
        if self.crop_size is not None:
            y0, x0 = _random_crop_offsets(*disp.shape, self.crop_size, left_path)
            window = (slice(y0, y0 + self.crop_size[0]), slice(x0, x0 + self.crop_size[1]))
            left, right = left[(slice(None),) + window], right[(slice(None),) + window]
            disp, valid = disp[window], valid[window]
        return left.contiguous(), right.contiguous(), disp.unsqueeze(0).contiguous(), valid.contiguous()


class SyntheticStereo(Dataset):
    """Procedural stereo pairs with exact ground truth: random textured fronto-parallel layers.

    Each sample is a full-frame background plus ``layers`` random shapes (ellipses and rotated
    rectangles), each at one disparity. Layers are painted far to near (increasing disparity), so a
    nearer layer occludes a farther one in both views. The left view samples every layer's texture
    and shape at the pixel ``x``; the right view at ``x + d`` for the layer's disparity ``d`` (the
    scene point seen at ``x`` in the left image is at ``x - d`` in the right one; a sub-pixel ``d``
    interpolates the texture linearly). The ground truth is the disparity of the nearest layer at each
    left pixel, valid everywhere (including pixels the right view does not see, as in Scene Flow).

    Samples are a function of ``(seed, index)`` only, so they are repeatable and any process or
    worker draws the same sample for an index.

    Args:
        size: ``(height, width)`` of the images.
        length: Number of samples (the epoch length).
        max_disp: Largest disparity in pixels; the background takes ``[0, max_disp / 4]``, the shapes
            ``[background, max_disp]``.
        layers: ``(fewest, most)`` shapes in front of the background.
        noise: Standard deviation of the independent pixel noise added to each view (``[0, 255]``
            scale), so the views never match exactly.
        seed: Seed of the whole collection.
    """

    def __init__(self, size: Sequence[int] = (256, 768), length: int = 1000, max_disp: float = 64.0,
                 layers: Sequence[int] = (3, 8), noise: float = 2.0, seed: int = 0):
        height, width = (int(s) for s in size)
        if height < 8 or width < 8:
            raise ValueError(f"SyntheticStereo: size must be at least 8x8, got {height}x{width}")
        if length < 1:
            raise ValueError(f"SyntheticStereo: length must be >= 1, got {length}")
        if not max_disp > 0:
            raise ValueError(f"SyntheticStereo: max_disp must be > 0, got {max_disp}")
        if len(layers) != 2 or not 0 <= layers[0] <= layers[1]:
            raise ValueError(f"SyntheticStereo: layers must be (fewest, most) with 0 <= fewest <= most, got {layers}")
        self.height, self.width, self.length = height, width, int(length)
        self.max_disp, self.layers, self.noise, self.seed = float(max_disp), tuple(layers), float(noise), int(seed)

    def __len__(self) -> int:
        return self.length

    def _texture(self, generator: torch.Generator, width: int) -> torch.Tensor:
        """A ``[3, H, width]`` colour texture: a random colour plus value noise over several scales."""
        height = self.height
        texture = torch.rand(3, 1, 1, generator=generator) * 160 + 48
        contrast = float(torch.rand((), generator=generator)) * 0.8 + 0.4
        for cell, amplitude in ((32, 48.0), (8, 40.0), (2, 32.0), (1, 16.0)):
            coarse = torch.rand(1, 3, height // cell + 2, width // cell + 2, generator=generator) * 2 - 1
            texture = texture + contrast * amplitude * F.interpolate(
                coarse, size=(height, width), mode="bilinear", align_corners=False)[0]
        return texture

    def _shape_mask(self, generator: torch.Generator, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Inside-test of a random ellipse or rotated rectangle at continuous coordinates ``x``, ``y``."""
        height, width = self.height, self.width
        cx = float(torch.rand((), generator=generator)) * width
        cy = float(torch.rand((), generator=generator)) * height
        half_w = (float(torch.rand((), generator=generator)) * 0.35 + 0.05) * width
        half_h = (float(torch.rand((), generator=generator)) * 0.35 + 0.05) * height
        angle = float(torch.rand((), generator=generator)) * math.pi
        u = (x - cx) * math.cos(angle) + (y - cy) * math.sin(angle)
        v = -(x - cx) * math.sin(angle) + (y - cy) * math.cos(angle)
        if float(torch.rand((), generator=generator)) < 0.5:
            return (u / half_w) ** 2 + (v / half_h) ** 2 <= 1.0
        return (u.abs() <= half_w) & (v.abs() <= half_h)

    def __getitem__(self, index: int):
        if not 0 <= index < self.length:
            raise IndexError(f"SyntheticStereo: index {index} out of range [0, {self.length})")
        generator = torch.Generator().manual_seed(self.seed * 1_000_003 + index)
        height, width = self.height, self.width
        margin = int(math.ceil(self.max_disp)) + 2  # the right view samples textures up to x + max_disp
        y = torch.arange(height, dtype=torch.float32).view(height, 1).expand(height, width)
        x = torch.arange(width, dtype=torch.float32).view(1, width).expand(height, width)

        count = int(torch.randint(self.layers[0], self.layers[1] + 1, (), generator=generator))
        background = float(torch.rand((), generator=generator)) * self.max_disp / 4
        disps = sorted([background + float(torch.rand((), generator=generator)) * (self.max_disp - background)
                        for _ in range(count)])
        left = right = None
        disp = torch.full((height, width), background)
        for layer, d in enumerate([background] + disps):
            texture = self._texture(generator, width + margin)
            shift, frac = int(math.floor(d)), d - math.floor(d)
            seen_left = texture[:, :, :width]
            seen_right = (1 - frac) * texture[:, :, shift:shift + width] + frac * texture[:, :, shift + 1:shift + 1 + width]
            if layer == 0:
                left, right = seen_left, seen_right
                continue
            state = generator.get_state()  # the same shape in both views
            in_left = self._shape_mask(generator, x, y)
            generator.set_state(state)
            in_right = self._shape_mask(generator, x + d, y)
            left = torch.where(in_left, seen_left, left)
            right = torch.where(in_right, seen_right, right)
            disp = torch.where(in_left, torch.tensor(d), disp)

        left = left + self.noise * torch.randn(left.shape, generator=generator)
        right = right + self.noise * torch.randn(right.shape, generator=generator)
        return (left.clamp(0, 255).contiguous(), right.clamp(0, 255).contiguous(), disp.unsqueeze(0),
                torch.ones(height, width))
