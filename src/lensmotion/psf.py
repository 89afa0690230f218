"""Point-spread functions: from a lens path and a scene velocity, the analytic 1/sqrt model, and the MTF.

The PSF of a scene point moving at image velocity v under a lens path is the time-occupancy density of the
relative image displacement ``s(t) + v t`` over the exposure (theory reference 1.1), where the lens shifts
the image by ``s(t) = g (x_L(t) - x_ref)`` pixels relative to the stationary reference lens position.
Kernels are arrays indexed (row, col) with an ``origin_rc``: the fractional index of zero displacement, so
a kernel also carries the global shift that lens motion induces (the paper's footnote 2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lensmotion import units

#: Largest kernel grid built (bins): four KAI-16000 sensors; larger ones come only from impossible inputs.
MAX_KERNEL_BINS = 4 * units.SENSOR_WIDTH_PX * units.SENSOR_HEIGHT_PX

__all__ = [
    "MAX_KERNEL_BINS",
    "PathPSF",
    "displacement_psf",
    "path_psf",
    "program_psf",
    "relative_displacement_px",
    "sqrt_psf",
    "mtf",
]


@dataclass(frozen=True)
class PathPSF:
    """A sampled PSF with the position of zero displacement.

    Attributes
    ----------
    kernel : ndarray, shape (rows, cols)
        Non-negative weights summing to 1 (float64). Row = y, column = x; one bin is ``bin_px`` pixels.
    origin_rc : tuple of float
        Fractional (row, col) index of zero displacement: a point imaged at pixel p in the reference image
        spreads over pixels ``p + (index - origin_rc) * bin_px``.
    bin_px : float
        Bin size in pixels (1 for image-ready kernels).
    """

    kernel: np.ndarray
    origin_rc: tuple
    bin_px: float = 1.0

    @property
    def shift_px(self):
        """Centroid of the kernel relative to zero displacement, ``(dx, dy)`` in pixels."""
        rows, cols = np.indices(self.kernel.shape)
        dy = (np.sum(rows * self.kernel) - self.origin_rc[0]) * self.bin_px
        dx = (np.sum(cols * self.kernel) - self.origin_rc[1]) * self.bin_px
        return float(dx), float(dy)

    def centred(self):
        """The kernel on the pixel grid with zero displacement at index ``((rows - 1) // 2, (cols - 1) // 2)``.

        This is the centring of ``scipy.signal.convolve(mode='same')`` and of
        :func:`lensmotion.restoration.richardson_lucy`, so convolving with the result reproduces the
        kernel's global shift. A fractional origin is resolved by linear interpolation.

        Returns
        -------
        ndarray, shape (rows', cols')
            Odd-sized array, zero-padded around the kernel, summing to 1.
        """
        if self.bin_px != 1.0:
            raise ValueError(f"only pixel-grid kernels can be centred, this one has {self.bin_px} px bins")
        kernel = self.kernel
        origin = []
        for axis, value in enumerate(self.origin_rc):
            base = int(np.floor(value))
            fraction = value - base
            if fraction > 1e-12:
                pad = [(0, 0), (0, 0)]
                pad[axis] = (0, 1)
                kernel = (1 - fraction) * np.pad(kernel, pad) + fraction * np.roll(np.pad(kernel, pad), 1, axis=axis)
                base += 1
            origin.append(base)
        pads = []
        for axis, base in enumerate(origin):
            before, after = base, kernel.shape[axis] - 1 - base
            half = max(before, after)
            pads.append((half - before, half - after))
        centred = np.pad(kernel, pads)
        return centred / centred.sum()

    def plot(self, path=None, *, label="PSF", axis="x"):
        """The kernel's profile along ``axis`` (:func:`lensmotion.plots.psf_figure`), saved to ``path`` if given.

        Parameters
        ----------
        path : str or os.PathLike, optional
            PNG, SVG or PDF file.
        label : str, optional
            Legend text.
        axis : {'x', 'y'}, optional

        Returns
        -------
        matplotlib.figure.Figure
        """
        from lensmotion import plots

        figure = plots.psf_figure({label: self}, axis=axis)
        if path is not None:
            plots.save_figure(figure, path)
        return figure

    def profile(self, axis="x"):
        """The kernel projected onto one image axis, shape (cols,) for 'x' or (rows,) for 'y'."""
        if axis not in ("x", "y"):
            raise ValueError(f"axis must be 'x' or 'y', got {axis!r}")
        return self.kernel.sum(axis=0 if axis == "x" else 1)


def _splat_1d(coordinate, lower):
    """Bilinear weights of samples on the integer grid starting at ``lower``: indices and weights of both neighbours."""
    position = coordinate - lower
    base = np.floor(position).astype(np.int64)
    fraction = position - base
    return base, fraction


def displacement_psf(displacement_px, *, weights=None, bin_px=1.0, splat="bilinear"):
    """PSF of equally weighted (or weighted) displacement samples.

    Parameters
    ----------
    displacement_px : ndarray, shape (n,) or (n, 2)
        Image displacements ``(dx, dy)`` in pixels (1D: along x only).
    weights : ndarray, shape (n,), optional
        Time weight of each sample (default equal).
    bin_px : float, optional
        Bin size (pixels) of the output grid, whose bins are centred on multiples of ``bin_px``.
    splat : {'bilinear', 'area'}, optional
        'bilinear' spreads each sample over its two (four in 2D) nearest bin centres (sub-pixel tent
        splatting); 'area' drops it into the bin that contains it (area sampling of the density, bins
        ``[k - 1/2, k + 1/2) * bin_px``).

    Returns
    -------
    PathPSF
        Kernel summing to 1; shape (1, cols) for 1D input.
    """
    displacement = np.asarray(displacement_px, dtype=float)
    if displacement.ndim == 1:
        displacement = np.stack([displacement, np.zeros_like(displacement)], axis=1)
    if displacement.ndim != 2 or displacement.shape[1] != 2 or len(displacement) == 0:
        raise ValueError(f"displacement_px must have shape (n,) or (n, 2) with n > 0, got {np.shape(displacement_px)}")
    if not np.all(np.isfinite(displacement)):
        raise ValueError("displacement_px contains NaN or inf")
    if not bin_px > 0:
        raise ValueError(f"bin_px must be positive, got {bin_px!r}")
    if weights is None:
        weights = np.ones(len(displacement))
    weights = np.asarray(weights, dtype=float)
    if weights.shape != (len(displacement),) or np.any(weights < 0) or weights.sum() <= 0:
        raise ValueError("weights must be non-negative, one per sample, with a positive sum")
    scaled = displacement / bin_px
    kernel_axes = []
    for axis in (1, 0):
        values = scaled[:, 0 if axis == 1 else 1]
        if splat == "bilinear":
            lower = int(np.floor(values.min()))
            base, fraction = _splat_1d(values, lower)
            size = int(base.max()) + 2
        elif splat == "area":
            lower = int(np.floor(values.min() + 0.5))
            base = np.floor(values + 0.5).astype(np.int64) - lower
            fraction = np.zeros_like(values)
            size = int(base.max()) + 1
        else:
            raise ValueError(f"splat must be 'bilinear' or 'area', got {splat!r}")
        kernel_axes.append((lower, base, fraction, size))
    (lower_x, base_x, frac_x, cols), (lower_y, base_y, frac_y, rows) = kernel_axes
    if rows * cols > MAX_KERNEL_BINS:
        raise ValueError(f"the PSF would span {rows} x {cols} bins of {bin_px:g} px, more than four sensors' worth; "
                         "is the velocity or the path that large?")
    kernel = np.zeros((rows, cols))
    for dy, weight_y in ((0, 1 - frac_y), (1, frac_y)):
        for dx, weight_x in ((0, 1 - frac_x), (1, frac_x)):
            contribution = weights * weight_y * weight_x
            keep = contribution > 0
            np.add.at(kernel, (base_y[keep] + dy, base_x[keep] + dx), contribution[keep])
    kernel, (row_offset, col_offset) = _trim(kernel)
    kernel /= kernel.sum()
    origin_rc = (float(-lower_y - row_offset), float(-lower_x - col_offset))
    return PathPSF(kernel, origin_rc, float(bin_px))


def _trim(kernel):
    """Drop all-zero border rows and columns; return the kernel and the (row, col) offset removed."""
    rows = np.flatnonzero(kernel.any(axis=1))
    cols = np.flatnonzero(kernel.any(axis=0))
    return kernel[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1].copy(), (int(rows[0]), int(cols[0]))


def relative_displacement_px(times_s, lens_positions, velocity_px_per_s=(0.0, 0.0), *, optics=None,
                             reference_positions=None):
    """Image displacement of a moving scene point relative to the stationary-lens image.

    Parameters
    ----------
    times_s : ndarray, shape (n,)
        Sample times within the exposure (s).
    lens_positions : ndarray, shape (n, 2) or (n,)
        Lens path in positions ``(x, y)`` (1D: x only).
    velocity_px_per_s : float or tuple of float, optional
        Scene point image velocity ``(vx, vy)`` (a scalar is vx).
    optics : Optics, optional
        Supplies the image shift per lens position g (default ``Optics()``).
    reference_positions : tuple of float, optional
        Lens position of the stationary reference image (default the centre, 2048, 2048).

    Returns
    -------
    ndarray, shape (n, 2)
        ``(dx, dy)`` in pixels.
    """
    optics = optics or units.Optics()
    times_s = np.asarray(times_s, dtype=float)
    lens = np.asarray(lens_positions, dtype=float)
    if lens.ndim == 1:
        lens = np.stack([lens, np.full_like(lens, units.CENTRE_POSITION)], axis=1)
    if lens.shape != (len(times_s), 2):
        raise ValueError(f"lens_positions must have shape ({len(times_s)}, 2), got {lens.shape}")
    if reference_positions is None:
        reference_positions = (units.CENTRE_POSITION, units.CENTRE_POSITION)
    velocity = np.broadcast_to(np.atleast_1d(np.asarray(velocity_px_per_s, dtype=float)), (2,)).copy()
    if np.ndim(velocity_px_per_s) == 0:
        velocity[1] = 0.0
    return optics.positions_to_px(lens - np.asarray(reference_positions, dtype=float)) + times_s[:, None] * velocity


def path_psf(times_s, lens_positions, velocity_px_per_s=(0.0, 0.0), *, optics=None, reference_positions=None,
             bin_px=1.0, splat="bilinear"):
    """PSF of a scene point at a given image velocity under a sampled lens path.

    The samples must be equally spaced in time over the exposure (e.g. mid-interval times), so that each
    carries the same exposure weight.

    Parameters
    ----------
    times_s : ndarray, shape (n,)
        Sample times within the exposure (s).
    lens_positions : ndarray, shape (n, 2)
        Lens path in positions.
    velocity_px_per_s : float or tuple of float, optional
        Scene image velocity ``(vx, vy)`` in px/s.
    optics, reference_positions
        See :func:`relative_displacement_px`.
    bin_px, splat
        See :func:`displacement_psf`.

    Returns
    -------
    PathPSF
    """
    displacement = relative_displacement_px(times_s, lens_positions, velocity_px_per_s, optics=optics,
                                            reference_positions=reference_positions)
    return displacement_psf(displacement, bin_px=bin_px, splat=splat)


def program_psf(program, velocity_px_per_s=(0.0, 0.0), *, optics=None, rate_hz=20_000, reference_positions=None,
                bin_px=1.0, splat="bilinear"):
    """PSF of the ideal (commanded) path of a motion program for a scene image velocity.

    Parameters
    ----------
    program : MotionProgram
        The program; its exposure window is used.
    velocity_px_per_s : float or tuple of float, optional
        Scene image velocity ``(vx, vy)`` (px/s).
    optics : Optics, optional
        Lens-to-image geometry.
    rate_hz : float, optional
        Time sampling rate of the path (default 20 kHz).
    reference_positions, bin_px, splat
        See :func:`path_psf`.

    Returns
    -------
    PathPSF
    """
    times_s, positions = program.exposure_path(rate_hz)
    return path_psf(times_s, positions, velocity_px_per_s, optics=optics, reference_positions=reference_positions,
                    bin_px=bin_px, splat=splat)


def sqrt_psf(length_px, *, normalization="sum", kind="sampled"):
    """The paper's motion-invariant PSF model B(i) = 1/sqrt(i), i = 1..N (eq. 2).

    Parameters
    ----------
    length_px : int
        PSF length N (pixels), >= 1.
    normalization : {'sum', 'energy'}, optional
        'sum': taps sum to 1 (flux-preserving, for image formation and deblurring); 'energy': unit L2 norm
        (one reading of the paper's "unit power").
    kind : {'sampled', 'pixel_integrated'}, optional
        'sampled': B(i) = i^(-1/2) (the paper's form; what the calibration fits). 'pixel_integrated': exact
        area sampling of the continuous 1/(2 sqrt(N x)) density, B(i) = (sqrt(i) - sqrt(i - 1)) / sqrt(N).

    Returns
    -------
    ndarray, shape (N,)
        float64 taps, first tap at the vertex.
    """
    if not (isinstance(length_px, (int, np.integer)) and length_px >= 1):
        raise ValueError(f"length_px must be an integer >= 1, got {length_px!r}")
    i = np.arange(1, length_px + 1, dtype=float)
    if kind == "sampled":
        taps = 1.0 / np.sqrt(i)
    elif kind == "pixel_integrated":
        taps = (np.sqrt(i) - np.sqrt(i - 1)) / np.sqrt(length_px)
    else:
        raise ValueError(f"kind must be 'sampled' or 'pixel_integrated', got {kind!r}")
    if normalization == "sum":
        return taps / taps.sum()
    if normalization == "energy":
        return taps / np.sqrt(np.sum(taps**2))
    raise ValueError(f"normalization must be 'sum' or 'energy', got {normalization!r}")


def mtf(psf, *, n_samples=None, axis="x", bin_px=1.0):
    """Modulation transfer function |H(f)| of a PSF along one image axis, normalised to 1 at f = 0.

    Parameters
    ----------
    psf : PathPSF or array_like
        A :class:`PathPSF`, a 1D kernel (along ``axis``) or a 2D kernel (projected onto ``axis``: the MTF
        along that axis at zero frequency across it).
    n_samples : int, optional
        FFT length (zero padding); default the next power of two >= 4x the kernel length, at least 256.
    axis : {'x', 'y'}, optional
        Image axis for 2D kernels.
    bin_px : float, optional
        Bin size of an array kernel (pixels); a PathPSF carries its own.

    Returns
    -------
    frequencies_cycles_per_px : ndarray, shape (n_samples // 2 + 1,)
        From 0 to the kernel grid's Nyquist frequency.
    modulation : ndarray, same shape
        |H(f)| / |H(0)|.
    """
    if isinstance(psf, PathPSF):
        bin_px = psf.bin_px
        profile = psf.profile(axis)
    else:
        kernel = np.asarray(psf, dtype=float)
        if kernel.ndim == 1:
            profile = kernel
        elif kernel.ndim == 2:
            profile = kernel.sum(axis=0 if axis == "x" else 1)
        else:
            raise ValueError(f"psf must be 1D or 2D, got shape {kernel.shape}")
    if profile.size == 0 or not np.all(np.isfinite(profile)) or profile.sum() == 0:
        raise ValueError("psf must be finite with a non-zero sum")
    if n_samples is None:
        n_samples = max(256, 1 << int(np.ceil(np.log2(4 * profile.size))))
    if n_samples < profile.size:
        raise ValueError(f"n_samples ({n_samples}) is shorter than the kernel ({profile.size})")
    spectrum = np.abs(np.fft.rfft(profile, n=n_samples))
    return np.fft.rfftfreq(n_samples, d=bin_px), spectrum / spectrum[0]
