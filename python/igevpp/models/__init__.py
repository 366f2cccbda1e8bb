"""The IGEV++ family of stereo networks on the igev_ext ops, with the official state-dict names.

- :class:`IGEVPlusPlus`: IGEV++ (gangweix/IGEV-plusplus ``core/igev_stereo.py``).
- :class:`RTIGEV`: RT-IGEV (``core_rt/rt_igev_stereo.py``).
- :class:`IGEVStereo`: IGEV-Stereo (gangweix/IGEV ``IGEV-Stereo/core/igev_stereo.py``).

:mod:`igevpp.registry` names them (``"igev++"``, ``"rt-igev"``, ``"igev-stereo"``) with the official
scripts' per-model settings, for the command-line tools.

Submodules: :mod:`.backbone` (MobileNetV2 with timm's names), :mod:`.extractor` (feature and context
encoders), :mod:`.layers` (conv blocks, soft-argmin, convex upsampling), :mod:`.hourglass` (3-D cost
aggregation), :mod:`.update` (GRU update blocks), :mod:`.volumes` (the volume builders and lookups, on
the ops, per backend).

Precision: with ``mixed_precision`` the convolutional parts run under ``torch.autocast`` of the
input's device type in ``precision_dtype`` (the official uses CUDA autocast; on CUDA this is the
same, on CPU it takes effect too). As officially, the softmaxes, soft-argmin, geometry lookups,
``interp`` and the final upsampling are fp32; the correlation and multi-range volumes come out in
the features' (autocast) dtype, the native kernels summing in fp32 where the official multiplies in
half precision; the native lookups read half-precision volumes in place (no fp32 copies) and return
fp32. Outputs are fp32.
"""

from .backbone import MobileNetV2
from .igev_plusplus import IGEVPlusPlus
from .igev_stereo import IGEVStereo
from .rt_igev import RTIGEV

__all__ = ["IGEVPlusPlus", "IGEVStereo", "MobileNetV2", "RTIGEV"]
