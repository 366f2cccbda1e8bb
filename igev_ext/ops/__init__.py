"""The public ops: validated wrappers over the dispatcher ops (or the reference fallback)."""

from .gwc_volume import gwc_volume
from .patch_volume import multi_range_volumes, patch_volume

__all__ = ["gwc_volume", "multi_range_volumes", "patch_volume"]
