"""Tests of lensmotion.protocol: spec parsing, frame round trips, golden bytes and dump, resync, header currency."""

import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lensmotion import protocol

ROOT = Path(__file__).resolve().parents[1]


def crc32_bitwise(data):
    """CRC-32 (IEEE 802.3: reflected poly 0xedb88320, init and xor-out 0xffffffff) bit by bit, without zlib."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xEDB88320 if crc & 1 else crc >> 1
    return crc ^ 0xFFFFFFFF


def test_frame_crc_check_value_and_independent_implementation():
    assert protocol.frame_crc(b"123456789") == 0xCBF43926
    rng = np.random.default_rng(1)
    for _ in range(20):
        data = rng.integers(0, 256, rng.integers(0, 64)).astype(np.uint8).tobytes()
        assert protocol.frame_crc(data) == crc32_bitwise(data)


def test_generated_header_is_current():
    result = subprocess.run([sys.executable, str(ROOT / "scripts" / "gen_protocol.py"), "--check"],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    header = (ROOT / "firmware" / "include" / "lensfw" / "protocol_gen.h").read_text()
    assert f"#define LENSFW_PROTOCOL_HASH 0x{protocol.PROTOCOL_HASH:08x}ul" in header


def test_hash_ignores_comments_and_spacing_but_not_content():
    text = (ROOT / "protocol" / "messages.txt").read_text()
    assert protocol.protocol_hash(text) == protocol.PROTOCOL_HASH
    assert protocol.protocol_hash("# note\n" + text.replace(" ", "   ")) == protocol.PROTOCOL_HASH
    assert protocol.protocol_hash(text.replace("duration_ticks=%u", "duration_ticks=%i")) != protocol.PROTOCOL_HASH


def test_spec_matches_units_constants():
    from lensmotion import units

    c = protocol.SPEC.constants
    assert c["SAFE_MIN_POSITION"] == units.SAFE_MIN_POSITION
    assert c["SAFE_MAX_POSITION"] == units.SAFE_MAX_POSITION
    assert c["CENTRE_POSITION"] == units.CENTRE_POSITION
    assert c["TICK_HZ"] == units.CONTROL_RATE_HZ
    assert c["POSITION_FRACTION_BITS"] == units.POSITION_FRACTION_BITS


@pytest.mark.parametrize("bad, message", [
    ("msg 1 h2f a x=%q", "unknown field format"),
    ("msg 1 h2f a\nmsg 1 h2f b", "duplicate"),
    ("enum e a=1 b=1", "duplicate"),
    ("frobnicate", "unknown item"),
])
def test_bad_spec_is_rejected_with_reason(bad, message):
    base = "const FRAME_SYNC 126\nconst FRAME_MIN_BYTES 8\nconst FRAME_MAX_BYTES 64\n" \
           "const FRAME_HEADER_BYTES 4\nconst FRAME_CRC_BYTES 4\n"
    with pytest.raises(protocol.ProtocolError, match=message):
        protocol.load_spec(text=base + bad)


def test_every_message_round_trips_with_extreme_values():
    rng = np.random.default_rng(7)
    for message in protocol.SPEC.messages.values():
        for trial in range(5):
            fields = {}
            for f in message.fields:
                low, high = f.value_range
                fields[f.name] = [low, high, int(rng.integers(low, high, endpoint=True))][trial % 3]
            seq = int(rng.integers(0, 256))
            frame = protocol.encode_frame(message.name, seq, **fields)
            assert len(frame) == message.payload_size + 8
            decoded = protocol.decode_frame(frame)
            assert (decoded.seq, decoded.name, decoded.fields) == (seq, message.name, fields)


def test_golden_frame_built_by_hand():
    payload = struct.pack("<iiI", 1000 * 256, 2048 * 256 + 3, 25)
    body = bytes([8 + len(payload), 17, 9]) + payload
    expected = bytes([0x7E]) + body + struct.pack("<I", crc32_bitwise(body))
    assert protocol.encode_frame("move_linear", 17, x_positions_q8=256000, y_positions_q8=524291,
                                 duration_ticks=25) == expected


def test_golden_dump():
    data = protocol.encode_frame("move_now", 0, x_positions_q8=524288, y_positions_q8=524288)
    data += protocol.encode_frame("ack", 3, seq=0, result="out_of_window", queue_free=5, earlier_not_ok=0xFFFE)
    assert protocol.dump(b"\x00" + data) == (
        "7e 10 00 08 00 00 08 00 00 00 08 00 5a df 23 5a  seq=0 move_now x_positions_q8=524288 "
        "y_positions_q8=524288\n"
        "7e 0d 03 03 00 08 05 fe ff 31 6b 19 2d  seq=3 ack seq=0 result=out_of_window(8) queue_free=5 "
        "earlier_not_ok=65534\n"
        "(1 bytes outside frames skipped)"
    )


def test_encode_rejects_bad_fields():
    with pytest.raises(protocol.ProtocolError, match="missing"):
        protocol.encode_frame("move_now", 0, x_positions_q8=1)
    with pytest.raises(protocol.ProtocolError, match="unknown fields"):
        protocol.encode_frame("heartbeat", 0, speed=1)
    with pytest.raises(protocol.ProtocolError, match="does not fit"):
        protocol.encode_frame("configure_system", 0, watchdog_ticks=70000)
    with pytest.raises(protocol.ProtocolError, match="unknown message"):
        protocol.encode_frame("launch", 0)
    with pytest.raises(protocol.ProtocolError, match="sequence"):
        protocol.encode_frame("heartbeat", 256)


def test_decoder_resynchronises_and_reports_malformed_frames():
    good = [protocol.encode_frame("heartbeat", i) for i in range(3)]
    corrupted = bytearray(protocol.encode_frame("move_now", 9, x_positions_q8=0x7E7E7E7E, y_positions_q8=0x7E7E7E7E))
    corrupted[-1] ^= 0xFF
    unknown = protocol.encode_frame("heartbeat", 4)
    unknown = unknown[:3] + bytes([250]) + unknown[4:-4]
    unknown += struct.pack("<I", protocol.frame_crc(unknown[1:]))
    stream = b"\x01\x02" + good[0] + bytes([0x7E, 0x02]) + bytes([0x7E, 0xFF]) + bytes(corrupted) + good[1] \
        + unknown + good[2]
    decoder = protocol.FrameDecoder()
    events = []
    for i in range(0, len(stream), 5):  # arbitrary fragmentation
        events += decoder.feed(stream[i:i + 5])
    events += decoder.finish()
    frames = [e for e in events if isinstance(e, protocol.Frame)]
    reasons = [e.reason for e in events if isinstance(e, protocol.FrameError)]
    assert [f.seq for f in frames] == [0, 1, 2]
    assert reasons[:3] == ["bad_length", "oversized", "bad_crc"]
    assert "unknown_message" in reasons
    assert decoder.skipped_bytes >= 2


def test_truncated_frame_reported_at_end_of_stream():
    frame = protocol.encode_frame("get_status", 1)
    decoder = protocol.FrameDecoder()
    assert decoder.feed(frame[:4]) == []
    assert [e.reason for e in decoder.finish()] == ["truncated"]
    with pytest.raises(protocol.ProtocolError, match="truncated"):
        protocol.decode_frame(frame[:-1])


def test_messages_are_checked_against_the_definition_and_framed_by_one_encoder():
    moves = [protocol.Message("move_now", x_positions_q8=1000 * 256, y_positions_q8=2048 * 256),
             protocol.Message("move_linear", x_positions_q8=1100 * 256, y_positions_q8=2048 * 256, duration_ticks=30),
             protocol.Message("move_linear", x_positions_q8=1200 * 256, y_positions_q8=2000 * 256, duration_ticks=12)]
    encoder = protocol.Encoder(first_seq=254)
    decoded = [protocol.decode_frame(encoder.encode(m)) for m in moves]
    assert [d.seq for d in decoded] == [254, 255, 0] and encoder.next_seq == 1
    assert [d.name for d in decoded] == ["move_now", "move_linear", "move_linear"]
    assert [d.message for d in decoded] == moves
    assert decoded[2]["duration_ticks"] == 12 and decoded[2]["y_positions_q8"] == 2000 * 256
    assert protocol.moves_duration_ticks(moves) == 1 + 30 + 12
    start = protocol.Message("start", trigger_delay_ticks=3, trigger_ticks=7, total_moves=3)
    assert protocol.moves_duration_ticks([*moves, start]) == 43, "start takes no program time"
    assert str(start) == "start trigger_delay_ticks=3 trigger_ticks=7 total_moves=3"
    assert protocol.Message("ack", seq=1, result="queue_full", queue_free=0, earlier_not_ok=0)["result"] == protocol.SPEC.enums["result"]["queue_full"]
    with pytest.raises(protocol.ProtocolError, match="missing fields \\['y_positions_q8'\\]"):
        protocol.Message("move_now", x_positions_q8=0)
    with pytest.raises(protocol.ProtocolError, match="unknown fields \\['z'\\]"):
        protocol.Message("move_now", x_positions_q8=0, y_positions_q8=0, z=1)
    with pytest.raises(protocol.ProtocolError, match="unknown message 'jump'"):
        protocol.Message("jump")
    with pytest.raises(protocol.ProtocolError, match="does not fit %hu"):
        protocol.Message("configure_system", watchdog_ticks=70000)
    with pytest.raises(TypeError, match="expected a protocol.Message"):
        encoder.encode(b"raw bytes")
    with pytest.raises(protocol.ProtocolError, match="queue holds 64"):
        protocol.check_program([moves[0]] * 65, capacity=64)
    protocol.check_program([moves[0]] * 64 + [start], capacity=64)
    protocol.check_program([moves[0]] * 500)  # without a capacity only the durations are checked


def test_move_linear_durations_outside_the_firmware_range_are_refused_before_encoding():
    """The firmware takes 1..INT32_MAX ticks (u32 on the wire): the host refuses 0, 2^31 and up, and fractions."""
    limit = 2**31 - 1

    def move(ticks):
        return protocol.Message("move_linear", x_positions_q8=0, y_positions_q8=0, duration_ticks=ticks)

    assert protocol.MOVE_LINEAR_MAX_TICKS == limit == np.iinfo(np.int32).max
    assert protocol.decode_frame(move(limit).frame(0))["duration_ticks"] == limit
    assert protocol.decode_frame(move(np.int64(1)).frame(0))["duration_ticks"] == 1
    protocol.check_program([move(limit)])
    for ticks in (0, 2**31, 2**32 - 1):
        with pytest.raises(protocol.ProtocolError, match=rf"message 1: move_linear duration_ticks {ticks} outside "
                                                         r"1\.\.2\^31-1"):
            protocol.check_program([move(1), move(ticks)])
    with pytest.raises(protocol.ProtocolError, match="does not fit %u"):
        move(-1)
    with pytest.raises(protocol.ProtocolError, match="must be a whole number, got 2.5"):
        move(2.5)


def test_every_message_is_documented_in_the_definition_and_the_docs_are_generated_from_it():
    undocumented = [m.name for m in protocol.SPEC.messages.values() if not m.doc]
    assert undocumented == []
    docs = (ROOT / "docs" / "protocol.md").read_text()
    for message in protocol.SPEC.messages.values():
        assert f"| {message.id} | {message.direction} | {message.name} |" in docs
    text = (ROOT / "protocol" / "messages.txt").read_text()
    assert protocol.load_spec(text=text.replace("#: reply `status`", "#: changed")).hash == protocol.PROTOCOL_HASH, \
        "documentation is not part of the protocol hash"


def test_a_host_message_without_a_firmware_handler_does_not_build(tmp_path):
    """gen_protocol.py generates the dispatch from messages.txt: a new h2f message needs a handler to link."""
    import importlib.util
    import shutil

    if shutil.which("cmake") is None or shutil.which("cc") is None:
        pytest.skip("needs cmake and a C compiler (the project's build tools)")
    spec_module = importlib.util.spec_from_file_location("gen_protocol", ROOT / "scripts" / "gen_protocol.py")
    gen = importlib.util.module_from_spec(spec_module)
    spec_module.loader.exec_module(gen)
    text = (ROOT / "protocol" / "messages.txt").read_text() + "#: a message nobody handles\nmsg 40 h2f ping\n"
    spec = protocol.load_spec(text=text)
    firmware = tmp_path / "firmware"
    shutil.copytree(ROOT / "firmware", firmware, ignore=shutil.ignore_patterns("build*"))
    (firmware / "include" / "lensfw" / "protocol_gen.h").write_text(gen.generate(spec))
    (firmware / "include" / "lensfw" / "dispatch_gen.h").write_text(gen.generate_dispatch(spec))
    configure = subprocess.run(["cmake", "-S", str(firmware), "-B", str(tmp_path / "build"),
                                "-DLENSFW_BUILD_TESTS=OFF"], capture_output=True, text=True)
    assert configure.returncode == 0, configure.stderr
    build = subprocess.run(["cmake", "--build", str(tmp_path / "build"), "--target", "lensfw_host"],
                           capture_output=True, text=True)
    assert build.returncode != 0
    assert "lensfw_on_ping" in build.stdout + build.stderr
