"""ctypes binding of native/src/lenssim.c: the lens model's tick in C and the firmware-in-the-loop tick loop."""

from __future__ import annotations

import ctypes

import numpy as np

from lensmotion import native_library

__all__ = ["ABI_VERSION", "PARAMETERS", "STATE_SIZE", "NativeLensUnavailableError", "Records", "available",
           "hil_ticks", "lens_ticks", "load_error"]

#: The ABI version of lenssim this binding speaks (``LENSSIM_ABI_VERSION``).
ABI_VERSION = 1
#: Names of the constants array, in the order of ``enum lenssim_param`` (native/include/lenssim.h).
PARAMETERS = ("substeps", "latency_substeps", "substep_s", "coil_decay", "step_per_mass", "stiffness_n_per_m",
              "damping_n_s_per_m", "force_constant_n_per_a", "resistance_ohm", "bell_fraction",
              "stiction_velocity_m_per_s", "stop_m", "m_per_position", "centre_position", "lowpass_gain",
              "distortion_fraction", "distortion_reference_positions", "crosstalk_fraction", "noise_sigma_lsb",
              "timing_jitter_sigma_s", "tick_s", "supply_v", "full_scale_duty", "pwm_steps", "max_count",
              "gravity_x_n", "gravity_y_n")
#: Length of the state array (``enum lenssim_state``): x, v, i, filtered PSD, last voltage, friction, break-away,
#: two values (X, Y) each.
STATE_SIZE = 14


class NativeLensUnavailableError(RuntimeError):
    """The native lens library is missing, does not load, or was built for another ABI."""


class Records(ctypes.Structure):
    """``struct lenssim_records``: where the native code writes its per-tick records (NULL: not written)."""

    _fields_ = [("trajectory", ctypes.c_void_p), ("applied_duty", ctypes.c_void_p), ("saturated", ctypes.c_void_p),
                ("jitter_s", ctypes.c_void_p), ("sensor", ctypes.c_void_p), ("drive", ctypes.c_void_p),
                ("trigger", ctypes.c_void_p), ("tx_end", ctypes.c_void_p)]


def _bind(lib):
    p, i32 = ctypes.c_void_p, ctypes.c_int32
    lib.lenssim_lens_ticks.restype = i32
    lib.lenssim_lens_ticks.argtypes = [p, p, p, i32, p, p, ctypes.POINTER(Records)]
    lib.lenssim_hil_ticks.restype = i32
    lib.lenssim_hil_ticks.argtypes = [p, p, p, p, p, p, i32, p, p, p, ctypes.c_int64, i32, ctypes.POINTER(Records)]


_LIBRARY = native_library.LazyLibrary(
    "lenssim", "LENSMOTION_SIM_LIB", "native lens model library", NativeLensUnavailableError,
    {"lenssim_abi_version": ABI_VERSION, "lenssim_param_count": len(PARAMETERS), "lenssim_state_count": STATE_SIZE},
    _bind)
_load = _LIBRARY.get


def available():
    """Whether the native lens library loads (with this package's ABI)."""
    return _LIBRARY.load_error() is None


def load_error():
    """Why the native lens library cannot be used (a message), or None when it can."""
    return _LIBRARY.load_error()


def _address(array, dtype):
    if array.dtype != dtype or not array.flags.c_contiguous:
        raise ValueError(f"native lens buffers must be C-contiguous {np.dtype(dtype)}, got {array.dtype}")
    return array.ctypes.data


def lens_ticks(params, state, hits, duty, normals, records):
    """Advance the lens model ``len(duty)`` ticks in C.

    Parameters
    ----------
    params : ndarray of float64, shape (len(PARAMETERS),)
        The model's constants (:meth:`lensmotion.lens_model.LensModel` builds them).
    state : ndarray of float64, shape (STATE_SIZE,)
        The model's state, updated in place.
    hits : ndarray of int64, shape (2,)
        End-stop sub-step counts, incremented in place.
    duty : ndarray of int32, shape (n, 2)
        Firmware duty of each tick (duty counts).
    normals : ndarray of float64, shape (n * draws_per_tick,)
        Standard normal draws: per tick the jitter's (when the jitter's sigma is > 0), then X's and Y's noise.
    records : Records
        Where to write the per-tick records.

    Raises
    ------
    ValueError
        If the native code refuses the arguments.
    """
    status = _load().lenssim_lens_ticks(_address(params, np.float64), _address(state, np.float64),
                                         _address(hits, np.int64), len(duty), _address(duty, np.int32),
                                         _address(normals, np.float64), ctypes.byref(records))
    if status != 0:
        raise ValueError("lenssim_lens_ticks refused its arguments")


def hil_ticks(params, state, hits, firmware_entry, n_ticks, sensor, normals, tx, stop_id, records):
    """Run up to ``n_ticks`` ticks of firmware and lens in C; stop early after a tick that sent a reply.

    Parameters
    ----------
    params, state, hits
        As for :func:`lens_ticks`.
    firmware_entry : tuple of int
        ``(handle, tick function address, tx function address)`` of a loaded firmware host library
        (:meth:`lensmotion.firmware.Firmware.native_entry_points`).
    n_ticks : int
        Most ticks to run.
    sensor : ndarray of int32, shape (2,)
        The readings the first firmware tick gets; on return those the next tick gets.
    normals : ndarray of float64, shape (n_ticks * draws_per_tick,)
        As for :func:`lens_ticks`.
    tx : ndarray of uint8
        Buffer for the bytes the firmware transmits; a tick that fills it ends the run (the rest stays in the
        firmware's buffer).
    stop_id : int
        Stop after a tick that transmitted anything but whole frames of this message id (-1: never stop early).
    records : Records
        Where to write the per-tick records (``drive``, ``trigger`` and ``tx_end`` included).

    Returns
    -------
    int
        Ticks run.

    Raises
    ------
    ValueError
        If the native code refuses the arguments.
    """
    handle, tick_function, tx_function = firmware_entry
    ticks = _load().lenssim_hil_ticks(_address(params, np.float64), _address(state, np.float64),
                                      _address(hits, np.int64), handle, tick_function, tx_function, int(n_ticks),
                                      _address(sensor, np.int32), _address(normals, np.float64),
                                      _address(tx, np.uint8), tx.size, int(stop_id), ctypes.byref(records))
    if ticks < 0:
        raise ValueError("lenssim_hil_ticks refused its arguments")
    return ticks
