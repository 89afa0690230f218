"""`lensmotion calibrate`: fit the PSF from a stationary-lens reference and a motion capture, store it in the db."""

from __future__ import annotations

import dataclasses
import json
import reprlib
import sys
from pathlib import Path

import numpy as np

from lensmotion.cli import CliError
from lensmotion.cli.inputs import add_raw_option

__all__ = ["register", "key_for", "moving_layers", "check_sidecar", "report_created_db", "parse_n_range", "PairFit",
           "fit_pair", "store_fit", "fit_summary", "POOR_FIT_ADVICE"]


def register(subparsers):
    """Add the ``calibrate`` sub-command."""
    parser = subparsers.add_parser(
        "calibrate", help="calibrate the motion PSF from an image pair",
        description="Fit the PSF of lens motion from two images of the same still scene: --reference taken with "
                    "the lens held still, --capture with the lens moving. The paper's 1/sqrt(i) model gives N, the "
                    "blur length in pixels, and the global shift; the result is stored in the calibration database "
                    "under the capture's motion program, where `lensmotion deblur --calibration auto` finds it. A "
                    "poor fit (R^2 below 0.9, or N on the edge of the searched range) is refused unless "
                    "--accept-poor-fit.",
        epilog="Shifts are (dx, dy) px from zero displacement: vertex_shift_px is the 1/sqrt model's vertex "
               "(sqrt only, null otherwise), centroid_shift_px the kernel's centroid (both methods). shift_px "
               "(in --json and the database) is the fitted model's placement: the vertex for sqrt, the "
               "centroid for nonparametric.")
    parser.add_argument("--reference", type=Path, help="stationary-lens image (PNG/TIFF)")
    parser.add_argument("--capture", type=Path, help="image of the same scene with lens motion")
    batch = parser.add_argument_group("batch of pairs (docs/batches.md)")
    batch.add_argument("--pairs", type=Path, metavar="LIST",
                       help="calibrate many pairs: a CSV with the columns reference,capture (optional axis, "
                            "key_from; paths relative to the CSV) or a folder of NAME_reference.EXT / "
                            "NAME_capture.EXT files; the other options apply to every pair")
    batch.add_argument("--manifest", type=Path, metavar="FILE",
                       help="with --pairs: the batch's record (default LIST.manifest.json beside a CSV, or "
                            "calibrate-manifest.json in the folder)")
    batch.add_argument("--force", action="store_true",
                       help="with --pairs: refit pairs the database already holds a calibration of")
    batch.add_argument("--workers", type=int, metavar="N",
                       help="with --pairs: worker processes (default: all cores, as many as the memory holds)")
    batch.add_argument("--scheduler", metavar="ADDRESS",
                       help="with --pairs: fit on this Dask scheduler (tcp://host:8786; the dask extra)")
    parser.add_argument("--axis", choices=("x", "y"), default="x", help="motion axis (default x)")
    parser.add_argument("--method", choices=("sqrt", "nonparametric"), default="sqrt",
                        help="1/sqrt(i) model or free non-negative kernel (default sqrt)")
    parser.add_argument("--n-range", metavar="MIN,MAX", help="range of N searched (default 2 to a quarter of the width)")
    parser.add_argument("--max-shift-px", type=int, help="largest global shift searched (default an eighth of the width)")
    parser.add_argument("--db", type=Path, help="calibration database (default in the user data directory)")
    parser.add_argument("--key-from", type=Path, metavar="PROGRAM.json",
                        help="motion program the calibration is for (default: the capture's sidecar)")
    parser.add_argument("--no-store", action="store_true", help="do not write to the database")
    parser.add_argument("--accept-poor-fit", action="store_true",
                        help="store (and exit 0 with) a fit whose R^2 is below 0.9 or whose N lies on the edge of "
                             "the searched range; without it such a fit is refused and nothing is stored")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    add_raw_option(parser)
    parser.set_defaults(handler=run)

    listing = subparsers.add_parser(
        "calibrations", help="list, delete or prune the calibrations in the database",
        description="List the stored calibrations (id, key, N, shift, fit figures, problems), or delete some. "
                    "deblur --calibration auto uses, for the capture's key, the best one: a fit without problems "
                    "before a poor one, then the highest R^2, then the newest.")
    listing.add_argument("--db", type=Path, help="calibration database (default in the user data directory)")
    action = listing.add_mutually_exclusive_group()
    action.add_argument("--delete", type=int, nargs="+", metavar="ID", help="delete these calibrations")
    action.add_argument("--prune", action="store_true",
                        help="delete every poor fit and, for each key and method, all but the best calibration")
    listing.add_argument("--dry-run", action="store_true", help="with --delete/--prune: list what would be deleted")
    listing.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    listing.set_defaults(handler=run_list)


def _print_rows(rows):
    for row in rows:
        if "damaged" in row:
            print(f"{row['id']:>4}  DAMAGED: {row['damaged']}")
            continue
        key = row["key"]
        size = f"N={row['n_px']}" if row["n_px"] is not None else "kernel"
        flag = f"  POOR: {'; '.join(row['problems'])}" if row.get("problems") else ""
        print(f"{row['id']:>4}  {row['created_utc']}  {row['method']:<13} {size:<7} "
              f"shift=({row['shift_px'][0]:.2f}, {row['shift_px'][1]:.2f}) R^2={row['r_squared']:.4f}  "
              f"T={key['exposure_s']} d={key['displacement_positions']} N_s={key['n_segments']} axis={key['axis']}"
              f"{flag}")


def run_list(args):
    """Handler of ``lensmotion calibrations``: list, ``--delete ID...`` or ``--prune``."""
    from lensmotion.calibration_db import CalibrationDB, CalibrationDBError

    if args.dry_run and not (args.delete or args.prune):
        raise CliError("--dry-run goes with --delete or --prune")
    try:
        with CalibrationDB(args.db) as db:
            path = str(db.path)
            if args.delete or args.prune:
                rows = {row["id"]: row for row in db.list(damaged="report" if args.delete else "raise")}
                ids = sorted(set(args.delete)) if args.delete else db.prunable()
                unknown = [value for value in ids if value not in rows]
                if unknown:
                    raise CliError(f"no calibration with id {', '.join(map(str, unknown))} in {path}; nothing "
                                   "deleted")
                deleted = ids if args.dry_run else db.delete(ids)
                if args.json:
                    print(json.dumps({"db": path, "dry_run": args.dry_run, "deleted": deleted}))
                else:
                    verb = "would delete" if args.dry_run else "deleted"
                    print(f"{verb} {len(deleted)} calibration(s) from {path}")
                    _print_rows([rows[value] for value in deleted])
                return 0
            rows = db.list(damaged="report")
    except CalibrationDBError as error:
        raise CliError(str(error)) from None
    if args.json:
        print(json.dumps({"db": path, "calibrations": rows}))
        return 0
    print(f"{len(rows)} calibration(s) in {path}")
    _print_rows(rows)
    return 0


def report_created_db(db):
    """Say on stderr where a database is, the first time a command creates it."""
    if db.created:
        print(f"lensmotion: created the calibration database {db.path} (choose another with --db)", file=sys.stderr)


def _kind(value):
    """What a JSON value is, in words, for messages."""
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, (int, float)):
        return "a number"
    names = {dict: "an object", list: "a list", str: "a string", type(None): "null"}
    return names.get(type(value), type(value).__name__)


def _shown(value):
    """``repr(value)``, shortened for messages."""
    return reprlib.repr(value)


def _is_number(value):
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _scene_problem(metadata):
    """What is wrong with a sidecar's ``scene`` (as ``lensmotion capture`` writes it), or None."""
    if "scene" not in metadata:
        return None
    scene = metadata["scene"]
    if not isinstance(scene, dict):
        return f"'scene' must be an object, got {_kind(scene)}"
    layers = scene.get("layers", [])
    if not isinstance(layers, list):
        return f"'scene.layers' must be a list, got {_kind(layers)}"
    for index, layer in enumerate(layers):
        where = f"'scene.layers[{index}]"
        if not isinstance(layer, dict):
            return f"{where}' must be an object, got {_kind(layer)}"
        if not isinstance(layer.get("name", "?"), str):
            return f"{where}.name' must be a string, got {_shown(layer['name'])}"
        velocity = layer.get("velocity_px_per_s", [])
        if not (isinstance(velocity, list) and all(_is_number(v) for v in velocity)):
            return f"{where}.velocity_px_per_s' must be a list of numbers, got {_shown(velocity)}"
    return None


def _optics(metadata):
    """``(Optics or None, problem or None)`` from a sidecar's ``optics`` (None when it records none)."""
    from lensmotion.units import Optics

    if "optics" not in metadata:
        return None, None
    optics = metadata["optics"]
    if not isinstance(optics, dict):
        return None, f"'optics' must be an object, got {_kind(optics)}"
    names = sorted(field.name for field in dataclasses.fields(Optics))
    unknown = sorted(set(optics) - set(names))
    if unknown:
        return None, (f"'optics' has an unknown field{'s' if len(unknown) > 1 else ''} "
                      f"{', '.join(map(repr, unknown))} (it holds {', '.join(names)})")
    for name, value in optics.items():
        if not _is_number(value):
            return None, f"'optics.{name}' must be a number, got {_shown(value)}"
        try:
            float(value)
        except OverflowError:
            return None, f"'optics.{name}' is a number too large to represent"
    try:
        return Optics(**optics), None
    except ValueError as error:
        return None, f"'optics': {error}"


def _program(metadata):
    """``(MotionProgram or None, problem or None)`` from a sidecar's ``program`` (None when it records none)."""
    from lensmotion.program import MotionProgram, ProgramError

    if "program" not in metadata:
        return None, None
    try:
        return MotionProgram.from_dict(metadata["program"]), None
    except ProgramError as error:
        return None, f"'program': {error}"


def check_sidecar(path, metadata):
    """Check the fields of an image's sidecar that ``calibrate`` and ``deblur`` use: scene, optics and program.

    A sidecar may lack any of them; one that holds them in another form than ``lensmotion capture`` (or
    ``lensmotion shoot``) writes is refused here, where it is read, rather than failing where a field is used.

    Parameters
    ----------
    path : pathlib.Path
        The image file (its sidecar is ``<path>.json``).
    metadata : dict
        The sidecar's content.

    Returns
    -------
    dict
        ``metadata``, unchanged.

    Raises
    ------
    CliError
        Naming the sidecar file and the malformed field.
    """
    from lensmotion.image_io import sidecar_path

    for problem in (_scene_problem(metadata), _optics(metadata)[1], _program(metadata)[1]):
        if problem is not None:
            raise CliError(f"{sidecar_path(path)}: {problem}; fix or delete the sidecar")
    return metadata


def moving_layers(metadata):
    """Names of the scene layers with a non-zero velocity in a capture sidecar written by ``lensmotion capture``.

    A ``scene`` not in that form (see :func:`check_sidecar`) has no moving layers.

    Parameters
    ----------
    metadata : dict
        The sidecar's content.

    Returns
    -------
    list of str
    """
    if not isinstance(metadata, dict) or _scene_problem(metadata) is not None:
        return []
    layers = metadata.get("scene", {}).get("layers", [])
    return [layer.get("name", "?") for layer in layers if any(v != 0 for v in layer.get("velocity_px_per_s", ()))]


def _lens_moves(metadata):
    """Whether the program in a capture sidecar moves the lens during the exposure (None without a program)."""
    program, _ = _program(metadata)
    if program is None:
        return None
    positions = program.exposure_path(rate_hz=1000)[1]
    return bool(np.ptp(positions, axis=0).max() > 0)


def _read(path, what, raw="refuse"):
    from lensmotion.cli.inputs import read_input_image

    image, metadata = read_input_image(path, what, "calibrate", raw=raw)
    return image, check_sidecar(path, metadata)


def key_for(key_from, capture_metadata):
    """The database key of a capture: from ``key_from`` (a program file) or the capture's sidecar; else None.

    Parameters
    ----------
    key_from : pathlib.Path or None
        A program file given on the command line.
    capture_metadata : dict
        The capture's sidecar (``lensmotion capture`` records the program and the optics).

    Returns
    -------
    tuple
        ``(CalibrationKey or None, MotionProgram or None)``.

    Raises
    ------
    CliError
        If the sidecar's program or optics are malformed (:func:`check_sidecar` names the sidecar file too).
    """
    from lensmotion.calibration_db import CalibrationKey
    from lensmotion.program import MotionProgram

    if key_from is not None:
        program, program_problem = MotionProgram.load(key_from), None
    else:
        program, program_problem = _program(capture_metadata)
    optics, problem = _optics(capture_metadata)
    problem = program_problem or problem
    if problem is not None:
        raise CliError(f"the capture's sidecar: {problem}")
    if program is None:
        return None, None
    return CalibrationKey.from_program(program, optics), program


def parse_n_range(text):
    """``--n-range MIN,MAX`` as ``(MIN, MAX)``, or None for no text.

    Parameters
    ----------
    text : str or None
        The option's value.

    Returns
    -------
    (int, int) or None

    Raises
    ------
    CliError
        If ``text`` is not two integers separated by a comma.
    """
    if not text:
        return None
    try:
        low, high = (int(v) for v in text.split(","))
    except ValueError:
        raise CliError(f"--n-range must be MIN,MAX (two integers), got {text!r}") from None
    return low, high


@dataclasses.dataclass
class PairFit:
    """One pair's calibration, before it is stored.

    Attributes
    ----------
    result : lensmotion.calibrate.Calibration
        The fit.
    problems : list of str
        :func:`~lensmotion.calibrate.fit_problems` (empty for a good fit).
    warnings : list of str
        What looks wrong with the pair (swapped, moving scene layers), one sentence each.
    key : CalibrationKey or None
        The database key (None when neither ``key_from`` nor the capture's sidecar gives a program, or when the
        fit is not for storing).
    program : dict or None
        The motion program the key was made from.
    sources : dict
        ``{"reference": {"path", "sha256"}, "capture": {...}}`` (empty when the fit is not for storing).
    """

    result: object
    problems: list
    warnings: list
    key: object
    program: object
    sources: dict


def fit_pair(reference_path, capture_path, *, axis="x", method="sqrt", n_range=None, max_shift_px=None,
             key_from=None, raw="refuse", for_storing=True, sha256_by_role=None):
    """Read a stationary-lens reference and a motion capture, and fit the PSF between them.

    Parameters
    ----------
    reference_path, capture_path : pathlib.Path
        The image files (with optional lensmotion sidecars).
    axis : {'x', 'y'}, optional
        Motion axis.
    method : {'sqrt', 'nonparametric'}, optional
        1/sqrt(i) model or a free non-negative kernel.
    n_range : (int, int), optional
        Range of N searched (default 2 to a quarter of the width).
    max_shift_px : int, optional
        Largest global shift searched (px).
    key_from : pathlib.Path, optional
        Motion program file for the key (default the capture's sidecar).
    raw : {'refuse', 'mosaic', 'green'}, optional
        How colour raw files are read.
    for_storing : bool, optional
        Also work out the database key and the inputs' SHA-256 (not needed with ``--no-store``).
    sha256_by_role : dict, optional
        ``{"reference": digest, "capture": digest}`` where the caller hashed the files already.

    Returns
    -------
    PairFit

    Raises
    ------
    CliError
        For unreadable or mismatched images, malformed sidecars or program files, or a fit that cannot be made.
    """
    from lensmotion.calibrate import CalibrationError, calibrate, fit_problems
    from lensmotion.calibration_db import file_sha256

    reference, reference_metadata = _read(reference_path, "reference", raw)
    captured, capture_metadata = _read(capture_path, "capture", raw)
    if reference.shape != captured.shape:
        raise CliError(f"{reference_path} is {reference.shape[0]}x{reference.shape[1]} but {capture_path} is "
                       f"{captured.shape[0]}x{captured.shape[1]}; they must match")
    options = {}
    if n_range is not None:
        options["n_range"] = tuple(n_range)
    if max_shift_px is not None:
        options["max_shift_px"] = max_shift_px
    warnings = []
    if _lens_moves(reference_metadata) and _lens_moves(capture_metadata) is False:
        warnings.append(f"the pair looks swapped: {reference_path}'s sidecar records lens motion and "
                        f"{capture_path}'s a stationary lens; --reference is the stationary-lens image")
    for path, metadata in ((reference_path, reference_metadata), (capture_path, capture_metadata)):
        moving = moving_layers(metadata)
        if moving:
            warnings.append(f"{path} shows moving layers ({', '.join(moving)}); calibrate from a still scene "
                            "(lensmotion capture --static)")
    try:
        result = calibrate(reference, captured, method=method, axis=axis, **options)
    except CalibrationError as error:
        raise CliError(f"cannot calibrate {reference_path} against {capture_path}: {error}") from None
    key = program = None
    sources = {}
    if for_storing:
        key, program_object = key_for(key_from, capture_metadata)
        program = program_object.to_dict() if program_object is not None else None
        digests = sha256_by_role or {}
        sources = {name: {"path": str(Path(path).resolve()), "sha256": digests.get(name) or file_sha256(path)}
                   for name, path in (("reference", reference_path), ("capture", capture_path))}
    return PairFit(result, fit_problems(result), warnings, key, program, sources)


def store_fit(db_path, fit):
    """Store a :class:`PairFit` in the calibration database.

    Parameters
    ----------
    db_path : pathlib.Path or None
        The database (None for the default one).
    fit : PairFit
        A fit made ``for_storing``.

    Returns
    -------
    (int, str)
        The stored calibration's id and the database's path.

    Raises
    ------
    CliError
        When the fit has no key, or the database refuses it (the fit is then kept in a file the message names).
    """
    from lensmotion.calibration_db import CalibrationDB, CalibrationDBError, keep_unstored_fit

    if fit.key is None:
        raise CliError("no key to store the calibration under: pass --key-from PROGRAM.json, a capture with a "
                       "lensmotion sidecar, or --no-store")
    try:
        with CalibrationDB(db_path) as db:
            stored_id = db.store(fit.result, fit.key, sources=fit.sources, program=fit.program)
            report_created_db(db)
            return stored_id, str(db.path)
    except CalibrationDBError as error:
        kept = keep_unstored_fit(db_path, fit.result, fit.key, sources=fit.sources, program=fit.program, error=error)
        raise CliError(f"{error}; the fit was not stored but kept in {kept} (`lensmotion deblur --psf {kept}` "
                       "uses its kernel)") from None


def fit_summary(fit):
    """The JSON-ready figures of a :class:`PairFit`, as ``calibrate --json`` prints them (``stored_id`` None).

    Parameters
    ----------
    fit : PairFit

    Returns
    -------
    dict
    """
    result = fit.result
    vertex = result.vertex_shift_px
    return {"method": result.method, "axis": result.axis, "n_px": result.n_px, "shift_px": list(result.shift_px),
            "vertex_shift_px": list(vertex) if vertex is not None else None,
            "centroid_shift_px": list(result.centroid_shift_px),
            "gain": result.gain, "offset": result.offset, "rms_residual": result.rms_residual,
            "relative_residual": result.relative_residual, "r_squared": result.r_squared,
            "problems": list(fit.problems), "stored_id": None}


#: What ``--accept-poor-fit`` is for, said when a poor fit is refused.
POOR_FIT_ADVICE = ("the pair may be swapped (--reference is the stationary-lens image) or not show the same still "
                   "scene, or the motion is not along --axis; pass --accept-poor-fit to store it anyway")


def run(args):
    """Handler of ``lensmotion calibrate``: one pair, or a batch of them with ``--pairs``."""
    if args.pairs is not None:
        if args.reference is not None or args.capture is not None:
            raise CliError("--pairs takes the pairs from its list; leave out --reference and --capture")
        from lensmotion.cli.batch import run_calibrate_batch

        return run_calibrate_batch(args)
    for option in ("manifest", "force", "workers", "scheduler"):
        if getattr(args, option) not in (None, False):
            raise CliError(f"--{option} goes with --pairs (a batch)")
    if args.reference is None or args.capture is None:
        raise CliError("give the pair as --reference STILL --capture MOVING, or many pairs with --pairs LIST")
    fit = fit_pair(args.reference, args.capture, axis=args.axis, method=args.method,
                   n_range=parse_n_range(args.n_range), max_shift_px=args.max_shift_px, key_from=args.key_from,
                   raw=args.raw, for_storing=not args.no_store)
    for warning in fit.warnings:
        print(f"lensmotion calibrate: warning: {warning}", file=sys.stderr)
    result, problems = fit.result, fit.problems
    summary = fit_summary(fit)
    refused = bool(problems) and not args.accept_poor_fit
    if problems and not refused:
        print(f"lensmotion calibrate: warning: poor fit ({'; '.join(problems)}), stored because of "
              "--accept-poor-fit", file=sys.stderr)
    if not args.no_store and not refused:
        summary["stored_id"], summary["db"] = store_fit(args.db, fit)
    if args.json:
        print(json.dumps(summary))
    else:
        size = f"N = {result.n_px}" if result.n_px is not None else "kernel"
        vertex = result.vertex_shift_px
        shifts = [] if vertex is None else [f"vertex shift ({vertex[0]:.2f}, {vertex[1]:.2f}) px"]
        centroid = result.centroid_shift_px
        shifts.append(f"centroid shift ({centroid[0]:.2f}, {centroid[1]:.2f}) px")
        print(f"{result.method} fit: {size}, {', '.join(shifts)}, gain {result.gain:.4f}, offset {result.offset:.2f}")
        print(f"residual RMS {result.rms_residual:.4g} (relative {result.relative_residual:.4g}), "
              f"R^2 {result.r_squared:.5f}")
        if summary["stored_id"] is not None:
            print(f"stored as calibration {summary['stored_id']} in {summary['db']}")
    if refused:
        print(f"lensmotion calibrate: error: poor fit ({'; '.join(problems)}); nothing stored. "
              f"{POOR_FIT_ADVICE[0].upper()}{POOR_FIT_ADVICE[1:]}", file=sys.stderr)
        return 1
    return 0
