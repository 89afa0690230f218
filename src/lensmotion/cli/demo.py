"""`lensmotion demo`: the whole chain on built-in data (design, lens simulation, capture, calibration, deblurring)."""

from __future__ import annotations

import argparse
import json

from lensmotion import units
from lensmotion.cli import argtypes

__all__ = ["register"]


def _shape(text):
    try:
        rows, cols = (int(value) for value in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected ROWS,COLS (two integers), got {text!r}") from None
    return rows, cols


def register(subparsers):
    """Add the ``demo`` sub-command."""
    parser = subparsers.add_parser("demo", help="run the whole chain on a built-in scene and write a report",
                                   description="Design a parabolic program, simulate the lens with the firmware in "
                                               "the loop, capture static and moving objects, calibrate the PSF from "
                                               "a static pair, deblur, and write images, plots, summary.json and "
                                               "report.html.")
    parser.add_argument("--out", default="demo-out", help="output folder (default %(default)s)")
    size = parser.add_mutually_exclusive_group()
    size.add_argument("--shape", type=_shape, help="ROWS,COLS of the simulated sensor (default half the sensor)")
    size.add_argument("--full-size", action="store_true",
                      help=f"simulate the whole {units.SENSOR_WIDTH_PX}x{units.SENSOR_HEIGHT_PX} sensor")
    parser.add_argument("--exposure-s", type=float, default=0.3, help="exposure T (s, default %(default)s)")
    parser.add_argument("--displacement", dest="displacement_positions", metavar="POSITIONS", type=float, default=1000.0,
                        help="parabola displacement d (positions, default %(default)s)")
    parser.add_argument("--segments", dest="n_segments", metavar="N_S", type=int, default=20,
                        help="parabola segments N_s (default %(default)s)")
    parser.add_argument("--head-velocity-m-per-s", type=float, default=0.3, help="head speed (default %(default)s)")
    parser.add_argument("--path", choices=("hil", "ideal"), default="hil",
                        help="lens path: firmware-in-the-loop simulation or the ideal path (default %(default)s)")
    parser.add_argument("--iterations", type=int, default=40, help="Richardson-Lucy iterations (default %(default)s)")
    parser.add_argument("--seed", type=argtypes.seed, default=2011, help="seed of every random draw (default %(default)s)")
    parser.add_argument("--json", action="store_true", help="print summary.json's content on stdout")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(handler=run)


def run(args):
    """Handle ``lensmotion demo``."""
    from lensmotion.demo import DemoConfig, run_demo

    shape = (units.SENSOR_HEIGHT_PX, units.SENSOR_WIDTH_PX) if args.full_size else args.shape
    options = dict(exposure_s=args.exposure_s, displacement_positions=args.displacement_positions,
                   n_segments=args.n_segments,
                   head_velocity_m_per_s=args.head_velocity_m_per_s, path_source=args.path,
                   iterations=args.iterations, seed=args.seed)
    if shape is not None:
        options["shape"] = shape
    summary = run_demo(args.out, DemoConfig(**options), progress=not args.quiet)
    if args.json:
        print(json.dumps(summary, default=str))
        return 0
    print(f"fitted PSF length N = {summary['fitted_psf_length_px']} px (true {summary['true_psf_length_px']:.1f} px), "
          f"global shift {summary['fitted_shift_px'][0]:.2f} px")
    print(f"PSNR on the static region: capture {summary['psnr_capture_db']:.2f} dB -> deblurred "
          f"{summary['psnr_deblurred_db']:.2f} dB")
    print(f"report: {args.out}/report.html")
    return 0
