"""Fig. 8: MTFs of the motion-invariant PSF for d = 500, 1000, 1500, the deblurred stationary head, and noise gain.

For each displacement the parabola (T = 300 ms, N_s = 20; the paper does not state N_s for this figure, 20 is
its value in section 5.1) runs through the firmware-in-the-loop simulation. The static PSF of the simulated path
gives the best-fit N of the 1/sqrt model (paper: 91, 176, 267), whose MTF is plotted. A stationary head is
captured twice through the same path with independent sensor noise and deblurred with Richardson-Lucy and the
fitted PSF; the noise amplification is ``std(deblurred_1 - deblurred_2) / std(capture_1 - capture_2)``, i.e.
the gain the deblurring applies to the sensor noise, measured through the nonlinear RL iterations.
"""

from __future__ import annotations

import numpy as np

from lensmotion import designers
from lensmotion.capture import capture
from lensmotion.psf import mtf, path_psf, sqrt_psf
from lensmotion.reproduce.base import ExperimentResult, Table
from lensmotion.reproduce.common import best_shift_x, derived_seed, dn_to_radiance, lens_path, show_image
from lensmotion.calibrate import fit_sqrt_length
from lensmotion.restoration import richardson_lucy
from lensmotion.scenes import head_scene

TITLE = "Fig. 8: MTFs for d = 500, 1000, 1500 and the deblurred stationary object (noise amplification)"

_PAPER_N = {500: 91, 1000: 176, 1500: 267}
_EXPOSURE_S = 0.3
_N_SEGMENTS = 20
_ITERATIONS = 30
_BAND = (0.05, 0.5)


def _deblur(image, length_px):
    return richardson_lucy(image.astype(np.float32), sqrt_psf(int(length_px)), _ITERATIONS, workers=2)


def run(context):
    """MTFs, deblurred heads and noise gain for the three displacements."""
    result = ExperimentResult("fig8", TITLE)
    optics = context.optics
    shape = (128, 512) if context.quick else (540, 960)
    scene = head_scene(shape, velocity_px_per_s=(0.0, 0.0))
    reference_program = designers.hold(_EXPOSURE_S)
    reference = dn_to_radiance(capture(scene, lens_path(reference_program, "ideal", None), optics=optics,
                                       rng=derived_seed(context, experiment="fig8", what="reference"), workers=2))
    rows = []
    curves = {}
    deblurred_images = {}
    for d, paper_n in _PAPER_N.items():
        program = designers.parabolic(_EXPOSURE_S, d, _N_SEGMENTS)
        path = lens_path(program, "hil", derived_seed(context, experiment="fig8", d=d, what="lens"))
        static = path_psf(path.times_s, path.positions, optics=optics)
        fit = fit_sqrt_length(static.profile("x"))
        result.compare_relative(f"best-fit N at d={d} (px), from the simulated path's static PSF", paper_n,
                                fit.length_px, 0.10)
        frequencies, modulation = mtf(sqrt_psf(fit.length_px), n_samples=4096)
        _, path_modulation = mtf(static, n_samples=4096)
        band = (frequencies >= _BAND[0]) & (frequencies <= _BAND[1])
        captures = [dn_to_radiance(capture(scene, path, optics=optics, workers=2,
                                           rng=derived_seed(context, experiment="fig8", d=d, noise=k)))
                    for k in (1, 2)]
        deblurred = [_deblur(image, fit.length_px) for image in captures]
        margin = min(fit.length_px // 2, shape[1] // 4)
        core = (slice(4, shape[0] - 4), slice(margin, shape[1] - margin))
        capture_noise = float(np.std((captures[0] - captures[1])[core]))
        deblurred_noise = float(np.std((deblurred[0] - deblurred[1])[core]))
        gain = deblurred_noise / capture_noise
        required = float(np.sqrt(np.mean(1.0 / modulation[band] ** 2)))
        error, _ = best_shift_x(deblurred[0], reference, core, min(margin, fit.length_px // 2 + 4))
        curves[d] = (frequencies, modulation, path_modulation, fit.length_px)
        deblurred_images[d] = (captures[0], deblurred[0])
        rows.append((d, paper_n, fit.length_px, float(np.mean(modulation[band])), float(np.mean(path_modulation[band])),
                     required, capture_noise, deblurred_noise, gain, error))
    required_gains = [row[5] for row in rows]
    errors = [row[-1] for row in rows]
    contrasts = [row[3] for row in rows]
    result.compare("MTF (mean over 0.05-0.5 cycles/px) falls as d grows", "contrast more muted for higher N",
                   " > ".join(f"{value:.3g}" for value in contrasts), "strictly decreasing",
                   bool(np.all(np.diff(contrasts) < 0)))
    result.compare("amplification needed to restore the MTF over 0.05-0.5 cycles/px, rms of 1/MTF",
                   "greater amplification for larger N", " < ".join(f"{value:.3g}" for value in required_gains),
                   "strictly increasing", bool(np.all(np.diff(required_gains) > 0)))
    result.compare("RMS error of the deblurred stationary head against the reference (radiance)",
                   "worse noise and artifacts for larger d", " < ".join(f"{value:.3g}" for value in errors),
                   "strictly increasing", bool(np.all(np.diff(errors) > 0)))
    result.tables.append(Table(f"PSF length, contrast and noise gain (T = {_EXPOSURE_S * 1e3:g} ms, N_s = {_N_SEGMENTS}, "
                               f"{_ITERATIONS} RL iterations)",
                               ("d", "paper N", "best-fit N", "mean MTF model", "mean MTF path",
                                "needed gain (rms 1/MTF)", "capture noise", "deblurred noise", "RL noise gain",
                                "RMSE vs reference"), tuple(rows)))
    result.summary += [
        f"Parabolic motion along x with T = {_EXPOSURE_S * 1e3:g} ms and N_s = {_N_SEGMENTS} (the paper does not give "
        "N_s for Fig. 8; 20 is its value in section 5.1), simulated with the firmware in the loop. The best-fit N is "
        "the least-squares fit of the sampled 1/sqrt model to the static PSF of the simulated path.",
        "The stationary head is captured twice through each path with independent CCD noise and deblurred with "
        f"Richardson-Lucy ({_ITERATIONS} iterations, `boundary='valid'`) and the fitted PSF. Noise amplification is "
        "the standard deviation of the difference of the two deblurred images over that of the two captures. At a "
        "fixed iteration count RL restores less of a longer PSF's spectrum, so that measured gain can fall with d; "
        "the amplification the paper refers to, the one *needed* to restore contrast, is the rms of 1/MTF over the "
        "band, and the image-quality consequence is the deblurred head's RMS error against the stationary "
        "reference (aligned by the best integer shift along x: lens motion adds a global shift).",
    ]
    result.settings = {"exposure_s": _EXPOSURE_S, "n_segments": _N_SEGMENTS, "iterations": _ITERATIONS,
                       "shape": list(shape), "path": "hil", "mtf_band_cycles_per_px": list(_BAND)}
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
        "reference); the insets show the contrast loss and noise growth with d."))
