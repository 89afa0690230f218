"""Reliable acknowledged transport to the lens controller: sequence numbers, ack timeouts, retransmission.

The firmware acknowledges every host-to-firmware frame by its sequence number (``ack``: executed, with the
command's result) or refuses it (``nak``: not executed). It executes a frame only if its sequence number is
one more than the last one it acknowledged, and answers a repeat of the last acknowledged number with the same
``ack`` again without executing it again (``firmware/src/lensfw.c``, ``handle_frame``). ``identify`` is the
exception: always executed, it (re)starts the numbering at its own sequence number.

:class:`Link` builds stop-and-wait reliability on that: one frame outstanding at a time; the frame is written
again, unchanged, when its ``ack`` does not arrive within ``ack_timeout_s`` or a framing ``nak`` (bad CRC,
truncated, bad length) names its sequence number. Because the serial line keeps byte order, a stale copy
always reaches the firmware before the next frame, so with the firmware's duplicate rule a command is executed
exactly once however many copies are sent, lost or corrupted. Firmware-to-host frames other than acks and
naks are queued in :attr:`Link.inbox` for the caller.
"""

from __future__ import annotations

import collections
import time
from dataclasses import asdict, dataclass

from lensmotion import protocol

__all__ = [
    "LinkError",
    "LinkTimeoutError",
    "LinkRefusedError",
    "LinkStats",
    "Link",
    "RETRANSMIT_ERRORS",
    "DEFAULT_BAUDRATE",
]

#: Line speed of the controller's UART (the Cortex-M port's ``UART_BAUD``, checked by a test): the default of
#: every command and class that opens a serial port. A pseudo-terminal ignores it.
DEFAULT_BAUDRATE = 500_000

#: ``nak`` errors that mean "the frame arrived damaged": the host sends it again.
RETRANSMIT_ERRORS = frozenset({"bad_crc", "truncated", "bad_length", "oversized"})


class LinkError(RuntimeError):
    """The link to the controller failed (no answer, protocol desynchronised, or a closed port)."""


class LinkTimeoutError(LinkError):
    """A frame was sent ``max_attempts`` times without an ``ack``."""


class LinkRefusedError(LinkError):
    """The firmware refused a well-formed frame with a ``nak`` that retransmission cannot fix."""

    def __init__(self, message, error):
        super().__init__(message)
        #: The ``result`` enum name of the refusal (``unknown_message``, ``bad_payload``, ``out_of_order``).
        self.error = error


@dataclass
class LinkStats:
    """Counters of one link.

    Attributes
    ----------
    frames_sent : int
        Distinct host frames sent (each counted once however often it was written).
    bytes_written : int
        Bytes written to the port, retransmissions included.
    retransmissions : int
        Extra copies written (after an ack timeout or a framing nak).
    ack_timeouts : int
        Waits for an ack that ran out.
    naks : int
        ``nak`` frames received (for any sequence number: framing naks of damaged frames included).
    stale_replies : int
        Acks and naks for a sequence number other than the one awaited (answers to extra copies).
    frames_received : int
        Valid firmware frames decoded.
    frame_errors : int
        Malformed firmware frames (bad CRC, length, ...) the decoder dropped.
    skipped_bytes : int
        Received bytes outside any frame.
    frames_lost : int
        Firmware frames missing from its sequence numbering (lost or damaged on the way), counted after the
        first frame seen.
    """

    frames_sent: int = 0
    bytes_written: int = 0
    retransmissions: int = 0
    ack_timeouts: int = 0
    naks: int = 0
    stale_replies: int = 0
    frames_received: int = 0
    frame_errors: int = 0
    skipped_bytes: int = 0
    frames_lost: int = 0

    def to_dict(self):
        """The counters as a plain dict."""
        return asdict(self)


def _result_name(value):
    return protocol.SPEC.enum_label("result", value)


class Link:
    """Stop-and-wait reliable transport over a serial port.

    Parameters
    ----------
    port : serial.Serial or look-alike
        An open port with ``read(size)`` (returning within the port's own short timeout), ``write(data)``,
        ``in_waiting`` and ``reset_input_buffer()``, as ``serial.serial_for_url`` returns.
    ack_timeout_s : float, optional
        How long to wait for an ack before sending the frame again (default 0.05 s). It must exceed the round
        trip: the firmware answers within one 1 ms tick, plus the line's latency both ways.
    max_attempts : int, optional
        Copies of one frame sent before giving up with :class:`LinkTimeoutError` (default 40) ...
    give_up_s : float, optional
        ... and at least this long since the first copy (default 1 s), so that a short ack timeout does not
        make the link give up during a brief stall of the other side.
    first_seq : int, optional
        Sequence number of the first frame (0..255); :meth:`identify` restarts the numbering anyway.
    clock : callable, optional
        Monotonic clock in seconds (default :func:`time.monotonic`).

    Attributes
    ----------
    inbox : collections.deque of protocol.Frame
        Firmware frames other than ``ack``/``nak`` (telemetry, status, program_done, fault_report,
        identify_response), oldest first; the caller pops them.
    stats : LinkStats
    """

    def __init__(self, port, *, ack_timeout_s=0.05, max_attempts=40, give_up_s=1.0, first_seq=0,
                 clock=time.monotonic):
        if not ack_timeout_s > 0:
            raise ValueError(f"ack_timeout_s must be positive, got {ack_timeout_s!r}")
        if int(max_attempts) < 1:
            raise ValueError(f"max_attempts must be at least 1, got {max_attempts!r}")
        if not 0 <= int(first_seq) <= 255:
            raise ValueError(f"first_seq must be 0..255, got {first_seq!r}")
        self.port = port
        self.ack_timeout_s = float(ack_timeout_s)
        self.max_attempts = int(max_attempts)
        self.give_up_s = max(0.0, float(give_up_s))
        self.clock = clock
        self.inbox = collections.deque()
        self.stats = LinkStats()
        self._encoder = protocol.Encoder(first_seq)
        self._decoder = protocol.FrameDecoder()
        self._replies = {}
        self._last_rx_seq = None

    @property
    def next_seq(self):
        """Sequence number the next frame will carry."""
        return self._encoder.next_seq

    # ------------------------------------------------------------------ receiving
    def _write(self, data):
        try:
            self.port.write(data)
        except OSError as error:
            raise LinkError(f"cannot write to the port: {error}") from error
        self.stats.bytes_written += len(data)

    def _read_available(self):
        try:
            waiting = self.port.in_waiting
            data = self.port.read(waiting if waiting else 1)
            if data and self.port.in_waiting:
                data += self.port.read(self.port.in_waiting)
        except OSError as error:
            raise LinkError(f"cannot read from the port: {error}") from error
        return data

    def _dispatch(self, events):
        for event in events:
            if isinstance(event, protocol.FrameError):
                self.stats.frame_errors += 1
                continue
            self.stats.frames_received += 1
            if self._last_rx_seq is not None:
                self.stats.frames_lost += (event.seq - self._last_rx_seq - 1) & 0xFF
            self._last_rx_seq = event.seq
            if event.name in ("ack", "nak"):
                self._replies.setdefault(event["seq"], []).append(event)
                if event.name == "nak":
                    self.stats.naks += 1
            else:
                self.inbox.append(event)
        self.stats.skipped_bytes = self._decoder.skipped_bytes

    def pump(self, timeout_s=0.0):
        """Read what has arrived (waiting up to ``timeout_s`` for the first byte) and decode it.

        Parameters
        ----------
        timeout_s : float, optional
            Longest wait for the first byte (s; default 0: only what is there).

        Returns
        -------
        int
            Number of bytes read.
        """
        deadline = self.clock() + max(0.0, float(timeout_s))
        total = 0
        while True:
            data = self._read_available()
            if data:
                total += len(data)
                self._dispatch(self._decoder.feed(data))
                if not self.port.in_waiting:
                    return total
            elif self.clock() >= deadline:
                return total

    def flush_partial(self):
        """Give up on a partially received frame (the line went quiet), as the firmware does after its RX timeout."""
        self._dispatch(self._decoder.finish())

    def discard_input(self):
        """Drop everything received and not yet read: bytes in the port, the decoder and :attr:`inbox`."""
        try:
            self.port.reset_input_buffer()
        except OSError as error:
            raise LinkError(f"cannot flush the port: {error}") from error
        self._decoder = protocol.FrameDecoder()
        self.inbox.clear()
        self._replies.clear()
        self._last_rx_seq = None

    # ------------------------------------------------------------------ sending
    def _take_reply(self, seq):
        """The first ack/nak for ``seq`` received so far (others for other numbers are counted stale)."""
        for other in [s for s in self._replies if s != seq]:
            self.stats.stale_replies += len(self._replies.pop(other))
        replies = self._replies.get(seq)
        if not replies:
            return None
        reply = replies.pop(0)
        if not replies:
            del self._replies[seq]
        return reply

    def _exchange(self, frame, seq, name, done=None):
        """Send ``frame`` until an ack for ``seq`` arrives (and ``done()`` holds); return the ack."""
        self.stats.frames_sent += 1
        ack = None
        first_copy = self.clock()
        attempt = 0
        while attempt < self.max_attempts or self.clock() - first_copy < self.give_up_s:
            if attempt:
                self.stats.retransmissions += 1
            self._write(frame)
            deadline = self.clock() + self.ack_timeout_s
            resend = False
            while not resend:
                remaining = deadline - self.clock()
                if remaining <= 0:
                    break
                self.pump(min(remaining, 0.002))
                while ack is None:
                    reply = self._take_reply(seq)
                    if reply is None:
                        break
                    if reply.name == "ack":
                        ack = reply
                        break
                    error = _result_name(reply["error"])
                    if error in RETRANSMIT_ERRORS:
                        resend = True
                        break
                    if error == "out_of_order":
                        raise LinkRefusedError(
                            f"{name} (sequence {seq}) refused as out of order: the firmware expects sequence "
                            f"{reply['expected_seq']} (another host talked to it; reconnect to resynchronise)",
                            error,
                        )
                    raise LinkRefusedError(f"the firmware refused {name} (sequence {seq}): {error}", error)
                if ack is not None and (done is None or done()):
                    return ack
            if not resend:
                self.stats.ack_timeouts += 1
                self.flush_partial()
            if ack is not None:
                ack = None
            attempt += 1
        raise LinkTimeoutError(
            f"no acknowledgement for {name} (sequence {seq}) after {attempt} attempts "
            f"{self.ack_timeout_s * 1e3:g} ms apart: is the controller connected and powered?"
        )

    def request(self, message, /, **fields):
        """Send one host message reliably and return the firmware's result for it.

        Parameters
        ----------
        message : lensmotion.protocol.Message or str
            A host-to-firmware message (not ``identify``: use :meth:`identify`), or its name with ``fields``.
        **fields : int
            Its fields, when ``message`` is a name.

        Returns
        -------
        str
            The ``result`` enum name of the ack: ``"ok"`` or why the command was refused (``out_of_window``,
            ``bad_argument``, ``faulted``, ...). The command was executed (or refused) exactly once.

        Raises
        ------
        LinkTimeoutError
            No ack after ``max_attempts`` copies.
        LinkRefusedError
            A ``nak`` retransmission cannot fix (unknown message, out of order).
        """
        if not isinstance(message, protocol.Message):
            message = protocol.Message(message, **fields)
        elif fields:
            raise TypeError("give fields only with a message name")
        if message.name == "identify":
            raise ValueError("use Link.identify() for the identify handshake")
        return _result_name(self._send(message)["result"])

    def _send(self, message, done=None):
        """Frame ``message`` with the next sequence number and exchange it until acknowledged; return the ack.

        The sequence number advances only once the firmware has acknowledged the frame, so a failed exchange
        leaves the numbering where the firmware expects it.
        """
        seq = self._encoder.next_seq
        frame = self._encoder.encode(message)
        try:
            return self._exchange(frame, seq, message.name, done)
        except LinkError:
            self._encoder.next_seq = seq
            raise

    def identify(self):
        """Handshake: send ``identify`` until both its ack and an ``identify_response`` arrive.

        The firmware always executes ``identify`` and restarts its sequence numbering there, so this also
        resynchronises a controller left by another host. Input waiting from before is discarded first.

        Returns
        -------
        protocol.Frame
            The ``identify_response``.
        """
        self.discard_input()
        found = []

        def responded():
            while self.inbox:
                event = self.inbox.popleft()
                if event.name == "identify_response":
                    found.append(event)
            return bool(found)

        self._send(protocol.Message("identify"), done=responded)
        self.inbox.clear()
        return found[-1]
