"""`lensmotion calibrate`: fit the PSF from a stationary-lens reference and a motion capture, store it in the db."""

from __future__ import annotations

import json
from pathlib import Path

from lensmotion.cli import CliError

__all__ = ["register"]


def register(subparsers):
    """Add the ``calibrate`` sub-command."""
    parser = subparsers.add_parser("calibrate", help="calibrate the motion PSF from an image pair",
                                   description=__doc__)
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


def _read(path, what):
    from lensmotion.image_io import read_image

    if not path.is_file():
        raise CliError(f"{path}: no such {what} image")
    image, metadata = read_image(path)
    if image.ndim != 2:
        raise CliError(f"{path}: the {what} must be one monochrome image, got shape {image.shape}")
    return image, metadata


def _program(args, capture_metadata):
    from lensmotion.program import MotionProgram

    if args.key_from is not None:
        if not args.key_from.is_file():
            raise CliError(f"{args.key_from}: no such program file")
        return MotionProgram.load(args.key_from)
    if "program" in capture_metadata:
        return MotionProgram.from_dict(capture_metadata["program"])
    return None


def run(args):
    """Handler of ``lensmotion calibrate``."""
    from lensmotion.calibrate import calibrate
    from lensmotion.calibration_db import CalibrationDB, CalibrationDBError, CalibrationKey, file_sha256
    from lensmotion.units import Optics

    reference, _ = _read(args.reference, "reference")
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
    result = calibrate(reference, captured, method=args.method, axis=args.axis, **options)
    summary = {"method": result.method, "axis": result.axis, "n_px": result.n_px, "shift_px": list(result.shift_px),
               "gain": result.gain, "offset": result.offset, "rms_residual": result.rms_residual,
               "relative_residual": result.relative_residual, "r_squared": result.r_squared, "stored_id": None}
    if not args.no_store:
        program = _program(args, capture_metadata)
        if program is None:
            raise CliError("no key to store the calibration under: pass --key-from PROGRAM.json, a capture with a "
                           "lensmotion sidecar, or --no-store")
        optics = Optics(**capture_metadata["optics"]) if "optics" in capture_metadata else None
        key = CalibrationKey.from_program(program, optics)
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
        print(f"{result.method} fit: {size}, shift ({result.shift_px[0]:.2f}, {result.shift_px[1]:.2f}) px, "
              f"gain {result.gain:.4f}, offset {result.offset:.2f}")
        print(f"residual RMS {result.rms_residual:.4g} (relative {result.relative_residual:.4g}), "
              f"R^2 {result.r_squared:.5f}")
        if summary["stored_id"] is not None:
            print(f"stored as calibration {summary['stored_id']} in {summary['db']}")
    return 0
