"""Fig. 4: trajectories of a horizontally moving LED through vertical lens motion (linear, and parabolic N_s = 8).

The LED crosses the frame at constant image velocity v_x, so each image column is one instant of the exposure
and the LED's row centroid in that column traces the lens's vertical image shift over time. The captures use
the SIMULATED true lens path (firmware in the loop), so the controller's transients appear as wobbles; the
same scene through the ideal commanded path is the reference trajectory.

Ringing is quantified as the peak-to-peak trajectory residual (simulated minus ideal) in a window right after
each segment start, and set against two references measured the same way:

- **Noise.** The same peak-to-peak of the centroid noise alone (from two sensor-noise realisations of the same
  capture) in equally long windows; twice its median is the detection threshold (a threshold from the noise's
  own window statistics, not from its per-sample spread, which a window of a dozen samples easily exceeds).
- **Mid-segment windows.** Equally long windows tiling the middle third of each segment, away from its start.
  The window is a third of a parabolic segment rounded down to whole ms (12 ms for N_s = 8, T = 300 ms), about
  the longest for which a start window and a mid-segment window do not overlap. Ringing *at segment starts*
  means the start windows are larger than the mid-segment ones, which a steady wobble or noise alone would not
  give; it is tested segment by segment with a one-sided sign test.
"""

from __future__ import annotations

import math

import numpy as np

from lensmotion import designers, units
from lensmotion.capture import capture
from lensmotion.reproduce.base import ExperimentResult, Table
from lensmotion.reproduce.common import derived_seed, dn_to_radiance, lens_path, show_image
from lensmotion.scenes import led_scene

TITLE = "Fig. 4: LED point trajectories through simulated lens motion (ringing at segment starts)"

_EXPOSURE_S = 0.3
_N_SEGMENTS = 8
_DISPLACEMENT = 500.0
_LED_VELOCITY_PX_PER_S = 1000.0
#: Window of the peak-to-peak measures: a third of a parabolic segment (37 or 38 ms, the waypoints lying on whole
#: ms), rounded down to whole ms, so that a start window and a mid-segment window never overlap.
_WINDOW_S = 0.012
#: Detection threshold, in units of the median peak-to-peak of the centroid noise alone in equal windows.
_DETECTION_FACTOR = 2.0
#: Significance of the one-sided sign test "start window larger than the segment's mid-segment window".
_SIGN_TEST_ALPHA = 0.05


def segment_windows(boundaries_s, end_s, window_s):
    """The start window and the mid-segment windows of each segment of a motion.

    Segment i runs from ``boundaries_s[i]`` to the next boundary (the last one to ``end_s``). Its start window
    is ``[start, start + window_s)``; its mid-segment windows are ``k = max(1, floor(L / (3 window_s)))``
    windows of the same length, back to back and centred in the segment, so they lie in its middle third.

    Parameters
    ----------
    boundaries_s : array_like
        Segment start times (s), increasing.
    end_s : float
        End of the last segment (s).
    window_s : float
        Window length (s), > 0 and at most a third of the shortest segment.

    Returns
    -------
    list of tuple
        One ``(start_window, mid_windows)`` per segment: ``start_window`` a ``(t0_s, t1_s)`` pair,
        ``mid_windows`` an ndarray of shape (k, 2) of ``(t0_s, t1_s)`` rows.
    """
    boundaries_s = np.asarray(boundaries_s, dtype=float)
    ends_s = np.append(boundaries_s[1:], float(end_s))
    lengths_s = ends_s - boundaries_s
    if not window_s > 0:
        raise ValueError(f"window_s must be > 0, got {window_s}")
    if boundaries_s.size == 0 or np.any(lengths_s <= 0):
        raise ValueError("boundaries_s must be increasing and end before end_s")
    if np.any(window_s > lengths_s / 3.0 * (1.0 + 1e-9)):
        raise ValueError(f"window_s = {window_s} s is longer than a third of the shortest segment "
                         f"({lengths_s.min():.4g} s): start and mid-segment windows would overlap")
    windows = []
    for start_s, length_s in zip(boundaries_s, lengths_s):
        count = max(1, int(math.floor(length_s / (3.0 * window_s) * (1.0 + 1e-9))))
        first_s = start_s + 0.5 * (length_s - count * window_s)
        lower_s = first_s + window_s * np.arange(count)
        windows.append(((float(start_s), float(start_s + window_s)), np.column_stack([lower_s, lower_s + window_s])))
    return windows


def peak_to_peak_px(times_s, values_px, window_s, min_samples=3):
    """Peak-to-peak of the finite ``values_px`` with ``t0 <= times_s < t1``.

    Parameters
    ----------
    times_s, values_px : ndarray, shape (n,)
        Sample times (s) and values (px; NaN where missing).
    window_s : tuple of float
        ``(t0_s, t1_s)``.
    min_samples : int, optional
        Fewest finite samples for a value (default 3).

    Returns
    -------
    float
        The peak-to-peak (px), NaN with fewer than ``min_samples`` samples.
    """
    inside = (times_s >= window_s[0]) & (times_s < window_s[1]) & np.isfinite(values_px)
    return float(np.ptp(values_px[inside])) if np.count_nonzero(inside) >= min_samples else float("nan")


def sign_test_count(n, alpha=_SIGN_TEST_ALPHA):
    """The fewest successes k out of n with P(X >= k) < alpha for X ~ Binomial(n, 1/2) (n + 1 when none).

    Parameters
    ----------
    n : int
        Number of paired comparisons.
    alpha : float, optional
        One-sided significance (default 0.05).
    """
    n = int(n)
    for k in range(n + 1):
        tail = sum(math.comb(n, j) for j in range(k, n + 1)) / 2.0**n
        if tail < alpha:
            return k
    return n + 1


def ringing_measures(times_s, residual_px, noise_px, boundaries_s, end_s, window_s=_WINDOW_S):
    """Peak-to-peak residual after each segment start and in its mid-segment windows, against the noise's own.

    Parameters
    ----------
    times_s : ndarray, shape (n,)
        Sample times in the exposure (s).
    residual_px : ndarray, shape (n,)
        Trajectory residual, simulated minus ideal path (px; NaN where missing).
    noise_px : ndarray, shape (n,)
        One realisation of the centroid noise alone at the same samples (px), e.g. the difference of two
        noise draws of the same capture over sqrt(2).
    boundaries_s : array_like
        Segment start times (s).
    end_s : float
        End of the last segment (s).
    window_s : float, optional
        Window length (s), see :func:`segment_windows`.

    Returns
    -------
    dict
        ``start_px`` and ``mid_px`` (per segment with both values: the start window's peak-to-peak and the median
        over the segment's mid-segment windows), ``mid_windows_px`` (every mid-segment window), ``starts_s``,
        ``noise_pp_px`` (median peak-to-peak of ``noise_px`` over all windows), ``threshold_px``
        (``_DETECTION_FACTOR`` times it), ``start_over_mid`` (median start / median mid-segment peak-to-peak),
        ``starts_above_mid`` (segments whose start window exceeds their mid-segment value) and
        ``sign_test_count`` (the count the sign test needs).
    """
    starts, mids, mid_windows, noise, starts_s = [], [], [], [], []
    for start_window, windows in segment_windows(boundaries_s, end_s, window_s):
        start = peak_to_peak_px(times_s, residual_px, start_window)
        per_window = [peak_to_peak_px(times_s, residual_px, window) for window in windows]
        per_window = [value for value in per_window if np.isfinite(value)]
        noise += [peak_to_peak_px(times_s, noise_px, window) for window in (start_window, *windows)]
        if np.isfinite(start) and per_window:
            starts.append(start)
            mids.append(float(np.median(per_window)))
            mid_windows += per_window
            starts_s.append(start_window[0])
    starts, mids = np.array(starts), np.array(mids)
    noise = np.array(noise)
    noise_pp = float(np.median(noise[np.isfinite(noise)])) if np.any(np.isfinite(noise)) else float("nan")
    ratio = float(np.median(starts) / np.median(mids)) if starts.size and np.median(mids) > 0 else float("nan")
    return {"start_px": starts, "mid_px": mids, "mid_windows_px": np.array(mid_windows), "starts_s": np.array(starts_s),
            "noise_pp_px": noise_pp, "threshold_px": _DETECTION_FACTOR * noise_pp, "start_over_mid": ratio,
            "starts_above_mid": int(np.count_nonzero(starts > mids)), "sign_test_count": sign_test_count(starts.size)}


def _centroid_trajectory(image, columns):
    """Row centroid of the LED trace in each column (NaN where the column holds too little light)."""
    rows = np.arange(image.shape[0], dtype=float)[:, None]
    block = image[:, columns]
    block = np.maximum(block - np.median(image), 0.0)
    weight = block.sum(axis=0)
    centroid = np.full(len(columns), np.nan)
    keep = weight > 0.2 * np.median(weight[weight > 0]) if np.any(weight > 0) else np.zeros(len(columns), bool)
    centroid[keep] = (rows * block[:, keep]).sum(axis=0) / weight[keep]
    return centroid


def _trace(context, name, program, scene, optics, source="hil"):
    """Captures through the ``source`` path (two noise draws) and the ideal path; trajectories and ringing."""
    true_path = lens_path(program, source, derived_seed(context, experiment="fig4", motion=name, what="lens"))
    ideal_path = lens_path(program, "ideal", None)
    first = capture(scene, true_path, optics=optics, rng=derived_seed(context, experiment="fig4", motion=name, n=1),
                    workers=1)
    second = capture(scene, true_path, optics=optics, rng=derived_seed(context, experiment="fig4", motion=name, n=2),
                     workers=1)
    ideal = capture(scene, ideal_path, optics=optics, noise=False, workers=1)
    start_col = scene.metadata["start_rc"][1]
    times_s = np.arange(2.0, _EXPOSURE_S * 1e3 - 2.0) * 1e-3
    columns = np.round(start_col + _LED_VELOCITY_PX_PER_S * times_s).astype(int)
    trajectory = {key: _centroid_trajectory(dn_to_radiance(result), columns)
                  for key, result in (("hil", first), ("hil2", second), ("ideal", ideal))}
    residual = trajectory["hil"] - trajectory["ideal"]
    noise_series = (trajectory["hil"] - trajectory["hil2"]) / np.sqrt(2.0)
    noise = float(np.nanstd(noise_series))
    boundaries_s = program.waypoint_times_s - program.exposure_start_s
    boundaries_s = boundaries_s[(boundaries_s >= 0) & (boundaries_s < _EXPOSURE_S - 1e-9)]
    ringing = ringing_measures(times_s, residual, noise_series, boundaries_s, _EXPOSURE_S)
    path_error_px = optics.positions_to_px(true_path.positions[:, 1] - ideal_path.positions[:, 1])
    path_ringing = ringing_measures(true_path.times_s, path_error_px, np.zeros_like(path_error_px), boundaries_s,
                                    _EXPOSURE_S)
    return {"image": dn_to_radiance(first), "times_s": times_s, "trajectory": trajectory, "residual": residual,
            "noise_px": noise, "ringing": ringing, "path_ringing": path_ringing, "boundaries_s": boundaries_s,
            "path_times_s": true_path.times_s, "path_error_px": path_error_px,
            "hil": true_path.info.get("hil", {})}


def _figure(context, result, traces):
    from matplotlib.figure import Figure

    figure = Figure(figsize=(12, 7.5), layout="constrained")
    grid = figure.subplots(3, 2)
    for column, (name, trace) in enumerate(traces.items()):
        show_image(grid[0, column], trace["image"], f"{name}: capture (simulated lens path)")
        axes = grid[1, column]
        axes.plot(trace["times_s"] * 1e3, trace["trajectory"]["ideal"], "k--", lw=1, label="ideal path")
        axes.plot(trace["times_s"] * 1e3, trace["trajectory"]["hil"], color="tab:blue", lw=1, label="simulated path")
        axes.invert_yaxis()
        axes.set_ylabel("LED row (px)")
        axes.legend(fontsize=7)
        axes = grid[2, column]
        axes.plot(trace["times_s"] * 1e3, trace["residual"], color="tab:red", lw=1, label="image trajectory residual")
        axes.plot(trace["path_times_s"] * 1e3, trace["path_error_px"], color="0.5", lw=0.7,
                  label="true - ideal lens path (px)")
        for boundary_s in trace["boundaries_s"]:
            axes.axvline(boundary_s * 1e3, color="tab:green", lw=0.7, ls=":")
        for start_window, windows in segment_windows(trace["boundaries_s"], _EXPOSURE_S, _WINDOW_S):
            axes.axvspan(start_window[0] * 1e3, start_window[1] * 1e3, color="tab:green", alpha=0.12, lw=0)
            for lower_s, upper_s in windows:
                axes.axvspan(lower_s * 1e3, upper_s * 1e3, color="tab:purple", alpha=0.08, lw=0)
        axes.axhspan(-3 * trace["noise_px"], 3 * trace["noise_px"], color="0.85", label="3x centroid noise")
        axes.set_xlabel("time in exposure (ms) = LED column / v_x")
        axes.set_ylabel("residual (px)")
        axes.legend(fontsize=7)
    result.figures.append(context.save_figure(
        figure, "fig4_led_trajectories.png",
        "Fig. 4 reproduced: a horizontally moving LED (1000 px/s) through vertical lens motion, left linear, right "
        "parabolic with N_s = 8, T = 300 ms, both from the firmware-in-the-loop lens path. Middle: LED row against "
        "time; bottom: residual against the ideal path, segment starts dotted, start windows shaded green and "
        "mid-segment windows purple, grey band 3x the centroid noise."))


def run(context):
    """Render both LED captures from HIL paths and quantify the ringing at segment starts against mid-segment."""
    result = ExperimentResult("fig4", TITLE)
    optics = context.optics
    rows = 2 * int(abs(optics.positions_to_px(_DISPLACEMENT)) / 2) + 72
    cols = int(_LED_VELOCITY_PX_PER_S * _EXPOSURE_S) + 120
    scene = led_scene((rows, cols), velocity_px_per_s=(_LED_VELOCITY_PX_PER_S, 0.0), start_rc=(rows / 2.0, 60.0),
                      level=300.0)
    centre = float(units.CENTRE_POSITION)
    programs = {
        "linear": designers.linear(_EXPOSURE_S, (centre, centre - _DISPLACEMENT / 2), (centre, centre + _DISPLACEMENT / 2)),
        "parabolic": designers.parabolic(_EXPOSURE_S, _DISPLACEMENT, _N_SEGMENTS, axis="y"),
    }
    traces = {name: _trace(context, name, program, scene, optics) for name, program in programs.items()}
    window_ms = _WINDOW_S * 1e3
    why_prediction = ("the lens model and the firmware's PID gains were not set from Fig. 4; the threshold comes "
                      "from two noise draws of the same capture")
    table_rows = []
    for name, trace in traces.items():
        ringing = trace["ringing"]
        starts, mids, threshold = ringing["start_px"], ringing["mid_windows_px"], ringing["threshold_px"]
        median = float(np.median(starts)) if starts.size else float("nan")
        table_rows.append((name, len(starts), median, float(starts.max()) if starts.size else float("nan"),
                           f"{int(np.count_nonzero(starts > threshold))} of {len(starts)}",
                           len(mids), float(np.median(mids)) if mids.size else float("nan"),
                           f"{int(np.count_nonzero(mids > threshold))} of {len(mids)}", ringing["start_over_mid"],
                           trace["path_ringing"]["start_over_mid"], ringing["noise_pp_px"], threshold,
                           float(np.max(np.abs(trace["path_error_px"]))),
                           trace["hil"]["tracking_error_by_axis_positions"]["rms"]["y"]))
        detection = (f"> {_DETECTION_FACTOR:g}x the p-p of centroid noise alone in {window_ms:g}-ms windows "
                     f"({threshold:.3g} px); detection only, not specific to starts")
        if name == "parabolic":
            result.compare(f"ringing at segment starts, N_s = 8: median peak-to-peak trajectory residual in the "
                           f"{window_ms:g} ms after each segment start (px)", "wobbles visible at every segment start",
                           median, detection, median > threshold, basis="prediction", why=why_prediction)
            visible = int(np.count_nonzero(starts > threshold))
            result.compare("segment starts with a peak-to-peak residual above the detection threshold (of those "
                           "inside the exposure)", "each segment start", f"{visible} of {len(starts)}",
                           "at least 3/4 of them (detection only, not specific to starts)",
                           visible >= 0.75 * len(starts), basis="prediction", why=why_prediction)
            above, needed = ringing["starts_above_mid"], ringing["sign_test_count"]
            result.compare(f"ringing specific to segment starts, N_s = 8: segments whose start window's peak-to-peak "
                           f"residual exceeds their mid-segment window's ({window_ms:g} ms each)",
                           "the ringing at the beginning of each segment produces the wobbles",
                           f"{above} of {len(starts)}",
                           f"at least {needed} of {len(starts)} (one-sided sign test, p < {_SIGN_TEST_ALPHA:g} if "
                           "starts were no different from mid-segment)", above >= needed, basis="prediction",
                           why="nothing in the lens model or the firmware was set from the ringing; the mid-segment "
                               "windows come from the same trace")
        else:
            first = float(starts[0]) if starts.size else float("nan")
            result.compare(f"ringing near the start of linear motion: peak-to-peak residual in the first "
                           f"{window_ms:g} ms (px)", "ringing visible near the start", first, detection,
                           first > threshold, basis="prediction", why=why_prediction)
    result.tables.append(Table("Trajectory residuals (simulated minus ideal lens path), start and mid-segment windows",
                               ("motion", "segment starts", "start median p-p (px)", "start max p-p (px)",
                                "starts above threshold", "mid-segment windows", "mid-segment median p-p (px)",
                                "mid-segment above threshold", "start / mid-segment (medians)",
                                "start / mid-segment, true lens path (no image)",
                                "noise-only median p-p (px)", "detection threshold (px)", "max |path error| (px)",
                                "HIL rms tracking error y (positions)"), tuple(table_rows)))
    parabolic = traces["parabolic"]["ringing"]
    result.tables.append(Table(f"Parabolic N_s = {_N_SEGMENTS}: peak-to-peak residual per segment",
                               ("segment start (ms)", f"first {window_ms:g} ms (px)", "middle third (px)",
                                "start / middle"),
                               tuple((start_s * 1e3, start, mid, start / mid if mid > 0 else float("nan"))
                                     for start_s, start, mid in zip(parabolic["starts_s"], parabolic["start_px"],
                                                                    parabolic["mid_px"]))))
    linear = traces["linear"]["ringing"]
    specific = parabolic["starts_above_mid"] >= parabolic["sign_test_count"]
    mid_above = int(np.count_nonzero(parabolic["mid_windows_px"] > parabolic["threshold_px"]))
    result.summary += [
        f"An LED moves horizontally at {_LED_VELOCITY_PX_PER_S:g} px/s while the lens moves vertically over "
        f"T = {_EXPOSURE_S * 1e3:g} ms: (a) at constant velocity over {_DISPLACEMENT:g} positions, (b) along the "
        f"parabola with d = {_DISPLACEMENT:g}, N_s = {_N_SEGMENTS} (the paper gives N_s and T but not d). The captures "
        "are rendered from the true lens path of the firmware-in-the-loop simulation (`hil.simulate_program`), so "
        "the PID loop's transients after each velocity change show up in the trajectory, as in the paper's insets.",
        "Each image column is one instant (column / v_x), so the LED's row centroid per column is the lens's image "
        "shift over time. The residual against the same scene through the ideal path isolates the lens's tracking "
        f"error. Its peak-to-peak value is taken in {window_ms:g}-ms windows (a third of a parabolic segment) right "
        "after each segment start and, as the reference, in equally long windows tiling the middle third of each "
        "segment, where a start's ringing has died away. The detection threshold is "
        f"{_DETECTION_FACTOR:g}x the median peak-to-peak that the centroid noise alone (two sensor-noise draws of "
        f"the same capture) gives in such windows: {parabolic['threshold_px']:.3g} px for the parabola.",
        f"Outcome: the start windows of the parabola span {np.median(parabolic['start_px']):.3g} px (median), its "
        f"mid-segment windows {np.median(parabolic['mid_windows_px']):.3g} px, a ratio of "
        f"{parabolic['start_over_mid']:.2f}; {parabolic['starts_above_mid']} of {parabolic['start_px'].size} starts "
        "exceed their own segment's middle "
        + ("(significant by a sign test): the simulated ringing is concentrated at segment starts, as in the paper. "
           if specific else
           f"(fewer than the {parabolic['sign_test_count']} a sign test needs): in this model the ringing is not "
           "concentrated at segment starts. ")
        + (f"But the simulated lens never settles fully: the mid-segment windows carry a steady wobble (visible in "
           "the true - ideal lens path of the figure) that passes the detection threshold "
           f"in {mid_above} of {parabolic['mid_windows_px'].size} windows, so the detection rows alone do not single "
           "out segment starts. " if mid_above else
           "No mid-segment window passes the detection threshold. ")
        + f"The starts are about {parabolic['start_over_mid']:.1f}x the background"
        + (", not an order of magnitude above it. " if parabolic["start_over_mid"] < 10 else ". ")
        + "For the linear "
        f"motion the one start window spans {linear['start_px'][0]:.3g} px against a mid-segment median of "
        f"{np.median(linear['mid_windows_px']):.3g} px (ratio {linear['start_over_mid']:.2f}); one window is too "
        "few for a test, so that row checks detection only.",
    ]
    result.settings = {"exposure_s": _EXPOSURE_S, "n_segments": _N_SEGMENTS, "displacement_positions": _DISPLACEMENT,
                       "led_velocity_px_per_s": _LED_VELOCITY_PX_PER_S, "window_s": _WINDOW_S,
                       "detection_factor": _DETECTION_FACTOR, "sign_test_alpha": _SIGN_TEST_ALPHA,
                       "shape": [rows, cols], "path": "hil"}
    _figure(context, result, traces)
    return result
