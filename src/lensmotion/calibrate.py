"""PSF calibration from a stationary-lens reference image and a motion-invariant capture of the same static scene.

Two methods, both with the global shift that lens motion induces found automatically (the paper removed it
by hand, footnote 2) and a gain/offset fit for exposure differences, ``capture ~ gain (k * reference) + offset``:

- ``'sqrt'``: the paper's model B(i) = 1/sqrt(i), i = 1..N (``sqrt_psf(N, kind='sampled')``, sum 1), with N
  and the sub-pixel position of its vertex by least squares. ``kind='pixel_integrated'`` fits the exact
  per-pixel dwell of a parabola instead, B(i) ~ sqrt(i) - sqrt(i - 1) (not the paper's form). For every N the residual is minimised over the
  shift: cross terms come from one row-summed cross-spectrum (exact fractional shifts by Fourier phase
  ramps), energy terms from cumulative sums of the blurred reference. N is scanned on a coarse grid and
  refined over the integers around the best value.
- ``'nonparametric'``: a free 1D kernel over a displacement window by regularised least squares with
  non-negativity (``scipy.optimize.nnls`` on the Cholesky factor of the normal equations, built exactly from
  windowed row-summed correlations), normalised to sum 1 (the gain absorbs the scale).

The fit compares only the interior columns whose prediction uses real reference pixels for every candidate,
so frame borders never enter. Motion along y is handled by transposing.

:func:`fit_sqrt_length` fits the same model's N to a kernel profile that is already known (a simulated PSF),
by exact least squares over N; :func:`fit_problems` says when a fit should not be trusted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.fft
import scipy.linalg
import scipy.optimize

from lensmotion.psf import PathPSF, sqrt_psf

__all__ = ["Calibration", "CalibrationError", "POOR_FIT_R_SQUARED", "SqrtFit", "calibrate", "fit_sqrt_psf",
           "fit_nonparametric_psf", "fit_problems", "fit_sqrt_length"]

#: Most image rows used by a fit (evenly spaced); bounds the time on full frames.
DEFAULT_MAX_ROWS = 512

#: Below this coefficient of determination a fit is poor: the pair does not show one still scene blurred by
#: one kernel along the axis (a swapped or mismatched pair, a moving subject, motion along the other axis).
POOR_FIT_R_SQUARED = 0.9


class CalibrationError(ValueError):
    """The inputs cannot be calibrated: mismatched, too small for the search range, or degenerate."""


@dataclass(frozen=True)
class Calibration:
    """A calibrated PSF.

    Attributes
    ----------
    kernel : ndarray, shape (1, L) for axis 'x' or (L, 1) for 'y'
        Non-negative taps summing to 1 (float64).
    origin_rc : tuple of float
        Fractional (row, col) index of zero displacement (as :class:`~lensmotion.psf.PathPSF`).
    method : str
        'sqrt' or 'nonparametric'.
    axis : str
        Motion axis, 'x' or 'y'.
    n_px : int or None
        Length N of the 1/sqrt model ('sqrt'); for 'nonparametric' the N of the sqrt fit that set its window.
    shift_px : tuple of float
        ``(dx, dy)`` global shift, the fitted model's placement: for 'sqrt' the displacement of the first tap
        (the vertex for the sampled kind), for 'nonparametric' of the kernel's centroid. The explicit figures
        are :attr:`vertex_shift_px` ('sqrt' only) and :attr:`centroid_shift_px` (both).
    gain, offset : float
        ``capture ~ gain * (kernel * reference) + offset``.
    rms_residual : float
        RMS of the fit residual over the compared pixels (input units).
    relative_residual : float
        Residual norm over the norm of the compared capture pixels.
    r_squared : float
        Coefficient of determination of the fit.
    metadata : dict
        JSON-ready details (search ranges, compared region, sources).
    """

    kernel: np.ndarray
    origin_rc: tuple
    method: str
    axis: str
    n_px: object
    shift_px: tuple
    gain: float
    offset: float
    rms_residual: float
    relative_residual: float
    r_squared: float
    metadata: dict = field(default_factory=dict)

    @property
    def problems(self):
        """What makes this fit untrustworthy, in plain words (empty for a good fit); see :func:`fit_problems`."""
        return fit_problems(self)

    @property
    def centroid_shift_px(self):
        """``(dx, dy)`` of the kernel's centroid relative to zero displacement (px), for either method."""
        return PathPSF(self.kernel, self.origin_rc).shift_px

    @property
    def vertex_shift_px(self):
        """``(dx, dy)`` of the 1/sqrt model's vertex relative to zero displacement (px); None for 'nonparametric'.

        The sampled kind's vertex is its first tap's centre (``shift_px``); the pixel-integrated kind's lies half
        a pixel before it (``metadata['vertex_px']``). Records without ``vertex_px`` predate the
        pixel-integrated kind, so their vertex is ``shift_px``.
        """
        if self.method != "sqrt":
            return None
        vertex = self.metadata.get("vertex_px")
        return tuple(float(v) for v in self.shift_px) if vertex is None else _shift_pair(self.axis, vertex)

    def to_psf(self):
        """The kernel as a :class:`PathPSF` on the pixel grid (linear resampling to an integer origin)."""
        profile = self.kernel.ravel()
        along = 1 if self.axis == "x" else 0
        origin = float(self.origin_rc[along])
        fraction = origin - math.floor(origin)
        if fraction > 1e-12:
            profile = np.concatenate([profile * fraction, [0.0]]) + np.concatenate([[0.0], profile * (1 - fraction)])
            origin = math.floor(origin) + 1.0
        kernel = profile[None, :] if self.axis == "x" else profile[:, None]
        origin_rc = (0.0, origin) if self.axis == "x" else (origin, 0.0)
        return PathPSF(kernel / kernel.sum(), origin_rc)

    def to_dict(self):
        """JSON-ready form (the kernel as nested lists)."""
        return {"kernel": self.kernel.tolist(), "origin_rc": list(self.origin_rc), "method": self.method,
                "axis": self.axis, "n_px": self.n_px, "shift_px": list(self.shift_px), "gain": self.gain,
                "offset": self.offset, "rms_residual": self.rms_residual,
                "relative_residual": self.relative_residual, "r_squared": self.r_squared,
                "metadata": self.metadata}

    @classmethod
    def from_dict(cls, data):
        """Inverse of :meth:`to_dict`."""
        try:
            return cls(np.asarray(data["kernel"], dtype=float), tuple(data["origin_rc"]), data["method"],
                       data["axis"], data["n_px"], tuple(data["shift_px"]), float(data["gain"]),
                       float(data["offset"]), float(data["rms_residual"]), float(data["relative_residual"]),
                       float(data["r_squared"]), dict(data.get("metadata", {})))
        except (KeyError, TypeError, ValueError) as error:
            raise CalibrationError(f"not a calibration record ({type(error).__name__}: {error})") from None


def _prepare(reference, captured, axis, max_rows):
    if axis not in ("x", "y"):
        raise CalibrationError(f"axis must be 'x' or 'y', got {axis!r}")
    reference = np.asarray(reference)
    captured = np.asarray(captured)
    for name, image in (("reference", reference), ("capture", captured)):
        if image.ndim != 2 or image.size == 0:
            raise CalibrationError(f"{name} must be a non-empty 2D image, got shape {image.shape}")
        if image.dtype.kind not in "uif" or not np.all(np.isfinite(image)):
            raise CalibrationError(f"{name} must hold finite numbers")
    if reference.shape != captured.shape:
        raise CalibrationError(f"reference is {reference.shape[0]}x{reference.shape[1]} but the capture is "
                               f"{captured.shape[0]}x{captured.shape[1]}; they must match")
    if axis == "y":
        reference, captured = reference.T, captured.T
    rows = reference.shape[0]
    if max_rows is not None and rows > max_rows:
        keep = np.linspace(0, rows - 1, int(max_rows)).round().astype(int)
        reference, captured = reference[keep], captured[keep]
    return np.ascontiguousarray(reference, dtype=np.float64), np.ascontiguousarray(captured, dtype=np.float64)


def _figures(ssr, syy, yy, n):
    rms = math.sqrt(max(ssr, 0.0) / n)
    return rms, math.sqrt(max(ssr, 0.0) / yy) if yy > 0 else float("nan"), 1.0 - ssr / syy if syy > 0 else float("nan")


class _SqrtProblem:
    """Residual of ``capture ~ a * shift_s(k_N * reference) + b`` over a fixed interior, for any N and s."""

    def __init__(self, reference, captured, n_max, max_shift, kind="sampled"):
        rows, cols = reference.shape
        self.kind = kind
        self.reference_mean = float(reference.mean())
        reference = reference - self.reference_mean
        self.n_max, self.max_shift = n_max, max_shift
        self.interior = (max_shift + n_max - 1, cols - max_shift)
        width = self.interior[1] - self.interior[0]
        if width < max(16, cols // 10):
            raise CalibrationError(
                f"images {cols} px wide leave {max(width, 0)} px to compare for N up to {n_max} and shifts up to "
                f"+-{max_shift} px; use wider images or a smaller search range")
        self.pad = n_max + 2 * max_shift + 16
        self.length = scipy.fft.next_fast_len(cols + 2 * self.pad, real=True)
        buffer = np.zeros((rows, self.length))
        buffer[:, self.pad:self.pad + cols] = reference
        buffer[:, :self.pad] = reference[:, :1]
        buffer[:, self.pad + cols:] = reference[:, -1:]
        self.ref_spectrum = scipy.fft.rfft(buffer, axis=1, workers=-1)
        target = np.zeros((rows, self.length))
        lo, hi = self.interior
        target[:, self.pad + lo:self.pad + hi] = captured[:, lo:hi]
        self.cross = np.sum(scipy.fft.rfft(target, axis=1, workers=-1) * np.conj(self.ref_spectrum), axis=0)
        indicator = np.zeros(self.length)
        indicator[self.pad + lo:self.pad + hi] = rows
        self.window_cross = scipy.fft.rfft(indicator) * np.conj(self.ref_spectrum.sum(axis=0)) / rows
        band = captured[:, lo:hi]
        self.n = band.size
        self.sum_y = float(band.sum())
        self.sum_yy = float(np.sum(band**2))
        self.syy = self.sum_yy - self.sum_y**2 / self.n
        self.omega = 2 * np.pi * np.fft.rfftfreq(self.length)
        self.weights = np.full(self.omega.size, 2.0)
        self.weights[0] = 1.0
        if self.length % 2 == 0:
            self.weights[-1] = 1.0
        self._cache = {}

    def _terms(self, n_px):
        if n_px not in self._cache:
            taps = sqrt_psf(int(n_px), kind=self.kind)
            spectrum = scipy.fft.rfft(taps, n=self.length)
            blurred = scipy.fft.irfft(self.ref_spectrum * spectrum, n=self.length, axis=1, workers=-1)
            cum1 = np.concatenate([[0.0], np.cumsum(blurred.sum(axis=0))])
            cum2 = np.concatenate([[0.0], np.cumsum(np.sum(blurred**2, axis=0))])
            self._cache = {n_px: (self.cross * np.conj(spectrum), cum1, cum2, self.window_cross * np.conj(spectrum))}
        return self._cache[n_px]

    def _windowed(self, cumulative, shift):
        lo, hi = self.interior
        bounds = np.array([self.pad + lo - shift, self.pad + hi - shift])
        return np.diff(np.interp(bounds, np.arange(cumulative.size), cumulative))[0]

    def _ssr(self, xy, sx, sxx):
        sxy = xy - sx * self.sum_y / self.n
        cxx = sxx - sx**2 / self.n
        with np.errstate(divide="ignore", invalid="ignore"):
            ssr = self.syy - sxy**2 / cxx
            gain = sxy / cxx
        return ssr, gain

    def scan_shifts(self, n_px):
        """SSR and gain at every integer shift in [-max_shift, max_shift]."""
        spectrum, cum1, cum2, _ = self._terms(n_px)
        correlation = scipy.fft.irfft(spectrum, n=self.length)
        shifts = np.arange(-self.max_shift, self.max_shift + 1)
        xy = correlation[shifts % self.length]
        lo, hi = self.interior
        start = self.pad + lo - shifts
        stop = self.pad + hi - shifts
        sx = cum1[stop] - cum1[start]
        sxx = cum2[stop] - cum2[start]
        ssr, gain = self._ssr(xy, sx, sxx)
        ssr = np.where(gain > 0, ssr, np.inf)
        return shifts, ssr

    def at(self, n_px, shift):
        """SSR, gain and offset at a fractional shift."""
        spectrum, cum1, cum2, window_spectrum = self._terms(n_px)
        phase = np.exp(1j * self.omega * shift)
        xy = float(np.sum(self.weights * np.real(spectrum * phase))) / self.length
        sx = float(np.sum(self.weights * np.real(window_spectrum * phase))) / self.length
        sxx = self._windowed(cum2, shift)
        ssr, gain = self._ssr(xy, sx, sxx)
        offset = (self.sum_y - gain * sx) / self.n - gain * self.reference_mean
        return float(ssr), float(gain), float(offset)

    def best(self, n_px):
        """Best (ssr, shift, gain, offset) for one N, with a sub-pixel refinement of the shift."""
        shifts, ssr = self.scan_shifts(n_px)
        index = int(np.argmin(ssr))
        if not np.isfinite(ssr[index]):
            return math.inf, 0.0, 0.0, 0.0
        centre = float(shifts[index])
        low, high = max(centre - 1, -self.max_shift), min(centre + 1, self.max_shift)
        result = scipy.optimize.minimize_scalar(lambda s: self.at(n_px, s)[0], bounds=(low, high), method="bounded",
                                                options={"xatol": 1e-3})
        shift = float(result.x) if result.fun <= ssr[index] else centre
        ssr_value, gain, offset = self.at(n_px, shift)
        return ssr_value, shift, gain, offset


def _coarse_grid(n_min, n_max):
    grid, value = [], n_min
    while value < n_max:
        grid.append(value)
        value += max(1, int(round(0.04 * value)))
    grid.append(n_max)
    return sorted(set(grid))


def _check_range(n_range, cols):
    n_min, n_max = n_range if n_range is not None else (2, None)
    n_max = cols // 4 if n_max is None else n_max
    if not (isinstance(n_min, (int, np.integer)) and isinstance(n_max, (int, np.integer)) and 1 <= n_min <= n_max):
        raise CalibrationError(f"n_range must be integers 1 <= n_min <= n_max, got ({n_min}, {n_max})")
    return int(n_min), int(n_max)


def _geometry(axis, taps, origin):
    kernel = taps[None, :] if axis == "x" else taps[:, None]
    origin_rc = (0.0, origin) if axis == "x" else (origin, 0.0)
    return kernel, origin_rc


def _shift_pair(axis, value):
    return (float(value), 0.0) if axis == "x" else (0.0, float(value))


def fit_sqrt_psf(reference, captured, *, axis="x", n_range=None, max_shift_px=None, max_rows=DEFAULT_MAX_ROWS,
                 kind="sampled"):
    """Fit the paper's 1/sqrt(i) PSF: its length N, the sub-pixel global shift, and gain/offset.

    Parameters
    ----------
    reference : ndarray, shape (rows, cols)
        Image taken with the lens stationary at its reference position.
    captured : ndarray, shape (rows, cols)
        Image of the same static scene taken with the lens moving (e.g. a parabola along ``axis``).
    axis : {'x', 'y'}, optional
        Motion axis (default 'x').
    n_range : tuple of int, optional
        ``(n_min, n_max)`` searched (default ``(2, length // 4)``, length along the axis).
    max_shift_px : int, optional
        Largest |shift| of the vertex searched (default length // 8).
    max_rows : int, optional
        Lines across the axis used (evenly spaced; default 512).
    kind : {'sampled', 'pixel_integrated'}, optional
        Taps of the model (:func:`lensmotion.psf.sqrt_psf`): 'sampled' (default), the paper's eq. 2,
        B(i) = i^(-1/2); 'pixel_integrated', the parabola's exact per-pixel dwell, B(i) ~ sqrt(i) - sqrt(i - 1),
        which gives the vertex pixel about twice the sampled form's share. Recorded as ``metadata['kind']``.
        For both kinds ``shift_px`` is the displacement of the first tap (the kernel's placement). The sampled
        form puts the vertex at that tap's centre; the pixel-integrated tap i holds the dwell over [i - 1, i) px
        from the vertex, so its vertex lies half a pixel before the first tap's centre. ``metadata['vertex_px']``
        gives the vertex's displacement along ``axis`` for either kind.

    Returns
    -------
    Calibration
    """
    if kind not in ("sampled", "pixel_integrated"):
        raise CalibrationError(f"kind must be 'sampled' or 'pixel_integrated', got {kind!r}")
    reference, captured = _prepare(reference, captured, axis, max_rows)
    cols = reference.shape[1]
    n_min, n_max = _check_range(n_range, cols)
    max_shift = cols // 8 if max_shift_px is None else int(max_shift_px)
    if max_shift < 1:
        raise CalibrationError(f"max_shift_px must be >= 1, got {max_shift_px!r}")
    problem = _SqrtProblem(reference, captured, n_max, max_shift, kind)
    if problem.syy <= 0:
        raise CalibrationError("the capture is flat over the compared region: nothing to fit")
    results = {}

    def evaluate(n_px):
        if n_px not in results:
            results[n_px] = problem.best(n_px)
        return results[n_px][0]

    coarse = _coarse_grid(n_min, n_max)
    values = [evaluate(n) for n in coarse]
    best_index = int(np.argmin(values))
    low = coarse[max(0, best_index - 1)]
    high = coarse[min(len(coarse) - 1, best_index + 1)]
    for n_px in range(low, high + 1):
        evaluate(n_px)
    n_best = min(results, key=lambda n: results[n][0])
    ssr, shift, gain, offset = results[n_best]
    if not math.isfinite(ssr):
        raise CalibrationError("no positive-gain fit found: is the capture of the same scene as the reference?")
    rms, relative, r_squared = _figures(ssr, problem.syy, problem.sum_yy, problem.n)
    kernel, origin_rc = _geometry(axis, sqrt_psf(int(n_best), kind=kind), -shift)
    metadata = {"kind": kind, "vertex_px": shift - (0.5 if kind == "pixel_integrated" else 0.0),
                "n_range": [n_min, n_max], "max_shift_px": max_shift, "compared_interval": list(problem.interior),
                "compared_pixels": problem.n, "evaluated_n": len(results),
                "residual_by_n": {str(n): math.sqrt(max(v[0], 0) / problem.n) for n, v in sorted(results.items())}}
    return Calibration(kernel, origin_rc, "sqrt", axis, int(n_best), _shift_pair(axis, shift), gain, offset, rms,
                       relative, r_squared, metadata)


def _correlation_sums(reference, captured, lo, length, interior):
    """Normal equations of ``captured[x] = sum_m k_m reference[x - lo - m] + b`` over the interior columns."""
    i0, i1 = interior
    band = captured[:, i0:i1]
    gram = np.empty((length, length))
    for lag in range(length):
        product = np.sum(reference[:, lag:] * reference[:, :reference.shape[1] - lag], axis=0)
        cumulative = np.concatenate([[0.0], np.cumsum(product)])
        m = np.arange(length - lag)
        values = cumulative[i1 - lo - m - lag] - cumulative[i0 - lo - m - lag]
        gram[m, m + lag] = values
        gram[m + lag, m] = values
    rhs = np.array([np.sum(band * reference[:, i0 - lo - m:i1 - lo - m]) for m in range(length)])
    column_sums = np.concatenate([[0.0], np.cumsum(reference.sum(axis=0))])
    m = np.arange(length)
    means = column_sums[i1 - lo - m] - column_sums[i0 - lo - m]
    return gram, rhs, means, band


def fit_nonparametric_psf(reference, captured, *, axis="x", support_px=None, regularization=1e-2, n_range=None,
                          max_shift_px=None, max_rows=DEFAULT_MAX_ROWS):
    """Fit a free non-negative 1D kernel by regularised least squares (sum 1 after the gain is taken out).

    Parameters
    ----------
    reference, captured : ndarray, shape (rows, cols)
        As for :func:`fit_sqrt_psf`.
    axis : {'x', 'y'}, optional
        Motion axis.
    support_px : tuple of int, optional
        ``(lo, hi)`` displacement window (px, inclusive) of the kernel. Default: the window of a
        :func:`fit_sqrt_psf` fit, widened by max(4, N / 10) px on each side.
    regularization : float, optional
        Ridge weight relative to the mean diagonal of the normal matrix (default 1e-2).
    n_range, max_shift_px : optional
        Search ranges of the sqrt fit that sets the default window.
    max_rows : int, optional
        Lines across the axis used.

    Returns
    -------
    Calibration
    """
    if not (math.isfinite(regularization) and regularization >= 0):
        raise CalibrationError(f"regularization must be >= 0, got {regularization!r}")
    sqrt_fit = None
    if support_px is None:
        sqrt_fit = fit_sqrt_psf(reference, captured, axis=axis, n_range=n_range, max_shift_px=max_shift_px,
                                max_rows=max_rows)
        vertex = sqrt_fit.shift_px[0 if axis == "x" else 1]
        margin = max(4, sqrt_fit.n_px // 10)
        support_px = (int(math.floor(vertex)) - margin, int(math.ceil(vertex)) + sqrt_fit.n_px + margin)
    lo, hi = (int(v) for v in support_px)
    if hi < lo:
        raise CalibrationError(f"support_px must be (lo, hi) with lo <= hi, got {support_px!r}")
    ref, cap = _prepare(reference, captured, axis, max_rows)
    cols = ref.shape[1]
    interior = (max(0, hi), min(cols, cols + lo))
    if interior[1] - interior[0] < max(16, cols // 10):
        raise CalibrationError(f"a kernel window of [{lo}, {hi}] px leaves too few columns to compare in "
                               f"{cols} px wide images")
    length = hi - lo + 1
    gram, rhs, means, band = _correlation_sums(ref, cap, lo, length, interior)
    n = band.size
    sum_y = float(band.sum())
    sum_yy = float(np.sum(band**2))
    syy = sum_yy - sum_y**2 / n
    if syy <= 0:
        raise CalibrationError("the capture is flat over the compared region: nothing to fit")
    gram_c = gram - np.outer(means, means) / n
    rhs_c = rhs - means * sum_y / n
    ridge = regularization * np.trace(gram_c) / length
    factor = scipy.linalg.cholesky(gram_c + (ridge + 1e-12 * np.trace(gram_c) / length) * np.eye(length),
                                   lower=True)
    target = scipy.linalg.solve_triangular(factor, rhs_c, lower=True)
    taps, _ = scipy.optimize.nnls(factor.T, target, maxiter=50 * length)
    gain = float(taps.sum())
    if gain <= 0:
        raise CalibrationError("the non-negative fit is all zero: is the capture of the same scene as the reference?")
    ssr = syy - 2 * taps @ rhs_c + taps @ gram_c @ taps
    offset = (sum_y - taps @ means) / n
    rms, relative, r_squared = _figures(float(ssr), syy, sum_yy, n)
    kernel_taps = taps / gain
    centroid = lo + float(np.sum(np.arange(length) * kernel_taps))
    kernel, origin_rc = _geometry(axis, kernel_taps, float(-lo))
    metadata = {"support_px": [lo, hi], "regularization": regularization, "compared_interval": list(interior),
                "compared_pixels": n}
    if sqrt_fit is not None:
        metadata["sqrt_fit"] = {"n_px": sqrt_fit.n_px, "shift_px": list(sqrt_fit.shift_px),
                                "rms_residual": sqrt_fit.rms_residual, "r_squared": sqrt_fit.r_squared}
    return Calibration(kernel, origin_rc, "nonparametric", axis, sqrt_fit.n_px if sqrt_fit else None,
                       _shift_pair(axis, centroid), gain, float(offset), rms, relative, r_squared, metadata)


def fit_problems(calibration, *, min_r_squared=POOR_FIT_R_SQUARED):
    """The reasons a calibration should not be trusted; an empty list for a good fit.

    A fit is poor when its coefficient of determination is below ``min_r_squared``, or when the fitted
    length N lies on the edge of the searched range (the best N may lie outside it, or the pair shows no blur
    along the axis: a swapped pair fits N at its minimum).

    Parameters
    ----------
    calibration : Calibration
        The fit.
    min_r_squared : float, optional
        Smallest acceptable R^2 (default :data:`POOR_FIT_R_SQUARED`).

    Returns
    -------
    list of str
        One plain-language sentence per problem.
    """
    problems = []
    if not calibration.r_squared >= min_r_squared:
        problems.append(f"R^2 = {calibration.r_squared:.3f} is below {min_r_squared:g}")
    n_range = calibration.metadata.get("n_range")
    if calibration.method == "sqrt" and n_range and calibration.n_px in tuple(n_range) and n_range[0] != n_range[1]:
        edge = "smallest" if calibration.n_px == n_range[0] else "largest"
        problems.append(f"N = {calibration.n_px} is the {edge} length searched ({n_range[0]}..{n_range[1]})")
    return problems


def calibrate(reference, captured, *, method="sqrt", axis="x", **kwargs):
    """Calibrate a PSF with ``method`` 'sqrt' (:func:`fit_sqrt_psf`) or 'nonparametric' (:func:`fit_nonparametric_psf`)."""
    if method == "sqrt":
        return fit_sqrt_psf(reference, captured, axis=axis, **kwargs)
    if method == "nonparametric":
        return fit_nonparametric_psf(reference, captured, axis=axis, **kwargs)
    raise CalibrationError(f"method must be 'sqrt' or 'nonparametric', got {method!r}")


@dataclass(frozen=True)
class SqrtFit:
    """Best fit of the sampled, sum-normalised model B(i) = 1/sqrt(i), i = 1..N, to a kernel profile.

    Attributes
    ----------
    length_px : int
        Best-fit N (pixels).
    vertex_index : int
        Index of the profile bin that holds the model's first tap (the vertex).
    flipped : bool
        True when the profile's vertex is at its right end (the model was fitted to the reversed profile).
    residual_rms : float
        RMS of the profile minus the model over the fitted support (same units as the profile).
    relative_residual : float
        ``||profile - model|| / ||profile||``.
    """

    length_px: int
    vertex_index: int
    flipped: bool
    residual_rms: float
    relative_residual: float


def fit_sqrt_length(profile, *, max_length_px=None, vertex_search_px=3):
    """Fit the length N of the sampled 1/sqrt PSF to a kernel profile by exact least squares over N.

    The model is zero outside ``[vertex, vertex + N)``, so mass elsewhere counts as error. For every
    candidate vertex bin and every N the squared error has the closed form
    ``sum p^2 - 2 C_N / S_N + H_N / S_N^2`` with ``S_N = sum_{i<=N} i^-1/2``, ``H_N = sum_{i<=N} 1/i`` and
    ``C_N = sum_{i<=N} p[v + i - 1] i^-1/2``, so all N are scored at once from prefix sums.

    Parameters
    ----------
    profile : array_like, shape (n,)
        Non-negative kernel profile along the motion axis (normalised here to sum 1).
    max_length_px : int, optional
        Largest N considered (default ``3 n``).
    vertex_search_px : int, optional
        The vertex is searched within this many bins of the profile's peak (default 3).

    Returns
    -------
    SqrtFit
    """
    profile = np.asarray(profile, dtype=float)
    if profile.ndim != 1 or profile.size < 2:
        raise ValueError(f"profile must be 1D with at least 2 bins, got shape {profile.shape}")
    if not np.all(np.isfinite(profile)) or np.any(profile < 0) or profile.sum() <= 0:
        raise ValueError("profile must be finite, non-negative and not all zero")
    profile = profile / profile.sum()
    peak = int(np.argmax(profile))
    flipped = peak > (profile.size - 1) / 2
    if flipped:
        profile = profile[::-1]
        peak = profile.size - 1 - peak
    max_length = int(max_length_px or 3 * profile.size)
    padded = np.concatenate([profile, np.zeros(max_length)])
    i = np.arange(1, max_length + 1, dtype=float)
    inverse_sqrt = 1.0 / np.sqrt(i)
    s_n = np.cumsum(inverse_sqrt)
    h_n = np.cumsum(1.0 / i)
    total_power = float(np.sum(profile**2))
    best = None
    for vertex in range(max(0, peak - vertex_search_px), min(profile.size, peak + vertex_search_px + 1)):
        c_n = np.cumsum(padded[vertex:vertex + max_length] * inverse_sqrt)
        error = total_power - 2.0 * c_n / s_n + h_n / s_n**2
        error[0] = np.inf
        index = int(np.argmin(error))
        if best is None or error[index] < best[0]:
            best = (float(error[index]), index + 1, vertex)
    error, length, vertex = best
    error = max(error, 0.0)
    support = max(profile.size, vertex + length)
    residual_rms = float(np.sqrt(error / support))
    relative = float(np.sqrt(error / total_power))
    vertex_index = (len(profile) - 1 - vertex) if flipped else vertex
    return SqrtFit(int(length), int(vertex_index), bool(flipped), residual_rms, relative)
