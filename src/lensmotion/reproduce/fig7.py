"""Fig. 7: a head moving at about 0.3 m/s captured with d = 1000, N_s = 20 at T = 300, 400, 500 ms; invariance holds
at 300 and 400 ms and fails at 500 ms.

The subject's image velocity follows from the optics (default f = 200 mm, Z = 5.6 m: 0.3 m/s is about 1500 px/s,
between eq. 3's v_max at 500 ms and at 400 ms). Each capture uses the firmware-in-the-loop path. The PSF on the
moving head and on the static background are the capture's own kernels (the simulated truth).

Invariance is judged by the vertex peak (theory reference 1.2): inside the range the relative motion stops once
during the exposure, two branches meet at the vertex and the head's kernel has the static kernel's density there;
beyond v_max there is no vertex, only one slow end, and the peak collapses. The criterion is the ratio of the
largest mass within a 3-px window of the head's kernel to that of the static kernel. The window covers the
vertex box of the N_s-segment path (at most 4N/N_s^2 = 1.8 px wide, a delta when the head's velocity equals a segment
velocity) wherever it falls on the pixel grid, so the ratio counts branches instead of sampling the sub-pixel
position of that box. The threshold is the ratio at |v| = v_max exactly, from the segment geometry
(:func:`edge_peak_ratio`); the same ratio on the ideal (commanded) path is reported beside the HIL one. The
L1 distance and the best-fit 1/sqrt length of the head's kernel are reported too (paper static N: 178). The
captures are deblurred with the static PSF (Richardson-Lucy), as the paper does.
"""

from __future__ import annotations

import numpy as np

from lensmotion import designers
from lensmotion.capture import capture
from lensmotion.psf import path_psf
from lensmotion.invariance import invariance_distance
from lensmotion.psf import sqrt_psf
from lensmotion.reproduce.base import ExperimentResult, Table
from lensmotion.reproduce.common import derived_seed, dn_to_radiance, lens_path, show_image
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
    static_n_px = abs(float(optics.positions_to_px(_DISPLACEMENT)))
    threshold = edge_peak_ratio(static_n_px, _N_SEGMENTS)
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
        peak_ratio = window_peak(moving_profile) / window_peak(static_profile)
        bin_ratio = window_peak(moving_profile, 1) / window_peak(static_profile, 1)
        ideal = lens_path(program, "ideal", None)
        ideal_ratio = (window_peak(_profile(ideal, optics, velocity_px_per_s))
                       / window_peak(_profile(ideal, optics, 0.0)))
        l1 = float(invariance_distance(moving, static))
        invariant = peak_ratio >= threshold
        image = dn_to_radiance(shot)
        deblurred = richardson_lucy(image.astype(np.float32), sqrt_psf(static_fit.length_px), _ITERATIONS, workers=2)
        v_max_px = abs(float(optics.positions_to_px(designers.eq3_v_max_positions_per_s(exposure_s, _DISPLACEMENT,
                                                                                      _N_SEGMENTS))))
        table_rows.append((exposure_s * 1e3, v_max_px, velocity_px_per_s, velocity_px_per_s / v_max_px,
                           static_fit.length_px, moving_fit.length_px, len(moving_profile), ideal_ratio, peak_ratio,
                           bin_ratio, l1, invariant))
        result.compare(f"motion invariance covers the head at T={exposure_s * 1e3:g} ms (vertex peak: "
                       f"{_PEAK_WINDOW_PX}-px window peak of the head's kernel / the static kernel's)", _PAPER_INVARIANT[exposure_s],
                       peak_ratio, f"invariant iff ratio >= {threshold:.3f} (its value at |v| = v_max); ideal path "
                       f"{ideal_ratio:.3f}",
                       invariant == _PAPER_INVARIANT[exposure_s])
        result.compare_relative(f"static PSF length N at T={exposure_s * 1e3:g} ms (px)", _PAPER_STATIC_N,
                                static_fit.length_px, 0.10)
        panels.append((exposure_s, image, deblurred))
        profiles[exposure_s] = (static_profile, moving_profile)
    ratios = [row[5] / row[4] for row in table_rows]
    result.compare("best-fit N on the head / static N grows with T, and is largest at 500 ms",
                   "500 ms: PSF on the head clearly larger", " < ".join(f"{r:.3g}" for r in ratios),
                   "increasing, last > 2", bool(np.all(np.diff(ratios) > 0) and ratios[-1] > 2))
    result.tables.append(Table(f"Kernels on the moving head ({_SPEED_M_PER_S} m/s = {velocity_px_per_s:.0f} px/s) and "
                               "on the static background",
                               ("T (ms)", "v_max (px/s)", "head velocity (px/s)", "r = |v|/v_max", "static N",
                                "head best-fit N", "head support (px)", f"{_PEAK_WINDOW_PX}-px peak ratio, ideal path",
                                f"{_PEAK_WINDOW_PX}-px peak ratio, HIL", "1-px peak ratio, HIL", "L1 to static",
                                "invariant"), tuple(table_rows)))
    ratio_400 = table_rows[_EXPOSURES_S.index(0.4)][3]
    result.summary += [
        f"Optics: f = {optics.focal_length_mm:g} mm, Z = {optics.subject_distance_m:g} m, g = {optics.px_per_position} "
        f"px/position, so the paper's ~{_SPEED_M_PER_S} m/s head moves at {velocity_px_per_s:.0f} px/s on the sensor. "
        "The paper gives neither f nor Z; these defaults were chosen so that the head's image velocity lies between "
        "v_max at 500 ms and at 400 ms (eq. 3, theory reference 3.9 item 3), which is where the paper's outcome "
        "follows. With other optics the outcome moves accordingly (see the eq3 experiment).",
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
        "The L1 distance is not used to decide: inside the range it equals r < 1 by definition of the range. The "
        "best-fit N ratio (head / static) does not discriminate either: with the head between eq. 3's v_max(500 ms) "
        "and v_max(400 ms), at 400 ms r >= v_max(500)/v_max(400) = 0.8, so the head's kernel, with its vertex "
        f"kept, has a support (1 + r)^2 >= 3.24 times the static one ({(1 + ratio_400) ** 2:.2f} here, r = "
        f"{ratio_400:.3f}), which is why its best-fit length is already about twice the static N at 400 ms.",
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
