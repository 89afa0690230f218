"""Real-time lens-controller emulator: the host build of the firmware drives the lens model at 1 kHz on the wall clock.

The emulator is a serial device: bytes arriving on its port go to the firmware's UART, bytes the firmware
sends come out of it, and the firmware's control loop runs against the physical lens twin
(:class:`lensmotion.lens_model.LensModel`) one tick per millisecond of wall-clock time. Exposed on a
pseudo-terminal, any serial client (``lensmotion device``, pyserial, a terminal program) talks to it as to
hardware.

Each tick ``n`` does what the in-process simulation (:class:`lensmotion.hil.HilSession`) does: deliver the
bytes that arrived before it, run the firmware tick on the ADC readings (positions) of the previous tick, step the lens
model one tick with the resulting drive, and send what the firmware transmitted. With the same seed and the
same bytes arriving on the same ticks, the firmware and the lens therefore go through exactly the same states
as the simulation (:func:`replay` checks that from a recording).

Time: tick ``n`` is due at ``start + n`` ms. When the process falls behind (scheduling, a slow tick) the due
ticks run back to back until it has caught up, so the simulated time stays locked to the wall clock; ticks
run more than one period late are counted as overruns, with the largest lag.

Fault injection (:class:`ByteFaults`), seeded, independent per direction: each byte is dropped, corrupted
(XOR with a random non-zero byte) or duplicated with the given probabilities, and delayed by ``delay_ticks``
(with probability ``delay_rate``; the bytes behind a delayed byte wait with it, as a serial line keeps
order). A host that disappears (``cut_host_after_s``): from a given tick on, every byte from the host is
dropped, counted from the tick the firmware starts running a program or from the emulator's start, so the
firmware's link watchdog has to stop the motion and hold the centre.
"""

from __future__ import annotations

import collections
import json
import math
import os
import time
import tty
from dataclasses import asdict, dataclass, field

import numpy as np

from lensmotion import protocol, units
from lensmotion.atomic import atomic_path
from lensmotion.link import DEFAULT_BAUDRATE
from lensmotion.seeding import recordable_seed, resolve_seed

__all__ = [
    "FaultConfig",
    "ByteFaults",
    "EmulatorStats",
    "PtyPort",
    "SerialPort",
    "Emulator",
    "EmulatorProcess",
    "InlinePort",
    "load_recording",
    "replay",
]


@dataclass(frozen=True)
class FaultConfig:
    """Fault injection of one direction of the line.

    Parameters
    ----------
    drop_rate, corrupt_rate, duplicate_rate : float
        Probability per byte of losing it, of flipping some of its bits, of sending it twice (0..1).
    delay_ticks : int
        Latency in 1 ms ticks added to a delayed byte (0: none).
    delay_rate : float
        Probability per byte of being delayed (1: a constant latency for every byte).
    """

    drop_rate: float = 0.0
    corrupt_rate: float = 0.0
    duplicate_rate: float = 0.0
    delay_ticks: int = 0
    delay_rate: float = 1.0

    def __post_init__(self):
        for name in ("drop_rate", "corrupt_rate", "duplicate_rate", "delay_rate"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
                raise ValueError(f"{name} must be a probability in 0..1, got {value!r}")
        if int(self.delay_ticks) != self.delay_ticks or self.delay_ticks < 0:
            raise ValueError(f"delay_ticks must be a non-negative whole number, got {self.delay_ticks!r}")

    @property
    def active(self):
        """Whether any fault is injected."""
        return bool(self.drop_rate or self.corrupt_rate or self.duplicate_rate or self.delay_ticks)


class ByteFaults:
    """One direction of a faulty serial line: bytes go in on a tick and come out, damaged, on a later tick.

    Parameters
    ----------
    config : FaultConfig
    rng : int or numpy.random.Generator, optional
        Seed or generator of the fault draws.

    Attributes
    ----------
    dropped, corrupted, duplicated, delayed : int
        Bytes affected so far.
    """

    def __init__(self, config, rng=None):
        self.config = config
        self._rng = np.random.default_rng(rng)
        self._queue = collections.deque()
        self._last_release = 0
        self.dropped = self.corrupted = self.duplicated = self.delayed = 0

    def push(self, data, tick):
        """Put ``data`` on the line at ``tick``."""
        if not data:
            return
        c = self.config
        if not c.active:
            self._queue.append((tick, bytes(data)))
            return
        values = np.frombuffer(bytes(data), dtype=np.uint8).copy()
        draws = self._rng.random((values.size, 4))
        flips = self._rng.integers(1, 256, size=values.size, dtype=np.uint8)
        corrupt = draws[:, 1] < c.corrupt_rate
        values[corrupt] ^= flips[corrupt]
        keep = draws[:, 0] >= c.drop_rate
        repeat = np.where(keep, 1 + (draws[:, 2] < c.duplicate_rate), 0)
        delayed = (draws[:, 3] < c.delay_rate) & keep if c.delay_ticks else np.zeros(values.size, bool)
        self.dropped += int((~keep).sum())
        self.corrupted += int((corrupt & keep).sum())
        self.duplicated += int((repeat == 2).sum())
        self.delayed += int(delayed.sum())
        out = np.repeat(values, repeat)
        release = np.repeat(np.where(delayed, tick + int(c.delay_ticks), tick), repeat)
        if out.size == 0:
            return
        release = np.maximum.accumulate(np.maximum(release, self._last_release))
        self._last_release = int(release[-1])
        edges = np.flatnonzero(np.diff(release)) + 1
        for chunk, at in zip(np.split(out, edges), release[np.r_[0, edges]]):
            self._queue.append((int(at), chunk.tobytes()))

    def pop(self, tick):
        """Bytes that leave the line by ``tick`` (in order)."""
        out = []
        queue = self._queue
        while queue and queue[0][0] <= tick:
            out.append(queue.popleft()[1])
        return b"".join(out)

    def counts(self):
        """The fault counters as a dict."""
        return {"dropped": self.dropped, "corrupted": self.corrupted, "duplicated": self.duplicated,
                "delayed": self.delayed}


class PtyPort:
    """The device end of a pseudo-terminal: clients open :attr:`path` as a serial port.

    The emulator keeps the client end open itself, so clients may come and go; while none reads, bytes
    written fill the terminal's buffer and then are lost (counted), as on a UART nobody listens to.
    """

    def __init__(self):
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        tty.setraw(self._master)
        os.set_blocking(self._master, False)
        #: File system path of the client end (``/dev/pts/N``).
        self.path = os.ttyname(self._slave)

    def read(self):
        """Everything that arrived (non-blocking; ``b""`` if nothing)."""
        chunks = []
        while True:
            try:
                data = os.read(self._master, 65536)
            except (BlockingIOError, InterruptedError):
                break
            if not data:
                break
            chunks.append(data)
        return b"".join(chunks)

    def write(self, data):
        """Send ``data`` without blocking; return the number of bytes that did not fit (lost)."""
        view = memoryview(data)
        while view:
            try:
                written = os.write(self._master, view)
            except (BlockingIOError, InterruptedError):
                return len(view)
            view = view[written:]
        return 0

    def close(self):
        """Close both ends."""
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass


class SerialPort:
    """An existing serial port (a real UART adapter, a pyserial URL) as the emulator's line."""

    def __init__(self, url, baudrate=DEFAULT_BAUDRATE):
        import serial

        try:
            self._port = serial.serial_for_url(url, baudrate=baudrate, timeout=0, write_timeout=0)
        except (serial.SerialException, ValueError) as error:
            raise ValueError(f"cannot open serial port {url!r}: {error}") from error
        self.path = url

    def read(self):
        """Everything that arrived (non-blocking)."""
        waiting = self._port.in_waiting
        return self._port.read(waiting) if waiting else b""

    def write(self, data):
        """Send ``data``; return the number of bytes that did not fit."""
        import serial

        try:
            written = self._port.write(data) or 0
        except serial.SerialTimeoutException:
            written = 0
        return len(data) - written

    def close(self):
        """Close the port."""
        self._port.close()


@dataclass
class EmulatorStats:
    """What an emulator run did.

    Attributes
    ----------
    ticks : int
        Control ticks run.
    wall_s : float
        Wall-clock time of the run.
    overruns : int
        Ticks that ran more than one tick period after they were due.
    max_lag_ms : float
        Largest delay of a tick after its due time.
    mean_tick_us : float
        Mean compute time of one tick (firmware + lens model + I/O).
    rx_bytes, tx_bytes : int
        Bytes received from the host / sent by the firmware (before fault injection).
    tx_bytes_lost : int
        Bytes that did not fit the port (nobody reading).
    faults_h2f, faults_f2h : dict
        Injected fault counts per direction.
    host_cut_tick : int or None
        Tick from which the host's bytes were dropped (``cut_host_after_s``; None: not cut).
    host_bytes_cut : int
        Bytes from the host dropped by the cut (not counted in ``rx_bytes``).
    seed : int or None
        Seed of the lens model and the fault draws (None when a Generator was given).
    """

    ticks: int = 0
    wall_s: float = 0.0
    overruns: int = 0
    max_lag_ms: float = 0.0
    mean_tick_us: float = 0.0
    rx_bytes: int = 0
    tx_bytes: int = 0
    tx_bytes_lost: int = 0
    faults_h2f: dict = field(default_factory=dict)
    faults_f2h: dict = field(default_factory=dict)
    host_cut_tick: int = None
    host_bytes_cut: int = 0
    seed: int = None

    def to_dict(self):
        """The statistics as a JSON-ready dict."""
        return asdict(self)


_RECORD_FIELDS = ("tick", "reference_q8", "measured", "drive", "trigger", "state", "fault", "queue_depth", "rx_errors")
_STATE_CODES = protocol.SPEC.enums["state"]
_FAULT_CODES = protocol.SPEC.enums["fault"]


class Emulator:
    """The firmware and the lens model in real time behind a serial line.

    Parameters
    ----------
    port : PtyPort or SerialPort or look-alike
        The line: ``read() -> bytes`` (non-blocking), ``write(data) -> bytes lost``.
    seed : int or numpy.random.Generator, optional
        Seed of the lens model (as ``hil.simulate_program(..., seed=)``); the fault draws use generators
        derived from it.
    lens : LensParams, optional
        Lens model parameters.
    h2f, f2h : FaultConfig, optional
        Fault injection host-to-firmware and firmware-to-host (default none).
    record : bool, optional
        Keep a per-tick record of the controller and every byte the firmware received (for tests and
        :func:`replay`).
    cut_host_after_s : float, optional
        A host that disappears: drop every byte from the host from this long after ``cut_host_from`` on
        (default None: never). The firmware still transmits.
    cut_host_from : {'program', 'emulator'}, optional
        What ``cut_host_after_s`` counts from: the first tick the firmware runs a program (default), or the
        emulator's start.
    clock, sleep : callable, optional
        Monotonic clock and sleep function (defaults from :mod:`time`).
    """

    def __init__(self, port, *, seed=None, lens=None, h2f=None, f2h=None, record=False, cut_host_after_s=None,
                 cut_host_from="program", clock=time.monotonic, sleep=time.sleep):
        from lensmotion.firmware import Firmware
        from lensmotion.lens_model import LensModel, LensParams

        self.port = port
        seed = resolve_seed(seed)
        self.seed = seed
        self.lens = LensModel(LensParams() if lens is None else lens, rng=seed, record=False)
        self.firmware = Firmware()
        self.firmware.reset()
        centre = float(units.CENTRE_POSITION)
        self._sensor = self.lens.reset((centre, centre))
        # The fault draws get their own streams (seed plus a fixed tag), so the lens model's stream is the HIL's.
        fault_seed = None if seed is None or isinstance(seed, np.random.Generator) else [int(seed), 0x4C4E4B]
        h2f_seq, f2h_seq = np.random.SeedSequence(fault_seed).spawn(2)
        self.h2f = ByteFaults(h2f or FaultConfig(), np.random.default_rng(h2f_seq))
        self.f2h = ByteFaults(f2h or FaultConfig(), np.random.default_rng(f2h_seq))
        self.record = bool(record)
        if cut_host_from not in ("program", "emulator"):
            raise ValueError(f"cut_host_from must be 'program' or 'emulator', got {cut_host_from!r}")
        self._cut_ticks = None
        self._cut_tick = None
        if cut_host_after_s is not None:
            if not (isinstance(cut_host_after_s, (int, float)) and math.isfinite(cut_host_after_s)
                    and cut_host_after_s >= 0):
                raise ValueError(f"cut_host_after_s must be a non-negative number of seconds, got {cut_host_after_s!r}")
            self._cut_ticks = int(units.seconds_to_ticks(cut_host_after_s, strict=False))
            if cut_host_from == "emulator":
                self._cut_tick = self._cut_ticks
        self.clock = clock
        self.sleep = sleep
        self.stats = EmulatorStats(seed=recordable_seed(seed))
        self._records = {name: [] for name in _RECORD_FIELDS}
        self._rx_log = []
        self._compute_s = 0.0

    def step(self):
        """Run the next tick: deliver due bytes, firmware tick, lens step, send the firmware's output."""
        n = self.stats.ticks
        firmware = self.firmware
        data = self.h2f.pop(n)
        if data:
            firmware.receive(data)
            if self.record:
                self._rx_log.append((n, data))
        output = firmware.tick(self._sensor)
        self._sensor = self.lens.step(output.drive_duty)
        if self._cut_ticks is not None and self._cut_tick is None and firmware.status().state == "running":
            self._cut_tick = n + self._cut_ticks
        sent = firmware.transmit()
        if sent:
            self.stats.tx_bytes += len(sent)
            self.f2h.push(sent, n)
        out = self.f2h.pop(n)
        if out:
            self.stats.tx_bytes_lost += self.port.write(out)
        if self.record:
            status = firmware.status()
            rec = self._records
            rec["tick"].append(status.tick)
            rec["reference_q8"].append(status.reference_positions_q8)
            rec["measured"].append(status.measured_positions)
            rec["drive"].append(status.drive_duty)
            rec["trigger"].append(status.trigger)
            rec["state"].append(_STATE_CODES.get(status.state, -1))
            rec["fault"].append(_FAULT_CODES.get(status.fault, -1))
            rec["queue_depth"].append(status.queue_depth)
            rec["rx_errors"].append(status.rx_errors)
        self.stats.ticks = n + 1

    def receive(self, data):
        """Bytes arrived from the host before the next tick (they pass the host-to-firmware fault injection)."""
        if not data:
            return
        if self._cut_tick is not None and self.stats.ticks >= self._cut_tick:
            self.stats.host_bytes_cut += len(data)
            return
        self.stats.rx_bytes += len(data)
        self.h2f.push(data, self.stats.ticks)

    def run(self, duration_s=None, stop=None):
        """Run in real time until ``duration_s`` has passed or ``stop()`` returns True.

        Parameters
        ----------
        duration_s : float, optional
            Wall-clock run time (default: until stopped).
        stop : callable, optional
            Checked between ticks (e.g. ``threading.Event().is_set``).

        Returns
        -------
        EmulatorStats
        """
        clock = self.clock
        start = clock()
        first_tick = self.stats.ticks
        period = units.TICK_S
        end_tick = None if duration_s is None else first_tick + units.seconds_to_ticks(duration_s, strict=False)
        lag_max = 0.0
        try:
            while end_tick is None or self.stats.ticks < end_tick:
                if stop is not None and stop():
                    break
                now = clock()
                due = first_tick + int((now - start) / period)
                if self.stats.ticks > due:
                    self.sleep(max(0.0, start + (self.stats.ticks - first_tick) * period - now))
                    continue
                while self.stats.ticks <= due and (end_tick is None or self.stats.ticks < end_tick):
                    # Read before every tick, also when catching up, so the host is heard during a catch-up.
                    self.receive(self.port.read())
                    lag = clock() - (start + (self.stats.ticks - first_tick) * period)
                    if lag > period:
                        self.stats.overruns += 1
                    lag_max = max(lag_max, lag)
                    began = clock()
                    self.step()
                    self._compute_s += clock() - began
        finally:
            stats = self.stats
            elapsed = clock() - start
            lag_max = max(lag_max, elapsed - (stats.ticks - first_tick) * period)
            stats.wall_s += elapsed
            stats.max_lag_ms = max(stats.max_lag_ms, lag_max * 1e3)
            stats.mean_tick_us = self._compute_s / stats.ticks * 1e6 if stats.ticks else 0.0
            stats.faults_h2f = self.h2f.counts()
            stats.faults_f2h = self.f2h.counts()
            if self._cut_tick is not None and stats.ticks > self._cut_tick:
                stats.host_cut_tick = int(self._cut_tick)
        return self.stats

    def save_recording(self, path):
        """Write the per-tick record, the bytes received and the statistics to ``path`` (``.npz``, atomically).

        Arrays: ``tick`` (firmware tick counter), ``reference_q8`` (n, 2), ``measured`` (n, 2) ADC readings (positions),
        ``drive`` (n, 2) duty, ``trigger``, ``state`` and ``fault`` (enum codes), ``queue_depth``, ``rx_errors``
        (frames refused with a nak so far);
        ``rx_ticks`` / ``rx_offsets`` / ``rx_bytes``: the emulator tick before which each chunk of bytes
        reached the firmware and the chunks concatenated; ``stats_json``.

        Parameters
        ----------
        path : str or os.PathLike
            The ``.npz`` file.
        """
        if not self.record:
            raise ValueError("this emulator was created with record=False")
        rec = self._records
        chunks = [data for _, data in self._rx_log]
        offsets = np.cumsum([0] + [len(c) for c in chunks]).astype(np.int64)
        arrays = {
            "tick": np.array(rec["tick"], dtype=np.int64),
            "reference_q8": np.array(rec["reference_q8"], dtype=np.int64).reshape(-1, 2),
            "measured": np.array(rec["measured"], dtype=np.int64).reshape(-1, 2),
            "drive": np.array(rec["drive"], dtype=np.int64).reshape(-1, 2),
            "trigger": np.array(rec["trigger"], dtype=bool),
            "state": np.array(rec["state"], dtype=np.int64),
            "fault": np.array(rec["fault"], dtype=np.int64),
            "queue_depth": np.array(rec["queue_depth"], dtype=np.int64),
            "rx_errors": np.array(rec["rx_errors"], dtype=np.int64),
            "rx_ticks": np.array([t for t, _ in self._rx_log], dtype=np.int64),
            "rx_offsets": offsets,
            "rx_bytes": np.frombuffer(b"".join(chunks), dtype=np.uint8),
            "seed": np.array(-1 if not isinstance(self.seed, (int, np.integer)) else int(self.seed)),
            "stats_json": np.array(json.dumps(self.stats.to_dict())),
        }
        with atomic_path(path) as temporary:
            with open(temporary, "wb") as handle:
                np.savez_compressed(handle, **arrays)
        return path


def load_recording(path):
    """Read :meth:`Emulator.save_recording` output: a dict of arrays, ``rx`` as a list of (tick, bytes), ``stats``."""
    with np.load(path) as data:
        out = {name: data[name] for name in data.files}
    raw = out.pop("rx_bytes").tobytes()
    offsets = out.pop("rx_offsets")
    out["rx"] = [(int(t), raw[offsets[i] : offsets[i + 1]]) for i, t in enumerate(out.pop("rx_ticks"))]
    out["stats"] = json.loads(str(out.pop("stats_json")))
    return out


def replay(rx, n_ticks, seed, lens=None):
    """Run the in-process simulation (``hil.HilSession``) on recorded input: the same bytes on the same ticks.

    Parameters
    ----------
    rx : list of (int, bytes)
        Bytes and the tick before which they reached the firmware (``load_recording(...)["rx"]``).
    n_ticks : int
        Ticks to simulate.
    seed : int
        Lens model seed of the emulator run.
    lens : LensParams, optional

    Returns
    -------
    lensmotion.hil.HilSession
        The session after ``n_ticks``: its ``telemetry_samples``, ``replies`` and ``lens.trace()``.
    """
    from lensmotion.hil import HilSession

    session = HilSession(lens=lens, seed=seed)
    pending = collections.deque(sorted(rx, key=lambda item: item[0]))
    for tick in range(int(n_ticks)):
        while pending and pending[0][0] <= tick:
            session.deliver(pending.popleft()[1])
        session.run_ticks(1, heartbeat_ticks=0)
    return session


class EmulatorProcess:
    """``lensmotion emulate --pty`` in a child process: start it, learn its port path, stop it, read its statistics.

    Parameters
    ----------
    *args : str
        Extra command-line options of ``lensmotion emulate`` (``"--seed", "3"``, ``"--drop-rate", "0.01"``, ...).
    python : str, optional
        Interpreter to run (default: this one).
    start_timeout_s : float, optional
        How long to wait for the path line (default 30 s).

    Examples
    --------
    >>> with EmulatorProcess("--seed", "1") as emulator:     # doctest: +SKIP
    ...     Device(emulator.path).connect()
    """

    def __init__(self, *args, python=None, start_timeout_s=30.0):
        import selectors
        import subprocess
        import sys

        command = [python or sys.executable, "-m", "lensmotion", "emulate", "--pty", *map(str, args)]
        self.process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        selector = selectors.DefaultSelector()
        selector.register(self.process.stdout, selectors.EVENT_READ)
        ready = selector.select(timeout=start_timeout_s)
        selector.close()
        line = self.process.stdout.readline().strip() if ready else ""
        if not line:
            self.process.kill()
            _, errors = self.process.communicate()
            raise RuntimeError(f"lensmotion emulate did not start: {errors.strip()[-2000:]}")
        #: Path of the emulator's pseudo-terminal.
        self.path = line
        #: Statistics the emulator printed on exit (after :meth:`stop`).
        self.stats = None
        #: Its stderr (after :meth:`stop`).
        self.stderr = ""

    def stop(self, timeout_s=30.0):
        """Ask the emulator to exit (SIGTERM), wait, and return its statistics dict."""
        import signal

        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
        out, self.stderr = self.process.communicate(timeout=timeout_s)
        lines = [line for line in out.splitlines() if line.strip()]
        if self.process.returncode != 0 or not lines:
            raise RuntimeError(f"lensmotion emulate failed ({self.process.returncode}): {self.stderr.strip()[-2000:]}")
        self.stats = json.loads(lines[-1])
        return self.stats

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        if self.process.poll() is None:
            self.process.kill()
            self.process.communicate()


class _Wire:
    """The emulator's side of an in-memory line: what the host wrote, and a buffer for what the firmware sends."""

    def __init__(self):
        self.inbound = bytearray()
        self.outbound = bytearray()

    def read(self):
        data = bytes(self.inbound)
        self.inbound.clear()
        return data

    def write(self, data):
        self.outbound += data
        return 0


class InlinePort:
    """A pyserial look-alike with an emulator inside the same process: no pty, no thread.

    Every ``read`` first runs the emulator's ticks that are due by the wall clock (so the firmware ticks at
    1 kHz of real time while the host reads), then returns what the firmware sent. For tests and notebooks.

    Parameters
    ----------
    **kwargs
        Passed to :class:`Emulator` (``seed``, ``lens``, ``h2f``, ``f2h``, ``record``).

    Attributes
    ----------
    emulator : Emulator
    """

    def __init__(self, clock=time.monotonic, **kwargs):
        self._wire = _Wire()
        self.emulator = Emulator(self._wire, clock=clock, **kwargs)
        self._clock = clock
        self._start = clock()
        #: pyserial's port name attribute.
        self.port = "inline"

    def _catch_up(self):
        emulator = self.emulator
        due = int((self._clock() - self._start) / units.TICK_S)
        while emulator.stats.ticks <= due:
            emulator.receive(self._wire.read())
            emulator.step()

    def write(self, data):
        """Bytes from the host to the controller."""
        self._wire.inbound += bytes(data)
        return len(data)

    @property
    def in_waiting(self):
        """Bytes ready to read."""
        self._catch_up()
        return len(self._wire.outbound)

    def read(self, size=1):
        """Up to ``size`` bytes from the controller (after running the due ticks)."""
        self._catch_up()
        out = bytes(self._wire.outbound[:size])
        del self._wire.outbound[:size]
        return out

    def reset_input_buffer(self):
        """Drop unread bytes."""
        self._catch_up()
        self._wire.outbound.clear()

    def close(self):
        """Nothing to release."""
