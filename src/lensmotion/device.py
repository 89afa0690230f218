"""Host driver for a lens controller on a serial port: identify, upload, start, stream telemetry, report faults.

The driver speaks the protocol of ``protocol/messages.txt`` through :class:`lensmotion.link.Link`, which makes
every command arrive exactly once (acknowledged, retransmitted on timeout or a framing ``nak``). Messages the
firmware sends unprompted (``telemetry``, ``program_done``, ``fault_report``) are not acknowledged and can be
lost on a bad line: the driver detects lost telemetry from the tick numbers and falls back to ``get_status``
when the ``program_done`` notification does not come.

Typical use::

    with Device("/dev/ttyUSB0") as lens:          # or the path `lensmotion emulate` prints
        result = lens.run_program(MotionProgram.load("parabola.json"))
    result.ok, result.telemetry.measured, result.retransmissions
"""

from __future__ import annotations

import collections
import contextlib
import gc
import time
from dataclasses import dataclass, field, replace

import numpy as np

from lensmotion import protocol, units
from lensmotion.link import DEFAULT_BAUDRATE, DEFAULT_WINDOW, Link, LinkError
from lensmotion.telemetry import Telemetry

__all__ = [
    "DeviceError",
    "ProtocolMismatchError",
    "Identity",
    "RunResult",
    "Device",
    "open_port",
]


@contextlib.contextmanager
def _no_collector_pauses():
    """Python's cyclic garbage collector off while a program runs: the host must keep the controller's queue fed
    in real time, and a full collection in a large process (a notebook, a test session: 0.2 s for 270,000 objects
    measured here) outlasts the queue of a fast program (64 moves of 2 ms). Collected before, enabled after."""
    enabled = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


class DeviceError(RuntimeError):
    """The controller cannot do what was asked (faulted, busy, refused a command) or the link failed."""


class ProtocolMismatchError(DeviceError):
    """The controller speaks another protocol version or definition than this host."""


@dataclass(frozen=True)
class Identity:
    """The controller's ``identify_response``: protocol version and hash, ABI, tick rate, queue capacity."""

    protocol_version: int
    protocol_hash: int
    abi_version: int
    tick_hz: int
    queue_capacity: int

    def to_dict(self):
        """As a plain dict."""
        return dict(self.__dict__)


def _status_dict(frame):
    fields = dict(frame.fields)
    fields["state"] = protocol.SPEC.enum_label("state", fields["state"])
    fields["fault"] = protocol.SPEC.enum_label("fault", fields["fault"])
    fields["trigger"] = bool(fields["trigger"])
    return fields


def _stored_dict(frame):
    fields = dict(frame.fields)
    fields["valid"] = bool(fields["valid"])
    fields["armed"] = bool(fields["armed"])
    fields["arm_at_boot"] = bool(fields["arm_at_boot"])
    fields["input_edge"] = protocol.SPEC.enum_label("edge", fields["input_edge"])
    return fields


def _done_dict(frame):
    return {
        "tick": int(frame["tick"]),
        "reason": protocol.SPEC.enum_label("done_reason", frame["reason"]),
        "fault": protocol.SPEC.enum_label("fault", frame["fault"]),
        "commands": int(frame["commands"]),
    }


@dataclass(frozen=True)
class RunResult:
    """Outcome of running a command list on the controller.

    Attributes
    ----------
    ok : bool
        Completed, every command accepted, no fault.
    completed : bool
        The program ran to its end (``program_done`` reason ``completed``, or, when that notification was
        lost, a ``status`` showing the controller idle with an empty queue and no fault).
    telemetry : lensmotion.telemetry.Telemetry
    faults : list of str
        Fault names the controller reported (``fault_report``, ``program_done``, final ``status``).
    refusals : list of tuple
        ``(message, result)`` of every command the controller did not accept.
    retransmissions : int
        Frames sent again during the run (link total).
    commands_sent : int
        Motion commands delivered.
    program_ticks : int
        Ticks the command list lasts.
    program_start_tick : int or None
        Controller tick of the first command.
    program_done : dict or None
        The ``program_done`` notification (``tick``, ``reason``, ``fault``, ``commands``), None if lost.
    status : dict or None
        Last ``status`` read after the run.
    link : dict
        :class:`lensmotion.link.LinkStats` counters at the end of the run.
    program_name : str
    """

    ok: bool
    completed: bool
    telemetry: Telemetry
    faults: list
    refusals: list
    retransmissions: int
    commands_sent: int
    program_ticks: int
    program_start_tick: object
    program_done: object
    status: object
    link: dict
    program_name: str = ""
    elapsed_s: float = 0.0
    extra: dict = field(default_factory=dict)

    def summary(self):
        """The run's facts as a JSON-ready dict (no arrays)."""
        return {
            "ok": self.ok,
            "completed": self.completed,
            "program": self.program_name,
            "faults": list(self.faults),
            "refusals": [list(item) for item in self.refusals],
            "retransmissions": self.retransmissions,
            "commands_sent": self.commands_sent,
            "program_ticks": self.program_ticks,
            "program_start_tick": self.program_start_tick,
            "telemetry_samples": len(self.telemetry),
            "telemetry_lost": self.telemetry.lost_samples,
            "program_done": self.program_done,
            "status": self.status,
            "link": dict(self.link),
            "elapsed_s": self.elapsed_s,
            **self.extra,
        }

    def to_dict(self):
        """Everything, telemetry arrays as lists (JSON-ready)."""
        data = self.summary()
        data["telemetry"] = self.telemetry.to_dict()
        return data

    def save_trace(self, path):
        """Write the telemetry as CSV atomically (:meth:`lensmotion.telemetry.Telemetry.save_csv`), after ``#``
        lines holding :meth:`summary` as JSON.

        Parameters
        ----------
        path : str or os.PathLike
            The CSV file.
        """
        return self.telemetry.save_csv(path, header=self.summary())

    def plot(self, path=None):
        """Figure of the run's telemetry (:func:`lensmotion.plots.telemetry_figure`), saved to ``path`` when given.

        Parameters
        ----------
        path : str or os.PathLike, optional
            PNG, SVG or PDF file.

        Returns
        -------
        matplotlib.figure.Figure
        """
        status = "ok" if self.ok else f"FAILED ({', '.join(self.faults + [r for _, r in self.refusals]) or 'incomplete'})"
        return self.telemetry.plot(path, title=f"{self.program_name or 'program'} on the controller: {status}")


def open_port(url, baudrate=DEFAULT_BAUDRATE, read_timeout_s=0.002):
    """Open a serial port (device path or pyserial URL such as ``socket://host:port``) for :class:`Device`.

    Parameters
    ----------
    url : str
        Device path (``/dev/ttyUSB0``, a pty) or pyserial URL.
    baudrate : int, optional
        Line rate (bit/s; default :data:`lensmotion.link.DEFAULT_BAUDRATE`, the controller's).
    read_timeout_s : float, optional
        Timeout of one read call (s).

    Raises
    ------
    DeviceError
        If the port cannot be opened.
    """
    import serial

    try:
        return serial.serial_for_url(url, baudrate=baudrate, timeout=read_timeout_s, write_timeout=1.0)
    except (serial.SerialException, ValueError, OSError) as error:
        raise DeviceError(f"cannot open serial port {url!r}: {error}") from error


class Device:
    """A lens controller on a serial line.

    Parameters
    ----------
    port : str or serial.Serial
        Device path / pyserial URL (opened with :func:`open_port`), or an open port.
    baudrate : int, optional
        Line speed when opening ``port`` (default :data:`lensmotion.link.DEFAULT_BAUDRATE`; 1 kHz telemetry is
        29 kB/s, so at 115200 baud use ``decimation_ticks`` of 3 or more; a pseudo-terminal ignores the rate).
    ack_timeout_s : float, optional
        Retransmission timeout (see :class:`lensmotion.link.Link`; default 0.05 s).
    max_attempts, give_up_s : optional
        Copies of one frame, and the least time since the first, before the link is declared dead (default 40
        copies and 1 s).
    heartbeat_s : float, optional
        Heartbeat period while a program runs, well inside the firmware's link watchdog (default 0.1 s; the
        watchdog's default is 0.5 s).
    window : int, optional
        Frames the link keeps in flight (default :data:`lensmotion.link.DEFAULT_WINDOW`; 1 is stop-and-wait).
    """

    def __init__(self, port, *, baudrate=DEFAULT_BAUDRATE, ack_timeout_s=0.05, max_attempts=40, give_up_s=1.0,
                 heartbeat_s=0.1, window=DEFAULT_WINDOW):
        if not heartbeat_s > 0:
            raise ValueError(f"heartbeat_s must be positive, got {heartbeat_s!r}")
        self._owns_port = isinstance(port, str)
        self.port = open_port(port, baudrate) if self._owns_port else port
        self.link = Link(self.port, ack_timeout_s=ack_timeout_s, max_attempts=max_attempts, give_up_s=give_up_s,
                         window=window)
        self.heartbeat_s = float(heartbeat_s)
        self.identity = None
        self._telemetry = []
        self._faults = []
        self._done = []
        self._status = None
        self._status_count = 0
        self._stored = None
        self._stored_count = 0

    # ------------------------------------------------------------------ lifetime
    def close(self):
        """Close the port if this object opened it."""
        if self._owns_port and self.port is not None:
            self.port.close()
        self.port = None

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        self.close()

    # ------------------------------------------------------------------ messages
    def _drain(self):
        inbox = self.link.inbox
        while inbox:
            frame = inbox.popleft()
            if frame.name == "telemetry":
                self._telemetry.append(frame.fields)
            elif frame.name == "status":
                self._status = _status_dict(frame)
                self._status_count += 1
            elif frame.name == "stored_program":
                self._stored = _stored_dict(frame)
                self._stored_count += 1
            elif frame.name == "program_done":
                self._done.append(_done_dict(frame))
            elif frame.name == "fault_report":
                name = protocol.SPEC.enum_label("fault", frame["fault"])
                self._faults.append(name)

    def _pump(self, timeout_s):
        """Read and decode what has arrived (``Link.pump``); a port that fails (unplugged, the emulator gone) is a
        :class:`DeviceError`, as every other failure of the line."""
        try:
            self.link.pump(timeout_s)
        except LinkError as error:
            raise DeviceError(str(error)) from error

    def _request(self, message, /, **fields):
        try:
            result = self.link.request(message, **fields)
        except LinkError as error:
            raise DeviceError(str(error)) from error
        self._drain()
        return result

    def command(self, message, /, **fields):
        """Send one message reliably; raise :class:`DeviceError` unless the controller accepts it (``ok``).

        Parameters
        ----------
        message : lensmotion.protocol.Message or str
            The message, or its name with ``fields``.
        **fields : int
            Its fields (firmware units), when ``message`` is a name.
        """
        result = self._request(message, **fields)
        if result != "ok":
            name = message.name if isinstance(message, protocol.Message) else message
            raise DeviceError(f"the controller refused {name}: {result}")

    def connect(self):
        """Identify the controller and check that it speaks this host's protocol.

        Returns
        -------
        Identity

        Raises
        ------
        ProtocolMismatchError
            If its protocol version or definition hash differs from ``messages.txt`` here.
        DeviceError
            If it does not answer.
        """
        try:
            frame = self.link.identify()
        except LinkError as error:
            raise DeviceError(f"no controller answers on {getattr(self.port, 'port', self.port)}: {error}") from error
        identity = Identity(**{name: int(frame[name]) for name in
                               ("protocol_version", "protocol_hash", "abi_version", "tick_hz", "queue_capacity")})
        version = protocol.SPEC.constants["PROTOCOL_VERSION"]
        if identity.protocol_version != version or identity.protocol_hash != protocol.PROTOCOL_HASH:
            raise ProtocolMismatchError(
                f"the controller speaks protocol version {identity.protocol_version} (definition hash "
                f"{identity.protocol_hash:#010x}) but this host speaks version {version} (hash "
                f"{protocol.PROTOCOL_HASH:#010x}): flash firmware built from the same messages.txt"
            )
        if identity.tick_hz != units.CONTROL_RATE_HZ:
            raise ProtocolMismatchError(f"the controller ticks at {identity.tick_hz} Hz, this host expects "
                                        f"{units.CONTROL_RATE_HZ} Hz")
        self.identity = identity
        self._drain()
        return identity

    def _ask(self, request, counter, reply):
        """Send ``request`` until its reply (counted by attribute ``counter``, kept in ``reply``) arrives."""
        for _ in range(self.link.max_attempts):
            before = getattr(self, counter)
            self._request(request)
            deadline = time.monotonic() + self.link.ack_timeout_s
            while getattr(self, counter) == before and time.monotonic() < deadline:
                self._pump(0.002)
                self._drain()
            if getattr(self, counter) > before:
                return dict(getattr(self, reply))
        raise DeviceError(f"the controller acknowledges {request} but its replies do not arrive")

    def status(self):
        """Read the controller's status (``get_status``), as a dict with enum names decoded.

        A ``status`` reply lost on the line is asked for again with a new ``get_status``.
        """
        return self._ask("get_status", "_status_count", "_status")

    def stored(self):
        """What the controller's program store holds (``get_stored``), as a dict.

        Returns
        -------
        dict
            ``valid``, ``moves``, ``preamble_moves``, ``crc32``, ``trigger_delay_ticks``, ``trigger_ticks``,
            ``input_edge`` (``"rising"``/``"falling"``), ``input_delay_ticks``, ``arm_at_boot``, ``armed``,
            ``runs`` (started by the trigger input since power-on), ``edges_ignored``, ``capacity_moves``.
        """
        return self._ask("get_stored", "_stored_count", "_stored")

    def store_program(self, program, *, input_edge="falling", input_delay_s=0.0, arm_at_boot=True, arm=True,
                      progress=None):
        """Write a program into the controller's non-volatile store, check it, and arm it for the trigger input.

        Parameters
        ----------
        program : lensmotion.program.MotionProgram
            A move must end on its exposure start: the controller runs the moves up to it when armed and waits
            there for the edge.
        input_edge : {'falling', 'rising'}, optional
            The edge at the trigger input that starts it (default ``falling``: a hot shoe closing to ground).
        input_delay_s : float, optional
            Delay from the edge to the exposure's first move (s, whole ticks; default 0).
        arm_at_boot : bool, optional
            Arm the program at every power-on (default True: the rig then needs no host).
        arm : bool, optional
            Arm it now (default True).
        progress : callable, optional
            ``progress(moves_written)`` after each acknowledged move.

        Returns
        -------
        dict
            :meth:`stored` after the upload.

        Raises
        ------
        DeviceError
            The controller is busy or faulted, refused a move, or the CRC it computed over what it wrote
            differs from the host's (``crc_mismatch``): the store then holds no valid program.
        """
        from lensmotion import store

        try:
            upload = store.store_messages(program.to_messages(), input_edge=input_edge,
                                          input_delay_ticks=units.seconds_to_ticks(input_delay_s),
                                          arm_at_boot=arm_at_boot)
        except (store.StoreError, ValueError) as error:
            raise DeviceError(f"cannot store this program: {error}") from None
        if self.identity is None:
            self.connect()
        if self.stored()["armed"]:
            self.command("arm_stored", enable=0)
            self._wait_status(lambda status: status["state"] != "armed", 0.5)
        self._prepare(clear_fault=False)
        begin, moves, commit = upload[0], upload[1:-1], upload[-1]
        if begin["moves"] > self.stored()["capacity_moves"]:
            raise DeviceError(f"the program has {begin['moves']} moves; the controller's store holds "
                              f"{self.stored()['capacity_moves']}")
        self.command(begin)
        written = 0

        def check_stored_move(ticket):
            nonlocal written
            if ticket.result != "ok":
                raise DeviceError(f"the controller refused stored move {written + 1}: {ticket.result} (the store "
                                  "holds no valid program)")
            written += 1
            if progress is not None:
                progress(written)

        try:
            self.link.send_all(moves, check_stored_move)
        except LinkError as error:
            raise DeviceError(str(error)) from error
        self._drain()
        result = self._request(commit)
        if result != "ok":
            raise DeviceError(f"the controller refused store_commit: {result} (the store holds no valid program)")
        info = self.stored()
        if not info["valid"] or info["crc32"] != commit["crc32"] or info["moves"] != begin["moves"]:
            raise DeviceError(f"the controller's store does not hold what was written: {info}")
        if arm:
            self.command("arm_stored", enable=1)
            info = self.stored()
        return info

    def arm_stored(self, enable=True):
        """Arm or disarm the stored program.

        Parameters
        ----------
        enable : bool, optional
            True (default): run its preamble, then wait for the trigger input, and again after every run;
            False: disarm (a run in progress finishes).

        Returns
        -------
        dict
            :meth:`stored` afterwards.
        """
        self.command("arm_stored", enable=int(bool(enable)))
        return self.stored()

    def watch_stored_run(self, program, *, timeout_s, telemetry=True, decimation_ticks=1, tail_ticks=20,
                         on_ready=None):
        """Wait for the armed stored program to be started by its trigger input and to end; collect its telemetry.

        The controller needs no host for this; watching it gives the telemetry path of the exposure. Program
        ticks are counted as for a host-started run: the reference on ``program_tick`` n is the program's
        position at ``t = n`` ticks (the stored run starts on the tick after the exposure start).

        Parameters
        ----------
        program : lensmotion.program.MotionProgram
            The stored program.
        timeout_s : float
            Longest wait for the edge and the run (s).
        telemetry, decimation_ticks, tail_ticks
            As for :meth:`run_messages`.
        on_ready : callable, optional
            Called with no arguments once the telemetry says the controller is armed and ready (its preamble has
            run, an edge now starts the program): to trigger the camera.

        Returns
        -------
        RunResult
            ``extra["start"]`` is ``"trigger_input"``; ``completed`` False (and ``ok`` False) if no run ended
            within ``timeout_s``.
        """
        from lensmotion import store

        began = time.monotonic()
        messages = program.to_messages()
        offset = store.stored_start_offset_ticks(messages)
        run_ticks = protocol.moves_duration_ticks(messages) - offset
        if self.identity is None:
            self.connect()
        retransmissions_before = self.link.stats.retransmissions
        self._telemetry, self._faults, self._done = [], [], []
        if telemetry:
            self.command("telemetry_enable", enable=1, decimation_ticks=int(decimation_ticks))
        deadline = time.monotonic() + float(timeout_s)
        if on_ready is not None:
            # Ready once the controller reports itself armed at the program's start (its preamble has run).
            if not telemetry:
                raise ValueError("on_ready needs the telemetry (it says when the controller is ready)")
            from lensmotion.telemetry import FLAG_ARMED

            while not any(sample["flags"] & FLAG_ARMED for sample in self._telemetry[-20:]):
                if time.monotonic() > deadline:
                    raise DeviceError("the controller never became ready for the trigger input (is a program armed?)")
                self._pump(0.002)
                self._drain()
            on_ready()
        next_beat = began + self.heartbeat_s
        while not self._done and not self._faults and time.monotonic() < deadline:
            self._pump(0.002)
            self._drain()
            if time.monotonic() >= next_beat:
                next_beat = time.monotonic() + self.heartbeat_s
                self._request("heartbeat")
        if self._done and telemetry:
            end_tick = self._done[0]["tick"]
            waited = time.monotonic()
            while time.monotonic() - waited < 0.5 and not (self._telemetry and
                                                            self._telemetry[-1]["tick"] >= end_tick + tail_ticks):
                self._pump(0.002)
                self._drain()
        if telemetry:
            self._request("telemetry_enable", enable=0, decimation_ticks=1)
        status = self.status()
        done = self._done[0] if self._done else None
        completed = done is not None and done["reason"] == "completed"
        start_tick = None
        if completed:
            start_tick = done["tick"] - run_ticks - offset  # program tick 0, before the preamble's end
        elif status["program_start_tick"]:
            start_tick = status["program_start_tick"] - offset
        faults = list(dict.fromkeys(self._faults + ([done["fault"]] if done and done["fault"] != "none" else [])))
        return RunResult(
            ok=bool(completed and not faults),
            completed=bool(completed),
            telemetry=Telemetry.from_samples(self._telemetry, start_tick),
            faults=faults,
            refusals=[],
            retransmissions=self.link.stats.retransmissions - retransmissions_before,
            commands_sent=0,
            program_ticks=int(run_ticks),
            program_start_tick=start_tick,
            program_done=done,
            status=status,
            link=self.link.stats.to_dict(),
            program_name=program.name,
            elapsed_s=time.monotonic() - began,
            extra={"start": "trigger_input", "first_move_tick": None if start_tick is None else start_tick + offset},
        )

    def configure_axis(self, axis, **fields):
        """Send ``configure_axis`` for axis 0 (X) or 1 (Y) with the message's fields (firmware units)."""
        self.command("configure_axis", axis=int(axis), **fields)

    def configure_system(self, watchdog_ticks):
        """Set the link watchdog (ticks without a valid frame before ``link_lost``; 0 disables)."""
        self.command("configure_system", watchdog_ticks=int(watchdog_ticks))

    def _wait_status(self, predicate, timeout_s):
        deadline = time.monotonic() + timeout_s
        while True:
            status = self.status()
            if predicate(status):
                return status
            if time.monotonic() > deadline:
                return status

    def _prepare(self, clear_fault):
        status = self.status()
        if status["state"] == "fault":
            if not clear_fault:
                raise DeviceError(f"the controller is in fault {status['fault']!r}: clear it first "
                                  "(clear_fault=True, `--clear-fault`)")
            self.command("clear_fault")
            status = self._wait_status(lambda s: s["state"] != "fault", 0.5)
            if status["state"] == "fault":
                raise DeviceError(f"the controller stays in fault {status['fault']!r} after clear_fault")
        if status["state"] == "running":
            raise DeviceError("the controller is running a program: stop it first (Device.stop())")
        if status["state"] == "armed":
            raise DeviceError("a stored program is armed, waiting for the trigger input: disarm it first "
                              "(Device.arm_stored(False), `lensmotion device arm --off`)")
        if status["queue_depth"]:
            self.command("stop")
            status = self._wait_status(lambda s: s["queue_depth"] == 0, 0.5)
        return status

    def stop(self):
        """Stop a running program and empty the queue (the element holds where it is)."""
        self.command("stop")

    # ------------------------------------------------------------------ running
    def run_messages(self, messages, *, telemetry=True, decimation_ticks=1, tail_ticks=20, clear_fault=False,
                     timeout_s=None, program_name=""):
        """Load a program's moves, start it, stream telemetry until it ends.

        Parameters
        ----------
        messages : sequence of lensmotion.protocol.Message
            The moves (``move_now`` / ``move_linear``), then one ``start`` with the exposure trigger window and
            ``total_moves`` (``MotionProgram.to_messages()`` gives them). Any number of moves: those that fit
            the controller's queue are sent before the ``start``, the rest are streamed while the lens moves, as
            the acks' ``queue_free`` allows.
        telemetry : bool, optional
            Stream the controller's telemetry during the run (default True).
        decimation_ticks : int, optional
            One telemetry sample every this many ticks (default 1: 1 kHz).
        tail_ticks : int, optional
            Telemetry kept streaming for this many ticks after the program ends (default 20).
        clear_fault : bool, optional
            Clear a latched fault before loading (default: refuse to run on a faulted controller).
        timeout_s : float, optional
            Give up waiting for the end after this long past the program's duration (default 2 s).
        program_name : str, optional
            Name for the result.

        Returns
        -------
        RunResult
            When the controller stops acknowledging during the run (the link gives up on a heartbeat), the
            result has what it sent until then, ``status`` None and the link's error in ``extra["link_error"]``.
        """
        began = time.monotonic()
        messages = list(messages)
        if not messages or messages[-1].name != "start" or any(m.name not in ("move_now", "move_linear")
                                                                for m in messages[:-1]):
            raise ValueError("messages must be moves (move_now/move_linear) followed by one start")
        moves, start = messages[:-1], messages[-1]
        program_ticks = protocol.moves_duration_ticks(moves)
        if self.identity is None:
            self.connect()
        try:
            protocol.check_program(messages)
        except protocol.ProtocolError as error:
            raise DeviceError(f"the controller would refuse this program: {error}") from None
        prefill = moves[:self.identity.queue_capacity]
        self._stream = collections.deque(moves[len(prefill):])
        self._stream_tickets = collections.deque()
        self._stream_refusal = None
        self._streamed = 0
        retransmissions_before = self.link.stats.retransmissions
        self._telemetry, self._faults, self._done = [], [], []
        self._prepare(clear_fault)
        if telemetry:
            self.command("telemetry_enable", enable=1, decimation_ticks=int(decimation_ticks))
        refusals = []
        sent = 0
        try:
            tickets = [self.link.submit(message) for message in prefill]
            for ticket in tickets:
                self.link.wait(ticket)
        except LinkError as error:
            raise DeviceError(str(error)) from error
        self._drain()
        for ticket in tickets:
            if ticket.result != "ok":
                refusals.append((ticket.message.name, ticket.result))
                break
            sent += 1
        link_error = None
        with _no_collector_pauses():
            if not refusals:
                result = self._request(start)
                if result != "ok":
                    refusals.append(("start", result))
            if refusals:
                self._request("stop")
            else:
                try:
                    self._wait_for_end(program_ticks, 2.0 if timeout_s is None else float(timeout_s),
                                       int(tail_ticks) if telemetry else 0)
                except DeviceError as error:
                    # The controller stopped acknowledging mid-run (a cut line): report what it sent until then.
                    link_error = str(error)
                    self._drain()
                sent += self._streamed
                if self._stream_refusal is not None:
                    refusals.append(self._stream_refusal)
        status = None
        if link_error is None:
            if telemetry:
                self._request("telemetry_enable", enable=0, decimation_ticks=1)
            status = self.status()
        result = self._result(refusals, sent, program_ticks, status, retransmissions_before, program_name,
                              time.monotonic() - began)
        if link_error is not None:
            result = replace(result, ok=False, extra={**result.extra, "link_error": link_error})
        return result

    def _feed_stream(self):
        """Keep the program's remaining moves flowing: write them while the window has room and the controller's
        queue has credit (``Link.move_credit``), collect their acks, and probe the queue with a heartbeat when it
        reports no room. Returns True while moves are being streamed."""
        link = self.link
        try:
            while self._stream and link.in_flight < link.window and (link.move_credit() or 0) > 0:
                self._stream_tickets.append(link.submit(self._stream.popleft()))
            if self._stream and link.in_flight == 0 and not link.move_credit():
                self._stream_tickets.append(link.submit("heartbeat"))
            link.service(0.0005)
        except LinkError as error:
            raise DeviceError(str(error)) from error
        while self._stream_tickets and self._stream_tickets[0].done:
            ticket = self._stream_tickets.popleft()
            if ticket.message.name == "heartbeat":
                continue
            if ticket.result != "ok":
                if self._stream_refusal is None:
                    self._stream_refusal = (ticket.message.name, ticket.result)
                self._stream.clear()
                continue
            self._streamed += 1
        self._drain()
        return bool(self._stream or self._stream_tickets)

    def _wait_for_end(self, program_ticks, timeout_s, tail_ticks):
        now = time.monotonic()
        expected_end = now + program_ticks * units.TICK_S
        give_up = expected_end + timeout_s
        next_beat = now + self.heartbeat_s
        while not self._done and time.monotonic() < give_up:
            if self._feed_stream():
                next_beat = time.monotonic() + self.heartbeat_s
            else:
                self._pump(0.002)
            self._drain()
            now = time.monotonic()
            if self._faults and now > expected_end:
                break
            if now >= next_beat:
                next_beat = now + self.heartbeat_s
                if now > expected_end + 0.05:
                    status = self.status()
                    if status["state"] != "running":
                        break
                else:
                    self._request("heartbeat")
        if not self._done and time.monotonic() >= give_up:
            self._request("stop")
        # Telemetry of the last ticks follows the notification: collect up to tail_ticks past the end, by the
        # controller's tick numbers (a lagging controller or a slow line does not shorten it), for at most 0.5 s.
        if not tail_ticks:
            return
        end_tick = self._done[0]["tick"] if self._done else None
        began = time.monotonic()
        while time.monotonic() - began < 0.5:
            self._pump(0.002)
            self._drain()
            if end_tick is None:
                if time.monotonic() - began >= tail_ticks * units.TICK_S + 0.02:
                    break
            elif self._telemetry and self._telemetry[-1]["tick"] >= end_tick + tail_ticks:
                break

    def _result(self, refusals, sent, program_ticks, status, retransmissions_before, program_name, elapsed_s):
        done = self._done[0] if self._done else None
        faults = list(dict.fromkeys(self._faults))
        if done is not None and done["fault"] != "none" and done["fault"] not in faults:
            faults.append(done["fault"])
        if status is not None and status["fault"] != "none" and status["fault"] not in faults:
            faults.append(status["fault"])
        if done is not None:
            completed = done["reason"] == "completed"
        else:
            completed = (status is not None and not refusals and status["state"] == "idle"
                         and status["queue_depth"] == 0 and status["fault"] == "none"
                         and status["program_moves"] == sent)
        start_tick = None
        if done is not None and completed:
            start_tick = done["tick"] - program_ticks
        elif status is not None and status["program_start_tick"]:
            start_tick = status["program_start_tick"]  # program_done lost on the line: the status says it too
        telemetry = Telemetry.from_samples(self._telemetry, start_tick)
        if start_tick is None and telemetry.running.any():
            start_tick = int(telemetry.firmware_tick[np.flatnonzero(telemetry.running)[0]])
        return RunResult(
            ok=bool(completed and not faults and not refusals),
            completed=bool(completed),
            telemetry=telemetry,
            faults=faults,
            refusals=refusals,
            retransmissions=self.link.stats.retransmissions - retransmissions_before,
            commands_sent=sent,
            program_ticks=int(program_ticks),
            program_start_tick=start_tick,
            program_done=done,
            status=status,
            link=self.link.stats.to_dict(),
            program_name=program_name,
            elapsed_s=float(elapsed_s),
        )

    def run_program(self, program, **kwargs):
        """Run a :class:`lensmotion.program.MotionProgram`: its messages (``to_messages``: the moves, and the
        exposure trigger at ``exposure_start_s`` for ``exposure_s``), as :func:`lensmotion.hil.simulate_program`.

        Parameters
        ----------
        program : MotionProgram
        **kwargs
            Passed to :meth:`run_messages`.

        Returns
        -------
        RunResult
        """
        return self.run_messages(program.to_messages(), program_name=getattr(program, "name", ""), **kwargs)
