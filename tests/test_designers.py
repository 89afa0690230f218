"""Tests of lensmotion.designers: every path's shape against its definition, the ideal PSFs, and the errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage, special

from lensmotion import designers, psf, units
from lensmotion.program import ActuatorLimits, ProgramError

CENTRE = float(units.CENTRE_POSITION)
G = units.DEFAULT_PX_PER_POSITION
SETTLE_S = designers.DEFAULT_SETTLE_S


def exposure_waypoints(program):
    """Waypoint times (relative to the exposure start) and positions from the exposure start on."""
    times = program.waypoint_times_s - program.exposure_start_s
    keep = times >= -1e-12
    return times[keep], program.waypoint_positions[keep]


# --- parabolic -----------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n_segments", [10, 15, 20])
def test_parabolic_waypoints_lie_on_the_parabola(n_segments):
    d, exposure_s = 1000.0, 0.3
    program = designers.parabolic(exposure_s, d, n_segments)
    assert program.name == "parabolic"
    assert program.exposure_start_s == SETTLE_S and program.exposure_s == exposure_s
    # The pre-roll holds the start point X0 + d.
    assert program.segments[0].duration_s == SETTLE_S
    assert program.segments[0].target_positions == program.start_positions == (CENTRE + d / 2, CENTRE)
    times, positions = exposure_waypoints(program)
    np.testing.assert_allclose(times, np.arange(n_segments + 1) * exposure_s / n_segments, atol=1e-12)
    vertex = CENTRE - d / 2
    np.testing.assert_allclose(positions[:, 0], vertex + 4 * d / exposure_s**2 * (times - exposure_s / 2) ** 2,
                               atol=1e-9)
    np.testing.assert_allclose(positions[:, 1], CENTRE)
    # Symmetric about mid-exposure; the vertex X0 is reached at T / 2 (even N_s) or held around it (odd N_s).
    np.testing.assert_allclose(positions[:, 0], positions[::-1, 0], atol=1e-9)
    np.testing.assert_allclose(program.position_at([SETTLE_S + exposure_s / 2])[0, 0],
                               vertex + (d / n_segments**2 if n_segments % 2 else 0.0), atol=1e-9)
    assert program.design["vertex_positions"] == [vertex, CENTRE]
    assert program.design["n_segments"] == n_segments


def test_parabolic_axis_direction_and_centre():
    program = designers.parabolic(0.3, 800, 12, axis="y", direction=-1, centre_positions=(1500.0, 2500.0))
    times, positions = exposure_waypoints(program)
    np.testing.assert_allclose(positions[:, 0], 1500.0)
    # direction -1: the ends at X0 - d, the vertex d/2 above the centre.
    assert positions[0, 1] == pytest.approx(2500.0 - 400.0)
    assert positions[6, 1] == pytest.approx(2500.0 + 400.0)
    assert positions[:, 1].max() == pytest.approx(2900.0)
    velocities = program.segment_velocities_positions_per_s()[1:, 1]
    assert velocities[0] > 0 and velocities[-1] < 0
    np.testing.assert_allclose(velocities, -velocities[::-1], atol=1e-9)


def test_parabolic_snaps_unequal_segments_to_ticks():
    program = designers.parabolic(0.3, 250, 14)
    durations = [segment.duration_s for segment in program.segments[1:]]
    assert len(durations) == 14
    assert sum(durations) == pytest.approx(0.3)
    assert all(units.is_tick_aligned(duration) for duration in durations)
    assert max(abs(duration - 0.3 / 14) for duration in durations) < units.TICK_S
    times, positions = exposure_waypoints(program)
    np.testing.assert_allclose(positions[:, 0], CENTRE - 125 + 250 * (2 * times / 0.3 - 1) ** 2, atol=1e-9)


def test_eq3_broadcasts():
    values = designers.eq3_v_max_positions_per_s(0.3, np.array([500.0, 1000.0]), np.array([[10], [20]]))
    np.testing.assert_allclose(values, [[6000.0, 12000.0], [20000 / 3 * 0.95, 40000 / 3 * 0.95]], rtol=1e-12)


# --- linear, hold, polyline ----------------------------------------------------------------------------------------


def test_linear_moves_at_constant_velocity():
    program = designers.linear(0.25, (1000.0, 1200.0), (2000.0, 1700.0))
    assert program.start_positions == (1000.0, 1200.0)
    velocities = program.segment_velocities_positions_per_s()
    np.testing.assert_allclose(velocities, [[0.0, 0.0], [4000.0, 2000.0]])
    times_s = SETTLE_S + np.linspace(0, 0.25, 11)
    expected = np.array([1000.0, 1200.0]) + np.outer(times_s - SETTLE_S, [4000.0, 2000.0])
    np.testing.assert_allclose(program.position_at(times_s), expected, atol=1e-9)


def test_hold_has_zero_motion():
    program = designers.hold(0.3, (1700.0, 2200.0))
    times_s, positions = program.exposure_path(1000)
    np.testing.assert_array_equal(positions, np.tile([1700.0, 2200.0], (len(times_s), 1)))
    assert program.max_segment_speed_positions_per_s() == 0.0
    kernel = psf.program_psf(program, splat="area")
    assert kernel.kernel.shape == (1, 1)
    np.testing.assert_allclose(kernel.shift_px, (G * (1700.0 - CENTRE), G * (2200.0 - CENTRE)), atol=0.5)


def test_polyline_reaches_each_point_at_its_time():
    points = [(1000.0, 1000.0), (1200.0, 1100.0), (1200.0, 1500.0), (900.0, 1500.0)]
    times = [0.0, 0.05, 0.12, 0.2]
    program = designers.polyline(points, times, settle_s=0.1)
    assert program.exposure_start_s == 0.1 and program.exposure_s == pytest.approx(0.2)
    np.testing.assert_allclose(program.position_at(0.1 + np.array(times)), points, atol=1e-9)
    np.testing.assert_allclose(program.waypoint_times_s, [0.0, 0.1, 0.15, 0.22, 0.3], atol=1e-12)
    assert program.design["times_s"] == times


# --- cross, star -----------------------------------------------------------------------------------------------------


def test_cross_rests_90_percent_and_its_psf_is_a_delta_plus_four_arms():
    exposure_s, arm = 1.0, 300.0
    program = designers.cross(exposure_s, arm)
    times_s, positions = program.exposure_path(20_000)
    at_centre = np.all(positions == CENTRE, axis=1)
    assert at_centre.mean() == pytest.approx(0.9, abs=1e-4)
    # The burst is centred in the exposure (starts at 45%).
    moving = times_s[~at_centre]
    assert moving.min() == pytest.approx(0.45, abs=1e-3) and moving.max() == pytest.approx(0.55, abs=1e-3)
    kernel = psf.program_psf(program, rate_hz=200_000, splat="area")
    centre_row, centre_col = (int(round(v)) for v in kernel.origin_rc)
    k = kernel.kernel
    # 0.9 delta plus 0.1 spread uniformly over four arms of L = g * 300 = 53.4 px (2.5% each); the centre pixel
    # also catches the first half pixel of each arm's out-and-back leg.
    arm_px = G * arm
    assert k[centre_row, centre_col] == pytest.approx(0.9 + 0.1 * 0.5 / arm_px, abs=2e-3)
    arms = {
        "+x": k[centre_row, centre_col + 1:], "-x": k[centre_row, :centre_col],
        "+y": k[centre_row + 1:, centre_col], "-y": k[:centre_row, centre_col],
    }
    for name, values in arms.items():
        assert values.sum() == pytest.approx(0.025 * (1 - 0.5 / arm_px), abs=1e-3), name
        assert len(values) == pytest.approx(arm_px, abs=1.5), name
        interior = values[2:-2] if name[0] == "+" else values[2:-2][::-1]
        np.testing.assert_allclose(interior, 0.025 / arm_px, rtol=0.1, err_msg=name)
    off_axis = k.copy()
    off_axis[centre_row, :] = 0
    off_axis[:, centre_col] = 0
    assert off_axis.sum() < 1e-12


def test_star_arm_directions():
    n_arms, arm, angle_deg = 6, 200.0, 15.0
    program = designers.star(1.0, arm, n_arms, angle_deg=angle_deg)
    positions = program.waypoint_positions
    tips = positions[2:-1:2]
    assert len(tips) == n_arms
    expected = np.deg2rad(angle_deg) + 2 * np.pi * np.arange(n_arms) / n_arms
    offsets = tips - CENTRE
    np.testing.assert_allclose(np.hypot(offsets[:, 0], offsets[:, 1]), arm, rtol=1e-12)
    np.testing.assert_allclose(np.unwrap(np.arctan2(offsets[:, 1], offsets[:, 0])), np.unwrap(expected), atol=1e-12)
    # Between the tips the path comes back to the centre.
    np.testing.assert_allclose(positions[3:-1:2], CENTRE)
    # Four arms at 0 degrees reach the cross's tips (in the order +x, +y, -x, -y instead of +x, -x, +y, -y).
    star_tips = designers.star(1.0, arm, 4).waypoint_positions[2:-1:2]
    cross_tips = designers.cross(1.0, arm).waypoint_positions[2:-1:2]
    np.testing.assert_allclose(star_tips[[0, 2, 1, 3]], cross_tips, atol=1e-9)


# --- circle (T11) ----------------------------------------------------------------------------------------------------


def test_circle_gives_a_uniform_ring_with_a_j0_spectrum():
    radius_positions = 300.0
    program = designers.circle(0.64, radius_positions, n_vertices=64)
    radius_px = G * radius_positions
    speeds = np.linalg.norm(program.segment_velocities_positions_per_s()[1:], axis=1)
    np.testing.assert_allclose(speeds, speeds[0], rtol=1e-9)
    kernel = psf.program_psf(program, rate_hz=50_000, bin_px=0.5, splat="bilinear")
    rows, cols = np.indices(kernel.kernel.shape)
    dy = (rows - kernel.origin_rc[0]) * kernel.bin_px
    dx = (cols - kernel.origin_rc[1]) * kernel.bin_px
    radius = np.hypot(dx, dy)
    weights = kernel.kernel
    # All light on the ring (inscribed polygon: between R cos(pi/64) and R, plus the splat's bin).
    assert weights[np.abs(radius - radius_px) > 1.0].sum() < 1e-12
    sectors = np.floor((np.arctan2(dy, dx) + np.pi) / (2 * np.pi) * 16).astype(int) % 16
    np.testing.assert_allclose(np.bincount(sectors.ravel(), weights.ravel(), minlength=16), 1 / 16, rtol=0.05)
    # The ring's spectrum along x is J0(2 pi R f) (theory reference 1.6), zeros included.
    frequencies, modulation = psf.mtf(kernel, n_samples=4096)
    band = frequencies <= 0.1
    np.testing.assert_allclose(modulation[band], np.abs(special.j0(2 * np.pi * radius_px * frequencies[band])),
                               atol=0.02)


# --- from_kernel ---------------------------------------------------------------------------------------------------


def _disk(radius_px, size=31):
    r = np.arange(size) - size // 2
    return (r[:, None] ** 2 + r[None, :] ** 2 <= radius_px**2).astype(float)


def _hexagon(radius_px, size=31):
    r = np.arange(size) - size // 2
    y, x = np.meshgrid(r, r, indexing="ij")
    return ((np.abs(y) <= radius_px * math.sqrt(3) / 2) & (math.sqrt(3) * np.abs(x) + np.abs(y)
                                                            <= radius_px * math.sqrt(3))).astype(float)


def _on_canvas(kernel, size=61):
    """A PathPSF placed on a canvas whose centre is zero displacement."""
    canvas = np.zeros((size, size))
    top = int(round(size // 2 - kernel.origin_rc[0]))
    left = int(round(size // 2 - kernel.origin_rc[1]))
    canvas[top:top + kernel.kernel.shape[0], left:left + kernel.kernel.shape[1]] = kernel.kernel
    return canvas


def _centred(image, size=61):
    canvas = np.zeros((size, size))
    offset = (size - image.shape[0]) // 2
    canvas[offset:offset + image.shape[0], offset:offset + image.shape[1]] = image / image.sum()
    return canvas


def _ncc(a, b):
    a = a - a.mean()
    b = b - b.mean()
    return float(np.sum(a * b) / math.sqrt(np.sum(a * a) * np.sum(b * b)))


@pytest.mark.parametrize("shape", ["disk", "hexagon"])
def test_from_kernel_reproduces_the_kernel(shape):
    target = _disk(10) if shape == "disk" else _hexagon(10)
    program = designers.from_kernel(target, 1.0, rng=3)
    realised = psf.program_psf(program, splat="bilinear")
    # Compared after a 1.5 px Gaussian (the optics blur of theory reference 3.9): the sampling raster's fine
    # structure is below what a lens resolves. A disk of radius 8 instead of 10 is the contrast: it differs by an
    # L1 of about 0.27 after the same blur, so an L1 under 0.12 means the shape and size are right.
    blurred_realised = ndimage.gaussian_filter(_on_canvas(realised), 1.5)
    blurred_target = ndimage.gaussian_filter(_centred(target), 1.5)
    blurred_smaller = ndimage.gaussian_filter(_centred(_disk(8)), 1.5)
    assert _ncc(blurred_realised, blurred_target) > 0.95
    assert np.abs(blurred_realised - blurred_target).sum() < 0.12
    assert np.abs(blurred_smaller - blurred_target).sum() > 0.25
    # The kernel centre maps onto the lens centre: no net shift.
    assert np.hypot(*realised.shift_px) < 0.5


def test_from_kernel_is_reproducible_and_uses_the_optics():
    target = _disk(6, size=15)
    first = designers.from_kernel(target, 0.5, rng=7)
    again = designers.from_kernel(target, 0.5, rng=7)
    assert first == again
    assert len(first.segments) == 1 + 500 // 3 - 1
    # Twice the pixels per position halves the lens excursion.
    doubled = designers.from_kernel(target, 0.5, optics=units.Optics(px_per_position=2 * G), rng=7)
    np.testing.assert_allclose(doubled.waypoint_positions - CENTRE, (first.waypoint_positions - CENTRE) / 2,
                               atol=1e-9)


# --- errors --------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "call,message",
    [
        (lambda: designers.parabolic(0.3, 3500, 20), "displacement_positions = 3500 does not fit the safe window"),
        (lambda: designers.parabolic(0.3, 3000, 20, centre_positions=(1000.0, 2048.0)), "outside the safe window"),
        (lambda: designers.hold(700.0), "exposure_s = 700 s is longer than the 600 s"),
        (lambda: designers.parabolic(0.01, 100, 20), "20 segments do not fit in 10 ms"),
        (lambda: designers.parabolic(0.3, 1000, 1), "n_segments must be an integer >= 2"),
        (lambda: designers.parabolic(0.3, 1000, 20.0), "n_segments must be an integer >= 2"),
        (lambda: designers.parabolic(0.3, -5, 20), "displacement_positions must be a positive finite number"),
        (lambda: designers.parabolic(0.3, math.nan, 20), "displacement_positions must be a positive finite"),
        (lambda: designers.parabolic(0.3, 1000, 20, direction=0), "direction must be"),
        (lambda: designers.parabolic(0.3, 1000, 20, axis="z"), "axis must be 'x' or 'y'"),
        (lambda: designers.parabolic(0.3005, 1000, 20), "exposure_s = 0.3005 s is not a whole number"),
        (lambda: designers.parabolic(-0.3, 1000, 20), "exposure_s must be a positive finite number"),
        (lambda: designers.parabolic(0.3, 1000, 20, settle_s=0.0), "settle_s must be at least one control tick"),
        (lambda: designers.parabolic(0.3, 1000, 20, settle_s=0.0105), "settle_s = 0.0105 s is not a whole number"),
        (lambda: designers.parabolic(0.3, 1000, 20, limits=ActuatorLimits(max_speed_positions_per_s=1e4)),
         "beyond the actuator limit"),
        (lambda: designers.linear(0.3, (400.0, 2048.0), (2048.0, 2048.0)), "start position x=400 lies outside"),
        (lambda: designers.hold(0.3, (2048.0, 3700.0)), "y=3700 lies outside the safe window"),
        (lambda: designers.cross(0.01, 100, fraction=0.5), "need 32 ms within the actuator limits"),
        (lambda: designers.cross(1.0, 1600), "outside the safe window"),
        (lambda: designers.cross(1.0, 100, fraction=0.0), "fraction must be in"),
        (lambda: designers.cross(1.0, 100, fraction=0.2, motion_start_fraction=0.9), "motion_start_fraction"),
        (lambda: designers.cross(1.0, 0.0), "arm_length_positions must be a positive"),
        (lambda: designers.star(1.0, 100, 0), "n_arms must be a positive integer"),
        (lambda: designers.circle(0.3, 0.0), "radius_positions must be a positive"),
        (lambda: designers.circle(0.3, 100, n_vertices=2), "at least 3 vertices"),
        (lambda: designers.circle(0.3, 1600), "outside the safe window"),
        (lambda: designers.circle(0.05, 100, n_vertices=64), "64 segments do not fit in 50 ms"),
        (lambda: designers.polyline([(1000.0, 1000.0)], [0.0]), r"points_positions must have shape \(n >= 2, 2\)"),
        (lambda: designers.polyline([(1000.0, 1000.0), (1100.0, 1000.0)], [0.0]), "one time per point"),
        (lambda: designers.polyline([(1000.0, 1000.0), (1100.0, 1000.0)], [0.01, 0.02]), "first time must be 0"),
        (lambda: designers.polyline([(1000.0, 1000.0)] * 3, [0.0, 0.02, 0.02]), "strictly increasing"),
        (lambda: designers.polyline([(1000.0, 1000.0)] * 2, [0.0, 0.0205]), "time 0.0205 s is not a whole number"),
        (lambda: designers.polyline([(1000.0, math.nan)] * 2, [0.0, 0.02]), "must be finite"),
        (lambda: designers.from_kernel(np.ones(5), 0.3), "kernel must be a 2D image"),
        (lambda: designers.from_kernel(-np.ones((5, 5)), 0.3), "finite and non-negative"),
        (lambda: designers.from_kernel(np.full((5, 5), np.nan), 0.3), "finite and non-negative"),
        (lambda: designers.from_kernel(np.zeros((5, 5)), 0.3), "kernel is all zero"),
        (lambda: designers.from_kernel(np.ones((5, 5)), 0.3, n_points=301), "n_points must be between 2 and the 300"),
        (lambda: designers.from_kernel(np.ones((5, 5)), 0.3, n_points=1), "n_points must be between 2"),
    ],
)
def test_designer_errors(call, message):
    with pytest.raises(ProgramError, match=message):
        call()


def test_a_burst_too_fast_for_the_actuator_is_lengthened_into_its_limits_and_says_so():
    program = designers.cross(0.3, 300)  # 10% of 0.3 s is too short for 8 legs of 300 positions
    scaled = program.design["scaled_to_limits"]
    assert scaled["fraction_requested"] == 0.1 and scaled["fraction_used"] > 0.1 and "actuator limits" in scaled["note"]
    limits = ActuatorLimits()
    assert program.max_join_acceleration_positions_per_s2() <= limits.max_acceleration_positions_per_s2
    moving = np.linalg.norm(program.segment_velocities_positions_per_s(), axis=1) > 0
    moving_s = sum(segment.duration_s for segment, move in zip(program.segments, moving) if move)
    assert moving_s == pytest.approx(scaled["fraction_used"] * 0.3, abs=1e-9)
    assert "scaled_to_limits" not in designers.cross(1.0, 100).design, "a burst within the limits is unchanged"


def test_a_kernel_with_jumps_too_fast_gets_fewer_waypoints_by_default_but_not_when_asked():
    kernel = designers.shape_kernel("ring", 15.0)
    program = designers.from_kernel(kernel, 0.3, rng=0)
    scaled = program.design["scaled_to_limits"]
    assert scaled["n_points_used"] < scaled["n_points_requested"] == 100
    assert program.design["n_points"] == scaled["n_points_used"]
    with pytest.raises(ProgramError, match="actuator limit"):
        designers.from_kernel(kernel, 0.3, n_points=100, rng=0)
