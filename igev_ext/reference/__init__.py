"""Pure-torch references of every op: the oracle the kernels are tested against, and the fallback.

``igev_ext.reference.<op>`` is the reference of ``igev_ext.<op>``; each module of this package (one per op
family) lists its names in ``__all__``, gathered here."""

import importlib
import pkgutil


def _gather() -> list:
    names = []
    for info in pkgutil.iter_modules(__path__):
        module = importlib.import_module(f"{__name__}.{info.name}")
        globals().update({name: getattr(module, name) for name in module.__all__})
        names += module.__all__
    return sorted(names)


__all__ = _gather()
