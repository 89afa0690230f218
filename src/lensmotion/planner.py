"""Planning a motion-invariant capture: the d and N_s that cover a range of object speeds at a given exposure.

The parabola's invariant range is |v| <= v_max = g 4d/T (1 - 1/N_s) in the image (eq. 3). Covering objects up to a
speed therefore needs d >= v T / (4 g (1 - 1/N_s)), and d is bounded by the lens's safe window; a larger d blurs
every still point over N = g d pixels, which lowers the MTF, raises the noise that deblurring amplifies and the
run-to-run variation of the path (:mod:`lensmotion.repeatability`). The planner takes, for each candidate N_s, the
smallest whole d whose tick-snapped program covers the speed with a margin, checks the actuator's limits, and
chooses the candidate with the shortest blur N. When no program inside the window covers the speed it refuses,
saying the longest exposure that would work.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from lensmotion import designers, units
from lensmotion.invariance import invariant_velocity_range_px_per_s
from lensmotion.program import ActuatorLimits, ProgramError

__all__ = ["DEFAULT_MARGIN", "DEFAULT_SEGMENT_CANDIDATES", "MTF_BAND_CYCLES_PER_PX", "PlanningError", "Candidate",
           "InvariantPlan", "plan_invariant", "mtf_figures", "largest_displacement_positions"]

#: Fraction by which v_max must exceed the fastest object: the simulated lens reaches eq. 3's speed to within about
#: 1 % and invariance frays within about 2 % of v_max (docs/reproduction.md, eq3 and fig7).
DEFAULT_MARGIN = 0.05
#: Segment counts tried (the paper's range, even: the vertex falls on a segment boundary).
DEFAULT_SEGMENT_CANDIDATES = (8, 12, 16, 20, 24, 28, 32)
#: Band of the MTF floor and the noise gain (cycles/px), as the fig8 experiment.
MTF_BAND_CYCLES_PER_PX = (0.05, 0.5)


class PlanningError(ValueError):
    """No program covers the asked range: the message says why and what would."""


def mtf_figures(n_px, band=MTF_BAND_CYCLES_PER_PX):
    """MTF floor and needed noise gain of the sampled 1/sqrt PSF of length N over a frequency band.

    Parameters
    ----------
    n_px : int
        PSF length N (px).
    band : (float, float), optional
        Frequencies (cycles/px).

    Returns
    -------
    (float, float)
        The lowest MTF in the band, and the rms of 1/MTF over it (the amplification a deconvolution needs to
        restore the band's contrast, which multiplies white noise by the same factor).
    """
    from lensmotion.psf import mtf, sqrt_psf

    frequencies, modulation = mtf(sqrt_psf(int(n_px)), n_samples=8192)
    inside = (frequencies >= band[0]) & (frequencies <= band[1])
    return float(modulation[inside].min()), float(np.sqrt(np.mean(1.0 / modulation[inside] ** 2)))


@dataclass(frozen=True)
class Candidate:
    """The smallest program of one segment count that covers the range (or why there is none).

    Attributes
    ----------
    n_segments : int
    displacement_positions : float or None
        d (None when no d inside the safe window covers the range).
    n_px : float or None
        Blur length N = g d (px).
    v_max_px_per_s : float or None
        The program's invariant range's bound (the slower side), px/s.
    mtf_floor, noise_gain : float or None
        :func:`mtf_figures` of N.
    repeatability_positions : float or None
        Predicted run-to-run RMSE of the PSD readings (:func:`lensmotion.repeatability.predicted_rmse_positions`).
    problem : str or None
        Why this N_s has no program.
    """

    n_segments: int
    displacement_positions: object = None
    n_px: object = None
    v_max_px_per_s: object = None
    mtf_floor: object = None
    noise_gain: object = None
    repeatability_positions: object = None
    problem: object = None

    def to_dict(self):
        """JSON-ready form."""
        return dict(self.__dict__)


@dataclass(frozen=True)
class InvariantPlan:
    """The chosen motion-invariant program for a speed range and exposure.

    Attributes
    ----------
    program : MotionProgram
        The chosen parabola.
    velocity_m_per_s : float
        Fastest object speed covered (either direction, m/s at the subject distance).
    velocity_px_per_s : float
        Its image speed (px/s).
    exposure_s : float
    margin : float
        Required excess of v_max over the fastest object's speed.
    chosen : Candidate
        The chosen candidate.
    candidates : tuple of Candidate
        Every segment count tried.
    optics : units.Optics
    """

    program: object
    velocity_m_per_s: float
    velocity_px_per_s: float
    exposure_s: float
    margin: float
    chosen: Candidate
    candidates: tuple
    optics: units.Optics = field(default_factory=units.Optics)

    @property
    def v_max_m_per_s(self):
        """The chosen program's invariant speed bound at the subject distance (m/s)."""
        return float(self.optics.px_per_s_to_object_velocity(self.chosen.v_max_px_per_s))

    @property
    def speed_fraction(self):
        """The fastest object's speed over v_max (r = |v| / v_max; below 1 inside the range)."""
        return self.velocity_px_per_s / self.chosen.v_max_px_per_s

    def to_dict(self):
        """JSON-ready form: the chosen figures, the candidates and the program."""
        return {"velocity_m_per_s": self.velocity_m_per_s, "velocity_px_per_s": self.velocity_px_per_s,
                "exposure_s": self.exposure_s, "margin": self.margin, **self.chosen.to_dict(),
                "v_max_m_per_s": self.v_max_m_per_s, "speed_fraction": self.speed_fraction,
                "optics": self.optics.to_dict(), "candidates": [c.to_dict() for c in self.candidates],
                "program": self.program.to_dict()}

    def plot(self, ax=None):
        """Draw each candidate's blur N and noise gain against N_s, the chosen one marked.

        Parameters
        ----------
        ax : matplotlib.axes.Axes, optional
            Where to draw (default a new figure).

        Returns
        -------
        matplotlib.figure.Figure
        """
        from matplotlib.figure import Figure

        if ax is None:
            figure = Figure(figsize=(7, 4), layout="constrained")
            ax = figure.add_subplot()
        figure = ax.figure
        feasible = [c for c in self.candidates if c.problem is None]
        ax.plot([c.n_segments for c in feasible], [c.n_px for c in feasible], "o-", label="blur N (px)")
        ax.plot([self.chosen.n_segments], [self.chosen.n_px], "r*", ms=14, label="chosen")
        ax.set_xlabel("segments N_s")
        ax.set_ylabel("blur length N = g d (px)")
        twin = ax.twinx()
        twin.plot([c.n_segments for c in feasible], [c.noise_gain for c in feasible], "s--", color="tab:green",
                  label="noise gain (rms 1/MTF)")
        twin.set_ylabel("noise gain")
        ax.set_title(f"{self.velocity_m_per_s:g} m/s at T = {self.exposure_s * 1e3:g} ms: d = "
                     f"{self.chosen.displacement_positions:g}, N_s = {self.chosen.n_segments}")
        handles = ax.get_legend_handles_labels()
        more = twin.get_legend_handles_labels()
        ax.legend(handles[0] + more[0], handles[1] + more[1], fontsize=8)
        return figure


def largest_displacement_positions(centre_position=units.CENTRE_POSITION):
    """The largest d whose parabola, centred at ``centre_position``, stays inside the safe window (positions).

    Parameters
    ----------
    centre_position : float, optional
        Centre of the path along its axis (positions; default the lens centre).

    Returns
    -------
    int
    """
    return int(2 * min(units.SAFE_MAX_POSITION - centre_position, centre_position - units.SAFE_MIN_POSITION))


@dataclass(frozen=True)
class _Request:
    """What every candidate is planned for: the speed, the optics, the margin, the limits and the program's form."""

    velocity_m_per_s: float
    velocity_px_per_s: float
    optics: units.Optics
    margin: float
    limits: ActuatorLimits
    axis: str
    settle_s: float

    @property
    def covered_px_per_s(self):
        """The image speed v_max must reach: the fastest object's, with the margin."""
        return self.velocity_px_per_s * (1.0 + self.margin)


def _candidate(request, exposure_s, n_segments):
    """The smallest program of ``n_segments`` that covers the request, or the reason there is none."""
    from lensmotion.lens_model import PsdParams
    from lensmotion.repeatability import predicted_rmse_positions

    g = abs(request.optics.px_per_position)
    window = largest_displacement_positions()
    d = math.ceil(request.covered_px_per_s * exposure_s / (4.0 * g * (1.0 - 1.0 / n_segments)))  # eq. 3, unsnapped
    while d <= window:
        try:
            program = designers.parabolic(exposure_s, float(d), n_segments, axis=request.axis, limits=request.limits,
                                          settle_s=request.settle_s)
        except ProgramError as error:
            return Candidate(n_segments, problem=str(error)), None
        low, high = invariant_velocity_range_px_per_s(program, optics=request.optics, axis=request.axis)
        bound = min(-low, high)
        if bound >= request.covered_px_per_s:
            floor, gain = mtf_figures(max(1, round(g * d)))
            psd = PsdParams()
            repeatability = predicted_rmse_positions(d, psd.noise_sigma_lsb, psd.timing_jitter_sigma_s, exposure_s)
            return Candidate(n_segments, float(d), g * d, bound, floor, gain, repeatability), program
        d += 1
    return Candidate(n_segments, problem=f"needs d > {window} positions, the most a parabola about the centre "
                                         "can span inside the safe window"), None


def _refusal(request, exposure_s, n_segments, candidates):
    """Why no candidate covers the speed, the fastest speed that can be covered, and what would cover it."""
    optics, limits, margin = request.optics, request.limits, request.margin
    g = abs(optics.px_per_position)
    window = largest_displacement_positions()
    window_speed = 4.0 * window / exposure_s * (1.0 - 1.0 / n_segments)
    reach_positions_per_s = min(window_speed, limits.max_speed_positions_per_s)
    reach_m_per_s = float(optics.px_per_s_to_object_velocity(g * reach_positions_per_s / (1.0 + margin)))
    needed_positions_per_s = request.covered_px_per_s / g
    head = (f"no parabola covers {request.velocity_m_per_s:g} m/s ({request.velocity_px_per_s:.0f} px/s) at "
            f"T = {exposure_s:g} s: with N_s = {n_segments} and the {margin:.0%} margin the lens can cover about "
            f"{reach_m_per_s:.3g} m/s")
    if limits.max_speed_positions_per_s < needed_positions_per_s:
        advice = (f"it would have to move at {needed_positions_per_s:.0f} positions/s, beyond the actuator's speed "
                  f"limit of {limits.max_speed_positions_per_s:g}, whatever the exposure; capture from farther away "
                  "or with a shorter focal length (less image speed), or raise --max-speed-positions-per-s if the "
                  "lens allows it")
        return f"{head}: {advice}"
    longest_ms = math.floor(4.0 * window * (1.0 - 1.0 / n_segments) / needed_positions_per_s * 1e3)
    while longest_ms > 1 and _candidate(request, longest_ms / 1e3, n_segments)[1] is None:
        longest_ms -= 1
    if longest_ms < exposure_s * 1e3:
        advice = (f"a parabola about the centre spans at most {window} positions inside the safe window, too little "
                  f"for that speed over this exposure; shorten the exposure to {longest_ms / 1e3:g} s or less, or "
                  "capture from farther away or with a shorter focal length")
    else:
        advice = "; ".join(f"N_s = {c.n_segments}: {c.problem}" for c in candidates)
    return f"{head}: {advice}"


def plan_invariant(velocity_m_per_s, exposure_s, *, optics=None, margin=DEFAULT_MARGIN,
                   segment_candidates=DEFAULT_SEGMENT_CANDIDATES, limits=None, axis="x",
                   settle_s=designers.DEFAULT_SETTLE_S):
    """Choose d and N_s so that objects up to ``velocity_m_per_s`` share one PSF in an exposure of ``exposure_s``.

    Parameters
    ----------
    velocity_m_per_s : float
        Fastest object speed to cover, either direction, at the subject distance (m/s, > 0).
    exposure_s : float
        Exposure T (s), whole 1 ms ticks.
    optics : units.Optics, optional
        Focal length, subject distance, pixel pitch and g (default ``units.Optics()``).
    margin : float, optional
        Required excess of v_max over that speed (default :data:`DEFAULT_MARGIN`).
    segment_candidates : sequence of int, optional
        N_s values tried (default :data:`DEFAULT_SEGMENT_CANDIDATES`).
    limits : ActuatorLimits, optional
        The actuator's speed and acceleration limits (default ``ActuatorLimits()``).
    axis : {'x', 'y'}, optional
        Motion axis.
    settle_s : float, optional
        Pre-roll hold at the start point before the exposure (s).

    Returns
    -------
    InvariantPlan
        The candidate with the shortest blur N (ties: fewer segments).

    Raises
    ------
    PlanningError
        When no candidate covers the speed inside the safe window and the actuator's limits; the message gives
        the fastest speed the exposure can cover and the longest exposure that covers the asked speed.
    ValueError
        For a non-positive speed, exposure or margin.
    """
    optics = optics or units.Optics()
    limits = limits or ActuatorLimits()
    for name, value in (("velocity_m_per_s", velocity_m_per_s), ("exposure_s", exposure_s)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive number, got {value!r}")
    if not (isinstance(margin, (int, float)) and 0 <= margin < 1):
        raise ValueError(f"margin must be in [0, 1), got {margin!r}")
    candidates_n = sorted({int(n) for n in segment_candidates})
    if not candidates_n or candidates_n[0] < 2:
        raise ValueError(f"segment_candidates must be integers >= 2, got {segment_candidates!r}")
    request = _Request(float(velocity_m_per_s), float(optics.object_velocity_to_px_per_s(velocity_m_per_s)), optics,
                       float(margin), limits, axis, settle_s)
    results = [_candidate(request, exposure_s, n) for n in candidates_n]
    feasible = [(candidate, program) for candidate, program in results if program is not None]
    candidates = tuple(candidate for candidate, _ in results)
    if not feasible:
        raise PlanningError(_refusal(request, exposure_s, candidates_n[-1], candidates))
    chosen, program = min(feasible, key=lambda pair: (pair[0].n_px, pair[0].n_segments))
    return InvariantPlan(program, request.velocity_m_per_s, request.velocity_px_per_s, float(exposure_s),
                         request.margin, chosen, candidates, optics)
