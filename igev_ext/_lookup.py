"""The rules every lookup shares, each written once (docs/ops.md §4): the taps of a radius, the dtype a
lookup computes and returns in, and the position scale of a volume from its disparity interval."""

from typing import Sequence

import torch


def taps(radius: int) -> int:
    """The taps ``-radius..radius`` of a lookup: ``2 * radius + 1`` samples per line and level."""
    return 2 * radius + 1


def lookup_dtype(dtype: torch.dtype) -> torch.dtype:
    """Lookups compute and return fp32 (the official ``.float()``), fp64 for fp64 sources."""
    return torch.float64 if dtype == torch.float64 else torch.float32


def lookup_scales(intervals: Sequence[int]) -> tuple:
    """The position scale of each volume: a volume of disparity interval ``i`` holds disparity ``d`` at bin
    ``d / i``, so its scale is ``1 / i`` (IGEV++'s intervals 1, 2, 4 give 1, 0.5, 0.25)."""
    return tuple(1.0 / interval for interval in intervals)
