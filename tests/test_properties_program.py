"""Property tests of lensmotion.program: hostile program files give ProgramError only; valid ones round-trip."""

from __future__ import annotations

import json

from hypothesis import given
from hypothesis import strategies as st

from lensmotion import designers, units
from lensmotion.program import MotionProgram, ProgramError, Segment

HUGE_INTEGERS = st.integers(min_value=2 ** 1024, max_value=2 ** 1100) | st.integers(min_value=-(2 ** 1100),
                                                                                  max_value=-(2 ** 1024))
SCALARS = (st.none() | st.booleans() | st.integers() | HUGE_INTEGERS | st.floats(allow_nan=True, allow_infinity=True)
           | st.text(max_size=20))


def _json_values(scalars):
    return st.recursive(scalars, lambda children: st.lists(children, max_size=5)
                        | st.dictionaries(st.text(max_size=10), children, max_size=5), max_leaves=30)


JSON_VALUES = _json_values(SCALARS)
#: JSON values equal to themselves (no NaN), for designs that must compare equal after a round trip.
COMPARABLE_VALUES = _json_values(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False)
                                 | st.text(max_size=20))


def _loads_or_program_error(text):
    """Parse ``text``; anything but a program or a ProgramError fails the test."""
    try:
        program = MotionProgram.from_json(text)
    except ProgramError:
        return None
    assert isinstance(program, MotionProgram)
    return program


def _valid_data():
    return designers.parabolic(0.3, 250, 5).to_dict()


def _paths(value, prefix=()):
    """Every key path into a JSON value, its root included."""
    yield prefix
    if isinstance(value, dict):
        for key, item in value.items():
            yield from _paths(item, prefix + (key,))
    elif isinstance(value, list):
        for index, item in enumerate(value):
            yield from _paths(item, prefix + (index,))


VALID_PATHS = list(_paths(_valid_data()))[1:]


@given(JSON_VALUES)
def test_any_json_value_gives_a_program_or_a_program_error(value):
    _loads_or_program_error(json.dumps(value))


@given(st.sampled_from(VALID_PATHS), JSON_VALUES)
def test_any_field_of_a_valid_program_replaced_gives_a_program_or_a_program_error(path, value):
    data = _valid_data()
    target = data
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    _loads_or_program_error(json.dumps(data))


@given(st.sampled_from(VALID_PATHS), st.text(max_size=30))
def test_any_field_of_a_valid_program_replaced_by_any_text_gives_a_program_or_a_program_error(path, literal):
    data = _valid_data()
    target = data
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = "@@LITERAL@@"
    _loads_or_program_error(json.dumps(data).replace('"@@LITERAL@@"', literal))


@given(st.text() | st.binary())
def test_any_text_or_bytes_gives_a_program_or_a_program_error(text):
    _loads_or_program_error(text)


CONTENT = MotionProgram.from_dict(_valid_data()).to_json().encode()


@given(st.integers(min_value=0, max_value=len(CONTENT)), st.binary(max_size=8), st.integers(min_value=0, max_value=8))
def test_edited_program_bytes_give_a_program_or_a_program_error(offset, inserted, deleted):
    _loads_or_program_error(CONTENT[:offset] + inserted + CONTENT[offset + deleted:])


@given(st.integers(min_value=1, max_value=20_000), st.sampled_from(["[", '{"a": ']))
def test_any_nesting_depth_gives_a_program_error(depth, opener):
    closer = "]" if opener == "[" else "}"
    _loads_or_program_error(opener * depth + ("1" if opener != "[" else "") + closer * depth)


POSITIONS = st.floats(min_value=units.SAFE_MIN_POSITION, max_value=units.SAFE_MAX_POSITION)


@st.composite
def programs(draw):
    """Valid programs: positions anywhere in the safe window, whole-tick durations, an exposure inside."""
    ticks = draw(st.lists(st.integers(min_value=1, max_value=2000), min_size=1, max_size=12))
    segments = tuple(Segment((draw(POSITIONS), draw(POSITIONS)), count / 1000) for count in ticks)
    total = sum(ticks)
    start = draw(st.integers(min_value=0, max_value=total - 1))
    exposure = draw(st.integers(min_value=1, max_value=total - start))
    design = draw(st.dictionaries(st.text(max_size=8), COMPARABLE_VALUES, max_size=3))
    return MotionProgram((draw(POSITIONS), draw(POSITIONS)), segments, start / 1000, exposure / 1000,
                         name=draw(st.text(max_size=10)), design=design)


@given(programs())
def test_valid_programs_round_trip_through_json(program):
    text = program.to_json()
    again = MotionProgram.from_json(text)
    assert again == program
    assert again.name == program.name and again.design == program.design
    assert again.to_json() == text
