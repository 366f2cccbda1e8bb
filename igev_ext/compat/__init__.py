"""Drop-in replacements with the official IGEV++ / RT-IGEV names and signatures, backed by the ops.

Each lives with the op it is built on (``igev_ext/ops/<op>.py``, marked with
:func:`igev_ext._registry.drop_in`); this module shows the ``"igev++"`` ones of the registry
(:data:`igev_ext._registry.DROP_INS`) under their official names, so that e.g.
``from igev_ext.compat import <official name>`` swaps one into existing code, and :func:`patch`
(:mod:`igev_ext.compat.patching`) puts them all at once into a module of the official code. IGEV-Stereo's,
where its official objects differ (another signature, another output shape), are in
:mod:`igev_ext.compat.igev_stereo`.
"""

from typing import Dict

from .._registry import DROP_INS, discover


def _view(family: str, module: str) -> Dict[str, object]:
    """``family``'s drop-ins, for the module named ``module`` to show as its names.

    Each one not shown yet by a view of this package takes ``module`` as its ``__module__`` (``repr``,
    ``help`` and ``pickle`` then give the public path); one shared by two views (IGEV++'s and IGEV-Stereo's)
    keeps the first, :mod:`igev_ext.compat`.
    """
    drop_ins = DROP_INS[family]
    for obj in drop_ins.values():
        if not obj.__module__.startswith(__name__):
            obj.__module__ = module
    return drop_ins


discover()  # every op module imported: the registry holds every drop-in
globals().update(_view("igev++", __name__))

from . import igev_stereo  # noqa: E402, F401  (the other family's view, so that its drop-ins name it too)
from .patching import Patch, patch  # noqa: E402, F401  (it reads the registry's drop-ins)

__all__ = sorted([*DROP_INS["igev++"], "Patch", "patch"])
