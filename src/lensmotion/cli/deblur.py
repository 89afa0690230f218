"""The ``lensmotion deblur`` sub-command: deconvolve an image file with a known PSF."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from lensmotion.cli import CliError
from lensmotion.cli.inputs import add_raw_option
from lensmotion.paths import input_file



def register(subparsers):
    """Add the ``deblur`` sub-parser."""
    parser = subparsers.add_parser(
        "deblur", help="deblur an image with a known PSF (Richardson-Lucy, Wiener or TV-RL)",
        description="Deblur INPUT (PNG/TIFF, monochrome, linear) and write OUTPUT with a JSON sidecar "
                    "recording the parameters and the input's metadata.")
    parser.add_argument("input", metavar="INPUT", nargs="+",
                        help="blurred image (.png, .tif, .tiff); with --out-dir any number of files, glob patterns "
                             "or folders (their .tif/.tiff/.png images)")
    destination = parser.add_mutually_exclusive_group(required=True)
    destination.add_argument("--out", metavar="OUTPUT", help="result image of one INPUT (.tif keeps float32; "
                             ".png needs --dtype uint8/uint16)")
    destination.add_argument("--out-dir", type=Path, metavar="DIR",
                             help="batch: one output per input in DIR (same name; .tif for float32), each with its "
                                  "sidecar, and DIR/manifest.json; inputs whose output is complete and newer are "
                                  "skipped (docs/batches.md)")
    parser.add_argument("--force", action="store_true", help="with --out-dir: redo complete outputs too")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="with --out-dir: worker processes (default: all cores, as many as the memory holds)")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="with --out-dir: run the items on this Dask scheduler (tcp://host:8786; the dask extra)")
    parser.add_argument("--threads", type=int, default=None, metavar="N",
                        help="threads of one deconvolution (default all cores; 1 for each item of a batch)")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--psf", metavar="PSF_FILE", help="PSF as .npy, float .tif/.tiff or .json (a kernel list, "
                        "or an object with a 'kernel' list)")
    source.add_argument("--psf-length", type=int, metavar="N", help="the paper's 1/sqrt(i) PSF of N pixels (eq. 2)")
    source.add_argument("--calibration", metavar="ID|auto",
                        help="a stored calibration: its id, or 'auto' for the best one matching the input's "
                             "program (from its sidecar or --key-from; see `lensmotion calibrations --help`); its "
                             "global shift is undone too")
    parser.add_argument("--db", type=Path, help="calibration database for --calibration (default in the user data "
                        "directory)")
    parser.add_argument("--key-from", type=Path, metavar="PROGRAM.json",
                        help="with --calibration auto: the program the input was captured with")
    parser.add_argument("--axis", choices=("x", "y"), default="x",
                        help="motion axis of a 1D PSF: x = along rows (default), y = along columns")
    parser.add_argument("--method", choices=("rl", "wiener", "tv"), default="rl",
                        help="rl (default), wiener or tv (TV-RL)")
    parser.add_argument("--iterations", type=int, default=30, metavar="K", help="RL/TV iterations (default 30)")
    parser.add_argument("--boundary", default=None, choices=("valid", "reflect", "zero", "periodic"),
                        help="model of the scene beyond the image edges (default: valid for rl/tv, reflect "
                             "for wiener)")
    parser.add_argument("--accelerate", action="store_true", help="Biggs-Andrews acceleration (rl only)")
    parser.add_argument("--tol", type=float, default=None, help="stop when the relative change is below this")
    parser.add_argument("--stop", choices=("auto", "iterations", "discrepancy"), default="auto",
                        help="when rl/tv stop: 'discrepancy' once the estimate fits the data to within the sensor's "
                             "noise (from the input's capture sidecar), before RL fits the noise; 'iterations' after "
                             "--iterations; 'auto' (default) = discrepancy where the sidecar has the sensor's noise, "
                             "else iterations")
    parser.add_argument("--discrepancy", type=float, default=None, metavar="TARGET",
                        help="discrepancy target, chi^2 per observed pixel (default 0.65: RL's PSNR peaks below "
                             "the noise level 1; docs/performance.md)")
    parser.add_argument("--balance", type=float, default=0.01, help="Wiener noise-to-signal ratio (default 0.01)")
    parser.add_argument("--regularization", type=float, default=0.002, help="TV weight (default 0.002)")
    parser.add_argument("--dtype", choices=("float32", "uint16", "uint8"), default=None,
                        help="output file dtype (default float32; integer types round and refuse out-of-range)")
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu",
                        help="where rl runs: cpu (default; every engine and option) or cuda (optional, CuPy: rl "
                             "of the valid model, --accelerate too, for a fixed --iterations)")
    parser.add_argument("--json", action="store_true", help="print one JSON object describing the run")
    add_raw_option(parser)
    parser.set_defaults(handler=run)


def load_psf_file(path):
    """Read a PSF from ``.npy``, ``.tif``/``.tiff`` or ``.json``; return a float64 1D or 2D array."""
    path = Path(path)
    suffix = path.suffix.lower()
    input_file(path, "PSF file")
    if suffix == ".npy":
        try:
            kernel = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError) as error:
            raise CliError(f"{path}: cannot read the .npy PSF ({error})") from None
    elif suffix in (".tif", ".tiff"):
        from lensmotion.cli.inputs import read_input_image

        kernel, _ = read_input_image(path, "PSF", "deblur", sidecar="optional")
    elif suffix == ".json":
        try:
            content = json.loads(path.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as error:
            raise CliError(f"{path}: PSF file is not valid JSON ({error})") from None
        if isinstance(content, dict):
            if "kernel" not in content:
                raise CliError(f"{path}: a JSON PSF object needs a 'kernel' list")
            content = content["kernel"]
        try:
            kernel = np.array(content, dtype=np.float64)
        except (TypeError, ValueError):
            raise CliError(f"{path}: the JSON kernel must be a list of numbers or a list of equal-length rows") from None
    else:
        raise CliError(f"{path}: unknown PSF file type {suffix or '(none)'!r}; use .npy, .tif, .tiff or .json")
    kernel = np.asarray(kernel, dtype=np.float64)
    if kernel.ndim not in (1, 2) or kernel.size == 0:
        raise CliError(f"{path}: PSF must be a non-empty 1D or 2D array, got shape {kernel.shape}")
    return kernel


def _stored_calibration(args, input_metadata):
    """The calibration that ``--calibration ID|auto`` names, from the database."""
    from lensmotion.calibration_db import CalibrationDB, CalibrationDBError
    from lensmotion.cli.calibrate import key_for

    try:
        with CalibrationDB(args.db) as db:
            if args.calibration == "auto":
                key, _ = key_for(args.key_from, input_metadata)
                if key is None:
                    raise CliError("--calibration auto needs the input's program: a lensmotion sidecar or --key-from")
                candidates = db.matching(key)
                if not candidates:
                    raise CliError(f"no calibration in {db.path} for {key.canonical()}; run `lensmotion calibrate`")
                found = candidates[0]
                size = f"N = {found.n_px}" if found.n_px is not None else "free kernel"
                quality = f"R^2 {found.r_squared:.4f}" + (f", POOR: {'; '.join(found.problems)}" if found.problems
                                                          else "")
                print(f"lensmotion deblur: using calibration {found.metadata['id']} ({found.method}, {size}, {quality}, "
                      f"made {found.metadata['created_utc']}), the best of {len(candidates)} for this key in {db.path}",
                      file=sys.stderr)
                return found
            try:
                calibration_id = int(args.calibration)
            except ValueError:
                raise CliError(f"--calibration must be an id or 'auto', got {args.calibration!r}") from None
            found = db.get(calibration_id)
            if found is None:
                raise CliError(f"no calibration with id {calibration_id} in {db.path}")
            return found
    except CalibrationDBError as error:
        raise CliError(str(error)) from None


def resolve_psf(args, input_metadata=None):
    """Return ``(psf, description)`` from the command's PSF options; 1D kernels are oriented by ``--axis``.

    A stored calibration's kernel is centred on its zero displacement, so deblurring also undoes the global
    shift of lens motion and the result lines up with the stationary-lens reference.
    """
    if getattr(args, "calibration", None) is not None:
        calibration = _stored_calibration(args, input_metadata or {})
        kernel = calibration.to_psf().centred()
        return kernel, {"source": "calibration", "id": calibration.metadata.get("id"), "method": calibration.method,
                        "n_px": calibration.n_px, "shift_px": list(calibration.shift_px), "shape": list(kernel.shape)}
    if args.psf_length is not None:
        from lensmotion.psf import sqrt_psf

        if args.psf_length < 1:
            raise CliError(f"--psf-length must be >= 1, got {args.psf_length}")
        kernel = sqrt_psf(args.psf_length)
        description = {"source": "sqrt_psf", "length_px": args.psf_length}
    else:
        kernel = load_psf_file(args.psf)
        description = {"source": "file", "path": str(Path(args.psf).resolve())}
    if kernel.ndim == 1:
        kernel = kernel[np.newaxis, :] if args.axis == "x" else kernel[:, np.newaxis]
        description["axis"] = args.axis
    description["shape"] = list(kernel.shape)
    return kernel, description


def stopping_rule(args, metadata):
    """``(stop, noise model or None, discrepancy target, why)`` for ``--stop`` and the input's capture sidecar."""
    from lensmotion.restoration import DEFAULT_DISCREPANCY, NoiseModel

    target = DEFAULT_DISCREPANCY if args.discrepancy is None else args.discrepancy
    sensor = metadata.get("sensor") if isinstance(metadata, dict) else None
    noisy_capture = isinstance(sensor, dict) and metadata.get("noise", True) is not False
    if args.method == "wiener" or args.stop == "iterations":
        return "iterations", None, target, "asked for" if args.stop == "iterations" else "wiener is not iterative"
    if args.device != "cpu":
        if args.stop == "discrepancy":
            raise CliError(f"--stop discrepancy runs on the cpu; --device {args.device} runs a fixed --iterations")
        return "iterations", None, target, f"--device {args.device} runs a fixed --iterations"
    if not noisy_capture:
        if args.stop == "discrepancy":
            raise CliError("--stop discrepancy needs the sensor's noise model, and the input has none: it comes from "
                           "the sidecar of a lensmotion capture with noise (sensor gain, read noise and bias)")
        return "iterations", None, target, "the input's sidecar has no sensor noise model"
    if not (target > 0):
        raise CliError(f"--discrepancy must be positive, got {target}")
    try:
        noise = NoiseModel.from_sensor(sensor)
    except ValueError as error:
        raise CliError(f"the input's sidecar has a bad sensor noise model: {error}") from None
    return "discrepancy", noise, target, "the input's sidecar has the sensor's noise model"


def _deconvolve(args, image, psf, progress, metadata):
    from lensmotion import restoration

    if args.method != "wiener" and args.iterations < 1:
        raise CliError(f"--iterations must be >= 1, got {args.iterations}")
    if args.method != "rl" and args.accelerate:
        raise CliError("--accelerate goes with --method rl")
    if args.method == "wiener" and args.stop == "discrepancy":
        raise CliError("--stop discrepancy goes with --method rl or tv")
    device = args.device
    if device != "cpu" and args.method != "rl":
        raise CliError(f"--device {device} goes with --method rl")
    stop, noise, target, why = stopping_rule(args, metadata)
    try:
        run = restoration.deconvolve(image, psf, args.method, num_iter=args.iterations, boundary=args.boundary,
                                     accelerate=args.accelerate, tol=args.tol if args.method != "wiener" else None,
                                     balance=args.balance, regularization=args.regularization, progress=progress,
                                     stop=stop, noise=noise, discrepancy=target, workers=args.threads,
                                     device=None if device == "cpu" else device)
    except (RuntimeError, ValueError) as error:
        if device == "cpu":
            raise
        raise CliError(f"--device {device}: {error}") from None
    if args.method == "wiener":
        return run.image, {"balance": args.balance}
    details = {"iterations_requested": args.iterations, "iterations": run.iterations,
               "relative_change": run.relative_change, "stop": stop, "stop_reason": why,
               "engine": run.parameters["engine"], "engine_reason": run.parameters["engine_reason"], "device": device}
    if stop == "discrepancy":
        details.update({"discrepancy_target": target, "discrepancy": run.parameters["discrepancy"]})
    details.update({"accelerate": args.accelerate} if args.method == "rl" else {"regularization": args.regularization})
    return run.image, details


def run(args):
    """Handler of ``lensmotion deblur``: read, deconvolve, write atomically with a sidecar (or a batch of them)."""
    if args.threads is not None and args.threads < 1:
        raise CliError(f"--threads must be >= 1, got {args.threads}")
    if args.device != "cpu":
        from lensmotion.gpu import device_error

        why = device_error(args.device)
        if why is not None:
            raise CliError(f"--device {args.device}: {why}")
    if args.out_dir is not None:
        from lensmotion.cli.batch import run_deblur_batch

        return run_deblur_batch(args)
    for option in ("force", "workers", "scheduler"):
        if getattr(args, option) not in (None, False):
            raise CliError(f"--{option} goes with --out-dir (a batch)")
    if len(args.input) != 1:
        raise CliError(f"{len(args.input)} inputs need --out-dir DIR (one output each), not --out")
    args.input = args.input[0]
    return _run_one(args)


#: Options that describe a batch (where items come from and go, how they run), not what one item does.
_BATCH_OPTIONS = frozenset({"input", "out", "out_dir", "force", "workers", "scheduler", "json"})


def _standalone_parser():
    """A ``lensmotion`` parser with only ``deblur``: ``(top-level parser, deblur sub-parser)``."""
    parser = argparse.ArgumentParser(prog="lensmotion")
    subparsers = parser.add_subparsers(dest="command", required=True)
    register(subparsers)
    return parser, subparsers.choices["deblur"]


def item_options(args):
    """The command-line words that give one item of a batch the batch's deblur options (all but the batch's own)."""
    words = []
    for action in _standalone_parser()[1]._actions:
        if not action.option_strings or action.dest in _BATCH_OPTIONS:
            continue
        value = getattr(args, action.dest, None)
        flag = action.option_strings[-1]
        if action.nargs == 0:
            words += [flag] if value and value != action.default else []
        elif value is not None:
            words += [flag, str(value)]
    return words


def item_args(input_path, output_path, options):
    """The parsed options of one single-input deblur (a batch item): ``deblur INPUT --out OUTPUT OPTIONS...``."""
    args = _standalone_parser()[0].parse_args(["deblur", str(input_path), "--out", str(output_path), *options])
    args.input = args.input[0]
    return args


def _run_one(args):
    """One input to one output, reported on stdout."""
    parameters = deblur_one(args, show_progress=True)
    if args.json:
        print(json.dumps({"output": str(Path(args.out).resolve()), **parameters}))
    else:
        done = parameters.get("iterations")
        steps = f", {done} iterations" if done is not None else ""
        if parameters.get("stop") == "discrepancy":
            steps += f", stopped by discrepancy {parameters['discrepancy']:.3g}" if done < args.iterations else \
                f", discrepancy {parameters['discrepancy']:.3g} still above {parameters['discrepancy_target']:g}"
        psf = parameters["psf"]
        print(f"wrote {args.out} ({args.method}{steps}, PSF {psf['source']} {'x'.join(map(str, psf['shape']))}, "
              f"{parameters['elapsed_s']:.2f} s)")
    return 0


def deblur_one(args, *, show_progress):
    """Read ``args.input``, deconvolve, write ``args.out`` atomically with its sidecar; return the sidecar's entry.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed ``deblur`` options with one ``input`` and ``out``.
    show_progress : bool
        Draw a tqdm bar on stderr (where it is a terminal).

    Raises
    ------
    CliError, ValueError, OSError
        With a message that names the problem.
    """
    from tqdm import tqdm

    from lensmotion.cli.inputs import read_input_image
    from lensmotion.image_io import check_format, write_image

    if args.boundary is None:
        args.boundary = "reflect" if args.method == "wiener" else "valid"
    if args.method == "wiener" and args.boundary == "valid":
        raise CliError("--boundary valid has no closed-form Wiener solution; use reflect, zero or periodic")
    output_dtype = args.dtype or "float32"
    check_format(args.out, output_dtype)
    needs_metadata = args.calibration == "auto" and args.key_from is None
    image, input_metadata = read_input_image(args.input, "input", "deblur",
                                             sidecar="required" if needs_metadata else "optional", raw=args.raw)
    if input_metadata:
        from lensmotion.cli.calibrate import check_sidecar

        check_sidecar(Path(args.input), input_metadata)
    psf, psf_description = resolve_psf(args, input_metadata)
    if image.dtype.kind in "ui":
        image = image.astype(np.float32)
    start = time.perf_counter()
    with tqdm(total=args.iterations if args.method != "wiener" else 1, desc="deblur", unit="it",
              file=sys.stderr, disable=None if show_progress else True) as bar:
        result, details = _deconvolve(args, image, psf, lambda done, total: bar.update(1), input_metadata)
        bar.n = bar.total
        bar.refresh()
    elapsed_s = time.perf_counter() - start
    parameters = {"method": args.method, "boundary": args.boundary, "psf": psf_description,
                  "input": str(Path(args.input).resolve()), "elapsed_s": elapsed_s,
                  "output_dtype": output_dtype, **details}
    metadata = {**input_metadata, "deblur": parameters}
    write_image(args.out, result, metadata=metadata, dtype=output_dtype)
    return parameters
