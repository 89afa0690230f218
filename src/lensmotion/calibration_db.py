"""Calibration database: calibrated PSFs in SQLite, keyed by the lens and motion-program parameters.

One file (default ``platformdirs.user_data_dir("lensmotion")/calibrations.sqlite``) holds a ``meta`` table
naming the application, ``PRAGMA user_version`` for the schema version, and one row per calibration: the key
(canonical JSON plus indexed columns), the kernel as a blob with its dtype and shape, the fit figures, the UTC
ISO time it was made, and what it was made from (input paths and SHA-256 hashes, the program JSON). Reads open
the file read-only and never create it; writes create it and run in ``BEGIN IMMEDIATE`` transactions, the
schema's creation included, so processes storing into one new file at once all succeed. A file another process
holds locked is waited for (:data:`DEFAULT_LOCK_TIMEOUT_S`), then reported as locked. A corrupt or truncated
file, a damaged row, a foreign SQLite database or a newer schema raises :class:`CalibrationDBError` naming the
file (and the row). :func:`keep_unstored_fit` saves a fit that could not be stored, so it is not lost.
"""

from __future__ import annotations

import contextlib
import datetime
import hashlib
import json
import math
import os
import sqlite3
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from lensmotion.calibrate import Calibration, fit_problems

__all__ = ["SCHEMA_VERSION", "DEFAULT_LOCK_TIMEOUT_S", "CalibrationKey", "CalibrationDB", "CalibrationDBError",
           "default_db_path", "file_sha256", "keep_unstored_fit"]

#: Version of the database layout, stored in ``PRAGMA user_version``.
SCHEMA_VERSION = 1
#: Seconds a read or a write waits for a lock another process holds on the database before it gives up.
DEFAULT_LOCK_TIMEOUT_S = 30.0
_APPLICATION = "lensmotion-calibrations"

#: The layout, one statement each, run inside the creating transaction (idempotent, as a second line of defence).
_SCHEMA = (
    "CREATE TABLE IF NOT EXISTS meta (name TEXT PRIMARY KEY, value TEXT NOT NULL)",
    """CREATE TABLE IF NOT EXISTS calibrations (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    key_json TEXT NOT NULL,
    exposure_s REAL, displacement_positions REAL, n_segments INTEGER, axis TEXT, focal_length_mm REAL,
    px_per_position REAL, designer TEXT,
    method TEXT NOT NULL, n_px INTEGER, shift_x_px REAL NOT NULL, shift_y_px REAL NOT NULL,
    gain REAL, "offset" REAL, rms_residual REAL, relative_residual REAL, r_squared REAL,
    kernel BLOB NOT NULL, kernel_dtype TEXT NOT NULL, kernel_shape TEXT NOT NULL,
    origin_row REAL NOT NULL, origin_col REAL NOT NULL,
    created_utc TEXT NOT NULL, sources_json TEXT NOT NULL, program_json TEXT, metadata_json TEXT NOT NULL
)""",
    "CREATE INDEX IF NOT EXISTS calibrations_key ON calibrations (key_json, id)",
)
#: Exceptions that decoding a damaged row can raise (bad JSON, missing keys, wrong types, impossible shapes).
_DECODE_ERRORS = (ValueError, TypeError, KeyError, AttributeError, IndexError, OverflowError)
_NULLABLE_FLOATS = ("gain", "offset", "rms_residual", "relative_residual", "r_squared")
_FLOATS = ("shift_x_px", "shift_y_px", "origin_row", "origin_col")


def _is_locked(error):
    """Whether an SQLite error means another connection holds a lock (SQLITE_BUSY or SQLITE_LOCKED)."""
    return getattr(error, "sqlite_errorcode", None) in (sqlite3.SQLITE_BUSY, sqlite3.SQLITE_LOCKED) or \
        "database is locked" in str(error) or "database table is locked" in str(error)


def _json_object(text, what):
    """A JSON object (dict) from a stored column; anything else raises ValueError or TypeError."""
    if not isinstance(text, str):
        raise TypeError(f"{what} is {type(text).__name__}, not JSON text")
    value = json.loads(text)
    if not isinstance(value, dict):
        raise ValueError(f"{what} is not a JSON object")
    return value


def _number(data, name, *, nullable=False, integer=False):
    """A stored numeric column as float (int for ``integer``); NULL gives NaN (None for ``integer``) if allowed."""
    value = data[name]
    if value is None and nullable:
        return None if integer else math.nan
    allowed = (int,) if integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, allowed):
        raise TypeError(f"{name} is {type(value).__name__} {value!r}, not a number")
    return int(value) if integer else float(value)


def _kernel(data):
    """The kernel array of a stored row: a float blob of the stored 2-D shape."""
    blob, dtype = data["kernel"], np.dtype(data["kernel_dtype"])
    if not isinstance(blob, bytes):
        raise TypeError(f"kernel is {type(blob).__name__}, not a blob")
    if dtype.kind != "f":
        raise ValueError(f"kernel dtype {dtype} is not a floating-point type")
    shape = json.loads(data["kernel_shape"])
    if not (isinstance(shape, list) and len(shape) == 2 and all(type(n) is int and n > 0 for n in shape)):
        raise ValueError(f"kernel shape {shape!r} is not two positive integers")
    return np.frombuffer(blob, dtype=dtype).reshape(shape).astype(np.float64)


def _quality_rank(calibration):
    """Sort key, best first: no fit problems, then highest R^2, then newest (largest id)."""
    r_squared = calibration.r_squared if math.isfinite(calibration.r_squared) else -math.inf
    return (bool(fit_problems(calibration)), -r_squared, -int(calibration.metadata["id"]))


class CalibrationDBError(RuntimeError):
    """The database file cannot be used: corrupt, damaged rows, locked, not a lensmotion database, or newer."""


def default_db_path():
    """``<user data dir>/lensmotion/calibrations.sqlite`` (platformdirs)."""
    import platformdirs

    return Path(platformdirs.user_data_dir("lensmotion")) / "calibrations.sqlite"


def file_sha256(path):
    """SHA-256 hex digest of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _canonical_number(value):
    if value is None:
        return None
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"calibration key values must be finite, got {value!r}")
    return int(value) if value.is_integer() else round(value, 9)


@dataclass(frozen=True)
class CalibrationKey:
    """What a calibration is valid for: the lens set-up and the motion program.

    Parameters
    ----------
    exposure_s : float
        Exposure time T (s).
    displacement_positions : float, optional
        Parabola displacement d (positions).
    n_segments : int, optional
        Number of segments N_s.
    axis : str, optional
        Motion axis 'x' or 'y'.
    focal_length_mm : float, optional
        Zoom setting.
    px_per_position : float, optional
        Image shift per lens position g.
    designer : str, optional
        Designer name ('parabolic', 'cross', ...).
    extra : dict, optional
        Further JSON-ready distinguishing parameters.
    """

    exposure_s: float
    displacement_positions: float = None
    n_segments: int = None
    axis: str = None
    focal_length_mm: float = None
    px_per_position: float = None
    designer: str = None
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.exposure_s is None or not float(self.exposure_s) > 0:
            raise ValueError(f"a calibration key needs a positive exposure_s, got {self.exposure_s!r}")
        if self.axis not in (None, "x", "y"):
            raise ValueError(f"key axis must be 'x', 'y' or None, got {self.axis!r}")
        json.dumps(self.extra)

    @classmethod
    def from_program(cls, program, optics=None, **extra):
        """Key of a motion program (its designer parameters) and optics."""
        design = program.design
        return cls(exposure_s=program.exposure_s, displacement_positions=design.get("displacement_positions"),
                   n_segments=design.get("n_segments"), axis=design.get("axis"),
                   focal_length_mm=optics.focal_length_mm if optics else None,
                   px_per_position=optics.px_per_position if optics else None,
                   designer=design.get("designer", program.name), extra=extra)

    def canonical(self):
        """Canonical JSON string (sorted keys, normalised numbers): equal keys give equal strings."""
        data = asdict(self)
        for name in ("exposure_s", "displacement_positions", "n_segments", "focal_length_mm", "px_per_position"):
            data[name] = _canonical_number(data[name])
        return json.dumps(data, sort_keys=True, separators=(",", ":"))


class CalibrationDB:
    """A calibration database file.

    Reading (:meth:`get`, :meth:`find`, :meth:`list`) opens the file read-only and never creates it or its
    folder: a missing file raises :class:`CalibrationDBError` "no such calibration database". :meth:`store`
    creates the file and its folder when absent.

    Parameters
    ----------
    path : str or os.PathLike, optional
        The SQLite file (default :func:`default_db_path`). An existing file is opened read-only and checked
        at once (corrupt, foreign or newer files raise :class:`CalibrationDBError`). Only the default file's
        folder is created when missing; a given path's folder must exist, as for every other output.
    timeout : float, optional
        Seconds every read and write waits while another process holds the file locked (default
        :data:`DEFAULT_LOCK_TIMEOUT_S`, 30 s); then :class:`CalibrationDBError` says the file is "locked by
        another process" and nothing is written.

    Attributes
    ----------
    created : bool
        True once :meth:`store` has laid out a new database (so a caller can say where it is).
    timeout : float
        The lock timeout in seconds.
    """

    def __init__(self, path=None, *, timeout=None):
        self.path = Path(path) if path is not None else default_db_path()
        self.timeout = float(DEFAULT_LOCK_TIMEOUT_S if timeout is None else timeout)
        if not self.timeout >= 0:
            raise ValueError(f"timeout must be a non-negative number of seconds, got {timeout!r}")
        self._creates_folder = path is None
        self.created = False
        self._connection = None
        self._writable = False
        self._empty = False
        if self.path.exists():
            self._open(write=False)

    def _failure(self, error, message):
        """The :class:`CalibrationDBError` for an SQLite ``error``: "locked by another process", or ``message``."""
        if _is_locked(error):
            return CalibrationDBError(f"{self.path}: locked by another process (waited {self.timeout:g} s); nothing "
                                      "was changed, try again once the other lensmotion command has finished")
        return CalibrationDBError(f"{self.path}: {message} ({error})")

    def _open(self, *, write):
        """Connect read-only (the file must exist) or for writing (created with its folder when absent)."""
        self._close_quietly()
        if self.path.exists() and not self.path.is_file():
            raise CalibrationDBError(f"{self.path}: is not a file")
        if not write and not self.path.exists():
            raise CalibrationDBError(f"no such calibration database: {self.path}; store one with "
                                     "`lensmotion calibrate`")
        try:
            if write:
                if not self.path.parent.is_dir():
                    if not self._creates_folder:
                        raise CalibrationDBError(f"{self.path}: folder {self.path.parent} does not exist; create it "
                                                 "first (only the default database's folder is created)")
                    self.path.parent.mkdir(parents=True, exist_ok=True)
                self._connection = sqlite3.connect(self.path, timeout=self.timeout)
            else:
                self._connection = sqlite3.connect(self.path.resolve().as_uri() + "?mode=ro", uri=True,
                                                   timeout=self.timeout)
            self._writable, self._empty = write, False
            self._check_or_create()
        except CalibrationDBError:
            self._close_quietly()
            raise
        except (sqlite3.DatabaseError, UnicodeDecodeError) as error:
            self._close_quietly()
            raise self._failure(error, "not a usable SQLite database; is the file corrupt?") from None

    def _close_quietly(self):
        connection = getattr(self, "_connection", None)
        if connection is not None:
            connection.close()
            self._connection = None
            self._writable = False

    @contextlib.contextmanager
    def _write_transaction(self):
        """``BEGIN IMMEDIATE`` (waits up to :attr:`timeout` for other writers), commit on success, else roll back."""
        connection = self._connection
        connection.execute("BEGIN IMMEDIATE")
        try:
            yield connection
            connection.commit()
        except BaseException:
            with contextlib.suppress(sqlite3.Error):
                connection.rollback()
            raise

    def _check_or_create(self):
        """Check the layout; a writer lays it out in the same write transaction, so concurrent creators agree."""
        if not self._writable:
            self._check_layout()
            return
        with self._write_transaction():
            self._check_layout()

    def _check_layout(self):
        connection = self._connection
        tables = {row[0] for row in connection.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        if not tables:
            if not self._writable:
                self._empty = True  # an empty SQLite file: nothing stored yet, the first store lays out the schema
                return
            for statement in _SCHEMA:
                connection.execute(statement)
            connection.execute("INSERT OR IGNORE INTO meta VALUES ('application', ?)", (_APPLICATION,))
            connection.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
            self.created = True
            return
        application = None
        if "meta" in tables:
            row = connection.execute("SELECT value FROM meta WHERE name = 'application'").fetchone()
            application = row[0] if row else None
        if application != _APPLICATION or "calibrations" not in tables:
            raise CalibrationDBError(f"{self.path}: an SQLite database of another application (tables "
                                     f"{', '.join(sorted(map(str, tables)))}), not a lensmotion calibration database")
        version = connection.execute("PRAGMA user_version").fetchone()[0]
        if version > SCHEMA_VERSION:
            raise CalibrationDBError(f"{self.path}: schema version {version} is newer than this lensmotion "
                                     f"understands ({SCHEMA_VERSION}); upgrade lensmotion")

    def close(self):
        """Close the connection."""
        self._close_quietly()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def store(self, calibration, key, *, sources=None, program=None):
        """Store a calibration under a key in one transaction.

        Parameters
        ----------
        calibration : Calibration
        key : CalibrationKey
        sources : dict, optional
            JSON-ready description of the inputs, e.g. ``{"reference": {"path": ..., "sha256": ...}}``.
        program : MotionProgram or dict, optional
            The motion program (stored as JSON).

        Returns
        -------
        int
            Row id.

        Raises
        ------
        CalibrationDBError
            The file is corrupt, foreign or newer, its folder is missing, or another process kept it locked for
            longer than :attr:`timeout` ("locked by another process"); nothing is stored then, and
            :func:`keep_unstored_fit` can save the fit elsewhere.
        """
        if not isinstance(calibration, Calibration):
            raise ValueError(f"expected a Calibration, got {type(calibration).__name__}")
        if not isinstance(key, CalibrationKey):
            raise ValueError(f"expected a CalibrationKey, got {type(key).__name__}")
        program_json = None
        if program is not None:
            program_json = json.dumps(program if isinstance(program, dict) else program.to_dict(), sort_keys=True)
        kernel = np.ascontiguousarray(calibration.kernel, dtype=np.float64)
        row = {
            "key_json": key.canonical(), "exposure_s": key.exposure_s,
            "displacement_positions": key.displacement_positions, "n_segments": key.n_segments, "axis": key.axis,
            "focal_length_mm": key.focal_length_mm, "px_per_position": key.px_per_position,
            "designer": key.designer, "method": calibration.method, "n_px": calibration.n_px,
            "shift_x_px": calibration.shift_px[0], "shift_y_px": calibration.shift_px[1],
            "gain": calibration.gain, "offset": calibration.offset, "rms_residual": calibration.rms_residual,
            "relative_residual": calibration.relative_residual, "r_squared": calibration.r_squared,
            "kernel": kernel.tobytes(), "kernel_dtype": kernel.dtype.str, "kernel_shape": json.dumps(kernel.shape),
            "origin_row": float(calibration.origin_rc[0]), "origin_col": float(calibration.origin_rc[1]),
            "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "sources_json": json.dumps(sources or {}, sort_keys=True), "program_json": program_json,
            "metadata_json": json.dumps({"axis": calibration.axis, **calibration.metadata}, sort_keys=True),
        }
        columns = ", ".join(f'"{name}"' for name in row)
        placeholders = ", ".join(f":{name}" for name in row)
        try:
            if not self._writable:
                self._open(write=True)
            with self._write_transaction() as connection:
                cursor = connection.execute(f"INSERT INTO calibrations ({columns}) VALUES ({placeholders})", row)
        except sqlite3.DatabaseError as error:
            raise self._failure(error, "cannot store the calibration") from None
        return int(cursor.lastrowid)

    def _record(self, row):
        """A :class:`Calibration` from one ``SELECT *`` row (id, time, key and sources in its metadata).

        A row that does not decode (damaged JSON, wrong types, a kernel blob that does not fit its shape)
        raises :class:`CalibrationDBError` naming the file and the row id.
        """
        data = dict(zip([d[0] for d in self._cursor_description], row))
        row_id = data.get("id")
        try:
            kernel = _kernel(data)
            metadata = _json_object(data["metadata_json"], "metadata_json")
            axis = metadata.pop("axis")
            if axis not in ("x", "y"):
                raise ValueError(f"axis is {axis!r}, not 'x' or 'y'")
            method, created_utc = data["method"], data["created_utc"]
            if method not in ("sqrt", "nonparametric") or not isinstance(created_utc, str):
                raise ValueError(f"method {method!r} or created_utc {created_utc!r} is not valid")
            metadata.update({"id": _number(data, "id", integer=True), "created_utc": created_utc,
                             "key": _json_object(data["key_json"], "key_json"),
                             "sources": _json_object(data["sources_json"], "sources_json")})
            floats = {name: _number(data, name) for name in _FLOATS}
            floats.update({name: _number(data, name, nullable=True) for name in _NULLABLE_FLOATS})
            calibration = Calibration(kernel, (floats["origin_row"], floats["origin_col"]), method, axis,
                                      _number(data, "n_px", nullable=True, integer=True),
                                      (floats["shift_x_px"], floats["shift_y_px"]), floats["gain"], floats["offset"],
                                      floats["rms_residual"], floats["relative_residual"], floats["r_squared"],
                                      metadata)
            _quality_rank(calibration)
        except _DECODE_ERRORS as error:
            raise CalibrationDBError(f"{self.path}: calibration {row_id!r} is damaged and cannot be read "
                                     f"({type(error).__name__}: {error}); is the file corrupt?") from None
        return calibration

    def _query(self, sql, parameters=()):
        if self._connection is None:
            self._open(write=False)
        if self._empty and not self._writable:
            return []
        try:
            cursor = self._connection.execute(sql, parameters)
            self._cursor_description = cursor.description
            return cursor.fetchall()
        except (sqlite3.DatabaseError, UnicodeDecodeError) as error:
            raise self._failure(error, "cannot read calibrations; is the file corrupt?") from None

    def matching(self, key, *, method=None):
        """Every calibration stored under ``key`` (optionally of one method), best first.

        Best means: fits without :func:`~lensmotion.calibrate.fit_problems` before poor ones (stored with
        ``--accept-poor-fit``), then the highest R^2, then the newest.

        Parameters
        ----------
        key : CalibrationKey
        method : {'sqrt', 'nonparametric'}, optional

        Returns
        -------
        list of Calibration
        """
        sql = "SELECT * FROM calibrations WHERE key_json = ?"
        parameters = [key.canonical()]
        if method is not None:
            sql += " AND method = ?"
            parameters.append(method)
        records = [self._record(row) for row in self._query(sql, parameters)]
        return sorted(records, key=_quality_rank)

    def find(self, key, *, method=None):
        """The best calibration stored under ``key`` (see :meth:`matching`), or None."""
        records = self.matching(key, method=method)
        return records[0] if records else None

    def from_sources(self, sha256_by_role, *, method, axis):
        """Ids of the calibrations fitted from exactly these input files, with this method along this axis.

        A batch uses it to skip pairs that are calibrated already (:mod:`lensmotion.pairs`). Only the ids, the
        method and the recorded sources are read, so a damaged kernel elsewhere does not stop the look-up.

        Parameters
        ----------
        sha256_by_role : dict
            ``{"reference": hex digest, "capture": hex digest}`` (:func:`file_sha256` of each file).
        method : {'sqrt', 'nonparametric'}
        axis : {'x', 'y'}

        Returns
        -------
        list of int
            Matching ids, oldest first (empty when the database does not exist yet).
        """
        if self._connection is None and not self.path.exists():
            return []
        rows = self._query("SELECT id, sources_json, metadata_json FROM calibrations WHERE method = ? ORDER BY id",
                           (method,))
        found = []
        for row_id, sources_json, metadata_json in rows:
            try:
                sources, metadata = json.loads(sources_json), json.loads(metadata_json)
                recorded = {role: sources[role]["sha256"] for role in sha256_by_role}
            except (TypeError, ValueError, KeyError):
                continue
            if recorded == dict(sha256_by_role) and isinstance(metadata, dict) and metadata.get("axis") == axis:
                found.append(int(row_id))
        return found

    def get(self, calibration_id):
        """The calibration with row id ``calibration_id``, or None."""
        rows = self._query("SELECT * FROM calibrations WHERE id = ?", (int(calibration_id),))
        return self._record(rows[0]) if rows else None

    def delete(self, calibration_ids):
        """Delete calibrations by row id in one transaction; unknown ids raise and delete nothing.

        Parameters
        ----------
        calibration_ids : iterable of int

        Returns
        -------
        list of int
            The deleted ids.
        """
        ids = sorted({int(value) for value in calibration_ids})
        if not ids:
            return []
        known = {row[0] for row in self._query("SELECT id FROM calibrations")}
        missing = [value for value in ids if value not in known]
        if missing:
            raise CalibrationDBError(f"{self.path}: no calibration with id {', '.join(map(str, missing))}; "
                                     "nothing deleted")
        try:
            if not self._writable:
                self._open(write=True)
            with self._write_transaction() as connection:
                connection.executemany("DELETE FROM calibrations WHERE id = ?", [(value,) for value in ids])
        except sqlite3.DatabaseError as error:
            raise self._failure(error, "cannot delete calibrations") from None
        return ids

    def prunable(self):
        """Ids that :meth:`prune` removes: every poor fit, and for each key and method all but the best fit.

        Returns
        -------
        list of int
        """
        groups = {}
        for row in self._query("SELECT * FROM calibrations ORDER BY id"):
            record = self._record(row)
            groups.setdefault((json.dumps(record.metadata["key"], sort_keys=True), record.method), []).append(record)
        doomed = []
        for records in groups.values():
            ranked = sorted(records, key=_quality_rank)
            doomed += [r.metadata["id"] for index, r in enumerate(ranked) if index > 0 or fit_problems(r)]
        return sorted(doomed)

    def prune(self):
        """Delete what :meth:`prunable` lists; return the deleted ids."""
        return self.delete(self.prunable())

    def list(self, *, damaged="raise"):
        """Summaries (dicts, no kernels) of every stored calibration, oldest first, with their fit problems.

        Parameters
        ----------
        damaged : {'raise', 'report'}, optional
            What a row that cannot be decoded does: raise :class:`CalibrationDBError` (default), or appear as
            ``{"id": ..., "damaged": "why"}`` so that it can still be listed and deleted.
        """
        if damaged not in ("raise", "report"):
            raise ValueError(f"damaged must be 'raise' or 'report', got {damaged!r}")
        rows = self._query("SELECT * FROM calibrations ORDER BY id")
        summaries = []
        for row in rows:
            try:
                record = self._record(row)
            except CalibrationDBError as error:
                if damaged == "raise":
                    raise
                columns = [description[0] for description in self._cursor_description]
                summaries.append({"id": int(row[columns.index("id")]), "damaged": str(error)})
                continue
            summaries.append({"id": record.metadata["id"], "key": record.metadata["key"], "method": record.method,
                              "n_px": record.n_px, "shift_px": list(record.shift_px),
                              "rms_residual": record.rms_residual, "r_squared": record.r_squared,
                              "created_utc": record.metadata["created_utc"], "problems": fit_problems(record)})
        return summaries


def keep_unstored_fit(db_path, calibration, key, *, sources=None, program=None, error=None):
    """Save a fit that could not be stored in the database to a JSON file, so the work is not lost.

    The file is written atomically beside the database (else in the working folder, else the temporary folder)
    as ``<database stem>.unstored-<UTC time>-<process id>.json``. It holds the calibration
    (:meth:`~lensmotion.calibrate.Calibration.to_dict`), its key, sources and program, the database and why
    the store failed; its top-level ``kernel`` makes it a PSF file for ``lensmotion deblur --psf``.

    Parameters
    ----------
    db_path : str or os.PathLike or None
        The database the fit was for (None: :func:`default_db_path`).
    calibration : Calibration
    key : CalibrationKey
    sources : dict, optional
    program : MotionProgram or dict, optional
    error : Exception, optional
        Why the fit was not stored.

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    OSError
        No candidate folder could be written.
    """
    from lensmotion.atomic import write_text_atomic

    db_path = Path(db_path) if db_path is not None else default_db_path()
    if program is not None and not isinstance(program, dict):
        program = program.to_dict()
    record = {"database": str(db_path), "error": None if error is None else str(error),
              "key": json.loads(key.canonical()), "sources": sources or {}, "program": program,
              "calibration": calibration.to_dict(), "kernel": np.asarray(calibration.kernel).tolist()}
    text = json.dumps(record, indent=2, sort_keys=True, default=str) + "\n"
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    name = f"{db_path.stem}.unstored-{stamp}-{os.getpid()}.json"
    failures = []
    for folder in (db_path.parent, Path.cwd(), Path(tempfile.gettempdir())):
        try:
            write_text_atomic(folder / name, text)
        except OSError as failure:
            failures.append(f"{folder}: {failure}")
            continue
        return folder / name
    raise OSError(f"cannot save the unstored calibration anywhere ({'; '.join(failures)})")
