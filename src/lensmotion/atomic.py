"""Atomic output: files written beside the target and renamed over it, folders of outputs staged and moved in whole.

No reader sees a half-written file, and a command that fails or is interrupted leaves neither a partial file nor
a partly written output folder behind. Temporaries are fsynced before their rename and the folder after it, so
a crash leaves the old file or the new one, never an empty or truncated one. A file and its companions (an image
and its sidecar) are replaced as one: see :func:`atomic_paths` for the order.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import tempfile
from pathlib import Path

__all__ = ["atomic_path", "atomic_paths", "write_bytes_atomic", "write_text_atomic", "StagedFolder", "staged_folder"]


def _current_umask():
    """The process umask (read by setting and restoring it), so atomic files get ordinary permissions."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _checked_target(path):
    """``path`` as a Path, refused when it is a folder or its folder is missing."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a folder, not a file to write")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise FileNotFoundError(f"output folder {folder} does not exist")
    return path


def _reserve(owned, target, kind, create):
    """Create a new hidden file beside ``target`` with ``create(name)`` and add it to ``owned``.

    The name joins ``owned`` before the file exists, so an interrupt at any point leaves nothing the cleanup
    does not know about; a name someone else already has is dropped again and another one tried.
    """
    folder = target.parent if str(target.parent) else Path(".")
    while True:
        name = folder / f".{target.stem}.{secrets.token_hex(4)}.{kind}{target.suffix}"
        owned.append(name)
        try:
            create(name)
        except FileExistsError:
            owned.pop()
            continue
        return name


def _create_empty(name):
    os.close(os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))


def _keep_copy(target):
    """A ``create`` for :func:`_reserve`: the current ``target`` under the new name (a hard link, else a copy)."""
    def create(name):
        try:
            os.link(target, name)
        except FileExistsError:
            raise
        except OSError:
            with open(target, "rb") as source, open(name, "xb") as copy:
                shutil.copyfileobj(source, copy)
    return create


def _fsync(path, *, folder=False):
    """Flush ``path`` (a file, or with ``folder`` a directory entry list) to the disk."""
    if folder:
        flags = os.O_RDONLY | getattr(os, "O_DIRECTORY", 0)
        try:
            fd = os.open(path, flags)
        except OSError:
            return  # a platform that cannot open folders (Windows) syncs renames itself
    else:
        fd = os.open(path, os.O_RDONLY)
    try:
        if folder:
            with contextlib.suppress(OSError):
                os.fsync(fd)  # some file systems refuse to sync a folder; the rename itself is done
        else:
            os.fsync(fd)
    finally:
        os.close(fd)


def _remove(paths):
    for path in paths:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)


@contextlib.contextmanager
def atomic_paths(path, *companions):
    """Yield temporary paths for a file and its companions; on success replace them all, on failure none.

    Order of the replacement: every temporary is complete, given ordinary permissions and fsynced first;
    then each companion (a sidecar) is renamed over its target, and ``path`` itself last. The rename of
    ``path`` is the commit point: a reader that finds the new ``path`` also finds its new companions, so it
    never sees a new image with an old sidecar. Until that rename the companions' old files are kept
    (hard links beside them): if a rename fails, or an exception or Ctrl-C arrives before the commit point,
    the old companions are put back, so ``path`` and its companions stay the old set. The folders are fsynced
    after the renames. Between the companions' renames and the commit (a few system calls) a reader can find
    the old ``path`` with a new companion; after a power loss in that instant the pair stays so.

    Parameters
    ----------
    path : str or os.PathLike
        The main file (e.g. an image). An existing file there stays untouched unless the block succeeds.
    *companions : str or os.PathLike
        Files that describe ``path`` (e.g. its sidecar), replaced before it.

    Yields
    ------
    tuple of pathlib.Path
        The temporaries of ``path`` and of each companion, in the order given; each keeps its target's
        suffix, so libraries that pick a format by extension still work.
    """
    targets = [_checked_target(target) for target in (path, *companions)]
    owned = []  # every temporary and kept copy this call created, removed at the end whatever happens
    temporaries = []
    restore = []  # (companion, kept copy of its old file or None) for each companion already renamed
    try:
        for target in targets:
            temporaries.append(_reserve(owned, target, "tmp", _create_empty))
        yield tuple(temporaries)
        mask = _current_umask()
        for temporary in temporaries:
            os.chmod(temporary, 0o666 & ~mask)
            _fsync(temporary)
        primary, *rest = zip(targets, temporaries)
        for target, temporary in rest:
            kept = _reserve(owned, target, "old", _keep_copy(target)) if target.exists() else None
            restore.append((target, kept))
            os.replace(temporary, target)
        os.replace(primary[1], primary[0])
    except BaseException:
        if temporaries and temporaries[0].exists():  # not committed: put the old companions back
            for target, kept in reversed(restore):
                with contextlib.suppress(OSError):
                    if kept is None:
                        os.unlink(target)
                    else:
                        os.replace(kept, target)
        raise
    finally:
        _remove(owned)
    for folder in dict.fromkeys(target.parent if str(target.parent) else Path(".") for target in targets):
        _fsync(folder, folder=True)


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path in the target's folder; on success rename it to ``path``, on failure delete it.

    The temporary is fsynced before the rename and the folder after it; on any exception, Ctrl-C included,
    it is removed (a command's SIGTERM handler must raise, see :func:`lensmotion.cli.sigterm_raises_terminated`).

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
    with atomic_paths(path) as (temporary,):
        yield temporary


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
