"""The lens-controller serial protocol: reads ``messages.txt``, encodes and decodes frames, dumps byte streams.

The protocol is defined once, in ``protocol/messages.txt`` (installed as package data next to this module).
This module parses that file and is pure Python: it needs no native library.

Frame layout (all multi-byte values little-endian)::

    byte 0      SYNC (0x7e)
    byte 1      LEN: total frame length in bytes, 8..64, SYNC and CRC included
    byte 2      SEQ: sequence number (uint8, wraps)
    byte 3      ID: message id
    bytes 4..   payload: the message's fields, packed, fixed width
    last 4      CRC-32 (IEEE 802.3, zlib's: reflected poly 0xedb88320, init and xor-out 0xffffffff) of bytes
                1..LEN-5, low byte first

Host-to-firmware frames are acknowledged (``ack``) or refused (``nak``); see ``docs/protocol.md``.
"""

from __future__ import annotations

import importlib.resources
import functools
import operator
import re
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

__all__ = [
    "FIELD_FORMATS",
    "MOVE_LINEAR_MAX_TICKS",
    "FieldDef",
    "MessageDef",
    "ProtocolSpec",
    "Message",
    "Frame",
    "FrameError",
    "FrameDecoder",
    "Encoder",
    "ProtocolError",
    "load_spec",
    "spec_path",
    "normalise_spec_text",
    "protocol_hash",
    "frame_crc",
    "SPEC",
    "PROTOCOL_HASH",
    "encode_frame",
    "decode_frame",
    "dump",
    "moves_duration_ticks",
    "check_program",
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
#: ``bad_argument``). :func:`check_program` refuses durations outside 1..this before anything is sent.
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
    """One message: id, direction (``"h2f"`` host to firmware or ``"f2h"``), name, fields in wire order, and
    what it means (the ``#:`` comment above its line, which is not part of the protocol hash)."""

    id: int
    direction: str
    name: str
    fields: tuple[FieldDef, ...]
    doc: str = field(default="", compare=False)

    @functools.cached_property
    def struct(self):
        """A :class:`struct.Struct` packing the payload."""
        return struct.Struct("<" + "".join(f.struct_code for f in self.fields))

    @functools.cached_property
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

    def enum_label(self, enum, value):
        """Name of ``value`` in enum ``enum``, or ``unknown(value)`` for a code the definition does not know."""
        name = self.enum_name(enum, value)
        return name if name is not None else f"unknown({value})"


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


def _message_docs(text):
    """``{message name: text}`` of the ``#:`` comment lines right above ``msg`` lines."""
    docs, pending = {}, []
    for raw in text.splitlines():
        line = raw.strip()
        if line.startswith("#:"):
            pending.append(line[2:].strip())
            continue
        words = line.split()
        if len(words) >= 4 and words[0] == "msg" and pending:
            docs[words[3]] = " ".join(pending)
        pending = []
    return docs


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
        text = Path(path if path is not None else spec_path()).read_text(encoding="utf-8")
    docs = _message_docs(text)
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
            message = MessageDef(msg_id, words[2], name, tuple(fields), docs.get(name, ""))
            messages[name] = message
            by_id[msg_id] = message
        else:
            raise ProtocolError(f"{where}: unknown item {kind!r} (const, enum or msg)")
    required = ("FRAME_SYNC", "FRAME_MIN_BYTES", "FRAME_MAX_BYTES", "FRAME_HEADER_BYTES", "FRAME_CRC_BYTES")
    missing = [name for name in required if name not in constants]
    if missing:
        raise ProtocolError(f"protocol definition lacks constants {missing}")
    overhead = constants["FRAME_HEADER_BYTES"] + constants["FRAME_CRC_BYTES"]
    if constants["FRAME_CRC_BYTES"] != 4 or constants["FRAME_MIN_BYTES"] != overhead:
        raise ProtocolError("this host checks frames with a 4-byte CRC-32 (FRAME_CRC_BYTES 4, FRAME_MIN_BYTES = "
                            "FRAME_HEADER_BYTES + 4)")
    for message in messages.values():
        if message.payload_size + overhead > constants["FRAME_MAX_BYTES"]:
            raise ProtocolError(f"message {message.name} does not fit a {constants['FRAME_MAX_BYTES']}-byte frame")
    return ProtocolSpec(constants, enums, messages, protocol_hash(text), by_id)


#: The installed protocol definition.
SPEC = load_spec()
#: CRC32 of the normalised definition; the firmware reports it in ``identify_response``.
PROTOCOL_HASH = SPEC.hash
_C = SPEC.constants


def frame_crc(data):
    """The frame check: CRC-32 (IEEE 802.3, as :func:`zlib.crc32`) of ``data`` (a frame's bytes 1..LEN-5).

    A CRC-32 rather than a CRC-16: on a line with a few percent of its bytes damaged, and a host writing many
    copies of each frame, a CRC-16 lets about one damaged candidate frame in 65 536 through, several a run.

    Parameters
    ----------
    data : bytes-like
        The bytes to check.

    Returns
    -------
    int
        The CRC (0..2**32 - 1), sent low byte first after them.
    """
    return zlib.crc32(bytes(data))


def _field_value(message, field_def, value):
    """``value`` as the int the wire carries for ``field_def``, or ProtocolError naming the field."""
    if isinstance(value, str) and field_def.enum:
        if value not in SPEC.enums[field_def.enum]:
            raise ProtocolError(f"{message}.{field_def.name}: {value!r} is not a member of enum {field_def.enum}")
        return SPEC.enums[field_def.enum][value]
    try:
        number = operator.index(value)
    except TypeError:
        raise ProtocolError(f"{message}.{field_def.name} must be a whole number, got {value!r}") from None
    low, high = field_def.value_range
    if not low <= number <= high:
        raise ProtocolError(f"{message}.{field_def.name}={number} does not fit {field_def.fmt} ({low}..{high})")
    return number


class Message:
    """One protocol message: a name of ``messages.txt`` and every one of its fields, checked and typed.

    Parameters
    ----------
    name : str
        Message name.
    **fields : int or str
        Every field of the message, in firmware units (enum fields also take a member name).

    Raises
    ------
    ProtocolError
        An unknown message, a missing or unknown field, or a value that does not fit its field. (What the
        firmware would refuse although it fits the wire, a ``move_linear`` of 0 ticks say, is
        :func:`check_program`'s concern.)

    Examples
    --------
    >>> Message("move_linear", x_positions_q8=524288, y_positions_q8=524288, duration_ticks=30).frame(7)[:4].hex()
    '7e120709'
    """

    __slots__ = ("name", "fields", "definition")

    def __init__(self, name, /, **fields):
        definition = SPEC.message(name)
        names = [f.name for f in definition.fields]
        unknown = sorted(set(fields) - set(names))
        missing = [n for n in names if n not in fields]
        if unknown or missing:
            raise ProtocolError(f"message {name}: unknown fields {unknown}, missing fields {missing} (fields: {names})")
        values = {f.name: _field_value(name, f, fields[f.name]) for f in definition.fields}
        object.__setattr__(self, "name", name)
        object.__setattr__(self, "fields", values)
        object.__setattr__(self, "definition", definition)

    def __setattr__(self, key, value):
        raise AttributeError("a Message is immutable")

    def __getitem__(self, key):
        return self.fields[key]

    def __eq__(self, other):
        return isinstance(other, Message) and (self.name, self.fields) == (other.name, other.fields)

    def __hash__(self):
        return hash((self.name, tuple(self.fields.items())))

    def __repr__(self):
        return f"Message({self.name!r}, {', '.join(f'{k}={v}' for k, v in self.fields.items())})"

    def __str__(self):
        return f"{self.name} {_format_fields(self.definition, self.fields)}".rstrip()

    @property
    def id(self):
        """The message id byte."""
        return self.definition.id

    def payload(self):
        """The payload bytes (fields little-endian, in wire order)."""
        return self.definition.struct.pack(*(self.fields[f.name] for f in self.definition.fields))

    def frame(self, seq):
        """The whole frame, SYNC to CRC, with sequence number ``seq`` (0..255)."""
        if not 0 <= int(seq) <= 255:
            raise ProtocolError(f"sequence number {seq} outside 0..255")
        body = bytes([self.definition.payload_size + _C["FRAME_HEADER_BYTES"] + _C["FRAME_CRC_BYTES"], int(seq),
                      self.id]) + self.payload()
        return bytes([_C["FRAME_SYNC"]]) + body + struct.pack("<I", frame_crc(body))


class Frame:
    """A decoded, CRC-valid frame: its sequence number, the :class:`Message` it carries and its bytes.

    ``frame.name``, ``frame.fields`` and ``frame["field"]`` read the message.
    """

    __slots__ = ("seq", "message", "raw")

    def __init__(self, seq, message, raw):
        self.seq = seq
        self.message = message
        self.raw = raw

    @property
    def name(self):
        """The message name."""
        return self.message.name

    @property
    def fields(self):
        """The message's fields."""
        return self.message.fields

    def __getitem__(self, key):
        return self.message.fields[key]

    def __repr__(self):
        return f"Frame(seq={self.seq}, {self.message!r})"


@dataclass(frozen=True)
class FrameError:
    """A malformed frame the decoder skipped: ``reason`` is a ``result`` enum name, ``raw`` the bytes dropped."""

    reason: str
    raw: bytes


class Encoder:
    """The host's sender: numbers host-to-firmware frames consecutively, as the firmware requires.

    The one sequence counter of a connection (:class:`lensmotion.link.Link`, the in-process
    :class:`lensmotion.hil.HilSession`, ``lensmotion device dump``).

    Parameters
    ----------
    first_seq : int, optional
        Sequence number of the next frame (0..255).

    Examples
    --------
    >>> encoder = Encoder()
    >>> hello = encoder.encode(Message("identify"))
    >>> encoder.next_seq
    1
    """

    def __init__(self, first_seq=0):
        if not 0 <= int(first_seq) <= 255:
            raise ProtocolError(f"sequence number {first_seq} outside 0..255")
        #: Sequence number the next frame will carry.
        self.next_seq = int(first_seq)

    def encode(self, message):
        """The frame of ``message`` (a :class:`Message`) with the next sequence number, which then advances."""
        if not isinstance(message, Message):
            raise TypeError(f"expected a protocol.Message, got {type(message).__name__}")
        data = message.frame(self.next_seq)
        self.next_seq = (self.next_seq + 1) & 0xFF
        return data


def encode_frame(name, seq, /, **fields):
    """Encode one message as a frame: ``Message(name, **fields).frame(seq)``.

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
    """
    return Message(name, **fields).frame(seq)


def _check_frame(data):
    """Return the result-enum name of what is wrong with a complete candidate frame, or None."""
    if frame_crc(data[1:-4]) != struct.unpack("<I", data[-4:])[0]:
        return "bad_crc"
    message = SPEC.by_id.get(data[3])
    if message is None:
        return "unknown_message"
    if len(data) != message.payload_size + _C["FRAME_HEADER_BYTES"] + _C["FRAME_CRC_BYTES"]:
        return "bad_payload"
    return None


def _frame_from_bytes(data):
    definition = SPEC.by_id[data[3]]
    values = definition.struct.unpack(data[_C["FRAME_HEADER_BYTES"] : -_C["FRAME_CRC_BYTES"]])
    message = object.__new__(Message)
    object.__setattr__(message, "name", definition.name)
    object.__setattr__(message, "fields", dict(zip((f.name for f in definition.fields), values)))
    object.__setattr__(message, "definition", definition)
    return Frame(data[2], message, bytes(data))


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

    def feed(self, data, ends=None):
        """Add bytes; return the list of :class:`Frame` and :class:`FrameError` completed by them, in order.

        Parameters
        ----------
        data : bytes-like
            The next bytes of the stream.
        ends : list, optional
            If given, for each event the offset in ``data`` just after its last byte is appended (the bytes
            before it complete the event), so a caller can tell which of its reads each event came from.

        Returns
        -------
        list of Frame or FrameError
        """
        carried = len(self._buffer)
        buffer = bytes(self._buffer) + bytes(data)
        events = []
        sync, min_len, max_len = _C["FRAME_SYNC"], _C["FRAME_MIN_BYTES"], _C["FRAME_MAX_BYTES"]
        end = len(buffer)
        position = 0  # the bytes before it are used up (one pass over the buffer, no deleting from its front)
        while position < end:
            start = buffer.find(sync, position)
            if start < 0:
                self.skipped_bytes += end - position
                position = end
                break
            self.skipped_bytes += start - position
            position = start
            if end - position < 2:
                break
            length = buffer[position + 1]
            if length > max_len or length < min_len:
                events.append(FrameError("oversized" if length > max_len else "bad_length",
                                         buffer[position:position + 2]))
                if ends is not None:
                    ends.append(position + 2 - carried)
                position += 1
                continue
            if end - position < length:
                break
            candidate = buffer[position:position + length]
            reason = _check_frame(candidate)
            if reason == "bad_crc":
                events.append(FrameError(reason, candidate))
                if ends is not None:
                    ends.append(position + length - carried)
                position += 1
                continue
            position += length
            events.append(FrameError(reason, candidate) if reason else _frame_from_bytes(candidate))
            if ends is not None:
                ends.append(position - carried)
        self._buffer = bytearray(buffer[position:])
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


def _format_fields(definition, fields):
    parts = []
    for f in definition.fields:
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
            text = f"seq={event.seq} {event.message}"
        else:
            text = f"error {event.reason}"
        lines.append(f"{hex_bytes}  {text}")
    if decoder.skipped_bytes:
        lines.append(f"({decoder.skipped_bytes} bytes outside frames skipped)")
    return "\n".join(lines)


def moves_duration_ticks(messages):
    """Ticks the firmware spends executing the moves among ``messages``: 1 per ``move_now``, each ``duration_ticks``.

    The first move executes on tick 0 of the program; the reference at program tick ``n`` is the program's
    position at ``t = n`` ticks, and the last move ends on tick ``moves_duration_ticks(messages) - 1``.

    Parameters
    ----------
    messages : iterable of Message
        A program's messages (other messages, ``start`` for one, take no program time).

    Returns
    -------
    int
    """
    total = 0
    for message in messages:
        if message.name == "move_now":
            total += 1
        elif message.name == "move_linear":
            total += message["duration_ticks"]
    return total


def check_program(messages, capacity=None):
    """Raise ProtocolError for a program the firmware would refuse: a ``move_linear`` duration outside
    1..:data:`MOVE_LINEAR_MAX_TICKS`, or more moves than its queue holds.

    Parameters
    ----------
    messages : iterable of Message
        The program's messages (moves, and the ``start``).
    capacity : int, optional
        The controller's queue size (it reports it in ``identify_response``; the host library's
        ``Firmware.limits()``); default None: not checked.
    """
    moves = 0
    for index, message in enumerate(messages):
        if message.name == "move_linear":
            ticks = message["duration_ticks"]
            if not 1 <= ticks <= MOVE_LINEAR_MAX_TICKS:
                raise ProtocolError(f"message {index}: move_linear duration_ticks {ticks} outside 1..2^31-1 "
                                    f"({MOVE_LINEAR_MAX_TICKS}); the firmware refuses it")
        moves += message.name in ("move_now", "move_linear")
    if capacity is not None and moves > capacity:
        raise ProtocolError(f"program has {moves} commands; the firmware queue holds {capacity}")
