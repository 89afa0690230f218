"""Fig. 6: scan-line of a bright bar through a stationary lens, through parabolic motion (d = 250, N_s = 14), and
the stationary image synthetically blurred with the best-fit 1/sqrt PSF (paper: N = 44).

Both captures use the firmware-in-the-loop lens path and the CCD model. The PSF is calibrated from the image pair
with :func:`lensmotion.calibrate.fit_sqrt_psf` (N, the sub-pixel global shift the paper removed by hand, gain and
offset); the agreement of measured and synthetic profiles is their RMS difference over the bar feature,
relative to the bar's contrast in the motion capture.
"""

from __future__ import annotations

import numpy as np

from lensmotion import designers
from lensmotion.calibrate import fit_sqrt_psf
from lensmotion.capture import capture
from lensmotion.reproduce.base import ExperimentResult
from lensmotion.reproduce.common import derived_seed, dn_to_radiance, lens_path, n_row_basis, synthetic_blur
from lensmotion.scenes import bar_scene

TITLE = "Fig. 6: bar scan-line, stationary vs parabolic (d = 250, N_s = 14) vs the best-fit 1/sqrt blur"

_EXPOSURE_S = 0.3
_DISPLACEMENT = 250.0
_N_SEGMENTS = 14
_PAPER_N = 44


def bar_pair(context, shape, displacement_positions, n_segments, *, experiment):
    """Stationary and parabolic HIL captures of the bar scene, as radiance, with the bar's rows and columns."""
    scene = bar_scene(shape)
    hold = designers.hold(_EXPOSURE_S)
    moving = designers.parabolic(_EXPOSURE_S, displacement_positions, n_segments)
    reference = capture(scene, lens_path(hold, "hil", derived_seed(context, experiment=experiment, what="hold")),
                        optics=context.optics, workers=2, rng=derived_seed(context, experiment=experiment, what="ref"))
    motion = capture(scene, lens_path(moving, "hil", derived_seed(context, experiment=experiment, what="lens")),
                     optics=context.optics, workers=2, rng=derived_seed(context, experiment=experiment, what="cap"))
    return scene, dn_to_radiance(reference), dn_to_radiance(motion)


def run(context):
    """Calibrate N from the bar pair and compare the scan-lines."""
    result = ExperimentResult("fig6", TITLE)
    shape = (48, 512) if context.quick else (256, 1024)
    scene, reference, moving = bar_pair(context, shape, _DISPLACEMENT, _N_SEGMENTS, experiment="fig6")
    calibration = fit_sqrt_psf(reference, moving, n_range=(8, 160))
    synthetic = synthetic_blur(reference, calibration)
    bar_rows = slice(*scene.metadata["bar_rows"])
    bar_cols = scene.metadata["bar_cols"]
    lines = {name: image[bar_rows].mean(axis=0) for name, image in
             (("stationary", reference), ("parabolic", moving), ("synthetic", synthetic))}
    reach = int(calibration.n_px + abs(calibration.shift_px[0]) + 20)
    feature = slice(max(0, bar_cols[0] - reach), min(shape[1], bar_cols[1] + reach))
    difference = lines["parabolic"][feature] - lines["synthetic"][feature]
    contrast = float(np.ptp(lines["parabolic"][feature]))
    relative = float(np.sqrt(np.mean(difference**2)) / contrast)
    result.compare_relative(f"best-fit N at d={_DISPLACEMENT:g}, N_s={_N_SEGMENTS} (px), calibrated from the image pair",
                            _PAPER_N, calibration.n_px, 0.10, **n_row_basis(context, calibration_pair=True))
    result.compare("RMS(parabolic - synthetic scan-line) / bar contrast", "good agreement", relative, "< 0.03",
                   relative < 0.03, basis="prediction",
                   why="how well eq. 2 fits the simulated lens's blur; nothing was fitted to the paper's scan-lines")
    result.compare("R^2 of the calibration fit (whole image)", "good agreement", calibration.r_squared, "> 0.99",
                   calibration.r_squared > 0.99, basis="prediction",
                   why="the fit's quality on the simulated pair; nothing was set from it")
    result.summary += [
        f"A bright bar on a dark background is captured through a stationary lens and through the parabola with "
        f"d = {_DISPLACEMENT:g}, N_s = {_N_SEGMENTS}, T = {_EXPOSURE_S * 1e3:g} ms, both with the simulated lens "
        "(firmware in the loop) and the CCD model. `calibrate.fit_sqrt_psf` finds N, the sub-pixel global shift "
        f"(here {calibration.shift_px[0]:.2f} px; the paper removed it by manual feature identification), and a "
        "gain/offset. The synthetic profile is the stationary image blurred with that PSF.",
        f"g d = {context.optics.px_per_position * _DISPLACEMENT:.1f} px is the ideal PSF length for this optics.",
    ]
    result.settings = {"exposure_s": _EXPOSURE_S, "displacement_positions": _DISPLACEMENT, "n_segments": _N_SEGMENTS,
                       "shape": list(shape), "path": "hil", "calibration": {k: v for k, v in calibration.to_dict().items()
                                                                            if k not in ("kernel", "metadata")}}
    _figure(context, result, lines, feature, calibration)
    return result


def _figure(context, result, lines, feature, calibration):
    from matplotlib.figure import Figure

    figure = Figure(figsize=(8, 4), layout="constrained")
    axes = figure.add_subplot()
    columns = np.arange(len(lines["stationary"]))[feature]
    axes.plot(columns, lines["stationary"][feature], color="tab:blue", label="stationary lens")
    axes.plot(columns, lines["parabolic"][feature], color="tab:green", label="parabolic lens motion (simulated)")
    axes.plot(columns, lines["synthetic"][feature], "--", color="magenta",
              label=f"stationary blurred with 1/sqrt PSF, N = {calibration.n_px}")
    axes.set_xlabel("column (px)")
    axes.set_ylabel("radiance (relative to full scale)")
    axes.legend(fontsize=8)
    axes.set_title("Fig. 6: bar scan-line")
    result.figures.append(context.save_figure(
        figure, "fig6_scanline.png", "Scan-lines of the bar: stationary lens (blue), parabolic motion d = 250, "
        "N_s = 14 (green), and the stationary image synthetically blurred with the best-fit PSF (dashed magenta)."))
