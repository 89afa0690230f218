"""Tests of lensmotion.units: constants, tick and micron conversions, Q.8 fixed point and the Optics geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lensmotion import units


def test_constants_follow_the_paper():
    assert units.MICRONS_PER_POSITION == pytest.approx(0.8545, abs=5e-5)
    assert units.CENTRE_POSITION == 2048
    assert (units.SAFE_MIN_POSITION, units.SAFE_MAX_POSITION) == (500, 3595)
    assert units.SAFE_MAX_POSITION - units.SAFE_MIN_POSITION + 1 == units.SAFE_WINDOW_POSITIONS == 3096
    assert units.TICK_S == pytest.approx(1e-3, rel=1e-15)
    assert (units.SENSOR_WIDTH_PX, units.SENSOR_HEIGHT_PX, units.PIXEL_PITCH_UM) == (4872, 3248, 7.4)
    assert units.DEFAULT_PX_PER_POSITION == 0.178
    # Derived figures of theory reference 0: the usable range is 2.646 mm of lens travel, 551 px of image travel,
    # and the decentering sensitivity (image shift per lens shift) is about 1.54.
    assert float(units.positions_to_microns(3096)) / 1000 == pytest.approx(2.646, abs=5e-4)
    assert 3096 * units.DEFAULT_PX_PER_POSITION == pytest.approx(551, abs=0.5)
    assert units.DEFAULT_PX_PER_POSITION * units.PIXEL_PITCH_UM / units.MICRONS_PER_POSITION == pytest.approx(
        1.54, abs=0.005)


def test_seconds_to_ticks_exact_and_array():
    assert units.seconds_to_ticks(0.3) == 300
    assert isinstance(units.seconds_to_ticks(0.3), int)
    # Float round-off such as 0.1 + 0.2 is still a whole number of ticks.
    assert units.seconds_to_ticks(0.1 + 0.2) == 300
    ticks = units.seconds_to_ticks([0.0, 0.001, 1.5])
    assert ticks.dtype == np.int64
    np.testing.assert_array_equal(ticks, [0, 1, 1500])


@pytest.mark.parametrize("duration_s", [0.0005, 0.3001, 1e-4, [0.001, 0.0025]])
def test_seconds_to_ticks_strict_rejects_fractional_ticks(duration_s):
    with pytest.raises(ValueError, match="not a whole number of 1 ms control ticks"):
        units.seconds_to_ticks(duration_s)


def test_seconds_to_ticks_rounds_when_not_strict():
    assert units.seconds_to_ticks(0.0004, strict=False) == 0
    assert units.seconds_to_ticks(0.0016, strict=False) == 2
    np.testing.assert_array_equal(units.seconds_to_ticks([0.0104, 0.0496], strict=False), [10, 50])


def test_ticks_to_seconds_round_trip(rng):
    ticks = rng.integers(0, 10**6, size=100)
    seconds = units.ticks_to_seconds(ticks)
    np.testing.assert_allclose(seconds, ticks / 1000.0, rtol=1e-15)
    np.testing.assert_array_equal(units.seconds_to_ticks(seconds), ticks)
    assert isinstance(units.ticks_to_seconds(7), float)
    assert units.ticks_to_seconds(7) == pytest.approx(0.007)


def test_is_tick_aligned():
    assert units.is_tick_aligned(0.3)
    assert units.is_tick_aligned(0.1 + 0.2)
    assert units.is_tick_aligned(0.0)
    assert not units.is_tick_aligned(0.3 / 14)
    assert not units.is_tick_aligned(0.0005)


def test_positions_and_microns(rng):
    assert float(units.positions_to_microns(4096)) == pytest.approx(3500.0, rel=1e-15)
    assert float(units.microns_to_positions(0.8545)) == pytest.approx(1.0, abs=1e-4)
    positions = rng.uniform(-4096, 4096, size=50)
    np.testing.assert_allclose(units.microns_to_positions(units.positions_to_microns(positions)), positions,
                               rtol=1e-14)


def test_q8_fixed_point_round_trip(rng):
    assert units.POSITION_FRACTION_BITS == 8
    assert units.positions_to_fixed(2048.5) == 2048 * 256 + 128
    assert units.positions_to_fixed(-1.25) == -320
    assert float(units.fixed_to_positions(2048 * 256 + 128)) == 2048.5
    # Multiples of 1/256 survive exactly; other values round to the nearest one (error <= 1/512).
    exact = rng.integers(0, 4096 * 256, size=200) / 256.0
    for value in exact:
        assert float(units.fixed_to_positions(units.positions_to_fixed(value))) == value
    for value in rng.uniform(0, 4095, size=200):
        fixed = units.positions_to_fixed(value)
        assert isinstance(fixed, int)
        assert abs(float(units.fixed_to_positions(fixed)) - value) <= 1 / 512 + 1e-12
    np.testing.assert_array_equal(units.fixed_to_positions(np.array([256, 512])), [1.0, 2.0])


def test_to_fixed_limits_and_errors():
    assert units.to_fixed(2**23 - 1 / 256, 8) == 2**31 - 1
    assert units.to_fixed(-(2**23), 8) == -(2**31)
    with pytest.raises(ValueError, match="does not fit a signed 32-bit integer with 8 fraction bits"):
        units.to_fixed(2**23, 8)
    with pytest.raises(ValueError, match="does not fit a signed 32-bit"):
        units.to_fixed(-(2**23) - 1, 8)
    assert units.to_fixed(255, 0, bits=8, signed=False) == 255
    with pytest.raises(ValueError, match="unsigned 8-bit"):
        units.to_fixed(256, 0, bits=8, signed=False)
    with pytest.raises(ValueError, match="unsigned 16-bit"):
        units.to_fixed(-0.01, 8, bits=16, signed=False)
    with pytest.raises(ValueError, match="does not fit a signed 32-bit"):
        units.positions_to_fixed(1e7)
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError, match="non-finite"):
            units.to_fixed(bad, 8)
        with pytest.raises(ValueError, match="non-finite"):
            units.positions_to_fixed(bad)


@pytest.mark.parametrize(
    "focal_length_mm,distance_m,expected_px_per_s",
    [(70, 2, 1470), (70, 10, 286), (135, 3, 1910), (135, 8, 696), (200, 5, 1689), (200, 2, 4505), (200, 10, 827)],
)
def test_optics_object_velocity_matches_table_3_9(focal_length_mm, distance_m, expected_px_per_s):
    optics = units.Optics(focal_length_mm=focal_length_mm, subject_distance_m=distance_m)
    assert float(optics.object_velocity_to_px_per_s(0.3)) == pytest.approx(expected_px_per_s, abs=1.0)
    assert optics.magnification == pytest.approx(focal_length_mm / (distance_m * 1000 - focal_length_mm), rel=1e-12)
    assert float(optics.px_per_s_to_object_velocity(optics.object_velocity_to_px_per_s(0.3))) == pytest.approx(
        0.3, rel=1e-12)


def test_optics_default_head_preset_and_position_mapping(rng):
    optics = units.Optics()
    # Default 200 mm at 5.6 m: a 0.3 m/s head moves at about 1500 px/s (theory reference 3.9 item 3).
    assert float(optics.object_velocity_to_px_per_s(0.3)) == pytest.approx(1500, rel=0.02)
    assert float(optics.positions_to_px(1000)) == pytest.approx(178.0, rel=1e-12)
    values = rng.uniform(-3000, 3000, size=20)
    np.testing.assert_allclose(optics.px_to_positions(optics.positions_to_px(values)), values, rtol=1e-13)
    mirrored = units.Optics(px_per_position=-0.178)
    np.testing.assert_allclose(mirrored.positions_to_px(values), -optics.positions_to_px(values), rtol=1e-15)
    velocities = np.array([-1.0, 0.0, 0.5])
    np.testing.assert_allclose(optics.object_velocity_to_px_per_s(velocities),
                               velocities * optics.magnification / 7.4e-6, rtol=1e-12)
    assert optics.to_dict() == {"px_per_position": 0.178, "focal_length_mm": 200.0, "subject_distance_m": 5.6,
                                "pixel_pitch_um": 7.4}
    with pytest.raises(AttributeError):
        optics.px_per_position = 0.2


@pytest.mark.parametrize(
    "kwargs,message",
    [
        ({"px_per_position": math.nan}, "px_per_position must be finite"),
        ({"focal_length_mm": math.inf}, "focal_length_mm must be finite"),
        ({"px_per_position": 0.0}, "px_per_position must be non-zero"),
        ({"focal_length_mm": 0.0}, "must be positive"),
        ({"pixel_pitch_um": -7.4}, "must be positive"),
        ({"subject_distance_m": 0.2}, "must exceed the focal length"),
        ({"subject_distance_m": 0.1, "focal_length_mm": 135.0}, "must exceed the focal length"),
    ],
)
def test_invalid_optics_raise(kwargs, message):
    with pytest.raises(ValueError, match=message):
        units.Optics(**kwargs)
