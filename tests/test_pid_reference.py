"""Tests of lensmotion.pid_reference: SI->fixed conversion, bit-exactness against the C PID, closed loop vs control
(steps and ramps, with and without the velocity feed-forward)."""

import math
from dataclasses import replace

import control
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
    assert fixed.kv_q16 == fixed.kd_q16  # the velocity feed-forward defaults to K_d
    assert pr.gains_to_fixed(pr.PidGainsSI(kv_a_s_per_count=1e-6)).kv_q16 == round(1e-6 / 1e-3 * duty_per_amp * 65536)
    small = pr.FixedGains(kp_q16=1, ki_q16=2, kd_q16=3, d_filter_alpha_q15=4, feedforward_duty=0, duty_limit=9)
    assert small.kv_q16 == 3
    fields = pr.configure_axis_fields(0, pr.gains_to_fixed(pr.PidGainsSI(kv_a_s_per_count=0.0)))
    assert fields["kv_q16"] == 0 and fields["kd_q16"] == fixed.kd_q16
    assert fixed.d_filter_alpha_q15 == round((1 - math.exp(-2 * math.pi * 150 * 1e-3)) * 32768)
    assert fixed.feedforward_duty == 200  # 98 mA -> 0.392 of full scale
    assert pr.default_fixed_gains(0).feedforward_duty == 0


def test_bad_gains_are_rejected():
    with pytest.raises(ValueError, match="negative"):
        pr.gains_to_fixed(pr.PidGainsSI(kp_a_per_count=-1.0))
    with pytest.raises(ValueError, match="negative"):
        pr.gains_to_fixed(pr.PidGainsSI(kv_a_s_per_count=-1e-6))
    with pytest.raises(ValueError, match="kv_q16"):
        pr.FixedGains(kp_q16=1, ki_q16=2, kd_q16=3, d_filter_alpha_q15=4, feedforward_duty=0, duty_limit=9, kv_q16=-1)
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
        kv_q16=int(rng.choice([0, rng.integers(0, 2**21), rng.integers(0, 2**31)])),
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
            slope = int(rng.choice([0, rng.integers(-40 * 256, 40 * 256), rng.integers(-(2**31), 2**31)]))
            drive, state = pr.pid_step(fixed, state, ref, pos, slope)
            native_drive, native_state = firmware.pid_step_native(fixed.as_config_vector(), native_state, ref, pos,
                                                                  slope)
            assert (drive, state.as_vector()) == (native_drive, native_state), (trial, step)
            saturated_steps += state.saturated
    assert saturated_steps > 100  # the random cases exercise saturation and anti-windup


def test_reference_loop_matches_python_control_step_response():
    fixed = pr.default_fixed_gains(0)
    kp, ki, kd = (fixed.kp_q16 / 65536, fixed.ki_q16 / 65536, fixed.kd_q16 / 65536)
    alpha = fixed.d_filter_alpha_q15 / 32768
    # Plant m s^2 + c s + k driven by K_f V_s / (R 511) newtons per duty count, output in positions.
    positions_per_newton_gain = 1.0 * 5.0 / (20.0 * 511) / (units.MICRONS_PER_POSITION * 1e-6)
    for stiffness in (0.0, 20.0):
        plant = control.c2d(control.tf([positions_per_newton_gain], [0.01, 0.05, stiffness]), 1e-3, "zoh")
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


def _plant(control, stiffness_n_per_m, damping_n_s_per_m=0.05):
    # m s^2 + c s + k driven by K_f V_s / (R 511) newtons per duty count, output in positions, ZOH at 1 kHz.
    positions_per_newton_gain = 1.0 * 5.0 / (20.0 * 511) / (units.MICRONS_PER_POSITION * 1e-6)
    return control.c2d(control.tf([positions_per_newton_gain], [0.01, damping_n_s_per_m, stiffness_n_per_m]), 1e-3, "zoh")


def _fixed_ramp(plant, fixed, slope_q8, n):
    """Track r_n = 2048 + n slope with the bit-exact PID fed the sequencer's slope; y at each sample instant."""
    import control

    ss = control.ss(plant)
    a, b, c = np.asarray(ss.A), np.asarray(ss.B), np.asarray(ss.C)
    x = np.zeros((a.shape[0], 1))
    pid = pr.FixedPointPid(fixed)
    y = np.empty(n)
    for i in range(n):
        y[i] = (c @ x).item()
        drive = pid.step(2048 * 256 + i * slope_q8, 2048 + int(round(y[i])), slope_q8 if i > 0 else 0)
        x = a @ x + b * drive
    return y


@pytest.mark.parametrize("with_feedforward", [False, True])
def test_ramp_tracking_matches_python_control_with_and_without_feedforward(with_feedforward):
    defaults = pr.default_fixed_gains(0)
    fixed = replace(defaults, kv_q16=defaults.kd_q16 if with_feedforward else 0)
    kp, ki, kd, kv = (v / 65536 for v in (fixed.kp_q16, fixed.ki_q16, fixed.kd_q16, fixed.kv_q16))
    alpha = fixed.d_filter_alpha_q15 / 32768
    plant = _plant(control, 20.0)
    z = control.tf([1, 0], [1], 1e-3)
    c_ref = kp + ki * z / (z - 1)
    c_meas = c_ref + kd * alpha * (z - 1) / (z - (1 - alpha))
    # u = C_ref e + K_v (1 - z^-1) r - K_d D y: the feed-forward is the reference's first difference.
    loop = control.feedback(plant, c_meas) * (c_ref + kv * (z - 1) / z)
    n, slope = 120, 4.0
    ticks = np.arange(n)
    _, y_linear = control.forced_response(loop, ticks * 1e-3, slope * ticks)
    y_fixed = _fixed_ramp(plant, fixed, int(slope * 256), n)
    assert np.max(np.abs(y_fixed - y_linear)) < 1.5
    lag = np.mean(slope * ticks[5:30] - y_linear[5:30])
    if with_feedforward:
        assert abs(lag) < 1.0  # K_v = K_d: no ramp lag from the start
    else:
        assert lag > 8.0  # the integrator has to wind up K_d * slope first


def test_steady_ramp_error_closed_form_without_integrator():
    # P + D only on a mass with damping c: at a steady ramp the drive balances b s, so
    # K_p e + K_v s - K_d s = b s and e = (b + K_d - K_v) s / K_p (b = c in duty per count/tick).
    plant = _plant(control, 0.0, damping_n_s_per_m=0.1)
    b = 0.1 * units.MICRONS_PER_POSITION * 1e-6 / 1e-3 / (1.0 * 5.0 / (20.0 * 511))
    defaults = pr.default_fixed_gains(0)
    slope, n = 4.0, 300
    for kv_q16 in (0, defaults.kd_q16, defaults.kd_q16 // 2):
        fixed = replace(defaults, ki_q16=0, kv_q16=kv_q16)
        y = _fixed_ramp(plant, fixed, int(slope * 256), n)
        error = slope * np.arange(n) - y
        expected = (b + (fixed.kd_q16 - kv_q16) / 65536) * slope / (fixed.kp_q16 / 65536)
        assert abs(np.mean(error[100:]) - expected) < 0.5, (kv_q16, np.mean(error[100:]), expected)
