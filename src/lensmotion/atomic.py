"""Atomic output: files written beside the target and renamed over it, folders of outputs staged and moved in whole.

No reader sees a half-written file, and a command that fails or is interrupted leaves neither a partial file nor
a partly written output folder behind.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path

__all__ = ["atomic_path", "write_bytes_atomic", "write_text_atomic", "StagedFolder", "staged_folder"]


def _current_umask():
    """The process umask (read by setting and restoring it), so atomic files get ordinary permissions."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path in the target's folder; on success rename it to ``path``, on failure delete it.

    Parameters
    ----------
    path : str or os.PathLike
        The final file. An existing file there stays untouched unless the block succeeds.

    Yields
    ------
    pathlib.Path
        Where the caller writes the complete file (keeps the target's suffix, so libraries that pick a
        format by extension still work).
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a folder, not a file to write")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise FileNotFoundError(f"output folder {folder} does not exist")
    handle, temporary = tempfile.mkstemp(dir=folder, prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}")
    os.close(handle)
    temporary = Path(temporary)
    try:
        yield temporary
        os.chmod(temporary, 0o666 & ~_current_umask())
        os.replace(temporary, path)
    finally:
        if temporary.exists():
            temporary.unlink()


def write_bytes_atomic(path, data):
    """Write ``data`` (bytes) to ``path`` atomically."""
    with atomic_path(path) as temporary:
        temporary.write_bytes(data)


def write_text_atomic(path, text):
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_path(path) as temporary:
        temporary.write_text(text, encoding="utf-8")


class StagedFolder:
    """Where a command writes the files of an output folder before they are moved into it together.

    Attributes
    ----------
    path : pathlib.Path
        The staging folder to write into (hidden, beside the output folder's nearest existing ancestor).
    target : pathlib.Path
        The output folder the files end up in.
    """

    def __init__(self, path, target):
        self.path = Path(path)
        self.target = Path(target)

    def final(self, path):
        """The path a staged file will have in the output folder.

        Parameters
        ----------
        path : str or os.PathLike
            A path inside :attr:`path`.

        Returns
        -------
        pathlib.Path
        """
        return self.target / Path(path).relative_to(self.path)


def _nearest_existing_folder(path):
    path = Path(path).absolute()
    for candidate in (path, *path.parents):
        if candidate.exists():
            if not candidate.is_dir():
                raise NotADirectoryError(f"{candidate} exists and is not a folder")
            return candidate
    return Path("/")


@contextlib.contextmanager
def staged_folder(target):
    """Stage the files of an output folder; move them in on success, discard them on any failure or interrupt.

    On success every staged file replaces the file of the same name in ``target`` (created, with its parents,
    if missing) by ``os.replace``; other files already there are kept. On an exception, Ctrl-C included,
    the staged files are deleted and ``target`` is left exactly as it was (not created if it did not exist).

    Parameters
    ----------
    target : str or os.PathLike
        The output folder.

    Yields
    ------
    StagedFolder

    Raises
    ------
    NotADirectoryError
        ``target`` or one of its ancestors exists and is not a folder.
    """
    target = Path(target)
    if target.exists() and not target.is_dir():
        raise NotADirectoryError(f"{target} exists and is not a folder")
    base = _nearest_existing_folder(target)
    staging = Path(tempfile.mkdtemp(dir=base, prefix=f".{target.name or 'out'}.partial-"))
    try:
        yield StagedFolder(staging, target)
        target.mkdir(parents=True, exist_ok=True)
        mask = _current_umask()
        for source in sorted(staging.rglob("*")):
            destination = target / source.relative_to(staging)
            if source.is_dir():
                destination.mkdir(exist_ok=True)
            else:
                os.chmod(source, 0o666 & ~mask)
                os.replace(source, destination)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
