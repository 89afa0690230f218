"""ctypes binding of native/src/lensfilter.c: symmetric FIR filters of float32 planes along rows and columns.

The kernels are compiled into the deblurring library ``lensrl``, found through ``$LENSMOTION_RL_LIB`` (a path), else
the copy installed in the package. Where it is missing (or predates the filters), :func:`available` is False and
:mod:`lensmotion.filters` uses numpy, which gives the same bits (the C code keeps numpy's operation order and fuses
no multiply-adds); ``LENSMOTION_REQUIRE_NATIVE=1`` turns the absence into an error. The calls release the GIL
(ctypes does), so threads over blocks of rows run in parallel.
"""

from __future__ import annotations

import ctypes

import numpy as np

from lensmotion import native_library

__all__ = ["ABI_VERSION", "NativeFilterUnavailableError", "available", "filter_columns", "filter_rows", "load_error",
           "plane_problem"]

#: The ABI this binding speaks (``LENSFILTER_ABI_VERSION`` in native/include/lensfilter.h).
ABI_VERSION = 1
_ERRORS = {-1: "the native filter refused its arguments", -2: "the native filter ran out of memory"}


class NativeFilterUnavailableError(RuntimeError):
    """The native filters are missing, do not load, or have another ABI version."""


def _bind(lib):
    p, i32, i64 = ctypes.c_void_p, ctypes.c_int32, ctypes.c_int64
    lib.lensfilter_rows.restype = i32
    lib.lensfilter_rows.argtypes = [p, i64, p, i64, i32, i32, i32, p]
    lib.lensfilter_columns.restype = i32
    lib.lensfilter_columns.argtypes = [p, i64, i32, p, p, i64, i32, i32, i32, p]


_LIBRARY = native_library.LazyLibrary("lensrl", "LENSMOTION_RL_LIB", "native filters (library lensrl)",
                                      NativeFilterUnavailableError, {"lensfilter_abi_version": ABI_VERSION}, _bind)


def available():
    """Whether the native filters load (raises instead when ``LENSMOTION_REQUIRE_NATIVE=1``)."""
    return _LIBRARY.available()


def load_error():
    """Why the native filters cannot be used (a message), or None when they can."""
    return _LIBRARY.load_error()


def plane_problem(array):
    """Why ``array`` is not a plane the kernels read (a message), or None when it is one.

    Parameters
    ----------
    array : ndarray
        Candidate plane.

    Returns
    -------
    str or None
        None for a 2D float32 array with rows of unit column stride and a non-negative row stride of whole elements.
    """
    if not isinstance(array, np.ndarray) or array.ndim != 2:
        return "must be a 2D array"
    if array.dtype != np.float32:
        return f"must be float32, got {array.dtype}"
    return native_library.row_layout_problem(array)


def _plane(array, name, writeable=False):
    problem = plane_problem(array)
    if problem is not None:
        raise ValueError(f"{name} {problem}")
    if writeable and not array.flags.writeable:
        raise ValueError(f"{name} must be writeable")
    return array.ctypes.data, native_library.row_pitch(array)


def _half_taps(taps):
    """The centre tap and one side of an odd, symmetric set of taps, as float32 (the kernels' ``taps``)."""
    taps = np.asarray(taps, dtype=np.float64)
    if taps.ndim != 1 or taps.size % 2 != 1:
        raise ValueError(f"the native filter needs an odd number of taps in one dimension, got shape {taps.shape}")
    half = taps.size // 2
    return half, np.ascontiguousarray(taps[half:], dtype=np.float32)


def _check(status):
    if status != 0:
        raise ValueError(_ERRORS.get(status, f"the native filter failed (status {status})"))


def filter_rows(source, taps, out):
    """``out = source`` filtered along axis 1 with symmetric ``taps``, mirrored edges (scipy.ndimage's 'reflect').

    Parameters
    ----------
    source : ndarray, shape (rows, cols), float32
        Input plane; ``cols`` must exceed ``taps.size // 2``.
    taps : ndarray, shape (2 r + 1,)
        Symmetric taps (only the centre and the right half are read), applied in float32.
    out : ndarray, shape (rows, cols), float32
        Result, written in place; may be ``source`` itself.

    Raises
    ------
    ValueError
        If a plane's shape, dtype or layout does not fit, or the rows are not longer than the taps' half width.
    """
    half, kernel = _half_taps(taps)
    if out.shape != source.shape:
        raise ValueError(f"out has shape {out.shape}, source {source.shape}")
    if source.shape[1] <= half:
        raise ValueError(f"rows of {source.shape[1]} columns are not longer than the taps' half width {half}")
    source_address, source_pitch = _plane(source, "source")
    out_address, out_pitch = _plane(out, "out", writeable=True)
    _check(_LIBRARY.get().lensfilter_rows(source_address, source_pitch, out_address, out_pitch, source.shape[0],
                                          source.shape[1], half, kernel.ctypes.data))


def filter_columns(source, row_index, taps, out):
    """``out[i] = sum_j taps[j] source[row_index[i + j]]``: a filter along axis 0 over rows the caller picked.

    Parameters
    ----------
    source : ndarray, shape (rows, cols), float32
        Input plane (not modified; must not overlap ``out``).
    row_index : array_like of int, shape (out_rows + 2 r,)
        The input row of every tap position, each in ``0..rows - 1`` (the caller's mirroring at the edges).
    taps : ndarray, shape (2 r + 1,)
        Symmetric taps, applied in float32.
    out : ndarray, shape (out_rows, cols), float32
        Result, written in place.

    Raises
    ------
    ValueError
        If a plane's shape, dtype or layout does not fit, or ``row_index`` has the wrong length or a row outside
        ``source``.
    """
    half, kernel = _half_taps(taps)
    index = np.ascontiguousarray(row_index, dtype=np.int64)
    if index.shape != (out.shape[0] + 2 * half,):
        raise ValueError(f"row_index needs {out.shape[0] + 2 * half} entries, got shape {index.shape}")
    if out.shape[1] != source.shape[1]:
        raise ValueError(f"out has {out.shape[1]} columns, source {source.shape[1]}")
    if index.size and (index.min() < 0 or index.max() >= source.shape[0]):
        raise ValueError(f"row_index must lie in 0..{source.shape[0] - 1}")
    source_address, source_pitch = _plane(source, "source")
    out_address, out_pitch = _plane(out, "out", writeable=True)
    _check(_LIBRARY.get().lensfilter_columns(source_address, source_pitch, source.shape[0], index.ctypes.data,
                                             out_address, out_pitch, out.shape[0], out.shape[1], half,
                                             kernel.ctypes.data))
