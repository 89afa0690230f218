"""The controller's telemetry, one type for simulated and device runs: samples by tick, a CSV file and a plot."""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass

import numpy as np

from lensmotion import protocol, units
from lensmotion.atomic import write_text_atomic

__all__ = ["FLAG_TRIGGER", "FLAG_RUNNING", "FLAG_FAULT", "FLAG_SATURATED", "FLAG_ARMED", "CSV_COLUMNS", "Telemetry"]

#: Bits of the telemetry ``flags`` byte, from the protocol definition (``protocol/messages.txt``).
FLAG_TRIGGER = protocol.SPEC.constants["TELEMETRY_FLAG_TRIGGER"]
FLAG_RUNNING = protocol.SPEC.constants["TELEMETRY_FLAG_RUNNING"]
FLAG_FAULT = protocol.SPEC.constants["TELEMETRY_FLAG_FAULT"]
FLAG_SATURATED = protocol.SPEC.constants["TELEMETRY_FLAG_SATURATED"]
FLAG_ARMED = protocol.SPEC.constants["TELEMETRY_FLAG_ARMED"]

#: Columns of :meth:`Telemetry.save_csv`.
CSV_COLUMNS = ("firmware_tick", "program_tick", "ref_x", "ref_y", "measured_x", "measured_y", "drive_x_duty",
               "drive_y_duty", "trigger", "running", "fault", "saturated")

_FIELDS = ("tick", "ref_x_positions_q8", "ref_y_positions_q8", "measured_x_positions", "measured_y_positions",
           "drive_x_duty", "drive_y_duty", "flags")


@dataclass(frozen=True)
class Telemetry:
    """The samples of the firmware's ``telemetry`` messages, sorted by tick, each tick once.

    Attributes
    ----------
    firmware_tick : ndarray of int64, shape (n,)
        The controller's tick counter of each sample.
    program_tick : ndarray of int64, shape (n,)
        Ticks since the program's first command (negative before it).
    reference : ndarray of float64, shape (n, 2)
        Controller reference (X, Y), positions (exact: Q.8 divided by 256).
    measured : ndarray of int64, shape (n, 2)
        Position-sensor readings the controller used, positions.
    drive : ndarray of int64, shape (n, 2)
        Coil duty the controller output (PWM duty counts).
    flags : ndarray of int64, shape (n,)
        ``FLAG_*`` bits.
    lost_samples : int
        Samples missing between the first and last received (gaps in the tick numbers).
    """

    firmware_tick: np.ndarray
    program_tick: np.ndarray
    reference: np.ndarray
    measured: np.ndarray
    drive: np.ndarray
    flags: np.ndarray
    lost_samples: int = 0

    def __len__(self):
        return int(self.firmware_tick.size)

    @property
    def trigger(self):
        """Exposure trigger output per sample, (n,) bool."""
        return (self.flags & FLAG_TRIGGER) != 0

    @property
    def running(self):
        """Whether a program was running, (n,) bool."""
        return (self.flags & FLAG_RUNNING) != 0

    @property
    def faulted(self):
        """Whether a fault was latched, (n,) bool."""
        return (self.flags & FLAG_FAULT) != 0

    @property
    def saturated(self):
        """Whether a coil drive was saturated, (n,) bool."""
        return (self.flags & FLAG_SATURATED) != 0

    @property
    def armed(self):
        """Whether a stored program was armed and ready: at its start, an edge at the trigger input would start it,
        (n,) bool."""
        return (self.flags & FLAG_ARMED) != 0

    @classmethod
    def from_samples(cls, samples, program_start_tick=None):
        """Build from decoded ``telemetry`` field dicts (duplicates by tick removed, sorted by tick).

        Parameters
        ----------
        samples : iterable of dict
            The fields of ``telemetry`` messages.
        program_start_tick : int, optional
            Firmware tick of the program's first command; default the first sample with the running flag
            (0 when none).

        Returns
        -------
        Telemetry
        """
        by_tick = {}
        for fields in samples:
            by_tick.setdefault(int(fields["tick"]), fields)
        ticks = sorted(by_tick)
        table = np.array([[by_tick[t][name] for name in _FIELDS] for t in ticks], dtype=np.int64)
        table = table.reshape(-1, len(_FIELDS))
        firmware_tick = table[:, 0]
        flags = table[:, 7]
        if program_start_tick is None:
            running = np.flatnonzero(flags & FLAG_RUNNING)
            program_start_tick = int(firmware_tick[running[0]]) if running.size else 0
        lost = int(firmware_tick[-1] - firmware_tick[0] + 1 - firmware_tick.size) if firmware_tick.size else 0
        return cls(
            firmware_tick=firmware_tick,
            program_tick=firmware_tick - int(program_start_tick),
            reference=units.fixed_to_positions(table[:, 1:3].astype(np.float64)).reshape(-1, 2),
            measured=table[:, 3:5].copy(),
            drive=table[:, 5:7].copy(),
            flags=flags,
            lost_samples=lost,
        )

    def to_dict(self):
        """The arrays as lists (JSON-ready)."""
        return {"firmware_tick": self.firmware_tick.tolist(), "program_tick": self.program_tick.tolist(),
                "reference": self.reference.tolist(), "measured": self.measured.tolist(),
                "drive": self.drive.tolist(), "flags": self.flags.tolist(), "lost_samples": self.lost_samples}

    def save_csv(self, path, *, header=None):
        """Write the samples as CSV atomically, after ``#`` lines holding ``header`` as JSON.

        Columns (:data:`CSV_COLUMNS`): ``firmware_tick, program_tick, ref_x, ref_y`` (positions, written exactly),
        ``measured_x, measured_y`` (positions), ``drive_x_duty, drive_y_duty``, and the ``trigger, running, fault,
        saturated`` flags as 0/1.

        Parameters
        ----------
        path : str or os.PathLike
            The CSV file.
        header : dict, optional
            JSON-ready facts of the run (a result's ``summary()``).

        Returns
        -------
        path
        """
        buffer = io.StringIO()
        if header is not None:
            for line in json.dumps(header, indent=1).splitlines():
                buffer.write(f"# {line}\n")
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(CSV_COLUMNS)
        for k in range(len(self)):
            flags = int(self.flags[k])
            writer.writerow([
                int(self.firmware_tick[k]), int(self.program_tick[k]),
                repr(float(self.reference[k, 0])), repr(float(self.reference[k, 1])),
                int(self.measured[k, 0]), int(self.measured[k, 1]), int(self.drive[k, 0]), int(self.drive[k, 1]),
                int(bool(flags & FLAG_TRIGGER)), int(bool(flags & FLAG_RUNNING)),
                int(bool(flags & FLAG_FAULT)), int(bool(flags & FLAG_SATURATED)),
            ])
        write_text_atomic(path, buffer.getvalue())
        return path

    def plot(self, path=None, *, title=""):
        """Figure of the samples (:func:`lensmotion.plots.telemetry_figure`), saved to ``path`` when given.

        Parameters
        ----------
        path : str or os.PathLike, optional
            PNG, SVG or PDF file.
        title : str, optional

        Returns
        -------
        matplotlib.figure.Figure
        """
        from lensmotion import plots

        figure = plots.telemetry_figure(self, title=title)
        if path is not None:
            plots.save_figure(figure, path)
        return figure
