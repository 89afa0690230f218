"""Stored programs: the messages that write a program into the controller's non-volatile store, and its layout.

A stored program runs with no host: the controller runs its *preamble* (the move to the start and the settling
hold, everything before the exposure) when it is armed, then waits at the start; an edge at its trigger input
(the camera's hot-shoe X-sync or exposure-active output) starts the rest on the tick that sees it. The layout
(``firmware/include/lensfw/store.h``) is read here independently of the firmware, with :mod:`zlib`'s CRC-32,
so that a test can check that both agree.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

from lensmotion import protocol

__all__ = ["StoreError", "StoredProgram", "EDGES", "RECORD_BYTES", "RECORDS_OFFSET", "store_messages",
           "stored_start_offset_ticks", "records_crc32", "parse_store_image"]

#: Trigger-input edges, as the protocol's ``edge`` enum names them (a hot shoe closes to ground: ``falling``).
EDGES = ("rising", "falling")
MAGIC = 0x5053464C
FORMAT = 1
HEADER_BYTES = 44
RECORDS_OFFSET = 64
RECORD_BYTES = 12
_HEADER = struct.Struct("<IBBBBIIIIIIBBxx")
_RECORD = struct.Struct("<iiI")


class StoreError(ValueError):
    """A program that cannot be stored as asked, or a store image that does not hold a valid program."""


@dataclass(frozen=True)
class StoredProgram:
    """What a store image holds.

    Attributes
    ----------
    moves : list of (int, int, int)
        ``(x_positions_q8, y_positions_q8, duration_ticks)`` records (1 tick: a jump).
    preamble_moves : int
        Moves run on arming, before the edge.
    crc32 : int
        CRC-32 of the records.
    trigger_delay_ticks, trigger_ticks : int
        The trigger output's window, in ticks from the edge.
    input_edge : str
        ``"rising"`` or ``"falling"``.
    input_delay_ticks : int
        Ticks from the edge to the first move after the preamble.
    arm_at_boot : bool
    """

    moves: list
    preamble_moves: int
    crc32: int
    trigger_delay_ticks: int
    trigger_ticks: int
    input_edge: str
    input_delay_ticks: int
    arm_at_boot: bool


def records_crc32(moves):
    """CRC-32 (IEEE 802.3, as :func:`zlib.crc32`) of store records.

    Parameters
    ----------
    moves : iterable of (int, int, int)
        ``(x_positions_q8, y_positions_q8, duration_ticks)``.

    Returns
    -------
    int
    """
    crc = 0
    for record in moves:
        crc = zlib.crc32(_RECORD.pack(*record), crc)
    return crc


def _check_edge(input_edge):
    if input_edge not in EDGES:
        raise StoreError(f"input_edge must be 'rising' or 'falling', got {input_edge!r}")
    return protocol.SPEC.enums["edge"][input_edge]


def store_messages(messages, *, input_edge="falling", input_delay_ticks=0, arm_at_boot=True):
    """The messages that store a program: ``store_begin``, one ``store_move`` a move, ``store_commit``.

    Parameters
    ----------
    messages : list of lensmotion.protocol.Message
        The program as the host would stream it (``MotionProgram.to_messages()``): moves, then ``start``. The
        moves up to the exposure start are the preamble; a move across the exposure start is stored as two, split
        where its reference is on that tick.
    input_edge : {'falling', 'rising'}, optional
        The trigger-input edge that starts it (default ``falling``: a hot shoe's contact closing to ground).
    input_delay_ticks : int, optional
        Ticks from the edge to the exposure's first move (default 0).
    arm_at_boot : bool, optional
        Arm the program at every power-on (default True: a rig with no host).

    Returns
    -------
    list of lensmotion.protocol.Message

    Raises
    ------
    StoreError
        The program ends before its exposure start, or a bad edge or delay.
    """
    moves, start = list(messages[:-1]), messages[-1]
    if start.name != "start" or not moves:
        raise StoreError("a program to store is moves followed by one start (MotionProgram.to_messages())")
    edge = _check_edge(input_edge)
    if not (isinstance(input_delay_ticks, int) and 0 <= input_delay_ticks <= 0xFFFFFFFF):
        raise StoreError(f"input_delay_ticks must be a whole number of ticks >= 0, got {input_delay_ticks!r}")
    exposure_start_tick = start["trigger_delay_ticks"]
    # The preamble is the moves up to the exposure start: the reference on program tick n is the program at
    # t = n ticks, so the preamble's moves last exposure_start_tick + 1 ticks (the move_now is tick 0). A move
    # across that tick is split there, at the reference the firmware would have reached on it.
    records = []
    preamble = None
    elapsed = 0
    previous = None
    for message in moves:
        target = (message["x_positions_q8"], message["y_positions_q8"])
        ticks = message["duration_ticks"] if message.name == "move_linear" else 1
        if preamble is None and elapsed < exposure_start_tick + 1 < elapsed + ticks and previous is not None:
            first = exposure_start_tick + 1 - elapsed
            middle = tuple(p + (t - p) * first // ticks for p, t in zip(previous, target))
            records.append((*middle, first))
            preamble = len(records)
            records.append((*target, ticks - first))
        else:
            records.append((*target, ticks))
        elapsed += ticks
        previous = target
        if preamble is None and elapsed == exposure_start_tick + 1:
            preamble = len(records)
    if preamble is None:
        raise StoreError(f"the program ends before its exposure start (program tick {exposure_start_tick})")
    out = [protocol.Message("store_begin", moves=len(records), preamble_moves=preamble, trigger_delay_ticks=0,
                            trigger_ticks=start["trigger_ticks"], input_edge=edge,
                            input_delay_ticks=input_delay_ticks, arm_at_boot=int(bool(arm_at_boot)))]
    out += [protocol.Message("store_move", x_positions_q8=x, y_positions_q8=y, duration_ticks=d) for x, y, d in records]
    out.append(protocol.Message("store_commit", crc32=records_crc32(records)))
    return out


def stored_start_offset_ticks(messages):
    """Program tick of a stored run's first tick after the edge (the tick after the exposure start).

    Parameters
    ----------
    messages : list of lensmotion.protocol.Message
        The program's ``to_messages()``.

    Returns
    -------
    int
    """
    return messages[-1]["trigger_delay_ticks"] + 1


def parse_store_image(image):
    """Read a store image (as the controller's flash holds it) without the firmware.

    Parameters
    ----------
    image : bytes-like
        The store's bytes.

    Returns
    -------
    StoredProgram

    Raises
    ------
    StoreError
        Erased, interrupted, corrupt, or not a store image; the message says which check failed.
    """
    image = bytes(image)
    if len(image) < RECORDS_OFFSET:
        raise StoreError(f"a store image has at least {RECORDS_OFFSET} bytes, got {len(image)}")
    if image[:4] == b"\xff\xff\xff\xff":
        raise StoreError("the store is erased: no program stored (or an upload that never committed)")
    (magic, fmt, fmt_hi, header_bytes, header_hi, moves, preamble, crc, trigger_delay, trigger_ticks, input_delay,
     edge, arm) = _HEADER.unpack_from(image, 0)
    (header_crc,) = struct.unpack_from("<I", image, HEADER_BYTES - 4)
    if magic != MAGIC or fmt != FORMAT or fmt_hi or header_bytes != HEADER_BYTES or header_hi:
        raise StoreError("not a lensmotion program store (magic or format differ)")
    if header_crc != zlib.crc32(image[:HEADER_BYTES - 4]):
        raise StoreError("the store's header is corrupt (header CRC-32 differs)")
    capacity = (len(image) - RECORDS_OFFSET) // RECORD_BYTES
    if not 1 <= moves <= capacity or preamble > moves or edge > 1 or arm > 1:
        raise StoreError(f"the store's header is inconsistent ({moves} moves of {capacity}, preamble {preamble})")
    records = [_RECORD.unpack_from(image, RECORDS_OFFSET + index * RECORD_BYTES) for index in range(moves)]
    if records_crc32(records) != crc:
        raise StoreError("the stored moves are corrupt (their CRC-32 differs from the header's)")
    return StoredProgram(moves=records, preamble_moves=preamble, crc32=crc, trigger_delay_ticks=trigger_delay,
                         trigger_ticks=trigger_ticks, input_edge=EDGES[edge], input_delay_ticks=input_delay,
                         arm_at_boot=bool(arm))

