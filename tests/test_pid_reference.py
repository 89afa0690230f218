"""Tests of lensmotion.pid_reference: SI->fixed conversion, bit-exactness against the C PID, closed loop vs control."""

import math

import numpy as np
import pytest

from lensmotion import pid_reference as pr
from lensmotion import units


def _native():
    from lensmotion import firmware

    try:
        firmware.load_library()
    except firmware.FirmwareUnavailableError as error:
        pytest.skip(f"firmware host library unavailable: {error}")
    return firmware


def test_gain_conversion_matches_hand_computation():
    fixed = pr.default_fixed_gains(1)
    duty_per_amp = 20.0 * 511 / 5.0
    assert fixed.kp_q16 == round(8.43e-4 * duty_per_amp * 65536)
    assert fixed.ki_q16 == round(3.31e-2 * 1e-3 * duty_per_amp * 65536)
    assert fixed.kd_q16 == round(3.76e-6 / 1e-3 * duty_per_amp * 65536)
    assert fixed.d_filter_alpha_q15 == round((1 - math.exp(-2 * math.pi * 150 * 1e-3)) * 32768)
    assert fixed.feedforward_duty == 200  # 98 mA -> 0.392 of full scale
    assert pr.default_fixed_gains(0).feedforward_duty == 0


def test_bad_gains_are_rejected():
    with pytest.raises(ValueError, match="negative"):
        pr.gains_to_fixed(pr.PidGainsSI(kp_a_per_count=-1.0))
    with pytest.raises(ValueError, match="does not fit"):
        pr.gains_to_fixed(pr.PidGainsSI(kp_a_per_count=1e3))
    with pytest.raises(ValueError, match="feedforward"):
        pr.gains_to_fixed(pr.PidGainsSI(feedforward_a=1.0))
    with pytest.raises(ValueError, match="axis"):
        pr.default_fixed_gains(2)


def _random_gains(rng):
    limit = int(rng.integers(1, 512))
    return pr.FixedGains(
        kp_q16=int(rng.choice([0, rng.integers(0, 2**20), rng.integers(0, 2**31)])),
        ki_q16=int(rng.choice([0, rng.integers(0, 2**16), rng.integers(0, 2**31)])),
        kd_q16=int(rng.choice([0, rng.integers(0, 2**21), rng.integers(0, 2**31)])),
        d_filter_alpha_q15=int(rng.integers(1, 32769)),
        feedforward_duty=int(rng.integers(-limit, limit + 1)),
        duty_limit=limit,
    )


@pytest.mark.native
def test_python_reference_matches_c_bit_for_bit():
    firmware = _native()
    rng = np.random.default_rng(2011)
    saturated_steps = 0
    for trial in range(40):
        fixed = _random_gains(rng)
        state = pr.PidState()
        native_state = state.as_vector()
        pos = int(rng.integers(0, 4096))
        for step in range(100):
            if rng.random() < 0.1:
                ref = int(rng.choice([-(2**31), 2**31 - 1]))
            else:
                ref = int(rng.integers(0, 4096 * 256))
            pos = int(np.clip(pos + rng.integers(-300, 301), 0, 4095)) if rng.random() < 0.9 else int(rng.integers(0, 4096))
            drive, state = pr.pid_step(fixed, state, ref, pos)
            native_drive, native_state = firmware.pid_step_native(fixed.as_config_vector(), native_state, ref, pos)
            assert (drive, state.as_vector()) == (native_drive, native_state), (trial, step)
            saturated_steps += state.saturated
    assert saturated_steps > 100  # the random cases exercise saturation and anti-windup


def test_reference_loop_matches_python_control_step_response():
    control = pytest.importorskip("control")
    fixed = pr.default_fixed_gains(0)
    kp, ki, kd = (fixed.kp_q16 / 65536, fixed.ki_q16 / 65536, fixed.kd_q16 / 65536)
    alpha = fixed.d_filter_alpha_q15 / 32768
    # Plant m s^2 + c s + k driven by K_f V_s / (R 511) newtons per duty count, output in lens counts.
    counts_per_newton_gain = 1.0 * 5.0 / (20.0 * 511) / (units.MICRONS_PER_POSITION * 1e-6)
    for stiffness in (0.0, 20.0):
        plant = control.c2d(control.tf([counts_per_newton_gain], [0.01, 0.05, stiffness]), 1e-3, "zoh")
        z = control.tf([1, 0], [1], 1e-3)
        c_ref = kp + ki * z / (z - 1)                      # from the reference (no derivative kick)
        c_meas = c_ref + kd * alpha * (z - 1) / (z - (1 - alpha))  # from the measurement
        loop = control.feedback(plant, c_meas) * c_ref
        n, step = 300, 100
        _, y_linear = control.forced_response(loop, np.arange(n) * 1e-3, np.full(n, float(step)))
        ss = control.ss(plant)
        a, b, c = np.asarray(ss.A), np.asarray(ss.B), np.asarray(ss.C)
        x = np.zeros((a.shape[0], 1))
        pid = pr.FixedPointPid(fixed)
        y_fixed = np.empty(n)
        for i in range(n):
            y_fixed[i] = (c @ x).item()
            drive = pid.step((2048 + step) * 256, 2048 + int(round(y_fixed[i])))
            x = a @ x + b * drive
        # Only ADC and duty quantisation separate the two: within about one count over the whole response.
        assert np.max(np.abs(y_fixed - y_linear)) < 1.5
        assert y_linear.max() > step * 1.05  # the design overshoots (zeta 0.7 plus the integral zero)
