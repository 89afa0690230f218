"""Python reference of the firmware's fixed-point PID: gain conversion from SI units and the bit-exact step.

The firmware (``firmware/src/pid.c``) works in drive units: the output is a signed PWM duty in duty counts
(-511..511), the input a lens position in positions (the ADC reading), time in 1 kHz ticks. A current ``i`` (A) needs the duty
``R * i / V_s * 511`` under voltage drive, so an SI gain in A per count becomes a gain in duty per count by the
factor ``R * 511 / V_s`` (2044 duty/A with R = 20 ohm, V_s = 5 V). Gains travel in Q16.16, the derivative-filter
weight in Q0.15, positions in Q.8 (:mod:`lensmotion.units`); see ``docs/firmware.md``.

The control law, per tick n (e in positions, reference r in Q.8, measurement y in positions, s the reference slope
the sequencer reports: the current move's delta / K in positions/tick, 0 for ``move_now`` jumps and holds)::

    e_n     = r_n - y_n
    rate_n  = rate_{n-1} + alpha * ((y_n - y_{n-1}) - rate_{n-1})      # filtered measurement rate, positions/tick
    I_n     = clamp(I_{n-1} + K_i e_n, +-limit), frozen while saturated and growing (clamping anti-windup)
    u_n     = K_p e_n + I_n + u_ff + K_v s_n - K_d rate_n,   drive_n = round(clamp(u_n, +-limit))

With K_v = K_d (the default) a ramp sees the derivative-on-error law of the theory reference (section 3.6)
without its derivative kick on jumps; K_v = 0 leaves the derivative on the measurement alone, whose ramp lag is
(K_d + b) s / K_p before the integrator catches up (b the plant's viscous plus back-EMF damping in drive units).

References
----------
Theory reference section 3.6 (gains designed at omega_n = 2 pi 50 Hz, zeta = 0.7).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from lensmotion import protocol, units

__all__ = [
    "GAIN_FRACTION_BITS",
    "FILTER_FRACTION_BITS",
    "DUTY_MAX",
    "DriveConstants",
    "PidGainsSI",
    "FixedGains",
    "PidState",
    "DEFAULT_GAINS_X",
    "DEFAULT_GAINS_Y",
    "gains_to_fixed",
    "default_fixed_gains",
    "configure_axis_fields",
    "pid_step",
    "FixedPointPid",
]

#: Fraction bits of the P, I and D gains (Q16.16), from the protocol definition (``GAIN_FRACTION_BITS``).
GAIN_FRACTION_BITS = protocol.SPEC.constants["GAIN_FRACTION_BITS"]
#: Fraction bits of the derivative-filter weight (Q0.15), from the protocol definition.
FILTER_FRACTION_BITS = protocol.SPEC.constants["FILTER_FRACTION_BITS"]
#: Full-scale PWM duty in duty counts (10-bit signed drive), from the protocol definition (``DUTY_MAX``).
DUTY_MAX = protocol.SPEC.constants["DUTY_MAX"]


@dataclass(frozen=True)
class DriveConstants:
    """The coil driver that turns a duty into a current (theory reference 2.5).

    Parameters
    ----------
    coil_resistance_ohm : float
        Coil resistance R (default 20 ohm).
    supply_v : float
        H-bridge supply V_s (default 5 V).
    duty_max : int
        Duty counts at full scale (default 511).
    """

    coil_resistance_ohm: float = 20.0
    supply_v: float = 5.0
    duty_max: int = DUTY_MAX

    def __post_init__(self):
        if not (self.coil_resistance_ohm > 0 and self.supply_v > 0 and self.duty_max > 0):
            raise ValueError("DriveConstants: resistance, supply and duty_max must be positive")

    @property
    def duty_per_amp(self):
        """Duty counts per ampere of coil current, R * duty_max / V_s."""
        return self.coil_resistance_ohm * self.duty_max / self.supply_v


@dataclass(frozen=True)
class PidGainsSI:
    """PID gains in SI units per lens count, as designed in theory reference 3.6.

    Parameters
    ----------
    kp_a_per_count : float
        Proportional gain (A per count of error), default 8.43e-4.
    ki_a_per_count_s : float
        Integral gain (A per count-second), default 3.31e-2.
    kd_a_s_per_count : float
        Derivative gain on the measurement (A per count/s), default 3.76e-6.
    kv_a_s_per_count : float or None
        Reference-velocity feed-forward gain (A per count/s of the reference slope); None (default) means equal
        to ``kd_a_s_per_count``, which gives a ramp the derivative-on-error behaviour (docs/firmware.md).
    derivative_filter_hz : float
        Corner of the first-order filter on the measured rate, default 150 Hz.
    feedforward_a : float
        Constant current offset (the gravity term m g / K_f on Y, 0.098 A), default 0.
    duty_limit : int
        Output saturation in duty counts, default 511.
    """

    kp_a_per_count: float = 8.43e-4
    ki_a_per_count_s: float = 3.31e-2
    kd_a_s_per_count: float = 3.76e-6
    kv_a_s_per_count: float | None = None
    derivative_filter_hz: float = 150.0
    feedforward_a: float = 0.0
    duty_limit: int = DUTY_MAX


#: Default X-axis gains (no feed-forward).
DEFAULT_GAINS_X = PidGainsSI()
#: Default Y-axis gains: the gravity offset m g / K_f = 98 mA.
DEFAULT_GAINS_Y = PidGainsSI(feedforward_a=0.098)


@dataclass(frozen=True)
class FixedGains:
    """Integer gains in firmware units (the ``configure_axis`` fields and ``struct lensfw_pid_config``).

    ``kv_q16`` (keyword only) is the velocity feed-forward gain, duty per count/tick of reference slope in
    Q16.16; left out (None) it is set equal to ``kd_q16``, the firmware's default.
    """

    kp_q16: int
    ki_q16: int
    kd_q16: int
    d_filter_alpha_q15: int
    feedforward_duty: int
    duty_limit: int
    kv_q16: int | None = field(default=None, kw_only=True)

    def __post_init__(self):
        if self.kv_q16 is None:
            object.__setattr__(self, "kv_q16", self.kd_q16)
        for name in ("kp_q16", "ki_q16", "kd_q16", "kv_q16"):
            value = getattr(self, name)
            if not 0 <= value <= 2**31 - 1:
                raise ValueError(f"FixedGains.{name}={value} outside 0..2^31-1")
        if not 1 <= self.d_filter_alpha_q15 <= 1 << FILTER_FRACTION_BITS:
            raise ValueError(f"FixedGains.d_filter_alpha_q15={self.d_filter_alpha_q15} outside 1..32768")
        if not 1 <= self.duty_limit <= DUTY_MAX:
            raise ValueError(f"FixedGains.duty_limit={self.duty_limit} outside 1..{DUTY_MAX}")
        if abs(self.feedforward_duty) > self.duty_limit:
            raise ValueError(f"FixedGains.feedforward_duty={self.feedforward_duty} exceeds duty_limit")

    def as_config_vector(self):
        """The seven integers of ``lensfw_pid_step_for_test``'s configuration (``configure_axis`` order)."""
        return (self.kp_q16, self.ki_q16, self.kd_q16, self.kv_q16, self.d_filter_alpha_q15, self.feedforward_duty,
                self.duty_limit)


def gains_to_fixed(gains, drive=DriveConstants(), tick_s=units.TICK_S):
    """Convert SI gains to the firmware's integers.

    Parameters
    ----------
    gains : PidGainsSI
    drive : DriveConstants, optional
    tick_s : float, optional
        Control period (default 1 ms).

    Returns
    -------
    FixedGains

    Raises
    ------
    ValueError
        If a gain is negative or does not fit its Q format.
    """
    scale = drive.duty_per_amp
    kv = gains.kd_a_s_per_count if gains.kv_a_s_per_count is None else gains.kv_a_s_per_count
    if min(gains.kp_a_per_count, gains.ki_a_per_count_s, gains.kd_a_s_per_count, kv) < 0:
        raise ValueError("PID gains must not be negative")
    if not gains.derivative_filter_hz > 0:
        raise ValueError("derivative_filter_hz must be positive")
    alpha = 1.0 - math.exp(-2.0 * math.pi * gains.derivative_filter_hz * tick_s)
    return FixedGains(
        kp_q16=units.to_fixed(gains.kp_a_per_count * scale, GAIN_FRACTION_BITS),
        ki_q16=units.to_fixed(gains.ki_a_per_count_s * tick_s * scale, GAIN_FRACTION_BITS),
        kd_q16=units.to_fixed(gains.kd_a_s_per_count / tick_s * scale, GAIN_FRACTION_BITS),
        kv_q16=units.to_fixed(kv / tick_s * scale, GAIN_FRACTION_BITS),
        d_filter_alpha_q15=max(1, units.to_fixed(alpha, FILTER_FRACTION_BITS)),
        feedforward_duty=int(round(gains.feedforward_a * scale)),
        duty_limit=int(gains.duty_limit),
    )


def default_fixed_gains(axis):
    """The compiled-in firmware gains of axis 0 (X) or 1 (Y), from the theory reference's design."""
    if axis not in (0, 1):
        raise ValueError(f"axis must be 0 (X) or 1 (Y), got {axis!r}")
    return gains_to_fixed(DEFAULT_GAINS_X if axis == 0 else DEFAULT_GAINS_Y)


def configure_axis_fields(axis, fixed, *, max_error_positions=256, max_error_ticks=100):
    """Fields of a ``configure_axis`` message (pass to :func:`lensmotion.protocol.encode_frame`).

    Parameters
    ----------
    axis : int
        0 (X) or 1 (Y).
    fixed : FixedGains
    max_error_positions : int, optional
        Tracking-fault threshold in positions (0 disables), default 256.
    max_error_ticks : int, optional
        Ticks the error may exceed the threshold before the fault latches, default 100.
    """
    if axis not in (0, 1):
        raise ValueError(f"axis must be 0 (X) or 1 (Y), got {axis!r}")
    return {
        "axis": axis,
        "kp_q16": fixed.kp_q16,
        "ki_q16": fixed.ki_q16,
        "kd_q16": fixed.kd_q16,
        "kv_q16": fixed.kv_q16,
        "d_filter_alpha_q15": fixed.d_filter_alpha_q15,
        "feedforward_duty": fixed.feedforward_duty,
        "duty_limit": fixed.duty_limit,
        "max_error_positions": int(max_error_positions),
        "max_error_ticks": int(max_error_ticks),
    }


@dataclass(frozen=True)
class PidState:
    """The PID state (``struct lensfw_pid_state``): integrator (duty, Q16.16), filtered rate (positions/tick, Q.8),
    previous measurement (positions), primed and saturated flags."""

    integral_q16: int = 0
    rate_q8: int = 0
    prev_measured_positions: int = 0
    primed: int = 0
    saturated: int = 0

    def as_vector(self):
        """The five integers of ``lensfw_pid_step_for_test``'s state."""
        return (self.integral_q16, self.rate_q8, self.prev_measured_positions, self.primed, self.saturated)


def _round_shift(value, bits):
    # floor((v + 2^(bits-1)) / 2^bits): Python's >> floors, as the C helper lensfw_round_shift does.
    return (value + (1 << (bits - 1))) >> bits


def _clamp(value, low, high):
    return low if value < low else high if value > high else value


def pid_step(fixed, state, ref_positions_q8, measured_positions, ref_slope_positions_q8=0):
    """One PID step, bit-exact with the firmware's ``lensfw_pid_step``.

    Parameters
    ----------
    fixed : FixedGains
    state : PidState
    ref_positions_q8 : int
        Reference, Q.8 positions (int32).
    measured_positions : int
        Measurement, counts (int32).
    ref_slope_positions_q8 : int, optional
        Reference slope, Q.8 positions per tick (int32): what the sequencer reports for the current move
        (0 for jumps and holds, the default).

    Returns
    -------
    drive_duty : int
        Within ``+-fixed.duty_limit``.
    new_state : PidState
    """
    limit_q16 = fixed.duty_limit << 16
    if not state.primed:
        state = PidState(state.integral_q16, 0, measured_positions, 1, state.saturated)
    error_q8 = ref_positions_q8 - measured_positions * 256
    diff_q8 = (measured_positions - state.prev_measured_positions) * 256
    rate_q8 = _clamp(state.rate_q8 + _round_shift(fixed.d_filter_alpha_q15 * (diff_q8 - state.rate_q8), 15),
                     -(2**31), 2**31 - 1)
    p_q16 = _round_shift(fixed.kp_q16 * error_q8, 8)
    d_q16 = _round_shift(fixed.kd_q16 * rate_q8, 8)
    i_step_q16 = _round_shift(fixed.ki_q16 * error_q8, 8)
    i_new_q16 = _clamp(state.integral_q16 + i_step_q16, -limit_q16, limit_q16)
    ff_q16 = (fixed.feedforward_duty << 16) + _round_shift(fixed.kv_q16 * ref_slope_positions_q8, 8)
    u_no_i_q16 = p_q16 + ff_q16 - d_q16
    u_q16 = u_no_i_q16 + i_new_q16
    if (u_q16 > limit_q16 and i_step_q16 > 0) or (u_q16 < -limit_q16 and i_step_q16 < 0):
        i_new_q16 = state.integral_q16
        u_q16 = u_no_i_q16 + i_new_q16
    saturated = int(u_q16 > limit_q16 or u_q16 < -limit_q16)
    drive = _round_shift(_clamp(u_q16, -limit_q16, limit_q16), 16)
    return drive, PidState(i_new_q16, rate_q8, measured_positions, 1, saturated)


class FixedPointPid:
    """Stateful wrapper of :func:`pid_step` for loop simulations.

    Parameters
    ----------
    fixed : FixedGains
    """

    def __init__(self, fixed):
        self.fixed = fixed
        self.state = PidState()

    def reset(self):
        """Clear the state (the gains are kept)."""
        self.state = PidState()

    def step(self, ref_positions_q8, measured_positions, ref_slope_positions_q8=0):
        """Advance one tick (reference and slope in Q.8 positions, positions/tick); return the drive in duty counts."""
        drive, self.state = pid_step(self.fixed, self.state, int(ref_positions_q8), int(measured_positions),
                                     int(ref_slope_positions_q8))
        return drive
