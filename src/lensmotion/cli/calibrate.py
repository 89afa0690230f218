"""`lensmotion calibrate`: fit the PSF from a stationary-lens reference and a motion capture, store it in the db."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from lensmotion.cli import CliError

__all__ = ["register", "key_for", "moving_layers", "POOR_FIT_R_SQUARED"]


def register(subparsers):
    """Add the ``calibrate`` sub-command."""
    parser = subparsers.add_parser(
        "calibrate", help="calibrate the motion PSF from an image pair", description=__doc__,
        epilog="Shifts are (dx, dy) px from zero displacement: vertex_shift_px is the 1/sqrt model's vertex "
               "(sqrt only, null otherwise), centroid_shift_px the kernel's centroid (both methods). shift_px "
               "(in --json and the database) is the fitted model's placement: the vertex for sqrt, the "
               "centroid for nonparametric.")
    parser.add_argument("--reference", type=Path, required=True, help="stationary-lens image (PNG/TIFF)")
    parser.add_argument("--capture", type=Path, required=True, help="image of the same scene with lens motion")
    parser.add_argument("--axis", choices=("x", "y"), default="x", help="motion axis (default x)")
    parser.add_argument("--method", choices=("sqrt", "nonparametric"), default="sqrt",
                        help="1/sqrt(i) model or free non-negative kernel (default sqrt)")
    parser.add_argument("--n-range", metavar="MIN,MAX", help="range of N searched (default 2 to a quarter of the width)")
    parser.add_argument("--max-shift-px", type=int, help="largest global shift searched (default an eighth of the width)")
    parser.add_argument("--db", type=Path, help="calibration database (default in the user data directory)")
    parser.add_argument("--key-from", type=Path, metavar="PROGRAM.json",
                        help="motion program the calibration is for (default: the capture's sidecar)")
    parser.add_argument("--no-store", action="store_true", help="do not write to the database")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.set_defaults(handler=run)

    listing = subparsers.add_parser("calibrations", help="list the calibrations in the database",
                                    description="List the stored calibrations (id, key, N, shift, fit figures).")
    listing.add_argument("--db", type=Path, help="calibration database (default in the user data directory)")
    listing.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    listing.set_defaults(handler=run_list)


def run_list(args):
    """Handler of ``lensmotion calibrations``."""
    from lensmotion.calibration_db import CalibrationDB, CalibrationDBError

    try:
        with CalibrationDB(args.db) as db:
            rows, path = db.list(), str(db.path)
    except CalibrationDBError as error:
        raise CliError(str(error)) from None
    if args.json:
        print(json.dumps({"db": path, "calibrations": rows}))
        return 0
    print(f"{len(rows)} calibration(s) in {path}")
    for row in rows:
        key = row["key"]
        size = f"N={row['n_px']}" if row["n_px"] is not None else "kernel"
        print(f"{row['id']:>4}  {row['created_utc']}  {row['method']:<13} {size:<7} "
              f"shift=({row['shift_px'][0]:.2f}, {row['shift_px'][1]:.2f}) R^2={row['r_squared']:.4f}  "
              f"T={key['exposure_s']} d={key['displacement_positions']} N_s={key['n_segments']} axis={key['axis']}")
    return 0


#: Below this coefficient of determination the fit is reported as poor.
POOR_FIT_R_SQUARED = 0.9


def moving_layers(metadata):
    """Names of the scene layers with a non-zero velocity in a capture sidecar written by ``lensmotion capture``."""
    layers = metadata.get("scene", {}).get("layers", []) if isinstance(metadata, dict) else []
    return [layer.get("name", "?") for layer in layers if any(v != 0 for v in layer.get("velocity_px_per_s", ()))]


def _read(path, what):
    from lensmotion.image_io import read_image

    if not path.is_file():
        raise CliError(f"{path}: no such {what} image")
    image, metadata = read_image(path)
    if image.ndim != 2:
        raise CliError(f"{path}: the {what} must be one monochrome image, got shape {image.shape}")
    return image, metadata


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
    """
    from lensmotion.calibration_db import CalibrationKey
    from lensmotion.program import MotionProgram
    from lensmotion.units import Optics

    if key_from is not None:
        if not key_from.is_file():
            raise CliError(f"{key_from}: no such program file")
        program = MotionProgram.load(key_from)
    elif "program" in capture_metadata:
        program = MotionProgram.from_dict(capture_metadata["program"])
    else:
        return None, None
    optics = Optics(**capture_metadata["optics"]) if "optics" in capture_metadata else None
    return CalibrationKey.from_program(program, optics), program


def run(args):
    """Handler of ``lensmotion calibrate``."""
    from lensmotion.calibrate import calibrate
    from lensmotion.calibration_db import CalibrationDB, CalibrationDBError, file_sha256

    reference, reference_metadata = _read(args.reference, "reference")
    captured, capture_metadata = _read(args.capture, "capture")
    if reference.shape != captured.shape:
        raise CliError(f"{args.reference} is {reference.shape[0]}x{reference.shape[1]} but {args.capture} is "
                       f"{captured.shape[0]}x{captured.shape[1]}; they must match")
    options = {}
    if args.n_range:
        try:
            low, high = (int(v) for v in args.n_range.split(","))
        except ValueError:
            raise CliError(f"--n-range must be MIN,MAX (two integers), got {args.n_range!r}") from None
        options["n_range"] = (low, high)
    if args.max_shift_px is not None:
        options["max_shift_px"] = args.max_shift_px
    for path, metadata in ((args.reference, reference_metadata), (args.capture, capture_metadata)):
        moving = moving_layers(metadata)
        if moving:
            print(f"lensmotion calibrate: warning: {path} shows moving layers ({', '.join(moving)}); calibrate from a "
                  "still scene (lensmotion capture --static)", file=sys.stderr)
    result = calibrate(reference, captured, method=args.method, axis=args.axis, **options)
    if result.r_squared < POOR_FIT_R_SQUARED:
        print(f"lensmotion calibrate: warning: poor fit (R^2 = {result.r_squared:.3f} < {POOR_FIT_R_SQUARED}): the "
              "pair may not show the same still scene, or the motion is not along --axis", file=sys.stderr)
    vertex = result.vertex_shift_px
    summary = {"method": result.method, "axis": result.axis, "n_px": result.n_px, "shift_px": list(result.shift_px),
               "vertex_shift_px": list(vertex) if vertex is not None else None,
               "centroid_shift_px": list(result.centroid_shift_px),
               "gain": result.gain, "offset": result.offset, "rms_residual": result.rms_residual,
               "relative_residual": result.relative_residual, "r_squared": result.r_squared, "stored_id": None}
    if not args.no_store:
        key, program = key_for(args.key_from, capture_metadata)
        if key is None:
            raise CliError("no key to store the calibration under: pass --key-from PROGRAM.json, a capture with a "
                           "lensmotion sidecar, or --no-store")
        sources = {name: {"path": str(path.resolve()), "sha256": file_sha256(path)}
                   for name, path in (("reference", args.reference), ("capture", args.capture))}
        try:
            with CalibrationDB(args.db) as db:
                summary["stored_id"] = db.store(result, key, sources=sources, program=program)
                summary["db"] = str(db.path)
        except CalibrationDBError as error:
            raise CliError(str(error)) from None
    if args.json:
        print(json.dumps(summary))
    else:
        size = f"N = {result.n_px}" if result.n_px is not None else "kernel"
        shifts = [] if vertex is None else [f"vertex shift ({vertex[0]:.2f}, {vertex[1]:.2f}) px"]
        centroid = result.centroid_shift_px
        shifts.append(f"centroid shift ({centroid[0]:.2f}, {centroid[1]:.2f}) px")
        print(f"{result.method} fit: {size}, {', '.join(shifts)}, gain {result.gain:.4f}, offset {result.offset:.2f}")
        print(f"residual RMS {result.rms_residual:.4g} (relative {result.relative_residual:.4g}), "
              f"R^2 {result.r_squared:.5f}")
        if summary["stored_id"] is not None:
            print(f"stored as calibration {summary['stored_id']} in {summary['db']}")
    return 0
