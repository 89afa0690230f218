"""The emulator's serial lines: a pseudo-terminal, an existing serial port, and an in-process pyserial look-alike.

Every line offers ``read() -> bytes`` (non-blocking, everything that arrived) and ``write(data) -> bytes lost``
to the emulator; :class:`InlinePort` is the other way round, a pyserial-like port for a host in the same process
with an emulator inside.
"""

from __future__ import annotations

import os
import time
import tty

from lensmotion import units
from lensmotion.link import DEFAULT_BAUDRATE

__all__ = ["PtyPort", "SerialPort", "InlinePort"]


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
        Passed to :class:`lensmotion.emulator.Emulator` (``rng``, ``lens``, ``h2f``, ``f2h``, ``record``).

    Attributes
    ----------
    emulator : Emulator
    """

    def __init__(self, clock=time.monotonic, **kwargs):
        from lensmotion.emulator import Emulator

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
