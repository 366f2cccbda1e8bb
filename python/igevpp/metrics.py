"""Stereo metrics: end-point error, bad-pixel rates, KITTI D1, and the masks the official
``evaluate_stereo.py`` / ``evaluate_stereo_rt.py`` evaluate on.

Every function takes numpy arrays or tensors of one shape (any, e.g. ``[H, W]`` or ``[B, 1, H, W]``)
and a bool ``mask`` of the same shape selecting the pixels that count. Rates are percentages.

Per dataset, the official scripts count these pixels (``valid`` is the loader's ground-truth mask):

- KITTI 2015: ``valid >= 0.5`` (disparity > 0 in the 16-bit PNG) and ``|gt| < 192``.
- Scene Flow (FlyingThings3D TEST): IGEV++ ``|gt| < 768``; RT-IGEV ``|gt| < 192``.
- Middlebury (MiddEval3): ``mask0nocc.png == 255`` (non-occluded pixels with ground truth); RT-IGEV
  also ``gt < 192``.

:func:`valid_mask` builds these (and always drops non-finite ground truth, e.g. Middlebury's
``inf``).
"""

import math
from typing import Dict, Iterable, Optional

import torch

BAD_THRESHOLDS = (0.5, 1.0, 2.0, 3.0, 4.0)
"""Thresholds (px) of the bad-pixel rates :func:`stereo_metrics` reports as ``bad0.5`` ... ``bad4``."""


def _tensor(x, name: str) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x.detach()
    try:
        return torch.as_tensor(x)
    except (TypeError, ValueError, RuntimeError) as error:
        raise TypeError(f"{name} must be a tensor or an array, got {type(x).__name__}") from error


def _inputs(pred, gt, mask):
    pred, gt, mask = _tensor(pred, "pred"), _tensor(gt, "gt"), _tensor(mask, "mask")
    if pred.shape != gt.shape or mask.shape != gt.shape:
        raise ValueError(f"pred, gt and mask must have one shape, got {tuple(pred.shape)}, {tuple(gt.shape)} and "
                         f"{tuple(mask.shape)}")
    if mask.dtype != torch.bool:
        raise TypeError(f"mask must be a bool tensor or array, got {mask.dtype}")
    pred, gt = pred.double(), gt.double().to(pred.device)
    return pred, gt, mask.to(pred.device)


def _mean(values: torch.Tensor) -> float:
    return values.double().mean().item() if values.numel() else math.nan


def max_disparity_mask(gt, max_disp: float) -> torch.Tensor:
    """``|gt| < max_disp`` (``False`` for non-finite ``gt``).

    Args:
        gt: Ground-truth disparities, any shape.
        max_disp: The bound (px).

    Returns:
        torch.Tensor: bool, ``gt``'s shape.
    """
    gt = _tensor(gt, "gt")
    return gt.abs() < max_disp


def valid_mask(gt, valid=None, max_disp: Optional[float] = None, positive: bool = False) -> torch.Tensor:
    """The pixels to evaluate: finite ground truth, inside ``valid``, below ``max_disp``.

    Args:
        gt: Ground-truth disparities, any shape.
        valid: Optional mask of ``gt``'s shape: bool, or float counted where ``>= 0.5`` (the official
            scripts' ``valid_gt >= 0.5``).
        max_disp: Optional bound: only ``|gt| < max_disp`` counts (:func:`max_disparity_mask`).
        positive: Only ``gt > 0`` counts (sparse ground truth where 0 means unknown, e.g. KITTI).

    Returns:
        torch.Tensor: bool, ``gt``'s shape.

    Raises:
        ValueError: ``valid`` has another shape.
    """
    gt = _tensor(gt, "gt")
    mask = torch.isfinite(gt)
    if valid is not None:
        valid = _tensor(valid, "valid").to(gt.device)
        if valid.shape != gt.shape:
            raise ValueError(f"valid must have gt's shape {tuple(gt.shape)}, got {tuple(valid.shape)}")
        mask &= valid if valid.dtype == torch.bool else valid >= 0.5
    if max_disp is not None:
        mask &= max_disparity_mask(gt, max_disp)
    if positive:
        mask &= gt > 0
    return mask


def end_point_error(pred, gt, mask) -> float:
    """EPE: mean ``|pred - gt|`` over ``mask`` (NaN when ``mask`` is empty)."""
    pred, gt, mask = _inputs(pred, gt, mask)
    return _mean((pred - gt).abs()[mask])


def bad_pixel_rate(pred, gt, mask, threshold: float) -> float:
    """Bad-``threshold``: percentage of ``mask``'s pixels with ``|pred - gt| > threshold`` (NaN when empty)."""
    pred, gt, mask = _inputs(pred, gt, mask)
    return 100.0 * _mean(((pred - gt).abs() > threshold)[mask])


def d1_outliers(pred, gt) -> torch.Tensor:
    """KITTI's outlier test: ``|pred - gt| > 3`` px and ``> 5 %`` of ``|gt|``.

    Returns:
        torch.Tensor: bool, the inputs' shape.
    """
    pred, gt = _tensor(pred, "pred").double(), _tensor(gt, "gt").double()
    error = (pred - gt.to(pred.device)).abs()
    return (error > 3.0) & (error > 0.05 * gt.to(pred.device).abs())


def d1_error(pred, gt, mask) -> float:
    """KITTI D1: percentage of ``mask``'s pixels that are :func:`d1_outliers` (NaN when empty)."""
    pred, gt, mask = _inputs(pred, gt, mask)
    return 100.0 * _mean(d1_outliers(pred, gt)[mask])


def stereo_metrics(pred, gt, mask, thresholds: Iterable[float] = BAD_THRESHOLDS) -> Dict[str, float]:
    """All metrics of one prediction.

    Args:
        pred, gt: Disparities, one shape.
        mask: bool, the pixels that count (e.g. :func:`valid_mask`).
        thresholds: The bad-pixel thresholds.

    Returns:
        dict: ``epe``, ``bad<t>`` per threshold (``bad0.5``, ``bad1``, ... with ``%g`` names), ``d1``
        (percentages), and ``pixels`` (how many counted). NaN metrics when ``mask`` is empty.
    """
    pred, gt, mask = _inputs(pred, gt, mask)
    error = (pred - gt).abs()[mask]
    result = {"epe": _mean(error)}
    for t in thresholds:
        result[f"bad{t:g}"] = 100.0 * _mean(error > t)
    result["d1"] = 100.0 * _mean(d1_outliers(pred, gt)[mask])
    result["pixels"] = int(mask.sum().item())
    return result


class MetricAccumulator:
    """Averages :func:`stereo_metrics` over a dataset, as the official scripts do.

    EPE is always the mean of the per-image EPEs. The rates are either the mean of the per-image rates
    (``pool_pixels=False``: the official Middlebury and ETH3D validation) or pooled over every counted
    pixel of the dataset (``pool_pixels=True``: KITTI and Scene Flow). Images with no counted pixel are
    skipped and counted in :attr:`skipped`; with ``skip_nan`` so are those whose EPE is NaN (a NaN
    prediction: the official Scene Flow loop skips every NaN EPE; the other official loops skip none, so
    there such an image makes the metrics NaN).

    Args:
        pool_pixels: How rates are averaged (see above).
        thresholds: The bad-pixel thresholds.
        skip_nan: Also skip images whose EPE is NaN.
    """

    def __init__(self, pool_pixels: bool, thresholds: Iterable[float] = BAD_THRESHOLDS, skip_nan: bool = False):
        self.pool_pixels = pool_pixels
        self.thresholds = tuple(thresholds)
        self.skip_nan = skip_nan
        self.images = []
        self.skipped = 0

    def update(self, pred, gt, mask) -> Dict[str, float]:
        """Adds one image; returns its :func:`stereo_metrics`."""
        metrics = stereo_metrics(pred, gt, mask, self.thresholds)
        if metrics["pixels"] == 0 or self.skip_nan and math.isnan(metrics["epe"]):
            self.skipped += 1
        else:
            self.images.append(metrics)
        return metrics

    def summary(self) -> Dict[str, float]:
        """The dataset's metrics: the keys of :func:`stereo_metrics` plus ``images`` and ``skipped``
        (NaN metrics when no image counted)."""
        result = {}
        keys = ["epe"] + [f"bad{t:g}" for t in self.thresholds] + ["d1"]
        total = sum(m["pixels"] for m in self.images)
        for key in keys:
            values = [m[key] for m in self.images]
            if not values:
                result[key] = math.nan
            elif key == "epe" or not self.pool_pixels:
                result[key] = sum(values) / len(values)
            else:
                result[key] = sum(v * m["pixels"] for v, m in zip(values, self.images)) / total
        result.update(pixels=total, images=len(self.images), skipped=self.skipped)
        return result
