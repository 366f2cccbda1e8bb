"""Pure-torch references of every op: the oracle the kernels are tested against, and the fallback."""

from .gwc_volume import gwc_volume

__all__ = ["gwc_volume"]
