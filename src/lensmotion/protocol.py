"""The lens-controller serial protocol: reads ``messages.txt``, encodes and decodes frames, dumps byte streams.

The protocol is defined once, in ``protocol/messages.txt`` (installed as package data next to this module).
This module parses that file and is pure Python: it needs no native library.

Frame layout (all multi-byte values little-endian)::

    byte 0      SYNC (0x7e)
    byte 1      LEN: total frame length in bytes, 6..64, SYNC and CRC included
    byte 2      SEQ: sequence number (uint8, wraps)
    byte 3      ID: message id
    bytes 4..   payload: the message's fields, packed, fixed width
    last 2      CRC16-CCITT (poly 0x1021, init 0xffff, no reflection) of bytes 1..LEN-3, low byte first

Host-to-firmware frames are acknowledged (``ack``) or refused (``nak``); see ``docs/protocol.md``.
"""

from __future__ import annotations

import binascii
import importlib.resources
import operator
import re
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

__all__ = [
    "FIELD_FORMATS",
    "FieldDef",
    "MessageDef",
    "ProtocolSpec",
    "Frame",
    "FrameError",
    "FrameDecoder",
    "FrameEncoder",
    "ProtocolError",
    "load_spec",
    "spec_path",
    "normalise_spec_text",
    "protocol_hash",
    "crc16",
    "SPEC",
    "PROTOCOL_HASH",
    "encode_frame",
    "decode_frame",
    "dump",
    "commands_to_frames",
    "program_frames",
    "program_duration_ticks",
    "MOVE_LINEAR_MAX_TICKS",
]

#: Field format -> (struct code, C type) of the wire formats.
FIELD_FORMATS = {
    "%c": ("B", "uint8_t"),
    "%hu": ("H", "uint16_t"),
    "%hi": ("h", "int16_t"),
    "%u": ("I", "uint32_t"),
    "%i": ("i", "int32_t"),
}

#: Longest ``move_linear`` the firmware accepts (``INT32_MAX`` ticks; it refuses 0 and longer ones as
#: ``bad_argument``). :func:`commands_to_frames` refuses durations outside 1..this before anything is sent.
MOVE_LINEAR_MAX_TICKS = 2**31 - 1

_NAME_RE = re.compile(r"^[a-z][a-z0-9_]*$")
_CONST_RE = re.compile(r"^[A-Z][A-Z0-9_]*$")


class ProtocolError(ValueError):
    """A malformed protocol definition, an unknown message or field, or a value that does not fit its field."""


@dataclass(frozen=True)
class FieldDef:
    """One field of a message.

    Attributes
    ----------
    name : str
        Field name (units in the name, see the header of ``messages.txt``).
    fmt : str
        Wire format, a key of :data:`FIELD_FORMATS`.
    enum : str or None
        Name of the enum whose codes the field carries, for readable dumps.
    """

    name: str
    fmt: str
    enum: str | None = None

    @property
    def struct_code(self):
        """The :mod:`struct` code of the field."""
        return FIELD_FORMATS[self.fmt][0]

    @property
    def c_type(self):
        """The C99 ``<stdint.h>`` type of the field."""
        return FIELD_FORMATS[self.fmt][1]

    @property
    def size(self):
        """Size of the field on the wire, in bytes."""
        return struct.calcsize("<" + self.struct_code)

    @property
    def value_range(self):
        """Inclusive ``(low, high)`` range of values the field can hold."""
        bits = self.size * 8
        if self.struct_code.isupper():
            return 0, (1 << bits) - 1
        return -(1 << (bits - 1)), (1 << (bits - 1)) - 1


@dataclass(frozen=True)
class MessageDef:
    """One message: id, direction (``"h2f"`` host to firmware or ``"f2h"``), name and fields in wire order."""

    id: int
    direction: str
    name: str
    fields: tuple[FieldDef, ...]

    @property
    def struct(self):
        """A :class:`struct.Struct` packing the payload."""
        return struct.Struct("<" + "".join(f.struct_code for f in self.fields))

    @property
    def payload_size(self):
        """Payload size in bytes."""
        return self.struct.size

    @property
    def format_string(self):
        """The message's line in Klipper-like notation, e.g. ``move_now x_positions_q8=%i y_positions_q8=%i``."""
        return " ".join([self.name] + [f"{f.name}={f.fmt}" for f in self.fields])


@dataclass(frozen=True)
class ProtocolSpec:
    """The parsed protocol definition.

    Attributes
    ----------
    constants : dict of str to int
    enums : dict of str to dict of str to int
    messages : dict of str to MessageDef
        By name, in file order.
    hash : int
        CRC32 of the normalised definition (``LENSFW_PROTOCOL_HASH``).
    """

    constants: dict
    enums: dict
    messages: dict
    hash: int
    by_id: dict = field(repr=False)

    def message(self, name_or_id):
        """Look a message up by name or id; raise :class:`ProtocolError` if unknown."""
        table = self.by_id if isinstance(name_or_id, int) else self.messages
        try:
            return table[name_or_id]
        except KeyError:
            raise ProtocolError(f"unknown message {name_or_id!r}") from None

    def enum_name(self, enum, value):
        """Name of ``value`` in enum ``enum``, or ``None`` if it is not a member."""
        for member, code in self.enums[enum].items():
            if code == value:
                return member
        return None


def normalise_spec_text(text):
    """The canonical form hashed into ``LENSFW_PROTOCOL_HASH``: comments removed, whitespace collapsed.

    Each non-empty line has its ``#`` comment removed and runs of whitespace replaced by one space; the lines
    are joined with ``"\\n"`` and end with one ``"\\n"``.

    Parameters
    ----------
    text : str
        Content of ``messages.txt``.
    """
    lines = []
    for raw in text.splitlines():
        line = " ".join(raw.split("#", 1)[0].split())
        if line:
            lines.append(line)
    return "\n".join(lines) + "\n"


def protocol_hash(text):
    """CRC32 (zlib, IEEE 802.3) of :func:`normalise_spec_text` of ``text``, as an unsigned 32-bit int."""
    return zlib.crc32(normalise_spec_text(text).encode("ascii")) & 0xFFFFFFFF


def spec_path():
    """Path of ``messages.txt``: the installed package data, else the source checkout's ``protocol/`` copy.

    Raises
    ------
    FileNotFoundError
        If neither exists.
    """
    packaged = importlib.resources.files("lensmotion") / "messages.txt"
    if packaged.is_file():
        return Path(str(packaged))
    checkout = Path(__file__).resolve().parents[2] / "protocol" / "messages.txt"
    if checkout.is_file():
        return checkout
    raise FileNotFoundError(
        "protocol definition messages.txt not found: neither installed in the lensmotion package nor at "
        f"{checkout} (reinstall lensmotion with `make install`)"
    )


def _parse_int(token, where):
    try:
        return int(token, 0)
    except ValueError:
        raise ProtocolError(f"{where}: {token!r} is not an integer") from None


def load_spec(path=None, text=None):
    """Parse a protocol definition.

    Parameters
    ----------
    path : str or Path, optional
        File to read; default :func:`spec_path`.
    text : str, optional
        Definition text to parse instead of a file.

    Returns
    -------
    ProtocolSpec

    Raises
    ------
    ProtocolError
        On a syntax error, a duplicate name or id, an unknown format or enum, or a payload that does not fit
        a frame.
    """
    if text is None:
        text = Path(path if path is not None else spec_path()).read_text(encoding="ascii")
    constants, enums, messages, by_id = {}, {}, {}, {}
    for number, line in enumerate(normalise_spec_text(text).splitlines(), start=1):
        where = f"messages.txt item {number} ({line!r})"
        words = line.split(" ")
        kind = words[0]
        if kind == "const":
            if len(words) != 3 or not _CONST_RE.match(words[1]):
                raise ProtocolError(f"{where}: expected 'const NAME VALUE'")
            if words[1] in constants:
                raise ProtocolError(f"{where}: duplicate constant {words[1]}")
            constants[words[1]] = _parse_int(words[2], where)
        elif kind == "enum":
            if len(words) < 3 or not _NAME_RE.match(words[1]) or words[1] in enums:
                raise ProtocolError(f"{where}: expected 'enum name member=value ...' with a new name")
            members = {}
            for token in words[2:]:
                member, _, value = token.partition("=")
                if not _NAME_RE.match(member) or member in members:
                    raise ProtocolError(f"{where}: bad or duplicate enum member {token!r}")
                code = _parse_int(value, where)
                if not 0 <= code <= 255 or code in members.values():
                    raise ProtocolError(f"{where}: enum code {code} is duplicate or outside 0..255")
                members[member] = code
            enums[words[1]] = members
        elif kind == "msg":
            if len(words) < 4 or words[2] not in ("h2f", "f2h") or not _NAME_RE.match(words[3]):
                raise ProtocolError(f"{where}: expected 'msg ID h2f|f2h name field=%fmt ...'")
            msg_id = _parse_int(words[1], where)
            name = words[3]
            if not 1 <= msg_id <= 255 or msg_id in by_id or name in messages:
                raise ProtocolError(f"{where}: message id {msg_id} or name {name!r} is duplicate or invalid")
            fields = []
            for token in words[4:]:
                fname, _, spec = token.partition("=")
                fmt, _, enum = spec.partition(":")
                if not _NAME_RE.match(fname) or fname in (f.name for f in fields):
                    raise ProtocolError(f"{where}: bad or duplicate field name {fname!r}")
                if fmt not in FIELD_FORMATS:
                    raise ProtocolError(f"{where}: unknown field format {fmt!r} (use one of {sorted(FIELD_FORMATS)})")
                if enum and (enum not in enums or fmt != "%c"):
                    raise ProtocolError(f"{where}: field {fname} names unknown enum {enum!r} or is not %c")
                fields.append(FieldDef(fname, fmt, enum or None))
            message = MessageDef(msg_id, words[2], name, tuple(fields))
            messages[name] = message
            by_id[msg_id] = message
        else:
            raise ProtocolError(f"{where}: unknown item {kind!r} (const, enum or msg)")
    required = ("FRAME_SYNC", "FRAME_MIN_BYTES", "FRAME_MAX_BYTES", "FRAME_HEADER_BYTES", "FRAME_CRC_BYTES")
    missing = [name for name in required if name not in constants]
    if missing:
        raise ProtocolError(f"protocol definition lacks constants {missing}")
    overhead = constants["FRAME_HEADER_BYTES"] + constants["FRAME_CRC_BYTES"]
    for message in messages.values():
        if message.payload_size + overhead > constants["FRAME_MAX_BYTES"]:
            raise ProtocolError(f"message {message.name} does not fit a {constants['FRAME_MAX_BYTES']}-byte frame")
    return ProtocolSpec(constants, enums, messages, protocol_hash(text), by_id)


#: The installed protocol definition.
SPEC = load_spec()
#: CRC32 of the normalised definition; the firmware reports it in ``identify_response``.
PROTOCOL_HASH = SPEC.hash
_C = SPEC.constants


def crc16(data):
    """CRC16-CCITT (poly 0x1021, init 0xffff, no reflection, no final xor) of ``data``."""
    return binascii.crc_hqx(bytes(data), 0xFFFF)


@dataclass(frozen=True)
class Frame:
    """A decoded, CRC-valid frame.

    Attributes
    ----------
    seq : int
        Sequence number.
    name : str
        Message name.
    fields : dict of str to int
        Field values.
    raw : bytes
        The frame's bytes.
    """

    seq: int
    name: str
    fields: dict
    raw: bytes

    def __getitem__(self, key):
        return self.fields[key]


@dataclass(frozen=True)
class FrameError:
    """A malformed frame the decoder skipped: ``reason`` is a ``result`` enum name, ``raw`` the bytes dropped."""

    reason: str
    raw: bytes


def encode_frame(name, seq, /, **fields):
    """Encode one message as a frame.

    Parameters
    ----------
    name : str
        Message name (see ``messages.txt``).
    seq : int
        Sequence number, 0..255.
    **fields : int
        Every field of the message, by name.

    Returns
    -------
    bytes
        The frame, SYNC to CRC.

    Raises
    ------
    ProtocolError
        If the message is unknown, a field is missing or unknown, or a value does not fit its field.
    """
    message = SPEC.message(name)
    if not 0 <= int(seq) <= 255:
        raise ProtocolError(f"sequence number {seq} outside 0..255")
    names = [f.name for f in message.fields]
    unknown = sorted(set(fields) - set(names))
    missing = [n for n in names if n not in fields]
    if unknown or missing:
        raise ProtocolError(f"message {name}: unknown fields {unknown}, missing fields {missing} (fields: {names})")
    values = []
    for f in message.fields:
        value = fields[f.name]
        if isinstance(value, str) and f.enum:
            if value not in SPEC.enums[f.enum]:
                raise ProtocolError(f"{name}.{f.name}: {value!r} is not a member of enum {f.enum}")
            value = SPEC.enums[f.enum][value]
        value = int(value)
        low, high = f.value_range
        if not low <= value <= high:
            raise ProtocolError(f"{name}.{f.name}={value} does not fit {f.fmt} ({low}..{high})")
        values.append(value)
    body = bytes([message.payload_size + _C["FRAME_HEADER_BYTES"] + _C["FRAME_CRC_BYTES"], int(seq), message.id])
    body += message.struct.pack(*values)
    return bytes([_C["FRAME_SYNC"]]) + body + struct.pack("<H", crc16(body))


def _check_frame(data):
    """Return the result-enum name of what is wrong with a complete candidate frame, or None."""
    if crc16(data[1:-2]) != struct.unpack("<H", data[-2:])[0]:
        return "bad_crc"
    message = SPEC.by_id.get(data[3])
    if message is None:
        return "unknown_message"
    if len(data) != message.payload_size + _C["FRAME_HEADER_BYTES"] + _C["FRAME_CRC_BYTES"]:
        return "bad_payload"
    return None


def _frame_from_bytes(data):
    message = SPEC.by_id[data[3]]
    values = message.struct.unpack(data[_C["FRAME_HEADER_BYTES"] : -_C["FRAME_CRC_BYTES"]])
    return Frame(data[2], message.name, dict(zip((f.name for f in message.fields), values)), bytes(data))


def decode_frame(data):
    """Decode exactly one frame.

    Parameters
    ----------
    data : bytes
        One complete frame.

    Returns
    -------
    Frame

    Raises
    ------
    ProtocolError
        Naming the problem (``bad_length``, ``oversized``, ``truncated``, ``bad_crc``, ...).
    """
    data = bytes(data)
    frames = FrameDecoder().feed(data)
    if len(frames) == 1 and isinstance(frames[0], Frame) and len(frames[0].raw) == len(data):
        return frames[0]
    decoder = FrameDecoder()
    events = decoder.feed(data) + decoder.finish()
    reasons = [e.reason for e in events if isinstance(e, FrameError)]
    raise ProtocolError(f"not exactly one valid frame ({', '.join(reasons) or 'trailing bytes'}): {data.hex(' ')}")


class FrameDecoder:
    """Incremental frame decoder that resynchronises after garbage and reports malformed frames.

    Bytes before a SYNC are skipped (counted in :attr:`skipped_bytes`). A candidate frame with a bad length,
    a bad CRC, an unknown id or a payload of the wrong size is reported as a :class:`FrameError` and decoding
    resumes at the next SYNC after its first byte, so a frame hidden inside a broken one is still found.

    The same algorithm runs in the firmware (``firmware/src/frame.c``).
    """

    def __init__(self):
        self._buffer = bytearray()
        #: Bytes skipped while hunting for a SYNC byte.
        self.skipped_bytes = 0

    def feed(self, data):
        """Add bytes; return the list of :class:`Frame` and :class:`FrameError` completed by them, in order."""
        self._buffer += bytes(data)
        events = []
        sync, min_len, max_len = _C["FRAME_SYNC"], _C["FRAME_MIN_BYTES"], _C["FRAME_MAX_BYTES"]
        buffer = self._buffer
        while buffer:
            start = buffer.find(sync)
            if start < 0:
                self.skipped_bytes += len(buffer)
                buffer.clear()
                break
            if start:
                self.skipped_bytes += start
                del buffer[:start]
            if len(buffer) < 2:
                break
            length = buffer[1]
            if length > max_len or length < min_len:
                events.append(FrameError("oversized" if length > max_len else "bad_length", bytes(buffer[:2])))
                del buffer[:1]
                continue
            if len(buffer) < length:
                break
            candidate = bytes(buffer[:length])
            reason = _check_frame(candidate)
            if reason == "bad_crc":
                events.append(FrameError(reason, candidate))
                del buffer[:1]
                continue
            del buffer[:length]
            events.append(FrameError(reason, candidate) if reason else _frame_from_bytes(candidate))
        return events

    def finish(self):
        """End of stream: report a pending partial frame as ``truncated`` (and forget it)."""
        events = []
        while self._buffer:
            pending = bytes(self._buffer)
            self._buffer.clear()
            events.append(FrameError("truncated", pending))
            events.extend(self.feed(pending[1:]))
        return events


def _format_fields(message, fields):
    parts = []
    for f in message.fields:
        value = fields[f.name]
        name = SPEC.enum_name(f.enum, value) if f.enum else None
        parts.append(f"{f.name}={name}({value})" if name else f"{f.name}={value}")
    return " ".join(parts)


def dump(data):
    """Readable text of a byte stream: one line per frame (or error), hex bytes then the decoded message.

    Parameters
    ----------
    data : bytes
        Any byte stream (host-to-firmware or firmware-to-host).

    Returns
    -------
    str
        Lines like ``7e 0e 00 08 00 00 08 00 00 00 08 00 c2 1d  seq=0 move_now x_positions_q8=524288 ...``.
    """
    decoder = FrameDecoder()
    events = decoder.feed(data) + decoder.finish()
    lines = []
    for event in events:
        hex_bytes = event.raw.hex(" ")
        if isinstance(event, Frame):
            message = SPEC.message(event.name)
            text = f"seq={event.seq} {event.name} {_format_fields(message, event.fields)}".rstrip()
        else:
            text = f"error {event.reason}"
        lines.append(f"{hex_bytes}  {text}")
    if decoder.skipped_bytes:
        lines.append(f"({decoder.skipped_bytes} bytes outside frames skipped)")
    return "\n".join(lines)


def _command_kind(command):
    kind = getattr(command, "kind", None) or type(command).__name__
    normalised = {"move_now": "move_now", "MoveNow": "move_now", "move_linear": "move_linear",
                  "MoveLinear": "move_linear"}.get(kind)
    if normalised is None:
        raise ProtocolError(f"unknown command {command!r}: expected a move_now or move_linear command")
    return normalised


def program_duration_ticks(commands):
    """Ticks the firmware spends executing ``commands``: 1 per ``move_now`` plus every ``duration_ticks``.

    The first command executes on tick 0 of the program; the reference at program tick ``n`` is the program's
    position at ``t = n`` ticks, and the last command ends on tick ``program_duration_ticks(commands) - 1``.

    Parameters
    ----------
    commands : sequence
        ``MoveNow`` / ``MoveLinear`` objects or look-alikes.
    """
    total = 0
    for command in commands:
        total += 1 if _command_kind(command) == "move_now" else int(command.duration_ticks)
    return total


def _move_linear_ticks(index, duration_ticks):
    """``duration_ticks`` of command ``index`` as an int in 1..MOVE_LINEAR_MAX_TICKS, else ProtocolError."""
    try:
        ticks = operator.index(duration_ticks)
    except TypeError:
        raise ProtocolError(f"command {index}: move_linear duration_ticks must be a whole number of ticks, got "
                            f"{duration_ticks!r}") from None
    if not 1 <= ticks <= MOVE_LINEAR_MAX_TICKS:
        raise ProtocolError(f"command {index}: move_linear duration_ticks {ticks} outside 1..2^31-1 "
                            f"({MOVE_LINEAR_MAX_TICKS}); the firmware refuses it")
    return ticks


def commands_to_frames(commands, *, first_seq=0):
    """Frames for a program's command list (``MoveNow`` / ``MoveLinear`` objects or look-alikes).

    Parameters
    ----------
    commands : sequence
        Objects with ``x_fixed``, ``y_fixed`` (Q.8 positions) and, for linear moves, ``duration_ticks``
        (a whole number in 1..``MOVE_LINEAR_MAX_TICKS`` = 2^31-1); the kind is read from a ``kind`` attribute
        (``"move_now"`` / ``"move_linear"``) or the class name.
    first_seq : int, optional
        Sequence number of the first frame; later frames count up modulo 256.

    Returns
    -------
    list of bytes
        One frame per command.

    Raises
    ------
    ProtocolError
        An unknown command kind, a ``move_linear`` duration outside 1..2^31-1 or not whole, or a field that
        does not fit the wire format.
    """
    frames = []
    for index, command in enumerate(commands):
        seq = (first_seq + index) & 0xFF
        kind = _command_kind(command)
        fields = {"x_positions_q8": command.x_fixed, "y_positions_q8": command.y_fixed}
        if kind == "move_linear":
            fields["duration_ticks"] = _move_linear_ticks(index, command.duration_ticks)
            frames.append(encode_frame("move_linear", seq, **fields))
        else:
            frames.append(encode_frame("move_now", seq, **fields))
    return frames


def program_frames(commands, *, first_seq=0, trigger_delay_ticks=0, trigger_ticks=0):
    """Frames that load a program and start it: :func:`commands_to_frames` followed by one ``start``.

    Parameters
    ----------
    commands : sequence
        As for :func:`commands_to_frames`; at most ``QUEUE_CAPACITY`` commands (the queue is not streamed).
    first_seq : int, optional
        Sequence number of the first frame.
    trigger_delay_ticks : int, optional
        Program tick on which the exposure trigger asserts (0: with the first command, as in the paper).
    trigger_ticks : int, optional
        Ticks the trigger stays asserted; 0 keeps it asserted until the program ends.

    Returns
    -------
    list of bytes
    """
    if len(commands) > _C["QUEUE_CAPACITY"]:
        raise ProtocolError(
            f"program has {len(commands)} commands; the firmware queue holds {_C['QUEUE_CAPACITY']}"
        )
    frames = commands_to_frames(commands, first_seq=first_seq)
    frames.append(encode_frame("start", (first_seq + len(frames)) & 0xFF, trigger_delay_ticks=trigger_delay_ticks,
                               trigger_ticks=trigger_ticks))
    return frames


class FrameEncoder:
    """Host-side sender state: numbers host-to-firmware frames consecutively (the firmware requires it).

    Parameters
    ----------
    first_seq : int, optional
        Sequence number of the next frame (0..255).

    Examples
    --------
    >>> encoder = FrameEncoder()
    >>> hello = encoder.frame("identify")
    >>> beat = encoder.frame("heartbeat")
    >>> encoder.next_seq
    2
    """

    def __init__(self, first_seq=0):
        if not 0 <= int(first_seq) <= 255:
            raise ProtocolError(f"sequence number {first_seq} outside 0..255")
        #: Sequence number the next frame will carry.
        self.next_seq = int(first_seq)

    def frame(self, name, /, **fields):
        """Encode ``name`` with the next sequence number (see :func:`encode_frame`) and advance it."""
        data = encode_frame(name, self.next_seq, **fields)
        self.next_seq = (self.next_seq + 1) & 0xFF
        return data

    def program(self, commands, *, trigger_delay_ticks=0, trigger_ticks=0):
        """The frames of :func:`program_frames`, numbered from :attr:`next_seq`, which advances past them."""
        frames = program_frames(commands, first_seq=self.next_seq, trigger_delay_ticks=trigger_delay_ticks,
                                trigger_ticks=trigger_ticks)
        self.next_seq = (self.next_seq + len(frames)) & 0xFF
        return frames
