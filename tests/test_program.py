"""Tests of lensmotion.program: validation messages, geometry, command lists and lossless, atomic program files."""

from __future__ import annotations

import json
import math
import pathlib
import re

import numpy as np
import pytest

from lensmotion import designers, units
from lensmotion.program import (
    PROGRAM_FORMAT,
    PROGRAM_VERSION,
    ActuatorLimits,
    MotionProgram,
    ProgramError,
    Segment,
)


def random_program(rng):
    """A program with float positions anywhere in the safe window and random whole-tick durations."""
    n_segments = int(rng.integers(1, 20))
    low, high = units.SAFE_MIN_POSITION, units.SAFE_MAX_POSITION
    durations_s = rng.integers(1, 60, size=n_segments) / 1000.0
    segments = tuple(Segment(tuple(rng.uniform(low, high, size=2)), float(duration)) for duration in durations_s)
    total_ticks = int(round(durations_s.sum() * 1000))
    start_ticks = int(rng.integers(0, total_ticks))
    exposure_ticks = int(rng.integers(1, total_ticks - start_ticks + 1))
    return MotionProgram(tuple(rng.uniform(low, high, size=2)), segments, exposure_start_s=start_ticks / 1000,
                         exposure_s=exposure_ticks / 1000, name="random",
                         design={"seed": int(rng.integers(1 << 30)), "gain": float(rng.uniform()), "tags": ["a", 1]})


def simple_program(**overrides):
    """Hold 0.2 s at (1000, 2000), then two segments of 0.1 s; exposure over the two moves."""
    kwargs = {
        "start_positions": (1000.0, 2000.0),
        "segments": (Segment((1000.0, 2000.0), 0.2), Segment((1500.0, 2000.0), 0.1), Segment((1500.0, 2600.0), 0.1)),
        "exposure_start_s": 0.2,
        "exposure_s": 0.2,
    }
    kwargs.update(overrides)
    return MotionProgram(**kwargs)


# --- geometry ------------------------------------------------------------------------------------------------------


def test_program_geometry_closed_form():
    program = simple_program()
    assert program.duration_s == pytest.approx(0.4)
    np.testing.assert_allclose(program.waypoint_times_s, [0.0, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(program.waypoint_positions, [[1000, 2000], [1000, 2000], [1500, 2000], [1500, 2600]])
    np.testing.assert_allclose(program.segment_velocities_positions_per_s(), [[0, 0], [5000, 0], [0, 6000]])
    assert program.max_segment_speed_positions_per_s() == pytest.approx(6000)
    # The join of (5000, 0) and (0, 6000) over 0.1 s: |(-5000, 6000)| / 0.1; the hold-to-move join: 5000 / 0.1.
    assert program.max_join_acceleration_positions_per_s2() == pytest.approx(math.hypot(5000, 6000) / 0.1)
    np.testing.assert_allclose(program.position_at([-1.0, 0.1, 0.25, 0.35, 9.0]),
                               [[1000, 2000], [1000, 2000], [1250, 2000], [1500, 2300], [1500, 2600]])


def test_max_speed_can_ignore_segments_outside_the_exposure():
    program = simple_program(exposure_start_s=0.0, exposure_s=0.25)
    assert program.max_segment_speed_positions_per_s() == pytest.approx(5000)
    assert program.max_segment_speed_positions_per_s(exposure_only=False) == pytest.approx(6000)
    single = MotionProgram((1000.0, 1000.0), (Segment((1100.0, 1000.0), 0.01),), 0.0, 0.01)
    assert single.max_join_acceleration_positions_per_s2() == 0.0


def test_sample_and_exposure_path():
    program = simple_program()
    times_s, positions = program.sample()
    assert len(times_s) == 401
    np.testing.assert_allclose(times_s[[0, -1]], [0.0, 0.4])
    np.testing.assert_allclose(positions[250], [1250, 2000])
    exposure_times_s, exposure_positions = program.exposure_path(1000)
    assert len(exposure_times_s) == 200
    np.testing.assert_allclose(exposure_times_s, (np.arange(200) + 0.5) / 1000)
    np.testing.assert_allclose(exposure_positions, program.position_at(0.2 + exposure_times_s))


# --- commands ------------------------------------------------------------------------------------------------------


def test_message_list_format(rng):
    program = random_program(rng)
    messages = program.to_messages()
    moves, start = messages[:-1], messages[-1]
    assert moves[0].name == "move_now"
    assert (moves[0]["x_positions_q8"], moves[0]["y_positions_q8"]) == tuple(units.positions_to_fixed(v)
                                                                           for v in program.start_positions)
    assert all(message.name == "move_linear" for message in moves[1:])
    assert len(moves) == len(program.segments) + 1
    assert sum(message["duration_ticks"] for message in moves[1:]) == units.seconds_to_ticks(program.duration_s)
    assert program.duration_ticks == 1 + units.seconds_to_ticks(program.duration_s)
    for message, segment in zip(moves[1:], program.segments):
        assert abs(message["x_positions_q8"] / 256 - segment.target_positions[0]) <= 1 / 512
        assert abs(message["y_positions_q8"] / 256 - segment.target_positions[1]) <= 1 / 512
    assert (start.name, start["trigger_delay_ticks"], start["trigger_ticks"]) == (
        "start", units.seconds_to_ticks(program.exposure_start_s), units.seconds_to_ticks(program.exposure_s))
    lines = program.format_commands().splitlines()
    assert lines[0] == f"move_now x_positions_q8={moves[0]['x_positions_q8']} y_positions_q8={moves[0]['y_positions_q8']}"
    assert lines[1] == (f"move_linear x_positions_q8={moves[1]['x_positions_q8']} "
                        f"y_positions_q8={moves[1]['y_positions_q8']} duration_ticks={moves[1]['duration_ticks']}")
    assert lines[-1] == (f"start trigger_delay_ticks={start['trigger_delay_ticks']} "
                         f"trigger_ticks={start['trigger_ticks']} total_moves={len(moves)}")


def test_paper_parabola_messages():
    program = designers.parabolic(0.3, 1000, 20)
    moves = program.to_messages()[:-1]
    # Pre-roll hold, then 20 segments of 15 ticks.
    assert [message["duration_ticks"] for message in moves[1:]] == [200] + [15] * 20
    assert moves[0]["x_positions_q8"] == moves[1]["x_positions_q8"] == (2048 + 500) * 256
    assert moves[11]["x_positions_q8"] == (2048 - 500) * 256


# --- files ---------------------------------------------------------------------------------------------------------


def test_json_round_trip_is_lossless(rng):
    for _ in range(25):
        program = random_program(rng)
        text = program.to_json()
        again = MotionProgram.from_json(text)
        assert again == program
        assert again.design == program.design
        assert again.name == program.name
        assert again.to_json() == text
        assert again.start_positions == program.start_positions
        assert [s.target_positions for s in again.segments] == [s.target_positions for s in program.segments]
    data = json.loads(text)
    assert data["format"] == PROGRAM_FORMAT and data["version"] == PROGRAM_VERSION


def test_save_and_load_through_a_folder(tmp_path, rng):
    program = random_program(rng)
    path = tmp_path / "program.json"
    program.save(path)
    assert [p.name for p in tmp_path.iterdir()] == ["program.json"]
    loaded = MotionProgram.load(path, ActuatorLimits(math.inf, math.inf))
    assert loaded == program and loaded.design == program.design
    assert path.read_text(encoding="utf-8") == program.to_json() + "\n"


def test_a_failing_write_keeps_the_old_file(tmp_path, rng, monkeypatch):
    path = tmp_path / "program.json"
    old = random_program(rng)
    old.save(path)
    original_text = path.read_text(encoding="utf-8")

    def write_half_then_fail(self, text, *args, **kwargs):
        with open(self, "w", encoding="utf-8") as handle:
            handle.write(text[: len(text) // 2])
        raise OSError("disk full")

    monkeypatch.setattr(pathlib.Path, "write_text", write_half_then_fail)
    with pytest.raises(OSError, match="disk full"):
        random_program(rng).save(path)
    monkeypatch.undo()
    assert path.read_text(encoding="utf-8") == original_text
    assert [p.name for p in tmp_path.iterdir()] == ["program.json"]


def test_save_into_a_missing_folder_fails_clearly(tmp_path, rng):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        random_program(rng).save(tmp_path / "missing" / "program.json")


def test_load_checks_the_actuator_and_names_the_file(tmp_path):
    path = tmp_path / "fast.json"
    simple_program().save(path)
    with pytest.raises(ProgramError, match=r"fast\.json: a segment moves at 6000 positions/s"):
        MotionProgram.load(path, ActuatorLimits(max_speed_positions_per_s=5500))
    binary = tmp_path / "binary.json"
    binary.write_bytes(b"\xff\xfe\x00\x81")
    with pytest.raises(ProgramError, match="not a text file"):
        MotionProgram.load(binary)
    broken = tmp_path / "broken.json"
    broken.write_text('{"format": ', encoding="utf-8")
    with pytest.raises(ProgramError, match=r"broken\.json: program file is not valid JSON"):
        MotionProgram.load(broken)


# --- validation ----------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "overrides,message",
    [
        ({"start_positions": (499.0, 2000.0)}, r"start position x=499 lies outside the safe window \[500, 3595\]"),
        ({"start_positions": (1000.0, 3595.5)}, r"start position y=3595.5 lies outside the safe window"),
        ({"segments": (Segment((1000.0, 3596.0), 0.4),)}, r"segment 0 target y=3596 lies outside the safe window"),
        ({"segments": (Segment((1000.0, 2000.0), 0.4), Segment((2000.0, 2000.0), 0.0005))},
         "segment 1 lasts 0.5 ms, shorter than one 1 ms control tick"),
        ({"segments": (Segment((1000.0, 2000.0), 0.4), Segment((2000.0, 2000.0), 0.0015))},
         "segment 1 lasts 1.5 ms, not a whole number of control ticks"),
        ({"segments": ()}, "needs at least one segment"),
        ({"segments": ((1000.0, 2000.0, 0.4),)}, "segment 0 is a tuple, not a Segment"),
        ({"start_positions": (math.nan, 2000.0)}, "start position must be finite"),
        ({"segments": (Segment((1000.0, math.inf), 0.4),)}, "segment 0 target must be finite"),
        ({"segments": (Segment((1000.0, 2000.0), math.nan),)}, "segment 0 duration must be finite"),
        ({"start_positions": (1000.0, 2000.0, 3.0)}, r"start position must be an \(x, y\) pair, got 3 values"),
        ({"start_positions": 1000.0}, r"start position must be an \(x, y\) pair of numbers"),
        ({"start_positions": ("left", 2000.0)}, r"start position must be an \(x, y\) pair of numbers"),
        ({"exposure_s": math.inf}, "exposure_s must be finite"),
        ({"exposure_start_s": math.nan}, "exposure_start_s must be finite"),
        ({"exposure_s": 0.0}, "exposure_s must be positive"),
        ({"exposure_start_s": -0.001}, "exposure_start_s must not be negative"),
        ({"exposure_s": 0.1005}, r"exposure_s = 0.1005 s is not a whole number of control ticks"),
        ({"exposure_start_s": 0.2005, "exposure_s": 0.1}, "exposure_start_s = 0.2005 s is not a whole number"),
        ({"exposure_start_s": 0.25}, "the exposure ends at 0.45 s, after the program ends at 0.4 s"),
    ],
)
def test_structural_validation_messages(overrides, message):
    with pytest.raises(ProgramError, match=message):
        simple_program(**overrides)


def test_program_error_is_a_value_error():
    assert issubclass(ProgramError, ValueError)


def test_actuator_limits():
    program = simple_program()
    assert program.check_feasible() is program
    with pytest.raises(ProgramError, match="a segment moves at 6000 positions/s, beyond the actuator limit of 5999"):
        program.check_feasible(ActuatorLimits(max_speed_positions_per_s=5999))
    needed = math.hypot(5000, 6000) / 0.1
    with pytest.raises(ProgramError, match=re.escape(f"a segment join needs {needed:.4g} positions/s^2, beyond the")):
        program.check_feasible(ActuatorLimits(max_acceleration_positions_per_s2=needed * 0.99))
    assert program.check_feasible(ActuatorLimits(6000 * (1 + 1e-12), needed * (1 + 1e-12))) is program
    # The paper's fastest parabola (d = 2500 at 0.3 s, 3.3e4 positions/s) is feasible with the defaults.
    fastest = designers.parabolic(0.3, 2500, 15)
    assert fastest.max_segment_speed_positions_per_s() == pytest.approx(4 * 2500 / 0.3 * 14 / 15, rel=1e-12)


def _valid_dict():
    return simple_program().to_dict()


@pytest.mark.parametrize(
    "mutate,message",
    [
        (lambda d: d.update(version=2), "unknown program file version 2 .this lensmotion reads version 1."),
        (lambda d: d.pop("version"), "unknown program file version None"),
        (lambda d: d.update(format="something-else"), "not a lensmotion program .format is 'something-else'"),
        (lambda d: d.pop("format"), "not a lensmotion program"),
        (lambda d: d.pop("segments"), "program is missing the key.s. segments"),
        (lambda d: [d.pop("exposure_s"), d.pop("start_positions")], "missing the key.s. start_positions, exposure_s"),
        (lambda d: d.update(segments={"a": 1}), "program 'segments' must be a list"),
        (lambda d: d["segments"].append({"duration_s": 0.1}), "segment 3 must be an object with 'target_positions'"),
        (lambda d: d["segments"][0].update(duration_s="long"), "segment 0 duration_s must be a number, got 'long'"),
        (lambda d: d["segments"][0].update(duration_s=True), "segment 0 duration_s must be a number, got True"),
        (lambda d: d.update(exposure_s=None), "exposure_s must be a number, got None"),
        (lambda d: d.update(exposure_s="0.3"), "exposure_s must be a number, got '0.3'"),
        (lambda d: d.update(design=5), "program 'design' must be an object, got 5"),
        (lambda d: d.update(name={"a": 1}), "program 'name' must be a string"),
        (lambda d: d.update(start_positions=["2048", 2048]), "pair of numbers, got ..2048., 2048."),
        (lambda d: d["segments"][0].update(duration_s=1e308), "lasts 1e.308 s, longer than the 600 s a program may last"),
        (lambda d: d.update(actuator_limits={"max_speed_positions_per_s": 1}), "actuator_limits' must be an object"),
        (lambda d: d.update(start_positions=[1, 2, 3]), r"start position must be an \(x, y\) pair, got 3 values"),
    ],
)
def test_file_format_errors(mutate, message):
    data = _valid_dict()
    mutate(data)
    with pytest.raises(ProgramError, match=message):
        MotionProgram.from_json(json.dumps(data))


def test_malformed_json_and_non_objects():
    with pytest.raises(ProgramError, match="program file is not valid JSON"):
        MotionProgram.from_json("{not json")
    with pytest.raises(ProgramError, match="a program must be a JSON object, got list"):
        MotionProgram.from_json("[1, 2]")


def test_limits_travel_with_the_program_file(tmp_path):
    from lensmotion import designers
    from lensmotion.program import ActuatorLimits

    fast = ActuatorLimits(1e6, 1e12)
    program = designers.linear(0.01, (1800.0, 2048.0), (3500.0, 2048.0), limits=fast)
    with pytest.raises(ProgramError, match="beyond the actuator limit"):
        program.check_feasible(ActuatorLimits())
    program.save(tmp_path / "fast.json")
    loaded = MotionProgram.load(tmp_path / "fast.json")
    assert loaded.limits == fast and loaded == program
    with pytest.raises(ProgramError, match="beyond the actuator limit"):
        MotionProgram.load(tmp_path / "fast.json", limits=ActuatorLimits())
    default = designers.linear(0.3, (1800.0, 2048.0), (2300.0, 2048.0))
    assert default.limits is None and "actuator_limits" not in default.to_dict()


# --- hostile files: every malformed program is a ProgramError naming the problem ----------------------------------


def _program_text_with(replace):
    """A valid program's JSON text with one value's literal text replaced: ``replace(data)`` gives (key path, text)."""
    data = _valid_dict()
    path, literal = replace(data)
    target = data
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = "@@LITERAL@@"
    return json.dumps(data).replace('"@@LITERAL@@"', literal)


HUGE = str(10 ** 400)


@pytest.mark.parametrize("replace, message", [
    (lambda d: (["exposure_s"], HUGE), "exposure_s is a number too large"),
    (lambda d: (["exposure_start_s"], "-" + HUGE), "exposure_start_s is a number too large"),
    (lambda d: (["segments", 1, "duration_s"], HUGE), "segment 1 duration_s is a number too large"),
    (lambda d: (["start_positions"], f"[{HUGE}, 2048]"), "start position is a number too large"),
    (lambda d: (["segments", 0, "target_positions"], f"[2048, {HUGE}]"), "segment 0 target is a number too large"),
    (lambda d: (["actuator_limits"], f'{{"max_speed_positions_per_s": {HUGE}, '
                                     '"max_acceleration_positions_per_s2": 1e7}'),
     "actuator_limits max_speed_positions_per_s is a number too large"),
    (lambda d: (["exposure_s"], "9" * 4301), r"number too large to read \(an integer of more than 4300 digits\)"),
    (lambda d: (["design"], '{"seed": ' + "1" * 5000 + "}"), "number too large to read"),
])
def test_numbers_too_large_for_a_float_are_program_errors(replace, message):
    with pytest.raises(ProgramError, match=message):
        MotionProgram.from_json(_program_text_with(replace))


@pytest.mark.parametrize("text", [
    "[" * 100_000 + "]" * 100_000,
    '{"a": ' * 100_000 + "1" + "}" * 100_000,
    _program_text_with(lambda d: (["design"], '{"x": ' + "[" * 500 + "]" * 500 + "}")),
    _program_text_with(lambda d: (["start_positions"], "[" * 900 + "]" * 900)),
])
def test_deeply_nested_files_are_program_errors(text):
    with pytest.raises(ProgramError, match="nested too deeply"):
        MotionProgram.from_json(text)


def test_from_dict_refuses_deep_and_cyclic_data_without_recursing():
    deep = _valid_dict()
    inner = deep["design"]
    for _ in range(10_000):
        inner["x"] = {}
        inner = inner["x"]
    with pytest.raises(ProgramError, match="nested too deeply"):
        MotionProgram.from_dict(deep)
    cyclic = _valid_dict()
    cyclic["design"]["self"] = cyclic["design"]
    with pytest.raises(ProgramError, match="nested too deeply"):
        MotionProgram.from_dict(cyclic)


def test_bytes_that_are_not_utf8_json_are_program_errors():
    with pytest.raises(ProgramError, match="not a text file"):
        MotionProgram.from_json(b'{"format": "\xff\xfe"}')
    assert MotionProgram.from_json(simple_program().to_json().encode()) == simple_program()


def test_error_messages_stay_short_for_huge_values():
    text = _program_text_with(lambda d: (["start_positions"], "[" + ", ".join(['"a"'] * 100_000) + "]"))
    with pytest.raises(ProgramError, match="pair of numbers") as caught:
        MotionProgram.from_json(text)
    assert len(str(caught.value)) < 200


def test_constructor_refuses_integers_too_large_for_a_float():
    with pytest.raises(ProgramError, match="segment 0 duration is a number too large"):
        simple_program(segments=(Segment((1000.0, 2000.0), 10 ** 400),))
    with pytest.raises(ProgramError, match="exposure_s is a number too large"):
        simple_program(exposure_s=10 ** 400)


def test_load_names_the_file_of_a_hostile_program(tmp_path):
    path = tmp_path / "deep.json"
    path.write_text("[" * 100_000, encoding="utf-8")
    with pytest.raises(ProgramError, match=r"deep\.json: program file is nested too deeply"):
        MotionProgram.load(path)
    path = tmp_path / "huge.json"
    path.write_text(_program_text_with(lambda d: (["exposure_s"], "1" * 4400)), encoding="utf-8")
    with pytest.raises(ProgramError, match=r"huge\.json: program file holds a number too large to read"):
        MotionProgram.load(path)
