"""Fig. 9: cross-screen emulation by a '+' lens path during 10% of the exposure, beside an optical cross-screen filter.

The lens traces '+' arms out and back during 10% of the exposure and rests for the other 90% (paper, section 6),
simulated with the firmware in the loop. The optical filter is modelled as the brief and theory reference 3.10
describe it: a static cross-shaped kernel with the same energy split (90% in the centre, 10% spread uniformly
over four arms of the emulation's nominal arm length) applied to the whole scene in front of a stationary lens.
Both captures go through the same CCD model. The mid-tone comparison uses the text region: Michelson contrast
(99th and 1st percentiles) and mean squared gradient, each relative to a plain stationary-lens capture.
"""

from __future__ import annotations

import numpy as np
import scipy.signal

from lensmotion import designers
from lensmotion.capture import capture
from lensmotion.psf import path_psf
from lensmotion.reproduce.base import ExperimentResult, Table
from lensmotion.reproduce.common import derived_seed, dn_to_radiance, lens_path, show_image
from lensmotion.scenes import Scene, night_scene, render_text

TITLE = "Fig. 9: cross-screen emulation with a '+' lens path vs an optical cross-screen filter"

_EXPOSURE_S = 0.5
_ARM_POSITIONS = 100.0
_FRACTION = 0.1


def cross_filter_kernel(arm_px, streak_fraction=_FRACTION):
    """Static cross-screen kernel: ``1 - streak_fraction`` at the centre, the rest uniform over four arms.

    Parameters
    ----------
    arm_px : int
        Length of each arm (pixels), >= 1.
    streak_fraction : float, optional
        Share of the light in the arms (default 0.1).

    Returns
    -------
    ndarray, shape (2 arm_px + 1, 2 arm_px + 1)
        Sums to 1; the centre tap is the origin.
    """
    arm_px = int(arm_px)
    if arm_px < 1 or not 0 <= streak_fraction < 1:
        raise ValueError(f"arm_px must be >= 1 and streak_fraction in [0, 1), got {arm_px}, {streak_fraction}")
    size = 2 * arm_px + 1
    kernel = np.zeros((size, size))
    kernel[arm_px, :] = kernel[:, arm_px] = streak_fraction / (4 * arm_px)
    kernel[arm_px, arm_px] = 1.0 - streak_fraction
    return kernel


def _text_box(scene, shape):
    meta = scene.metadata
    mask = render_text(meta["text"], shape, height_px=meta["text_height_px"], position_rc=(0.8, 0.5))
    rows = np.flatnonzero(mask.max(axis=1) > 0.5)
    cols = np.flatnonzero(mask.max(axis=0) > 0.5)
    pad = 2
    return (slice(max(0, rows[0] - pad), rows[-1] + pad + 1), slice(max(0, cols[0] - pad), cols[-1] + pad + 1))


def _mid_tone(image, box):
    region = image[box]
    low, high = np.percentile(region, (1, 99))
    gy, gx = np.gradient(region)
    return float((high - low) / (high + low)), float(np.mean(gx**2 + gy**2))


def run(context):
    """Capture the night scene three ways and compare mid-tone contrast in the text region."""
    result = ExperimentResult("fig9", TITLE)
    optics = context.optics
    shape = (240, 480) if context.quick else (812, 1218)
    scene = night_scene(shape)
    box = _text_box(scene, shape)
    program = designers.cross(_EXPOSURE_S, _ARM_POSITIONS, fraction=_FRACTION)
    path = lens_path(program, "hil", derived_seed(context, experiment="fig9", what="lens"))
    hold_path = lens_path(designers.hold(_EXPOSURE_S), "ideal", None)
    arm_px = max(1, int(round(abs(float(optics.positions_to_px(_ARM_POSITIONS))))))
    kernel = cross_filter_kernel(arm_px)
    filtered = Scene(scipy.signal.fftconvolve(scene.background, kernel, mode="same"), (), "night+cross-filter",
                     dict(scene.metadata, cross_filter={"arm_px": arm_px, "streak_fraction": _FRACTION}))
    images = {
        "stationary lens": dn_to_radiance(capture(scene, hold_path, optics=optics, workers=2,
                                                  rng=derived_seed(context, experiment="fig9", what="plain"))),
        "lens motion '+'": dn_to_radiance(capture(scene, path, optics=optics, workers=2,
                                                  rng=derived_seed(context, experiment="fig9", what="lens-capture"))),
        "optical filter": dn_to_radiance(capture(filtered, hold_path, optics=optics, workers=2,
                                                 rng=derived_seed(context, experiment="fig9", what="filter"))),
    }
    measures = {name: _mid_tone(image, box) for name, image in images.items()}
    plain_contrast, plain_energy = measures["stationary lens"]
    rows = [(name, contrast, contrast / plain_contrast, energy / plain_energy)
            for name, (contrast, energy) in measures.items()]
    lens_contrast, lens_energy = measures["lens motion '+'"]
    filter_contrast, filter_energy = measures["optical filter"]
    result.compare("Michelson contrast of the text region, lens motion / optical filter",
                   "lens motion sharper (higher mid-tone contrast)", lens_contrast / filter_contrast, "> 1",
                   lens_contrast > filter_contrast)
    result.compare("gradient energy of the text region, lens motion / optical filter",
                   "lens motion sharper", lens_energy / filter_energy, "> 1", lens_energy > filter_energy)
    lens_psf = path_psf(path.times_s, path.positions, optics=optics)
    centre = tuple(int(round(v)) for v in lens_psf.origin_rc)
    core = float(lens_psf.kernel[max(0, centre[0] - 1):centre[0] + 2, max(0, centre[1] - 1):centre[1] + 2].sum())
    peak = float(lens_psf.kernel.max())
    result.compare("share of the light within 1 px of the rest point (simulated '+' path)", 1 - _FRACTION, core,
                   "within 0.03", abs(core - (1 - _FRACTION)) <= 0.03)
    outer = float(1.0 - lens_psf.kernel[max(0, centre[0] - 2):centre[0] + 3, max(0, centre[1] - 2):centre[1] + 3].sum())
    result.compare("highlights streaked in both: light in the arms beyond 2 px, lens motion / filter", 1.0,
                   outer / _FRACTION, "0.5 .. 1.5 (same order)", 0.5 <= outer / _FRACTION <= 1.5)
    highlight = np.array(scene.metadata["lamps_rc"][0])
    result.tables.append(Table("Text-region mid-tone measures (relative to the stationary-lens capture)",
                               ("capture", "Michelson contrast", "contrast / stationary", "gradient energy / stationary"),
                               tuple(rows)))
    result.summary += [
        f"Exposure T = {_EXPOSURE_S * 1e3:g} ms (the paper gives neither T nor the arm length); arms of "
        f"{_ARM_POSITIONS:g} positions ({arm_px} px); the '+' is traced during {_FRACTION:.0%} of the exposure with "
        "the firmware in the loop, so the arms come out rounded and a little short (theory reference 3.10).",
        "The optical filter is a static cross kernel with the same 90/10 energy split and the emulation's nominal "
        "arm length, applied to the whole scene. In this linear image model the two kernels share the 90/10 split, "
        "so the mid-tone difference comes only from how the simulated lens deviates from the ideal path: "
        f"{peak:.1%} of the light falls on the rest pixel (ideal {1 - _FRACTION:.0%}), because the element rings "
        "for a few ms on its return to the centre and sits with a sub-pixel jitter, spreading light into the "
        "neighbouring pixels. Where the lens motion comes out less sharp than the filter, that is the reason; the "
        "paper's sharper lens-motion mid-tones with a real filter point to what this filter model leaves out (the "
        "filter glass's scatter and flare).",
    ]
    result.settings = {"exposure_s": _EXPOSURE_S, "arm_length_positions": _ARM_POSITIONS, "fraction": _FRACTION,
                       "shape": list(shape), "path": "hil", "text_box_rc": [[box[0].start, box[0].stop],
                                                                           [box[1].start, box[1].stop]]}
    _figure(context, result, images, box, highlight, arm_px)
    return result


def _figure(context, result, images, box, highlight, arm_px):
    from matplotlib.figure import Figure

    figure = Figure(figsize=(13, 7), layout="constrained")
    grid = figure.subplots(3, 3, height_ratios=(3, 1.2, 1.2))
    half = 3 * arm_px
    r, c = int(highlight[0]), int(highlight[1])
    for column, (name, image) in enumerate(images.items()):
        show_image(grid[0, column], image, name, vmax=1.0)
        rows = slice(max(0, r - half), r + half)
        cols = slice(max(0, c - half), c + half)
        show_image(grid[1, column], image[rows, cols], "highlight", vmax=0.3)
        show_image(grid[2, column], image[box], "text", vmax=0.7)
    result.figures.append(context.save_figure(
        figure, "fig9_cross_screen.png",
        "Fig. 9 reproduced: night scene through a stationary lens (left), with the '+' lens path during 10% of the "
        "exposure (centre, simulated lens) and through a simulated optical cross-screen filter (right); insets: a "
        "highlight (streaks) and the text (mid-tone contrast)."))
