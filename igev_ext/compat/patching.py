"""``patch(*modules)``: the official code's objects replaced by the drop-ins built on the ops.

The official networks call the objects that have drop-ins (:data:`NAMES`: those the op modules mark with
a ``patch_order``, :func:`igev_ext._registry.drop_in`) through their own module's globals
(``core/igev_stereo.py`` star-imports ``core/submodule.py`` and imports the encoding from
``core/geometry.py``), so a patch rebinds the names in each module given, typically the network's:
``patch(sys.modules[IGEVStereo.__module__])``.

Which drop-in: some names have one drop-in for IGEV-Stereo (:mod:`igev_ext.compat.igev_stereo`) and
another for IGEV++ and RT-IGEV (:mod:`igev_ext.compat`), whose drop-ins are the same; IGEV-Stereo's
``Combined_Geo_Encoding_Volume`` has another signature than IGEV++'s. A module is taken for
IGEV-Stereo's when its ``Combined_Geo_Encoding_Volume`` takes ``(init_fmap1, init_fmap2, geo_volume,
...)`` or, without that class (``core/submodule.py``), when its ``disparity_regression`` takes no
``interval``; else for IGEV++'s or RT-IGEV's. ``network=`` says it instead. Every replaced object's
parameters must be those of its drop-in, else nothing is patched.
"""

import inspect
import types
import weakref
from typing import Dict, List, Optional, Tuple

from .._registry import DROP_INS, FAMILIES, patched_names

NETWORKS = ("igev++", "rt-igev", "igev-stereo")
FAMILY = {"igev++": "igev++", "rt-igev": "igev++", "igev-stereo": "igev-stereo"}  # network -> its drop-ins
NAMES = patched_names()
# the names whose drop-ins differ between the families: a module with one of them needs its network told
AMBIGUOUS = tuple(name for name in NAMES if all(name in DROP_INS[family] for family in FAMILIES)
                  and len({id(DROP_INS[family][name]) for family in FAMILIES}) > 1)
# module -> {name: [the object the first live patch replaced, live patches of the name]}: patches of one name
# (a script star-importing another that patches, nested `with` blocks) share its original, which the last
# undo to run puts back, whatever order the undos come in
_LIVE: "weakref.WeakKeyDictionary[types.ModuleType, Dict[str, list]]" = weakref.WeakKeyDictionary()


def _drop_ins(network: str) -> Dict[str, object]:
    drop_ins = DROP_INS[FAMILY[network]]
    return {name: drop_ins[name] for name in NAMES if name in drop_ins}


def _path(obj) -> str:
    return f"{obj.__module__}.{obj.__qualname__}"


def _by_family(names) -> str:
    """The drop-ins of ``names`` in each family, by path, and the networks they are for."""
    return "; ".join(f"{', '.join(_path(DROP_INS[family][name]) for name in names)} for "
                     f"{' and '.join(n for n in NETWORKS if FAMILY[n] == family)}" for family in FAMILIES)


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


def _tell_tale(module: types.ModuleType) -> str:
    """What :func:`network_of` read in ``module``, for a message."""
    if hasattr(module, "Combined_Geo_Encoding_Volume"):
        return f"Combined_Geo_Encoding_Volume takes {_parameters(module.Combined_Geo_Encoding_Volume)}"
    return f"disparity_regression takes {_parameters(module.disparity_regression)}"


class Patch:
    """The replacements made by :func:`patch`; calling it (or leaving its ``with`` block), once, puts back the
    originals of the names that no other live patch holds (the last of them to be undone puts back the rest).

    Attributes:
        replaced (list of (str, str)): ``(module name, object name)`` of every replacement, in order.
    """

    def __init__(self, saved: List[Tuple[types.ModuleType, str]]):
        self._saved = saved
        self.replaced = [(module.__name__, name) for module, name in saved]

    def __call__(self) -> None:
        while self._saved:
            module, name = self._saved.pop()
            live = _LIVE[module]
            live[name][1] -= 1
            if live[name][1] == 0:  # no other patch of the name is live
                setattr(module, name, live.pop(name)[0])

    def __enter__(self) -> "Patch":
        return self

    def __exit__(self, *exc) -> None:
        self()


def patch(*modules: types.ModuleType, network: Optional[str] = None) -> Patch:
    """Replaces, in each of ``modules``, the official objects that :mod:`igev_ext.compat` has a drop-in
    for (:data:`NAMES`) by it; names a module lacks are skipped.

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
        ValueError: No module given, an unknown ``network`` or one the module's signatures contradict, a
            module with none of the names, one
            whose network cannot be told while it has a name whose drop-ins differ between the networks
            (``AMBIGUOUS``) to replace, or an object whose parameters differ from its drop-in's (then
            nothing is replaced).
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
        told = network_of(module)
        if network is not None and told is not None and FAMILY[network] != FAMILY[told]:
            raise ValueError(f"patch: module {module.__name__} is {told}'s by its signatures "
                             f"({_tell_tale(module)}), network={network!r} says otherwise")
        chosen = network or told
        ambiguous = [name for name in AMBIGUOUS if name in present]
        if chosen is None and ambiguous:
            raise ValueError(f"patch: cannot tell which official network module {module.__name__} belongs to (it "
                             f"has no Combined_Geo_Encoding_Volume or disparity_regression), and the drop-ins of its "
                             f"{', '.join(ambiguous)} differ between the networks ({_by_family(ambiguous)}): "
                             f"pass network='igev-stereo', 'igev++' or 'rt-igev'")
        drop_ins = _drop_ins(chosen or "igev++")
        for name in present:
            if name not in drop_ins:  # Geo_Encoding_Volume in an IGEV-Stereo module: no such official class
                continue
            original, drop_in = getattr(module, name), drop_ins[name]
            if _parameters(original) != _parameters(drop_in):
                raise ValueError(f"patch: {module.__name__}.{name} takes {_parameters(original)}, the "
                                 f"{chosen or 'igev++'} drop-in {_path(drop_in)} takes "
                                 f"{_parameters(drop_in)}")
            plan.append((module, name, drop_in))
    for module, name, drop_in in plan:
        _LIVE.setdefault(module, {}).setdefault(name, [getattr(module, name), 0])[1] += 1
        setattr(module, name, drop_in)
    return Patch([(module, name) for module, name, _ in plan])


__all__ = ["NAMES", "NETWORKS", "Patch", "network_of", "patch"]
