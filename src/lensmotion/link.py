"""Reliable acknowledged transport to the lens controller: a window of frames in flight, go-back retransmission.

The firmware acknowledges every host-to-firmware frame by its sequence number (``ack``: executed, with the
command's result and the free move-queue slots) or refuses it (``nak``: not executed). It executes a frame only
if its sequence number is one more than the last one it executed, answers a repeat of any of its last
``LENSFW_LINK_WINDOW`` (16) frames with that frame's own ``ack`` again without executing it again, and naks any
other number ``out_of_order`` with the number it expects (``firmware/src/commands.c``, ``handle_frame``).
``identify`` is the exception: always executed, it (re)starts the numbering at its own sequence number.

:class:`Link` keeps up to ``window`` frames in flight (Klipper's scheme, after TCP): it does not wait for each ack
before writing the next frame. When the oldest unacknowledged frame's ack does not come within ``ack_timeout_s``,
or a ``nak`` says a frame was damaged or arrived out of order, every unacknowledged frame is written again, in
order ("go back"). Because the serial line keeps byte order and the window is within the firmware's memory of
repeats, each command is executed exactly once and its own result comes back, however many copies are sent,
lost or corrupted.

On a bad line the link also sends every frame several times in a row (``redundancy`` copies, adapted as it
goes): at a 5% byte loss plus 5% byte corruption a 20-byte frame arrives intact about one time in seven, so one
copy at a time would make every frame wait out its losses one round trip after another. The count doubles after
each loss the link detects (a nak, a fast retransmit; not a timeout, which may only mean a slow line), up to
``max_redundancy``, and comes down by one after a run of ``redundancy // DECAY_DIVISOR`` frames acknowledged from
their first writing, to one more than the count at the last loss (that floor itself comes down by one after
:data:`FLOOR_PROBE_FRAMES` such frames); on a clean line it stays at 1, and nothing but the single copy is
written. Extra copies cost nothing but bytes: the firmware acknowledges a repeat from its window without running
it again. ``identify`` is written :data:`IDENTIFY_COPIES` times from the start (each copy that arrives is executed
and answered, and all of them run before the next frame) and with more copies after each unanswered wait.

An ack also says which of the 16 frames before its own ran with result ``ok`` (``earlier_not_ok``, a bit a frame,
clear for ok). A frame whose own ack was lost is then acknowledged from a later one (an inferred ack, counted in
:attr:`LinkStats.inferred_acks`) instead of being written again and waited for; a refused frame, or one the
firmware's window no longer holds, is still written again, and its re-ack brings the reason.

:meth:`Link.request` sends one message and waits for its ack; :meth:`Link.submit` and :meth:`Link.service` let a
caller keep several in flight (a streamed program). Firmware-to-host frames other than acks and naks are queued in
:attr:`Link.inbox` for the caller.
"""

from __future__ import annotations

import collections
import itertools
import time
from dataclasses import asdict, dataclass

from lensmotion import protocol

__all__ = [
    "Ticket",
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

#: ``nak`` errors that mean "a frame arrived damaged or out of order": the host writes its window again.
RETRANSMIT_ERRORS = frozenset({"bad_crc", "truncated", "bad_length", "oversized", "out_of_order"})
#: ``nak`` errors that no frame this host encodes can earn (it speaks the controller's messages.txt, checked at
#: identify): such a nak answers noise that passed the frame check, and is ignored.
_NOT_FOR_OUR_FRAMES = frozenset({"unknown_message", "bad_payload"})
#: Copies of ``identify`` written at first (more after each timeout on a bad line).
IDENTIFY_COPIES = 8
#: A run of ``redundancy // DECAY_DIVISOR`` frames acknowledged from their first writing takes one copy off.
DECAY_DIVISOR = 4
#: At the floor (one copy more than at the last loss), this many frames acknowledged from their first writing
#: take the floor down by one.
FLOOR_PROBE_FRAMES = 64
#: The ``result`` code of an executed frame.
_OK = protocol.SPEC.enums["result"]["ok"]
#: Frames in flight by default; at most the firmware's ``LENSFW_LINK_WINDOW`` (16).
DEFAULT_WINDOW = 16
_FIRMWARE_WINDOW = 16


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
        Frames written again (after an ack timeout or a nak; each counted once however many copies).
    redundant_copies : int
        Extra copies written beside a frame on a bad line (see ``redundancy``).
    ack_timeouts : int
        Waits for an ack that ran out.
    naks : int
        ``nak`` frames received (for any sequence number: framing naks of damaged frames included).
    stale_replies : int
        Acks and naks for a sequence number other than the one awaited (answers to extra copies).
    inferred_acks : int
        Frames whose own ack was lost, acknowledged from a later ack's ``earlier_not_ok`` (they ran, result ok).
    implausible_replies : int
        Acks and naks whose result code the protocol does not define: line noise that happened to pass the
        frame check, ignored.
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
    redundant_copies: int = 0
    ack_timeouts: int = 0
    naks: int = 0
    stale_replies: int = 0
    inferred_acks: int = 0
    implausible_replies: int = 0
    frames_received: int = 0
    frame_errors: int = 0
    skipped_bytes: int = 0
    frames_lost: int = 0

    def to_dict(self):
        """The counters as a plain dict."""
        return asdict(self)


def _result_name(value):
    return protocol.SPEC.enum_label("result", value)


@dataclass(eq=False)
class Ticket:
    """One message in flight on a :class:`Link`: what was sent, and the firmware's answer once it came.

    Attributes
    ----------
    message : lensmotion.protocol.Message
    seq : int
        Its sequence number.
    ack : lensmotion.protocol.Frame or None
        The ``ack`` (None until it arrives).
    """

    message: object
    seq: int
    frame: bytes
    first_sent: float
    last_sent: float
    copies: int = 1
    ack: object = None

    @property
    def done(self):
        """Whether the ack arrived."""
        return self.ack is not None

    @property
    def result(self):
        """The ``result`` enum name of the ack (``"ok"`` or why the command was refused), None before it."""
        return None if self.ack is None else _result_name(self.ack["result"])


class Link:
    """Reliable transport over a serial port, with a window of frames in flight.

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
    window : int, optional
        Frames in flight at most (default :data:`DEFAULT_WINDOW`; 1 is stop-and-wait; at most 16).
    max_redundancy : int, optional
        Most copies of a frame written back to back on a bad line (default 48; 1 turns redundancy off).
    first_seq : int, optional
        Sequence number of the first frame (0..255); :meth:`identify` restarts the numbering anyway.
    clock : callable, optional
        Monotonic clock in seconds (default :func:`time.monotonic`).

    Attributes
    ----------
    inbox : collections.deque of protocol.Frame
        Firmware frames other than ``ack``/``nak`` (telemetry, status, program_done, fault_report,
        identify_response), oldest first; the caller pops them.
    redundancy : int
        Copies of each frame written now (1 on a clean line).
    stats : LinkStats
    """

    def __init__(self, port, *, ack_timeout_s=0.05, max_attempts=40, give_up_s=1.0, window=DEFAULT_WINDOW,
                 max_redundancy=48, first_seq=0, clock=time.monotonic):
        if not ack_timeout_s > 0:
            raise ValueError(f"ack_timeout_s must be positive, got {ack_timeout_s!r}")
        if int(max_attempts) < 1:
            raise ValueError(f"max_attempts must be at least 1, got {max_attempts!r}")
        if not 0 <= int(first_seq) <= 255:
            raise ValueError(f"first_seq must be 0..255, got {first_seq!r}")
        if not (isinstance(window, int) and 1 <= window <= _FIRMWARE_WINDOW):
            raise ValueError(f"window must be a whole number in 1..{_FIRMWARE_WINDOW}, got {window!r}")
        if not (isinstance(max_redundancy, int) and 1 <= max_redundancy <= 64):
            raise ValueError(f"max_redundancy must be a whole number in 1..64, got {max_redundancy!r}")
        self.window = window
        self.max_redundancy = max_redundancy
        self.redundancy = 1
        self._clean_run = 0  # frames acknowledged from their first writing since the redundancy last changed
        self._floor = 1  # the fewest copies the redundancy comes down to (one more than at the last loss)
        self.port = port
        self.ack_timeout_s = float(ack_timeout_s)
        self.max_attempts = int(max_attempts)
        self.give_up_s = max(0.0, float(give_up_s))
        self.clock = clock
        self.inbox = collections.deque()
        self.stats = LinkStats()
        self._encoder = protocol.Encoder(first_seq)
        self._decoder = protocol.FrameDecoder()
        self._replies = collections.deque()
        self._in_flight = collections.deque()
        self._last_rx_seq = None
        self._credit_ticket = None
        #: Free move-queue slots the firmware reported in its latest ack (None before any).
        self.queue_free = None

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
                self._replies.append(event)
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
    @property
    def in_flight(self):
        """Messages written and not yet acknowledged (oldest first)."""
        return len(self._in_flight)

    def submit(self, message, /, **fields):
        """Write one message now, without waiting for its ack; :meth:`service` collects the answer.

        When the window is full, the link is serviced until there is room.

        Parameters
        ----------
        message : lensmotion.protocol.Message or str
            A host-to-firmware message (not ``identify``), or its name with ``fields``.
        **fields : int
            Its fields, when ``message`` is a name.

        Returns
        -------
        Ticket
        """
        if not isinstance(message, protocol.Message):
            message = protocol.Message(message, **fields)
        elif fields:
            raise TypeError("give fields only with a message name")
        if message.name == "identify":
            raise ValueError("use Link.identify() for the identify handshake")
        if protocol.SPEC.message(message.name).direction != "h2f":
            raise ValueError(f"{message.name} is a firmware-to-host message; the host cannot send it")
        while len(self._in_flight) >= self.window:
            self.service(0.002)
        return self._write_new(message)

    def _write_new(self, message):
        seq = self._encoder.next_seq
        frame = self._encoder.encode(message)
        now = self.clock()
        ticket = Ticket(message, seq, frame, now, now)
        self._in_flight.append(ticket)
        self.stats.frames_sent += 1
        self._write_copies(frame)
        return ticket

    def _write_copies(self, frame):
        """Write ``frame`` ``redundancy`` times back to back."""
        self.stats.redundant_copies += self.redundancy - 1
        self._write(frame * self.redundancy)

    def _loss_seen(self):
        """A loss was detected: write more copies of each frame from now on, and do not come back down to the
        count that lost it."""
        self._floor = min(self.max_redundancy, max(self._floor, self.redundancy + 1))
        self.redundancy = min(self.max_redundancy, self.redundancy * 2)
        self._clean_run = 0

    def _acked_first_time(self):
        """A frame was acknowledged from its first writing: one copy fewer after a run of such frames as long as
        a quarter of the copies written, down to one more than the count of the last loss; at that floor, the
        floor itself comes down by one after every :data:`FLOOR_PROBE_FRAMES` such frames (a line that got
        better). A bad line so settles where its losses are rare, instead of falling to one copy and doubling
        back through every level with a go-back each; a clean line stays at one copy."""
        if self.redundancy == 1:
            return
        self._clean_run += 1
        if self.redundancy > self._floor:
            if self._clean_run >= max(1, self.redundancy // DECAY_DIVISOR):
                self.redundancy -= 1
                self._clean_run = 0
        elif self._clean_run >= FLOOR_PROBE_FRAMES:
            self._floor = max(1, self._floor - 1)
            self.redundancy = max(1, self.redundancy - 1)
            self._clean_run = 0

    def _go_back(self, reason):
        """Write every unacknowledged frame again, in order (the firmware re-acks those it already ran)."""
        now = self.clock()
        oldest = self._in_flight[0]
        if oldest.copies >= self.max_attempts and now - oldest.first_sent >= self.give_up_s:
            raise LinkTimeoutError(
                f"no acknowledgement for {oldest.message.name} (sequence {oldest.seq}) after {oldest.copies} "
                f"attempts {self.ack_timeout_s * 1e3:g} ms apart: is the controller connected and powered?")
        if reason == "timeout":
            self.stats.ack_timeouts += 1
            self.flush_partial()
        else:
            self._loss_seen()  # a timeout may mean a slow line (a stalled emulator), not a lossy one: no more copies
        for ticket in self._in_flight:
            if ticket.ack is None:
                ticket.copies += 1
                ticket.last_sent = now
                self.stats.retransmissions += 1
                self._write_copies(ticket.frame)

    def _answer(self, reply):
        """Apply one ack or nak to the frames in flight; return True when the window must be written again."""
        code = reply["result"] if reply.name == "ack" else reply["error"]
        if protocol.SPEC.enum_name("result", code) is None:
            self.stats.implausible_replies += 1  # not a frame the firmware sent: noise that passed the CRC
            return False
        seq = reply["seq"]
        awaited = next((ticket for ticket in self._in_flight if ticket.seq == seq and ticket.ack is None), None)
        if reply.name == "ack":
            if awaited is None:
                self.stats.stale_replies += 1
                return False
            ticket = awaited
            ticket.ack = reply
            if ticket.copies == 1:
                self._acked_first_time()
            self.queue_free = reply["queue_free"]
            self._credit_ticket = ticket
            # The firmware runs frames in order: an ack for this copy means every earlier frame written before
            # it was run too, and an earlier one still unacknowledged lost its ack. Its result is in this ack's
            # earlier_not_ok where it was ok; otherwise write it again now (the firmware re-acks it from its
            # window, with the reason) instead of waiting out the ack timeout.
            earlier = list(itertools.takewhile(lambda other: other is not ticket, self._in_flight))
            self._infer_earlier_acks(reply, earlier)
            return any(other.ack is None and other.last_sent <= ticket.last_sent for other in earlier)
        error = _result_name(reply["error"])
        ticket = awaited
        if error in _NOT_FOR_OUR_FRAMES:
            # The host encodes every frame from messages.txt, whose hash identify checked: a firmware nak saying
            # "unknown message" or "bad payload" answers line noise that passed the frame check and happened to
            # carry this sequence number, not our frame.
            self.stats.implausible_replies += 1
            return False
        if error not in RETRANSMIT_ERRORS:
            if ticket is None:
                self.stats.stale_replies += 1
                return False
            raise LinkRefusedError(f"the firmware refused {ticket.message.name} (sequence {ticket.seq}): {error}",
                                   error)
        if error == "out_of_order" and ticket is not None and self._in_flight[0] is ticket:
            raise LinkRefusedError(
                f"{ticket.message.name} (sequence {ticket.seq}) refused as out of order: the firmware expects "
                f"sequence {reply['expected_seq']} (another host talked to it; reconnect to resynchronise)", error)
        oldest = next((t for t in self._in_flight if t.ack is None), None)
        if oldest is None:
            return False
        # A nak for a frame written before the oldest unacknowledged one was last written is already answered by
        # that copy: go back only once per loss. A framing nak names no frame; within a quarter of the ack
        # timeout of the last go-back it most likely answers a copy written before it (a later loss still shows
        # as an out_of_order nak or a timeout). With several copies of each frame written, one damaged copy says
        # nothing about the others: only an out_of_order nak or a timeout then means a frame is lost.
        if ticket is None:
            return self.redundancy == 1 and self.clock() - oldest.last_sent >= self.ack_timeout_s / 4
        if error != "out_of_order" and self.redundancy > 1:
            return False  # a damaged copy whose sequence byte survived: the other copies may well have arrived
        return oldest.last_sent <= ticket.last_sent

    def _infer_earlier_acks(self, reply, earlier):
        """Acknowledge the frames before ``reply``'s whose own acks were lost and whose bit of its
        ``earlier_not_ok`` says they ran with result ``ok`` (an inferred ack: a :class:`protocol.Frame` with empty
        ``raw``, carrying the later ack's ``queue_free``)."""
        bits = reply["earlier_not_ok"]
        for other in earlier:
            back = (reply["seq"] - 1 - other.seq) & 0xFF
            if other.ack is not None or back >= _FIRMWARE_WINDOW or bits >> back & 1:
                continue
            other.ack = protocol.Frame(reply.seq, protocol.Message(
                "ack", seq=other.seq, result=_OK, queue_free=reply["queue_free"], earlier_not_ok=0xFFFF), b"")
            self.stats.inferred_acks += 1
            if other.copies == 1:
                self._acked_first_time()

    def service(self, timeout_s=0.0):
        """Read and apply the firmware's answers; write the window again after a loss or a timeout.

        Parameters
        ----------
        timeout_s : float, optional
            Longest wait for the first byte (s).

        Raises
        ------
        LinkTimeoutError
            The oldest frame went unacknowledged for ``max_attempts`` copies and ``give_up_s``.
        LinkRefusedError
            A ``nak`` retransmission cannot fix (unknown message, bad payload, another host's numbering).
        """
        self.pump(timeout_s)
        resend = False
        while self._replies:
            resend = self._answer(self._replies.popleft()) or resend
        while self._in_flight and self._in_flight[0].ack is not None:
            self._in_flight.popleft()
        if not self._in_flight:
            return
        if resend:
            self._go_back("nak")
        elif self.clock() - self._in_flight[0].last_sent >= self.ack_timeout_s:
            self._go_back("timeout")

    def move_credit(self):
        """Moves the firmware's queue can take now: the latest ack's ``queue_free`` less the moves written after
        the frame it answered (None before any ack)."""
        if self.queue_free is None:
            return None
        later = 0
        counting = self._credit_ticket not in self._in_flight
        for ticket in self._in_flight:
            if counting and ticket.message.name in ("move_now", "move_linear"):
                later += 1
            if ticket is self._credit_ticket:
                counting = True
        return self.queue_free - later

    def wait(self, ticket, done=None):
        """Service the link until ``ticket`` is acknowledged (and ``done()`` holds); return its ack."""
        while ticket.ack is None or (done is not None and not done()):
            self.service(0.002)
        return ticket.ack

    def send_all(self, messages, on_answer=None):
        """Send messages reliably, keeping the window full, and return their results in order.

        Parameters
        ----------
        messages : iterable of lensmotion.protocol.Message
            Host-to-firmware messages (not ``identify``).
        on_answer : callable, optional
            ``on_answer(ticket)`` for each acknowledged message, in order, as soon as its ack is in; an exception
            it raises stops the sending (what was written stays in flight).

        Returns
        -------
        list of str
            The ``result`` enum name of each ack (``"ok"`` or why that command was refused).
        """
        pending = collections.deque()
        results = []

        def collect():
            while pending and pending[0].done:
                ticket = pending.popleft()
                results.append(ticket.result)
                if on_answer is not None:
                    on_answer(ticket)

        for message in messages:
            pending.append(self.submit(message))
            collect()
        while pending:
            self.wait(pending[0])
            collect()
        return results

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
        return _result_name(self.wait(self.submit(message, **fields))["result"])

    def identify(self):
        """Handshake: send ``identify`` until both its ack and an ``identify_response`` arrive.

        The firmware always executes ``identify`` and restarts its sequence numbering there, so this also
        resynchronises a controller left by another host. Frames still in flight are abandoned and input waiting
        from before is discarded first.

        Returns
        -------
        protocol.Frame
            The ``identify_response``.
        """
        self._in_flight.clear()
        self.discard_input()
        found = []

        def responded():
            while self.inbox:
                event = self.inbox.popleft()
                if event.name == "identify_response":
                    found.append(event)
            return bool(found)

        # Several copies from the first writing: each one that arrives is executed and answered (the line keeps
        # their order, so all of them run before the next frame), which is cheap on a clean line and on a bad one
        # saves the rounds of timeouts that doubling from one copy would cost.
        before = self.redundancy
        self.redundancy = max(before, min(self.max_redundancy, IDENTIFY_COPIES))
        ticket = self._write_new(protocol.Message("identify"))
        while not responded():
            overdue = self.clock() - ticket.last_sent >= self.ack_timeout_s
            if overdue and ticket.ack is None:
                # No ack yet: the frame or its ack was lost. A frame of a controller that answers would be acked
                # within the timeout, so here (unlike during a program) a timeout means a lossy line: more copies.
                # Each copy that arrives is executed and answered (identify restarts the numbering each time), so
                # more copies also mean more answers on their way back.
                self._loss_seen()
            self.service(0.002)
            if ticket.ack is not None and not responded() and self.clock() - ticket.last_sent >= self.ack_timeout_s:
                # Acknowledged but its identify_response was lost: ask again, with more copies.
                if ticket.copies >= self.max_attempts and self.clock() - ticket.first_sent >= self.give_up_s:
                    raise LinkTimeoutError(f"no identify_response after {ticket.copies} identify frames: is the "
                                           "controller connected and powered?")
                self._loss_seen()
                ticket.ack = None
                ticket.copies += 1
                ticket.last_sent = self.clock()
                self.stats.retransmissions += 1
                self._in_flight.append(ticket)
                self._write_copies(ticket.frame)
        self.wait(ticket)
        self.inbox.clear()
        if ticket.copies == 1:
            self.redundancy = before  # answered from the first writing: the line gave no sign of loss
        return found[-1]
