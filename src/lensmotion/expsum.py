"""1D PSFs as sums of truncated exponentials (``h[i] ~ sum_k w_k r_k**i``): the fit, its error and a reference blur.

A PSF that is a smooth, completely monotone function of the tap index, such as the paper's ``B(i) = 1/sqrt(i)``, is
close to a short sum of exponentials, and each exponential truncated after ``L`` taps is an exact first-order
recursive filter (``y[n] = r y[n-1] + w x[n] - w r**L x[n-L]``): a blur then costs O(K) operations a pixel, whatever
``L`` (native/src/lensexp.c, ``engine='exponentials'`` of :func:`lensmotion.restoration.richardson_lucy`).

:func:`fit` finds the fewest terms whose largest relative tap error ``max_i |h~_i - h_i| / h_i`` is within a tolerance:
for each K, Gauss-Newton (Levenberg-Marquardt, analytic Jacobian) on the decay constants and weights from log-spaced
decay constants, weighted by ``1 / h_i``, then a few Lawson reweightings towards the minimax fit. That error bounds the
blur's error pixel by pixel for a non-negative image: ``|H~x - Hx| <= error * Hx`` (and the same for the adjoint). For
``sqrt_psf(178)``: 6 terms 1.9e-4, 7 terms 3.0e-5, 8 terms 4.4e-6.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

__all__ = ["DEFAULT_TOLERANCE", "MAX_TERMS", "ExponentialSum", "fit", "blur_reference"]

#: Default bound on the largest relative tap error ``max_i |h~_i - h_i| / h_i`` of an accepted fit.
DEFAULT_TOLERANCE = 1e-5
#: Most terms :func:`fit` tries (the native kernel takes up to ``lensmotion.native_rl.MAX_TERMS``).
MAX_TERMS = 12
#: Slowest decay constant a term may have, times the PSF length: a term decays by at least ``exp(-0.05)`` over the
#: PSF, so that no term is a plain running sum (what a box needs; the rectangles engine serves boxes).
_SLOWEST_DECAY = 0.05
#: Lawson reweighting rounds after the least-squares fit (each moves the fit towards the minimax one).
_LAWSON_ROUNDS = 4


@dataclass(frozen=True)
class ExponentialSum:
    """Taps ``h~[i] = sum_k weights[k] * rates[k]**i`` for ``0 <= i < length``.

    Attributes
    ----------
    rates : (K,) ndarray of float64
        ``r_k``, in (0, 1), slowest last.
    weights : (K,) ndarray of float64
        ``w_k``.
    length : int
        Taps ``L``.
    relative_error : float
        ``max_i |h~_i - h_i| / h_i`` against the taps it was fitted to.
    """

    rates: np.ndarray
    weights: np.ndarray
    length: int
    relative_error: float

    @property
    def terms(self):
        """Number of exponentials K."""
        return int(self.rates.size)

    def taps(self):
        """The approximated taps ``h~``, shape ``(length,)``, float64."""
        return _design(self.rates, self.length) @ self.weights


def _design(rates, length):
    return np.asarray(rates, dtype=np.float64)[np.newaxis, :] ** np.arange(length, dtype=np.float64)[:, np.newaxis]


def _levenberg_marquardt(residual_and_jacobian, params, iterations=1000):
    """Minimise ``|r(p)|^2`` from ``params`` by Levenberg-Marquardt; return the best parameters found."""
    residual, jacobian = residual_and_jacobian(params)
    cost = float(residual @ residual)
    damping = 1e-3
    for _ in range(iterations):
        normal = jacobian.T @ jacobian
        gradient = jacobian.T @ residual
        diagonal = np.diag(normal).copy()
        diagonal[diagonal == 0] = 1.0
        try:
            step = np.linalg.solve(normal + damping * np.diag(diagonal), -gradient)
        except np.linalg.LinAlgError:
            damping *= 10
            continue
        trial = params + step
        trial_residual, trial_jacobian = residual_and_jacobian(trial)
        trial_cost = float(trial_residual @ trial_residual)
        if np.isfinite(trial_cost) and trial_cost < cost:
            converged = cost - trial_cost <= 1e-12 * cost
            params, residual, jacobian, cost = trial, trial_residual, trial_jacobian, trial_cost
            damping = max(damping / 3, 1e-12)
            if converged:
                break
        else:
            damping *= 4
            if damping > 1e12:
                break
    return params


def _fit_terms(taps, count, tolerance):
    """The best ``count``-term fit found, ``(rates, weights, error)``, of positive ``taps`` (None if none)."""
    length = taps.size
    index = np.arange(length, dtype=np.float64)
    floor = _SLOWEST_DECAY / length
    decay = np.maximum(np.logspace(np.log10(0.3 / length), np.log10(3.0), count), 2 * floor)
    weights = np.linalg.lstsq(np.exp(-np.outer(index, decay)) / taps[:, None], np.ones(length), rcond=None)[0]
    params = np.concatenate([np.log(decay - floor), weights])
    emphasis = np.ones(length)
    best = None

    def unpack(p):
        return floor + np.exp(np.clip(p[:count], -60.0, 5.0)), p[count:]

    for round_ in range(_LAWSON_ROUNDS + 1):
        def residual_and_jacobian(p, emphasis=emphasis):
            decays, w = unpack(p)
            basis = np.exp(-np.outer(index, decays))
            scale = emphasis / taps
            jac = np.empty((length, 2 * count))
            jac[:, :count] = -basis * (index[:, None] * (decays - floor) * w)
            jac[:, count:] = basis
            return scale * (basis @ w - taps), jac * scale[:, None]

        with np.errstate(all="ignore"):
            params = _levenberg_marquardt(residual_and_jacobian, params)
            decays, w = unpack(params)
            error = np.abs(np.exp(-np.outer(index, decays)) @ w - taps) / taps
        worst = float(np.max(error))
        if not np.isfinite(worst):
            break
        if best is None or worst < best[2]:
            best = (np.exp(-decays), w.copy(), worst)
        if worst == 0 or worst > 3 * tolerance:
            break  # the least-squares fit is far off: reweighting towards minimax gains about 2.5x, not more
        emphasis = emphasis * np.sqrt(error / worst + 1e-3)
        emphasis /= emphasis.mean()
    return best


@functools.lru_cache(maxsize=32)
def _fit_cached(key, tolerance, max_terms):
    taps = np.frombuffer(key, dtype=np.float64)
    best = None
    stalled = 0
    for count in range(1, max_terms + 1):
        found = _fit_terms(taps, count, tolerance)
        if found is not None and (best is None or found[2] < 0.7 * best[2]):
            best, stalled = found, 0
        else:
            stalled += 1
        if best is not None and best[2] <= tolerance:
            break
        if count >= 3 and stalled >= 2:
            break  # two more terms gained nothing: not a smooth function of the tap index
    return best


def fit(taps, *, tolerance=DEFAULT_TOLERANCE, max_terms=MAX_TERMS):
    """The fewest truncated exponentials whose largest relative tap error is within ``tolerance``.

    Fits are cached per PSF (``sqrt_psf(178)``: 8 terms, about 0.2 s for the search over K).

    Parameters
    ----------
    taps : (L,) or (1, L) array_like
        Positive PSF taps (any scale; the fit is of the taps as given), ``L >= 2``.
    tolerance : float, optional
        Largest accepted ``max_i |h~_i - h_i| / h_i`` (default :data:`DEFAULT_TOLERANCE`).
    max_terms : int, optional
        Most terms tried, in ``[1,`` :data:`MAX_TERMS` ``]``.

    Returns
    -------
    ExponentialSum
        Terms ordered slowest last.

    Raises
    ------
    ValueError
        If the taps are not a positive 1D array, or no sum of at most ``max_terms`` exponentials is within
        ``tolerance`` (the message gives the best error found).
    """
    taps = np.asarray(taps, dtype=np.float64)
    if taps.ndim == 2 and 1 in taps.shape:
        taps = taps.ravel()
    if taps.ndim != 1 or taps.size < 2:
        raise ValueError(f"an exponential sum fits 1D taps of length >= 2, got shape {taps.shape}")
    if not np.all(np.isfinite(taps)):
        raise ValueError("taps contain NaN or infinite values")
    if np.any(taps <= 0):
        raise ValueError("taps must all be positive (a zero tap has no relative error bound)")
    if not (0 < tolerance < 1):
        raise ValueError(f"tolerance must be in (0, 1), got {tolerance!r}")
    if not (int(max_terms) == max_terms and 1 <= max_terms <= MAX_TERMS):
        raise ValueError(f"max_terms must be an integer in [1, {MAX_TERMS}], got {max_terms!r}")
    scale = float(np.max(taps))
    best = _fit_cached((taps / scale).tobytes(), float(tolerance), int(max_terms))
    if best is None or best[2] > tolerance:
        detail = "no fit converged" if best is None else f"the best, {best[1].size} terms, has {best[2]:.2e}"
        raise ValueError(f"no sum of at most {max_terms} exponentials has a relative tap error within "
                         f"{tolerance:g}: {detail}")
    rates, weights, error = best
    order = np.argsort(rates)
    return ExponentialSum(rates[order].copy(), weights[order] * scale, int(taps.size), float(error))


def blur_reference(rows, taps, centre=None, *, adjoint=False):
    """Rows blurred by ``taps`` as ``scipy.signal.convolve(row, taps, 'same')`` (or its transpose), float64.

    Parameters
    ----------
    rows : (M, N) array_like
        Input rows (0 outside).
    taps : (L,) array_like
        The kernel.
    centre : int, optional
        The tap at the origin (default ``(L - 1) // 2``, scipy's ``'same'``).
    adjoint : bool, optional
        The correlation ``out[n] = sum_i taps[i] rows[n - centre + i]`` instead.

    Returns
    -------
    (M, N) ndarray of float64
    """
    import scipy.signal

    rows = np.atleast_2d(np.asarray(rows, dtype=np.float64))
    taps = np.asarray(taps, dtype=np.float64)
    length = taps.size
    centre = (length - 1) // 2 if centre is None else int(centre)
    cols = rows.shape[1]
    kernel = taps[::-1] if adjoint else taps
    full = scipy.signal.convolve(rows, kernel[np.newaxis], mode="full")
    start = length - 1 - centre if adjoint else centre
    return full[:, start:start + cols]
