"""Tests of the real-time emulator over a real pty: HIL equivalence, the link watchdog, malformed frames."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import serial

from lensmotion import designers, hil, protocol, units
from lensmotion.device import Device
from lensmotion.telemetry import FLAG_FAULT, FLAG_RUNNING, FLAG_SATURATED, FLAG_TRIGGER
from lensmotion.emulator import Emulator, EmulatorProcess, load_recording, replay
from lensmotion.line_faults import ByteFaults, FaultConfig
from lensmotion.link import Link

SEED = 3
CENTRE_Q8 = units.positions_to_fixed(units.CENTRE_POSITION)


def _cli(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "lensmotion", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


# ---------------------------------------------------------------------------------------------- fault injection
def test_byte_faults_pass_bytes_unchanged_without_faults():
    line = ByteFaults(FaultConfig(), rng=1)
    line.push(b"abc", 0)
    line.push(b"def", 1)
    assert line.pop(0) == b"abc"
    assert line.pop(5) == b"def"


def test_byte_faults_rates_match_the_binomial_expectation():
    n = 200_000
    data = np.random.default_rng(5).integers(0, 256, n, dtype=np.uint8).tobytes()
    line = ByteFaults(FaultConfig(drop_rate=0.02, corrupt_rate=0.01, duplicate_rate=0.005), rng=7)
    line.push(data, 0)
    out = line.pop(0)
    for count, p in ((line.dropped, 0.02), (line.corrupted, 0.01 * 0.98), (line.duplicated, 0.005 * 0.98)):
        assert abs(count - n * p) < 5 * np.sqrt(n * p * (1 - p))
    assert len(out) == n - line.dropped + line.duplicated


def test_byte_faults_delay_keeps_byte_order_and_latency():
    """Bytes before the first delayed one leave on time; it and every byte behind it leave 3 ticks later."""
    line = ByteFaults(FaultConfig(delay_ticks=3, delay_rate=0.5), rng=2)
    data = bytes(range(200))
    line.push(data, 10)
    on_time = line.pop(12)
    late = line.pop(13)
    assert on_time + late == data
    assert line.delayed > 0 and len(late) > 0
    assert len(on_time) < 20  # with probability 0.5 per byte the first delayed byte comes early in the chunk
    constant = ByteFaults(FaultConfig(delay_ticks=4), rng=2)
    constant.push(data, 0)
    assert constant.pop(3) == b"" and constant.pop(4) == data


def test_fault_config_rejects_bad_rates():
    with pytest.raises(ValueError, match="drop_rate"):
        FaultConfig(drop_rate=1.5)
    with pytest.raises(ValueError, match="delay_ticks"):
        FaultConfig(delay_ticks=-1)


@pytest.mark.parametrize("option, text, expected", [
    ("--seed", "-1", "expected a seed, a whole number >= 0 such as 1; got '-1'"),
    ("--seed", "x", "expected a seed, a whole number >= 0 such as 1; got 'x'"),
    ("--drop-rate", "2", "expected a probability, a number in 0..1 such as 0.01; got '2'"),
    ("--corrupt-rate", "nan", "expected a probability, a number in 0..1 such as 0.01; got 'nan'"),
    ("--delay-rate", "often", "expected a probability, a number in 0..1 such as 0.01; got 'often'"),
])
def test_emulate_option_errors_name_the_option_and_the_expected_form(capsys, option, text, expected):
    from lensmotion.cli import main

    with pytest.raises(SystemExit) as caught:
        main(["emulate", option, text, "--exit-after-s", "0.01"])
    assert caught.value.code == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert error == f"lensmotion emulate: error: argument {option}: {expected}"


# ---------------------------------------------------------------------------------------------- end to end
@pytest.fixture(scope="module")
def parabola_run(tmp_path_factory):
    """One `lensmotion device run --json --trace` against a recording emulator, and the in-process HIL run."""
    folder = tmp_path_factory.mktemp("pty")
    program = designers.parabolic(0.1, 1000, 24)  # 25 moves: more than the link's window of 16 frames in flight
    program_path = folder / "parabola.json"
    program.save(program_path)
    record = folder / "record.npz"
    trace = folder / "trace.csv"
    with EmulatorProcess("--seed", SEED, "--record", record) as emulator:
        run = _cli("device", "run", program_path, "--port", emulator.path, "--json", "--trace", trace)
        dump = _cli("device", "dump", program_path)
        status = _cli("device", "status", "--port", emulator.path, "--json")
        stats = emulator.stop()
    assert run.returncode == 0, run.stdout + run.stderr
    recording = load_recording(record)
    arrivals = _frame_arrivals(recording["rx"])
    start_tick = arrivals["start"][0]
    return {
        "program": program,
        "summary": json.loads(run.stdout),
        "trace": _read_trace(trace),
        "recording": recording,
        "arrivals": arrivals,
        "stats": stats,
        "dump": dump,
        "status": status,
        # The in-process simulation with the program's start frame on the emulator's tick (see the test below).
        "hil": hil.simulate_program(program, rng=SEED, idle_s=start_tick * units.TICK_S),
    }


def _frame_arrivals(rx):
    """Emulator ticks before which each host message reached the firmware: {name: [tick, ...]} in order."""
    decoder = protocol.FrameDecoder()
    arrivals = {}
    for tick, data in rx:
        for event in decoder.feed(data):
            if isinstance(event, protocol.Frame):
                arrivals.setdefault(event.name, []).append(int(tick))
    return arrivals


def _read_trace(path):
    lines = [line for line in path.read_text().splitlines() if not line.startswith("#")]
    header = lines[0].split(",")
    table = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    return {name: table[:, i] for i, name in enumerate(header)}


def test_device_run_reports_success_and_counts(parabola_run):
    summary = parabola_run["summary"]
    assert summary["ok"] and summary["completed"]
    assert summary["faults"] == [] and summary["refusals"] == []
    # A clean line: no damaged frames either way. Retransmissions happen only after an ack timeout, when the
    # emulator is starved of CPU for longer than the 50 ms ack timeout (it then catches up).
    assert summary["link"]["naks"] == 0 and summary["link"]["frame_errors"] == 0
    assert summary["retransmissions"] == summary["link"]["ack_timeouts"]
    assert summary["commands_sent"] == len(parabola_run["program"].to_messages()) - 1  # the moves, not the start
    assert summary["telemetry_samples"] == len(parabola_run["trace"]["firmware_tick"])
    assert summary["telemetry_lost"] == 0
    assert summary["program_done"]["commands"] == summary["commands_sent"]
    stats = parabola_run["stats"]
    assert stats["ticks"] > 0 and stats["tx_bytes_lost"] == 0
    # Simulated time locked to the wall clock: behind it by at most the largest lag measured, never ahead.
    behind_s = stats["wall_s"] - stats["ticks"] * units.TICK_S
    assert -units.TICK_S <= behind_s <= stats["max_lag_ms"] / 1e3 + units.TICK_S


def test_host_telemetry_is_what_the_firmware_did(parabola_run):
    """No faults: every sample the host got equals the emulator's own per-tick record of the controller."""
    trace, rec = parabola_run["trace"], parabola_run["recording"]
    index = np.searchsorted(rec["tick"], trace["firmware_tick"].astype(np.int64))
    np.testing.assert_array_equal(rec["tick"][index], trace["firmware_tick"])
    np.testing.assert_array_equal(units.fixed_to_positions(rec["reference_q8"][index, 0]), trace["ref_x"])
    np.testing.assert_array_equal(rec["measured"][index, 0], trace["measured_x"])
    np.testing.assert_array_equal(rec["drive"][index, 1], trace["drive_y_duty"])


def test_replay_of_the_received_bytes_is_bit_identical(parabola_run):
    """The same bytes on the same ticks through hil.HilSession (same seed) give identical telemetry."""
    rec, trace = parabola_run["recording"], parabola_run["trace"]
    session = replay(rec["rx"], int(trace["firmware_tick"][-1]) + 1, rng=SEED)
    samples = {fields["tick"]: fields for _, fields in session.telemetry_samples}
    for k, tick in enumerate(trace["firmware_tick"].astype(int)):
        fields = samples[tick]
        assert units.fixed_to_positions(fields["ref_x_positions_q8"]) == trace["ref_x"][k]
        assert (fields["measured_x_positions"], fields["measured_y_positions"]) == (trace["measured_x"][k], trace["measured_y"][k])
        assert (fields["drive_x_duty"], fields["drive_y_duty"]) == (trace["drive_x_duty"][k], trace["drive_y_duty"][k])


def test_pty_run_matches_the_in_process_simulation(parabola_run):
    """Every telemetry sample the host got over the pty equals hil.simulate_program's, sample for sample.

    The emulator's lens model starts with the emulator, and the program starts on the tick its ``start`` frame
    arrives (read from the recording); ``simulate_program(..., idle_s=)`` with that many ticks delivers its frames
    so that ``start`` lands on the same tick, with the same seed. Everything else the two hosts do differently
    has no effect on the physics, and the test relies on that: the emulator's host enables telemetry, uploads
    the moves one acknowledged frame at a time over several ticks and sends heartbeats and status requests on
    its own schedule, while the simulation sends its setup at tick 0 and all program frames at once. Frames only
    fill the firmware's queue and its reply buffer; the lens model never sees the line: it is stepped once per
    tick with the drive and draws its randomness per tick (friction once at reset, then sensor noise and sample
    jitter every tick), never per byte, so its stream is at the same phase on both sides. Measured positions, drive, reference and all flag bits are therefore identical.
    """
    trace, sim, arrivals = parabola_run["trace"], parabola_run["hil"], parabola_run["arrivals"]
    start_tick = arrivals["start"][0]
    # The test means something: the emulator's moves arrived over several ticks before start, not with it.
    assert arrivals["move_now"][0] < arrivals["move_linear"][-1] < start_tick
    assert sim.program_start_tick == start_tick
    tel = sim.telemetry
    ticks = trace["firmware_tick"].astype(np.int64)
    assert ticks[0] < ticks[np.flatnonzero(trace["running"])[0]] and ticks[-1] <= tel.firmware_tick[-1]
    index = np.searchsorted(tel.firmware_tick, ticks)
    np.testing.assert_array_equal(tel.firmware_tick[index], ticks)
    bits = {"trigger": FLAG_TRIGGER, "running": FLAG_RUNNING, "fault": FLAG_FAULT, "saturated": FLAG_SATURATED}
    flags = sum(trace[name].astype(np.int64) * bit for name, bit in bits.items())
    np.testing.assert_array_equal(flags, tel.flags[index])
    np.testing.assert_array_equal(np.stack([trace["ref_x"], trace["ref_y"]], axis=1), tel.reference[index])
    np.testing.assert_array_equal(np.stack([trace["measured_x"], trace["measured_y"]], axis=1), tel.measured[index])
    np.testing.assert_array_equal(np.stack([trace["drive_x_duty"], trace["drive_y_duty"]], axis=1), tel.drive[index])
    assert trace["trigger"].sum() == units.seconds_to_ticks(parabola_run["program"].exposure_s)


def test_dump_shows_the_exact_bytes_sent(parabola_run):
    dump = parabola_run["dump"]
    assert dump.returncode == 0, dump.stderr
    lines = dump.stdout.strip().splitlines()
    program = parabola_run["program"]
    assert len(lines) == len(program.to_messages())
    received = b"".join(data for _, data in parabola_run["recording"]["rx"])
    position = 0
    for number, line in enumerate(lines):
        hex_bytes, text = line.split("  ", 1)
        frame = bytes.fromhex(hex_bytes)
        assert text.startswith(f"seq={3 + number} ")
        found = received.find(frame, position)  # each frame went out byte for byte, in this order
        assert found >= position, line
        position = found + len(frame)
    assert "start trigger_delay_ticks=" in lines[-1]


# ---------------------------------------------------------------------------------------------- watchdog
HOST_SCRIPT = """
import sys, time
from lensmotion import units
from lensmotion.device import Device
device = Device(sys.argv[1])
device.connect()
q8 = units.positions_to_fixed
device.command("move_now", x_positions_q8=q8(1400), y_positions_q8=q8(2048))
device.command("move_linear", x_positions_q8=q8(2700), y_positions_q8=q8(2048), duration_ticks=5000)
device.command("start", trigger_delay_ticks=0, trigger_ticks=0, total_moves=0)
print("started", flush=True)
while True:
    device.command("heartbeat")
    time.sleep(0.1)
"""


def test_killed_host_leaves_the_element_held_at_the_centre(tmp_path):
    """SIGKILL the host mid-program: within the watchdog time the controller faults link_lost, the reference
    returns to the centre and the element settles there; a new host reads the fault."""
    record = tmp_path / "record.npz"
    with EmulatorProcess("--seed", 4, "--record", record) as emulator:
        host = subprocess.Popen([sys.executable, "-c", HOST_SCRIPT, emulator.path], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        assert host.stdout.readline().strip() == "started", host.communicate()
        time.sleep(0.4)  # the program runs (5 s long), the host sends heartbeats
        os.kill(host.pid, signal.SIGKILL)
        host.communicate()
        time.sleep(1.0)
        with Device(emulator.path) as device:
            device.connect()
            status = device.status()
        emulator.stop()
    assert status["state"] == "fault" and status["fault"] == "link_lost"
    rec = load_recording(record)
    state, fault = rec["state"], rec["fault"]
    running = np.flatnonzero(state == protocol.SPEC.enums["state"]["running"])
    assert running.size > 100, "the host was killed before its program started"
    lost = np.flatnonzero(fault == protocol.SPEC.enums["fault"]["link_lost"])[0]
    last_rx = max(tick for tick, _ in rec["rx"] if tick <= lost)
    watchdog = protocol.SPEC.constants["DEFAULT_WATCHDOG_TICKS"]
    assert lost - last_rx <= watchdog + 1
    assert running[-1] < lost  # the motion stopped with the fault
    np.testing.assert_array_equal(rec["reference_q8"][lost:], CENTRE_Q8)
    settled = rec["measured"][lost + 300 : lost + 500]  # 0.3 s after the fault
    assert np.abs(settled - units.CENTRE_POSITION).max() <= 3


class _NullPort:
    """A line nobody listens on."""

    def read(self):
        return b""

    def write(self, data):
        return 0


def test_cut_host_drops_every_host_byte_from_the_cut_tick(tmp_path):
    emulator = Emulator(_NullPort(), rng=1, record=True, cut_host_after_s=0.005, cut_host_from="emulator")
    frame = protocol.encode_frame("heartbeat", 0)
    for _ in range(10):
        emulator.receive(frame)
        emulator.step()
    assert emulator.stats.rx_bytes == emulator.stats.host_bytes_cut == 5 * len(frame)
    rec = load_recording(emulator.save_recording(tmp_path / "record.npz"))
    assert [tick for tick, _ in rec["rx"]] == [0, 1, 2, 3, 4]
    with pytest.raises(ValueError, match="cut_host_after_s"):
        Emulator(_NullPort(), cut_host_after_s=-1.0)
    with pytest.raises(ValueError, match="cut_host_from"):
        Emulator(_NullPort(), cut_host_after_s=1.0, cut_host_from="later")


def test_host_that_disappears_mid_program_faults_link_lost_and_holds_the_centre(tmp_path):
    """`emulate --cut-host-after-s 0.3`: 0.3 s into the program every host byte is dropped. `device run` reports
    the link_lost fault (the firmware's fault report and program_done still reach it) and the dead link; the
    controller faulted within the watchdog time of the last byte it got, returned the reference to the centre
    and the element settled there, in the emulator's record and in the host's own telemetry."""
    program = designers.parabolic(1.5, 1000, 8)
    program_path = tmp_path / "parabola.json"
    program.save(program_path)
    record, trace_path = tmp_path / "record.npz", tmp_path / "trace.csv"
    with EmulatorProcess("--seed", 6, "--record", record, "--cut-host-after-s", 0.3) as emulator:
        run = _cli("device", "run", program_path, "--port", emulator.path, "--json", "--trace", trace_path)
        stats = emulator.stop()
    assert run.returncode == 1, run.stdout + run.stderr
    summary = json.loads(run.stdout)
    assert not summary["ok"] and not summary["completed"] and summary["faults"] == ["link_lost"]
    assert summary["program_done"]["reason"] == "fault" and summary["program_done"]["fault"] == "link_lost"
    assert "no acknowledgement" in summary["link_error"] and summary["status"] is None
    rec = load_recording(record)
    states, faults = protocol.SPEC.enums["state"], protocol.SPEC.enums["fault"]
    started = int(np.flatnonzero(rec["state"] == states["running"])[0])
    assert stats["host_cut_tick"] == started + 300 and stats["host_bytes_cut"] > 0
    last_rx = max(tick for tick, _ in rec["rx"])
    assert last_rx < stats["host_cut_tick"]
    lost = int(np.flatnonzero(rec["fault"] == faults["link_lost"])[0])
    watchdog = protocol.SPEC.constants["DEFAULT_WATCHDOG_TICKS"]
    assert lost - last_rx <= watchdog + 1
    assert lost - started < units.seconds_to_ticks(program.exposure_start_s + program.exposure_s)  # mid-program
    assert np.all(rec["state"][lost:] == states["fault"])
    np.testing.assert_array_equal(rec["reference_q8"][lost:], CENTRE_Q8)
    assert np.abs(rec["measured"][lost + 300 : lost + 500] - units.CENTRE_POSITION).max() <= 3
    trace = _read_trace(trace_path)
    fault_tick = int(trace["firmware_tick"][np.flatnonzero(trace["fault"])[0]])
    after = trace["firmware_tick"] >= fault_tick
    assert not trace["running"][after].any()
    np.testing.assert_array_equal(trace["ref_x"][after], units.CENTRE_POSITION)
    settled = trace["firmware_tick"] >= fault_tick + 300
    assert settled.sum() >= 200
    assert np.abs(trace["measured_x"][settled] - units.CENTRE_POSITION).max() <= 3


def test_device_run_table_reports_a_lost_link(tmp_path):
    """`device run` without --json on a host cut 0.1 s into the program: no status came back, so the table says
    the final state is unknown and shows the link's error instead of crashing."""
    program = designers.parabolic(0.5, 1000, 8)
    program_path = tmp_path / "parabola.json"
    program.save(program_path)
    with EmulatorProcess("--seed", 2, "--cut-host-after-s", 0.1) as emulator:
        run = _cli("device", "run", program_path, "--port", emulator.path)
        emulator.stop()
    assert run.returncode == 1, run.stdout + run.stderr
    assert "Traceback" not in run.stderr, run.stderr
    rows = dict(re.split(r"\s{2,}", line, maxsplit=1) for line in run.stdout.splitlines())
    assert rows["final state"] == "unknown (link lost)"
    assert "no acknowledgement" in rows["link error"]
    assert rows["result"] == "FAILED" and rows["faults"] == "link_lost"


# ---------------------------------------------------------------------------------------------- malformed frames
def _malformed_frames():
    good = protocol.encode_frame("heartbeat", 9)
    bad_crc = bytearray(protocol.encode_frame("move_now", 9, x_positions_q8=CENTRE_Q8, y_positions_q8=CENTRE_Q8))
    bad_crc[-1] ^= 0x55
    unknown = bytes([0x7E, 8, 9, 200])
    unknown += protocol.frame_crc(unknown[1:]).to_bytes(4, "little")
    bad_payload = bytes([0x7E, 10, 9, protocol.SPEC.message("heartbeat").id, 1, 2])
    bad_payload += protocol.frame_crc(bad_payload[1:]).to_bytes(4, "little")
    too_short = bytes([0x7E, 3, 9, 1])
    oversized = bytes([0x7E, 200, 9, 1])
    truncated = good[:5]
    assert 0x7E not in bytes(bad_crc[1:]) + unknown[1:] + bad_payload[1:] + good[1:]
    return [(bytes(bad_crc), "bad_crc"), (unknown, "unknown_message"), (bad_payload, "bad_payload"),
            (too_short, "bad_length"), (oversized, "oversized"), (truncated, "truncated")]


def test_malformed_frames_are_rejected_and_counted(tmp_path):
    """Each kind of broken frame gets one nak naming the problem, is counted, and executes nothing."""
    malformed = _malformed_frames()
    record = tmp_path / "record.npz"
    with EmulatorProcess("--seed", 1, "--record", record) as emulator:
        with serial.Serial(emulator.path, timeout=0.002) as port:
            Link(port).identify()
            decoder = protocol.FrameDecoder()
            naks = []
            for frame, reason in malformed:
                port.write(frame)
                got = []
                deadline = time.monotonic() + 2.0
                quiet_until = None
                while time.monotonic() < (quiet_until or deadline):  # the first nak, then 30 ms for any other
                    for event in decoder.feed(port.read(max(1, port.in_waiting))):
                        if isinstance(event, protocol.Frame) and event.name == "nak":
                            got.append(protocol.SPEC.enum_name("result", event["error"]))
                            quiet_until = time.monotonic() + 0.03
                naks.append(got)
            link = Link(port)
            link.identify()
            assert link.request("heartbeat") == "ok"  # the link still works afterwards
        emulator.stop()
    for (_, reason), got in zip(malformed, naks):
        assert got == [reason]
    rec = load_recording(record)
    assert rec["rx_errors"][-1] == sum(len(got) for got in naks)
    assert rec["state"][-1] == protocol.SPEC.enums["state"]["idle"]  # refused frames did not execute


# ---------------------------------------------------------------------------------------------- CLI
def test_emulate_prints_path_first_and_statistics_at_exit():
    result = _cli("emulate", "--pty", "--seed", 1, "--exit-after-s", 0.3)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0].startswith("/dev/")
    stats = json.loads(lines[-1])
    assert stats["ticks"] == 300


def test_device_status_cli_reads_the_controller_after_the_run(parabola_run):
    result = parabola_run["status"]
    assert result.returncode == 0, result.stderr
    data = json.loads(result.stdout)
    assert data["identity"]["protocol_hash"] == protocol.PROTOCOL_HASH
    assert data["status"]["state"] == "idle" and data["status"]["fault"] == "none"
    final = parabola_run["program"].segments[-1].target_positions
    assert data["status"]["ref_x_positions_q8"] == units.positions_to_fixed(final[0])  # holds the program's end


def test_device_cli_errors_are_clear(tmp_path):
    result = _cli("device", "status", "--port", str(tmp_path / "no-such-port"))
    assert result.returncode == 2
    assert "cannot open serial port" in result.stderr
    result = _cli("device", "dump", str(tmp_path / "missing.json"))
    assert result.returncode == 2 and "no such program file" in result.stderr


def test_an_emulator_without_a_seed_records_the_one_it_drew(tmp_path):
    emulator = Emulator(_NullPort(), record=True)
    assert isinstance(emulator.seed, int) and emulator.stats.to_dict()["seed"] == emulator.seed
    emulator.step()
    rec = load_recording(emulator.save_recording(tmp_path / "record.npz"))
    assert int(rec["seed"]) == emulator.seed and rec["stats"]["seed"] == emulator.seed


def test_device_run_reports_a_port_that_disappears_mid_run(tmp_path):
    """The emulator killed 1 s into a 3 s program (the port vanishes, reads fail): `device run` reports the dead
    line as ``link_error`` with ``status: null`` and exit status 1, as docs/protocol.md says, not a traceback."""
    program = designers.parabolic(3.0, 1000, 8)
    program_path = tmp_path / "parabola.json"
    program.save(program_path)
    with EmulatorProcess("--seed", 12) as emulator:
        command = [sys.executable, "-m", "lensmotion", "device", "run", str(program_path), "--port", emulator.path,
                   "--json"]
        run = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(1.0)
        emulator.process.kill()
        emulator.process.communicate()
        out, err = run.communicate(timeout=60)
    assert run.returncode == 1, out + err
    assert "Traceback" not in err, err
    summary = json.loads(out)
    assert not summary["ok"] and not summary["completed"] and summary["status"] is None
    assert "port" in summary["link_error"], summary["link_error"]
