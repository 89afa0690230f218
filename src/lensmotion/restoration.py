"""Deconvolution of lens-motion blur: Richardson-Lucy (plain, accelerated, total-variation) and Wiener.

The paper (section 5) deblurs its captures with Richardson-Lucy. This module reproduces
``skimage.restoration.richardson_lucy`` (same signature style and dtype policy) and adds what
full-sensor captures need:

* **Boundaries that do not ring.** The blur is evaluated on an FFT grid that is larger than the
  image, so the circular wrap of the FFT never touches the image. ``boundary`` selects how the
  region outside the image is modelled:

  - ``"valid"`` (default of the Richardson-Lucy functions): the non-circulant model of Bertero
    and Boccacci: the observed image is the *valid* part of the blur of an unknown, larger scene
    (the image grown by the PSF support). The data term covers the observed pixels only and the
    update is divided by ``H^T 1`` (the sensitivity of each scene pixel), so the scene outside the
    image is estimated, not assumed. This is the only model that is exact for a real capture, and
    the one-sided 1/sqrt motion PSF needs it most: mirroring a blurred image is not the blur of a
    mirrored scene when the PSF is asymmetric.
  - ``"reflect"`` (default of :func:`wiener`): the data are extended by symmetric (mirror) padding
    of at least the PSF length on every blurred axis, and the deconvolution runs on the padded
    grid; the circular seam lies in the padding, further from the image than the PSF reaches in
    one iteration. Exact for symmetric PSFs and mirror-symmetric scenes; otherwise a residual error
    about the PSF length wide remains at the edges (much smaller than circulant ringing).
  - ``"zero"``: the scene is zero outside the image: the model of ``scipy.signal.convolve(...,
    mode="same")`` that scikit-image uses.
  - ``"periodic"``: the image itself is one period (circulant blur, no padding).

* **A fast path for 1D PSFs** (shape ``(1, L)``, ``(L,)`` or ``(L, 1)``): rows are independent
  problems, so only real FFTs along the motion axis are taken (ducc0, scipy.fft if ducc0 is
  absent), row block by row block so that the working set stays in cache, with a precomputed
  transfer function, preallocated buffers, float32 throughout and an FFT length that has only small
  prime factors and a row pitch away from multiples of 4 KiB. A vertical PSF is handled by
  transposing the image once.

* **Running sums for PSFs made of rectangles** (``engine='boxes'``, chosen by ``'auto'`` where it is cheaper): a
  box, a '+' or a lens path of constant-velocity segments is a sum of a few weighted rectangles
  (:mod:`lensmotion.boxes`), and the native kernel (native/src/lensrl.c, :mod:`lensmotion.native_rl`) blurs with
  them in a few reads per pixel whatever their size, fused with the ratio and the update of each iteration.
  Exact by default; ``psf_tolerance`` admits an approximation whose L1 error is bounded and reported.

* **Recursive filters for smooth 1D PSFs** (``engine='exponentials'``, chosen by ``'auto'`` where it fits): a PSF that
  is a smooth function of the tap index, such as 1/sqrt, is written as a sum of K truncated exponentials
  (:mod:`lensmotion.expsum`), each an exact first-order recursion, so that a blur costs O(K) a pixel whatever the
  length (native/src/lensexp.c), one fused native call per row band and iteration. The fit's largest relative tap
  error bounds the blur's relative error pixel by pixel and is reported.

Dtype policy (as scikit-image's ``_supported_float_type``): float16 and float32 images are processed
and returned as float32, float64 as float64, integer and boolean images as float64. The PSF is cast
to the image's working type.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

try:
    import ducc0.fft as _ducc_fft
except ImportError:  # pragma: no cover - exercised only where ducc0 is not installed
    _ducc_fft = None
import scipy.fft

from lensmotion import boxes as _boxes
from lensmotion import expsum as _expsum
from lensmotion import native_rl

__all__ = ["BOUNDARIES", "DEFAULT_DISCREPANCY", "ENGINES", "EXPONENTIAL_TOLERANCE", "METHODS", "STOPS", "NoiseModel", "Restoration",
           "choose_engine", "deconvolve", "fft_length", "richardson_lucy", "richardson_lucy_reference",
           "richardson_lucy_tv", "wiener", "working_dtype"]

#: Boundary models accepted by the deconvolution functions.
BOUNDARIES = ("reflect", "valid", "zero", "periodic")
#: Methods of :func:`deconvolve`: Richardson-Lucy, TV-regularised Richardson-Lucy, Wiener.
METHODS = ("rl", "tv", "wiener")
#: When the iterative methods stop: after ``num_iter`` (or ``tol``), or by the discrepancy principle.
STOPS = ("iterations", "discrepancy")
#: Default target of ``chi^2 / M`` for ``stop='discrepancy'``. Morozov's classical 1 (the value the true scene
#: gives) stops Richardson-Lucy early: its estimate fits part of the noise before its PSNR peaks (it has many
#: effective degrees of freedom). On simulated captures of the head scene (d = 250..1200 positions, 300-500 ms,
#: accelerated) the PSNR peak lay at chi^2 / M = 0.64-0.81, and stopping at 0.65 came within 0.1 dB of it; on the
#: bar scene (sparse, sharp edges) the peak lies lower (0.42-0.61) and 0.65 stopped 0.04-1.0 dB short
#: (docs/performance.md).
DEFAULT_DISCREPANCY = 0.65
#: How the blur is evaluated: chosen per problem, FFTs, running sums over the PSF's rectangles (native), or
#: recursive filters of a sum of truncated exponentials (native, 1D).
ENGINES = ("auto", "fft", "boxes", "exponentials")
#: Largest relative tap error ``max_i |h~_i - h_i| / h_i`` at which ``engine='auto'`` takes an exponential sum (the
#: blur of a non-negative image is then within this relative error pixel by pixel; the float32 FFT path's RL result
#: differs from the float64 reference by about 1e-5 on the suite's tile).
EXPONENTIAL_TOLERANCE = _expsum.DEFAULT_TOLERANCE
#: PSF lengths for which ``'auto'`` tries the fit (a fit of a longer PSF takes seconds; a short one is cheap by FFT).
_EXP_AUTO_LENGTHS = (16, 512)
#: Largest running-sum cost (reads per pixel per blur, :meth:`lensmotion.boxes.BoxKernel.cost_per_pixel`) for which
#: ``engine='auto'`` prefers the rectangles to FFTs, for 1D and 2D PSFs. Measured on the 2-core development machine
#: at 3248x4872 (float32, 2 threads, ms per iteration): the running sums took 33 ms at cost 5, and about 2.3 ms (1D)
#: or 3.4 ms (2D) more per unit of cost; the FFT path took 61-74 ms (1D, row FFTs) and 252-286 ms (2D). The
#: break-even lies near cost 25 (1D) and 75 (2D); the limits stay below it.
_BOX_COST_LIMIT = {1: 20.0, 2: 64.0}

#: Rows per block of the 1D fast path: 16 rows of about 5000 floats keep the block's real and
#: complex buffers (about 0.6 MB) inside a Zen 4 core's 1 MB L2 cache.
_ROWS_PER_BLOCK = 16
#: Guard against division by a vanishing blurred estimate (the value scikit-image adds).
_DIVISION_EPS = 1e-12


def working_dtype(dtype):
    """Return the floating type images of ``dtype`` are processed in (scikit-image's policy).

    Parameters
    ----------
    dtype : numpy dtype
        Input image dtype.

    Returns
    -------
    numpy dtype
        float32 for float16/float32 input, float64 for float64, integer and boolean input.
    """
    dtype = np.dtype(dtype)
    if dtype in (np.float16, np.float32):
        return np.dtype(np.float32)
    if dtype == np.float64:
        return np.dtype(np.float64)
    if dtype.kind in "iub":
        return np.dtype(np.float64)
    raise ValueError(f"unsupported image dtype {dtype}; use a real integer or floating type")


def fft_length(minimum):
    """Return the smallest FFT length >= ``minimum`` that is cheap and cache friendly.

    The length has no prime factor above 7 (4872 and 3248 both contain 29) and neither the real row
    (``4 * n`` bytes in float32) nor the half-spectrum row (``4 * (n + 2)`` bytes) is a multiple of
    4 KiB, which would make rows alias in the cache.

    Parameters
    ----------
    minimum : int
        Required length.

    Returns
    -------
    int
    """
    minimum = int(minimum)
    if minimum < 1:
        raise ValueError(f"FFT length must be positive, got {minimum}")
    n = minimum
    while True:
        if n % 2 == 0 and n % 1024 != 0 and (n + 2) % 1024 != 0 and _is_7_smooth(n):
            return n
        if n < 16 and _is_7_smooth(n):
            return n
        n += 1


def _is_7_smooth(n):
    for prime in (2, 3, 5, 7):
        while n % prime == 0:
            n //= prime
    return n == 1


def _check_image(image):
    image = np.asarray(image)
    if image.ndim not in (2, 3):
        raise ValueError(f"image must be 2D (M, N) or 3D (P, M, N), got shape {image.shape}")
    if min(image.shape) < 1:
        raise ValueError(f"image has an empty axis: shape {image.shape}")
    float_type = working_dtype(image.dtype)
    image = image.astype(float_type, copy=False)
    # One reduction and no temporary in the common case: a NaN or an infinity makes the float64 sum non-finite;
    # only then (or for finite values so large that their sum overflows) is every pixel checked.
    if not math.isfinite(float(np.sum(image, dtype=np.float64))) and not np.all(np.isfinite(image)):
        raise ValueError("image contains NaN or infinite values")
    return image, float_type


def _check_psf(psf, float_type, flux_preserving):
    psf = np.asarray(psf, dtype=np.float64)
    if psf.ndim == 1:
        psf = psf[np.newaxis, :]
    if psf.ndim != 2 or psf.size == 0:
        raise ValueError(f"psf must be 1D (L,) or 2D (K, L), got shape {psf.shape}")
    if not np.all(np.isfinite(psf)):
        raise ValueError("psf contains NaN or infinite values")
    if np.any(psf < 0):
        raise ValueError("psf has negative entries; a blur kernel must be non-negative")
    total = psf.sum()
    if total <= 0:
        raise ValueError("psf sums to zero")
    if flux_preserving:
        psf = psf / total
    return psf.astype(float_type)


def _check_boundary(boundary, allowed=BOUNDARIES):
    if boundary not in allowed:
        raise ValueError(f"unknown boundary {boundary!r}; choose one of {', '.join(allowed)}")


def _workers(workers):
    if workers is None:
        return max(1, min(os.cpu_count() or 1, 8))
    workers = int(workers)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    return workers


def native_length(minimum):
    """The row length of a native engine's grid: ``minimum`` rounded up to whole 64-byte lines of float32.

    A multiple of 1024 floats (4 KiB) is skipped: rows that far apart would alias in the cache.

    Parameters
    ----------
    minimum : int
        Required length (pixels).

    Returns
    -------
    int
    """
    n = -(-int(minimum) // 16) * 16
    return n + 16 if n % 1024 == 0 else n


class _Axis:
    """Geometry of one blurred axis: image length, grid length, data region and estimate support.

    With ``tight`` (the native engines, which need no FFT and read zeros beyond the grid), a 'valid' or 'zero'
    problem's grid is the estimate's support and no more (``length + taps - 1`` pixels, rounded up by
    :func:`native_length`): the pixels an FFT grid adds beyond it never reach the data and stay zero.
    """

    def __init__(self, length, taps, boundary, tight=False):
        self.length = length
        self.taps = taps
        self.centre = (taps - 1) // 2
        if boundary == "periodic" or taps == 1:
            self.grid = length
            self.offset = 0
            self.support = (0, length)
        elif tight and boundary in ("valid", "zero"):
            self.offset = taps - 1 - self.centre
            self.grid = native_length(length + taps - 1)
            self.support = ((0, length + taps - 1) if boundary == "valid" else (self.offset, self.offset + length))
        else:
            self.grid = fft_length(length + 2 * taps)
            self.offset = taps
            if boundary == "valid":
                self.support = (self.offset + self.centre - taps + 1, self.offset + length + self.centre)
            else:
                self.support = (0, self.grid) if boundary == "reflect" else (self.offset, self.offset + length)

    @property
    def data(self):
        return slice(self.offset, self.offset + self.length)

    def pad_widths(self):
        return (self.offset, self.grid - self.length - self.offset)


def _kernel_on_grid(psf, axes, float_type):
    """Place ``psf`` on the FFT grid so that circular convolution equals scipy's ``mode='same'``."""
    grid = np.zeros(tuple(axis.grid for axis in axes), dtype=np.float64)
    index = np.ix_(*[(np.arange(axis.taps) - axis.centre) % axis.grid for axis in axes])
    np.add.at(grid, index, psf.astype(np.float64))
    return grid


class _Fft:
    """Real FFTs along the trailing ``ndim`` axes with ducc0 (or scipy.fft), writing into given buffers."""

    def __init__(self, grid_shape, threads):
        self.grid_shape = tuple(grid_shape)
        self.axes = tuple(range(-len(grid_shape), 0))
        self.threads = threads

    def forward(self, real, out):
        if _ducc_fft is not None:
            return _ducc_fft.r2c(real, axes=self.axes, forward=True, out=out, nthreads=self.threads)
        out[...] = scipy.fft.rfftn(real, axes=self.axes, workers=self.threads)
        return out

    def inverse(self, spectrum, out):
        if _ducc_fft is not None:
            return _ducc_fft.c2r(spectrum, axes=self.axes, lastsize=self.grid_shape[-1], forward=False,
                                 inorm=2, out=out, nthreads=self.threads)
        out[...] = scipy.fft.irfftn(spectrum, s=self.grid_shape, axes=self.axes, workers=self.threads)
        return out

    def spectrum_shape(self, leading):
        return tuple(leading) + self.grid_shape[:-1] + (self.grid_shape[-1] // 2 + 1,)


class _Problem:
    """A Richardson-Lucy problem on its FFT grid: padded data, transfer function, masks and buffers.

    ``items`` are independent sub-problems stacked on axis 0: image rows for a 1D PSF (grid shape
    ``(P,)``) or image planes for a 2D PSF (grid shape ``(Pm, Pn)``).
    """

    def __init__(self, stack, psf_grid_axes, psf, boundary, flux_preserving, float_type, workers, initial,
                 box_kernel=None, noise=None, exp_sum=None):
        self.boundary = boundary
        self.axes = psf_grid_axes
        self.float_type = float_type
        self.complex_type = np.complex64 if float_type == np.float32 else np.complex128
        self.grid_shape = tuple(axis.grid for axis in self.axes)
        self.items = stack.shape[0]
        self.one_d = len(self.axes) == 1
        self.workers = workers
        self.fft = _Fft(self.grid_shape, 1 if self.one_d else workers)
        self.box_kernel = box_kernel
        self.exp_sum = exp_sum
        self.ratio = None
        self.native_pointwise = box_kernel is None and float_type == np.float32 and native_rl.available()

        if exp_sum is not None:
            self.exp_centre = self.axes[0].centre
        elif box_kernel is None:
            kernel = _kernel_on_grid(psf, self.axes, float_type)
            transfer = self._transform(kernel)
            self.transfer = transfer
            self.transfer_conj = np.conj(transfer)
        else:
            self.box_forward = box_kernel.offsets()
            self.box_adjoint = box_kernel.offsets(adjoint=True)
            self.box_weights = box_kernel.weights.astype(np.float32)

        pad = [(0, 0)] + [axis.pad_widths() for axis in self.axes]
        mode = "symmetric" if boundary == "reflect" else "constant"
        self.data = np.pad(stack, pad, mode=mode) if any(sum(p) for p in pad) else np.array(stack, copy=True)
        self.masked = boundary in ("valid", "zero")
        self.data_region = tuple(axis.data for axis in self.axes)
        self.data_pixels = self.items * math.prod(axis.length for axis in self.axes)
        self.inverse_variance = None
        if noise is not None:
            observed = (slice(None),) + self.data_region
            self.inverse_variance = np.zeros_like(self.data)
            self.inverse_variance[observed] = noise.inverse_variance(self.data[observed])
            self.data_pixels = max(1, int(np.count_nonzero(self.inverse_variance)))
        support = tuple(slice(*axis.support) for axis in self.axes)

        self.inverse_norm = None
        self.uniform_norm_rows = None
        if self.masked and flux_preserving and box_kernel is not None:
            self.inverse_norm, self.uniform_norm_rows = self._box_inverse_sensitivity(support)
        elif self.masked:
            norm = self._sensitivity() if flux_preserving else np.ones(self.grid_shape, dtype=float_type)
            self.inverse_norm = _inverse_inside(norm, support, float_type)
            self.uniform_norm_rows = _uniform_rows(self.inverse_norm) if box_kernel is not None else None

        if initial is None:
            level = float(np.mean(stack, dtype=np.float64))
            start = max(level, np.finfo(float_type).tiny)
        else:
            start = float(initial)
            if not math.isfinite(start) or start <= 0:
                raise ValueError(f"initial estimate must be a positive finite value, got {initial!r}")
        if all(axis.support == (0, axis.grid) for axis in self.axes):
            self.estimate = np.full(self.data.shape, start, dtype=self.data.dtype)
        else:
            self.estimate = np.zeros(self.data.shape, dtype=self.data.dtype)
            self.estimate[(slice(None),) + support] = start
        self.previous = None
        self.gradient = None

    def _transform(self, kernel):
        """Transfer function of a grid-placed kernel, in the working precision on the iterations' FFT path."""
        spectrum = np.empty(self.fft.spectrum_shape(()), dtype=self.complex_type)
        self.fft.forward(kernel.astype(self.float_type), spectrum)
        return spectrum

    def _sensitivity(self):
        """``H^T 1_D``: how much of each grid pixel's light lands on observed pixels (working precision)."""
        indicator = np.zeros(self.grid_shape, dtype=self.float_type)
        indicator[self.data_region] = 1
        if self.exp_sum is not None:
            out = np.empty_like(indicator)
            native_rl.exp_blur(indicator.reshape(1, -1), out.reshape(1, -1), self.exp_sum.rates, self.exp_sum.weights,
                               self.exp_sum.length, self.exp_centre, adjoint=True)
            return out
        spectrum = np.empty(self.fft.spectrum_shape(()), dtype=self.complex_type)
        self.fft.forward(indicator, spectrum)
        spectrum *= self.transfer_conj
        out = np.empty_like(indicator)
        self.fft.inverse(spectrum, out)
        return out

    def _box_inverse_sensitivity(self, support):
        """``1 / H^T 1_D`` on the support (0 elsewhere) for a kernel of rectangles, and its uniform rows.

        The data indicator is separable, ``1_D = a b^T``, so each rectangle's blur of it is the outer product of
        the row counts and the column counts its window sees (prefix sums of ``a`` and ``b``): ``H^T 1_D = sum_r
        w_r u_r v_r^T``. Rows with the same counts (every interior row) are one row of the plane, computed once in
        float64 with its inverse, and the rows that share a value are known exactly (:func:`_uniform_rows` without
        comparing the plane). Of a 2D problem's run of uniform rows only the first is stored: the update passes
        read that row for the whole run (:func:`_box_iteration`), and the others stay zero, never written, so the
        set-up writes the edge rows only instead of a grid-sized copy.

        Returns
        -------
        inverse : ndarray, shape ``grid_shape``, float_type
            ``1 / H^T 1`` where stored (every row of a 1D problem; the rows outside the uniform run and its first
            row for a 2D one).
        uniform_rows : (int, int) or None
            As :func:`_uniform_rows`.
        """
        shape = (1,) + self.grid_shape if self.one_d else self.grid_shape
        data = ((slice(0, 1),) + self.data_region) if self.one_d else self.data_region
        inside = ((slice(0, 1),) + support) if self.one_d else support
        offsets = self.box_adjoint.astype(np.int64)
        counts = []
        for axis in range(2):
            indicator = np.zeros(shape[axis] + 1)
            indicator[data[axis].start + 1:data[axis].stop + 1] = 1
            prefix = np.cumsum(indicator)
            position = np.arange(shape[axis])[:, np.newaxis]
            start = np.clip(position + offsets[:, 2 * axis], 0, shape[axis])
            stop = np.clip(position + offsets[:, 2 * axis + 1], 0, shape[axis])
            counts.append(prefix[stop] - prefix[start])
        row_counts, column_counts = counts
        # rows outside the support see nothing (their inverse is 0 like the columns' outside it)
        row_counts[:inside[0].start] = 0
        row_counts[inside[0].stop:] = 0
        # Rows as byte strings: np.unique sorts those far faster than rows of floats (the order does not matter).
        row_counts = np.ascontiguousarray(row_counts)
        keys = row_counts.view(np.dtype((np.void, row_counts.itemsize * row_counts.shape[1]))).reshape(-1)
        _, first, index = np.unique(keys, return_index=True, return_inverse=True)
        distinct = row_counts[first]
        index = index.reshape(-1)
        rows = (distinct * self.box_weights.astype(np.float64)) @ column_counts.T
        inverse_rows = np.zeros(rows.shape, dtype=self.float_type)
        columns = inside[1]
        np.divide(1, rows[:, columns], out=inverse_rows[:, columns], where=rows[:, columns] > 1e-6)
        if self.one_d:
            return inverse_rows[index].reshape(self.grid_shape), None
        uniform = _uniform_runs(index)
        if uniform is None:
            return inverse_rows[index], None
        inverse = np.zeros(self.grid_shape, dtype=self.float_type)
        for start, stop in ((0, uniform[0] + 1), (uniform[1], self.grid_shape[0])):
            inverse[start:stop] = inverse_rows[index[start:stop]]
        return inverse, uniform

    def native_region(self, rows):
        """The data region ``(row0, row1, col0, col1)`` of a plane as the native kernel sees it.

        Parameters
        ----------
        rows : int
            Rows of the plane handed to the kernel: for a 1D PSF, stacked image rows, all observed (for a 2D PSF a
            plane is one grid plane and its data rows are fixed).

        Returns
        -------
        tuple of int
        """
        if self.one_d:
            return (0, rows, self.data_region[0].start, self.data_region[0].stop)
        return (self.data_region[0].start, self.data_region[0].stop, self.data_region[1].start,
                self.data_region[1].stop)

    def enable_acceleration(self):
        self.previous = self.estimate.copy()
        self.gradient = np.zeros(self.estimate.shape, dtype=self.estimate.dtype)

    def blocks(self):
        """Split the item axis into contiguous ranges, one list of blocks per worker."""
        step = _ROWS_PER_BLOCK if self.one_d else 1
        starts = list(range(0, self.items, step))
        blocks = [(start, min(start + step, self.items)) for start in starts]
        threads = self.workers if self.one_d else 1
        per_thread = math.ceil(len(blocks) / threads)
        return [blocks[i:i + per_thread] for i in range(0, len(blocks), per_thread)]

    def correction(self, estimate, spectrum, out):
        """Write ``H^T(y / H x)`` (masked and normalised as the boundary model needs) into ``out``.

        Returns the block's chi-square ``sum (y - H x)^2 / variance`` (0 without a noise model).
        """
        self.fft.forward(estimate, spectrum)
        spectrum *= self.transfer
        self.fft.inverse(spectrum, out)
        chi_square = 0.0
        if self.variance_block is not None:
            residual = np.subtract(self.data_block, out)
            np.square(residual, out=residual)
            chi_square = float(np.vdot(residual.ravel(), self.variance_block.ravel()))
        np.maximum(out, _DIVISION_EPS, out=out)
        np.divide(self.data_block, out, out=out)
        if self.masked:
            _zero_outside(out, self.data_region)
        self.fft.forward(out, spectrum)
        spectrum *= self.transfer_conj
        self.fft.inverse(spectrum, out)
        if self.inverse_norm is not None:
            out *= self.inverse_norm
        return chi_square


def _inverse_inside(norm, support, float_type):
    """``1 / norm`` on ``support`` where ``norm > 1e-6``, 0 elsewhere (``float_type``, the shape of ``norm``)."""
    inverse = np.zeros(norm.shape, dtype=float_type)
    inside = norm[support]
    np.divide(1, inside, out=inverse[support], where=inside > 1e-6)
    return inverse


def _uniform_runs(labels):
    """The longest run ``[r0, r1)`` around the middle of ``labels`` (one per row) with the middle row's label, or
    None when it is shorter than 3 rows (the rule of :func:`_uniform_rows`)."""
    if labels.size < 3:
        return None
    middle = labels.size // 2
    same = labels == labels[middle]
    r0 = middle - int(np.argmin(same[middle::-1])) + 1 if not same[:middle + 1].all() else 0
    r1 = middle + int(np.argmin(same[middle:])) if not same[middle:].all() else labels.size
    return (r0, r1) if r1 - r0 > 2 else None


def _uniform_rows(plane):
    """The longest run of rows ``[r0, r1)`` of a 2D plane around its middle row that all equal that row, or None.

    ``1 / H^T 1`` of a 2D problem is the same on every row whose kernel rows all land on data rows (it depends on
    the column only there): the update passes over those rows read one row of it instead of the plane.
    """
    if plane is None or plane.ndim != 2 or plane.shape[0] < 3:
        return None
    middle = plane.shape[0] // 2
    same = np.all(plane == plane[middle], axis=1)
    return _uniform_runs(np.where(same, 0, 1 + np.arange(plane.shape[0])))


def _zero_outside(array, region):
    """Zero ``array[:, ...]`` outside the trailing-axis slices ``region`` (in place)."""
    for axis, keep in enumerate(region, start=1):
        index = [slice(None)] * array.ndim
        index[axis] = slice(0, keep.start)
        array[tuple(index)] = 0
        index[axis] = slice(keep.stop, None)
        array[tuple(index)] = 0


def _run_worker_native(problem, blocks, alpha, want_change, regularized):
    """:func:`_run_worker` with the FFTs in ducc0 and every pointwise step in one native call per block and step.

    Each block is a set of rows (1D PSF) or one plane (2D PSF); its arrays are viewed as rows for the native
    kernel, which writes the ratio (with its chi-square) in place of ``H x`` and updates the estimate from
    ``H^T(ratio)`` with the Biggs-Andrews and change sums (:func:`lensmotion.native_rl.finish_rows`). The ratio is
    masked to the data for the masked models only; the change sums always cover the data.
    """
    sums = np.zeros(5)
    largest = max(stop - start for start, stop in blocks)
    real = np.empty((largest,) + problem.grid_shape, dtype=problem.float_type)
    spectrum = np.empty(problem.fft.spectrum_shape((largest,)), dtype=problem.complex_type)

    def rows_of(array):
        return None if array is None else array.reshape(-1, array.shape[-1])

    for start, stop in blocks:
        block = slice(start, stop)
        count = stop - start
        x = problem.estimate[block]
        out = real[:count]
        if problem.previous is not None:
            native_rl.extrapolate(x, problem.previous[block], alpha)
        flat = rows_of(out)
        region = problem.native_region(count)
        problem.fft.forward(x, spectrum[:count])
        spectrum[:count] *= problem.transfer
        problem.fft.inverse(spectrum[:count], out)
        variance = None if problem.inverse_variance is None else problem.inverse_variance[block]
        native_rl.finish_rows(native_rl.RATIO, flat, flat, data=rows_of(problem.data[block]),
                              inverse_variance=rows_of(variance), region=region if problem.masked else None,
                              eps=_DIVISION_EPS, sums=sums)
        problem.fft.forward(out, spectrum[:count])
        spectrum[:count] *= problem.transfer_conj
        problem.fft.inverse(spectrum[:count], out)
        native_rl.finish_rows(native_rl.UPDATE, flat, rows_of(x), inverse_norm=problem.inverse_norm,
                              factor=rows_of(None if regularized is None else regularized[block]),
                              gradient=rows_of(None if problem.gradient is None else problem.gradient[block]),
                              region=region, sums_change=want_change, sums=sums)
    return sums


def _run_worker(problem, blocks, alpha, want_change, regularized):
    """Apply one (accelerated) Richardson-Lucy step to ``blocks``; return partial sums."""
    sums = np.zeros(5)
    if not blocks:
        return sums
    if problem.native_pointwise:
        return _run_worker_native(problem, blocks, alpha, want_change, regularized)
    largest = max(stop - start for start, stop in blocks)
    real = np.empty((largest,) + problem.grid_shape, dtype=problem.float_type)
    spectrum = np.empty(problem.fft.spectrum_shape((largest,)), dtype=problem.complex_type)
    scratch = np.empty_like(real) if (problem.gradient is not None or want_change) else None
    view = _ProblemView(problem)
    for start, stop in blocks:
        rows = slice(start, stop)
        count = stop - start
        x = problem.estimate[rows]
        out = real[:count]
        if problem.gradient is not None and alpha > 0:
            step = scratch[:count]
            np.subtract(x, problem.previous[rows], out=step)
            problem.previous[rows] = x
            step *= alpha
            x += step
            np.maximum(x, 0, out=x)
        elif problem.gradient is not None:
            problem.previous[rows] = x
        view.data_block = problem.data[rows]
        view.variance_block = None if problem.inverse_variance is None else problem.inverse_variance[rows]
        sums[4] += view.correction(x, spectrum[:count], out)
        if regularized is not None:
            out *= regularized[rows]
        if problem.gradient is not None:
            grad = scratch[:count]
            np.subtract(out, 1, out=grad)
            grad *= x
            old = problem.gradient[rows]
            sums[0] += float(np.vdot(grad.ravel(), old.ravel()))
            sums[1] += float(np.vdot(old.ravel(), old.ravel()))
            old[...] = grad
        elif want_change:
            change = scratch[:count]
            np.subtract(out, 1, out=change)
            change *= x
        x *= out
        np.maximum(x, 0, out=x)
        if want_change:
            inner = (slice(None),) + problem.data_region
            sums[2] += float(np.sum(np.square(scratch[:count][inner], dtype=np.float64)))
            sums[3] += float(np.sum(np.square(x[inner], dtype=np.float64)))
    return sums


class _ProblemView:
    """A per-thread handle on a shared problem, carrying the thread's current data block."""

    def __init__(self, problem):
        self.__dict__.update(problem.__dict__)
        self.data_block = None
        self.variance_block = None

    correction = _Problem.correction


def _iterate(problem, num_iter, accelerate, tol, progress, tv_weight=None, discrepancy=None):
    """Run the iterations; return (iterations done, last relative change, last discrepancy).

    With ``discrepancy`` (a target for ``chi^2 / M``, the problem carrying its inverse variance), the iterations
    stop after the first one whose starting estimate fits the data to within the noise (Morozov's principle).
    """
    if accelerate:
        problem.enable_acceleration()
    native_engine = problem.box_kernel is not None or problem.exp_sum is not None
    groups = [None] * problem.workers if native_engine else problem.blocks()
    want_change = tol is not None
    alpha = 0.0
    relative_change = None
    fit = None
    done = 0
    pool = ThreadPoolExecutor(len(groups)) if len(groups) > 1 else None
    try:
        for iteration in range(num_iter):
            regularized = _tv_factor(problem, tv_weight) if tv_weight else None
            if problem.exp_sum is not None:
                sums = _exp_iteration(problem, alpha, want_change, regularized, pool)
            elif problem.box_kernel is not None:
                sums = _box_iteration(problem, alpha, want_change, regularized, pool)
            elif pool is None:
                sums = _run_worker(problem, groups[0], alpha, want_change, regularized)
            else:
                futures = [pool.submit(_run_worker, problem, group, alpha, want_change, regularized)
                           for group in groups]
                sums = sum(future.result() for future in futures)
            done = iteration + 1
            if accelerate:
                alpha = float(np.clip(sums[0] / sums[1], 0.0, 1.0)) if sums[1] > 0 else 0.0
            if want_change:
                relative_change = math.sqrt(sums[2] / sums[3]) if sums[3] > 0 else 0.0
            if discrepancy is not None:
                fit = float(sums[4] / problem.data_pixels)
            if progress is not None:
                progress(done, num_iter)
            if want_change and relative_change < tol:
                break
            if discrepancy is not None and fit <= discrepancy:
                break
    finally:
        if pool is not None:
            pool.shutdown()
    return done, relative_change, fit


def _over_bands(pool, task, bands):
    """``task(*band)`` for every band, on the pool where there is one; the sum of the results (None if they are)."""
    futures = [pool.submit(task, *band) for band in bands] if pool is not None else None
    results = [f.result() for f in futures] if futures is not None else [task(*band) for band in bands]
    return sum(results[1:], results[0]) if results and results[0] is not None else None


def _row_bands(problem):
    """``(plane, start, stop)`` row bands of the estimate, about two per thread and plane."""
    planes = problem.estimate.reshape((1,) + problem.estimate.shape) if problem.one_d else problem.estimate
    rows = planes.shape[1]
    count = max(1, min(rows, 2 * problem.workers))
    edges = np.linspace(0, rows, count + 1).round().astype(int)
    return [(plane, int(a), int(b)) for plane in range(planes.shape[0]) for a, b in zip(edges[:-1], edges[1:]) if b > a]


def _as_planes(problem, array):
    if array is None:
        return None
    return array.reshape((1,) + array.shape) if problem.one_d else array


def _box_iteration(problem, alpha, want_change, regularized, pool):
    """One (accelerated) Richardson-Lucy iteration with the native running-sum blur; return the partial sums.

    Three passes over row bands, each split among the threads: the Biggs-Andrews extrapolation (with acceleration),
    the ratio ``y / H x`` on the data, and the update ``x <- x * H^T(ratio) / H^T 1`` with its sums.
    """
    if problem.ratio is None:
        problem.ratio = np.empty_like(problem.estimate)
    estimate, ratio, data = (_as_planes(problem, a) for a in (problem.estimate, problem.ratio, problem.data))
    previous, gradient = _as_planes(problem, problem.previous), _as_planes(problem, problem.gradient)
    factor = _as_planes(problem, regularized)
    variance = _as_planes(problem, problem.inverse_variance)
    region = problem.native_region(estimate.shape[1])
    bands = _row_bands(problem)

    def run(task):
        return _over_bands(pool, task, bands)

    if previous is not None:
        def extrapolate(plane, start, stop):
            native_rl.extrapolate(estimate[plane, start:stop], previous[plane, start:stop], alpha)
        run(extrapolate)

    def ratio_pass(plane, start, stop):
        return native_rl.box_step(native_rl.RATIO, estimate[plane], ratio[plane], problem.box_forward,
                                  problem.box_weights, rows=(start, stop), data=data[plane],
                                  inverse_variance=None if variance is None else variance[plane], region=region,
                                  eps=_DIVISION_EPS)
    fit = run(ratio_pass)

    def update_rows(plane, start, stop, inverse_norm):
        return native_rl.box_step(
            native_rl.UPDATE, ratio[plane], estimate[plane], problem.box_adjoint, problem.box_weights,
            rows=(start, stop), inverse_norm=inverse_norm,
            factor=None if factor is None else factor[plane], gradient=None if gradient is None else gradient[plane],
            region=region, sums_change=want_change)

    def update_pass(plane, start, stop):
        uniform = problem.uniform_norm_rows
        if uniform is None:
            return update_rows(plane, start, stop, problem.inverse_norm)
        # the rows where 1 / H^T 1 is one row repeated read that row (in cache), the others the plane
        r0, r1 = max(start, min(stop, uniform[0])), min(stop, max(start, uniform[1]))
        pieces = [(start, r0, problem.inverse_norm), (r0, r1, problem.inverse_norm[uniform[0]]),
                  (r1, stop, problem.inverse_norm)]
        return sum(update_rows(plane, a, b, norm) for a, b, norm in pieces if b > a)
    sums = run(update_pass)
    sums[4] = fit[4]
    return sums


def _exp_iteration(problem, alpha, want_change, regularized, pool):
    """One (accelerated) Richardson-Lucy iteration with the native exponential-sum blur; return the sums.

    One fused native call per row band (two per thread): the extrapolation, ``H x``, the ratio, ``H^T(ratio)`` and
    the update with its sums, 8 rows at a time (:func:`lensmotion.native_rl.exp_step`).
    """
    region = problem.native_region(problem.estimate.shape[0])
    support = problem.axes[0].support
    terms = problem.exp_sum

    def step(plane, start, stop):
        return native_rl.exp_step(
            problem.estimate, problem.data, terms.rates, terms.weights, terms.length, problem.exp_centre,
            rows=(start, stop), region=region, support=support, previous=problem.previous, alpha=alpha,
            inverse_variance=problem.inverse_variance, inverse_norm=problem.inverse_norm, factor=regularized,
            gradient=problem.gradient, eps=_DIVISION_EPS, sums_change=want_change)

    return _over_bands(pool, step, _row_bands(problem))


def _tv_factor(problem, weight):
    """Dey et al. (2006) total-variation factor ``1 / (1 - weight * div(grad x / |grad x|))``.

    Evaluated on the image planes (both image axes, whatever the PSF), with forward differences for
    the gradient and backward differences for the divergence (its adjoint).
    """
    estimate = problem.image_view(problem.estimate)
    gradients = [np.diff(estimate, axis=axis, append=estimate.take([-1], axis=axis)) for axis in (-2, -1)]
    magnitude = np.sqrt(gradients[0] ** 2 + gradients[1] ** 2) + 1e-6 * max(float(estimate.mean()), 1e-12)
    divergence = np.zeros_like(estimate)
    for axis, gradient in zip((-2, -1), gradients):
        unit = gradient / magnitude
        divergence += np.diff(unit, axis=axis, prepend=np.zeros_like(unit.take([0], axis=axis)))
    denominator = 1.0 - weight * divergence
    factor = np.where(denominator > 0.1, 1.0 / np.maximum(denominator, 0.1), 10.0).astype(problem.float_type)
    return problem.stack_view(factor)


@dataclass(frozen=True)
class NoiseModel:
    """Variance of a pixel value in DN, for the discrepancy stopping rule (the CCD model of :mod:`lensmotion.sensor`).

    ``variance(y) = s / gain + read_noise^2 + (prnu * s)^2 + 1/12`` with ``s = max(y - offset, 0)`` in DN: shot noise
    of signal and dark current, read noise, the fixed PRNU pattern (which the blur model cannot explain) and
    quantisation.

    Attributes
    ----------
    gain_e_per_dn : float
        Electrons per DN.
    read_noise_dn : float
        Read noise (DN rms).
    offset_dn : float
        Level of zero signal (the bias, DN).
    prnu_sigma : float
        Relative rms of the pixel response non-uniformity.
    saturation_dn : float or None
        Values at or above this are clipped by the ADC: the model cannot explain them, so they are left out of the
        discrepancy (None: no clipping).
    """

    gain_e_per_dn: float
    read_noise_dn: float
    offset_dn: float = 0.0
    prnu_sigma: float = 0.0
    saturation_dn: object = None

    def __post_init__(self):
        if not (self.gain_e_per_dn > 0 and math.isfinite(self.gain_e_per_dn)):
            raise ValueError(f"gain_e_per_dn must be positive, got {self.gain_e_per_dn!r}")
        for name in ("read_noise_dn", "offset_dn", "prnu_sigma"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if self.saturation_dn is not None and not (self.saturation_dn > self.offset_dn):
            raise ValueError(f"saturation_dn must lie above offset_dn, got {self.saturation_dn!r}")

    @classmethod
    def from_sensor(cls, sensor):
        """The model of a capture's sensor (``metadata['sensor']`` of a lensmotion capture, or its sidecar).

        Parameters
        ----------
        sensor : dict
            ``gain_e_per_dn``, ``read_noise_e``, ``bias_dn`` and optionally ``prnu_sigma``.

        Raises
        ------
        ValueError
            If a field is missing or out of range.
        """
        try:
            gain = float(sensor["gain_e_per_dn"])
            bits = sensor.get("bits")
            return cls(gain, float(sensor["read_noise_e"]) / gain, float(sensor["bias_dn"]),
                       float(sensor.get("prnu_sigma", 0.0)), None if bits is None else float(2 ** int(bits) - 1))
        except (KeyError, TypeError) as error:
            raise ValueError(f"sensor metadata lacks a noise field: {error}") from error

    def variance(self, values):
        """Variance (DN^2) of pixels whose value is ``values`` (DN), same shape, float64.

        The CCD model's own formula (:func:`lensmotion.sensor.flat_field_dn_variance`) at the pixel's signal, with
        the dark charge counted in the signal (``values - offset_dn`` holds both).

        Parameters
        ----------
        values : array_like
            Pixel values (DN).

        Returns
        -------
        ndarray of float64
        """
        from lensmotion.sensor import SensorParams, flat_field_dn_variance

        signal_e = np.maximum(np.asarray(values, dtype=np.float64) - self.offset_dn, 0) * self.gain_e_per_dn
        sensor = SensorParams(gain_e_per_dn=self.gain_e_per_dn, bias_dn=self.offset_dn,
                              read_noise_e=self.read_noise_dn * self.gain_e_per_dn, prnu_sigma=self.prnu_sigma,
                              dark_current_e_per_s=0.0)
        return flat_field_dn_variance(signal_e, 0.0, sensor)

    def inverse_variance(self, values):
        """``1 / variance(values)`` in the dtype of ``values`` (float32 for float32), 0 where saturated."""
        values = np.asarray(values)
        dtype = values.dtype if values.dtype.kind == "f" else np.float64
        inverse = 1.0 / self.variance(values)
        if self.saturation_dn is not None:
            inverse[values >= self.saturation_dn] = 0
        return inverse.astype(dtype)


def choose_engine(psf, *, boundary="valid", dtype=np.float32, engine="auto", psf_tolerance=0.0):
    """Say how Richardson-Lucy will blur with ``psf``: by FFTs, running sums over rectangles, or exponentials.

    Parameters
    ----------
    psf : (L,), (1, L), (L, 1) or (K, L) array_like
        The PSF (normalised or not).
    boundary : str
        Boundary model; the native engines serve ``'valid'`` and ``'zero'`` (the masked models, where the blur is
        not circular).
    dtype : numpy dtype
        Image dtype; the native kernels work in float32 (float16/float32 images).
    engine : {'auto', 'fft', 'boxes', 'exponentials'}
        ``'auto'`` takes the rectangles where the native library is present, the model and dtype allow it and the
        running-sum cost (:meth:`lensmotion.boxes.BoxKernel.cost_per_pixel`) is below the FFT's; else, for a 1D PSF
        of 16 to 512 taps, a sum of at most 12 truncated exponentials whose largest relative tap error is within
        :data:`EXPONENTIAL_TOLERANCE` (:func:`lensmotion.expsum.fit`); else FFTs. ``'boxes'`` and
        ``'exponentials'`` insist (and raise with the reason where they cannot serve); ``'fft'`` never uses them.
    psf_tolerance : float
        Relative L1 error allowed in writing the PSF as rectangles (default 0: exact); for ``'exponentials'``, a
        positive value is the bound on the largest relative tap error instead of :data:`EXPONENTIAL_TOLERANCE`.

    Returns
    -------
    (str, BoxKernel or ExponentialSum or None, str)
        ``('boxes', kernel, reason)``, ``('exponentials', terms, reason)`` or ``('fft', None, reason)``.

    Raises
    ------
    ValueError
        For ``engine='boxes'`` or ``'exponentials'`` where it cannot serve, or an unknown engine.
    """
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}; choose one of {', '.join(ENGINES)}")
    if not (0 <= psf_tolerance < 1):
        raise ValueError(f"psf_tolerance must be in [0, 1), got {psf_tolerance!r}")
    if engine == "fft":
        return "fft", None, "engine='fft' asked for"
    kernel = np.asarray(psf, dtype=np.float64)
    kernel = kernel[np.newaxis] if kernel.ndim == 1 else kernel
    one_d = kernel.ndim == 2 and 1 in kernel.shape
    if one_d:
        kernel = kernel.reshape(1, -1)
    reasons = []
    if boundary not in ("valid", "zero"):
        reasons.append(f"boundary {boundary!r} is circular on the FFT grid (the native engines serve 'valid' and "
                       f"'zero')")
    if working_dtype(dtype) != np.float32:
        reasons.append(f"the native kernels work in float32, the image is processed in {working_dtype(dtype)}")
    if engine == "exponentials" and not one_d:
        reasons.append(f"exponential sums serve 1D PSFs, this one is {kernel.shape[0]}x{kernel.shape[1]}")
    if not reasons and not native_rl.available():
        reasons.append("the native library is not installed")
    if reasons:
        if engine != "auto":
            raise ValueError(f"engine={engine!r} cannot serve this problem: " + "; ".join(reasons))
        return "fft", None, "; ".join(reasons)
    normalised = kernel / kernel.sum()
    if engine == "exponentials":
        terms, summary = _fit_exponentials(normalised, psf_tolerance or EXPONENTIAL_TOLERANCE)
        if terms is None:
            raise ValueError("engine='exponentials' cannot serve this problem: " + summary)
        return "exponentials", terms, summary
    box_kernel = _boxes.decompose(normalised, tolerance=psf_tolerance)
    cost = box_kernel.cost_per_pixel()
    limit = _BOX_COST_LIMIT[1 if one_d else 2]
    summary = (f"{len(box_kernel.weights)} rectangles, {cost:g} reads per pixel, L1 error "
               f"{box_kernel.relative_error:.2%}")
    if engine == "boxes" or cost <= limit:
        return "boxes", box_kernel, summary
    summary = f"{summary}: more than the FFT's {limit:g}"
    if not one_d or not _EXP_AUTO_LENGTHS[0] <= kernel.shape[1] <= _EXP_AUTO_LENGTHS[1]:
        return "fft", None, summary
    terms, fitted = _fit_exponentials(normalised, EXPONENTIAL_TOLERANCE)
    if terms is None:
        return "fft", None, f"{summary}; {fitted}"
    return "exponentials", terms, f"{summary}; {fitted}"


def _fit_exponentials(kernel, tolerance):
    """``(ExponentialSum, summary)`` of a normalised 1D kernel, or ``(None, why not)``."""
    try:
        terms = _expsum.fit(kernel.ravel(), tolerance=tolerance)
    except ValueError as error:
        return None, str(error)
    return terms, (f"{terms.terms} truncated exponentials, relative tap error {terms.relative_error:.2e} "
                   f"(bound {tolerance:g})")


def _prepare(image, psf, boundary, flux_preserving, workers, initial, engine="auto", psf_tolerance=0.0, noise=None):
    """Build the problem for the fast 1D path or the 2D path; return (problem, finish) with finish(out)."""
    image, float_type = _check_image(image)
    psf = _check_psf(psf, float_type, flux_preserving)
    chosen, structured, reason = choose_engine(psf, boundary=boundary, dtype=float_type, engine=engine,
                                               psf_tolerance=psf_tolerance)
    box_kernel = structured if chosen == "boxes" else None
    exp_sum = structured if chosen == "exponentials" else None
    planes = image if image.ndim == 3 else image[np.newaxis]
    if psf.shape[0] > planes.shape[1] or psf.shape[1] > planes.shape[2]:
        raise ValueError(f"psf shape {psf.shape} is larger than the image plane {planes.shape[1:]}")
    workers = _workers(workers)
    squeeze = image.ndim == 2
    if psf.shape[0] == 1 or psf.shape[1] == 1:
        vertical = psf.shape[1] == 1 and psf.shape[0] > 1
        kernel = psf[:, 0] if vertical else psf[0]
        oriented = np.swapaxes(planes, 1, 2) if vertical else planes
        count, rows, cols = oriented.shape
        stack = np.ascontiguousarray(oriented).reshape(count * rows, cols)
        axis = _Axis(cols, kernel.size, boundary, tight=structured is not None)
        problem = _Problem(stack, [axis], kernel, boundary, flux_preserving, float_type, workers, initial,
                           box_kernel=box_kernel, noise=noise, exp_sum=exp_sum)

        def to_planes(array):
            shaped = array.reshape(count, rows, -1)
            return np.swapaxes(shaped, 1, 2) if vertical else shaped

        def from_planes(array):
            oriented_array = np.swapaxes(array, 1, 2) if vertical else array
            return np.ascontiguousarray(oriented_array).reshape(count * rows, -1)

        problem.image_view = lambda stacked: to_planes(stacked[:, axis.data])
        problem.stack_view = lambda planar: np.pad(from_planes(planar), ((0, 0), axis.pad_widths()), mode="edge")

        def finish(stacked):
            result = np.ascontiguousarray(to_planes(stacked[:, axis.data]))
            return result[0] if squeeze else result
    else:
        axes = [_Axis(planes.shape[1], psf.shape[0], boundary, tight=structured is not None),
                _Axis(planes.shape[2], psf.shape[1], boundary, tight=structured is not None)]
        problem = _Problem(planes, axes, psf, boundary, flux_preserving, float_type, workers, initial,
                           box_kernel=box_kernel, noise=noise)
        problem.image_view = lambda stacked: stacked[(slice(None),) + problem.data_region]
        problem.stack_view = lambda planar: np.pad(planar, [(0, 0)] + [a.pad_widths() for a in axes], mode="edge")

        def finish(stacked):
            result = np.ascontiguousarray(stacked[(slice(None),) + problem.data_region])
            return result[0] if squeeze else result
    problem.engine = (chosen, reason, None if structured is None else structured.relative_error)
    return problem, finish


def _check_iterations(num_iter, tol):
    if int(num_iter) != num_iter or num_iter < 1:
        raise ValueError(f"num_iter must be a positive integer, got {num_iter!r}")
    if tol is not None and not (tol > 0):
        raise ValueError(f"tol must be positive, got {tol!r}")
    return int(num_iter)


def richardson_lucy(image, psf, num_iter=30, *, boundary="valid", clip=False, accelerate=False, tol=None,
                    flux_preserving=True, initial=None, workers=None, progress=None, engine="auto", psf_tolerance=0.0,
                    stop="iterations", noise=None, discrepancy=DEFAULT_DISCREPANCY, device=None):
    """Richardson-Lucy deconvolution with edge-safe boundaries and a fast path for 1D motion PSFs.

    Parameters
    ----------
    image : ([P, ]M, N) ndarray
        Blurred, non-negative, linear image (a stack of P planes is deconvolved plane by plane).
    psf : (L,), (1, L), (L, 1) or (K, L) ndarray
        Point spread function in pixels, non-negative; ``(L,)``/``(1, L)`` blur along x (columns),
        ``(L, 1)`` along y (rows). Centred as ``scipy.signal.convolve(mode='same')``: tap
        ``(L - 1) // 2`` is the origin.
    num_iter : int, optional
        Maximum number of iterations (default 30).
    boundary : {'valid', 'reflect', 'zero', 'periodic'}, optional
        Model of the scene outside the image (see the module docstring). ``'valid'`` (default)
        estimates the unseen border (no ringing, no assumption about the outside); ``'reflect'``
        pads symmetrically by the PSF length; ``'zero'`` is scikit-image's model; ``'periodic'``
        is circulant.
    clip : bool, optional
        If True, values above 1 are clipped to 1 (scikit-image's behaviour for data in [0, 1]).
    accelerate : bool, optional
        Biggs-Andrews vector extrapolation (Applied Optics 36(8), 1997): each step is extrapolated
        along the previous step by ``alpha = <g_k, g_{k-1}> / <g_{k-1}, g_{k-1}>`` clipped to [0, 1],
        reaching a given quality in several times fewer iterations. Needs two more grid buffers.
    tol : float, optional
        Stop when ``||x_{k+1} - x_k|| / ||x_{k+1}||`` over the image pixels falls below ``tol``.
    flux_preserving : bool, optional
        If True (default), the PSF is normalised to unit sum and, for ``'valid'`` and ``'zero'``,
        the update is divided by ``H^T 1`` so that the estimate keeps the observed flux (the exact
        EM algorithm for that model). False reproduces scikit-image (PSF used as given, no
        normalisation).
    initial : float, optional
        Constant starting estimate; default the mean of the image (scikit-image starts at 0.5).
    workers : int, optional
        Threads (default: the CPU count, at most 8).
    progress : callable, optional
        Called as ``progress(iteration, num_iter)`` after every iteration.
    engine : {'auto', 'fft', 'boxes', 'exponentials'}, optional
        How the blur is evaluated (:func:`choose_engine`): ``'auto'`` (default) uses the native running sums where
        the PSF is a few rectangles (a box, a '+', a path of constant-velocity segments), native recursive filters
        where a 1D PSF is a smooth function of the tap index (such as 1/sqrt; a sum of truncated exponentials within
        :data:`EXPONENTIAL_TOLERANCE`) and FFTs otherwise.
    psf_tolerance : float, optional
        Relative L1 error allowed in writing the PSF as rectangles (default 0, exact); with
        ``engine='exponentials'``, the bound on the largest relative tap error (0: :data:`EXPONENTIAL_TOLERANCE`). The
        achieved error is in :class:`Restoration` ``parameters['psf_error']``.
    stop : {'iterations', 'discrepancy'}, optional
        ``'iterations'`` (default) runs ``num_iter`` (or until ``tol``); ``'discrepancy'`` also stops after the first
        iteration whose estimate ``x`` fits the data to within the noise, ``sum((y - H x)^2 / var(y)) / M <=
        discrepancy`` over the M observed pixels (Morozov's discrepancy principle), before Richardson-Lucy starts
        to fit the noise; it needs ``noise``.
    noise : NoiseModel, optional
        The sensor's noise, for ``stop='discrepancy'`` (:meth:`NoiseModel.from_sensor` reads a capture's).
    discrepancy : float, optional
        Target of ``chi^2 / M`` (default :data:`DEFAULT_DISCREPANCY`, 0.65; 1 is the value the true scene gives,
        which stops RL early).
    device : {None, 'cpu', 'cuda'}, optional
        ``'cuda'``: iterations of the ``'valid'`` model by FFTs on a CUDA device through CuPy, with or without
        ``accelerate`` (:func:`lensmotion.gpu.richardson_lucy_on_device`; optional, never required), for a single
        2D image with the other options at their defaults (no ``tol``, ``initial``, discrepancy stop or other
        boundary: asking for one raises ``ValueError``). None or ``'cpu'`` (default): the engines above.

    Returns
    -------
    deconvolved : ([P, ]M, N) ndarray
        Estimate of the sharp image, non-negative, float32 for float16/float32 input and float64
        otherwise. (:func:`deconvolve` also says how many iterations ran and the last relative change.)

    Notes
    -----
    Memory: the padded data, the estimate and the output (plus, with ``accelerate``, the previous
    estimate and step) are grid sized; per-thread block buffers are small for 1D PSFs and one plane
    (real and half-spectrum) for 2D PSFs.

    References
    ----------
    .. [1] W. H. Richardson, "Bayesian-based iterative method of image restoration", JOSA 62, 1972.
    .. [2] L. B. Lucy, "An iterative technique for the rectification of observed distributions", AJ 79, 1974.
    .. [3] M. Bertero, P. Boccacci, "A simple method for the reduction of boundary effects in the
       Richardson-Lucy approach to image deconvolution", A&A 437, 2005.

    Examples
    --------
    >>> import numpy as np
    >>> from scipy.ndimage import convolve1d
    >>> sharp = np.zeros((32, 64), np.float32); sharp[:, 30] = 1
    >>> psf = 1 / np.sqrt(np.arange(1, 10)); psf /= psf.sum()
    >>> blurred = convolve1d(sharp, psf, axis=1, mode="reflect", origin=0)
    >>> richardson_lucy(blurred, psf, 50).argmax(axis=1)[0]
    30
    """
    if device not in (None, "cpu"):
        return _richardson_lucy_on_device(image, psf, num_iter, device, boundary=boundary, accelerate=accelerate,
                                          tol=tol, flux_preserving=flux_preserving, initial=initial, engine=engine,
                                          psf_tolerance=psf_tolerance, stop=stop, clip=clip, progress=progress)
    return _richardson_lucy(image, psf, num_iter, boundary=boundary, clip=clip, accelerate=accelerate, tol=tol,
                            flux_preserving=flux_preserving, initial=initial, workers=workers, progress=progress,
                            engine=engine, psf_tolerance=psf_tolerance, stop=stop, noise=noise,
                            discrepancy=discrepancy)[0]


def _richardson_lucy_on_device(image, psf, num_iter, device, *, boundary, accelerate, tol, flux_preserving, initial,
                               engine, psf_tolerance, stop, clip, progress):
    """:func:`richardson_lucy` on a device (:mod:`lensmotion.gpu`), after refusing what that path does not do."""
    from lensmotion import gpu

    unsupported = {"boundary": (boundary, "valid"), "tol": (tol, None),
                   "flux_preserving": (flux_preserving, True), "initial": (initial, None), "engine": (engine, "auto"),
                   "psf_tolerance": (psf_tolerance, 0.0), "stop": (stop, "iterations")}
    asked = [f"{name}={value!r}" for name, (value, default) in unsupported.items() if value != default]
    if asked:
        raise ValueError(f"device={device!r} runs Richardson-Lucy of the 'valid' model for num_iter only; drop "
                         f"{', '.join(asked)}")
    image, float_type = _check_image(image)
    if image.ndim != 2:
        raise ValueError(f"device={device!r} takes one 2D image, got shape {image.shape}")
    psf = _check_psf(psf, np.float64, True)
    result = gpu.richardson_lucy_on_device(image, psf, _check_iterations(num_iter, None), device=device,
                                           dtype=float_type, progress=progress, accelerate=bool(accelerate))
    if clip:
        np.minimum(result, 1, out=result)
    return result


def _check_stop(stop, noise, discrepancy):
    if stop not in STOPS:
        raise ValueError(f"unknown stop {stop!r}; choose one of {', '.join(STOPS)}")
    if stop == "iterations":
        return None
    if not isinstance(noise, NoiseModel):
        raise ValueError("stop='discrepancy' needs noise=NoiseModel(...) (the sensor's gain, read noise and bias; "
                         "NoiseModel.from_sensor reads a capture's sidecar)")
    if not (discrepancy > 0 and math.isfinite(discrepancy)):
        raise ValueError(f"discrepancy must be a positive number, got {discrepancy!r}")
    return noise


def _richardson_lucy(image, psf, num_iter, *, boundary, clip, accelerate, tol, flux_preserving, initial, workers,
                     progress, tv_weight=0.0, engine="auto", psf_tolerance=0.0, stop="iterations", noise=None,
                     discrepancy=DEFAULT_DISCREPANCY):
    """:func:`richardson_lucy` (or, with ``tv_weight``, its TV form).

    Returns ``(estimate, iterations, relative_change, engine, fit)`` with ``engine`` = ``(name, reason,
    psf_error)`` and ``fit`` the last ``chi^2 / M`` (None unless ``stop='discrepancy'``).
    """
    _check_boundary(boundary)
    num_iter = _check_iterations(num_iter, tol)
    noise = _check_stop(stop, noise, discrepancy)
    problem, finish = _prepare(image, psf, boundary, flux_preserving, workers, initial, engine, psf_tolerance,
                               noise)
    if problem.data.min() < 0:
        raise ValueError("image has negative values; Richardson-Lucy needs non-negative (e.g. dark-subtracted "
                         "and clipped) data")
    iterations, change, fit = _iterate(problem, num_iter, accelerate, tol, progress, tv_weight=tv_weight,
                                       discrepancy=None if noise is None else discrepancy)
    problem.data = problem.ratio = problem.inverse_variance = None
    problem.previous = problem.gradient = None
    result = finish(problem.estimate)
    if clip:
        np.minimum(result, 1, out=result)
    return result, iterations, change, problem.engine, fit


def richardson_lucy_reference(image, psf, num_iter):
    """Plain Richardson-Lucy for the ``'valid'`` model, float64, with ``scipy.signal.fftconvolve``: the yardstick.

    The scene is the image grown by the PSF support (``(M + K - 1, N + L - 1)``), its blur is
    ``fftconvolve(x, psf, 'valid')`` and the adjoint ``fftconvolve(r, flipped psf, 'full')``; every iteration is
    ``x <- x * H^T(y / H x) / H^T 1``, started at the image mean (and 0 where ``H^T 1`` vanishes: scene pixels
    no observed pixel sees). No blocks, no padding rules, no acceleration:
    obviously the algorithm, slow, kept to check the fast paths (tests, benchmarks/suite.py).

    Parameters
    ----------
    image : (M, N) array_like
        Blurred, non-negative image.
    psf : (K, L) or (L,) array_like
        PSF centred as in :func:`richardson_lucy`; normalised to unit sum here.
    num_iter : int
        Iterations.

    Returns
    -------
    (M, N) ndarray of float64
        The estimate on the image's pixels.
    """
    import scipy.signal

    data = np.asarray(image, dtype=np.float64)
    kernel = np.atleast_2d(np.asarray(psf, dtype=np.float64))
    kernel = kernel / kernel.sum()
    flipped = kernel[::-1, ::-1]
    rows, cols = data.shape
    k_rows, k_cols = kernel.shape
    estimate = np.full((rows + k_rows - 1, cols + k_cols - 1), data.mean())
    sensitivity = scipy.signal.fftconvolve(np.ones_like(data), flipped, mode="full")
    seen = sensitivity > 1e-6
    estimate[~seen] = 0
    for _ in range(_check_iterations(num_iter, None)):
        blurred = scipy.signal.fftconvolve(estimate, kernel, mode="valid")
        ratio = data / np.maximum(blurred, _DIVISION_EPS)
        correction = scipy.signal.fftconvolve(ratio, flipped, mode="full")
        estimate *= np.divide(correction, sensitivity, out=np.zeros_like(correction), where=seen)
        np.maximum(estimate, 0, out=estimate)
    top = k_rows - 1 - (k_rows - 1) // 2
    left = k_cols - 1 - (k_cols - 1) // 2
    return estimate[top:top + rows, left:left + cols]


def richardson_lucy_tv(image, psf, num_iter=30, *, regularization=0.002, boundary="valid", tol=None,
                       flux_preserving=True, initial=None, workers=None, progress=None, engine="auto",
                       psf_tolerance=0.0, stop="iterations", noise=None, discrepancy=DEFAULT_DISCREPANCY):
    """Total-variation regularised Richardson-Lucy (Dey et al. 2006): edge-preserving, less noise.

    Each multiplicative update is divided by ``1 - regularization * div(grad x / |grad x|)`` (the
    derivative of the TV prior), which damps the noise RL amplifies while keeping edges. The
    gradient is taken along both image axes whatever the PSF.

    Parameters
    ----------
    image, psf, num_iter, boundary, tol, flux_preserving, initial, workers, progress, engine, psf_tolerance, stop, \
    noise, discrepancy
        As in :func:`richardson_lucy`.
    regularization : float, optional
        TV weight lambda (default 0.002, the order Dey et al. use for data in [0, 1]); 0 gives
        plain Richardson-Lucy. Must satisfy ``0 <= regularization < 0.5`` (larger values make the
        denominator change sign).

    Returns
    -------
    deconvolved : ([P, ]M, N) ndarray
        As in :func:`richardson_lucy`.

    References
    ----------
    .. [1] N. Dey et al., "Richardson-Lucy algorithm with total variation regularization for 3D
       confocal microscope deconvolution", Microscopy Research and Technique 69, 2006.
    """
    if not (0 <= regularization < 0.5):
        raise ValueError(f"regularization must be in [0, 0.5), got {regularization!r}")
    return _richardson_lucy(image, psf, num_iter, boundary=boundary, clip=False, accelerate=False, tol=tol,
                            flux_preserving=flux_preserving, initial=initial, workers=workers, progress=progress,
                            tv_weight=regularization, engine=engine, psf_tolerance=psf_tolerance, stop=stop,
                            noise=noise, discrepancy=discrepancy)[0]


def wiener(image, psf, balance=0.01, *, boundary="reflect", flux_preserving=True, workers=None):
    """Wiener deconvolution ``X = conj(H) Y / (|H|^2 + balance)`` with the same boundary treatment.

    Parameters
    ----------
    image : ([P, ]M, N) ndarray
        Blurred image (any sign; linear).
    psf : (L,), (1, L), (L, 1) or (K, L) ndarray
        Point spread function, centred as in :func:`richardson_lucy`.
    balance : float, optional
        Noise-to-signal power ratio (regularisation), > 0. Default 0.01.
    boundary : {'reflect', 'zero', 'periodic'}, optional
        Padding before the FFT: mirror (default), zeros, or none (circulant). ``'valid'`` has no
        closed-form Wiener solution and is refused.
    flux_preserving : bool, optional
        Normalise the PSF to unit sum (default True).
    workers : int, optional
        FFT threads.

    Returns
    -------
    deconvolved : ([P, ]M, N) ndarray
        Same dtype policy as :func:`richardson_lucy`.
    """
    _check_boundary(boundary, ("reflect", "zero", "periodic"))
    if not (balance > 0 and math.isfinite(balance)):
        raise ValueError(f"balance must be a positive number, got {balance!r}")
    image, float_type = _check_image(image)
    psf = _check_psf(psf, float_type, flux_preserving)
    planes = image if image.ndim == 3 else image[np.newaxis]
    if psf.shape[0] > planes.shape[1] or psf.shape[1] > planes.shape[2]:
        raise ValueError(f"psf shape {psf.shape} is larger than the image plane {planes.shape[1:]}")
    workers = _workers(workers)
    axes = [_Axis(planes.shape[1], psf.shape[0], boundary), _Axis(planes.shape[2], psf.shape[1], boundary)]
    blurred_axes = tuple(i + 1 for i, axis in enumerate(axes) if axis.taps > 1) or (2,)
    pad = [(0, 0)] + [axis.pad_widths() for axis in axes]
    padded = np.pad(planes, pad, mode="symmetric" if boundary == "reflect" else "constant")
    kernel = _kernel_on_grid(psf, axes, float_type)
    fft_axes = tuple(a - 1 for a in blurred_axes)
    if len(fft_axes) == 1:
        kernel = kernel.take([0], axis=1 - fft_axes[0])
    transfer = scipy.fft.rfftn(kernel, axes=fft_axes)
    spectrum = scipy.fft.rfftn(padded, axes=blurred_axes, workers=workers)
    spectrum *= (np.conj(transfer) / (np.abs(transfer) ** 2 + balance)).astype(spectrum.dtype)
    shape = [padded.shape[a] for a in blurred_axes]
    restored = scipy.fft.irfftn(spectrum, s=shape, axes=blurred_axes, workers=workers).astype(float_type)
    result = np.ascontiguousarray(restored[(slice(None),) + tuple(axis.data for axis in axes)])
    return result[0] if image.ndim == 2 else result


@dataclass(frozen=True)
class Restoration:
    """A deconvolved image and how it was obtained (what :func:`deconvolve` returns).

    Attributes
    ----------
    image : ([P, ]M, N) ndarray
        The estimate of the sharp image.
    method : str
        'rl', 'tv' or 'wiener'.
    iterations : int or None
        Iterations run (None for Wiener).
    relative_change : float or None
        The last ``||x_{k+1} - x_k|| / ||x_{k+1}||`` (only when a ``tol`` was given).
    parameters : dict
        The options that made it (JSON-ready).
    """

    image: np.ndarray
    method: str
    iterations: object
    relative_change: object
    parameters: dict = field(default_factory=dict)


def deconvolve(image, psf, method="rl", *, num_iter=30, boundary=None, accelerate=False, tol=None, balance=0.01,
               regularization=0.002, flux_preserving=True, workers=None, progress=None, engine="auto",
               psf_tolerance=0.0, stop="iterations", noise=None, discrepancy=DEFAULT_DISCREPANCY, device=None):
    """Deconvolve with one of :data:`METHODS` and say how it went.

    Parameters
    ----------
    image : ([P, ]M, N) ndarray
        Blurred, linear image.
    psf : ndarray
        Point spread function, as in :func:`richardson_lucy`.
    method : {'rl', 'tv', 'wiener'}, optional
        :func:`richardson_lucy` (default), :func:`richardson_lucy_tv` or :func:`wiener`.
    num_iter : int, optional
        Iterations of 'rl' and 'tv' (default 30).
    boundary : str, optional
        Boundary model (default 'valid' for 'rl'/'tv', 'reflect' for 'wiener').
    accelerate : bool, optional
        Biggs-Andrews acceleration ('rl' only).
    tol : float, optional
        Relative-change stop ('rl', 'tv').
    balance : float, optional
        Wiener noise-to-signal ratio.
    regularization : float, optional
        TV weight.
    flux_preserving : bool, optional
        Normalise the PSF to unit sum (default True).
    workers : int, optional
        Threads.
    progress : callable, optional
        ``progress(iteration, num_iter)`` after every iteration ('rl', 'tv').
    engine, psf_tolerance : optional
        Blur evaluation of 'rl' and 'tv' (:func:`richardson_lucy`); ``parameters`` records the engine used, why,
        and the PSF's approximation error (``psf_error``: the L1 error in rectangles, or the exponential sum's
        largest relative tap error).
    stop, noise, discrepancy : optional
        Stopping rule of 'rl' and 'tv' (:func:`richardson_lucy`); ``parameters['discrepancy']`` is the last
        ``chi^2 / M`` when it is ``'discrepancy'``.
    device : {None, 'cpu', 'cuda'}, optional
        Where 'rl' runs (:func:`richardson_lucy`'s ``device``): ``'cuda'`` runs (accelerated) iterations of the
        ``'valid'`` model by FFTs through CuPy (the other methods and options raise ``ValueError``; a missing GPU raises
        ``RuntimeError`` saying why); ``parameters['device']`` records it. None or ``'cpu'`` (default): the CPU
        engines.

    Returns
    -------
    Restoration
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    if device not in (None, "cpu"):
        return _deconvolve_on_device(image, psf, method, num_iter, device, boundary=boundary, accelerate=accelerate,
                                     tol=tol, flux_preserving=flux_preserving, progress=progress, engine=engine,
                                     psf_tolerance=psf_tolerance, stop=stop)
    if method == "wiener":
        if accelerate or tol is not None or stop != "iterations":
            raise ValueError("accelerate, tol and stop are options of the iterative methods, not of 'wiener'")
        boundary = "reflect" if boundary is None else boundary
        result = wiener(image, psf, balance, boundary=boundary, flux_preserving=flux_preserving, workers=workers)
        return Restoration(result, method, None, None, {"boundary": boundary, "balance": balance})
    boundary = "valid" if boundary is None else boundary
    if method == "tv":
        if accelerate:
            raise ValueError("accelerate is an option of 'rl' only")
        if not (0 <= regularization < 0.5):
            raise ValueError(f"regularization must be in [0, 0.5), got {regularization!r}")
    result, iterations, change, (engine_used, reason, psf_error), fit = _richardson_lucy(
        image, psf, num_iter, boundary=boundary, clip=False, accelerate=accelerate, tol=tol,
        flux_preserving=flux_preserving, initial=None, workers=workers, progress=progress,
        tv_weight=regularization if method == "tv" else 0.0, engine=engine, psf_tolerance=psf_tolerance, stop=stop,
        noise=noise, discrepancy=discrepancy)
    parameters = {"boundary": boundary, "num_iter": int(num_iter), "tol": tol, "engine": engine_used,
                  "engine_reason": reason, "psf_error": psf_error, "stop": stop}
    if stop == "discrepancy":
        parameters.update({"discrepancy_target": discrepancy, "discrepancy": fit})
    parameters.update({"accelerate": accelerate} if method == "rl" else {"regularization": regularization})
    return Restoration(result, method, iterations, change, parameters)


def _deconvolve_on_device(image, psf, method, num_iter, device, *, boundary, accelerate, tol, flux_preserving,
                          progress, engine, psf_tolerance, stop):
    """:func:`deconvolve` on a device: 'rl' of the 'valid' model, plain or accelerated
    (:func:`_richardson_lucy_on_device`)."""
    if method != "rl":
        raise ValueError(f"device={device!r} runs method 'rl' only, got {method!r}")
    boundary = "valid" if boundary is None else boundary
    result = _richardson_lucy_on_device(image, psf, num_iter, device, boundary=boundary, accelerate=accelerate,
                                        tol=tol, flux_preserving=flux_preserving, initial=None, engine=engine,
                                        psf_tolerance=psf_tolerance, stop=stop, clip=False, progress=progress)
    parameters = {"boundary": boundary, "num_iter": int(num_iter), "tol": None, "engine": "fft",
                  "engine_reason": f"device {device}: FFTs through CuPy",
                  "psf_error": None, "stop": "iterations", "accelerate": bool(accelerate), "device": device}
    return Restoration(result, method, int(num_iter), None, parameters)
