"""`lensmotion shoot`: run a lens program and take the camera's frame of it, in either trigger direction."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from lensmotion.cli import CliError
from lensmotion.cli.capture import parse_shape
from lensmotion.link import DEFAULT_BAUDRATE

__all__ = ["register", "run"]


def register(subparsers):
    """Add the ``shoot`` sub-command."""
    parser = subparsers.add_parser(
        "shoot",
        help="run a lens program and take the camera's frame of it",
        description="Run PROGRAM.json on the lens controller at --port and take one frame of its exposure with "
                    "--camera, then write the frame (16-bit TIFF or PNG) with a sidecar holding the program, the "
                    "optics, the camera's settings, the run and the controller's telemetry (OUT.telemetry.csv), "
                    "which `lensmotion calibrate` and `deblur --calibration auto` read like a simulated capture. "
                    "--trigger controller (default, the paper's): the controller's trigger output starts the "
                    "exposure (camera in line-trigger mode, wired to it). --trigger camera: the program is stored "
                    "in the controller and armed, the camera is triggered, and its hot-shoe or exposure-active "
                    "output starts the program. Against `lensmotion emulate --wire-socket PATH`, --wire "
                    "emulator:PATH stands in for both cables. docs/rig.md has the wiring and timing.",
    )
    parser.add_argument("program", metavar="PROGRAM.json", help="motion program file (`lensmotion design --save`)")
    parser.add_argument("--port", required=True, metavar="PATH", help="the controller's serial port or pty")
    parser.add_argument("--baudrate", type=int, default=DEFAULT_BAUDRATE,
                        help="line speed (default %(default)s, the controller's)")
    parser.add_argument("--camera", required=True, metavar="CAMERA",
                        help="aravis (the first GenICam camera), aravis:NAME (an Aravis device id, serial or "
                             "address, e.g. Aravis-Fake-GV01), or sim[:SCENE] (the simulated camera, built-in scene, "
                             "default bar)")
    parser.add_argument("--out", required=True, metavar="FRAME.tif", help="the frame (.tif/.tiff/.png)")
    parser.add_argument("--trigger", choices=("controller", "camera"), default="controller",
                        help="who starts whom (default controller: its trigger output starts the exposure)")
    parser.add_argument("--wire", metavar="emulator:PATH",
                        help="relay the trigger cables through `lensmotion emulate --wire-socket PATH`")
    parser.add_argument("--pixel-format", choices=("Mono8", "Mono10", "Mono12", "Mono16"), default="Mono16",
                        help="camera pixel format (default %(default)s)")
    parser.add_argument("--sim-shape", metavar="ROWSxCOLS",
                        help="sensor size of the simulated camera (default the scene's own)")
    parser.add_argument("--seed", type=int, default=None, help="noise seed of the simulated camera")
    parser.add_argument("--px-per-position", type=float, default=None,
                        help="image shift per lens position of this lens and camera, recorded for calibration "
                             "(default the paper's 0.178)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(handler=run)


def run(args):
    """Handle ``lensmotion shoot``."""
    from lensmotion import units
    from lensmotion.camera import CameraError, open_camera
    from lensmotion.device import Device, DeviceError
    from lensmotion.image_io import check_format
    from lensmotion.program import MotionProgram
    from lensmotion.shoot import ShootError, save_shot, shoot
    from lensmotion.wires import WireClient, WireError

    program = MotionProgram.load(Path(args.program))
    out = Path(args.out)
    if not (out.parent if str(out.parent) else Path(".")).is_dir():
        raise CliError(f"folder of --out {out} does not exist")
    check_format(out, "uint8" if args.pixel_format == "Mono8" else "uint16")
    options = {}
    if args.camera.partition(":")[0] == "sim":
        options = {"rng": args.seed}
        if args.sim_shape:
            options["shape"] = parse_shape(args.sim_shape, "--sim-shape", "x")
        if args.px_per_position is not None:
            options["optics"] = units.Optics(px_per_position=args.px_per_position)
    elif args.sim_shape or args.seed is not None:
        raise CliError("--sim-shape and --seed are options of the simulated camera (--camera sim)")
    wire = None
    try:
        if args.wire:
            kind, _, path = args.wire.partition(":")
            if kind != "emulator" or not path:
                raise CliError(f"--wire must be emulator:PATH, got {args.wire!r}")
            wire = WireClient(path)
        with open_camera(args.camera, **options) as camera, Device(args.port, baudrate=args.baudrate) as device:
            device.connect()
            shot = shoot(program, device, camera, direction=args.trigger, pixel_format=args.pixel_format, wire=wire)
            optics = None
            if args.px_per_position is not None:
                optics = units.Optics(px_per_position=args.px_per_position)
            paths = save_shot(shot, program, out, optics=optics)
    except (CameraError, DeviceError, ShootError, WireError, ValueError) as error:
        raise CliError(str(error)) from error
    finally:
        if wire is not None:
            wire.close()
    summary = {"frame": str(paths["frame"]), "sidecar": str(paths["sidecar"]), "telemetry": str(paths["telemetry"]),
               "trigger": args.trigger, "camera": shot.frame.camera.get("device_id"),
               "shape": list(shot.frame.image.shape), "exposure_s": shot.frame.settings.exposure_s,
               "run": shot.run.summary()}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"lensmotion shoot: {summary['shape'][0]}x{summary['shape'][1]} frame from {summary['camera']} "
              f"({args.trigger} triggered, {shot.frame.settings.exposure_s:g} s) -> {out}", file=sys.stderr)
        print(str(out))
    return 0
