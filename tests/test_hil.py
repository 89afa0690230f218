"""Tests of the firmware-in-the-loop simulation: tracking, gravity offset, refusals, fault latching, repeatability."""

from __future__ import annotations

import csv
import json
from dataclasses import replace

import numpy as np
import pytest

from lensmotion import designers, units
from lensmotion.firmware import Firmware
from lensmotion.lens_model import LensParams, MechanicsParams
from lensmotion.hil import HilSession, repeatability, simulate_program

pytestmark = pytest.mark.native  # skipped, with the reason, where the firmware library is missing (conftest)


def _parabola(displacement=1000, n_segments=16, exposure_s=0.3):
    return designers.parabolic(exposure_s, displacement, n_segments)


def test_parabolic_program_tracked_within_tolerance():
    program = _parabola()
    result = simulate_program(program, rng=1)
    assert result.completed and result.faults == [] and result.refusals == []
    # The trigger asserts exposure_start_s after the first command, for exposure_s.
    assert result.exposure_trigger_tick - result.program_start_tick == units.seconds_to_ticks(program.exposure_start_s)
    assert result.exposure_ticks == units.seconds_to_ticks(program.exposure_s)
    times, path = result.exposure_path()
    assert path.shape == (result.exposure_ticks * 20, 2)
    assert 0 < times[0] and times[-1] < program.exposure_s
    # The true path follows the 1000-position parabola: rms error below 2 % of d, worst error (the lag at the
    # start, where the lens must jump to v_max) below 6 % of d; the stationary Y axis stays within 5 positions.
    assert result.rms_tracking_error_positions["x"] < 20.0
    assert result.max_tracking_error_positions["x"] < 60.0
    assert result.max_tracking_error_positions["y"] < 5.0
    # The vertex is reached: the true path's minimum is within 2 % of d of the program's.
    ideal = result.exposure_ideal_positions
    assert abs(path[:, 0].min() - ideal[:, 0].min()) < 20.0
    # Overshoot and ringing at the segment boundaries: the error, smoothed over 5 ms to remove the noise the
    # loop injects, turns at least once per segment (an ideal lag would turn once in the whole exposure).
    error = result.tracking_error_positions[:, 0]
    smoothed = np.convolve(error, np.ones(100) / 100, mode="valid")[::20]
    assert np.count_nonzero(np.diff(np.sign(np.diff(smoothed))) != 0) >= 16
    # The commanded path at the physics rate equals the program's path after the program start.
    t_program = result.times_s - result.program_start_tick * units.TICK_S
    inside = (t_program >= 0) & (t_program <= program.duration_s)
    np.testing.assert_allclose(result.commanded_positions[inside], program.position_at(t_program[inside]), atol=1 / 128)


def _axis_fields(firmware, axis, **changes):
    fields = firmware.axis_config(axis)._asdict()
    fields.update(changes)
    return fields


def test_gravity_offset_removes_y_sag():
    # Theory reference 3.11 item 6, through the firmware: with its Y feed-forward the mean Y error over the first
    # 20 ms stays below 1 LSB; configured to 0, the cold integrator lets Y sag by several LSB first.
    program = designers.hold(0.1)
    no_offset = {1: _axis_fields(Firmware(), 1, feedforward_duty=0)}
    first_20_ms = slice(0, 20 * 20)
    sag_on, sag_off = [], []
    for seed in (3, 4, 5):
        with_offset = simulate_program(program, rng=seed)
        without = simulate_program(program, rng=seed, axis_config=no_offset)
        sag_on.append(np.mean(with_offset.true_positions[first_20_ms, 1] - units.CENTRE_POSITION))
        sag_off.append(np.mean(without.true_positions[first_20_ms, 1] - units.CENTRE_POSITION))
        # With integral action both hold the centre by the exposure.
        assert abs(with_offset.mean_tracking_error_positions["y"]) < 1.0
        assert abs(without.mean_tracking_error_positions["y"]) < 1.0
    assert abs(np.mean(sag_on)) < 1.0
    assert np.mean(sag_off) < -3.0


def test_out_of_window_target_refused_without_motion():
    session = HilSession(rng=4)
    session.run_ticks(50)
    beyond = units.SAFE_MAX_POSITION + 1
    bad = session.send("move_linear", x_positions_q8=units.positions_to_fixed(beyond),
                       y_positions_q8=units.positions_to_fixed(2048), duration_ticks=100)
    session.run_ticks(150)
    assert session.result_for(bad) == "out_of_window"
    positions = session.lens.trace().positions
    assert np.abs(positions[-2000:] - units.CENTRE_POSITION).max() < 3.0
    good = session.send("move_linear", x_positions_q8=units.positions_to_fixed(units.SAFE_MAX_POSITION),
                        y_positions_q8=units.positions_to_fixed(2048), duration_ticks=100)
    session.run_ticks(2)
    assert session.result_for(good) == "ok"


def test_blocked_element_latches_tracking_fault():
    stuck = LensParams(mechanics=replace(MechanicsParams(), coulomb_friction_mean_n=1.0, coulomb_friction_sigma_n=0.0))
    result = simulate_program(_parabola(), lens=stuck, rng=5)
    assert result.faults == ["tracking"]
    assert not result.completed
    assert result.exposure_trigger_tick is None  # faulted during the pre-roll, before the exposure
    # The latched fault refuses further programs until clear_fault.
    session = HilSession(lens=stuck, rng=5)
    for message in _parabola().to_messages():
        session.send(message)
    session.run_ticks(400, until=lambda s: bool(s.faults()))
    assert session.faults() == ["tracking"]
    start = session.send("start", trigger_delay_ticks=0, trigger_ticks=0, total_moves=0)
    session.run_ticks(2)
    assert session.result_for(start) == "faulted"
    cleared = session.send("clear_fault")
    session.run_ticks(2)
    assert session.result_for(cleared) == "ok"


def test_run_to_run_variation_grows_with_displacement_not_segments():
    seeds = range(6)
    small, _ = repeatability(_parabola(500), seeds)
    large, _ = repeatability(_parabola(2500), seeds)
    assert large["x"] > 1.25 * small["x"]
    assert 0.4 < small["x"] < 1.5 and large["x"] < 2.5
    few, _ = repeatability(_parabola(2000, 12), seeds)
    many, _ = repeatability(_parabola(2000, 32), seeds)
    assert many["x"] == pytest.approx(few["x"], rel=0.15)


def test_same_seed_repeats_exactly():
    program = _parabola(500)
    first = simulate_program(program, rng=9)
    second = simulate_program(program, rng=9)
    np.testing.assert_array_equal(first.true_positions, second.true_positions)
    assert first.summary() == second.summary()


def test_save_plot_and_cli(tmp_path, capsys):
    program = _parabola(500)
    result = simulate_program(program, rng=2)
    npz = result.save(tmp_path / "trace.npz")
    with np.load(npz) as data:
        np.testing.assert_array_equal(data["true_positions"], result.true_positions)
        assert json.loads(str(data["summary_json"]))["exposure_trigger_tick"] == result.exposure_trigger_tick
    csv_path = result.save(tmp_path / "trace.csv")
    lines = [line for line in csv_path.read_text().splitlines() if not line.startswith("#")]
    rows = list(csv.reader(lines))
    assert rows[0][:3] == ["time_s", "true_x", "true_y"] and len(rows) == result.times_s.size + 1
    np.testing.assert_allclose([float(row[1]) for row in rows[1:]], result.true_positions[:, 0], atol=1e-4)
    with pytest.raises(ValueError, match="unsupported trace format"):
        result.save(tmp_path / "trace.txt")
    figure = result.plot(tmp_path / "plot.png")
    assert (tmp_path / "plot.png").stat().st_size > 0 and len(figure.axes) == 3

    from lensmotion.cli import main

    program_path = tmp_path / "prog.json"
    program.save(program_path)
    assert main(["simulate-lens", str(program_path), "--seed", "2", "--out", str(tmp_path / "out"), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["faults"] == []
    assert report["exposure_trigger_tick"] == result.exposure_trigger_tick
    assert report["rms_tracking_error_positions"] == pytest.approx(result.rms_tracking_error_positions["overall"])
    assert report["max_tracking_error_positions"] == pytest.approx(result.max_tracking_error_positions["overall"])
    assert report["tracking_error_by_axis_positions"]["rms"] == pytest.approx(result.rms_tracking_error_positions)
    assert isinstance(report["faults"], list) and isinstance(report["exposure_trigger_tick"], int)
    assert (tmp_path / "out" / "prog-hil.npz").is_file() and (tmp_path / "out" / "prog-hil.png").is_file()
    assert main(["simulate-lens", str(tmp_path / "missing.json")]) == 2


def test_a_run_without_a_seed_records_one_that_repeats_it(tmp_path, capsys):
    from lensmotion.cli import main

    program = _parabola(250, 8)
    first = simulate_program(program)
    assert isinstance(first.seed, int) and first.summary()["seed"] == first.seed
    again = simulate_program(program, rng=first.seed)
    np.testing.assert_array_equal(again.true_positions, first.true_positions)
    assert simulate_program(program).seed != first.seed, "fresh seeds differ"

    program_path = tmp_path / "prog.json"
    program.save(program_path)
    assert main(["simulate-lens", str(program_path), "--out", str(tmp_path / "a"), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert isinstance(report["seed"], int)
    with np.load(tmp_path / "a" / "prog-hil.npz") as trace:
        assert json.loads(str(trace["summary_json"]))["seed"] == report["seed"], "the trace file records it too"
        recorded = trace["true_positions"]
    assert main(["simulate-lens", str(program_path), "--seed", str(report["seed"]), "--out", str(tmp_path / "b")]) == 0
    assert f"--seed {report['seed']}" in capsys.readouterr().out
    with np.load(tmp_path / "b" / "prog-hil.npz") as trace:
        np.testing.assert_array_equal(trace["true_positions"], recorded)


def test_axis_config_from_configure_axis_fields_is_accepted_and_bad_ones_are_named():
    from lensmotion.pid_reference import configure_axis_fields, default_fixed_gains

    program = _parabola(250, 8)
    no_gravity = replace(default_fixed_gains(1), feedforward_duty=0)
    with_axis = simulate_program(program, rng=3, axis_config={1: configure_axis_fields(1, no_gravity)})
    without_axis = simulate_program(program, rng=3, axis_config={
        1: {k: v for k, v in configure_axis_fields(1, no_gravity).items() if k != "axis"}})
    np.testing.assert_array_equal(with_axis.true_positions, without_axis.true_positions)
    default = simulate_program(program, rng=3)
    assert not np.array_equal(with_axis.true_positions, default.true_positions), "the configuration took effect"

    fields = configure_axis_fields(1, no_gravity)
    with pytest.raises(ValueError, match=r"axis_config\[0\] names axis 1"):
        simulate_program(program, rng=3, axis_config={0: fields})
    with pytest.raises(ValueError, match=r"unknown field\(s\) kp; missing kp_q16"):
        simulate_program(program, rng=3, axis_config={1: {**{k: v for k, v in fields.items() if k != "kp_q16"},
                                                           "kp": 1}})
    with pytest.raises(ValueError, match="the axis must be 0 \\(X\\) or 1 \\(Y\\)"):
        simulate_program(program, rng=3, axis_config={"y": fields})


def test_a_lens_too_heavy_for_its_coil_is_named():
    lens = LensParams()
    heavy = replace(lens, mechanics=replace(lens.mechanics, mass_kg=0.030))
    with pytest.raises(ValueError, match=r"mechanics.mass_kg = 0.03 kg needs a drive duty of \d+ on Y.*at most "
                                         r"2\d\.\d g"):
        simulate_program(_parabola(250, 8), lens=heavy, rng=1)
