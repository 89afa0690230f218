"""Held-out calibration: the PSD noise model fitted on two of Table 1's numbers predicts the others; g from one pair.

The lens model's sensor noise sigma_n and timing jitter sigma_j are, by default, fitted to all five values of
Table 1's d column (docs/lens-model.md), so ``table1`` reproduces those values partly by fitting. Here the same
closed form, RMSE(d)^2 = floor + loop_gain (sigma_n^2 + (v_rms(d) sigma_j)^2) with v_rms = 4 d / (T sqrt 3), is
solved through d = 500 and d = 2500 only; the lens is then simulated with those two values (firmware in the loop,
PSD readings during the exposure, as ``table1``'s position-domain proxy) at every d of the column and over the
whole N_s column, and the three held-out d values and the six N_s values are compared as predictions.

The image shift per lens position g is, likewise, what the paper's users measure from one calibration pair. The
reproduction's default g is Fig. 6's N/d = 44/250 alone (:data:`~lensmotion.reproduce.common.G_FROM_ONE_PAIR`);
this experiment lists the N that g predicts for every other figure beside the paper's value.
"""

from __future__ import annotations

import dataclasses
import math


from lensmotion import designers, hil
from lensmotion.lens_model import LensParams
from lensmotion.repeatability import FLOOR_POSITIONS2, LOOP_GAIN, TEN_CAPTURE_FACTOR, fit_noise_model, \
    predicted_rmse_positions
from lensmotion.reproduce.base import ExperimentResult, Table
from lensmotion.reproduce.common import G_FROM_ONE_PAIR, PAPER_CALIBRATION_PAIR
from lensmotion.reproduce.table1 import (_D_COLUMN_NS, _EXPOSURE_S, _NS_COLUMN_D, _PAPER_D, _PAPER_NS,
                                         _exposure_positions, _rms_about_mean)

TITLE = "Held-out calibration: the noise model from two of Table 1's values, g from one calibration pair"

#: The d values the held-out noise model is fitted to; the other three are predicted.
FIT_D = (500, 2500)
#: The paper's N for other figures than the calibration pair: (figure, d, N).
PAPER_N_ELSEWHERE = (("fig7", 1000, 178), ("fig8", 500, 91), ("fig8", 1000, 176), ("fig8", 1500, 267))


def position_task(params, seed_sequence):
    """One HIL parabola with a given PSD noise model: the PSD readings (x) during the exposure.

    Parameters
    ----------
    params : dict
        ``displacement_positions``, ``n_segments``, ``repeat``, ``noise_sigma_lsb``, ``timing_jitter_sigma_s``.
    seed_sequence : numpy.random.SeedSequence

    Returns
    -------
    ndarray, shape (k,)
        PSD readings (positions).
    """
    base = LensParams()
    lens = dataclasses.replace(base, psd=dataclasses.replace(base.psd, noise_sigma_lsb=params["noise_sigma_lsb"],
                                                             timing_jitter_sigma_s=params["timing_jitter_sigma_s"]))
    program = designers.parabolic(_EXPOSURE_S, float(params["displacement_positions"]), int(params["n_segments"]))
    result = hil.simulate_program(program, lens=lens, rng=int(seed_sequence.generate_state(1)[0]))
    return _exposure_positions(result)


def _simulated_rmse(context, cells, noise_sigma_lsb, timing_jitter_sigma_s, repeats):
    """``{(d, N_s): RMSE}`` of the PSD readings over ``repeats`` HIL runs per cell with this noise model, as 10
    captures read it (the plain RMS about the mean, scaled from ``repeats`` runs to 10)."""
    tasks = [{"displacement_positions": float(d), "n_segments": int(n), "repeat": r,
              "noise_sigma_lsb": noise_sigma_lsb, "timing_jitter_sigma_s": timing_jitter_sigma_s}
             for d, n in cells for r in range(repeats)]
    outputs = context.map(position_task, tasks, description="held-out noise model")
    runs = {}
    for task, output in zip(tasks, outputs):
        runs.setdefault((int(task["displacement_positions"]), task["n_segments"]), []).append(output)
    # The plain RMS about the mean of k runs reads sqrt((k - 1) / k) of the spread; scale it to the paper's 10.
    to_ten_captures = math.sqrt(TEN_CAPTURE_FACTOR ** 2 * repeats / (repeats - 1))
    return {cell: _rms_about_mean(series) * to_ten_captures for cell, series in runs.items()}


def _noise_rows(result, context):
    """Fit on FIT_D, simulate the column and the N_s column, compare; return the tables' rows."""
    noise_lsb, jitter_s = fit_noise_model({d: _PAPER_D[d] for d in FIT_D}, _EXPOSURE_S)
    all_noise_lsb, all_jitter_s = fit_noise_model(dict(_PAPER_D), _EXPOSURE_S)
    if context.quick:
        d_values, ns_values, repeats = (500, 1500, 2500), (12, 20, 28), 3
    else:
        d_values, ns_values, repeats = tuple(_PAPER_D), tuple(_PAPER_NS), 10
    cells = sorted({(d, _D_COLUMN_NS) for d in d_values} | {(_NS_COLUMN_D, n) for n in ns_values})
    simulated = _simulated_rmse(context, cells, noise_lsb, jitter_s, repeats)
    d_rows = []
    for d in d_values:
        value = simulated[(d, _D_COLUMN_NS)]
        closed = predicted_rmse_positions(d, noise_lsb, jitter_s, _EXPOSURE_S)
        fitted = d in FIT_D
        d_rows.append((d, _PAPER_D[d], value, closed, "fit" if fitted else "predicted"))
        quantity = (f"position-domain RMSE at d={d}, N_s={_D_COLUMN_NS}, lens simulated with the noise model fitted "
                    f"to d = {FIT_D[0]} and {FIT_D[1]} only (PSD positions; paper's RMSE read as positions)")
        agrees = abs(value - _PAPER_D[d]) <= 0.1 * _PAPER_D[d]
        if fitted:
            result.compare(quantity, _PAPER_D[d], value, "within 10%", agrees, basis="calibrated",
                           parameter="noise_sigma_lsb and timing_jitter_sigma_s (held-out fit)",
                           why=f"d = {d} is one of the two values the held-out noise model was solved through")
        else:
            result.compare(quantity, _PAPER_D[d], value, "within 10%", agrees, basis="prediction",
                           why=f"the noise model saw only d = {FIT_D[0]} and {FIT_D[1]}; this d was held out")
    ns_rows = []
    for n in ns_values:
        value = simulated[(_NS_COLUMN_D, n)]
        ns_rows.append((n, _PAPER_NS[n], value))
        result.compare(f"position-domain RMSE at d={_NS_COLUMN_D}, N_s={n}, lens simulated with the held-out noise "
                       "model (PSD positions; paper's RMSE read as positions)", _PAPER_NS[n], value, "within 10%",
                       abs(value - _PAPER_NS[n]) <= 0.1 * _PAPER_NS[n], basis="prediction",
                       why="no number of the N_s column entered either noise fit, and N_s is not in the closed form")
    result.tables.append(Table(
        "Noise model fitted to all five d values (the default) and to two of them (held out)",
        ("fit", "noise sigma_n (LSB)", "jitter sigma_j (us)", "fitted to d"),
        (("all five (lens_model defaults are these, rounded)", all_noise_lsb, all_jitter_s * 1e6,
          ", ".join(map(str, _PAPER_D))),
         ("held out", noise_lsb, jitter_s * 1e6, ", ".join(map(str, FIT_D))))))
    result.tables.append(Table(
        f"Held-out noise model against d (N_s = {_D_COLUMN_NS}, {repeats} HIL runs a cell; PSD positions)",
        ("d", "paper RMSE", "simulated RMSE", "closed form", "d used"), tuple(d_rows)))
    result.tables.append(Table(
        f"Held-out noise model against N_s (d = {_NS_COLUMN_D}, {repeats} HIL runs a cell; PSD positions)",
        ("N_s", "paper RMSE", "simulated RMSE"), tuple(ns_rows)))
    return noise_lsb, jitter_s, all_noise_lsb, all_jitter_s


def _g_rows(result, context):
    """The N that g predicts for the paper's other figures."""
    g = abs(context.optics.px_per_position)
    rows = []
    for figure, d, paper_n in PAPER_N_ELSEWHERE:
        predicted = g * d
        rows.append((figure, d, paper_n, predicted, predicted / paper_n - 1.0))
    pair_d, pair_n = PAPER_CALIBRATION_PAIR
    held_out = math.isclose(g, G_FROM_ONE_PAIR)
    rows.insert(0, ("fig6 (the calibration pair)", pair_d, pair_n, g * pair_d, g * pair_d / pair_n - 1.0))
    worst = max(abs(row[4]) for row in rows[1:])
    quantity = ("N = g d for the paper's other figures (fig7 d = 1000; fig8 d = 500, 1000, 1500), largest relative "
                f"difference from the paper's N, with g = {g:.4g} px/position")
    if held_out:
        result.compare(quantity, "N proportional to d (eq. 2 and the optics)", worst, "within 10%", worst <= 0.10,
                       basis="prediction",
                       why=f"g was set from Fig. 6's pair alone ({pair_n} px at d = {pair_d}); these N were held out")
    else:
        result.compare(quantity, "N proportional to d (eq. 2 and the optics)", worst, "within 10%", worst <= 0.10,
                       basis="prediction", why=f"g = {g:g} px/position was given on the command line")
    result.tables.append(Table(f"N predicted by g = {g:.4g} px/position against the paper's N",
                               ("figure", "d", "paper N", "g d", "relative difference"), tuple(rows)))
    return held_out


def run(context):
    """Fit the noise model on two d values and predict the rest; list the N that g predicts."""
    result = ExperimentResult("holdout", TITLE)
    noise_lsb, jitter_s, all_noise_lsb, all_jitter_s = _noise_rows(result, context)
    held_out = _g_rows(result, context)
    g_source = (f"Fig. 6's pair alone ({PAPER_CALIBRATION_PAIR[1]} px at d = {PAPER_CALIBRATION_PAIR[0]})" if held_out
                else "the command line")
    result.summary += [
        f"Noise model: the closed form RMSE(d)^2 = {FLOOR_POSITIONS2} + {LOOP_GAIN} (sigma_n^2 + (v_rms sigma_j)^2), "
        "v_rms = 4 d / (T sqrt 3), with the floor and the loop gain measured on the lens model itself "
        "(docs/lens-model.md), is solved through Table 1 at d = "
        f"{FIT_D[0]} and {FIT_D[1]} only: sigma_n = {noise_lsb:.3f} LSB, sigma_j = {jitter_s * 1e6:.1f} us (fitted to "
        f"all five: {all_noise_lsb:.3f} LSB, {all_jitter_s * 1e6:.1f} us; the lens model's defaults 0.57 LSB and "
        "35 us are these rounded). The lens is then simulated with the held-out values at every d of the column and "
        f"over the N_s column (d = {_NS_COLUMN_D}); the PSD readings during the exposure, RMS about their mean over "
        "the runs, are the paper's figures read as positions, as in `table1`.",
        f"Image shift per position: g = {abs(context.optics.px_per_position):.4g} px/position, from {g_source}. "
        "The reproduction runs with this g, so the other figures' best-fit N rows (fig7, fig8) are predictions of "
        "the paper's N from one calibration pair, and fig6's (and fig5's, the same pair) row is the calibration. "
        "The optics cannot give g: the IS group's decentering sensitivity is not published (theory reference 2.3).",
    ]
    result.settings = {"fit_d": list(FIT_D), "floor_positions2": FLOOR_POSITIONS2, "loop_gain": LOOP_GAIN,
                       "noise_sigma_lsb": noise_lsb, "timing_jitter_sigma_s": jitter_s,
                       "px_per_position": context.optics.px_per_position}
    return result
