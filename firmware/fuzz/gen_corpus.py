"""Write the fuzz harnesses' seed corpus (firmware/fuzz/corpus/): realistic sessions in the script format of
firmware/fuzz/fuzz_script.c (docs/reliability.md): handshake, configuration, moves, start, stop, streaming, faults,
a stored program armed and triggered, noise and retransmissions.

Run from the repository root: ``python firmware/fuzz/gen_corpus.py`` (rewrites the directory's files).
"""

from __future__ import annotations

import struct
from pathlib import Path

# Opcodes, in the order of fuzz_script.c's enum.
(RAW, FRAME, MESSAGE, MOVE_NOW, MOVE_LINEAR, START, COMMAND, STEPS, LONG_STEPS, FLUSH, SENSOR, TRIGGER_INPUT,
 CONFIGURE_AXIS, CONFIGURE_SYSTEM, TELEMETRY, STORE_BEGIN, STORE_MOVE, STORE_COMMIT, ARM, SEQUENCE, POWER_CYCLE,
 OPTION) = range(22)
STOP, CLEAR_FAULT, IDENTIFY, HEARTBEAT, GET_STATUS, GET_STORED = range(6)
SYNC_BYTE = 0x7E


def u16(value):
    return struct.pack("<H", value)


def pos(positions):
    """The u16 argument of a position: Q.8 = value * 16."""
    return u16(round(positions * 16))


def command(c):
    return bytes([COMMAND, c])


def move_now(x, y):
    return bytes([MOVE_NOW]) + pos(x) + pos(y)


def move_linear(x, y, ticks):
    return bytes([MOVE_LINEAR]) + pos(x) + pos(y) + u16(ticks)


def start(delay=0, ticks=0, total=0):
    return bytes([START, delay, ticks, total])


def steps(n):
    """n steps (1..256 with STEPS, else multiples of 32 with LONG_STEPS)."""
    if n <= 256:
        return bytes([STEPS, n - 1])
    return bytes([LONG_STEPS, n // 32 - 1])


def configure_axis(axis, duty_limit=511, feedforward=0, max_error_positions=256, max_error_ticks=100, kp16=16):
    return bytes([CONFIGURE_AXIS, axis, kp16]) + u16(duty_limit) + bytes([feedforward // 2 + 128]) + \
        u16(max_error_positions) + bytes([max_error_ticks])


def store_begin(moves, preamble, trigger_delay=0, trigger_ticks=0, edge=0, input_delay=0, at_boot=0):
    return bytes([STORE_BEGIN, moves, preamble, trigger_delay, trigger_ticks, edge, input_delay, at_boot])


def store_move(x, y, ticks):
    return bytes([STORE_MOVE]) + pos(x) + pos(y) + u16(ticks)


def option(which, value):
    return bytes([OPTION, which]) + u16(value)


def sensor(axis, offset_positions=0, fixed=None):
    if fixed is not None:
        return bytes([SENSOR, axis | 2]) + u16(fixed)
    return bytes([SENSOR, axis]) + struct.pack("<h", offset_positions * 64)


HANDSHAKE = command(IDENTIFY) + configure_axis(0) + configure_axis(1, feedforward=200) + \
    bytes([CONFIGURE_SYSTEM]) + u16(500)

SESSIONS = {
    "01-handshake-moves-start": HANDSHAKE + bytes([TELEMETRY, 1, 10]) + move_linear(1500, 2048, 200) +
    move_linear(2600, 2400, 300) + move_now(2048, 2048) + start(20, 100) + steps(256) + command(HEARTBEAT) +
    command(GET_STATUS) + steps(320) + command(GET_STATUS) + steps(10),
    "02-streaming-underrun": HANDSHAKE + move_linear(2000, 2000, 50) + move_linear(2100, 2000, 50) +
    start(0, 0, 10) + steps(40) + move_linear(2200, 2100, 50) + steps(200) + command(GET_STATUS) +
    command(CLEAR_FAULT) + move_now(2048, 2048) + start() + steps(20),
    "03-stop-next-to-move": HANDSHAKE + move_linear(3000, 3000, 100) + move_linear(3500, 3500, 100) + start() +
    steps(60) + command(STOP) + move_linear(600, 600, 100) + steps(5) + start() + steps(120) +
    move_linear(1000, 1000, 50) + command(STOP) + steps(5) + command(GET_STATUS) + steps(5),
    # The stored-program sessions tick at two critical exits in four in the interrupt harness: at every one, the tick
    # after the critical section that requests the arming finds the queue still empty and drops the request, on
    # every main-loop pass, so the program never arms (docs/reliability.md, "What it found").
    "04-stored-program-triggered": option(0, 0x3333) + HANDSHAKE + store_begin(4, 1, 5, 20) + store_move(1000, 2048, 100) +
    store_move(1200, 2048, 50) + store_move(1400, 2100, 50) + store_move(1000, 2048, 1) + bytes([STORE_COMMIT, 1]) +
    command(GET_STORED) + bytes([ARM, 1]) + steps(150) + bytes([TRIGGER_INPUT, 0]) + steps(5) +
    bytes([TRIGGER_INPUT, 1]) + steps(256) + command(GET_STORED) + bytes([TRIGGER_INPUT, 0]) + steps(3) +
    bytes([TRIGGER_INPUT, 1]) + steps(50) + bytes([ARM, 0]) + steps(200),
    "05-arm-at-boot-power-cycle": option(0, 0x3333) + HANDSHAKE + store_begin(3, 1, 0, 0, 1, 10, 1) + store_move(3000, 1000, 80) +
    store_move(3200, 1100, 40) + store_move(3000, 1000, 40) + bytes([STORE_COMMIT, 1]) + bytes([POWER_CYCLE]) +
    steps(100) + bytes([TRIGGER_INPUT, 0]) + steps(100) + command(IDENTIFY) + move_now(2048, 2048) + command(STOP) +
    move_now(2048, 2048) + steps(10),
    "06-tracking-fault": HANDSHAKE + sensor(0, 400) + move_linear(2500, 2048, 300) + start() + steps(200) +
    command(GET_STATUS) + sensor(0, 0) + command(CLEAR_FAULT) + move_now(2100, 2048) + start() + steps(10) +
    sensor(1, fixed=4000) + steps(150),
    "07-noise-repeats-truncation": command(IDENTIFY) + bytes([RAW, 12]) + b"\x7e\x05\x7e\x7e\x00\x7e\x41\x42\x7e\x06\x00\x05" +
    move_now(2000, 2000) + bytes([SEQUENCE, 1]) + bytes([SEQUENCE, 2]) + move_now(2100, 2100) +
    bytes([SEQUENCE, 0, 200]) + command(HEARTBEAT) + bytes([RAW, 5]) + b"\x7e\x0e\x03\x08\x00" + steps(8) +
    bytes([FRAME, 99, 3, 1, 2, 3]) + bytes([FRAME, 8, 2, 0, 0]) + command(IDENTIFY) + start() + steps(20),
    "08-telemetry-small-uart": option(1, 200) + option(2, 10) + HANDSHAKE + bytes([TELEMETRY, 1, 1]) +
    move_linear(2500, 1600, 400) + start(0, 50) + steps(256) + command(GET_STATUS) + steps(256) +
    bytes([TELEMETRY, 0, 1]) + steps(20),
    "09-window-edges": HANDSHAKE + move_now(500, 3595) + move_linear(3595, 500, 30) + move_now(499.9, 2048) +
    move_now(2048, 3595.1) + move_linear(500, 500, 0) + start() + steps(60) + command(CLEAR_FAULT) +
    move_linear(3595, 3595, 65535) + start() + steps(32 * 16) + command(STOP) + steps(3),
    "10-link-lost": HANDSHAKE + bytes([CONFIGURE_SYSTEM]) + u16(50) + move_linear(2300, 2300, 1000) + start() +
    steps(40) + command(HEARTBEAT) + steps(80) + command(GET_STATUS) + command(CLEAR_FAULT) + steps(5),
    "11-interrupt-pattern": option(0, 0x3333) + HANDSHAKE + move_linear(1800, 2300, 40) + start() + steps(20) +
    command(STOP) + move_linear(2600, 2600, 40) + move_now(2000, 2000) + start() + steps(60) +
    option(0, 0xffff) + move_linear(1000, 1000, 20) + start() + steps(10) + command(STOP) + move_now(3000, 3000) +
    start() + steps(10),
    "12-queue-full-store-fail": HANDSHAKE + b"".join(move_now(1000 + 30 * i, 2000) for i in range(66)) +
    steps(2) + command(CLEAR_FAULT) + option(3, 1) + store_begin(2, 0) + option(3, 0) + store_begin(2, 0) +
    store_move(2000, 2000, 10) + store_move(2100, 2100, 10) + bytes([STORE_COMMIT, 0, 1, 2, 3, 4]) +
    bytes([ARM, 1]) + steps(20) + option(3, 2) + store_begin(1, 0) + store_move(3000, 3000, 1) + option(3, 0) +
    store_begin(1, 0) + option(3, 1) + store_move(3000, 3000, 1) + steps(2),
    # A batch the main loop handles in one pass: the refused configure_axis raises bad_command, which a tick at the
    # next critical exit latches (the interrupt harness), and the clear_fault later in the batch clears it before
    # the main loop sends its fault_report.
    "13-fault-cleared-before-report": HANDSHAKE + configure_axis(0, duty_limit=0) + bytes([CONFIGURE_SYSTEM]) +
    u16(500) + command(CLEAR_FAULT) + move_now(2100, 2100) + start() + steps(20),
    # A stop hidden behind the start of a frame that never completes: the receive timeout releases it in the main
    # loop after a tick, while the program runs with the trigger asserted (lensfw_host_tick() returns the trigger
    # output the tick wrote).
    "14-stop-released-by-timeout": HANDSHAKE + move_linear(2100, 2100, 200) + start() + bytes([RAW, 2, SYNC_BYTE, 47]) +
    command(STOP) + steps(10) + command(GET_STATUS) + steps(2),
}


def main():
    corpus = Path(__file__).resolve().parent / "corpus"
    corpus.mkdir(exist_ok=True)
    for old in corpus.glob("*.bin"):
        old.unlink()
    for name, data in SESSIONS.items():
        (corpus / f"{name}.bin").write_bytes(data)
    print(f"wrote {len(SESSIONS)} seeds to {corpus}")


if __name__ == "__main__":
    main()
