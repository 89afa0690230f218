"""Several exposures of one scene: a sequence capture, the joint invariance range, and joint deconvolution of K frames.

Cho et al. (ICCP 2010; theory reference 1.4) take two exposures of a scene, each with a parabolic lens motion along
one of two orthogonal axes (:func:`lensmotion.designers.orthogonal_pair`), and restore the scene from both at once.

- :func:`capture_sequence` simulates the frames on one scene clock: frame k's exposure starts when the previous one
  has ended (plus ``gap_s``), so a moving layer has moved on by ``v t_k`` when it starts. The shift is exact: each
  frame's path is sampled on the scene's clock, so every layer's kernel carries the displacement ``v t`` from the
  start of the sequence, sub-pixel included (no resampling of the layer images).
- :func:`joint_invariant_speed` is the largest object speed that some frame covers in every frequency direction
  (:mod:`lensmotion.invariance2d`'s criterion: the relative motion projected onto the direction comes to rest), in
  px/s and m/s; :func:`joint_power_spectrum_ratio` the frames' summed power spectrum against the 1D bound of one
  exposure of their total length (test T10: 2^-1.5 at axis-aligned frequencies for the orthogonal pair).
- :func:`multiframe_richardson_lucy` is the multi-frame EM update ``x <- x sum_k H_k^T(y_k / H_k x) / sum_k H_k^T 1``
  and :func:`multiframe_wiener` the closed form ``X = sum_k conj(H_k) Y_k / (sum_k |H_k|^2 + balance)``, with
  :func:`joint_transfer_power` the ``sum_k |H_k|^2`` they rest on. Both take each frame's own PSF, centred as
  :func:`lensmotion.restoration.richardson_lucy` expects (a :class:`~lensmotion.psf.PathPSF` is centred with its
  origin, so the frames' global shifts stay consistent), and use ``scipy.fft`` (not the native engine).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.fft

from lensmotion import units
from lensmotion.capture import DEFAULT_FULL_SCALE_PHOTONS_PER_S, LensPath, capture, lens_path_from_program
from lensmotion.psf import PathPSF
from lensmotion.restoration import fft_length
from lensmotion.seeding import recordable_seed, resolve_seed

__all__ = ["SequenceCapture", "capture_sequence", "still_psfs", "JointInvariance", "joint_invariant_speed",
           "joint_power_spectrum_ratio", "joint_transfer_power", "multiframe_richardson_lucy", "multiframe_wiener",
           "RL_BOUNDARIES", "WIENER_BOUNDARIES"]

#: Boundary models of :func:`multiframe_richardson_lucy`: the unknown larger scene (Bertero-Boccacci) or circulant.
RL_BOUNDARIES = ("valid", "periodic")
#: Boundary models of :func:`multiframe_wiener`: mirror padding by the largest kernel, or circulant.
WIENER_BOUNDARIES = ("reflect", "periodic")
#: Guard against division by a vanishing blurred estimate (as :mod:`lensmotion.restoration`).
_DIVISION_EPS = 1e-12
#: Scene pixels whose summed sensitivity ``sum_k H_k^T 1`` is below this are seen by no frame.
_SEEN_EPS = 1e-6
#: Frequencies evaluated at once for a sampled lens path (bounds the phase matrix).
_FREQUENCY_CHUNK = 64


@dataclass(frozen=True)
class _SceneClockPath(LensPath):
    """A lens path whose samples are placed on the scene's clock: ``clock_offset_s`` after the sequence started.

    :func:`lensmotion.capture.capture` builds every layer's kernel from :meth:`dense`; adding the offset to its
    times adds ``v * clock_offset_s`` to the displacement of a layer moving at v (the static background, v = 0, is
    unchanged), which is where that layer is when this exposure starts.
    """

    clock_offset_s: float = 0.0

    def dense(self, optics, velocity_px_per_s=(0.0, 0.0)):
        """As :meth:`LensPath.dense`, with the times counted from the start of the sequence.

        Parameters
        ----------
        optics : Optics
            Supplies the image shift per lens position.
        velocity_px_per_s : tuple of float, optional
            Scene point image velocity ``(vx, vy)``.

        Returns
        -------
        times_s : ndarray, shape (m,)
        positions : ndarray, shape (m, 2)
        """
        times_s, positions = super().dense(optics, velocity_px_per_s)
        return times_s + self.clock_offset_s, positions


@dataclass(frozen=True)
class SequenceCapture:
    """Simulated frames of one scene taken one after another (:func:`capture_sequence`).

    Attributes
    ----------
    frames : tuple of CaptureResult
        One capture per program, in order. A layer's kernel (``frames[k].kernels[name]``) includes where the
        layer has moved by the start of that exposure.
    start_times_s : tuple of float
        When each exposure started, from the start of the first (the scene's t = 0).
    programs : tuple of MotionProgram
        The programs, in order.
    """

    frames: tuple
    start_times_s: tuple
    programs: tuple

    def kernels(self, name="background"):
        """Each frame's kernel of one layer ('background' for the static background).

        Parameters
        ----------
        name : str, optional
            Layer name.

        Returns
        -------
        tuple of PathPSF
        """
        return tuple(frame.kernels[name] for frame in self.frames)

    def radiance(self):
        """Each frame's DN back to scene radiance (:meth:`CaptureResult.to_radiance`, negatives clipped), float64.

        Returns
        -------
        list of ndarray
        """
        return [frame.to_radiance(clip_negative=True).astype(np.float64) for frame in self.frames]


def capture_sequence(scene, programs, *, gap_s=0.0, path_source="ideal", rng=None, rate_hz=20_000, optics=None,
                     sensor=None, optics_sigma_px=0.5, fill_factor=1.0,
                     full_scale_photons_per_s=DEFAULT_FULL_SCALE_PHOTONS_PER_S, reference_positions=None, noise=True,
                     workers=None):
    """Simulate consecutive exposures of one scene, each through its own program, on one scene clock.

    Frame k's exposure starts ``t_k = sum_{j<k} (T_j + gap_s)`` after the first started; its layers start where
    they are then (``v t_k`` on), exactly, through the kernels (see the module docstring). The lens paths are
    each program's own exposure path (ideal or firmware in the loop); what the lens does between the exposures
    (its pre-roll to the next start point) is not part of any frame.

    Parameters
    ----------
    scene : Scene
        Background and moving layers; the layers' arrays give where they are at the start of the first exposure.
    programs : sequence of MotionProgram
        One per frame, in the order taken (e.g. :func:`lensmotion.designers.orthogonal_pair`).
    gap_s : float, optional
        Time from the end of one exposure to the start of the next (s, >= 0; default 0: back to back, as Cho et
        al. assume). On the rig it is at least the next program's pre-roll plus the host's turn-around.
    path_source : {'ideal', 'hil'}, optional
        Commanded path or the firmware-in-the-loop true path of each program.
    rng : int or numpy.random.Generator, optional
        Randomness of the lens simulations and the sensor noise: an integer seeds frame k with a seed derived
        from (seed, k); a Generator is drawn from by every frame in turn; default a fresh seed (recorded).
    rate_hz : float, optional
        Sampling rate of the ideal paths.
    optics : Optics, optional
        Lens-to-image geometry (default ``Optics()``).
    sensor : SensorParams, optional
        CCD parameters (default ``SensorParams()``).
    optics_sigma_px, fill_factor, full_scale_photons_per_s, reference_positions, noise, workers
        As for :func:`lensmotion.capture.capture`; every frame collects ``full_scale_photons_per_s`` times its own
        exposure, so a pair of half exposures gathers the light of one full exposure.

    Returns
    -------
    SequenceCapture
    """
    programs = tuple(programs)
    if not programs:
        raise ValueError("capture_sequence needs at least one program")
    if not (isinstance(gap_s, (int, float, np.integer, np.floating)) and math.isfinite(gap_s) and gap_s >= 0):
        raise ValueError(f"gap_s must be a finite number >= 0, got {gap_s!r}")
    optics = optics or units.Optics()
    rng = resolve_seed(rng)
    frames, starts = [], []
    start_s = 0.0
    for index, program in enumerate(programs):
        if isinstance(rng, np.random.Generator):
            frame_seed = rng
        else:
            frame_seed = int(np.random.SeedSequence([rng, index]).generate_state(1)[0])
        path = lens_path_from_program(program, path_source=path_source, rng=frame_seed, rate_hz=rate_hz)
        clocked = _SceneClockPath(path.times_s, path.positions, path.exposure_s, path.source,
                                  {**path.info, "sequence_index": index, "scene_clock_offset_s": start_s,
                                   "sequence_seed": recordable_seed(rng)},
                                  clock_offset_s=start_s)
        frames.append(capture(scene, clocked, optics=optics, sensor=sensor, optics_sigma_px=optics_sigma_px,
                              fill_factor=fill_factor, full_scale_photons_per_s=full_scale_photons_per_s,
                              reference_positions=reference_positions, noise=noise, rng=frame_seed, workers=workers))
        starts.append(start_s)
        start_s += program.exposure_s + float(gap_s)
    return SequenceCapture(tuple(frames), tuple(starts), programs)


@dataclass(frozen=True)
class JointInvariance:
    """The object speeds a set of exposures covers in every frequency direction (:func:`joint_invariant_speed`).

    Attributes
    ----------
    speed_px_per_s : float
        Largest speed S such that every image velocity with ``|v| <= S`` is covered by some exposure in every
        frequency direction (px/s).
    speed_m_per_s : float
        The same at the optics' subject distance (m/s).
    worst_velocity_direction_deg : float
        Direction of motion (degrees from +x, in [0, 180)) where the range is smallest.
    single_frame_speeds_px_per_s : tuple of float
        The same speed for each exposure alone (0 for a path along one axis).
    """

    speed_px_per_s: float
    speed_m_per_s: float
    worst_velocity_direction_deg: float
    single_frame_speeds_px_per_s: tuple

    def plot(self, programs, *, optics=None, path=None):
        """The programs' stationary-phase coverage over the velocity plane (:func:`lensmotion.plots.coverage_figure`).

        Parameters
        ----------
        programs : sequence of MotionProgram
            The exposures this range was computed from.
        optics : units.Optics, optional
        path : str or os.PathLike, optional
            PNG, SVG or PDF file to save to.

        Returns
        -------
        matplotlib.figure.Figure
        """
        from lensmotion import plots

        reach = 1.6 * max(self.speed_px_per_s, *self.single_frame_speeds_px_per_s, 1.0)
        axis = np.linspace(-reach, reach, 121)
        figure = plots.coverage_figure(list(programs), axis, axis, optics=optics)
        angles = np.linspace(0.0, 2.0 * np.pi, 181)
        figure.axes[0].plot(self.speed_px_per_s * np.cos(angles), self.speed_px_per_s * np.sin(angles), "r--", lw=1)
        if path is not None:
            plots.save_figure(figure, path)
        return figure

    def to_dict(self):
        """JSON-ready dict of the attributes."""
        return {"speed_px_per_s": self.speed_px_per_s, "speed_m_per_s": self.speed_m_per_s,
                "worst_velocity_direction_deg": self.worst_velocity_direction_deg,
                "single_frame_speeds_px_per_s": list(self.single_frame_speeds_px_per_s)}


def _covered_speeds(lens_velocities, n_directions):
    """Per motion direction phi (rows) and frequency direction theta (cols): the largest covered speed, one frame.

    ``v = s (cos phi, sin phi)`` is covered at theta when ``-s cos(phi - theta)`` lies in the interval of the lens's
    image velocities projected onto theta, which holds 0 for a path that reverses; intervals without 0 cover no
    speed (they do not hold v = 0 either).
    """
    angles = np.arange(n_directions) * np.pi / n_directions
    directions = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    projected = lens_velocities @ directions.T
    projected[np.abs(projected) <= 1e-9 * (1.0 + np.abs(lens_velocities).max())] = 0.0
    low, high = projected.min(axis=0), projected.max(axis=0)
    holds_zero = (low <= 0) & (high >= 0)
    cosine = np.cos(angles[:, None] - angles[None, :])
    with np.errstate(divide="ignore"):
        bound = np.where(cosine > 0, -low[None, :] / cosine, np.where(cosine < 0, high[None, :] / -cosine, np.inf))
    return np.where(holds_zero[None, :], bound, 0.0)


def still_psfs(programs, *, optics=None):
    """Each exposure's PSF for a still object (its program's kernel, global shift included): what the frames of
    a sequence are deblurred with when nothing is known of the motion.

    Parameters
    ----------
    programs : sequence of MotionProgram
    optics : units.Optics, optional

    Returns
    -------
    list of PathPSF
    """
    from lensmotion.psf import program_psf

    return [program_psf(program, optics=optics) for program in programs]


def joint_invariant_speed(programs, *, optics=None, n_directions=720):
    """The largest object speed that a set of exposures covers in every direction, in px/s and m/s.

    The covered region of several exposures of one scene is the set of velocities for which, in every frequency
    direction, some exposure's relative motion comes to rest (:func:`lensmotion.invariance2d.stationary_coverage`).
    It is star-shaped about 0, so its inscribed speed is the minimum over motion directions phi of the minimum over
    frequency directions theta of the largest speed some frame covers there; both are sampled on ``n_directions``
    angles over half a turn (so the pair's worst case, phi = theta = 45 degrees, is hit exactly for a multiple of 4).

    Parameters
    ----------
    programs : MotionProgram or sequence of MotionProgram
        The exposures (e.g. :func:`lensmotion.designers.orthogonal_pair`).
    optics : units.Optics, optional
        Lens-to-image geometry (default ``Optics()``).
    n_directions : int, optional
        Angles sampled over half a turn, >= 4.

    Returns
    -------
    JointInvariance
    """
    from lensmotion.invariance2d import path_image_velocities_px_per_s

    if not isinstance(programs, (list, tuple)):
        programs = [programs]
    if not programs:
        raise ValueError("joint_invariant_speed needs at least one program")
    if not (isinstance(n_directions, (int, np.integer)) and n_directions >= 4):
        raise ValueError(f"n_directions must be an integer >= 4, got {n_directions!r}")
    optics = optics or units.Optics()
    per_frame = [_covered_speeds(path_image_velocities_px_per_s(program, optics=optics), int(n_directions))
                 for program in programs]
    joint = np.max(per_frame, axis=0).min(axis=1)
    worst = int(np.argmin(joint))
    speed = float(joint[worst])
    singles = tuple(float(grid.min()) + 0.0 for grid in per_frame)
    return JointInvariance(speed, float(optics.px_per_s_to_object_velocity(speed)),
                           float(np.degrees(worst * np.pi / n_directions)), singles)


def _program_spectrum(program, velocity, frequencies, optics):
    """``H(f)`` of a program's commanded path over its exposure, exact: a sum of one closed form per segment.

    A segment of duration tau starting at displacement d0 with relative velocity u contributes
    ``tau exp(-2 pi i f.d0) exp(-i pi f.u tau) sinc(f.u tau)`` (``numpy.sinc``); the sum is divided by T.
    """
    start, end = program.exposure_start_s, program.exposure_start_s + program.exposure_s
    times = program.waypoint_times_s
    begins, ends = np.maximum(times[:-1], start), np.minimum(times[1:], end)
    keep = ends > begins
    begins, durations_s = begins[keep], (ends - begins)[keep]
    origin = program.position_at(np.array([start]))[0]
    displacement_px = (np.asarray(optics.positions_to_px(program.position_at(begins) - origin), dtype=float)
                       + np.outer(begins - start, velocity))
    relative_px_per_s = np.asarray(optics.positions_to_px(program.segment_velocities_positions_per_s()[keep]),
                                   dtype=float) + velocity
    cycles = (relative_px_per_s @ frequencies.T) * durations_s[:, None]
    terms = np.exp(-2j * np.pi * (displacement_px @ frequencies.T) - 1j * np.pi * cycles) * np.sinc(cycles)
    return (durations_s[:, None] * terms).sum(axis=0) / program.exposure_s


def _path_spectrum(path, velocity, frequencies, optics):
    """``H(f)`` of a sampled lens path: the mean over its (equally weighted) samples, in chunks of frequencies."""
    displacement_px = (np.asarray(optics.positions_to_px(path.positions - path.positions[0]), dtype=float)
                       + np.outer(path.times_s - path.times_s[0], velocity))
    spectrum = np.empty(len(frequencies), dtype=complex)
    for first in range(0, len(frequencies), _FREQUENCY_CHUNK):
        chunk = frequencies[first:first + _FREQUENCY_CHUNK]
        spectrum[first:first + len(chunk)] = np.exp(-2j * np.pi * (displacement_px @ chunk.T)).mean(axis=0)
    return spectrum


def joint_power_spectrum_ratio(exposures, velocity_px_per_s, frequencies_cycles_per_px, *, speed_px_per_s,
                               optics=None):
    """Summed power spectrum of several exposures, each weighted by its share of the light, against the 1D bound.

    Frame k, lasting ``T_k`` of the total ``T = sum T_k``, collects the share ``w_k = T_k / T`` of the light, so its
    kernel is ``w_k H_k`` with ``H_k(f) = (1 / T_k) int exp(-2 pi i f . d_k(t)) dt``, ``d_k(t) = g x_k(t) + v t``.
    The ratio is ``sum_k w_k^2 |H_k(f)|^2 * 2 S T |f|``: 1 at Levin et al.'s bound for one exposure of length T
    covering speeds up to S. The frames' start times only add a phase to each ``H_k``, so they do not enter. For
    one program it is :func:`lensmotion.invariance2d.power_spectrum_ratio`.

    Parameters
    ----------
    exposures : MotionProgram, LensPath or sequence of them
        The frames: programs (their commanded piecewise-linear paths, integrated exactly segment by segment) or
        lens paths (the mean over their samples, e.g. the firmware-in-the-loop true path).
    velocity_px_per_s : (float, float)
        Object image velocity.
    frequencies_cycles_per_px : array_like, shape (m, 2)
        Spatial frequencies ``(fx, fy)``.
    speed_px_per_s : float
        S of the bound.
    optics : units.Optics, optional

    Returns
    -------
    ndarray, shape (m,)
    """
    optics = optics or units.Optics()
    if not isinstance(exposures, (list, tuple)):
        exposures = [exposures]
    if not exposures:
        raise ValueError("joint_power_spectrum_ratio needs at least one exposure")
    if not (isinstance(speed_px_per_s, (int, float, np.integer, np.floating)) and math.isfinite(speed_px_per_s)
            and speed_px_per_s > 0):
        raise ValueError(f"speed_px_per_s must be a positive number, got {speed_px_per_s!r}")
    velocity = np.asarray(velocity_px_per_s, dtype=float).reshape(2)
    frequencies = np.atleast_2d(np.asarray(frequencies_cycles_per_px, dtype=float))
    if frequencies.ndim != 2 or frequencies.shape[1] != 2:
        raise ValueError(f"frequencies_cycles_per_px must have shape (m, 2), got {frequencies.shape}")
    spectra, durations_s = [], []
    for exposure in exposures:
        if isinstance(exposure, LensPath):
            spectra.append(_path_spectrum(exposure, velocity, frequencies, optics))
        elif hasattr(exposure, "waypoint_times_s") and hasattr(exposure, "exposure_s"):
            spectra.append(_program_spectrum(exposure, velocity, frequencies, optics))
        else:
            raise ValueError(f"an exposure is a MotionProgram or a LensPath, got {type(exposure).__name__}")
        durations_s.append(float(exposure.exposure_s))
    total_s = sum(durations_s)
    power = sum((duration_s / total_s) ** 2 * np.abs(spectrum) ** 2
                for duration_s, spectrum in zip(durations_s, spectra))
    return power * 2.0 * speed_px_per_s * total_s * np.linalg.norm(frequencies, axis=1)


def _centred_kernel(psf):
    """A PSF as a float64 2D array centred at ((K - 1) // 2, (L - 1) // 2), unit sum (PathPSF: with its origin)."""
    if isinstance(psf, PathPSF):
        kernel = psf.centred()
    else:
        kernel = np.asarray(psf, dtype=np.float64)
        if kernel.ndim == 1:
            kernel = kernel[np.newaxis, :]
    if kernel.ndim != 2 or kernel.size == 0:
        raise ValueError(f"a PSF must be a 1D or 2D array or a PathPSF, got shape {kernel.shape}")
    if not np.all(np.isfinite(kernel)) or np.any(kernel < 0) or kernel.sum() <= 0:
        raise ValueError("a PSF must be finite and non-negative with a positive sum")
    return kernel / kernel.sum()


def _kernel_grid(kernel, shape):
    """The kernel embedded in a ``shape`` grid with its centre at index (0, 0), wrapping (circular convolution)."""
    rows, cols = kernel.shape
    if rows > shape[0] or cols > shape[1]:
        raise ValueError(f"a PSF of shape {kernel.shape} does not fit the {shape[0]} x {shape[1]} grid")
    grid = np.zeros(shape)
    grid[:rows, :cols] = kernel
    return np.roll(grid, (-((rows - 1) // 2), -((cols - 1) // 2)), axis=(0, 1))


def _check_frames(images, psfs):
    """Images as a list of float64 2D arrays of one shape, and their centred kernels."""
    if isinstance(images, np.ndarray) and images.ndim == 2:
        raise ValueError("images must be a sequence of frames (wrap a single image in a list)")
    images = [np.asarray(image, dtype=np.float64) for image in images]
    psfs = list(psfs) if not isinstance(psfs, PathPSF) else [psfs]
    if not images:
        raise ValueError("at least one frame is needed")
    if len(psfs) != len(images):
        raise ValueError(f"{len(images)} frames need {len(images)} PSFs, got {len(psfs)}")
    shape = images[0].shape
    for index, image in enumerate(images):
        if image.ndim != 2 or image.size == 0:
            raise ValueError(f"frame {index} must be a non-empty 2D array, got shape {image.shape}")
        if image.shape != shape:
            raise ValueError(f"frame {index} has shape {image.shape}, frame 0 {shape}; all frames must match")
        if not np.all(np.isfinite(image)):
            raise ValueError(f"frame {index} contains NaN or infinite values")
    return images, [_centred_kernel(psf) for psf in psfs]


def joint_transfer_power(psfs, shape):
    """``sum_k |H_k(f)|^2`` of K unit-sum PSFs on the DFT grid of ``shape`` (what the joint solves invert).

    Parameters
    ----------
    psfs : sequence of PathPSF or array_like
        The frames' PSFs (arrays centred as :func:`lensmotion.restoration.richardson_lucy` expects).
    shape : tuple of int
        ``(rows, cols)`` of the grid.

    Returns
    -------
    ndarray, shape ``shape``
        In ``numpy.fft.fftfreq`` order along both axes; K at f = 0.
    """
    shape = tuple(int(n) for n in shape)
    if len(shape) != 2 or min(shape) < 1:
        raise ValueError(f"shape must be (rows, cols) of positive integers, got {shape!r}")
    psfs = [psfs] if isinstance(psfs, PathPSF) else list(psfs)
    if not psfs:
        raise ValueError("at least one PSF is needed")
    total = np.zeros(shape)
    for psf in psfs:
        total += np.abs(scipy.fft.fft2(_kernel_grid(_centred_kernel(psf), shape))) ** 2
    return total


def multiframe_richardson_lucy(images, psfs, num_iter=30, *, boundary="valid", initial=None, workers=None):
    """Joint Richardson-Lucy of K frames of one scene, each with its own PSF.

    Every iteration is ``x <- x * sum_k H_k^T(y_k / H_k x) / sum_k H_k^T 1`` (the EM algorithm for K Poisson
    frames of equal exposure). With one frame it is single-frame Richardson-Lucy
    (:func:`lensmotion.restoration.richardson_lucy_reference` for ``'valid'``).

    Parameters
    ----------
    images : sequence of ndarray, shape (M, N)
        The frames, non-negative, linear, in the same units (e.g. radiance).
    psfs : sequence of PathPSF or array_like
        One PSF per frame: a :class:`~lensmotion.psf.PathPSF` (centred with its origin) or an array centred as
        :func:`lensmotion.restoration.richardson_lucy` expects; each is normalised to unit sum.
    num_iter : int, optional
        Iterations (default 30).
    boundary : {'valid', 'periodic'}, optional
        ``'valid'`` (default): every frame is the valid part of the blur of one unknown larger scene (the image
        grown by the PSFs' reach), estimated with the rest; ``'periodic'``: the image is one period of the scene.
    initial : float, optional
        Constant starting estimate (default the mean of all frames).
    workers : int, optional
        FFT threads (default 1).

    Returns
    -------
    ndarray of float64, shape (M, N)
        The estimate on the frames' pixels.
    """
    images, kernels = _check_frames(images, psfs)
    if boundary not in RL_BOUNDARIES:
        raise ValueError(f"boundary must be one of {', '.join(RL_BOUNDARIES)}, got {boundary!r}")
    if not (isinstance(num_iter, (int, np.integer)) and num_iter >= 1):
        raise ValueError(f"num_iter must be a positive integer, got {num_iter!r}")
    workers = int(workers or 1)
    rows, cols = images[0].shape
    if boundary == "valid":
        before = [max(k.shape[axis] - 1 - (k.shape[axis] - 1) // 2 for k in kernels) for axis in (0, 1)]
        after = [max((k.shape[axis] - 1) // 2 for k in kernels) for axis in (0, 1)]
    else:
        before = after = [0, 0]
    scene_shape = (rows + before[0] + after[0], cols + before[1] + after[1])
    grid_shape = tuple(scipy.fft.next_fast_len(n, real=True) for n in scene_shape) if boundary == "valid" \
        else scene_shape
    window = (slice(before[0], before[0] + rows), slice(before[1], before[1] + cols))
    transfers = [scipy.fft.rfft2(_kernel_grid(kernel, grid_shape), workers=workers) for kernel in kernels]

    def blur(array, transfer):
        return scipy.fft.irfft2(scipy.fft.rfft2(array, workers=workers) * transfer, s=grid_shape, workers=workers)

    def adjoint(array, transfer):
        return scipy.fft.irfft2(scipy.fft.rfft2(array, workers=workers) * np.conj(transfer), s=grid_shape,
                                workers=workers)

    observed = np.zeros(grid_shape)
    observed[window] = 1.0
    sensitivity = sum(adjoint(observed, transfer) for transfer in transfers)
    seen = np.zeros(grid_shape, dtype=bool)
    seen[:scene_shape[0], :scene_shape[1]] = sensitivity[:scene_shape[0], :scene_shape[1]] > _SEEN_EPS
    start = float(np.mean([image.mean() for image in images])) if initial is None else float(initial)
    if not (math.isfinite(start) and start >= 0):
        raise ValueError(f"initial must be a finite number >= 0, got {initial!r}")
    estimate = np.where(seen, start, 0.0)
    ratio = np.zeros(grid_shape)
    for _ in range(int(num_iter)):
        correction = np.zeros(grid_shape)
        for image, transfer in zip(images, transfers):
            ratio[window] = image / np.maximum(blur(estimate, transfer)[window], _DIVISION_EPS)
            correction += adjoint(ratio, transfer)
        estimate *= np.divide(correction, sensitivity, out=np.zeros(grid_shape), where=seen)
        np.maximum(estimate, 0, out=estimate)
    return estimate[window].copy()


def multiframe_wiener(images, psfs, balance=0.01, *, boundary="reflect", workers=None):
    """Closed-form joint Wiener deconvolution of K frames: ``X = sum_k conj(H_k) Y_k / (sum_k |H_k|^2 + balance)``.

    With one frame it is :func:`lensmotion.restoration.wiener`'s ``conj(H) Y / (|H|^2 + balance)``.

    Parameters
    ----------
    images : sequence of ndarray, shape (M, N)
        The frames (linear, same units).
    psfs : sequence of PathPSF or array_like
        One PSF per frame (as :func:`multiframe_richardson_lucy`), each normalised to unit sum.
    balance : float, optional
        Noise-to-signal power ratio added to the joint power, > 0 (default 0.01).
    boundary : {'reflect', 'periodic'}, optional
        ``'reflect'`` (default): every blurred axis of every frame is mirror-padded by the largest PSF extent
        along it (to :func:`lensmotion.restoration.fft_length`, as :func:`lensmotion.restoration.wiener` pads)
        before the FFT, and the result cropped; ``'periodic'``: circulant, no padding.
    workers : int, optional
        FFT threads (default 1).

    Returns
    -------
    ndarray of float64, shape (M, N)
    """
    images, kernels = _check_frames(images, psfs)
    if boundary not in WIENER_BOUNDARIES:
        raise ValueError(f"boundary must be one of {', '.join(WIENER_BOUNDARIES)}, got {boundary!r}")
    if not (isinstance(balance, (int, float, np.integer, np.floating)) and math.isfinite(balance) and balance > 0):
        raise ValueError(f"balance must be a positive number, got {balance!r}")
    workers = int(workers or 1)
    rows, cols = images[0].shape
    pads = [(0, 0), (0, 0)]
    if boundary == "reflect":
        for axis, length in enumerate((rows, cols)):
            taps = max(k.shape[axis] for k in kernels)
            if taps > 1:
                pads[axis] = (taps, fft_length(length + 2 * taps) - length - taps)
        images = [np.pad(image, pads, mode="symmetric") for image in images]
    shape = images[0].shape
    numerator = np.zeros((shape[0], shape[1] // 2 + 1), dtype=complex)
    power = np.zeros(numerator.shape)
    for image, kernel in zip(images, kernels):
        transfer = scipy.fft.rfft2(_kernel_grid(kernel, shape), workers=workers)
        numerator += np.conj(transfer) * scipy.fft.rfft2(image, workers=workers)
        power += np.abs(transfer) ** 2
    restored = scipy.fft.irfft2(numerator / (power + balance), s=shape, workers=workers)
    return restored[pads[0][0]:pads[0][0] + rows, pads[1][0]:pads[1][0] + cols].copy()
