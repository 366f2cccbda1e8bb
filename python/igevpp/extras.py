"""The tools' optional packages, and the one message a tool gives when one is missing.

``igev_ext`` needs only torch and numpy. The tools take more, as extras of the distribution
(``setup.py``'s ``extras_require``): ``tools`` (Pillow for images, matplotlib for pictures and
charts, tqdm for progress bars, tensorboard for training logs), ``datasets`` (Pillow and kornia, for
:mod:`igevpp.datasets`) and ``export`` (onnx, onnxscript, onnxruntime). Each tool imports them when it needs them, through :func:`require`.
"""

import importlib
import sys
from types import ModuleType

DISTRIBUTION = "igev_ext"
# top-level module -> (pip package, extra that installs it)
PACKAGES = {
    "PIL": ("Pillow", "tools"),
    "matplotlib": ("matplotlib", "tools"),
    "tqdm": ("tqdm", "tools"),
    "tensorboard": ("tensorboard", "tools"),
    "kornia": ("kornia", "datasets"),
    "onnx": ("onnx", "export"),
    "onnxscript": ("onnxscript", "export"),
    "onnxruntime": ("onnxruntime", "export"),
}


class MissingExtraError(ImportError):
    """An optional package a tool needs is not installed; the message says which extra installs it."""


def install_hint(module: str) -> str:
    """``pip install 'igev_ext[EXTRA]'`` (or the single package) for a top-level ``module`` of :data:`PACKAGES`."""
    package, extra = PACKAGES[module.split(".")[0]]
    return f"pip install '{DISTRIBUTION}[{extra}]' (or pip install {package})"


def require(module: str, purpose: str) -> ModuleType:
    """Imports ``module`` (e.g. ``"PIL.Image"``, ``"matplotlib.pyplot"``) or says what installs it.

    Args:
        module: A module of one of the packages of :data:`PACKAGES`.
        purpose: What needs it, completing "<purpose> needs <package>", e.g. ``"reading images"``.

    Returns:
        The imported module.

    Raises:
        MissingExtraError: The package is not installed (or cannot be imported); the message names the
            package and the extra, e.g. "reading images needs Pillow, which is not installed:
            pip install 'igev_ext[tools]' (or pip install Pillow)".
    """
    package = PACKAGES[module.split(".")[0]][0]
    try:
        return importlib.import_module(module)
    except ImportError:
        raise MissingExtraError(f"{purpose} needs {package}, which is not installed: {install_hint(module)}") \
            from None


class Progress:
    """Progress of a tool's loop: each finished row printed at once on stdout (flushed, so a pipe or a
    log shows it too), under a tqdm bar on stderr when tqdm is installed and stderr is a terminal.

    Args:
        total: How many steps the loop has.
        description: The bar's label.
    """

    def __init__(self, total: int, description: str):
        try:
            from tqdm import tqdm
        except ImportError:  # optional: without it the rows alone show the progress
            tqdm = None
        # disable=None: no bar when stderr is not a terminal (logs, CI), where its redraws are noise
        self.bar = tqdm(total=total, desc=description, file=sys.stderr, disable=None, leave=False,
                        dynamic_ncols=True) if tqdm is not None else None

    def _active(self) -> bool:
        return self.bar is not None and not self.bar.disable

    def status(self, text: str) -> None:
        """What the current step is doing, shown next to the bar."""
        if self._active():
            self.bar.set_postfix_str(text)

    def write(self, line: str) -> None:
        """Prints a finished row on stdout (above the bar)."""
        if self._active():
            self.bar.write(line, file=sys.stdout)
        else:
            print(line, flush=True)

    def step(self) -> None:
        """One step done."""
        if self.bar is not None:
            self.bar.update()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
