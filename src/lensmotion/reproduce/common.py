"""Helpers shared by the experiments: derived seeds, HIL lens paths, DN-to-radiance, and image crops for figures."""

from __future__ import annotations

import numpy as np

from lensmotion.tasks import task_seed_sequence

__all__ = ["PAPER_CALIBRATION_PAIR", "G_FROM_ONE_PAIR", "PAPER_MEAN_G", "reproduction_optics", "n_row_basis",
           "z_row_basis", "sharp_image",
           "derived_seed", "lens_path", "dn_to_radiance", "show_image", "synthetic_blur", "best_shift_x",
           "best_shift_error"]

#: The paper's one calibration pair with a stated N (Fig. 6): (d in positions, best-fit N in px).
PAPER_CALIBRATION_PAIR = (250, 44)
#: The image shift per lens position a user derives from that one pair, N / d (px/position): the reproduction's g.
G_FROM_ONE_PAIR = PAPER_CALIBRATION_PAIR[1] / PAPER_CALIBRATION_PAIR[0]
#: The mean of the paper's N / d over all its figures (``units.DEFAULT_PX_PER_POSITION``, the library's default).
PAPER_MEAN_G = 0.178


def reproduction_optics(**overrides):
    """The optics the reproduction runs with: ``units.Optics`` with g from the paper's one calibration pair.

    Parameters
    ----------
    **overrides
        Other :class:`~lensmotion.units.Optics` fields (focal_length_mm, subject_distance_m, ...).

    Returns
    -------
    lensmotion.units.Optics
    """
    from lensmotion.units import Optics

    return Optics(**{"px_per_position": G_FROM_ONE_PAIR, **overrides})


def n_row_basis(context, *, calibration_pair=False):
    """The basis of a row comparing a best-fit N with the paper's, for the run's g.

    With g from Fig. 6's pair alone (the default), that pair's N row is the calibration and every other N row a
    prediction; with g = 0.178 (the mean of the paper's N / d over all figures) every N row is calibrated; with
    another g (given on the command line) none is.

    Parameters
    ----------
    context : Context
        Supplies the optics.
    calibration_pair : bool, optional
        The row compares Fig. 6's pair (d = 250, N = 44).

    Returns
    -------
    dict
        ``basis``, ``why`` and ``parameter``, for :meth:`ExperimentResult.compare`.
    """
    import math

    g = abs(context.optics.px_per_position)
    d, n_px = PAPER_CALIBRATION_PAIR
    if math.isclose(g, G_FROM_ONE_PAIR):
        if calibration_pair:
            return {"basis": "calibrated", "parameter": "px_per_position (g)",
                    "why": f"g = {n_px}/{d} px/position was set from this very pair, as a user calibrates"}
        return {"basis": "prediction", "parameter": None,
                "why": f"g was set from Fig. 6's pair alone ({n_px} px at d = {d}), not from this N"}
    if math.isclose(g, PAPER_MEAN_G):
        return {"basis": "calibrated", "parameter": "px_per_position (g)",
                "why": "g = 0.178 is the mean of the paper's N / d over all its figures, this one included"}
    return {"basis": "prediction", "parameter": None, "why": f"g = {g:g} px/position was given on the command line"}


def z_row_basis(context):
    """The basis of a row whose outcome the subject distance was chosen for (Fig. 7's yes/yes/no, eq. 3's range).

    The default optics' Z (with its f) was chosen so that the 0.3 m/s head lies between v_max(500 ms) and
    v_max(400 ms); with those optics such rows are calibrated, with optics given on the command line predictions.

    Parameters
    ----------
    context : Context
        Supplies the optics.

    Returns
    -------
    dict
        ``basis``, ``why`` and ``parameter``, for :meth:`ExperimentResult.compare`.
    """
    import math

    from lensmotion.units import Optics

    optics, chosen = context.optics, Optics()
    if (math.isclose(optics.subject_distance_m, chosen.subject_distance_m)
            and math.isclose(optics.focal_length_mm, chosen.focal_length_mm)):
        return {"basis": "calibrated", "parameter": "subject_distance_m (Z)",
                "why": f"Z = {chosen.subject_distance_m:g} m (f = {chosen.focal_length_mm:g} mm) was chosen to put the "
                       "0.3 m/s head between v_max(500 ms) and v_max(400 ms): invariant, invariant, not at 300/400/500 ms"}
    return {"basis": "prediction", "parameter": None,
            "why": f"f = {optics.focal_length_mm:g} mm and Z = {optics.subject_distance_m:g} m were given on the "
                   "command line, not chosen from this outcome"}


def sharp_image(scene, exposure_s, optics):
    """The noiseless image of ``scene`` through a still lens over ``exposure_s``: the reference deblurring aims at.

    Parameters
    ----------
    scene : lensmotion.scenes.Scene
    exposure_s : float
    optics : units.Optics

    Returns
    -------
    ndarray of float64
        Radiance (the capture's irradiance, before the sensor).
    """
    from lensmotion import designers
    from lensmotion.capture import capture

    return capture(scene, lens_path(designers.hold(exposure_s), "ideal", None), optics=optics, noise=False,
                   workers=2, rng=0).irradiance.astype(np.float64)


def derived_seed(context, **params):
    """An int seed from the run's base seed and the draw's parameters (independent of call order).

    Parameters
    ----------
    context : Context
        Supplies the base seed.
    **params
        JSON-ready values naming the draw.

    Returns
    -------
    int
        In [0, 2**32).
    """
    return int(task_seed_sequence(context.seed, params).generate_state(1)[0])


def lens_path(program, source, seed):
    """The lens path of ``program`` over its exposure: 'ideal' (commanded) or 'hil' (firmware in the loop).

    Parameters
    ----------
    program : MotionProgram
        The program.
    source : {'ideal', 'hil'}
        Where the path comes from.
    seed : int or None
        Seed of the lens simulation.

    Returns
    -------
    lensmotion.capture.LensPath
    """
    from lensmotion.capture import lens_path_from_program

    return lens_path_from_program(program, path_source=source, rng=seed)


def dn_to_radiance(result):
    """A capture's DN image as non-negative scene radiance (:meth:`CaptureResult.to_radiance`), float64."""
    return result.to_radiance(clip_negative=True).astype(np.float64)


def show_image(axes, image, title, *, vmax=None):
    """Draw a greyscale image without ticks (display range 0..vmax, default the 99.5th percentile)."""
    image = np.asarray(image, dtype=float)
    top = float(np.percentile(image, 99.5)) if vmax is None else float(vmax)
    axes.imshow(image, cmap="gray", vmin=0.0, vmax=top if top > 0 else 1.0, interpolation="nearest")
    axes.set_title(title, fontsize=9)
    axes.set_xticks([])
    axes.set_yticks([])


def synthetic_blur(reference, calibration):
    """The reference image blurred with a calibrated PSF, its shift, gain and offset (the paper's synthetic blur).

    Parameters
    ----------
    reference : ndarray, shape (rows, cols)
        Stationary-lens image.
    calibration : lensmotion.calibrate.Calibration

    Returns
    -------
    ndarray of float64, shape (rows, cols)
        ``gain * (B * reference) + offset``.
    """
    from lensmotion.capture import apply_psf

    blurred = apply_psf(np.asarray(reference, dtype=np.float64), calibration.to_psf(), workers=1)
    return calibration.gain * blurred + calibration.offset


def best_shift_x(estimate, reference, core, max_shift_px):
    """The integer shift along x that best aligns ``estimate`` with ``reference`` over ``core``, and its RMS error.

    Lens motion adds a global shift (the paper's footnote 2) and a one-sided PSF shifts the deblurred image,
    so comparisons with the stationary reference first align the two.

    Parameters
    ----------
    estimate, reference : ndarray, shape (rows, cols)
    core : tuple of slice
        Region of ``reference`` compared (its column slice must leave ``max_shift_px`` either side).
    max_shift_px : int
        Largest |shift| searched.

    Returns
    -------
    rms_error : float
    shift_px : int
        ``estimate[rows, cols + shift]`` matches ``reference[rows, cols]``.
    """
    rows, cols = core
    best = (np.inf, 0)
    for shift in range(-int(max_shift_px), int(max_shift_px) + 1):
        if cols.start + shift < 0 or cols.stop + shift > estimate.shape[1]:
            continue
        error = float(np.sqrt(np.mean((estimate[rows, cols.start + shift:cols.stop + shift] - reference[rows, cols]) ** 2)))
        if error < best[0]:
            best = (error, shift)
    return best


def best_shift_error(estimate, reference, box, max_shift_px):
    """RMS error of ``estimate`` against ``reference`` over a box, at the integer 2D shift that minimises it.

    Parameters
    ----------
    estimate, reference : ndarray, shape (rows, cols)
    box : (int, int, int, int)
        ``(top, bottom, left, right)`` of the compared region of ``reference``.
    max_shift_px : int
        Largest |shift| searched along each axis (shifts that leave the frame are skipped).

    Returns
    -------
    rms : float
    shift_rc : (int, int)
        ``estimate[top + dr:bottom + dr, left + dc:right + dc]`` matches the reference's box.
    """
    import scipy.signal

    top, bottom, left, right = box
    patch = np.asarray(reference[top:bottom, left:right], dtype=np.float64)
    low_r, high_r = max(0, top - max_shift_px), min(estimate.shape[0], bottom + max_shift_px)
    low_c, high_c = max(0, left - max_shift_px), min(estimate.shape[1], right + max_shift_px)
    window = np.asarray(estimate[low_r:high_r, low_c:high_c], dtype=np.float64)
    ones = np.ones_like(patch)
    energy = scipy.signal.fftconvolve(window ** 2, ones, mode="valid")
    cross = scipy.signal.fftconvolve(window, patch[::-1, ::-1], mode="valid")
    ssd = np.maximum(energy - 2 * cross + float((patch ** 2).sum()), 0.0)
    row, col = np.unravel_index(int(np.argmin(ssd)), ssd.shape)
    return float(np.sqrt(ssd[row, col] / patch.size)), (int(low_r + row - top), int(low_c + col - left))
