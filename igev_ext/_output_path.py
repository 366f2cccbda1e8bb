"""The tools' output-path rule, checked before any work (``igev verify --json`` here, every ``igev`` tool's outputs
through :func:`igevpp.demo.check_output_path`)."""

import os
import tempfile


def check_writable(path: str, argument: str, folder: bool = False) -> None:
    """Checks that ``path`` can be written: its folder exists or can be made, and a file can be created in it.

    Args:
        path: The file to be written (``folder``: the folder files will be written into; it is made).
        argument: The option that named it, for the message (``"--out"``).
        folder: Whether ``path`` is a folder.

    Raises:
        ValueError: ``path`` is a folder where a file is expected (or the other way round), or its folder
            cannot be made or written (e.g. ``/proc``, a read-only mount, a missing permission).
    """
    if not folder and os.path.isdir(path):
        raise ValueError(f"{argument} {path} is a directory, expected a file to write")
    if folder and os.path.exists(path) and not os.path.isdir(path):
        raise ValueError(f"{argument} {path} is a file, expected a directory to write into")
    target = path if folder else os.path.dirname(os.path.abspath(path))
    try:
        os.makedirs(target, exist_ok=True)
        tempfile.TemporaryFile(dir=target).close()
    except OSError as error:
        raise ValueError(f"{argument} {path}: cannot write to {target} ({error.strerror or error})") from None
