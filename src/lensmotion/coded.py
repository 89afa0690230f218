"""Coded (fluttered-shutter) exposure as a comparator: the code, its spectrum, its PSF, its simulated capture, deblurring.

What is built here, stated plainly:

- **The analysis**: a :class:`CodedExposure` (a binary open/closed code over equal chops of one exposure; Raskar,
  Agrawal and Tumblin's 52-chop code is :data:`RASKAR_CODE`, theory reference 1.5), the code's spectrum
  (:func:`code_dft_magnitude`, test T7), the PSF of an object moving at a known image velocity
  (:func:`coded_psf`), and the per-exposure figures a comparison of exposures needs, for any 1D kernel:
  :func:`mtf_minimum` and :func:`deconvolution_noise_gain`, with :func:`deblur_coded`, the regularised least-squares
  deconvolution with a known kernel.
- **The simulated capture** (:func:`capture_coded`): the lens holds still at the centre and the shutter is open
  only during the code's open chops. It runs :func:`lensmotion.capture.capture` itself (same compositing, optics,
  pixel aperture and CCD model), with each layer's kernel made from its motion sampled only during the open chops,
  and with the light the sensor receives reduced to the open time: a 50% code collects half the photons of a box
  exposure of the same length, so the shot noise is that of the smaller signal.
- **Not built: the coded exposure on the rig.** The lensmotion firmware and protocol drive the lens, not the
  camera's shutter; nothing in lensmotion gates an exposure. On the real rig the lens would hold still
  (:func:`lensmotion.designers.hold`) and the camera's exposure would have to be gated by hardware outside
  lensmotion: a fast external shutter in front of the lens switched by a timer started by the exposure trigger
  (Raskar's prototype used a liquid-crystal shutter, theory reference 1.5), or a camera that integrates several
  trigger-width pulses into one frame. The simulation models such an external shutter: the sensor integrates
  (and collects dark current) over the whole exposure, light arrives during the open chops only, the shutter
  switches instantly and is fully transparent when open.

What the code buys, and where it stops: the kernel of an object moving ``c = v * chop_s`` pixels per chop is the
code with every chip stretched to ``c`` px. At ``c = 1`` with chips aligned on the pixels the kernel is the code
itself (MTF minimum 1.324 / 26 = 0.051, no zeros). The sub-pixel phase matters near Nyquist: chips that straddle two
pixels (``c = 1`` at the capture's phase) share each chip half and half between neighbours, a factor ``cos(pi f)``
that vanishes at 0.5 cycles/px. Each chip is itself a box of ``c`` px, with spectral zeros at ``k / c`` cycles/px,
so from ``c`` of about 2 the coded kernel has (near-)zeros in the band like a box. A 52-chop code over T is
therefore broadband for blurs up to about 52 px, ``|v| <= 52 / T`` (173 px/s at 300 ms); a longer code (more,
shorter chops) would be needed beyond.

Conventions are those of :mod:`lensmotion.psf` and :mod:`lensmotion.capture`: image velocities in px/s ``(vx, vy)``,
kernels summing to 1 with the ``origin_rc`` of zero displacement, where zero displacement is the object's position
at the start of the exposure (t = 0), as for a layer of :mod:`lensmotion.scenes`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.fft
import scipy.signal

from lensmotion import units
from lensmotion.capture import DEFAULT_FULL_SCALE_PHOTONS_PER_S, CaptureResult, LensPath, capture
from lensmotion.program import MAX_PROGRAM_DURATION_S
from lensmotion.psf import MAX_KERNEL_BINS, PathPSF

__all__ = [
    "RASKAR_CODE",
    "MIN_CHOP_S",
    "CodedExposure",
    "code_dft_magnitude",
    "coded_psf",
    "capture_coded",
    "mtf_minimum",
    "deconvolution_noise_gain",
    "deblur_coded",
]

#: Raskar, Agrawal and Tumblin's 52-chop code (SIGGRAPH 2006; theory reference 1.5): 26 open chops, no spectral
#: zeros, min |DFT| 1.324 at 4096 points (T7).
RASKAR_CODE = "1010000111000001010000110011110111010111001001100111"
#: Shortest chop accepted (s): an external shutter switches in under about 100 us (theory reference 1.5), so a
#: shorter chop could not be gated.
MIN_CHOP_S = 100e-6
#: Largest time step of the capture's gated path samples, in pixels of object travel: path_psf splats each sample
#: bilinearly, and at this step its kernel is within about 1e-3 (L1) of the exact :func:`coded_psf`.
_CAPTURE_STEP_PX = 1.0 / 16.0
#: Most pieces (pixel crossings) an exact kernel is integrated over; more come only from impossible velocities.
_MAX_PIECES = 1 << 24
#: Frequencies per unit 1/L of spectral detail (L the kernel length) in the band figures' default grid.
_POINTS_PER_LOBE = 64
#: MTF at or below which a frequency counts as a spectral zero: the rounding level of the chirp-z transform.
_SPECTRAL_ZERO = 1e-12
#: Fewest and most frequencies the band figures evaluate by default.
_MIN_FREQUENCIES, _MAX_FREQUENCIES = 4097, 1 << 21


def _as_code(code):
    """A code (string of '0'/'1', sequence of 0/1 or a CodedExposure) as a tuple of ints, validated."""
    if isinstance(code, CodedExposure):
        return code.code
    if isinstance(code, str):
        if not code or set(code) - {"0", "1"}:
            raise ValueError(f"a code string must be a non-empty string of '0' and '1', got {code!r}")
        chips = tuple(int(c) for c in code)
    else:
        try:
            items = list(code)
        except TypeError:
            raise ValueError(f"code must be a string of '0'/'1' or a sequence of 0/1, got {code!r}") from None
        if not items:
            raise ValueError("code must not be empty")
        chips = []
        for item in items:
            if isinstance(item, (bool, np.bool_)) or not isinstance(item, (int, float, np.integer, np.floating)) \
                    or item not in (0, 1):
                raise ValueError(f"code chips must be the numbers 0 (closed) or 1 (open), got {item!r}")
            chips.append(int(item))
        chips = tuple(chips)
    if not any(chips):
        raise ValueError("code has no open chop: the shutter would never open")
    return chips


@dataclass(frozen=True)
class CodedExposure:
    """A coded exposure: the shutter open or closed in each of ``len(code)`` equal chops of the exposure.

    The lens holds still during it. The chops follow one another without gaps; ``code[i] == 1`` means the shutter
    is open during ``[i, i + 1) * chop_s`` from the exposure start.

    Parameters
    ----------
    code : tuple of int
        One chip per chop, 1 (open) or 0 (closed); a string of '0' and '1' is accepted and converted. At least
        one chop must be open.
    exposure_s : float
        Exposure time T (s): the sensor's integration time, from the first chop's start to the last one's end.
        Positive, at most :data:`lensmotion.program.MAX_PROGRAM_DURATION_S`, a whole number of microseconds (the unit of
        GenICam's ExposureTime), with chops of at least :data:`MIN_CHOP_S`.
    """

    code: tuple
    exposure_s: float

    def __post_init__(self):
        object.__setattr__(self, "code", _as_code(self.code))
        exposure_s = self.exposure_s
        if isinstance(exposure_s, (bool, np.bool_)) or not isinstance(exposure_s, (int, float, np.integer,
                                                                                   np.floating)):
            raise ValueError(f"exposure_s must be a number of seconds, got {exposure_s!r}")
        exposure_s = float(exposure_s)
        if not (math.isfinite(exposure_s) and exposure_s > 0):
            raise ValueError(f"exposure_s must be a positive, finite number of seconds, got {exposure_s!r}")
        if exposure_s > MAX_PROGRAM_DURATION_S:
            raise ValueError(f"exposure_s = {exposure_s:g} s is longer than the {MAX_PROGRAM_DURATION_S:g} s an "
                             "exposure may last")
        microseconds = exposure_s * 1e6
        if abs(microseconds - round(microseconds)) > 1e-6 * max(1.0, microseconds):
            raise ValueError(f"exposure_s = {exposure_s!r} s is not a whole number of microseconds")
        chop_s = exposure_s / len(self.code)
        if chop_s < MIN_CHOP_S * (1 - 1e-12):
            raise ValueError(f"{len(self.code)} chops in {exposure_s:g} s last {chop_s * 1e6:.3g} us each, shorter "
                             f"than the {MIN_CHOP_S * 1e6:g} us a shutter needs to switch; use fewer chops or a "
                             "longer exposure")
        object.__setattr__(self, "exposure_s", exposure_s)

    @classmethod
    def raskar(cls, exposure_s):
        """Raskar's 52-chop code (:data:`RASKAR_CODE`) over an exposure of ``exposure_s``.

        Parameters
        ----------
        exposure_s : float
            Exposure time (s).

        Returns
        -------
        CodedExposure
        """
        return cls(RASKAR_CODE, exposure_s)

    @classmethod
    def box(cls, exposure_s, n_chops=52):
        """An all-open code: the ordinary (box) exposure of a still lens, written as a code.

        Parameters
        ----------
        exposure_s : float
            Exposure time (s).
        n_chops : int, optional
            Number of chops (default 52, the length of :data:`RASKAR_CODE`); the PSF does not depend on it.

        Returns
        -------
        CodedExposure
        """
        if not (isinstance(n_chops, (int, np.integer)) and not isinstance(n_chops, bool) and n_chops >= 1):
            raise ValueError(f"n_chops must be a positive integer, got {n_chops!r}")
        return cls((1,) * int(n_chops), exposure_s)

    @property
    def n_chops(self):
        """Number of chops ``len(code)``."""
        return len(self.code)

    @property
    def n_open(self):
        """Number of open chops."""
        return sum(self.code)

    @property
    def chop_s(self):
        """Duration of one chop (s), ``exposure_s / n_chops``."""
        return self.exposure_s / len(self.code)

    @property
    def open_fraction(self):
        """Share of the exposure the shutter is open, ``n_open / n_chops`` (0.5 for Raskar's code)."""
        return self.n_open / len(self.code)

    @property
    def open_s(self):
        """Total open time (s): the light the sensor collects is the scene's flux times this."""
        return self.exposure_s * self.open_fraction

    def open_intervals_s(self):
        """The times the shutter is open: maximal runs of open chops.

        Returns
        -------
        ndarray, shape (n_runs, 2)
            ``[start_s, stop_s]`` of each run, from the exposure start, increasing.
        """
        chips = np.concatenate([[0], np.asarray(self.code, dtype=np.int8), [0]])
        edges = np.diff(chips)
        starts = np.flatnonzero(edges == 1)
        stops = np.flatnonzero(edges == -1)
        return np.stack([starts, stops], axis=1) * self.chop_s

    def plot(self, path=None):
        """The chops over time and the code's spectrum against the all-open box (:func:`lensmotion.plots.coded_figure`).

        Parameters
        ----------
        path : str or os.PathLike, optional
            PNG, SVG or PDF file to save to.

        Returns
        -------
        matplotlib.figure.Figure
        """
        from lensmotion import plots

        figure = plots.coded_figure(self)
        if path is not None:
            plots.save_figure(figure, path)
        return figure

    def to_dict(self):
        """JSON-ready description: the code as a '0'/'1' string, the exposure and the derived timings."""
        return {"code": "".join(str(c) for c in self.code), "exposure_s": self.exposure_s,
                "n_chops": self.n_chops, "n_open": self.n_open, "chop_s": self.chop_s,
                "open_fraction": self.open_fraction, "open_s": self.open_s}


def code_dft_magnitude(code, n):
    """Magnitude of the code's DFT on ``n`` points: the code zero-padded to ``n`` chips (theory reference 1.5).

    With ``n`` = the code's length this is the 52-point grid of T7; with ``n`` = 4096 a close approximation of the
    continuous-frequency spectrum, whose minimum is the code's figure of merit.

    Parameters
    ----------
    code : str, sequence of int or CodedExposure
        The code (chips 0/1).
    n : int
        DFT length, at least the code's length.

    Returns
    -------
    ndarray, shape (n,)
        ``|sum_j code[j] exp(-2 pi i k j / n)|`` for k = 0..n-1; entry 0 is the number of open chops.
    """
    chips = np.asarray(_as_code(code), dtype=float)
    if not (isinstance(n, (int, np.integer)) and not isinstance(n, bool) and n >= chips.size):
        raise ValueError(f"n must be an integer >= the code length {chips.size}, got {n!r}")
    return np.abs(np.fft.fft(chips, int(n)))


def _velocity_pair(velocity_px_per_s):
    """``(vx, vy)`` from a scalar (vx) or a pair, finite."""
    values = np.atleast_1d(np.asarray(velocity_px_per_s, dtype=float)).reshape(-1)
    if values.size == 1:
        values = np.array([values[0], 0.0])
    if values.shape != (2,) or not np.all(np.isfinite(values)):
        raise ValueError(f"velocity_px_per_s must be a finite number (vx) or (vx, vy) pair, got {velocity_px_per_s!r}")
    return values


def _crossing_times(start_s, stop_s, origin_px, velocity_px_per_s, boundary_offset):
    """Times in ``[start_s, stop_s]`` at which ``origin + v t`` crosses ``k + boundary_offset`` on either axis."""
    times = [np.array([start_s, stop_s])]
    for axis in range(2):
        speed = velocity_px_per_s[axis]
        if speed == 0:
            continue
        first = origin_px[axis] + speed * start_s
        last = origin_px[axis] + speed * stop_s
        low, high = min(first, last), max(first, last)
        boundaries = np.arange(math.ceil(low - boundary_offset), math.floor(high - boundary_offset) + 1)
        times.append((boundaries + boundary_offset - origin_px[axis]) / speed)
    return np.unique(np.clip(np.concatenate(times), start_s, stop_s))


def coded_psf(coded, velocity_px_per_s, *, splat="bilinear", start_px=(0.0, 0.0)):
    """PSF of an object moving at a constant image velocity, seen by a still lens through the gated shutter.

    The kernel is the time-occupancy density of the displacement ``start_px + v t`` over the open chops, integrated
    exactly (no time sampling) against each pixel's bin function: the displacement is cut at every pixel boundary
    crossing, so chops of any (non-integer) length in pixels are integrated properly.

    Parameters
    ----------
    coded : CodedExposure
        The code and exposure.
    velocity_px_per_s : float or tuple of float
        Object image velocity ``(vx, vy)`` in px/s (a scalar is vx).
    splat : {'bilinear', 'area'}, optional
        Bin function, as :func:`lensmotion.psf.displacement_psf`: 'bilinear' (default) weighs the displacement by
        the tent of each pixel centre, the exact limit of :func:`lensmotion.psf.path_psf` (and so of
        :func:`capture_coded`'s kernels) for dense time samples; 'area' gives each pixel the time the displacement
        spends in ``[k - 1/2, k + 1/2)``, the exact pixel integration. With ``start_px = (-0.5, 0)`` and one chop
        per pixel (``vx = 1 / chop_s``) the 'area' kernel is the code divided by its sum.
    start_px : tuple of float, optional
        Displacement ``(dx, dy)`` of the object at the start of the exposure from zero displacement (px): the
        sub-pixel phase of the motion against the pixel grid (default 0, the convention of
        :func:`lensmotion.capture.capture`).

    Returns
    -------
    PathPSF
        Kernel on the pixel grid (``bin_px = 1``, integer ``origin_rc``), summing to 1; shape (1, cols) for
        horizontal motion; a delta for v = 0 with ``start_px = 0``.
    """
    if not isinstance(coded, CodedExposure):
        raise ValueError(f"coded must be a CodedExposure, got {type(coded).__name__}")
    if splat not in ("bilinear", "area"):
        raise ValueError(f"splat must be 'bilinear' or 'area', got {splat!r}")
    velocity = _velocity_pair(velocity_px_per_s)
    start = np.asarray(start_px, dtype=float).reshape(-1)
    if start.shape != (2,) or not np.all(np.isfinite(start)):
        raise ValueError(f"start_px must be a finite (dx, dy) pair, got {start_px!r}")
    travel_px = float(np.sum(np.abs(velocity))) * coded.exposure_s
    if travel_px + 2 * coded.n_open > _MAX_PIECES:
        raise ValueError(f"an object at {tuple(velocity)} px/s travels {travel_px:.3g} px during the exposure, more "
                         "than four sensors' worth; is the velocity that large?")
    offset = 0.0 if splat == "bilinear" else 0.5
    times = [_crossing_times(t0, t1, start, velocity, offset) for t0, t1 in coded.open_intervals_s()]
    lower = np.concatenate([t[:-1] for t in times])
    upper = np.concatenate([t[1:] for t in times])
    keep = upper > lower
    lower, upper = lower[keep], upper[keep]
    durations = upper - lower
    middle = start + np.outer(0.5 * (lower + upper), velocity)
    if splat == "area":
        bins = np.floor(middle + 0.5).astype(np.int64)
        cells = [(bins, durations)]
    else:
        cell = np.floor(middle).astype(np.int64)
        fractions = [start + np.outer(t, velocity) - cell for t in (lower, 0.5 * (lower + upper), upper)]
        fractions = [np.clip(f, 0.0, 1.0) for f in fractions]
        cells = []
        for step_x in (0, 1):
            for step_y in (0, 1):
                simpson = sum(weight * (f[:, 0] if step_x else 1 - f[:, 0]) * (f[:, 1] if step_y else 1 - f[:, 1])
                              for weight, f in zip((1.0, 4.0, 1.0), fractions))
                cells.append((cell + np.array([step_x, step_y]), durations * simpson / 6.0))
    all_bins = np.concatenate([b for b, _ in cells])
    all_weights = np.concatenate([w for _, w in cells])
    used = all_weights > 0
    all_bins, all_weights = all_bins[used], all_weights[used]
    low = all_bins.min(axis=0)
    size = all_bins.max(axis=0) - low + 1
    if int(size[0]) * int(size[1]) > MAX_KERNEL_BINS:
        raise ValueError(f"the PSF would span {size[1]} x {size[0]} px, more than four sensors' worth; is the "
                         "velocity that large?")
    kernel = np.zeros((int(size[1]), int(size[0])))
    np.add.at(kernel, (all_bins[:, 1] - low[1], all_bins[:, 0] - low[0]), all_weights)
    kernel /= kernel.sum()
    return PathPSF(kernel, (float(-low[1]), float(-low[0])), 1.0)


@dataclass(frozen=True)
class _GatedLensPath(LensPath):
    """A still lens seen through a gated shutter: equally weighted samples during the open chops only.

    :func:`lensmotion.capture.capture` builds each layer's kernel from ``dense(optics, velocity)``; the base class
    resamples onto a uniform grid over the whole exposure, which would fill the closed chops, so this one samples
    each open chop afresh, with one time step for every chop so that all samples weigh the same.
    """

    coded: CodedExposure = None

    def dense(self, optics, velocity_px_per_s=(0.0, 0.0)):
        """Samples of the open chops, at most 1/16 px of object travel apart, and the still lens's positions.

        Parameters
        ----------
        optics : Optics
            Unused (the lens does not move); kept for the :class:`lensmotion.capture.LensPath` interface.
        velocity_px_per_s : tuple of float, optional
            Scene point image velocity ``(vx, vy)``.

        Returns
        -------
        times_s : ndarray, shape (m,)
        positions : ndarray, shape (m, 2)
        """
        return _gated_samples(self.coded, velocity_px_per_s)


def _gated_samples(coded, velocity_px_per_s):
    """Equally weighted mid-step times over the open chops, at most 1/16 px of travel apart, and the still lens."""
    speed = float(np.max(np.abs(_velocity_pair(velocity_px_per_s))))
    per_chop = max(1, int(math.ceil(speed * coded.chop_s / _CAPTURE_STEP_PX)))
    open_chops = np.flatnonzero(np.asarray(coded.code))
    if open_chops.size * per_chop > 1 << 25:
        raise ValueError(f"a scene point at {tuple(velocity_px_per_s)} px/s travels {speed * coded.exposure_s:.3g} "
                         "px during the exposure, more than four sensors' worth; is the velocity that large?")
    offsets = (np.arange(per_chop) + 0.5) / per_chop
    times_s = ((open_chops[:, None] + offsets[None, :]) * coded.chop_s).reshape(-1)
    return times_s, np.full((times_s.size, 2), float(units.CENTRE_POSITION))


def _gated_path(coded):
    """The capture's lens path of a coded exposure (its own samples: one per open chop)."""
    times_s, positions = _gated_samples(coded, (0.0, 0.0))
    return _GatedLensPath(times_s, positions, coded.exposure_s, "coded", {"coded_exposure": coded.to_dict()},
                          coded=coded)


def capture_coded(scene, coded, *, optics=None, sensor=None, optics_sigma_px=0.5, fill_factor=1.0,
                  full_scale_photons_per_s=DEFAULT_FULL_SCALE_PHOTONS_PER_S, noise=True, rng=None, workers=None,
                  progress=False):
    """Simulate a coded-exposure capture: the lens still at the centre, light reaching the sensor in open chops only.

    Runs :func:`lensmotion.capture.capture` with a path sampled during the open chops only (each layer's kernel is
    its motion over the open chops, as :func:`coded_psf` with ``splat='bilinear'``, to about 1e-3 in L1) and with the
    light reduced to the open time: the mean photon count of a pixel is the flux times :attr:`CodedExposure.open_s`,
    and the CCD model draws its shot noise from that reduced count, while dark current accumulates over the whole
    exposure (the sensor integrates behind an external shutter). A box exposure of the same length collects
    ``1 / open_fraction`` times as much light.

    Parameters
    ----------
    scene : Scene
        Background and moving layers.
    coded : CodedExposure
        The code and exposure.
    optics : Optics, optional
        Lens-to-image geometry (default ``Optics()``); with a still lens it only enters through the metadata.
    sensor : SensorParams, optional
        CCD parameters (default ``SensorParams()``).
    optics_sigma_px : float, optional
        Gaussian optics blur (px, default 0.5).
    fill_factor : float, optional
        Pixel aperture width (px, default 1).
    full_scale_photons_per_s : float, optional
        Photons per pixel per second at radiance 1 while the shutter is open.
    noise : bool, optional
        Apply the CCD noise (default True).
    rng : int or numpy.random.Generator, optional
        Randomness of the sensor noise.
    workers : int, optional
        FFT threads (default all cores).
    progress : bool, optional
        Show a progress bar on stderr.

    Returns
    -------
    CaptureResult
        As :func:`lensmotion.capture.capture`: ``kernels`` per layer (deblur with the one of the velocity you
        assume, or :func:`coded_psf`), ``photons_per_unit`` the mean photons per pixel at radiance 1 over the open
        time, ``metadata['coded_exposure']`` the code and its timings, ``metadata['full_scale_photons_per_s']`` the
        flux while open; :meth:`~lensmotion.capture.CaptureResult.to_radiance` returns scene radiance.
    """
    if not isinstance(coded, CodedExposure):
        raise ValueError(f"coded must be a CodedExposure, got {type(coded).__name__}")
    if not (math.isfinite(full_scale_photons_per_s) and full_scale_photons_per_s > 0):
        raise ValueError(f"full_scale_photons_per_s must be positive, got {full_scale_photons_per_s!r}")
    result = capture(scene, _gated_path(coded), optics=optics, sensor=sensor, optics_sigma_px=optics_sigma_px,
                     fill_factor=fill_factor, full_scale_photons_per_s=full_scale_photons_per_s * coded.open_fraction,
                     noise=noise, rng=rng, workers=workers, progress=progress)
    metadata = dict(result.metadata)
    metadata.update({"full_scale_photons_per_s": full_scale_photons_per_s, "exposure_type": "coded",
                     "coded_exposure": coded.to_dict(),
                     "light": "shutter open during the code's open chops only; the sensor integrates over exposure_s"})
    return CaptureResult(result.dn, result.irradiance, result.kernels, result.photons_per_unit, metadata)


def _band(band):
    try:
        low, high = (float(v) for v in band)
    except (TypeError, ValueError):
        raise ValueError(f"band must be a (low, high) pair of frequencies in cycles/px, got {band!r}") from None
    if not (math.isfinite(low) and math.isfinite(high) and 0 <= low < high <= 0.5):
        raise ValueError(f"band must satisfy 0 <= low < high <= 0.5 cycles/px, got {band!r}")
    return low, high


def _band_mtf(kernel, band, n_frequencies, axis):
    """Frequencies (cycles/px) evenly covering ``band``, ends included, and |H(f)| / |H(0)| there."""
    low, high = _band(band)
    if isinstance(kernel, PathPSF):
        if kernel.bin_px != 1.0:
            raise ValueError(f"the band figures need a kernel on the pixel grid, this one has {kernel.bin_px} px bins")
        profile = kernel.profile(axis)
    else:
        profile = np.asarray(kernel, dtype=float)
        if profile.ndim != 1:
            raise ValueError(f"kernel must be 1D (or a PathPSF), got shape {profile.shape}")
    if profile.size == 0 or not np.all(np.isfinite(profile)) or profile.sum() == 0:
        raise ValueError("kernel must be non-empty and finite with a non-zero sum")
    if n_frequencies is None:
        wanted = _POINTS_PER_LOBE * profile.size * (high - low)
        n_frequencies = int(min(_MAX_FREQUENCIES, max(_MIN_FREQUENCIES, math.ceil(wanted) + 1)))
    if not (isinstance(n_frequencies, (int, np.integer)) and n_frequencies >= 2):
        raise ValueError(f"n_frequencies must be an integer >= 2, got {n_frequencies!r}")
    spectrum = scipy.signal.zoom_fft(profile, [low, high], m=int(n_frequencies), fs=1.0, endpoint=True)
    return np.linspace(low, high, int(n_frequencies)), np.abs(spectrum) / abs(profile.sum())


def mtf_minimum(kernel, band=(0.0, 0.5), *, n_frequencies=None, axis="x"):
    """Smallest MTF of a kernel over a frequency band: the worst-preserved frequency.

    Parameters
    ----------
    kernel : array_like, shape (L,), or PathPSF
        A 1D kernel (taps on the pixel grid), or a :class:`~lensmotion.psf.PathPSF` projected onto ``axis``.
    band : tuple of float, optional
        ``(low, high)`` frequencies in cycles/px, ``0 <= low < high <= 0.5`` (default the whole band).
    n_frequencies : int, optional
        Frequencies evaluated, evenly spaced over the band, ends included (default 64 per ``1/L`` of band, at
        least 4097, so the whole band includes the 4096-point DFT grid); the MTF is evaluated exactly at each (chirp-z
        transform), so the figure is the minimum over that grid.
    axis : {'x', 'y'}, optional
        Image axis a PathPSF is projected onto.

    Returns
    -------
    float
        ``min |H(f)| / |H(0)|`` over the band (0 where the kernel has a spectral zero on the grid).
    """
    _, modulation = _band_mtf(kernel, band, n_frequencies, axis)
    return float(modulation.min())


def deconvolution_noise_gain(kernel, band=(0.0, 0.5), *, regularization=0.0, n_frequencies=None, axis="x"):
    """White-noise gain of deconvolving with a kernel: the rms over the band of the inverse filter's gain.

    Definition: with M(f) = |H(f)| / |H(0)| (the MTF), the inverse filter has gain ``G = 1 / M``; with Tikhonov
    regularisation ``lambda`` (the filter of :func:`deblur_coded` away from the image edges)
    ``G = M / (M^2 + lambda)``. The noise gain is ``sqrt(mean over the band of G^2)`` (trapezoid rule over the
    grid). For the whole band (0, 0.5) it is, by Parseval, the ratio of the rms of white noise after
    deconvolution to its rms before; for a sub-band, that ratio for noise limited to the band. A delta gives 1;
    a kernel with a spectral zero in the band (M <= 1e-12 on the grid, the transform's rounding level) and
    ``lambda = 0`` gives infinity.

    Parameters
    ----------
    kernel : array_like, shape (L,), or PathPSF
        A 1D kernel, or a :class:`~lensmotion.psf.PathPSF` projected onto ``axis``.
    band : tuple of float, optional
        ``(low, high)`` in cycles/px, ``0 <= low < high <= 0.5`` (default the whole band).
    regularization : float, optional
        Tikhonov weight ``lambda >= 0`` relative to ``|H(0)|^2`` (default 0: the unregularised inverse).
    n_frequencies : int, optional
        Frequencies evaluated over the band (see :func:`mtf_minimum`).
    axis : {'x', 'y'}, optional
        Image axis a PathPSF is projected onto.

    Returns
    -------
    float
        The noise gain (>= 1 for a non-negative kernel and ``lambda = 0``).
    """
    if not (isinstance(regularization, (int, float, np.integer, np.floating)) and math.isfinite(regularization)
            and regularization >= 0):
        raise ValueError(f"regularization must be a finite number >= 0, got {regularization!r}")
    frequencies, modulation = _band_mtf(kernel, band, n_frequencies, axis)
    if regularization == 0:
        if modulation.min() <= _SPECTRAL_ZERO:
            return math.inf
        gain_squared = 1.0 / modulation**2
    else:
        gain_squared = (modulation / (modulation**2 + regularization)) ** 2
    mean = np.trapezoid(gain_squared, frequencies) / (frequencies[-1] - frequencies[0])
    return float(math.sqrt(mean))


def _kernel_and_origin(kernel):
    """A 2D kernel on the pixel grid and its integer origin (row, col), the origin inside the kernel."""
    if isinstance(kernel, PathPSF):
        from lensmotion.capture import _integer_origin

        taps = np.asarray(kernel.kernel, dtype=float)
        origin = list(_integer_origin(kernel))
    else:
        taps = np.asarray(kernel, dtype=float)
        if taps.ndim == 1:
            taps = taps[np.newaxis, :]
        if taps.ndim != 2:
            raise ValueError(f"kernel must be 1D, 2D or a PathPSF, got shape {taps.shape}")
        origin = [(taps.shape[0] - 1) // 2, (taps.shape[1] - 1) // 2]
    if taps.size == 0 or not np.all(np.isfinite(taps)) or taps.sum() <= 0:
        raise ValueError("kernel must be non-empty and finite with a positive sum")
    pads = []
    for axis in range(2):
        before = max(0, -origin[axis])
        after = max(0, origin[axis] - (taps.shape[axis] - 1))
        pads.append((before, after))
        origin[axis] += before
    return np.pad(taps, pads) / taps.sum(), origin


def deblur_coded(image, kernel, *, regularization=1e-3, max_iter=500, tol=1e-6, workers=None, full_output=False):
    """Deblur with a known kernel by regularised least squares on the non-circulant (valid) blur model.

    Solves ``min ||H x - y||^2 + lambda ||x - m||^2`` with conjugate gradients on the normal equations, where ``y``
    is the image, ``m`` its mean (the constant a unit-sum kernel passes unchanged) and ``H`` the blur of a scene
    larger than the image by the kernel's extent, of which the image is the valid part (no assumption about the
    scene beyond the frame: the Bertero-Boccacci model of :mod:`lensmotion.restoration`). Away from the edges this
    is the linear filter ``conj(H) / (|H|^2 + lambda)``, so the noise it passes is
    :func:`deconvolution_noise_gain` with the same ``regularization``, and every kernel is inverted the same way.
    Why least squares: a coded exposure is designed for a well-posed linear inversion (Raskar et al. deblur it by
    least squares); a linear estimator makes the deblurred error of different exposures comparable without tuning
    iteration counts per kernel, as Richardson-Lucy would need.

    Parameters
    ----------
    image : ndarray, shape (rows, cols)
        Blurred linear image (e.g. :meth:`~lensmotion.capture.CaptureResult.to_radiance`).
    kernel : PathPSF or array_like
        The blur: a :class:`~lensmotion.psf.PathPSF` on the pixel grid (its ``origin_rc`` registers the estimate
        with the scene at the exposure start), or an array, 1D along x or 2D, centred as in
        :func:`lensmotion.restoration.richardson_lucy` (tap ``(L - 1) // 2`` is the origin). Normalised to unit sum.
    regularization : float, optional
        Tikhonov weight ``lambda > 0`` relative to ``|H(0)|^2 = 1`` (default 1e-3: frequencies whose MTF is below
        about 0.03 are damped instead of amplified).
    max_iter : int, optional
        Most conjugate-gradient iterations (default 500).
    tol : float, optional
        Stop when the normal-equation residual falls below ``tol`` times its initial value (default 1e-6).
    workers : int, optional
        FFT threads.
    full_output : bool, optional
        Also return how the solve went (default False).

    Returns
    -------
    estimate : ndarray, shape (rows, cols)
        The estimate of the sharp image over the frame; float32 for float16/float32 input, float64 otherwise.
        Within about two to three kernel lengths of the frame's edges along the blur the estimate is poorer: the
        scene just outside the frame is unknown, and the directions of the scene the blur cannot see (the null
        space of the valid model) decay from the edges over a length set by the kernel's spectral minima.
    info : dict
        Only with ``full_output``: ``iterations``, ``relative_residual`` (normal-equation residual over its initial
        value) and ``converged`` (it fell below ``tol``; otherwise ``max_iter`` stopped the solve and the estimate is
        the conjugate-gradient iterate, which is smoother than the regularised solution).
    """
    from lensmotion.restoration import working_dtype

    data = np.asarray(image)
    if data.ndim != 2 or data.size == 0:
        raise ValueError(f"image must be a non-empty 2D array, got shape {data.shape}")
    out_dtype = working_dtype(data.dtype)
    data = data.astype(np.float64)
    if not np.all(np.isfinite(data)):
        raise ValueError("image contains NaN or inf")
    if not (isinstance(regularization, (int, float, np.integer, np.floating)) and math.isfinite(regularization)
            and regularization > 0):
        raise ValueError(f"regularization must be a positive number, got {regularization!r}")
    if not (isinstance(max_iter, (int, np.integer)) and max_iter >= 1):
        raise ValueError(f"max_iter must be a positive integer, got {max_iter!r}")
    if not (math.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a positive number, got {tol!r}")
    taps, origin = _kernel_and_origin(kernel)
    if taps.shape[0] > data.shape[0] or taps.shape[1] > data.shape[1]:
        raise ValueError(f"kernel shape {taps.shape} is larger than the image {data.shape}")
    mean = float(data.mean())
    observed = data - mean
    axes = tuple(a for a in range(2) if taps.shape[a] > 1)
    if not axes:
        estimate = (observed / (1.0 + regularization) + mean).astype(out_dtype)
        return (estimate, {"iterations": 0, "relative_residual": 0.0, "converged": True}) if full_output else estimate
    size = [data.shape[a] + taps.shape[a] - 1 for a in range(2)]
    lengths = [scipy.fft.next_fast_len(size[a], real=True) for a in axes]
    transfer = scipy.fft.rfftn(taps, s=lengths, axes=axes)
    if len(axes) == 1:
        transfer = transfer[0] if axes == (1,) else transfer[:, :1]

    def forward(estimate):
        blurred = scipy.fft.irfftn(scipy.fft.rfftn(estimate, s=lengths, axes=axes, workers=workers) * transfer,
                                   s=lengths, axes=axes, workers=workers)
        index = tuple(slice(taps.shape[a] - 1, taps.shape[a] - 1 + data.shape[a]) if a in axes else slice(None)
                      for a in range(2))
        return blurred[index]

    def adjoint(residual):
        spread = scipy.fft.irfftn(scipy.fft.rfftn(residual, s=lengths, axes=axes, workers=workers) * np.conj(transfer),
                                  s=lengths, axes=axes, workers=workers)
        for a in axes:
            spread = np.roll(spread, taps.shape[a] - 1, axis=a)
        return spread[tuple(slice(0, size[a]) for a in range(2))]

    def normal(estimate):
        return adjoint(forward(estimate)) + regularization * estimate

    estimate = np.zeros(size)
    residual = adjoint(observed)
    direction = residual.copy()
    start = norm = float(np.vdot(residual, residual))
    iterations = 0
    while iterations < max_iter and norm > (tol**2) * start:
        iterations += 1
        applied = normal(direction)
        step = norm / float(np.vdot(direction, applied))
        estimate += step * direction
        residual -= step * applied
        new_norm = float(np.vdot(residual, residual))
        direction = residual + (new_norm / norm) * direction
        norm = new_norm
    frame = tuple(slice(taps.shape[a] - 1 - origin[a], taps.shape[a] - 1 - origin[a] + data.shape[a])
                  for a in range(2))
    result = (estimate[frame] + mean).astype(out_dtype)
    if not full_output:
        return result
    relative = math.sqrt(norm / start) if start > 0 else 0.0
    return result, {"iterations": iterations, "relative_residual": relative, "converged": relative <= tol}
