"""Eq. 3: the lens's peak velocity v_max = 4d/T (1 - 1/N_s), the invariant velocity range, and doubling T vs N_s."""

from __future__ import annotations

import numpy as np

from lensmotion import designers
from lensmotion.invariance import invariant_velocity_range_px_per_s
from lensmotion.reproduce.base import ExperimentResult, Table
from lensmotion.reproduce.common import derived_seed, lens_path, z_row_basis

TITLE = "Eq. 3: v_max against exposure time and segment count; the invariant range of object velocities"

#: The designs the paper states, (d, N_s, T).
_PAPER_DESIGNS = ((250, 14, 0.3), (1000, 20, 0.3), (1000, 20, 0.4), (1000, 20, 0.5), (2500, 16, 0.3))


def _doubling_ratio(n_max):
    """Largest v_max(2T, N_s') / v_max(T, N_s) over 2 <= N_s, N_s' <= n_max (closed form of eq. 3)."""
    factors = 1.0 - 1.0 / np.arange(2, n_max + 1, dtype=float)
    return float(factors.max() / (2.0 * factors.min()))


def reached_speeds(path, program):
    """How fast a lens path moved along the program's axis in the fastest segments of a parabola.

    Eq. 3's v_max is the speed of the first and last of the N_s segments. The path's mean speed over each of them
    (net displacement over the segment's duration) is what the lens reached there, lag and ringing included.

    Parameters
    ----------
    path : lensmotion.capture.LensPath
        The lens path over the exposure (times from the exposure start, positions).
    program : MotionProgram
        The parabolic program that made it (``design['axis']`` and the exposure's segments).

    Returns
    -------
    dict
        ``first_segment_positions_per_s``, ``last_segment_positions_per_s``, ``end_segments_positions_per_s``
        (the faster of the two) and ``peak_1ms_positions_per_s`` (the largest mean speed over any 1 ms).
    """
    along = 0 if program.design.get("axis", "x") == "x" else 1
    times_s, positions = path.times_s, path.positions[:, along]
    exposure_s = program.exposure_s
    segment_s = exposure_s / program.design["n_segments"]

    def mean_speed(start_s, stop_s):
        return abs(float(np.interp(stop_s, times_s, positions) - np.interp(start_s, times_s, positions))) / (
            stop_s - start_s)

    first, last = mean_speed(0.0, segment_s), mean_speed(exposure_s - segment_s, exposure_s)
    starts_s = np.arange(0.0, exposure_s - 1e-3 + 1e-12, 1e-3)
    peak = max(mean_speed(start_s, start_s + 1e-3) for start_s in starts_s)
    return {"first_segment_positions_per_s": first, "last_segment_positions_per_s": last,
            "end_segments_positions_per_s": max(first, last), "peak_1ms_positions_per_s": peak}


def _figure(context, result, exposures_s, head_px_per_s):
    from matplotlib.figure import Figure

    optics = context.optics
    figure = Figure(figsize=(11, 4.2), layout="constrained")
    left, right = figure.subplots(1, 2)
    for n_segments in (2, 4, 8, 14, 20, 32):
        v_px = np.abs(optics.positions_to_px(designers.eq3_v_max_positions_per_s(exposures_s, 1000, n_segments)))
        left.plot(exposures_s * 1e3, v_px, label=f"N_s={n_segments}")
    left.plot(exposures_s * 1e3, np.abs(optics.positions_to_px(4 * 1000 / exposures_s)), "k--", label="N_s -> inf")
    left.axhline(head_px_per_s, color="tab:red", lw=1, ls=":",
                 label=f"0.3 m/s subject ({head_px_per_s:.0f} px/s)")
    for exposure_s in (0.3, 0.4, 0.5):
        left.axvline(exposure_s * 1e3, color="0.8", lw=0.8)
    left.set_xlabel("exposure T (ms)")
    left.set_ylabel("v_max of the image (px/s), d = 1000")
    secondary = left.secondary_yaxis("right", functions=(lambda v: optics.px_per_s_to_object_velocity(v),
                                                         lambda v: optics.object_velocity_to_px_per_s(v)))
    secondary.set_ylabel(f"subject speed at {optics.subject_distance_m:g} m, f={optics.focal_length_mm:g} mm (m/s)")
    left.set_ylim(0, 6000)
    left.legend(fontsize=7)
    left.set_title("eq. 3: v_max falls as 1/T")
    n = np.arange(2, 65)
    right.plot(n, 1 - 1 / n, "o-", ms=3)
    right.axhspan(0.5, 1.0, color="tab:green", alpha=0.1, label="[1/2, 1)")
    right.set_xlabel("segments N_s")
    right.set_ylabel("1 - 1/N_s")
    right.set_title("the N_s factor cannot double")
    right.legend()
    result.figures.append(context.save_figure(
        figure, "eq3_vmax.png",
        "Left: image-plane v_max (eq. 3) against exposure time for d = 1000 and several N_s; the dotted line is "
        "the 0.3 m/s subject of Fig. 7 with the report's optics. Right: the factor (1 - 1/N_s) stays in [1/2, 1)."))


def run(context):
    """Check eq. 3 against the designed programs and derive the invariant ranges; see the module docstring."""
    result = ExperimentResult("eq3", TITLE)
    optics = context.optics
    rows, reached_rows = [], []
    for d, n_segments, exposure_s in _PAPER_DESIGNS:
        program = designers.parabolic(exposure_s, d, n_segments)
        eq3 = float(designers.eq3_v_max_positions_per_s(exposure_s, d, n_segments))
        exact = program.max_segment_speed_positions_per_s()
        low, high = invariant_velocity_range_px_per_s(program, optics=optics)
        rows.append((d, n_segments, exposure_s * 1e3, eq3, exact, abs(float(optics.positions_to_px(eq3))),
                     float(optics.px_per_s_to_object_velocity(high))))
        result.compare_relative(f"v_max of the designed program, d={d}, N_s={n_segments}, T={exposure_s * 1e3:g} ms "
                                "(positions/s; paper: eq. 3)", eq3, exact, 0.02, basis="by_construction",
                                why="the parabolic designer implements eq. 3; this checks the tick snapping only")
        reached = reached_speeds(lens_path(program, "hil", derived_seed(context, experiment="eq3", d=d,
                                                                        n_segments=n_segments,
                                                                        exposure_s=exposure_s)),
                                 program)
        reached_rows.append((d, n_segments, exposure_s * 1e3, eq3, reached["end_segments_positions_per_s"],
                             reached["first_segment_positions_per_s"], reached["last_segment_positions_per_s"],
                             reached["peak_1ms_positions_per_s"]))
        result.compare_relative(f"v_max the simulated lens reached, d={d}, N_s={n_segments}, T={exposure_s * 1e3:g} "
                                "ms: mean speed over the faster end segment, firmware in the loop (positions/s; "
                                "paper: eq. 3)", eq3, reached["end_segments_positions_per_s"], 0.05,
                                basis="prediction",
                                why="the PID gains, coil and lens mass were not set from eq. 3; the lens lags and "
                                    "rings, so the reached speed could fall short")
    result.tables.append(Table("Designs of the paper: eq. 3 and the tick-snapped program",
                               ("d", "N_s", "T (ms)", "eq. 3 v_max (pos/s)", "program v_max (pos/s)",
                                "image v_max (px/s)", "subject v_max (m/s)"), tuple(rows)))
    result.tables.append(Table("Speed the simulated lens reached (firmware in the loop, true path)",
                               ("d", "N_s", "T (ms)", "eq. 3 v_max (pos/s)", "faster end segment (pos/s)",
                                "first segment (pos/s)", "last segment (pos/s)", "peak over 1 ms (pos/s)"),
                               tuple(reached_rows)))

    ratio = _doubling_ratio(1000)
    result.compare("doubling T compensated by any N_s? max over 2 <= N_s, N_s' <= 1000 of v_max(2T, N_s') / v_max(T, N_s)",
                   "cannot: (1 - 1/N_s) is in [1/2, 1)", ratio, "< 1 (sup is 1, never reached)", ratio < 1.0,
                   basis="by_construction", why="a property of eq. 3's closed form, evaluated on it")

    exposures_s = np.linspace(0.05, 1.0, 96)
    decreasing = all(np.all(np.diff(designers.eq3_v_max_positions_per_s(exposures_s, 1000, n)) < 0)
                     for n in (2, 8, 20, 64))
    result.compare("v_max decreases as T increases (N_s = 2, 8, 20, 64)", "decreases", "decreases" if decreasing
                   else "does not decrease", "strictly monotone", decreasing, basis="by_construction",
                   why="eq. 3 is 4d/T (1 - 1/N_s), evaluated on its own closed form")

    head_px_per_s = float(optics.object_velocity_to_px_per_s(0.3))
    window_rows = []
    for exposure_s, paper_inside in ((0.3, True), (0.4, True), (0.5, False)):
        program = designers.parabolic(exposure_s, 1000, 20)
        low, high = invariant_velocity_range_px_per_s(program, optics=optics)
        inside = low <= head_px_per_s <= high
        window_rows.append((exposure_s * 1e3, low, high, float(optics.px_per_s_to_object_velocity(high)), inside))
        result.compare(f"0.3 m/s subject ({head_px_per_s:.0f} px/s) inside the invariant range at "
                       f"T={exposure_s * 1e3:g} ms, d=1000, N_s=20", paper_inside, inside, "same yes/no",
                       inside == paper_inside, **z_row_basis(context))
    result.tables.append(Table("Invariant range of image velocities (d = 1000, N_s = 20)",
                               ("T (ms)", "low (px/s)", "high (px/s)", "high (m/s)", "0.3 m/s inside"),
                               tuple(window_rows)))
    result.summary += [
        "Eq. 3 gives the lens's peak velocity, at the first and last segment of the N_s-segment parabola. The "
        "designed programs snap segment boundaries to whole 1 ms ticks, so their exact peak speed differs from "
        "eq. 3 by up to a few tenths of a percent; that row checks the designer, not the physics.",
        "The speed the lens reached is measured on the true path of the firmware-in-the-loop simulation: the mean "
        "speed over the first and over the last segment (net displacement over the segment's duration), the "
        "faster of the two compared with eq. 3. The first segment starts from rest, so the lens's lag costs it a "
        "few percent; the peak over any 1 ms is higher than eq. 3, because the position loop overshoots and rings "
        "after each velocity step.",
        f"Optics (`units.Optics`): g = {optics.px_per_position} px/position, f = {optics.focal_length_mm:g} mm, "
        f"Z = {optics.subject_distance_m:g} m, so 0.3 m/s is {head_px_per_s:.0f} px/s on the sensor. The paper "
        "states neither f nor Z; these defaults put the subject between v_max at 500 ms and at 400 ms (theory "
        "reference 3.9 item 3), which is where the paper's outcome (invariant at 300 and 400 ms, not at 500 ms) "
        "follows from eq. 3.",
        "Doubling T halves v_max; the factor (1 - 1/N_s) would have to double to compensate, but it lies in "
        "[1/2, 1), so the best ratio over all segment counts tends to 1 without reaching it.",
    ]
    result.settings = {"optics": optics.to_dict(), "designs": [list(d) for d in _PAPER_DESIGNS]}
    _figure(context, result, exposures_s, head_px_per_s)
    return result
