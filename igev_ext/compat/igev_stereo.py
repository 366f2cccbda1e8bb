"""IGEV-Stereo's drop-ins (``gangweix/IGEV: IGEV-Stereo/core``), backed by the ops: the ``"igev-stereo"`` ones
of the registry (:data:`igev_ext._registry.DROP_INS`) under their official names, as :mod:`igev_ext.compat`
shows IGEV++'s."""

from . import _view

_drop_ins = _view("igev-stereo", __name__)
globals().update(_drop_ins)

__all__ = sorted(_drop_ins)
