"""Stored programs started by the trigger input (the hot shoe): in the simulation, over a pty, across a restart."""

from __future__ import annotations

import json
import zlib

import numpy as np
import pytest

from lensmotion import designers, protocol, store, units

from lensmotion import hil
from lensmotion.device import Device
from lensmotion.emulator import EmulatorProcess

pytestmark = pytest.mark.native  # skipped, with the reason, where the firmware library is missing (conftest)

SEED = 5


def _parabola():
    return designers.parabolic(0.3, 1000, 44)


def _assert_running_reference_is_the_program(program, telemetry):
    running = telemetry.running
    ticks = telemetry.program_tick[running]
    assert np.all(np.diff(ticks) == 1)
    ideal = program.position_at(ticks * units.TICK_S)
    assert np.abs(telemetry.reference[running] - ideal).max() <= 1.5 / 256 + 1e-9  # Q.8 waypoints and steps


def test_a_stored_program_runs_from_the_edge_within_one_tick_and_follows_the_host_started_path():
    program = _parabola()
    stored = hil.simulate_stored_program(program, rng=SEED)
    hosted = hil.simulate_program(program, rng=SEED)
    assert stored.completed and stored.faults == [] and stored.refusals == []
    latency_s = stored.metadata["edge_to_first_move_s"]
    assert 0 < latency_s <= units.TICK_S, "the first move is out on the first tick after the edge"
    assert latency_s == pytest.approx(0.6 * units.TICK_S)  # the edge came 0.4 of a tick after a tick
    assert stored.exposure_ticks == hosted.exposure_ticks == units.seconds_to_ticks(program.exposure_s)
    # After the edge, the stored run's reference is the host-started run's, program tick by program tick.
    _assert_running_reference_is_the_program(program, stored.telemetry)
    s_tel, h_tel = stored.telemetry, hosted.telemetry
    s_ticks = s_tel.program_tick[s_tel.running]
    first = store.stored_start_offset_ticks(program.to_messages())
    assert s_ticks[0] == first and s_ticks[-1] == program.duration_ticks - 1
    h_index = np.searchsorted(h_tel.program_tick, s_ticks)
    np.testing.assert_array_equal(h_tel.program_tick[h_index], s_ticks)
    np.testing.assert_array_equal(h_tel.reference[h_index], s_tel.reference[s_tel.running])
    # Before the edge the lens waited at the start, armed, having run the move there and the settling.
    armed = s_tel.armed
    assert armed.any() and not (armed & s_tel.running).any()
    np.testing.assert_array_equal(s_tel.reference[armed][-1], program.start_positions)


def test_input_delay_and_the_rising_edge():
    program = _parabola()
    delayed = hil.simulate_stored_program(program, rng=SEED, input_edge="rising", input_delay_s=0.005)
    assert delayed.completed
    assert delayed.metadata["edge_to_first_move_s"] == pytest.approx(5.6 * units.TICK_S)
    _assert_running_reference_is_the_program(program, delayed.telemetry)


def test_a_stored_program_longer_than_the_queue_is_fed_from_the_store():
    program = designers.parabolic(3.0, 1000, 2000)
    result = hil.simulate_stored_program(program, rng=SEED)
    assert len(program.to_messages()) - 1 > 64
    assert result.completed and result.faults == []
    _assert_running_reference_is_the_program(program, result.telemetry)


def test_the_store_image_read_without_the_firmware_holds_the_program():
    program = _parabola()
    messages = program.to_messages()
    session = hil.HilSession(rng=SEED)
    for message in store.store_messages(messages, input_delay_ticks=3):
        session.send(message)
        session.run_ticks(1, heartbeat_ticks=0)
    assert set(session.results) == {"ok"}
    image = session.firmware.store_image()
    stored = store.parse_store_image(image)
    moves = [(m["x_positions_q8"], m["y_positions_q8"], m["duration_ticks"] if m.name == "move_linear" else 1)
             for m in messages[:-1]]
    assert stored.moves == moves and stored.preamble_moves == 2 and stored.input_delay_ticks == 3
    assert stored.crc32 == zlib.crc32(b"".join(np.array(move, dtype="<i4").tobytes() for move in moves))
    assert stored.input_edge == "falling" and stored.arm_at_boot and stored.trigger_ticks == 300
    # What the firmware checks at power-on, the parser checks too.
    corrupt = bytearray(image)
    corrupt[store.RECORDS_OFFSET + 3] ^= 0x10
    with pytest.raises(store.StoreError, match="stored moves are corrupt"):
        store.parse_store_image(corrupt)
    firmware = session.firmware
    firmware.load_store_image(bytes(corrupt))
    firmware.reset()
    assert firmware.status().state == "idle", "a corrupt store is not armed at power-on"
    with pytest.raises(store.StoreError, match="erased"):
        store.parse_store_image(b"\xff" * len(image))
    with pytest.raises(ValueError, match="store image has"):
        firmware.load_store_image(b"\x00" * 10)


def test_programs_that_cannot_be_stored_say_why():
    program = designers.polyline([[2048, 2048], [2100, 2048], [2200, 2048]], [0.0, 0.1, 0.25])
    messages = program.to_messages()
    with pytest.raises(store.StoreError, match="ends before its exposure start"):
        store.store_messages([*messages[:-1], protocol.Message("start", trigger_delay_ticks=900, trigger_ticks=10,
                                                               total_moves=len(messages) - 1)])
    with pytest.raises(store.StoreError, match="input_edge"):
        store.store_messages(messages, input_edge="up")


def test_a_move_across_the_exposure_start_is_split_there():
    program = designers.polyline([[2048, 2048], [2100, 2048], [2200, 2060]], [0.0, 0.1, 0.25])
    messages = program.to_messages()
    settle = units.seconds_to_ticks(program.exposure_start_s)  # the designer's settling hold before the points
    start = protocol.Message("start", trigger_delay_ticks=settle + 130, trigger_ticks=100,
                             total_moves=len(messages) - 1)
    upload = store.store_messages([*messages[:-1], start])
    records = [(m["x_positions_q8"], m["y_positions_q8"], m["duration_ticks"]) for m in upload[1:-1]]
    assert [r[2] for r in records] == [1, settle, 100, 30, 120] and upload[0]["preamble_moves"] == 4
    # The split point is the reference the firmware reaches 130 ticks into the points: 30 of the last 150 ticks.
    assert records[3][:2] == (units.positions_to_fixed(2100) + (100 * 256) * 30 // 150,
                              units.positions_to_fixed(2048) + (12 * 256) * 30 // 150)
    held = designers.hold(0.3)  # one segment for the settling and the exposure
    result = hil.simulate_stored_program(held, rng=SEED)
    assert result.completed and result.exposure_ticks == 300
    _assert_running_reference_is_the_program(held, result.telemetry)


def test_stored_over_the_pty_survives_a_restart_and_runs_on_the_emulated_hot_shoe(tmp_path):
    program = _parabola()
    flash = tmp_path / "flash.bin"
    with EmulatorProcess("--seed", SEED, "--store", flash) as emulator:
        with Device(emulator.path) as device:
            written = []
            info = device.store_program(program, progress=written.append)
            assert written[-1] == len(program.to_messages()) - 1
            assert info["valid"] and info["armed"] and info["moves"] == written[-1]
        emulator.stop()
    assert store.parse_store_image(flash.read_bytes()).crc32 == info["crc32"]
    # Powered up again from the same flash: armed with no host (no watchdog), run by the hot shoe every 1 s.
    with EmulatorProcess("--seed", SEED, "--store", flash, "--hot-shoe-every-s", 1) as emulator:
        with Device(emulator.path) as device:
            assert device.stored()["armed"] and device.status()["state"] == "armed"
            run = device.watch_stored_run(program, timeout_s=5)
            after = device.stored()
        stats = emulator.stop()
    assert run.ok and run.completed and run.extra["start"] == "trigger_input", run.summary()
    assert stats["hot_shoe_pulses"] >= 1 and after["runs"] >= 1
    assert run.status["state"] == "armed", "armed again after the run"
    # The hot shoe fired before tick 1000 of the emulator, seen by firmware tick 1001.
    assert run.extra["first_move_tick"] == 1001
    _assert_running_reference_is_the_program(program, run.telemetry)


def test_device_store_stored_arm_cli(tmp_path, capsys):
    from lensmotion.cli import main

    program_path = tmp_path / "parabola.json"
    _parabola().save(program_path)
    with EmulatorProcess("--seed", SEED) as emulator:
        port = ["--port", emulator.path]
        assert main(["device", "store", str(program_path), *port, "--edge", "rising", "--input-delay-ms", "2",
                     "--no-arm"]) == 0
        assert "rising edge at the trigger input, 2 ms delay" in capsys.readouterr().out
        assert main(["device", "stored", *port, "--json"]) == 0
        info = json.loads(capsys.readouterr().out)
        assert info["valid"] and not info["armed"] and info["input_delay_ticks"] == 2
        assert main(["device", "watch", str(program_path), *port, "--timeout-s", "1"]) == 2
        assert "no stored program is armed" in capsys.readouterr().err
        assert main(["device", "arm", *port, "--json"]) == 0
        assert json.loads(capsys.readouterr().out)["armed"]
        assert main(["device", "run", str(program_path), *port]) == 2  # the queue is the stored program's
        assert "a stored program is armed" in capsys.readouterr().err
        assert main(["device", "arm", "--off", *port, "--json"]) == 0
        assert not json.loads(capsys.readouterr().out)["armed"]
        assert main(["device", "run", str(program_path), *port]) == 0
        emulator.stop()
