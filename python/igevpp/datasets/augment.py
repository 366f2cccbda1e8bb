"""The official training augmentation (IGEV++'s ``core/utils/augmentor.py``: ``FlowAugmentor`` for
dense ground truth, ``SparseFlowAugmentor`` for sparse), on ``uint8`` ``[3, H, W]`` image tensors.

Both run, in the official order: colour jitter (:class:`Photometric`: ``torchvision.transforms.v2``'s
``ColorJitter`` and ``adjust_gamma`` on the ``uint8`` image, each step rounded as the official PIL
steps, where torchvision imports; else kornia's torchvision-compatible ``ColorJitter`` and
``RandomGamma`` on the float image, rounded back to ``uint8`` once), an eraser that fills one or two 50-99 px boxes of the right image with its mean
colour (occlusions), then a random scale and a random crop. Disparities are left-view and
horizontal, so a scale ``sx`` in width multiplies them by ``sx``.

:class:`DenseAugmentor` (the dense sets: Scene Flow, TartanAir, CREStereo, FallingThings, CARLA,
Virtual KITTI 2): brightness and contrast 0.4, hue 0.5/3.14; with probability 0.2 each view is
jittered on its own (asymmetric), else both with one draw; the scale ``2**U(lo, hi)`` is stretched
with probability 0.8 by ``2**U(-0.2, 0.2)`` per axis, never below what keeps the crop plus 8 px, and
the disparity map is resized bilinearly; the crop y-jitters the right view by up to 2 rows (imperfect
rectification). :class:`SparseAugmentor` (KITTI, Middlebury, ETH3D, Sintel, InStereo2K): brightness
and contrast 0.3, hue 0.3/3.14, always symmetric; no stretch; the scale (at least crop + 1 px)
applies with probability 0.8 (always when the image is smaller than the crop) and the ground truth
moves pixel by pixel (:func:`resize_sparse`: no invalid pixel is interpolated into a valid one); the
crop's corner is drawn up to 20 rows / 50 columns past the edges and clamped, so crops touch the
image borders more often. Neither flips (the official default, ``do_flip=False``); the official
sparse augmentor takes ``yjitter`` but does not use it, nor does this one unless
``AugmentConfig.sparse_yjitter`` asks (``igev train --sparse-yjitter``): then the right view's crop moves
by -2..2 rows as the dense one's, kept inside the image.

Where this differs from the official code, on purpose: the disparity is scaled by the resize's
actual width ratio (``round(W * sx) / W``, the ratio the bilinear resize maps by) rather than by
``sx``; :func:`resize_sparse` maps pixel centres as the image resize does (the official multiplies
coordinates by ``sx``, ``(sx - 1) / 2`` px off the images, and drops row and column 0); an
image smaller than the crop is not upscaled twice (the official dense augmentor upscales it and
then applies the random scale on top). Random numbers come from torch's global generator, so a
caller that seeds it (:class:`igevpp.datasets.TrainingSet` does, per sample) gets the same sample
again.
"""

import dataclasses
from typing import Optional, Sequence, Tuple

import torch
import torch.nn.functional as F

from ..extras import require


def _torchvision_v2():
    """``torchvision.transforms.v2``, or ``None`` where torchvision is not installed or does not import with
    this torch (its wheels must match the torch build: a CUDA torchvision fails on a CPU-only torch)."""
    try:
        from torchvision.transforms import v2
    except (ImportError, RuntimeError, OSError):
        return None
    return v2


def _kornia_augmentation():
    return require("kornia.augmentation", "the official colour augmentation (igevpp.datasets.augment) without a "
                                          "working torchvision")


def _uniform(low: float, high: float) -> float:
    return low + (high - low) * float(torch.rand(()))


def _randint(low: int, high: int) -> int:
    """A whole number in ``[low, high)``, as ``numpy.random.randint``."""
    return int(torch.randint(low, high, ()))


@dataclasses.dataclass(frozen=True)
class AugmentConfig:
    """What the official training script sets for the augmentation (its ``aug_params``).

    Attributes:
        crop_size: ``(height, width)`` of the crops (``--image_size``).
        scale_range: ``(lo, hi)``: the random scale is ``2 ** U(lo, hi)`` (``--spatial_scale``); ``None``
            scales nothing (the official IGEV++ Scene Flow stage).
        saturation: The colour jitter's saturation factor range (``--saturation_range``).
        gamma: ``(gamma_lo, gamma_hi, gain_lo, gain_hi)`` of the random gamma (``--img_gamma``; the
            default changes nothing).
        yjitter: Shift the right view's crop by up to 2 rows (not ``--noyjitter``; dense only, as officially).
        sparse_yjitter: The same for the sparse augmentor (KITTI, Middlebury, ETH3D, Sintel, InStereo2K).
            Off by default: the official ``SparseFlowAugmentor`` takes ``yjitter`` but never applies it.
    """

    crop_size: Tuple[int, int]
    scale_range: Optional[Tuple[float, float]] = (-0.4, 0.8)
    saturation: Tuple[float, float] = (0.0, 1.4)
    gamma: Tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    yjitter: bool = True
    sparse_yjitter: bool = False

    def __post_init__(self):
        if len(self.crop_size) != 2 or min(self.crop_size) < 1:
            raise ValueError(f"AugmentConfig: crop_size must be (height, width) >= 1, got {self.crop_size}")
        if self.scale_range is not None and not (len(self.scale_range) == 2
                                                 and self.scale_range[0] <= self.scale_range[1]):
            raise ValueError(f"AugmentConfig: scale_range must be (lo, hi) with lo <= hi, or None, got "
                             f"{self.scale_range}")
        if len(self.saturation) != 2 or len(self.gamma) != 4:
            raise ValueError(f"AugmentConfig: saturation must be (lo, hi) and gamma (gamma_lo, gamma_hi, gain_lo, "
                             f"gain_hi), got {self.saturation} and {self.gamma}")


class Photometric:
    """Colour jitter then gamma on ``uint8`` ``[3, H, W]`` images (the official ``photo_aug``:
    ``Compose([ColorJitter(...), AdjustGamma(...)])``).

    With torchvision (:attr:`library` ``"torchvision"``): ``torchvision.transforms.v2.ColorJitter`` on the
    ``uint8`` image (the four adjustments in a random order, each rounded to ``uint8``, as torchvision's PIL
    path the official takes), then ``adjust_gamma`` with gamma and gain drawn uniformly, as the official
    ``AdjustGamma``. Without a torchvision that imports (``"kornia"``; the ``datasets`` extra): kornia's
    ``ColorJitter`` and ``RandomGamma`` on the float image, rounded once. Both draw from torch's global
    generator, so a seeded caller gets the same sample again (the library fixed per installation).

    Args:
        brightness, contrast: Factor ranges ``[1 - b, 1 + b]``.
        saturation: Factor range ``(lo, hi)``.
        hue: Shift range ``[-hue, hue]`` (fractions of a turn).
        gamma: ``(gamma_lo, gamma_hi, gain_lo, gain_hi)``.
    """

    def __init__(self, brightness: float, contrast: float, saturation: Sequence[float], hue: float,
                 gamma: Sequence[float]):
        v2 = _torchvision_v2()
        self.library = "kornia" if v2 is None else "torchvision"
        self.gamma_range = tuple(gamma)
        if v2 is not None:
            self.jitter = v2.ColorJitter(brightness, contrast, tuple(saturation), hue)
            self.adjust_gamma = v2.functional.adjust_gamma
            return
        augmentation = _kornia_augmentation()
        self.jitter = augmentation.ColorJitter(brightness, contrast, tuple(saturation), hue, p=1.0, keepdim=True)
        self.gamma = augmentation.RandomGamma(gamma=self.gamma_range[:2], gain=self.gamma_range[2:], p=1.0,
                                              keepdim=True)

    def __call__(self, image: torch.Tensor) -> torch.Tensor:
        if self.library == "torchvision":
            jittered = self.jitter(image)
            gamma, gain = _uniform(*self.gamma_range[:2]), _uniform(*self.gamma_range[2:])
            return self.adjust_gamma(jittered, gamma, gain)
        out = self.gamma(self.jitter(image.float() / 255.0))
        return (out * 255.0).round().clamp(0, 255).to(torch.uint8)

    def both(self, left: torch.Tensor, right: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """One draw for both views: jitters them stacked one above the other, as the official (so the
        contrast blends both towards their joint mean)."""
        stacked = self(torch.cat([left, right], dim=1))
        return stacked[:, :left.shape[1]], stacked[:, left.shape[1]:]


def erase(right: torch.Tensor, probability: float = 0.5, sizes: Tuple[int, int] = (50, 100)) -> torch.Tensor:
    """The official occlusion augmentation: with ``probability``, fills 1 or 2 boxes of
    ``U[sizes)`` x ``U[sizes)`` px at uniform corners (clipped at the borders) with the image's mean
    colour (truncated to ``uint8``, as the official assignment).

    Args:
        right: ``uint8`` ``[3, H, W]`` (not modified).

    Returns:
        torch.Tensor: The erased copy.
    """
    if float(torch.rand(())) >= probability:
        return right
    right = right.clone()
    height, width = right.shape[1:]
    mean = right.double().mean(dim=(1, 2)).to(torch.uint8)[:, None, None]
    for _ in range(_randint(1, 3)):
        x0, y0 = _randint(0, width), _randint(0, height)
        dx, dy = _randint(*sizes), _randint(*sizes)
        right[:, y0:y0 + dy, x0:x0 + dx] = mean
    return right


def resize_image(image: torch.Tensor, size: Tuple[int, int]) -> torch.Tensor:
    """Bilinear resize of a ``uint8`` ``[3, H, W]`` image to ``size = (h, w)`` (pixel centres mapped
    as OpenCV's ``INTER_LINEAR``, no antialiasing), rounded back to ``uint8``."""
    out = F.interpolate(image[None].float(), size=size, mode="bilinear", align_corners=False)[0]
    return out.round().clamp(0, 255).to(torch.uint8)


def resize_dense(disp: torch.Tensor, size: Tuple[int, int]) -> torch.Tensor:
    """Bilinear resize of a dense ``[H, W]`` disparity map, its values scaled by the width ratio."""
    out = F.interpolate(disp[None, None], size=size, mode="bilinear", align_corners=False)[0, 0]
    return out * (size[1] / disp.shape[1])


def resize_sparse(disp: torch.Tensor, valid: torch.Tensor, size: Tuple[int, int]) -> Tuple[torch.Tensor, torch.Tensor]:
    """Resizes sparse ground truth without interpolating: each valid pixel moves to the target pixel
    nearest to its centre's image (``x' = (x + 0.5) * w / W - 0.5``, likewise ``y'``) with its
    disparity times ``w / W``. Where several land on one pixel (downscaling), the last in raster order
    wins, as in the official numpy assignment. Every other target pixel is invalid (0).

    Args:
        disp: ``float32`` ``[H, W]``.
        valid: ``bool`` ``[H, W]``.
        size: ``(h, w)`` of the result.

    Returns:
        tuple: ``disp`` ``float32`` ``[h, w]`` and ``valid`` ``bool`` ``[h, w]``.
    """
    height, width = disp.shape
    new_h, new_w = size
    ys, xs = torch.nonzero(valid, as_tuple=True)  # raster order
    x = torch.round((xs + 0.5) * (new_w / width) - 0.5).long()
    y = torch.round((ys + 0.5) * (new_h / height) - 0.5).long()
    inside = (x >= 0) & (x < new_w) & (y >= 0) & (y < new_h)
    target = (y * new_w + x)[inside]
    values = disp[ys, xs][inside] * (new_w / width)
    last = torch.full((new_h * new_w,), -1, dtype=torch.long).scatter_reduce(
        0, target, torch.arange(target.numel()), reduce="amax")
    hit = last >= 0
    out = torch.zeros(new_h * new_w, dtype=disp.dtype)
    out[hit] = values[last[hit]]
    return out.view(new_h, new_w), hit.view(new_h, new_w)


def _scaled_size(height: int, width: int, scale_x: float, scale_y: float) -> Tuple[int, int]:
    return int(round(height * scale_y)), int(round(width * scale_x))


def _check_fits(what: str, height: int, width: int, crop: Tuple[int, int], margin: int) -> None:
    if height < crop[0] + margin or width < crop[1] + margin:
        raise ValueError(f"{what}: the image is {height}x{width} here, the crop {crop[0]}x{crop[1]} needs at least "
                         f"{crop[0] + margin}x{crop[1] + margin}")


class DenseAugmentor:
    """The official ``FlowAugmentor`` (see the module docstring).

    Args:
        config: The crop, scale, colour and y-jitter settings.
    """

    asymmetric_probability = 0.2
    stretch_probability = 0.8
    max_stretch = 0.2
    scale_margin = 8  # the smallest scale keeps crop + 8 px

    def __init__(self, config: AugmentConfig):
        self.config = config
        self.photometric = Photometric(0.4, 0.4, config.saturation, 0.5 / 3.14, config.gamma)

    def __call__(self, left: torch.Tensor, right: torch.Tensor, disp: torch.Tensor):
        """Augments one sample.

        Args:
            left, right: ``uint8`` ``[3, H, W]``.
            disp: ``float32`` ``[H, W]`` (values as read; the caller decides validity afterwards).

        Returns:
            tuple: ``left``, ``right`` ``uint8`` ``[3, h, w]`` and ``disp`` ``[h, w]`` for the crop ``(h, w)``.
        """
        left, right = self.colour(left, right)
        return self.spatial(left, erase(right), disp)

    def colour(self, left: torch.Tensor, right: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """The colour jitter: each view on its own with probability 0.2, else both with one draw."""
        if float(torch.rand(())) < self.asymmetric_probability:
            return self.photometric(left), self.photometric(right)
        return self.photometric.both(left, right)

    def spatial(self, left: torch.Tensor, right: torch.Tensor, disp: torch.Tensor):
        """The random scale (with stretch) and the crop with y-jitter; arguments and results as
        :meth:`__call__`."""
        crop_h, crop_w = self.config.crop_size
        height, width = disp.shape
        if self.config.scale_range is not None:
            smallest = max((crop_h + self.scale_margin) / height, (crop_w + self.scale_margin) / width)
            scale_x = scale_y = 2 ** _uniform(*self.config.scale_range)
            if float(torch.rand(())) < self.stretch_probability:
                scale_x *= 2 ** _uniform(-self.max_stretch, self.max_stretch)
                scale_y *= 2 ** _uniform(-self.max_stretch, self.max_stretch)
            size = _scaled_size(height, width, max(scale_x, smallest), max(scale_y, smallest))
            left, right, disp = resize_image(left, size), resize_image(right, size), resize_dense(disp, size)
            height, width = size
        if self.config.yjitter:  # the official draws the corner 2 px inside and moves the right view by -2..2 rows
            _check_fits("DenseAugmentor", height, width, self.config.crop_size, 5)
            y0, x0 = _randint(2, height - crop_h - 2), _randint(2, width - crop_w - 2)
            y1 = y0 + _randint(-2, 3)
        else:
            _check_fits("DenseAugmentor", height, width, self.config.crop_size, 1)
            y0, x0 = _randint(0, height - crop_h), _randint(0, width - crop_w)
            y1 = y0
        columns = slice(x0, x0 + crop_w)
        return (left[:, y0:y0 + crop_h, columns].contiguous(), right[:, y1:y1 + crop_h, columns].contiguous(),
                disp[y0:y0 + crop_h, columns].contiguous())


class SparseAugmentor:
    """The official ``SparseFlowAugmentor`` (see the module docstring).

    Args:
        config: The crop, scale and colour settings (``yjitter`` is not used, as in the official;
            ``sparse_yjitter`` moves the right view's crop by -2..2 rows).
    """

    scale_probability = 0.8
    scale_margin = 1  # the smallest scale keeps crop + 1 px
    crop_overhang = (20, 50)  # rows, columns the crop corner may be drawn past the far (rows) or both (columns) edges

    def __init__(self, config: AugmentConfig):
        self.config = config
        self.photometric = Photometric(0.3, 0.3, config.saturation, 0.3 / 3.14, config.gamma)

    def __call__(self, left: torch.Tensor, right: torch.Tensor, disp: torch.Tensor, valid: torch.Tensor):
        """Augments one sample.

        Args:
            left, right: ``uint8`` ``[3, H, W]``.
            disp: ``float32`` ``[H, W]``.
            valid: ``bool`` ``[H, W]``.

        Returns:
            tuple: ``left``, ``right`` ``uint8`` ``[3, h, w]``, ``disp`` ``[h, w]`` and ``valid`` ``bool``
            ``[h, w]`` for the crop ``(h, w)``.
        """
        left, right = self.colour(left, right)
        return self.spatial(left, erase(right), disp, valid)

    def colour(self, left: torch.Tensor, right: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """The colour jitter, both views with one draw (the official sparse augmentor has no asymmetric one)."""
        return self.photometric.both(left, right)

    def spatial(self, left: torch.Tensor, right: torch.Tensor, disp: torch.Tensor, valid: torch.Tensor):
        """The random scale and the crop; arguments and results as :meth:`__call__`."""
        crop_h, crop_w = self.config.crop_size
        height, width = disp.shape
        if self.config.scale_range is not None:
            smallest = max((crop_h + self.scale_margin) / height, (crop_w + self.scale_margin) / width)
            scale = max(2 ** _uniform(*self.config.scale_range), smallest)
            if float(torch.rand(())) < self.scale_probability or height < crop_h or width < crop_w:
                size = _scaled_size(height, width, scale, scale)
                left, right = resize_image(left, size), resize_image(right, size)
                disp, valid = resize_sparse(disp, valid, size)
                height, width = size
        _check_fits("SparseAugmentor", height, width, self.config.crop_size, 0)
        over_y, over_x = self.crop_overhang
        y0 = min(_randint(0, height - crop_h + over_y), height - crop_h)
        x0 = min(max(_randint(-over_x, width - crop_w + over_x), 0), width - crop_w)
        window = (slice(y0, y0 + crop_h), slice(x0, x0 + crop_w))
        y1 = min(max(y0 + _randint(-2, 3), 0), height - crop_h) if self.config.sparse_yjitter else y0
        right_window = (slice(y1, y1 + crop_h), window[1])
        return (left[(slice(None),) + window].contiguous(), right[(slice(None),) + right_window].contiguous(),
                disp[window].contiguous(), valid[window].contiguous())
