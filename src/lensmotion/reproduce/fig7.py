"""Fig. 7: a head moving at about 0.3 m/s captured with d = 1000, N_s = 20 at T = 300, 400, 500 ms; invariance holds
at 300 and 400 ms and fails at 500 ms.

The subject's image velocity follows from the optics (default f = 200 mm, Z = 5.6 m: 0.3 m/s is about 1500 px/s,
between eq. 3's v_max at 500 ms and at 400 ms). Each capture uses the firmware-in-the-loop path. The PSF on the
moving head and on the static background are the capture's own kernels (the simulated truth). Every row names
r = |v|/v_max, the head's invariance margin.

Invariance is judged by the vertex peak (theory reference 1.2): inside the range the relative motion stops once
during the exposure, two branches meet at the vertex and the head's kernel has the static kernel's density there;
beyond v_max there is no vertex, only one slow end, and the peak collapses. The criterion is the ratio of the
largest mass within a 3-px window of the head's kernel to that of the static kernel. The window covers the
vertex box of the N_s-segment path (at most 4N/N_s^2 = 1.8 px wide, a delta when the head's velocity equals a segment
velocity) wherever it falls on the pixel grid, so the ratio counts branches instead of sampling the sub-pixel
position of that box. The threshold is the ratio at |v| = v_max exactly, from the segment geometry
(:func:`edge_peak_ratio`); the same ratio on the ideal (commanded) path is reported beside the HIL one. The
L1 distance and the 10-90% ramp width of the head's kernel are reported too (paper static N: 178).

What the figure shows is judged by two further rows per exposure. The PSF size: the best-fit 1/sqrt length of the
head's kernel over the static one, "about the same" (within 25%) at 300 and 400 ms and "clearly larger" (more than
25% larger) at 500 ms. The deblurring quality: the capture is deblurred with the static PSF (Richardson-Lucy, as
the paper does), and so is a second capture of the same head standing still, through the same lens path; the
head's interior is compared with the sharp (stationary-lens, noiseless) head at the best shift along x
(:func:`deblurring_error_ratio`). Criterion, set from the physics (not fitted to the numbers): with an exactly
invariant kernel both heads are restored alike (ratio 1), so "reasonably good" is a ratio of at most 1.25 and
"the reconstruction fails" at least 1.5.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lensmotion import designers
from lensmotion.capture import capture
from lensmotion.psf import path_psf
from lensmotion.invariance import invariance_distance
from lensmotion.psf import sqrt_psf
from lensmotion.reproduce.base import ExperimentResult, Table
from lensmotion.reproduce.common import derived_seed, dn_to_radiance, lens_path, n_row_basis, sharp_image, show_image, \
    z_row_basis
from lensmotion.calibrate import fit_sqrt_length
from lensmotion.restoration import richardson_lucy
from lensmotion.scenes import head_scene

TITLE = "Fig. 7: head at ~0.3 m/s, T = 300/400/500 ms, d = 1000, N_s = 20: invariance holds, then fails"

_EXPOSURES_S = (0.3, 0.4, 0.5)
_PAPER_INVARIANT = {0.3: True, 0.4: True, 0.5: False}
_DISPLACEMENT = 1000.0
_N_SEGMENTS = 20
_SPEED_M_PER_S = 0.3
_PAPER_STATIC_N = 178
_PEAK_WINDOW_PX = 3
_ITERATIONS = 30
#: "About the same size": best-fit N of the head's kernel within this fraction of the static N.
_SAME_SIZE_TOLERANCE = 0.25
#: Deblurring error ratio (moving head / static head) at most this: "reconstructed image quality is reasonably good".
_QUALITY_GOOD_MAX = 1.25
#: Ratio at least this: "the reconstruction fails" (between the two the row disagrees either way).
_QUALITY_FAILS_MIN = 1.5
#: The head's interior: the matte's ellipse shrunk to this fraction of its half-extents (the paper sets the
#: artifacts near the occluding contour apart from the reconstructed image quality).
_INTERIOR_FRACTION = 0.75


@dataclass(frozen=True)
class DeblurQuality:
    """Deblurring error of a moving object against a static one (:func:`deblurring_error_ratio`).

    Attributes
    ----------
    ratio : float
        ``moving_rms / static_rms``.
    moving_rms, static_rms : float
        RMS difference from the reference over the mask, at each image's best shift (radiance units).
    moving_shift_px, static_shift_px : int
        Those shifts along x.
    """

    ratio: float
    moving_rms: float
    static_rms: float
    moving_shift_px: int
    static_shift_px: int


def window_peak(profile, window_px=_PEAK_WINDOW_PX):
    """The largest kernel mass within ``window_px`` consecutive bins of a 1D kernel profile.

    Parameters
    ----------
    profile : ndarray, shape (n,)
        Kernel profile (weights per 1-px bin).
    window_px : int, optional
        Window length in bins (default 3).

    Returns
    -------
    float
    """
    profile = np.asarray(profile, dtype=float)
    if profile.ndim != 1 or profile.size == 0:
        raise ValueError(f"profile must be a non-empty 1D array, got shape {profile.shape}")
    if int(window_px) != window_px or window_px < 1:
        raise ValueError(f"window_px must be a positive integer, got {window_px!r}")
    window_px = min(int(window_px), profile.size)
    return float(np.convolve(profile, np.ones(window_px), mode="valid").max())


def _mass_within(window_px, intervals, mass):
    """Mass within [0, window_px] of boxes ``intervals`` (start, stop) px, each carrying ``mass`` (a point if empty)."""
    total = 0.0
    for start, stop in intervals:
        if stop <= start:
            total += mass if start <= window_px else 0.0
        else:
            total += mass * float(np.clip((window_px - start) / (stop - start), 0.0, 1.0))
    return total


def edge_peak_ratio(static_n_px, n_segments, window_px=_PEAK_WINDOW_PX):
    """Window-peak ratio (subject / static) of the ideal N_s-segment parabola for a subject exactly at v_max (eq. 3).

    With b = 4N/N_s^2 (the vertex box), segment pair j = 1..N_s/2 of the static kernel (even N_s) covers
    [(j-1)^2 b, j^2 b] px with mass 2/N_s; the window from the vertex holds 2/N_s + (W - b) 2/(3 b N_s) for
    W in [b, 4b]. At |v| = v_max the end segment stands still relative to the subject (a delta of mass 1/N_s)
    and segment m after it moves at m times the segment velocity step 8N/(T N_s), covering
    [m(m-1) b, m(m+1) b] with mass 1/N_s, so the window at the delta holds (1 + W/(2b))/N_s for W <= 2b. The
    ratio is then exactly 3/4 for any b <= W <= 2b, whatever N and N_s. Inside the range both branches meet at the
    vertex (ratio about 1); beyond, the single slow end thins out (ratio below this value). Pixel binning of a
    real kernel moves the measured value by a few hundredths, with the sub-pixel position of the vertex.

    Parameters
    ----------
    static_n_px : float
        Static kernel length N = g d (px).
    n_segments : int
        N_s, even.
    window_px : float, optional
        Window W (px, default 3).

    Returns
    -------
    float
    """
    if int(n_segments) != n_segments or n_segments < 2 or n_segments % 2:
        raise ValueError(f"n_segments must be an even integer >= 2, got {n_segments!r}")
    if not (static_n_px > 0 and window_px > 0):
        raise ValueError(f"static_n_px and window_px must be positive, got {static_n_px!r} and {window_px!r}")
    n_segments = int(n_segments)
    box_px = 4.0 * static_n_px / n_segments ** 2
    pairs = [((j - 1) ** 2 * box_px, j ** 2 * box_px) for j in range(1, n_segments // 2 + 1)]
    edge = [(m * (m - 1) * box_px, m * (m + 1) * box_px) for m in range(n_segments)]
    return (_mass_within(window_px, edge, 1.0 / n_segments)
            / _mass_within(window_px, pairs, 2.0 / n_segments))


def _profile(path, optics, velocity_px_per_s):
    """The x profile of the kernel of ``path`` for a subject at ``velocity_px_per_s`` (as :func:`capture` makes it)."""
    times_s, positions = path.dense(optics, (velocity_px_per_s, 0.0))
    return path_psf(times_s, positions, (velocity_px_per_s, 0.0), optics=optics).profile("x")


def ramp_width_px(profile, low=0.1, high=0.9):
    """Width of the intensity ramp a kernel draws at an edge: the distance between two quantiles of its mass.

    Parameters
    ----------
    profile : array_like, shape (n,)
        Non-negative kernel profile (weights per 1-px bin), not all zero.
    low, high : float, optional
        Quantiles of the mass (default 0.1 and 0.9: the 10-90% rise of the edge).

    Returns
    -------
    float
        Width in px (linear interpolation of the cumulative mass between bin centres).
    """
    profile = np.asarray(profile, dtype=float)
    if profile.ndim != 1 or profile.size == 0 or np.any(profile < 0) or not profile.sum() > 0:
        raise ValueError("profile must be a non-empty 1D array of non-negative weights, not all zero")
    if not 0.0 <= low < high <= 1.0:
        raise ValueError(f"need 0 <= low < high <= 1, got {low!r} and {high!r}")
    cumulative = np.cumsum(profile) / profile.sum()
    bins = np.arange(profile.size, dtype=float)
    return float(np.interp(high, cumulative, bins) - np.interp(low, cumulative, bins))


def head_interior(alpha, fraction=_INTERIOR_FRACTION):
    """The interior of an object's matte: its pixels inside the ellipse of ``fraction`` times its half-extents.

    Parameters
    ----------
    alpha : ndarray, shape (rows, cols)
        Coverage in [0, 1]; the object is where it is at least 0.5.
    fraction : float, optional
        Semi-axes of the kept ellipse over the half-extents of the object's bounding box (default 0.75).

    Returns
    -------
    ndarray of bool, shape (rows, cols)
    """
    alpha = np.asarray(alpha, dtype=float)
    inside = alpha >= 0.5
    if alpha.ndim != 2 or not inside.any():
        raise ValueError("alpha must be a 2D matte with some coverage >= 0.5")
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction must lie in (0, 1], got {fraction!r}")
    rows, cols = np.nonzero(inside)
    centre_r, centre_c = (rows.min() + rows.max()) / 2.0, (cols.min() + cols.max()) / 2.0
    semi_r = fraction * (rows.max() - rows.min() + 1) / 2.0
    semi_c = fraction * (cols.max() - cols.min() + 1) / 2.0
    grid_r, grid_c = np.ogrid[:alpha.shape[0], :alpha.shape[1]]
    return inside & (((grid_r - centre_r) / semi_r) ** 2 + ((grid_c - centre_c) / semi_c) ** 2 <= 1.0)


def aligned_rms(estimate, reference, mask, shifts_px):
    """The smallest RMS difference over ``mask`` between ``estimate`` shifted along x and ``reference``.

    Parameters
    ----------
    estimate, reference : ndarray, shape (rows, cols)
        Images in the same units.
    mask : ndarray of bool, shape (rows, cols)
        Pixels of ``reference`` compared.
    shifts_px : iterable of int
        Shifts searched: ``estimate[r, c + shift]`` is compared with ``reference[r, c]``; shifts that would leave
        the image are skipped.

    Returns
    -------
    rms : float
    shift_px : int
    """
    estimate, reference = np.asarray(estimate, dtype=float), np.asarray(reference, dtype=float)
    mask = np.asarray(mask, dtype=bool)
    if estimate.shape != reference.shape or mask.shape != reference.shape or estimate.ndim != 2:
        raise ValueError(f"estimate, reference and mask must be 2D of one shape, got {estimate.shape}, "
                         f"{reference.shape} and {mask.shape}")
    if not mask.any():
        raise ValueError("mask selects no pixel")
    rows, cols = np.nonzero(mask)
    r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
    target, weights = reference[r0:r1, c0:c1], mask[r0:r1, c0:c1]
    best = (np.inf, 0)
    for shift in shifts_px:
        shift = int(shift)
        if c0 + shift < 0 or c1 + shift > estimate.shape[1]:
            continue
        difference = (estimate[r0:r1, c0 + shift:c1 + shift] - target)[weights]
        error = float(np.sqrt(np.mean(difference ** 2)))
        if error < best[0]:
            best = (error, shift)
    if not np.isfinite(best[0]):
        raise ValueError("no shift keeps the mask inside the image")
    return best


def deblurring_error_ratio(moving, static, reference, mask, shifts_px):
    """Deblurring error of a moving object over that of the same object standing still, deblurred the same way.

    Each deblurred image is compared with ``reference`` over ``mask`` at its own best shift along x (lens motion
    shifts the image, and a moving object's kernel sits where its relative motion stopped).

    Parameters
    ----------
    moving, static : ndarray, shape (rows, cols)
        The deblurred captures of the moving and of the static object.
    reference : ndarray, shape (rows, cols)
        The sharp object (stationary lens, no noise), at the static object's place.
    mask : ndarray of bool, shape (rows, cols)
        The object's pixels in ``reference`` (e.g. :func:`head_interior`).
    shifts_px : sequence of int
        Shifts searched for both (:func:`aligned_rms`).

    Returns
    -------
    DeblurQuality
    """
    shifts_px = list(shifts_px)
    moving_rms, moving_shift = aligned_rms(moving, reference, mask, shifts_px)
    static_rms, static_shift = aligned_rms(static, reference, mask, shifts_px)
    if not static_rms > 0:
        raise ValueError("the static object's deblurred image equals the reference: the ratio is undefined")
    return DeblurQuality(moving_rms / static_rms, moving_rms, static_rms, moving_shift, static_shift)


def _ideal_size_ratios(path, optics, v_max_px, static_n_px, step):
    """Best-fit N ratio (head / static) of the ideal path's kernel on a grid r = step, 2 step, ... < 1 of |v|/v_max."""
    margins = np.arange(step, 1.0 - 1e-9, step)
    return margins, np.array([fit_sqrt_length(_profile(path, optics, r * v_max_px)).length_px / static_n_px
                              for r in margins])


def _verdict(value, good, fails):
    """'good', 'fails' or 'neither' for a ratio against the two thresholds."""
    return "good" if value <= good else ("fails" if value >= fails else "neither")


def run(context):
    """Capture the moving head at three exposures, measure the kernels, deblur with the static PSF, judge quality."""
    result = ExperimentResult("fig7", TITLE)
    optics = context.optics
    velocity_px_per_s = float(optics.object_velocity_to_px_per_s(_SPEED_M_PER_S))
    travel_px = int(np.ceil(velocity_px_per_s * max(_EXPOSURES_S)))
    rows = 120 if context.quick else 540
    head_cols = int(round(0.55 * rows * 160 / 190))
    static_n_px = abs(float(optics.positions_to_px(_DISPLACEMENT)))
    lead_px = int(static_n_px)
    cols = travel_px + head_cols + 2 * lead_px + 80
    rows_cols = (rows, cols)
    head_centre_rc = (rows / 2.0, head_cols / 2.0 + lead_px + 20)
    table_rows = []
    panels = []
    profiles = {}
    threshold = edge_peak_ratio(static_n_px, _N_SEGMENTS)
    static_scene = head_scene(rows_cols, velocity_px_per_s=(0.0, 0.0), head_centre_rc=head_centre_rc)
    reference = sharp_image(static_scene, min(_EXPOSURES_S), optics)
    interior = head_interior(static_scene.layers[0].alpha)
    shifts_px = range(-(lead_px + 20), travel_px + lead_px + 21)
    same_size = (f"about the same: within {_SAME_SIZE_TOLERANCE:.0%} ({1 - _SAME_SIZE_TOLERANCE:g}-"
                 f"{1 + _SAME_SIZE_TOLERANCE:g})")
    z_text = ("Z fixed r = v/v_max from the invariance verdicts" if z_row_basis(context)["basis"] == "calibrated"
              else "f and Z, given on the command line, fix r = v/v_max")
    for exposure_s in _EXPOSURES_S:
        t_ms = f"T={exposure_s * 1e3:g} ms"
        scene = head_scene(rows_cols, velocity_m_per_s=(_SPEED_M_PER_S, 0.0), optics=optics,
                           head_centre_rc=head_centre_rc)
        program = designers.parabolic(exposure_s, _DISPLACEMENT, _N_SEGMENTS)
        path = lens_path(program, "hil", derived_seed(context, experiment="fig7", exposure_s=exposure_s, what="lens"))
        shot = capture(scene, path, optics=optics, workers=2,
                       rng=derived_seed(context, experiment="fig7", exposure_s=exposure_s, what="noise"))
        static_shot = capture(static_scene, path, optics=optics, workers=2,
                              rng=derived_seed(context, experiment="fig7", exposure_s=exposure_s,
                                               what="static-noise"))
        static, moving = shot.kernels["background"], shot.kernels["head"]
        static_profile, moving_profile = static.profile("x"), moving.profile("x")
        static_fit, moving_fit = fit_sqrt_length(static_profile), fit_sqrt_length(moving_profile)
        peak_ratio = window_peak(moving_profile) / window_peak(static_profile)
        bin_ratio = window_peak(moving_profile, 1) / window_peak(static_profile, 1)
        ideal = lens_path(program, "ideal", None)
        ideal_ratio = (window_peak(_profile(ideal, optics, velocity_px_per_s))
                       / window_peak(_profile(ideal, optics, 0.0)))
        l1 = float(invariance_distance(moving, static))
        invariant = peak_ratio >= threshold
        image = dn_to_radiance(shot)
        deblur_psf = sqrt_psf(static_fit.length_px)
        deblurred = richardson_lucy(image.astype(np.float32), deblur_psf, _ITERATIONS, workers=2)
        deblurred_static = richardson_lucy(dn_to_radiance(static_shot).astype(np.float32), deblur_psf, _ITERATIONS,
                                           workers=2)
        quality = deblurring_error_ratio(deblurred, deblurred_static, reference, interior, shifts_px)
        v_max_px = abs(float(optics.positions_to_px(designers.eq3_v_max_positions_per_s(exposure_s, _DISPLACEMENT,
                                                                                      _N_SEGMENTS))))
        margin = velocity_px_per_s / v_max_px
        size_ratio = moving_fit.length_px / static_fit.length_px
        ramp_ratio = ramp_width_px(moving_profile) / ramp_width_px(static_profile)
        table_rows.append((exposure_s * 1e3, v_max_px, velocity_px_per_s, margin, static_fit.length_px,
                           moving_fit.length_px, size_ratio, len(moving_profile) / len(static_profile), ramp_ratio,
                           ideal_ratio, peak_ratio, bin_ratio, l1, invariant, quality.static_rms, quality.moving_rms,
                           quality.ratio))
        paper_invariant = _PAPER_INVARIANT[exposure_s]
        result.compare(f"motion invariance covers the head at {t_ms} (r = v/v_max = {margin:.3f}; vertex peak: "
                       f"{_PEAK_WINDOW_PX}-px window peak of the head's kernel / the static kernel's)", paper_invariant,
                       peak_ratio, f"invariant iff ratio >= {threshold:.3f} (its value at |v| = v_max); ideal path "
                       f"{ideal_ratio:.3f}",
                       invariant == paper_invariant, **z_row_basis(context))
        result.compare_relative(f"static PSF length N at {t_ms} (px)", _PAPER_STATIC_N, static_fit.length_px, 0.10,
                                **n_row_basis(context))
        if paper_invariant:
            size_paper, size_tolerance = "about the same size as the static PSF", same_size
            size_agrees = abs(size_ratio - 1.0) <= _SAME_SIZE_TOLERANCE
        else:
            size_paper = "clearly larger than the static PSF"
            size_tolerance = f"clearly larger: more than {1 + _SAME_SIZE_TOLERANCE:g}"
            size_agrees = size_ratio > 1.0 + _SAME_SIZE_TOLERANCE
        result.compare(f"PSF size on the moving head / on the static background at {t_ms} (best-fit 1/sqrt N; "
                       f"r = v/v_max = {margin:.3f})", size_paper, size_ratio, size_tolerance, size_agrees,
                       basis="prediction",
                       why=f"nothing was set from the PSF sizes; {z_text}, and the size follows from r through the "
                           "kernel's geometry")
        verdict = _verdict(quality.ratio, _QUALITY_GOOD_MAX, _QUALITY_FAILS_MIN)
        result.compare(f"deblurring error of the moving head / of the same head standing still, both deblurred with "
                       f"the static PSF, at {t_ms} (RMS over the head's interior against the sharp head; r = v/v_max = "
                       f"{margin:.3f})",
                       "reconstructed image quality is reasonably good" if paper_invariant
                       else "the reconstruction fails", quality.ratio,
                       f"good iff ratio <= {_QUALITY_GOOD_MAX:g}, fails iff ratio >= {_QUALITY_FAILS_MIN:g} "
                       "(1 for an exactly invariant kernel)",
                       verdict == ("good" if paper_invariant else "fails"), basis="prediction",
                       why=f"nothing was set from the deblurred images; {z_text}")
        panels.append((exposure_s, image, deblurred))
        profiles[exposure_s] = (static_profile, moving_profile)
    result.tables.append(Table(f"Kernels on the moving head ({_SPEED_M_PER_S} m/s = {velocity_px_per_s:.0f} px/s) and "
                               "on the static background, and the deblurring error of the head's interior",
                               ("T (ms)", "v_max (px/s)", "head velocity (px/s)", "r = |v|/v_max", "static N",
                                "head best-fit N", "best-fit N ratio", "support ratio", "10-90% ramp ratio",
                                f"{_PEAK_WINDOW_PX}-px peak ratio, ideal path", f"{_PEAK_WINDOW_PX}-px peak ratio, HIL",
                                "1-px peak ratio, HIL", "L1 to static", "invariant", "RMSE static head deblurred",
                                "RMSE moving head deblurred", "error ratio moving / static"), tuple(table_rows)))
    _summary(context, result, optics, velocity_px_per_s, static_n_px, threshold, table_rows, head_cols)
    result.settings = {"exposures_s": list(_EXPOSURES_S), "displacement_positions": _DISPLACEMENT,
                       "n_segments": _N_SEGMENTS, "speed_m_per_s": _SPEED_M_PER_S, "shape": list(rows_cols),
                       "path": "hil", "optics": optics.to_dict(), "iterations": _ITERATIONS,
                       "same_size_tolerance": _SAME_SIZE_TOLERANCE, "quality_good_max": _QUALITY_GOOD_MAX,
                       "quality_fails_min": _QUALITY_FAILS_MIN, "interior_fraction": _INTERIOR_FRACTION}
    _figures(context, result, panels, profiles)
    return result


def _summary(context, result, optics, velocity_px_per_s, static_n_px, threshold, table_rows, head_cols):
    """The report's paragraphs, with the measured numbers and, where the rows disagree, why."""
    by_t = {row[0]: row for row in table_rows}
    r_400, size_400, ramp_400 = by_t[400.0][3], by_t[400.0][6], by_t[400.0][8]
    v_max_400 = by_t[400.0][1]
    ideal_400 = lens_path(designers.parabolic(0.4, _DISPLACEMENT, _N_SEGMENTS), "ideal", None)
    grid, ideal_sizes = _ideal_size_ratios(ideal_400, optics, v_max_400,
                                           fit_sqrt_length(_profile(ideal_400, optics, 0.0)).length_px,
                                           0.05 if context.quick else 0.02)
    outside = np.abs(ideal_sizes - 1.0) > _SAME_SIZE_TOLERANCE
    r_beyond = float(grid[np.argmax(outside)]) if outside.any() else None
    sizes = ", ".join(f"{row[6]:.2f}" for row in table_rows)
    ratios = ", ".join(f"{row[-1]:.2f}" for row in table_rows)
    margins = ", ".join(f"{row[3]:.3f}" for row in table_rows)
    verdicts = [_verdict(row[-1], _QUALITY_GOOD_MAX, _QUALITY_FAILS_MIN) for row in table_rows]
    expected = ["good" if _PAPER_INVARIANT[row[0] / 1e3] else "fails" for row in table_rows]
    quality_text = (f"Deblurring quality (the figure's right column): error ratios moving / static {ratios} at "
                    f"300/400/500 ms (r = {margins}), judged good at most {_QUALITY_GOOD_MAX:g} and failed at least "
                    f"{_QUALITY_FAILS_MIN:g}, criteria set from the physics: an exactly invariant kernel restores the "
                    "moving head as well as the static one (ratio 1). ")
    inside_wrong = any(verdict != want and want == "good" for verdict, want in zip(verdicts, expected))
    if verdicts == expected:
        quality_text += "The model agrees with the paper at all three exposures."
    elif not inside_wrong:
        wrong = [f"{row[0]:g} ms ({verdict})" for row, verdict, want in zip(table_rows, verdicts, expected)
                 if verdict != want]
        quality_text += (f"The model disagrees at {', '.join(wrong)}, beyond the range, where the paper sees the "
                         "reconstruction fail.")
    else:
        wrong = [f"{row[0]:g} ms ({verdict})" for row, verdict, want in zip(table_rows, verdicts, expected)
                 if verdict != want]
        l1_text = ", ".join(f"{row[12]:.2f}" for row in table_rows if _PAPER_INVARIANT[row[0] / 1e3])
        inside_text = "/".join(f"{row[3]:.2f}" for row in table_rows if _PAPER_INVARIANT[row[0] / 1e3])
        quality_text += (f"The model disagrees at {', '.join(wrong)}. Inside the range the head's kernel is the "
                         "static one with its vertex kept but a share r of its mass moved from the far end of the "
                         "static kernel into a tail reaching N(1+r)^2 (theory reference 1.2; the measured L1 distance "
                         f"to the static kernel is {l1_text} inside the range here). Deconvolving with the static PSF "
                         "restores the vertex part and leaves the moved share as a smear over the head's interior (the "
                         "compared region leaves the contour out), so the error grows with r from 1 at r = 0; with the head between "
                         f"v_max(500 ms) and v_max(400 ms) r is already {inside_text} at "
                         f"{'/'.join(f'{row[0]:g}' for row in table_rows if _PAPER_INVARIANT[row[0] / 1e3])} ms, "
                         "and the moving head is restored measurably worse than a static one.")
    if context.quick:
        quality_text += (f" Quick mode's head ({head_cols} px wide) against the static PSF's {static_n_px:.0f} px "
                         "dilutes the ratios; the full run is the one to judge.")
    v_max_ratio = by_t[500.0][1] / v_max_400
    size_text = (f"PSF size (the paper's evidence for its verdicts): best-fit N of the head's kernel over the static N "
                 f"is {sizes} at 300/400/500 ms, against the paper's 'about the same' at 300 and 400 ms (within "
                 f"{_SAME_SIZE_TOLERANCE:.0%} here) and 'clearly larger' at 500 ms. v_max is proportional to 1/T "
                 f"(eq. 3), so a head beyond v_max(500 ms) has r >= v_max(500)/v_max(400) = {v_max_ratio:.2f} at "
                 f"400 ms (r = {r_400:.3f} here), and the share r of the kernel's mass in the tail spreads over a "
                 f"support (1 + r)^2 = {(1 + r_400) ** 2:.2f} times the static one. On the ideal path the best-fit N "
                 "ratio ")
    if r_beyond is None:
        size_text += f"stays within 1 +- {_SAME_SIZE_TOLERANCE:g} below r = 1. "
    else:
        size_text += f"first leaves 1 +- {_SAME_SIZE_TOLERANCE:g} at r = {r_beyond:.2f}. "
    size_text += (f"The head's PSF at 400 ms is {size_400:.2f} times the static N here; the visible ramp (10-90% of "
                  f"the edge) is {ramp_400:.2f} times as wide. The verdict rows rest on the vertex, which is kept, "
                  "not on the size.")
    if np.all(outside[grid >= v_max_ratio - 1e-9]):
        size_text += (f" The ideal ratio is outside 1 +- {_SAME_SIZE_TOLERANCE:g} all over r = {v_max_ratio:.2f}..1, so in "
                      "this model no head speed gives both the paper's 'about the same size' at 400 ms and its "
                      "failure at 500 ms. The paper judges size by eye (the ramp between neck and background), "
                      "where the faint tail holding the share r may not show; in the simulation it is the kernel's "
                      "exact mass.")
    result.summary += [
        f"Optics: f = {optics.focal_length_mm:g} mm, Z = {optics.subject_distance_m:g} m, g = {optics.px_per_position} "
        f"px/position, so the paper's ~{_SPEED_M_PER_S} m/s head moves at {velocity_px_per_s:.0f} px/s on the sensor. "
        "The paper gives neither f nor Z; these defaults were chosen so that the head's image velocity lies between "
        "v_max at 500 ms and at 400 ms (eq. 3, theory reference 3.9 item 3), which is where the paper's outcome "
        "follows: with these defaults the invariance verdict rows are calibrated (Z). The static N rows rest on g "
        f"({n_row_basis(context)['why']}). With other optics the outcome moves accordingly (see the eq3 experiment).",
        "The head's kernel is the capture's PSF for the head layer (the simulated truth, including the HIL path). "
        "Inside the invariance range the relative motion stops once during the exposure: the kernel keeps the "
        "static kernel's 1/sqrt vertex, where both branches meet with the static density, and a share r = |v|/v_max "
        "of its mass moves into a longer tail (support N(1+r)^2, L1 distance r; theory reference 1.2). Beyond "
        "v_max there is no vertex: the relative motion never stops, one slow end remains and the peak collapses. "
        f"The criterion is the largest kernel mass in a {_PEAK_WINDOW_PX}-px window, head over static. With "
        f"N_s = {_N_SEGMENTS} the vertex is a box of at most 4N/N_s^2 = {4 * static_n_px / _N_SEGMENTS ** 2:.2f} px "
        "(a delta when the head's velocity equals a segment's), so the 1-px peak depends on where that box falls on "
        "the pixel grid (shown beside it); the window holds the whole box and counts branches. The threshold "
        f"{threshold:.3f} is the ratio of the ideal segment path at |v| = v_max exactly (the end segment a delta of "
        "mass 1/N_s plus its neighbour over 8N/N_s^2 px, against the static vertex pair and the next pair: 3/4 "
        "for any window between 4N/N_s^2 and 8N/N_s^2 px); the "
        "ideal path's ratio stays within 0.95-1.05 up to r = 0.93 and falls below the threshold within 2% of v_max.",
        size_text,
        quality_text,
        "The L1 distance is not used to decide: inside the range it equals r < 1 by definition of the range.",
        f"Deblurring uses the static PSF (best-fit N on the stationary background) with Richardson-Lucy "
        f"({_ITERATIONS} iterations); artifacts at the head's occluding contour are expected (the convolution model "
        "does not hold there), so the quality is measured over the head's interior (the matte's ellipse at "
        f"{_INTERIOR_FRACTION:.0%} of its half-extents), each deblurred head aligned to the sharp one by its best "
        "shift along x. The static head is a second capture of the same scene with the head standing still, through "
        "the same lens path and with its own sensor noise; the sharp head is the noiseless stationary-lens image.",
    ]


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
