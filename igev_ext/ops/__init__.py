"""The public ops: validated wrappers over the dispatcher ops (or the reference fallback)."""

from .gwc_volume import gwc_volume

__all__ = ["gwc_volume"]
