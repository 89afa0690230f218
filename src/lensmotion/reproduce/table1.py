"""Table 1: motion repeatability against d and N_s, with the firmware in the loop, as a Dask sweep.

Each task simulates one capture: the parabola (T = 300 ms) runs on the compiled firmware against the lens model
with its own seed (friction draw, sensor noise, sample jitter), and the bar scene of Fig. 6 is captured through
the true path with CCD noise. For each (d, N_s) cell the best-fit 1/sqrt PSF over the cell's captures is found
jointly (``calibrate.fit_sqrt_psf`` on the captures stacked as rows, against the stationary reference), and the
image-domain RMSE is that of each capture's bar scan-line against its synthetic blur (DN, 12-bit), the paper's
metric. The position-domain proxy (theory reference 3.8) is the RMS deviation of each run's true path from the
mean path over the cell's runs, in PSD counts, which is what the paper's numbers match in size.
"""

from __future__ import annotations

import numpy as np

from lensmotion import designers, units
from lensmotion.calibrate import fit_sqrt_psf
from lensmotion.capture import capture
from lensmotion.reproduce.base import ExperimentResult, Table
from lensmotion.reproduce.common import derived_seed, lens_path, synthetic_blur
from lensmotion.scenes import bar_scene

TITLE = "Table 1: motion repeatability against d and N_s (simulated captures, firmware in the loop)"

_EXPOSURE_S = 0.3
_PAPER_D = {500: 0.8943, 1000: 0.9451, 1500: 1.1160, 2000: 1.1414, 2500: 1.2553}
_PAPER_NS = {12: 1.2021, 16: 1.0922, 20: 1.1245, 24: 1.0801, 28: 1.1106, 32: 1.1648}
_TEXT_NS = (13, 17, 21, 25, 29, 33)
#: N_s of the d column and d of the N_s column: not stated in the paper (theory reference section 0 infers d ~ 2000).
_D_COLUMN_NS = 16
_NS_COLUMN_D = 2000
_SHAPE = (16, 2400)


def _scene():
    return bar_scene(_SHAPE, bar_width_px=40)


def capture_task(params, seed_sequence):
    """One simulated capture of the bar through a HIL parabola: the DN image (float) and the motion-axis path.

    Parameters
    ----------
    params : dict
        ``displacement_positions``, ``n_segments``, ``repeat``, ``optics`` (dict of ``units.Optics``).
    seed_sequence : numpy.random.SeedSequence

    Returns
    -------
    dict
        ``image`` (rows, cols) float32 DN, ``path_positions`` (k,) true x path in counts, ``tracking_rms``.
    """
    lens_seed, noise_seed = (int(s.generate_state(1)[0]) for s in seed_sequence.spawn(2))
    program = designers.parabolic(_EXPOSURE_S, params["displacement_positions"], int(params["n_segments"]))
    path = lens_path(program, "hil", lens_seed)
    result = capture(_scene(), path, optics=units.Optics(**params["optics"]), rng=noise_seed, workers=1)
    return {"image": result.dn.astype(np.float32), "path_positions": path.positions[:, 0].copy(),
            "tracking_rms": path.info["hil"]["rms_tracking_error_positions"]["x"]}


def _cell(reference, runs, scene, expected_n_px):
    """Joint best-fit PSF over the runs, image RMSE (DN) and position RMSE (counts) of one cell.

    N is searched over [0.5, 1.5] x the ideal length g d and the shift up to g d / 2 + 40 px (the parabola's
    vertex sits d / 2 from the reference position), so the compared interior keeps the bar.
    """
    stacked_reference = np.vstack([reference] * len(runs))
    stacked = np.vstack([run["image"] for run in runs]).astype(np.float64)
    n_range = (max(4, int(0.5 * expected_n_px)), int(1.5 * expected_n_px) + 8)
    calibration = fit_sqrt_psf(stacked_reference, stacked, n_range=n_range,
                               max_shift_px=int(0.5 * expected_n_px) + 40)
    synthetic = synthetic_blur(reference, calibration)
    bar_rows = slice(*scene.metadata["bar_rows"])
    bar_cols = scene.metadata["bar_cols"]
    reach = int(calibration.n_px + abs(calibration.shift_px[0]) + 20)
    feature = slice(max(0, bar_cols[0] - reach), min(_SHAPE[1], bar_cols[1] + reach))
    model_line = synthetic[bar_rows, feature].mean(axis=0)
    errors = [np.mean((run["image"][bar_rows, feature].mean(axis=0) - model_line) ** 2) for run in runs]
    contrast = float(np.ptp(model_line))
    length = min(len(run["path_positions"]) for run in runs)
    paths = np.stack([run["path_positions"][:length] for run in runs])
    position_rmse = float(np.sqrt(np.mean((paths - paths.mean(axis=0)) ** 2)))
    return {"n_px": int(calibration.n_px), "image_rmse_dn": float(np.sqrt(np.mean(errors))),
            "relative_image_rmse": float(np.sqrt(np.mean(errors))) / contrast,
            "position_rmse_counts": position_rmse,
            "tracking_rms_positions": float(np.mean([run["tracking_rms"] for run in runs]))}


def _slope(x, y):
    return float(np.polyfit(np.asarray(x, float), np.asarray(y, float), 1)[0])


def run(context):
    """Run the repeatability sweep on Dask and compare trends and the position-domain proxy with Table 1."""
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
    scene = _scene()
    hold = designers.hold(_EXPOSURE_S)
    reference = capture(scene, lens_path(hold, "hil", derived_seed(context, experiment="table1", what="hold")),
                        optics=context.optics, workers=2,
                        rng=derived_seed(context, experiment="table1", what="ref")).dn.astype(np.float64)
    by_cell = {}
    for task, output in zip(tasks, outputs):
        by_cell.setdefault((int(task["displacement_positions"]), task["n_segments"]), []).append(output)
    g = abs(context.optics.px_per_position)
    figures = {cell: _cell(reference, runs, scene, g * cell[0]) for cell, runs in by_cell.items()}

    d_rows = [(d, _PAPER_D.get(d), figures[(d, _D_COLUMN_NS)]["image_rmse_dn"],
               figures[(d, _D_COLUMN_NS)]["position_rmse_counts"], figures[(d, _D_COLUMN_NS)]["n_px"],
               figures[(d, _D_COLUMN_NS)]["tracking_rms_positions"]) for d in d_values]
    image_slope = _slope([row[0] for row in d_rows], [row[2] for row in d_rows])
    position_slope = _slope([row[0] for row in d_rows], [row[3] for row in d_rows])
    paper_slope = _slope(list(_PAPER_D), list(_PAPER_D.values()))
    result.compare(f"slope of image-domain RMSE with d (N_s = {_D_COLUMN_NS}; DN per position)",
                   f"positive ({paper_slope:.3g} per position, paper units)", image_slope, "> 0", image_slope > 0)
    relative_slope = _slope([row[0] for row in d_rows], [figures[(row[0], _D_COLUMN_NS)]["relative_image_rmse"]
                                                         for row in d_rows])
    result.compare(f"slope of image-domain RMSE / blurred bar contrast with d (N_s = {_D_COLUMN_NS}; per position)",
                   "positive", relative_slope, "> 0", relative_slope > 0)
    result.compare(f"slope of position-domain RMSE with d (N_s = {_D_COLUMN_NS}; counts per position)",
                   paper_slope, position_slope, "> 0", position_slope > 0)
    for d, paper, _, position, _, _ in d_rows:
        result.compare(f"position-domain RMSE at d={d}, N_s={_D_COLUMN_NS} (counts; paper's RMSE read as counts)",
                       paper, position, "within 10%", abs(position - paper) <= 0.1 * paper)
    ns_tables = []
    for label, ns_values, paper_values in (("table's even N_s", even_ns, _PAPER_NS), ("text's odd N_s", odd_ns, None)):
        rows = [(n, paper_values.get(n) if paper_values else None, figures[(_NS_COLUMN_D, n)]["image_rmse_dn"],
                 figures[(_NS_COLUMN_D, n)]["position_rmse_counts"], figures[(_NS_COLUMN_D, n)]["n_px"])
                for n in ns_values]
        ns_tables.append(Table(f"RMSE against N_s at d = {_NS_COLUMN_D} ({label})",
                               ("N_s", "paper RMSE", "image RMSE (DN)", "position RMSE (counts)", "best-fit N"),
                               tuple(rows)))
        for column, unit in ((2, "image"), (3, "position")):
            values = np.array([row[column] for row in rows])
            change = abs(_slope(ns_values, values)) * (max(ns_values) - min(ns_values)) / values.mean()
            result.compare(f"{unit}-domain RMSE change over the N_s range ({label}, d = {_NS_COLUMN_D}), relative "
                           "to its mean", "no consistent effect of N_s", change, "< 0.15", change < 0.15)
    result.tables.append(Table(f"RMSE against d (N_s = {_D_COLUMN_NS})",
                               ("d", "paper RMSE", "image RMSE (DN)", "position RMSE (counts)", "best-fit N",
                                "tracking rms (positions)"), tuple(d_rows)))
    result.tables.extend(ns_tables)
    if not context.quick:
        grid_rows = tuple((d,) + tuple(figures[(d, n)]["image_rmse_dn"] for n in even_ns + odd_ns) for d in d_values)
        result.tables.append(Table("Image RMSE (DN) over the whole grid",
                                   ("d",) + tuple(f"N_s={n}" for n in even_ns + odd_ns), grid_rows))
    result.summary += [
        f"{repeats} captures per (d, N_s) cell at T = {_EXPOSURE_S * 1e3:g} ms, each its own firmware-in-the-loop "
        f"simulation (seeded from the base seed and the task's parameters, so the numbers do not depend on the "
        f"number of Dask workers), the bar scene of Fig. 6 ({_SHAPE[0]}x{_SHAPE[1]} px) captured with CCD noise.",
        "Image domain (the paper's metric): one best-fit 1/sqrt PSF per cell over its captures, and the RMS of each "
        "capture's bar scan-line against its synthetic blur, in 12-bit DN. The paper's intensity units are not "
        "stated, so only the trends are compared. Position domain (theory reference 3.8): RMS deviation of the "
        "true lens path from the cell's mean path, in PSD counts, compared with the paper's numbers read as counts.",
        f"The paper gives neither the N_s of its d column nor the d of its N_s column; the d column here uses "
        f"N_s = {_D_COLUMN_NS} and the N_s column d = {_NS_COLUMN_D} (theory reference section 0: the N_s column's "
        "mean matches the d trend near d = 1800-1900). The text's odd N_s (13..33) are run as well: they put a "
        "stationary segment, a delta, in the PSF.",
        "In the simulation the image-domain RMSE is dominated by the capture's own sensor noise (shot noise "
        "grows with the blurred bar's brightness, which falls as the PSF lengthens) and by the deterministic "
        "tracking error (the same in every run; see the tracking column), which bends the PSF away from the "
        "1/sqrt model, not by run-to-run variation of the path, so it falls as d grows. Where the image-domain trend disagrees with the paper, that is why; the position-domain proxy "
        "isolates the repeatability the paper attributes to d.",
    ]
    result.settings = {"exposure_s": _EXPOSURE_S, "repeats": repeats, "cells": [list(c) for c in cells],
                       "shape": list(_SHAPE), "path": "hil"}
    _figure(context, result, d_rows, ns_tables)
    return result


def _figure(context, result, d_rows, ns_tables):
    from matplotlib.figure import Figure

    figure = Figure(figsize=(12, 4), layout="constrained")
    left, middle, right = figure.subplots(1, 3)
    d = [row[0] for row in d_rows]
    left.plot(list(_PAPER_D), list(_PAPER_D.values()), "ks--", label="paper Table 1")
    left.plot(d, [row[3] for row in d_rows], "o-", label="position RMSE (counts)")
    left.set_xlabel("d (positions)")
    left.set_ylabel("RMSE")
    left.legend(fontsize=8)
    left.set_title(f"against d (N_s = {_D_COLUMN_NS})")
    middle.plot(d, [row[2] for row in d_rows], "o-", color="tab:green")
    middle.set_xlabel("d (positions)")
    middle.set_ylabel("image RMSE of the bar (DN)")
    middle.set_title("image domain against d")
    right.plot(list(_PAPER_NS), list(_PAPER_NS.values()), "ks--", label="paper")
    for table, marker, label in zip(ns_tables, ("o-", "^-"), ("table's even N_s", "text's odd N_s")):
        right.plot([row[0] for row in table.rows], [row[3] for row in table.rows], marker, label=label)
    right.set_xlabel("N_s")
    right.set_ylabel("position RMSE (counts)")
    right.legend(fontsize=7)
    right.set_title(f"against N_s (d = {_NS_COLUMN_D})")
    result.figures.append(context.save_figure(
        figure, "table1_repeatability.png", "Repeatability: position-domain RMSE against d beside Table 1 (left), "
        "image-domain RMSE of the bar against d (centre), and position RMSE against N_s (right)."))
