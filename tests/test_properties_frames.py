"""Property tests (hypothesis) of the frame decoder: :class:`lensmotion.protocol.FrameDecoder` against the firmware's
own receive parser (``firmware/src/frame.c``, through ``lensfw_host_parse_frames``) on random byte streams (valid
frames, damaged and cut-off frames, impossible lengths, CRC-valid frames of unknown ids or wrong sizes, noise), and
the :class:`~lensmotion.protocol.Encoder` to decoder round trip for every message with any field values."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from lensmotion import protocol

SPEC = protocol.SPEC
SYNC = SPEC.constants["FRAME_SYNC"]
MIN_BYTES = SPEC.constants["FRAME_MIN_BYTES"]
MAX_BYTES = SPEC.constants["FRAME_MAX_BYTES"]
HEADER_BYTES = SPEC.constants["FRAME_HEADER_BYTES"]
CRC_BYTES = SPEC.constants["FRAME_CRC_BYTES"]
# The errors after which both decoders drop only the candidate's SYNC and rescan the rest.
RESYNC_ERRORS = ("bad_crc", "bad_length", "oversized", "truncated")
# Errors of a CRC-valid candidate: the Python decoder judges its id and size itself and drops the whole frame; the
# firmware's parser passes it to the main loop as a frame.
FRAME_ERRORS = ("unknown_message", "bad_payload")


@st.composite
def messages(draw):
    """Any message of messages.txt, either direction, each field anywhere in its wire range."""
    definition = draw(st.sampled_from(list(SPEC.messages.values())))
    fields = {f.name: draw(st.integers(*f.value_range)) for f in definition.fields}
    return protocol.Message(definition.name, **fields)


def raw_frame(seq, msg_id, payload):
    """A CRC-valid frame of any id and payload (not necessarily a message of the protocol)."""
    body = bytes([len(payload) + HEADER_BYTES + CRC_BYTES, seq, msg_id]) + bytes(payload)
    return bytes([SYNC]) + body + protocol.frame_crc(body).to_bytes(CRC_BYTES, "little")


seqs = st.integers(0, 255)
valid_frames = st.builds(lambda m, seq: m.frame(seq), messages(), seqs)


@st.composite
def damaged_frames(draw):
    """A valid frame with one byte changed (its SYNC, length, header, payload or CRC)."""
    frame = bytearray(draw(valid_frames))
    index = draw(st.integers(0, len(frame) - 1))
    frame[index] ^= draw(st.integers(1, 255))
    return bytes(frame)


@st.composite
def cut_frames(draw):
    """The beginning of a valid frame, cut off."""
    frame = draw(valid_frames)
    return frame[: draw(st.integers(1, len(frame) - 1))]


odd_frames = st.builds(raw_frame, seqs, st.integers(0, 255),
                       st.binary(max_size=MAX_BYTES - HEADER_BYTES - CRC_BYTES))
impossible_lengths = st.builds(
    lambda length, rest: bytes([SYNC, length]) + rest,
    st.one_of(st.integers(0, MIN_BYTES - 1), st.integers(MAX_BYTES + 1, 255)),
    st.binary(max_size=6),
)
noise = st.one_of(
    st.binary(max_size=16),
    st.lists(st.sampled_from([SYNC, 0x00, 0xFF, MIN_BYTES, MAX_BYTES, 0x08]), max_size=8).map(bytes),
)
segments = st.one_of(valid_frames, damaged_frames(), cut_frames(), odd_frames, impossible_lengths, noise)
streams = st.lists(segments, max_size=12).map(b"".join)


def feed_in_chunks(decoder, data, cuts):
    """Feed ``data`` to ``decoder`` split at the offsets ``cuts``; return the events, then those of finish()."""
    events = []
    start = 0
    for cut in sorted(set(c % (len(data) + 1) for c in cuts)) + [len(data)]:
        events.extend(decoder.feed(data[start:cut]))
        start = cut
    return events + decoder.finish()


# Errors whose raw bytes (Python) include the candidate's SEQ byte: bad_length and oversized keep only SYNC and LEN.
SEQ_ERRORS = ("bad_crc", "truncated")


def canonical_python(event):
    """A Python decoder event as (kind, reason, raw, seq), comparable with canonical_firmware()."""
    if isinstance(event, protocol.Frame):
        return ("frame", None, event.raw, event.seq)
    if event.reason in FRAME_ERRORS:
        return ("frame", None, event.raw, event.raw[2])
    seq = (event.raw[2] if len(event.raw) > 2 else 0) if event.reason in SEQ_ERRORS else None
    return ("error", event.reason, b"", seq)


def canonical_firmware(event):
    """A firmware parser event (firmware.ParserEvent) as (kind, reason, raw, seq)."""
    if event.kind == "frame":
        return ("frame", None, event.raw, event.seq)
    return ("error", event.result, b"", event.seq if event.result in SEQ_ERRORS else None)


def firmware_result(python_event):
    """What the firmware's main loop makes of the frame the Python decoder reported as ``python_event``: it accepts
    only host-to-firmware messages, the Python decoder every message of the protocol."""
    definition = SPEC.by_id.get(python_event.raw[3])
    if definition is None or definition.direction != "h2f":
        return "unknown_message"
    if isinstance(python_event, protocol.Frame):
        return "ok"
    return "bad_payload"


@pytest.mark.native
@given(streams, st.lists(st.integers(0, 10_000), max_size=6))
def test_python_decoder_matches_firmware_parser(data, cuts):
    from lensmotion import firmware

    decoder = protocol.FrameDecoder()
    python_events = feed_in_chunks(decoder, data, cuts)
    firmware_events, skipped = firmware.parse_frames_native(data, finish=True)

    assert [canonical_firmware(e) for e in firmware_events] == [canonical_python(e) for e in python_events]
    assert skipped == min(decoder.skipped_bytes, 0xFFFF)
    for python_event, firmware_event in zip(python_events, firmware_events):
        if firmware_event.kind == "frame":
            assert firmware_event.result == firmware_result(python_event)
    for event in python_events:
        if isinstance(event, protocol.FrameError):
            assert event.reason in RESYNC_ERRORS + FRAME_ERRORS


@given(st.lists(messages(), max_size=10), seqs, st.lists(st.integers(0, 10_000), max_size=6))
def test_encoder_to_decoder_round_trip(sent, first_seq, cuts):
    encoder = protocol.Encoder(first_seq)
    data = b"".join(encoder.encode(message) for message in sent)
    decoder = protocol.FrameDecoder()
    events = feed_in_chunks(decoder, data, cuts)
    assert all(isinstance(e, protocol.Frame) for e in events), events
    assert [e.message for e in events] == sent
    assert [e.seq for e in events] == [(first_seq + i) & 0xFF for i in range(len(sent))]
    assert b"".join(e.raw for e in events) == data
    assert decoder.skipped_bytes == 0
    assert encoder.next_seq == (first_seq + len(sent)) & 0xFF


@pytest.mark.native
@given(st.lists(messages(), max_size=10), seqs)
def test_firmware_parser_accepts_every_encoded_frame(sent, first_seq):
    from lensmotion import firmware

    encoder = protocol.Encoder(first_seq)
    frames = [encoder.encode(message) for message in sent]
    events, skipped = firmware.parse_frames_native(b"".join(frames))
    assert [e.raw for e in events] == frames
    assert [e.result for e in events] == ["ok" if m.definition.direction == "h2f" else "unknown_message" for m in sent]
    assert skipped == 0
