"""igev_ext: C++/CUDA ops for the IGEV++ family of stereo networks.

Ops (each a drop-in for its reference in :mod:`igev_ext.reference`):
    gwc_volume: group-wise correlation volume.
    patch_volume, multi_range_volumes: IGEV++'s adaptive patch-matching volumes, fused.

:func:`backend` says whether the compiled kernels or the pure-torch references run.
"""

from . import reference
from ._backend import BackendInfo, backend
from .ops import gwc_volume, multi_range_volumes, patch_volume
from . import compat

__version__ = "0.1.0"
__all__ = ["BackendInfo", "backend", "compat", "gwc_volume", "multi_range_volumes", "patch_volume", "reference"]
