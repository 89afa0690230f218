"""`lensmotion design`: build a motion program, print its design figures, plot it, and save the program file."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from lensmotion import designers, units
from lensmotion.cli import argtypes
from lensmotion.cli.table import format_rows
from lensmotion.invariance import summarize_program
from lensmotion.paths import input_file

__all__ = ["register", "add_optics_arguments", "optics_from_args", "add_limit_arguments", "limits_from_args"]


def add_optics_arguments(parser, defaults=None):
    """Add the lens-to-image geometry options shared by several sub-commands (defaults: ``units.Optics()``)."""
    group = parser.add_argument_group("optics")
    defaults = defaults or units.Optics()
    group.add_argument("--px-per-position", type=float, default=defaults.px_per_position,
                       help="image shift per lens position g, with sign (px/position, default %(default).4g)")
    group.add_argument("--focal-length-mm", type=float, default=defaults.focal_length_mm,
                       help="focal length (mm, default %(default)s)")
    group.add_argument("--subject-distance-m", type=float, default=defaults.subject_distance_m,
                       help="distance to the moving subject (m, default %(default)s)")


def optics_from_args(args):
    """Build an :class:`~lensmotion.units.Optics` from parsed optics options."""
    return units.Optics(px_per_position=args.px_per_position, focal_length_mm=args.focal_length_mm,
                        subject_distance_m=args.subject_distance_m)


def planner_defaults():
    """The planner's default margin and segment candidates (imported lazily, for the help texts)."""
    from lensmotion import planner

    return planner.DEFAULT_MARGIN, planner.DEFAULT_SEGMENT_CANDIDATES


def _parse_speed_range(text):
    """``V`` or ``LOW,HIGH`` (m/s) as the largest magnitude."""
    try:
        values = [float(part) for part in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a speed V or a range LOW,HIGH in m/s, got {text!r}") from None
    if len(values) not in (1, 2) or not all(np.isfinite(values)):
        raise argparse.ArgumentTypeError(f"expected a speed V or a range LOW,HIGH in m/s, got {text!r}")
    return max(abs(value) for value in values)


def _parse_counts(text):
    """``N,N,...`` as a tuple of ints."""
    try:
        return tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected segment counts N,N,... (integers), got {text!r}") from None


def _parse_pair(text):
    try:
        x_text, y_text = text.split(",")
        return float(x_text), float(y_text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y (two numbers separated by a comma), got {text!r}") from None


_OPTION_SPECS = {
    "--json": dict(action="store_true", help="print one JSON object instead of the table"),
    "--plot": dict(metavar="FILE.png", help="draw the path, PSFs and MTFs to this file"),
    "--save": dict(metavar="PROGRAM.json", help="write the program file"),
    "--commands": dict(action="store_true", help="also print the firmware command list"),
}


def add_limit_arguments(parser):
    """Add the actuator-limit options checked by every designer."""
    from lensmotion.program import ActuatorLimits

    defaults = ActuatorLimits()
    group = parser.add_argument_group("actuator limits")
    group.add_argument("--max-speed-positions-per-s", type=float, default=defaults.max_speed_positions_per_s,
                       help="highest segment speed accepted (default %(default)g)")
    group.add_argument("--max-acceleration-positions-per-s2", type=float,
                       default=defaults.max_acceleration_positions_per_s2,
                       help="highest acceleration at a segment join accepted (default %(default)g)")


def limits_from_args(args):
    """Build the :class:`~lensmotion.program.ActuatorLimits` that the parsed limit options give."""
    from lensmotion.program import ActuatorLimits

    for name in ("max_speed_positions_per_s", "max_acceleration_positions_per_s2"):
        value = getattr(args, name)
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"--{name.replace('_', '-')} must be a positive number, got {value!r}")
    return ActuatorLimits(args.max_speed_positions_per_s, args.max_acceleration_positions_per_s2)


def _common(parser):
    parser.add_argument("--exposure-s", type=float, default=0.3, help="exposure time T (s, default %(default)s)")
    parser.add_argument("--settle-s", type=float, default=designers.DEFAULT_SETTLE_S,
                        help="pre-roll hold at the start point before the exposure (s, default %(default)s)")
    for option, spec in _OPTION_SPECS.items():
        parser.add_argument(option, **spec)
    add_optics_arguments(parser)
    add_limit_arguments(parser)


def register(subparsers):
    """Add the ``design`` sub-command and its designers."""
    parser = subparsers.add_parser("design", help="design a lens motion program and analyse it",
                                   description="Design a lens motion program, print v_max, PSF length and the "
                                               "invariance range, and optionally plot and save it. "
                                               "`lensmotion design DESIGNER --help` lists a designer's options.",
                                   epilog=units.POSITIONS_EXPLAINED)
    designer_parsers = parser.add_subparsers(dest="designer", metavar="DESIGNER", required=True)

    parabolic = designer_parsers.add_parser(
        "parabolic", help="motion-invariant parabola in N_s segments",
        description="The paper's motion-invariant path: the lens starts d positions from the vertex, slows to rest "
                    "at mid-exposure and returns, a parabola approximated by N_s constant-velocity segments, so that "
                    "objects moving up to v_max share one PSF.")
    parabolic.add_argument("--displacement", dest="displacement_positions", metavar="POSITIONS", type=float, default=1000.0,
                           help="displacement d: how far the lens travels (positions, default %(default)s)")
    parabolic.add_argument("--segments", dest="n_segments", metavar="N_S", type=int, default=20,
                           help="number of constant-velocity segments N_s (default %(default)s)")
    parabolic.add_argument("--axis", choices=("x", "y"), default="x",
                           help="lens axis the parabola moves along: x = along image rows (horizontal motion "
                                "invariance), y = along columns (default %(default)s)")
    parabolic.add_argument("--direction", type=int, choices=(1, -1), default=1,
                           help="+1: the lens moves towards increasing positions, -1: the mirror-image path "
                                "(default %(default)s)")
    parabolic.add_argument("--centre", dest="centre_positions", metavar="X,Y", type=_parse_pair, default=(2048.0, 2048.0),
                           help="X,Y centre of the path (positions, default 2048,2048)")
    _common(parabolic)

    invariant = designer_parsers.add_parser(
        "invariant", help="plan the parabola that covers a range of object speeds",
        description="Choose the displacement d and segment count N_s of the motion-invariant parabola so that "
                    "objects up to the given speed (either direction) share one PSF at this exposure: for each N_s "
                    "the smallest d whose v_max (eq. 3, tick-snapped) exceeds the speed by --margin, inside the "
                    "safe window and the actuator's limits; the one with the shortest blur N is chosen. Prints N, "
                    "v_max, the MTF floor and the noise gain deblurring needs, and the predicted repeatability; "
                    "refuses, saying what would work, when no program covers the speed.")
    invariant.add_argument("--velocity-range-m-per-s", dest="velocity_range_m_per_s", metavar="V|LOW,HIGH",
                           required=True, type=_parse_speed_range,
                           help="fastest object speed to cover (m/s at --subject-distance-m), or LOW,HIGH: the "
                                "range is symmetric, so the larger magnitude counts")
    invariant.add_argument("--margin", type=float, default=planner_defaults()[0],
                           help="required excess of v_max over that speed (fraction, default %(default)s)")
    invariant.add_argument("--segments", dest="segment_candidates", metavar="N,N,...", type=_parse_counts,
                           default=planner_defaults()[1],
                           help="segment counts N_s to try (default 8,12,...,32)")
    invariant.add_argument("--axis", choices=("x", "y"), default="x", help="motion axis (default %(default)s)")
    _common(invariant)

    orthogonal = designer_parsers.add_parser(
        "orthogonal", help="Cho et al.'s orthogonal parabolic pair: two exposures, x then y",
        description="Two programs for two exposures of the same scene (Cho et al. 2010): a parabola along x, then one "
                    "along y, each lasting half of --exposure-s, each sweeping sqrt(2) S so that the pair covers "
                    "objects moving up to S in every direction. Prints both programs' figures and the pair's 2D "
                    "invariance range; --save PREFIX writes PREFIX_x.json and PREFIX_y.json, one `lensmotion shoot` "
                    "each.")
    speed = orthogonal.add_mutually_exclusive_group(required=True)
    speed.add_argument("--speed-px-per-s", dest="speed_px_per_s", metavar="S", type=float,
                       help="object image speed to cover in every direction (px/s)")
    speed.add_argument("--speed-m-per-s", dest="speed_m_per_s", metavar="V", type=float,
                       help="object speed to cover in every direction (m/s at --subject-distance-m)")
    orthogonal.add_argument("--segments", dest="n_segments", metavar="N_S", type=int, default=20,
                            help="constant-velocity segments of each parabola (default %(default)s)")
    orthogonal.add_argument("--centre", dest="centre_positions", metavar="X,Y", type=_parse_pair,
                            default=(2048.0, 2048.0), help="X,Y centre of each path (positions, default 2048,2048)")
    orthogonal.add_argument("--exposure-s", type=float, default=0.3,
                            help="total exposure T of the pair (s, default %(default)s): each frame lasts T/2")
    orthogonal.add_argument("--settle-s", type=float, default=designers.DEFAULT_SETTLE_S,
                            help="pre-roll hold at each program's start point (s, default %(default)s)")
    for option in ("--json", "--commands"):
        orthogonal.add_argument(option, **_OPTION_SPECS[option])
    orthogonal.add_argument("--plot", metavar="FILE.png",
                            help="draw each program's path, PSFs and MTFs to FILE_x.png and FILE_y.png")
    orthogonal.add_argument("--save", metavar="PREFIX",
                            help="write the program files PREFIX_x.json (first exposure) and PREFIX_y.json")
    add_optics_arguments(orthogonal)
    add_limit_arguments(orthogonal)

    linear = designer_parsers.add_parser(
        "linear", help="constant velocity from START to END",
        description="The lens moves at constant velocity from --start to --end during the exposure (a linear "
                    "motion blur, or tracking a subject that moves at that speed).")
    linear.add_argument("--start", dest="start_positions", metavar="X,Y", type=_parse_pair, required=True,
                        help="X,Y start position (positions)")
    linear.add_argument("--end", dest="end_positions", metavar="X,Y", type=_parse_pair, required=True,
                        help="X,Y end position (positions)")
    _common(linear)

    hold = designer_parsers.add_parser(
        "hold", help="stationary lens (reference capture)",
        description="The lens holds still at --position: the reference image of a calibration pair.")
    hold.add_argument("--position", metavar="X,Y", type=_parse_pair, default=(2048.0, 2048.0),
                      help="X,Y position (positions, default 2048,2048)")
    _common(hold)

    for name, help_text in (("cross", "cross-screen '+' burst"), ("star", "star burst of k arms")):
        burst = designer_parsers.add_parser(
            name, help=help_text,
            description=f"Custom blur: the lens holds still for most of the exposure and, for --fraction of it, draws "
                        f"{'a +' if name == 'cross' else 'a star of --arms arms'} of --arm-length positions, which "
                        "turns every highlight into a cross-screen-filter star (paper, section 6).")
        burst.add_argument("--arm-length", dest="arm_length_positions", metavar="POSITIONS", type=float, default=250.0,
                           help="arm length (positions, default %(default)s)")
        burst.add_argument("--fraction", type=float, default=0.1, help="share of the exposure moving (default %(default)s)")
        burst.add_argument("--centre", dest="centre_positions", metavar="X,Y", type=_parse_pair, default=(2048.0, 2048.0),
                           help="X,Y centre (positions)")
        if name == "star":
            burst.add_argument("--arms", dest="n_arms", metavar="K", type=int, default=6, help="number of arms (default %(default)s)")
            burst.add_argument("--angle-deg", type=float, default=0.0, help="direction of the first arm (degrees)")
        _common(burst)

    circle = designer_parsers.add_parser(
        "circle", help="constant-speed circle (ring PSF)",
        description="The lens runs once around a circle of --radius positions at constant speed, drawing a ring "
                    "PSF.")
    circle.add_argument("--radius", dest="radius_positions", metavar="POSITIONS", type=float, default=100.0,
                        help="radius (positions, default %(default)s)")
    circle.add_argument("--vertices", dest="n_vertices", metavar="N", type=int, default=64,
                        help="polygon vertices per turn (default %(default)s)")
    circle.add_argument("--centre", dest="centre_positions", metavar="X,Y", type=_parse_pair, default=(2048.0, 2048.0),
                        help="X,Y centre (positions)")
    _common(circle)

    kernel = designer_parsers.add_parser(
        "kernel", help="custom blur: a path whose dwell time draws a kernel image",
        description="Custom blur from any kernel: a built-in --shape or your own --image (brighter means more "
                    "time); the lens visits its pixels so that the time spent near each is proportional to its "
                    "brightness.")
    source = kernel.add_mutually_exclusive_group(required=True)
    source.add_argument("--image", help="grayscale kernel image (PNG/TIFF; brighter = more dwell time)")
    source.add_argument("--shape", choices=designers.SHAPE_KERNELS, help="a built-in shape")
    kernel.add_argument("--size-px", type=float, default=12.0, help="radius of a built-in shape (px, default %(default)s)")
    kernel.add_argument("--points", dest="n_points", metavar="N", type=int, help="waypoints (default one per 3 ticks of the exposure)")
    kernel.add_argument("--centre", dest="centre_positions", metavar="X,Y", type=_parse_pair, default=(2048.0, 2048.0),
                        help="X,Y centre (positions)")
    kernel.add_argument("--seed", type=argtypes.seed, default=0, help="seed of the sampling jitter")
    _common(kernel)

    poly = designer_parsers.add_parser(
        "polyline", help="arbitrary points reached at given times",
        description="Any path: the lens moves in straight lines between the points of --points, reaching each at "
                    "its time.")
    poly.add_argument("--points", required=True,
                      help="JSON file: a list of [t_s, x, y] rows (t from the exposure start, x/y in positions), "
                           "or a CSV file with columns t_s,x,y")
    poly.add_argument("--settle-s", type=float, default=designers.DEFAULT_SETTLE_S,
                      help="pre-roll hold at the first point (s, default %(default)s)")
    for option in ("--json", "--plot", "--save", "--commands"):
        poly.add_argument(option, **_OPTION_SPECS[option])
    add_optics_arguments(poly)
    add_limit_arguments(poly)

    parser.set_defaults(handler=run)


def _read_points(path):
    """Rows ``[t_s, x, y]`` from a JSON list or a CSV file with a header ``t_s,x,y``."""
    import csv
    from pathlib import Path

    path = Path(path)
    input_file(path, "points file")
    text = path.read_text(encoding="utf-8")
    if path.suffix.lower() == ".json":
        try:
            rows = json.loads(text)
        except json.JSONDecodeError as error:
            raise ValueError(f"{path}: not valid JSON ({error})") from None
    else:
        reader = csv.DictReader(text.splitlines())
        if reader.fieldnames is None or not {"t_s", "x", "y"} <= set(reader.fieldnames):
            raise ValueError(f"{path}: a CSV points file needs the columns t_s, x and y")
        rows = [[record["t_s"], record["x"], record["y"]] for record in reader]
    try:
        array = np.array(rows, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{path}: points must be numbers in rows of [t_s, x, y]") from None
    if array.ndim != 2 or array.shape[1] != 3:
        raise ValueError(f"{path}: points must be rows of [t_s, x, y], got shape {array.shape}")
    return array


def plan_from_args(args):
    """The :class:`~lensmotion.planner.InvariantPlan` that ``design invariant``'s arguments ask for."""
    from lensmotion.planner import plan_invariant

    return plan_invariant(args.velocity_range_m_per_s, args.exposure_s, optics=optics_from_args(args),
                          margin=args.margin, segment_candidates=args.segment_candidates,
                          limits=limits_from_args(args), axis=args.axis, settle_s=args.settle_s)


def build_program(args):
    """Build the program that the parsed ``design`` arguments describe (checked against their actuator limits)."""
    limits = limits_from_args(args)
    if args.designer == "invariant":
        return plan_from_args(args).program
    if args.designer == "parabolic":
        return designers.parabolic(args.exposure_s, args.displacement_positions, args.n_segments, axis=args.axis,
                                   direction=args.direction, centre_positions=args.centre_positions,
                                   settle_s=args.settle_s, limits=limits)
    if args.designer == "linear":
        return designers.linear(args.exposure_s, args.start_positions, args.end_positions, settle_s=args.settle_s,
                                limits=limits)
    if args.designer == "hold":
        return designers.hold(args.exposure_s, args.position, settle_s=args.settle_s)
    if args.designer == "cross":
        return designers.cross(args.exposure_s, args.arm_length_positions, fraction=args.fraction,
                               centre_positions=args.centre_positions, settle_s=args.settle_s, limits=limits)
    if args.designer == "star":
        return designers.star(args.exposure_s, args.arm_length_positions, args.n_arms, fraction=args.fraction,
                              angle_deg=args.angle_deg, centre_positions=args.centre_positions, settle_s=args.settle_s,
                              limits=limits)
    if args.designer == "circle":
        return designers.circle(args.exposure_s, args.radius_positions, n_vertices=args.n_vertices,
                                centre_positions=args.centre_positions,
                                settle_s=args.settle_s, limits=limits)
    if args.designer == "kernel":
        if args.image is not None:
            from lensmotion.cli.inputs import read_input_image

            kernel, _ = read_input_image(args.image, "kernel", "design", sidecar="optional")
        else:
            kernel = designers.shape_kernel(args.shape, args.size_px)
        return designers.from_kernel(kernel, args.exposure_s, optics=optics_from_args(args), n_points=args.n_points,
                                     centre_positions=args.centre_positions, settle_s=args.settle_s, rng=args.seed,
                                     limits=limits)
    points = _read_points(args.points)
    return designers.polyline(points[:, 1:], points[:, 0], settle_s=args.settle_s, limits=limits)


def format_summary(summary, program):
    """Human-readable table of a :class:`~lensmotion.invariance.DesignSummary`."""
    optics = summary.optics
    rows = [
        ("designer", summary.designer),
        ("exposure T", f"{summary.exposure_s * 1e3:.0f} ms (starts {program.exposure_start_s * 1e3:.0f} ms after the first command, when the controller triggers the camera)"),
        ("segments", f"{len(program.segments)} (incl. pre-roll hold)"),
        ("v_max (lens)", f"{summary.v_max_positions_per_s:.1f} positions/s = "
                         f"{units.positions_to_microns(summary.v_max_positions_per_s) / 1e3:.2f} mm/s"),
    ]
    if summary.v_max_eq3_positions_per_s is not None:
        rows.append(("v_max, paper eq. 3", f"{summary.v_max_eq3_positions_per_s:.1f} positions/s = 4d/T (1 - 1/N_s)"))
    rows += [
        ("v_max (image)", f"{summary.v_max_px_per_s:.1f} px/s"),
        ("v_max (object)", f"{summary.v_max_m_per_s:.3f} m/s at f = {optics['focal_length_mm']:g} mm, "
                           f"Z = {optics['subject_distance_m']:g} m"),
        ("PSF length N", f"{summary.psf_length_px:.1f} px (g = {optics['px_per_position']:g} px/position)"),
    ]
    if summary.invariant_velocity_range_px_per_s is None:
        region = summary.invariant_region
        rows.append(("invariance region",
                     f"every direction up to {region['inscribed_speed_px_per_s']:.1f} px/s = "
                     f"{region['inscribed_speed_m_per_s']:.3f} m/s (the convex hull of the path's "
                     f"{len(region['vertices_px_per_s'])} image velocities; a 2D PSF)"))
    else:
        low, high = summary.invariant_velocity_range_px_per_s
        low_m, high_m = summary.invariant_velocity_range_m_per_s
        rows.append(("invariance range",
                     f"[{low:.1f}, {high:.1f}] px/s along {summary.axis} = [{low_m:.3f}, {high_m:.3f}] m/s"))
    return format_rows(rows)


def format_plan(plan):
    """Human-readable table of an :class:`~lensmotion.planner.InvariantPlan`: the choice, then every N_s tried."""
    chosen = plan.chosen
    rows = [("covers", f"objects up to {plan.velocity_m_per_s:g} m/s either way = {plan.velocity_px_per_s:.0f} px/s "
                       f"in the image, at T = {plan.exposure_s * 1e3:g} ms"),
            ("chosen", f"d = {chosen.displacement_positions:g} positions, N_s = {chosen.n_segments}"),
            ("blur N", f"{chosen.n_px:.1f} px"),
            ("v_max", f"{chosen.v_max_px_per_s:.0f} px/s = {plan.v_max_m_per_s:.3g} m/s (the fastest object is "
                      f"{plan.speed_fraction:.2f} of it; margin asked {plan.margin:.0%})"),
            ("MTF floor", f"{chosen.mtf_floor:.3g} over {plan_band()} cycles/px"),
            ("noise gain", f"{chosen.noise_gain:.3g} (rms 1/MTF over the same band: what deblurring amplifies)"),
            ("repeatability", f"{chosen.repeatability_positions:.3g} positions rms run to run (PSD readings, "
                              "closed form)")]
    lines = [format_rows(rows), "", "N_s   d      N (px)  v_max (px/s)  MTF floor  noise gain  note"]
    for candidate in plan.candidates:
        if candidate.problem is not None:
            lines.append(f"{candidate.n_segments:<5} -      -       -             -          -           "
                         f"{candidate.problem}")
            continue
        mark = "chosen" if candidate is chosen else ""
        lines.append(f"{candidate.n_segments:<5} {candidate.displacement_positions:<6g} {candidate.n_px:<7.1f} "
                     f"{candidate.v_max_px_per_s:<13.0f} {candidate.mtf_floor:<10.3g} {candidate.noise_gain:<11.3g} "
                     f"{mark}")
    return "\n".join(lines)


def plan_band():
    """The planner's MTF band as ``LOW-HIGH`` text."""
    from lensmotion.planner import MTF_BAND_CYCLES_PER_PX

    return f"{MTF_BAND_CYCLES_PER_PX[0]:g}-{MTF_BAND_CYCLES_PER_PX[1]:g}"


def _pair_paths(text, suffix):
    """``PREFIX_x`` and ``PREFIX_y`` with ``suffix`` (a trailing ``suffix`` on PREFIX is dropped first)."""
    path = Path(text)
    stem = path.with_suffix("") if path.suffix.lower() == suffix else path
    return tuple(stem.with_name(f"{stem.name}_{axis}{suffix}") for axis in ("x", "y"))


def format_pair(summaries, programs, invariance, speed_px_per_s):
    """Human-readable tables of the orthogonal pair: each frame's figures, then the pair's 2D range."""
    optics = summaries[0].optics
    lines = []
    for label, summary, program in zip(("x frame (first exposure)", "y frame (second exposure)"), summaries,
                                       programs):
        lines += [label, format_summary(summary, program), ""]
    sweep = programs[0].design["pair"]["sweep_speed_px_per_s"]
    rows = [("pair exposure", f"{sum(p.exposure_s for p in programs) * 1e3:.0f} ms in two halves of "
                              f"{programs[0].exposure_s * 1e3:.0f} ms (the second starts after the first ends)"),
            ("asked", f"every direction up to S = {speed_px_per_s:.1f} px/s = "
                      f"{units.Optics(**optics).px_per_s_to_object_velocity(speed_px_per_s):.3f} m/s; each sweep "
                      f"reaches sqrt(2) S = {sweep:.1f} px/s"),
            ("pair invariance range", f"every direction up to {invariance.speed_px_per_s:.1f} px/s = "
                                      f"{invariance.speed_m_per_s:.3f} m/s at f = {optics['focal_length_mm']:g} mm, "
                                      f"Z = {optics['subject_distance_m']:g} m (worst direction "
                                      f"{invariance.worst_velocity_direction_deg:g} deg; one frame alone: "
                                      f"{max(invariance.single_frame_speeds_px_per_s):.1f} px/s)")]
    lines.append(format_rows(rows))
    return "\n".join(lines)


def _run_orthogonal(args):
    """Handle ``lensmotion design orthogonal``: two programs, their figures and the pair's range."""
    from lensmotion.multiframe import joint_invariant_speed

    optics = optics_from_args(args)
    plots = _pair_paths(args.plot, Path(args.plot).suffix.lower() or ".png") if args.plot else ()
    if plots:
        from lensmotion.plots import check_figure_path

        for path in plots:
            check_figure_path(path)
    if args.speed_m_per_s is not None:
        speed_px_per_s = abs(float(optics.object_velocity_to_px_per_s(args.speed_m_per_s)))
    else:
        speed_px_per_s = args.speed_px_per_s
    programs = designers.orthogonal_pair(args.exposure_s, speed_px_per_s, args.n_segments, optics=optics,
                                         centre_positions=args.centre_positions, settle_s=args.settle_s,
                                         limits=limits_from_args(args))
    summaries = [summarize_program(program, optics=optics) for program in programs]
    invariance = joint_invariant_speed(list(programs), optics=optics)
    saved = _pair_paths(args.save, ".json") if args.save else ()
    for path, program in zip(saved, programs):
        program.save(path)
    if plots:
        from lensmotion.plots import design_figure, save_figure

        for path, program in zip(plots, programs):
            save_figure(design_figure(program, optics=optics), path)
    if args.json:
        data = {"designer": "orthogonal", "exposure_s": sum(program.exposure_s for program in programs),
                "speed_px_per_s": speed_px_per_s,
                "speed_m_per_s": float(optics.px_per_s_to_object_velocity(speed_px_per_s)),
                "sweep_speed_px_per_s": programs[0].design["pair"]["sweep_speed_px_per_s"],
                "frames": [summary.to_dict() for summary in summaries],
                "pair_invariance": invariance.to_dict(), "saved": [str(path) for path in saved]}
        if args.commands:
            data["commands"] = [[str(message) for message in program.to_messages()] for program in programs]
        print(json.dumps(data))
        return 0
    print(format_pair(summaries, programs, invariance, speed_px_per_s))
    if args.commands:
        for axis, program in zip("xy", programs):
            print(f"\nfirmware commands, {axis} frame:")
            print(program.format_commands())
    if saved:
        print(f"\nprograms written to {saved[0]} and {saved[1]}")
    if plots:
        print(f"plots written to {plots[0]} and {plots[1]}")
    return 0


def run(args):
    """Handle ``lensmotion design``."""
    if args.designer == "orthogonal":
        return _run_orthogonal(args)
    if args.plot:
        from lensmotion.plots import check_figure_path

        check_figure_path(args.plot)
    optics = optics_from_args(args)
    plan = plan_from_args(args) if args.designer == "invariant" else None
    program = plan.program if plan is not None else build_program(args)
    summary = summarize_program(program, optics=optics)
    scaled = program.design.get("scaled_to_limits")
    if scaled:
        import sys

        print(f"lensmotion design: note: {scaled['note']}", file=sys.stderr)
    if args.save:
        program.save(args.save)
    if args.plot:
        from lensmotion.plots import design_figure, save_figure

        save_figure(design_figure(program, optics=optics), args.plot)
    if args.json:
        data = summary.to_dict()
        data["scaled_to_limits"] = scaled
        if plan is not None:
            data["plan"] = {key: value for key, value in plan.to_dict().items() if key != "program"}
        if args.commands:
            data["commands"] = [str(message) for message in program.to_messages()]
        print(json.dumps(data))
        return 0
    if plan is not None:
        print(format_plan(plan))
        print()
    print(format_summary(summary, program))
    if args.commands:
        print("\nfirmware commands:")
        print(program.format_commands())
    if args.save:
        print(f"\nprogram written to {args.save}")
    if args.plot:
        print(f"plot written to {args.plot}")
    return 0
