"""ctypes binding of the native Richardson-Lucy kernels: rectangle-sum blurs by running sums (native/src/lensrl.c)
and 1D blurs by sums of truncated exponentials, recursive filters (native/src/lensexp.c).

The library is found through ``$LENSMOTION_RL_LIB`` (a path), else the copy installed in the package. Where it is
missing, :func:`available` is False and :mod:`lensmotion.restoration` uses its FFT path; ``LENSMOTION_REQUIRE_NATIVE=1``
turns the absence into an error (CI sets it, so a broken build cannot pass as a fallback).
"""

from __future__ import annotations

import ctypes

import numpy as np

from lensmotion import native_library

__all__ = ["ABI_VERSION", "MAX_TERMS", "NativeUnavailableError", "available", "box_step", "finish_rows", "extrapolate",
           "exp_blur", "exp_step", "BLUR", "RATIO", "UPDATE"]

#: The ABI this binding speaks (``LENSRL_ABI_VERSION`` in native/include/lensrl.h).
ABI_VERSION = 3
#: Most terms of an exponential-sum filter (``LENSRL_EXP_MAX_TERMS``).
MAX_TERMS = 16
#: Modes of :func:`box_step` (``enum lensrl_mode``).
BLUR, RATIO, UPDATE = 0, 1, 2
_ERRORS = {-1: "bad argument", -2: "out of memory"}


class NativeUnavailableError(RuntimeError):
    """The native kernel library is missing, does not load, or has another ABI version."""


def _bind(lib):
    p, i32, i64 = ctypes.c_void_p, ctypes.c_int32, ctypes.c_int64
    lib.lensrl_box_step.restype = i32
    lib.lensrl_box_step.argtypes = [i32, p, i64, p, i64, p, p, p, i64, p, p, i64, i32, i32, i32, i32, i32, p, p, p,
                                    ctypes.c_float, i32, p]
    lib.lensrl_finish_rows.restype = i32
    lib.lensrl_finish_rows.argtypes = [i32, p, i64, p, i64, p, p, p, i64, p, p, i64, i32, i32, i32, i32, p,
                                       ctypes.c_float, i32, p]
    lib.lensrl_exp_blur.restype = i32
    lib.lensrl_exp_blur.argtypes = [i32, p, i64, p, i64, i32, i32, i32, p, p, i32, i32]
    lib.lensrl_exp_step.restype = i32
    lib.lensrl_exp_step.argtypes = [p, i64, p, ctypes.c_float, p, p, p, i64, p, p, i64, i32, i32, i32, i32, i32, p,
                                    p, i32, i32, p, p, ctypes.c_float, i32, p]
    lib.lensrl_extrapolate.restype = None
    lib.lensrl_extrapolate.argtypes = [p, p, i64, ctypes.c_float]


_LIBRARY = native_library.LazyLibrary("lensrl", "LENSMOTION_RL_LIB", "native deblurring library", NativeUnavailableError,
                                      {"lensrl_abi_version": ABI_VERSION}, _bind)
_load = _LIBRARY.get


def available():
    """Whether the native library loads (raises instead when ``LENSMOTION_REQUIRE_NATIVE=1``)."""
    return _LIBRARY.available()


def _pointer(array, dtype=np.float32):
    if array is None:
        return None
    if array.dtype != dtype or array.strides[-1] != array.itemsize:
        raise TypeError(f"native kernel needs {np.dtype(dtype).name} rows with unit stride, got {array.dtype}")
    return array.ctypes.data


def _pitch(array):
    return 0 if array is None else native_library.row_pitch(array)


def box_step(mode, source, out, offsets, weights, *, rows=None, data=None, inverse_variance=None, inverse_norm=None,
             factor=None, gradient=None, region=None, eps=1e-12, sums_change=False, sums=None):
    """Run one native pass (:data:`BLUR`, :data:`RATIO` or :data:`UPDATE`) over ``rows`` of a float32 plane.

    Parameters
    ----------
    mode : int
        What is written once the blur ``b = sum_r w_r box_r(source)`` of a row is known (see lensrl.h).
    source, out : (M, N) float32 ndarray
        The blurred plane and the output plane (the estimate itself for :data:`UPDATE`); rows of unit stride.
    offsets : (R, 4) int32 ndarray
        ``(dy0, dy1, dx0, dx1)`` per rectangle (:meth:`lensmotion.boxes.BoxKernel.offsets`).
    weights : (R,) float32 ndarray
    rows : (int, int), optional
        Output rows ``[start, stop)`` (default all).
    data, inverse_variance, factor, gradient : (M, N) float32 ndarray, optional
        Observed data and its inverse noise variance (:data:`RATIO`; with the latter, ``sums[4]`` accumulates the
        chi-square ``sum (data - b)^2 / variance`` over the region), TV factor and Biggs-Andrews gradient
        (:data:`UPDATE`); one pitch.
    inverse_norm : (M, N) or (N,) float32 ndarray, optional
        ``1 / H^T 1``; a single row applies to every row.
    region : (int, int, int, int), optional
        Data region ``(row0, row1, col0, col1)`` (default the whole plane).
    eps : float
        Floor of the blurred estimate in the ratio.
    sums_change : bool
        Accumulate the relative-change sums over the region.
    sums : (5,) float64 ndarray, optional
        Accumulator (see lensrl.h); a new one is made if omitted.

    Returns
    -------
    (5,) float64 ndarray
        ``sums``.
    """
    lib = _load()
    planes, region, sums = _plane_arguments(source, rows, region, sums, data, inverse_variance, inverse_norm, factor,
                                            gradient)
    status = lib.lensrl_box_step(
        int(mode), _pointer(source), _pitch(source), _pointer(out), _pitch(out), *planes, len(weights),
        _pointer(offsets, np.int32), _pointer(weights), region.ctypes.data, float(eps), int(bool(sums_change)),
        sums.ctypes.data)
    if status != 0:
        raise ValueError(f"native box step refused its arguments: {_ERRORS.get(status, status)}")
    return sums


def _plane_arguments(plane, rows, region, sums, data, inverse_variance, inverse_norm, factor, gradient):
    """The arguments both native passes share, from ``data`` to ``row_stop``, with the region and the sums."""
    m, n = plane.shape
    start, stop = (0, m) if rows is None else rows
    region = np.asarray((0, m, 0, n) if region is None else region, dtype=np.int32)
    sums = np.zeros(5) if sums is None else sums
    if sums.shape != (5,) or sums.dtype != np.float64:
        raise TypeError("sums must be a float64 array of 5 entries")
    aux = next((a for a in (data, inverse_variance, factor, gradient) if a is not None), None)
    norm_pitch = 0 if inverse_norm is None or inverse_norm.ndim == 1 else _pitch(inverse_norm)
    planes = (_pointer(data), _pointer(inverse_variance), _pointer(inverse_norm), norm_pitch, _pointer(factor),
              _pointer(gradient), _pitch(aux), m, n, int(start), int(stop))
    return planes, region, sums


def finish_rows(mode, blurred, out, *, rows=None, data=None, inverse_variance=None, inverse_norm=None, factor=None,
                gradient=None, region=None, eps=1e-12, sums_change=False, sums=None):
    """The pointwise part of :func:`box_step` for a blur computed elsewhere (the FFT engine).

    Parameters
    ----------
    mode : int
        :data:`RATIO` (``blurred`` holds ``H x``; ``out``, which may be ``blurred`` itself, gets the ratio) or
        :data:`UPDATE` (``blurred`` holds ``H^T(ratio)``; ``out`` is the estimate, updated in place).
    blurred, out : (M, N) float32 ndarray
    rows, data, inverse_variance, inverse_norm, factor, gradient, region, eps, sums_change, sums
        As in :func:`box_step`.

    Returns
    -------
    (5,) float64 ndarray
        ``sums``.
    """
    lib = _load()
    planes, region, sums = _plane_arguments(blurred, rows, region, sums, data, inverse_variance, inverse_norm, factor,
                                            gradient)
    status = lib.lensrl_finish_rows(
        int(mode), _pointer(blurred), _pitch(blurred), _pointer(out), _pitch(out), *planes, region.ctypes.data,
        float(eps), int(bool(sums_change)), sums.ctypes.data)
    if status != 0:
        raise ValueError(f"native finishing pass refused its arguments: {_ERRORS.get(status, status)}")
    return sums


def extrapolate(estimate, previous, alpha):
    """``estimate <- max(estimate + alpha (estimate - previous), 0)``, ``previous <- old estimate`` (float32, in place)."""
    lib = _load()
    if estimate.shape != previous.shape or not (estimate.flags.c_contiguous and previous.flags.c_contiguous):
        raise TypeError("estimate and previous must be C-contiguous arrays of one shape")
    lib.lensrl_extrapolate(_pointer(estimate), _pointer(previous), estimate.size, float(alpha))


def _terms(rates, weights, length, centre):
    """The filter arguments of the exponential kernels, checked: (count, rates, weights) as float64 arrays."""
    rates = np.ascontiguousarray(rates, dtype=np.float64)
    weights = np.ascontiguousarray(weights, dtype=np.float64)
    if rates.ndim != 1 or rates.shape != weights.shape or not 1 <= rates.size <= MAX_TERMS:
        raise ValueError(f"rates and weights must be two 1D arrays of one length in [1, {MAX_TERMS}], got shapes "
                         f"{rates.shape} and {weights.shape}")
    if not np.all((rates > 0) & (rates < 1)) or not np.all(np.isfinite(weights)):
        raise ValueError("rates must lie in (0, 1) and weights be finite")
    if not (int(length) >= 1 and 0 <= int(centre) < int(length)):
        raise ValueError(f"need length >= 1 and 0 <= centre < length, got length {length}, centre {centre}")
    return rates.size, rates, weights


def exp_blur(source, out, rates, weights, length, centre, *, adjoint=False):
    """Blur the rows of a float32 plane by ``h[i] = sum_k weights[k] rates[k]**i``, ``0 <= i < length``.

    ``out[y, n] = sum_i h[i] source[y, n + centre - i]`` (``scipy.signal.convolve(row, h, 'same')`` for ``centre =
    (length - 1) // 2``), or with ``adjoint`` the transpose ``sum_i h[i] source[y, n - centre + i]``; the source is 0
    outside the plane. O(K) operations a pixel, whatever the length (float32; the terms that remember more than 32
    taps are split into blocks of ``length`` columns instead of subtracting what leaves their window).

    Parameters
    ----------
    source, out : (M, N) float32 ndarray
        Input and output planes (rows of unit stride, not overlapping).
    rates, weights : (K,) array_like
        The terms, ``0 < rates < 1``, ``1 <= K <=`` :data:`MAX_TERMS`.
    length : int
        Taps ``L`` (each exponential is cut off after ``L`` taps, exactly).
    centre : int
        The tap at the origin, ``0 <= centre < length``.
    adjoint : bool, optional
        The correlation (``H^T``) instead of the convolution.
    """
    lib = _load()
    count, rates, weights = _terms(rates, weights, length, centre)
    if source.ndim != 2 or out.shape != source.shape:
        raise ValueError(f"source and out must be 2D planes of one shape, got {source.shape} and {out.shape}")
    status = lib.lensrl_exp_blur(int(bool(adjoint)), _pointer(source), _pitch(source), _pointer(out), _pitch(out),
                                 source.shape[0], source.shape[1], count, rates.ctypes.data, weights.ctypes.data,
                                 int(length), int(centre))
    if status != 0:
        raise ValueError(f"native exponential blur refused its arguments: {_ERRORS.get(status, status)}")


def exp_step(estimate, data, rates, weights, length, centre, *, rows=None, region, support, previous=None, alpha=0.0,
             inverse_variance=None, inverse_norm=None, factor=None, gradient=None, eps=1e-12, sums_change=False,
             sums=None):
    """One fused Richardson-Lucy iteration over ``rows`` of a 1D problem with the exponential-sum blur.

    Row block by row block (8 rows): the Biggs-Andrews extrapolation (with ``previous``), ``b = H x``, the ratio
    ``data / max(b, eps)`` on the data region, ``H^T(ratio)`` and the update ``x <- max(x H^T(ratio) / H^T 1 *
    factor, 0)`` with the sums of :func:`box_step`'s :data:`UPDATE` (and the chi-square in ``sums[4]``).

    Parameters
    ----------
    estimate : (M, N) float32 ndarray
        The estimate, updated in place.
    data : (M, N) float32 ndarray
        The observed rows on the same grid.
    rates, weights, length, centre
        The blur, as in :func:`exp_blur`.
    rows : (int, int), optional
        Rows ``[start, stop)`` (default all).
    region : (int, int, int, int)
        Data region ``(row0, row1, col0, col1)``.
    support : (int, int)
        Columns ``[col0, col1)`` outside which the estimate is 0 (and stays so).
    previous : (M, N) float32 ndarray, optional
        The previous estimate, for the extrapolation by ``alpha`` (replaced by the estimate before it moves).
    alpha : float
        Extrapolation factor.
    inverse_variance, factor, gradient : (M, N) float32 ndarray, optional
        As in :func:`box_step` (the pitch of ``data``).
    inverse_norm : (M, N) or (N,) float32 ndarray, optional
        ``1 / H^T 1``.
    eps : float
        Floor of the blurred estimate in the ratio.
    sums_change : bool
        Accumulate the relative-change sums over the region.
    sums : (5,) float64 ndarray, optional
        Accumulator (a new one is made if omitted).

    Returns
    -------
    (5,) float64 ndarray
        ``sums``.
    """
    lib = _load()
    count, rates, weights = _terms(rates, weights, length, centre)
    m, n = estimate.shape
    for name, plane in (("data", data), ("previous", previous), ("inverse_variance", inverse_variance),
                        ("factor", factor), ("gradient", gradient)):
        if plane is not None and plane.shape != (m, n):
            raise ValueError(f"{name} has shape {plane.shape}, the estimate {estimate.shape}")
    if previous is not None and _pitch(previous) != _pitch(estimate):
        raise ValueError("previous must have the estimate's row pitch")
    pitches = {_pitch(a) for a in (data, inverse_variance, factor, gradient) if a is not None}
    if len(pitches) != 1:
        raise ValueError("data, inverse_variance, factor and gradient must share one row pitch")
    planes, region, sums = _plane_arguments(estimate, rows, region, sums, data, inverse_variance, inverse_norm,
                                            factor, gradient)
    support = np.asarray(support, dtype=np.int32)
    if region.shape != (4,) or support.shape != (2,):
        raise ValueError("region must be 4 integers and support 2")
    status = lib.lensrl_exp_step(
        _pointer(estimate), _pitch(estimate), _pointer(previous), float(alpha), *planes, count, rates.ctypes.data,
        weights.ctypes.data, int(length), int(centre), region.ctypes.data, support.ctypes.data, float(eps),
        int(bool(sums_change)), sums.ctypes.data)
    if status != 0:
        raise ValueError(f"native exponential step refused its arguments: {_ERRORS.get(status, status)}")
    return sums
