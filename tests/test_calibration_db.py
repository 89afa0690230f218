"""Tests of the SQLite calibration database: round trip, lookup, keys, concurrent creation, locks, damaged files."""

import contextlib
import re
import sqlite3
import threading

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


def _store_when_released(path, barrier):
    """Child process: wait for the others, then store two fits into ``path`` (exit status 1 on any error)."""
    import sys
    import traceback

    try:
        barrier.wait(timeout=60)
        with CalibrationDB(path) as db:
            for n_px in (20, 21):
                db.store(_calibration(n_px), CalibrationKey(0.3))
    except BaseException:
        traceback.print_exc()
        sys.exit(1)


def test_processes_creating_a_new_database_at_once_all_store(tmp_path):
    """Several processes storing into the same new database: the first creates it, none fails, no row is lost."""
    import multiprocessing

    context = multiprocessing.get_context("fork")
    processes_per_round, rounds = 4, 10
    for round_number in range(rounds):
        path = tmp_path / f"race-{round_number}.sqlite"
        barrier = context.Barrier(processes_per_round)
        children = [context.Process(target=_store_when_released, args=(path, barrier))
                    for _ in range(processes_per_round)]
        for child in children:
            child.start()
        for child in children:
            child.join(timeout=120)
        assert [child.exitcode for child in children] == [0] * processes_per_round, f"round {round_number}"
        with CalibrationDB(path) as db:
            assert sorted(row["n_px"] for row in db.list()) == sorted([20, 21] * processes_per_round)
        with sqlite3.connect(path) as connection:
            assert connection.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
            assert connection.execute("SELECT count(*) FROM meta").fetchone()[0] == 1


def _hold_lock(path, mode, seconds, locked, released):
    """Thread: ``BEGIN <mode>`` on ``path``, set ``locked``, roll back after ``seconds``, then set ``released``."""
    import time

    connection = sqlite3.connect(path, isolation_level=None)
    try:
        connection.execute(f"BEGIN {mode}")
        locked.set()
        time.sleep(seconds)
        connection.execute("ROLLBACK")
    finally:
        connection.close()
        released.set()


@contextlib.contextmanager
def _locked(path, seconds, mode="EXCLUSIVE"):
    """Another connection (in a thread) holds ``path`` locked for ``seconds``; yields the event set on release."""
    locked, released = threading.Event(), threading.Event()
    holder = threading.Thread(target=_hold_lock, args=(path, mode, seconds, locked, released))
    holder.start()
    try:
        assert locked.wait(10)
        yield released
    finally:
        holder.join()


def _stored_once(tmp_path):
    path = tmp_path / "cal.sqlite"
    with CalibrationDB(path) as db:
        db.store(_calibration(10), CalibrationKey(0.3))
    return path


@pytest.mark.parametrize("mode", ["IMMEDIATE", "EXCLUSIVE"])
def test_a_store_into_a_locked_database_says_so_after_the_timeout(tmp_path, mode):
    path = _stored_once(tmp_path)
    db = CalibrationDB(path, timeout=0.2)
    with _locked(path, 3.0, mode):
        with pytest.raises(CalibrationDBError, match=f"{re.escape(str(path))}: locked by another process") as raised:
            db.store(_calibration(12), CalibrationKey(0.3))
        assert "corrupt" not in str(raised.value)
        if mode == "EXCLUSIVE":
            for read in (lambda: CalibrationDB(path, timeout=0.2), db.list):
                with pytest.raises(CalibrationDBError, match="locked by another process"):
                    read()
        else:
            assert [row["n_px"] for row in db.list()] == [10], "a writer's lock does not stop readers"
    db.close()
    with CalibrationDB(path) as db:
        assert [row["n_px"] for row in db.list()] == [10], "the refused store wrote nothing"


def test_a_store_waits_for_a_lock_held_briefly(tmp_path):
    import inspect

    from lensmotion import calibration_db

    assert calibration_db.DEFAULT_LOCK_TIMEOUT_S >= 30
    assert inspect.signature(CalibrationDB).parameters["timeout"].default is None, "None means the module default"
    path = _stored_once(tmp_path)
    with CalibrationDB(path) as db:
        assert db.timeout == calibration_db.DEFAULT_LOCK_TIMEOUT_S
        with _locked(path, 1.0) as released:
            stored = db.store(_calibration(12), CalibrationKey(0.3))
            assert released.is_set(), "the store went through only once the lock was released"
    with CalibrationDB(path) as db:
        assert db.get(stored).n_px == 12


def test_cli_calibrate_keeps_the_fit_when_the_database_is_locked(tmp_path, capsys, monkeypatch, cli_still_pair):
    """The finished fit is written to a JSON file next to the database (usable as `deblur --psf`)."""
    import json

    from lensmotion.cli import main
    from lensmotion.cli.deblur import load_psf_file

    monkeypatch.setattr("lensmotion.calibration_db.DEFAULT_LOCK_TIMEOUT_S", 0.2)
    program = designers.parabolic(0.3, 60 / units.DEFAULT_PX_PER_POSITION, 14)
    cli_still_pair(program, (32, 400))
    capsys.readouterr()
    path = _stored_once(tmp_path)
    with _locked(path, 3.0):
        status = main(["calibrate", "--reference", str(tmp_path / "ref.tif"), "--capture", str(tmp_path / "cap.tif"),
                       "--db", str(path)])
    err = capsys.readouterr().err
    assert status == 2 and "locked by another process" in err and str(path) in err
    kept = sorted(tmp_path.glob("cal.unstored-*.json"))
    assert len(kept) == 1 and str(kept[0]) in err
    record = json.loads(kept[0].read_text())
    assert record["key"] == json.loads(CalibrationKey.from_program(program, units.Optics()).canonical())
    assert record["program"]["exposure_s"] == 0.3 and record["sources"]["capture"]["sha256"]
    assert "locked by another process" in record["error"] and record["database"] == str(path)
    n_px = record["calibration"]["n_px"]
    assert abs(n_px - 60) <= 3 and load_psf_file(kept[0]).shape == (1, n_px)
    with CalibrationDB(path) as db:
        assert [row["n_px"] for row in db.list()] == [10]


def _damage_row(path, column, value):
    with sqlite3.connect(path) as connection:
        connection.execute(f"UPDATE calibrations SET {column} = ? WHERE id = 2", (value,))
    connection.close()


def _reads(db):
    """Every public read of a database, by name."""
    key = CalibrationKey(0.3)
    return {"list": db.list, "get": lambda: db.get(2), "find": lambda: db.find(key),
            "matching": lambda: db.matching(key), "prunable": db.prunable}


@pytest.mark.parametrize(("column", "value"), [
    ("metadata_json", '{"axis": "x", "n_ra'), ("metadata_json", "[1, 2]"), ("metadata_json", '{"n_range": [2]}'),
    ("key_json", "not json"), ("sources_json", 5), ("kernel_shape", "[3, 7]"), ("kernel_shape", '"x"'),
    ("kernel_dtype", "|O"), ("kernel_dtype", "<c16"), ("kernel", "text, not bytes"), ("r_squared", "high"),
    ("n_px", "many"), ("method", 7), ("method", "sqrtt"), ("origin_row", b"\x00"),
])
def test_damaged_rows_raise_the_module_error_naming_the_file_and_row(tmp_path, column, value):
    path = tmp_path / "cal.sqlite"
    with CalibrationDB(path) as db:
        for n_px in (10, 11, 12):
            db.store(_calibration(n_px), CalibrationKey(0.3))
    _damage_row(path, column, value)
    with CalibrationDB(path) as db:
        for name, read in _reads(db).items():
            if column == "key_json" and name in ("find", "matching"):
                continue  # the damaged key matches no lookup
            with pytest.raises(CalibrationDBError, match=rf"{re.escape(str(path))}.*calibration 2\b") as raised:
                read()
            assert "damaged" in str(raised.value), name
        assert db.get(1).n_px == 10, "undamaged rows still read"


def _stored_file(tmp_path):
    path = tmp_path / "cal.sqlite"
    with CalibrationDB(path) as db:
        for n_px in range(10, 40):
            db.store(_calibration(n_px), CalibrationKey(0.3 + n_px / 1000), sources={"note": "x" * 200})
    return path


@pytest.mark.parametrize("fraction", [0.01, 0.5, 0.9])
def test_truncated_files_raise_the_module_error_naming_the_file(tmp_path, fraction):
    path = _stored_file(tmp_path)
    data = path.read_bytes()
    path.write_bytes(data[:int(len(data) * fraction)])
    with pytest.raises(CalibrationDBError, match=str(path)):
        with CalibrationDB(path) as db:
            for read in _reads(db).values():
                read()


def test_flipped_bytes_and_foreign_files_raise_the_module_error_naming_the_file(tmp_path):
    path = _stored_file(tmp_path)
    data = bytearray(path.read_bytes())
    for offset in range(4096, len(data), 97):
        data[offset] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(CalibrationDBError, match=str(path)):
        with CalibrationDB(path) as db:
            for read in _reads(db).values():
                read()
    for content in (b"SQLite format 3\x00" + b"\xff" * 200, b"\x00" * 5000, b"PNG" * 10):
        path.write_bytes(content)
        with pytest.raises(CalibrationDBError, match=str(path)):
            with CalibrationDB(path) as db:
                db.list()


def test_a_damaged_row_is_listed_as_damaged_and_can_be_deleted(tmp_path, capsys):
    """`lensmotion calibrations` shows a row that does not decode as DAMAGED instead of failing the whole listing,
    and `--delete` removes it; the other rows are untouched."""
    from lensmotion.cli import main

    path = tmp_path / "cal.sqlite"
    with CalibrationDB(path) as db:
        for n_px in (10, 11, 12):
            db.store(_calibration(n_px), CalibrationKey(0.3))
    _damage_row(path, "metadata_json", '{"axis": "x", "n_ra')
    assert main(["calibrations", "--db", str(path)]) == 0
    listing = capsys.readouterr().out
    assert "3 calibration(s)" in listing and "   2  DAMAGED:" in listing and "calibration 2" in listing
    assert main(["calibrations", "--db", str(path), "--delete", "2"]) == 0
    assert "deleted 1 calibration(s)" in capsys.readouterr().out
    with CalibrationDB(path) as db:
        assert [row["id"] for row in db.list()] == [1, 3]
