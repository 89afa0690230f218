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

Because the contrast verdict rests on these guesses, a sensitivity sweep (:func:`sweep_design`,
:func:`sweep_point`) recomputes it with the scatter fraction against the streak length at 0.5x, 1x and 2x and the
fall-off exponent and the halo width each at 0.5x and 2x, the streak fraction re-matched at every point. The
image through the filter is assembled from its parts (:func:`filter_components`: sharp core, streaks by two 1D
convolutions, halo), which equals the image through :func:`cross_filter_kernel` and keeps the sweep cheap.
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


def halo_kernel(length_px, scatter_width_px=_SCATTER_WIDTH_PX):
    """The filter's scatter halo alone: (1 + (r / w)^2)^(-3/2), cut at r = length_px, summing to 1.

    Parameters
    ----------
    length_px : int
        Cut radius (px); the kernel is ``2 length_px + 1`` square with the origin in its centre.
    scatter_width_px : float, optional
        Halo width w (px), > 0.

    Returns
    -------
    ndarray, shape (2 length_px + 1, 2 length_px + 1)
    """
    if not scatter_width_px > 0:
        raise ValueError(f"scatter_width_px must be > 0, got {scatter_width_px}")
    length = int(length_px)
    size = 2 * length + 1
    rows, cols = np.indices((size, size)) - length
    radius = np.hypot(rows, cols)
    halo = (1.0 + (radius / float(scatter_width_px)) ** 2) ** -1.5
    halo[radius > length] = 0.0
    return halo / halo.sum()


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
    length = int(length_px)
    arm = 0.25 * streak_fraction * streak_profile(length, falloff_exponent)
    kernel = scatter_fraction * halo_kernel(length, scatter_width_px)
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


#: The filter model's guessed constants (the filter's datasheet gives none of them), by keyword of
#: :func:`sweep_point`, with their defaults.
GUESSED_CONSTANTS = {"falloff_exponent": _FALLOFF_EXPONENT, "length_px": _STREAK_LENGTH_PX,
                     "scatter_fraction": _SCATTER_FRACTION, "scatter_width_px": _SCATTER_WIDTH_PX}


def filter_components(image, *, length_px=_STREAK_LENGTH_PX, falloff_exponent=_FALLOFF_EXPONENT,
                      scatter_width_px=_SCATTER_WIDTH_PX, cache=None, workers=2):
    """The image through the filter's streaks alone and through its halo alone, each carrying all the light.

    The filter PSF of :func:`cross_filter_kernel` is ``(1 - s - h) delta + s streaks + h halo``, so the image
    through it is ``(1 - s - h) image + s streaks_image + h halo_image`` (mirrored at the frame edges as
    :func:`lensmotion.capture.apply_psf`). The streaks are two 1D convolutions (along rows and along columns),
    which makes a sweep over the constants cheap; the halo is a 2D one.

    Parameters
    ----------
    image : ndarray, shape (rows, cols)
        Scene radiance.
    length_px : int, optional
        Streak length and halo cut (px).
    falloff_exponent : float, optional
        Streak density ~ r^-beta.
    scatter_width_px : float, optional
        Halo width (px).
    cache : dict, optional
        Blurred images by their constants, filled and reused across calls on the same ``image``.
    workers : int, optional
        FFT threads.

    Returns
    -------
    streaks_image, halo_image : ndarray, shape (rows, cols)
    """
    cache = {} if cache is None else cache
    length = int(length_px)
    streak_key = ("streaks", length, float(falloff_exponent))
    if streak_key not in cache:
        arm = 0.5 * streak_profile(length, falloff_exponent)
        line = np.concatenate([arm[::-1], [0.0], arm])
        across = apply_psf(image, PathPSF(line[None, :], (0.0, float(length))), workers=workers)
        down = apply_psf(image, PathPSF(line[:, None], (float(length), 0.0)), workers=workers)
        cache[streak_key] = 0.5 * (across + down)
    halo_key = ("halo", length, float(scatter_width_px))
    if halo_key not in cache:
        cache[halo_key] = apply_psf(image, PathPSF(halo_kernel(length, scatter_width_px), (float(length),) * 2),
                                    workers=workers)
    return cache[streak_key], cache[halo_key]


def sweep_point(scene, text_box, lens_measures, arm_px, *, optics, seed, length_px=_STREAK_LENGTH_PX,
                falloff_exponent=_FALLOFF_EXPONENT, scatter_fraction=_SCATTER_FRACTION,
                scatter_width_px=_SCATTER_WIDTH_PX, cache=None, workers=2):
    """The scene through the optical filter model with these constants, and the contrast verdict against the lens.

    The filter's streak fraction is matched to the emulation at every point (:func:`matched_streak_fraction`),
    the filtered scene is captured through a stationary lens and the CCD model, and the text region's mid-tone
    measures are set against the lens-motion capture's.

    Parameters
    ----------
    scene : Scene
        The night scene (its background is filtered).
    text_box : tuple of slice
        The text region.
    lens_measures : tuple of float
        ``(Michelson contrast, gradient energy)`` of the lens-motion capture's text region.
    arm_px : int
        The emulation's arm length (px), to which the streaks are matched.
    optics : Optics
        Lens-to-image geometry of the capture.
    seed : int
        Seed of the sensor noise (the same at every point of a sweep, so the points differ only in the filter).
    length_px, falloff_exponent, scatter_fraction, scatter_width_px : optional
        The filter model's guessed constants (:func:`cross_filter_kernel`).
    cache : dict, optional
        Shared by the points of a sweep (:func:`filter_components`).
    workers : int, optional
        FFT threads.

    Returns
    -------
    dict
        ``streak_fraction``, ``core`` (share of the light left sharp), ``contrast`` and ``energy`` (the filter
        capture's text region), ``contrast_ratio`` and ``energy_ratio`` (lens motion / filter), ``holds``
        (``contrast_ratio > 1``: the paper's verdict) and ``image`` (the filter capture, radiance).
    """
    streak_fraction = matched_streak_fraction(arm_px, length_px=length_px, falloff_exponent=falloff_exponent)
    core = 1.0 - streak_fraction - float(scatter_fraction)
    if not (scatter_fraction >= 0 and core > 0):
        raise ValueError(f"the matched streaks ({streak_fraction:.3g}) and the scatter ({scatter_fraction}) leave "
                         "no light in the sharp core")
    streaks, halo = filter_components(scene.background, length_px=length_px, falloff_exponent=falloff_exponent,
                                      scatter_width_px=scatter_width_px, cache=cache, workers=workers)
    filtered = core * scene.background + streak_fraction * streaks + float(scatter_fraction) * halo
    filter_settings = {"streak_fraction": streak_fraction, "falloff_exponent": float(falloff_exponent),
                       "streak_length_px": int(length_px), "scatter_fraction": float(scatter_fraction),
                       "scatter_width_px": float(scatter_width_px), "matched_arm_px": int(arm_px)}
    filtered_scene = Scene(np.maximum(filtered, 0.0), (), "night+cross-filter",
                           dict(scene.metadata, cross_filter=filter_settings))
    hold_path = lens_path(designers.hold(_EXPOSURE_S), "ideal", None)
    image = dn_to_radiance(capture(filtered_scene, hold_path, optics=optics, workers=workers, rng=seed))
    contrast, energy = _mid_tone(image, text_box)
    lens_contrast, lens_energy = lens_measures
    return {"streak_fraction": streak_fraction, "core": core, "contrast": contrast, "energy": energy,
            "contrast_ratio": lens_contrast / contrast, "energy_ratio": lens_energy / energy,
            "holds": bool(lens_contrast > contrast), "image": image, "settings": filter_settings}


def sweep_design(quick=False):
    """The points of the sensitivity sweep over the guessed constants, as multiples of their defaults.

    A 3 x 3 grid of the scatter fraction and the streak length (0.5x, 1x, 2x; the quick run leaves out the
    2x length, the costliest halo) and the streak fall-off exponent and the halo width each alone at 0.5x and 2x.

    Parameters
    ----------
    quick : bool, optional
        The reduced design.

    Returns
    -------
    list of dict
        Keyword arguments of :func:`sweep_point` (a subset of :data:`GUESSED_CONSTANTS`; the others stay at
        their defaults), the all-defaults point first.
    """
    lengths = (1.0, 0.5) if quick else (1.0, 0.5, 2.0)
    points = [{"length_px": int(round(length * _STREAK_LENGTH_PX)), "scatter_fraction": scatter * _SCATTER_FRACTION}
              for length in lengths for scatter in (1.0, 0.5, 2.0)]
    for name in ("falloff_exponent", "scatter_width_px"):
        points += [{name: factor * GUESSED_CONSTANTS[name]} for factor in (0.5, 2.0)]
    return points


def _point_label(point):
    changed = [f"{name} {point[name] / default:g}x" for name, default in GUESSED_CONSTANTS.items()
               if name in point and point[name] != default]
    return ", ".join(changed) if changed else "defaults"


def run(context):
    """Capture the night scene three ways, compare mid-tone contrast in the text region, and sweep the filter's
    guessed constants."""
    result = ExperimentResult("fig9", TITLE)
    optics = context.optics
    shape = (240, 480) if context.quick else (812, 1218)
    scene = night_scene(shape)
    box = _text_box(scene, shape)
    program = designers.cross(_EXPOSURE_S, _ARM_POSITIONS, fraction=_FRACTION)
    path = lens_path(program, "hil", derived_seed(context, experiment="fig9", what="lens"))
    hold_path = lens_path(designers.hold(_EXPOSURE_S), "ideal", None)
    arm_px = max(1, int(round(abs(float(optics.positions_to_px(_ARM_POSITIONS))))))
    images = {
        "stationary lens": dn_to_radiance(capture(scene, hold_path, optics=optics, workers=2,
                                                  rng=derived_seed(context, experiment="fig9", what="plain"))),
        "lens motion '+'": dn_to_radiance(capture(scene, path, optics=optics, workers=2,
                                                  rng=derived_seed(context, experiment="fig9", what="lens-capture"))),
    }
    lens_measures = _mid_tone(images["lens motion '+'"], box)
    filter_seed = derived_seed(context, experiment="fig9", what="filter")
    cache = {}
    sweep = [(point, sweep_point(scene, box, lens_measures, arm_px, optics=optics, seed=filter_seed, cache=cache,
                                 **point))
             for point in sweep_design(context.quick)]
    baseline = sweep[0][1]
    images["optical filter"] = baseline["image"]
    streak_fraction = baseline["streak_fraction"]
    filter_settings = baseline["settings"]
    kernel = cross_filter_kernel(streak_fraction)
    filter_origin_rc = (float(_STREAK_LENGTH_PX), float(_STREAK_LENGTH_PX))
    measures = {name: _mid_tone(image, box) for name, image in images.items()}
    plain_contrast, plain_energy = measures["stationary lens"]
    rows = [(name, contrast, contrast / plain_contrast, energy / plain_energy)
            for name, (contrast, energy) in measures.items()]
    lens_contrast, lens_energy = measures["lens motion '+'"]
    filter_contrast, filter_energy = measures["optical filter"]
    guesses_why = ("no model parameter was set from the text contrast; it rests on the filter's guessed constants "
                   "(see the sweep)")
    result.compare("Michelson contrast of the text region, lens motion / optical filter",
                   "lens motion sharper (higher mid-tone contrast)", lens_contrast / filter_contrast, "> 1",
                   lens_contrast > filter_contrast, basis="prediction", why=guesses_why)
    result.compare("gradient energy of the text region, lens motion / optical filter",
                   "lens motion sharper", lens_energy / filter_energy, "> 1", lens_energy > filter_energy,
                   basis="prediction", why=guesses_why.replace("text contrast", "gradient energy"))
    held = sum(1 for _, outcome in sweep if outcome["holds"])
    result.compare("contrast verdict across the sweep of the filter's guessed constants: points where the text "
                   "region's Michelson contrast ratio, lens motion / optical filter, is > 1",
                   "lens motion sharper (higher mid-tone contrast)",
                   f"{held} of {len(sweep)}", f"all {len(sweep)} points", held == len(sweep), basis="prediction",
                   why="the swept constants are guesses, none of them set from the contrast; the streak fraction "
                       "is re-matched to the emulation at every point")
    lens_psf = path_psf(path.times_s, path.positions, optics=optics)
    centre = tuple(int(round(v)) for v in lens_psf.origin_rc)
    core = float(lens_psf.kernel[max(0, centre[0] - 1):centre[0] + 2, max(0, centre[1] - 1):centre[1] + 2].sum())
    peak = float(lens_psf.kernel.max())
    result.compare("share of the light within 1 px of the rest point (simulated '+' path)", 1 - _FRACTION, core,
                   "within 0.03", abs(core - (1 - _FRACTION)) <= 0.03, basis="calibrated", parameter="fraction",
                   why="the '+' program is told to spend the paper's 10% of the exposure on the arms, so the ideal "
                       "path gives 90% exactly; only the firmware loop's ringing and rest jitter move it")
    lens_arms = _arm_light(lens_psf.kernel, lens_psf.origin_rc, arm_px)
    filter_arms = _arm_light(kernel, filter_origin_rc, arm_px)
    ideal_path = lens_path(program, "ideal", None)
    ideal_psf = path_psf(ideal_path.times_s, ideal_path.positions, optics=optics)
    ideal_ratio = _arm_light(ideal_psf.kernel, ideal_psf.origin_rc, arm_px) / filter_arms
    result.compare("streaks next to a highlight: light on the arms at 3 px .. arm length, lens motion / filter",
                   "similar streaks under the same illumination", lens_arms / filter_arms, "0.5 .. 1.5 (same order)",
                   0.5 <= lens_arms / filter_arms <= 1.5, basis="calibrated", parameter="streak_fraction",
                   why="the filter's streak fraction is set so that its light at r = 1 .. arm length equals the "
                       "emulation's; at the r >= 3 px measured here its 1/r streak holds less (ideal '+' path: "
                       f"{ideal_ratio:.2f}), the simulated path's rounded arms move the ratio from there")
    filter_core = baseline["core"]
    far_light = streak_fraction - _FRACTION + _SCATTER_FRACTION
    highlight = np.array(scene.metadata["lamps_rc"][0])
    result.tables.append(Table("Text-region mid-tone measures (relative to the stationary-lens capture)",
                               ("capture", "Michelson contrast", "contrast / stationary", "gradient energy / stationary"),
                               tuple(rows)))
    result.tables.append(Table("Where the light goes (share of a point's light)",
                               ("capture", "sharp core", "arms up to the emulation's length", "beyond: streaks and halo"),
                               (("lens motion '+' (ideal path)", 1 - _FRACTION, _FRACTION, 0.0),
                                ("optical filter model", filter_core, _FRACTION, far_light))))
    result.tables.append(Table(
        "Sensitivity of the verdict to the filter model's guessed constants (streak fraction re-matched at each point)",
        ("changed constants", "fall-off beta", "streak length (px)", "scatter fraction", "halo width (px)",
         "matched streak fraction", "filter sharp core", "text contrast, lens / filter",
         "gradient energy, lens / filter", "contrast verdict (> 1) holds"),
        tuple((_point_label(point), outcome["settings"]["falloff_exponent"], outcome["settings"]["streak_length_px"],
               outcome["settings"]["scatter_fraction"], outcome["settings"]["scatter_width_px"],
               outcome["streak_fraction"], outcome["core"], outcome["contrast_ratio"], outcome["energy_ratio"],
               "yes" if outcome["holds"] else "no")
              for point, outcome in sweep)))
    ratios = np.array([outcome["contrast_ratio"] for _, outcome in sweep])
    weakest_point, weakest = min(sweep, key=lambda item: item[1]["contrast_ratio"])
    baseline_outcome = next(outcome for point, outcome in sweep if _point_label(point) == "defaults")
    baseline_ratio, baseline_holds = baseline_outcome["contrast_ratio"], baseline_outcome["holds"]
    strongest_point, strongest = max(sweep, key=lambda item: abs(item[1]["contrast_ratio"] - baseline_ratio))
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
        f"Guessed constants: the filter's datasheet gives none of the four constants of this model, the streak "
        f"fall-off exponent beta = {_FALLOFF_EXPONENT:g}, the streak length {_STREAK_LENGTH_PX} px, the scatter "
        f"fraction {_SCATTER_FRACTION:g} and the halo width {_SCATTER_WIDTH_PX:g} px; they are engineering "
        "estimates. The streak fraction is not a fifth guess: it follows from them and the match above. The "
        f"sweep (table) recomputes the contrast verdict at {len(sweep)} points: the scatter fraction against the "
        "streak length at 0.5x, 1x and 2x"
        + (" (1x and 0.5x length only in the quick run)" if context.quick else "")
        + ", and the fall-off exponent and the halo width each at 0.5x and 2x, the streak fraction re-matched at "
        f"each point and the same sensor-noise draw throughout. The verdict holds at {held} of {len(sweep)} points"
        + (f" (it fails at: {'; '.join(_point_label(point) for point, outcome in sweep if not outcome['holds'])})"
           if held < len(sweep) else "")
        + f"; the lens / filter contrast ratio runs from {ratios.min():.3f} ({_point_label(weakest_point)}) to "
        f"{ratios.max():.3f}; the point that moves it furthest from the defaults is "
        f"{_point_label(strongest_point)} ({strongest['contrast_ratio']:.3f} against {baseline_ratio:.3f} at the "
        "defaults). "
        + (("The contrast win therefore holds for this filter model at its default guesses but not across them: "
            if baseline_holds else "The contrast win does not hold even at the default guesses: ")
           + "where the verdict fails, the modelled filter keeps "
           + ", ".join(f"{outcome['core']:.1%}" for _, outcome in sweep if not outcome["holds"])
           + f" of the light sharp, against {core:.1%} within 1 px of the rest point for the simulated lens path."
           if held < len(sweep) else
           f"The contrast win survives every point of the sweep, by {weakest['contrast_ratio'] - 1:.1%} at its "
           f"weakest ({_point_label(weakest_point)})."),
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
                       "text_box_rc": [[box[0].start, box[0].stop], [box[1].start, box[1].stop]],
                       "sweep": [dict(outcome["settings"], holds=outcome["holds"]) for _, outcome in sweep]}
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
