"""CCD sensor model: photons to 12-bit DN with shot noise, dark current, read noise, PRNU, full well, gain and bias.

Per pixel (theory reference 3.9 item 6)::

    e  = Poisson(QE * photons * (1 + PRNU)) + Poisson(D * T) + N(0, sigma_r^2)
       (the two Poisson terms drawn as one, Poisson(QE * photons * (1 + PRNU) + D * T): the same distribution)
    e  = min(e, full_well)
    DN = clip(round(e / G + bias), 0, 2**bits - 1)

PRNU is a fixed pattern: a property of the sensor, drawn from its own seed (``SensorParams.prnu_seed``)
so that every capture with the same sensor sees the same pattern, whatever the capture's ``rng``.
The closed-form mean and variance of a flat field (:func:`flat_field_dn_mean`,
:func:`flat_field_dn_variance`) are what the noise tests check the simulation against.
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass

import numpy as np

from lensmotion import native_sensor
from lensmotion.threads import cpu_count, run_blocks

__all__ = [
    "SensorParams",
    "prnu_pattern",
    "electrons_to_dn",
    "expose",
    "noise_engine",
    "flat_field_dn_mean",
    "flat_field_dn_variance",
]

#: Rows processed per block, so full-sensor frames need only a few block-sized float64 temporaries.
_BLOCK_ROWS = 512


@dataclass(frozen=True)
class SensorParams:
    """CCD parameters (defaults: theory reference 3.9 item 6, KAI-16000-like; engineering estimates).

    Parameters
    ----------
    gain_e_per_dn : float
        Conversion gain G, electrons per DN (default 7.3).
    bias_dn : float
        Offset added before quantisation, DN (default 100).
    read_noise_e : float
        Read noise sigma_r, electrons rms (default 15).
    prnu_sigma : float
        Photo-response non-uniformity, relative standard deviation of the fixed gain pattern (default 0.01).
    dark_current_e_per_s : float
        Dark current D, electrons per second per pixel (default 100).
    quantum_efficiency : float
        QE, electrons per photon, in (0, 1] (default 0.45).
    full_well_e : float
        Full-well capacity, electrons; charge above it is clipped (default 30000).
    bits : int
        ADC resolution (default 12: DN in 0..4095).
    prnu_seed : int
        Seed of the fixed PRNU pattern (default 0): one sensor, one pattern.
    """

    gain_e_per_dn: float = 7.3
    bias_dn: float = 100.0
    read_noise_e: float = 15.0
    prnu_sigma: float = 0.01
    dark_current_e_per_s: float = 100.0
    quantum_efficiency: float = 0.45
    full_well_e: float = 30000.0
    bits: int = 12
    prnu_seed: int = 0

    def __post_init__(self):
        for name in ("gain_e_per_dn", "bias_dn", "read_noise_e", "prnu_sigma", "dark_current_e_per_s",
                     "quantum_efficiency", "full_well_e"):
            value = getattr(self, name)
            if not isinstance(value, (int, float, np.integer, np.floating)) or not math.isfinite(value):
                raise ValueError(f"SensorParams.{name} must be a finite number, got {value!r}")
        if self.gain_e_per_dn <= 0:
            raise ValueError(f"SensorParams.gain_e_per_dn must be positive, got {self.gain_e_per_dn}")
        if not 0 < self.quantum_efficiency <= 1:
            raise ValueError(f"SensorParams.quantum_efficiency must lie in (0, 1], got {self.quantum_efficiency}")
        for name in ("read_noise_e", "prnu_sigma", "dark_current_e_per_s", "bias_dn"):
            if getattr(self, name) < 0:
                raise ValueError(f"SensorParams.{name} must not be negative, got {getattr(self, name)}")
        if self.full_well_e <= 0:
            raise ValueError(f"SensorParams.full_well_e must be positive, got {self.full_well_e}")
        if not (isinstance(self.bits, (int, np.integer)) and 1 <= self.bits <= 16):
            raise ValueError(f"SensorParams.bits must be an integer in 1..16, got {self.bits!r}")

    @property
    def max_dn(self):
        """Largest DN the ADC outputs, ``2**bits - 1``."""
        return (1 << int(self.bits)) - 1

    def to_dict(self):
        """Plain-dict form for JSON metadata."""
        return {key: (value.item() if isinstance(value, np.generic) else value) for key, value in asdict(self).items()}


def prnu_pattern(shape, params=None):
    """The sensor's fixed photo-response pattern ``1 + PRNU``, float32, drawn from ``params.prnu_seed``.

    One sensor has one pattern: the last one drawn is kept (read-only) and returned again for the same shape,
    seed and sigma, so a series of captures draws it once (0.18 s at full size).

    Parameters
    ----------
    shape : tuple of int
        (rows, cols) of the frame. The pattern of a smaller frame is the top-left corner of a larger one
        only when the widths agree (it is drawn row by row).
    params : SensorParams, optional
        Sensor parameters (default ``SensorParams()``).

    Returns
    -------
    ndarray, shape ``shape``, float32
        Relative gain of each pixel, mean 1, standard deviation ``prnu_sigma``, never negative.
    """
    params = params or SensorParams()
    return _prnu_pattern(tuple(int(n) for n in shape), int(params.prnu_seed), float(params.prnu_sigma))


@functools.lru_cache(maxsize=1)
def _prnu_pattern(shape, seed, sigma):
    generator = np.random.default_rng(seed)
    pattern = generator.standard_normal(shape, dtype=np.float32)
    pattern *= np.float32(sigma)
    pattern += np.float32(1.0)
    np.maximum(pattern, 0, out=pattern)
    pattern.flags.writeable = False
    return pattern


def electrons_to_dn(electrons, params=None, *, xp=np):
    """Clip charge at full well, convert with the gain, add the bias and quantise to ``bits`` (uint16).

    Parameters
    ----------
    electrons : ndarray
        Collected charge per pixel (electrons, may be negative through read noise).
    params : SensorParams, optional
    xp : module, optional
        Array module of ``electrons`` (numpy, or cupy for a frame on a GPU).

    Returns
    -------
    ndarray of uint16, same shape (of ``xp``)
    """
    params = params or SensorParams()
    electrons = xp.minimum(xp.asarray(electrons, dtype=np.float64), params.full_well_e)
    dn = xp.rint(electrons / params.gain_e_per_dn + params.bias_dn)
    return xp.clip(dn, 0, params.max_dn).astype(np.uint16)


def noise_engine():
    """Which code draws the temporal noise of :func:`expose`: ``'native'`` (the C kernel of
    :mod:`lensmotion.native_sensor`) or ``'numpy'`` (the fallback when that library is missing).

    The two draw different random streams, so the same seed gives different (equally distributed) frames.
    """
    return "native" if native_sensor.available() else "numpy"


def expose(photons, exposure_s, params=None, *, rng=None, prnu=None, workers=None, photons_per_unit=1.0):
    """Turn the mean photon count per pixel of one exposure into a noisy DN frame.

    Parameters
    ----------
    photons : ndarray, shape (rows, cols)
        Mean number of photons reaching each pixel during the exposure (>= 0), in units of ``photons_per_unit``.
    exposure_s : float
        Exposure time T (s), for the dark current.
    params : SensorParams, optional
        Sensor parameters (default ``SensorParams()``).
    rng : int or numpy.random.Generator, optional
        Source of the temporal noise (shot, dark and read noise).
    prnu : ndarray, shape (rows, cols), optional
        Fixed pattern ``1 + PRNU`` (default :func:`prnu_pattern` of the sensor).
    workers : int, optional
        Threads drawing the noise (default all cores). Each block of 512 rows has its own child generator
        spawned from ``rng``, so the frame depends on ``rng`` and the shape only, not on ``workers``.
    photons_per_unit : float, optional
        Photons per unit of ``photons`` (default 1): an irradiance image and its photon scale can be passed
        without forming the scaled copy.

    Returns
    -------
    ndarray of uint16, shape (rows, cols)
        The digitised frame (DN).

    Notes
    -----
    With the native kernel (:func:`noise_engine` ``'native'``) each block draws exact Poisson shot noise and
    ziggurat read noise in C from a xoshiro256** generator seeded by four words of the block's child generator;
    the charge is computed in double precision from the float32 or float64 input. Without it numpy draws them
    (``Generator.poisson`` and ``Generator.normal``). Both follow the model of this module; their random streams
    differ.
    """
    params = params or SensorParams()
    photons = np.asarray(photons)
    if photons.ndim != 2 or photons.size == 0:
        raise ValueError(f"photons must be a non-empty 2D array, got shape {photons.shape}")
    if photons.dtype.kind not in "biuf":
        raise ValueError(f"photons must be a real number array, got dtype {photons.dtype}")
    if not (isinstance(exposure_s, (int, float, np.integer, np.floating)) and math.isfinite(exposure_s)
            and exposure_s > 0):
        raise ValueError(f"exposure_s must be positive, got {exposure_s!r}")
    if not (isinstance(photons_per_unit, (int, float, np.integer, np.floating)) and math.isfinite(photons_per_unit)
            and photons_per_unit > 0):
        raise ValueError(f"photons_per_unit must be a positive number, got {photons_per_unit!r}")
    if prnu is None:
        prnu = prnu_pattern(photons.shape, params)
    elif np.shape(prnu) != photons.shape:
        raise ValueError(f"prnu has shape {np.shape(prnu)}, the frame {photons.shape}")
    prnu = np.asarray(prnu)
    if prnu.dtype.kind not in "biuf":
        raise ValueError(f"prnu must be a real number array, got dtype {prnu.dtype}")
    generator = np.random.default_rng(rng)
    dark_e = params.dark_current_e_per_s * exposure_s
    out = np.empty(photons.shape, dtype=np.uint16)
    starts = range(0, photons.shape[0], _BLOCK_ROWS)
    children = generator.spawn(len(starts))
    native = native_sensor.available()

    def native_block(index):
        rows = slice(starts[index], starts[index] + _BLOCK_ROWS)
        seed = children[index].bit_generator.random_raw(4)
        native_sensor.expose_rows(native_sensor.as_plane(photons[rows]), native_sensor.as_plane(prnu[rows]), out[rows],
                                  params, seed, photons_scale=photons_per_unit, dark_e=dark_e)

    def numpy_block(index):
        rows = slice(starts[index], starts[index] + _BLOCK_ROWS)
        local = children[index]
        signal_e = photons[rows].astype(np.float64)
        if photons_per_unit != 1:
            signal_e *= photons_per_unit
        signal_e *= params.quantum_efficiency
        signal_e *= prnu[rows]
        if np.any(signal_e < 0) or not np.all(np.isfinite(signal_e)):
            raise ValueError("photons must be finite and non-negative")
        # Shot noise of the signal and of the dark current in one draw: a sum of independent Poisson variables is
        # Poisson with the summed mean (one draw a pixel instead of two: the dark current's was half the time).
        if dark_e > 0:
            signal_e += dark_e
        electrons = local.poisson(signal_e).astype(np.float64)
        if params.read_noise_e > 0:
            electrons += local.normal(0.0, params.read_noise_e, size=electrons.shape)
        out[rows] = electrons_to_dn(electrons, params)

    run_blocks(native_block if native else numpy_block, len(starts), cpu_count() if workers is None else int(workers))
    return out


def flat_field_dn_mean(mean_signal_e, exposure_s, params=None):
    """Expected DN of a flat field without clipping: ``mu/G + bias + D T / G``.

    Parameters
    ----------
    mean_signal_e : float
        Mean photo-electrons per pixel, ``QE * photons`` (mu).
    exposure_s : float
        Exposure time (s).
    params : SensorParams, optional
    """
    params = params or SensorParams()
    return (mean_signal_e + params.dark_current_e_per_s * exposure_s) / params.gain_e_per_dn + params.bias_dn


def flat_field_dn_variance(mean_signal_e, exposure_s, params=None, *, include_quantisation=True):
    """Expected spatial DN variance of a flat field without clipping (theory reference 3.11 item 9).

    ``(mu + D T + sigma_r^2) / G^2 + (PRNU mu / G)^2``, plus the ``1/12 DN^2`` of uniform rounding
    when ``include_quantisation`` (valid when the noise spans several DN, as it does with the defaults).

    Parameters
    ----------
    mean_signal_e : float
        Mean photo-electrons per pixel (mu).
    exposure_s : float
        Exposure time (s).
    params : SensorParams, optional
    include_quantisation : bool, optional
        Add the 1/12 DN^2 quantisation variance (default True).
    """
    params = params or SensorParams()
    gain = params.gain_e_per_dn
    variance = (mean_signal_e + params.dark_current_e_per_s * exposure_s + params.read_noise_e**2) / gain**2
    variance += (params.prnu_sigma * mean_signal_e / gain) ** 2
    return variance + (1.0 / 12.0 if include_quantisation else 0.0)
