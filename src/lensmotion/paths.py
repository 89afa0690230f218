"""Checks of the input files that users name: a clear error for a missing path and for a folder given as a file."""

from __future__ import annotations

from pathlib import Path

__all__ = ["input_file"]


def _article(noun):
    return "an" if noun[:1].lower() in "aeiou" else "a"


def input_file(path, what):
    """Return ``path`` as a :class:`~pathlib.Path` if it names a readable regular file; else raise naming ``what``.

    Parameters
    ----------
    path : str or os.PathLike
        The path given by the user.
    what : str
        What the file is, for the message (``"program file"``, ``"PSF file"``, ...).

    Returns
    -------
    pathlib.Path

    Raises
    ------
    FileNotFoundError
        Nothing exists at ``path``.
    IsADirectoryError
        ``path`` is a folder.
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path}: is a folder, not {_article(what)} {what}")
    if not path.is_file():
        if path.exists():
            raise FileNotFoundError(f"{path}: not a regular file, so not a usable {what}")
        raise FileNotFoundError(f"{path}: no such {what}")
    return path
