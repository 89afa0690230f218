"""Capture simulation: a layered scene seen through a lens path, with optics blur, pixel aperture and CCD noise.

Pipeline (theory reference 3.9):

1. Each layer (and the static background, v = 0) is blurred by the PSF of its motion relative to the lens
   path, ``path_psf(times, positions, velocity)``, including the kernel origin, i.e. the global shift lens
   motion induces relative to the stationary-lens reference image.
2. Layers are composited back to front with their blurred mattes (over operator on premultiplied colour:
   ``out = blur(alpha image) + (1 - blur(alpha)) below``). This is the physically right model for an
   opaque layer moving over the background, and it is where the single-kernel convolution model breaks:
   near occlusion boundaries the result differs from blurring the composited sharp image with any kernel.
3. Optics blur (Gaussian, sigma 0.5 px) and the pixel aperture (box of width ``fill_factor`` px), applied
   as one separable kernel.
4. The CCD model of :mod:`lensmotion.sensor` turns the photon count into 12-bit DN.

Blurring is fast at full sensor size: kernels that are one line (motion along one axis), or a few lines
(a real path wobbles a fraction of a pixel across the motion), are applied with real FFTs along the motion
axis only, block by block, in float32; other kernels with ``scipy.signal.fftconvolve``. Layers are blurred
only over the bounding box of their matte grown by the kernel.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.fft
import scipy.ndimage
import scipy.signal
from scipy.special import ndtr

from lensmotion import units
from lensmotion.psf import PathPSF, path_psf
from lensmotion.seeding import recordable_seed, resolve_seed
from lensmotion.sensor import SensorParams, expose, prnu_pattern

__all__ = [
    "DEFAULT_FULL_SCALE_PHOTONS_PER_S",
    "LensPath",
    "CaptureResult",
    "lens_path_from_program",
    "lens_path_from_hil",
    "apply_psf",
    "optics_kernel",
    "capture",
    "capture_program",
]

#: Photons per pixel per second at radiance 1.0: fills the default 30000 e- full well in 0.3 s at QE 0.45,
#: so a scene of mean radiance 0.3 sits at about 30% of full well (9000 e-, theory reference 3.9 item 6).
DEFAULT_FULL_SCALE_PHOTONS_PER_S = 30000.0 / (0.45 * 0.3)
#: Largest relative displacement (px) between path samples; denser sampling is interpolated for the kernels.
_MAX_STEP_PX = 0.25
#: Most path samples a kernel is built from (about 0.5 GiB of positions): beyond it the motion is impossible.
_MAX_DENSE_SAMPLES = 1 << 25
#: Kernels whose shorter side has at most this many lines take the FFT-along-one-axis route.
_FEW_LINES = 8
#: Output lines per block of the one-axis FFT route (bounds the complex temporaries).
_BLOCK_LINES = 256


@dataclass(frozen=True)
class LensPath:
    """The lens path over one exposure: equally weighted samples (mid-interval times).

    Parameters
    ----------
    times_s : ndarray, shape (n,)
        Sample times relative to the exposure start (s), increasing, in [0, exposure_s].
    positions : ndarray, shape (n, 2)
        Lens position ``(x, y)`` in positions at those times.
    exposure_s : float, optional
        Exposure time T (default ``n`` times the mean sample spacing).
    source : str, optional
        Where the path came from ('ideal', 'hil', 'custom').
    info : dict, optional
        JSON-ready facts about the path (program, simulation summary).
    """

    times_s: np.ndarray
    positions: np.ndarray
    exposure_s: float = None
    source: str = "custom"
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        times = np.asarray(self.times_s, dtype=np.float64)
        positions = np.asarray(self.positions, dtype=np.float64)
        if times.ndim != 1 or times.size == 0:
            raise ValueError(f"lens path times_s must be a non-empty 1D array, got shape {times.shape}")
        if positions.shape != (times.size, 2):
            raise ValueError(f"lens path positions must have shape ({times.size}, 2), got {positions.shape}")
        if not (np.all(np.isfinite(times)) and np.all(np.isfinite(positions))):
            raise ValueError("lens path contains NaN or infinite values")
        if times.size > 1 and np.any(np.diff(times) <= 0):
            raise ValueError("lens path times_s must be strictly increasing")
        if times[0] < 0:
            raise ValueError(f"lens path times_s must be >= 0 (relative to the exposure start), got {times[0]:g}")
        exposure_s = self.exposure_s
        if exposure_s is None:
            spacing = (times[-1] - times[0]) / (times.size - 1) if times.size > 1 else 2.0 * times[0]
            exposure_s = spacing * times.size
        exposure_s = float(exposure_s)
        if not (math.isfinite(exposure_s) and exposure_s > 0):
            raise ValueError(f"exposure_s must be positive, got {exposure_s!r}")
        if times[-1] > exposure_s * (1 + 1e-9):
            raise ValueError(f"lens path samples run to {times[-1]:g} s, past the {exposure_s:g} s exposure")
        object.__setattr__(self, "times_s", times)
        object.__setattr__(self, "positions", positions)
        object.__setattr__(self, "exposure_s", exposure_s)
        object.__setattr__(self, "info", dict(self.info))

    def dense(self, optics, velocity_px_per_s=(0.0, 0.0)):
        """Times and positions resampled (linear interpolation) so no step of the relative image displacement
        exceeds 0.25 px for a scene point at ``velocity_px_per_s``; equal weights are kept.

        Parameters
        ----------
        optics : Optics
            Supplies the image shift per lens position.
        velocity_px_per_s : tuple of float, optional
            Scene point image velocity ``(vx, vy)``.

        Returns
        -------
        times_s : ndarray, shape (m,)
        positions : ndarray, shape (m, 2)
        """
        times, positions = self.times_s, self.positions
        if times.size < 2:
            return times, positions
        displacement = optics.positions_to_px(positions) + times[:, None] * np.asarray(velocity_px_per_s)
        step = float(np.max(np.abs(np.diff(displacement, axis=0))))
        factor = int(math.ceil(step / _MAX_STEP_PX))
        if factor <= 1:
            return times, positions
        if times.size * factor > _MAX_DENSE_SAMPLES:
            travel_px = float(np.max(np.ptp(displacement, axis=0)))
            raise ValueError(f"a scene point at {tuple(velocity_px_per_s)} px/s travels {travel_px:.3g} px during the "
                             "exposure, more than four sensors' worth; is the velocity that large?")
        spacing = self.exposure_s / times.size
        offset = times[0] - 0.5 * spacing
        fine = offset + (np.arange(times.size * factor) + 0.5) * (spacing / factor)
        fine_positions = np.stack([np.interp(fine, times, positions[:, axis]) for axis in range(2)], axis=1)
        return fine, fine_positions

    def summary(self):
        """JSON-ready description (no arrays)."""
        return {"source": self.source, "n_samples": int(self.times_s.size), "exposure_s": self.exposure_s,
                "position_min": self.positions.min(axis=0).tolist(),
                "position_max": self.positions.max(axis=0).tolist(), **self.info}


def lens_path_from_program(program, *, path_source="ideal", rng=None, rate_hz=20_000):
    """The lens path of a motion program: the ideal commanded path or the simulated true path.

    Parameters
    ----------
    program : MotionProgram
        The program.
    path_source : {'ideal', 'hil'}, optional
        'ideal': ``program.exposure_path(rate_hz)``. 'hil': the true path of the firmware-in-the-loop
        simulation (:func:`lensmotion.hil.simulate_program`).
    rng : int or numpy.random.Generator, optional
        Randomness of the lens simulation ('hil' only; a fresh seed, recorded, by default).
    rate_hz : float, optional
        Sampling rate of the ideal path (default 20 kHz).

    Returns
    -------
    LensPath
    """
    if path_source == "ideal":
        times_s, positions = program.exposure_path(rate_hz)
        return LensPath(times_s, positions, program.exposure_s, "ideal", {"program": program.to_dict()})
    if path_source != "hil":
        raise ValueError(f"path_source must be 'ideal' or 'hil', got {path_source!r}")
    try:
        from lensmotion import hil
    except ImportError as error:
        raise ValueError(f"path_source='hil' needs lensmotion.hil, which cannot be imported ({error})") from None
    try:
        result = hil.simulate_program(program, rng=rng)
    except (OSError, RuntimeError) as error:
        raise ValueError(f"path_source='hil': the lens simulation could not run ({error})") from None
    return lens_path_from_hil(result, program)


def lens_path_from_hil(result, program):
    """The true lens path of a finished firmware-in-the-loop run (:class:`lensmotion.hil.HilResult`).

    Parameters
    ----------
    result : HilResult
        The simulation.
    program : MotionProgram
        The program it ran (recorded in the path's info).

    Returns
    -------
    LensPath
    """
    if not result.completed:
        raise ValueError(f"path_source='hil': the simulated program did not complete (faults {result.faults}, "
                         f"refusals {result.refusals})")
    times_s, positions = result.exposure_path()
    return LensPath(times_s, positions, result.exposure_s, "hil",
                    {"program": program.to_dict(), "hil": result.summary()})


def _integer_origin(psf):
    if not isinstance(psf, PathPSF):
        raise ValueError(f"expected a PathPSF, got {type(psf).__name__}")
    if psf.bin_px != 1:
        raise ValueError(f"image blur needs a kernel on the pixel grid (bin_px = 1), got bin_px = {psf.bin_px}")
    origin = np.asarray(psf.origin_rc, dtype=float)
    if not np.all(np.abs(origin - np.rint(origin)) < 1e-9):
        raise ValueError(f"kernel origin {tuple(origin)} is not on the pixel grid; resample the kernel first")
    return int(np.rint(origin[0])), int(np.rint(origin[1]))


def _window(array, rows, cols, mode):
    """``array[rows[0]:rows[1], cols[0]:cols[1]]`` with out-of-frame pixels filled by ``mode``."""
    n_rows, n_cols = array.shape
    inner = array[max(0, rows[0]):min(n_rows, rows[1]), max(0, cols[0]):min(n_cols, cols[1])]
    pads = ((max(0, -rows[0]), max(0, rows[1] - n_rows)), (max(0, -cols[0]), max(0, cols[1] - n_cols)))
    if inner.size == 0:
        if mode == "constant":
            return np.zeros((rows[1] - rows[0], cols[1] - cols[0]), dtype=array.dtype)
        raise ValueError("the kernel shifts the output window entirely outside the frame")
    if any(p for pair in pads for p in pair):
        return np.pad(inner, pads, mode="constant" if mode == "constant" else "symmetric")
    return inner


def _valid_lines(window, kernel, workers):
    """Valid convolution for a kernel of few rows: FFTs along axis 1 only, summed spectra, one inverse."""
    kernel_rows, kernel_cols = kernel.shape
    out_rows = window.shape[0] - kernel_rows + 1
    out_cols = window.shape[1] - kernel_cols + 1
    length = scipy.fft.next_fast_len(window.shape[1], real=True)
    spectra = scipy.fft.rfft(kernel.astype(window.dtype), n=length, axis=1, workers=workers)
    out = np.empty((out_rows, out_cols), dtype=window.dtype)
    for start in range(0, out_rows, _BLOCK_LINES):
        stop = min(out_rows, start + _BLOCK_LINES)
        source = scipy.fft.rfft(window[start:stop + kernel_rows - 1], n=length, axis=1, workers=workers)
        total = source[kernel_rows - 1:kernel_rows - 1 + stop - start] * spectra[0]
        for j in range(1, kernel_rows):
            total += source[kernel_rows - 1 - j:kernel_rows - 1 - j + stop - start] * spectra[j]
        out[start:stop] = scipy.fft.irfft(total, n=length, axis=1, workers=workers)[:, kernel_cols - 1:window.shape[1]]
    return out


def _valid_convolve(window, kernel, workers):
    """Valid-mode 2D convolution of ``window`` with ``kernel``, choosing the fastest route."""
    kernel_rows, kernel_cols = kernel.shape
    if kernel_rows == 1 and kernel_cols == 1:
        return window * window.dtype.type(kernel[0, 0])
    if kernel_rows <= _FEW_LINES and kernel_rows <= kernel_cols:
        return _valid_lines(window, kernel, workers)
    if kernel_cols <= _FEW_LINES:
        return np.ascontiguousarray(_valid_lines(np.ascontiguousarray(window.T), kernel.T, workers).T)
    return scipy.signal.fftconvolve(window, kernel.astype(window.dtype), mode="valid")


def _blur_region(array, psf, rows, cols, boundary, workers):
    """The blurred image over output ``rows`` x ``cols``: ``out[p] = sum_j k[j] array[p + origin - j]``."""
    origin_r, origin_c = _integer_origin(psf)
    kernel = psf.kernel
    base_r = rows[0] + origin_r - (kernel.shape[0] - 1)
    base_c = cols[0] + origin_c - (kernel.shape[1] - 1)
    window = _window(array, (base_r, rows[1] + origin_r), (base_c, cols[1] + origin_c), boundary)
    return _valid_convolve(window, kernel, workers)


def apply_psf(image, psf, *, boundary="reflect", workers=None):
    """Blur an image with a path PSF, its origin included (the output is the image seen through the motion).

    Parameters
    ----------
    image : ndarray, shape (rows, cols)
        Image; float32 stays float32, anything else is computed in float64.
    psf : PathPSF
        Kernel on the pixel grid (``bin_px == 1``, integer origin).
    boundary : {'reflect', 'constant'}, optional
        Content outside the frame: mirrored (default; edge pixel repeated) or zero.
    workers : int, optional
        FFT threads (default all cores).

    Returns
    -------
    ndarray, shape (rows, cols)
        ``out[p] = sum_j kernel[j] image[p + origin - j]``.
    """
    if boundary not in ("reflect", "constant"):
        raise ValueError(f"boundary must be 'reflect' or 'constant', got {boundary!r}")
    image = np.asarray(image)
    if image.ndim != 2 or image.size == 0:
        raise ValueError(f"image must be a non-empty 2D array, got shape {image.shape}")
    dtype = np.float32 if image.dtype == np.float32 else np.float64
    workers = workers or _default_workers()
    return _blur_region(image.astype(dtype, copy=False), psf, (0, image.shape[0]), (0, image.shape[1]), boundary,
                        workers)


def _default_workers():
    import os

    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)


def optics_kernel(sigma_px=0.5, fill_factor=1.0):
    """Separable 1D kernel of the optics blur (Gaussian) and the pixel aperture (box), per axis.

    The scene is sampled at pixel centres; the continuous Gaussian-blurred image is integrated over an
    active width of ``fill_factor`` px, so tap n is ``[Phi((n + w/2)/sigma) - Phi((n - w/2)/sigma)] / w``.

    Parameters
    ----------
    sigma_px : float, optional
        Gaussian sigma (px, default 0.5).
    fill_factor : float, optional
        Width of the pixel's light-sensitive aperture (px, in [0, 1], default 1).

    Returns
    -------
    ndarray, shape (2 r + 1,)
        Taps summing to 1, centred.
    """
    if not (math.isfinite(sigma_px) and sigma_px >= 0):
        raise ValueError(f"optics blur sigma must be >= 0, got {sigma_px!r}")
    if not (math.isfinite(fill_factor) and 0 <= fill_factor <= 1):
        raise ValueError(f"fill_factor must lie in [0, 1], got {fill_factor!r}")
    if sigma_px == 0:
        return np.ones(1)
    radius = int(math.ceil(4.0 * sigma_px + fill_factor / 2.0))
    n = np.arange(-radius, radius + 1, dtype=float)
    if fill_factor > 0:
        half = fill_factor / 2.0
        taps = ndtr((n + half) / sigma_px) - ndtr((n - half) / sigma_px)
    else:
        taps = np.exp(-0.5 * (n / sigma_px) ** 2)
    return taps / taps.sum()


@dataclass(frozen=True)
class CaptureResult:
    """A simulated capture.

    Attributes
    ----------
    dn : ndarray of uint16, shape (rows, cols)
        The digitised frame (DN, 0..2**bits - 1).
    irradiance : ndarray of float32, shape (rows, cols)
        Noiseless image on the sensor after motion, compositing, optics and aperture, in scene radiance
        units (multiply by :attr:`photons_per_unit` for the mean photon count).
    kernels : dict of str to PathPSF
        The motion kernel of every layer, keyed by layer name ('background' for the static background).
    photons_per_unit : float
        Mean photons per pixel over the exposure for radiance 1.
    metadata : dict
        JSON-ready description of every parameter.
    """

    dn: np.ndarray
    irradiance: np.ndarray
    kernels: dict
    photons_per_unit: float
    metadata: dict

    def to_radiance(self, dn=None, *, clip_negative=False):
        """Invert the sensor's mean response: DN back to scene radiance (relative to full scale).

        Parameters
        ----------
        dn : ndarray, optional
            DN image (or float image in DN, e.g. a restoration) taken with this capture's sensor and
            exposure; default this capture's :attr:`dn`.
        clip_negative : bool, optional
            Clip negative values (noise below the bias) to 0.

        Returns
        -------
        ndarray of float32, shape of ``dn``
            ``(dn - bias - dark / gain) * gain / (QE * photons_per_unit)``.
        """
        sensor = self.metadata["sensor"]
        dark_dn = sensor["dark_current_e_per_s"] * self.metadata["exposure_s"] / sensor["gain_e_per_dn"]
        scale = sensor["gain_e_per_dn"] / (sensor["quantum_efficiency"] * self.photons_per_unit)
        values = self.dn if dn is None else dn
        radiance = (np.asarray(values, dtype=np.float32) - np.float32(sensor["bias_dn"] + dark_dn)) * np.float32(scale)
        return np.maximum(radiance, 0, out=radiance) if clip_negative else radiance

    @property
    def expected_dn(self):
        """Noise-free expected DN (before full-well clipping, PRNU and quantisation), float32."""
        sensor = SensorParams(**{k: v for k, v in self.metadata["sensor"].items()})
        electrons = self.irradiance * np.float32(self.photons_per_unit * sensor.quantum_efficiency)
        dark = sensor.dark_current_e_per_s * self.metadata["exposure_s"]
        return (electrons + np.float32(dark)) / np.float32(sensor.gain_e_per_dn) + np.float32(sensor.bias_dn)


def _layer_region(bbox, psf, shape):
    origin_r, origin_c = _integer_origin(psf)
    rows = (max(0, bbox[0] - origin_r), min(shape[0], bbox[1] + psf.kernel.shape[0] - 1 - origin_r))
    cols = (max(0, bbox[2] - origin_c), min(shape[1], bbox[3] + psf.kernel.shape[1] - 1 - origin_c))
    if rows[0] >= rows[1] or cols[0] >= cols[1]:
        return None
    return rows, cols


def _kernel_summary(psf):
    return {"shape": list(psf.kernel.shape), "origin_rc": list(psf.origin_rc), "centroid_shift_px": list(psf.shift_px)}


def capture(scene, lens_path, *, optics=None, sensor=None, optics_sigma_px=0.5, fill_factor=1.0,
            full_scale_photons_per_s=DEFAULT_FULL_SCALE_PHOTONS_PER_S, reference_positions=None, noise=True,
            rng=None, workers=None, progress=False):
    """Simulate a capture of a layered scene through a lens path.

    Parameters
    ----------
    scene : Scene
        Background and moving layers (radiance relative to full scale).
    lens_path : LensPath
        The lens path over the exposure (ideal or simulated).
    optics : Optics, optional
        Lens-to-image geometry (default ``Optics()``: 0.178 px/position).
    sensor : SensorParams, optional
        CCD parameters (default ``SensorParams()``).
    optics_sigma_px : float, optional
        Gaussian optics blur (px, default 0.5).
    fill_factor : float, optional
        Pixel aperture width (px, default 1).
    full_scale_photons_per_s : float, optional
        Photons per pixel per second at radiance 1.
    reference_positions : tuple of float, optional
        Lens position of the stationary reference image (default the centre 2048, 2048): kernels are
        expressed relative to it, so the capture carries the global shift of lens motion.
    noise : bool, optional
        Apply the CCD noise (default True); False quantises the expected value, without any noise or PRNU.
    rng : int or numpy.random.Generator, optional
        Randomness of the sensor noise.
    workers : int, optional
        FFT threads (default all cores).
    progress : bool, optional
        Show a tqdm progress bar on stderr.

    Returns
    -------
    CaptureResult
    """
    from lensmotion.scenes import Scene

    if not isinstance(scene, Scene):
        raise ValueError(f"scene must be a Scene, got {type(scene).__name__}")
    if not isinstance(lens_path, LensPath):
        raise ValueError(f"lens_path must be a LensPath, got {type(lens_path).__name__}")
    if not (math.isfinite(full_scale_photons_per_s) and full_scale_photons_per_s > 0):
        raise ValueError(f"full_scale_photons_per_s must be positive, got {full_scale_photons_per_s!r}")
    if not (math.isfinite(optics_sigma_px) and optics_sigma_px >= 0):
        raise ValueError(f"optics_sigma_px must be a finite number >= 0, got {optics_sigma_px!r}")
    optics = optics or units.Optics()
    sensor = sensor or SensorParams()
    workers = workers or _default_workers()
    rng = resolve_seed(rng)
    seed_info = recordable_seed(rng) if recordable_seed(rng) is not None else "Generator"
    generator = np.random.default_rng(rng)
    started = time.perf_counter()
    steps = ["background"] + [layer.name for layer in scene.layers] + ["optics", "sensor"]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(steps), desc="capture", unit="step", leave=False)

    def kernel_for(velocity):
        times_s, positions = lens_path.dense(optics, velocity)
        return path_psf(times_s, positions, velocity, optics=optics, reference_positions=reference_positions)

    kernels = {"background": kernel_for((0.0, 0.0))}
    image = apply_psf(scene.background.astype(np.float32), kernels["background"], workers=workers)
    if bar:
        bar.update()
    for layer in scene.layers:
        psf = kernel_for(layer.velocity_px_per_s)
        kernels[layer.name] = psf
        bbox = layer.bounding_box
        region = _layer_region(bbox, psf, scene.shape) if bbox is not None else None
        if region is not None:
            rows, cols = region
            alpha = layer.alpha.astype(np.float32)
            premultiplied = (layer.alpha * layer.image).astype(np.float32)
            blurred_colour = _blur_region(premultiplied, psf, rows, cols, "constant", workers)
            blurred_alpha = _blur_region(alpha, psf, rows, cols, "constant", workers)
            np.clip(blurred_alpha, 0, 1, out=blurred_alpha)
            target = image[rows[0]:rows[1], cols[0]:cols[1]]
            target *= 1 - blurred_alpha
            target += np.maximum(blurred_colour, 0)
        if bar:
            bar.update()
    np.maximum(image, 0, out=image)
    taps = optics_kernel(optics_sigma_px, fill_factor)
    if taps.size > 1:
        taps32 = taps.astype(np.float32)
        scipy.ndimage.convolve1d(image, taps32, axis=0, mode="reflect", output=image)
        scipy.ndimage.convolve1d(image, taps32, axis=1, mode="reflect", output=image)
    if bar:
        bar.update()
    photons_per_unit = full_scale_photons_per_s * lens_path.exposure_s
    photons = image * np.float32(photons_per_unit)
    if noise:
        dn = expose(photons, lens_path.exposure_s, sensor, rng=generator, prnu=prnu_pattern(image.shape, sensor))
    else:
        electrons = photons * np.float32(sensor.quantum_efficiency)
        electrons += np.float32(sensor.dark_current_e_per_s * lens_path.exposure_s)
        from lensmotion.sensor import electrons_to_dn

        dn = electrons_to_dn(electrons, sensor)
    if bar:
        bar.update()
        bar.close()
    metadata = {
        "kind": "lensmotion-capture",
        "scene": scene.describe(),
        "lens_path": lens_path.summary(),
        "exposure_s": lens_path.exposure_s,
        "optics": optics.to_dict(),
        "sensor": sensor.to_dict(),
        "optics_sigma_px": optics_sigma_px,
        "fill_factor": fill_factor,
        "full_scale_photons_per_s": full_scale_photons_per_s,
        "photons_per_unit": photons_per_unit,
        "reference_positions": list(reference_positions or (units.CENTRE_POSITION, units.CENTRE_POSITION)),
        "noise": bool(noise),
        "seed": seed_info if not isinstance(seed_info, np.integer) else int(seed_info),
        "kernels": {name: _kernel_summary(psf) for name, psf in kernels.items()},
        "shape": list(scene.shape),
        "elapsed_s": time.perf_counter() - started,
    }
    return CaptureResult(dn, image, kernels, float(photons_per_unit), metadata)


def capture_program(scene, program, *, path_source="ideal", rng=None, rate_hz=20_000, **kwargs):
    """Simulate a capture through a motion program's lens path.

    Parameters
    ----------
    scene : Scene
    program : MotionProgram
    path_source : {'ideal', 'hil'}, optional
        Ideal commanded path or the firmware-in-the-loop simulated true path.
    rng : int or numpy.random.Generator, optional
        Randomness of the lens simulation ('hil') and of the sensor noise: a seed serves both (each starts
        its own generator from it), a Generator is drawn from by both in turn; default a fresh seed, recorded.
    rate_hz : float, optional
        Sampling rate of the ideal path.
    **kwargs
        Passed to :func:`capture`.

    Returns
    -------
    CaptureResult
    """
    rng = resolve_seed(rng)
    lens_path = lens_path_from_program(program, path_source=path_source, rng=rng, rate_hz=rate_hz)
    return capture(scene, lens_path, rng=rng, **kwargs)
