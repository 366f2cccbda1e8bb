"""The public stereo datasets in their published layouts.

- :mod:`~igevpp.datasets.layouts`: where each dataset keeps its files (used by ``igev eval``).
"""

from .layouts import DatasetNotFoundError, StereoPair

__all__ = ["DatasetNotFoundError", "StereoPair"]
