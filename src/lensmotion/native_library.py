"""Where the project's compiled libraries are (an environment variable naming a file, else the package's copy) and their loading."""

from __future__ import annotations

import ctypes
import importlib.resources
import os
import sys
from pathlib import Path

__all__ = ["LazyLibrary", "library_file_names", "locate", "row_layout_problem", "row_pitch"]


def row_layout_problem(array):
    """Why a 2D array's layout is not a plane the native kernels read by row pitch (a message), or None.

    Parameters
    ----------
    array : ndarray, shape (M, N)
        Candidate plane.

    Returns
    -------
    str or None
        None when its rows have unit column stride and its row stride is a non-negative whole number of elements.
    """
    if array.shape[1] > 1 and array.strides[1] != array.itemsize:
        return "must have contiguous rows"
    if array.shape[0] > 1 and (array.strides[0] < 0 or array.strides[0] % array.itemsize):
        return "must have a non-negative row stride that is a whole number of elements"
    return None


def row_pitch(array):
    """The row pitch (elements) a native kernel is given for a plane: its row stride, or its row length when it
    has one row (or one dimension), whose stride says nothing.

    Parameters
    ----------
    array : ndarray, shape (M, N) or (N,)
        A plane that passes :func:`row_layout_problem`.

    Returns
    -------
    int
    """
    if array.ndim == 1 or array.shape[0] <= 1:
        return array.shape[-1]
    return array.strides[0] // array.itemsize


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


class LazyLibrary:
    """A compiled library loaded on first use, its version functions checked, and any failure kept and re-raised.

    Parameters
    ----------
    stem, variable, what, error
        As for :func:`locate`.
    versions : dict of str to int
        Functions of the library that take nothing and return an int32, and the value each must return (an ABI
        version, a table size).
    bind : callable
        ``bind(lib)`` sets the other functions' ``restype`` and ``argtypes``.
    """

    def __init__(self, stem, variable, what, error, versions, bind):
        self._stem, self._variable, self._what, self._error = stem, variable, what, error
        self._versions = dict(versions)
        self._bind = bind
        self._library = None
        self._failure = None

    def get(self):
        """The loaded :class:`ctypes.CDLL`.

        Raises
        ------
        error
            The class given at construction: the library is missing, does not load, or has other versions.
        """
        if self._library is not None:
            return self._library
        if self._failure is not None:
            raise self._failure
        try:
            path = locate(self._stem, self._variable, self._what, self._error)
            try:
                lib = ctypes.CDLL(str(path))
            except OSError as failure:
                raise self._error(f"cannot load {self._what} {path}: {failure}") from failure
            found = {}
            for name in self._versions:
                try:
                    function = getattr(lib, name)
                except AttributeError:
                    raise self._error(f"{path} is not the {self._what}: it has no {name}()") from None
                function.restype, function.argtypes = ctypes.c_int32, []
                found[name] = int(function())
            if found != self._versions:
                raise self._error(f"{path} reports {found}, this package needs {self._versions}: rebuild it")
        except self._error as failure:
            self._failure = failure
            raise
        self._bind(lib)
        self._library = lib
        return lib

    def available(self):
        """Whether the library loads; with ``LENSMOTION_REQUIRE_NATIVE=1`` a library that does not raises instead
        (the CI's way of making sure no native path silently falls back)."""
        try:
            self.get()
        except self._error:
            if os.environ.get("LENSMOTION_REQUIRE_NATIVE") == "1":
                raise
            return False
        return True

    def load_error(self):
        """Why the library cannot be used (a message), or None when it loads."""
        try:
            self.get()
        except self._error as failure:
            return str(failure)
        return None
