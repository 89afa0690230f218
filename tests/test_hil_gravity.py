"""Gravity in the loop: the feed-forward follows the camera's roll, and vertical motion is asymmetric up and down."""

import math
from dataclasses import replace

import numpy as np
import pytest

from lensmotion import designers, firmware
from lensmotion.lens_model import LensParams
from lensmotion.program import ActuatorLimits

try:
    firmware.load_library()
    NATIVE = True
except firmware.FirmwareUnavailableError:
    NATIVE = False

pytestmark = [pytest.mark.native,
              pytest.mark.skipif(not NATIVE, reason="the firmware host library is not built (run `make install`)")]


def rolled(degrees):
    params = LensParams()
    return replace(params, mechanics=replace(params.mechanics, camera_roll_rad=math.radians(degrees)))


def test_gravity_offset_follows_the_camera_roll():
    from lensmotion.hil import gravity_axis_config

    assert gravity_axis_config(rolled(0)) == {}
    config = gravity_axis_config(rolled(90))
    weight_duty = LensParams().gravity_offset_duty[1]
    assert config[0]["feedforward_duty"] == round(weight_duty) and "axis" not in config[0]
    assert config[1]["feedforward_duty"] == 0


def test_a_rolled_camera_holds_still_on_both_axes():
    from lensmotion.hil import simulate_program

    result = simulate_program(designers.hold(0.2, settle_s=0.2), lens=rolled(90), rng=5)
    error = result.exposure_true_positions - result.exposure_ideal_positions
    assert result.faults == []
    assert np.all(np.abs(error.mean(axis=0)) < 1.0), "the integrator need not hold the weight: no sag on X"


def burst_excursions(lens, seed):
    """Tip excursions (counts from the centre) of a fast '+' burst: +x, -x, +y, -y."""
    from lensmotion.hil import simulate_program

    program = designers.cross(0.3, 150, limits=ActuatorLimits(1e6, 1e9))
    result = simulate_program(program, lens=lens, rng=seed)
    assert result.completed and result.faults == []
    offset = result.exposure_true_positions - 2048.0
    return offset[:, 0].max(), -offset[:, 0].min(), offset[:, 1].max(), -offset[:, 1].min()


def test_vertical_motion_is_asymmetric_where_gravity_acts():
    """The paper (section 4): gravity gives vertical motions different accelerations up and down.

    The drive saturates on the fast legs; with the weight held by a constant offset, the headroom towards
    higher positions (against gravity) is smaller than towards lower positions, so the legs overshoot more
    downwards. Rolling the camera by 90 degrees moves the effect from Y to X.
    """
    landscape = burst_excursions(rolled(0), seed=11)
    portrait = burst_excursions(rolled(90), seed=11)
    asymmetry = lambda tips, axis: tips[2 * axis + 1] - tips[2 * axis]  # noqa: E731 (down minus up)
    assert asymmetry(landscape, 1) - asymmetry(portrait, 1) > 50
    assert asymmetry(portrait, 0) - asymmetry(landscape, 0) > 50
