"""Programs of any length: streamed with queue credit through the simulation and a lossy pty, and the underrun fault."""

from __future__ import annotations

import time

import numpy as np
import pytest

from lensmotion import designers, protocol, units

from lensmotion import hil
from lensmotion.device import Device
from lensmotion.emulator import EmulatorProcess

pytestmark = pytest.mark.native  # skipped, with the reason, where the firmware library is missing (conftest)

SEED = 7
#: Per byte, both directions: about 30% of host frames and 15% of acks arrive damaged or not at all.
LOSSY = ("--drop-rate", 0.01, "--corrupt-rate", 0.01)


def _polyline(points=2000):
    """A 2,000-point closed curve (a Lissajous figure) reached point by point, 2 ticks apart."""
    t = np.arange(points)
    phase = 2 * np.pi * t / points
    xy = np.stack([2048 + 300 * np.sin(3 * phase), 2048 + 200 * np.sin(2 * phase)], axis=1)
    return designers.polyline(xy, units.ticks_to_seconds(2 * t))


PROGRAMS = {
    "heart": lambda: designers.from_kernel(designers.shape_kernel("heart", 15.0), 0.5, rng=0),
    "circle": lambda: designers.circle(0.3, 100.0),
    "polyline-2000": _polyline,
    "parabola-10000": lambda: designers.parabolic(30.0, 1000, 10000),
}


def _assert_tick_exact(program, telemetry):
    """The controller's reference on every running tick is the program's position at that program tick.

    Within 1.5/256 position: the waypoints travel rounded to Q.8 (half a step, 0.5/256) and the firmware's
    interpolation between them rounds to a whole Q.8 step (1/256).
    """
    running = telemetry.running
    ticks = telemetry.program_tick[running]
    assert ticks.min() >= 0 and ticks.max() < program.duration_ticks and np.all(np.diff(ticks) > 0)
    ideal = program.position_at(ticks * units.TICK_S)
    assert np.abs(telemetry.reference[running] - ideal).max() <= 1.5 / 256 + 1e-9


@pytest.fixture(scope="module")
def hil_runs():
    return {name: hil.simulate_program(build(), rng=SEED) for name, build in PROGRAMS.items()}


@pytest.mark.parametrize("name", list(PROGRAMS))
def test_long_programs_stream_through_the_simulation(hil_runs, name):
    program, result = PROGRAMS[name](), hil_runs[name]
    moves = len(program.to_messages()) - 1
    if name != "circle":
        assert moves > 64, "longer than the firmware's queue"
    assert result.completed and result.faults == [] and result.refusals == []
    assert result.exposure_ticks == units.seconds_to_ticks(program.exposure_s)
    _assert_tick_exact(program, result.telemetry)
    assert len(result.telemetry.program_tick[result.telemetry.running]) == program.duration_ticks


def _start_tick(telemetry):
    """Firmware tick of the program's first command (the first sample with the running flag)."""
    return int(telemetry.firmware_tick[np.flatnonzero(telemetry.running)[0]])


@pytest.mark.parametrize("name", list(PROGRAMS))
def test_long_programs_stream_over_a_lossy_pty_and_equal_the_simulation(name):
    program = PROGRAMS[name]()
    with EmulatorProcess("--seed", SEED, *LOSSY) as emulator:
        with Device(emulator.path, ack_timeout_s=0.02) as device:
            run = device.run_program(program)
        stats = emulator.stop()
    assert run.ok and run.completed and run.faults == [] and run.refusals == [], run.summary()
    assert run.commands_sent == len(program.to_messages()) - 1
    assert run.retransmissions > 0 and sum(stats["faults_h2f"].values()) > 0, "the line really was lossy"
    tel = run.telemetry
    # The same program on the in-process rig, its first command on the emulator's tick: the same lens, the same
    # randomness, so every sample that crossed the line equals the simulation's.
    start = run.program_start_tick
    # Telemetry and program_done may be lost; the status read after the run says where the program began.
    assert run.status["program_start_tick"] == start and run.status["program_moves"] == run.commands_sent
    sim = hil.simulate_program(program, rng=SEED, idle_s=(start - 1) * units.TICK_S)
    assert _start_tick(sim.telemetry) == start
    # The device keeps recording a little after the program ends; compare the span both recorded, which holds
    # every running sample.
    both = tel.firmware_tick <= sim.telemetry.firmware_tick[-1]
    assert np.all(both[tel.running])
    index = np.searchsorted(sim.telemetry.firmware_tick, tel.firmware_tick[both])
    np.testing.assert_array_equal(sim.telemetry.firmware_tick[index], tel.firmware_tick[both])
    np.testing.assert_array_equal(sim.telemetry.reference[index], tel.reference[both])
    np.testing.assert_array_equal(sim.telemetry.measured[index], tel.measured[both])
    np.testing.assert_array_equal(sim.telemetry.drive[index], tel.drive[both])
    _assert_tick_exact(program, tel)


def test_a_host_that_stops_streaming_latches_underrun_and_the_lens_holds(tmp_path):
    program = designers.parabolic(3.0, 1000, 1000)
    messages = program.to_messages()
    session = hil.HilSession(rng=SEED)
    session.send("telemetry_enable", enable=1, decimation_ticks=1)
    session.run_ticks(50)
    capacity = session.firmware.limits().queue_capacity
    for message in messages[:capacity]:
        session.send(message)
    session.send(messages[-1])  # start, promising all the moves; the host then sends no more
    session.run_ticks(capacity * 3 + 300, heartbeat_ticks=50)
    assert session.faults() == ["underrun"]
    done = session.replies_named("program_done")[0][1]
    assert protocol.SPEC.enum_name("done_reason", done["reason"]) == "fault" and done["commands"] == capacity
    tel = session.telemetry()
    last_target = units.fixed_to_positions(messages[capacity - 1]["x_positions_q8"])
    after = tel.flags & protocol.SPEC.constants["TELEMETRY_FLAG_FAULT"] != 0
    assert after.any()
    assert np.all(tel.reference[after, 0] == last_target), "held at the last reference, no jump"
    moving = tel.program_tick[1:] >= 1  # after the program's "move to the start now" jump
    assert np.abs(np.diff(tel.reference[:, 0]))[moving].max() <= 10, "no step larger than the program's own"


class _PausingPort:
    """A serial port whose writer (the host) stops for ``pause_s`` after ``after_writes`` writes."""

    def __init__(self, path, after_writes, pause_s):
        from lensmotion.device import open_port

        self._port = open_port(path)
        self._left = after_writes
        self._pause_s = pause_s

    def write(self, data):
        self._left -= 1
        if self._left == 0:
            time.sleep(self._pause_s)
        return self._port.write(data)

    def __getattr__(self, name):
        return getattr(self._port, name)


def test_a_paused_host_over_the_pty_gets_underrun_reported_and_no_jump():
    program = designers.parabolic(6.0, 1000, 2000)
    with EmulatorProcess("--seed", SEED) as emulator:
        port = _PausingPort(emulator.path, after_writes=400, pause_s=0.6)
        with Device(port) as device:
            run = device.run_program(program)
        emulator.stop()
        port.close()
    assert not run.ok and "underrun" in run.faults
    tel = run.telemetry
    faulted = (tel.flags & protocol.SPEC.constants["TELEMETRY_FLAG_FAULT"]) != 0
    assert faulted.any() and not tel.running[faulted].any()
    held = tel.reference[faulted]
    np.testing.assert_array_equal(held, np.broadcast_to(held[0], held.shape))
    consecutive = (np.diff(tel.firmware_tick) == 1) & (tel.program_tick[1:] >= 1)  # after the jump to the start
    steps = np.abs(np.diff(tel.reference, axis=0))[consecutive]
    largest_program_step = np.abs(np.diff(program.position_at(np.arange(program.duration_ticks) * units.TICK_S),
                                          axis=0)).max()
    assert steps.max() <= largest_program_step + 1 / 256, "the fault holds the reference: no jump to the centre"


DESIGNER_DEFAULTS = [["parabolic"], ["linear", "--start", "1800,2048", "--end", "2300,2048"], ["hold"], ["cross"],
                     ["star"], ["circle"], ["kernel", "--shape", "heart"], ["kernel", "--shape", "ring"]]


@pytest.mark.parametrize("argv", DESIGNER_DEFAULTS, ids=lambda argv: " ".join(argv[:3]))
def test_every_designer_with_its_defaults_runs_on_the_controller(argv, tmp_path, capsys):
    from lensmotion.cli import main
    from lensmotion.program import MotionProgram

    path = tmp_path / "program.json"
    assert main(["design", *argv, "--save", str(path), "--json"]) == 0
    program = MotionProgram.load(path)
    result = hil.simulate_program(program, rng=SEED)
    assert result.completed and result.faults == [] and result.refusals == []
    err = capsys.readouterr().err
    if program.design.get("scaled_to_limits"):
        assert "note:" in err and "actuator limits" in err, "a scaled design says so"
