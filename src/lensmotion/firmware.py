"""Binding (ctypes) to the host build of the lens-controller firmware: one simulated MCU, stepped tick by tick.

The C library ``liblensfw_host`` is the portable firmware core compiled for the host with a HAL that exchanges
bytes and samples with Python. It is found through the environment variable ``LENSMOTION_FIRMWARE_LIB`` (path
of the library file, for development builds), else next to this package (installed by ``make install``).
At load, its ABI version and the protocol hash compiled into it are checked against this module and
:mod:`lensmotion.protocol`.

Typical hardware-in-the-loop use::

    fw, encoder = Firmware(), protocol.Encoder()
    for message in program.to_messages():
        fw.receive(encoder.encode(message))
    while True:
        out = fw.tick(sensor_positions)      # drive_duty for the coils, trigger for the camera
        ...                              # integrate the plant with out.drive_duty for one tick
        replies = decoder.feed(fw.transmit())

Timing: bytes passed to :meth:`Firmware.receive` are processed at once (as if the main loop ran before the next
tick); a ``start`` takes effect on the next :meth:`Firmware.tick`, which executes the program's first command.
While a host program runs (from its ``start``), a valid frame must arrive at least every ``watchdog_ticks`` (default
``DEFAULT_WATCHDOG_TICKS`` = 500 ticks; ``configure_system`` changes it, 0 disables) or the ``link_lost`` fault
latches: send ``heartbeat`` frames during long programs.
"""

from __future__ import annotations

import ctypes
from typing import NamedTuple

import numpy as np

from lensmotion import native_library, protocol

__all__ = [
    "ABI_VERSION",
    "FirmwareUnavailableError",
    "TickOutput",
    "FirmwareStatus",
    "AxisConfig",
    "FirmwareLimits",
    "Firmware",
    "library_path",
    "load_library",
    "pid_step_native",
    "ParserEvent",
    "parse_frames_native",
]

#: Version of the C ABI this module speaks (``LENSFW_ABI_VERSION`` in firmware/include/lensfw/config.h).
ABI_VERSION = 5
_STATUS_WORDS = 16
_AXIS_CONFIG_WORDS = 9
_PID_CONFIG_WORDS = 7
_PID_STATE_WORDS = 5
_PARSE_EVENT_WORDS = 4
_TX_CHUNK = 65536

_Int32Array2 = ctypes.c_int32 * 2


class FirmwareUnavailableError(RuntimeError):
    """The firmware host library is missing, cannot be loaded, or does not match this package."""


class TickOutput(NamedTuple):
    """What one control tick produces.

    Attributes
    ----------
    drive_duty : ndarray of int32, shape (2,)
        Signed PWM duty of the X and Y coils, -511..511 (sign = polarity; positive drives towards higher positions).
    trigger : bool
        Camera exposure trigger output.
    """

    drive_duty: np.ndarray
    trigger: bool


class FirmwareStatus(NamedTuple):
    """Snapshot of the controller's state, read directly from its memory (no protocol traffic).

    Attributes
    ----------
    state, fault : str
        Names from the ``state`` and ``fault`` enums of the protocol.
    queue_depth : int
        Moves waiting in the queue.
    tick : int
        Ticks executed since reset.
    reference_positions_q8 : tuple of int
        (x, y) reference in Q.8 positions.
    measured_positions : tuple of int
        (x, y) last ADC samples.
    drive_duty : tuple of int
        (x, y) last drive.
    trigger : bool
    telemetry_dropped, rx_errors, tx_dropped : int
        Telemetry samples lost to a full ring, frames refused with a nak, frames not sent for lack of space.
    program_tick : int
        Ticks since the current (or last) program started.
    tx_pending_bytes : int
        Bytes waiting for :meth:`Firmware.transmit`.
    """

    state: str
    fault: str
    queue_depth: int
    tick: int
    reference_positions_q8: tuple
    measured_positions: tuple
    drive_duty: tuple
    trigger: bool
    telemetry_dropped: int
    rx_errors: int
    tx_dropped: int
    program_tick: int
    tx_pending_bytes: int


class ParserEvent(NamedTuple):
    """One event of the firmware's receive parser (:func:`parse_frames_native`).

    Attributes
    ----------
    kind : str
        ``"frame"`` (a CRC-valid frame) or ``"error"`` (a candidate dropped).
    result : str
        A ``result`` enum name: for a frame, what the main loop makes of it as a host-to-firmware frame (``ok``,
        ``unknown_message``, ``bad_payload``); for an error, why it was dropped (``bad_crc``, ``bad_length``,
        ``oversized``, ``truncated``).
    seq : int
        The frame's sequence number, or the dropped candidate's SEQ byte (0 if it had none).
    raw : bytes
        The frame's bytes (empty for an error).
    """

    kind: str
    result: str
    seq: int
    raw: bytes


class FirmwareLimits(NamedTuple):
    """The firmware's compiled-in sizes (``firmware/include/lensfw/config.h``), which are not part of the protocol.

    Attributes
    ----------
    queue_capacity : int
        Moves the queue holds ahead of the sequencer (reported in ``identify_response`` too).
    telemetry_capacity : int
        Telemetry samples buffered between the tick and the main loop.
    rx_timeout_ticks : int
        Quiet ticks after which a partial frame is dropped (``nak truncated``).
    """

    queue_capacity: int
    telemetry_capacity: int
    rx_timeout_ticks: int


class AxisConfig(NamedTuple):
    """An axis's controller configuration in firmware units (the fields of ``configure_axis``)."""

    kp_q16: int
    ki_q16: int
    kd_q16: int
    kv_q16: int
    d_filter_alpha_q15: int
    feedforward_duty: int
    duty_limit: int
    max_error_positions: int
    max_error_ticks: int


def library_path():
    """Path of the host library: ``$LENSMOTION_FIRMWARE_LIB``, else the copy installed in the package.

    Raises
    ------
    FirmwareUnavailableError
        If the environment variable names a missing file, or no library is installed.
    """
    return native_library.locate("lensfw_host", "LENSMOTION_FIRMWARE_LIB", "firmware host library",
                                  FirmwareUnavailableError)


_LIBRARY = None


def load_library():
    """Load (once) and check the host library; return the :class:`ctypes.CDLL`.

    Raises
    ------
    FirmwareUnavailableError
        If the library is absent, fails to load, or its ABI version or protocol hash differ from this package's.
    """
    global _LIBRARY
    if _LIBRARY is not None:
        return _LIBRARY
    path = library_path()
    try:
        lib = ctypes.CDLL(str(path))
    except OSError as error:
        raise FirmwareUnavailableError(f"cannot load firmware host library {path}: {error}") from error
    i32, u32, p = ctypes.c_int32, ctypes.c_uint32, ctypes.c_void_p
    pi32, pu8 = ctypes.POINTER(ctypes.c_int32), ctypes.POINTER(ctypes.c_uint8)
    signatures = {
        "lensfw_abi_version": (u32, []),
        "lensfw_protocol_hash": (u32, []),
        "lensfw_host_new": (p, []),
        "lensfw_host_free": (None, [p]),
        "lensfw_host_reset": (None, [p]),
        "lensfw_host_rx": (i32, [p, ctypes.c_char_p, i32]),
        "lensfw_host_tx": (i32, [p, pu8, i32]),
        "lensfw_host_tick": (i32, [p, pi32, pi32]),
        "lensfw_host_status": (None, [p, pi32]),
        "lensfw_host_axis_config": (i32, [p, i32, pi32]),
        "lensfw_host_limits": (None, [pi32]),
        "lensfw_pid_step_for_test": (i32, [pi32, pi32, i32, i32, i32]),
        "lensfw_host_store_size": (i32, []),
        "lensfw_host_store_read": (i32, [p, pu8, i32]),
        "lensfw_host_store_load": (i32, [p, ctypes.c_char_p, i32]),
        "lensfw_host_store_generation": (u32, [p]),
        "lensfw_host_set_trigger_input": (None, [p, i32]),
        "lensfw_host_parse_frames": (i32, [ctypes.c_char_p, i32, i32, pi32, i32, pu8, i32, pi32]),
    }
    try:
        for name, (restype, argtypes) in signatures.items():
            function = getattr(lib, name)
            function.restype = restype
            function.argtypes = argtypes
    except AttributeError as error:
        raise FirmwareUnavailableError(f"{path} is not a lensfw host library: {error}") from error
    abi = lib.lensfw_abi_version()
    if abi != ABI_VERSION:
        raise FirmwareUnavailableError(
            f"{path} has ABI version {abi}, this lensmotion needs {ABI_VERSION}: rebuild it (`make install`)"
        )
    lib_hash = lib.lensfw_protocol_hash()
    if lib_hash != protocol.PROTOCOL_HASH:
        raise FirmwareUnavailableError(
            f"{path} was built for protocol hash {lib_hash:#010x} but messages.txt hashes to "
            f"{protocol.PROTOCOL_HASH:#010x}: regenerate (scripts/gen_protocol.py) and rebuild"
        )
    _LIBRARY = lib
    return lib


class Firmware:
    """One simulated lens controller (the firmware core with the host HAL), stepped by the caller.

    Each instance owns its own controller state; instances are independent. Not thread-safe.

    Raises
    ------
    FirmwareUnavailableError
        On construction, if the host library is absent or mismatched.
    """

    def __init__(self):
        self._lib = load_library()
        handle = self._lib.lensfw_host_new()
        if not handle:
            raise MemoryError("lensfw_host_new failed")
        self._handle = ctypes.c_void_p(handle)
        self._sensor = _Int32Array2()
        self._drive = _Int32Array2()
        self._status = (ctypes.c_int32 * _STATUS_WORDS)()
        self._tx = (ctypes.c_uint8 * _TX_CHUNK)()
        self._tick = self._lib.lensfw_host_tick

    def close(self):
        """Free the controller (further calls raise ``ValueError``)."""
        if getattr(self, "_handle", None) is not None:
            self._lib.lensfw_host_free(self._handle)
            self._handle = None

    def __del__(self):
        self.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        self.close()

    def _checked(self):
        if self._handle is None:
            raise ValueError("Firmware instance is closed")
        return self._handle

    def reset(self):
        """Power-on reset: compiled-in defaults, element held at the centre, buffers and queue emptied."""
        self._lib.lensfw_host_reset(self._checked())

    def receive(self, data):
        """Deliver bytes that arrive on the controller's UART; they are parsed and executed at once.

        Parameters
        ----------
        data : bytes-like
            Any bytes (whole frames, fragments, garbage).
        """
        data = bytes(data)
        self._lib.lensfw_host_rx(self._checked(), data, len(data))

    def transmit(self):
        """Bytes the controller has sent since the last call (acks, replies, notifications, telemetry).

        Returns
        -------
        bytes
        """
        handle = self._checked()
        chunks = []
        while True:
            count = self._lib.lensfw_host_tx(handle, self._tx, _TX_CHUNK)
            if count <= 0:
                break
            chunks.append(ctypes.string_at(self._tx, count))
            if count < _TX_CHUNK:
                break
        return b"".join(chunks)

    def tick(self, sensor_positions):
        """Run one 1 kHz control tick.

        Parameters
        ----------
        sensor_positions : array_like of int, shape (2,)
            The (x, y) 12-bit ADC samples of this tick (values outside 0..4095 are clipped as an ADC would).

        Returns
        -------
        TickOutput
            The coil drive computed from these samples and the trigger output after the tick.
        """
        sensor = self._sensor
        sensor[0] = int(sensor_positions[0])
        sensor[1] = int(sensor_positions[1])
        trigger = self._tick(self._checked(), sensor, self._drive)
        return TickOutput(np.array(self._drive, dtype=np.int32), bool(trigger))

    def status(self):
        """Current :class:`FirmwareStatus`, read from the controller's memory."""
        self._lib.lensfw_host_status(self._checked(), self._status)
        s = list(self._status)
        return FirmwareStatus(
            state=protocol.SPEC.enum_label("state", s[0]),
            fault=protocol.SPEC.enum_label("fault", s[1]),
            queue_depth=s[2],
            tick=s[3] & 0xFFFFFFFF,
            reference_positions_q8=(s[4], s[5]),
            measured_positions=(s[6], s[7]),
            drive_duty=(s[8], s[9]),
            trigger=bool(s[10]),
            telemetry_dropped=s[11],
            rx_errors=s[12],
            tx_dropped=s[13],
            program_tick=s[14] & 0xFFFFFFFF,
            tx_pending_bytes=s[15],
        )

    def native_entry_points(self):
        """``(handle, tick address, tx address)``: this instance for native code that ticks it (``lensmotion.native_lens``).

        Returns
        -------
        tuple of int
        """
        return (self._checked().value, ctypes.cast(self._lib.lensfw_host_tick, ctypes.c_void_p).value,
                ctypes.cast(self._lib.lensfw_host_tx, ctypes.c_void_p).value)

    def set_trigger_input(self, level):
        """Set the level of the controller's trigger input (the camera's hot shoe) from the next tick on.

        Parameters
        ----------
        level : bool
            True high (the pulled-up idle level after a reset), False low (a hot shoe's X-sync contact closed).
        """
        self._lib.lensfw_host_set_trigger_input(self._checked(), 1 if level else 0)

    @property
    def store_size(self):
        """Bytes of the controller's non-volatile program store (the Cortex-M port's flash sector: 128 KiB)."""
        return int(self._lib.lensfw_host_store_size())

    def store_image(self):
        """The non-volatile program store as bytes (``store_size`` of them; 0xff where erased)."""
        out = (ctypes.c_uint8 * self.store_size)()
        count = self._lib.lensfw_host_store_read(self._checked(), out, self.store_size)
        return ctypes.string_at(out, count)

    def load_store_image(self, image):
        """Replace the program store with ``image`` (as flashed); the controller reads it at its next :meth:`reset`.

        Parameters
        ----------
        image : bytes-like
            Exactly ``store_size`` bytes, as :meth:`store_image` returns.
        """
        image = bytes(image)
        if self._lib.lensfw_host_store_load(self._checked(), image, len(image)) != 0:
            raise ValueError(f"a store image has {self.store_size} bytes, got {len(image)}")

    @property
    def store_generation(self):
        """Counts the store's erases and writes (persist the image when it changes)."""
        return int(self._lib.lensfw_host_store_generation(self._checked()))

    def limits(self):
        """The :class:`FirmwareLimits` this host library was built with."""
        out = (ctypes.c_int32 * 3)()
        self._lib.lensfw_host_limits(out)
        return FirmwareLimits(*out)

    def axis_config(self, axis):
        """The :class:`AxisConfig` of axis 0 (X) or 1 (Y) currently in effect."""
        out = (ctypes.c_int32 * _AXIS_CONFIG_WORDS)()
        if self._lib.lensfw_host_axis_config(self._checked(), int(axis), out) != 0:
            raise ValueError(f"axis must be 0 (X) or 1 (Y), got {axis!r}")
        return AxisConfig(*out)


def pid_step_native(config, state, ref_positions_q8, measured_positions, ref_slope_positions_q8=0):
    """Run the C PID step once (``lensfw_pid_step_for_test``), for bit-exact comparisons.

    Parameters
    ----------
    config : sequence of int, length 7
        kp_q16, ki_q16, kd_q16, kv_q16, d_filter_alpha_q15, feedforward_duty, duty_limit.
    state : sequence of int, length 5
        integral_q16, rate_q8, prev_measured_positions, primed, saturated.
    ref_positions_q8 : int
        Reference, Q.8 positions.
    measured_positions : int
        Measurement, counts.
    ref_slope_positions_q8 : int, optional
        Reference slope (velocity feed-forward input), Q.8 positions per tick; default 0.

    Returns
    -------
    drive_duty : int
    new_state : tuple of int, length 5
    """
    lib = load_library()
    if len(config) != _PID_CONFIG_WORDS or len(state) != _PID_STATE_WORDS:
        raise ValueError(f"config needs {_PID_CONFIG_WORDS} values and state {_PID_STATE_WORDS}")
    cfg = (ctypes.c_int32 * _PID_CONFIG_WORDS)(*(int(v) for v in config))
    st = (ctypes.c_int32 * _PID_STATE_WORDS)(*(int(v) for v in state))
    drive = lib.lensfw_pid_step_for_test(cfg, st, int(ref_positions_q8), int(ref_slope_positions_q8), int(measured_positions))
    return int(drive), tuple(st)


def parse_frames_native(data, finish=True):
    """Run the firmware's receive parser (``firmware/src/frame.c``) over ``data`` as its main loop drives it.

    Parameters
    ----------
    data : bytes-like
        A byte stream, as the controller's UART would receive it.
    finish : bool, optional
        The stream ends here: a pending partial frame is dropped as at the receive timeout (``truncated``, the rest
        rescanned), as :meth:`lensmotion.protocol.FrameDecoder.finish` does. Default True.

    Returns
    -------
    events : list of ParserEvent
    skipped : int
        Bytes skipped while hunting for SYNC (saturating at 65535, as in the firmware).
    """
    lib = load_library()
    data = bytes(data)
    max_events = len(data) + 1
    events = (ctypes.c_int32 * (_PARSE_EVENT_WORDS * max_events))()
    frames = (ctypes.c_uint8 * max(1, len(data)))()
    skipped = ctypes.c_int32()
    count = lib.lensfw_host_parse_frames(data, len(data), 1 if finish else 0, events, max_events, frames,
                                         max(1, len(data)), ctypes.byref(skipped))
    if count < 0:
        raise RuntimeError("lensfw_host_parse_frames: more events than bytes (cannot happen)")
    out = []
    offset = 0
    for i in range(count):
        kind, result, seq, length = events[i * _PARSE_EVENT_WORDS:(i + 1) * _PARSE_EVENT_WORDS]
        raw = bytes(frames[offset:offset + length])
        offset += length
        out.append(ParserEvent("frame" if kind == 1 else "error", protocol.SPEC.enum_label("result", result), seq, raw))
    return out, int(skipped.value)
