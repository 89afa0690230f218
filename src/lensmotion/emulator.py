"""Real-time lens-controller emulator: the host build of the firmware drives the lens model at 1 kHz on the wall clock.

The emulator is a serial device: bytes arriving on its line (:mod:`lensmotion.ports`) go to the firmware's UART,
bytes the firmware sends come out of it, and one :class:`lensmotion.rig.Rig` (firmware plus physical lens twin)
steps once per millisecond of wall-clock time. Exposed on a pseudo-terminal, any serial client
(``lensmotion device``, pyserial, a terminal program) talks to it as to hardware.

Each tick is one ``Rig.step``, exactly what the in-process simulation (:class:`lensmotion.hil.HilSession`) runs.
With the same seed and the same bytes arriving on the same ticks, the firmware and the lens therefore go through
exactly the same states as the simulation (:func:`replay` checks that from a recording).

Time: tick ``n`` is due at ``start + n`` ms. When the process falls behind (scheduling, a slow tick) the due
ticks run back to back until it has caught up, so the simulated time stays locked to the wall clock; ticks
run more than one period late are counted as overruns, with the largest lag.

The controller's program store is kept in a file (``store_path``): read at start, written atomically a little
after each change and at exit, so a stored program survives a restart as it survives a power cycle. The trigger
input can be pulsed like a camera's hot shoe every ``hot_shoe_every_s``, or set by a client of the wire socket
(:mod:`lensmotion.wires`), which also reports the trigger output's changes.

Line faults (:mod:`lensmotion.line_faults`), seeded, independent per direction. A host that disappears (``cut_host_after_s``): from a given tick on, every byte from the host is
dropped, counted from the tick the firmware starts running a program or from the emulator's start, so the
firmware's link watchdog has to stop the motion and hold the centre.
"""

from __future__ import annotations

import collections
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from lensmotion import protocol, units
from lensmotion.atomic import atomic_path, write_bytes_atomic
from lensmotion.line_faults import ByteFaults, FaultConfig
from lensmotion.rig import Rig
from lensmotion.seeding import recordable_seed, resolve_seed

__all__ = [
    "EmulatorStats",
    "Emulator",
    "EmulatorProcess",
    "load_recording",
    "replay",
]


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
    hot_shoe_pulses : int
        Pulses of the trigger input from ``hot_shoe_every_s``.
    store_saves : int
        Times the program store was written to ``store_path``.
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
    hot_shoe_pulses: int = 0
    store_saves: int = 0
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
    port : lensmotion.ports.PtyPort or lensmotion.ports.SerialPort or look-alike
        The line: ``read() -> bytes`` (non-blocking), ``write(data) -> bytes lost``.
    rng : int or numpy.random.Generator, optional
        Randomness of the lens model (as ``hil.simulate_program(..., rng=)``; default a fresh seed, recorded);
        the fault draws use generators derived from a seed.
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
    store_path : str or os.PathLike, optional
        File holding the controller's program store (its flash): loaded at start when it exists, saved
        atomically 20 ticks after the last change and at the end of :meth:`run`.
    hot_shoe_every_s : float, optional
        Pulse the trigger input every this many seconds, the first one period after the start (default None:
        never), for ``hot_shoe_pulse_s`` (default 0.01 s): low, as a hot shoe closing to ground, or high with
        ``hot_shoe_active_high`` (a camera's push-pull exposure-active output; the input then idles low).
    wire_socket : str or os.PathLike, optional
        Offer the trigger input and output on this Unix datagram socket (:class:`lensmotion.wires.WireServer`).
    clock, sleep : callable, optional
        Monotonic clock and sleep function (defaults from :mod:`time`).
    """

    def __init__(self, port, *, rng=None, lens=None, h2f=None, f2h=None, record=False, cut_host_after_s=None,
                 cut_host_from="program", store_path=None, hot_shoe_every_s=None, hot_shoe_pulse_s=0.01,
                 hot_shoe_active_high=False, wire_socket=None, clock=time.monotonic, sleep=time.sleep):
        self.port = port
        seed = resolve_seed(rng)
        self.seed = seed
        self.rig = Rig(lens, seed, record=False)
        self.firmware = self.rig.firmware
        self.lens = self.rig.lens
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
        self.store_path = None if store_path is None else Path(store_path)
        if self.store_path is not None and self.store_path.exists():
            image = self.store_path.read_bytes()
            if len(image) != self.firmware.store_size:
                raise ValueError(f"{self.store_path}: not a program store image (it has {len(image)} bytes, a store "
                                 f"{self.firmware.store_size})")
            self.firmware.load_store_image(image)
            self.firmware.reset()  # power-on with this flash: a program stored with arm_at_boot is armed now
        self._saved_generation = self.firmware.store_generation
        self._store_changed_tick = None
        self._hot_shoe = None
        if hot_shoe_every_s is not None:
            every = units.seconds_to_ticks(hot_shoe_every_s, strict=False)
            width = units.seconds_to_ticks(hot_shoe_pulse_s, strict=False)
            if not 1 <= width < every:
                raise ValueError(f"the hot-shoe pulse ({hot_shoe_pulse_s:g} s) must be at least a tick and shorter "
                                 f"than its period ({hot_shoe_every_s:g} s)")
            self._hot_shoe = (every, width, bool(hot_shoe_active_high))
            self.firmware.set_trigger_input(not hot_shoe_active_high)
        self._wire = None
        if wire_socket is not None:
            from lensmotion.wires import WireServer

            self._wire = WireServer(wire_socket)
        self._trigger_output = False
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
        if data and self.record:
            self._rx_log.append((n, data))
        self._drive_trigger_input(n)
        sent = self.rig.step(data)
        if self._wire is not None and self.rig.output.trigger != self._trigger_output:
            self._trigger_output = self.rig.output.trigger
            self._wire.output_changed(self._trigger_output, firmware.status().tick)
        self._persist_store(n)
        if self._cut_ticks is not None and self._cut_tick is None and firmware.status().state == "running":
            self._cut_tick = n + self._cut_ticks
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

    def _drive_trigger_input(self, n):
        """The hot-shoe pulses and the wire socket's requests, before tick ``n``."""
        if self._hot_shoe is not None:
            every, width, active_high = self._hot_shoe
            phase = n % every
            if n >= every and phase == 0:
                self.firmware.set_trigger_input(active_high)
                self.stats.hot_shoe_pulses += 1
            elif n >= every and phase == width:
                self.firmware.set_trigger_input(not active_high)
        if self._wire is not None:
            level = self._wire.poll()
            if level is not None:
                self.firmware.set_trigger_input(level)

    def _persist_store(self, n, force=False):
        """Save the store image when it changed, 20 ticks after its last change (or now, with ``force``)."""
        if self.store_path is None:
            return
        generation = self.firmware.store_generation
        if generation != self._saved_generation:
            self._saved_generation = generation
            self._store_changed_tick = n
        if self._store_changed_tick is not None and (force or n - self._store_changed_tick >= 20):
            write_bytes_atomic(self.store_path, self.firmware.store_image())
            self._store_changed_tick = None
            self.stats.store_saves += 1

    def close(self):
        """Save a changed store and close the wire socket."""
        self._persist_store(self.stats.ticks, force=True)
        if self._wire is not None:
            self._wire.close()
            self._wire = None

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
            self._persist_store(stats.ticks, force=True)
            if self._cut_tick is not None and stats.ticks > self._cut_tick:
                stats.host_cut_tick = int(self._cut_tick)
        return self.stats

    def save_recording(self, path):
        """Write the per-tick record, the bytes received and the statistics to ``path`` (``.npz``, atomically).

        Arrays: ``tick`` (firmware tick counter), ``reference_q8`` (n, 2), ``measured`` (n, 2) ADC positions,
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


def replay(rx, n_ticks, rng, lens=None):
    """Run the in-process simulation (``hil.HilSession``) on recorded input: the same bytes on the same ticks.

    Parameters
    ----------
    rx : list of (int, bytes)
        Bytes and the tick before which they reached the firmware (``load_recording(...)["rx"]``).
    n_ticks : int
        Ticks to simulate.
    rng : int
        Lens model seed of the emulator run (its recorded ``seed``).
    lens : LensParams, optional

    Returns
    -------
    lensmotion.hil.HilSession
        The session after ``n_ticks``: its ``telemetry_samples``, ``replies`` and ``lens.trace()``.
    """
    from lensmotion.hil import HilSession

    session = HilSession(lens=lens, rng=rng)
    pending = collections.deque(sorted(rx, key=lambda item: item[0]))
    for tick in range(int(n_ticks)):
        while pending and pending[0][0] <= tick:
            session.deliver(pending.popleft()[1])
        session.run_ticks(1, heartbeat_ticks=0)
    return session


def _exit_with_parent():
    """In the child, before exec (Linux): have the kernel send SIGTERM when the parent dies, so that an emulator
    started by a process that is killed (a timed-out test run) does not go on ticking on its own."""
    import ctypes
    import signal

    pr_set_pdeathsig = 1
    ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, int(signal.SIGTERM), 0, 0, 0)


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
        self.process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                        preexec_fn=_exit_with_parent if sys.platform == "linux" else None)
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
