"""Cho et al. 2010: the orthogonal parabolic pair's 2^-1.5 bound (T10), and a scene moving in four directions.

The pair (:func:`lensmotion.designers.orthogonal_pair`) is an x parabola and then a y parabola, each lasting half the
exposure T, each sweeping S' = sqrt(2) S so that some exposure covers every frequency direction for every object
speed up to S (theory reference 1.4). Two parts:

**T10.** At an axis-aligned frequency f (along x, say) only the velocity component along f enters either frame's
spectrum (``f . d(t) = fx dx(t)``), so the worst case over the disc ``|v| <= S`` is the worst over
``v_x in [-S, S]``. For each, the pair's summed power spectrum, each frame weighted by its half share of the light,
is divided by Levin et al.'s 1D bound ``1 / (2 S T |f|)`` and averaged over a band of |f| (the Fresnel ripple
averages out over its many periods; :func:`lensmotion.multiframe.joint_power_spectrum_ratio`). Stationary phase
predicts ``S / (2 S') = 2^-1.5`` for every interior velocity. The comparison is made for the commanded path of a pair
with two 1 ms ticks per segment (the finest program the simulated host streams without an underrun, the nearest to
the ideal parabola; a property of that path, so by construction) and for the firmware-in-the-loop true path of the same pair (a
prediction: the lens's lag and ringing move the local acceleration the stationary-phase power depends on). The
paper's N_s = 20 is reported beside them: its segment structure (a relative rest on one segment is a delta of
weight 1/N_s, comparable with the stationary-phase power at these frequencies) makes the ratio swing with v.
The design is the paper's scale: T = 300 ms, S = 0.3 m/s at the report's optics.

**Four directions.** A textured background with four textured squares moving at 0.9 S in the directions 0, 45, 90
and 135 degrees (x right, y down), each in its own cell, is captured through the pair (the second frame starts when
the first ends: the objects have moved on by v T/2, :func:`lensmotion.multiframe.capture_sequence`) and through a
single x parabola of the same total exposure T, the same light and the same range S along x (sweep S). A second
capture of the same scene with every object standing still gives each object's error at rest. Deblurring is
Richardson-Lucy with the 'valid' boundary and the same iteration count everywhere: the pair jointly
(:func:`lensmotion.multiframe.multiframe_richardson_lucy`), the single parabola with the same code on one frame.
Errors are over each object's interior (the central 75% of its side, away from the occlusion boundary) against the
noiseless stationary-lens image of the still scene, at the best integer 2D shift. The criteria, set from the
physics before the numbers were seen:

- static background (no object passes): the pair beats the single parabola, because each of its frames is sharp
  across its own axis while the single parabola attenuates every x frequency;
- one static PSF pair for all: a moving object's error is at most 1.25 times its error standing still (fig7's
  "reasonably good"). The issue asked for this; Cho et al. instead estimate each region's motion from the pair and
  deconvolve with that motion's kernels, and the analysis expects it to fail: a frame's kernel for an object
  moving across its axis adds a linear blur of ``|v_perp| T / 2``, the second frame sees the object v T/2 further
  on, and the joint solve takes each frequency from the frame whose static kernel passes it;
- with each object's own motion kernels (the capture's, as Cho et al. after estimating motion; the single parabola
  likewise), the pair beats the single parabola where the motion has a component across the single's axis (45, 90,
  135 degrees: there the single's kernel is a linear blur with spectral zeros), the single parabola wins along its
  axis (0 degrees: the pair keeps 2^-1.5 of the bound at axis-aligned frequencies, the single parabola about all of
  it), and the pair's worst object beats the single's worst.
"""

from __future__ import annotations

import math

import numpy as np

from lensmotion import designers
from lensmotion.capture import capture
from lensmotion.invariance2d import stationary_coverage
from lensmotion.multiframe import capture_sequence, joint_invariant_speed, joint_power_spectrum_ratio, \
    multiframe_richardson_lucy
from lensmotion.reproduce.base import ExperimentResult, Table
from lensmotion.reproduce.common import best_shift_error, derived_seed, dn_to_radiance, lens_path, sharp_image, \
    show_image
from lensmotion.reproduce.fig7 import _QUALITY_GOOD_MAX
from lensmotion.scenes import Layer, Scene, brick_wall

TITLE = "Cho et al. 2010: the orthogonal parabolic pair: the 2^-1.5 bound (T10), and a scene moving four ways"

#: Cho et al.'s worst-case ratio of the pair's power spectrum to the 1D bound at axis-aligned frequencies.
T10_BOUND = 2.0 ** -1.5
#: T10 design: the paper's exposure and subject speed.
_T10_EXPOSURE_S = 0.3
_T10_SPEED_M_PER_S = 0.3
#: Two 1 ms ticks per segment in each 150 ms half: the finest program the simulated host streams to the firmware
#: without an underrun (one tick a segment underruns: the host refills the queue one move per tick), the nearest to
#: the ideal parabola.
_T10_FINE_SEGMENTS = 75
#: The paper's segment count, reported beside it.
_PAPER_SEGMENTS = 20
#: Band of |f| (cycles/px) the ratio is averaged over (N |f| >> 1 for N ~ 85 px: the stationary-phase regime).
_T10_BAND_CYCLES_PER_PX = (0.15, 0.45)
#: Tolerances of the T10 rows: the commanded path, and the true path of the firmware in the loop.
_T10_TOLERANCE = 0.10
_T10_HIL_TOLERANCE = 0.15
#: Speeds along f from this fraction of S on are beyond the other frame's sinc main lobe (for the spread reported).
_INTERIOR_SPEED_FRACTION = 0.2
#: At 45 degrees both frames contribute: the ratio for a still object is about 1 (theory reference 1.4).
_DIAGONAL_TOLERANCE = 0.15
#: The four-direction scene: range S, object speed as a fraction of it, directions (degrees, x right, y down).
_SCENE_SPEED_PX_PER_S = 400.0
_SPEED_FRACTION = 0.9
_DIRECTIONS_DEG = (0, 45, 90, 135)
#: The central share of an object's side compared (away from the occlusion boundary, as fig7's interior).
_INTERIOR_FRACTION = 0.75
#: Quick and full settings of the four-direction scene.
_SCENE_SETTINGS = {
    True: {"exposure_s": 0.1, "n_segments": 25, "cell_px": 96, "object_px": 32, "iterations": 25,
           "t10_velocities": 11, "t10_frequencies": 120, "coverage_grid": 61},
    False: {"exposure_s": 0.3, "n_segments": 50, "cell_px": 208, "object_px": 48, "iterations": 50,
            "t10_velocities": 41, "t10_frequencies": 400, "coverage_grid": 121},
}


def axis_ratios(exposures, speed_px_per_s, velocities_px_per_s, band_cycles_per_px, n_frequencies, optics):
    """Ripple-averaged joint ratio to the 1D bound at frequencies along x and along y, for velocities along them.

    Parameters
    ----------
    exposures : sequence of MotionProgram or LensPath
        The frames (:func:`lensmotion.multiframe.joint_power_spectrum_ratio`).
    speed_px_per_s : float
        S of the bound.
    velocities_px_per_s : array_like, shape (n,)
        Object speeds along the frequency's axis (px/s, signed); the other component does not enter.
    band_cycles_per_px : (float, float)
        The |f| band averaged over.
    n_frequencies : int
        Frequencies sampled in the band.
    optics : units.Optics

    Returns
    -------
    ndarray, shape (2, n)
        Row 0: f along x, v along x; row 1: f along y, v along y.
    """
    radii = np.linspace(band_cycles_per_px[0], band_cycles_per_px[1], int(n_frequencies))
    ratios = np.empty((2, len(velocities_px_per_s)))
    for row, unit in enumerate((np.array([1.0, 0.0]), np.array([0.0, 1.0]))):
        frequencies = radii[:, None] * unit
        for column, speed in enumerate(velocities_px_per_s):
            ratios[row, column] = joint_power_spectrum_ratio(exposures, float(speed) * unit, frequencies,
                                                             speed_px_per_s=speed_px_per_s, optics=optics).mean()
    return ratios


def single_parabola(exposure_s, speed_px_per_s, n_segments, optics):
    """The single x parabola of the whole exposure whose 1D range is exactly S: its slower end segment moves at S.

    The same rule as :func:`lensmotion.designers.orthogonal_pair` (end speeds of the tick-snapped program, linear in
    d), with the sweep S instead of sqrt(2) S and one exposure of ``exposure_s`` instead of two halves.

    Parameters
    ----------
    exposure_s : float
        Exposure time (s), whole ticks.
    speed_px_per_s : float
        The range S along x (px/s).
    n_segments : int
        Segments N_s.
    optics : units.Optics

    Returns
    -------
    MotionProgram
    """
    unit = designers.parabolic(exposure_s, 1.0, n_segments)
    velocities = unit.segment_velocities_positions_per_s()[1:, 0]
    end_speed_px_per_s = abs(float(optics.positions_to_px(min(abs(velocities[0]), abs(velocities[-1])))))
    return designers.parabolic(exposure_s, speed_px_per_s / end_speed_px_per_s, n_segments)


def information_gain_db(pair, single, velocity_px_per_s, speed_px_per_s, optics, *, n_directions=8,
                        band_cycles_per_px=(0.05, 0.45), n_frequencies=200):
    """The pair's spectral information for one object velocity against a single exposure's, in dB, two noise models.

    Frame k of the pair carries the share ``w_k`` of the light. With noise of the same variance in every frame
    (read-noise limited, the bookkeeping of T10) the information that adds up is ``sum_k w_k^2 |H_k|^2``; with shot
    noise a frame's variance scales with its light, and it is ``sum_k w_k |H_k|^2`` (twice the former for two equal
    halves). Each is divided by the single exposure's ``|H|^2`` and the log ratio is averaged over ``n_directions``
    frequency directions and the band (a geometric mean), in dB.

    Parameters
    ----------
    pair : sequence of MotionProgram
        The frames (equal exposures).
    single : MotionProgram
        One exposure of their total length.
    velocity_px_per_s : (float, float)
        Object image velocity.
    speed_px_per_s : float
        S of the bound (cancels in the ratio).
    optics : units.Optics
    n_directions : int, optional
        Frequency directions over half a turn.
    band_cycles_per_px : (float, float), optional
        The |f| band.
    n_frequencies : int, optional
        Frequencies per direction.

    Returns
    -------
    shot_noise_db : float
    constant_noise_db : float
    """
    radii = np.linspace(band_cycles_per_px[0], band_cycles_per_px[1], int(n_frequencies))
    logs = []
    for angle in np.arange(n_directions) * np.pi / n_directions:
        frequencies = radii[:, None] * np.array([math.cos(angle), math.sin(angle)])
        joint = joint_power_spectrum_ratio(list(pair), velocity_px_per_s, frequencies, speed_px_per_s=speed_px_per_s,
                                           optics=optics)
        alone = joint_power_spectrum_ratio(single, velocity_px_per_s, frequencies, speed_px_per_s=speed_px_per_s,
                                           optics=optics)
        logs.append(np.log10(joint / alone))
    constant_db = 10.0 * float(np.mean(logs))
    return constant_db + 10.0 * math.log10(len(pair)), constant_db


def _texture(index, size_px):
    """A square grey texture from scikit-image's sample photographs (linear radiance, mean 0.45, at most 1)."""
    from skimage import data

    from lensmotion.scenes import _grey, _resize, _srgb_to_linear

    crops = ((data.camera, (40, 240, 160, 360)), (data.astronaut, (20, 220, 140, 340)),
             (data.chelsea, (40, 240, 120, 320)), (data.coffee, (60, 330, 150, 420)))
    loader, (top, bottom, left, right) = crops[index % len(crops)]
    patch = _resize(_srgb_to_linear(_grey(loader()[top:bottom, left:right])), (size_px, size_px))
    return np.minimum(patch * (0.45 / patch.mean()), 1.0)


def four_direction_scene(cell_px, object_px, speed_px_per_s, exposure_s, *, still=False):
    """Four textured squares, each in its own cell of a 2 x 2 grid over a brick wall, moving in four directions.

    Parameters
    ----------
    cell_px : int
        Side of a cell (px).
    object_px : int
        Side of a square (px).
    speed_px_per_s : float
        Each square's image speed (px/s).
    exposure_s : float
        Total exposure: each square's mid-exposure position is its cell's centre.
    still : bool, optional
        Every square at rest at the start positions of the moving scene.

    Returns
    -------
    scene : Scene
    objects : list of dict
        Per square: ``name``, ``direction_deg``, ``velocity_px_per_s`` (as moving), ``top_left_rc`` (at t = 0),
        ``cell_rc`` (top-left of its cell).
    """
    rows, cols = 2 * cell_px, 2 * cell_px
    background = brick_wall((rows, cols))
    background *= 0.15 / background.mean()
    layers, objects = [], []
    for index, direction_deg in enumerate(_DIRECTIONS_DEG):
        cell = (index // 2 * cell_px, index % 2 * cell_px)
        angle = math.radians(direction_deg)
        velocity = (speed_px_per_s * math.cos(angle), speed_px_per_s * math.sin(angle))
        centre_rc = (cell[0] + cell_px / 2 - velocity[1] * exposure_s / 2,
                     cell[1] + cell_px / 2 - velocity[0] * exposure_s / 2)
        top, left = int(round(centre_rc[0] - object_px / 2)), int(round(centre_rc[1] - object_px / 2))
        image, alpha = np.zeros((rows, cols)), np.zeros((rows, cols))
        image[top:top + object_px, left:left + object_px] = _texture(index, object_px)
        alpha[top:top + object_px, left:left + object_px] = 1.0
        name = f"object_{direction_deg}deg"
        layers.append(Layer(image, alpha, (0.0, 0.0) if still else velocity, name))
        objects.append({"name": name, "direction_deg": direction_deg, "velocity_px_per_s": velocity,
                        "top_left_rc": (top, left), "cell_rc": cell})
    return Scene(background, tuple(layers), "four_directions" + ("_still" if still else "")), objects


def _scores(estimate, reference, box, max_shift_px, peak):
    """RMS, PSNR (dB, peak ``peak``), SSIM and shift of an estimate over a box at its best shift."""
    from skimage.metrics import structural_similarity

    rms, (dr, dc) = best_shift_error(estimate, reference, box, max_shift_px)
    top, bottom, left, right = box
    aligned = estimate[top + dr:bottom + dr, left + dc:right + dc]
    ssim = float(structural_similarity(aligned, reference[top:bottom, left:right], data_range=peak))
    return {"rms": rms, "psnr_db": 20.0 * math.log10(peak / rms) if rms > 0 else math.inf, "ssim": ssim,
            "shift_rc": (dr, dc)}


def _t10(context, result):
    """T10 rows and table; returns what the figure needs."""
    optics = context.optics
    settings = _SCENE_SETTINGS[context.quick]
    speed = float(optics.object_velocity_to_px_per_s(_T10_SPEED_M_PER_S))
    velocities = np.linspace(-speed, speed, settings["t10_velocities"])
    curves, worst, spread, tracking, rows, pairs = {}, {}, {}, {}, [], {}
    for n_segments in (_T10_FINE_SEGMENTS, _PAPER_SEGMENTS):
        pair = pairs[n_segments] = designers.orthogonal_pair(_T10_EXPOSURE_S, speed, n_segments, optics=optics)
        hil_paths = [lens_path(program, "hil", derived_seed(context, experiment="cho2010", what="t10",
                                                            n_segments=n_segments, frame=index))
                     for index, program in enumerate(pair)]
        tracking_px = float(np.sqrt(np.mean(np.concatenate([
            np.sum(optics.positions_to_px(path.positions - program.position_at(program.exposure_start_s
                                                                               + path.times_s)) ** 2, axis=1)
            for path, program in zip(hil_paths, pair)]))))
        tracking[n_segments] = tracking_px
        for source, exposures in (("commanded", pair), ("HIL", hil_paths)):
            ratios = axis_ratios(exposures, speed, velocities, _T10_BAND_CYCLES_PER_PX, settings["t10_frequencies"],
                                 optics)
            curves[(n_segments, source)] = ratios
            worst[(n_segments, source)] = float(ratios.min())
            moving = ratios[:, np.abs(velocities) >= _INTERIOR_SPEED_FRACTION * speed]
            spread[(n_segments, source)] = (float(moving.min()), float(moving.max()))
            position = np.unravel_index(int(np.argmin(ratios)), ratios.shape)
            rows.append((n_segments, source, float(ratios[0].min()), float(ratios[1].min()), float(ratios.min()),
                         "xy"[position[0]], float(velocities[position[1]] / speed), float(np.median(ratios)),
                         tracking_px if source == "HIL" else 0.0))
    fine = _T10_FINE_SEGMENTS
    band = f"|f| in [{_T10_BAND_CYCLES_PER_PX[0]:g}, {_T10_BAND_CYCLES_PER_PX[1]:g}] cycles/px"
    value = worst[(fine, "commanded")]
    result.compare(f"T10: worst ripple-averaged ratio of the pair's summed power to the 1D bound, axis-aligned f, "
                   f"|v| <= S = {speed:.0f} px/s, {band}, commanded path, N_s = {fine} per half (two ticks a segment)",
                   f"2^-1.5 = {T10_BOUND:.3f}", value, f"within {_T10_TOLERANCE:.0%}",
                   abs(value - T10_BOUND) <= _T10_TOLERANCE * T10_BOUND, basis="by_construction",
                   why="a property of (near-)ideal parabolas sweeping sqrt(2) S, evaluated exactly on the designer's "
                       "path: it checks the designer's split and sweep and the spectrum code")
    value = worst[(fine, "HIL")]
    result.compare(f"T10 on the firmware-in-the-loop true paths of the same pair (N_s = {fine}): worst "
                   f"ripple-averaged ratio, axis-aligned f, |v| <= S, {band}", f"2^-1.5 = {T10_BOUND:.3f}", value,
                   f"within {_T10_HIL_TOLERANCE:.0%}", abs(value - T10_BOUND) <= _T10_HIL_TOLERANCE * T10_BOUND,
                   basis="prediction",
                   why="the lens model and PID gains were not set from this; lag and ringing change the local "
                       "acceleration at the stationary point")
    fine_pair = pairs[fine]
    radii = np.linspace(_T10_BAND_CYCLES_PER_PX[0], _T10_BAND_CYCLES_PER_PX[1], settings["t10_frequencies"])
    diagonal = np.array([1.0, 1.0]) / math.sqrt(2.0)
    diagonal_rows = []
    for fraction in (0.0, 0.5, 0.9, 1.0):
        ratio = float(joint_power_spectrum_ratio(fine_pair, fraction * speed * diagonal, radii[:, None] * diagonal,
                                                 speed_px_per_s=speed, optics=optics).mean())
        diagonal_rows.append((45, fraction, ratio))
    still_diagonal = diagonal_rows[0][2]
    result.compare(f"ripple-averaged ratio at 45 degrees for a still object (both frames contribute; N_s = {fine}, "
                   f"{band})", "about 1", still_diagonal, f"within {_DIAGONAL_TOLERANCE:.0%} of 1",
                   abs(still_diagonal - 1.0) <= _DIAGONAL_TOLERANCE, basis="by_construction",
                   why="stationary phase of the two ideal parabolas: 2 x (1/4) x sqrt(2) S / S' = 1")
    invariance = joint_invariant_speed(fine_pair, optics=optics)
    result.compare(f"the pair's 2D invariance range (px/s; {invariance.speed_m_per_s:.3f} m/s at "
                   f"Z = {optics.subject_distance_m:g} m), every direction covered by some frame",
                   speed, invariance.speed_px_per_s, "within 0.1%",
                   abs(invariance.speed_px_per_s - speed) <= 1e-3 * speed, basis="by_construction",
                   why="the designer sets each sweep to sqrt(2) S from the tick-snapped end segments; this checks it "
                       "and the coverage computation (worst direction 45 degrees)")
    result.tables.append(Table(f"T10: worst ripple-averaged ratio to the 1D bound at axis-aligned f ({band}, "
                               f"|v| <= S = {speed:.0f} px/s, T = {_T10_EXPOSURE_S * 1e3:g} ms in two halves)",
                               ("N_s per half", "path", "worst, f along x", "worst, f along y", "worst",
                                "at f along", "at v / S", "median over v", "rms path error (px)"), tuple(rows)))
    result.tables.append(Table(f"Ripple-averaged ratio at 45 degrees, v parallel to f (N_s = {fine}, {band})",
                               ("theta (deg)", "|v| / S", "ratio"), tuple(diagonal_rows)))
    return {"speed": speed, "velocities": velocities, "curves": curves, "worst": worst, "spread": spread, "tracking": tracking,
            "pair": fine_pair,
            "diagonal": diagonal_rows, "invariance": invariance}


def _deblur(context, result):
    """The four-direction scene: captures, deblurring, rows and table; returns what the figure needs."""
    optics = context.optics
    settings = _SCENE_SETTINGS[context.quick]
    exposure_s, n_segments = settings["exposure_s"], settings["n_segments"]
    cell_px, object_px, iterations = settings["cell_px"], settings["object_px"], settings["iterations"]
    speed = _SCENE_SPEED_PX_PER_S
    pair = designers.orthogonal_pair(exposure_s, speed, n_segments, optics=optics)
    single = single_parabola(exposure_s, speed, n_segments, optics)
    object_speed = _SPEED_FRACTION * speed
    moving, objects = four_direction_scene(cell_px, object_px, object_speed, exposure_s)
    still, _ = four_direction_scene(cell_px, object_px, object_speed, exposure_s, still=True)
    reference = sharp_image(still, exposure_s, optics)
    peak = float(reference.max())

    def seed(**what):
        return derived_seed(context, experiment="cho2010", part="scene", **what)

    pair_moving = capture_sequence(moving, pair, optics=optics, rng=seed(what="pair", scene="moving"), workers=2)
    pair_still = capture_sequence(still, pair, optics=optics, rng=seed(what="pair", scene="still"), workers=2)
    single_moving = capture(moving, lens_path(single, "ideal", None), optics=optics,
                            rng=seed(what="single", scene="moving"), workers=2)
    single_still = capture(still, lens_path(single, "ideal", None), optics=optics,
                           rng=seed(what="single", scene="still"), workers=2)
    frames_moving, frames_still = pair_moving.radiance(), pair_still.radiance()
    single_frame_moving, single_frame_still = dn_to_radiance(single_moving), dn_to_radiance(single_still)
    static_pair = pair_moving.kernels()
    static_single = single_moving.kernels["background"]
    estimates = {
        ("pair", "moving"): multiframe_richardson_lucy(frames_moving, static_pair, iterations),
        ("pair", "still"): multiframe_richardson_lucy(frames_still, static_pair, iterations),
        ("single", "moving"): multiframe_richardson_lucy([single_frame_moving], [static_single], iterations),
        ("single", "still"): multiframe_richardson_lucy([single_frame_still], [static_single], iterations),
    }
    max_kernel_px = max(max(kernel.kernel.shape) for kernel in (*static_pair, static_single))
    reach = int(math.ceil(object_speed * exposure_s + max_kernel_px)) + 2
    margin = int(round(object_px * (1.0 - _INTERIOR_FRACTION) / 2.0))
    scores, crops = {}, {}
    for item in objects:
        name, (top, left), (cell_r, cell_c) = item["name"], item["top_left_rc"], item["cell_rc"]
        box = (top + margin, top + object_px - margin, left + margin, left + object_px - margin)
        for (method, scene_name), estimate in estimates.items():
            scores[(name, method, "static", scene_name)] = _scores(estimate, reference, box, reach, peak)
        cell = (slice(cell_r, cell_r + cell_px), slice(cell_c, cell_c + cell_px))
        local_box = (box[0] - cell_r, box[1] - cell_r, box[2] - cell_c, box[3] - cell_c)
        own_pair = multiframe_richardson_lucy([frame[cell] for frame in frames_moving], pair_moving.kernels(name),
                                              iterations)
        own_single = multiframe_richardson_lucy([single_frame_moving[cell]], [single_moving.kernels[name]],
                                                iterations)
        scores[(name, "pair", "own", "moving")] = _scores(own_pair, reference[cell], local_box, reach, peak)
        scores[(name, "single", "own", "moving")] = _scores(own_single, reference[cell], local_box, reach, peak)
        crops[name] = {"sharp": reference[cell], "pair x frame": frames_moving[0][cell],
                       "pair y frame": frames_moving[1][cell], "single frame": single_frame_moving[cell],
                       "pair, static PSFs": estimates[("pair", "moving")][cell],
                       "single, static PSF": estimates[("single", "moving")][cell],
                       "pair, own PSFs": own_pair, "single, own PSF": own_single}

    background_mask = np.ones(reference.shape, dtype=bool)
    background_mask[:reach, :] = background_mask[-reach:, :] = False
    background_mask[:, :reach] = background_mask[:, -reach:] = False
    travel = object_speed * exposure_s
    for item in objects:
        (top, left), (vx, vy) = item["top_left_rc"], item["velocity_px_per_s"]
        ends_r = (top, top + vy / object_speed * travel)
        ends_c = (left, left + vx / object_speed * travel)
        background_mask[max(0, int(min(ends_r)) - max_kernel_px - 4):int(max(ends_r)) + object_px + max_kernel_px + 4,
                        max(0, int(min(ends_c)) - max_kernel_px - 4):int(max(ends_c)) + object_px + max_kernel_px
                        + 4] = False
    background_psnr = {}
    for method in ("pair", "single"):
        error = estimates[(method, "moving")][background_mask] - reference[background_mask]
        background_psnr[method] = 20.0 * math.log10(peak / float(np.sqrt(np.mean(error ** 2))))
    result.compare(f"static background ({int(background_mask.sum())} px no object passes), Richardson-Lucy "
                   f"({iterations} iterations): PSNR of the pair (joint, static PSFs) vs the single parabola "
                   "(dB)", "the pair preserves static content (each frame is sharp across its own axis)",
                   f"{background_psnr['pair']:.2f} vs {background_psnr['single']:.2f}", "pair higher",
                   background_psnr["pair"] > background_psnr["single"], basis="prediction",
                   why="simulated captures with sensor noise; nothing was set from this comparison")
    for item in objects:
        name, direction = item["name"], item["direction_deg"]
        ratio = scores[(name, "pair", "static", "moving")]["rms"] / scores[(name, "pair", "static", "still")]["rms"]
        item["static_ratio"] = ratio
        result.compare(f"one static PSF pair for all: object moving at {direction} degrees, {object_speed:.0f} px/s "
                       f"= {_SPEED_FRACTION:g} S: error / the same object standing still",
                       "any 2D direction up to S (Cho et al., with each motion's own kernels)", ratio,
                       f"<= {_QUALITY_GOOD_MAX:g} (fig7's 'reasonably good')", ratio <= _QUALITY_GOOD_MAX,
                       basis="prediction",
                       why="the same static kernels deblur every object; nothing was set from the objects' errors")
    for item in objects:
        name, direction = item["name"], item["direction_deg"]
        difference = scores[(name, "pair", "own", "moving")]["psnr_db"] - \
            scores[(name, "single", "own", "moving")]["psnr_db"]
        across = abs(math.sin(math.radians(direction))) > 1e-9
        expected = "pair higher (motion across the single's axis)" if across else \
            "single higher (along its axis; the pair keeps 2^-1.5 of the bound there)"
        result.compare(f"own-motion kernels, object at {direction} degrees: PSNR of the pair minus the single "
                       "parabola (dB)", expected, difference, "> 0" if across else "< 0",
                       difference > 0 if across else difference < 0, basis="prediction",
                       why="derived from the kernels' spectra (T10, sinc zeros of a linear blur) before the run")
    worst = {method: min(scores[(item["name"], method, "own", "moving")]["psnr_db"] for item in objects)
             for method in ("pair", "single")}
    result.compare("own-motion kernels: worst object's PSNR over the four directions, pair vs single parabola (dB)",
                   "the pair handles every direction", f"{worst['pair']:.2f} vs {worst['single']:.2f}",
                   "pair higher", worst["pair"] > worst["single"], basis="prediction",
                   why="simulated captures; nothing was set from the objects' errors")
    information_rows = []
    for item in objects:
        shot_db, constant_db = information_gain_db(pair, single, item["velocity_px_per_s"], speed, optics)
        item["information_db"] = (shot_db, constant_db)
        information_rows.append((item["direction_deg"], shot_db, constant_db))
    result.tables.append(Table("The pair's spectral information against the single parabola's for each object's "
                               "motion (own kernels), geometric mean over 8 frequency directions and |f| in "
                               "[0.05, 0.45] cycles/px (dB; > 0: the pair keeps more)",
                               ("direction (deg)", "shot noise: sum w_k |H_k|^2", "constant noise: sum w_k^2 |H_k|^2"),
                               tuple(information_rows)))
    table_rows = []
    for item in objects:
        name = item["name"]
        for method in ("pair", "single"):
            for kernels, scene_name in (("static", "moving"), ("static", "still"), ("own", "moving")):
                score = scores[(name, method, kernels, scene_name)]
                table_rows.append((item["direction_deg"], method, kernels, scene_name, score["psnr_db"], score["ssim"],
                                   score["rms"], f"{score['shift_rc'][0]},{score['shift_rc'][1]}"))
    result.tables.append(Table(f"Four-direction scene: objects at {object_speed:.0f} px/s, T = {exposure_s * 1e3:g} ms "
                               f"(pair: two halves, sweeps sqrt(2) S = {math.sqrt(2) * speed:.0f} px/s; single: "
                               f"v_max = S = {speed:.0f} px/s), N_s = {n_segments}, Richardson-Lucy {iterations} "
                               "iterations, interior of each object at its best shift",
                               ("direction (deg)", "capture", "PSFs", "object", "PSNR (dB)", "SSIM", "RMS",
                                "shift (rows,cols)"), tuple(table_rows)))
    sensor = pair_moving.frames[0].metadata["sensor"]
    frame_electrons = float(pair_moving.frames[0].irradiance.mean()) * pair_moving.frames[0].photons_per_unit * \
        sensor["quantum_efficiency"]
    return {"objects": objects, "scores": scores, "crops": crops, "background_psnr": background_psnr,
            "frame_electrons": frame_electrons, "read_noise_e": float(sensor["read_noise_e"]),
            "worst": worst, "speed": speed, "object_speed": object_speed, "exposure_s": exposure_s,
            "n_segments": n_segments, "iterations": iterations, "pair": pair, "single": single,
            "gap_s": pair_moving.start_times_s[1] - pair[0].exposure_s}


def _figures(context, result, t10, deblur):
    from matplotlib.figure import Figure

    optics = context.optics
    speed = t10["speed"]
    figure = Figure(figsize=(14, 4.4), layout="constrained")
    pair_axes, single_axes, ratio_axes = figure.subplots(1, 3)
    grid = np.linspace(-1.5 * speed, 1.5 * speed, _SCENE_SETTINGS[context.quick]["coverage_grid"])
    velocities = np.stack(np.meshgrid(grid, grid), axis=-1)
    single = single_parabola(_T10_EXPOSURE_S, speed, _T10_FINE_SEGMENTS, optics)
    extent = (grid[0], grid[-1], grid[-1], grid[0])
    circle = np.linspace(0, 2 * np.pi, 200)
    for axes, programs, title in ((pair_axes, list(t10["pair"]), "orthogonal pair"),
                                  (single_axes, single, "single x parabola, v_max = S")):
        coverage = stationary_coverage(programs, velocities, optics=optics, n_directions=180)
        image = axes.imshow(coverage, extent=extent, vmin=0, vmax=1, cmap="viridis")
        axes.plot(speed * np.cos(circle), speed * np.sin(circle), "w--", lw=1)
        axes.set(xlabel="object v_x (px/s)", ylabel="object v_y (px/s)",
                 title=f"{title}: directions covered")
    figure.colorbar(image, ax=single_axes, label="share of frequency directions with a stationary point")
    for (n_segments, source), ratios in sorted(t10["curves"].items()):
        ratio_axes.plot(t10["velocities"] / speed, ratios[0], label=f"N_s={n_segments}, {source}, f along x",
                        lw=1.2 if source == "HIL" else 1.8, ls="-" if n_segments == _T10_FINE_SEGMENTS else ":")
    ratio_axes.axhline(T10_BOUND, color="k", lw=1, ls="--", label="2^-1.5")
    ratio_axes.set(ylim=(0, 1.0), xlabel="object speed along f / S", ylabel="ripple-averaged ratio to the 1D bound",
                   title="T10: the pair's power at axis-aligned f")
    ratio_axes.legend(fontsize=7)
    result.figures.append(context.save_figure(
        figure, "cho2010_coverage_t10.png",
        f"Left, middle: the share of frequency directions in which some exposure's relative motion comes to rest, for "
        f"object velocities up to 1.5 S (S = {speed:.0f} px/s, dashed circle), for the pair and for a single x "
        "parabola of the same exposure. Right: the pair's summed power spectrum over the 1D bound at frequencies along "
        "x, averaged over the band, against the object's speed along x (commanded and firmware-in-the-loop paths, "
        f"{_T10_FINE_SEGMENTS} and {_PAPER_SEGMENTS} segments per half); near v_x = 0 the y frame passes x frequencies "
        "unattenuated, off the scale."))

    columns = ("sharp", "pair x frame", "pair y frame", "single frame", "pair, static PSFs", "single, static PSF",
               "pair, own PSFs", "single, own PSF")
    objects = deblur["objects"]
    figure = Figure(figsize=(2.0 * len(columns), 2.1 * len(objects)), layout="constrained")
    axes = figure.subplots(len(objects), len(columns), squeeze=False)
    for row, item in enumerate(objects):
        crops = deblur["crops"][item["name"]]
        top = float(np.percentile(crops["sharp"], 99.5))
        for column, label in enumerate(columns):
            show_image(axes[row, column], crops[label], f"{item['direction_deg']} deg: {label}", vmax=top)
    result.figures.append(context.save_figure(
        figure, "cho2010_four_directions.png",
        f"Each object's cell (objects at {deblur['object_speed']:.0f} px/s in the directions of the rows): the sharp "
        "image, the pair's two frames and the single parabola's frame, each deblurred with the static PSFs (one pair "
        "for the whole scene) and with the object's own motion kernels."))


def run(context):
    """Check T10 and deblur the four-direction scene; see the module docstring."""
    result = ExperimentResult("cho2010", TITLE)
    t10 = _t10(context, result)
    deblur = _deblur(context, result)
    _figures(context, result, t10, deblur)
    fine, paper = _T10_FINE_SEGMENTS, _PAPER_SEGMENTS
    scores, objects = deblur["scores"], deblur["objects"]
    invariant = [item["direction_deg"] for item in objects if item["static_ratio"] <= _QUALITY_GOOD_MAX]
    own_pair_wins = [item["direction_deg"] for item in objects
                     if scores[(item["name"], "pair", "own", "moving")]["psnr_db"]
                     > scores[(item["name"], "single", "own", "moving")]["psnr_db"]]
    invariance = t10["invariance"]
    result.summary += [
        f"The pair for T10 covers every direction up to {invariance.speed_px_per_s:.0f} px/s = "
        f"{invariance.speed_m_per_s:.3f} m/s (worst direction {invariance.worst_velocity_direction_deg:g} degrees); "
        f"either frame alone covers {max(invariance.single_frame_speeds_px_per_s):.0f} px/s in every direction.",
        f"T10: with two ticks a segment the pair's worst ripple-averaged ratio at axis-aligned frequencies is "
        f"{t10['worst'][(fine, 'commanded')]:.3f} on the commanded path and {t10['worst'][(fine, 'HIL')]:.3f} on the "
        f"firmware-in-the-loop path, against 2^-1.5 = {T10_BOUND:.3f}. The simulated lens follows the commanded path "
        f"to {t10['tracking'][fine]:.2f} px rms (it starts each exposure from rest and rings after every velocity "
        "step), and the stationary-phase power goes as one over the local acceleration: over the speeds "
        f"{_INTERIOR_SPEED_FRACTION:g} S <= |v| <= S the true path's ratio ranges over {t10['spread'][(fine, 'HIL')][0]:.2f}-"
        f"{t10['spread'][(fine, 'HIL')][1]:.2f}, the commanded path's over {t10['spread'][(fine, 'commanded')][0]:.2f}-"
        f"{t10['spread'][(fine, 'commanded')][1]:.2f}. With the paper's N_s = "
        f"{paper} per half it is "
        f"{t10['worst'][(paper, 'commanded')]:.3f} (commanded) and {t10['worst'][(paper, 'HIL')]:.3f} (HIL), and "
        f"over {_INTERIOR_SPEED_FRACTION:g} S <= |v| <= S the commanded ratio ranges over "
        f"{t10['spread'][(paper, 'commanded')][0]:.2f}-{t10['spread'][(paper, 'commanded')][1]:.2f}: the segments' "
        "deltas and gaps make it swing with the object's speed. At 45 degrees a still object gets "
        f"{t10['diagonal'][0][2]:.3f} of the bound, and an object moving along f at S "
        f"{t10['diagonal'][-1][2]:.3f} (the edge of both frames' ranges), "
        + ("below" if t10["diagonal"][-1][2] < t10["worst"][(fine, "commanded")] else "not below")
        + " the axis-aligned worst case.",
        f"Four directions (T = {deblur['exposure_s'] * 1e3:g} ms, S = {deblur['speed']:.0f} px/s, objects at "
        f"{deblur['object_speed']:.0f} px/s, N_s = {deblur['n_segments']}, the second frame starting "
        f"{deblur['gap_s'] * 1e3:g} ms after the first ends): on the static background the pair reaches "
        f"{deblur['background_psnr']['pair']:.2f} dB and the single parabola {deblur['background_psnr']['single']:.2f} "
        f"dB. With one static PSF pair for all, {len(invariant)} of {len(objects)} moving objects come within "
        f"{_QUALITY_GOOD_MAX:g}x of their error standing still"
        + (f" ({', '.join(f'{d} deg' for d in invariant)})" if invariant else "") + ". With each object's own motion "
        f"kernels the pair beats the single parabola at {len(own_pair_wins)} of {len(objects)} directions"
        + (f" ({', '.join(f'{d} deg' for d in own_pair_wins)})" if own_pair_wins else "") + f", and its worst object "
        f"reaches {deblur['worst']['pair']:.2f} dB against the single parabola's {deblur['worst']['single']:.2f} dB.",
        "T10's 2^-1.5 counts each frame's kernel by its light share squared, the bookkeeping of noise that is the "
        f"same in every frame. A simulated pair frame holds {deblur['frame_electrons']:.0f} e- a pixel on average "
        f"against {deblur['read_noise_e']:g} e- of read noise (shot-noise variance "
        f"{deblur['frame_electrons'] / deblur['read_noise_e'] ** 2:.0f} times the read noise's); where shot noise "
        "dominates, a half exposure has half the noise variance and the information that adds up is twice T10's "
        "sum, 2^-0.5 of the bound at the axes. Averaged over directions the pair keeps "
        + ", ".join(f"{item['information_db'][0]:+.1f} dB at {item['direction_deg']} deg" for item in objects)
        + " against the single parabola under shot noise, and "
        + ", ".join(f"{item['information_db'][1]:+.1f} dB" for item in objects)
        + " in the same order with constant noise.",
        "Cho et al. (theory reference 1.4) estimate each region's motion from the pair and deconvolve with that "
        "motion's kernels; the own-kernel rows use the capture's true kernels in place of that estimate (an upper "
        "bound on what motion estimation gives). The static-pair rows are the issue's simplification.",
    ]
    result.settings = {"optics": context.optics.to_dict(), "t10_exposure_s": _T10_EXPOSURE_S,
                       "t10_speed_px_per_s": t10["speed"], "t10_band_cycles_per_px": list(_T10_BAND_CYCLES_PER_PX),
                       "t10_segments": [fine, paper], "scene_exposure_s": deblur["exposure_s"],
                       "scene_speed_px_per_s": deblur["speed"], "object_speed_px_per_s": deblur["object_speed"],
                       "scene_segments": deblur["n_segments"], "iterations": deblur["iterations"],
                       "directions_deg": list(_DIRECTIONS_DEG), "quick": context.quick}
    return result
