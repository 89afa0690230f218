"""2D motion invariance: the covered region of any path, the orthogonal pair's coverage, the circle's spectrum (T11)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lensmotion import designers, invariance2d, units
from lensmotion.cli import main
from lensmotion.invariance import invariant_velocity_range_px_per_s

OPTICS = units.Optics()
G = OPTICS.px_per_position


def test_a_parabola_covers_the_segment_of_its_1d_range():
    program = designers.parabolic(0.3, 1000, 20)
    region = invariance2d.invariant_region(program, optics=OPTICS)
    low, high = invariant_velocity_range_px_per_s(program, optics=OPTICS)
    assert len(region.vertices_px_per_s) == 2 and region.inscribed_speed_px_per_s == 0.0
    np.testing.assert_allclose(sorted(region.vertices_px_per_s[:, 0]), [low, high])
    np.testing.assert_allclose(region.vertices_px_per_s[:, 1], 0.0, atol=1e-9)
    assert region.contains([(0.5 * high, 0.0), (0.99 * low, 0.0)]).all()
    assert not region.contains([(1.01 * high, 0.0), (0.0, 1.0)]).any()


def test_a_circle_covers_a_disc_of_its_chord_speed_in_every_direction():
    exposure_s, radius, vertices = 0.4, 500.0, 40
    program = designers.circle(exposure_s, radius, n_vertices=vertices)
    region = invariance2d.invariant_region(program, optics=OPTICS)
    chord_speed = G * 2 * radius * np.sin(np.pi / vertices) / (exposure_s / vertices)
    assert region.inscribed_speed_px_per_s == pytest.approx(chord_speed * np.cos(np.pi / vertices), rel=0.03)
    angles = np.linspace(0, 2 * np.pi, 13)
    inside = 0.95 * region.inscribed_speed_px_per_s * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    assert region.contains(inside).all() and not region.contains(1.1 * inside / 0.95 * chord_speed
                                                                  / region.inscribed_speed_px_per_s).any()
    assert invariance2d.stationary_coverage(program, inside, optics=OPTICS) == pytest.approx(1.0)


def test_the_orthogonal_pair_covers_every_direction_up_to_s_with_sweeps_of_sqrt2_s():
    exposure_s, n_segments, speed = 0.15, 20, 1000.0
    d = np.sqrt(2) * speed * exposure_s / (4 * G * (1 - 1 / n_segments)) * 1.02
    pair = [designers.parabolic(exposure_s, d, n_segments, axis=axis) for axis in ("x", "y")]
    angles = np.linspace(0, 2 * np.pi, 73)
    ring = speed * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    assert np.all(invariance2d.stationary_coverage(pair, ring, optics=OPTICS) == 1.0)
    single = invariance2d.stationary_coverage(pair[0], ring, optics=OPTICS)
    assert single.min() < 0.75, "one frame alone leaves directions across its axis uncovered"
    beyond = 1.5 * speed * np.array([[np.cos(np.pi / 4), np.sin(np.pi / 4)]])
    assert invariance2d.stationary_coverage(pair, beyond, optics=OPTICS)[0] < 1.0
    short = [designers.parabolic(exposure_s, d / np.sqrt(2), n_segments, axis=axis) for axis in ("x", "y")]
    assert invariance2d.stationary_coverage(short, ring, optics=OPTICS).min() < 1.0, \
        "sweeps reaching only S leave the diagonals uncovered"


def _ripple_averaged(program, velocity, radii_cycles_per_px, angles, speed):
    frequencies = np.array([(r * np.cos(a), r * np.sin(a)) for r in radii_cycles_per_px for a in angles])
    ratios = invariance2d.power_spectrum_ratio(program, velocity, frequencies, speed_px_per_s=speed, optics=OPTICS)
    return ratios.reshape(len(radii_cycles_per_px), len(angles)).mean(axis=0)


def test_t11_the_circle_keeps_two_over_pi_of_the_bound_for_a_still_object_and_more_for_moving_ones():
    exposure_s, radius = 0.3, 600.0
    program = designers.circle(exposure_s, radius, n_vertices=150)  # 2 ms a chord: whole ticks, no snapping
    speed = 2 * np.pi * G * radius / exposure_s
    radii = np.linspace(0.2, 0.3, 400)
    angles = np.linspace(0, np.pi, 5, endpoint=False)
    still = _ripple_averaged(program, (0.0, 0.0), radii, angles, speed)
    np.testing.assert_allclose(still, 2 / np.pi, rtol=0.08)
    c = 0.6  # object along x at 0.6 S, frequency along x: f.v / (S |f|) = 0.6
    moving = _ripple_averaged(program, (c * speed, 0.0), radii, [0.0], speed)
    assert moving[0] == pytest.approx(2 / (np.pi * np.sqrt(1 - c ** 2)), rel=0.1)
    from scipy.special import j0

    low = np.linspace(0.01, 0.06, 11)  # the first ripples, where the polygon's chords do not yet show
    ring = invariance2d.power_spectrum_ratio(program, (0.0, 0.0), np.stack([low, 0 * low], axis=1),
                                             speed_px_per_s=speed, optics=OPTICS)
    bessel = j0(2 * np.pi * G * radius * low) ** 2 * 2 * speed * exposure_s * low
    np.testing.assert_allclose(ring, bessel, atol=0.01, err_msg="the static ring PSF's spectrum is J0(2 pi R |f|)^2")
    assert ring.min() < 0.01, "and it has (near) zeros"


def test_psf_distance_map_is_zero_at_rest_and_reads_the_parabola_s_light_fraction():
    program = designers.parabolic(0.3, 500, 20)
    low, high = invariant_velocity_range_px_per_s(program, optics=OPTICS)
    velocities_x = np.array([0.0, 0.5 * high])
    grid = invariance2d.psf_distance_map(program, velocities_x, [0.0, 200.0], optics=OPTICS)
    assert grid.shape == (2, 2) and grid[0, 0] == pytest.approx(0.0, abs=1e-9)
    assert grid[0, 1] == pytest.approx(0.5, abs=0.06), "T3: L1 = |v| / v_max inside the range"
    assert grid[1, 0] > grid[0, 0] and np.all((grid >= 0) & (grid <= 2))


def test_design_circle_reports_a_region_instead_of_nothing(capsys):
    assert main(["design", "circle", "--exposure-s", "0.3", "--radius", "400", "--json"]) == 0
    region = json.loads(capsys.readouterr().out)["invariant_region"]
    assert region["inscribed_speed_px_per_s"] > 0 and region["inscribed_speed_m_per_s"] > 0
    assert len(region["vertices_px_per_s"]) >= 3
    assert main(["design", "circle", "--exposure-s", "0.3", "--radius", "400"]) == 0
    out = capsys.readouterr().out
    assert "n/a" not in out and "every direction up to" in out


def test_coverage_and_distance_maps_are_drawn_as_images(tmp_path):
    from lensmotion import coded, plots
    from lensmotion.multiframe import joint_invariant_speed

    circle = designers.circle(0.3, 300.0, n_vertices=60)
    axis = np.linspace(-600, 600, 9)
    grid = invariance2d.psf_distance_map(circle, axis[::4], axis[::4], optics=OPTICS)
    figure = plots.coverage_figure(circle, axis[::4], axis[::4], optics=OPTICS, distance_grid=grid)
    assert len(figure.axes) == 4 and figure.axes[0].images and figure.axes[1].images  # two images, two colour bars
    plots.save_figure(figure, tmp_path / "coverage.png")
    assert (tmp_path / "coverage.png").stat().st_size > 1000
    region_figure = invariance2d.invariant_region(circle, optics=OPTICS).plot()
    assert region_figure.axes[0].get_xlabel() == "object velocity x (px/s)"
    pair = designers.orthogonal_pair(0.3, 300.0, 20, optics=OPTICS)
    joint = joint_invariant_speed(pair, optics=OPTICS)
    joint.plot(pair, optics=OPTICS, path=tmp_path / "pair.png")
    coded.CodedExposure.raskar(0.3).plot(tmp_path / "code.png")
    assert (tmp_path / "pair.png").stat().st_size > 1000 and (tmp_path / "code.png").stat().st_size > 1000
