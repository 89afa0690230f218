"""Table 1: motion repeatability against d and N_s, with the firmware in the loop, as a seeded task sweep.

Each task simulates one capture: the parabola (T = 300 ms) runs on the compiled firmware against the lens model
with its own seed (friction draw, sensor noise, sample jitter), and a tall bright bar (the Fig. 6 feature, 256
rows of 40 px) is captured through the true path with CCD noise, and once more without noise. The scan line is
the mean over the bar's interior rows, which suppresses the sensor noise as a real scan-line profile does; the
stationary reference is averaged the same way. For each (d, N_s) cell the best-fit 1/sqrt PSF over the cell's
captures is found jointly (``calibrate.fit_sqrt_psf`` on the cell's scan lines stacked as rows, against the
reference scan line), and the image-domain RMSE is that of each capture's scan line against its synthetic blur
over the bar +- its blur (DN, 12-bit), the paper's metric. The same figure from the noise-free captures isolates
the part due to the lens motion. The frame is cropped to what the fit and the feature need: the bar, the PSF
search range to its left and the blur to its right.

Additional, not in the paper: the same RMSE with the pixel-integrated model (``fit_sqrt_psf(...,
kind='pixel_integrated')``, the parabola's exact per-pixel dwell), which takes out eq. 2's vertex misfit and leaves
the segmented design, the lens motion and noise; the commanded path's own misfit is reported per d and per N_s. It
is reported in its own, labelled tables, columns and comparison rows; the paper's figure stays the compared one.

The position-domain proxy (theory reference 3.8) is the RMS deviation of each run's PSD readings (the firmware's
12-bit telemetry ``measured`` during the exposure) from the cell's mean reading, in positions; the true path's
figure is reported beside it.
"""

from __future__ import annotations

import math

import numpy as np

from lensmotion import designers, hil, units
from lensmotion.calibrate import fit_sqrt_psf
from lensmotion.lens_model import LensParams
from lensmotion.capture import capture, lens_path_from_hil, lens_path_from_program
from lensmotion.reproduce.base import ExperimentResult, Table
from lensmotion.reproduce.common import derived_seed, synthetic_blur
from lensmotion.scenes import Scene

TITLE = "Table 1: motion repeatability against d and N_s (simulated captures, firmware in the loop)"

_EXPOSURE_S = 0.3
#: PSF models fitted per cell: the paper's sampled eq. 2 (the compared metric) and the pixel-integrated dwell.
_KINDS = ("sampled", "pixel_integrated")
_PAPER_D = {500: 0.8943, 1000: 0.9451, 1500: 1.1160, 2000: 1.1414, 2500: 1.2553}
_PAPER_NS = {12: 1.2021, 16: 1.0922, 20: 1.1245, 24: 1.0801, 28: 1.1106, 32: 1.1648}
_TEXT_NS = (13, 17, 21, 25, 29, 33)
#: N_s of the d column and d of the N_s column: not stated in the paper (theory reference section 0 infers d ~ 2000).
_D_COLUMN_NS = 16
_NS_COLUMN_D = 2000
#: The bar feature: width and height (px), radiance of bar and background (relative to full scale).
_BAR_WIDTH_PX = 40
_BAR_HEIGHT_PX = 256
_BAR_LEVEL = 0.8
_BACKGROUND_LEVEL = 0.05
#: Rows above and below the bar, and rows at the bar's top and bottom edges left out of the scan-line mean.
_ROW_MARGIN_PX = 8
_EDGE_ROWS_PX = 3
#: Columns kept beyond the bar's blur, either side of the feature.
_FEATURE_MARGIN_PX = 20


def _search(displacement_positions, px_per_position):
    """The fit's search: ``(n_min, n_max)`` over [0.5, 1.5] x g d and the largest shift, g d / 2 + 40 px."""
    n_px = abs(px_per_position) * displacement_positions
    return (max(4, int(0.5 * n_px)), int(1.5 * n_px) + 8), int(0.5 * n_px) + 40


def _scene(displacement_positions, px_per_position):
    """The bar scene for one d: the bar with the fit's search range on its left and its blur on its right.

    The fit compares columns ``[max_shift + n_max - 1, cols - max_shift)``; the parabola spreads the bar over
    +- g d / 2 around its reference place, so the bar sits ``max_shift + n_max + g d / 2 + margin`` from the left
    edge and ``max_shift + g d / 2 + margin`` from the right one.
    """
    (_, n_max), max_shift = _search(displacement_positions, px_per_position)
    half_blur = int(math.ceil(0.5 * abs(px_per_position) * displacement_positions))
    left = max_shift + n_max + half_blur + _FEATURE_MARGIN_PX
    right = max_shift + half_blur + _FEATURE_MARGIN_PX
    rows, cols = _BAR_HEIGHT_PX + 2 * _ROW_MARGIN_PX, left + _BAR_WIDTH_PX + right
    background = np.full((rows, cols), _BACKGROUND_LEVEL)
    top = _ROW_MARGIN_PX
    background[top:top + _BAR_HEIGHT_PX, left:left + _BAR_WIDTH_PX] = _BAR_LEVEL
    meta = {"builtin": "bar", "bar_width_px": _BAR_WIDTH_PX, "bar_rows": [top, top + _BAR_HEIGHT_PX],
            "bar_cols": [left, left + _BAR_WIDTH_PX], "bar_level": _BAR_LEVEL,
            "background_level": _BACKGROUND_LEVEL}
    return Scene(background, (), "bar", meta)


def _scan_line(dn, scene):
    """Mean over the bar's interior rows (its top and bottom edge rows left out) of a DN image, float64."""
    top, bottom = scene.metadata["bar_rows"]
    return np.asarray(dn, dtype=np.float64)[top + _EDGE_ROWS_PX:bottom - _EDGE_ROWS_PX].mean(axis=0)


def _exposure_positions(result):
    """The PSD readings (firmware telemetry ``measured``, x axis) during the exposure, float64 counts."""
    ticks, start = result.telemetry_ticks, result.exposure_trigger_tick
    inside = (ticks >= start) & (ticks < start + result.exposure_ticks)
    return result.telemetry.measured[inside, 0].astype(np.float64)


def capture_task(params, seed_sequence):
    """One simulated capture of the bar through a HIL parabola: its scan lines and the motion-axis paths.

    Parameters
    ----------
    params : dict
        ``displacement_positions``, ``n_segments``, ``repeat``, ``optics`` (dict of ``units.Optics``).
    seed_sequence : numpy.random.SeedSequence

    Returns
    -------
    dict
        ``scan_line`` (cols,) float64 DN of the noisy capture, ``scan_line_noise_free`` (cols,) the same without
        sensor noise, ``measured_positions`` (k,) PSD readings during the exposure (positions), ``path_positions`` (m,)
        true x path (positions), ``tracking_rms`` (positions).
    """
    lens_seed, noise_seed = (int(s.generate_state(1)[0]) for s in seed_sequence.spawn(2))
    optics = units.Optics(**params["optics"])
    displacement = float(params["displacement_positions"])
    program = designers.parabolic(_EXPOSURE_S, displacement, int(params["n_segments"]))
    result = hil.simulate_program(program, rng=lens_seed)
    path = lens_path_from_hil(result, program)
    scene = _scene(displacement, optics.px_per_position)
    noisy = capture(scene, path, optics=optics, rng=noise_seed, workers=1)
    clean = capture(scene, path, optics=optics, noise=False, workers=1)
    return {"scan_line": _scan_line(noisy.dn, scene), "scan_line_noise_free": _scan_line(clean.dn, scene),
            "measured_positions": _exposure_positions(result), "path_positions": path.positions[:, 0].copy(),
            "tracking_rms": result.rms_tracking_error_positions["x"]}


def _rms_about_mean(series):
    """Plain RMS of each series minus the mean series (truncated to the shortest), no small-sample correction."""
    length = min(len(item) for item in series)
    stack = np.stack([np.asarray(item[:length], dtype=np.float64) for item in series])
    return float(np.sqrt(np.mean((stack - stack.mean(axis=0)) ** 2)))


def _image_figures(references, lines, clean, scene, n_range, max_shift, kind):
    """Image-domain figures (DN) of one cell's scan lines against the best-fit model of one ``kind``.

    ``lines`` and ``clean`` are the noisy and noise-free scan lines, shape (runs, cols). The noise-free RMSE
    splits exactly into the mean profile's misfit and the run-to-run part (same columns):
    ``noise_free^2 = mean_profile^2 + run_to_run^2``.
    """
    calibration = fit_sqrt_psf(np.repeat(references["noisy"][None, :], len(lines), axis=0), lines,
                               n_range=n_range, max_shift_px=max_shift, kind=kind)
    feature = _feature(calibration, scene, lines.shape[1])
    model = synthetic_blur(references["noisy"][None, :], calibration)[0, feature]
    model_clean = synthetic_blur(references["noise_free"][None, :], calibration)[0, feature]
    errors = np.mean((lines[:, feature] - model) ** 2, axis=1)
    clean = clean[:, feature]
    clean_errors = np.mean((clean - model_clean) ** 2, axis=1)
    rmse = float(np.sqrt(np.mean(errors)))
    return {"n_px": int(calibration.n_px), "image_rmse_dn": rmse,
            "relative_image_rmse": rmse / float(np.ptp(model)),
            "noise_free_rmse_dn": float(np.sqrt(np.mean(clean_errors))),
            "mean_profile_rmse_dn": float(np.sqrt(np.mean((clean.mean(axis=0) - model_clean) ** 2))),
            "run_to_run_dn": _rms_about_mean(list(clean))}


def _cell(references, runs, scene, displacement_positions, px_per_position):
    """Joint best-fit PSFs over the runs, image RMSEs (DN) and position RMSEs (positions) of one cell.

    ``references`` holds the noisy and the noise-free reference scan lines. The image figures of the paper's
    sampled model are the top-level keys; those of the pixel-integrated model (additional, not in the paper)
    are under ``'pixel_integrated'``. The feature is the bar +- the support of the fitted PSF (and its shift)
    + a margin.
    """
    n_range, max_shift = _search(displacement_positions, px_per_position)
    lines = np.stack([run["scan_line"] for run in runs])
    clean = np.stack([run["scan_line_noise_free"] for run in runs])
    figures = _image_figures(references, lines, clean, scene, n_range, max_shift, "sampled")
    figures["pixel_integrated"] = _image_figures(references, lines, clean, scene, n_range, max_shift,
                                                 "pixel_integrated")
    figures.update({"position_rmse_positions": _rms_about_mean([run["measured_positions"] for run in runs]),
                    "true_path_rmse_positions": _rms_about_mean([run["path_positions"] for run in runs]),
                    "tracking_rms_positions": float(np.mean([run["tracking_rms"] for run in runs]))})
    return figures


def _references(context, displacement_positions):
    """Stationary-lens scan lines of one d's bar scene: two noisy captures and a noise-free one."""
    optics = context.optics
    scene = _scene(displacement_positions, optics.px_per_position)
    hold = designers.hold(_EXPOSURE_S)
    result = hil.simulate_program(hold, rng=derived_seed(context, experiment="table1", what="hold"))
    path = lens_path_from_hil(result, hold)
    lines = [_scan_line(capture(scene, path, optics=optics, workers=2,
                                rng=derived_seed(context, experiment="table1", what="ref",
                                                 d=float(displacement_positions), copy=copy)).dn, scene)
             for copy in range(2)]
    clean = _scan_line(capture(scene, path, optics=optics, noise=False, workers=2).dn, scene)
    return scene, {"noisy": lines[0], "second": lines[1], "noise_free": clean,
                   "commanded": _commanded_line(scene, displacement_positions, _D_COLUMN_NS, optics)}


def _commanded_line(scene, displacement_positions, n_segments, optics):
    """Noise-free scan line (DN) of the bar through the commanded (ideal) parabola of ``n_segments`` segments."""
    ideal = lens_path_from_program(designers.parabolic(_EXPOSURE_S, float(displacement_positions), int(n_segments)))
    return _scan_line(capture(scene, ideal, optics=optics, noise=False, workers=2).dn, scene)


def _commanded_misfit(references, scene, displacement_positions, px_per_position, kind="sampled", commanded=None):
    """RMSE (DN) of the noise-free scan line through the commanded parabola against its own best-fit model.

    ``commanded`` is that scan line (default ``references['commanded']``, the d column's N_s).
    """
    n_range, max_shift = _search(displacement_positions, px_per_position)
    line = (references["commanded"] if commanded is None else commanded)[None, :]
    calibration = fit_sqrt_psf(references["noise_free"][None, :], line, n_range=n_range, max_shift_px=max_shift,
                               kind=kind)
    model = synthetic_blur(references["noise_free"][None, :], calibration)[0]
    feature = _feature(calibration, scene, line.shape[1])
    return float(np.sqrt(np.mean((line[0, feature] - model[feature]) ** 2)))


def _feature(calibration, scene, cols):
    """Columns of the bar +- the support of the fitted PSF (and its shift) + a margin."""
    psf = calibration.to_psf()
    origin_col = int(round(psf.origin_rc[1]))
    bar_cols = scene.metadata["bar_cols"]
    return slice(max(0, bar_cols[0] - origin_col - _FEATURE_MARGIN_PX),
                 min(cols, bar_cols[1] + psf.kernel.shape[1] - 1 - origin_col + _FEATURE_MARGIN_PX))


def _line_noise(references, scene):
    """Residual noise of a scan line (DN): std of the difference of two references / sqrt 2, bar and background."""
    difference = (references["noisy"] - references["second"]) / math.sqrt(2.0)
    left, right = scene.metadata["bar_cols"]
    return float(np.std(difference[left + 3:right - 3])), float(np.std(difference[:left - 3]))


def _direction(values):
    """'grows' when every step is positive, 'falls' when every step is negative, else 'is not monotonic'."""
    steps = np.diff(np.asarray(values, dtype=float))
    return "grows" if np.all(steps > 0) else "falls" if np.all(steps < 0) else "is not monotonic"


def _slope(x, y):
    return float(np.polyfit(np.asarray(x, float), np.asarray(y, float), 1)[0])


def _span(values):
    """'a-b' (3 significant digits) of the smallest and largest of ``values``."""
    return f"{min(values):.3g}-{max(values):.3g}"


def _relative_change(x, y):
    """|least-squares slope| times the x range, over the mean of y: the trend's change across the range."""
    values = np.asarray(y, dtype=float)
    return abs(_slope(x, values)) * (max(x) - min(x)) / float(values.mean())


def run(context):
    """Run the repeatability sweep (local workers or Dask) and compare trends and the position-domain proxy with Table 1."""
    result = ExperimentResult("table1", TITLE)
    if context.quick:
        d_values, even_ns, odd_ns, repeats = (500, 1500, 2500), (12, 20, 28), (13, 21), 3
        cells = {(d, _D_COLUMN_NS) for d in d_values} | {(_NS_COLUMN_D, n) for n in even_ns + odd_ns}
    else:
        d_values, even_ns, odd_ns, repeats = tuple(_PAPER_D), tuple(_PAPER_NS), _TEXT_NS, 10
        cells = {(d, n) for d in d_values for n in even_ns + odd_ns} | {(d, _D_COLUMN_NS) for d in d_values}
    cells = sorted(cells)
    tasks = [{"displacement_positions": float(d), "n_segments": int(n), "repeat": r, "optics": context.optics.to_dict()}
             for d, n in cells for r in range(repeats)]
    outputs = context.map(capture_task, tasks, description="table1 captures")
    g = context.optics.px_per_position
    references = {d: _references(context, d) for d in sorted({cell[0] for cell in cells})}
    by_cell = {}
    for task, output in zip(tasks, outputs):
        by_cell.setdefault((int(task["displacement_positions"]), task["n_segments"]), []).append(output)
    figures = {cell: _cell(references[cell[0]][1], runs, references[cell[0]][0], cell[0], g)
               for cell, runs in by_cell.items()}

    column = [figures[(d, _D_COLUMN_NS)] for d in d_values]
    commanded = {kind: [_commanded_misfit(references[d][1], references[d][0], d, g, kind) for d in d_values]
                 for kind in _KINDS}
    d_rows, exact_rows = ([(d, _PAPER_D.get(d), f["image_rmse_dn"], f["noise_free_rmse_dn"], f["mean_profile_rmse_dn"],
                            f["run_to_run_dn"], misfit, f["n_px"]) for d, f, misfit in zip(d_values, figures_d,
                                                                                           commanded[kind])]
                          for kind, figures_d in (("sampled", column),
                                                  ("pixel_integrated", [f["pixel_integrated"] for f in column])))
    position_rows = [(d, _PAPER_D.get(d), f["position_rmse_positions"], f["true_path_rmse_positions"],
                      f["tracking_rms_positions"]) for d, f in zip(d_values, column)]
    image_slope = _slope(d_values, [f["image_rmse_dn"] for f in column])
    position_slope = _slope(d_values, [f["position_rmse_positions"] for f in column])
    paper_slope = _slope(list(_PAPER_D), list(_PAPER_D.values()))
    result.compare(f"slope of image-domain RMSE with d (N_s = {_D_COLUMN_NS}; DN per position)",
                   f"positive ({paper_slope:.3g} per position, paper units)", image_slope, "> 0", image_slope > 0,
                   basis="prediction", why="no parameter was set from the image-domain figures")
    relative_slope = _slope(d_values, [f["relative_image_rmse"] for f in column])
    result.compare(f"slope of image-domain RMSE / blurred bar contrast with d (N_s = {_D_COLUMN_NS}; per position)",
                   "positive", relative_slope, "> 0", relative_slope > 0, basis="prediction",
                   why="no parameter was set from the image-domain figures")
    result.compare(f"slope of position-domain RMSE (PSD positions) with d (N_s = {_D_COLUMN_NS}; positions of RMSE per position of d)",
                   paper_slope, position_slope, "> 0", position_slope > 0, basis="calibrated",
                   parameter="noise_sigma_lsb and timing_jitter_sigma_s",
                   why="the jitter was fitted to this column's growth with d (the holdout experiment fits it to two "
                       "values)")
    for d, f in zip(d_values, column):
        result.compare(f"position-domain RMSE at d={d}, N_s={_D_COLUMN_NS} (PSD positions about the mean reading; "
                       "paper's RMSE read as positions)", _PAPER_D[d], f["position_rmse_positions"], "within 10%",
                       abs(f["position_rmse_positions"] - _PAPER_D[d]) <= 0.1 * _PAPER_D[d], basis="calibrated",
                       parameter="noise_sigma_lsb and timing_jitter_sigma_s",
                       why="the lens model's noise and jitter were fitted to all five values of this column; the "
                           "holdout experiment predicts three of them")
    ns_tables, exact_changes, position_changes = [], [], []
    ns_scene, ns_references = references[_NS_COLUMN_D]
    commanded_ns = {n: _commanded_misfit(ns_references, ns_scene, _NS_COLUMN_D, g, "pixel_integrated",
                                         _commanded_line(ns_scene, _NS_COLUMN_D, n, context.optics))
                    for n in even_ns + odd_ns}
    for label, ns_values, paper_values in (("table's even N_s", even_ns, _PAPER_NS), ("text's odd N_s", odd_ns, None)):
        rows = [(n, paper_values.get(n) if paper_values else None, figures[(_NS_COLUMN_D, n)]["image_rmse_dn"],
                 figures[(_NS_COLUMN_D, n)]["position_rmse_positions"], figures[(_NS_COLUMN_D, n)]["n_px"],
                 figures[(_NS_COLUMN_D, n)]["pixel_integrated"]["image_rmse_dn"],
                 figures[(_NS_COLUMN_D, n)]["pixel_integrated"]["noise_free_rmse_dn"],
                 commanded_ns[n], figures[(_NS_COLUMN_D, n)]["pixel_integrated"]["n_px"])
                for n in ns_values]
        ns_tables.append(Table(f"RMSE against N_s at d = {_NS_COLUMN_D} ({label})",
                               ("N_s", "paper RMSE", "image RMSE (DN)", "position RMSE (PSD positions)", "best-fit N",
                                "image RMSE, pixel-integrated model (DN; not in the paper)",
                                "same, noise-free captures (not in the paper)",
                                "same, commanded path, noise-free (not in the paper)",
                                "best-fit N, pixel-integrated (not in the paper)"),
                               tuple(rows)))
        for index, unit in ((2, "image"), (3, "position")):
            change = _relative_change(ns_values, [row[index] for row in rows])
            result.compare(f"{unit}-domain RMSE change over the N_s range ({label}, d = {_NS_COLUMN_D}), relative "
                           "to its mean", "no consistent effect of N_s", change, "< 0.15", change < 0.15,
                           basis="prediction", why="no number of the N_s column entered any fit")
        exact_changes.append((label, _relative_change(ns_values, [row[5] for row in rows])))
        position_changes.append(_relative_change(ns_values, [row[3] for row in rows]))
    exact_slope = _slope(d_values, [row[2] for row in exact_rows])
    result.compare(f"additional, not in the paper: slope of image-domain RMSE with d, pixel-integrated model "
                   f"(N_s = {_D_COLUMN_NS}; DN per position)", "positive (the paper's trend of its own metric)",
                   exact_slope, "> 0", exact_slope > 0, basis="prediction",
                   why="no parameter was set from the image-domain figures")
    for label, change in exact_changes:
        result.compare(f"additional, not in the paper: image-domain RMSE change over the N_s range, "
                       f"pixel-integrated model ({label}, d = {_NS_COLUMN_D}), relative to its mean",
                       "no consistent effect of N_s (the paper's finding for its own metric)", change, "< 0.15",
                       change < 0.15, basis="prediction", why="no number of the N_s column entered any fit")
    result.tables.append(Table(
        f"Image domain against d (N_s = {_D_COLUMN_NS}; scan lines, DN)",
        ("d", "paper RMSE", "RMSE (noisy captures)", "RMSE (noise-free captures)", "mean profile vs model",
         "run-to-run (noise-free)", "commanded path, noise-free", "best-fit N"), tuple(d_rows)))
    result.tables.append(Table(
        f"Additional, not in the paper: image domain against d with the pixel-integrated model "
        f"B(i) ~ sqrt(i) - sqrt(i - 1) (N_s = {_D_COLUMN_NS}; scan lines, DN)",
        ("d", "paper RMSE (its sampled model)", "RMSE (noisy captures)", "RMSE (noise-free captures)",
         "mean profile vs model", "run-to-run (noise-free)", "commanded path, noise-free", "best-fit N"),
        tuple(exact_rows)))
    result.tables.append(Table(
        f"Position domain against d (N_s = {_D_COLUMN_NS})",
        ("d", "paper RMSE", "PSD positions about the mean reading", "true path about the mean (positions)",
         "tracking rms (positions)"), tuple(position_rows)))
    result.tables.extend(ns_tables)
    if not context.quick:
        grid_rows = tuple((d,) + tuple(figures[(d, n)]["image_rmse_dn"] for n in even_ns + odd_ns) for d in d_values)
        result.tables.append(Table("Image RMSE (DN) over the whole grid",
                                   ("d",) + tuple(f"N_s={n}" for n in even_ns + odd_ns), grid_rows))
        exact_grid = tuple((d,) + tuple(figures[(d, n)]["pixel_integrated"]["image_rmse_dn"]
                                        for n in even_ns + odd_ns) for d in d_values)
        result.tables.append(Table("Additional, not in the paper: image RMSE (DN) over the whole grid, "
                                   "pixel-integrated model", ("d",) + tuple(f"N_s={n}" for n in even_ns + odd_ns),
                                   exact_grid))
    scene, first = references[d_values[0]]
    bar_noise, background_noise = _line_noise(first, scene)
    sensor = LensParams().psd
    trend = {name: _direction([row[index] for row in d_rows])
             for name, index in (("noisy", 2), ("clean", 3), ("run", 5), ("commanded", 6))}
    exact = {name: _direction([row[index] for row in exact_rows])
             for name, index in (("noisy", 2), ("clean", 3), ("mean", 4), ("run", 5), ("commanded", 6))}
    exact_ns = [(label, _direction([row[5] for row in table.rows]), _direction([row[7] for row in table.rows]),
                 _span([row[5] for row in table.rows]), _span([row[7] for row in table.rows]),
                 _span([row[2] for row in table.rows]))
                for (label, _), table in zip(exact_changes, ns_tables)]
    result.summary += [
        f"{repeats} captures per (d, N_s) cell at T = {_EXPOSURE_S * 1e3:g} ms, each its own firmware-in-the-loop "
        f"simulation (seeded from the base seed and the task's parameters, so the numbers do not depend on the "
        f"number of workers). The Fig. 6 feature is a bar {_BAR_WIDTH_PX} px wide and {_BAR_HEIGHT_PX} rows "
        f"tall (radiance {_BAR_LEVEL:g} on {_BACKGROUND_LEVEL:g}), captured with CCD noise; the frame is cropped to "
        "the bar, the fit's search range and the blur. The scan line is the mean over the bar's "
        f"{_BAR_HEIGHT_PX - 2 * _EDGE_ROWS_PX} interior rows, the stationary reference's the same way: the residual "
        f"noise of a scan line is {bar_noise:.2f} DN on the bar and {background_noise:.2f} DN on the background "
        "(two independent references), against several DN per pixel.",
        "Image domain (the paper's metric): one best-fit 1/sqrt PSF per cell over its captures' scan lines, then "
        "the RMS of each capture's scan line against its synthetic blur over the bar +- its blur, in 12-bit DN. The "
        "same figure from noise-free captures of the same paths (noise-free reference) isolates the lens motion, and "
        "splits into the cell's mean profile against the model (the deterministic tracking error, the same in every "
        "run, bends the PSF away from 1/sqrt) and the run-to-run variation about the mean profile. The paper's "
        "intensity units are not stated, so only the trends are compared.",
        f"Image-domain trend: the RMSE {trend['noisy']} with d (noise-free captures: {trend['clean']}; "
        f"run-to-run part: {trend['run']}; commanded parabola, noise-free: {trend['commanded']}). With the "
        "sensor noise averaged away, the RMSE is set by the mean profile's misfit to eq. 2, and the commanded "
        "(ideal) parabola shows a misfit of the same size: eq. 2's sampled 1/sqrt(i) gives the vertex pixel half "
        "the weight of the parabola's pixel-integrated dwell 2(sqrt(i) - sqrt(i - 1)), a misplaced share of "
        "about 1/(2 sqrt N) of the kernel, on a blurred bar whose height falls as N^-1/2. The run-to-run "
        "variation grows with d in positions (position table) but is spread over N ~ g d pixels in the image. "
        "Where the image-domain figure does not grow with d, that is why; it is reported, not tuned, and the "
        "position domain carries the paper's trend.",
        "Additional, not in the paper: the same image-domain RMSE with the pixel-integrated model "
        "B(i) ~ sqrt(i) - sqrt(i - 1) (`fit_sqrt_psf(kind='pixel_integrated')`, the parabola's exact per-pixel "
        "dwell) in place of eq. 2, so that the model's vertex misfit is taken out and what remains is the "
        "segmented design, the lens motion (tracking error and run-to-run variation) and noise. The paper's "
        "figure above stays the compared one; this one is labelled 'additional' wherever it appears. Against d "
        f"(N_s = {_D_COLUMN_NS}): noisy captures {_span([row[2] for row in exact_rows])} DN ({exact['noisy']} "
        f"with d, lowest at d = {min(exact_rows, key=lambda row: row[2])[0]}, least-squares slope "
        f"{exact_slope:+.3g} DN per position; eq. 2: {_span([row[2] for row in d_rows])} DN), noise-free {_span([row[3] for row in exact_rows])} "
        f"DN ({exact['clean']}), of which the mean profile's misfit {_span([row[4] for row in exact_rows])} DN "
        f"({exact['mean']}) and the run-to-run part {_span([row[5] for row in exact_rows])} DN ({exact['run']}); "
        f"the commanded {_D_COLUMN_NS}-segment parabola alone misfits by {_span([row[6] for row in exact_rows])} DN "
        f"({exact['commanded']}); the mean profile's misfit beyond it is the deterministic tracking error's share. "
        "Against N_s (d = " + str(_NS_COLUMN_D) + "): " + "; ".join(
            f"{label}: {values} DN, {direction} with N_s (eq. 2: {sampled} DN), the commanded path alone "
            f"{commanded_values} DN, {commanded_direction}"
            for label, direction, commanded_direction, values, commanded_values, sampled in exact_ns) + ". A "
        "parabola of N_s straight segments has a PSF of N_s flat steps, which a smooth 1/sqrt model fits worse "
        "for fewer, longer segments, so over N_s this figure measures the design more than the repeatability; "
        "the position-domain RMSE changes by " + " and ".join(f"{change:.0%}" for change in position_changes)
        + " over the same ranges (trend relative to the mean).",
        "Position domain (theory reference 3.8): RMS deviation of each run's PSD readings (the firmware's 12-bit "
        "telemetry during the exposure) from the cell's mean reading, in positions, the plain RMS over the cell's "
        "runs as in the paper's protocol, compared with the paper's numbers read as positions; the true path's figure "
        "(20 kHz, about the mean path) is beside it. The lens model's sensor defaults are calibrated to this "
        f"proxy: noise {sensor.noise_sigma_lsb:g} LSB and sample jitter {sensor.timing_jitter_sigma_s * 1e6:g} us "
        "(docs/lens-model.md). The closed form of 3.8, RMSE^2 = sigma_0^2 + (4 d sigma_j / (T sqrt 3))^2, positions the "
        "jitter once in the reading; the loop feeds the reading's error back into the true path, and the "
        "simulation measures that this doubles its variance (gain 1.97 for white sensor noise, 2.0 for the "
        "jitter), so the calibration is sigma_j = sqrt((RMSE^2 n/(n-1) - sigma_0^2) / 1.97) T sqrt 3 / (4 d) "
        "with n = 10 runs, fitted over the five d values (least squares in RMSE^2 against d^2), and "
        "sigma_0^2 = 0.265 + 1.97 sigma_n^2 positions^2 (quantisation, friction draw and the fed-back noise, measured "
        "with sigma_j = 0).",
        f"The paper gives neither the N_s of its d column nor the d of its N_s column; the d column here uses "
        f"N_s = {_D_COLUMN_NS} and the N_s column d = {_NS_COLUMN_D} (theory reference section 0: the N_s column's "
        "mean matches the d trend near d = 1800-1900). The text's odd N_s (13..33) are run as well: they put a "
        "stationary segment, a delta, in the PSF.",
    ]
    result.settings = {"exposure_s": _EXPOSURE_S, "repeats": repeats, "cells": [list(c) for c in cells],
                       "bar_px": [_BAR_HEIGHT_PX, _BAR_WIDTH_PX],
                       "frame_shape_by_d": {str(d): list(references[d][0].background.shape) for d in references},
                       "scan_line_noise_dn": {"bar": bar_noise, "background": background_noise},
                       "sensor_noise_sigma_lsb": sensor.noise_sigma_lsb,
                       "sensor_timing_jitter_sigma_s": sensor.timing_jitter_sigma_s, "path": "hil"}
    _figure(context, result, d_values, column, ns_tables)
    return result


def _figure(context, result, d_values, column, ns_tables):
    from matplotlib.figure import Figure

    figure = Figure(figsize=(12, 4), layout="constrained")
    left, middle, right = figure.subplots(1, 3)
    left.plot(list(_PAPER_D), list(_PAPER_D.values()), "ks--", label="paper Table 1")
    left.plot(d_values, [f["position_rmse_positions"] for f in column], "o-", label="PSD positions about the mean")
    left.plot(d_values, [f["true_path_rmse_positions"] for f in column], "^:", label="true path about the mean")
    left.set_xlabel("d (positions)")
    left.set_ylabel("RMSE (positions)")
    left.legend(fontsize=8)
    left.set_title(f"position domain against d (N_s = {_D_COLUMN_NS})")
    middle.plot(d_values, [f["image_rmse_dn"] for f in column], "o-", color="tab:green", label="eq. 2 (paper), noisy captures")
    middle.plot(d_values, [f["noise_free_rmse_dn"] for f in column], "^:", color="tab:olive", label="eq. 2, noise-free")
    middle.plot(d_values, [f["pixel_integrated"]["image_rmse_dn"] for f in column], "s-", color="tab:purple",
                label="pixel-integrated model, noisy (not in the paper)")
    middle.plot(d_values, [f["pixel_integrated"]["run_to_run_dn"] for f in column], "v:", color="tab:gray",
                label="run-to-run part (noise-free, pixel-integrated fit)")
    middle.set_xlabel("d (positions)")
    middle.set_ylabel("scan-line RMSE of the bar (DN)")
    middle.legend(fontsize=8)
    middle.set_title("image domain against d")
    right.plot(list(_PAPER_NS), list(_PAPER_NS.values()), "ks--", label="paper")
    for table, marker, label in zip(ns_tables, ("o-", "^-"), ("table's even N_s", "text's odd N_s")):
        right.plot([row[0] for row in table.rows], [row[3] for row in table.rows], marker, label=label)
    right.set_xlabel("N_s")
    right.set_ylabel("position RMSE (PSD positions)")
    right.legend(fontsize=7)
    right.set_title(f"against N_s (d = {_NS_COLUMN_D})")
    result.figures.append(context.save_figure(
        figure, "table1_repeatability.png", "Repeatability: position-domain RMSE (PSD positions, and the true path) "
        "against d beside Table 1 (left), image-domain scan-line RMSE of the bar against d, noisy and noise-free "
        "captures with the paper's sampled eq. 2, and (additional, not in the paper) noisy captures with the "
        "pixel-integrated model and the run-to-run part (centre), and position RMSE against N_s (right)."))
