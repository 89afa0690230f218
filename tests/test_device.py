"""Tests of the host driver: handshake checks, program runs, trigger alignment, refusals, faults, results."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from lensmotion import telemetry as telemetry_module
from lensmotion import protocol, units
from lensmotion.device import Device, DeviceError, ProtocolMismatchError
from lensmotion.telemetry import Telemetry
from lensmotion.ports import InlinePort

CENTRE_Q8 = units.positions_to_fixed(units.CENTRE_POSITION)
HEADER = Path(__file__).resolve().parents[1] / "firmware" / "include" / "lensfw" / "protocol_gen.h"


@pytest.mark.skipif(not HEADER.is_file(), reason="needs the source checkout's firmware headers")
def test_telemetry_flag_bits_are_one_definition_for_host_and_firmware():
    defined = dict(re.findall(r"#define LENSFW_TELEMETRY_FLAG_(\w+) (\d+)", HEADER.read_text()))
    assert sorted(defined) == ["ARMED", "FAULT", "RUNNING", "SATURATED", "TRIGGER"]
    values = [getattr(telemetry_module, f"FLAG_{name}") for name in defined]
    assert values == [int(value) for value in defined.values()]
    assert sorted(values) == [1, 2, 4, 8, 16], "distinct single bits"


def _sample(tick, flags=0, x_q8=CENTRE_Q8):
    return {"tick": tick, "ref_x_positions_q8": x_q8, "ref_y_positions_q8": CENTRE_Q8, "measured_x_positions": 2048,
            "measured_y_positions": 2049, "drive_x_duty": -3, "drive_y_duty": 200, "flags": flags}


def test_telemetry_from_samples_sorts_deduplicates_and_counts_gaps():
    samples = [_sample(12, flags=2, x_q8=CENTRE_Q8 + 128), _sample(10), _sample(12), _sample(15, flags=3)]
    tel = Telemetry.from_samples(samples)
    np.testing.assert_array_equal(tel.firmware_tick, [10, 12, 15])
    assert tel.lost_samples == 3  # ticks 11, 13, 14
    np.testing.assert_array_equal(tel.program_tick, [-2, 0, 3])  # first running sample
    assert tel.reference[1, 0] == units.CENTRE_POSITION + 0.5  # the first copy of tick 12 kept, Q.8 decoded
    np.testing.assert_array_equal(tel.trigger, [False, False, True])
    assert Telemetry.from_samples([], 0).lost_samples == 0


class ScriptedPort:
    """Answers every write with fixed bytes (a controller that claims another protocol)."""

    def __init__(self, reply):
        self.reply = reply
        self._buffer = bytearray()

    def write(self, data):
        self._buffer += self.reply(bytes(data))

    @property
    def in_waiting(self):
        return len(self._buffer)

    def read(self, size):
        out = bytes(self._buffer[:size])
        del self._buffer[:size]
        return out

    def reset_input_buffer(self):
        self._buffer.clear()


def test_protocol_mismatch_is_reported_with_both_hashes():
    def reply(data):
        seq = protocol.FrameDecoder().feed(data)[0].seq  # the link writes several copies of identify at once
        ack = protocol.encode_frame("ack", 0, seq=seq, result=0, queue_free=64, earlier_not_ok=0xFFFF)
        return ack + protocol.encode_frame(
            "identify_response", 1, protocol_version=1, protocol_hash=protocol.PROTOCOL_HASH ^ 1, abi_version=1,
            tick_hz=1000, queue_capacity=64)

    with pytest.raises(ProtocolMismatchError, match=f"{protocol.PROTOCOL_HASH ^ 1:#010x}.*{protocol.PROTOCOL_HASH:#010x}"):
        Device(ScriptedPort(reply)).connect()


def test_silent_port_gives_a_clear_error():
    with pytest.raises(DeviceError, match="no controller answers"):
        Device(ScriptedPort(lambda data: b""), ack_timeout_s=0.002, max_attempts=2, give_up_s=0.0).connect()


def move_now(x_q8, y_q8):
    return protocol.Message("move_now", x_positions_q8=x_q8, y_positions_q8=y_q8)


def move_linear(x_q8, y_q8, ticks):
    return protocol.Message("move_linear", x_positions_q8=x_q8, y_positions_q8=y_q8, duration_ticks=ticks)


def start(delay_ticks=0, ticks=0):
    return protocol.Message("start", trigger_delay_ticks=delay_ticks, trigger_ticks=ticks, total_moves=0)


@pytest.fixture
def lens():
    port = InlinePort(rng=5)
    with Device(port, ack_timeout_s=0.05) as device:
        yield device


def test_run_aligns_the_trigger_window_with_the_program(lens):
    messages = [move_now(CENTRE_Q8, CENTRE_Q8), move_linear(CENTRE_Q8 + 20 * 256, CENTRE_Q8, 40), start(5, 10)]
    result = lens.run_messages(messages)
    assert result.ok and result.completed and result.faults == [] and result.refusals == []
    assert result.program_done == {"tick": result.program_start_tick + 41, "reason": "completed", "fault": "none",
                                   "commands": 2}
    tel = result.telemetry
    np.testing.assert_array_equal(tel.program_tick[tel.trigger], np.arange(5, 15))
    np.testing.assert_array_equal(tel.program_tick[tel.running], np.arange(41))
    running = tel.reference[tel.running, 0]
    # The ramp: one tick of the move_now, then 40 ticks of linear interpolation to +20 positions.
    np.testing.assert_allclose(running, units.CENTRE_POSITION + 20 * np.r_[0, np.arange(1, 41) / 40], atol=1 / 256)
    assert result.status["state"] == "idle"
    json.dumps(result.to_dict())


def test_the_garbage_collector_pauses_while_a_program_streams_and_comes_back_after(lens, monkeypatch):
    # A full collection in a large process took 0.2 s here (the test session, 270,000 objects): longer than the
    # controller's queue of a fast program lasts, so a streamed run underran now and then in the full suite.
    import gc

    seen = []
    wait_for_end = Device._wait_for_end

    def recording(self, *args):
        seen.append(gc.isenabled())
        return wait_for_end(self, *args)

    monkeypatch.setattr(Device, "_wait_for_end", recording)
    assert gc.isenabled()
    result = lens.run_messages([move_now(CENTRE_Q8, CENTRE_Q8), move_linear(CENTRE_Q8 + 256, CENTRE_Q8, 20), start()])
    assert result.ok and seen == [False] and gc.isenabled()


def test_refused_command_is_reported_and_nothing_runs(lens):
    outside = units.positions_to_fixed(units.SAFE_MAX_POSITION + 10)
    result = lens.run_messages([move_now(CENTRE_Q8, CENTRE_Q8), move_now(outside, CENTRE_Q8), start()])
    assert not result.ok and not result.completed
    assert result.refusals == [("move_now", "out_of_window")]
    assert result.commands_sent == 1
    assert not result.telemetry.running.any()
    assert lens.status()["queue_depth"] == 0


def test_faulted_controller_needs_an_explicit_clear(lens):
    lens.connect()
    with pytest.raises(DeviceError, match="bad_argument"):
        lens.command("move_linear", x_positions_q8=CENTRE_Q8, y_positions_q8=CENTRE_Q8, duration_ticks=0)
    messages = [move_now(CENTRE_Q8, CENTRE_Q8), start()]
    with pytest.raises(DeviceError, match="fault 'bad_command'"):
        lens.run_messages(messages)
    assert lens.run_messages(messages, clear_fault=True).ok


def test_trace_csv_holds_every_sample_exactly(lens, tmp_path):
    result = lens.run_messages([move_now(CENTRE_Q8 + 77, CENTRE_Q8), move_linear(CENTRE_Q8 + 1000, CENTRE_Q8, 10),
                                start()])
    path = result.save_trace(tmp_path / "trace.csv")
    lines = [line for line in path.read_text().splitlines() if not line.startswith("#")]
    assert lines[0].split(",")[:4] == ["firmware_tick", "program_tick", "ref_x", "ref_y"]
    table = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    np.testing.assert_array_equal(table[:, 0], result.telemetry.firmware_tick)
    np.testing.assert_array_equal(table[:, 2], result.telemetry.reference[:, 0])
    np.testing.assert_array_equal(table[:, 9].astype(bool), result.telemetry.running)
    summary = json.loads("\n".join(line[2:] for line in path.read_text().splitlines() if line.startswith("#")))
    assert summary["telemetry_samples"] == len(lines) - 1


def test_one_baud_rate_default_matches_the_controller_firmware():
    import argparse
    import re
    from pathlib import Path

    from lensmotion.cli import device as device_cli
    from lensmotion.cli import emulate as emulate_cli
    from lensmotion.link import DEFAULT_BAUDRATE

    source = (Path(__file__).resolve().parents[1] / "firmware" / "port" / "cortex-m" / "hal_stm32f4.c").read_text()
    assert int(re.search(r"#define UART_BAUD (\d+)u", source).group(1)) == DEFAULT_BAUDRATE
    for module, argv in ((device_cli, ["device", "status", "--port", "x"]), (emulate_cli, ["emulate"])):
        parser = argparse.ArgumentParser()
        module.register(parser.add_subparsers(dest="command"))
        assert parser.parse_args(argv).baudrate == DEFAULT_BAUDRATE


def test_device_status_table_speaks_positions_not_firmware_fixed_point():
    from lensmotion.cli.device import status_rows

    status = {"state": "idle", "fault": "none", "queue_depth": 0, "tick": 1500, "ref_x_positions_q8": 2048 * 256 + 128,
              "ref_y_positions_q8": 1000 * 256, "measured_x_positions": 2049, "measured_y_positions": 999, "drive_x_duty": -12,
              "drive_y_duty": 140, "trigger": 0, "telemetry_dropped": 0, "program_start_tick": 0, "program_moves": 0}
    rows = dict(status_rows(status))
    assert rows["reference position"] == "X 2048.50  Y 1000.00 positions"
    assert rows["last program"] == "none since reset"
    rows = dict(status_rows({**status, "program_start_tick": 700, "program_moves": 12}))
    assert rows["last program"] == "started on tick 700, 12 moves run"
    assert rows["controller tick"].startswith("1500 (1.500 s")
    assert not any("q8" in name for name in rows)


def test_device_and_simulated_runs_share_one_telemetry_type_and_plot(lens, tmp_path):
    from lensmotion import designers, hil

    program = designers.parabolic(0.1, 100, 4)
    device_run = lens.run_program(program)
    simulated = hil.simulate_program(program, rng=1)
    assert type(device_run.telemetry) is type(simulated.telemetry) is Telemetry
    for result in (device_run, simulated):
        tel = result.telemetry
        running = tel.program_tick[tel.running]
        np.testing.assert_array_equal(running, np.arange(program.duration_ticks))  # program ticks count from 0
    figure = device_run.plot(tmp_path / "run.png")
    assert len(figure.axes) == 3 and (tmp_path / "run.png").stat().st_size > 0
    simulated.telemetry.save_csv(tmp_path / "sim.csv", header=simulated.summary())
    lines = [line for line in (tmp_path / "sim.csv").read_text().splitlines() if not line.startswith("#")]
    assert len(lines) == len(simulated.telemetry) + 1
