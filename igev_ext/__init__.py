"""igev_ext: C++/CUDA ops for the IGEV++ family of stereo networks.

Each op is one module of :mod:`igev_ext.ops` and an entry of the registry (``igev_ext._registry.OPS``), which
gives this package its public names: every op (each a drop-in for its reference in :mod:`igev_ext.reference`),
the geometry encodings CombinedGeoEncoding (IGEV++), GeoEncoding (RT-IGEV) and StereoGeoEncoding
(IGEV-Stereo), and all_pairs_correlation. Every op has CPU and CUDA kernels; ``python -m igev_ext.verify``
checks them on this machine.

:func:`backend` says whether the compiled kernels or the pure-torch references run.
"""

from . import _registry, reference
from ._backend import BackendInfo, backend

_registry.discover()
globals().update(_registry.PUBLIC)

from . import compat  # noqa: E402  (after the ops it wraps)

__version__ = "0.1.0"
__all__ = sorted(["BackendInfo", "backend", "compat", "reference", *_registry.PUBLIC])
