"""ctypes binding of native/src/lenssensor.c: the CCD model's exact Poisson shot noise, read noise and digitisation.

The kernel is compiled into the lens model's library ``lenssim``, found through ``$LENSMOTION_SIM_LIB`` (a path),
else the copy installed in the package. Where it is missing (or predates the kernel), :func:`available` is False and
:func:`lensmotion.sensor.expose` draws the noise with numpy; ``LENSMOTION_REQUIRE_NATIVE=1`` turns the absence into
an error. The calls release the GIL (ctypes does), so threads over blocks of rows run in parallel.
"""

from __future__ import annotations

import ctypes

import numpy as np

from lensmotion import native_library

__all__ = ["ABI_VERSION", "MAX_MEAN_E", "NativeSensorUnavailableError", "as_plane", "available", "load_error",
           "expose_rows", "poisson", "standard_normal"]

#: The ABI this binding speaks (``LENSSENSOR_ABI_VERSION`` in native/include/lenssensor.h).
ABI_VERSION = 1
#: Largest mean charge (electrons) the native Poisson sampler takes (``LENSSENSOR_MAX_MEAN_E``).
MAX_MEAN_E = 1.0e15
_TYPES = {np.dtype(np.float32): 0, np.dtype(np.float64): 1}
_ERRORS = {
    -1: "the native sensor kernel refused its arguments",
    -2: "photons must be finite and non-negative (and the PRNU pattern too)",
    -3: f"a pixel's mean charge exceeds {MAX_MEAN_E:g} e-, more than any sensor holds",
}


class NativeSensorUnavailableError(RuntimeError):
    """The native sensor kernel is missing, does not load, or has another ABI version."""


def _bind(lib):
    p, i32, i64, f64 = ctypes.c_void_p, ctypes.c_int32, ctypes.c_int64, ctypes.c_double
    lib.lenssensor_expose_rows.restype = i32
    lib.lenssensor_expose_rows.argtypes = [p, i32, i64, p, i32, i64, p, i64, i64, i64, f64, f64, f64, f64, f64, f64,
                                           f64, i32, p]
    lib.lenssensor_poisson.restype = i32
    lib.lenssensor_poisson.argtypes = [p, i64, p, p]
    lib.lenssensor_standard_normal.restype = i32
    lib.lenssensor_standard_normal.argtypes = [i64, p, p]


_LIBRARY = native_library.LazyLibrary("lenssim", "LENSMOTION_SIM_LIB", "native sensor kernel (library lenssim)",
                                      NativeSensorUnavailableError, {"lenssensor_abi_version": ABI_VERSION}, _bind)
_load = _LIBRARY.get


def available():
    """Whether the native sensor kernel loads (raises instead when ``LENSMOTION_REQUIRE_NATIVE=1``)."""
    return _LIBRARY.available()


def load_error():
    """Why the native sensor kernel cannot be used (a message), or None when it can."""
    return _LIBRARY.load_error()


def _seed_words(seed):
    words = np.ascontiguousarray(seed, dtype=np.uint64)
    if words.shape != (4,):
        raise ValueError(f"the native sensor kernel's seed must be 4 uint64 words, got shape {words.shape}")
    return words


def as_plane(array):
    """``array`` as the kernel reads a plane, copied only where it is not one already.

    Parameters
    ----------
    array : (M, N) ndarray
        Real values.

    Returns
    -------
    (M, N) ndarray
        ``array`` itself when it is float32 or float64 with rows of unit column stride and a non-negative row
        stride of whole elements; else a contiguous copy (float64 for other dtypes).
    """
    if array.dtype not in _TYPES:
        return np.ascontiguousarray(array, dtype=np.float64)
    if native_library.row_layout_problem(array) is not None:
        return np.ascontiguousarray(array)
    return array


def _plane(array, name):
    """Pointer, type code and row pitch (elements) of a 2D float32/float64 plane with unit column stride."""
    if array.ndim != 2:
        raise ValueError(f"{name} must be a 2D array, got shape {array.shape}")
    if array.dtype not in _TYPES:
        raise ValueError(f"{name} must be float32 or float64, got {array.dtype}")
    problem = native_library.row_layout_problem(array)
    if problem is not None:
        raise ValueError(f"{name} {problem}")
    return array.ctypes.data, _TYPES[array.dtype], native_library.row_pitch(array)


def _check(status):
    if status != 0:
        raise ValueError(_ERRORS.get(status, f"the native sensor kernel failed (status {status})"))


def expose_rows(photons, prnu, out, params, seed, *, photons_scale=1.0, dark_e=0.0):
    """Noise and digitise one block of rows in C: ``out = DN(Poisson(photons * scale * QE * prnu + dark) + read)``.

    Parameters
    ----------
    photons : ndarray, shape (rows, cols), float32 or float64
        Mean photons per pixel over the exposure (photons, after ``photons_scale``); rows must be contiguous.
    prnu : ndarray, shape (rows, cols), float32 or float64, or None
        The sensor's relative gain ``1 + PRNU`` (None: 1 everywhere).
    out : ndarray, shape (rows, cols), uint16
        Where the DN go (written in place; rows contiguous).
    params : SensorParams
        QE, read noise (e- rms), full well (e-), gain (e-/DN), bias (DN) and ``max_dn``.
    seed : array_like of 4 uint64
        Seed words of the block's xoshiro256** generator (e.g. ``child.bit_generator.random_raw(4)``).
    photons_scale : float, optional
        Factor applied to ``photons`` first (default 1), e.g. photons per unit irradiance.
    dark_e : float, optional
        Mean dark charge per pixel over the exposure (e-, default 0).

    Raises
    ------
    ValueError
        If the planes' shapes, dtypes or layouts do not fit, or a mean charge is negative, non-finite or too large.
    """
    photons = np.asarray(photons)
    photons_address, photons_type, photons_pitch = _plane(photons, "photons")
    if prnu is None:
        prnu_address, prnu_type, prnu_pitch = None, 0, 0
    else:
        prnu = np.asarray(prnu)
        if prnu.shape != photons.shape:
            raise ValueError(f"prnu has shape {prnu.shape}, photons {photons.shape}")
        prnu_address, prnu_type, prnu_pitch = _plane(prnu, "prnu")
    if not isinstance(out, np.ndarray) or out.dtype != np.uint16 or out.shape != photons.shape:
        raise ValueError(f"out must be a uint16 array of shape {photons.shape}")
    if out.shape[1] > 1 and out.strides[1] != out.itemsize or out.shape[0] > 1 and out.strides[0] % out.itemsize:
        raise ValueError("out must have contiguous rows")
    if not out.flags.writeable:
        raise ValueError("out must be writeable")
    out_pitch = native_library.row_pitch(out)
    words = _seed_words(seed)
    _check(_load().lenssensor_expose_rows(
        photons_address, photons_type, photons_pitch, prnu_address, prnu_type, prnu_pitch, out.ctypes.data, out_pitch,
        photons.shape[0], photons.shape[1], float(photons_scale), float(params.quantum_efficiency), float(dark_e),
        float(params.read_noise_e), float(params.full_well_e), float(params.gain_e_per_dn), float(params.bias_dn),
        int(params.max_dn), words.ctypes.data))


def poisson(means, seed):
    """Poisson counts from the native sampler (exact: PTRS for means >= 10, inversion below).

    Parameters
    ----------
    means : array_like of float
        Mean of each draw (>= 0, at most :data:`MAX_MEAN_E`).
    seed : array_like of 4 uint64
        Seed words of the xoshiro256** generator.

    Returns
    -------
    ndarray of int64, shape of ``means``
    """
    means = np.ascontiguousarray(means, dtype=np.float64)
    counts = np.empty(means.shape, dtype=np.int64)
    words = _seed_words(seed)
    _check(_load().lenssensor_poisson(means.ctypes.data, means.size, counts.ctypes.data, words.ctypes.data))
    return counts


def standard_normal(size, seed):
    """Standard normal draws from the native ziggurat (the read-noise sampler).

    Parameters
    ----------
    size : int
        Number of draws (>= 0).
    seed : array_like of 4 uint64
        Seed words of the xoshiro256** generator.

    Returns
    -------
    ndarray of float64, shape (size,)
    """
    size = int(size)
    if size < 0:
        raise ValueError(f"size must be >= 0, got {size}")
    out = np.empty(size, dtype=np.float64)
    words = _seed_words(seed)
    _check(_load().lenssensor_standard_normal(size, out.ctypes.data, words.ctypes.data))
    return out
