"""Where the project's compiled libraries are: an environment variable naming a file, else the package's copy."""

from __future__ import annotations

import importlib.resources
import os
import sys
from pathlib import Path

__all__ = ["library_file_names", "locate"]


def library_file_names(stem):
    """File names a shared library ``lib<stem>`` has on this platform, the most likely first."""
    if sys.platform == "win32":
        return (f"{stem}.dll",)
    if sys.platform == "darwin":
        return (f"lib{stem}.dylib", f"lib{stem}.so")
    return (f"lib{stem}.so",)


def locate(stem, variable, what, error):
    """Path of library ``stem``: ``$variable`` if set, else the copy installed in the ``lensmotion`` package.

    Parameters
    ----------
    stem : str
        Library name without prefix and suffix (``"lensfw_host"``, ``"lensrl"``).
    variable : str
        Environment variable that overrides the search.
    what : str
        What the library is, for the messages (``"firmware host library"``).
    error : type
        Exception raised when it is not found.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    error
        If the variable names something that is not a file, or the variable is unset and the package holds no
        copy (the message says how to build it and which variable to set).
    """
    override = os.environ.get(variable)
    if override:
        path = Path(override)
        if not path.is_file():
            raise error(f"{variable}={override!r} is not a file")
        return path
    package = importlib.resources.files("lensmotion")
    for name in library_file_names(stem):
        candidate = package / name
        if candidate.is_file():
            return Path(str(candidate))
    subdirectory = "firmware" if stem == "lensfw_host" else "native"
    raise error(f"{what} not found: install lensmotion with `make install` (builds it with CMake), or build it with "
                f"`cmake -S . -B build/firmware-host && cmake --build build/firmware-host` and set "
                f"{variable}=build/firmware-host/{subdirectory}/{library_file_names(stem)[0]}")
