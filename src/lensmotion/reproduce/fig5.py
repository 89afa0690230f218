"""Fig. 5: a stationary textured object captured through parabolic motion, deblurred with Richardson-Lucy, beside the
stationary-lens reference.

As in the paper, the PSF is the one calibrated off-line from the Fig. 6 bar pair (d = 250, N_s = 14, T = 300 ms);
the object (the head scene, held still) is then captured through a fresh run of the same program, both with the
firmware-in-the-loop lens path and the CCD model, and deblurred with that PSF. Quality is measured against the
reference after aligning by the best integer shift (lens motion adds a global shift).
"""

from __future__ import annotations

import numpy as np
from skimage.metrics import structural_similarity

from lensmotion import designers
from lensmotion.calibrate import fit_sqrt_psf
from lensmotion.capture import capture
from lensmotion.psf import sqrt_psf
from lensmotion.reproduce.base import ExperimentResult, Table
from lensmotion.reproduce.common import best_shift_x, derived_seed, dn_to_radiance, lens_path, n_row_basis, show_image
from lensmotion.reproduce.fig6 import bar_pair
from lensmotion.restoration import richardson_lucy
from lensmotion.scenes import head_scene

TITLE = "Fig. 5: stationary object through parabolic motion, deblurred with Richardson-Lucy, beside the reference"

_EXPOSURE_S = 0.3
_DISPLACEMENT = 250.0
_N_SEGMENTS = 14
_ITERATIONS = 50


def run(context):
    """Calibrate on the bar pair, capture the still head, deblur, and compare with the reference."""
    result = ExperimentResult("fig5", TITLE)
    optics = context.optics
    bar_shape = (48, 512) if context.quick else (256, 1024)
    _, bar_reference, bar_moving = bar_pair(context, bar_shape, _DISPLACEMENT, _N_SEGMENTS, experiment="fig5")
    calibration = fit_sqrt_psf(bar_reference, bar_moving, n_range=(8, 160))
    shape = (160, 256) if context.quick else (540, 720)
    scene = head_scene(shape, velocity_px_per_s=(0.0, 0.0))
    reference = dn_to_radiance(capture(scene, lens_path(designers.hold(_EXPOSURE_S), "ideal", None), optics=optics,
                                       workers=2, rng=derived_seed(context, experiment="fig5", what="reference")))
    program = designers.parabolic(_EXPOSURE_S, _DISPLACEMENT, _N_SEGMENTS)
    moving = dn_to_radiance(capture(scene, lens_path(program, "hil", derived_seed(context, experiment="fig5",
                                                                                   what="lens")),
                                    optics=optics, workers=2, rng=derived_seed(context, experiment="fig5", what="cap")))
    deblurred = richardson_lucy(moving.astype(np.float32), sqrt_psf(int(calibration.n_px)), _ITERATIONS,
                                workers=2).astype(np.float64)
    reach = int(calibration.n_px + abs(calibration.shift_px[0])) + 4
    core = (slice(4, shape[0] - 4), slice(reach, shape[1] - reach))
    rows = []
    scores = {}
    for name, image in (("motion capture", moving), ("deblurred", deblurred)):
        error, shift = best_shift_x(image, reference, core, reach - 1)
        aligned = image[core[0], core[1].start + shift:core[1].stop + shift]
        ssim = float(structural_similarity(aligned, reference[core], data_range=float(np.ptp(reference[core]))))
        scores[name] = (error, ssim)
        rows.append((name, shift, error, ssim))
    result.compare("SSIM to the reference: deblurred vs motion capture", "deblurred quality good",
                   f"{scores['deblurred'][1]:.3f} vs {scores['motion capture'][1]:.3f}", "deblurred higher",
                   scores["deblurred"][1] > scores["motion capture"][1], basis="prediction",
                   why="the deblurring's outcome on a separate HIL run; nothing was tuned to it")
    result.compare("SSIM of the deblurred image to the reference", "reconstructed image quality is good",
                   scores["deblurred"][1], "> 0.8", scores["deblurred"][1] > 0.8, basis="prediction",
                   why="the deblurring's outcome; the 0.8 bar is ours, the paper gives no number")
    result.compare_relative("N of the PSF used (calibrated on the Fig. 6 bar pair, px)", 44, calibration.n_px, 0.10,
                            **n_row_basis(context, calibration_pair=True))
    result.tables.append(Table("Quality against the stationary-lens reference (aligned by the best integer shift)",
                               ("image", "shift (px)", "RMS error (radiance)", "SSIM"), tuple(rows)))
    result.summary += [
        f"PSF: best-fit 1/sqrt with N = {calibration.n_px} from the Fig. 6 bar pair (d = {_DISPLACEMENT:g}, "
        f"N_s = {_N_SEGMENTS}, T = {_EXPOSURE_S * 1e3:g} ms), as the paper calibrates off-line and reuses the PSF. "
        f"The still head is captured through a separate HIL run of the program and deblurred with Richardson-Lucy "
        f"({_ITERATIONS} iterations, `boundary='valid'`). SSIM is scikit-image's `structural_similarity`.",
    ]
    result.settings = {"exposure_s": _EXPOSURE_S, "displacement_positions": _DISPLACEMENT, "n_segments": _N_SEGMENTS,
                       "iterations": _ITERATIONS, "shape": list(shape), "path": "hil"}
    from matplotlib.figure import Figure

    figure = Figure(figsize=(12, 3.6), layout="constrained")
    axes = figure.subplots(1, 3)
    vmax = float(np.percentile(reference, 99.5))
    show_image(axes[0], moving, "parabolic lens motion (simulated)", vmax=vmax)
    show_image(axes[1], deblurred, f"deblurred (RL, N = {calibration.n_px})", vmax=vmax)
    show_image(axes[2], reference, "reference, stationary lens", vmax=vmax)
    result.figures.append(context.save_figure(
        figure, "fig5_deblur.png", "Fig. 5 reproduced: motion-invariant capture of a stationary object (left), "
        "deblurred with the calibrated PSF (centre), reference without lens motion (right)."))
    return result
