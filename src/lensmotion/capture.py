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
import scipy.signal
from scipy.special import ndtr

from lensmotion import units
from lensmotion.filters import filter_columns, filter_rows_block, source_index
from lensmotion.psf import PathPSF, path_psf
from lensmotion.seeding import recordable_seed, resolve_seed
from lensmotion.sensor import SensorParams, electrons_to_dn, expose, noise_engine, prnu_pattern
from lensmotion.threads import cpu_count, run_blocks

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


def _window_bounds(psf, rows, cols):
    """The input window ``((r0, r1), (c0, c1))`` that the output ``rows`` x ``cols`` of a blur by ``psf`` reads."""
    origin_r, origin_c = _integer_origin(psf)
    kernel_rows, kernel_cols = psf.kernel.shape
    return ((rows[0] + origin_r - (kernel_rows - 1), rows[1] + origin_r),
            (cols[0] + origin_c - (kernel_cols - 1), cols[1] + origin_c))


def _inner_run(index):
    """``(first, count)`` of the longest stretch where ``index`` counts up by one, or ``(0, 0)``."""
    steps = np.flatnonzero(np.diff(index) != 1) + 1
    bounds = np.concatenate([[0], steps, [index.size]])
    lengths = np.diff(bounds)
    best = int(np.argmax(lengths))
    if index[bounds[best]] < 0:
        return 0, 0
    return int(bounds[best]), int(lengths[best])


class _Window:
    """The window ``array[rows[0]:rows[1], cols[0]:cols[1]]``, pixels outside the frame filled by ``mode``.

    Rows of it are copied on demand (:meth:`copy_rows`), converted to the buffer's dtype on the way, so a window
    of a large frame never exists as a whole padded copy.
    """

    def __init__(self, array, rows, cols, mode):
        self.array = array
        self.shape = (rows[1] - rows[0], cols[1] - cols[0])
        self.row_index = source_index(rows[0], rows[1], array.shape[0], mode)
        self.col_index = source_index(cols[0], cols[1], array.shape[1], mode)
        if mode != "constant" and (rows[1] <= 0 or rows[0] >= array.shape[0] or cols[1] <= 0
                                   or cols[0] >= array.shape[1]):
            raise ValueError("the kernel shifts the output window entirely outside the frame")
        first, count = _inner_run(self.col_index)
        self.inner = (first, first + count, int(self.col_index[first]) if count else 0)
        self.edges = np.concatenate([np.arange(first), np.arange(first + count, self.shape[1])]).astype(np.intp)

    def copy_rows(self, start, stop, out):
        """Write window rows ``start..stop - 1`` into ``out[:, :cols]`` (``out`` zeroed beyond them by the caller)."""
        index = self.row_index[start:stop]
        valid = index >= 0
        if not np.any(valid):
            out[:, :self.shape[1]] = 0
            return
        if valid.all() and np.all(np.diff(index) == 1):
            source = self.array[index[0]:index[-1] + 1]
        else:
            source = self.array[np.where(valid, index, 0)]
        first, stop_col, source_col = self.inner
        out[:, first:stop_col] = source[:, source_col:source_col + stop_col - first]
        if self.edges.size:
            columns = self.col_index[self.edges]
            inside = columns >= 0
            out[:, self.edges[inside]] = source[:, columns[inside]]
            out[:, self.edges[~inside]] = 0
        if not np.all(valid):
            out[~valid, :self.shape[1]] = 0

    def materialise(self, dtype):
        """The whole window as one array of ``dtype``."""
        out = np.empty(self.shape, dtype=dtype)
        self.copy_rows(0, self.shape[0], out)
        return out


def _valid_lines(window, kernel, dtype, workers, finish=None):
    """Valid convolution of a :class:`_Window` with a kernel of few rows: per block of output lines, real FFTs along
    axis 1 only, the rows' spectra times the kernel rows' spectra summed, one inverse; blocks run on threads.

    ``finish(start, stop, lines)``, when given, is called in the worker with each finished block of output lines
    (already stored in the result) so further row-local work happens while the block is in cache.
    """
    kernel_rows, kernel_cols = kernel.shape
    out_rows = window.shape[0] - kernel_rows + 1
    out_cols = window.shape[1] - kernel_cols + 1
    length = scipy.fft.next_fast_len(window.shape[1], real=True)
    spectra = scipy.fft.rfft(kernel.astype(dtype), n=length, axis=1)
    out = np.empty((out_rows, out_cols), dtype=dtype)
    starts = range(0, out_rows, _BLOCK_LINES)

    def block(index):
        start = starts[index]
        stop = min(out_rows, start + _BLOCK_LINES)
        lines = np.zeros((stop - start + kernel_rows - 1, length), dtype=dtype)
        window.copy_rows(start, stop + kernel_rows - 1, lines)
        source = scipy.fft.rfft(lines, axis=1, workers=1)
        total = source[kernel_rows - 1:kernel_rows - 1 + stop - start] * spectra[0]
        for j in range(1, kernel_rows):
            total += source[kernel_rows - 1 - j:kernel_rows - 1 - j + stop - start] * spectra[j]
        out[start:stop] = scipy.fft.irfft(total, n=length, axis=1, workers=1)[:, kernel_cols - 1:window.shape[1]]
        if finish is not None:
            finish(start, stop, out[start:stop])

    run_blocks(block, len(starts), workers)
    return out


def _blur_region(array, psf, rows, cols, boundary, workers, dtype=np.float32, finish=None):
    """The blurred image over output ``rows`` x ``cols``: ``out[p] = sum_j k[j] array[p + origin - j]``, in ``dtype``.

    ``finish`` (kernels of few rows only; see :func:`_valid_lines`) sees each block of output rows as it is done.
    """
    kernel = psf.kernel
    kernel_rows, kernel_cols = kernel.shape
    window_rows, window_cols = _window_bounds(psf, rows, cols)
    if kernel_rows <= _FEW_LINES and kernel_rows <= kernel_cols and kernel_cols > 1:
        return _valid_lines(_Window(array, window_rows, window_cols, boundary), kernel, dtype, workers, finish)
    if kernel_rows > 1 and kernel_cols <= _FEW_LINES:
        lines = _valid_lines(_Window(array.T, window_cols, window_rows, boundary), kernel.T, dtype, workers)
        out = np.ascontiguousarray(lines.T)
    else:
        window = _Window(array, window_rows, window_cols, boundary).materialise(dtype)
        if kernel_rows == 1 and kernel_cols == 1:
            out = window * window.dtype.type(kernel[0, 0])
        else:
            out = scipy.signal.fftconvolve(window, kernel.astype(dtype), mode="valid")
    if finish is not None:
        finish(0, out.shape[0], out)
    return out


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
        Threads (default all cores): blocks of output rows are blurred in parallel.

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
    workers = workers or cpu_count()
    return _blur_region(image, psf, (0, image.shape[0]), (0, image.shape[1]), boundary, workers, dtype)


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


def _blur_layer(layer, psf, region, workers):
    """The layer's blurred premultiplied colour and blurred matte (clipped to [0, 1]) over output ``region``.

    Only the window the kernel reads is touched: the premultiplied colour is formed there (in float64, stored as
    float32), the matte is converted block by block as it is read.
    """
    rows, cols = region
    window_rows, window_cols = _window_bounds(psf, rows, cols)
    top, bottom = max(0, window_rows[0]), min(layer.alpha.shape[0], window_rows[1])
    left, right = max(0, window_cols[0]), min(layer.alpha.shape[1], window_cols[1])
    if top >= bottom or left >= right:
        empty = np.zeros((rows[1] - rows[0], cols[1] - cols[0]), dtype=np.float32)
        return empty, empty
    # Zero outside the frame is zero outside this crop of it: blurring the crop, output region shifted alike, is
    # blurring the frame.
    premultiplied = np.empty((bottom - top, right - left), dtype=np.float32)
    np.multiply(layer.alpha[top:bottom, left:right], layer.image[top:bottom, left:right], out=premultiplied,
                casting="same_kind")
    shifted = ((rows[0] - top, rows[1] - top), (cols[0] - left, cols[1] - left))
    colour = _blur_region(premultiplied, psf, *shifted, "constant", workers)
    alpha = _blur_region(layer.alpha, psf, rows, cols, "constant", workers)
    np.clip(alpha, 0, 1, out=alpha)
    return colour, alpha


def _kernel_summary(psf):
    return {"shape": list(psf.kernel.shape), "origin_rc": list(psf.origin_rc), "centroid_shift_px": list(psf.shift_px)}


def capture(scene, lens_path, *, optics=None, sensor=None, optics_sigma_px=0.5, fill_factor=1.0,
            full_scale_photons_per_s=DEFAULT_FULL_SCALE_PHOTONS_PER_S, reference_positions=None, noise=True,
            rng=None, workers=None, progress=False, device=None):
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
        Threads (default all cores): the blurs, the optics and the sensor noise work on blocks of rows in
        parallel. The result does not depend on it.
    progress : bool, optional
        Show a tqdm progress bar on stderr.
    device : {None, 'cpu', 'cuda'}, optional
        ``'cuda'``: blur, compositing, optics and noise on a CUDA device through CuPy
        (:mod:`lensmotion.gpu_capture`; optional, never required). Its noise comes from CuPy's generator, so a
        seed gives other frames than on the CPU (default, ``None`` or ``'cpu'``), with the same statistics.

    Returns
    -------
    CaptureResult

    Raises
    ------
    RuntimeError
        ``device='cuda'`` without CuPy or a CUDA device (the message says which).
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
    from lensmotion import gpu

    if device not in (None, *gpu.DEVICES):
        raise ValueError(f"unknown device {device!r}; choose None, {', '.join(map(repr, gpu.DEVICES))}")
    on_device = device == "cuda"
    if on_device:
        gpu.array_module(device)  # fails now, saying why, rather than after the kernels
    optics = optics or units.Optics()
    sensor = sensor or SensorParams()
    workers = workers or cpu_count()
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
    for layer in scene.layers:
        kernels[layer.name] = kernel_for(layer.velocity_px_per_s)
    taps = optics_kernel(optics_sigma_px, fill_factor)
    photons_per_unit = full_scale_photons_per_s * lens_path.exposure_s
    if on_device:
        from lensmotion import gpu_capture

        on_gpu = gpu_capture.render_on_device(scene, kernels, taps, device="cuda")
        image = on_gpu.get()
        if bar:
            bar.update(len(steps) - 1)
    else:
        image = _render(scene, kernels, taps, workers, bar)
    if not noise:
        electrons = image * np.float32(photons_per_unit * sensor.quantum_efficiency)
        electrons += np.float32(sensor.dark_current_e_per_s * lens_path.exposure_s)
        dn, engine = electrons_to_dn(electrons, sensor), None
    elif on_device:
        dn = gpu_capture.expose_on_device(on_gpu, lens_path.exposure_s, sensor, photons_per_unit,
                                          prnu_pattern(scene.shape, sensor), int(generator.integers(0, 2**32)),
                                          device="cuda")
        engine = "cuda (CuPy RandomState)"
    else:
        dn = expose(image, lens_path.exposure_s, sensor, rng=generator, prnu=prnu_pattern(scene.shape, sensor),
                    workers=workers, photons_per_unit=photons_per_unit)
        engine = noise_engine()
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
        "sensor_engine": engine,
        "seed": seed_info if not isinstance(seed_info, np.integer) else int(seed_info),
        "kernels": {name: _kernel_summary(psf) for name, psf in kernels.items()},
        "shape": list(scene.shape),
        "elapsed_s": time.perf_counter() - started,
    }
    if on_device:
        metadata["device"] = "cuda"
    return CaptureResult(dn, image, kernels, float(photons_per_unit), metadata)


def _render(scene, kernels, taps, workers, bar):
    """The irradiance on the CPU (float32): layers blurred over their region, composited into the blurred
    background block by block of rows, clipped at 0, then the optics (x within the blocks, y after)."""
    shape = scene.shape
    # The moving layers first, each blurred over its matte's bounding box grown by its kernel only (premultiplied
    # colour and matte, float32); they are composited into each block of background rows as soon as it is blurred.
    overlays = []
    for layer in scene.layers:
        psf = kernels[layer.name]
        bbox = layer.bounding_box
        region = _layer_region(bbox, psf, shape) if bbox is not None else None
        if region is not None:
            overlays.append((region, *_blur_layer(layer, psf, region, workers)))
        if bar:
            bar.update()

    def composite_rows(start, stop, lines):
        """Layers over the blurred background in rows ``start..stop - 1``, clipped at 0, then optics along x."""
        for (rows, cols), colour, alpha in overlays:
            top, bottom = max(start, rows[0]), min(stop, rows[1])
            if top < bottom:
                target = lines[top - start:bottom - start, cols[0]:cols[1]]
                target *= 1 - alpha[top - rows[0]:bottom - rows[0]]
                target += np.maximum(colour[top - rows[0]:bottom - rows[0]], 0)
        np.maximum(lines, 0, out=lines)
        if taps.size > 1:
            filter_rows_block(lines, taps, lines)

    image = _blur_region(scene.background, kernels["background"], (0, shape[0]), (0, shape[1]), "reflect", workers,
                         np.float32, composite_rows)
    if bar:
        bar.update()
    if taps.size > 1:
        image = filter_columns(image, taps, workers=workers)
    if bar:
        bar.update()
    return image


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
