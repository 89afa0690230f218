"""Matplotlib figures of motion designs and PSFs; drawing only, no computation beyond what a plot needs."""

from __future__ import annotations

import numpy as np

from lensmotion import units
from lensmotion.atomic import atomic_path

__all__ = ["design_figure", "save_figure"]


def save_figure(figure, path, *, dpi=110):
    """Save a matplotlib figure atomically (PNG, SVG or PDF by the file's suffix)."""
    with atomic_path(path) as temporary:
        figure.savefig(temporary, dpi=dpi, format=str(path).rsplit(".", 1)[-1].lower())


def design_figure(program, *, optics=None, velocity_fractions=(0.0, 0.5, 0.9, 1.2), rate_hz=20_000):
    """Figure of a program: lens path over time, PSFs at several scene velocities, and their MTFs.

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

    from lensmotion.invariance import summarize_program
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
    path_axes.set(xlabel="time from first command (ms)", ylabel="lens position (counts)",
                  title=f"{program.name} lens path")
    path_axes.legend(loc="best", fontsize="small")

    reference_speed = summary.v_max_px_per_s or 1000.0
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
