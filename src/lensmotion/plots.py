"""Matplotlib figures of motion designs and PSFs; drawing only, no computation beyond what a plot needs."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from lensmotion import units
from lensmotion.atomic import atomic_path

__all__ = ["FIGURE_SUFFIXES", "check_figure_path", "design_figure", "save_figure", "display_image", "scanline_figure",
           "psf_figure", "image_grid_figure", "mtf_figure", "hil_figure", "telemetry_figure", "coverage_figure",
           "coded_figure"]


#: Figure file formats, by suffix.
FIGURE_SUFFIXES = (".png", ".svg", ".pdf")


def check_figure_path(path):
    """Raise ``ValueError`` unless ``path`` ends in a figure suffix (check before a long computation).

    Parameters
    ----------
    path : str or os.PathLike
        The figure file to be written.

    Returns
    -------
    str
        The matplotlib format name (``'png'``, ``'svg'`` or ``'pdf'``).
    """
    suffix = Path(path).suffix.lower()
    if suffix not in FIGURE_SUFFIXES:
        found = f"ends in {suffix!r}" if suffix else "has no file extension"
        raise ValueError(f"{path}: a figure file must end in {', '.join(FIGURE_SUFFIXES)}; this name {found}")
    return suffix[1:]


def save_figure(figure, path, *, dpi=110):
    """Save a matplotlib figure atomically (PNG, SVG or PDF by the file's suffix, see :func:`check_figure_path`)."""
    figure_format = check_figure_path(path)
    with atomic_path(path) as temporary:
        figure.savefig(temporary, dpi=dpi, format=figure_format)


def design_figure(program, *, optics=None, velocity_fractions=(0.0, 0.5, 0.9, 1.2), rate_hz=20_000):
    """Figure of a program: the lens path, its PSFs and their MTFs.

    One-axis programs show PSF profiles and MTFs at several scene velocities; programs that move along both
    axes (cross, star, circle, custom kernels) show the 2D PSF of a static scene point and its MTF along x
    and y.

    Parameters
    ----------
    program : MotionProgram
        The program (ideal path).
    optics : Optics, optional
        Lens-to-image geometry.
    velocity_fractions : sequence of float, optional
        Scene velocities as fractions of the program's v_max in px/s (for a lens at rest, of 1000 px/s).
    rate_hz : float, optional
        Path sampling rate.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    from lensmotion.invariance import moves_along_both_axes, summarize_program
    from lensmotion.psf import mtf, program_psf

    optics = optics or units.Optics()
    summary = summarize_program(program, optics=optics)
    axis = summary.axis
    figure = Figure(figsize=(13, 4.2), layout="constrained")
    path_axes, psf_axes, mtf_axes = figure.subplots(1, 3)

    times_s, positions = program.sample(rate_hz=units.CONTROL_RATE_HZ)
    path_axes.plot(times_s * 1e3, positions[:, 0], label="x")
    path_axes.plot(times_s * 1e3, positions[:, 1], label="y")
    start_ms = program.exposure_start_s * 1e3
    path_axes.axvspan(start_ms, start_ms + program.exposure_s * 1e3, color="0.9", label="exposure")
    path_axes.set(xlabel="time from first command (ms)", ylabel="lens position (positions)",
                  title=f"{program.name} lens path")
    path_axes.legend(loc="best", fontsize="small")

    if moves_along_both_axes(program) or summary.v_max_px_per_s == 0:
        psf = program_psf(program, optics=optics, rate_hz=rate_hz)
        kernel = psf.kernel
        rows, cols = kernel.shape
        extent = (-psf.origin_rc[1] - 0.5, cols - psf.origin_rc[1] - 0.5,
                  rows - psf.origin_rc[0] - 0.5, -psf.origin_rc[0] - 0.5)
        floor = max(kernel.max() * 1e-4, 1e-12)
        image = psf_axes.imshow(np.log10(np.maximum(kernel, floor)), extent=extent, cmap="magma",
                                interpolation="nearest")
        figure.colorbar(image, ax=psf_axes, label="log10 weight")
        psf_axes.set(xlabel="x displacement (px)", ylabel="y displacement (px)",
                     title="PSF of a static point (log scale)")
        for label, direction in (("along x", "x"), ("along y", "y")):
            frequencies, modulation = mtf(psf, axis=direction)
            mtf_axes.semilogy(frequencies, np.maximum(modulation, 1e-4), label=label)
    else:
        reference_speed = summary.v_max_px_per_s
        for fraction in velocity_fractions:
            velocity = fraction * reference_speed
            vector = (velocity, 0.0) if axis == "x" else (0.0, velocity)
            psf = program_psf(program, vector, optics=optics, rate_hz=rate_hz)
            profile = psf.profile(axis)
            offsets_px = np.arange(profile.size) - np.argmax(profile)
            label = f"v = {fraction:g} v_max ({velocity:.0f} px/s)"
            psf_axes.step(offsets_px, profile, where="mid", label=label)
            frequencies, modulation = mtf(psf, axis=axis)
            mtf_axes.semilogy(frequencies, np.maximum(modulation, 1e-4), label=label)
        psf_axes.set(xlabel=f"displacement along {axis} from the PSF peak (px)", ylabel="weight",
                     title="PSF (projected, peaks aligned)")
        psf_axes.legend(fontsize="x-small")
    mtf_axes.set(xlabel="spatial frequency (cycles/px)", ylabel="MTF", title="MTF", ylim=(1e-4, 1.1))
    mtf_axes.legend(fontsize="x-small")
    return figure


def display_image(image, *, white=None, gamma=1 / 2.2):
    """An 8-bit preview of a linear image: scale so ``white`` maps to 255, then a display gamma.

    Only for looking at; data files stay linear.

    Parameters
    ----------
    image : ndarray, shape (rows, cols)
        Linear image.
    white : float, optional
        Value shown as white (default the 99.5th percentile).
    gamma : float, optional
        Display exponent (default 1/2.2).

    Returns
    -------
    ndarray of uint8, shape (rows, cols)
    """
    image = np.asarray(image, dtype=np.float32)
    if white is None:
        white = float(np.percentile(image, 99.5))
    white = white if white > 0 else 1.0
    scaled = np.clip(image / np.float32(white), 0, 1) ** np.float32(gamma)
    return np.round(scaled * 255).astype(np.uint8)


def scanline_figure(images, *, row, title="Scan line", columns=None):
    """Intensity along one image row for several images (the paper's Fig. 6).

    Parameters
    ----------
    images : dict of str to ndarray
        Label to image (same shape).
    row : int
        Row index.
    title : str, optional
        Axes title.
    columns : slice, optional
        Columns to show (default all).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    figure = Figure(figsize=(10, 4), layout="constrained")
    axes = figure.subplots()
    columns = columns or slice(None)
    for (label, image), style in zip(images.items(), ("-", "-", "--", ":", "-.")):
        values = np.asarray(image, dtype=float)[row, columns]
        axes.plot(np.arange(values.size) + (columns.start or 0), values, style, label=label)
    axes.set(xlabel="column (px)", ylabel="intensity (linear)", title=title)
    axes.legend(fontsize="small")
    return figure


def psf_figure(kernels, *, axis="x"):
    """PSF profiles against image displacement, each at its true offset (global shift included).

    Parameters
    ----------
    kernels : dict of str to PathPSF
        Label to kernel (pixel grid).
    axis : {'x', 'y'}, optional
        Projection axis.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    figure = Figure(figsize=(10, 4), layout="constrained")
    axes = figure.subplots()
    along = 1 if axis == "x" else 0
    for label, kernel in kernels.items():
        profile = kernel.profile(axis)
        offsets = (np.arange(profile.size) - kernel.origin_rc[along]) * kernel.bin_px
        axes.step(offsets, profile, where="mid", label=label)
    axes.set(xlabel=f"displacement along {axis} relative to the stationary-lens image (px)", ylabel="weight",
             yscale="log", title="PSFs")
    axes.legend(fontsize="small")
    return figure


def image_grid_figure(images, *, columns=2, width_in=12.0):
    """Several preview images with titles in a grid.

    Parameters
    ----------
    images : dict of str to ndarray
        Title to 8-bit (or float in [0, 1]) grey image, all the same shape.
    columns : int, optional
        Images per row.
    width_in : float, optional
        Figure width (inches).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    first = next(iter(images.values()))
    rows = math.ceil(len(images) / columns)
    height_in = width_in / columns * first.shape[0] / first.shape[1] * rows + 0.4 * rows
    figure = Figure(figsize=(width_in, height_in), layout="constrained")
    grid = np.atleast_1d(figure.subplots(rows, columns)).ravel()
    for axes, (title, image) in zip(grid, images.items()):
        axes.imshow(image, cmap="gray", vmin=0, vmax=255 if image.dtype == np.uint8 else 1, interpolation="lanczos")
        axes.set_title(title, fontsize="medium")
        axes.set_axis_off()
    for axes in grid[len(images):]:
        axes.set_axis_off()
    return figure


def mtf_figure(kernels, *, axis="x"):
    """MTFs of several PSFs along one axis (log scale).

    Parameters
    ----------
    kernels : dict of str to PathPSF
        Label to kernel.
    axis : {'x', 'y'}, optional
        Direction of the frequency axis.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    from lensmotion.psf import mtf

    figure = Figure(figsize=(10, 4), layout="constrained")
    axes = figure.subplots()
    for label, kernel in kernels.items():
        frequencies, modulation = mtf(kernel, axis=axis)
        axes.semilogy(frequencies, np.maximum(modulation, 1e-4), label=label)
    axes.set(xlabel=f"spatial frequency along {axis} (cycles/px)", ylabel="MTF", ylim=(1e-4, 1.1), title="MTF")
    axes.legend(fontsize="small")
    return figure


def hil_figure(result):
    """Figure of a firmware-in-the-loop run: commanded vs true path per axis, tracking error, and drive.

    Parameters
    ----------
    result : lensmotion.hil.HilResult

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    figure = Figure(figsize=(10, 8), layout="constrained")
    axes = figure.subplots(3, 1, sharex=True)
    t_ms = result.times_s * 1e3
    colours = ("tab:blue", "tab:orange")
    for axis, name in enumerate(("X", "Y")):
        axes[0].plot(t_ms, result.commanded_positions[:, axis], color=colours[axis], lw=1.0, ls="--",
                     label=f"{name} commanded")
        axes[0].plot(t_ms, result.true_positions[:, axis], color=colours[axis], lw=1.0, label=f"{name} true")
        axes[1].plot(t_ms, result.true_positions[:, axis] - result.commanded_positions[:, axis], color=colours[axis],
                     lw=0.8, label=f"{name}")
        if len(result.drive_duty):
            axes[2].step(np.arange(len(result.drive_duty)), result.drive_duty[:, axis], where="post",
                         color=colours[axis], lw=0.8, label=f"{name}")
    if result.exposure_trigger_tick is not None:
        for ax in axes:
            ax.axvspan(result.exposure_trigger_tick, result.exposure_trigger_tick + result.exposure_ticks,
                       color="0.9", zorder=0)
    axes[0].set_ylabel("lens position (positions)")
    axes[1].set_ylabel("true - commanded (positions)")
    axes[2].set_ylabel("drive (duty counts)")
    axes[2].set_xlabel("time (ms); shaded: exposure")
    rms = result.rms_tracking_error_positions.get("overall", float("nan"))
    axes[0].set_title(
        f"{result.program_name or 'program'}: rms tracking error over the exposure {rms:.2f} positions"
        + (f"; faults: {', '.join(result.faults)}" if result.faults else "")
    )
    for ax in axes:
        ax.legend(loc="upper right", fontsize="small")
        ax.grid(True, lw=0.3)
    return figure


def telemetry_figure(telemetry, *, title=""):
    """Figure of the controller's telemetry: reference and measured position per axis, their difference, drive.

    Parameters
    ----------
    telemetry : lensmotion.telemetry.Telemetry
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    figure = Figure(figsize=(10, 8), layout="constrained")
    axes = figure.subplots(3, 1, sharex=True)
    ticks = telemetry.program_tick
    colours = ("tab:blue", "tab:orange")
    for axis, name in enumerate(("X", "Y")):
        axes[0].plot(ticks, telemetry.reference[:, axis], color=colours[axis], lw=1.0, ls="--",
                     label=f"{name} reference")
        axes[0].plot(ticks, telemetry.measured[:, axis], color=colours[axis], lw=1.0, label=f"{name} measured")
        axes[1].plot(ticks, telemetry.measured[:, axis] - telemetry.reference[:, axis], color=colours[axis], lw=0.8,
                     label=name)
        axes[2].step(ticks, telemetry.drive[:, axis], where="post", color=colours[axis], lw=0.8, label=name)
    exposed = np.flatnonzero(telemetry.trigger)
    if exposed.size:
        for ax in axes:
            ax.axvspan(ticks[exposed[0]], ticks[exposed[-1]] + 1, color="0.9", zorder=0)
    axes[0].set_ylabel("position (positions)")
    axes[1].set_ylabel("measured - reference (positions)")
    axes[2].set_ylabel("drive (duty counts)")
    axes[2].set_xlabel("program tick (1 ms); shaded: exposure trigger")
    lost = f", {telemetry.lost_samples} samples lost" if telemetry.lost_samples else ""
    axes[0].set_title(f"{title or 'telemetry'}: {len(telemetry)} samples{lost}")
    for ax in axes:
        ax.legend(loc="upper right", fontsize="small")
        ax.grid(True, lw=0.3)
    return figure


def coverage_figure(programs, velocities_x_px_per_s, velocities_y_px_per_s, *, optics=None, distance_grid=None):
    """Which 2D object velocities a set of exposures covers: the share of covered frequency directions as an image.

    Parameters
    ----------
    programs : MotionProgram or sequence of MotionProgram
        One exposure or several of the same scene.
    velocities_x_px_per_s, velocities_y_px_per_s : array_like, shape (nx,), (ny,)
        The velocity grid's axes (px/s).
    optics : units.Optics, optional
    distance_grid : ndarray, shape (ny, nx), optional
        :func:`lensmotion.invariance2d.psf_distance_map` of one program over the same grid, drawn beside it.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    from lensmotion.invariance2d import invariant_region, stationary_coverage

    if not isinstance(programs, (list, tuple)):
        programs = [programs]
    vx, vy = np.asarray(velocities_x_px_per_s, float), np.asarray(velocities_y_px_per_s, float)
    grid = np.stack(np.meshgrid(vx, vy), axis=-1)
    coverage = stationary_coverage(programs, grid, optics=optics)
    panels = 1 if distance_grid is None else 2
    figure = Figure(figsize=(5.5 * panels, 4.6), layout="constrained")
    axes = figure.subplots(1, panels, squeeze=False)[0]
    extent = (vx[0], vx[-1], vy[0], vy[-1])
    shown = axes[0].imshow(coverage, origin="lower", extent=extent, vmin=0, vmax=1, cmap="viridis", aspect="equal")
    figure.colorbar(shown, ax=axes[0], label="share of frequency directions covered")
    for program in programs:
        vertices = invariant_region(program, optics=optics).vertices_px_per_s
        closed = np.vstack([vertices, vertices[:1]])
        axes[0].plot(closed[:, 0], closed[:, 1], "w-", lw=1)
    axes[0].set_title("stationary-phase coverage (white: each exposure's region)")
    if distance_grid is not None:
        shown = axes[1].imshow(distance_grid, origin="lower", extent=extent, vmin=0, vmax=2, cmap="magma",
                               aspect="equal")
        figure.colorbar(shown, ax=axes[1], label="L1 distance to the static PSF")
        axes[1].set_title("PSF distance from the static PSF")
    for ax in axes:
        ax.set_xlabel("object velocity x (px/s)")
        ax.set_ylabel("object velocity y (px/s)")
    return figure


def coded_figure(coded_exposure, *, n_frequencies=4096):
    """A coded exposure's chops over time and its code's spectrum against the all-open box of the same chops.

    Parameters
    ----------
    coded_exposure : lensmotion.coded.CodedExposure
    n_frequencies : int, optional
        DFT length (zero padding).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    from lensmotion.coded import code_dft_magnitude

    code = np.asarray(coded_exposure.code, dtype=float)
    figure = Figure(figsize=(11, 3.6), layout="constrained")
    left, right = figure.subplots(1, 2)
    times_ms = np.arange(code.size + 1) * coded_exposure.chop_s * 1e3
    left.stairs(code, times_ms, fill=True)
    left.set_xlabel("time in the exposure (ms)")
    left.set_ylabel("shutter open")
    left.set_title(f"{code.size} chops, {int(code.sum())} open")
    frequencies = np.arange(n_frequencies // 2 + 1) / n_frequencies
    right.semilogy(frequencies, code_dft_magnitude(code, n_frequencies)[: frequencies.size] / code.sum(),
                   label="code")
    right.semilogy(frequencies, np.maximum(code_dft_magnitude(np.ones_like(code), n_frequencies)[: frequencies.size]
                                           / code.size, 1e-6), label="box, all open")
    right.set_xlabel("frequency (cycles per chop)")
    right.set_ylabel("|DFT| / DC")
    right.set_ylim(1e-4, 1.5)
    right.legend(fontsize=8)
    right.set_title("the code has no zeros")
    return figure
