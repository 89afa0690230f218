"""Where firmware meets lens: the compiled firmware and the lens model advanced together, one control tick a step.

One :meth:`Rig.step` is one 1 kHz tick of the whole controller: the bytes that reached the UART before the tick
are delivered, the firmware ticks on the position-sensor readings the lens model sampled at the end of the
previous tick, the lens model integrates one tick with the drive the firmware output, and the bytes the
firmware transmitted come back::

    tx_bytes = rig.step(rx_bytes)

:meth:`Rig.run` runs many such ticks in one call (in C when the lens model's engine is native: the firmware's and
the lens's ticks in one loop), stopping early after a tick in which the firmware sent a reply.

The in-process simulation (:class:`lensmotion.hil.HilSession`) and the real-time emulator behind a serial line
(:class:`lensmotion.emulator.Emulator`) both drive a rig, so with the same randomness and the same bytes on the
same ticks they go through exactly the same states.
"""

from __future__ import annotations

import math

import numpy as np

from lensmotion import protocol, units

__all__ = ["Rig"]


class Rig:
    """One firmware instance and one lens model, stepped together.

    Parameters
    ----------
    lens : LensParams, optional
        Physical parameters of the lens model.
    rng : int or numpy.random.Generator, optional
        Randomness of the lens model (friction draw, sensor noise, jitter).
    firmware : lensmotion.firmware.Firmware, optional
        A firmware instance to use (default a new one from the host library); it is reset.
    start_positions : tuple of float, optional
        Where the element rests when the rig starts (default the centre, where the idle firmware holds it).
    record : bool, optional
        Keep the lens model's full trace (default True; the real-time emulator runs without).
    lens_engine : {'auto', 'native', 'python'}, optional
        The lens model's engine (:class:`lensmotion.lens_model.LensModel`; default the C tick where it loads).

    Attributes
    ----------
    tick : int
        Ticks run so far.
    output : lensmotion.firmware.TickOutput or None
        Drive and trigger of the last tick.
    sensor_positions : ndarray of int64, shape (2,)
        The position-sensor readings the next tick's firmware step gets.
    """

    def __init__(self, lens=None, rng=None, firmware=None, start_positions=None, *, record=True, lens_engine="auto"):
        from lensmotion.firmware import Firmware
        from lensmotion.lens_model import LensModel, LensParams

        self.lens = LensModel(LensParams() if lens is None else lens, rng=rng, record=record, engine=lens_engine)
        self.firmware = Firmware() if firmware is None else firmware
        self.firmware.reset()
        self._telemetry_id = protocol.SPEC.message("telemetry").id
        centre = float(units.CENTRE_POSITION)
        self.sensor_positions = self.lens.reset((centre, centre) if start_positions is None else start_positions)
        self.tick = 0
        self.output = None
        self._input_events = []  # (tick, level), in time order

    def schedule_trigger_input(self, time_s, level):
        """Set the controller's trigger input (the hot shoe) to ``level`` at simulated time ``time_s``.

        The firmware samples its input once a tick, at the tick's time ``n * TICK_S``: a change at ``time_s``
        is first seen by tick ``ceil(time_s / TICK_S)``.

        Parameters
        ----------
        time_s : float
            Simulated time of the change (s, 0 = the rig's first tick); not before the next tick.
        level : bool
            True high (idle, pulled up), False low (the contact closed).
        """
        tick = math.ceil(time_s / units.TICK_S - 1e-9)
        if tick < self.tick:
            raise ValueError(f"time_s {time_s:g} s is before the rig's next tick ({self.tick * units.TICK_S:g} s)")
        self._input_events.append((tick, bool(level)))
        self._input_events.sort(key=lambda event: event[0])

    def step(self, rx=b""):
        """Run one control tick of firmware and lens.

        Parameters
        ----------
        rx : bytes-like, optional
            Bytes that reached the firmware's UART before this tick.

        Returns
        -------
        bytes
            What the firmware transmitted during the tick.
        """
        firmware = self.firmware
        if rx:
            firmware.receive(rx)
        self._apply_input_events()
        self.output = firmware.tick(self.sensor_positions)
        self.sensor_positions = self.lens.step(self.output.drive_duty)
        self.tick += 1
        return firmware.transmit()

    def _apply_input_events(self):
        """Give the firmware the trigger input changes due by this tick; return the tick of the next one (or None)."""
        while self._input_events and self._input_events[0][0] <= self.tick:
            self.firmware.set_trigger_input(self._input_events.pop(0)[1])
        return self._input_events[0][0] if self._input_events else None

    def run(self, n_ticks, rx=b"", *, stop_on_reply=False):
        """Run up to ``n_ticks`` control ticks, ``rx`` delivered before the first: as many :meth:`step` calls.

        The run also ends before a scheduled trigger input change (the next call applies it), and with
        ``stop_on_reply`` after the first tick in which the firmware transmitted anything but telemetry. With the
        lens model's native engine and the host firmware the ticks run in one C loop
        (:meth:`lensmotion.lens_model.LensModel.run_with_firmware`); otherwise tick by tick, to the same states.

        Parameters
        ----------
        n_ticks : int
            Most ticks to run (>= 1).
        rx : bytes-like, optional
            Bytes that reached the firmware's UART before the first tick.
        stop_on_reply : bool, optional
            Stop after a tick that brought a reply (an ack, a status, a fault report...).

        Returns
        -------
        ticks : int
            Ticks run (at least 1).
        tx : bytes
            What the firmware transmitted.
        tx_end : ndarray of int64, shape (ticks,)
            ``len(tx)`` at the end of each tick.
        drive : ndarray of int64, shape (ticks, 2)
            The drive duty of each tick.
        trigger : ndarray of bool, shape (ticks,)
            The trigger output after each tick.
        """
        from lensmotion.firmware import Firmware, TickOutput

        n_ticks = int(n_ticks)
        if n_ticks < 1:
            raise ValueError(f"n_ticks must be >= 1, got {n_ticks}")
        if rx:
            self.firmware.receive(rx)
        next_event = self._apply_input_events()
        if next_event is not None:
            n_ticks = min(n_ticks, next_event - self.tick)
        if self.lens.engine == "native" and isinstance(self.firmware, Firmware):
            ticks, drive, trigger, self.sensor_positions, tx, tx_end = self.lens.run_with_firmware(
                self.firmware, n_ticks, self.sensor_positions, stop_id=self._telemetry_id if stop_on_reply else -1)
            self.tick += ticks
            self.output = TickOutput(drive[-1].astype(np.int32), bool(trigger[-1]))
            return ticks, tx, tx_end, drive, trigger
        chunks, drive, trigger = [], [], []
        for _ in range(n_ticks):
            sent = self.step()
            chunks.append(sent)
            drive.append(self.output.drive_duty)
            trigger.append(self.output.trigger)
            if stop_on_reply and not _only_frames_of(sent, self._telemetry_id):
                break
        tx_end = np.cumsum([len(chunk) for chunk in chunks], dtype=np.int64)
        return (len(chunks), b"".join(chunks), tx_end, np.array(drive, dtype=np.int64).reshape(-1, 2),
                np.array(trigger, dtype=bool))


def _only_frames_of(data, message_id):
    """Whether ``data`` is whole frames of message ``message_id`` and nothing else (by their SYNC, LEN and ID)."""
    sync, shortest = protocol.SPEC.constants["FRAME_SYNC"], protocol.SPEC.constants["FRAME_MIN_BYTES"]
    position = 0
    while position < len(data):
        if len(data) - position < shortest or data[position] != sync:
            return False
        length = data[position + 1]
        if length < shortest or len(data) - position < length or data[position + 3] != message_id:
            return False
        position += length
    return True
