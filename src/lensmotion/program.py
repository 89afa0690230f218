"""Motion programs as data: a start point plus timed constant-velocity segments, their files and their messages.

A :class:`MotionProgram` is what the host sends to the lens controller, in the paper's two commands: one
"move to the start position now" (the firmware triggers the camera exposure when it executes it) followed by
segments "move linearly to a position over a time window". Positions are positions (0..4095 per axis, see
:mod:`lensmotion.units`); times are seconds relative to the first command. The exposure window is
``[exposure_start_s, exposure_start_s + exposure_s]`` on that clock.

The designers that build programs live in :mod:`lensmotion.designers`.
"""

from __future__ import annotations

import json
import math
import reprlib
import sys
from dataclasses import dataclass, field

import numpy as np

from lensmotion import units
from lensmotion.atomic import write_text_atomic

__all__ = [
    "PROGRAM_FORMAT",
    "PROGRAM_VERSION",
    "ActuatorLimits",
    "Segment",
    "MotionProgram",
    "ProgramError",
    "MAX_PROGRAM_DURATION_S",
    "MAX_NESTING_DEPTH",
]

#: Value of the ``format`` key of a program file.
PROGRAM_FORMAT = "lensmotion-program"
#: Current version of the program file format.
PROGRAM_VERSION = 1


class ProgramError(ValueError):
    """A motion program that cannot be run: malformed, outside the safe window, or beyond the actuator."""


@dataclass(frozen=True)
class ActuatorLimits:
    """What the lens actuator can do, for feasibility checks of programs.

    Parameters
    ----------
    max_speed_positions_per_s : float
        Highest segment speed accepted (default 1e5 positions/s = 85 mm/s, well inside the coil's
        back-EMF limit; the paper's fastest parabola, d = 2500 at T = 0.3 s, needs 3.3e4).
    max_acceleration_positions_per_s2 : float
        Highest acceleration accepted, where the acceleration at a join is the velocity change divided by
        the shorter of the two segments (the actuator must reach the new velocity within the next
        segment). Default 1.5e7 positions/s^2 = 12.8 m/s^2: the coil's 0.25 N force limit less the 98 mN
        weight, over a 10 g element, is 15.2 m/s^2 (theory reference 2.5).
    """

    max_speed_positions_per_s: float = 1.0e5
    max_acceleration_positions_per_s2: float = 1.5e7


@dataclass(frozen=True)
class Segment:
    """One constant-velocity piece of a lens path.

    Parameters
    ----------
    target_positions : tuple of float
        ``(x, y)`` lens position (positions) reached at the end of the segment.
    duration_s : float
        Time taken to get there, a whole number of control ticks.
    """

    target_positions: tuple
    duration_s: float


#: Longest program accepted (s): exposures last well under a second; this bounds simulations and the firmware's
#: tick counters (a u32 of 1 kHz ticks would allow 49 days).
MAX_PROGRAM_DURATION_S = 600.0


#: Deepest nesting of arrays and objects a program file may have (a program itself needs 4 levels).
MAX_NESTING_DEPTH = 64

_short = reprlib.Repr()
_short.maxstring, _short.maxother, _short.maxlong, _short.maxlevel = 40, 40, 40, 3


def _shown(value):
    """``repr(value)``, shortened for messages (a file may hold huge strings, lists or integers)."""
    return _short.repr(value)


def _too_large(what):
    return ProgramError(f"{what} is a number too large to represent (an integer of more than 308 digits)")


def _float(value, what):
    """``float(value)``, an integer beyond the float range refused as a :class:`ProgramError` naming ``what``."""
    try:
        return float(value)
    except OverflowError:
        raise _too_large(what) from None
    except (TypeError, ValueError):
        raise ProgramError(f"{what} must be a number, got {_shown(value)}") from None


def _number(value, what):
    """A JSON number as float; booleans, strings and other types are refused."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ProgramError(f"{what} must be a number, got {_shown(value)}")
    return _float(value, what)


def _as_pair(value, what):
    try:
        items = list(value)
    except TypeError as error:
        raise ProgramError(f"{what} must be an (x, y) pair of numbers, got {_shown(value)}") from error
    if any(isinstance(v, (bool, str, bytes)) for v in items):
        raise ProgramError(f"{what} must be an (x, y) pair of numbers, got {_shown(value)}")
    try:
        pair = tuple(float(v) for v in items)
    except OverflowError:
        raise _too_large(what) from None
    except (TypeError, ValueError) as error:
        raise ProgramError(f"{what} must be an (x, y) pair of numbers, got {_shown(value)}") from error
    if len(pair) != 2:
        raise ProgramError(f"{what} must be an (x, y) pair, got {len(pair)} values")
    if not all(math.isfinite(v) for v in pair):
        raise ProgramError(f"{what} must be finite, got {pair!r}")
    return pair


def _check_nesting(data):
    """Refuse data nested deeper than :data:`MAX_NESTING_DEPTH` (or cyclic), without recursing."""
    pending = [(data, 1)]
    while pending:
        value, depth = pending.pop()
        if isinstance(value, (dict, list, tuple)):
            if depth > MAX_NESTING_DEPTH:
                raise ProgramError(f"program file is nested too deeply (more than {MAX_NESTING_DEPTH} levels of "
                                   "arrays and objects)")
            items = value.values() if isinstance(value, dict) else value
            pending.extend((item, depth + 1) for item in items)


def _check_in_window(pair, what):
    for axis, value in zip("xy", pair):
        if not units.SAFE_MIN_POSITION <= value <= units.SAFE_MAX_POSITION:
            raise ProgramError(
                f"{what} {axis}={value:g} lies outside the safe window "
                f"[{units.SAFE_MIN_POSITION}, {units.SAFE_MAX_POSITION}] positions"
            )


@dataclass(frozen=True)
class MotionProgram:
    """A lens path: start point, constant-velocity segments, and the exposure window.

    Construction checks the structure (finite values, safe window, whole ticks, an exposure inside the
    program) and raises :class:`ProgramError` naming the problem; :meth:`check_feasible` adds the actuator's
    speed and acceleration limits.

    Parameters
    ----------
    start_positions : tuple of float
        ``(x, y)`` lens position (positions) the first command jumps to.
    segments : sequence of Segment
        The segments, in order; at least one.
    exposure_start_s : float
        Start of the exposure, seconds after the first command (the trigger), whole ticks.
    exposure_s : float
        Exposure time T, whole ticks.
    name : str, optional
        Designer name, e.g. ``"parabolic"``.
    design : dict, optional
        The designer's parameters, kept for reports and file round trips (JSON-compatible values).
    limits : ActuatorLimits, optional
        Actuator limits the program was designed for, when not the defaults; saved in the file and used by
        :meth:`load` (so a program designed for a faster actuator stays usable).
    """

    start_positions: tuple
    segments: tuple
    exposure_start_s: float
    exposure_s: float
    name: str = "custom"
    design: dict = field(default_factory=dict, compare=False)
    limits: object = field(default=None, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "start_positions", _as_pair(self.start_positions, "start position"))
        if len(self.segments) == 0:
            raise ProgramError("a motion program needs at least one segment")
        checked = []
        for index, segment in enumerate(self.segments):
            if not isinstance(segment, Segment):
                raise ProgramError(f"segment {index} is a {type(segment).__name__}, not a Segment")
            target = _as_pair(segment.target_positions, f"segment {index} target")
            duration_s = _float(segment.duration_s, f"segment {index} duration")
            if not math.isfinite(duration_s):
                raise ProgramError(f"segment {index} duration must be finite, got {duration_s!r}")
            if duration_s < units.TICK_S * (1 - 1e-9):
                raise ProgramError(
                    f"segment {index} lasts {duration_s * 1e3:g} ms, shorter than one "
                    f"{units.TICK_S * 1e3:g} ms control tick"
                )
            if duration_s > MAX_PROGRAM_DURATION_S:
                raise ProgramError(f"segment {index} lasts {duration_s:g} s, longer than the {MAX_PROGRAM_DURATION_S:g} s "
                                   "a program may last")
            if not units.is_tick_aligned(duration_s):
                raise ProgramError(
                    f"segment {index} lasts {duration_s * 1e3:g} ms, not a whole number of control ticks"
                )
            checked.append(Segment(target, duration_s))
        object.__setattr__(self, "segments", tuple(checked))
        if self.duration_s > MAX_PROGRAM_DURATION_S:
            raise ProgramError(f"the program lasts {self.duration_s:g} s, longer than the {MAX_PROGRAM_DURATION_S:g} s "
                               "a program may last")
        _check_in_window(self.start_positions, "start position")
        for index, segment in enumerate(self.segments):
            _check_in_window(segment.target_positions, f"segment {index} target")
        for name in ("exposure_start_s", "exposure_s"):
            value = _float(getattr(self, name), name)
            if not math.isfinite(value):
                raise ProgramError(f"{name} must be finite, got {value!r}")
            object.__setattr__(self, name, value)
        if max(self.exposure_s, self.exposure_start_s) > MAX_PROGRAM_DURATION_S:
            raise ProgramError(f"the exposure window ends beyond the {MAX_PROGRAM_DURATION_S:g} s a program may last")
        if self.exposure_s <= 0:
            raise ProgramError(f"exposure_s must be positive, got {self.exposure_s:g}")
        if self.exposure_start_s < 0:
            raise ProgramError(f"exposure_start_s must not be negative, got {self.exposure_start_s:g}")
        for name in ("exposure_start_s", "exposure_s"):
            if not units.is_tick_aligned(getattr(self, name)):
                raise ProgramError(f"{name} = {getattr(self, name):g} s is not a whole number of control ticks")
        if self.exposure_start_s + self.exposure_s > self.duration_s * (1 + 1e-12):
            raise ProgramError(
                f"the exposure ends at {self.exposure_start_s + self.exposure_s:g} s, after the program "
                f"ends at {self.duration_s:g} s"
            )
        object.__setattr__(self, "design", dict(self.design))
        if self.limits is not None and not isinstance(self.limits, ActuatorLimits):
            raise ProgramError(f"limits must be ActuatorLimits, got {type(self.limits).__name__}")
        if self.limits is not None:
            for key in ("max_speed_positions_per_s", "max_acceleration_positions_per_s2"):
                value = _float(getattr(self.limits, key), f"actuator limit {key}")
                if not (math.isfinite(value) and value > 0):
                    raise ProgramError(f"actuator limit {key} must be positive and finite, got {value!r}")

    @property
    def duration_s(self):
        """Total program time from the first command to the end of the last segment (s)."""
        return float(sum(segment.duration_s for segment in self.segments))

    @property
    def waypoint_times_s(self):
        """Times (s, from the first command) of the start point and every segment end, shape (n_segments + 1,)."""
        return np.concatenate([[0.0], np.cumsum([segment.duration_s for segment in self.segments])])

    @property
    def waypoint_positions(self):
        """Start point and segment targets, shape (n_segments + 1, 2), positions (x, y)."""
        return np.array([self.start_positions] + [segment.target_positions for segment in self.segments])

    def segment_velocities_positions_per_s(self):
        """Velocity of every segment, shape (n_segments, 2), positions/s (x, y)."""
        positions = self.waypoint_positions
        durations_s = np.diff(self.waypoint_times_s)
        return np.diff(positions, axis=0) / durations_s[:, None]

    def max_segment_speed_positions_per_s(self, *, exposure_only=True):
        """The exact highest segment speed (norm of the 2D velocity), positions/s.

        Parameters
        ----------
        exposure_only : bool, optional
            Consider only segments that overlap the exposure window (default True).
        """
        speeds = np.linalg.norm(self.segment_velocities_positions_per_s(), axis=1)
        if exposure_only:
            times = self.waypoint_times_s
            overlaps = (times[1:] > self.exposure_start_s) & (times[:-1] < self.exposure_start_s + self.exposure_s)
            speeds = speeds[overlaps]
        return float(speeds.max()) if speeds.size else 0.0

    def max_join_acceleration_positions_per_s2(self):
        """Largest velocity change at a segment join over the shorter adjacent segment, positions/s^2."""
        velocities = self.segment_velocities_positions_per_s()
        if len(velocities) < 2:
            return 0.0
        durations_s = np.diff(self.waypoint_times_s)
        changes = np.linalg.norm(np.diff(velocities, axis=0), axis=1)
        return float(np.max(changes / np.minimum(durations_s[:-1], durations_s[1:])))

    def check_feasible(self, limits=None):
        """Raise :class:`ProgramError` if the program asks more of the actuator than ``limits`` allow.

        Parameters
        ----------
        limits : ActuatorLimits, optional
            Defaults to the program's own :attr:`limits`, else ``ActuatorLimits()``.

        Returns
        -------
        MotionProgram
            ``self``, for chaining.
        """
        limits = limits or self.limits or ActuatorLimits()
        speed = self.max_segment_speed_positions_per_s(exposure_only=False)
        if speed > limits.max_speed_positions_per_s * (1 + 1e-9):
            raise ProgramError(
                f"a segment moves at {speed:.4g} positions/s, beyond the actuator limit of "
                f"{limits.max_speed_positions_per_s:.4g} positions/s"
            )
        acceleration = self.max_join_acceleration_positions_per_s2()
        if acceleration > limits.max_acceleration_positions_per_s2 * (1 + 1e-9):
            raise ProgramError(
                f"a segment join needs {acceleration:.4g} positions/s^2, beyond the actuator limit of "
                f"{limits.max_acceleration_positions_per_s2:.4g} positions/s^2"
            )
        return self

    def position_at(self, times_s):
        """Ideal (commanded) lens position at the given times, from the first command.

        Parameters
        ----------
        times_s : array_like, shape (n,)
            Times in seconds; before 0 the start point, after the end the last target.

        Returns
        -------
        positions : ndarray, shape (n, 2)
            ``(x, y)`` positions.
        """
        times_s = np.asarray(times_s, dtype=float)
        waypoint_times = self.waypoint_times_s
        waypoints = self.waypoint_positions
        return np.stack([np.interp(times_s, waypoint_times, waypoints[:, axis]) for axis in range(2)], axis=-1)

    def sample(self, rate_hz=units.CONTROL_RATE_HZ):
        """Sample the ideal path over the whole program at ``rate_hz``.

        Parameters
        ----------
        rate_hz : float, optional
            Sampling rate (default the 1 kHz control rate).

        Returns
        -------
        times_s : ndarray, shape (n,)
            Sample times from the first command, ``0, 1/rate_hz, ...`` up to the program's end.
        positions : ndarray, shape (n, 2)
            ``(x, y)`` positions.
        """
        count = int(math.floor(self.duration_s * rate_hz + 1e-9)) + 1
        times_s = np.arange(count) / rate_hz
        return times_s, self.position_at(times_s)

    def exposure_path(self, rate_hz=20_000):
        """The ideal path during the exposure, sampled at mid-interval times for equal time weights.

        Parameters
        ----------
        rate_hz : float, optional
            Sampling rate (default 20 kHz, the physics rate of the lens simulation).

        Returns
        -------
        times_s : ndarray, shape (n,)
            Times relative to the start of the exposure, ``(i + 0.5) / rate_hz``, in (0, exposure_s).
        positions : ndarray, shape (n, 2)
            ``(x, y)`` positions.
        """
        count = max(1, int(round(self.exposure_s * rate_hz)))
        times_s = (np.arange(count) + 0.5) * (self.exposure_s / count)
        return times_s, self.position_at(self.exposure_start_s + times_s)

    def to_messages(self):
        """The exact messages the firmware receives: ``move_now`` to the start, one ``move_linear`` a segment, and
        ``start`` with the exposure trigger at ``exposure_start_s`` for ``exposure_s`` and the program's length
        (``total_moves``, so that a program longer than the firmware's queue is streamed and an underrun is
        caught). The ``start`` is last in the list; a host sends it after the moves that fit the queue.

        Positions become Q.8 fixed-point positions and times whole ticks; the trigger window is computed here and
        nowhere else.

        Returns
        -------
        list of lensmotion.protocol.Message
        """
        from lensmotion.protocol import Message

        x_q8, y_q8 = (units.positions_to_fixed(v) for v in self.start_positions)
        messages = [Message("move_now", x_positions_q8=x_q8, y_positions_q8=y_q8)]
        for segment in self.segments:
            x_q8, y_q8 = (units.positions_to_fixed(v) for v in segment.target_positions)
            messages.append(Message("move_linear", x_positions_q8=x_q8, y_positions_q8=y_q8,
                                    duration_ticks=units.seconds_to_ticks(segment.duration_s)))
        messages.append(Message("start", trigger_delay_ticks=units.seconds_to_ticks(self.exposure_start_s),
                                trigger_ticks=units.seconds_to_ticks(self.exposure_s), total_moves=len(messages)))
        return messages

    @property
    def duration_ticks(self):
        """Ticks the firmware runs the program: 1 for the ``move_now`` plus every segment's ticks."""
        return 1 + sum(units.seconds_to_ticks(segment.duration_s) for segment in self.segments)

    def format_commands(self):
        """The messages as text, one a line (``move_linear x_positions_q8=... duration_ticks=...``)."""
        return "\n".join(str(message) for message in self.to_messages())

    def to_dict(self):
        """Plain-dict (JSON-ready) form of the program, in the versioned file format."""
        return {
            "format": PROGRAM_FORMAT,
            "version": PROGRAM_VERSION,
            "name": self.name,
            "design": self.design,
            "start_positions": list(self.start_positions),
            "segments": [
                {"target_positions": list(segment.target_positions), "duration_s": segment.duration_s}
                for segment in self.segments
            ],
            "exposure_start_s": self.exposure_start_s,
            "exposure_s": self.exposure_s,
            **({"actuator_limits": {"max_speed_positions_per_s": self.limits.max_speed_positions_per_s,
                                    "max_acceleration_positions_per_s2": self.limits.max_acceleration_positions_per_s2}}
               if self.limits is not None else {}),
        }

    @classmethod
    def from_dict(cls, data):
        """Build a program from :meth:`to_dict` output, checking the format and version."""
        if not isinstance(data, dict):
            raise ProgramError(f"a program must be a JSON object, got {type(data).__name__}")
        _check_nesting(data)
        if data.get("format") != PROGRAM_FORMAT:
            raise ProgramError(f"not a lensmotion program (format is {_shown(data.get('format'))}, expected "
                               f"{PROGRAM_FORMAT!r})")
        version = data.get("version")
        if version != PROGRAM_VERSION:
            raise ProgramError(f"unknown program file version {_shown(version)} (this lensmotion reads version "
                               f"{PROGRAM_VERSION})")
        missing = [key for key in ("start_positions", "segments", "exposure_start_s", "exposure_s") if key not in data]
        if missing:
            raise ProgramError(f"program is missing the key(s) {', '.join(missing)}")
        if not isinstance(data["segments"], list):
            raise ProgramError("program 'segments' must be a list")
        segments = []
        for index, item in enumerate(data["segments"]):
            if not isinstance(item, dict) or "target_positions" not in item or "duration_s" not in item:
                raise ProgramError(f"segment {index} must be an object with 'target_positions' and 'duration_s'")
            segments.append(Segment(item["target_positions"], _number(item["duration_s"], f"segment {index} duration_s")))
        name = data.get("name", "custom")
        if not isinstance(name, str):
            raise ProgramError(f"program 'name' must be a string, got {_shown(name)}")
        design = data.get("design", {})
        if not isinstance(design, dict):
            raise ProgramError(f"program 'design' must be an object, got {_shown(design)}")
        limits = data.get("actuator_limits")
        if limits is not None:
            if not isinstance(limits, dict) or set(limits) != {"max_speed_positions_per_s",
                                                               "max_acceleration_positions_per_s2"}:
                raise ProgramError("program 'actuator_limits' must be an object with max_speed_positions_per_s and "
                                   "max_acceleration_positions_per_s2")
            limits = ActuatorLimits(**{key: _number(value, f"actuator_limits {key}") for key, value in limits.items()})
        return cls(
            start_positions=data["start_positions"],
            segments=tuple(segments),
            exposure_start_s=_number(data["exposure_start_s"], "exposure_start_s"),
            exposure_s=_number(data["exposure_s"], "exposure_s"),
            name=name,
            design=design,
            limits=limits,
        )

    def to_json(self):
        """The program file's text (JSON, floats written exactly)."""
        return json.dumps(self.to_dict(), indent=2)

    @classmethod
    def from_json(cls, text):
        """Parse a program file's text.

        Parameters
        ----------
        text : str or bytes
            The file's content (bytes are decoded as UTF-8, -16 or -32, as JSON allows).

        Returns
        -------
        MotionProgram

        Raises
        ------
        ProgramError
            For any malformed file: not JSON, not UTF text, nested deeper than :data:`MAX_NESTING_DEPTH`, a
            number too large, or a program that fails the checks of :meth:`from_dict`.
        """
        try:
            data = json.loads(text)
        except json.JSONDecodeError as error:
            raise ProgramError(f"program file is not valid JSON: {error}") from error
        except UnicodeDecodeError as error:
            raise ProgramError(f"program file is not a text file ({error.reason} at byte {error.start})") from None
        except RecursionError:
            raise ProgramError(f"program file is nested too deeply (more than {MAX_NESTING_DEPTH} levels of arrays "
                               "and objects)") from None
        except ValueError:  # an integer literal beyond Python's int string-conversion limit
            raise ProgramError(f"program file holds a number too large to read (an integer of more than "
                               f"{sys.get_int_max_str_digits()} digits)") from None
        return cls.from_dict(data)

    def save(self, path):
        """Write the program file atomically (temporary file in the same folder, then rename)."""
        write_text_atomic(path, self.to_json() + "\n")

    @classmethod
    def load(cls, path, limits=None):
        """Read and check a program file against ``limits`` (default: the file's own, else ``ActuatorLimits()``)."""
        from lensmotion.paths import input_file

        path = input_file(path, "program file")
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError as error:
            raise ProgramError(f"{path}: not a text file") from error
        try:
            return cls.from_json(text).check_feasible(limits)
        except ProgramError as error:
            raise ProgramError(f"{path}: {error}") from error

