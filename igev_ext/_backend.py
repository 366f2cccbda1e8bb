"""Which implementation runs the ops: the compiled library or the pure-torch reference.

The compiled library ``igev_ext._C`` registers the ops under ``torch.ops.igev_ext``.
If it cannot be loaded (not built, built against another torch, or disabled with
``IGEV_EXT_BACKEND=reference``) the package still imports, one warning says why,
and every op runs its reference in :mod:`igev_ext.reference`. Inputs on a device
the library has no kernels for (CUDA tensors with a CPU-only build) also run the
reference, with one warning per op and device type.
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from types import ModuleType
from typing import Optional

import torch

from . import reference


def _load_native() -> tuple[bool, Optional[str]]:
    if os.environ.get("IGEV_EXT_BACKEND", "native") == "reference":
        return False, "disabled by IGEV_EXT_BACKEND=reference"
    try:
        from . import _C  # noqa: F401  (importing registers the ops with the dispatcher)
    except (ImportError, OSError) as error:
        return False, f"{type(error).__name__}: {error}"
    return True, None


_NATIVE, _LOAD_ERROR = _load_native()
if not _NATIVE:
    warnings.warn(
        f"igev_ext: the compiled library could not be loaded ({_LOAD_ERROR}); "
        "all ops run the pure-torch reference (slow). Build it with "
        "`pip install --no-build-isolation -e .`.",
        RuntimeWarning,
        stacklevel=2,
    )


# (op, device type) pairs the loaded library has kernels for, looked up once (dynamo traces a set lookup): read
# from the dispatcher, which holds what the library registered, so no list of the ops is kept here.
_KERNELS = frozenset(
    (name.split("::", 1)[1], device) for name in torch._C._dispatch_get_all_op_names()
    if _NATIVE and name.startswith("igev_ext::")
    for device, key in (("cpu", "CPU"), ("cuda", "CUDA")) if torch._C._dispatch_has_kernel_for_dispatch_key(name, key))


@dataclasses.dataclass(frozen=True)
class BackendInfo:
    """What runs the ops in this process.

    Attributes:
        active: ``"native"`` when the compiled library is loaded, else ``"reference"``.
        cpu_kernels: the library has CPU kernels.
        cuda_kernels: the library was built with CUDA kernels.
        load_error: why the library is not in use, or ``None``.
        kernels: the ``(op, device type)`` pairs with a native kernel, e.g. ``("gwc_volume", "cuda")``.
    """

    active: str
    cpu_kernels: bool
    cuda_kernels: bool
    load_error: Optional[str]
    kernels: frozenset = frozenset()

    def __str__(self) -> str:
        if self.active == "reference":
            return f"igev_ext backend: reference ({self.load_error})"
        return (f"igev_ext backend: native (CPU kernels: {'yes' if self.cpu_kernels else 'no'}, "
                f"CUDA kernels: {'yes' if self.cuda_kernels else 'no'})")


def native() -> bool:
    """Whether the compiled library is loaded (its ops registered under ``torch.ops.igev_ext``)."""
    return _NATIVE


def backend() -> BackendInfo:
    """Reports which backend runs the ops and which device kernels were built."""
    return BackendInfo("native" if _NATIVE else "reference", ("gwc_volume", "cpu") in _KERNELS,
                       ("gwc_volume", "cuda") in _KERNELS, _LOAD_ERROR, _KERNELS)


_warned: set = set()


def implementation(op: str, device: torch.device) -> ModuleType | object:
    """The namespace whose ``op`` runs for tensors on ``device``: the native ops or the reference."""
    if (op, device.type) in _KERNELS:
        return torch.ops.igev_ext
    if _NATIVE and (op, device.type) not in _warned:
        _warned.add((op, device.type))
        warnings.warn(f"igev_ext: no native {op} kernel for {device.type} tensors in this build; "
                      "running the pure-torch reference.", RuntimeWarning, stacklevel=3)
    return reference
