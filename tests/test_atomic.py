"""Tests of lensmotion.atomic's output folders: staged files move in together on success and vanish on failure."""

from __future__ import annotations

import pytest

from lensmotion.atomic import staged_folder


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
