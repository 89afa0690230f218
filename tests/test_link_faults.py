"""Tests that the acknowledged link delivers every command exactly once, in order, over a faulty line."""

from __future__ import annotations

import time

import numpy as np
import pytest

from lensmotion import protocol, units
from lensmotion.device import Device
from lensmotion.emulator import EmulatorProcess, load_recording
from lensmotion.firmware import Firmware
from lensmotion.link import Link, LinkRefusedError, LinkTimeoutError

CENTRE = units.CENTRE_POSITION
CENTRE_Q8 = units.positions_to_fixed(CENTRE)


class FirmwarePort:
    """A serial-port look-alike wired straight to a firmware instance ticking at 1 kHz on the wall clock.

    ``h2f`` / ``f2h`` are called with each chunk of bytes and return what gets through.
    """

    def __init__(self, h2f=None, f2h=None):
        self.firmware = Firmware()
        self.firmware.reset()
        self.h2f = h2f or (lambda data: data)
        self.f2h = f2h or (lambda data: data)
        self._buffer = bytearray()
        self._start = time.monotonic()
        self._ticks = 0

    def write(self, data):
        self.firmware.receive(self.h2f(bytes(data)))

    @property
    def in_waiting(self):
        return len(self._buffer)

    def read(self, size):
        due = int((time.monotonic() - self._start) / units.TICK_S)
        while self._ticks < due:
            self.firmware.tick((CENTRE, CENTRE))
            self._ticks += 1
        self._buffer += self.f2h(self.firmware.transmit())
        out = bytes(self._buffer[:size])
        del self._buffer[:size]
        return out

    def reset_input_buffer(self):
        self._buffer.clear()


class DropFirst:
    """Fault hook: lose the first ``count`` non-empty chunks after :meth:`arm`."""

    def __init__(self):
        self.count = 0

    def arm(self, count=1):
        self.count = count

    def __call__(self, data):
        if data and self.count:
            self.count -= 1
            return b""
        return data


class CorruptFirst(DropFirst):
    """Fault hook: flip bits in the last byte (the CRC) of the first chunk after :meth:`arm`."""

    def __call__(self, data):
        if data and self.count:
            self.count -= 1
            return data[:-1] + bytes([data[-1] ^ 0x5A])
        return data


def _move(link):
    return link.request("move_now", x_positions_q8=CENTRE_Q8, y_positions_q8=CENTRE_Q8)


def test_lost_ack_is_retransmitted_and_the_command_executes_once():
    hook = DropFirst()
    port = FirmwarePort(f2h=hook)
    link = Link(port, ack_timeout_s=0.01)
    link.identify()
    hook.arm()
    assert _move(link) == "ok"
    assert port.firmware.status().queue_depth == 1  # the copy was acknowledged again, not queued again
    assert link.stats.retransmissions == 1 and link.stats.ack_timeouts == 1


def test_lost_command_is_retransmitted_and_executes_once():
    hook = DropFirst()
    port = FirmwarePort(h2f=hook)
    link = Link(port, ack_timeout_s=0.01)
    link.identify()
    hook.arm()
    assert _move(link) == "ok"
    assert port.firmware.status().queue_depth == 1
    assert link.stats.retransmissions == 1


def test_corrupted_command_is_resent_on_the_nak_without_waiting_for_the_timeout():
    hook = CorruptFirst()
    port = FirmwarePort(h2f=hook)
    link = Link(port, ack_timeout_s=10.0)  # a timeout would make this test take 10 s
    link.identify()
    hook.arm()
    assert _move(link) == "ok"
    assert link.stats.naks == 1 and link.stats.ack_timeouts == 0 and link.stats.retransmissions == 1
    assert port.firmware.status().queue_depth == 1
    assert port.firmware.status().rx_errors == 1


def test_silent_line_raises_after_the_attempts():
    port = FirmwarePort(h2f=lambda data: b"")
    link = Link(port, ack_timeout_s=0.002, max_attempts=3, give_up_s=0.0)
    with pytest.raises(LinkTimeoutError, match="after 3 attempts"):
        link.identify()
    assert link.stats.retransmissions == 2


def test_out_of_order_and_wrong_way_messages_are_refused_clearly():
    port = FirmwarePort()
    Link(port).identify()  # the firmware now expects sequence 1
    stranger = Link(port, first_seq=100)
    with pytest.raises(LinkRefusedError, match="expects sequence 1") as caught:
        stranger.request("heartbeat")
    assert caught.value.error == "out_of_order"
    with pytest.raises(ValueError, match="status is a firmware-to-host message"):
        fields = {f.name: 0 for f in protocol.SPEC.message("status").fields}
        Link(port).request("status", **fields)


def test_a_crc_valid_reply_with_an_undefined_code_is_noise_and_ignored():
    """On a noisy line a damaged candidate frame now and then passes the frame check: a nak or ack whose code the
    protocol does not define, or a nak that no frame this host encodes can earn (``unknown_message``), is such
    noise, and must neither refuse nor complete the frame in flight."""
    forged = []

    def inject(data):
        out = data
        if forged:
            out = forged.pop() + data
        return out

    port = FirmwarePort(f2h=inject)
    link = Link(port)
    link.identify()
    seq = link.next_seq
    undefined = max(protocol.SPEC.enums["result"].values()) + 46
    unknown = protocol.SPEC.enums["result"]["unknown_message"]
    forged.append(protocol.encode_frame("ack", 0, seq=seq, result=undefined, queue_free=0, earlier_not_ok=0xFFFF)
                  + protocol.encode_frame("nak", 1, seq=seq, error=undefined, expected_seq=seq)
                  + protocol.encode_frame("nak", 2, seq=seq, error=unknown, expected_seq=seq))
    assert link.request("heartbeat") == "ok"
    assert link.stats.implausible_replies == 3


def test_identify_resynchronises_after_another_host():
    port = FirmwarePort()
    first = Link(port, first_seq=7)
    first.identify()
    assert first.request("heartbeat") == "ok"
    second = Link(port, first_seq=200)
    second.identify()
    assert second.request("heartbeat") == "ok"


# ---------------------------------------------------------------------------------------------- over a pty
def _commands(count):
    """``count`` move_now commands with distinct consecutive (x, y) targets, at most 50 positions apart."""
    k = np.arange(count)
    x = CENTRE + (k % 50) - 25
    y = CENTRE + (k // 50) - 10
    return [protocol.Message("move_now", x_positions_q8=units.positions_to_fixed(a),
                             y_positions_q8=units.positions_to_fixed(b)) for a, b in zip(x, y)]


def _executed(recording):
    """The (x, y) Q.8 references of every tick the controller ran a program: one per executed move_now."""
    running = recording["state"] == protocol.SPEC.enums["state"]["running"]
    return [tuple(map(int, ref)) for ref in recording["reference_q8"][running]]


def _run_batches(path, commands, batch, ack_timeout_s):
    results = []
    with Device(path, ack_timeout_s=ack_timeout_s) as device:
        device.connect()
        for first in range(0, len(commands), batch):
            start = protocol.Message("start", trigger_delay_ticks=0, trigger_ticks=0, total_moves=0)
            results.append(device.run_messages([*commands[first : first + batch], start], telemetry=False))
        link = device.link.stats
    return results, link


@pytest.mark.parametrize(
    "faults, count",
    [
        (("--corrupt-rate", 0.01, "--drop-rate", 0.01), 1000),
        (("--duplicate-rate", 0.01, "--delay-ms", 3, "--delay-rate", 0.01, "--drop-rate", 0.005), 200),
    ],
    ids=["corrupt+drop-1000", "duplicate+delay+drop-200"],
)
def test_commands_arrive_exactly_once_and_in_order(tmp_path, faults, count):
    """Faults in both directions; the controller's own record shows each command executed once, in order."""
    commands = _commands(count)
    record = tmp_path / "record.npz"
    with EmulatorProcess("--seed", 11, "--record", record, *faults) as emulator:
        results, link = _run_batches(emulator.path, commands, 50, ack_timeout_s=0.01)
        stats = emulator.stop()
    expected = [(c["x_positions_q8"], c["y_positions_q8"]) for c in commands]
    assert _executed(load_recording(record)) == expected
    assert all(result.completed and not result.faults and not result.refusals for result in results)
    assert sum(result.commands_sent for result in results) == count
    for result in results:
        if result.program_done is not None:  # the notification itself may be lost on the line
            assert result.program_done["commands"] == result.commands_sent
    injected = stats["faults_h2f"], stats["faults_f2h"]
    assert all(sum(direction.values()) > 0 for direction in injected)
    assert sum(r.retransmissions for r in results) > 0
    assert link.retransmissions >= sum(r.retransmissions for r in results)


def test_a_thousand_commands_arrive_exactly_once_and_in_order_at_five_percent_loss_and_corruption(tmp_path):
    """5% of the bytes lost and 5% damaged, both ways (a 20-byte frame arrives intact about one time in seven):
    the upload of a 1000-move program into the controller's store, 1002 commands, completes with every command
    acknowledged ``ok`` (the firmware's CRC-32 over what it stored agrees at ``store_commit``), and the store file,
    read back without the firmware, holds the moves exactly once and in order. (Its time against a clean line is
    measured by benchmarks/bench_link_loss.py, not asserted here.)"""
    from lensmotion import designers, store
    from lensmotion.device import open_port

    t = np.arange(999)
    xy = np.stack([CENTRE + 300 * np.sin(2 * np.pi * t / 999), CENTRE + 200 * np.cos(2 * np.pi * t / 333)], axis=1)
    upload = store.store_messages(designers.polyline(xy, units.ticks_to_seconds(2 * t)).to_messages(),
                                  arm_at_boot=False)
    assert len(upload) == 1002
    store_path = tmp_path / "store.bin"
    with EmulatorProcess("--seed", 5, "--store", store_path, "--drop-rate", 0.05, "--corrupt-rate", 0.05) as emulator:
        port = open_port(emulator.path)
        link = Link(port, ack_timeout_s=0.01, give_up_s=30.0, max_attempts=1000)
        link.identify()
        results = link.send_all(upload)
        port.close()
        stats = emulator.stop()
    assert results == ["ok"] * len(upload)
    expected = [(m["x_positions_q8"], m["y_positions_q8"], m["duration_ticks"]) for m in upload[1:-1]]
    assert [tuple(move) for move in store.parse_store_image(store_path.read_bytes()).moves] == expected
    assert min(stats["faults_h2f"]["dropped"], stats["faults_h2f"]["corrupted"], stats["faults_f2h"]["dropped"],
               stats["faults_f2h"]["corrupted"]) > 1000
    assert link.stats.redundant_copies > len(upload)  # the bad line was answered with extra copies


class DropAcks:
    """Fault hook: lose the first ``ack`` of each sequence number in :attr:`seqs` (the other frames pass)."""

    def __init__(self):
        self.seqs = set()

    def __call__(self, data):
        if not self.seqs or not data:
            return data
        out = bytearray()
        for event in protocol.FrameDecoder().feed(data):
            if isinstance(event, protocol.Frame) and event.name == "ack" and event["seq"] in self.seqs:
                self.seqs.discard(event["seq"])
                continue
            out += event.raw
        return bytes(out)


def _serve(link, tickets):
    began = time.monotonic()
    while not all(ticket.done for ticket in tickets):
        assert time.monotonic() - began < 5, "the link stalled"
        link.service(0.002)


def test_a_lost_ack_is_inferred_from_a_later_ones_earlier_not_ok():
    drop = DropAcks()
    link = Link(FirmwarePort(f2h=drop), ack_timeout_s=1.0)  # no go-back by timeout within the test
    link.identify()
    first = link.next_seq
    drop.seqs = {first}
    tickets = [link.submit("heartbeat") for _ in range(3)]
    _serve(link, tickets)
    assert [ticket.result for ticket in tickets] == ["ok"] * 3
    assert tickets[0].ack.raw == b"" and tickets[1].ack.raw != b""  # the first one's ack was inferred
    assert link.stats.inferred_acks == 1 and link.stats.retransmissions == 0


def test_a_refused_frame_whose_ack_was_lost_is_asked_again_not_taken_as_ok():
    drop = DropAcks()
    link = Link(FirmwarePort(f2h=drop), ack_timeout_s=1.0)
    link.identify()
    drop.seqs = {link.next_seq}
    outside = link.submit("move_now", x_positions_q8=0, y_positions_q8=0)  # outside the safe window: refused
    after = link.submit("heartbeat")
    _serve(link, [outside, after])
    # the later ack's earlier_not_ok has the refused frame's bit set: the link wrote it again and the firmware
    # re-acked it from its window with the reason
    assert outside.result == "out_of_window" and outside.ack.raw != b""
    assert after.result == "ok"
    assert link.stats.inferred_acks == 0 and link.stats.retransmissions >= 1


def test_redundancy_settles_above_the_count_that_lost_a_frame_and_probes_down_slowly():
    from lensmotion.link import DECAY_DIVISOR, FLOOR_PROBE_FRAMES

    link = Link(FirmwarePort(), max_redundancy=48)
    assert link.redundancy == 1
    link._acked_first_time()
    assert link.redundancy == 1  # a clean line stays at one copy
    link.redundancy = 8
    link._loss_seen()  # a frame written 8 times was lost
    assert link.redundancy == 16
    for _ in range(10_000):
        link._acked_first_time()
        if link.redundancy == 9:
            break
    assert link.redundancy == 9  # down to one more than the count that lost it, not below
    for _ in range(FLOOR_PROBE_FRAMES - 1):
        link._acked_first_time()
    assert link.redundancy == 9
    link._acked_first_time()
    assert link.redundancy == 8  # the floor probes down after FLOOR_PROBE_FRAMES clean frames
    link._loss_seen()
    assert link.redundancy == 16
    for _ in range(16 // DECAY_DIVISOR - 1):
        link._acked_first_time()
    assert link.redundancy == 16  # a run of redundancy // DECAY_DIVISOR first-time acks takes one copy off
    link._acked_first_time()
    assert link.redundancy == 15


def test_a_damaged_copy_naming_its_frame_sends_the_window_again_only_without_redundancy():
    link = Link(FirmwarePort(h2f=lambda data: b""), ack_timeout_s=10.0)  # nothing arrives: the frame stays in flight
    link._encoder = protocol.Encoder(first_seq=5)
    ticket, later = link.submit("heartbeat"), link.submit("heartbeat")
    nak = protocol.decode_frame(protocol.encode_frame("nak", 0, seq=ticket.seq, error="bad_crc",
                                                      expected_seq=ticket.seq))
    link.redundancy = 8  # several copies of each frame: one damaged copy says nothing about the others
    assert link._answer(nak) is False
    link.redundancy = 1  # the only copy was damaged: write it again
    assert link._answer(nak) is True
    out_of_order = protocol.decode_frame(protocol.encode_frame("nak", 1, seq=later.seq, error="out_of_order",
                                                               expected_seq=ticket.seq))
    link.redundancy = 8
    assert link._answer(out_of_order) is True  # a later frame arrived before it: every copy of it was lost
