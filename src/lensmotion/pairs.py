"""Calibration pairs for a batch: the CSV and folder conventions that list them, and one pair's fit in a worker.

``lensmotion calibrate --pairs LIST`` reads the pairs (:func:`collect_pairs`), and runs :func:`calibrate_item` for
each on local worker processes or a Dask scheduler. A worker reads and fits; the command's own process stores the
fits in the database, so the database has one writer. A pair whose two files (by SHA-256) the database already
holds a calibration of, with the same method and axis, is skipped.
"""

from __future__ import annotations

import csv
import time
from dataclasses import dataclass
from pathlib import Path

__all__ = ["CSV_COLUMNS", "REQUIRED_COLUMNS", "FOLDER_ROLES", "FOLDER_MANIFEST_NAME", "BUFFERS_PER_ITEM", "PairItem",
           "PairListError", "read_pairs_csv", "find_pairs_in_folder", "collect_pairs", "default_manifest_path",
           "calibrate_item", "stored_figures"]

#: Columns a pairs CSV may have; ``reference`` and ``capture`` are required.
CSV_COLUMNS = ("reference", "capture", "axis", "key_from")
REQUIRED_COLUMNS = ("reference", "capture")
#: The folder convention: ``NAME_reference.EXT`` pairs with ``NAME_capture.EXT``.
FOLDER_ROLES = ("reference", "capture")
_FOLDER_SUFFIXES = (".tif", ".tiff", ".png")
#: Manifest name inside a folder of pairs.
FOLDER_MANIFEST_NAME = "calibrate-manifest.json"
#: Image-sized float32 buffers one 1D calibration holds at its peak: 5.6 traced for 3248 x 4872 (both images, their
#: row FFTs and the fit; benchmarks/suite.py batch_calibrate), with a margin; for the worker count.
BUFFERS_PER_ITEM = 8


class PairListError(ValueError):
    """A pairs list (CSV or folder) that cannot be read: it names the file, the line and the problem."""


@dataclass(frozen=True)
class PairItem:
    """One pair to calibrate.

    Attributes
    ----------
    reference, capture : pathlib.Path
        The stationary-lens and the motion image.
    axis : str or None
        Motion axis of this pair (None: the command's ``--axis``).
    key_from : pathlib.Path or None
        Motion program file of this pair (None: the command's ``--key-from``, else the capture's sidecar).
    where : str
        Where the pair was listed (``pairs.csv line 4``), for messages.
    """

    reference: Path
    capture: Path
    axis: object = None
    key_from: object = None
    where: str = ""

    def identity(self):
        """The manifest's identity fields of this item: the absolute paths of both images."""
        return {"reference": str(self.reference.resolve()), "capture": str(self.capture.resolve())}


def read_pairs_csv(path):
    """Read a pairs CSV: a header naming the columns, then one pair a row.

    Columns: ``reference`` and ``capture`` (required), ``axis`` (``x`` or ``y``) and ``key_from`` (a motion
    program JSON file), each optional and blank for the command's default. Relative paths are relative to the
    CSV's folder. Blank rows and rows whose first cell starts with ``#`` are skipped.

    Parameters
    ----------
    path : pathlib.Path

    Returns
    -------
    list of PairItem

    Raises
    ------
    PairListError
        For an unreadable file, a missing or unknown column, a blank required cell, a bad axis, or a capture
        listed twice, naming the line.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise PairListError(f"{path}: not a text (UTF-8) CSV file") from None
    except OSError as error:
        raise PairListError(f"{path}: cannot read the pairs list ({error.strerror or error})") from None
    rows = [(number, row) for number, row in enumerate(csv.reader(text.splitlines()), start=1)
            if row and any(cell.strip() for cell in row) and not row[0].lstrip().startswith("#")]
    if not rows:
        raise PairListError(f"{path}: no header and no pairs; the first line names the columns "
                            f"({', '.join(REQUIRED_COLUMNS)}, optionally axis, key_from)")
    header_line, header = rows[0]
    header = [cell.strip().lower() for cell in header]
    unknown = [name for name in header if name not in CSV_COLUMNS]
    if unknown:
        raise PairListError(f"{path} line {header_line}: unknown column{'s' if len(unknown) > 1 else ''} "
                            f"{', '.join(map(repr, unknown))}; the columns are {', '.join(CSV_COLUMNS)}")
    missing = [name for name in REQUIRED_COLUMNS if name not in header]
    if missing:
        raise PairListError(f"{path} line {header_line}: no {' and no '.join(missing)} column; the header must "
                            f"name {', '.join(REQUIRED_COLUMNS)}")
    if len(set(header)) != len(header):
        raise PairListError(f"{path} line {header_line}: a column is named twice")
    base = path.parent
    items, first_line_of = [], {}
    for number, row in rows[1:]:
        if len(row) != len(header):
            raise PairListError(f"{path} line {number}: {len(row)} cells, but the header names {len(header)} columns")
        cells = {name: cell.strip() for name, cell in zip(header, row)}
        for name in REQUIRED_COLUMNS:
            if not cells[name]:
                raise PairListError(f"{path} line {number}: the {name} cell is blank")
        axis = cells.get("axis") or None
        if axis is not None and axis not in ("x", "y"):
            raise PairListError(f"{path} line {number}: axis must be x or y, got {axis!r}")
        key_from = base / cells["key_from"] if cells.get("key_from") else None
        item = PairItem(base / cells["reference"], base / cells["capture"], axis, key_from, f"{path.name} line {number}")
        capture = str(item.capture.resolve())
        if capture in first_line_of:
            raise PairListError(f"{path} line {number}: {cells['capture']} is listed already on line "
                                f"{first_line_of[capture]}; each capture is calibrated once")
        first_line_of[capture] = number
        items.append(item)
    if not items:
        raise PairListError(f"{path}: the header has no pairs below it")
    return items


def find_pairs_in_folder(folder):
    """The pairs of a folder: ``NAME_reference.EXT`` with ``NAME_capture.EXT`` (EXT: tif, tiff or png).

    Parameters
    ----------
    folder : pathlib.Path

    Returns
    -------
    list of PairItem
        Sorted by NAME.

    Raises
    ------
    PairListError
        If a NAME has only one of the two files, or two files for one role, or the folder holds no pair.
    """
    folder = Path(folder)
    found = {}
    for path in sorted(folder.iterdir()):
        if not (path.is_file() and path.suffix.lower() in _FOLDER_SUFFIXES):
            continue
        name, _, role = path.stem.rpartition("_")
        if not name or role not in FOLDER_ROLES:
            continue
        roles = found.setdefault(name, {})
        if role in roles:
            raise PairListError(f"{folder}: {roles[role].name} and {path.name} are both the {role} of {name!r}")
        roles[role] = path
    items = []
    for name, roles in sorted(found.items()):
        lacking = [role for role in FOLDER_ROLES if role not in roles]
        if lacking:
            have = next(iter(roles.values())).name
            raise PairListError(f"{folder}: {have} has no {name}_{lacking[0]}.tif (or .tiff, .png) beside it")
        items.append(PairItem(roles["reference"], roles["capture"], where=f"{folder.name}/{name}"))
    if not items:
        raise PairListError(f"{folder}: no pairs; a folder of pairs holds NAME_reference.tif and NAME_capture.tif "
                            "files (or .tiff, .png), or give a CSV")
    return items


def collect_pairs(spec):
    """The pairs a ``--pairs`` argument names: a CSV file (:func:`read_pairs_csv`) or a folder.

    Parameters
    ----------
    spec : pathlib.Path

    Returns
    -------
    list of PairItem

    Raises
    ------
    PairListError
    """
    spec = Path(spec)
    if spec.is_dir():
        return find_pairs_in_folder(spec)
    if not spec.exists():
        raise PairListError(f"no such pairs list: {spec}")
    return read_pairs_csv(spec)


def default_manifest_path(spec):
    """Where a batch of pairs keeps its manifest: ``LIST.manifest.json`` beside a CSV, or inside the folder.

    Parameters
    ----------
    spec : pathlib.Path
        The ``--pairs`` argument.

    Returns
    -------
    pathlib.Path
    """
    spec = Path(spec)
    if spec.is_dir():
        return spec / FOLDER_MANIFEST_NAME
    return spec.with_name(spec.stem + ".manifest.json")


def calibrate_item(params, seed_sequence):
    """Fit one pair (module level, for the worker processes or Dask's workers).

    Parameters
    ----------
    params : dict
        ``reference``, ``capture`` (paths), ``axis``, ``method``, ``n_range`` (pair or None), ``max_shift_px``,
        ``key_from`` (path or None), ``raw``, ``store`` (bool: work out the key and the inputs' SHA-256, and skip
        the pair when ``db`` holds its calibration already), ``db`` (path or None) and ``force``.
    seed_sequence : numpy.random.SeedSequence
        Unused: calibrating draws nothing.

    Returns
    -------
    dict
        ``status`` (``fitted``, ``skipped`` or ``failed``), ``time_s``, and ``fit`` (a
        :class:`~lensmotion.cli.calibrate.PairFit`), ``calibration`` and ``figures`` (the stored calibration a
        skipped pair has already, :func:`stored_figures`) or ``error`` (the one-line message a single run would
        print).
    """
    from lensmotion.calibration_db import CalibrationDB, CalibrationDBError, file_sha256
    from lensmotion.cli import CliError
    from lensmotion.cli import calibrate as calibrate_command

    start = time.perf_counter()
    reference, capture = Path(params["reference"]), Path(params["capture"])
    hashes = None
    try:
        if params["store"] and not params["force"]:
            hashes = {"reference": file_sha256(reference), "capture": file_sha256(capture)}
            with CalibrationDB(params["db"]) as db:
                existing = db.from_sources(hashes, method=params["method"], axis=params["axis"])
                stored = db.get(existing[-1]) if existing else None
            if stored is not None:
                return {"status": "skipped", "time_s": time.perf_counter() - start, "calibration": existing[-1],
                        "figures": stored_figures(stored)}
        fit = calibrate_command.fit_pair(
            reference, capture, axis=params["axis"], method=params["method"], n_range=params["n_range"],
            max_shift_px=params["max_shift_px"], key_from=None if params["key_from"] is None else Path(params["key_from"]),
            raw=params["raw"], for_storing=params["store"], sha256_by_role=hashes)
    except FileNotFoundError as error:
        return {"status": "failed", "time_s": time.perf_counter() - start,
                "error": f"{error.filename}: no such file"}
    except (CliError, ValueError, OSError, CalibrationDBError) as error:
        return {"status": "failed", "time_s": time.perf_counter() - start, "error": str(error)}
    except Exception as error:  # noqa: BLE001 - any failure of one pair is recorded, the batch goes on
        return {"status": "failed", "time_s": time.perf_counter() - start,
                "error": f"{type(error).__name__}: {error}"}
    return {"status": "fitted", "time_s": time.perf_counter() - start, "fit": fit}


def stored_figures(calibration):
    """The manifest's figures of a calibration: ``n_px``, ``shift_px`` (dx, dy px), ``r_squared``, ``problems``.

    Parameters
    ----------
    calibration : lensmotion.calibrate.Calibration

    Returns
    -------
    dict
    """
    return {"n_px": calibration.n_px, "shift_px": [float(v) for v in calibration.shift_px],
            "r_squared": calibration.r_squared, "problems": list(calibration.problems)}
