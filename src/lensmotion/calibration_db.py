"""Calibration database: calibrated PSFs in SQLite, keyed by the lens and motion-program parameters.

One file (default ``platformdirs.user_data_dir("lensmotion")/calibrations.sqlite``) holds a ``meta`` table
naming the application, ``PRAGMA user_version`` for the schema version, and one row per calibration: the key
(canonical JSON plus indexed columns), the kernel as a blob with its dtype and shape, the fit figures, the UTC
ISO time it was made, and what it was made from (input paths and SHA-256 hashes, the program JSON). Reads open
the file read-only and never create it; writes create it and run in transactions; a corrupt file, a foreign SQLite database or a newer schema raises
:class:`CalibrationDBError` naming the file.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import math
import sqlite3
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from lensmotion.calibrate import Calibration, fit_problems

__all__ = ["SCHEMA_VERSION", "CalibrationKey", "CalibrationDB", "CalibrationDBError", "default_db_path", "file_sha256"]

#: Version of the database layout, stored in ``PRAGMA user_version``.
SCHEMA_VERSION = 1
_APPLICATION = "lensmotion-calibrations"

_SCHEMA = """
CREATE TABLE meta (name TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE calibrations (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    key_json TEXT NOT NULL,
    exposure_s REAL, displacement_positions REAL, n_segments INTEGER, axis TEXT, focal_length_mm REAL,
    px_per_position REAL, designer TEXT,
    method TEXT NOT NULL, n_px INTEGER, shift_x_px REAL NOT NULL, shift_y_px REAL NOT NULL,
    gain REAL, "offset" REAL, rms_residual REAL, relative_residual REAL, r_squared REAL,
    kernel BLOB NOT NULL, kernel_dtype TEXT NOT NULL, kernel_shape TEXT NOT NULL,
    origin_row REAL NOT NULL, origin_col REAL NOT NULL,
    created_utc TEXT NOT NULL, sources_json TEXT NOT NULL, program_json TEXT, metadata_json TEXT NOT NULL
);
CREATE INDEX calibrations_key ON calibrations (key_json, id);
"""


def _quality_rank(calibration):
    """Sort key, best first: no fit problems, then highest R^2, then newest (largest id)."""
    r_squared = calibration.r_squared if math.isfinite(calibration.r_squared) else -math.inf
    return (bool(fit_problems(calibration)), -r_squared, -int(calibration.metadata["id"]))


class CalibrationDBError(RuntimeError):
    """The database file cannot be used: corrupt, not a lensmotion database, or a newer schema."""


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

    Attributes
    ----------
    created : bool
        True once :meth:`store` has created the file (so a caller can say where it is).
    """

    def __init__(self, path=None):
        self.path = Path(path) if path is not None else default_db_path()
        self._creates_folder = path is None
        self.created = False
        self._connection = None
        self._writable = False
        self._empty = False
        if self.path.exists():
            self._open(write=False)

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
                new = not self.path.exists()
                self._connection = sqlite3.connect(self.path)
                self.created = self.created or new
            else:
                self._connection = sqlite3.connect(self.path.resolve().as_uri() + "?mode=ro", uri=True)
            self._writable, self._empty = write, False
            self._check_or_create()
        except sqlite3.DatabaseError as error:
            self._close_quietly()
            raise CalibrationDBError(f"{self.path}: not a usable SQLite database ({error}); is the file corrupt?") \
                from None

    def _close_quietly(self):
        connection = getattr(self, "_connection", None)
        if connection is not None:
            connection.close()
            self._connection = None
            self._writable = False

    def _check_or_create(self):
        connection = self._connection
        tables = {row[0] for row in connection.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        if not tables:
            if not self._writable:
                self._empty = True  # an empty SQLite file: nothing stored yet, the first store lays out the schema
                return
            with connection:
                connection.executescript("BEGIN;" + _SCHEMA + f"INSERT INTO meta VALUES ('application', '{_APPLICATION}');"
                                         f"PRAGMA user_version = {SCHEMA_VERSION}; COMMIT;")
            return
        application = None
        if "meta" in tables:
            row = connection.execute("SELECT value FROM meta WHERE name = 'application'").fetchone()
            application = row[0] if row else None
        if application != _APPLICATION or "calibrations" not in tables:
            self._close_quietly()
            raise CalibrationDBError(f"{self.path}: an SQLite database of another application (tables "
                                     f"{', '.join(sorted(tables))}), not a lensmotion calibration database")
        version = connection.execute("PRAGMA user_version").fetchone()[0]
        if version > SCHEMA_VERSION:
            self._close_quietly()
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
        if not self._writable:
            self._open(write=True)
        columns = ", ".join(f'"{name}"' for name in row)
        placeholders = ", ".join(f":{name}" for name in row)
        try:
            with self._connection:
                cursor = self._connection.execute(f"INSERT INTO calibrations ({columns}) VALUES ({placeholders})", row)
        except sqlite3.DatabaseError as error:
            raise CalibrationDBError(f"{self.path}: cannot store the calibration ({error})") from None
        return int(cursor.lastrowid)

    def _record(self, row):
        """A :class:`Calibration` from one ``SELECT *`` row (id, time, key and sources in its metadata)."""
        names = [d[0] for d in self._cursor_description]
        data = dict(zip(names, row))
        kernel = np.frombuffer(data["kernel"], dtype=np.dtype(data["kernel_dtype"])).reshape(
            json.loads(data["kernel_shape"])).copy()
        metadata = json.loads(data["metadata_json"])
        axis = metadata.pop("axis")
        metadata.update({"id": data["id"], "created_utc": data["created_utc"], "key": json.loads(data["key_json"]),
                         "sources": json.loads(data["sources_json"])})
        return Calibration(kernel, (data["origin_row"], data["origin_col"]), data["method"], axis, data["n_px"],
                           (data["shift_x_px"], data["shift_y_px"]), data["gain"], data["offset"],
                           data["rms_residual"], data["relative_residual"], data["r_squared"], metadata)

    def _query(self, sql, parameters=()):
        if self._connection is None:
            self._open(write=False)
        if self._empty and not self._writable:
            return []
        try:
            cursor = self._connection.execute(sql, parameters)
            self._cursor_description = cursor.description
            return cursor.fetchall()
        except sqlite3.DatabaseError as error:
            raise CalibrationDBError(f"{self.path}: cannot read calibrations ({error})") from None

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
        if not self._writable:
            self._open(write=True)
        try:
            with self._connection:
                self._connection.executemany("DELETE FROM calibrations WHERE id = ?", [(value,) for value in ids])
        except sqlite3.DatabaseError as error:
            raise CalibrationDBError(f"{self.path}: cannot delete calibrations ({error})") from None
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

    def list(self):
        """Summaries (dicts, no kernels) of every stored calibration, oldest first, with their fit problems."""
        rows = self._query("SELECT * FROM calibrations ORDER BY id")
        summaries = []
        for row in rows:
            record = self._record(row)
            summaries.append({"id": record.metadata["id"], "key": record.metadata["key"], "method": record.method,
                              "n_px": record.n_px, "shift_px": list(record.shift_px),
                              "rms_residual": record.rms_residual, "r_squared": record.r_squared,
                              "created_utc": record.metadata["created_utc"], "problems": fit_problems(record)})
        return summaries
