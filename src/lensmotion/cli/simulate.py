"""`lensmotion simulate-lens`: run a program file on the firmware against the lens model; write trace and plot."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from lensmotion.cli import CliError, argtypes
from lensmotion.cli.table import format_rows

__all__ = ["register", "run", "MAX_IDLE_S"]

#: Longest idle hold before the program that the command simulates (s).
MAX_IDLE_S = 60.0


def register(subparsers):
    """Add the ``simulate-lens`` sub-command."""
    parser = subparsers.add_parser(
        "simulate-lens",
        help="simulate a motion program with the firmware in the loop",
        description="Run PROGRAM.json on the compiled lens firmware against the physical lens model (hardware in "
                    "the loop), print the tracking figures over the exposure, and write the trace and a plot.",
    )
    parser.add_argument("program", metavar="PROGRAM.json", help="motion program file (from `lensmotion design --save`)")
    parser.add_argument("--seed", type=argtypes.seed, default=None, help="seed of the lens model's randomness (default: a fresh one, printed and recorded so "
                        "the run can be repeated)")
    parser.add_argument("--out", metavar="DIR", help="write trace and plot into this folder (created if missing)")
    parser.add_argument("--format", choices=("npz", "csv"), default="npz", help="trace format (default %(default)s)")
    parser.add_argument("--camera-roll-deg", type=float, default=0.0,
                        help="camera roll: gravity acts on X with sin(roll), on Y with cos(roll) (default 0)")
    parser.add_argument("--idle-s", type=float, default=0.1,
                        help="idle hold at the centre before the program is loaded (s, default %(default)s)")
    parser.add_argument("--json", action="store_true", help="print one JSON object with the figures")
    parser.set_defaults(handler=run)


def _format_table(summary):
    def number(value, sign=""):
        return "n/a" if value is None else f"{value:{sign}.3f}"

    by_axis = summary["tracking_error_by_axis_positions"]
    rms, peak, mean = by_axis["rms"], by_axis["max"], by_axis["mean"]
    rows = [
        ("program", summary["program"] or "-"),
        ("seed", f"{summary['seed']} (repeat with --seed {summary['seed']})"),
        ("completed", "yes" if summary["completed"] else "no"),
        ("faults", ", ".join(summary["faults"]) or "none"),
        ("refused frames", ", ".join(f"{name}: {result}" for name, result in summary["refusals"]) or "none"),
        ("exposure", f"tick {summary['exposure_trigger_tick']} for {summary['exposure_ticks']} ticks"),
        ("rms tracking error", f"X {number(rms['x'])}  Y {number(rms['y'])}  overall {number(rms['overall'])} positions"),
        ("max tracking error", f"X {number(peak['x'])}  Y {number(peak['y'])}  overall {number(peak['overall'])} positions"),
        ("mean tracking error", f"X {number(mean['x'], '+')}  Y {number(mean['y'], '+')} positions"),
        ("saturated ticks", f"X {summary['saturated_ticks']['x']}  Y {summary['saturated_ticks']['y']}"),
    ]
    for key in ("trace", "plot"):
        if key in summary:
            rows.append((key, summary[key]))
    return format_rows(rows)


def run(args):
    """Handle ``lensmotion simulate-lens``."""
    import math
    from dataclasses import replace

    from lensmotion.hil import simulate_program
    from lensmotion.lens_model import LensParams
    from lensmotion.program import MotionProgram

    path = Path(args.program)
    program = MotionProgram.load(path)
    if not math.isfinite(args.camera_roll_deg):
        raise CliError("--camera-roll-deg must be finite")
    if not (math.isfinite(args.idle_s) and 0.001 <= args.idle_s <= MAX_IDLE_S):
        raise CliError(f"--idle-s must be between one control tick (0.001 s) and {MAX_IDLE_S:g} s")
    params = LensParams()
    params = replace(params, mechanics=replace(params.mechanics, camera_roll_rad=math.radians(args.camera_roll_deg)))
    out = None
    if args.out:
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise CliError(f"--out {out} exists and is not a folder")
    try:
        result = simulate_program(program, lens=params, rng=args.seed, idle_s=args.idle_s)
    except (ImportError, OSError) as error:
        raise CliError(f"the firmware host library is not available: {error}") from error
    summary = result.summary()
    if out is not None:
        from lensmotion.atomic import staged_folder

        with staged_folder(out) as stage:
            trace_path = result.save(stage.path / f"{path.stem}-hil.{args.format}")
            figure_path = stage.path / f"{path.stem}-hil.png"
            result.plot(figure_path)
        summary["trace"] = str(stage.final(trace_path))
        summary["plot"] = str(stage.final(figure_path))
    if args.json:
        print(json.dumps(summary, allow_nan=False))
    else:
        print(_format_table(summary))
    if result.faults or not result.completed:
        problem = f"faulted ({', '.join(result.faults)})" if result.faults else "did not complete the program"
        print(f"lensmotion simulate-lens: the firmware {problem}", file=sys.stderr)
        return 1
    return 0
