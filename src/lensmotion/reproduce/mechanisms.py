"""Table 1's image-domain trend: which mechanisms of a real IS element could make the RMSE grow with d.

The paper's image-domain repeatability (the Fig. 6 bar's scan line against its synthetic blur with the fitted
1/sqrt PSF) grows from 0.894 at d = 500 to 1.255 at d = 2500 (ratio 1.40); the simulation's falls (``table1``).
Here each candidate mechanism is varied over a physically sensible range, one at a time, and the noise-free
image-domain RMSE of the ``table1`` bar is measured against d (one HIL run a cell, N_s = 16, 300 ms): the mean
profile's misfit, which is what a mechanism that acts the same in every capture changes. Candidates:

- Coulomb friction and stiction (off, default, 3x), velocity-proportional friction (viscous damping 20x);
- PSD non-linearity (off, default 1 %, 3 %) and force-constant non-linearity over the travel (off, 3x);
- overshoot at segment transitions growing with the velocity step: already in every run (the PID loop's
  transients; ``fig4`` measures them); a stiffer mount would change it, not the physics of the trend;
- a mechanical resonance of the element's mount that the PSD does not see (a tilt mode moving the image):
  the image path is the true path plus the response of a lightly damped mode (250 Hz, zeta 0.05) to the
  element's acceleration, at three strengths;
- coil heating: its adiabatic temperature rise over a run is bounded from the simulated drive (in the report),
  and a coil 10 K warmer than that (resistance +3.9 %) is run as a variant.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from lensmotion import designers, hil
from lensmotion.lens_model import LensParams
from lensmotion.reproduce.base import ExperimentResult, Table
from lensmotion.reproduce.table1 import _D_COLUMN_NS, _EXPOSURE_S, _PAPER_D

TITLE = "Table 1's image-domain trend: mechanisms of a real IS element against the paper's growth with d"

#: The paper's growth of its image-domain RMSE from d = 500 to d = 2500.
PAPER_RATIO = _PAPER_D[2500] / _PAPER_D[500]
#: A mechanism reproduces the trend when its ratio is within this fraction of the paper's.
RATIO_TOLERANCE = 0.25
#: The mount resonance: frequency (Hz) and damping ratio; strengths as the image's ringing per unit of the
#: element's motion at resonance (the mode's static gain).
RESONANCE_HZ = 250.0
RESONANCE_DAMPING = 0.05
RESONANCE_GAINS = (0.1, 0.3, 1.0)
#: Coil heating bound: copper mass of one voice coil (kg), its specific heat (J/(kg K)) and resistance
#: temperature coefficient (1/K).
COIL_COPPER_KG = 0.3e-3
COPPER_SPECIFIC_HEAT_J_PER_KG_K = 385.0
COPPER_ALPHA_PER_K = 3.93e-3

#: The lens-model variants: name -> (what it is, {parameter group: {field: value}}).
VARIANTS = {
    "default": ("the lens model's defaults", {}),
    "no_coulomb_friction": ("Coulomb friction and its spread off", {
        "mechanics": {"coulomb_friction_mean_n": 0.0, "coulomb_friction_sigma_n": 0.0}}),
    "coulomb_friction_3x": ("Coulomb friction 3x (6 mN, spread 1.5 mN)", {
        "mechanics": {"coulomb_friction_mean_n": 6.0e-3, "coulomb_friction_sigma_n": 1.5e-3}}),
    "viscous_friction_20x": ("velocity-proportional friction 20x (1 N s/m)", {
        "mechanics": {"damping_n_s_per_m": 1.0}}),
    "psd_linear": ("PSD non-linearity off", {"psd": {"distortion_fraction": 0.0}}),
    "psd_nonlinearity_3x": ("PSD non-linearity 3 % at the window edge", {"psd": {"distortion_fraction": 0.03}}),
    "force_constant_flat": ("force constant flat over the travel", {"coil": {"force_constant_bell_fraction": 0.0}}),
    "force_constant_bell_3x": ("force constant falling 9 % at the travel's ends", {
        "coil": {"force_constant_bell_fraction": 0.09}}),
    "coil_heated_10k": ("coil 10 K warmer (resistance +3.9 %; the heating bound below is smaller)", {
        "coil": {"resistance_ohm": 20.0 * (1.0 + 3.93e-3 * 10.0)}}),
}


def lens_variant(name):
    """The :class:`~lensmotion.lens_model.LensParams` of one entry of :data:`VARIANTS`.

    Parameters
    ----------
    name : str

    Returns
    -------
    LensParams
    """
    base = LensParams()
    groups = VARIANTS[name][1]
    return dataclasses.replace(base, **{group: dataclasses.replace(getattr(base, group), **fields)
                                        for group, fields in groups.items()})


def resonance_response(times_s, positions, gain, frequency_hz=RESONANCE_HZ, damping=RESONANCE_DAMPING):
    """Image shift (positions) of a mount mode driven by the element's acceleration (base excitation).

    ``r'' + 2 zeta w r' + w^2 r = -gain x''``: a velocity step dv rings as ``gain dv / w e^(-zeta w t) sin(w t)``;
    at rest or at constant velocity the mode is still. Integrated exactly per sample interval of the (uniform)
    path by a bilinear (Tustin) discretisation of ``-gain s^2 / (s^2 + 2 zeta w s + w^2)``.

    Parameters
    ----------
    times_s : ndarray, shape (n,)
        Uniform sample times (s).
    positions : ndarray, shape (n,)
        The element's position along the axis (positions).
    gain : float
        The mode's static gain (image positions per position of element motion at resonance).
    frequency_hz, damping : float, optional

    Returns
    -------
    ndarray, shape (n,)
    """
    from scipy.signal import bilinear, lfilter

    step_s = float(np.mean(np.diff(times_s)))
    omega = 2.0 * math.pi * frequency_hz
    numerator, denominator = bilinear([-gain, 0.0, 0.0], [1.0, 2.0 * damping * omega, omega ** 2], fs=1.0 / step_s)
    relative = np.asarray(positions, dtype=float) - positions[0]
    return lfilter(numerator, denominator, relative)


def mechanism_task(params, seed_sequence):
    """One HIL parabola of a variant: the noise-free bar scan line, its misfit (DN), tracking, and drive energy.

    Parameters
    ----------
    params : dict
        ``variant`` (a :data:`VARIANTS` name), ``resonance_gain`` (0 for none), ``displacement_positions``,
        ``optics`` (dict of ``units.Optics``).
    seed_sequence : numpy.random.SeedSequence
        The lens model's draws.

    Returns
    -------
    dict
        ``sampled_dn`` and ``pixel_integrated_dn`` (RMSE of the scan line against its best-fit model of each kind),
        ``tracking_rms_positions``, ``ringing_rms_positions`` (the resonance's image shift), ``coil_energy_j``
        (the larger axis's I^2 R over the run).
    """
    from lensmotion import units
    from lensmotion.calibrate import fit_sqrt_psf
    from lensmotion.capture import LensPath, capture, lens_path_from_hil
    from lensmotion.reproduce.common import synthetic_blur
    from lensmotion.reproduce.table1 import _feature, _scan_line, _scene, _search

    optics = units.Optics(**params["optics"])
    d = float(params["displacement_positions"])
    lens = lens_variant(params["variant"])
    program = designers.parabolic(_EXPOSURE_S, d, _D_COLUMN_NS)
    result = hil.simulate_program(program, lens=lens, rng=int(seed_sequence.generate_state(1)[0]))
    path = lens_path_from_hil(result, program)
    ringing = np.zeros(len(path.times_s))
    if params["resonance_gain"]:
        ringing = resonance_response(path.times_s, path.positions[:, 0], params["resonance_gain"])
        moved = path.positions.copy()
        moved[:, 0] += ringing
        path = LensPath(path.times_s, moved, path.exposure_s, "hil", path.info)
    hold = designers.hold(_EXPOSURE_S)
    reference_path = lens_path_from_hil(hil.simulate_program(hold, lens=lens, rng=1), hold)
    scene = _scene(d, optics.px_per_position)
    reference = _scan_line(capture(scene, reference_path, optics=optics, noise=False, workers=1).dn, scene)
    line = _scan_line(capture(scene, path, optics=optics, noise=False, workers=1).dn, scene)
    n_range, max_shift = _search(d, optics.px_per_position)
    misfits = {}
    for kind in ("sampled", "pixel_integrated"):
        calibration = fit_sqrt_psf(reference[None], line[None], n_range=n_range, max_shift_px=max_shift, kind=kind)
        model = synthetic_blur(reference[None], calibration)[0]
        feature = _feature(calibration, scene, line.size)
        misfits[kind] = float(np.sqrt(np.mean((line[feature] - model[feature]) ** 2)))
    coil = lens.coil
    current_a = lens.driver.supply_v * np.asarray(result.drive_duty, dtype=float) / lens.driver.full_scale_duty \
        / coil.resistance_ohm
    energy_j = float(np.max(np.sum(current_a ** 2 * coil.resistance_ohm * units.TICK_S, axis=0)))
    return {"sampled_dn": misfits["sampled"], "pixel_integrated_dn": misfits["pixel_integrated"],
            "tracking_rms_positions": result.rms_tracking_error_positions["x"],
            "ringing_rms_positions": float(np.sqrt(np.mean(ringing ** 2))), "coil_energy_j": energy_j}


def _cases(quick):
    """(label, variant, resonance gain) of every case run."""
    names = ("default", "psd_nonlinearity_3x") if quick else tuple(VARIANTS)
    cases = [(VARIANTS[name][0], name, 0.0) for name in names]
    gains = RESONANCE_GAINS[-1:] if quick else RESONANCE_GAINS
    cases += [(f"mount resonance {RESONANCE_HZ:g} Hz, zeta {RESONANCE_DAMPING:g}, gain {gain:g}", "default", gain)
              for gain in gains]
    return cases


def run(context):
    """Vary each mechanism, measure the image-domain RMSE against d, compare its growth with the paper's."""
    result = ExperimentResult("mechanisms", TITLE)
    d_values = (500, 1500, 2500) if context.quick else tuple(_PAPER_D)
    cases = _cases(context.quick)
    tasks = [{"variant": variant, "resonance_gain": gain, "displacement_positions": float(d),
              "optics": context.optics.to_dict()} for _, variant, gain in cases for d in d_values]
    outputs = context.map(mechanism_task, tasks, description="mechanisms")
    by_case = {}
    for task, output in zip(tasks, outputs):
        by_case.setdefault((task["variant"], task["resonance_gain"]), {})[int(task["displacement_positions"])] = output
    rows, best = [], None
    for label, variant, gain in cases:
        cell = by_case[(variant, gain)]
        sampled = [cell[d]["sampled_dn"] for d in d_values]
        integrated = [cell[d]["pixel_integrated_dn"] for d in d_values]
        ratio_sampled, ratio_integrated = sampled[-1] / sampled[0], integrated[-1] / integrated[0]
        rows.append((label, *sampled, ratio_sampled, ratio_integrated, cell[d_values[-1]]["tracking_rms_positions"],
                     cell[d_values[-1]]["ringing_rms_positions"]))
        if best is None or abs(ratio_sampled - PAPER_RATIO) < abs(best[1] - PAPER_RATIO):
            best = (label, ratio_sampled)
    low, high = PAPER_RATIO * (1 - RATIO_TOLERANCE), PAPER_RATIO * (1 + RATIO_TOLERANCE)
    result.compare(f"image-domain RMSE at d = {d_values[-1]} over d = {d_values[0]} (the paper's metric, eq. 2's "
                   f"sampled 1/sqrt fit, noise-free; closest of the {len(cases)} mechanism variants: {best[0]})",
                   PAPER_RATIO, best[1], f"within {RATIO_TOLERANCE:.0%} ({low:.2f}-{high:.2f})",
                   low <= best[1] <= high, basis="prediction",
                   why="no mechanism's strength was set from Table 1's image-domain column")
    integrated_best = min(rows, key=lambda row: abs(row[len(d_values) + 2] - PAPER_RATIO))
    energy_j = max(by_case[("default", 0.0)][d]["coil_energy_j"] for d in d_values)
    heat_capacity = COIL_COPPER_KG * COPPER_SPECIFIC_HEAT_J_PER_KG_K
    rise_k = energy_j / heat_capacity
    result.tables.append(Table(
        f"Noise-free image-domain RMSE (DN) of the Table 1 bar against d, one mechanism varied at a time (N_s = "
        f"{_D_COLUMN_NS}, {_EXPOSURE_S * 1e3:g} ms, one HIL run a cell); paper ratio {PAPER_RATIO:.2f}",
        ("mechanism", *(f"d = {d}, eq. 2" for d in d_values), f"ratio {d_values[-1]}/{d_values[0]}, eq. 2",
         f"ratio {d_values[-1]}/{d_values[0]}, pixel-integrated", f"tracking rms at d = {d_values[-1]} (positions)",
         f"resonance image shift rms at d = {d_values[-1]} (positions)"), tuple(rows)))
    reproduced = low <= best[1] <= high
    integrated_ratio = integrated_best[len(d_values) + 2]
    integrated_ratios = [row[len(d_values) + 2] for row in rows]
    default_row = rows[[variant for _, variant, _ in cases].index("default")]
    result.summary += [
        "The paper's image-domain metric is the misfit of the sampled 1/sqrt model (eq. 2) to the captured bar. "
        f"With the lens model's defaults it is {default_row[1]:.3g} DN at d = {d_values[0]} and "
        f"{default_row[len(d_values)]:.3g} DN at d = {d_values[-1]} (ratio {default_row[len(d_values) + 1]:.2f}): "
        "eq. 2's vertex (the sampled model gives the vertex pixel twice the parabola's dwell there) is a share of "
        "about 1/(2 sqrt N) of the kernel on a bar whose blurred height falls as N^-1/2, so that misfit falls with "
        f"d whatever the lens does. For the ratio to reach the paper's {PAPER_RATIO:.2f}, a mechanism would have to "
        f"add about {math.sqrt(max(0.0, (PAPER_RATIO * default_row[1]) ** 2 - default_row[len(d_values)] ** 2)):.3g} "
        f"DN at d = {d_values[-1]} (in quadrature), the same in every capture, while the position-domain RMSE "
        "stays about one position.",
        f"Measured ratios (d = {d_values[-1]} over {d_values[0]}), eq. 2 model: closest {best[1]:.2f} ({best[0]}); "
        + ("so that mechanism reproduces the paper's trend of its own metric. " if reproduced else
           f"none of the {len(cases)} variants comes within {RATIO_TOLERANCE:.0%} of the paper's rate, so no "
           "plausible mechanism tried here makes the paper's metric grow with d as the paper's does, and none is "
           "made a new default. ")
        + "With the pixel-integrated model, which takes eq. 2's vertex misfit out, the ratio lies between "
          f"{min(integrated_ratios):.2f} and {max(integrated_ratios):.2f} over the variants (defaults "
          f"{default_row[len(d_values) + 2]:.2f}; closest to the paper {integrated_ratio:.2f}, "
          f"{integrated_best[0]}): what remains of the misfit (the segmented path, the lens's tracking) grows with "
          "d for every variant, but one run a cell does not rank the mechanisms; the spread is of the order of "
          "the run-to-run variation.",
        f"Coil heating: the larger axis dissipates at most {energy_j * 1e3:.3g} mJ over a run (I = V duty / R from "
        f"the simulated drive); into {COIL_COPPER_KG * 1e3:g} g of copper ({heat_capacity:.3g} J/K) without any "
        f"cooling that is a rise of {rise_k:.3g} K, which raises the coil's resistance by "
        f"{COPPER_ALPHA_PER_K * rise_k:.2%}; the variant 10 K warmer (+3.9 %) is in the table.",
        f"The mount resonance ({RESONANCE_HZ:g} Hz, zeta {RESONANCE_DAMPING:g}) is a what-if, not in the lens model: "
        "the image is moved by the mode's response to the element's acceleration, which the PSD does not see. It "
        "rings after each velocity step, in proportion to the step, so it grows with d; the table gives its image "
        "shift beside the tracking error for scale.",
    ]
    result.settings = {"d_values": list(d_values), "n_segments": _D_COLUMN_NS, "exposure_s": _EXPOSURE_S,
                       "variants": {name: VARIANTS[name][1] for name in VARIANTS},
                       "resonance": {"frequency_hz": RESONANCE_HZ, "damping": RESONANCE_DAMPING,
                                     "gains": list(RESONANCE_GAINS)},
                       "coil_heating": {"energy_j": energy_j, "rise_k": rise_k}}
    return result
