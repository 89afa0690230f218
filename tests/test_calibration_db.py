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
    CalibrationDB(newer).close()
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
