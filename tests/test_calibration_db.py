"""Tests of the SQLite calibration database: round trip, latest-wins lookup, keys, and bad files."""

import sqlite3

import numpy as np
import pytest

from lensmotion import designers, units
from lensmotion.calibrate import Calibration
from lensmotion.calibration_db import SCHEMA_VERSION, CalibrationDB, CalibrationDBError, CalibrationKey


def _calibration(n_px, shift=-10.5):
    taps = 1 / np.sqrt(np.arange(1, n_px + 1))
    return Calibration((taps / taps.sum())[None, :], (0.0, -shift), "sqrt", "x", n_px, (shift, 0.0), 1.02, 3.5,
                       1.25, 0.01, 0.98, {"compared_interval": [10, 90]})


def test_store_find_round_trip_and_latest_wins(tmp_path):
    program = designers.parabolic(0.3, 1000, 20)
    key = CalibrationKey.from_program(program, units.Optics())
    with CalibrationDB(tmp_path / "cal.sqlite") as db:
        first = db.store(_calibration(170), key, sources={"reference": {"path": "ref.tif", "sha256": "ab"}},
                         program=program)
        second = db.store(_calibration(178), key)
        other = db.store(_calibration(44), CalibrationKey.from_program(designers.parabolic(0.3, 250, 14)))
        assert first < second < other
        found = db.find(key)
    assert found.n_px == 178 and found.metadata["id"] == second
    np.testing.assert_array_equal(found.kernel, _calibration(178).kernel)
    assert found.shift_px == (-10.5, 0.0) and found.axis == "x" and found.r_squared == 0.98
    with CalibrationDB(tmp_path / "cal.sqlite") as db:
        listing = db.list()
        assert [entry["n_px"] for entry in listing] == [170, 178, 44]
        assert db.get(first).metadata["sources"]["reference"]["sha256"] == "ab"
        assert db.find(CalibrationKey(exposure_s=0.5)) is None
        assert db.find(key, method="nonparametric") is None
        assert listing[0]["created_utc"].endswith("+00:00")
    with sqlite3.connect(tmp_path / "cal.sqlite") as connection:
        assert connection.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION


def test_keys_are_canonical():
    assert CalibrationKey(0.3, 1000, 20, "x").canonical() == CalibrationKey(0.30000000000000004, 1000.0, 20,
                                                                              "x").canonical()
    assert CalibrationKey(0.3, 1000).canonical() != CalibrationKey(0.4, 1000).canonical()
    with pytest.raises(ValueError, match="exposure_s"):
        CalibrationKey(exposure_s=0)
    with pytest.raises(ValueError, match="axis"):
        CalibrationKey(0.3, axis="z")


def test_corrupt_foreign_and_newer_files_are_refused(tmp_path):
    corrupt = tmp_path / "corrupt.sqlite"
    corrupt.write_bytes(b"this is not a database at all" * 100)
    with pytest.raises(CalibrationDBError, match="corrupt.sqlite"):
        CalibrationDB(corrupt)
    foreign = tmp_path / "foreign.sqlite"
    with sqlite3.connect(foreign) as connection:
        connection.execute("CREATE TABLE songs (title TEXT)")
    with pytest.raises(CalibrationDBError, match="another application"):
        CalibrationDB(foreign)
    newer = tmp_path / "newer.sqlite"
    with CalibrationDB(newer) as db:
        db.store(_calibration(10), CalibrationKey(0.3))
    with sqlite3.connect(newer) as connection:
        connection.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    with pytest.raises(CalibrationDBError, match="newer"):
        CalibrationDB(newer)
    with pytest.raises(CalibrationDBError, match="not a file"):
        CalibrationDB(tmp_path)


def test_failed_store_leaves_no_partial_row(tmp_path):
    db = CalibrationDB(tmp_path / "cal.sqlite")
    bad = _calibration(10)
    bad = Calibration(bad.kernel, bad.origin_rc, None, "x", 10, (0.0, 0.0), 1, 0, 1, 1, 1)
    with pytest.raises(CalibrationDBError):
        db.store(bad, CalibrationKey(0.3))
    assert db.list() == []
    db.close()


def test_reads_never_create_the_database_or_its_folder(tmp_path):
    missing = tmp_path / "no" / "such" / "cal.sqlite"
    db = CalibrationDB(missing)
    for read in (db.list, lambda: db.get(1), lambda: db.find(CalibrationKey(0.3))):
        with pytest.raises(CalibrationDBError, match=f"no such calibration database: {missing}"):
            read()
    assert not (tmp_path / "no").exists()
    missing.parent.mkdir(parents=True)
    stored = db.store(_calibration(12), CalibrationKey(0.3))
    assert missing.is_file() and db.get(stored).n_px == 12
    db.close()


def test_reads_leave_an_existing_file_untouched(tmp_path):
    """An existing database is opened read-only: a read of an empty SQLite file neither lays out the schema
    nor changes a byte, and a read-only file can be listed."""
    empty = tmp_path / "empty.sqlite"
    empty.write_bytes(b"")
    with CalibrationDB(empty) as db:
        assert db.list() == [] and db.get(1) is None and db.find(CalibrationKey(0.3)) is None
    assert empty.read_bytes() == b""
    path = tmp_path / "cal.sqlite"
    with CalibrationDB(path) as db:
        db.store(_calibration(12), CalibrationKey(0.3))
    before = path.read_bytes()
    path.chmod(0o444)
    try:
        with CalibrationDB(path) as db:
            assert [entry["n_px"] for entry in db.list()] == [12]
    finally:
        path.chmod(0o644)
    assert path.read_bytes() == before


def test_cli_reads_of_a_missing_database_fail_clearly_and_create_nothing(tmp_path, capsys):
    """`lensmotion calibrations` and `deblur --calibration` name the missing file and leave no trace of it."""
    from lensmotion.cli import main
    from lensmotion.image_io import write_image

    missing = tmp_path / "nowhere" / "cal.sqlite"
    assert main(["calibrations", "--db", str(missing)]) == 2
    assert f"no such calibration database: {missing}" in capsys.readouterr().err
    image = tmp_path / "blurred.tif"
    write_image(image, np.ones((8, 16), np.float32))
    program = tmp_path / "parabola.json"
    designers.parabolic(0.3, 1000, 20).save(program)
    for selection in (["1"], ["auto", "--key-from", str(program)]):
        assert main(["deblur", str(image), "--out", str(tmp_path / "out.tif"), "--calibration", *selection,
                     "--db", str(missing)]) == 2
        assert f"no such calibration database: {missing}" in capsys.readouterr().err
    assert not (tmp_path / "nowhere").exists() and not (tmp_path / "out.tif").exists()


def test_find_prefers_good_fits_then_r_squared_then_the_newest(tmp_path):
    from dataclasses import replace

    key = CalibrationKey.from_program(designers.parabolic(0.3, 1000, 20))
    good = _calibration(178)
    with CalibrationDB(tmp_path / "cal.sqlite") as db:
        best = db.store(replace(good, r_squared=0.995), key)
        db.store(replace(good, r_squared=0.97), key)
        db.store(replace(good, r_squared=0.42), key)
        edge = replace(good, n_px=2, r_squared=0.999, metadata={"n_range": [2, 300]})
        db.store(edge, key)
        assert db.find(key).metadata["id"] == best
        ranked = db.matching(key)
        assert [c.r_squared for c in ranked] == [0.995, 0.97, 0.999, 0.42], "poor fits (N at the edge) come last"
        assert db.prunable() == [2, 3, 4]
        assert db.prune() == [2, 3, 4]
        assert [row["id"] for row in db.list()] == [best]
        with pytest.raises(CalibrationDBError, match="no calibration with id 7"):
            db.delete([best, 7])
        assert [row["id"] for row in db.list()] == [best], "a failed delete deletes nothing"


def test_only_the_default_database_folder_is_created(tmp_path, monkeypatch):
    with CalibrationDB(tmp_path / "missing" / "cal.sqlite") as db:
        with pytest.raises(CalibrationDBError, match="does not exist"):
            db.store(_calibration(44), CalibrationKey(exposure_s=0.3))
    assert not (tmp_path / "missing").exists()
    monkeypatch.setattr("lensmotion.calibration_db.default_db_path", lambda: tmp_path / "data" / "cal.sqlite")
    with CalibrationDB() as db:
        db.store(_calibration(44), CalibrationKey(exposure_s=0.3))
        assert db.created and db.path.is_file()
    with CalibrationDB() as db:
        db.store(_calibration(44), CalibrationKey(exposure_s=0.3))
        assert not db.created
