"""Tests of lensmotion.atomic: atomic files (fsync, pairs, interrupts) and staged output folders."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from lensmotion.atomic import atomic_path, atomic_paths, staged_folder


def test_staged_files_move_in_on_success_and_keep_other_files(tmp_path):
    target = tmp_path / "new" / "out"
    with staged_folder(target) as stage:
        assert not target.exists() and stage.path.is_dir()
        (stage.path / "a.txt").write_text("a")
        (stage.path / "figures").mkdir()
        (stage.path / "figures" / "b.png").write_bytes(b"b")
        assert stage.final(stage.path / "figures" / "b.png") == target / "figures" / "b.png"
    assert (target / "a.txt").read_text() == "a" and (target / "figures" / "b.png").read_bytes() == b"b"
    with staged_folder(target) as stage:
        (stage.path / "a.txt").write_text("second")
    (target / "keep.txt").write_text("keep")
    assert (target / "a.txt").read_text() == "second" and (target / "keep.txt").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["new"], "no staging folder is left"


@pytest.mark.parametrize("failure", [RuntimeError, KeyboardInterrupt])
def test_a_failure_leaves_the_folder_as_it_was(tmp_path, failure):
    existing = tmp_path / "out"
    existing.mkdir()
    (existing / "a.txt").write_text("old")
    for target in (existing, tmp_path / "absent"):
        with pytest.raises(failure):
            with staged_folder(target) as stage:
                (stage.path / "a.txt").write_text("new")
                (stage.path / "b.txt").write_text("new")
                raise failure()
    assert sorted(p.name for p in existing.iterdir()) == ["a.txt"] and (existing / "a.txt").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"], "an absent folder is not created"


def test_a_file_in_the_way_is_refused(tmp_path):
    (tmp_path / "blocker").write_text("keep me")
    with pytest.raises(NotADirectoryError, match="exists and is not a folder"):
        with staged_folder(tmp_path / "blocker"):
            pass
    with pytest.raises(NotADirectoryError, match="exists and is not a folder"):
        with staged_folder(tmp_path / "blocker" / "out"):
            pass
    assert (tmp_path / "blocker").read_text() == "keep me"


def _names(folder):
    return sorted(path.name for path in folder.iterdir())


@pytest.fixture
def events(monkeypatch):
    """Record the os.fsync (by the path of the descriptor) and os.replace calls, in order."""
    log = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        log.append(("fsync", os.readlink(f"/proc/self/fd/{fd}")))
        real_fsync(fd)

    def replace(source, destination, **kwargs):
        log.append(("replace", os.fspath(source), os.fspath(destination)))
        real_replace(source, destination, **kwargs)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    return log


def test_the_file_is_fsynced_before_the_rename_and_the_folder_after(tmp_path, events):
    target = tmp_path / "out.bin"
    with atomic_path(target) as temporary:
        temporary.write_bytes(b"data")
    assert target.read_bytes() == b"data" and _names(tmp_path) == ["out.bin"]
    assert events == [("fsync", str(temporary)), ("replace", str(temporary), str(target)), ("fsync", str(tmp_path))]


def test_an_image_pair_renames_the_sidecar_before_the_image(tmp_path, events):
    """A reader never sees the new image with the old sidecar: both are complete and synced before the
    sidecar is renamed, and the image's rename comes last."""
    from lensmotion.image_io import read_image, write_image

    image = tmp_path / "cap.tif"
    write_image(image, np.zeros((4, 6), np.uint16), metadata={"run": "old"})
    events.clear()
    write_image(image, np.ones((4, 6), np.uint16), metadata={"run": "new"})
    replaced = [event[2] for event in events if event[0] == "replace"]
    assert replaced == [str(image) + ".json", str(image)]
    first_rename = next(index for index, event in enumerate(events) if event[0] == "replace")
    synced_before = {event[1] for event in events[:first_rename] if event[0] == "fsync"}
    assert {event[1] for event in events if event[0] == "replace"} <= synced_before, "both temporaries synced first"
    assert ("fsync", str(tmp_path)) in events[first_rename:]
    data, metadata = read_image(image)
    assert data.max() == 1 and metadata["run"] == "new" and _names(tmp_path) == ["cap.tif", "cap.tif.json"]


def test_a_failed_image_rename_restores_the_old_sidecar(tmp_path, monkeypatch):
    from lensmotion.image_io import read_image, write_image

    image = tmp_path / "cap.tif"
    write_image(image, np.zeros((4, 6), np.uint16), metadata={"run": "old"})
    before = {name: (tmp_path / name).read_bytes() for name in _names(tmp_path)}
    real_replace = os.replace

    def replace(source, destination, **kwargs):
        if os.fspath(destination) == str(image):
            raise PermissionError(13, "Permission denied", str(destination))
        real_replace(source, destination, **kwargs)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(PermissionError):
        write_image(image, np.ones((4, 6), np.uint16), metadata={"run": "new"})
    monkeypatch.undo()
    assert {name: (tmp_path / name).read_bytes() for name in _names(tmp_path)} == before
    assert read_image(image)[1]["run"] == "old"


@pytest.mark.parametrize("failure", [RuntimeError, KeyboardInterrupt])
def test_a_failure_inside_a_pair_leaves_the_old_files_and_no_temporaries(tmp_path, failure):
    (tmp_path / "a.txt").write_text("old a")
    with pytest.raises(failure):
        with atomic_paths(tmp_path / "a.txt", tmp_path / "a.txt.json") as (first, second):
            first.write_text("new a")
            second.write_text("new sidecar")
            raise failure()
    assert _names(tmp_path) == ["a.txt"] and (tmp_path / "a.txt").read_text() == "old a"


def test_ctrl_c_just_after_the_temporary_is_created_leaves_nothing(tmp_path, monkeypatch):
    """The temporary is owned by the cleanup before it exists: an interrupt right after creating it removes it."""
    real_open = os.open

    def open_then_interrupt(path, flags, *args, **kwargs):
        fd = real_open(path, flags, *args, **kwargs)
        if flags & os.O_CREAT and os.fspath(path).startswith(str(tmp_path)):
            os.close(fd)
            raise KeyboardInterrupt
        return fd

    (tmp_path / "out.bin").write_bytes(b"old")
    monkeypatch.setattr(os, "open", open_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(tmp_path / "out.bin") as temporary:
            temporary.write_bytes(b"new")
    monkeypatch.undo()
    assert _names(tmp_path) == ["out.bin"] and (tmp_path / "out.bin").read_bytes() == b"old"


_SLOW_WRITER = """
import sys, time
from lensmotion.atomic import atomic_path
from lensmotion.cli import sigterm_raises_terminated

with sigterm_raises_terminated(), atomic_path(sys.argv[1]) as temporary:
    with open(temporary, "wb") as handle:
        for chunk in range(300):
            handle.write(bytes([chunk % 256]) * (1 << 20))
            handle.flush()
            if chunk == 3:
                print("writing", flush=True)
            time.sleep(0.02)
"""


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_a_large_write_leaves_the_old_file_and_no_temporary(tmp_path, signum):
    """A real process writing a large file through atomic_path is interrupted (Ctrl-C) or terminated mid-write."""
    target = tmp_path / "big.bin"
    target.write_bytes(b"the previous file")
    process = subprocess.Popen([sys.executable, "-c", _SLOW_WRITER, str(target)], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    try:
        assert process.stdout.readline().strip() == "writing", process.stderr.read()
        assert [path.name for path in tmp_path.iterdir() if ".tmp" in path.name], "the write is under way"
        process.send_signal(signum)
        _, err = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode != 0, err
    assert _names(tmp_path) == ["big.bin"], "no temporary is left"
    assert target.read_bytes() == b"the previous file"
