"""Tests of the physical lens model against closed forms, scipy.signal and its own invariants."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy import signal

from lensmotion import units
from lensmotion.lens_model import (
    CoilParams,
    DriverParams,
    LensModel,
    LensParams,
    MechanicsParams,
    PsdParams,
)

IDEAL_PSD = PsdParams(
    noise_sigma_lsb=0.0, timing_jitter_sigma_s=0.0, distortion_fraction=0.0, crosstalk_fraction=0.0,
    lowpass_corner_hz=math.inf,
)
NO_FRICTION = MechanicsParams(coulomb_friction_mean_n=0.0, coulomb_friction_sigma_n=0.0)
METRES_PER_COUNT = units.MICRONS_PER_POSITION * 1e-6


def linear_plant(params):
    """Continuous state space (x, v, i) of one axis without friction, input (V, constant force)."""
    mech, coil = params.mechanics, params.coil
    m, k, c = mech.mass_kg, mech.stiffness_n_per_m, mech.damping_n_s_per_m
    kf, r, ind = coil.force_constant_n_per_a, coil.resistance_ohm, coil.inductance_h
    a = np.array([[0.0, 1.0, 0.0], [-k / m, -c / m, kf / m], [0.0, -kf / ind, -r / ind]])
    b = np.array([[0.0, 0.0], [0.0, 1.0 / m], [1.0 / ind, 0.0]])
    return signal.StateSpace(a, b, np.eye(3), np.zeros((3, 2)))


def float_pid(lens, reference_positions, n_ticks, gravity_offset=True):
    """Plain floating-point PID of theory reference 3.6 driving the model (a test harness, not the firmware)."""
    kp, kd, ki = 8.43e-4, 3.76e-6, 3.31e-2
    coil, driver = lens.params.coil, lens.params.driver
    scale = coil.resistance_ohm / driver.supply_v * driver.full_scale_duty
    alpha = math.exp(-2 * math.pi * 150 * units.TICK_S)
    offset = lens.params.gravity_offset_duty / scale if gravity_offset else np.zeros(2)
    integral = np.zeros(2)
    derivative = np.zeros(2)
    counts = lens.reset(reference_positions[0])
    previous = reference_positions[0] - counts
    for tick in range(n_ticks):
        error = reference_positions[tick] - counts
        derivative = alpha * derivative + (1 - alpha) * (error - previous) / units.TICK_S
        previous = error
        duty = np.rint((kp * error + integral + kd * derivative + offset) * scale)
        saturated = np.abs(duty) > driver.full_scale_duty
        integral = np.where(saturated, integral, integral + ki * error * units.TICK_S)
        counts = lens.step(np.clip(duty, -driver.full_scale_duty, driver.full_scale_duty).astype(int))
    return lens.trace()


def test_gravity_fall_matches_linear_closed_form():
    # Unpowered element (0 V across the coil: back-EMF damping) falling from the centre on Y, with a
    # deterministic friction force; compare with scipy.signal.lsim of the continuous linear model.
    friction_n = 2e-3
    params = LensParams(
        mechanics=MechanicsParams(coulomb_friction_mean_n=friction_n, coulomb_friction_sigma_n=0.0),
        coil=CoilParams(force_constant_bell_fraction=0.0),
        psd=IDEAL_PSD,
    )
    lens = LensModel(params, rng=0)
    lens.reset()
    lens.run(np.zeros((14, 2), dtype=int))
    trace = lens.trace()
    mech = params.mechanics
    weight_n = mech.mass_kg * mech.gravity_m_per_s2
    times = trace.times_s
    inputs = np.column_stack([np.zeros_like(times), np.full_like(times, -weight_n + friction_n)])
    _, states, _ = signal.lsim(linear_plant(params), inputs, times)
    expected_positions = units.CENTRE_POSITION + states[:, 0] / METRES_PER_COUNT
    drop = units.CENTRE_POSITION - trace.positions[-1, 1]
    assert drop > 500  # it really fell (about 1 mm in 14 ms)
    np.testing.assert_allclose(trace.positions[:, 1], expected_positions, atol=0.01 * drop)
    # Free fall over the first 2 ms: x = -(g - F_c/m) t^2 / 2, up to the O(dt) lead of semi-implicit Euler
    # (a * dt * t / 2) and the back-EMF damping that starts with the velocity.
    early = times <= 2e-3
    accel = mech.gravity_m_per_s2 - friction_n / mech.mass_kg
    free_fall = -0.5 * accel * times[early] ** 2 / METRES_PER_COUNT
    bound = (0.5 * accel * params.substep_s * times[early] / METRES_PER_COUNT) * 1.05 + 0.02 * np.abs(free_fall)
    assert np.all(np.abs(trace.positions[early, 1] - units.CENTRE_POSITION - free_fall) <= bound + 1e-9)
    # X carries no gravity in landscape: stiction holds it exactly.
    assert np.all(trace.positions[:, 0] == units.CENTRE_POSITION)


def test_gravity_fall_stops_inelastically_at_end_stop():
    lens = LensModel(LensParams(psd=IDEAL_PSD), rng=0)
    counts = lens.reset()
    for _ in range(60):
        counts = lens.step([0, 0])
    trace = lens.trace()
    bottom = units.CENTRE_POSITION - lens.params.mechanics.end_stop_positions
    assert trace.positions[-1, 1] == pytest.approx(bottom)
    assert trace.positions[:, 1].min() >= bottom
    assert trace.velocities_m_per_s[-1, 1] == 0.0
    assert trace.end_stop_hits[1] > 0 and trace.end_stop_hits[0] == 0
    assert counts[1] == 0


def test_camera_roll_moves_gravity_to_x():
    params = LensParams(mechanics=replace(NO_FRICTION, camera_roll_rad=math.pi / 2), psd=IDEAL_PSD)
    lens = LensModel(params, rng=0)
    lens.reset()
    lens.run(np.zeros((5, 2), dtype=int))
    positions = lens.trace().positions
    assert positions[-1, 0] < units.CENTRE_POSITION - 50
    assert abs(positions[-1, 1] - units.CENTRE_POSITION) < 1e-6
    np.testing.assert_allclose(params.gravity_offset_duty, [200.4, 0.0], atol=0.1)


def test_step_response_matches_second_order_ringing():
    # Frictionless X axis, a constant duty: the spring-mass-damper with back-EMF damping rings at
    # omega_d = omega_n sqrt(1 - zeta^2) towards K_f V / (R k).
    params = LensParams(mechanics=NO_FRICTION, coil=CoilParams(force_constant_bell_fraction=0.0), psd=IDEAL_PSD)
    lens = LensModel(params, rng=0)
    lens.reset()
    duty = 40
    lens.run(np.tile([duty, 0], (400, 1)))
    trace = lens.trace()
    volts = params.driver.supply_v * duty / params.driver.full_scale_duty
    times = trace.times_s
    inputs = np.column_stack([np.full_like(times, volts), np.zeros_like(times)])
    inputs[: lens._latency_substeps + 1, 0] = 0.0
    _, states, _ = signal.lsim(linear_plant(params), inputs, times)
    x_positions = trace.positions[:, 0] - units.CENTRE_POSITION
    expected = states[:, 0] / METRES_PER_COUNT
    np.testing.assert_allclose(x_positions, expected, atol=0.005 * np.abs(expected).max())
    mech, coil = params.mechanics, params.coil
    final = coil.force_constant_n_per_a * volts / coil.resistance_ohm / mech.stiffness_n_per_m / METRES_PER_COUNT
    omega_n = math.sqrt(mech.stiffness_n_per_m / mech.mass_kg)
    zeta = (mech.damping_n_s_per_m + coil.force_constant_n_per_a**2 / coil.resistance_ohm) / (
        2 * math.sqrt(mech.stiffness_n_per_m * mech.mass_kg)
    )
    omega_d = omega_n * math.sqrt(1 - zeta**2)
    deviation = x_positions - final
    crossings = times[1:][np.diff(np.sign(deviation)) != 0]
    half_period = np.mean(np.diff(crossings))
    assert half_period == pytest.approx(math.pi / omega_d, rel=0.01)
    peak = x_positions.max()
    assert (peak - final) / final == pytest.approx(math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2)), rel=0.03)


def test_stiction_holds_under_small_force_and_breaks_above():
    mech = MechanicsParams(coulomb_friction_mean_n=2e-3, coulomb_friction_sigma_n=0.0, stiffness_n_per_m=0.0)
    params = LensParams(mechanics=mech, coil=CoilParams(force_constant_bell_fraction=0.0), psd=IDEAL_PSD)
    newtons_per_duty = params.coil.force_constant_n_per_a * params.driver.supply_v / (
        params.coil.resistance_ohm * params.driver.full_scale_duty
    )
    below = int(1.3 * 2e-3 / newtons_per_duty)
    assert below * newtons_per_duty > 2e-3  # above kinetic friction, below break-away
    lens = LensModel(params, rng=0)
    lens.reset()
    lens.run(np.tile([below, 0], (50, 1)))
    assert np.all(lens.trace().positions[:, 0] == units.CENTRE_POSITION)
    lens.reset()
    lens.run(np.tile([below + 1, 0], (50, 1)))
    moved = lens.trace().positions[-1, 0] - units.CENTRE_POSITION
    # Once sliding: m v' = (F - F_c) - c_tot v with c_tot = c + K_f^2 / R (back-EMF), from rest.
    net = (below + 1) * newtons_per_duty - 2e-3
    c_total = mech.damping_n_s_per_m + params.coil.force_constant_n_per_a**2 / params.coil.resistance_ohm
    tau = mech.mass_kg / c_total
    duration = 0.05 - lens._latency_substeps * params.substep_s
    expected = net / c_total * (duration - tau * (1 - math.exp(-duration / tau))) / METRES_PER_COUNT
    assert moved == pytest.approx(expected, rel=0.02)


def test_adc_quantises_and_clips():
    lens = LensModel(LensParams(psd=IDEAL_PSD), rng=0)
    assert lens.reset((2148.4, 1000.6)).tolist() == [2148, 1001]
    distorted = LensModel(LensParams(psd=replace(IDEAL_PSD, distortion_fraction=0.05)), rng=0)
    assert distorted.reset((4095.9, 0.0)).tolist() == [4095, 0]
    # Distortion is cubic: at the reference offset the reading is off by the given fraction.
    reference = distorted.params.psd.distortion_reference_positions
    counts = distorted.reset((units.CENTRE_POSITION + reference, units.CENTRE_POSITION))
    assert counts[0] == round(units.CENTRE_POSITION + 1.05 * reference)
    assert counts.dtype == np.int64


def test_sensor_noise_crosstalk_and_lowpass():
    noisy = LensModel(LensParams(psd=replace(IDEAL_PSD, noise_sigma_lsb=0.6)), rng=5)
    samples = np.array([noisy.reset((2048.0, 2048.0)) for _ in range(4000)])
    # Rounded Gaussian: variance sigma^2 + 1/12 (Sheppard) for sigma near 1 LSB.
    assert samples.std(axis=0) == pytest.approx(math.sqrt(0.36 + 1 / 12), rel=0.05)
    crosstalk = LensModel(LensParams(psd=replace(IDEAL_PSD, crosstalk_fraction=0.005)), rng=0)
    assert crosstalk.reset((2048.0, 3048.0)).tolist() == [2048 + 5, 3048]
    # A 100 Hz low-pass in front of the ADC: the reading follows scipy.signal.lfilter of the true 20 kHz path
    # through the impulse-invariant first-order filter, and lags a moving element by about v * tau.
    corner_hz = 100.0
    params = LensParams(
        mechanics=replace(NO_FRICTION, stiffness_n_per_m=0.0), psd=replace(IDEAL_PSD, lowpass_corner_hz=corner_hz)
    )
    lens = LensModel(params, rng=0)
    lens.reset((2048.0, 2048.0), velocity_m_per_s=(0.01, 0.0))
    counts = lens.run(np.zeros((10, 2), dtype=int))
    trace = lens.trace()
    pole = math.exp(-2 * math.pi * corner_hz * params.substep_s)
    offsets = trace.positions[:, 0] - 2048.0
    filtered, _ = signal.lfilter([1 - pole], [1, -pole], offsets[1:], zi=[pole * offsets[0]])
    np.testing.assert_allclose(counts[:, 0], np.rint(2048.0 + filtered[19::20]), atol=0)
    tau = 1 / (2 * math.pi * corner_hz)
    speed = trace.velocities_m_per_s[-1, 0] / METRES_PER_COUNT
    assert trace.positions[-1, 0] - counts[-1, 0] == pytest.approx(speed * tau * (1 - math.exp(-0.01 / tau)), rel=0.1)


def test_timing_jitter_scales_with_velocity():
    # Jitter delta turns into a reading error of about v * delta (theory reference 3.8).
    sigma_s = 40e-6
    params = LensParams(
        mechanics=replace(NO_FRICTION, stiffness_n_per_m=0.0, damping_n_s_per_m=0.0),
        coil=CoilParams(force_constant_bell_fraction=0.0),
        psd=replace(IDEAL_PSD, timing_jitter_sigma_s=sigma_s),
    )
    lens = LensModel(params, rng=11)
    speed_m_per_s = 0.02
    lens.reset((1000.0, 2048.0), velocity_m_per_s=(speed_m_per_s, 0.0))
    counts = lens.run(np.zeros((80, 2), dtype=int))
    trace = lens.trace()
    true = trace.positions[20::20, 0]
    speed_positions_per_s = trace.velocities_m_per_s[20::20, 0] / METRES_PER_COUNT
    residual = counts[:, 0] - true
    np.testing.assert_allclose(residual, speed_positions_per_s * trace.sample_offsets_s, atol=0.51)
    assert trace.sample_offsets_s.std() == pytest.approx(sigma_s, rel=0.25)
    expected = np.sqrt(np.mean(speed_positions_per_s**2)) * sigma_s
    assert residual.std() == pytest.approx(math.hypot(expected, math.sqrt(1 / 12)), rel=0.25)


def test_driver_saturates_and_quantises():
    lens = LensModel(LensParams(driver=DriverParams(pwm_bits=8)), rng=0)
    applied, saturated = lens.applied_duty([600, -100])
    assert saturated.tolist() == [True, False]
    assert applied[0] == 511
    # 8-bit PWM: 127 steps per polarity, so -100/511 of full scale lands on -25/127.
    assert applied[1] == pytest.approx(-25 / 127 * 511)
    lens.reset()
    lens.step([600, -100])
    assert lens.trace().saturated.tolist() == [[True, False]]
    with pytest.raises(ValueError, match="shape"):
        lens.step([1, 2, 3])


def test_same_seed_repeats_and_different_seeds_vary():
    reference = np.full((120, 2), 2048.0)
    reference[60:] = [2300.0, 1800.0]
    runs = [float_pid(LensModel(rng=seed), reference, 120) for seed in (7, 7, 8)]
    np.testing.assert_array_equal(runs[0].positions, runs[1].positions)
    np.testing.assert_array_equal(runs[0].sensor_positions, runs[1].sensor_positions)
    assert not np.array_equal(runs[0].positions, runs[2].positions)
    assert not np.array_equal(runs[0].coulomb_friction_n, runs[2].coulomb_friction_n)


def test_batched_ticks_equal_substep_integration():
    reference = np.full((200, 2), 1600.0)
    reference[40:] = np.linspace(1600, 2500, 160)[:, None]
    batched = LensModel(rng=4, engine="python")
    stepped = LensModel(rng=4, engine="python")
    stepped._tick_batched = lambda *args: None
    first = float_pid(batched, reference, 200)
    second = float_pid(stepped, reference, 200)
    assert 0 < batched.substep_ticks < 200
    np.testing.assert_allclose(first.positions, second.positions, atol=1e-6)
    np.testing.assert_array_equal(first.sensor_positions, second.sensor_positions)


def test_pid_holds_and_gravity_offset_removes_sag():
    # Theory reference 3.6/3.11: with the feed-forward the Y mean error is below 1 LSB; from a cold integrator
    # without it, Y sags by several LSB over the first 20 ms.
    reference = np.full((300, 2), 2048.0)
    sag_on, sag_off, hold = [], [], []
    for seed in (2, 3, 4):
        with_offset = float_pid(LensModel(rng=seed), reference, 300, gravity_offset=True)
        without = float_pid(LensModel(rng=seed), reference, 300, gravity_offset=False)
        sag_on.append(np.mean(with_offset.positions[: 20 * 20, 1] - 2048))
        sag_off.append(np.mean(without.positions[: 20 * 20, 1] - 2048))
        hold.append(np.abs(with_offset.positions[-2000:] - 2048).max())
    assert abs(np.mean(sag_on)) < 1.0
    assert np.mean(sag_off) < -3.0
    assert max(hold) < 3


def test_parameter_validation_names_the_problem():
    with pytest.raises(ValueError, match="mass_kg"):
        MechanicsParams(mass_kg=0.0)
    with pytest.raises(ValueError, match="compute_latency_s"):
        DriverParams(compute_latency_s=2e-3)
    with pytest.raises(ValueError, match="lowpass_corner_hz"):
        PsdParams(lowpass_corner_hz=0.0)
    with pytest.raises(ValueError, match="end stops"):
        LensModel(rng=0).reset((5000.0, 2048.0))


def test_a_model_without_recording_runs_the_same_and_keeps_no_trace():
    recorded, unrecorded = LensModel(rng=4), LensModel(rng=4, record=False)
    duty = np.array([30, 200])
    for _ in range(50):
        assert np.array_equal(recorded.step(duty), unrecorded.step(duty))
    assert len(recorded.trace().sensor_positions) == 50
    with pytest.raises(ValueError, match="record=False"):
        unrecorded.trace()


def vectorised_substeps(lens, state, old_voltage, new_voltage, constant_force):
    """The sub-step integration written over both axes at once with numpy: the reference for the scalar loop."""
    p = lens.params
    mech = p.mechanics
    n_sub, dt = lens._n_sub, lens._dt_s
    kf = p.coil.force_constant_n_per_a
    x, v, i = state
    result = np.empty((n_sub + 1, 3, 2))
    result[0] = state
    hits = np.zeros(2, dtype=np.int64)
    voltage = old_voltage
    for k in range(n_sub):
        if k == lens._latency_substeps:
            voltage = new_voltage
        i = lens._coil_decay * i + (1.0 - lens._coil_decay) * (voltage - kf * v) / p.coil.resistance_ohm
        force = kf * i - mech.stiffness_n_per_m * x - mech.damping_n_s_per_m * v + constant_force
        moving = np.abs(v) >= mech.stiction_velocity_m_per_s
        stuck = ~moving & (np.abs(force) <= lens._breakaway_n)
        direction = np.where(moving, np.sign(v), np.sign(force))
        v_new = v + (force - lens.coulomb_friction_n * direction) * (dt / mech.mass_kg)
        v_new = np.where(stuck | (v_new * direction < 0.0), 0.0, v_new)
        x = x + v_new * dt
        blocked = np.abs(x) >= lens._stop_m
        if blocked.any():
            x = np.clip(x, -lens._stop_m, lens._stop_m)
            v_new = np.where(blocked & (v_new * x > 0.0), 0.0, v_new)
            hits += blocked
        v = v_new
        result[k + 1] = np.stack([x, v, i])
    return result, hits


@pytest.mark.parametrize("seed", range(6))
def test_scalar_substeps_equal_the_vectorised_form_to_the_bit(seed):
    lens = LensModel(rng=seed)
    rng = np.random.default_rng(100 + seed)
    stop = lens._stop_m
    cases = [np.zeros((3, 2)), np.array([[0.999 * stop, -0.5 * stop], [0.02, -0.03], [0.01, 0.0]])]
    cases += [np.stack([rng.uniform(-stop, stop, 2), rng.normal(0, 0.01, 2) * rng.integers(0, 2, 2),
                        rng.normal(0, 0.05, 2)]) for _ in range(20)]
    supply = lens.params.driver.supply_v
    stop_hits = stuck_substeps = 0
    for state in cases:
        old_voltage, new_voltage = rng.uniform(-supply, supply, 2), rng.uniform(-supply, supply, 2)
        force = rng.normal(0, 0.05, 2)
        ours, our_hits = lens._tick_substeps(state, old_voltage, new_voltage, force)
        theirs, their_hits = vectorised_substeps(lens, state, old_voltage, new_voltage, force)
        np.testing.assert_array_equal(ours, theirs)
        np.testing.assert_array_equal(our_hits, their_hits)
        stop_hits += int(our_hits.sum())
        stuck_substeps += int(np.count_nonzero(ours[1:, 1] == 0))
    assert stop_hits > 0 and stuck_substeps > 0, "the end stop and stiction branches must both run"
