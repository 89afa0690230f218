"""Property tests of the calibration database: damaged files raise CalibrationDBError or still read, nothing else."""

from __future__ import annotations

import functools
import sqlite3
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from lensmotion.calibrate import Calibration
from lensmotion.calibration_db import CalibrationDB, CalibrationDBError, CalibrationKey


@functools.cache
def _small_database():
    """The bytes of a valid database with a few rows, in 512-byte pages so that damage lands on data."""
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "cal.sqlite"
        with CalibrationDB(path) as db:
            for n_px in (3, 5, 8):
                kernel = np.full((1, n_px), 1 / n_px)
                db.store(Calibration(kernel, (0.0, 1.5), "sqrt", "x", n_px, (-1.5, 0.0), 1.0, 0.0, 0.1, 0.01, 0.97,
                                     {"n_range": [2, 40]}), CalibrationKey(0.3, 100, 14, "x"),
                         sources={"capture": {"path": "cap.tif", "sha256": "ab" * 32}}, program={"exposure_s": 0.3})
        connection = sqlite3.connect(path, isolation_level=None)
        connection.execute("PRAGMA page_size = 512")
        connection.execute("VACUUM")
        connection.close()
        return path.read_bytes()


def _read_everything(path):
    key = CalibrationKey(0.3, 100, 14, "x")
    with CalibrationDB(path) as db:
        db.list()
        db.matching(key)
        db.find(key, method="sqrt")
        db.prunable()
        for calibration_id in range(4):
            db.get(calibration_id)


@given(flips=st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.integers(1, 255)), max_size=12),
       keep=st.one_of(st.none(), st.floats(0, 1)))
def test_damaged_files_read_or_raise_the_module_error(flips, keep):
    """Flip bytes of a small valid file and cut it short: every read works or raises CalibrationDBError."""
    data = bytearray(_small_database())
    for where, mask in flips:
        data[int(where * len(data))] ^= mask
    if keep is not None:
        del data[int(keep * len(data)):]
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "damaged.sqlite"
        path.write_bytes(bytes(data))
        try:
            _read_everything(path)
        except CalibrationDBError as error:
            assert str(path) in str(error)
