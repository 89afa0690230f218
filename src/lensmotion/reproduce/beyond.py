"""Beyond the paper: five exposures compared at equal exposure time and equal light over a set of object velocities.

Exposures, all T = 300 ms and sized to cover image speeds up to S = 150 px/s (the 52-chop code is broadband only
up to about 52 px of blur, 173 px/s at 300 ms, so S stays below that):

- **box**: a still lens (an ordinary camera);
- **parabola (1D)**: the paper's parabola along x, d and N_s = 20 from the planner (v_max 5 % above S);
- **orthogonal pair**: Cho et al.'s x parabola then y parabola, 150 ms each, sweeps of sqrt(2) S (half the light
  in each frame);
- **circle**: the lens traces a circle whose 60 chords (5 ms each, whole ticks) cover 1.05 S in every direction;
- **coded**: a still lens and Raskar's 52-chop shutter code (half the light; the rig cannot gate the shutter, so
  this exposure exists in simulation only, :mod:`lensmotion.coded`).

For each exposure and object velocity (along x at 0, S/2, S; at 45 degrees at S/2, S) the experiment reports, from
the true kernels of the simulated captures (ideal lens paths): the **MTF minimum** and the **noise gain** of the
effective transfer ``sqrt(sum_k light_k |H_k(f)|^2)`` over a ring of frequencies 0.05-0.45 cycles/px in 16
directions (light_k: the frame's share of the full exposure's light, so that shot-noise-limited exposures compare at
equal light; the noise gain is the rms of its inverse, 1 for a sharp full exposure), and the **deblurred PSNR** of a
textured object moving at that velocity over the whole frame, restored by one joint Wiener solve
(:func:`lensmotion.multiframe.multiframe_wiener`) at the best of four balances for each exposure and velocity (an
oracle choice, made the same way for all: the ring PSF's zeros, for one, need a larger balance than the parabola). The invariant designs (parabola, pair,
circle) are deblurred with their static PSFs, one for all velocities, as they would be used; the box and the coded
exposure with the kernel of the true velocity, i.e. with the velocity known (an advantage they would not have in
practice, stated in the report).
"""

from __future__ import annotations

import math

import numpy as np

from lensmotion import coded, designers, planner, units
from lensmotion.invariance2d import invariant_region
from lensmotion.reproduce.base import ExperimentResult, Table

TITLE = "Beyond the paper: parabola, orthogonal pair, circle, coded and box exposures at equal exposure and light"

_EXPOSURE_S = 0.3
_SPEED_PX_PER_S = 150.0
_MARGIN = 0.05
_N_SEGMENTS = 20
_CIRCLE_CHORDS = 60
_BAND = (0.05, 0.45)
_DIRECTIONS = 16
_RADII = 24
#: Wiener balances tried; each exposure and velocity is scored at its best (an oracle choice, the same for all).
_BALANCES = (1e-1, 1e-2, 1e-3, 1e-4)
EXPOSURES = ("box", "parabola", "pair", "circle", "coded")


def velocity_set(speed_px_per_s=_SPEED_PX_PER_S, quick=False):
    """The object velocities compared: (label, (vx, vy) px/s).

    Parameters
    ----------
    speed_px_per_s : float, optional
        S.
    quick : bool, optional
        Three velocities instead of five.

    Returns
    -------
    list of (str, (float, float))
    """
    diagonal = speed_px_per_s / math.sqrt(2.0)
    full = [("still", (0.0, 0.0)), ("x, S/2", (0.5 * speed_px_per_s, 0.0)), ("x, S", (speed_px_per_s, 0.0)),
            ("45 deg, S/2", (0.5 * diagonal, 0.5 * diagonal)), ("45 deg, S", (diagonal, diagonal))]
    return [full[0], full[2], full[4]] if quick else full


def ring_frequencies(band=_BAND, n_directions=_DIRECTIONS, n_radii=_RADII):
    """Frequencies ``(fx, fy)`` (cycles/px) on a ring band, ``n_directions`` over half a turn.

    Parameters
    ----------
    band : (float, float), optional
    n_directions, n_radii : int, optional

    Returns
    -------
    ndarray, shape (n_directions * n_radii, 2)
    """
    angles = np.arange(n_directions) * np.pi / n_directions
    radii = np.linspace(band[0], band[1], n_radii)
    return np.array([(r * math.cos(a), r * math.sin(a)) for a in angles for r in radii])


def transfer(kernel, frequencies):
    """|H(f)| of a kernel (a PathPSF or a 2D array summing to 1) at 2D frequencies, by a direct DFT.

    Parameters
    ----------
    kernel : PathPSF or ndarray, shape (rows, cols)
    frequencies : ndarray, shape (m, 2)
        ``(fx, fy)`` cycles/px.

    Returns
    -------
    ndarray, shape (m,)
    """
    array = np.asarray(getattr(kernel, "kernel", kernel), dtype=float)
    rows, cols = np.nonzero(array > 0)
    weights = array[rows, cols] / array.sum()
    phases = np.exp(-2j * np.pi * (np.outer(cols, frequencies[:, 0]) + np.outer(rows, frequencies[:, 1])))
    return np.abs(weights @ phases)


def effective_figures(kernels, lights, frequencies):
    """MTF minimum and noise gain of the frames' effective transfer ``sqrt(sum_k light_k |H_k|^2)``.

    Parameters
    ----------
    kernels : sequence of PathPSF or ndarray
        One kernel per frame.
    lights : sequence of float
        Each frame's share of the full exposure's light.
    frequencies : ndarray, shape (m, 2)

    Returns
    -------
    (float, float)
        The minimum over the frequencies, and the rms of the inverse (infinite where the transfer vanishes).
    """
    power = sum(light * transfer(kernel, frequencies) ** 2 for kernel, light in zip(kernels, lights))
    effective = np.sqrt(power)
    minimum = float(effective.min())
    gain = math.inf if minimum < 1e-12 else float(np.sqrt(np.mean(1.0 / effective ** 2)))
    return minimum, gain


def design_exposures(optics, speed_px_per_s=_SPEED_PX_PER_S, exposure_s=_EXPOSURE_S):
    """The programs (or the code) of every exposure, each sized to cover ``speed_px_per_s``.

    Parameters
    ----------
    optics : units.Optics
    speed_px_per_s : float, optional
    exposure_s : float, optional

    Returns
    -------
    dict
        name -> list of MotionProgram (one per frame), and ``"coded"`` -> :class:`lensmotion.coded.CodedExposure`.
    """
    speed_m_per_s = float(optics.px_per_s_to_object_velocity(speed_px_per_s))
    plan = planner.plan_invariant(speed_m_per_s, exposure_s, optics=optics, margin=_MARGIN,
                                  segment_candidates=(_N_SEGMENTS,))
    unit_circle = designers.circle(exposure_s, 1.0, n_vertices=_CIRCLE_CHORDS)
    per_position = invariant_region(unit_circle, optics=optics).inscribed_speed_px_per_s
    radius_positions = (1.0 + _MARGIN) * speed_px_per_s / per_position
    return {"box": [designers.hold(exposure_s)], "parabola": [plan.program],
            "pair": list(designers.orthogonal_pair(exposure_s, speed_px_per_s * (1.0 + _MARGIN), _N_SEGMENTS,
                                                   optics=optics)),
            "circle": [designers.circle(exposure_s, radius_positions, n_vertices=_CIRCLE_CHORDS)],
            "coded": coded.CodedExposure.raskar(exposure_s)}


def _texture(shape, seed):
    """A positive random texture, smooth at 1.5 px, in [0.1, 0.9] of full scale."""
    from scipy.ndimage import gaussian_filter

    image = gaussian_filter(np.random.default_rng(seed).random(shape), 1.5)
    image = (image - image.min()) / np.ptp(image)
    return 0.1 + 0.8 * image


def _capture(name, design, scene, optics, seed):
    """The frames (radiance), true kernels and light shares of one exposure of ``scene``."""
    from lensmotion.multiframe import capture_sequence

    if name == "coded":
        shot = coded.capture_coded(scene, design, optics=optics, rng=seed, workers=1)
        return [shot.to_radiance(clip_negative=True).astype(np.float64)], [shot.kernels["object"]], \
            [design.open_fraction]
    sequence = capture_sequence(scene, design, optics=optics, rng=seed, workers=1)
    total_s = sum(program.exposure_s for program in design)
    return sequence.radiance(), list(sequence.kernels("object")), [p.exposure_s / total_s for p in design]


def comparison_task(params, seed_sequence):
    """One exposure at one velocity: figures of its true kernels and the deblurred PSNR (module level, for workers).

    Parameters
    ----------
    params : dict
        ``exposure`` (a name of :data:`EXPOSURES`), ``velocity_px_per_s`` (vx, vy), ``shape`` (rows, cols),
        ``optics`` (dict of ``units.Optics``).
    seed_sequence : numpy.random.SeedSequence

    Returns
    -------
    dict
        ``mtf_minimum``, ``noise_gain``, ``psnr_db``, ``blurred_psnr_db`` and ``kernel_extent_px``.
    """
    from lensmotion.multiframe import multiframe_wiener, still_psfs
    from lensmotion.reproduce.common import best_shift_error
    from lensmotion.scenes import Layer, Scene

    optics = units.Optics(**params["optics"])
    name, velocity = params["exposure"], tuple(params["velocity_px_per_s"])
    design = design_exposures(optics)[name]
    shape = tuple(params["shape"])
    noise_seed, texture_seed = (int(s.generate_state(1)[0]) for s in seed_sequence.spawn(2))
    sharp = _texture(shape, texture_seed)
    scene = Scene(np.zeros(shape), (Layer(sharp, np.ones(shape), velocity, "object"),), "texture")
    frames, kernels, lights = _capture(name, design, scene, optics, noise_seed)
    minimum, gain = effective_figures(kernels, lights, ring_frequencies())
    used = kernels if name in ("box", "coded") else still_psfs(design, optics=optics)
    # The kernels span the object's travel too; beyond them from the frame's edges the scene is known.
    extent_r = max(k.kernel.shape[0] for k in kernels + used)
    extent_c = max(k.kernel.shape[1] for k in kernels + used)
    box = (extent_r + 8, shape[0] - extent_r - 8, extent_c + 8, shape[1] - extent_c - 8)
    if box[1] - box[0] < 16 or box[3] - box[2] < 16:
        raise ValueError(f"{shape[0]}x{shape[1]} px leaves no interior for kernels of {extent_r}x{extent_c} px")
    shift_px = max(extent_r, extent_c)
    rms, balance = min((best_shift_error(multiframe_wiener(frames, used, balance), sharp, box, shift_px)[0], balance)
                       for balance in _BALANCES)
    blurred_rms, _ = best_shift_error(frames[0], sharp, box, shift_px)
    return {"mtf_minimum": minimum, "noise_gain": gain, "psnr_db": 20 * math.log10(1.0 / rms), "balance": balance,
            "blurred_psnr_db": 20 * math.log10(1.0 / blurred_rms), "kernel_extent_px": (extent_r, extent_c)}


def run(context):
    """Compare the five exposures over the velocity set; table, figure and the rows the theory predicts."""
    optics = context.optics
    result = ExperimentResult("beyond", TITLE)
    velocities = velocity_set(quick=context.quick)
    shape = (160, 288) if context.quick else (256, 384)
    tasks = [{"exposure": name, "velocity_px_per_s": list(velocity), "shape": list(shape),
              "optics": optics.to_dict(), "label": label} for name in EXPOSURES for label, velocity in velocities]
    outputs = context.map(comparison_task, [{k: v for k, v in task.items() if k != "label"} for task in tasks],
                          description="exposures")
    figures = {(task["exposure"], task["label"]): output for task, output in zip(tasks, outputs)}
    labels = [label for label, _ in velocities]
    rows = []
    for name in EXPOSURES:
        for label in labels:
            cell = figures[(name, label)]
            rows.append((name, label, cell["mtf_minimum"], cell["noise_gain"], cell["psnr_db"], cell["balance"],
                         cell["blurred_psnr_db"]))
    result.tables.append(Table(
        f"Equal exposure ({_EXPOSURE_S * 1e3:g} ms) and light, objects up to S = {_SPEED_PX_PER_S:g} px/s: effective "
        f"MTF minimum and noise gain over {_BAND[0]:g}-{_BAND[1]:g} cycles/px in {_DIRECTIONS} directions, and "
        "deblurred PSNR (joint Wiener at the best of four balances; invariant designs with their static PSFs, box and "
        "coded with the true one)",
        ("exposure", "object velocity", "MTF minimum", "noise gain", "deblurred PSNR (dB)", "Wiener balance",
         "captured PSNR (dB)"),
        tuple(rows)))
    fast_x, fast_diagonal = "x, S", "45 deg, S"
    box_floor = figures[("box", fast_x)]["mtf_minimum"]
    result.compare(f"box exposure, object at S along x: MTF minimum over the band (a {_SPEED_PX_PER_S * _EXPOSURE_S:g}"
                   "-px box has zeros at k / L)", "zeros (sinc)", box_floor, "< 0.01", box_floor < 0.01,
                   basis="by_construction", why="a box kernel's spectrum is a sinc, whatever the scene")
    coded_floor = figures[("coded", fast_x)]["mtf_minimum"]
    result.compare("coded exposure, object at S along x: MTF minimum over the band, against the box's",
                   "broadband, no zeros (Raskar et al.)", coded_floor / max(box_floor, 1e-300), "> 10 times the box's",
                   coded_floor > 10 * box_floor, basis="by_construction",
                   why="the code's spectrum (T7) stretched over the blur; it holds for any scene")
    circle_still = figures[("circle", "still")]["mtf_minimum"]
    result.compare("circle, still object: MTF minimum over the band (ring PSF, J0(2 pi R f))",
                   "zeros (Bando et al.; T11)", circle_still, "< 0.05", circle_still < 0.05, basis="by_construction",
                   why="a ring PSF's spectrum is J0, which has zeros, for any scene")
    pair_diag, parabola_diag = (figures[(name, fast_diagonal)]["mtf_minimum"] for name in ("pair", "parabola"))
    result.compare("object at S at 45 degrees: effective MTF minimum, orthogonal pair / 1D parabola",
                   "the pair handles any 2D direction (Cho et al.)", pair_diag / max(parabola_diag, 1e-300),
                   "> 1", pair_diag > parabola_diag, basis="prediction",
                   why="computed from the simulated kernels; nothing was set from Cho et al.'s claim")
    worst = {name: min(figures[(name, label)]["psnr_db"] for label in labels) for name in ("parabola", "pair",
                                                                                             "circle")}
    result.compare("worst deblurred PSNR over the velocities, one static PSF (pair) for all: pair against the 1D "
                   "parabola (dB)", "the pair handles any 2D direction (Cho et al.)",
                   worst["pair"] - worst["parabola"], "> 0 dB", worst["pair"] > worst["parabola"],
                   basis="prediction", why="simulated captures and one joint Wiener solve; nothing was tuned to it")
    best_name = max(worst, key=worst.get)
    result.summary += [
        f"T = {_EXPOSURE_S * 1e3:g} ms for every exposure; S = {_SPEED_PX_PER_S:g} px/s "
        f"({float(optics.px_per_s_to_object_velocity(_SPEED_PX_PER_S)):.3g} m/s at the report's optics). Light: the "
        "box, the parabola and the circle gather the full exposure's light, the pair half in each frame, the coded "
        "exposure half (26 of 52 chops open). The ideal (commanded) lens paths are used, so the comparison is of the "
        "exposures, not of the lens's tracking.",
        "Reading the table: the MTF minimum says whether some frequency is lost (near 0: that detail cannot be "
        "restored at any noise level); the noise gain how much deconvolution amplifies white noise at equal light "
        "(1 for a sharp full exposure). The PSNR is measured over the frame's interior at the best integer 2D shift "
        "(the invariant designs' global shift is not a defect), from one capture with the sensor model's noise, "
        "each at the best of the Wiener balances " + ", ".join(f"{b:g}" for b in _BALANCES) + ".",
        "Worst-case deblurred PSNR over the velocities among the invariant designs: "
        + ", ".join(f"{name} {worst[name]:.1f} dB" for name in worst) + f"; best: {best_name}. The box and coded "
        "exposures are deblurred with the true velocity's kernel, which a real capture of an unknown motion does "
        "not have; with the still kernel instead they would keep the whole motion blur.",
    ]
    result.settings = {"exposure_s": _EXPOSURE_S, "speed_px_per_s": _SPEED_PX_PER_S, "margin": _MARGIN,
                       "n_segments": _N_SEGMENTS, "circle_chords": _CIRCLE_CHORDS, "band_cycles_per_px": list(_BAND),
                       "directions": _DIRECTIONS, "wiener_balances": list(_BALANCES), "shape": list(shape),
                       "velocities_px_per_s": {label: list(v) for label, v in velocities}}
    _figure(context, result, figures, labels)
    return result


def _figure(context, result, figures, labels):
    from matplotlib.figure import Figure

    figure = Figure(figsize=(12, 4), layout="constrained")
    left, right = figure.subplots(1, 2)
    positions = np.arange(len(labels))
    for name in EXPOSURES:
        left.plot(positions, [figures[(name, label)]["psnr_db"] for label in labels], "o-", label=name)
        gains = [figures[(name, label)]["noise_gain"] for label in labels]
        right.semilogy(positions, [gain if math.isfinite(gain) else np.nan for gain in gains], "o-", label=name)
    for axes, title in ((left, "deblurred PSNR (dB)"), (right, "noise gain at equal light (rms 1 / MTF)")):
        axes.set_xticks(positions, labels)
        axes.set_xlabel("object velocity")
        axes.set_title(title)
        axes.legend(fontsize=8)
    result.figures.append(context.save_figure(
        figure, "beyond_comparison.png",
        "Five exposures at equal exposure and light: deblurred PSNR (left) and the deconvolution's noise gain "
        "(right, missing where the MTF has zeros) against the object's velocity."))
