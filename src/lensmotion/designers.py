"""Designers: pure functions that build motion programs (parabolic, linear, hold, cross, star, circle, polyline, from_kernel,
orthogonal_pair).

Every designer returns a :class:`~lensmotion.program.MotionProgram` whose first segment holds the start
point for ``settle_s`` (the pre-roll that lets the controller settle after the jump to the start, theory
reference 3.7), followed by the exposure. Segment boundaries are snapped to whole 1 kHz ticks by rounding
the cumulative times, so equal-duration segments differ by at most one tick when ``exposure_s / n`` is not
a whole number of ticks; waypoints are placed on the ideal curve at the snapped times.
"""

from __future__ import annotations

import math

import numpy as np

from lensmotion import units
from lensmotion.program import MAX_PROGRAM_DURATION_S, ActuatorLimits, MotionProgram, ProgramError, Segment

__all__ = [
    "DEFAULT_SETTLE_S",
    "parabolic",
    "linear",
    "hold",
    "cross",
    "star",
    "circle",
    "polyline",
    "from_kernel",
    "shape_kernel",
    "SHAPE_KERNELS",
    "eq3_v_max_positions_per_s",
    "orthogonal_pair",
]

#: Default pre-roll hold at the start point before the exposure (s).
DEFAULT_SETTLE_S = 0.2

_CENTRE = (float(units.CENTRE_POSITION), float(units.CENTRE_POSITION))


def eq3_v_max_positions_per_s(exposure_s, displacement_positions, n_segments):
    """Peak lens speed of the N_s-segment parabola, the paper's eq. 3: v_max = 4d/T (1 - 1/N_s).

    Parameters
    ----------
    exposure_s : float or ndarray
        Exposure time T (s).
    displacement_positions : float or ndarray
        Displacement d (positions).
    n_segments : int or ndarray
        Number of constant-velocity segments N_s.

    Returns
    -------
    float or ndarray
        v_max in positions/s.
    """
    return 4.0 * np.asarray(displacement_positions, float) / np.asarray(exposure_s, float) * (
        1.0 - 1.0 / np.asarray(n_segments, float)
    )


def _check_positive(value, name):
    if not (isinstance(value, (int, float, np.integer, np.floating)) and math.isfinite(value) and value > 0):
        raise ProgramError(f"{name} must be a positive finite number, got {value!r}")


def _snapped_boundaries_s(start_s, duration_s, count):
    """``count + 1`` tick-aligned times splitting ``[start_s, start_s + duration_s]`` into near-equal parts."""
    start_ticks = units.seconds_to_ticks(start_s)
    total_ticks = units.seconds_to_ticks(duration_s)
    if total_ticks < count:
        raise ProgramError(
            f"{count} segments do not fit in {duration_s * 1e3:g} ms: each needs at least one "
            f"{units.TICK_S * 1e3:g} ms control tick"
        )
    ticks = np.floor(np.arange(count + 1) * total_ticks / count + 0.5).astype(np.int64)
    return units.ticks_to_seconds(start_ticks + ticks)


def _check_timing(exposure_s, settle_s):
    _check_positive(exposure_s, "exposure_s")
    if not (math.isfinite(settle_s) and settle_s >= units.TICK_S):
        raise ProgramError(f"settle_s must be at least one control tick, got {settle_s!r}")
    for name, value in (("exposure_s", exposure_s), ("settle_s", settle_s)):
        if value > MAX_PROGRAM_DURATION_S:
            raise ProgramError(f"{name} = {value:g} s is longer than the {MAX_PROGRAM_DURATION_S:g} s a program may "
                               "last")
    for name, value in (("exposure_s", exposure_s), ("settle_s", settle_s)):
        if not units.is_tick_aligned(value):
            raise ProgramError(f"{name} = {value:g} s is not a whole number of {units.TICK_S * 1e3:g} ms ticks")


def _build(name, design, times_s, points, exposure_start_s, exposure_s, limits):
    """Program from absolute waypoint times (first = 0) and points; drops zero-length pieces."""
    points = np.asarray(points, dtype=float)
    segments = []
    for index in range(1, len(times_s)):
        duration_s = round(times_s[index] - times_s[index - 1], 9)
        if duration_s > 0:
            segments.append(Segment(tuple(points[index]), duration_s))
    program = MotionProgram(
        start_positions=tuple(points[0]),
        segments=tuple(segments),
        exposure_start_s=exposure_start_s,
        exposure_s=exposure_s,
        name=name,
        design=design,
        limits=None if limits is None or limits == ActuatorLimits() else limits,
    )
    return program.check_feasible(limits)


def _axis_vector(axis):
    if axis not in ("x", "y"):
        raise ProgramError(f"axis must be 'x' or 'y', got {axis!r}")
    return np.array([1.0, 0.0]) if axis == "x" else np.array([0.0, 1.0])


def parabolic(
    exposure_s,
    displacement_positions,
    n_segments,
    *,
    axis="x",
    direction=1,
    centre_positions=_CENTRE,
    settle_s=DEFAULT_SETTLE_S,
    limits=None,
):
    """Motion-invariant parabola x(t) = X0 + (4d/T^2)(t - T/2)^2 in N_s constant-velocity segments.

    Waypoints are ``x_k = X0 + d (2 t_k / T - 1)^2`` at the (tick-snapped) times ``t_k ~ k T / N_s``: the lens
    starts at X0 + d, stops at the vertex X0 at mid-exposure and returns to X0 + d (paper, section 3).

    Parameters
    ----------
    exposure_s : float
        Exposure time T (s), whole ticks.
    displacement_positions : float
        Displacement d between the vertex and the ends (positions), > 0.
    n_segments : int
        Number of segments N_s >= 2.
    axis : {'x', 'y'}, optional
        Lens axis to move along.
    direction : {1, -1}, optional
        Side of the vertex the path lies on: +1 puts the ends at X0 + d (initial velocity towards -),
        -1 at X0 - d.
    centre_positions : tuple of float, optional
        ``(x, y)`` centre of the path's extent (default the lens centre); the vertex sits d/2 from it.
    settle_s : float, optional
        Pre-roll hold at the start point before the exposure (s).
    limits : ActuatorLimits, optional
        Actuator limits to check (default ``ActuatorLimits()``).

    Returns
    -------
    MotionProgram
    """
    _check_timing(exposure_s, settle_s)
    _check_positive(displacement_positions, "displacement_positions")
    if not (isinstance(n_segments, (int, np.integer)) and n_segments >= 2):
        raise ProgramError(f"n_segments must be an integer >= 2, got {n_segments!r}")
    if direction not in (1, -1):
        raise ProgramError(f"direction must be +1 or -1, got {direction!r}")
    unit = _axis_vector(axis) * direction
    centre = np.asarray(centre_positions, dtype=float)
    window = units.SAFE_MAX_POSITION - units.SAFE_MIN_POSITION
    if displacement_positions > window:
        raise ProgramError(f"displacement_positions = {displacement_positions:g} does not fit the safe window "
                           f"[{units.SAFE_MIN_POSITION}, {units.SAFE_MAX_POSITION}] that the lens may travel ({window} "
                           "positions wide)")
    vertex = centre - unit * displacement_positions / 2.0
    boundaries_s = _snapped_boundaries_s(settle_s, exposure_s, int(n_segments))
    phase = (boundaries_s - settle_s) / exposure_s
    points = vertex + unit * (displacement_positions * (2.0 * phase - 1.0) ** 2)[:, None]
    times_s = np.concatenate([[0.0], boundaries_s])
    points = np.vstack([points[:1], points])
    design = {
        "designer": "parabolic",
        "exposure_s": exposure_s,
        "displacement_positions": float(displacement_positions),
        "n_segments": int(n_segments),
        "axis": axis,
        "direction": direction,
        "centre_positions": list(map(float, centre)),
        "vertex_positions": list(map(float, vertex)),
        "settle_s": settle_s,
    }
    return _build("parabolic", design, times_s, points, settle_s, exposure_s, limits)


def linear(exposure_s, start_positions, end_positions, *, settle_s=DEFAULT_SETTLE_S, limits=None):
    """Constant-velocity motion from ``start_positions`` to ``end_positions`` over the exposure.

    Parameters
    ----------
    exposure_s : float
        Exposure time (s), whole ticks.
    start_positions, end_positions : tuple of float
        ``(x, y)`` positions.
    settle_s : float, optional
        Pre-roll hold (s).
    limits : ActuatorLimits, optional
        Actuator limits to check.

    Returns
    -------
    MotionProgram
    """
    _check_timing(exposure_s, settle_s)
    points = [start_positions, start_positions, end_positions]
    times_s = [0.0, settle_s, settle_s + exposure_s]
    design = {"designer": "linear", "exposure_s": exposure_s, "start_positions": list(map(float, start_positions)),
              "end_positions": list(map(float, end_positions)), "settle_s": settle_s}
    return _build("linear", design, times_s, points, settle_s, exposure_s, limits)


def hold(exposure_s, position=_CENTRE, *, settle_s=DEFAULT_SETTLE_S):
    """A stationary lens at ``position`` for the whole exposure (the reference capture).

    Parameters
    ----------
    exposure_s : float
        Exposure time (s), whole ticks.
    position : tuple of float, optional
        ``(x, y)`` positions (default the centre).
    settle_s : float, optional
        Pre-roll hold (s).

    Returns
    -------
    MotionProgram
    """
    _check_timing(exposure_s, settle_s)
    points = [position, position]
    times_s = [0.0, settle_s + exposure_s]
    design = {"designer": "hold", "exposure_s": exposure_s, "position": list(map(float, position)), "settle_s": settle_s}
    return _build("hold", design, times_s, points, settle_s, exposure_s, None)


def _radial_burst(name, directions, exposure_s, arm_length_positions, fraction, centre_positions, motion_start_fraction,
                  settle_s, limits, design_extra):
    """Stationary at the centre except for out-and-back legs along ``directions`` during ``fraction`` of T."""
    _check_timing(exposure_s, settle_s)
    _check_positive(arm_length_positions, "arm_length_positions")
    if not 0 < fraction <= 1:
        raise ProgramError(f"fraction must be in (0, 1], got {fraction!r}")
    if not 0 <= motion_start_fraction <= 1 - fraction:
        raise ProgramError(f"motion_start_fraction must be in [0, 1 - fraction], got {motion_start_fraction!r}")
    centre = np.asarray(centre_positions, dtype=float)
    legs = []
    for direction in directions:
        tip = centre + arm_length_positions * np.asarray(direction, dtype=float)
        legs += [tip, centre]
    motion_ticks = units.seconds_to_ticks(fraction * exposure_s, strict=False)
    design = {"designer": name, "exposure_s": exposure_s, "arm_length_positions": float(arm_length_positions),
              "fraction": fraction, "centre_positions": list(map(float, centre)),
              "motion_start_fraction": motion_start_fraction, "settle_s": settle_s, **design_extra}
    # Each leg goes out (or back) at constant speed and reverses at its end: it needs the time to stay within the
    # speed limit (L / v_max) and to reverse within the acceleration limit (2 v over the leg: sqrt(2 L / a_max)).
    actuator = limits or ActuatorLimits()
    leg_s = max(arm_length_positions / actuator.max_speed_positions_per_s,
                math.sqrt(2.0 * arm_length_positions / actuator.max_acceleration_positions_per_s2))
    needed_ticks = len(legs) * math.ceil(leg_s / units.TICK_S - 1e-9)
    if needed_ticks > motion_ticks:
        total_ticks = units.seconds_to_ticks(exposure_s)
        if needed_ticks > total_ticks:
            raise ProgramError(f"{len(legs) // 2} arms of {arm_length_positions:g} positions need "
                               f"{needed_ticks} ms within the actuator limits, more than the {total_ticks} ms "
                               "exposure: use shorter arms, fewer arms or a longer exposure")
        used = needed_ticks / total_ticks
        design["scaled_to_limits"] = {
            "fraction_requested": fraction, "fraction_used": used,
            "note": f"the burst takes {needed_ticks} ms instead of {motion_ticks} ms (fraction {used:.3g} instead of "
                    f"{fraction:g}) so that its speed and reversals stay within the actuator limits"}
        motion_ticks = needed_ticks
        motion_start_fraction = min(motion_start_fraction, 1.0 - used)
    motion_s = units.ticks_to_seconds(motion_ticks)
    offset_s = units.ticks_to_seconds(units.seconds_to_ticks(motion_start_fraction * exposure_s, strict=False))
    boundaries_s = _snapped_boundaries_s(settle_s + offset_s, motion_s, len(legs))
    times_s = np.concatenate([[0.0], boundaries_s, [settle_s + exposure_s]])
    points = [centre, centre] + legs + [centre]
    return _build(name, design, times_s, points, settle_s, exposure_s, limits)


def cross(exposure_s, arm_length_positions, *, fraction=0.1, centre_positions=_CENTRE, motion_start_fraction=0.45,
          settle_s=DEFAULT_SETTLE_S, limits=None):
    """The cross-screen emulation: '+' arms traced out and back during ``fraction`` of the exposure.

    The lens rests at the centre for the other ``1 - fraction`` of the exposure (paper, section 6: 10%). The
    legs run +x, -x, +y, -y, each out and back at constant speed. When that share of the exposure is too short for
    the arms within the actuator limits, the burst is lengthened to the shortest that fits, and
    ``program.design["scaled_to_limits"]`` says so (the arms keep their length: they set the streaks' length).

    Parameters
    ----------
    exposure_s : float
        Exposure time (s), whole ticks.
    arm_length_positions : float
        Length of each arm (positions).
    fraction : float, optional
        Share of the exposure spent moving (default 0.1).
    centre_positions : tuple of float, optional
        ``(x, y)`` resting point.
    motion_start_fraction : float, optional
        When the burst starts, as a fraction of the exposure (default 0.45: centred).
    settle_s : float, optional
        Pre-roll hold (s).
    limits : ActuatorLimits, optional
        Actuator limits to check.

    Returns
    -------
    MotionProgram
    """
    directions = [(1, 0), (-1, 0), (0, 1), (0, -1)]
    return _radial_burst("cross", directions, exposure_s, arm_length_positions, fraction, centre_positions,
                         motion_start_fraction, settle_s, limits, {})


def star(exposure_s, arm_length_positions, n_arms, *, fraction=0.1, angle_deg=0.0, centre_positions=_CENTRE,
         motion_start_fraction=0.45, settle_s=DEFAULT_SETTLE_S, limits=None):
    """A star of ``n_arms`` arms at equal angles, traced out and back during ``fraction`` of the exposure.

    Parameters
    ----------
    exposure_s : float
        Exposure time (s), whole ticks.
    arm_length_positions : float
        Length of each arm (positions).
    n_arms : int
        Number of arms (>= 1); 4 with ``angle_deg=0`` is the cross.
    fraction, centre_positions, motion_start_fraction, settle_s, limits
        As for :func:`cross`.
    angle_deg : float, optional
        Direction of the first arm, degrees counter-clockwise from +x.

    Returns
    -------
    MotionProgram
    """
    if not (isinstance(n_arms, (int, np.integer)) and n_arms >= 1):
        raise ProgramError(f"n_arms must be a positive integer, got {n_arms!r}")
    angles = np.deg2rad(angle_deg) + 2 * np.pi * np.arange(n_arms) / n_arms
    directions = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    return _radial_burst("star", directions, exposure_s, arm_length_positions, fraction, centre_positions,
                         motion_start_fraction, settle_s, limits, {"n_arms": int(n_arms), "angle_deg": angle_deg})


def circle(exposure_s, radius_positions, *, n_vertices=64, revolutions=1, centre_positions=_CENTRE,
           settle_s=DEFAULT_SETTLE_S, limits=None):
    """A circle traced at constant speed during the whole exposure (a ring PSF), as an inscribed polygon.

    Parameters
    ----------
    exposure_s : float
        Exposure time (s), whole ticks.
    radius_positions : float
        Radius (positions).
    n_vertices : int, optional
        Polygon vertices per revolution.
    revolutions : int, optional
        Number of turns.
    centre_positions : tuple of float, optional
        ``(x, y)`` centre.
    settle_s : float, optional
        Pre-roll hold (s) at the first vertex.
    limits : ActuatorLimits, optional
        Actuator limits to check.

    Returns
    -------
    MotionProgram
    """
    _check_timing(exposure_s, settle_s)
    _check_positive(radius_positions, "radius_positions")
    count = int(n_vertices) * int(revolutions)
    if count < 3:
        raise ProgramError("a circle needs at least 3 vertices")
    boundaries_s = _snapped_boundaries_s(settle_s, exposure_s, count)
    angles = 2 * np.pi * np.arange(count + 1) / n_vertices
    centre = np.asarray(centre_positions, dtype=float)
    points = centre + radius_positions * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    times_s = np.concatenate([[0.0], boundaries_s])
    points = np.vstack([points[:1], points])
    design = {"designer": "circle", "exposure_s": exposure_s, "radius_positions": float(radius_positions),
              "n_vertices": int(n_vertices), "revolutions": int(revolutions),
              "centre_positions": list(map(float, centre)), "settle_s": settle_s}
    return _build("circle", design, times_s, points, settle_s, exposure_s, limits)


def polyline(points_positions, times_s, *, settle_s=DEFAULT_SETTLE_S, limits=None):
    """An arbitrary path through points reached at given times.

    Parameters
    ----------
    points_positions : array_like, shape (n, 2)
        ``(x, y)`` positions; the first is the start point.
    times_s : array_like, shape (n,)
        Time at which each point is reached, relative to the start of the exposure; the first must be 0
        and the last is the exposure time. Every time must be a whole number of ticks, strictly increasing.
    settle_s : float, optional
        Pre-roll hold (s).
    limits : ActuatorLimits, optional
        Actuator limits to check.

    Returns
    -------
    MotionProgram
    """
    points = np.asarray(points_positions, dtype=float)
    times = np.asarray(times_s, dtype=float)
    if points.ndim != 2 or points.shape[1] != 2 or len(points) < 2:
        raise ProgramError(f"points_positions must have shape (n >= 2, 2), got {points.shape}")
    if times.shape != (len(points),):
        raise ProgramError(f"times_s must have one time per point ({len(points)}), got shape {times.shape}")
    if not np.all(np.isfinite(times)) or not np.all(np.isfinite(points)):
        raise ProgramError("points_positions and times_s must be finite")
    if times[0] != 0:
        raise ProgramError(f"the first time must be 0 (the start of the exposure), got {times[0]:g}")
    if np.any(np.diff(times) <= 0):
        raise ProgramError("times_s must be strictly increasing")
    for value in times:
        if not units.is_tick_aligned(value):
            raise ProgramError(f"time {value:g} s is not a whole number of {units.TICK_S * 1e3:g} ms ticks")
    exposure_s = float(times[-1])
    _check_timing(exposure_s, settle_s)
    all_times = np.concatenate([[0.0], settle_s + times])
    all_points = np.vstack([points[:1], points])
    design = {"designer": "polyline", "points_positions": points.tolist(), "times_s": times.tolist(), "settle_s": settle_s}
    return _build("polyline", design, all_times, all_points, settle_s, exposure_s, limits)


def _serpentine_order(points_px, band_px):
    """Order points in horizontal bands of height ``band_px``, alternating left-to-right and right-to-left."""
    bands = np.floor((points_px[:, 1] - points_px[:, 1].min()) / band_px).astype(np.int64)
    keys = np.where(bands % 2 == 0, points_px[:, 0], -points_px[:, 0])
    return points_px[np.lexsort((keys, bands))]


#: Names of the built-in custom-blur shapes of :func:`shape_kernel`.
SHAPE_KERNELS = ("disk", "hexagon", "heart", "ring")


def shape_kernel(name, size_px):
    """A filled (or ring) shape as a kernel image, for :func:`from_kernel` (bokeh-like custom blur).

    Parameters
    ----------
    name : {'disk', 'hexagon', 'heart', 'ring'}
        The shape.
    size_px : float
        Its radius (half width) in image pixels, 2 to 1000.

    Returns
    -------
    ndarray, shape (2 k + 1, 2 k + 1)
        Binary (0/1) float64 kernel, ``k = ceil(1.2 size_px)``, the shape centred, rows pointing down
        (a heart has its point at the bottom).
    """
    if name not in SHAPE_KERNELS:
        raise ProgramError(f"unknown kernel shape {name!r}; choose one of {', '.join(SHAPE_KERNELS)}")
    if not (math.isfinite(size_px) and 2 <= size_px <= 1000):
        raise ProgramError(f"size_px must be between 2 and 1000 pixels, got {size_px!r}")
    half = int(math.ceil(1.2 * size_px))
    rows, cols = np.mgrid[-half:half + 1, -half:half + 1].astype(float)
    x, y = cols / size_px, -rows / size_px
    if name == "disk":
        inside = x**2 + y**2 <= 1
    elif name == "ring":
        radius = np.hypot(x, y)
        inside = (radius <= 1) & (radius >= 1 - 1.5 / size_px)
    elif name == "hexagon":
        inside = (np.abs(y) <= math.sqrt(3) / 2) & (math.sqrt(3) * np.abs(x) + np.abs(y) <= math.sqrt(3))
    else:
        u, v = 1.15 * x, 1.15 * (y + 0.1)
        inside = (u**2 + v**2 - 1) ** 3 - u**2 * v**3 <= 0
    return inside.astype(float)


def from_kernel(kernel, exposure_s, *, optics=None, n_points=None, centre_positions=_CENTRE,
                settle_s=DEFAULT_SETTLE_S, limits=None, rng=None):
    """A path whose dwell-time density approximates a grayscale kernel image (custom blur).

    The kernel is treated as a probability density over image pixels. ``n_points`` points are drawn from it
    by systematic (low-discrepancy) sampling with jitter inside each pixel, ordered in a serpentine raster
    (bands about one sample spacing high) and visited by equal-time straight segments; with dense enough
    points the time spent near each pixel is proportional to the kernel's value there.

    Parameters
    ----------
    kernel : array_like, shape (rows, cols)
        Non-negative kernel image; its centre pixel ``((rows - 1) / 2, (cols - 1) / 2)`` maps to
        ``centre_positions``. Pixels are image pixels.
    exposure_s : float
        Exposure time (s), whole ticks.
    optics : Optics, optional
        Converts image pixels to lens positions (default ``Optics()``, g = 0.178 px/position).
    n_points : int, optional
        Number of waypoints (default: one per 3 ticks of the exposure, at most 1000).
    centre_positions : tuple of float, optional
        ``(x, y)`` positions of the kernel centre.
    settle_s : float, optional
        Pre-roll hold (s).
    limits : ActuatorLimits, optional
        Actuator limits to check (kernels with isolated islands need fast jumps between them).
    rng : {numpy.random.Generator, int}, optional
        Randomness for the in-pixel jitter.

    Returns
    -------
    MotionProgram
    """
    optics = optics or units.Optics()
    kernel = np.asarray(kernel, dtype=float)
    if kernel.ndim != 2 or kernel.size < 2:
        raise ProgramError(f"kernel must be a 2D image, got shape {kernel.shape}")
    if not np.all(np.isfinite(kernel)) or np.any(kernel < 0):
        raise ProgramError("kernel must be finite and non-negative")
    total = kernel.sum()
    if total <= 0:
        raise ProgramError("kernel is all zero")
    _check_timing(exposure_s, settle_s)
    exposure_ticks = units.seconds_to_ticks(exposure_s)
    if n_points is not None:
        if not 2 <= n_points <= exposure_ticks:
            raise ProgramError(
                f"n_points must be between 2 and the {exposure_ticks} ticks of the exposure, got {n_points}")
        return _kernel_tour(kernel, exposure_s, optics, n_points, centre_positions, settle_s, limits, rng)
    # By default one waypoint per 3 ticks; where the tour's jumps between islands of the kernel are then too
    # fast for the actuator, fewer (so longer) segments, and the design says so.
    requested = n_points = max(2, min(exposure_ticks // 3, 1000))
    while True:
        try:
            program = _kernel_tour(kernel, exposure_s, optics, n_points, centre_positions, settle_s, limits, rng)
        except ProgramError as error:
            if "actuator limit" not in str(error) or n_points == 2:
                raise
            n_points = max(2, n_points - max(1, n_points // 20))
            continue
        if n_points != requested:
            program.design["scaled_to_limits"] = {
                "n_points_requested": requested, "n_points_used": n_points,
                "note": f"{n_points} waypoints instead of {requested} so that the jumps between the kernel's "
                        "parts stay within the actuator limits"}
        return program


def _kernel_tour(kernel, exposure_s, optics, n_points, centre_positions, settle_s, limits, rng):
    """The :func:`from_kernel` program with ``n_points`` waypoints (a seed gives the same draw on every try)."""
    total = kernel.sum()
    rng = np.random.default_rng(rng)
    cumulative = np.cumsum(kernel.ravel() / total)
    quantiles = (np.arange(n_points) + rng.uniform(0, 1)) / n_points
    indices = np.minimum(np.searchsorted(cumulative, quantiles, side="right"), kernel.size - 1)
    rows, cols = np.unravel_index(indices, kernel.shape)
    jitter = rng.uniform(-0.5, 0.5, size=(n_points, 2))
    offsets_px = np.stack([cols - (kernel.shape[1] - 1) / 2, rows - (kernel.shape[0] - 1) / 2], axis=1) + jitter
    support_px = np.count_nonzero(kernel > 0)
    tour_px = _serpentine_order(offsets_px, band_px=max(1.0, math.sqrt(support_px / n_points)))
    points = np.asarray(centre_positions, dtype=float) + optics.px_to_positions(tour_px)
    boundaries_s = _snapped_boundaries_s(settle_s, exposure_s, n_points - 1)
    times_s = np.concatenate([[0.0], boundaries_s])
    points = np.vstack([points[:1], points])
    design = {"designer": "from_kernel", "exposure_s": exposure_s, "kernel_shape": list(kernel.shape),
              "n_points": int(n_points), "px_per_position": optics.px_per_position,
              "centre_positions": list(map(float, centre_positions)), "settle_s": settle_s}
    return _build("from_kernel", design, times_s, points, settle_s, exposure_s, limits)



def orthogonal_pair(exposure_s, speed_px_per_s, n_segments, *, optics=None, centre_positions=_CENTRE,
                    settle_s=DEFAULT_SETTLE_S, limits=None):
    """Cho et al.'s orthogonal parabolic pair: an x parabola, then a y parabola, each lasting half the exposure.

    Two exposures of the same scene, each a :func:`parabolic` program of ``exposure_s / 2`` (Cho et al.'s split:
    the pair gathers the light of one exposure of ``exposure_s``). A frequency direction is covered when one
    exposure's relative motion, projected onto it, comes to rest; for every direction to be covered for every
    object speed up to S, each sweep must reach S' = sqrt(2) S (theory reference 1.4). The displacement d is
    set so that the slower of each program's two end segments (tick-snapped, exact) moves the image at
    ``sqrt(2) * speed_px_per_s``; both programs share d, N_s and timing. Each program's ``design["pair"]``
    records the pair it belongs to.

    Parameters
    ----------
    exposure_s : float
        Total exposure time T of the pair (s), an even number of 1 ms ticks: each program lasts T / 2.
    speed_px_per_s : float
        Object image speed S the pair must cover in every direction (px/s), > 0.
    n_segments : int
        Constant-velocity segments N_s of each parabola, >= 2.
    optics : units.Optics, optional
        Converts image speed to lens speed (default ``Optics()``, g = 0.178 px/position; its sign is ignored).
    centre_positions : tuple of float, optional
        ``(x, y)`` centre of each path's extent (default the lens centre).
    settle_s : float, optional
        Pre-roll hold at each program's start point (s).
    limits : ActuatorLimits, optional
        Actuator limits to check (default ``ActuatorLimits()``).

    Returns
    -------
    tuple of MotionProgram
        ``(program_x, program_y)``: the x sweep, taken first, then the y sweep.
    """
    optics = optics or units.Optics()
    _check_positive(exposure_s, "exposure_s")
    _check_positive(speed_px_per_s, "speed_px_per_s")
    if not (isinstance(n_segments, (int, np.integer)) and n_segments >= 2):
        raise ProgramError(f"n_segments must be an integer >= 2, got {n_segments!r}")
    if not units.is_tick_aligned(exposure_s):
        raise ProgramError(f"exposure_s = {exposure_s:g} s is not a whole number of {units.TICK_S * 1e3:g} ms ticks")
    total_ticks = units.seconds_to_ticks(exposure_s)
    if total_ticks % 2:
        raise ProgramError(f"exposure_s = {exposure_s:g} s is {total_ticks} ticks, an odd number: each of the two "
                           "exposures lasts half of it, which must be whole ticks")
    half_s = units.ticks_to_seconds(total_ticks // 2)
    sweep_px_per_s = math.sqrt(2.0) * float(speed_px_per_s)
    sweep_positions_per_s = sweep_px_per_s / abs(optics.px_per_position)
    # The positions are linear in d for fixed (tick-snapped) times: measure the end speeds per unit d, then scale.
    unit = parabolic(half_s, 1.0, n_segments, settle_s=settle_s, centre_positions=centre_positions)
    times = unit.waypoint_times_s
    in_exposure = (times[1:] > unit.exposure_start_s) & (times[:-1] < unit.exposure_start_s + unit.exposure_s)
    end_speeds = np.abs(unit.segment_velocities_positions_per_s()[in_exposure][[0, -1], 0])
    displacement_positions = sweep_positions_per_s / float(end_speeds.min())
    window = units.SAFE_MAX_POSITION - units.SAFE_MIN_POSITION
    if displacement_positions > window:
        raise ProgramError(f"sweeps of sqrt(2) x {float(speed_px_per_s):g} = {sweep_px_per_s:.4g} px/s in "
                           f"{half_s * 1e3:g} ms each need d = {displacement_positions:.0f} positions, more than the "
                           f"{window}-position safe window: lower the speed or shorten the exposure")
    pair = []
    for index, axis in enumerate(("x", "y")):
        program = parabolic(half_s, displacement_positions, n_segments, axis=axis, centre_positions=centre_positions,
                            settle_s=settle_s, limits=limits)
        program.design["pair"] = {
            "designer": "orthogonal_pair", "frame": index, "axis": axis, "total_exposure_s": float(exposure_s),
            "speed_px_per_s": float(speed_px_per_s), "sweep_speed_px_per_s": sweep_px_per_s,
            "px_per_position": optics.px_per_position}
        pair.append(program)
    return tuple(pair)
