"""`lensmotion capture`: simulate a capture of a built-in or file scene through a motion program."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from lensmotion.cli import CliError, argtypes
from lensmotion.cli.design import add_optics_arguments, optics_from_args

__all__ = ["register", "parse_pair", "parse_shape"]


def parse_pair(text, what):
    """Parse ``A,B`` into two floats, naming ``what`` on error."""
    try:
        first, second = (float(v) for v in text.split(","))
        return first, second
    except ValueError:
        raise CliError(f"{what} must be two numbers separated by a comma, got {text!r}") from None


def parse_shape(text, option="--shape", separator=","):
    """Parse an image size ``ROWS<separator>COLS`` (each at least 8) given to ``option``."""
    try:
        rows, cols = (int(v) for v in text.lower().split(separator))
    except ValueError:
        raise CliError(f"{option} must be ROWS{separator}COLS (two integers, e.g. 256{separator}512), got "
                       f"{text!r}") from None
    if rows < 8 or cols < 8:
        raise CliError(f"{option} must be at least 8{separator}8, got {text!r}")
    return rows, cols


def register(subparsers):
    """Add the ``capture`` sub-command."""
    from lensmotion.scenes import BUILTIN_SCENES

    parser = subparsers.add_parser(
        "capture", help="simulate a capture through a motion program",
        description="Simulate what the camera records while the lens follows --program: a built-in scene or your "
                    "own image files (a background, moving layers with mattes), blurred by each layer's PSF, through "
                    "the optics and a CCD with noise. Writes a 16-bit TIFF or PNG with a JSON sidecar that records "
                    "the program and optics (calibrate and deblur read it). Colour files are used as their Rec. 709 "
                    "luminance.")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--scene", choices=sorted(BUILTIN_SCENES), help="built-in scene")
    source.add_argument("--background", type=Path, help="background image file (PNG/TIFF, linear)")
    parser.add_argument("--layer", type=Path, action="append", default=[], help="moving layer image (repeatable)")
    parser.add_argument("--matte", type=Path, action="append", default=[], help="matte of each --layer, in order")
    velocity = parser.add_mutually_exclusive_group()
    velocity.add_argument("--velocity-px-per-s", action="append", default=[], metavar="VX,VY",
                          help="image velocity of each moving layer (px/s), in order; with --scene it replaces the "
                               "built-in layers' velocities")
    velocity.add_argument("--velocity-m-per-s", action="append", default=[], metavar="VX,VY",
                          help="object velocity of each moving layer (m/s at --subject-distance-m, converted with "
                               "--focal-length-mm), instead of --velocity-px-per-s")
    velocity.add_argument("--static", action="store_true",
                          help="hold every layer still (the static scene of a calibration pair)")
    parser.add_argument("--program", type=Path, required=True, help="motion program JSON (lensmotion design)")
    parser.add_argument("--path", choices=("ideal", "hil"), default="ideal",
                        help="lens path: the ideal commanded one or the simulated true one (default ideal)")
    parser.add_argument("--seed", type=argtypes.seed, default=0, help="seed of the sensor noise and lens simulation")
    parser.add_argument("--shape", help="ROWS,COLS of a built-in scene (default its own; the sensor is 3248,4872)")
    parser.add_argument("--optics-sigma-px", type=float, default=0.5, help="Gaussian optics blur (px)")
    parser.add_argument("--fill-factor", type=float, default=1.0, help="pixel aperture width (px)")
    parser.add_argument("--no-noise", action="store_true", help="quantise the expected image without noise")
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu",
                        help="where to simulate: the CPU (default) or a CUDA GPU through CuPy (optional)")
    parser.add_argument("--out", type=Path, required=True, help="output 16-bit TIFF or PNG (plus .json sidecar)")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    add_optics_arguments(parser)
    parser.set_defaults(handler=run)


def _velocities_px_per_s(args):
    """The per-layer image velocities the options give (px/s), or None when none is given."""
    if args.velocity_m_per_s:
        optics = optics_from_args(args)
        return [tuple(float(v) for v in optics.object_velocity_to_px_per_s(parse_pair(text, "--velocity-m-per-s")))
                for text in args.velocity_m_per_s]
    if args.velocity_px_per_s:
        return [parse_pair(text, "--velocity-px-per-s") for text in args.velocity_px_per_s]
    return None


def _scene(args):
    from dataclasses import replace

    from lensmotion import scenes

    velocities = _velocities_px_per_s(args)
    if args.scene:
        if args.layer or args.matte:
            raise CliError("--layer/--matte need --background, not a built-in --scene")
        scene = scenes.builtin_scene(args.scene, parse_shape(args.shape) if args.shape else None)
        if args.static:
            velocities = [(0.0, 0.0)] * len(scene.layers)
        if velocities is not None:
            if len(velocities) != len(scene.layers):
                raise CliError(f"the {args.scene} scene has {len(scene.layers)} moving layer(s), got "
                               f"{len(velocities)} velocities")
            layers = tuple(replace(layer, velocity_px_per_s=velocity) for layer, velocity in zip(scene.layers, velocities))
            scene = scenes.Scene(scene.background, layers, scene.name,
                                 dict(scene.metadata, static=bool(args.static), velocities_px_per_s=velocities))
        return scene
    velocities = velocities or []
    if args.static:
        velocities = [(0.0, 0.0)] * len(args.layer)
    if not (len(args.layer) == len(args.matte) == len(velocities)):
        raise CliError(f"every --layer needs one --matte and one velocity: got {len(args.layer)} layers, "
                       f"{len(args.matte)} mattes, {len(velocities)} velocities")
    from lensmotion.cli.inputs import note_colour

    for path in (args.background, *args.layer, *args.matte):
        note_colour(path, "capture")
    scene = scenes.load_scene(args.background, list(zip(args.layer, args.matte, velocities)))
    if args.shape and parse_shape(args.shape) != scene.shape:
        raise CliError(f"--shape {args.shape} does not match the background's {scene.shape[0]},{scene.shape[1]}")
    return scene


def run(args):
    """Handler of ``lensmotion capture``."""
    from lensmotion.capture import capture_program
    from lensmotion.image_io import write_image
    from lensmotion.program import MotionProgram

    if args.out.suffix.lower() not in (".tif", ".tiff", ".png"):
        raise CliError(f"--out must end in .tif, .tiff or .png, got {args.out}")
    program = MotionProgram.load(args.program)
    scene = _scene(args)
    try:
        result = capture_program(scene, program, path_source=args.path, rng=args.seed, optics=optics_from_args(args),
                                 optics_sigma_px=args.optics_sigma_px, fill_factor=args.fill_factor,
                                 noise=not args.no_noise, progress=sys.stderr.isatty(), device=args.device)
    except RuntimeError as error:
        raise CliError(f"--device {args.device}: {error}") from error
    metadata = dict(result.metadata, program_file=str(args.program), program=program.to_dict())
    write_image(args.out, result.dn, metadata=metadata)
    summary = {"out": str(args.out), "shape": list(result.dn.shape), "dn_mean": float(result.dn.mean()),
               "dn_max": int(result.dn.max()), "saturated_fraction": float((result.dn >= 2**result.metadata[
                   "sensor"]["bits"] - 1).mean()), "path": args.path, "kernels": result.metadata["kernels"],
               "elapsed_s": result.metadata["elapsed_s"]}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"wrote {args.out} ({result.dn.shape[0]}x{result.dn.shape[1]}, mean {summary['dn_mean']:.1f} DN, "
              f"{100 * summary['saturated_fraction']:.2f}% saturated, {args.path} path)")
        for name, kernel in result.metadata["kernels"].items():
            print(f"  {name}: kernel {kernel['shape'][0]}x{kernel['shape'][1]}, centroid shift "
                  f"({kernel['centroid_shift_px'][0]:.2f}, {kernel['centroid_shift_px'][1]:.2f}) px")
    return 0
