"""Fig. 9: cross-screen emulation by a '+' lens path during 10% of the exposure, beside an optical cross-screen filter.

The lens traces '+' arms out and back during 10% of the exposure and rests for the other 90% (paper, section 6),
simulated with the firmware in the loop. The optical filter (a PROMASTER Cross Screen 4 in the paper) is modelled
from its physics, as a static PSF applied to the whole scene in front of a stationary lens:

- **Streaks.** The filter is glass etched with two orthogonal sets of fine lines. Each set diffracts light into
  a fan perpendicular to its lines; for broadband light and irregular etched lines the orders overlap into a
  continuous streak whose intensity per pixel along the arm follows the angular spectrum of the line profile.
  With order efficiencies falling as m^-beta the overlapping orders give a density ~ r^-beta at distance r from
  the source; the default beta = 1 gives the 1/r fall-off of a line profile with a 1/f spectrum. The streak
  ends at ``length_px`` (default 600 px, 22 mrad at f = 200 mm: etched features of about 25 um), far beyond the
  emulation's arms.
- **Strength.** The streak fraction is set so that the streaks next to a highlight look alike in both images
  "under the same illumination": the filter's streak light within the emulation's arm length (r = 1..arm) equals
  the emulation's arm light (10% of the exposure over four arms), so its mean streak brightness over the arm
  length next to the highlight is the same. Because the 1/r streak goes on far beyond the arm, the filter as a
  whole then puts more light into its streaks (about 20% for 18-px arms) than the lens motion (10%).
- **Scatter.** The etched surface scatters a few percent of the light (default 3%) into a broad veiling halo,
  modelled by a heavy-tailed surface-scatter profile (1 + (r / w)^2)^(-3/2) (w = 30 px), cut at the streak length.

All of these are engineering estimates (the filter's datasheet gives none of them) and are parameters of
:func:`cross_filter_kernel`. Both captures go through the same CCD model. The mid-tone comparison uses the text
region: Michelson contrast (99th and 1st percentiles) and mean squared gradient, each relative to a plain
stationary-lens capture.
"""

from __future__ import annotations

import numpy as np

from lensmotion import designers
from lensmotion.capture import apply_psf, capture
from lensmotion.psf import PathPSF, path_psf
from lensmotion.reproduce.base import ExperimentResult, Table
from lensmotion.reproduce.common import derived_seed, dn_to_radiance, lens_path, show_image
from lensmotion.scenes import Scene, night_scene, render_text

TITLE = "Fig. 9: cross-screen emulation with a '+' lens path vs a physical optical cross-screen filter model"

_EXPOSURE_S = 0.5
_ARM_POSITIONS = 100.0
_FRACTION = 0.1
#: Filter model defaults (engineering estimates): streak fall-off exponent, streak length (px), share of the
#: light scattered into the halo and the halo's width (px).
_FALLOFF_EXPONENT = 1.0
_STREAK_LENGTH_PX = 600
_SCATTER_FRACTION = 0.03
_SCATTER_WIDTH_PX = 30.0


def streak_profile(length_px, falloff_exponent=_FALLOFF_EXPONENT):
    """Light along one streak arm at r = 1..length_px px from the source, density ~ r^-beta, summing to 1.

    Parameters
    ----------
    length_px : int
        Streak length (px), >= 1.
    falloff_exponent : float, optional
        beta >= 0 (default 1: the 1/r fall-off).

    Returns
    -------
    ndarray, shape (length_px,)
        Share of the arm's light at r = 1, 2, ..., length_px.
    """
    length_px = int(length_px)
    if length_px < 1 or not np.isfinite(falloff_exponent) or falloff_exponent < 0:
        raise ValueError(f"length_px must be >= 1 and falloff_exponent >= 0, got {length_px}, {falloff_exponent}")
    density = np.arange(1, length_px + 1, dtype=float) ** -float(falloff_exponent)
    return density / density.sum()


def matched_streak_fraction(arm_px, emulation_fraction=_FRACTION, *, length_px=_STREAK_LENGTH_PX,
                            falloff_exponent=_FALLOFF_EXPONENT):
    """The filter's streak fraction whose light within ``arm_px`` of the source equals the emulation's arm light.

    Equal light over r = 1..arm_px on each arm means equal mean streak brightness over the emulation's arm
    length next to a highlight: ``fraction * share(r <= arm_px) = emulation_fraction``.

    Returns
    -------
    float
        Share of all light in the filter's four streaks.
    """
    arm_px = int(arm_px)
    if not 1 <= arm_px <= int(length_px):
        raise ValueError(f"arm_px must lie in 1..length_px ({length_px}), got {arm_px}")
    near = float(streak_profile(length_px, falloff_exponent)[:arm_px].sum())
    return float(emulation_fraction) / near


def cross_filter_kernel(streak_fraction, *, length_px=_STREAK_LENGTH_PX, falloff_exponent=_FALLOFF_EXPONENT,
                        scatter_fraction=_SCATTER_FRACTION, scatter_width_px=_SCATTER_WIDTH_PX):
    """PSF of the optical cross-screen filter: a sharp core, four r^-beta streaks and a broad scatter halo.

    Parameters
    ----------
    streak_fraction : float
        Share of the light in the four streaks together (each arm a quarter).
    length_px : int, optional
        Streak length (px); the kernel is ``2 length_px + 1`` square.
    falloff_exponent : float, optional
        Streak density ~ r^-beta.
    scatter_fraction : float, optional
        Share of the light in the halo.
    scatter_width_px : float, optional
        Halo width w of (1 + (r / w)^2)^(-3/2), cut at r = length_px.

    Returns
    -------
    ndarray, shape (2 length_px + 1, 2 length_px + 1)
        Sums to 1; the centre tap is the origin and holds ``1 - streak_fraction - scatter_fraction``.
    """
    if not (streak_fraction >= 0 and scatter_fraction >= 0 and streak_fraction + scatter_fraction < 1):
        raise ValueError(f"streak_fraction and scatter_fraction must be >= 0 with a sum below 1, got "
                         f"{streak_fraction}, {scatter_fraction}")
    if not scatter_width_px > 0:
        raise ValueError(f"scatter_width_px must be > 0, got {scatter_width_px}")
    length = int(length_px)
    arm = 0.25 * streak_fraction * streak_profile(length, falloff_exponent)
    size = 2 * length + 1
    rows, cols = np.indices((size, size)) - length
    radius = np.hypot(rows, cols)
    halo = (1.0 + (radius / float(scatter_width_px)) ** 2) ** -1.5
    halo[radius > length] = 0.0
    kernel = scatter_fraction * halo / halo.sum()
    kernel[length, length + 1:] += arm
    kernel[length, :length] += arm[::-1]
    kernel[length + 1:, length] += arm
    kernel[:length, length] += arm[::-1]
    kernel[length, length] += 1.0 - streak_fraction - scatter_fraction
    return kernel


def _arm_light(kernel, origin_rc, arm_px):
    """Light on the four arms (3 px wide) at 2 < r <= arm_px from the origin."""
    r0, c0 = (int(round(v)) for v in origin_rc)
    total = 0.0
    for sign in (-1, 1):
        near, far = sorted((c0 + sign * 3, c0 + sign * arm_px))
        total += kernel[max(0, r0 - 1):r0 + 2, max(0, near):far + 1].sum()
        near, far = sorted((r0 + sign * 3, r0 + sign * arm_px))
        total += kernel[max(0, near):far + 1, max(0, c0 - 1):c0 + 2].sum()
    return float(total)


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
    streak_fraction = matched_streak_fraction(arm_px)
    kernel = cross_filter_kernel(streak_fraction)
    filter_psf = PathPSF(kernel, (float(_STREAK_LENGTH_PX), float(_STREAK_LENGTH_PX)))
    filter_settings = {"streak_fraction": streak_fraction, "falloff_exponent": _FALLOFF_EXPONENT,
                       "streak_length_px": _STREAK_LENGTH_PX, "scatter_fraction": _SCATTER_FRACTION,
                       "scatter_width_px": _SCATTER_WIDTH_PX, "matched_arm_px": arm_px}
    filtered = Scene(apply_psf(scene.background, filter_psf, workers=2), (), "night+cross-filter",
                     dict(scene.metadata, cross_filter=filter_settings))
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
    lens_arms = _arm_light(lens_psf.kernel, lens_psf.origin_rc, arm_px)
    filter_arms = _arm_light(kernel, filter_psf.origin_rc, arm_px)
    result.compare("streaks next to a highlight: light on the arms at 3 px .. arm length, lens motion / filter",
                   "similar streaks under the same illumination", lens_arms / filter_arms, "0.5 .. 1.5 (same order)",
                   0.5 <= lens_arms / filter_arms <= 1.5)
    filter_core = 1.0 - streak_fraction - _SCATTER_FRACTION
    far_light = streak_fraction - _FRACTION + _SCATTER_FRACTION
    highlight = np.array(scene.metadata["lamps_rc"][0])
    result.tables.append(Table("Text-region mid-tone measures (relative to the stationary-lens capture)",
                               ("capture", "Michelson contrast", "contrast / stationary", "gradient energy / stationary"),
                               tuple(rows)))
    result.tables.append(Table("Where the light goes (share of a point's light)",
                               ("capture", "sharp core", "arms up to the emulation's length", "beyond: streaks and halo"),
                               (("lens motion '+' (ideal path)", 1 - _FRACTION, _FRACTION, 0.0),
                                ("optical filter model", filter_core, _FRACTION, far_light))))
    sharper = lens_contrast > filter_contrast and lens_energy > filter_energy
    result.summary += [
        f"Exposure T = {_EXPOSURE_S * 1e3:g} ms (the paper gives neither T nor the arm length); arms of "
        f"{_ARM_POSITIONS:g} positions ({arm_px} px); the '+' is traced during {_FRACTION:.0%} of the exposure with "
        f"the firmware in the loop, so the arms come out rounded and a little short (theory reference 3.10): "
        f"{peak:.1%} of the light falls on the rest pixel (ideal {1 - _FRACTION:.0%}), because the element rings "
        "for a few ms on its return to the centre and sits with a sub-pixel jitter.",
        "The optical filter is modelled from its physics (module docstring): an etched cross grating whose "
        f"streaks are overlapping broadband diffraction orders with density ~ r^-{_FALLOFF_EXPONENT:g} out to "
        f"{_STREAK_LENGTH_PX} px, plus {_SCATTER_FRACTION:.0%} surface scatter in a (1 + (r/w)^2)^(-3/2) halo "
        f"(w = {_SCATTER_WIDTH_PX:g} px), applied to the whole scene (mirrored at the frame edges). The streak "
        f"strength is matched so that the filter's streak light within the emulation's {arm_px}-px arm length "
        f"equals the emulation's {_FRACTION:.0%}: equal streak brightness next to a highlight. The 1/r streak "
        f"carries on beyond the arm, so the filter puts {streak_fraction:.1%} of every point's light into its "
        f"streaks and {filter_core:.1%} stays in the sharp core, against {1 - _FRACTION:.0%} for the lens motion; "
        f"the other {far_light:.1%} lands tens to hundreds of pixels away as a veil over mid-tones.",
        ("Outcome: the lens-motion capture has the higher text contrast and gradient energy, the paper's "
         "observation; the physical reason in this model is that the filter must spend more light on its long "
         "streaks and scatter to give the same near-highlight streaks, and that light veils the text, whereas the "
         "lens keeps 90% of each point sharp and puts the rest within the arm length."
         if sharper else
         "Outcome: the lens-motion capture is not sharper on both measures in this model (see the table); the "
         "veil of the filter's long streaks and scatter does not outweigh the lens path's ringing and rest "
         "jitter here. This is reported as it comes out."),
    ]
    result.settings = {"exposure_s": _EXPOSURE_S, "arm_length_positions": _ARM_POSITIONS, "fraction": _FRACTION,
                       "filter": filter_settings, "shape": list(shape), "path": "hil",
                       "text_box_rc": [[box[0].start, box[0].stop], [box[1].start, box[1].stop]]}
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
        "exposure (centre, simulated lens) and through the physical cross-screen filter model (right); insets: a "
        "highlight (streaks) and the text (mid-tone contrast)."))
