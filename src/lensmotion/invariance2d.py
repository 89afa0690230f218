"""Motion invariance in 2D: which object velocities a path (or a set of exposures) covers, and how well.

Criterion. A spatial frequency f of an object moving at image velocity v keeps a stationary-phase share of its
power (near the bound of Levin et al.) when the relative motion's projection onto f's direction comes to rest
during the exposure: the projection of ``u(t) = g x'(t) + v`` onto the unit vector of f changes sign. That holds for
every direction exactly when 0 lies in the convex hull of the relative velocities, i.e. when ``-v`` lies in the
convex hull of the path's image velocities (its hodograph). For a 1D parabola the hull is the segment [-v_max,
v_max] along its axis (the 1D range); for a circle of image speed S it is (nearly) the disc |v| <= S (Bando et al.);
for Cho et al.'s orthogonal pair each frame covers the directions its own axis projects onto, so the pair covers
|v| <= S in every direction when each sweep reaches sqrt(2) S (theory reference 1.4).

Besides that geometric region, :func:`psf_distance_map` gives the shift-minimised L1 distance of each velocity's
2D PSF from the static one over a grid, and :func:`power_spectrum_ratio` the PSF's power at chosen frequencies
against the 1D bound ``1 / (2 S T |f|)`` (integrated exactly over the path's segments).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lensmotion import units

__all__ = ["InvariantRegion", "path_image_velocities_px_per_s", "invariant_region", "stationary_coverage",
           "psf_distance_map", "power_spectrum_ratio"]


def path_image_velocities_px_per_s(program, *, optics=None):
    """Image velocities of the program's segments that overlap the exposure (the hodograph's vertices).

    Parameters
    ----------
    program : MotionProgram
    optics : units.Optics, optional

    Returns
    -------
    ndarray, shape (k, 2)
        ``(vx, vy)`` px/s, in time order.
    """
    optics = optics or units.Optics()
    times = program.waypoint_times_s
    start, end = program.exposure_start_s, program.exposure_start_s + program.exposure_s
    overlaps = (times[1:] > start) & (times[:-1] < end)
    return np.asarray(optics.positions_to_px(program.segment_velocities_positions_per_s()[overlaps]), dtype=float)


def _hull(points):
    """Convex hull of 2D points, counter-clockwise (Andrew's monotone chain; collinear points dropped)."""
    unique = sorted({(float(x), float(y)) for x, y in np.round(points, 9)})
    if len(unique) <= 2:
        return np.asarray(unique, dtype=float).reshape(-1, 2)

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for point in unique:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], point) <= 0:
            lower.pop()
        lower.append(point)
    for point in reversed(unique):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], point) <= 0:
            upper.pop()
        upper.append(point)
    return np.asarray(lower[:-1] + upper[:-1], dtype=float)


@dataclass(frozen=True)
class InvariantRegion:
    """The object image velocities a path covers in every frequency direction: a convex polygon.

    Attributes
    ----------
    vertices_px_per_s : ndarray, shape (k, 2)
        The polygon, counter-clockwise (a segment, k = 2, for a path along one axis).
    inscribed_speed_px_per_s : float
        The largest speed covered in every direction of motion: the distance from 0 to the polygon's boundary
        (0 when the polygon has no area or does not hold 0).
    """

    vertices_px_per_s: np.ndarray
    inscribed_speed_px_per_s: float

    def contains(self, velocities_px_per_s):
        """Whether each velocity lies in the region (boundary included).

        Parameters
        ----------
        velocities_px_per_s : array_like, shape (..., 2)

        Returns
        -------
        ndarray of bool, shape (...)
        """
        points = np.asarray(velocities_px_per_s, dtype=float)
        vertices = self.vertices_px_per_s
        if len(vertices) < 3:
            if len(vertices) == 1:
                return np.all(np.isclose(points, vertices[0]), axis=-1)
            a, b = vertices
            along = b - a
            t = np.einsum("...i,i->...", points - a, along) / float(along @ along)
            nearest = a + np.clip(t, 0, 1)[..., None] * along
            return np.linalg.norm(points - nearest, axis=-1) <= 1e-9 * (1 + np.linalg.norm(along))
        edges = np.roll(vertices, -1, axis=0) - vertices
        relative = points[..., None, :] - vertices
        crosses = edges[:, 0] * relative[..., 1] - edges[:, 1] * relative[..., 0]
        return np.all(crosses >= -1e-9 * np.abs(edges).max(), axis=-1)

    def plot(self, ax=None):
        """Draw the region's polygon (or segment) in the velocity plane, with its inscribed circle.

        Parameters
        ----------
        ax : matplotlib.axes.Axes, optional
            Where to draw (default a new figure).

        Returns
        -------
        matplotlib.figure.Figure
        """
        from matplotlib.figure import Figure

        if ax is None:
            ax = Figure(figsize=(5, 5), layout="constrained").add_subplot()
        vertices = self.vertices_px_per_s
        closed = np.vstack([vertices, vertices[:1]])
        ax.fill(closed[:, 0], closed[:, 1], alpha=0.25, label="covered in every direction")
        ax.plot(closed[:, 0], closed[:, 1], "-")
        angles = np.linspace(0.0, 2.0 * np.pi, 181)
        radius = self.inscribed_speed_px_per_s
        ax.plot(radius * np.cos(angles), radius * np.sin(angles), "--", label=f"|v| <= {radius:.1f} px/s")
        ax.set_aspect("equal")
        ax.set_xlabel("object velocity x (px/s)")
        ax.set_ylabel("object velocity y (px/s)")
        ax.legend(fontsize=8)
        return ax.figure

    def to_dict(self, optics=None):
        """JSON-ready form, with the inscribed speed also in m/s at the optics' subject distance."""
        optics = optics or units.Optics()
        return {"vertices_px_per_s": self.vertices_px_per_s.tolist(),
                "inscribed_speed_px_per_s": self.inscribed_speed_px_per_s,
                "inscribed_speed_m_per_s": float(optics.px_per_s_to_object_velocity(self.inscribed_speed_px_per_s))}


def invariant_region(program, *, optics=None):
    """The :class:`InvariantRegion` of one exposure: the convex hull of minus its path's image velocities.

    Parameters
    ----------
    program : MotionProgram
    optics : units.Optics, optional

    Returns
    -------
    InvariantRegion
    """
    vertices = _hull(-path_image_velocities_px_per_s(program, optics=optics))
    inscribed = 0.0
    if len(vertices) >= 3:
        edges = np.roll(vertices, -1, axis=0) - vertices
        lengths = np.linalg.norm(edges, axis=1)
        # signed distance of 0 from each edge's line, positive inside (counter-clockwise polygon)
        distances = (edges[:, 0] * -vertices[:, 1] - edges[:, 1] * -vertices[:, 0]) / lengths
        inscribed = max(0.0, float(distances.min()))
    return InvariantRegion(vertices, inscribed)


def stationary_coverage(programs, velocities_px_per_s, *, optics=None, n_directions=360):
    """Share of frequency directions for which some exposure's relative motion comes to rest, per velocity.

    Parameters
    ----------
    programs : MotionProgram or sequence of MotionProgram
        One exposure, or several of the same scene (e.g. Cho et al.'s orthogonal pair).
    velocities_px_per_s : array_like, shape (..., 2)
        Object image velocities.
    optics : units.Optics, optional
    n_directions : int, optional
        Directions sampled over half a turn.

    Returns
    -------
    ndarray, shape (...)
        In [0, 1]; 1 where every direction is covered.
    """
    if not isinstance(programs, (list, tuple)):
        programs = [programs]
    points = np.asarray(velocities_px_per_s, dtype=float)
    angles = np.arange(n_directions) * np.pi / n_directions
    directions = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    covered = np.zeros(points.shape[:-1] + (n_directions,), dtype=bool)
    for program in programs:
        lens = path_image_velocities_px_per_s(program, optics=optics) @ directions.T
        low, high = lens.min(axis=0), lens.max(axis=0)
        object_along = points @ directions.T
        covered |= (low + object_along <= 0) & (high + object_along >= 0)
    return covered.mean(axis=-1)


def _aligned_l1(kernel, static):
    """Shift-minimised L1 distance of two 2D kernels (integer shifts about the cross-correlation peak)."""
    (kr, kc), (sr, sc) = kernel.shape, static.shape
    rows, cols = kr + sr, kc + sc
    correlation = np.fft.irfft2(np.fft.rfft2(kernel, (rows, cols)) * np.conj(np.fft.rfft2(static, (rows, cols))),
                                (rows, cols))
    lag_r, lag_c = np.unravel_index(np.argmax(correlation), correlation.shape)
    lag_r = lag_r - rows if lag_r >= kr else lag_r
    lag_c = lag_c - cols if lag_c >= kc else lag_c
    # kernel[n + lag] matches static[n]: the kernel goes at offset -lag from the static kernel's origin
    canvas_shape = (2 * kr + sr + 4, 2 * kc + sc + 4)
    static_canvas = np.zeros(canvas_shape)
    static_canvas[kr + 2:kr + 2 + sr, kc + 2:kc + 2 + sc] = static
    best = np.inf
    for shift_r in range(-lag_r - 1, -lag_r + 2):
        for shift_c in range(-lag_c - 1, -lag_c + 2):
            top, left = kr + 2 + shift_r, kc + 2 + shift_c
            if top < 0 or left < 0 or top + kr > canvas_shape[0] or left + kc > canvas_shape[1]:
                continue
            placed = np.zeros(canvas_shape)
            placed[top:top + kr, left:left + kc] = kernel
            best = min(best, float(np.abs(placed - static_canvas).sum()))
    return best


def psf_distance_map(program, velocities_x_px_per_s, velocities_y_px_per_s, *, optics=None, rate_hz=20_000):
    """Shift-minimised L1 distance of each velocity's 2D PSF from the static PSF, over a grid of velocities.

    Parameters
    ----------
    program : MotionProgram
    velocities_x_px_per_s, velocities_y_px_per_s : array_like, shape (nx,), (ny,)
        The grid's axes (px/s).
    optics : units.Optics, optional
    rate_hz : float, optional
        Path sampling rate.

    Returns
    -------
    ndarray, shape (ny, nx)
        In [0, 2]: 0 for the same kernel up to a shift, 2 for disjoint ones.
    """
    from lensmotion.psf import program_psf

    static = program_psf(program, optics=optics, rate_hz=rate_hz).kernel
    grid = np.zeros((len(velocities_y_px_per_s), len(velocities_x_px_per_s)))
    for row, vy in enumerate(velocities_y_px_per_s):
        for col, vx in enumerate(velocities_x_px_per_s):
            kernel = program_psf(program, (float(vx), float(vy)), optics=optics, rate_hz=rate_hz).kernel
            grid[row, col] = _aligned_l1(kernel, static)
    return grid


def power_spectrum_ratio(program, velocity_px_per_s, frequencies_cycles_per_px, *, speed_px_per_s, optics=None):
    """|H_v(f)|^2 of one exposure's PSF, times the 1D bound's inverse 2 S T |f|, at chosen frequencies.

    ``H_v(f) = (1 / T) int exp(-2 pi i f . d(t)) dt`` with ``d(t) = g x(t) + v t`` px, integrated exactly over the
    commanded path's constant-velocity segments (no kernel binning; it is
    :func:`lensmotion.multiframe.joint_power_spectrum_ratio` of one frame). The bound is Levin et al.'s for objects
    moving up to ``speed_px_per_s`` over the exposure T.

    Parameters
    ----------
    program : MotionProgram
    velocity_px_per_s : (float, float)
        Object image velocity.
    frequencies_cycles_per_px : array_like, shape (m, 2)
        Spatial frequencies ``(fx, fy)``.
    speed_px_per_s : float
        S of the bound.
    optics : units.Optics, optional

    Returns
    -------
    ndarray, shape (m,)
    """
    from lensmotion.multiframe import joint_power_spectrum_ratio

    return joint_power_spectrum_ratio(program, velocity_px_per_s, frequencies_cycles_per_px,
                                      speed_px_per_s=speed_px_per_s, optics=optics)
