"""Motion-invariance analysis: velocity ranges, the L1 invariance metric, and a design summary of a program.

Metric. Two PSFs are compared by the shift-minimised L1 distance ``min_s sum |h_v(x - s) - h_0(x)|`` (0 for
identical kernels up to a shift, 2 for disjoint ones). For the ideal parabola it equals ``|v| / v_max``
inside the invariance range (theory reference 1.2), so it reads as the fraction of light that a velocity
moves away from the static kernel.

Range. A scene velocity is inside the invariance range when the relative image motion ``g v_lens(t) + v``
comes to rest at some time in the exposure (the parabola's vertex exists, theory reference 1.2), i.e. when
``-v`` lies between the lowest and highest image velocities of the lens path during the exposure.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from lensmotion import units
from lensmotion.psf import PathPSF, program_psf

__all__ = ["invariance_distance", "invariant_velocity_range_px_per_s", "invariance_profile", "DesignSummary",
           "summarize_program", "moves_along_both_axes"]


def _aligned(kernel):
    return kernel.kernel if isinstance(kernel, PathPSF) else np.atleast_2d(np.asarray(kernel, dtype=float))


def invariance_distance(psf_v, psf_0, *, axis="x"):
    """Shift-minimised L1 distance between two kernels projected onto ``axis``.

    Parameters
    ----------
    psf_v, psf_0 : PathPSF or array_like
        Kernels on the same bin grid, each summing to 1.
    axis : {'x', 'y'}, optional
        Projection axis for 2D kernels.

    Returns
    -------
    float
        ``min over integer bin shifts s of sum |h_v(x - s) - h_0(x)|``, in [0, 2].
    """
    profiles = []
    for kernel in (psf_v, psf_0):
        array = _aligned(kernel)
        profile = array.sum(axis=0 if axis == "x" else 1)
        profiles.append(profile / profile.sum())
    first, second = profiles
    size = len(first) + len(second) - 1
    correlation = np.fft.irfft(np.fft.rfft(first, 2 * size) * np.conj(np.fft.rfft(second, 2 * size)), 2 * size)
    lags = np.concatenate([np.arange(0, size), np.arange(-size, 0)])
    candidates = {int(lags[np.argmax(correlation)]), int(np.argmax(first) - np.argmax(second))}
    best = np.inf
    for centre in candidates:
        for lag in range(centre - 3, centre + 4):
            offset = max(0, -lag)
            length = max(len(first), len(second) + lag) + offset
            a = np.zeros(length + abs(lag) + 1)
            b = np.zeros_like(a)
            a[offset:offset + len(first)] = first
            b[offset + lag:offset + lag + len(second)] = second
            best = min(best, float(np.abs(a - b).sum()))
    return best


def moves_along_both_axes(program):
    """True when the lens travels along both axes during the exposure (each more than 5% of the other's travel).

    Such paths (crosses, stars, circles, custom kernels) make 2D PSFs; a velocity range of motion invariance
    along one axis has no meaning for them.

    Parameters
    ----------
    program : MotionProgram
        The program.
    """
    start, end = program.exposure_start_s, program.exposure_start_s + program.exposure_s
    times = program.waypoint_times_s
    positions = program.position_at(np.concatenate([[start, end], times[(times > start) & (times < end)]]))
    travel = np.ptp(positions, axis=0)
    return bool(travel.min() > 0.05 * travel.max() > 0)


def invariant_velocity_range_px_per_s(program, *, optics=None, axis="x"):
    """Scene image velocities along ``axis`` for which the relative motion comes to rest during the exposure.

    Parameters
    ----------
    program : MotionProgram
        The lens program.
    optics : Optics, optional
        Lens-to-image geometry (sign of g included).
    axis : {'x', 'y'}, optional
        Image axis of scene motion.

    Returns
    -------
    tuple of float
        ``(low, high)`` in px/s; ``(0.0, 0.0)`` for a lens at rest.
    """
    from lensmotion.invariance2d import path_image_velocities_px_per_s

    image_velocities = path_image_velocities_px_per_s(program, optics=optics)[:, 0 if axis == "x" else 1]
    return float(-image_velocities.max()) + 0.0, float(-image_velocities.min()) + 0.0


def invariance_profile(program, velocities_px_per_s, *, optics=None, axis="x", rate_hz=20_000):
    """L1 invariance distance of the PSF at each scene velocity from the static PSF.

    Parameters
    ----------
    program : MotionProgram
        The lens program (ideal path).
    velocities_px_per_s : array_like, shape (k,)
        Scene image velocities along ``axis``.
    optics : Optics, optional
        Lens-to-image geometry.
    axis : {'x', 'y'}, optional
        Direction of scene motion.
    rate_hz : float, optional
        Path sampling rate.

    Returns
    -------
    ndarray, shape (k,)
        Shift-minimised L1 distances (see :func:`invariance_distance`).
    """
    static = program_psf(program, optics=optics, rate_hz=rate_hz)
    distances = []
    for velocity in np.asarray(velocities_px_per_s, dtype=float):
        vector = (velocity, 0.0) if axis == "x" else (0.0, velocity)
        distances.append(invariance_distance(program_psf(program, vector, optics=optics, rate_hz=rate_hz), static,
                                             axis=axis))
    return np.array(distances)


@dataclass(frozen=True)
class DesignSummary:
    """The motion-design figures of a program (what `lensmotion design` prints).

    Attributes
    ----------
    designer : str
        Name of the designer.
    exposure_s : float
        Exposure time T.
    v_max_positions_per_s : float
        Exact highest lens speed during the exposure.
    v_max_eq3_positions_per_s : float or None
        The paper's eq. 3 value for parabolic programs, else None.
    v_max_px_per_s : float
        Highest image speed of the lens path.
    v_max_m_per_s : float
        Object speed at the subject distance that moves its image at ``v_max_px_per_s``.
    psf_length_px : float
        Extent of the static PSF along the motion axis, N = |g| x (travel during the exposure).
    invariant_velocity_range_px_per_s : tuple of float or None
        ``(low, high)`` scene image velocities with a stationary point (see module docstring); None for paths
        that move along both axes (:func:`moves_along_both_axes`).
    invariant_velocity_range_m_per_s : tuple of float or None
        The same in object space.
    axis : str
        Image axis of the analysis.
    optics : dict
        The optics used.
    invariant_region : dict
        The 2D region of object image velocities covered in every frequency direction
        (:func:`lensmotion.invariance2d.invariant_region`, ``to_dict``): polygon vertices (px/s) and the largest
        speed covered in every direction (px/s and m/s; 0 for a path along one axis, whose region is the 1D range).
    program : MotionProgram or None
        The program summarised (for :meth:`plot`; not part of :meth:`to_dict`).
    """

    designer: str
    exposure_s: float
    v_max_positions_per_s: float
    v_max_eq3_positions_per_s: float | None
    v_max_px_per_s: float
    v_max_m_per_s: float
    psf_length_px: float
    invariant_velocity_range_px_per_s: tuple
    invariant_velocity_range_m_per_s: tuple
    axis: str
    optics: dict
    invariant_region: dict = None
    program: object = field(default=None, compare=False, repr=False)

    def to_dict(self):
        """JSON-ready dict (the figures; the program is left out)."""
        data = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "program"}
        for key in ("invariant_velocity_range_px_per_s", "invariant_velocity_range_m_per_s"):
            data[key] = None if data[key] is None else list(data[key])
        data["optics"] = dict(data["optics"])
        return data

    def plot(self, path=None):
        """The program's path, PSFs and MTFs (:func:`lensmotion.plots.design_figure`), saved to ``path`` if given.

        Parameters
        ----------
        path : str or os.PathLike, optional
            PNG, SVG or PDF file.

        Returns
        -------
        matplotlib.figure.Figure
        """
        from lensmotion import plots

        if self.program is None:
            raise ValueError("this summary holds no program to plot (build it with summarize_program)")
        figure = plots.design_figure(self.program, optics=units.Optics(**self.optics))
        if path is not None:
            plots.save_figure(figure, path)
        return figure


def summarize_program(program, *, optics=None, axis=None):
    """Compute the :class:`DesignSummary` of a program.

    Parameters
    ----------
    program : MotionProgram
        The program.
    optics : Optics, optional
        Lens-to-image geometry (default ``Optics()``).
    axis : {'x', 'y'}, optional
        Motion axis; default the program's design axis, else the axis with more travel.

    Returns
    -------
    DesignSummary
    """
    from lensmotion.designers import eq3_v_max_positions_per_s
    from lensmotion.invariance2d import invariant_region

    optics = optics or units.Optics()
    start, end = program.exposure_start_s, program.exposure_start_s + program.exposure_s
    times = program.waypoint_times_s
    key_times = np.concatenate([[start, end], times[(times > start) & (times < end)]])
    positions = program.position_at(key_times)
    travel = positions.max(axis=0) - positions.min(axis=0)
    if axis is None:
        axis = program.design.get("axis") or ("x" if travel[0] >= travel[1] else "y")
    index = 0 if axis == "x" else 1
    v_max_positions_per_s = program.max_segment_speed_positions_per_s()
    v_max_px_per_s = abs(optics.positions_to_px(v_max_positions_per_s))
    eq3 = None
    if program.name == "parabolic":
        eq3 = float(eq3_v_max_positions_per_s(program.exposure_s, program.design["displacement_positions"],
                                              program.design["n_segments"]))
    if moves_along_both_axes(program):
        range_px_per_s = range_m_per_s = None
    else:
        range_px_per_s = invariant_velocity_range_px_per_s(program, optics=optics, axis=axis)
        range_m_per_s = tuple(float(optics.px_per_s_to_object_velocity(v)) + 0.0 for v in range_px_per_s)
    return DesignSummary(
        designer=program.name,
        exposure_s=program.exposure_s,
        v_max_positions_per_s=v_max_positions_per_s,
        v_max_eq3_positions_per_s=eq3,
        v_max_px_per_s=float(v_max_px_per_s),
        v_max_m_per_s=float(optics.px_per_s_to_object_velocity(v_max_px_per_s)),
        psf_length_px=float(abs(optics.positions_to_px(travel[index]))),
        invariant_velocity_range_px_per_s=range_px_per_s,
        invariant_velocity_range_m_per_s=range_m_per_s,
        axis=axis,
        optics=optics.to_dict(),
        invariant_region=invariant_region(program, optics=optics).to_dict(optics),
        program=program,
    )
