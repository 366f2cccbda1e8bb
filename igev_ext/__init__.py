"""igev_ext: C++/CUDA ops for the IGEV++ family of stereo networks.

Ops (each a drop-in for its reference in :mod:`igev_ext.reference`):
    gwc_volume: group-wise correlation volume.
    patch_volume, multi_range_volumes: IGEV++'s adaptive patch-matching volumes, fused.
    geometry_lookup (one call per GRU iteration), built of geo_volume_lookup, corr_lookup and
        feature_corr_lookup; CombinedGeoEncoding (IGEV++), GeoEncoding (RT-IGEV) and
        StereoGeoEncoding (IGEV-Stereo) use it.
    context_upsample: the convex x4 upsampling of the disparity, saving only its inputs.
Every op has CPU and CUDA kernels; ``python -m igev_ext.verify`` checks them on this machine.

:func:`backend` says whether the compiled kernels or the pure-torch references run.
"""

from . import reference
from ._backend import BackendInfo, backend
from .ops import (CombinedGeoEncoding, GeoEncoding, StereoGeoEncoding, all_pairs_correlation, context_upsample,
                  corr_lookup, feature_corr_lookup, geo_volume_lookup, geometry_lookup, gwc_volume, multi_range_volumes,
                  patch_volume)
from . import compat

__version__ = "0.1.0"
__all__ = ["BackendInfo", "CombinedGeoEncoding", "GeoEncoding", "StereoGeoEncoding", "all_pairs_correlation",
           "backend", "compat", "context_upsample", "corr_lookup", "feature_corr_lookup", "geo_volume_lookup",
           "geometry_lookup", "gwc_volume", "multi_range_volumes", "patch_volume", "reference"]
