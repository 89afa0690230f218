"""Hardware-in-the-loop simulation: the compiled lens firmware drives the physical lens model in simulated time.

The host side talks to the firmware only through the serial protocol: a motion program becomes protocol messages
(``MotionProgram.to_messages``), framed by one ``protocol.Encoder``, that arrive through ``Firmware.receive``;
acknowledgements, telemetry and completion reports come back through ``Firmware.transmit`` and are decoded with
``protocol.FrameDecoder``. In
each 1 kHz tick the firmware reads the ADC positions the lens model sampled at the end of the previous tick and
returns the PWM duty the model applies during this tick::

    sensor = lens.reset(centre)
    every tick n:   drive, trigger = firmware.tick(sensor)     # firmware reference r_n, PID, sequencer
                    sensor = lens.step(drive)                  # physics over [n, n + 1) ms at 20 kHz

Time 0 of a ``HilResult`` is the first simulated tick. The firmware first holds the element at the centre for
``idle_s`` (the integrator settles), then the program is loaded and started; the program's first command runs
at ``program_start_tick`` and the camera exposure is the firmware's trigger output (``exposure_trigger_tick``
onwards), which the program's ``exposure_start_s`` places after its pre-roll hold.
"""

from __future__ import annotations

import collections
import csv
import io
import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from lensmotion import protocol, units
from lensmotion.atomic import atomic_path, write_text_atomic
from lensmotion.lens_model import LensParams
from lensmotion.rig import Rig
from lensmotion.seeding import recordable_seed, resolve_seed
from lensmotion.telemetry import Telemetry

__all__ = [
    "HilError",
    "HilSession",
    "gravity_axis_config",
    "HilResult",
    "simulate_program",
    "simulate_stored_program",
    "repeatability",
]


class HilError(RuntimeError):
    """The simulation could not run the program (firmware refused it, or it never completed)."""


class HilSession:
    """A host session with one :class:`~lensmotion.rig.Rig`: messages in, replies and telemetry decoded, tick by tick.

    Parameters
    ----------
    lens : LensParams, optional
        Physical parameters of the lens model.
    rng : int or numpy.random.Generator, optional
        Randomness of the lens model (friction draw, sensor noise, jitter).
    firmware : lensmotion.firmware.Firmware, optional
        A firmware instance to use (default: a new one from the host library); it is reset.
    start_positions : tuple of float, optional
        Where the element rests when the simulation starts (default the centre, where the idle firmware
        holds it).
    lens_engine : {'auto', 'native', 'python'}, optional
        The lens model's engine (default the C tick where it loads; see :class:`lensmotion.lens_model.LensModel`).

    Notes
    -----
    Frames the host sends are delivered to the firmware before the next tick. Everything the firmware
    transmits is decoded after every tick: acks and naks answer :attr:`sent` (:attr:`results`), telemetry goes to
    :attr:`telemetry_samples`, the rest (status, program_done, fault_report, identify_response) to
    :attr:`replies`.
    """

    def __init__(self, lens=None, rng=None, firmware=None, start_positions=None, *, lens_engine="auto"):
        self.rig = Rig(lens, rng, firmware, start_positions, lens_engine=lens_engine)
        self._encoder = protocol.Encoder()
        self._decoder = protocol.FrameDecoder()
        self._pending = bytearray()
        self._stream = collections.deque()
        #: Free move-queue slots the firmware reported in its latest ack (its capacity before any).
        self.queue_free = self.rig.firmware.limits().queue_capacity
        #: Every message sent as (name, sequence number), in order.
        self.sent = []
        #: The firmware's answer to each of :attr:`sent` (``"ok"``, an error name, or None while none came).
        self.results = []
        self._unanswered = collections.deque()
        #: Decoded non-telemetry frames from the firmware as (simulation tick, Frame).
        self.replies = []
        #: Malformed frames from the firmware as (simulation tick, FrameError).
        self.frame_errors = []
        #: Telemetry as (simulation tick when received, fields dict).
        self.telemetry_samples = []
        self.trigger = []
        self.drive = []
        self._firmware_tick_base = None

    @property
    def lens(self):
        """The rig's :class:`~lensmotion.lens_model.LensModel`."""
        return self.rig.lens

    @property
    def firmware(self):
        """The rig's :class:`~lensmotion.firmware.Firmware`."""
        return self.rig.firmware

    @property
    def tick(self):
        """Ticks simulated so far (the next tick's number)."""
        return self.rig.tick

    # ------------------------------------------------------------------ host -> firmware
    def next_seq(self):
        """Sequence number the next host frame gets (uint8, wraps)."""
        return self._encoder.next_seq

    def send(self, message, /, **fields):
        """Frame one host message with the next sequence number and queue it for the firmware.

        Parameters
        ----------
        message : lensmotion.protocol.Message or str
            The message, or its name from ``protocol/messages.txt`` with ``fields``.
        **fields
            The message's fields (firmware units), when ``message`` is a name.

        Returns
        -------
        int
            The sequence number used.
        """
        if not isinstance(message, protocol.Message):
            message = protocol.Message(message, **fields)
        elif fields:
            raise TypeError("give fields only with a message name")
        seq = self._encoder.next_seq
        self._pending += self._encoder.encode(message)
        self._unanswered.append(len(self.sent))
        self.sent.append((message.name, seq))
        self.results.append(None)
        return seq

    def stream(self, messages):
        """Load a program as a host streams it: the moves that fit the queue and the ``start`` now, the rest
        before later ticks as the acks' ``queue_free`` allows (Klipper-style credit, no queue overflow).

        Parameters
        ----------
        messages : sequence of lensmotion.protocol.Message
            Moves followed by one ``start`` (``MotionProgram.to_messages()``).
        """
        messages = list(messages)
        if not messages or messages[-1].name != "start":
            raise ValueError("a streamed program is moves followed by one start")
        moves, start = messages[:-1], messages[-1]
        first = moves[:self.queue_free]
        for message in first:
            self.send(message)
        self.queue_free -= len(first)
        self.send(start)
        self._stream.extend(moves[len(first):])

    @property
    def streaming(self):
        """Moves of a streamed program not sent yet."""
        return len(self._stream)

    def _answer(self, frame):
        """Pair an ack or nak with the oldest unanswered message of its sequence number (numbers wrap at 256)."""
        value = frame["result"] if frame.name == "ack" else frame["error"]
        if frame.name == "ack":
            self.queue_free = frame["queue_free"]
        while self._unanswered:
            index = self._unanswered.popleft()
            if self.sent[index][1] == frame["seq"]:
                self.results[index] = protocol.SPEC.enum_label("result", value)
                return
            self.results[index] = "no_reply"

    def _feed(self):
        """Send as many streamed moves as the last reported queue space takes."""
        while self._stream and self.queue_free > 0:
            self.send(self._stream.popleft())
            self.queue_free -= 1

    def deliver(self, data):
        """Queue raw line bytes for the firmware as they are (a recording's bytes, garbage, broken frames).

        They bypass the encoder, so its sequence numbering is not advanced.

        Parameters
        ----------
        data : bytes-like
            What arrives on the firmware's UART before the next tick.
        """
        self._pending += bytes(data)

    def schedule_trigger_input(self, time_s, level):
        """Change the controller's trigger input (the camera's hot shoe) at simulated time ``time_s``.

        Parameters
        ----------
        time_s : float
            When (s, 0 = the first simulated tick); the firmware sees it on tick ``ceil(time_s / TICK_S)``.
        level : bool
            True high (the idle, pulled-up level), False low (a hot shoe's contact closed).
        """
        self.rig.schedule_trigger_input(time_s, level)

    # ------------------------------------------------------------------ time
    def run_ticks(self, n_ticks, *, until=None, until_reply=None, heartbeat_ticks=100):
        """Advance the firmware and the lens by ``n_ticks`` control ticks.

        Ticks between two events of the host (a heartbeat due, a streamed move to send, a reply to read, a
        trigger input change) run as one :meth:`lensmotion.rig.Rig.run`, in C with the native lens model; the
        states are those of tick-by-tick stepping.

        Parameters
        ----------
        n_ticks : int
            Maximum number of ticks to run.
        until : callable, optional
            ``until(session) -> bool``, checked after each tick; stop early when it returns True (the ticks then
            run one at a time).
        until_reply : callable, optional
            ``until_reply(frame) -> bool``, checked on each reply that arrives in these ticks (what goes to
            :attr:`replies`: not telemetry, acks or naks); stop after the tick that brought one for which it returns
            True.
        heartbeat_ticks : int, optional
            Send a ``heartbeat`` this often so the firmware's link watchdog stays quiet (0: never).

        Returns
        -------
        int
            Ticks actually run.
        """
        rig = self.rig
        n_ticks = int(n_ticks)
        done = 0
        while done < n_ticks:
            if heartbeat_ticks and rig.tick % heartbeat_ticks == 0 and rig.tick > 0:
                self.send("heartbeat")
            self._feed()
            chunk = 1 if until is not None else n_ticks - done
            if heartbeat_ticks:
                chunk = min(chunk, heartbeat_ticks - rig.tick % heartbeat_ticks)
            first_tick = rig.tick
            ticks, sent, sent_ends, drive, trigger = rig.run(chunk, bytes(self._pending), stop_on_reply=True)
            self._pending.clear()
            self.drive.extend(map(tuple, drive.tolist()))
            self.trigger.extend(trigger.tolist())
            if self._firmware_tick_base is None:
                self._firmware_tick_base = int(rig.firmware.status().tick) - (ticks - 1)
            first_reply = len(self.replies)
            self._collect(sent, first_tick, sent_ends)
            done += ticks
            if until is not None and until(self):
                return done
            if until_reply is not None and any(until_reply(frame) for _, frame in self.replies[first_reply:]):
                return done
        return n_ticks

    def _collect(self, data, first_tick, tick_ends):
        """Decode what the firmware sent over ticks from ``first_tick`` on; ``tick_ends[j]``: bytes up to tick j."""
        if not data:
            return
        ends = []
        events = self._decoder.feed(data, ends)
        ticks = first_tick + np.searchsorted(tick_ends, ends, side="left").clip(0, len(tick_ends) - 1)
        for event, tick in zip(events, ticks.tolist()):
            if isinstance(event, protocol.FrameError):
                self.frame_errors.append((tick, event))
                continue
            if event.name in ("ack", "nak"):
                self._answer(event)
            elif event.name == "telemetry":
                self.telemetry_samples.append((tick, event.fields))
            else:
                self.replies.append((tick, event))

    # ------------------------------------------------------------------ queries
    def replies_named(self, name):
        """Decoded replies with the given message name, as (simulation tick, Frame)."""
        return [(tick, frame) for tick, frame in self.replies if frame.name == name]

    def result_for(self, seq):
        """The firmware's answer to the latest host frame numbered ``seq``.

        Parameters
        ----------
        seq : int
            Sequence number of the frame (0..255).

        Returns
        -------
        str or None
            ``"ok"``, an error enum name, ``"no_reply"``, or None if no answer yet.
        """
        for index in range(len(self.sent) - 1, -1, -1):
            if self.sent[index][1] == seq:
                return self.results[index]
        return None

    def telemetry(self, program_start_tick=None):
        """All telemetry received so far as a :class:`lensmotion.telemetry.Telemetry`.

        Parameters
        ----------
        program_start_tick : int, optional
            Simulation tick of the program's first command (its ``program_tick`` 0); default the first sample
            with the running flag.
        """
        base = 0 if self._firmware_tick_base is None else self._firmware_tick_base
        start = None if program_start_tick is None else base + int(program_start_tick)
        return Telemetry.from_samples((fields for _, fields in self.telemetry_samples), start)

    def firmware_tick_of(self, tick):
        """The firmware's tick counter at simulation tick ``tick`` (the first simulated tick is 0)."""
        return (0 if self._firmware_tick_base is None else self._firmware_tick_base) + int(tick)

    def faults(self):
        """Names of the faults the firmware reported (``fault_report`` / faulted ``program_done``), in order."""
        names = []
        for _, frame in self.replies:
            if frame.name in ("fault_report", "program_done") and frame["fault"]:
                name = protocol.SPEC.enum_name("fault", frame["fault"])
                if name not in names:
                    names.append(name)
        return names


def _trigger_window(trigger):
    """First asserted tick and the number of consecutive asserted ticks (None, 0 if never asserted)."""
    trigger = np.asarray(trigger, dtype=bool)
    asserted = np.flatnonzero(trigger)
    if asserted.size == 0:
        return None, 0
    start = int(asserted[0])
    falls = np.flatnonzero(~trigger[start:])
    length = int(falls[0]) if falls.size else int(trigger.size - start)
    return start, length


@dataclass(frozen=True)
class HilResult:
    """Outcome of a firmware-in-the-loop run of a motion program (python-control style result object).

    Attributes
    ----------
    times_s : ndarray, shape (n,)
        Physics time of each sample (20 kHz by default), 0 = first simulated tick.
    true_positions : ndarray, shape (n, 2)
        True lens position (X, Y) in fractional positions.
    commanded_positions : ndarray, shape (n, 2)
        The firmware's reference at the same times: linear between the per-tick references, which the
        sequencer computes as the program's waypoints interpolated to the tick; the idle hold before.
    telemetry : lensmotion.telemetry.Telemetry
        The firmware's 1 kHz telemetry (reference, measured, drive per axis; ``program_tick`` counts from
        ``program_start_tick``).
    drive_duty : ndarray of int64, shape (m, 2)
        Duty the firmware output in every simulated tick.
    trigger : ndarray of bool, shape (m,)
        The exposure trigger output in every tick.
    program_start_tick : int
        Tick on which the program's first command ran.
    exposure_trigger_tick : int or None
        First tick with the trigger asserted (the start of the exposure), None if it never asserted.
    exposure_ticks : int
        Ticks the trigger stayed asserted.
    exposure_times_s : ndarray, shape (k,)
        Times of the exposure samples relative to the exposure start (mid-sub-step, equal weights).
    exposure_true_positions, exposure_ideal_positions : ndarray, shape (k, 2)
        True path and ideal program path at those times.
    rms_tracking_error_positions, max_tracking_error_positions : dict
        Over the exposure, true minus ideal path: keys ``"x"``, ``"y"`` and ``"overall"`` (the norm of the
        2D error), in positions.
    mean_tracking_error_positions : dict
        Mean (bias) of the error per axis (``"x"``, ``"y"``).
    faults : list of str
        Fault names the firmware reported (empty when none).
    refusals : list of tuple
        ``(message, result)`` for every host frame the firmware did not accept.
    completed : bool
        Whether the firmware reported ``program_done`` with reason ``completed``.
    saturated_ticks : ndarray of int64, shape (2,)
        Ticks in which the requested duty exceeded the driver's range, per axis.
    seed : int or None
        Seed of the lens model, when one was given.
    """

    times_s: np.ndarray
    true_positions: np.ndarray
    commanded_positions: np.ndarray
    telemetry: Telemetry
    drive_duty: np.ndarray
    trigger: np.ndarray
    program_start_tick: int
    exposure_trigger_tick: object
    exposure_ticks: int
    exposure_times_s: np.ndarray
    exposure_true_positions: np.ndarray
    exposure_ideal_positions: np.ndarray
    rms_tracking_error_positions: dict
    max_tracking_error_positions: dict
    mean_tracking_error_positions: dict
    faults: list
    refusals: list
    completed: bool
    saturated_ticks: np.ndarray
    seed: object = None
    program_name: str = ""
    metadata: dict = field(default_factory=dict)

    def exposure_path(self):
        """The true lens path during the exposure, for the imaging pipeline.

        Returns
        -------
        times_s : ndarray, shape (k,)
            Times relative to the exposure start, mid-sample (equal time weights), in (0, exposure).
        positions : ndarray, shape (k, 2)
            True (X, Y) lens position in positions.
        """
        return self.exposure_times_s.copy(), self.exposure_true_positions.copy()

    @property
    def exposure_s(self):
        """Exposure duration given by the trigger output (s)."""
        return units.ticks_to_seconds(self.exposure_ticks)

    @property
    def tracking_error_positions(self):
        """True minus ideal path over the exposure, shape (k, 2), positions."""
        return self.exposure_true_positions - self.exposure_ideal_positions

    def summary(self):
        """The tracking figures and run facts as a JSON-ready dict (no arrays; NaN figures become None).

        ``rms_tracking_error_positions`` and ``max_tracking_error_positions`` are the overall (2D) figures over
        the exposure, in positions; ``tracking_error_by_axis_positions`` holds the rms, max and mean (bias) per
        axis (``x``, ``y``, and ``overall`` for rms and max).
        """

        def clean(figures):
            return {key: (value if math.isfinite(value) else None) for key, value in figures.items()}

        return {
            "program": self.program_name,
            "seed": self.seed,
            "completed": self.completed,
            "faults": list(self.faults),
            "refusals": [list(item) for item in self.refusals],
            "program_start_tick": self.program_start_tick,
            "exposure_trigger_tick": self.exposure_trigger_tick,
            "exposure_ticks": self.exposure_ticks,
            "rms_tracking_error_positions": clean(self.rms_tracking_error_positions)["overall"],
            "max_tracking_error_positions": clean(self.max_tracking_error_positions)["overall"],
            "tracking_error_by_axis_positions": {
                "rms": clean(self.rms_tracking_error_positions),
                "max": clean(self.max_tracking_error_positions),
                "mean": clean(self.mean_tracking_error_positions),
            },
            "saturated_ticks": {"x": int(self.saturated_ticks[0]), "y": int(self.saturated_ticks[1])},
            "simulated_s": float(self.times_s[-1]) if self.times_s.size else 0.0,
            **self.metadata,
        }

    def to_dict(self):
        """Everything, arrays as lists (JSON-ready)."""
        data = self.summary()
        data.update(
            times_s=self.times_s.tolist(),
            true_positions=self.true_positions.tolist(),
            commanded_positions=self.commanded_positions.tolist(),
            drive_duty=self.drive_duty.tolist(),
            trigger=self.trigger.astype(int).tolist(),
            telemetry=self.telemetry.to_dict(),
            exposure_times_s=self.exposure_times_s.tolist(),
            exposure_true_positions=self.exposure_true_positions.tolist(),
        )
        return data

    def save(self, path):
        """Write the trace atomically: ``.npz`` (all arrays + summary JSON) or ``.csv`` (physics-rate trace).

        The CSV has one row per physics sample: ``time_s, true_x, true_y, commanded_x, commanded_y,
        drive_x_duty, drive_y_duty, trigger`` (drive and trigger of the tick the sample falls in), preceded
        by ``#`` comment lines holding the summary JSON.

        Parameters
        ----------
        path : str or os.PathLike
            Output file; its suffix picks the format.

        Returns
        -------
        pathlib.Path
        """
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix == ".npz":
            with atomic_path(path) as temporary:
                with open(temporary, "wb") as handle:
                    np.savez_compressed(
                        handle,
                        times_s=self.times_s,
                        true_positions=self.true_positions,
                        commanded_positions=self.commanded_positions,
                        drive_duty=self.drive_duty,
                        trigger=self.trigger,
                        telemetry_firmware_tick=self.telemetry.firmware_tick,
                        telemetry_program_tick=self.telemetry.program_tick,
                        telemetry_reference=self.telemetry.reference,
                        telemetry_measured=self.telemetry.measured,
                        telemetry_drive=self.telemetry.drive,
                        exposure_times_s=self.exposure_times_s,
                        exposure_true_positions=self.exposure_true_positions,
                        exposure_ideal_positions=self.exposure_ideal_positions,
                        summary_json=np.array(json.dumps(self.summary())),
                    )
        elif suffix == ".csv":
            buffer = io.StringIO()
            for line in json.dumps(self.summary(), indent=1).splitlines():
                buffer.write(f"# {line}\n")
            writer = csv.writer(buffer, lineterminator="\n")
            writer.writerow(
                ["time_s", "true_x", "true_y", "commanded_x", "commanded_y", "drive_x_duty", "drive_y_duty", "trigger"]
            )
            n_sub = max(1, int(round(units.TICK_S / (self.times_s[1] - self.times_s[0])))) if self.times_s.size > 1 else 1
            tick_index = np.minimum(np.arange(self.times_s.size) // n_sub, max(len(self.trigger) - 1, 0))
            for k in range(self.times_s.size):
                tick = tick_index[k]
                writer.writerow(
                    [
                        f"{self.times_s[k]:.6f}",
                        f"{self.true_positions[k, 0]:.4f}",
                        f"{self.true_positions[k, 1]:.4f}",
                        f"{self.commanded_positions[k, 0]:.4f}",
                        f"{self.commanded_positions[k, 1]:.4f}",
                        int(self.drive_duty[tick, 0]) if len(self.drive_duty) else 0,
                        int(self.drive_duty[tick, 1]) if len(self.drive_duty) else 0,
                        int(self.trigger[tick]) if len(self.trigger) else 0,
                    ]
                )
            write_text_atomic(path, buffer.getvalue())
        else:
            raise ValueError(f"unsupported trace format {path.suffix!r}: use .npz or .csv")
        return path

    def plot(self, path=None):
        """Figure of the run (:func:`lensmotion.plots.hil_figure`): commanded vs true path, tracking error, drive.

        Parameters
        ----------
        path : str or os.PathLike, optional
            Also save the figure there (PNG, SVG or PDF, atomically).

        Returns
        -------
        matplotlib.figure.Figure
        """
        from lensmotion import plots

        figure = plots.hil_figure(self)
        if path is not None:
            plots.save_figure(figure, path)
        return figure

    @property
    def telemetry_ticks(self):
        """Simulation tick of each telemetry sample (0 = the first simulated tick), (n,) int64."""
        return self.telemetry.program_tick + self.program_start_tick


def _error_figures(error):
    if error.size == 0:
        nan = float("nan")
        return {"x": nan, "y": nan, "overall": nan}, {"x": nan, "y": nan, "overall": nan}, {"x": nan, "y": nan}
    norm = np.hypot(error[:, 0], error[:, 1])
    rms = {"x": float(np.sqrt(np.mean(error[:, 0] ** 2))), "y": float(np.sqrt(np.mean(error[:, 1] ** 2))),
           "overall": float(np.sqrt(np.mean(norm**2)))}
    peak = {"x": float(np.abs(error[:, 0]).max()), "y": float(np.abs(error[:, 1]).max()), "overall": float(norm.max())}
    mean = {"x": float(error[:, 0].mean()), "y": float(error[:, 1].mean())}
    return rms, peak, mean


def gravity_axis_config(lens=None):
    """``configure_axis`` fields that move the firmware's gravity feed-forward to where the lens's weight acts.

    The compiled-in firmware holds the element against gravity on Y (landscape). When the camera is rolled,
    the host sends each axis the duty that holds the element's weight share on it (``m g gamma / K_f``, as
    the lens model computes it). Axes whose holding duty equals the compiled-in feed-forward are left out.

    Parameters
    ----------
    lens : LensParams, optional
        The lens (default ``LensParams()``).

    Returns
    -------
    dict
        ``{axis_index: fields}`` for :func:`simulate_program`'s ``axis_config`` (empty in landscape).
    """
    from lensmotion.pid_reference import configure_axis_fields, default_fixed_gains

    lens = lens or LensParams()
    config = {}
    for axis, holding_duty in enumerate(lens.gravity_offset_duty):
        fixed = default_fixed_gains(axis)
        duty = int(round(float(holding_duty)))
        if abs(duty) > fixed.duty_limit:
            heaviest_kg = lens.mechanics.mass_kg * fixed.duty_limit / abs(float(holding_duty))
            raise ValueError(
                f"the lens cannot hold itself: mechanics.mass_kg = {lens.mechanics.mass_kg:g} kg needs a drive duty "
                f"of {duty} on {'XY'[axis]} against gravity, beyond the firmware's duty limit {fixed.duty_limit}; with "
                f"this coil (coil.force_constant_n_per_a = {lens.coil.force_constant_n_per_a:g}, "
                f"coil.resistance_ohm = {lens.coil.resistance_ohm:g}) and driver.supply_v = "
                f"{lens.driver.supply_v:g} the element may weigh at most {heaviest_kg * 1e3:.1f} g")
        if duty != fixed.feedforward_duty:
            fields = configure_axis_fields(axis, replace(fixed, feedforward_duty=duty))
            config[axis] = {name: value for name, value in fields.items() if name != "axis"}
    return config


def _checked_axis_config(axis_config):
    """``{axis: fields}`` with every ``configure_axis`` field but ``axis``, or a ValueError naming what is wrong.

    The fields may include ``axis`` (as :func:`~lensmotion.pid_reference.configure_axis_fields` gives them) when it
    equals the key.
    """
    if not isinstance(axis_config, dict):
        raise ValueError(f"axis_config must be a dict {{axis_index: fields}}, got {type(axis_config).__name__}")
    names = [f.name for f in protocol.SPEC.message("configure_axis").fields if f.name != "axis"]
    checked = {}
    for axis, fields in axis_config.items():
        if isinstance(axis, bool) or axis not in (0, 1):
            raise ValueError(f"axis_config key {axis!r}: the axis must be 0 (X) or 1 (Y)")
        if not isinstance(fields, dict):
            raise ValueError(f"axis_config[{axis}] must be a dict of configure_axis fields, got "
                             f"{type(fields).__name__}")
        fields = dict(fields)
        named_axis = fields.pop("axis", axis)
        if named_axis != axis:
            raise ValueError(f"axis_config[{axis}] names axis {named_axis!r} in its fields; the key and the field "
                             "must agree")
        unknown = sorted(set(fields) - set(names))
        missing = [name for name in names if name not in fields]
        if unknown or missing:
            problem = "; ".join(part for part in (f"unknown field(s) {', '.join(unknown)}" if unknown else "",
                                                  f"missing {', '.join(missing)}" if missing else "") if part)
            raise ValueError(f"axis_config[{axis}]: {problem}; build the fields with "
                             "lensmotion.pid_reference.configure_axis_fields(axis, fixed_gains)")
        checked[int(axis)] = fields
    return checked


def _configured_session(lens, seed, firmware, telemetry, axis_config, idle_s, heartbeat_ticks, lens_engine):
    """A session with telemetry on and the axis configuration sent, after ``idle_s`` of holding at the centre."""
    session = HilSession(lens=lens, rng=seed, firmware=firmware, lens_engine=lens_engine)
    if telemetry:
        session.send("telemetry_enable", enable=1, decimation_ticks=1)
    config_seqs = []
    if axis_config is None:
        axis_config = gravity_axis_config(lens)
    for axis, fields in _checked_axis_config(axis_config).items():
        config_seqs.append(("configure_axis", session.send("configure_axis", axis=axis, **fields)))
    idle_ticks = max(1, units.seconds_to_ticks(idle_s, strict=False))
    session.run_ticks(idle_ticks, heartbeat_ticks=heartbeat_ticks)
    for name, seq in config_seqs:
        result = session.result_for(seq)
        if result != "ok":
            raise HilError(f"the firmware refused {name} (sequence {seq}): {result}")
    return session


def _refusals(session, first_sent):
    """``(message, result)`` of every frame from ``first_sent`` on that the firmware did not accept."""
    refusals = []
    for (name, _), result in zip(session.sent[first_sent:], session.results[first_sent:]):
        if name == "heartbeat":
            continue
        if result != "ok":
            refusals.append((name, result if result is not None else "no_reply"))
    return refusals


def _ends_program(frame):
    """Whether a reply ends a program run: its ``program_done``, or a fault."""
    return frame.name == "program_done" or (frame.name == "fault_report" and bool(frame["fault"]))


def _completed(session):
    done = session.replies_named("program_done")
    return bool(done) and protocol.SPEC.enum_name("done_reason", done[0][1]["reason"]) == "completed"


def simulate_stored_program(
    program,
    lens=None,
    rng=None,
    *,
    firmware=None,
    edge_after_s=0.05,
    input_edge="falling",
    input_delay_s=0.0,
    pulse_s=0.01,
    idle_s=0.1,
    tail_s=0.05,
    axis_config=None,
    telemetry=True,
    lens_engine="auto",
):
    """Store a program in the simulated controller and run it from its trigger input, as a hot shoe would.

    The program is written with ``store_begin``/``store_move``/``store_commit`` and armed (``arm_stored``); the
    controller runs its preamble (the move to the start and the settling) and waits. ``edge_after_s`` after the
    preamble has ended the trigger input gets its active edge, as an event in simulated time between two ticks
    (0.4 of a tick after one), and goes back ``pulse_s`` later. No heartbeats are sent: a stored program needs
    no host.

    Parameters
    ----------
    program : lensmotion.program.MotionProgram
        A move must end on its exposure start (the designers' programs do).
    lens, rng, firmware, idle_s, tail_s, axis_config, telemetry, lens_engine
        As for :func:`simulate_program`.
    edge_after_s : float, optional
        Wait at the start before the edge (s, default 0.05).
    input_edge : {'falling', 'rising'}, optional
        The edge that starts the program (default ``falling``: a hot shoe closing to ground). For ``rising`` the
        input idles low.
    input_delay_s : float, optional
        Programmed delay from the edge to the first exposure move (s, whole ticks, default 0).
    pulse_s : float, optional
        How long the input stays at its active level (s, default 0.01).

    Returns
    -------
    HilResult
        As :func:`simulate_program`'s, with program ticks counted so that the reference on ``program_tick`` n
        is the program at ``t = n`` ticks, and ``metadata``: ``start`` (``"trigger_input"``),
        ``trigger_input_edge_s`` (when the edge came), ``first_move_tick`` (the tick that ran the first move
        after it) and ``edge_to_first_move_s`` (their difference, the latency: at most one tick plus the
        programmed delay).

    Raises
    ------
    HilError
        The firmware refused a frame of the upload or the arming, or never reached the armed state.
    lensmotion.store.StoreError
        No move ends on the program's exposure start.
    """
    from lensmotion import store

    seed = resolve_seed(rng)
    session = _configured_session(lens, seed, firmware, telemetry, axis_config, idle_s, 0, lens_engine)
    idle_level = input_edge != "rising"
    session.schedule_trigger_input(session.tick * units.TICK_S, idle_level)
    messages = program.to_messages()
    upload = store.store_messages(messages, input_edge=input_edge,
                                  input_delay_ticks=units.seconds_to_ticks(input_delay_s), arm_at_boot=False)
    first_sent = len(session.sent)
    for message in upload:
        session.send(message)
        session.run_ticks(1, heartbeat_ticks=0)
    session.send("arm_stored", enable=1)
    session.run_ticks(2, heartbeat_ticks=0)
    refusals = _refusals(session, first_sent)
    if refusals:
        raise HilError(f"the firmware refused the stored program: {refusals}")
    preamble_ticks = store.stored_start_offset_ticks(messages)
    session.run_ticks(preamble_ticks + 2, heartbeat_ticks=0)
    if session.firmware.status().state != "armed":
        raise HilError(f"the controller did not arm (state {session.firmware.status().state}, faults "
                       f"{session.faults()})")
    edge_s = (session.tick + units.seconds_to_ticks(edge_after_s, strict=False) + 0.4) * units.TICK_S
    session.schedule_trigger_input(edge_s, not idle_level)
    session.schedule_trigger_input(edge_s + pulse_s, idle_level)
    # The stored run: from the tick after the exposure start to the program's end.
    run_ticks = protocol.moves_duration_ticks(messages) - preamble_ticks
    session.run_ticks(units.seconds_to_ticks(edge_after_s, strict=False) + units.seconds_to_ticks(input_delay_s)
                      + run_ticks + 50, until_reply=_ends_program, heartbeat_ticks=0)
    session.run_ticks(max(1, units.seconds_to_ticks(tail_s, strict=False)), heartbeat_ticks=0)
    completed = _completed(session)
    trigger = np.array(session.trigger, dtype=bool)
    first_move_tick, _ = _trigger_window(trigger)
    result = _build_result(session, program, session.tick, store.stored_start_offset_ticks(messages),
                           _refusals(session, first_sent), completed, seed)
    metadata = dict(result.metadata, start="trigger_input", trigger_input_edge_s=edge_s,
                    first_move_tick=first_move_tick,
                    edge_to_first_move_s=None if first_move_tick is None else first_move_tick * units.TICK_S - edge_s)
    return replace(result, metadata=metadata)


def simulate_program(
    program,
    lens=None,
    rng=None,
    *,
    firmware=None,
    idle_s=0.1,
    tail_s=0.05,
    axis_config=None,
    telemetry=True,
    heartbeat_ticks=100,
    lens_engine="auto",
):
    """Run a motion program on the compiled firmware against the lens model.

    Parameters
    ----------
    program : lensmotion.program.MotionProgram
        The program; its messages (``to_messages``: the moves, then a ``start`` whose trigger window puts the
        exposure at ``exposure_start_s`` for ``exposure_s``) are sent as protocol frames.
    lens : LensParams, optional
        Lens model parameters.
    rng : int or numpy.random.Generator, optional
        Randomness of the lens model: a seed or a Generator (default a fresh seed from
        :func:`lensmotion.seeding.fresh_seed`; a seed is recorded in the result, so every run can be repeated).
    firmware : lensmotion.firmware.Firmware, optional
        Firmware instance to use (default a fresh one).
    idle_s : float, optional
        Time the idle firmware holds the element at the centre before the program is loaded (default 0.1 s).
    tail_s : float, optional
        Time simulated after the firmware reports the program done (default 0.05 s).
    axis_config : dict, optional
        Extra ``configure_axis`` messages sent before the program: ``{axis_index: fields}`` with every field of
        the message (see docs/protocol.md), e.g. ``{1: configure_axis_fields(1, fixed_gains)}`` (its ``axis``
        entry may stay when it equals the key) to set the Y gravity feed-forward to 0. Default
        :func:`gravity_axis_config` of the lens (nothing in landscape; the gravity offset follows a rolled
        camera).
    telemetry : bool, optional
        Enable the 1 kHz telemetry stream (default True).
    heartbeat_ticks : int, optional
        Host heartbeat period for the firmware's link watchdog (default 100 ticks; 0 disables).
    lens_engine : {'auto', 'native', 'python'}, optional
        The lens model's engine: ``'auto'`` (default) the C tick, with the firmware's and the lens's ticks in one C
        loop, where the native library loads; ``'python'`` the numpy model (the same draws, trajectories equal to
        rounding; see :class:`lensmotion.lens_model.LensModel`).

    Returns
    -------
    HilResult

    Raises
    ------
    HilError
        If the firmware refuses a configuration frame.
    ValueError
        A malformed ``axis_config``, or a lens too heavy for its coil to hold against gravity (the message names
        the parameter).
    """
    seed = resolve_seed(rng)
    session = _configured_session(lens, seed, firmware, telemetry, axis_config, idle_s, heartbeat_ticks,
                                  lens_engine)
    messages = program.to_messages()
    protocol.check_program(messages)
    first_sent = len(session.sent)
    session.stream(messages)
    trigger_delay_ticks = messages[-1]["trigger_delay_ticks"]
    load_tick = session.tick
    program_ticks = protocol.moves_duration_ticks(messages)

    session.run_ticks(program_ticks + 50, until_reply=_ends_program, heartbeat_ticks=heartbeat_ticks)
    session.run_ticks(max(1, units.seconds_to_ticks(tail_s, strict=False)), heartbeat_ticks=heartbeat_ticks)
    return _build_result(session, program, load_tick, trigger_delay_ticks, _refusals(session, first_sent),
                         _completed(session), seed)


def _build_result(session, program, load_tick, trigger_delay_ticks, refusals, completed, seed):
    trace = session.lens.trace()
    trigger = np.array(session.trigger, dtype=bool)
    drive = np.array(session.drive, dtype=np.int64).reshape(-1, 2)
    start_tick, exposure_ticks = _trigger_window(trigger)
    if start_tick is not None:
        program_start_tick = start_tick - trigger_delay_ticks
    else:
        program_start_tick = load_tick
    telemetry = session.telemetry(program_start_tick)
    n_sub = session.lens.params.substeps_per_tick
    dt = session.lens.params.substep_s
    times = trace.times_s
    # Commanded path at the physics rate: the per-tick firmware reference applies from the tick's start.
    commanded = np.empty_like(trace.positions)
    if len(telemetry):
        tick_times = (telemetry.program_tick + program_start_tick) * units.TICK_S
        for axis in range(2):
            commanded[:, axis] = np.interp(times, tick_times, telemetry.reference[:, axis])
    else:
        program_times = times - program_start_tick * units.TICK_S
        commanded[:] = program.position_at(np.clip(program_times, 0.0, None))
        commanded[program_times < 0] = float(units.CENTRE_POSITION)
    if start_tick is not None and exposure_ticks > 0:
        first = start_tick * n_sub
        last = min((start_tick + exposure_ticks) * n_sub, trace.positions.shape[0] - 1)
        true_mid = 0.5 * (trace.positions[first:last] + trace.positions[first + 1 : last + 1])
        exposure_times = (np.arange(last - first) + 0.5) * dt
        ideal = program.position_at(exposure_times + (start_tick - program_start_tick) * units.TICK_S)
    else:
        true_mid = np.empty((0, 2))
        exposure_times = np.empty(0)
        ideal = np.empty((0, 2))
    rms, peak, mean = _error_figures(true_mid - ideal)
    return HilResult(
        times_s=times,
        true_positions=trace.positions,
        commanded_positions=commanded,
        telemetry=telemetry,
        drive_duty=drive,
        trigger=trigger,
        program_start_tick=int(program_start_tick),
        exposure_trigger_tick=None if start_tick is None else int(start_tick),
        exposure_ticks=int(exposure_ticks),
        exposure_times_s=exposure_times,
        exposure_true_positions=true_mid,
        exposure_ideal_positions=ideal,
        rms_tracking_error_positions=rms,
        max_tracking_error_positions=peak,
        mean_tracking_error_positions=mean,
        faults=session.faults(),
        refusals=refusals,
        completed=completed,
        saturated_ticks=trace.saturated.sum(axis=0).astype(np.int64),
        seed=recordable_seed(seed),
        program_name=getattr(program, "name", ""),
        metadata={"friction_n": trace.coulomb_friction_n.tolist(), "end_stop_hits": trace.end_stop_hits.tolist()},
    )


def repeatability(program, seeds, lens=None, *, source="true", **kwargs):
    """Run-to-run variation of a program: RMS deviation of each run's path from the mean over the runs.

    Parameters
    ----------
    program : MotionProgram
    seeds : sequence of int
        One lens-model seed (``rng``) per run (at least 2).
    lens : LensParams, optional
    source : {'true', 'sensor'}, optional
        ``'true'``: the true path during the exposure at the physics rate; ``'sensor'``: the ADC positions the
        firmware measured during the exposure (1 kHz telemetry), the position-domain reading of Table 1 in the
        theory reference section 3.8.
    **kwargs
        Passed to :func:`simulate_program`.

    Returns
    -------
    rms_positions : dict
        ``"x"``, ``"y"``: RMS over runs and samples of (path - mean path over the runs), ``"overall"``: the
        same for the norm of the 2D deviation (the plain RMS around the mean trajectory, no small-sample
        correction).
    results : list of HilResult
    """
    seeds = list(seeds)
    if len(seeds) < 2:
        raise ValueError("repeatability needs at least two seeds")
    if source not in ("true", "sensor"):
        raise ValueError(f"source must be 'true' or 'sensor', got {source!r}")
    results = [simulate_program(program, lens=lens, rng=seed, **kwargs) for seed in seeds]
    paths = []
    for result in results:
        if result.exposure_trigger_tick is None:
            raise HilError(f"run with seed {result.seed} never triggered an exposure (faults: {result.faults})")
        if source == "true":
            paths.append(result.exposure_true_positions)
        else:
            tel = result.telemetry
            ticks = result.telemetry_ticks
            inside = (ticks >= result.exposure_trigger_tick) & (ticks < result.exposure_trigger_tick + result.exposure_ticks)
            paths.append(tel.measured[inside].astype(float))
    length = min(path.shape[0] for path in paths)
    stack = np.stack([path[:length] for path in paths])
    deviation = stack - stack.mean(axis=0)
    rms = {
        "x": float(np.sqrt(np.mean(deviation[..., 0] ** 2))),
        "y": float(np.sqrt(np.mean(deviation[..., 1] ** 2))),
        "overall": float(np.sqrt(np.mean(np.sum(deviation**2, axis=-1)))),
    }
    return rms, results
