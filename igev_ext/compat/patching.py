"""``patch(*modules)``: the official code's volume, lookup and upsampling functions replaced by the ops.

The official networks call ``build_gwc_volume``, ``context_upsample`` and the geometry encoding
classes through their own module's globals (``core/igev_stereo.py`` star-imports
``core/submodule.py`` and imports the encoding from ``core/geometry.py``), so a patch rebinds the
names in each module given, typically the network's: ``patch(sys.modules[IGEVStereo.__module__])``.

Which drop-in: IGEV-Stereo's ``Combined_Geo_Encoding_Volume`` has another signature than IGEV++'s,
and its ``context_upsample`` returns ``[B, 4h, 4w]`` where IGEV++'s and RT-IGEV's return
``[B, 1, 4h, 4w]``. A module is taken for IGEV-Stereo's (:mod:`igev_ext.compat.igev_stereo`) when its
``Combined_Geo_Encoding_Volume`` takes ``(init_fmap1, init_fmap2, geo_volume, ...)`` or, without that
class (``core/submodule.py``), when its ``disparity_regression`` takes no ``interval``; else for
IGEV++'s or RT-IGEV's (:mod:`igev_ext.compat`), whose drop-ins are the same. ``network=`` says it
instead. Every replaced object's parameters must be those of its drop-in, else nothing is patched.
"""

import inspect
import types
from typing import Dict, List, Optional, Tuple

NETWORKS = ("igev++", "rt-igev", "igev-stereo")
NAMES = ("build_gwc_volume", "context_upsample", "Combined_Geo_Encoding_Volume", "Geo_Encoding_Volume")


def _drop_ins(network: str) -> Dict[str, object]:
    from . import Combined_Geo_Encoding_Volume, Geo_Encoding_Volume, build_gwc_volume, context_upsample, igev_stereo

    if network == "igev-stereo":
        return {"build_gwc_volume": build_gwc_volume, "context_upsample": igev_stereo.context_upsample,
                "Combined_Geo_Encoding_Volume": igev_stereo.Combined_Geo_Encoding_Volume}
    return {"build_gwc_volume": build_gwc_volume, "context_upsample": context_upsample,
            "Combined_Geo_Encoding_Volume": Combined_Geo_Encoding_Volume, "Geo_Encoding_Volume": Geo_Encoding_Volume}


def _parameters(obj) -> Tuple[str, ...]:
    try:
        return tuple(inspect.signature(obj).parameters)
    except (TypeError, ValueError):  # a builtin without a signature: it matches no drop-in
        return ()


def network_of(module: types.ModuleType) -> Optional[str]:
    """``"igev-stereo"`` or ``"igev++"`` (IGEV++ and RT-IGEV share their drop-ins) by the signatures of
    ``module``'s official objects; ``None`` when it has neither tell-tale."""
    encoding = getattr(module, "Combined_Geo_Encoding_Volume", None)
    if encoding is not None:
        return "igev-stereo" if _parameters(encoding)[:1] == ("init_fmap1",) else "igev++"
    regression = getattr(module, "disparity_regression", None)
    if regression is not None:
        return "igev++" if "interval" in _parameters(regression) else "igev-stereo"
    return None


class Patch:
    """The replacements made by :func:`patch`; calling it (or leaving its ``with`` block) puts the
    originals back, once.

    Attributes:
        replaced (list of (str, str)): ``(module name, object name)`` of every replacement, in order.
    """

    def __init__(self, saved: List[Tuple[types.ModuleType, str, object]]):
        self._saved = saved
        self.replaced = [(module.__name__, name) for module, name, _ in saved]

    def __call__(self) -> None:
        while self._saved:
            module, name, original = self._saved.pop()
            setattr(module, name, original)

    def __enter__(self) -> "Patch":
        return self

    def __exit__(self, *exc) -> None:
        self()


def patch(*modules: types.ModuleType, network: Optional[str] = None) -> Patch:
    """Replaces, in each of ``modules``, the official objects that :mod:`igev_ext.compat` has a drop-in
    for (``build_gwc_volume``, ``context_upsample``, ``Combined_Geo_Encoding_Volume``,
    ``Geo_Encoding_Volume``) by it; names a module lacks are skipped.

    The drop-ins compute the official values with the ops (see each one's docstring); the geometry
    encodings differentiate with respect to their volumes and features, not the disparity (the
    official networks pass it detached).

    Args:
        *modules (module): Official modules, e.g. IGEV++'s ``core.igev_stereo``, ``core.geometry``,
            ``core.submodule``, RT-IGEV's ``core_rt.rt_igev_stereo``, IGEV-Stereo's ``core.igev_stereo``
            (``igev_stereo`` in its ``evaluate_stereo.py``, which imports it from ``core/``).
        network (str, optional): ``"igev++"``, ``"rt-igev"`` or ``"igev-stereo"`` for every module;
            default: told from each module's signatures (:func:`network_of`).

    Returns:
        Patch: Call it, or use it as a context manager, to restore the originals.

    Raises:
        TypeError: An argument is not a module.
        ValueError: No module given, an unknown ``network``, a module with none of the names, one
            whose network cannot be told while it has a ``context_upsample`` to replace, or an
            object whose parameters differ from its drop-in's (then nothing is replaced).
    """
    if not modules:
        raise ValueError("patch: give at least one official module (e.g. core.igev_stereo)")
    if network is not None and network not in NETWORKS:
        raise ValueError(f"patch: network must be one of {NETWORKS} or None, got {network!r}")
    plan: List[Tuple[types.ModuleType, str, object]] = []
    for index, module in enumerate(modules):
        if not isinstance(module, types.ModuleType):
            raise TypeError(f"patch: modules[{index}] must be a module, got {type(module).__name__}")
        present = [name for name in NAMES if hasattr(module, name)]
        if not present:
            raise ValueError(f"patch: module {module.__name__} has none of {', '.join(NAMES)}")
        chosen = network or network_of(module)
        if chosen is None and "context_upsample" in present:
            raise ValueError(f"patch: cannot tell which official network module {module.__name__} belongs to (it "
                             f"has no Combined_Geo_Encoding_Volume or disparity_regression), and IGEV-Stereo's "
                             f"context_upsample returns [B, H, W] where IGEV++'s and RT-IGEV's return [B, 1, H, W]: "
                             f"pass network='igev-stereo', 'igev++' or 'rt-igev'")
        drop_ins = _drop_ins(chosen or "igev++")
        for name in present:
            if name not in drop_ins:  # Geo_Encoding_Volume in an IGEV-Stereo module: no such official class
                continue
            original, drop_in = getattr(module, name), drop_ins[name]
            if _parameters(original) != _parameters(drop_in):
                raise ValueError(f"patch: {module.__name__}.{name} takes {_parameters(original)}, the "
                                 f"{chosen or 'igev++'} drop-in {drop_in.__module__}.{drop_in.__qualname__} takes "
                                 f"{_parameters(drop_in)}")
            plan.append((module, name, drop_in))
    saved = []
    for module, name, drop_in in plan:
        saved.append((module, name, getattr(module, name)))
        setattr(module, name, drop_in)
    return Patch(saved)


__all__ = ["NAMES", "NETWORKS", "Patch", "network_of", "patch"]
