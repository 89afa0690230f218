"""The motion-invariance planner: the d and N_s it chooses cover the speed, minimally, or it refuses saying why."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from lensmotion import designers, planner, units
from lensmotion.cli import main
from lensmotion.program import ActuatorLimits, MotionProgram

OPTICS = units.Optics()


def stops_during_exposure(program, velocity_px_per_s, optics=OPTICS):
    """Whether an object at this image velocity comes to rest relative to the image at some instant of the exposure.

    Computed from the lens path sampled at 20 kHz (not from the segment velocities the planner uses): the image
    position of the object relative to the sensor is g x(t) + v t; it stops where its derivative changes sign.
    """
    times_s, positions = program.exposure_path(rate_hz=20_000)
    relative = optics.positions_to_px(positions[:, 0]) + velocity_px_per_s * times_s
    speed = np.diff(relative) / np.diff(times_s)
    return speed.min() <= 0 <= speed.max()


@pytest.mark.parametrize(("speed_m_per_s", "exposure_s"), [(0.3, 0.3), (0.3, 0.5), (0.1, 0.4), (0.6, 0.3)])
def test_the_chosen_parabola_stops_the_fastest_object_both_ways_and_is_the_smallest_that_does(speed_m_per_s,
                                                                                              exposure_s):
    plan = planner.plan_invariant(speed_m_per_s, exposure_s, optics=OPTICS)
    velocity_px_per_s = float(OPTICS.object_velocity_to_px_per_s(speed_m_per_s))
    assert plan.velocity_px_per_s == pytest.approx(velocity_px_per_s)
    covered = velocity_px_per_s * (1 + plan.margin)
    for sign in (1, -1):
        assert stops_during_exposure(plan.program, sign * covered)
    chosen = plan.chosen
    d, n_segments = chosen.displacement_positions, chosen.n_segments
    smaller = designers.parabolic(exposure_s, d - 1, n_segments)
    assert not all(stops_during_exposure(smaller, sign * covered * 1.001) for sign in (1, -1)), \
        "one position less no longer covers the speed with the margin"
    eq3_d = covered * exposure_s / (4 * units.DEFAULT_PX_PER_POSITION * (1 - 1 / n_segments))
    assert d == pytest.approx(eq3_d, abs=0.02 * eq3_d + 2), "eq. 3 up to the tick snapping of the segments"
    assert chosen.n_px == pytest.approx(units.DEFAULT_PX_PER_POSITION * d)
    assert 0.9 < plan.speed_fraction < 1 / (1 + plan.margin) + 1e-9
    assert chosen.n_px == min(c.n_px for c in plan.candidates if c.problem is None)


def test_a_longer_exposure_needs_a_longer_blur_and_amplifies_more_noise():
    plans = [planner.plan_invariant(0.3, exposure_s) for exposure_s in (0.2, 0.4, 0.8)]
    lengths = [plan.chosen.n_px for plan in plans]
    gains = [plan.chosen.noise_gain for plan in plans]
    floors = [plan.chosen.mtf_floor for plan in plans]
    assert lengths == sorted(lengths) and gains == sorted(gains) and floors == sorted(floors, reverse=True)


def test_mtf_figures_of_short_kernels_follow_their_closed_forms():
    floor, gain = planner.mtf_figures(1)
    assert floor == pytest.approx(1.0) and gain == pytest.approx(1.0)
    a = 1 / math.sqrt(2)  # N = 2: taps 1 and 1/sqrt(2); |H(f)| = |1 + a e^(-2 pi i f)| / (1 + a)
    floor, gain = planner.mtf_figures(2)
    assert floor == pytest.approx((1 - a) / (1 + a), rel=1e-6)
    frequencies = np.linspace(0.05, 0.5, 20001)
    modulation = np.abs(1 + a * np.exp(-2j * np.pi * frequencies)) / (1 + a)
    assert gain == pytest.approx(np.sqrt(np.mean(1 / modulation ** 2)), rel=2e-3)


def test_an_impossible_range_is_refused_with_the_exposure_that_would_work():
    with pytest.raises(planner.PlanningError, match="shorten the exposure to") as caught:
        planner.plan_invariant(0.3, 2.0)
    longest_s = float(str(caught.value).split("shorten the exposure to ")[1].split(" s")[0])
    plan = planner.plan_invariant(0.3, longest_s)
    assert plan.chosen.displacement_positions <= planner.largest_displacement_positions() == 3094
    with pytest.raises(planner.PlanningError):
        planner.plan_invariant(0.3, longest_s + 0.001)


def test_the_actuator_speed_limit_is_named_when_it_is_what_stops_the_plan():
    with pytest.raises(planner.PlanningError, match="beyond the actuator's speed limit of 5000, whatever the exposure"):
        planner.plan_invariant(0.3, 0.3, limits=ActuatorLimits(max_speed_positions_per_s=5000))


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"velocity_m_per_s": 0.0, "exposure_s": 0.3}, "velocity_m_per_s must be a positive"),
    ({"velocity_m_per_s": 0.3, "exposure_s": -1.0}, "exposure_s must be a positive"),
    ({"velocity_m_per_s": 0.3, "exposure_s": 0.3, "margin": 1.5}, "margin must be in"),
    ({"velocity_m_per_s": 0.3, "exposure_s": 0.3, "segment_candidates": (1,)}, "integers >= 2"),
])
def test_bad_planning_input_is_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        planner.plan_invariant(**kwargs)


def test_design_invariant_prints_the_plan_saves_the_program_and_plots(tmp_path, capsys):
    program_path, plot_path = tmp_path / "plan.json", tmp_path / "plan.png"
    assert main(["design", "invariant", "--velocity-range-m-per-s", "0.3", "--exposure-s", "0.3",
                 "--focal-length-mm", "200", "--subject-distance-m", "5.6", "--save", str(program_path),
                 "--plot", str(plot_path)]) == 0
    out = capsys.readouterr().out
    plan = planner.plan_invariant(0.3, 0.3)
    assert f"d = {plan.chosen.displacement_positions:g} positions, N_s = {plan.chosen.n_segments}" in out
    assert "noise gain" in out and "MTF floor" in out and "chosen" in out
    saved = MotionProgram.load(program_path)
    assert saved.design["displacement_positions"] == plan.chosen.displacement_positions
    assert plot_path.stat().st_size > 1000
    assert main(["design", "invariant", "--velocity-range-m-per-s=-0.1,0.25", "--exposure-s", "0.5", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)["plan"]
    assert data["velocity_m_per_s"] == 0.25 and data["n_segments"] == plan.chosen.n_segments
    assert main(["design", "invariant", "--velocity-range-m-per-s", "0.3", "--exposure-s", "2"]) == 2
    assert "shorten the exposure to 1.35" in capsys.readouterr().err


def test_the_plan_plots_its_candidates():
    figure = planner.plan_invariant(0.3, 0.3).plot()
    assert figure.axes and figure.axes[0].get_xlabel() == "segments N_s"
