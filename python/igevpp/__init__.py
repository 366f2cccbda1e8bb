"""igevpp: the IGEV++ family of stereo networks and their tools, built on the igev_ext ops.

The networks are :class:`igevpp.models.IGEVPlusPlus`, :class:`igevpp.models.RTIGEV` and
:class:`igevpp.models.IGEVStereo` (also importable from here; :mod:`igevpp.registry` names them);
:func:`load_checkpoint` loads official checkpoints into them. The console command ``igev``
(:mod:`igevpp.cli`) runs the tools; ``igev bench`` compares every op's native
kernels with its pure-torch reference. :func:`compile_for_inference` records a fixed-size inference
as one CUDA graph. :func:`load_pretrained_backbone` starts a network's MobileNetV2 from timm's
ImageNet weights (:mod:`igevpp.pretrained`).
"""

from .checkpoint import CheckpointMismatchError, LoadReport, load_checkpoint
from .inference import CapturedInference, compile_for_inference

__version__ = "0.1.0"
__all__ = ["BackboneLoadReport", "CapturedInference", "CheckpointMismatchError", "IGEVPlusPlus", "IGEVStereo",
           "LoadReport", "RANDOM_BACKBONE_WARNING", "RTIGEV", "compile_for_inference", "load_checkpoint",
           "load_pretrained_backbone", "models", "pretrained_backbone_source"]
_PRETRAINED = ("BackboneLoadReport", "RANDOM_BACKBONE_WARNING", "load_pretrained_backbone",
               "pretrained_backbone_source")


def __getattr__(name):  # the networks (and the backbone loading, through them) import igev_ext: only when asked for
    import importlib
    if name in ("IGEVPlusPlus", "IGEVStereo", "RTIGEV", "models"):
        models = importlib.import_module(".models", __name__)
        return models if name == "models" else getattr(models, name)
    if name in _PRETRAINED:
        return getattr(importlib.import_module(".pretrained", __name__), name)
    raise AttributeError(f"module 'igevpp' has no attribute {name!r}")
