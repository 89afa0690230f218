"""Where firmware meets lens: the compiled firmware and the lens model advanced together, one control tick a step.

One :meth:`Rig.step` is one 1 kHz tick of the whole controller: the bytes that reached the UART before the tick
are delivered, the firmware ticks on the position-sensor readings the lens model sampled at the end of the
previous tick, the lens model integrates one tick with the drive the firmware output, and the bytes the
firmware transmitted come back::

    tx_bytes = rig.step(rx_bytes)

The in-process simulation (:class:`lensmotion.hil.HilSession`) and the real-time emulator behind a serial line
(:class:`lensmotion.emulator.Emulator`) both drive a rig, so with the same randomness and the same bytes on the
same ticks they go through exactly the same states.
"""

from __future__ import annotations

import math

from lensmotion import units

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

    Attributes
    ----------
    tick : int
        Ticks run so far.
    output : lensmotion.firmware.TickOutput or None
        Drive and trigger of the last tick.
    sensor_positions : ndarray of int64, shape (2,)
        The position-sensor readings the next tick's firmware step gets.
    """

    def __init__(self, lens=None, rng=None, firmware=None, start_positions=None, *, record=True):
        from lensmotion.firmware import Firmware
        from lensmotion.lens_model import LensModel, LensParams

        self.lens = LensModel(LensParams() if lens is None else lens, rng=rng, record=record)
        self.firmware = Firmware() if firmware is None else firmware
        self.firmware.reset()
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
        while self._input_events and self._input_events[0][0] <= self.tick:
            firmware.set_trigger_input(self._input_events.pop(0)[1])
        self.output = firmware.tick(self.sensor_positions)
        self.sensor_positions = self.lens.step(self.output.drive_duty)
        self.tick += 1
        return firmware.transmit()
