"""Physical twin of the image-stabiliser floating element: mechanics, voice coil, PWM driver and PSD sensor per axis.

The model follows the theory reference sections 2.5-2.6 and 3.1-3.5. Each axis (X, Y) is a mass on a weak
spring with viscous damping, Coulomb friction with stiction, gravity (Y in landscape; split by the camera roll),
inelastic end stops and a voice coil (force constant ``K_f``, resistance ``R``, inductance ``L``, back-EMF)
driven by an H-bridge whose voltage follows the firmware's signed PWM duty. The position-sensitive detector
(PSD) reading is distorted, low-pass filtered, cross-coupled between the axes, sampled with timing jitter, noisy,
and quantised by a 12-bit ADC whose count 2048 means zero lens offset.

Internally the state is in SI units (lens offset from the centre in metres, m/s, A); positions enter and leave
the model as lens positions (``lensmotion.units``). The physics runs at ``substeps_per_tick`` sub-steps per
1 kHz control tick (default 20, i.e. 50 us), vectorised over the two axes:

* coil current: exact exponential update of ``L di/dt = V - R i - K_f v`` over the sub-step;
* mechanics: semi-implicit (symplectic) Euler, velocity first, then position;
* friction: stiction holds the element while ``|v| < v_s`` and the net applied force stays within
  ``stiction_ratio * F_c``; otherwise kinetic friction ``F_c`` opposes the motion (or the net force when
  breaking away), and a velocity that friction would reverse within a sub-step is set to zero.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from lensmotion import native_lens, units

__all__ = [
    "AXES",
    "ENGINES",
    "MechanicsParams",
    "CoilParams",
    "DriverParams",
    "PsdParams",
    "LensParams",
    "LensTrace",
    "LensModel",
]

#: Axis names in array order: index 0 is X (image columns), index 1 is Y (image rows).
AXES = ("x", "y")

#: How :class:`LensModel` integrates: the C tick where the native library loads, else Python ("auto"); either one.
ENGINES = ("auto", "native", "python")

#: Standard gravity (m/s^2).
STANDARD_GRAVITY_M_PER_S2 = 9.80665


def _check_finite(owner, **values):
    for name, value in values.items():
        if not math.isfinite(value):
            raise ValueError(f"{owner}.{name} must be finite, got {value!r}")


def _check_non_negative(owner, **values):
    _check_finite(owner, **values)
    for name, value in values.items():
        if value < 0:
            raise ValueError(f"{owner}.{name} must be >= 0, got {value!r}")


def _checked_duty(drive_duty):
    """A requested drive duty as a float (2,) array, refused unless it has that shape and is finite."""
    duty = np.asarray(drive_duty, dtype=float)
    if duty.shape != (2,):
        raise ValueError(f"drive_duty must have shape (2,), got {duty.shape}")
    if not np.all(np.isfinite(duty)):
        raise ValueError("drive_duty must be finite")
    return duty


def _check_positive(owner, **values):
    _check_finite(owner, **values)
    for name, value in values.items():
        if value <= 0:
            raise ValueError(f"{owner}.{name} must be > 0, got {value!r}")


@dataclass(frozen=True)
class MechanicsParams:
    """Mechanical parameters of the floating element, identical for both axes (theory reference 2.5, 3.2-3.3).

    Parameters
    ----------
    mass_kg : float
        Moving mass: lens group, holder and coils (default 10 g).
    stiffness_n_per_m : float
        In-plane suspension stiffness towards the centre (default 20 N/m, f_n = 7.1 Hz); 0 is an ideal float.
    damping_n_s_per_m : float
        Viscous damping (default 0.05 N s/m).
    coulomb_friction_mean_n : float
        Mean kinetic (Coulomb) friction force F_c (default 2 mN).
    coulomb_friction_sigma_n : float
        Run-to-run standard deviation of F_c; F_c is drawn per axis at every ``LensModel.reset`` from
        N(mean, sigma) and clipped at 0 (default 0.5 mN).
    stiction_ratio : float
        Break-away force as a multiple of F_c (default 1.3).
    stiction_velocity_m_per_s : float
        Below this speed the element can stick (default 1 um/s).
    gravity_m_per_s2 : float
        Gravitational acceleration (default 9.80665 m/s^2); 0 removes gravity.
    camera_roll_rad : float
        Camera roll angle; gravity acts with factor sin(roll) on X and cos(roll) on Y, towards lower positions
        (default 0: landscape, all of gravity on Y).
    end_stop_positions : float
        Inelastic end stops at +-this offset from the centre, in lens positions (default 2048, +-1.75 mm).
    """

    mass_kg: float = 0.010
    stiffness_n_per_m: float = 20.0
    damping_n_s_per_m: float = 0.05
    coulomb_friction_mean_n: float = 2.0e-3
    coulomb_friction_sigma_n: float = 0.5e-3
    stiction_ratio: float = 1.3
    stiction_velocity_m_per_s: float = 1.0e-6
    gravity_m_per_s2: float = STANDARD_GRAVITY_M_PER_S2
    camera_roll_rad: float = 0.0
    end_stop_positions: float = 2048.0

    def __post_init__(self):
        _check_positive("MechanicsParams", mass_kg=self.mass_kg, end_stop_positions=self.end_stop_positions)
        _check_non_negative(
            "MechanicsParams",
            stiffness_n_per_m=self.stiffness_n_per_m,
            damping_n_s_per_m=self.damping_n_s_per_m,
            coulomb_friction_mean_n=self.coulomb_friction_mean_n,
            coulomb_friction_sigma_n=self.coulomb_friction_sigma_n,
            stiction_velocity_m_per_s=self.stiction_velocity_m_per_s,
            gravity_m_per_s2=self.gravity_m_per_s2,
        )
        _check_finite("MechanicsParams", camera_roll_rad=self.camera_roll_rad)
        if self.stiction_ratio < 1.0 or not math.isfinite(self.stiction_ratio):
            raise ValueError(f"MechanicsParams.stiction_ratio must be finite and >= 1, got {self.stiction_ratio!r}")

    @property
    def gravity_factors(self):
        """(gamma_X, gamma_Y) = (sin roll, cos roll): the share of gravity acting on each axis."""
        return np.array([math.sin(self.camera_roll_rad), math.cos(self.camera_roll_rad)])


@dataclass(frozen=True)
class CoilParams:
    """Voice-coil actuator of each axis (theory reference 2.5, 3.4).

    Parameters
    ----------
    force_constant_n_per_a : float
        Force constant K_f at the centre, equal to the back-EMF constant in V s/m (default 1.0 N/A).
    resistance_ohm : float
        Coil resistance R (default 20 ohm).
    inductance_h : float
        Coil inductance L (default 0.3 mH, tau_e = 15 us).
    force_constant_bell_fraction : float
        Bell-shaped position dependence: K_f(x) = K_f * (1 - fraction * (x / x_stop)^2), i.e. nominal at the
        centre and lower by ``fraction`` at the end stops (default 0.03).
    """

    force_constant_n_per_a: float = 1.0
    resistance_ohm: float = 20.0
    inductance_h: float = 0.3e-3
    force_constant_bell_fraction: float = 0.03

    def __post_init__(self):
        _check_positive(
            "CoilParams",
            force_constant_n_per_a=self.force_constant_n_per_a,
            resistance_ohm=self.resistance_ohm,
            inductance_h=self.inductance_h,
        )
        _check_non_negative("CoilParams", force_constant_bell_fraction=self.force_constant_bell_fraction)
        if self.force_constant_bell_fraction >= 1.0:
            raise ValueError("CoilParams.force_constant_bell_fraction must be < 1")


@dataclass(frozen=True)
class DriverParams:
    """H-bridge PWM driver between the firmware's duty output and the coil (theory reference 3.4, 3.6).

    Parameters
    ----------
    supply_v : float
        Bridge supply V_s; the coil sees V = V_s * duty / full_scale_duty (default 5 V).
    full_scale_duty : int
        Firmware duty count that means 100 % (default 511: 10-bit signed duty -511..511).
    pwm_bits : int
        Signed resolution of the PWM hardware including the polarity bit; the duty fraction is quantised to
        ``2**(pwm_bits - 1) - 1`` steps per polarity (default 10; 8 makes a coarser driver).
    compute_latency_s : float
        Delay from the ADC sample to the new duty taking effect: the previous duty stays on the coil for this
        long at the start of each tick, rounded to whole sub-steps (default 0.1 ms; at most one tick).
    pwm_frequency_hz : float
        PWM carrier frequency; the ripple is filtered mechanically, so only the per-tick average is modelled
        and the value is descriptive (default 20 kHz).
    """

    supply_v: float = 5.0
    full_scale_duty: int = 511
    pwm_bits: int = 10
    compute_latency_s: float = 1.0e-4
    pwm_frequency_hz: float = 20_000.0

    def __post_init__(self):
        _check_positive("DriverParams", supply_v=self.supply_v, pwm_frequency_hz=self.pwm_frequency_hz)
        if int(self.full_scale_duty) != self.full_scale_duty or self.full_scale_duty < 1:
            raise ValueError(f"DriverParams.full_scale_duty must be a positive integer, got {self.full_scale_duty!r}")
        if int(self.pwm_bits) != self.pwm_bits or not 2 <= self.pwm_bits <= 24:
            raise ValueError(f"DriverParams.pwm_bits must be an integer in 2..24, got {self.pwm_bits!r}")
        _check_non_negative("DriverParams", compute_latency_s=self.compute_latency_s)
        if self.compute_latency_s > units.TICK_S:
            raise ValueError(
                f"DriverParams.compute_latency_s must not exceed one tick ({units.TICK_S} s), "
                f"got {self.compute_latency_s!r}"
            )

    @property
    def pwm_steps(self):
        """Number of PWM steps per polarity: 2**(pwm_bits - 1) - 1."""
        return (1 << (int(self.pwm_bits) - 1)) - 1


@dataclass(frozen=True)
class PsdParams:
    """PSD position sensor, analogue low-pass filter and 12-bit ADC (theory reference 2.6, 3.5, 3.8).

    Parameters
    ----------
    noise_sigma_lsb : float
        White noise added before quantisation, in positions of ADC reading (default 0.57, calibrated with the jitter to the
        d column of Table 1 read as PSD positions; see docs/lens-model.md).
    timing_jitter_sigma_s : float
        Standard deviation of the sample instant around the 1 kHz schedule (default 35 us: the closed form of the
        theory reference section 3.8 with the loop's measured noise gain; see docs/lens-model.md).
    distortion_fraction : float
        Smooth static (cubic) PSD distortion D(u) = u * (1 + fraction * (u / u_ref)^2), u the offset from the
        centre in positions: the reading is off by ``fraction`` of the offset at ``u_ref`` (default 0.01).
    distortion_reference_positions : float
        u_ref of the distortion, in positions from the centre (default 1548: the edge of the safe window).
    crosstalk_fraction : float
        Share of the other axis's (distorted) offset that leaks into each reading (default 0.005).
    lowpass_corner_hz : float
        Corner of the first-order analogue low-pass filter in front of the ADC; ``math.inf`` disables it
        (default 2 kHz: 80 us of lag, well inside the loop's phase margin).
    adc_bits : int
        ADC resolution; counts are clipped to 0..2**adc_bits - 1 (default 12).
    """

    noise_sigma_lsb: float = 0.57
    timing_jitter_sigma_s: float = 35.0e-6
    distortion_fraction: float = 0.01
    distortion_reference_positions: float = float(units.CENTRE_POSITION - units.SAFE_MIN_POSITION)
    crosstalk_fraction: float = 0.005
    lowpass_corner_hz: float = 2000.0
    adc_bits: int = 12

    def __post_init__(self):
        _check_non_negative(
            "PsdParams",
            noise_sigma_lsb=self.noise_sigma_lsb,
            timing_jitter_sigma_s=self.timing_jitter_sigma_s,
        )
        _check_finite(
            "PsdParams", distortion_fraction=self.distortion_fraction, crosstalk_fraction=self.crosstalk_fraction
        )
        _check_positive("PsdParams", distortion_reference_positions=self.distortion_reference_positions)
        if not self.lowpass_corner_hz > 0:
            raise ValueError(f"PsdParams.lowpass_corner_hz must be > 0 (inf disables), got {self.lowpass_corner_hz!r}")
        if self.timing_jitter_sigma_s > units.TICK_S / 4:
            raise ValueError("PsdParams.timing_jitter_sigma_s must not exceed a quarter of a control tick")
        if int(self.adc_bits) != self.adc_bits or not 8 <= self.adc_bits <= 16:
            raise ValueError(f"PsdParams.adc_bits must be an integer in 8..16, got {self.adc_bits!r}")

    @property
    def max_count(self):
        """Largest ADC count, 2**adc_bits - 1."""
        return (1 << int(self.adc_bits)) - 1


@dataclass(frozen=True)
class LensParams:
    """All parameters of the lens model, grouped by sub-system.

    Parameters
    ----------
    mechanics : MechanicsParams
    coil : CoilParams
    driver : DriverParams
    psd : PsdParams
        The position-sensitive detector (PSD) and its 12-bit ADC.
    substeps_per_tick : int
        Physics sub-steps per 1 kHz control tick (default 20: 50 us, 20 kHz).
    """

    mechanics: MechanicsParams = field(default_factory=MechanicsParams)
    coil: CoilParams = field(default_factory=CoilParams)
    driver: DriverParams = field(default_factory=DriverParams)
    psd: PsdParams = field(default_factory=PsdParams)
    substeps_per_tick: int = 20

    def __post_init__(self):
        if int(self.substeps_per_tick) != self.substeps_per_tick or self.substeps_per_tick < 4:
            raise ValueError(f"LensParams.substeps_per_tick must be an integer >= 4, got {self.substeps_per_tick!r}")
        for name, kind in (
            ("mechanics", MechanicsParams),
            ("coil", CoilParams),
            ("driver", DriverParams),
            ("psd", PsdParams),
        ):
            if not isinstance(getattr(self, name), kind):
                raise TypeError(f"LensParams.{name} must be a {kind.__name__}")

    @property
    def substep_s(self):
        """Physics time step in seconds."""
        return units.TICK_S / int(self.substeps_per_tick)

    @property
    def gravity_offset_duty(self):
        """Duty (duty counts, per axis) that holds the element against gravity at the centre: (2,) float."""
        current_a = self.mechanics.mass_kg * self.mechanics.gravity_m_per_s2 * self.mechanics.gravity_factors
        current_a = current_a / self.coil.force_constant_n_per_a
        return current_a * self.coil.resistance_ohm / self.driver.supply_v * self.driver.full_scale_duty

    def to_dict(self):
        """Nested plain-dict form for JSON metadata."""
        return asdict(self)


@dataclass(frozen=True)
class LensTrace:
    """Recorded history of a ``LensModel`` run since the last reset.

    Attributes
    ----------
    times_s : ndarray, shape (n,)
        Physics time of each recorded sample (end of each sub-step; the reset state is sample 0).
    positions : ndarray, shape (n, 2)
        True lens position in (fractional) positions, X then Y; 2048 is the centre.
    velocities_m_per_s : ndarray, shape (n, 2)
        True lens velocity.
    currents_a : ndarray, shape (n, 2)
        Coil current.
    tick_times_s : ndarray, shape (m,)
        Time at the end of each control tick.
    drive_duty : ndarray of int, shape (m, 2)
        Duty the firmware requested for each tick.
    applied_duty : ndarray, shape (m, 2)
        Duty after the driver's saturation and quantisation (duty counts, fractional when ``pwm_bits``
        is below 10).
    sensor_positions : ndarray of int, shape (m, 2)
        ADC positions sampled at the end of each tick (the input of the next tick).
    sample_offsets_s : ndarray, shape (m,)
        Timing jitter of each ADC sample relative to the end of its tick.
    saturated : ndarray of bool, shape (m, 2)
        Whether the requested duty exceeded the driver's range.
    coulomb_friction_n : ndarray, shape (2,)
        F_c drawn for this run, per axis.
    end_stop_hits : ndarray of int, shape (2,)
        Number of sub-steps that ended at an end stop, per axis.
    """

    times_s: np.ndarray
    positions: np.ndarray
    velocities_m_per_s: np.ndarray
    currents_a: np.ndarray
    tick_times_s: np.ndarray
    drive_duty: np.ndarray
    applied_duty: np.ndarray
    sensor_positions: np.ndarray
    sample_offsets_s: np.ndarray
    saturated: np.ndarray
    coulomb_friction_n: np.ndarray
    end_stop_hits: np.ndarray


class LensModel:
    """Simulated IS floating element with its coil drivers and PSD sensors, one control tick per ``step``.

    Parameters
    ----------
    params : LensParams, optional
        Physical parameters (defaults: theory reference section 2.5-3.5).
    rng : int or numpy.random.Generator, optional
        Seed or generator for friction draws, sensor noise and timing jitter. The same seed gives an
        identical run; different seeds give run-to-run variation.
    record : bool, optional
        Keep the sub-step trajectory and per-tick records for :meth:`trace` (default True; about 1.3 KB a
        tick). A long-running user such as the real-time emulator passes False.
    engine : {'auto', 'native', 'python'}, optional
        ``'native'``: every tick in C (native/src/lenssim.c, the sub-step loop of :meth:`_tick_substeps` with the
        same operations in the same order; the PSD filter as a recursion); ``'python'``: the numpy model (batched
        whole ticks where no friction regime changes, else the sub-step loop); ``'auto'`` (default) the C tick where
        the library loads. Both draw the same random numbers in the same order; their trajectories agree to
        rounding (``tests/test_native_lens.py``).

    Notes
    -----
    Call ``reset`` to start a run (it is called once by the constructor at the centre). Each ``step(duty)``
    applies the duty for one 1 ms tick (after ``DriverParams.compute_latency_s`` of the previous duty),
    integrates ``substeps_per_tick`` sub-steps, and returns the ADC positions sampled at the end of the tick, which
    the controller uses in the next tick.

    Examples
    --------
    >>> lens = LensModel(rng=1)
    >>> counts = lens.reset((2048, 2048))
    >>> counts = lens.step(np.array([0, 200]))
    """

    def __init__(self, params=None, rng=None, *, record=True, engine="auto"):
        self.params = LensParams() if params is None else params
        self.record = bool(record)
        if not isinstance(self.params, LensParams):
            raise TypeError("params must be a LensParams")
        if engine not in ENGINES:
            raise ValueError(f"unknown engine {engine!r}; choose one of {', '.join(ENGINES)}")
        if engine == "native" and not native_lens.available():
            raise native_lens.NativeLensUnavailableError(native_lens.load_error())
        #: The engine in use: ``'native'`` or ``'python'``.
        self.engine = "native" if engine == "native" or (engine == "auto" and native_lens.available()) else "python"
        self._rng = np.random.default_rng(rng)
        p = self.params
        self._n_sub = int(p.substeps_per_tick)
        self._dt_s = p.substep_s
        self._m_per_count = units.MICRONS_PER_POSITION * 1e-6
        self._stop_m = p.mechanics.end_stop_positions * self._m_per_count
        self._coil_decay = math.exp(-self._dt_s * p.coil.resistance_ohm / p.coil.inductance_h)
        self._gravity_n = -p.mechanics.mass_kg * p.mechanics.gravity_m_per_s2 * p.mechanics.gravity_factors
        self._latency_substeps = min(self._n_sub, int(round(p.driver.compute_latency_s / self._dt_s)))
        if math.isinf(p.psd.lowpass_corner_hz):
            self._lowpass_gain = 1.0
        else:
            self._lowpass_gain = 1.0 - math.exp(-2.0 * math.pi * p.psd.lowpass_corner_hz * self._dt_s)
        self._centre = float(units.CENTRE_POSITION)
        self.substep_ticks = 0
        # The state lives in one array that the native tick updates in place; the names are views into it.
        self._state = np.zeros(native_lens.STATE_SIZE)
        self._x_m, self._v_m_per_s, self._i_a, self._psd, self._voltage_v, self.coulomb_friction_n, \
            self._breakaway_n = (self._state[k:k + 2] for k in range(0, native_lens.STATE_SIZE, 2))
        self._end_stop_hits = np.zeros(2, dtype=np.int64)
        self._draws_per_tick = 3 if p.psd.timing_jitter_sigma_s > 0 else 2
        self._constants = self._native_constants()
        self._unrecorded_buffers = None
        self._build_recurrence()
        self.reset()

    def _native_constants(self):
        """The constants of the native tick (``native_lens.PARAMETERS``), from this model's parameters."""
        p = self.params
        values = {
            "substeps": self._n_sub, "latency_substeps": self._latency_substeps, "substep_s": self._dt_s,
            "coil_decay": self._coil_decay, "step_per_mass": self._dt_s / p.mechanics.mass_kg,
            "stiffness_n_per_m": p.mechanics.stiffness_n_per_m, "damping_n_s_per_m": p.mechanics.damping_n_s_per_m,
            "force_constant_n_per_a": p.coil.force_constant_n_per_a, "resistance_ohm": p.coil.resistance_ohm,
            "bell_fraction": p.coil.force_constant_bell_fraction,
            "stiction_velocity_m_per_s": p.mechanics.stiction_velocity_m_per_s, "stop_m": self._stop_m,
            "m_per_position": self._m_per_count, "centre_position": self._centre,
            "lowpass_gain": self._lowpass_gain, "distortion_fraction": p.psd.distortion_fraction,
            "distortion_reference_positions": p.psd.distortion_reference_positions,
            "crosstalk_fraction": p.psd.crosstalk_fraction, "noise_sigma_lsb": p.psd.noise_sigma_lsb,
            "timing_jitter_sigma_s": p.psd.timing_jitter_sigma_s, "tick_s": units.TICK_S,
            "supply_v": p.driver.supply_v, "full_scale_duty": float(p.driver.full_scale_duty),
            "pwm_steps": float(p.driver.pwm_steps), "max_count": float(p.psd.max_count),
            "gravity_x_n": self._gravity_n[0], "gravity_y_n": self._gravity_n[1],
        }
        return np.array([values[name] for name in native_lens.PARAMETERS], dtype=np.float64)

    # ------------------------------------------------------------------ state
    def reset(self, measured_positions=(units.CENTRE_POSITION, units.CENTRE_POSITION), velocity_m_per_s=(0.0, 0.0)):
        """Start a new run: place the element, draw this run's friction, clear the trace.

        Parameters
        ----------
        measured_positions : array_like, shape (2,)
            Initial true position (X, Y) in positions, inside the end stops.
        velocity_m_per_s : array_like, shape (2,)
            Initial velocity.

        Returns
        -------
        sensor_positions : ndarray of int64, shape (2,)
            ADC positions sampled at time 0 (input of the first control tick).
        """
        position = np.asarray(measured_positions, dtype=float)
        velocity = np.asarray(velocity_m_per_s, dtype=float)
        if position.shape != (2,) or velocity.shape != (2,):
            raise ValueError("measured_positions and velocity_m_per_s must have shape (2,)")
        if not (np.all(np.isfinite(position)) and np.all(np.isfinite(velocity))):
            raise ValueError("initial position and velocity must be finite")
        offset = position - self._centre
        stop = self.params.mechanics.end_stop_positions
        if np.any(np.abs(offset) > stop):
            raise ValueError(
                f"initial position {position.tolist()} lies outside the end stops "
                f"{self._centre - stop:g}..{self._centre + stop:g} counts"
            )
        mech = self.params.mechanics
        self.coulomb_friction_n[:] = np.clip(
            self._rng.normal(mech.coulomb_friction_mean_n, mech.coulomb_friction_sigma_n, size=2), 0.0, None
        )
        self._breakaway_n[:] = mech.stiction_ratio * self.coulomb_friction_n
        self._x_m[:] = offset * self._m_per_count
        self._v_m_per_s[:] = velocity
        self._i_a[:] = 0.0
        self._psd[:] = self._distort(offset)
        self._voltage_v[:] = 0.0
        self._time_s = 0.0
        self._tick = 0
        self._end_stop_hits[:] = 0
        self._rec_state = [np.stack([self._x_m, self._v_m_per_s, self._i_a])[None]]
        self._rec_ticks = []
        self.substep_ticks = 0
        buffer = np.empty((self._n_sub + 1, 2))
        buffer[:] = self._psd
        counts = self._sample(buffer, 0.0)
        self._initial_positions = counts
        return counts

    @property
    def time_s(self):
        """Simulated time since the last reset (s)."""
        return self._time_s

    @property
    def tick(self):
        """Number of control ticks simulated since the last reset."""
        return self._tick

    @property
    def measured_positions(self):
        """Current true position (X, Y) in fractional positions: (2,) float."""
        return self._centre + self._x_m / self._m_per_count

    @property
    def velocity_m_per_s(self):
        """Current true velocity (2,) in m/s."""
        return self._v_m_per_s.copy()

    @property
    def current_a(self):
        """Current coil current (2,) in A."""
        return self._i_a.copy()

    # ------------------------------------------------------------------ driver and sensor
    def applied_duty(self, drive_duty):
        """Duty the H-bridge actually applies for a requested firmware duty.

        Parameters
        ----------
        drive_duty : array_like of int, shape (2,)
            Signed duty in duty counts (full scale ``DriverParams.full_scale_duty``).

        Returns
        -------
        applied : ndarray, shape (2,)
            Saturated and quantised duty in duty counts.
        saturated : ndarray of bool, shape (2,)
            Whether the request exceeded full scale.
        """
        driver = self.params.driver
        duty = _checked_duty(drive_duty)
        full = float(driver.full_scale_duty)
        fraction = np.rint(duty) / full
        saturated = np.abs(fraction) > 1.0
        fraction = np.clip(fraction, -1.0, 1.0)
        steps = driver.pwm_steps
        return np.rint(fraction * steps) / steps * full, saturated

    def _distort(self, offset_positions):
        sensor = self.params.psd
        ratio = offset_positions / sensor.distortion_reference_positions
        return offset_positions * (1.0 + sensor.distortion_fraction * ratio * ratio)

    def _sample(self, psd_buffer, jitter_s):
        """ADC positions from the filtered PSD signal on this tick's sub-step grid, at the tick end + jitter."""
        sensor = self.params.psd
        position = self._n_sub + jitter_s / self._dt_s
        index = min(max(int(math.floor(position)), 0), self._n_sub - 1)
        fraction = position - index
        value = psd_buffer[index] + fraction * (psd_buffer[index + 1] - psd_buffer[index])
        coupled = value + sensor.crosstalk_fraction * value[::-1]
        noisy = coupled + self._centre + self._rng.normal(0.0, sensor.noise_sigma_lsb, size=2)
        return np.clip(np.rint(noisy), 0, sensor.max_count).astype(np.int64)

    # ------------------------------------------------------------------ dynamics
    def _build_recurrence(self):
        """Precompute the sub-step recurrence as matrices, for the batched (whole-tick) evaluation.

        Per axis the state s = (x, v, i) follows s' = M s + B u with u = (V, F) over one sub-step, where F
        collects the forces that are constant over a tick (gravity, kinetic friction, force-constant bell).
        ``M_stuck`` is the same recurrence with the element held by stiction (v' = 0, x' = x).
        """
        p = self.params
        n_sub, dt = self._n_sub, self._dt_s
        mass = p.mechanics.mass_kg
        stiffness = p.mechanics.stiffness_n_per_m
        damping = p.mechanics.damping_n_s_per_m
        kf = p.coil.force_constant_n_per_a
        resistance = p.coil.resistance_ohm
        a = self._coil_decay
        h = dt / mass
        coil_row = np.array([0.0, -(1.0 - a) * kf / resistance, a])
        coil_in = np.array([(1.0 - a) / resistance, 0.0])
        vel_row = np.array([-h * stiffness, 1.0 - h * damping, 0.0]) + h * kf * coil_row
        vel_in = np.array([0.0, h]) + h * kf * coil_in
        moving = np.array([np.array([1.0, 0.0, 0.0]) + dt * vel_row, vel_row, coil_row])
        moving_in = np.array([dt * vel_in, vel_in, coil_in])
        stuck = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], coil_row])
        stuck_in = np.array([[0.0, 0.0], [0.0, 0.0], coil_in])
        latency = self._latency_substeps
        tables = []
        for matrix, inputs in ((moving, moving_in), (stuck, stuck_in)):
            powers = np.empty((n_sub + 1, 3, 3))
            from_old = np.zeros((n_sub + 1, 3, 2))
            from_new = np.zeros((n_sub + 1, 3, 2))
            powers[0] = np.eye(3)
            for k in range(1, n_sub + 1):
                powers[k] = matrix @ powers[k - 1]
                input_matrix = inputs if k - 1 < latency else np.zeros((3, 2))
                from_old[k] = matrix @ from_old[k - 1] + input_matrix
                input_matrix = inputs if k - 1 >= latency else np.zeros((3, 2))
                from_new[k] = matrix @ from_new[k - 1] + input_matrix
            tables.append((powers, from_old, from_new))
        self._moving_tables, self._stuck_tables = tables
        decay = 1.0 - self._lowpass_gain
        k_idx = np.arange(1, n_sub + 1)
        exponent = k_idx[:, None] - k_idx[None, :]
        self._lowpass_weights = np.where(exponent >= 0, self._lowpass_gain * decay ** np.maximum(exponent, 0), 0.0)
        self._lowpass_carry = decay**k_idx

    @staticmethod
    def _propagate(tables, state, old_inputs, new_inputs):
        powers, from_old, from_new = tables
        return powers @ state + from_old @ old_inputs + from_new @ new_inputs

    def _tick_batched(self, state, old_voltage, new_voltage, constant_force):
        """Whole-tick trajectory (n_sub + 1, 3, 2) when no friction regime change happens, else None."""
        p = self.params
        v0 = state[1]
        v_stick = p.mechanics.stiction_velocity_m_per_s
        moving = np.abs(v0) >= v_stick
        direction = np.sign(v0)
        force = constant_force - self.coulomb_friction_n * np.where(moving, direction, 0.0)
        old_inputs = np.stack([old_voltage, force])
        new_inputs = np.stack([new_voltage, force])
        result = None
        if moving.any():
            result = self._propagate(self._moving_tables, state, old_inputs, new_inputs)
            signed = result[:, 1] * direction
            valid = (signed[:-1] >= v_stick).all(axis=0) & (signed[-1] > 0.0)
            valid &= (np.abs(result[1:, 0]) < self._stop_m).all(axis=0)
            if not np.all(valid[moving]):
                return None
        if not moving.all():
            held = self._propagate(self._stuck_tables, state, old_inputs, new_inputs)
            mech = p.mechanics
            velocity = held[:-1, 1]
            applied = (
                p.coil.force_constant_n_per_a * held[1:, 2]
                - mech.stiffness_n_per_m * held[:-1, 0]
                - mech.damping_n_s_per_m * velocity
                + constant_force
            )
            valid = (np.abs(applied) <= self._breakaway_n).all(axis=0) & (np.abs(state[0]) < self._stop_m)
            if not np.all(valid[~moving]):
                return None
            result = held if result is None else np.where(moving, result, held)
        return result

    def _tick_substeps(self, state, old_voltage, new_voltage, constant_force):
        """Sub-step by sub-step integration of one tick (handles sticking, break-away and end stops).

        Each axis runs as a loop over Python floats: the same IEEE operations in the same order as the vectorised
        form (``tests/test_lens_model.py`` keeps that form and checks equality to the bit), without the per-call
        cost of numpy on two-element arrays, which made these ticks the bulk of a HIL run.
        """
        p = self.params
        mech = p.mechanics
        n_sub, dt = self._n_sub, self._dt_s
        step_per_mass = dt / mech.mass_kg
        kf = p.coil.force_constant_n_per_a
        resistance = p.coil.resistance_ohm
        decay = self._coil_decay
        gain = 1.0 - decay
        stiffness, damping = mech.stiffness_n_per_m, mech.damping_n_s_per_m
        v_stick = mech.stiction_velocity_m_per_s
        stop = float(self._stop_m)
        latency = self._latency_substeps
        result = np.empty((n_sub + 1, 3, 2))
        result[0] = state
        hits = np.zeros(2, dtype=np.int64)
        for axis in range(2):
            x, v, i = (float(value) for value in state[:, axis])
            friction = float(self.coulomb_friction_n[axis])
            breakaway = float(self._breakaway_n[axis])
            force_constant = float(constant_force[axis])
            voltage, later_voltage = float(old_voltage[axis]), float(new_voltage[axis])
            trajectory = []
            for k in range(n_sub):
                if k == latency:
                    voltage = later_voltage
                i = decay * i + gain * (voltage - kf * v) / resistance
                force = kf * i - stiffness * x - damping * v + force_constant
                moving = abs(v) >= v_stick
                sign_of = v if moving else force
                direction = (sign_of > 0.0) - (sign_of < 0.0)
                v_new = v + (force - friction * direction) * step_per_mass
                if (not moving and abs(force) <= breakaway) or v_new * direction < 0.0:
                    v_new = 0.0
                x = x + v_new * dt
                if abs(x) >= stop:
                    x = min(max(x, -stop), stop)
                    if v_new * x > 0.0:
                        v_new = 0.0
                    hits[axis] += 1
                v = v_new
                trajectory.append((x, v, i))
            result[1:, :, axis] = trajectory
        return result, hits

    def step(self, drive_duty):
        """Advance one control tick with the given drive and sample the sensors for the next tick.

        Parameters
        ----------
        drive_duty : array_like of int, shape (2,)
            Signed PWM duty from the firmware (duty counts, -511..511 by default); values beyond full scale
            saturate.

        Returns
        -------
        sensor_positions : ndarray of int64, shape (2,)
            Position readings of the ADC (0..4095, centre 2048) sampled at the end of this tick plus timing jitter.

        Notes
        -----
        The native engine runs the sub-step loop in C. In the Python engine, ticks in which neither axis changes
        between sliding and sticking, reverses or reaches an end stop are evaluated in one batch from the
        precomputed sub-step recurrence (the same arithmetic as the sub-step loop, in matrix form); the others run
        sub-step by sub-step.
        """
        if self.engine == "native":
            return self._step_native(drive_duty)
        p = self.params
        applied, saturated = self.applied_duty(drive_duty)
        new_voltage = p.driver.supply_v * applied / p.driver.full_scale_duty
        state = np.stack([self._x_m, self._v_m_per_s, self._i_a])
        ratio = self._x_m / self._stop_m
        bell_force = (
            -p.coil.force_constant_n_per_a * p.coil.force_constant_bell_fraction * ratio * ratio
            * new_voltage / p.coil.resistance_ohm
        )
        constant_force = self._gravity_n + bell_force
        trajectory = self._tick_batched(state, self._voltage_v, new_voltage, constant_force)
        if trajectory is None:
            trajectory, hits = self._tick_substeps(state, self._voltage_v, new_voltage, constant_force)
            self._end_stop_hits += hits
            self.substep_ticks += 1
        self._x_m[:], self._v_m_per_s[:], self._i_a[:] = trajectory[-1]
        self._voltage_v[:] = new_voltage
        offsets = trajectory[1:, 0] / self._m_per_count
        psd_buffer = np.empty((self._n_sub + 1, 2))
        psd_buffer[0] = self._psd
        psd_buffer[1:] = self._lowpass_carry[:, None] * self._psd + self._lowpass_weights @ self._distort(offsets)
        self._psd[:] = psd_buffer[-1]
        self._time_s += units.TICK_S
        self._tick += 1
        sensor = p.psd
        jitter_s = 0.0
        if sensor.timing_jitter_sigma_s > 0:
            jitter_s = float(
                np.clip(self._rng.normal(0.0, sensor.timing_jitter_sigma_s), -units.TICK_S / 2, units.TICK_S / 2)
            )
        counts = self._sample(psd_buffer, jitter_s)
        if self.record:
            self._rec_state.append(trajectory[1:])
            self._rec_ticks.append((np.array(drive_duty, dtype=np.int64).reshape(1, 2), applied[None],
                                    counts[None], np.array([jitter_s]), saturated[None]))
        return counts

    def _integral_duty(self, drive_duty):
        """The requested duty as int32 (2,), checked as :meth:`applied_duty` checks it and rounded as it rounds."""
        duty = _checked_duty(drive_duty)
        # Anything beyond 4x full scale saturates alike; the bound keeps the value inside int32.
        bound = 4.0 * float(self.params.driver.full_scale_duty)
        return np.clip(np.rint(duty), -bound, bound).astype(np.int32)

    def _new_records(self, n_ticks, with_firmware=False):
        """Buffers for ``n_ticks`` ticks of native records and the ``Records`` structure pointing at them."""
        arrays = {"sensor": np.empty((n_ticks, 2), dtype=np.int32)}
        if self.record:
            arrays.update(trajectory=np.empty((n_ticks * self._n_sub, 3, 2)),
                          applied_duty=np.empty((n_ticks, 2)), saturated=np.empty((n_ticks, 2), dtype=np.uint8),
                          jitter_s=np.empty(n_ticks))
        if with_firmware:
            arrays.update(drive=np.empty((n_ticks, 2), dtype=np.int32), trigger=np.empty(n_ticks, dtype=np.uint8),
                          tx_end=np.empty(n_ticks, dtype=np.int64))
        records = native_lens.Records(**{name: array.ctypes.data for name, array in arrays.items()})
        return arrays, records

    def _keep_records(self, arrays, drive, ticks):
        """Append the first ``ticks`` ticks of native records to the trace; advance the clock."""
        for _ in range(ticks):
            self._time_s += units.TICK_S  # summed tick by tick, as step() sums it
        self._tick += ticks
        if not self.record:
            return
        self._rec_state.append(arrays["trajectory"][:ticks * self._n_sub])
        self._rec_ticks.append((drive[:ticks].astype(np.int64), arrays["applied_duty"][:ticks],
                                arrays["sensor"][:ticks].astype(np.int64), arrays["jitter_s"][:ticks],
                                arrays["saturated"][:ticks].astype(bool)))

    def _step_native(self, drive_duty):
        duty = self._integral_duty(drive_duty).reshape(1, 2)
        normals = self._rng.standard_normal(self._draws_per_tick)
        if self.record:
            arrays, records = self._new_records(1)
        else:  # nothing is kept: one set of buffers serves every tick
            if self._unrecorded_buffers is None:
                self._unrecorded_buffers = self._new_records(1)
            arrays, records = self._unrecorded_buffers
        native_lens.lens_ticks(self._constants, self._state, self._end_stop_hits, duty, normals, records)
        self._keep_records(arrays, duty, 1)
        return arrays["sensor"][0].astype(np.int64)

    def run_with_firmware(self, firmware, n_ticks, sensor_positions, *, stop_id=-1):
        """Run up to ``n_ticks`` ticks of a host firmware and this lens in C, as one loop (native engine only).

        Each tick is the firmware's tick on the sensor readings, then this model's tick on the drive it output,
        then the firmware's transmission read, as :meth:`lensmotion.rig.Rig.step` does it tick by tick.

        Parameters
        ----------
        firmware : lensmotion.firmware.Firmware
            The controller (bytes for it delivered beforehand).
        n_ticks : int
            Most ticks to run (>= 1).
        sensor_positions : array_like of int, shape (2,)
            ADC readings the first firmware tick gets.
        stop_id : int, optional
            Stop after the first tick that transmitted anything but whole frames with this message id (the
            telemetry id: stop on any reply); -1 (default) never stops early.

        Returns
        -------
        ticks : int
            Ticks run (1..n_ticks).
        drive : ndarray of int64, shape (ticks, 2)
            The firmware's duty of each tick.
        trigger : ndarray of bool, shape (ticks,)
            Its trigger output after each tick.
        sensor : ndarray of int64, shape (2,)
            The readings the next tick gets.
        tx : bytes
            What the firmware transmitted in these ticks.
        tx_end : ndarray of int64, shape (ticks,)
            ``len(tx)`` at the end of each tick (the last includes anything left in the firmware's buffer).

        Raises
        ------
        ValueError
            If this model's engine is not native or ``n_ticks`` < 1.
        """
        if self.engine != "native":
            raise ValueError("run_with_firmware needs the native engine")
        n_ticks = int(n_ticks)
        if n_ticks < 1:
            raise ValueError(f"n_ticks must be >= 1, got {n_ticks}")
        sensor = np.array(sensor_positions, dtype=np.int32).reshape(2)
        rng_state = self._rng.bit_generator.state
        draws = self._rng.standard_normal(n_ticks * self._draws_per_tick)
        tx = np.empty(max(1 << 16, 256 * n_ticks), dtype=np.uint8)
        arrays, records = self._new_records(n_ticks, with_firmware=True)
        ticks = native_lens.hil_ticks(self._constants, self._state, self._end_stop_hits,
                                      firmware.native_entry_points(), n_ticks, sensor, draws, tx, stop_id, records)
        if ticks < n_ticks:
            # Give back the draws of the ticks not run, so the stream stays the one tick-by-tick stepping draws.
            self._rng.bit_generator.state = rng_state
            self._rng.standard_normal(ticks * self._draws_per_tick)
        drive = arrays["drive"][:ticks].astype(np.int64)
        self._keep_records(arrays, drive, ticks)
        tx_end = arrays["tx_end"][:ticks].copy()
        sent = tx[:tx_end[-1]].tobytes() + firmware.transmit()
        tx_end[-1] = len(sent)
        return ticks, drive, arrays["trigger"][:ticks].astype(bool), sensor.astype(np.int64), sent, tx_end

    def run(self, drive_duty):
        """Apply a whole open-loop duty sequence, one row per tick.

        Parameters
        ----------
        drive_duty : array_like of int, shape (n_ticks, 2)

        Returns
        -------
        sensor_positions : ndarray of int64, shape (n_ticks, 2)
            The counts returned by each ``step``.
        """
        duty = np.asarray(drive_duty)
        if duty.ndim != 2 or duty.shape[1] != 2:
            raise ValueError(f"drive_duty must have shape (n_ticks, 2), got {duty.shape}")
        return np.array([self.step(row) for row in duty], dtype=np.int64).reshape(-1, 2)

    # ------------------------------------------------------------------ results
    def trace(self):
        """Everything recorded since the last reset.

        Returns
        -------
        LensTrace
            Sub-step samples (true position, velocity, current) and per-tick records (drive, sensor counts).
        """
        if not self.record:
            raise ValueError("this LensModel was made with record=False: it keeps no trace")
        states = np.concatenate(self._rec_state)
        n = states.shape[0]
        if self._rec_ticks:
            drive, applied, sensor, jitter, saturated = (np.concatenate(column) for column in zip(*self._rec_ticks))
        else:
            drive, applied, sensor = np.empty((0, 2), dtype=np.int64), np.empty((0, 2)), np.empty((0, 2), dtype=np.int64)
            jitter, saturated = np.empty(0), np.empty((0, 2), dtype=bool)
        m = len(jitter)
        return LensTrace(
            times_s=np.arange(n) * self._dt_s,
            positions=self._centre + states[:, 0] / self._m_per_count,
            velocities_m_per_s=states[:, 1].copy(),
            currents_a=states[:, 2].copy(),
            tick_times_s=(np.arange(m) + 1) * units.TICK_S,
            drive_duty=drive.astype(np.int64, copy=False),
            applied_duty=applied.astype(float, copy=False),
            sensor_positions=sensor.astype(np.int64, copy=False),
            sample_offsets_s=jitter.astype(float, copy=False),
            saturated=saturated.astype(bool, copy=False),
            coulomb_friction_n=self.coulomb_friction_n.copy(),
            end_stop_hits=self._end_stop_hits.copy(),
        )
