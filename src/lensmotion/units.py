"""Every physical constant and unit conversion of lensmotion, in one place.

Lens positions are the 12-bit counts of the position-sensitive detectors (PSDs): 0..4095 per axis,
centre 2048, one count = 3.5 mm / 4096 = 0.8545 um of lens shift. Time on the controller runs in
1 kHz ticks. Image-plane quantities are in sensor pixels (7.4 um). Object-space velocities are in
m/s and become image velocities through the focal length and the subject distance.

All other modules convert units only by calling the functions and classes defined here.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

__all__ = [
    "LENS_POSITIONS_PER_AXIS",
    "LENS_TRAVEL_MM",
    "MICRONS_PER_POSITION",
    "CENTRE_POSITION",
    "SAFE_WINDOW_POSITIONS",
    "POSITIONS_EXPLAINED",
    "SAFE_MIN_POSITION",
    "SAFE_MAX_POSITION",
    "CONTROL_RATE_HZ",
    "TICK_S",
    "POSITION_FRACTION_BITS",
    "SENSOR_WIDTH_PX",
    "SENSOR_HEIGHT_PX",
    "PIXEL_PITCH_UM",
    "DEFAULT_PX_PER_POSITION",
    "Optics",
    "seconds_to_ticks",
    "ticks_to_seconds",
    "is_tick_aligned",
    "seconds_to_microseconds",
    "microseconds_to_seconds",
    "nanoseconds_to_seconds",
    "positions_to_microns",
    "microns_to_positions",
    "positions_to_fixed",
    "fixed_to_positions",
    "to_fixed",
]

#: Number of distinct PSD readings per axis (12-bit ADC).
LENS_POSITIONS_PER_AXIS = 4096
#: Lens travel covered by the full 12-bit range, per axis (from the paper).
LENS_TRAVEL_MM = 3.5
#: Lens shift of one position count: 3.5 mm / 4096 = 0.8545 um.
MICRONS_PER_POSITION = LENS_TRAVEL_MM * 1000.0 / LENS_POSITIONS_PER_AXIS
#: The centre of the 12-bit range, where the element is held when idle or faulted.
CENTRE_POSITION = LENS_POSITIONS_PER_AXIS // 2
#: Width of the central window the paper restricts motion to (positions).
SAFE_WINDOW_POSITIONS = 3096
#: Lowest position inside the safe window (inclusive).
SAFE_MIN_POSITION = (LENS_POSITIONS_PER_AXIS - SAFE_WINDOW_POSITIONS) // 2
#: Highest position inside the safe window (inclusive).
SAFE_MAX_POSITION = SAFE_MIN_POSITION + SAFE_WINDOW_POSITIONS - 1
#: Rate of the firmware's control loop and motion sequencer.
CONTROL_RATE_HZ = 1000
#: Duration of one control tick.
TICK_S = 1.0 / CONTROL_RATE_HZ
#: Positions travel on the wire and in the firmware reference as signed Q(.8) fixed point.
POSITION_FRACTION_BITS = 8

#: Active pixels of the KAI-16000 sensor of the paper's Redlake camera.
SENSOR_WIDTH_PX = 4872
SENSOR_HEIGHT_PX = 3248
#: Pixel pitch of the KAI-16000.
PIXEL_PITCH_UM = 7.4
#: Image shift per lens position, g = N/d from the paper's calibrations (theory reference 2.3).
DEFAULT_PX_PER_POSITION = 0.178

#: The lens unit in plain words, for help texts and reports.
POSITIONS_EXPLAINED = (
    f"Lens positions are the 12-bit readings of the image-stabiliser element's position sensor, per axis: "
    f"{LENS_POSITIONS_PER_AXIS} positions over about {LENS_TRAVEL_MM:g} mm ({MICRONS_PER_POSITION:.4f} um each), "
    f"{CENTRE_POSITION} is the centre, and motion stays in the safe window {SAFE_MIN_POSITION}..{SAFE_MAX_POSITION}. "
    f"One position shifts the image by about {DEFAULT_PX_PER_POSITION} px (--px-per-position), so a parabola of "
    f"displacement d blurs a still point over N = {DEFAULT_PX_PER_POSITION} d pixels."
)

_TICK_TOLERANCE = 1e-9


def seconds_to_ticks(duration_s, *, strict=True):
    """Convert a duration to whole control ticks.

    Parameters
    ----------
    duration_s : float or array_like
        Duration in seconds.
    strict : bool, optional
        If True (default), raise ``ValueError`` when the duration is not a whole number of ticks;
        otherwise round to the nearest tick.

    Returns
    -------
    ticks : int or ndarray of int64
        Duration in 1 kHz ticks.
    """
    ticks_float = np.asarray(duration_s, dtype=float) * CONTROL_RATE_HZ
    if not np.all(np.abs(ticks_float) < 2.0**62):
        raise ValueError(f"duration {duration_s!r} s is not a finite number of control ticks")
    ticks = np.rint(ticks_float)
    if strict and np.any(np.abs(ticks_float - ticks) > _TICK_TOLERANCE * np.maximum(1.0, np.abs(ticks))):
        raise ValueError(f"duration {duration_s!r} s is not a whole number of {TICK_S * 1e3:g} ms control ticks")
    ticks = ticks.astype(np.int64)
    return int(ticks) if ticks.ndim == 0 else ticks


def ticks_to_seconds(ticks):
    """Convert control ticks to seconds.

    Parameters
    ----------
    ticks : int or array_like
        Number of 1 kHz ticks.

    Returns
    -------
    duration_s : float or ndarray
        Duration in seconds.
    """
    result = np.asarray(ticks, dtype=float) * TICK_S
    return float(result) if result.ndim == 0 else result


def seconds_to_microseconds(duration_s):
    """Seconds to microseconds (GenICam exposure times are in microseconds)."""
    return float(duration_s) * 1e6


def microseconds_to_seconds(duration_us):
    """Microseconds to seconds."""
    return float(duration_us) / 1e6


def nanoseconds_to_seconds(time_ns):
    """Nanoseconds (camera buffer timestamps) to seconds."""
    return int(time_ns) / 1e9


def is_tick_aligned(duration_s):
    """Return True when ``duration_s`` is a whole number of control ticks."""
    ticks_float = float(duration_s) * CONTROL_RATE_HZ
    if not math.isfinite(ticks_float):
        return False
    return abs(ticks_float - round(ticks_float)) <= _TICK_TOLERANCE * max(1.0, abs(ticks_float))


def positions_to_microns(positions):
    """Convert lens positions (or differences of them) to micrometres of lens shift."""
    return np.asarray(positions, dtype=float) * MICRONS_PER_POSITION


def microns_to_positions(microns):
    """Convert micrometres of lens shift to lens positions (float)."""
    return np.asarray(microns, dtype=float) / MICRONS_PER_POSITION


def to_fixed(value, fraction_bits, *, bits=32, signed=True):
    """Round a real value to a fixed-point integer with an overflow check.

    Parameters
    ----------
    value : float
        The real value.
    fraction_bits : int
        Number of fractional bits (the Q format's ``n`` in Qm.n).
    bits : int, optional
        Width of the integer that will hold the result (default 32).
    signed : bool, optional
        Whether the integer is signed (default True).

    Returns
    -------
    int
        ``round(value * 2**fraction_bits)``.

    Raises
    ------
    ValueError
        If the value is not finite or does not fit the integer.
    """
    if not math.isfinite(value):
        raise ValueError(f"cannot convert non-finite value {value!r} to fixed point")
    scaled = int(round(value * (1 << fraction_bits)))
    low, high = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
    if not low <= scaled <= high:
        raise ValueError(
            f"value {value!r} does not fit a {'signed' if signed else 'unsigned'} {bits}-bit integer "
            f"with {fraction_bits} fraction bits"
        )
    return scaled


def positions_to_fixed(positions):
    """Convert a lens position (positions, float) to the firmware's Q.8 integer representation."""
    return to_fixed(float(positions), POSITION_FRACTION_BITS)


def fixed_to_positions(fixed):
    """Convert the firmware's Q.8 integer position back to counts (float)."""
    return np.asarray(fixed, dtype=float) / (1 << POSITION_FRACTION_BITS)


@dataclass(frozen=True)
class Optics:
    """Lens-to-image geometry: how lens positions and object motion map onto sensor pixels.

    Parameters
    ----------
    px_per_position : float
        Image shift g in pixels per lens position, with sign (default 0.178, theory reference 2.3).
    focal_length_mm : float
        Focal length of the zoom setting (default 200 mm).
    subject_distance_m : float
        Distance from the lens to the moving subject (default 5.6 m, which puts a 0.3 m/s subject at
        about 1500 px/s: invariant at T = 300 and 400 ms, not at 500 ms with d = 1000).
    pixel_pitch_um : float
        Sensor pixel pitch (default 7.4 um, KAI-16000).
    """

    px_per_position: float = DEFAULT_PX_PER_POSITION
    focal_length_mm: float = 200.0
    subject_distance_m: float = 5.6
    pixel_pitch_um: float = PIXEL_PITCH_UM

    def __post_init__(self):
        for name in ("px_per_position", "focal_length_mm", "subject_distance_m", "pixel_pitch_um"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"Optics.{name} must be finite, got {value!r}")
        if self.px_per_position == 0:
            raise ValueError("Optics.px_per_position must be non-zero")
        if self.focal_length_mm <= 0 or self.pixel_pitch_um <= 0:
            raise ValueError("Optics.focal_length_mm and Optics.pixel_pitch_um must be positive")
        if self.subject_distance_m * 1000.0 <= self.focal_length_mm:
            raise ValueError(
                f"subject distance {self.subject_distance_m} m must exceed the focal length "
                f"{self.focal_length_mm} mm"
            )

    @property
    def magnification(self):
        """Lateral magnification f / (Z - f) of the thin-lens model (dimensionless)."""
        focal_length_m = self.focal_length_mm / 1000.0
        return focal_length_m / (self.subject_distance_m - focal_length_m)

    def positions_to_px(self, positions):
        """Image shift in pixels caused by a lens shift given in positions."""
        return np.asarray(positions, dtype=float) * self.px_per_position

    def px_to_positions(self, px):
        """Lens shift in positions that moves the image by ``px`` pixels."""
        return np.asarray(px, dtype=float) / self.px_per_position

    def object_velocity_to_px_per_s(self, velocity_m_per_s):
        """Image velocity (px/s) of an object moving at ``velocity_m_per_s`` at the subject distance."""
        return np.asarray(velocity_m_per_s, dtype=float) * self.magnification / (self.pixel_pitch_um * 1e-6)

    def px_per_s_to_object_velocity(self, velocity_px_per_s):
        """Object velocity (m/s) at the subject distance whose image moves at ``velocity_px_per_s``."""
        return np.asarray(velocity_px_per_s, dtype=float) * (self.pixel_pitch_um * 1e-6) / self.magnification

    def to_dict(self):
        """Plain-dict form for JSON metadata."""
        return asdict(self)
