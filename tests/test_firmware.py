"""Tests of the firmware through the ctypes binding: handshake, program timing, refusals, faults, closed loop
(steps, ramps with and without the velocity feed-forward, the parabola on the lens model)."""

import control
import numpy as np
import pytest

from lensmotion import pid_reference, protocol, units

pytestmark = pytest.mark.native


@pytest.fixture
def fw():
    from lensmotion import firmware

    try:
        instance = firmware.Firmware()
    except firmware.FirmwareUnavailableError as error:
        pytest.skip(f"firmware host library unavailable: {error}")
    yield instance
    instance.close()


def _replies(fw):
    return [e for e in protocol.FrameDecoder().feed(fw.transmit())]


def move_now(x_q8, y_q8):
    return protocol.Message("move_now", x_positions_q8=x_q8, y_positions_q8=y_q8)


def move_linear(x_q8, y_q8, ticks):
    return protocol.Message("move_linear", x_positions_q8=x_q8, y_positions_q8=y_q8, duration_ticks=ticks)


def start(delay_ticks=0, ticks=0):
    return protocol.Message("start", trigger_delay_ticks=delay_ticks, trigger_ticks=ticks, total_moves=0)


def _load(fw, encoder, messages):
    for message in messages:
        fw.receive(encoder.encode(message))


def _send(fw, encoder, name, **fields):
    fw.receive(encoder.encode(protocol.Message(name, **fields)))
    replies = _replies(fw)
    assert replies and replies[0].name == "ack", replies
    return replies


def test_identify_reports_protocol_hash_and_defaults(fw):
    from lensmotion import firmware

    encoder = protocol.Encoder()
    ack, identity = _send(fw, encoder, "identify")
    assert identity.name == "identify_response"
    assert identity["protocol_hash"] == protocol.PROTOCOL_HASH
    assert identity["abi_version"] == firmware.ABI_VERSION
    assert identity["queue_capacity"] == fw.limits().queue_capacity == 64
    status = fw.status()
    assert (status.state, status.fault) == ("idle", "none")
    assert status.reference_positions_q8 == (units.CENTRE_POSITION * 256,) * 2
    for axis in (0, 1):
        config = fw.axis_config(axis)
        assert config[:7] == pid_reference.default_fixed_gains(axis).as_config_vector()
        assert config.kv_q16 == config.kd_q16


def test_program_reference_and_trigger_are_exact_to_the_tick(fw):
    commands = [move_now(1000 * 256, 2048 * 256), move_linear(1300 * 256, 2048 * 256, 30),
                move_linear(1300 * 256, 1948 * 256 + 77, 7)]
    _load(fw, protocol.Encoder(), commands + [start(5, 20)])
    assert all(r.name == "ack" and r["result"] == 0 for r in _replies(fw))
    total = protocol.moves_duration_ticks(commands)
    for n in range(total + 1):
        out = fw.tick((2048, 2048))
        ref_x, ref_y = fw.status().reference_positions_q8
        if n == 0:
            assert (ref_x, ref_y) == (1000 * 256, 2048 * 256)
        elif n <= 30:
            assert ref_x == 1000 * 256 + n * 10 * 256
        elif n < total:
            # floor interpolation of -100 positions + 77/256 over 7 ticks
            assert ref_y == 2048 * 256 + ((-100 * 256 + 77) * (n - 30)) // 7
        assert out.trigger == (5 <= n < 25)
        assert out.drive_duty.shape == (2,)
    assert fw.status().state == "idle"
    done = [r for r in _replies(fw) if r.name == "program_done"]
    assert done and done[0]["reason"] == 0 and done[0]["commands"] == 3


def test_out_of_window_targets_are_refused_and_not_executed(fw):
    encoder = protocol.Encoder()
    for x in (units.SAFE_MIN_POSITION - 1, units.SAFE_MAX_POSITION + 1):
        replies = _send(fw, encoder, "move_now", x_positions_q8=x * 256, y_positions_q8=2048 * 256)
        assert replies[0]["result"] == protocol.SPEC.enums["result"]["out_of_window"]
    assert fw.status().queue_depth == 0
    _send(fw, encoder, "move_now", x_positions_q8=units.SAFE_MAX_POSITION * 256, y_positions_q8=2048 * 256)
    assert fw.status().queue_depth == 1
    assert fw.status().fault == "none"


def test_duplicate_frame_is_acked_but_not_executed_twice(fw):
    frame = protocol.encode_frame("move_now", 0, x_positions_q8=1000 * 256, y_positions_q8=2048 * 256)
    fw.receive(frame)
    fw.receive(frame)
    acks = _replies(fw)
    assert [(a.name, a["seq"]) for a in acks] == [("ack", 0), ("ack", 0)]
    assert fw.status().queue_depth == 1
    fw.receive(protocol.encode_frame("heartbeat", 5))
    nak = _replies(fw)[0]
    assert nak.name == "nak" and nak["error"] == protocol.SPEC.enums["result"]["out_of_order"]
    assert nak["expected_seq"] == 1


def test_queue_overflow_latches_fault_and_holds_centre_until_cleared(fw):
    encoder = protocol.Encoder()
    capacity = fw.limits().queue_capacity
    for _ in range(capacity):
        _send(fw, encoder, "move_linear", x_positions_q8=1000 * 256, y_positions_q8=2048 * 256, duration_ticks=10)
    replies = _send(fw, encoder, "move_linear", x_positions_q8=1000 * 256, y_positions_q8=2048 * 256, duration_ticks=10)
    assert replies[0]["result"] == protocol.SPEC.enums["result"]["queue_full"]
    fw.tick((2048, 2048))
    status = fw.status()
    assert (status.state, status.fault, status.queue_depth) == ("fault", "queue_overflow", 0)
    assert [r.name for r in _replies(fw)] == ["fault_report"]
    replies = _send(fw, encoder, "start", trigger_delay_ticks=0, trigger_ticks=0, total_moves=0)
    assert replies[0]["result"] == protocol.SPEC.enums["result"]["faulted"]
    # Held at the centre: an element displaced in +x is pushed back.
    out = fw.tick((2300, 2048))
    assert out.drive_duty[0] < 0 and fw.status().reference_positions_q8 == (2048 * 256, 2048 * 256)
    _send(fw, encoder, "clear_fault")
    fw.tick((2048, 2048))
    assert (fw.status().state, fw.status().fault) == ("idle", "none")


def test_lost_link_latches_fault_during_a_program(fw):
    encoder = protocol.Encoder()
    _send(fw, encoder, "configure_system", watchdog_ticks=20)
    _load(fw, encoder, [move_now(2048 * 256, 2048 * 256), move_linear(2048 * 256, 2048 * 256, 500), start()])
    for _ in range(19):
        fw.tick((2048, 2048))
    assert fw.status().state == "running"
    fw.tick((2048, 2048))
    assert (fw.status().state, fw.status().fault) == ("fault", "link_lost")


def _default_linear_loop():
    """python-control model of the default X loop: plant, z, the PID on the error and its measurement path."""
    fixed = pid_reference.default_fixed_gains(0)
    kp, ki, kd = fixed.kp_q16 / 65536, fixed.ki_q16 / 65536, fixed.kd_q16 / 65536
    alpha = fixed.d_filter_alpha_q15 / 32768
    gain = 1.0 * 5.0 / (20.0 * 511) / (units.MICRONS_PER_POSITION * 1e-6)
    plant = control.c2d(control.tf([gain], [0.01, 0.05, 20.0]), 1e-3, "zoh")
    z = control.tf([1, 0], [1], 1e-3)
    c_ref = kp + ki * z / (z - 1)
    c_meas = c_ref + kd * alpha * (z - 1) / (z - (1 - alpha))
    return plant, z, c_ref, c_meas


def test_closed_loop_step_with_c_firmware_matches_python_control(fw):
    plant, _, c_ref, c_meas = _default_linear_loop()
    loop = control.feedback(plant, c_meas) * c_ref
    n, step = 250, 120
    _, y_linear = control.forced_response(loop, np.arange(n) * 1e-3, np.full(n, float(step)))

    ss = control.ss(plant)
    a, b, c = np.asarray(ss.A), np.asarray(ss.B), np.asarray(ss.C)
    x = np.zeros((a.shape[0], 1))
    _load(fw, protocol.Encoder(), [move_now((2048 + step) * 256, 2048 * 256), start()])
    y_fw = np.empty(n)
    for i in range(n):
        y_fw[i] = (c @ x).item()
        out = fw.tick((2048 + int(round(y_fw[i])), 2048))
        x = a @ x + b * float(out.drive_duty[0])
    assert np.max(np.abs(y_fw - y_linear)) < 1.5


def _ramp_loop(control, kv):
    """Linear prediction (python-control) of the default loop tracking a ramp, with feed-forward gain kv."""
    plant, z, c_ref, c_meas = _default_linear_loop()
    return plant, control.feedback(plant, c_meas) * (c_ref + kv / 65536 * (z - 1) / z)


@pytest.mark.parametrize("kv_default", [False, True])
def test_closed_loop_ramp_with_sequencer_slope_matches_python_control(fw, kv_default):
    # A move_linear ramp: the sequencer feeds its slope forward (K_v = K_d by default), a move_now none.
    encoder = protocol.Encoder()
    fields = fw.axis_config(0)._asdict()
    if not kv_default:
        fields["kv_q16"] = 0
        _send(fw, encoder, "configure_axis", axis=0, **fields)
        assert fw.axis_config(0).kv_q16 == 0
    plant, loop = _ramp_loop(control, fields["kv_q16"])
    n, slope = 120, 3
    ticks = np.arange(n)
    _, y_linear = control.forced_response(loop, ticks * 1e-3, slope * ticks.astype(float))
    ss = control.ss(plant)
    a, b, c = np.asarray(ss.A), np.asarray(ss.B), np.asarray(ss.C)
    x = np.zeros((a.shape[0], 1))
    _load(fw, encoder, [move_now(2048 * 256, 2048 * 256), move_linear((2048 + slope * n) * 256, 2048 * 256, n),
                        start()])
    y_fw = np.empty(n)
    for i in range(n):
        y_fw[i] = (c @ x).item()
        out = fw.tick((2048 + int(round(y_fw[i])), 2048))
        assert fw.status().reference_positions_q8[0] == (2048 + slope * i) * 256
        x = a @ x + b * float(out.drive_duty[0])
    assert np.max(np.abs(y_fw - y_linear)) < 1.5
    lag = np.mean(slope * ticks[5:30] - y_fw[5:30])
    if kv_default:
        assert abs(lag) < 1.0
    else:
        assert lag > 6.0


def test_feedforward_brings_parabola_tracking_to_the_theory_reference():
    # Theory reference 2.7: d = 1000, T = 0.3 s, N_s = 16 at omega_n = 2 pi 50 Hz tracks with about 4.7 positions
    # rms (max 28) under the derivative-on-error law. With K_v = K_d the firmware does as well on the lens model;
    # with K_v = 0 (derivative on the measurement alone) the ramp lag triples the error.
    from lensmotion import designers, firmware
    from lensmotion.hil import simulate_program

    try:
        fields = firmware.Firmware().axis_config(0)._asdict()
    except firmware.FirmwareUnavailableError as error:
        pytest.skip(f"firmware host library unavailable: {error}")
    program = designers.parabolic(0.3, 1000, 16)
    with_ff = simulate_program(program, rng=1)
    without_ff = simulate_program(program, rng=1, axis_config={0: dict(fields, kv_q16=0)})
    assert with_ff.completed and without_ff.completed
    assert with_ff.rms_tracking_error_positions["x"] < 5.5
    assert with_ff.max_tracking_error_positions["x"] < 30.0
    assert without_ff.rms_tracking_error_positions["x"] > 3 * with_ff.rms_tracking_error_positions["x"]
    # The lag: without K_v the first 20 ms of the exposure trail the ramp by tens of positions.
    first_20_ms = slice(0, 20 * 20)
    assert np.mean(without_ff.tracking_error_positions[first_20_ms, 0]) > 30.0
    assert abs(np.mean(with_ff.tracking_error_positions[first_20_ms, 0])) < 10.0


def test_closed_instance_raises(fw):
    fw.close()
    with pytest.raises(ValueError, match="closed"):
        fw.tick((2048, 2048))
