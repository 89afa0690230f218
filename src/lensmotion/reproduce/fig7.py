"""Fig. 7: a head moving at about 0.3 m/s captured with d = 1000, N_s = 20 at T = 300, 400, 500 ms; invariance holds
at 300 and 400 ms and fails at 500 ms.

The subject's image velocity follows from the optics (default f = 200 mm, Z = 5.6 m: 0.3 m/s is about 1500 px/s,
between eq. 3's v_max at 500 ms and at 400 ms). Each capture uses the firmware-in-the-loop path. The PSF on the
moving head and on the static background are the capture's own kernels (the simulated truth). Invariance is
judged on the head's kernel against the static one by the shift-minimised L1 distance: inside the invariance range
it equals |v| / v_max < 1 (theory reference 1.2: the kernel is the static one with mass r moved into a longer
tail), outside the vertex is gone and the distance exceeds 1. The best-fit 1/sqrt length of the head's kernel is reported beside the
static N (paper: 178). The captures are deblurred with the static PSF (Richardson-Lucy), as the paper does.
"""

from __future__ import annotations

import numpy as np

from lensmotion import designers
from lensmotion.capture import capture
from lensmotion.invariance import invariance_distance
from lensmotion.psf import sqrt_psf
from lensmotion.reproduce.base import ExperimentResult, Table
from lensmotion.reproduce.common import derived_seed, dn_to_radiance, lens_path, show_image
from lensmotion.reproduce.fitting import fit_sqrt_length
from lensmotion.restoration import richardson_lucy
from lensmotion.scenes import head_scene

TITLE = "Fig. 7: head at ~0.3 m/s, T = 300/400/500 ms, d = 1000, N_s = 20: invariance holds, then fails"

_EXPOSURES_S = (0.3, 0.4, 0.5)
_PAPER_INVARIANT = {0.3: True, 0.4: True, 0.5: False}
_DISPLACEMENT = 1000.0
_N_SEGMENTS = 20
_SPEED_M_PER_S = 0.3
_PAPER_STATIC_N = 178
_L1_MAX = 1.0
_ITERATIONS = 30


def run(context):
    """Capture the moving head at three exposures, measure the kernels, deblur with the static PSF."""
    result = ExperimentResult("fig7", TITLE)
    optics = context.optics
    velocity_px_per_s = float(optics.object_velocity_to_px_per_s(_SPEED_M_PER_S))
    travel_px = int(np.ceil(velocity_px_per_s * max(_EXPOSURES_S)))
    rows = 120 if context.quick else 540
    head_cols = int(round(0.55 * rows * 160 / 190))
    cols = travel_px + head_cols + 2 * int(abs(optics.positions_to_px(_DISPLACEMENT))) + 80
    rows_cols = (rows, cols)
    table_rows = []
    panels = []
    profiles = {}
    for exposure_s in _EXPOSURES_S:
        scene = head_scene(rows_cols, velocity_m_per_s=(_SPEED_M_PER_S, 0.0), optics=optics,
                           head_centre_rc=(rows / 2.0, head_cols / 2.0 + int(abs(optics.positions_to_px(_DISPLACEMENT)))
                                           + 20))
        program = designers.parabolic(exposure_s, _DISPLACEMENT, _N_SEGMENTS)
        path = lens_path(program, "hil", derived_seed(context, experiment="fig7", exposure_s=exposure_s, what="lens"))
        shot = capture(scene, path, optics=optics, workers=2,
                       rng=derived_seed(context, experiment="fig7", exposure_s=exposure_s, what="noise"))
        static, moving = shot.kernels["background"], shot.kernels["head"]
        static_profile, moving_profile = static.profile("x"), moving.profile("x")
        static_fit, moving_fit = fit_sqrt_length(static_profile), fit_sqrt_length(moving_profile)
        peak_ratio = float(moving_profile.max() / static_profile.max())
        l1 = float(invariance_distance(moving, static))
        invariant = l1 < _L1_MAX
        image = dn_to_radiance(shot)
        deblurred = richardson_lucy(image.astype(np.float32), sqrt_psf(static_fit.length_px), _ITERATIONS, workers=2)
        v_max_px = abs(float(optics.positions_to_px(designers.eq3_v_max_positions_per_s(exposure_s, _DISPLACEMENT,
                                                                                      _N_SEGMENTS))))
        table_rows.append((exposure_s * 1e3, v_max_px, velocity_px_per_s, static_fit.length_px, moving_fit.length_px,
                           len(moving_profile), peak_ratio, l1, invariant))
        result.compare(f"motion invariance covers the head at T={exposure_s * 1e3:g} ms (L1 distance of the head's "
                       "kernel from the static kernel)", _PAPER_INVARIANT[exposure_s], l1,
                       f"invariant iff L1 < {_L1_MAX:g} (= |v|/v_max inside the range)",
                       invariant == _PAPER_INVARIANT[exposure_s])
        result.compare_relative(f"static PSF length N at T={exposure_s * 1e3:g} ms (px)", _PAPER_STATIC_N,
                                static_fit.length_px, 0.10)
        panels.append((exposure_s, image, deblurred))
        profiles[exposure_s] = (static_profile, moving_profile)
    ratios = [row[4] / row[3] for row in table_rows]
    result.compare("best-fit N on the head / static N grows with T, and is largest at 500 ms",
                   "500 ms: PSF on the head clearly larger", " < ".join(f"{r:.3g}" for r in ratios),
                   "increasing, last > 2", bool(np.all(np.diff(ratios) > 0) and ratios[-1] > 2))
    result.tables.append(Table(f"Kernels on the moving head ({_SPEED_M_PER_S} m/s = {velocity_px_per_s:.0f} px/s) and "
                               "on the static background",
                               ("T (ms)", "v_max (px/s)", "head velocity (px/s)", "static N", "head best-fit N",
                                "head support (px)", "peak ratio", "L1 to static", "invariant"), tuple(table_rows)))
    result.summary += [
        f"Optics: f = {optics.focal_length_mm:g} mm, Z = {optics.subject_distance_m:g} m, g = {optics.px_per_position} "
        f"px/position, so the paper's ~{_SPEED_M_PER_S} m/s head moves at {velocity_px_per_s:.0f} px/s on the sensor. "
        "The paper gives neither f nor Z; these defaults were chosen so that the head's image velocity lies between "
        "v_max at 500 ms and at 400 ms (eq. 3, theory reference 3.9 item 3), which is where the paper's outcome "
        "follows. With other optics the outcome moves accordingly (see the eq3 experiment).",
        "The head's kernel is the capture's PSF for the head layer (the simulated truth, including the HIL path); "
        "inside the invariance range the relative motion stops once during the exposure and the kernel keeps the "
        "1/sqrt vertex of the static kernel, with a share r = |v|/v_max of its mass moved to a longer tail (support "
        "N(1+r)^2, L1 distance r, theory reference 1.2). Outside, the vertex vanishes, the kernel is a long chirp and "
        "the L1 distance exceeds 1. The paper judged the same thing by eye (the width of the intensity ramp "
        "between neck and background).",
        f"Deblurring uses the static PSF (best-fit N on the stationary background) with Richardson-Lucy "
        f"({_ITERATIONS} iterations); artifacts at the head's occluding contour are expected (the convolution model "
        "does not hold there).",
    ]
    result.settings = {"exposures_s": list(_EXPOSURES_S), "displacement_positions": _DISPLACEMENT,
                       "n_segments": _N_SEGMENTS, "speed_m_per_s": _SPEED_M_PER_S, "shape": list(rows_cols),
                       "path": "hil", "optics": optics.to_dict()}
    _figures(context, result, panels, profiles)
    return result


def _figures(context, result, panels, profiles):
    from matplotlib.figure import Figure

    aspect = panels[0][1].shape[0] / panels[0][1].shape[1]
    figure = Figure(figsize=(13, len(panels) * (6.5 * aspect + 0.4) + 0.3), layout="constrained")
    grid = figure.subplots(len(panels), 2, squeeze=False)
    for row, (exposure_s, image, deblurred) in enumerate(panels):
        vmax = float(np.percentile(image, 99.5))
        show_image(grid[row, 0], image, f"T = {exposure_s * 1e3:g} ms: motion-invariant capture", vmax=vmax)
        show_image(grid[row, 1], deblurred, f"T = {exposure_s * 1e3:g} ms: deblurred with the static PSF", vmax=vmax)
    result.figures.append(context.save_figure(
        figure, "fig7_captures.png", "Fig. 7 reproduced: rows T = 300, 400, 500 ms; left the motion-invariant capture of "
        "the head moving at ~0.3 m/s (simulated lens path), right deblurred with the static PSF."))
    figure = Figure(figsize=(11, 3.4), layout="constrained")
    axes = figure.subplots(1, len(profiles), sharey=True)
    for ax, (exposure_s, (static_profile, moving_profile)) in zip(np.atleast_1d(axes), profiles.items()):
        ax.plot(static_profile, label="static background")
        ax.plot(moving_profile, label="moving head")
        ax.set_yscale("log")
        ax.set_ylim(1e-5, 0.3)
        ax.set_xlabel("displacement bin (px)")
        ax.set_title(f"T = {exposure_s * 1e3:g} ms")
    np.atleast_1d(axes)[0].set_ylabel("PSF weight")
    np.atleast_1d(axes)[0].legend(fontsize=8)
    result.figures.append(context.save_figure(
        figure, "fig7_psfs.png", "PSF on the moving head against the PSF on the static background, per exposure time."))
