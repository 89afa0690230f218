"""Fig. 8: MTFs of the motion-invariant PSF for d = 500, 1000, 1500, the deblurred stationary head, and noise gain.

For each displacement the parabola (T = 300 ms, N_s = 20; the paper does not state N_s for this figure, 20 is
its value in section 5.1) runs through the firmware-in-the-loop simulation. The static PSF of the simulated path
gives the best-fit N of the 1/sqrt model (paper: 91, 176, 267), whose MTF is plotted. A stationary head is
captured twice through the same path with independent sensor noise and deblurred with Richardson-Lucy and the
fitted PSF; the noise amplification is ``std(deblurred_1 - deblurred_2) / std(capture_1 - capture_2)``, i.e.
the gain the deblurring applies to the sensor noise, measured through the nonlinear RL iterations.

The paper's point is that a larger N needs more amplification to restore the image. At a fixed iteration count
RL restores less of a longer PSF, so the noise gain is compared at matched restoration instead: each d is
deblurred, without noise, until its RMS error against the sharp head reaches a common target (the error the
longest PSF reaches after the module's fixed 30 iterations, :func:`iterations_to_target`), and the noise gain is
measured at that iteration count (:func:`noise_gain`).
"""

from __future__ import annotations

import numpy as np

from lensmotion import designers
from lensmotion.capture import capture
from lensmotion.psf import mtf, path_psf, sqrt_psf
from lensmotion.reproduce.base import ExperimentResult, Table
from lensmotion.reproduce.common import best_shift_x, derived_seed, dn_to_radiance, lens_path, n_row_basis, sharp_image, \
    show_image
from lensmotion.calibrate import fit_sqrt_length
from lensmotion.restoration import richardson_lucy
from lensmotion.scenes import head_scene

TITLE = "Fig. 8: MTFs for d = 500, 1000, 1500 and the deblurred stationary object (noise amplification)"

_PAPER_N = {500: 91, 1000: 176, 1500: 267}
_EXPOSURE_S = 0.3
_N_SEGMENTS = 20
_ITERATIONS = 30
_BAND = (0.05, 0.5)
#: Most RL iterations :func:`iterations_to_target` tries before it reports the target as not reached.
_MAX_ITERATIONS = 400


def _deblur(image, psf, iterations):
    return richardson_lucy(np.asarray(image, dtype=np.float32), psf, int(iterations), workers=2)


def restoration_rmse(noiseless, reference, psf, iterations, core, max_shift_px):
    """RMS error against ``reference`` of a capture deblurred with Richardson-Lucy, at the best shift along x.

    Parameters
    ----------
    noiseless : ndarray, shape (rows, cols)
        A capture without noise (or with its noise averaged out), non-negative radiance.
    reference : ndarray, shape (rows, cols)
        The sharp image (stationary lens).
    psf : ndarray, shape (L,)
        The PSF the capture is deblurred with (along x).
    iterations : int
        RL iterations.
    core : tuple of slice
        Region of ``reference`` compared (:func:`~lensmotion.reproduce.common.best_shift_x`).
    max_shift_px : int
        Largest |shift| searched.

    Returns
    -------
    float
    """
    return best_shift_x(_deblur(noiseless, psf, iterations), reference, core, max_shift_px)[0]


def iterations_to_target(noiseless, reference, psf, target_rmse, core, max_shift_px, max_iterations=_MAX_ITERATIONS,
                         *, cache=None):
    """The fewest RL iterations after which a noise-free capture is restored to ``target_rmse``.

    The error of RL on noise-free data falls with the iterations; the count is found by doubling and then
    bisection (each trial a fresh run), so it is the smallest count with ``error <= target_rmse`` provided the
    error falls monotonically on the way.

    Parameters
    ----------
    noiseless, reference, psf, core, max_shift_px
        As :func:`restoration_rmse`.
    target_rmse : float
        The common restoration target (RMS error, units of ``reference``).
    max_iterations : int, optional
        Most iterations tried (default 400).
    cache : dict, optional
        ``{iterations: rmse}`` of this capture already computed (read and filled), so that searches of the same
        capture for several targets run each count once.

    Returns
    -------
    iterations : int
        The count (``max_iterations`` where the target was not reached).
    rmse : float
        The error after that many iterations.
    reached : bool
        Whether ``rmse <= target_rmse``.
    """
    if int(max_iterations) != max_iterations or max_iterations < 1:
        raise ValueError(f"max_iterations must be a positive integer, got {max_iterations!r}")
    if not target_rmse > 0:
        raise ValueError(f"target_rmse must be positive, got {target_rmse!r}")
    max_iterations = int(max_iterations)
    cache = {} if cache is None else cache

    def error(iterations):
        if iterations not in cache:
            cache[iterations] = restoration_rmse(noiseless, reference, psf, iterations, core, max_shift_px)
        return cache[iterations]

    if error(1) <= target_rmse:
        return 1, error(1), True
    low, high = 1, None
    trial = 2
    while high is None:
        trial = min(trial, max_iterations)
        if error(trial) <= target_rmse:
            high = trial
        elif trial == max_iterations:
            return max_iterations, error(max_iterations), False
        else:
            low, trial = trial, 2 * trial
    while high - low > 1:
        middle = (low + high) // 2
        if error(middle) <= target_rmse:
            high = middle
        else:
            low = middle
    return high, error(high), True


def noise_gain(draws, psf, iterations, core):
    """Noise amplification of RL: std of the difference of two deblurred draws over that of the two captures.

    Parameters
    ----------
    draws : sequence of two ndarray, shape (rows, cols)
        Captures of one scene with independent noise (non-negative radiance).
    psf : ndarray, shape (L,)
        The PSF they are deblurred with (along x).
    iterations : int
        RL iterations.
    core : tuple of slice
        Region over which the standard deviations are taken.

    Returns
    -------
    gain : float
    capture_noise : float
        ``std(draw_1 - draw_2)`` over ``core``.
    deblurred_noise : float
        ``std(deblurred_1 - deblurred_2)`` over ``core``.
    """
    if len(draws) != 2:
        raise ValueError(f"need two draws, got {len(draws)}")
    first, second = (np.asarray(draw, dtype=np.float64) for draw in draws)
    capture_noise = float(np.std((first - second)[core]))
    if not capture_noise > 0:
        raise ValueError("the two draws are identical over core: no noise to amplify")
    deblurred = [_deblur(draw, psf, iterations) for draw in (first, second)]
    deblurred_noise = float(np.std((deblurred[0] - deblurred[1])[core]))
    return deblurred_noise / capture_noise, capture_noise, deblurred_noise


def _target(inputs, sharp, errors):
    """The noise-free RMS error one d reaches after the fixed iteration count: a matched-restoration target.

    ``errors`` is that d's ``{iterations: rmse}`` memo (shared with :func:`iterations_to_target`).
    """
    _, noiseless, deblur_psf, core, max_shift_px = inputs
    if _ITERATIONS not in errors:
        errors[_ITERATIONS] = restoration_rmse(noiseless, sharp, deblur_psf, _ITERATIONS, core, max_shift_px)
    return errors[_ITERATIONS]


def _matched(matched_inputs, sharp, target_rmse, errors, gains):
    """Per d: (iterations to the target, noise-free RMSE there, reached, noise gain of the two draws there).

    ``errors[d]`` and ``gains[d]`` memoise each d's noise-free errors and noise gains by iteration count, so a
    count already run (the fixed one, or one the other target's search tried) is not run again.
    """
    matched = []
    for d, (captures, noiseless, deblur_psf, core, max_shift_px) in matched_inputs.items():
        iterations, rmse, reached = iterations_to_target(noiseless, sharp, deblur_psf, target_rmse, core, max_shift_px,
                                                         cache=errors[d])
        if iterations not in gains[d]:
            gains[d][iterations] = noise_gain(captures, deblur_psf, iterations, core)[0]
        matched.append((iterations, rmse, reached, gains[d][iterations]))
    return matched


def run(context):
    """MTFs, deblurred heads and noise gain (at a fixed count and at matched restoration) for the three d."""
    result = ExperimentResult("fig8", TITLE)
    optics = context.optics
    shape = (128, 512) if context.quick else (540, 960)
    scene = head_scene(shape, velocity_px_per_s=(0.0, 0.0))
    hold_path = lens_path(designers.hold(_EXPOSURE_S), "ideal", None)
    reference = dn_to_radiance(capture(scene, hold_path, optics=optics,
                                       rng=derived_seed(context, experiment="fig8", what="reference"), workers=2))
    sharp = sharp_image(scene, _EXPOSURE_S, optics)
    rows = []
    curves = {}
    deblurred_images = {}
    matched_inputs = {}
    for d, paper_n in _PAPER_N.items():
        program = designers.parabolic(_EXPOSURE_S, d, _N_SEGMENTS)
        path = lens_path(program, "hil", derived_seed(context, experiment="fig8", d=d, what="lens"))
        static = path_psf(path.times_s, path.positions, optics=optics)
        fit = fit_sqrt_length(static.profile("x"))
        result.compare_relative(f"best-fit N at d={d} (px), from the simulated path's static PSF", paper_n,
                                fit.length_px, 0.10, **n_row_basis(context))
        frequencies, modulation = mtf(sqrt_psf(fit.length_px), n_samples=4096)
        _, path_modulation = mtf(static, n_samples=4096)
        band = (frequencies >= _BAND[0]) & (frequencies <= _BAND[1])
        captures = [dn_to_radiance(capture(scene, path, optics=optics, workers=2,
                                           rng=derived_seed(context, experiment="fig8", d=d, noise=k)))
                    for k in (1, 2)]
        noiseless = dn_to_radiance(capture(scene, path, optics=optics, noise=False, workers=2,
                                           rng=derived_seed(context, experiment="fig8", d=d, what="noiseless")))
        deblur_psf = sqrt_psf(fit.length_px)
        deblurred = [_deblur(image, deblur_psf, _ITERATIONS) for image in captures]
        margin = min(fit.length_px // 2, shape[1] // 4)
        core = (slice(4, shape[0] - 4), slice(margin, shape[1] - margin))
        max_shift_px = min(margin, fit.length_px // 2 + 4)
        capture_noise = float(np.std((captures[0] - captures[1])[core]))
        deblurred_noise = float(np.std((deblurred[0] - deblurred[1])[core]))
        gain = deblurred_noise / capture_noise
        required = float(np.sqrt(np.mean(1.0 / modulation[band] ** 2)))
        error, _ = best_shift_x(deblurred[0], reference, core, max_shift_px)
        curves[d] = (frequencies, modulation, path_modulation, fit.length_px)
        deblurred_images[d] = (captures[0], deblurred[0])
        matched_inputs[d] = (captures, noiseless, deblur_psf, core, max_shift_px)
        rows.append([d, paper_n, fit.length_px, float(np.mean(modulation[band])), float(np.mean(path_modulation[band])),
                     required, capture_noise, deblurred_noise, gain, error])
    errors = {d: {} for d in _PAPER_N}
    gains = {row[0]: {_ITERATIONS: row[8]} for row in rows}
    longest = max(_PAPER_N)
    target_rmse = _target(matched_inputs[longest], sharp, errors[longest])
    matched = _matched(matched_inputs, sharp, target_rmse, errors, gains)
    for row, (iterations, rmse, _, matched_gain) in zip(rows, matched):
        row.extend([iterations, rmse, matched_gain])
    middle = sorted(_PAPER_N)[1]
    strict_rmse = _target(matched_inputs[middle], sharp, errors[middle])
    strict = _matched(matched_inputs, sharp, strict_rmse, errors, gains)
    required_gains = [row[5] for row in rows]
    errors = [row[9] for row in rows]
    contrasts = [row[3] for row in rows]
    lengths = [row[2] for row in rows]
    matched_gains = [entry[3] for entry in matched]
    all_reached = all(entry[2] for entry in matched)
    result.compare("MTF (mean over 0.05-0.5 cycles/px) falls as d grows", "contrast more muted for higher N",
                   " > ".join(f"{value:.3g}" for value in contrasts), "strictly decreasing",
                   bool(np.all(np.diff(contrasts) < 0)), basis="by_construction",
                   why="true of the 1/sqrt model sqrt_psf(N) for any growing N: a longer kernel averages more")
    result.compare("amplification needed to restore the MTF over 0.05-0.5 cycles/px, rms of 1/MTF",
                   "greater amplification for larger N", " < ".join(f"{value:.3g}" for value in required_gains),
                   "strictly increasing", bool(np.all(np.diff(required_gains) > 0)), basis="by_construction",
                   why="follows from the MTF row: the inverse of a lower MTF is larger, whatever the parameters")
    result.compare("RMS error of the deblurred stationary head against the reference (radiance; fixed "
                   f"{_ITERATIONS} RL iterations)",
                   "worse noise and artifacts for larger d", " < ".join(f"{value:.3g}" for value in errors),
                   "strictly increasing", bool(np.all(np.diff(errors) > 0)), basis="prediction",
                   why="nothing was set from the deblurred images; at a fixed count it mostly measures how much of a "
                       "longer PSF RL has not yet restored")
    result.compare("noise amplification of RL at matched restoration, against N = "
                   + ", ".join(f"{n}" for n in lengths) + " px (each d iterated until its noise-free deblur reaches "
                   f"the RMS error the longest PSF reaches in {_ITERATIONS} iterations)",
                   "greater amplification for larger N, resulting in worse noise",
                   " < ".join(f"{value:.3g}" for value in matched_gains),
                   "strictly increasing" + ("" if all_reached else "; every d reaching the target"),
                   bool(all_reached and np.all(np.diff(matched_gains) > 0)), basis="prediction",
                   why="measured on the simulated captures; nothing in the model was set from a noise figure")
    result.tables.append(Table(f"PSF length, contrast and noise gain (T = {_EXPOSURE_S * 1e3:g} ms, N_s = {_N_SEGMENTS})",
                               ("d", "paper N", "best-fit N", "mean MTF model", "mean MTF path",
                                "needed gain (rms 1/MTF)", "capture noise", f"deblurred noise ({_ITERATIONS} it.)",
                                f"RL noise gain ({_ITERATIONS} it.)", f"RMSE vs reference ({_ITERATIONS} it.)",
                                "iterations at matched restoration", "noise-free RMSE there",
                                "RL noise gain at matched restoration"), tuple(tuple(row) for row in rows)))
    result.tables.append(Table(
        f"Noise gain at matched restoration for a stricter target: the noise-free RMS error d = {middle} reaches in "
        f"{_ITERATIONS} iterations ({strict_rmse:.4g}); not a compared row",
        ("d", "best-fit N", "iterations", "noise-free RMSE there", "target reached", "RL noise gain"),
        tuple((row[0], row[2], entry[0], entry[1], entry[2], entry[3]) for row, entry in zip(rows, strict))))
    fixed_gains = ", ".join(f"{row[8]:.2f}" for row in rows)
    fixed_diff = np.diff([row[8] for row in rows])
    fixed_trend = ("falling with d" if np.all(fixed_diff < 0) else
                   "growing with d" if np.all(fixed_diff > 0) else "not monotonic in d")
    iteration_text = ", ".join(f"{entry[0]}" for entry in matched)
    gain_text = ", ".join(f"{value:.2f}" for value in matched_gains)
    if all_reached and np.all(np.diff(matched_gains) > 0):
        outcome = (f"At matched restoration the gain grows with N ({gain_text} for N = "
                   f"{', '.join(str(n) for n in lengths)} px), the paper's direction.")
    elif not all_reached:
        outcome = (f"Not every d reached the target within {_MAX_ITERATIONS} iterations (gains {gain_text}), so the "
                   "comparison is not at matched restoration and the row disagrees.")
    else:
        outcome = (f"At matched restoration the gains are {gain_text} for N = {', '.join(str(n) for n in lengths)} "
                   "px: they do not grow with N, against the paper. RL's gain at a given restoration depends on how "
                   "many iterations the target takes and on how RL's nonlinear (positivity-preserving) update treats "
                   "noise on the head's texture; the row reports what this model measures.")
    result.summary += [
        f"Parabolic motion along x with T = {_EXPOSURE_S * 1e3:g} ms and N_s = {_N_SEGMENTS} (the paper does not give "
        "N_s for Fig. 8; 20 is its value in section 5.1), simulated with the firmware in the loop. The best-fit N is "
        f"the least-squares fit of the sampled 1/sqrt model to the static PSF of the simulated path "
        f"({n_row_basis(context)['why']}).",
        "The stationary head is captured twice through each path with independent CCD noise and deblurred with "
        f"Richardson-Lucy (`boundary='valid'`) and the fitted PSF. Noise amplification is the standard deviation of "
        "the difference of the two deblurred images over that of the two captures. At a fixed iteration count "
        f"({_ITERATIONS}) RL restores less of a longer PSF's spectrum, so the gain measured there ({fixed_gains}; "
        f"{fixed_trend}) compares different restorations. The MTF rows and the needed amplification (rms of "
        "1/MTF over the band) are true of any 1/sqrt PSF and are labelled by construction; the deblurred head's RMS "
        "error against the stationary reference (aligned by the best integer shift along x: lens motion adds a "
        "global shift) is the fixed-count image-quality consequence.",
        "Matched restoration: a third capture of each path without noise is deblurred for 1, 2, 4, ... iterations "
        "and then by bisection until its RMS error against the sharp head (stationary lens, noiseless) reaches the "
        f"error of the longest PSF (d = {longest}) after {_ITERATIONS} iterations ({target_rmse:.4g}); the noise "
        f"gain of the two noisy draws is measured at that count ({iteration_text} iterations). {outcome} The "
        "longest PSF reaches this target by construction and the shorter ones sooner; a gain below 1 means RL, stopped that early, "
        "smooths the noise more than it amplifies it. For a stricter target (the error d = "
        f"{middle} reaches in {_ITERATIONS} iterations) the gains are "
        + ", ".join(f"{entry[3]:.2f}" + ("" if entry[2] else " (target not reached)") for entry in strict)
        + " (second table).",
    ]
    result.settings = {"exposure_s": _EXPOSURE_S, "n_segments": _N_SEGMENTS, "iterations": _ITERATIONS,
                       "shape": list(shape), "path": "hil", "mtf_band_cycles_per_px": list(_BAND),
                       "matched_target_rmse": target_rmse, "matched_iterations": [entry[0] for entry in matched],
                       "strict_target_rmse": strict_rmse, "strict_iterations": [entry[0] for entry in strict],
                       "max_iterations": _MAX_ITERATIONS}
    _figures(context, result, curves, deblurred_images, reference, shape)
    return result


def _figures(context, result, curves, deblurred_images, reference, shape):
    from matplotlib.figure import Figure

    figure = Figure(figsize=(6.5, 4.2), layout="constrained")
    axes = figure.add_subplot()
    for (d, (frequencies, modulation, path_modulation, length)), colour in zip(curves.items(),
                                                                                ("tab:blue", "tab:green", "tab:red")):
        axes.semilogy(frequencies, modulation, color=colour, label=f"d={d}: 1/sqrt model, N={length}")
        axes.semilogy(frequencies, path_modulation, color=colour, lw=0.6, alpha=0.6, label=f"d={d}: simulated path")
    axes.set_xlim(0, 0.5)
    axes.set_ylim(1e-3, 1.1)
    axes.set_xlabel("spatial frequency (cycles/px)")
    axes.set_ylabel("MTF")
    axes.grid(alpha=0.3, which="both")
    axes.legend(fontsize=7)
    axes.set_title("Fig. 8 (left): MTF of the motion-invariant PSF")
    result.figures.append(context.save_figure(
        figure, "fig8_mtf.png", "MTFs of the motion-invariant PSF for d = 500 (blue), 1000 (green), 1500 (red): the "
        "fitted 1/sqrt model (thick) and the static PSF of the simulated lens path (thin)."))

    figure = Figure(figsize=(13, 5.2), layout="constrained")
    grid = figure.subplots(2, 4)
    rows, cols = shape
    inset = (slice(rows // 3, rows // 3 + rows // 4), slice(cols // 2 - cols // 10, cols // 2 + cols // 10))
    vmax = float(np.percentile(reference, 99.5))
    show_image(grid[0, 0], reference, "reference (stationary lens)", vmax=vmax)
    show_image(grid[1, 0], reference[inset], "reference, inset", vmax=vmax)
    for column, (d, (captured, deblurred)) in enumerate(deblurred_images.items(), start=1):
        show_image(grid[0, column], deblurred, f"d={d}: deblurred", vmax=vmax)
        show_image(grid[1, column], deblurred[inset], f"d={d}: deblurred, inset", vmax=vmax)
    result.figures.append(context.save_figure(
        figure, "fig8_deblurred.png", "Deblurred stationary head for d = 500, 1000, 1500 (left to right after the "
        f"reference) after the fixed {_ITERATIONS} RL iterations; the insets show the contrast loss with d (at this "
        "fixed count RL has restored less of a longer PSF; the table gives the noise gain at matched restoration)."))
