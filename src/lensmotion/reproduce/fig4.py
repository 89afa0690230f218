"""Fig. 4: trajectories of a horizontally moving LED through vertical lens motion (linear, and parabolic N_s = 8).

The LED crosses the frame at constant image velocity v_x, so each image column is one instant of the exposure
and the LED's row centroid in that column traces the lens's vertical image shift over time. The captures use
the SIMULATED true lens path (firmware in the loop), so the controller's transients appear as wobbles; the
same scene through the ideal commanded path is the reference trajectory. Ringing is quantified as the
peak-to-peak trajectory residual (simulated minus ideal) in the 20 ms after each segment start, against the
centroid noise measured from two sensor-noise realisations of the same capture.
"""

from __future__ import annotations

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
_WINDOW_S = 0.02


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


def _trace(context, name, program, scene, optics):
    """Captures through the HIL path (two noise draws) and the ideal path; trajectories and residuals."""
    hil_path = lens_path(program, "hil", derived_seed(context, experiment="fig4", motion=name, what="lens"))
    ideal_path = lens_path(program, "ideal", None)
    first = capture(scene, hil_path, optics=optics, rng=derived_seed(context, experiment="fig4", motion=name, n=1),
                    workers=1)
    second = capture(scene, hil_path, optics=optics, rng=derived_seed(context, experiment="fig4", motion=name, n=2),
                     workers=1)
    ideal = capture(scene, ideal_path, optics=optics, noise=False, workers=1)
    start_col = scene.metadata["start_rc"][1]
    times_s = np.arange(2.0, _EXPOSURE_S * 1e3 - 2.0) * 1e-3
    columns = np.round(start_col + _LED_VELOCITY_PX_PER_S * times_s).astype(int)
    trajectory = {key: _centroid_trajectory(dn_to_radiance(result), columns)
                  for key, result in (("hil", first), ("hil2", second), ("ideal", ideal))}
    residual = trajectory["hil"] - trajectory["ideal"]
    noise = float(np.nanstd(trajectory["hil"] - trajectory["hil2"]) / np.sqrt(2.0))
    boundaries_s = program.waypoint_times_s - program.exposure_start_s
    boundaries_s = boundaries_s[(boundaries_s >= 0) & (boundaries_s < _EXPOSURE_S - _WINDOW_S)]
    amplitudes = []
    for boundary_s in boundaries_s:
        inside = (times_s >= boundary_s) & (times_s < boundary_s + _WINDOW_S) & np.isfinite(residual)
        if np.count_nonzero(inside) >= 3:
            amplitudes.append(float(np.ptp(residual[inside])))
    path_error_px = optics.positions_to_px(hil_path.positions[:, 1] - ideal_path.positions[:, 1])
    return {"image": dn_to_radiance(first), "times_s": times_s, "trajectory": trajectory, "residual": residual,
            "noise_px": noise, "amplitudes_px": np.array(amplitudes), "boundaries_s": boundaries_s,
            "path_times_s": hil_path.times_s, "path_error_px": path_error_px,
            "hil": hil_path.info.get("hil", {})}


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
        axes.axhspan(-3 * trace["noise_px"], 3 * trace["noise_px"], color="0.85", label="3x centroid noise")
        axes.set_xlabel("time in exposure (ms) = LED column / v_x")
        axes.set_ylabel("residual (px)")
        axes.legend(fontsize=7)
    result.figures.append(context.save_figure(
        figure, "fig4_led_trajectories.png",
        "Fig. 4 reproduced: a horizontally moving LED (1000 px/s) through vertical lens motion, left linear, right "
        "parabolic with N_s = 8, T = 300 ms, both from the firmware-in-the-loop lens path. Middle: LED row against "
        "time; bottom: residual against the ideal path, segment starts dotted, grey band 3x the centroid noise."))


def run(context):
    """Render both LED captures from HIL paths and quantify the ringing at segment starts."""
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
    table_rows = []
    for name, trace in traces.items():
        amplitudes = trace["amplitudes_px"]
        median = float(np.median(amplitudes)) if amplitudes.size else float("nan")
        table_rows.append((name, len(amplitudes), median, float(amplitudes.max()) if amplitudes.size else float("nan"),
                           trace["noise_px"], float(np.max(np.abs(trace["path_error_px"]))),
                           trace["hil"]["tracking_error_by_axis_positions"]["rms"]["y"]))
        if name == "parabolic":
            result.compare("ringing at segment starts, N_s = 8: median peak-to-peak trajectory residual in the 20 ms "
                           "after each segment start (px)", "wobbles visible at every segment start", median,
                           f"> 3x centroid noise ({3 * trace['noise_px']:.3g} px)", median > 3 * trace["noise_px"])
            visible = int(np.count_nonzero(amplitudes > 3 * trace["noise_px"]))
            result.compare("segment starts with ringing above 3x noise (of those inside the exposure)",
                           "each segment start", f"{visible} of {len(amplitudes)}", "at least 3/4 of them",
                           visible >= 0.75 * len(amplitudes))
        else:
            first = float(amplitudes[0]) if amplitudes.size else float("nan")
            result.compare("ringing near the start of linear motion: peak-to-peak residual in the first 20 ms (px)",
                           "ringing visible near the start", first, f"> 3x centroid noise ({3 * trace['noise_px']:.3g} px)",
                           first > 3 * trace["noise_px"])
    result.tables.append(Table("Trajectory residuals (simulated minus ideal lens path)",
                               ("motion", "windows", "median p-p (px)", "max p-p (px)", "centroid noise (px)",
                                "max |path error| (px)", "HIL rms tracking error y (positions)"), tuple(table_rows)))
    result.summary += [
        f"An LED moves horizontally at {_LED_VELOCITY_PX_PER_S:g} px/s while the lens moves vertically over "
        f"T = {_EXPOSURE_S * 1e3:g} ms: (a) at constant velocity over {_DISPLACEMENT:g} positions, (b) along the "
        f"parabola with d = {_DISPLACEMENT:g}, N_s = {_N_SEGMENTS} (the paper gives N_s and T but not d). The captures "
        "are rendered from the true lens path of the firmware-in-the-loop simulation (`hil.simulate_program`), so "
        "the PID loop's transients after each velocity change show up in the trajectory, as in the paper's insets.",
        "Each image column is one instant (column / v_x), so the LED's row centroid per column is the lens's image "
        "shift over time. The residual against the same scene through the ideal path isolates the lens's tracking "
        "error; its peak-to-peak value in the 20 ms after each segment start is compared with the centroid noise "
        "(from two independent sensor-noise draws of the same capture).",
    ]
    result.settings = {"exposure_s": _EXPOSURE_S, "n_segments": _N_SEGMENTS, "displacement_positions": _DISPLACEMENT,
                       "led_velocity_px_per_s": _LED_VELOCITY_PX_PER_S, "shape": [rows, cols], "path": "hil"}
    _figure(context, result, traces)
    return result
