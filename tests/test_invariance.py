"""Tests of lensmotion.invariance: the L1 metric, the invariant velocity range and the design summary (paper settings)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from lensmotion import designers, invariance, psf, units

G = units.DEFAULT_PX_PER_POSITION


# --- the shift-minimised L1 distance ------------------------------------------------------------------------------


def test_distance_is_zero_up_to_a_shift_and_two_for_disjoint_kernels(rng):
    profile = rng.uniform(size=40)
    profile /= profile.sum()
    shifted = np.concatenate([np.zeros(7), profile])
    assert invariance.invariance_distance(shifted, profile) == pytest.approx(0.0, abs=1e-12)
    assert invariance.invariance_distance(profile, shifted) == pytest.approx(0.0, abs=1e-12)
    spike = np.zeros(40)
    spike[np.argmin(profile)] = 1.0
    # A delta against a spread kernel: best alignment puts it on the largest tap, 2 - 2 max(profile).
    assert invariance.invariance_distance(spike, profile) == pytest.approx(2 - 2 * profile.max(), abs=1e-12)


def test_distance_closed_form_for_two_boxes():
    # Box of 2 taps (1/2 each) inside a box of 4 (1/4 each): 2 |1/2 - 1/4| + 2 * 1/4 = 1.
    assert invariance.invariance_distance(np.ones(2) / 2, np.ones(4) / 4) == pytest.approx(1.0, abs=1e-12)
    # Unnormalised inputs are normalised first.
    assert invariance.invariance_distance(np.ones(2), np.ones(4)) == pytest.approx(1.0, abs=1e-12)


def test_distance_of_path_psfs_and_axis():
    first = psf.displacement_psf(np.array([[0.0, 0.0], [0.0, 1.0], [0.0, 2.0]]), splat="area")
    second = psf.displacement_psf(np.array([[5.0, 3.0], [5.0, 4.0], [5.0, 5.0]]), splat="area")
    assert invariance.invariance_distance(first, second, axis="y") == pytest.approx(0.0, abs=1e-12)
    assert invariance.invariance_distance(first, second, axis="x") == pytest.approx(0.0, abs=1e-12)
    wide = psf.displacement_psf(np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]), splat="area")
    assert invariance.invariance_distance(wide, first, axis="x") == pytest.approx(4 / 3, abs=1e-12)


# --- invariant velocity range ------------------------------------------------------------------------------------


@pytest.mark.parametrize("exposure_s,expected", [(0.3, 2255), (0.4, 1691), (0.5, 1353)])
def test_range_of_the_paper_parabola(exposure_s, expected):
    # d = 1000, N_s = 20, g d = 178 px: the window of theory reference 3.9 item 2.
    program = designers.parabolic(exposure_s, 1000, 20)
    low, high = invariance.invariant_velocity_range_px_per_s(program)
    v_max_px = G * 4 * 1000 / exposure_s * (1 - 1 / 20)
    assert high == pytest.approx(v_max_px, rel=1e-12)
    assert low == pytest.approx(-v_max_px, rel=1e-12)
    assert high == pytest.approx(expected, abs=0.6)


def test_head_experiment_is_invariant_at_300_and_400_ms_only():
    head_px_per_s = float(units.Optics().object_velocity_to_px_per_s(0.3))
    inside = {}
    for exposure_s in (0.3, 0.4, 0.5):
        low, high = invariance.invariant_velocity_range_px_per_s(designers.parabolic(exposure_s, 1000, 20))
        inside[exposure_s] = low <= head_px_per_s <= high
    assert inside == {0.3: True, 0.4: True, 0.5: False}


def test_range_of_other_programs():
    assert invariance.invariant_velocity_range_px_per_s(designers.hold(0.3)) == (0.0, 0.0)
    # A lens moving at +5000 positions/s moves the image at 890 px/s: only v = -890 px/s comes to rest.
    linear = designers.linear(0.2, (1500.0, 2048.0), (2500.0, 2048.0))
    assert invariance.invariant_velocity_range_px_per_s(linear) == pytest.approx((-890.0, -890.0), rel=1e-12)
    assert invariance.invariant_velocity_range_px_per_s(linear, axis="y") == (0.0, 0.0)
    mirrored = units.Optics(px_per_position=-G)
    assert invariance.invariant_velocity_range_px_per_s(linear, optics=mirrored) == pytest.approx((890.0, 890.0))
    vertical = designers.parabolic(0.3, 1000, 20, axis="y")
    low, high = invariance.invariant_velocity_range_px_per_s(vertical, axis="y")
    assert (low, high) == pytest.approx((-2254.667, 2254.667), abs=1e-3)


# --- summary -------------------------------------------------------------------------------------------------------


def test_summary_of_the_paper_settings():
    program = designers.parabolic(0.3, 1000, 20)
    optics = units.Optics()
    summary = invariance.summarize_program(program, optics=optics)
    eq3 = 4 * 1000 / 0.3 * (1 - 1 / 20)
    assert summary.designer == "parabolic" and summary.axis == "x" and summary.exposure_s == 0.3
    assert summary.v_max_eq3_positions_per_s == pytest.approx(eq3, rel=1e-15)
    assert summary.v_max_positions_per_s == pytest.approx(eq3, rel=1e-12)
    assert summary.v_max_px_per_s == pytest.approx(G * eq3, rel=1e-12)
    assert summary.v_max_m_per_s == pytest.approx(G * eq3 * 7.4e-6 / optics.magnification, rel=1e-12)
    assert summary.psf_length_px == pytest.approx(178.0, rel=1e-12)
    low, high = summary.invariant_velocity_range_px_per_s
    assert high == pytest.approx(summary.v_max_px_per_s, rel=1e-12) and low == pytest.approx(-high, rel=1e-12)
    low_m, high_m = summary.invariant_velocity_range_m_per_s
    assert high_m == pytest.approx(summary.v_max_m_per_s, rel=1e-12) and low_m == pytest.approx(-high_m, rel=1e-12)
    data = json.loads(json.dumps(summary.to_dict()))
    assert data["invariant_velocity_range_px_per_s"] == [low, high]
    assert data["optics"] == optics.to_dict()


def test_summary_of_other_designers():
    circle = invariance.summarize_program(designers.circle(0.64, 200))
    assert circle.v_max_eq3_positions_per_s is None and circle.designer == "circle"
    # A 64-gon of radius 200 traced in 0.64 s: chord 2 R sin(pi / 64) per 10 ms.
    chord = 2 * 200 * np.sin(np.pi / 64)
    assert circle.v_max_positions_per_s == pytest.approx(chord / 0.01, rel=1e-9)
    assert circle.psf_length_px == pytest.approx(G * 400, rel=1e-9)
    vertical = invariance.summarize_program(designers.linear(0.2, (2048.0, 1500.0), (2100.0, 2500.0)))
    assert vertical.axis == "y"
    assert vertical.psf_length_px == pytest.approx(G * 1000, rel=1e-12)
    assert vertical.v_max_positions_per_s == pytest.approx(np.hypot(52, 1000) / 0.2, rel=1e-12)
    assert invariance.summarize_program(designers.hold(0.1)).v_max_px_per_s == 0.0


# --- invariance profile ------------------------------------------------------------------------------------------


def test_profile_grows_with_speed_and_tracks_the_theory():
    program = designers.parabolic(0.3, 1000, 20)
    v_max_px = invariance.summarize_program(program).v_max_px_per_s
    ratios = np.array([0.0, 0.2, 0.4, 0.6, 0.8, 1.1, 1.3])
    profile = invariance.invariance_profile(program, ratios * v_max_px)
    assert profile.shape == ratios.shape
    assert profile[0] == pytest.approx(0.0, abs=1e-12)
    assert np.all(np.diff(profile) > 0)
    # Inside the range the segmented path stays near the continuous parabola's |v| / v_max (theory T3).
    np.testing.assert_allclose(profile[1:5], ratios[1:5], atol=0.06)
    # Beyond v_max more than the whole range's worth of light has moved.
    assert profile[-1] > 1.1
    mirrored = invariance.invariance_profile(program, -ratios[1:5] * v_max_px)
    np.testing.assert_allclose(mirrored, profile[1:5], atol=0.05)


def test_profile_along_y():
    program = designers.parabolic(0.3, 600, 12, axis="y")
    v_max_px = invariance.summarize_program(program).v_max_px_per_s
    along = invariance.invariance_profile(program, [0.5 * v_max_px], axis="y")
    assert along[0] == pytest.approx(0.5, abs=0.08)
    # Motion across the sweep only smears the kernel sideways: its projection on y is unchanged, while along x
    # it is a box of |v| T pixels against a delta.
    static = psf.program_psf(program)
    across = psf.program_psf(program, (0.5 * v_max_px, 0.0))
    assert invariance.invariance_distance(across, static, axis="y") == pytest.approx(0.0, abs=1e-9)
    assert invariance.invariance_distance(across, static, axis="x") > 1.9


def test_two_dimensional_paths_have_no_one_axis_invariance_range():
    from lensmotion import designers
    from lensmotion.invariance import moves_along_both_axes, summarize_program

    cross = designers.cross(1.0, 100)
    assert moves_along_both_axes(cross) and not moves_along_both_axes(designers.parabolic(0.3, 500, 10))
    summary = summarize_program(cross)
    assert summary.invariant_velocity_range_px_per_s is None and summary.to_dict()["invariant_velocity_range_m_per_s"] is None
    hold = summarize_program(designers.hold(0.3))
    assert hold.invariant_velocity_range_px_per_s == (0.0, 0.0)
    assert all(math.copysign(1.0, v) == 1.0 for v in hold.invariant_velocity_range_px_per_s), "no negative zero"


def test_design_summary_and_path_psf_plot_through_plots(tmp_path):
    from lensmotion import designers, psf

    program = designers.parabolic(0.3, 250, 8)
    summary = invariance.summarize_program(program)
    figure = summary.plot(tmp_path / "design.png")
    assert (tmp_path / "design.png").stat().st_size > 0 and len(figure.axes) >= 3
    assert "program" not in summary.to_dict()
    kernel = psf.program_psf(program)
    figure = kernel.plot(tmp_path / "psf.svg", label="static")
    assert (tmp_path / "psf.svg").read_text().startswith("<?xml")
    assert figure.axes[0].get_legend().get_texts()[0].get_text() == "static"
