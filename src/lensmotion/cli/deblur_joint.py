"""`lensmotion deblur-joint`: several exposures of one scene (e.g. the orthogonal pair) deblurred into one image."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from lensmotion.cli import CliError

__all__ = ["register"]


def register(subparsers):
    """Add the ``deblur-joint`` sub-command."""
    parser = subparsers.add_parser(
        "deblur-joint", help="deblur several exposures of one scene together (the orthogonal pair)",
        description="Restore one image from several exposures of the same scene, each taken with its own lens "
                    "program (Cho et al.'s orthogonal pair: `lensmotion design orthogonal --save pair`, then one "
                    "`lensmotion shoot` or `capture` per program). Each frame's PSF is its program's PSF for a still "
                    "object, from the frame's sidecar (program and optics) or --programs; the frames are solved "
                    "together by the joint Wiener filter or multi-frame Richardson-Lucy (docs/beyond.md).",
        epilog="Moving objects sit at different places in the frames and their blur differs from the still PSF; "
               "like the single-frame deblur, this restores what the still PSFs describe.")
    parser.add_argument("frames", nargs="+", type=Path, metavar="FRAME",
                        help="the exposures (.png, .tif, .tiff), same size, in the order taken")
    parser.add_argument("--out", type=Path, required=True, help="the restored image (.tif keeps float32)")
    parser.add_argument("--programs", type=Path, nargs="+", metavar="PROGRAM.json",
                        help="each frame's program, in the frames' order (default: each frame's sidecar)")
    parser.add_argument("--method", choices=("wiener", "rl"), default="wiener",
                        help="joint Wiener (closed form, default) or multi-frame Richardson-Lucy")
    parser.add_argument("--balance", type=float, default=0.01,
                        help="Wiener: noise-to-signal power added to the joint power (default %(default)s)")
    parser.add_argument("--iterations", type=int, default=30, help="RL iterations (default %(default)s)")
    parser.add_argument("--dtype", choices=("float32", "uint16", "uint8"), default="float32",
                        help="output dtype (default float32; PNG needs uint8 or uint16)")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.set_defaults(handler=run)


def _frame_program(path, metadata, program_path):
    """``(MotionProgram, Optics)`` of one frame: from ``program_path`` or its sidecar; optics from the sidecar."""
    from lensmotion import units
    from lensmotion.program import MotionProgram, ProgramError

    optics = units.Optics(**metadata["optics"]) if "optics" in metadata else units.Optics()
    if program_path is not None:
        return MotionProgram.load(program_path), optics
    if "program" not in metadata:
        raise CliError(f"{path}: its sidecar records no program; pass each frame's program with --programs")
    try:
        return MotionProgram.from_dict(metadata["program"]), optics
    except ProgramError as error:
        raise CliError(f"{path}: the sidecar's program: {error}") from None


def run(args):
    """Handler of ``lensmotion deblur-joint``."""
    from lensmotion.cli.calibrate import check_sidecar
    from lensmotion.cli.inputs import read_input_image
    from lensmotion.image_io import check_format, write_image
    from lensmotion.multiframe import multiframe_richardson_lucy, multiframe_wiener, still_psfs

    if args.programs is not None and len(args.programs) != len(args.frames):
        raise CliError(f"--programs gives {len(args.programs)} programs for {len(args.frames)} frames; give one per "
                       "frame, in the same order")
    if args.method == "wiener" and not args.balance > 0:
        raise CliError(f"--balance must be positive, got {args.balance}")
    if args.method == "rl" and args.iterations < 1:
        raise CliError(f"--iterations must be >= 1, got {args.iterations}")
    check_format(args.out, args.dtype)
    images, psfs, sources = [], [], []
    for index, path in enumerate(args.frames):
        image, metadata = read_input_image(path, f"frame {index + 1}", "deblur-joint",
                                           sidecar="optional" if args.programs else "required")
        if metadata:
            check_sidecar(path, metadata)
        if images and image.shape != images[0].shape:
            raise CliError(f"{path} is {image.shape[0]}x{image.shape[1]} but {args.frames[0]} is "
                           f"{images[0].shape[0]}x{images[0].shape[1]}; the frames must match")
        program, optics = _frame_program(path, metadata, args.programs[index] if args.programs else None)
        psf = still_psfs([program], optics=optics)[0]
        images.append(np.asarray(image, dtype=np.float64))
        psfs.append(psf)
        sources.append({"frame": str(path.resolve()), "program": program.name, "exposure_s": program.exposure_s,
                        "psf_shape": list(psf.kernel.shape), "psf_origin_rc": list(psf.origin_rc)})
    start = time.perf_counter()
    if args.method == "wiener":
        restored = multiframe_wiener(images, psfs, args.balance)
        details = {"balance": args.balance}
    else:
        restored = multiframe_richardson_lucy(images, psfs, args.iterations)
        details = {"iterations": args.iterations}
    elapsed_s = time.perf_counter() - start
    parameters = {"method": args.method, **details, "frames": sources, "elapsed_s": elapsed_s,
                  "output_dtype": args.dtype}
    if args.dtype != "float32":
        top = float(np.iinfo(args.dtype).max)
        restored = np.clip(np.rint(restored), 0, top)
    write_image(args.out, restored.astype(np.float32) if args.dtype == "float32" else restored,
                metadata={"deblur_joint": parameters}, dtype=args.dtype)
    if args.json:
        print(json.dumps({"output": str(args.out.resolve()), **parameters}))
    else:
        print(f"wrote {args.out} ({args.method}, {len(images)} frames, {elapsed_s:.2f} s)", file=sys.stdout)
    return 0
