"""The native lens model (native/src/lenssim.c) against the Python one, and the C firmware-in-the-loop tick loop."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from lensmotion import designers, native_lens, protocol
from lensmotion.hil import HilSession, simulate_program, simulate_stored_program
from lensmotion.lens_model import LensModel, LensParams, MechanicsParams, PsdParams
from lensmotion.rig import Rig

pytestmark = [
    pytest.mark.native,
    pytest.mark.skipif(not native_lens.available(), reason=f"native lens library: {native_lens.load_error()}"),
]


def wandering_duty(seed, n_ticks=2000, offset_y=150):
    """A random-walk drive that slides, sticks, reverses, saturates and reaches the end stops."""
    rng = np.random.default_rng(seed)
    duty = np.cumsum(rng.integers(-40, 41, size=(n_ticks, 2)), axis=0).clip(-600, 600)
    duty[:, 1] += offset_y
    return duty


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_native_tick_equals_the_python_substep_loop_to_the_bit(seed):
    duty = wandering_duty(seed)
    python = LensModel(rng=seed, engine="python")
    python._tick_batched = lambda *args: None  # every tick through the sub-step loop the C code mirrors
    native = LensModel(rng=seed, engine="native")
    python_counts = np.array([python.step(row) for row in duty])
    native_counts = np.array([native.step(row) for row in duty])
    ours, theirs = native.trace(), python.trace()
    assert native.engine == "native" and python.engine == "python"
    np.testing.assert_array_equal(ours.positions, theirs.positions)
    np.testing.assert_array_equal(ours.velocities_m_per_s, theirs.velocities_m_per_s)
    np.testing.assert_array_equal(ours.currents_a, theirs.currents_a)
    np.testing.assert_array_equal(ours.applied_duty, theirs.applied_duty)
    np.testing.assert_array_equal(ours.saturated, theirs.saturated)
    np.testing.assert_array_equal(ours.sample_offsets_s, theirs.sample_offsets_s)  # the same draws
    np.testing.assert_array_equal(ours.end_stop_hits, theirs.end_stop_hits)
    assert ours.end_stop_hits.sum() > 0 and ours.saturated.any(), "the end stops and saturation must be exercised"
    # The PSD filter is a recursion in C and a matrix product in Python: readings may differ by a rounding at a
    # half count, which these drives never hit.
    np.testing.assert_array_equal(native_counts, python_counts)


def test_native_model_without_jitter_or_filter_draws_what_python_draws():
    params = LensParams(psd=PsdParams(timing_jitter_sigma_s=0.0, lowpass_corner_hz=float("inf")),
                        mechanics=MechanicsParams(camera_roll_rad=0.4))
    duty = wandering_duty(7, 600)
    python, native = LensModel(params, rng=3, engine="python"), LensModel(params, rng=3, engine="native")
    python_counts = np.array([python.step(row) for row in duty])
    native_counts = np.array([native.step(row) for row in duty])
    np.testing.assert_array_equal(native_counts, python_counts)
    np.testing.assert_allclose(native.trace().positions, python.trace().positions, rtol=0, atol=1e-9)
    # Both generators end in the same state: the next draw agrees.
    assert native._rng.standard_normal() == python._rng.standard_normal()


def test_unrecorded_native_model_runs_the_same():
    duty = wandering_duty(4, 300)
    recorded, unrecorded = LensModel(rng=4), LensModel(rng=4, record=False)
    for row in duty:
        assert np.array_equal(recorded.step(row), unrecorded.step(row))
    with pytest.raises(ValueError, match="record=False"):
        unrecorded.trace()


def test_native_step_checks_its_input():
    lens = LensModel(rng=0, engine="native")
    with pytest.raises(ValueError, match="shape"):
        lens.step([1, 2, 3])
    with pytest.raises(ValueError, match="finite"):
        lens.step([np.nan, 0])
    with pytest.raises(ValueError, match="engine"):
        LensModel(engine="gpu")
    # A request far beyond full scale saturates as in Python (no int32 overflow).
    python = LensModel(rng=0, engine="python")
    assert np.array_equal(lens.step([1e12, -1e12]), python.step([1e12, -1e12]))
    assert lens.trace().saturated.tolist() == [[True, True]]


def test_auto_falls_back_to_python_and_native_insists_when_the_library_is_missing(tmp_path):
    script = ("from lensmotion.lens_model import LensModel\n"
              "from lensmotion import native_lens\n"
              "print(LensModel(rng=0).engine)\n"
              "try:\n"
              "    LensModel(engine='native')\n"
              "except native_lens.NativeLensUnavailableError as error:\n"
              "    print('refused:', error)\n")
    env = dict(os.environ, LENSMOTION_SIM_LIB=str(tmp_path / "missing.so"))
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True)
    lines = done.stdout.splitlines()
    assert lines[0] == "python"
    assert lines[1].startswith("refused:") and "LENSMOTION_SIM_LIB" in lines[1] and "missing.so" in lines[1]
    # Another project library in its place: refused by name, not a traceback.
    from lensmotion import firmware

    env["LENSMOTION_SIM_LIB"] = str(firmware.library_path())
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True)
    lines = done.stdout.splitlines()
    assert lines[0] == "python" and "is not the native lens model library" in lines[1]


def stepped_run(seed, n_ticks, rx_at):
    """A rig stepped one tick at a time: per-tick (drive, trigger, tx) and the lens trace."""
    rig = Rig(rng=seed)
    ticks = []
    for tick in range(n_ticks):
        sent = rig.step(rx_at.get(tick, b""))
        ticks.append((tuple(rig.output.drive_duty.tolist()), rig.output.trigger, sent))
    return ticks, rig.lens.trace(), rig.firmware.status()


def test_the_c_loop_goes_through_the_states_of_tick_by_tick_stepping():
    telemetry_on = protocol.encode_frame("telemetry_enable", 0, enable=1, decimation_ticks=1)
    move = protocol.encode_frame("move_now", 1, x_positions_q8=2400 * 256, y_positions_q8=1800 * 256)
    rx_at = {0: telemetry_on, 40: move}
    expected, expected_trace, expected_status = stepped_run(11, 300, rx_at)
    rig = Rig(rng=11)
    got, tick = [], 0
    while tick < 300:
        due = [at for at in sorted(rx_at) if at > tick]
        limit = (due[0] if due else 300) - tick
        ticks, sent, ends, drive, trigger = rig.run(limit, rx_at.get(tick, b""), stop_on_reply=True)
        starts = np.concatenate([[0], ends[:-1]])
        got += [(tuple(d), bool(t), sent[a:b]) for d, t, a, b in zip(drive.tolist(), trigger, starts, ends)]
        tick += ticks
    assert len(got) == 300
    assert got == expected
    trace = rig.lens.trace()
    np.testing.assert_array_equal(trace.positions, expected_trace.positions)
    np.testing.assert_array_equal(trace.sensor_positions, expected_trace.sensor_positions)
    assert rig.firmware.status() == expected_status


def test_a_run_stops_after_the_tick_that_brought_a_reply():
    rig = Rig(rng=2)
    rig.run(5, protocol.encode_frame("telemetry_enable", 0, enable=1, decimation_ticks=1))
    ticks, sent, _, _, _ = rig.run(50, stop_on_reply=True)
    assert ticks == 50  # telemetry alone is no reply
    ticks, sent, ends, _, _ = rig.run(50, protocol.encode_frame("heartbeat", 1), stop_on_reply=True)
    assert ticks == 1
    names = [frame.name for frame in protocol.FrameDecoder().feed(sent)]
    assert "ack" in names and len(ends) == 1


def test_a_run_stops_before_a_scheduled_trigger_input_change():
    rig = Rig(rng=2)
    rig.schedule_trigger_input(0.0204, False)  # seen by tick 21
    ticks, *_ = rig.run(100)
    assert ticks == 21 and rig.tick == 21
    ticks, *_ = rig.run(100)
    assert ticks == 100 and rig.tick == 121


def test_hil_session_ticks_in_c_are_those_of_single_ticks():
    program = designers.parabolic(0.3, 800, 10)
    chunked = simulate_program(program, rng=5)

    class OneTickSession(HilSession):
        def run_ticks(self, n_ticks, *, until=None, until_reply=None, heartbeat_ticks=100):
            stop = None if until_reply is None else (
                lambda session: any(until_reply(frame) for _, frame in session.replies[first:]))
            first = len(self.replies)
            return super().run_ticks(n_ticks, until=stop if until is None else until, heartbeat_ticks=heartbeat_ticks)

    import lensmotion.hil as hil

    original = hil.HilSession
    hil.HilSession = OneTickSession
    try:
        single = simulate_program(program, rng=5)
    finally:
        hil.HilSession = original
    assert chunked.completed and single.completed
    np.testing.assert_array_equal(chunked.true_positions, single.true_positions)
    np.testing.assert_array_equal(chunked.drive_duty, single.drive_duty)
    np.testing.assert_array_equal(chunked.trigger, single.trigger)
    np.testing.assert_array_equal(chunked.telemetry.reference, single.telemetry.reference)
    assert chunked.rms_tracking_error_positions == single.rms_tracking_error_positions


@pytest.mark.parametrize("runner", [simulate_program, simulate_stored_program])
def test_hil_runs_on_both_engines_agree(runner):
    program = designers.parabolic(0.3, 600, 8)
    native = runner(program, rng=9)
    python = runner(program, rng=9, lens_engine="python")
    assert native.completed and python.completed
    np.testing.assert_array_equal(native.drive_duty, python.drive_duty)
    np.testing.assert_allclose(native.true_positions, python.true_positions, rtol=0, atol=1e-6)
    for axis in ("x", "y", "overall"):
        assert native.rms_tracking_error_positions[axis] == pytest.approx(
            python.rms_tracking_error_positions[axis], rel=1e-9)


def test_decoder_reports_where_each_event_ends():
    frames = [protocol.encode_frame("heartbeat", seq) for seq in range(3)]
    data = frames[0] + b"\x00\x7e\x03" + frames[1][:5]
    decoder = protocol.FrameDecoder()
    ends = []
    events = decoder.feed(data, ends)
    assert [type(event).__name__ for event in events] == ["Frame", "FrameError"]
    assert ends == [len(frames[0]), len(frames[0]) + 3]
    ends = []
    events = decoder.feed(frames[1][5:] + frames[2], ends)
    assert [event.seq for event in events] == [1, 2]
    assert ends == [len(frames[1]) - 5, len(frames[1]) - 5 + len(frames[2])]
