"""The main job: design, simulate the lens with the firmware in the loop, capture, calibrate and deblur, and report.

One call of :func:`run_demo` runs the paper's chain on a built-in scene (a head moving across a textured
background with static white bars, as in Fig. 7):

1. design a parabolic program (d = 1000 positions, N_s = 20, T = 300 ms by default) and a stationary hold;
2. run both through the firmware-in-the-loop lens simulation (or the ideal path);
3. capture a static pair (reference through the stationary lens, motion-invariant through the parabola);
4. calibrate the PSF length N and the global shift from that pair (the paper's procedure, shift automatic);
5. capture the moving head through the stationary lens (ordinary motion blur) and through the parabola;
6. deblur the motion-invariant captures with the calibrated PSF (Richardson-Lucy);
7. write images, plots, ``summary.json`` and an HTML report.
"""

from __future__ import annotations

import html
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lensmotion import designers, units
from lensmotion.atomic import write_text_atomic

__all__ = ["DemoConfig", "run_demo", "psnr_db"]


@dataclass(frozen=True)
class DemoConfig:
    """Settings of the demo.

    Parameters
    ----------
    shape : tuple of int
        (rows, cols) of the simulated sensor crop (default half the KAI-16000 in each direction).
    exposure_s : float
        Exposure T (s).
    displacement_positions : float
        Parabola displacement d (positions).
    n_segments : int
        Segments N_s.
    head_velocity_m_per_s : float
        Speed of the moving head (m/s, along +x).
    path_source : {'hil', 'ideal'}
        Lens path: firmware-in-the-loop simulation or the ideal commanded path.
    iterations : int
        Richardson-Lucy iterations.
    seed : int
        Seed of every random draw (lens simulation, sensor noise).
    optics : Optics
        Lens-to-image geometry.
    """

    shape: tuple = (units.SENSOR_HEIGHT_PX // 2, units.SENSOR_WIDTH_PX // 2)
    exposure_s: float = 0.3
    displacement_positions: float = 1000.0
    n_segments: int = 20
    head_velocity_m_per_s: float = 0.3
    path_source: str = "hil"
    iterations: int = 40
    seed: int = 2011
    optics: units.Optics = field(default_factory=units.Optics)

    def __post_init__(self):
        if self.path_source not in ("hil", "ideal"):
            raise ValueError(f"path_source must be 'hil' or 'ideal', got {self.path_source!r}")
        if len(self.shape) != 2 or min(self.shape) < 64:
            raise ValueError(f"shape must be (rows, cols) of at least 64 x 64, got {self.shape!r}")
        if not (isinstance(self.iterations, int) and self.iterations >= 1):
            raise ValueError(f"iterations must be a positive integer, got {self.iterations!r}")

    def to_dict(self):
        """JSON-ready form."""
        return {"shape": list(self.shape), "exposure_s": self.exposure_s,
                "displacement_positions": self.displacement_positions, "n_segments": self.n_segments,
                "head_velocity_m_per_s": self.head_velocity_m_per_s, "path_source": self.path_source,
                "iterations": self.iterations, "seed": self.seed, "optics": self.optics.to_dict()}


def psnr_db(estimate, truth, mask, *, data_range=1.0):
    """Peak signal-to-noise ratio (``skimage.metrics.peak_signal_noise_ratio``) over the pixels where ``mask`` is True.

    Parameters
    ----------
    estimate, truth : ndarray, shape (rows, cols)
        Images in the same linear units.
    mask : ndarray of bool, shape (rows, cols)
        The pixels compared.
    data_range : float, optional
        Peak value (default 1: radiance relative to full scale).

    Returns
    -------
    float
        PSNR in dB.
    """
    from skimage.metrics import peak_signal_noise_ratio

    if not np.any(mask):
        raise ValueError("the PSNR region is empty: use a larger image (the moving object and the PSF margin cover it)")
    return float(peak_signal_noise_ratio(np.asarray(truth, dtype=np.float64)[mask],
                                         np.asarray(estimate, dtype=np.float64)[mask], data_range=data_range))


def _static_mask(scene, kernels, margin_px):
    """Pixels untouched by any moving layer's blurred footprint and at least ``margin_px`` from the edges.

    ``kernels`` maps each layer's name to its :class:`~lensmotion.psf.PathPSF`.
    """
    mask = np.ones(scene.shape, dtype=bool)
    for layer in scene.layers:
        bbox = layer.bounding_box
        if bbox is None:
            continue
        grow = max(kernels[layer.name].kernel.shape) + 2
        top, bottom, left, right = bbox
        mask[max(0, top - grow):bottom + grow, max(0, left - grow):right + grow] = False
    mask[:margin_px] = mask[-margin_px:] = False
    mask[:, :margin_px] = mask[:, -margin_px:] = False
    return mask


def run_demo(out_dir, config=None, *, progress=True):
    """Run the whole chain and write its outputs into ``out_dir``.

    Parameters
    ----------
    out_dir : str or os.PathLike
        Output folder (created if missing). Files: ``summary.json``, ``report.html``, 16-bit TIFF captures
        and float32 TIFF restorations with JSON sidecars, PNG previews and plots.
    config : DemoConfig, optional
        Settings (default ``DemoConfig()``).
    progress : bool, optional
        Show a progress bar on stderr.

    Returns
    -------
    dict
        The summary also written to ``summary.json``.
    """
    from tqdm import tqdm

    from lensmotion import capture as capture_module
    from lensmotion import image_io, invariance, plots, restoration, scenes
    from lensmotion.calibrate import fit_sqrt_psf

    from lensmotion.psf import program_psf

    config = config or DemoConfig()
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} exists and is not a folder")
    started = time.perf_counter()
    steps = ["design", "lens simulation", "static pair", "calibration", "moving captures", "deblurring",
             "figures and report"]
    bar = tqdm(total=len(steps), desc="demo", unit="step", disable=not progress)

    def advance(label):
        bar.set_postfix_str(label)
        bar.update()

    bar.set_postfix_str(steps[0])
    program = designers.parabolic(config.exposure_s, config.displacement_positions, config.n_segments)
    reference_program = designers.hold(config.exposure_s)
    design = invariance.summarize_program(program, optics=config.optics)
    head_velocity_px_per_s = float(config.optics.object_velocity_to_px_per_s(config.head_velocity_m_per_s))
    moving_scene = scenes.head_scene(config.shape, velocity_px_per_s=(head_velocity_px_per_s, 0.0))
    margin_px = int(round(design.psf_length_px)) + 16
    ideal_head_kernel = program_psf(program, (head_velocity_px_per_s, 0.0), optics=config.optics)
    if not np.any(_static_mask(moving_scene, {"head": ideal_head_kernel}, margin_px)):
        grow = max(ideal_head_kernel.kernel.shape) + 2
        head_box = moving_scene.layers[0].bounding_box
        raise ValueError(f"shape {config.shape[0]}x{config.shape[1]} leaves no static background to measure: the head "
                         f"({head_box[3] - head_box[2]} px wide, blurred over {grow} px) and {margin_px} px margins "
                         "cover the whole frame; use a larger --shape (the default 1624,2436 works)")
    advance(steps[1])

    if config.path_source == "hil":
        from lensmotion import hil

        simulation = hil.simulate_program(program, seed=config.seed)
        motion_path = capture_module.lens_path_from_hil(simulation, program)
        reference_path = capture_module.lens_path_from_hil(hil.simulate_program(reference_program, seed=config.seed + 1),
                                                           reference_program)
    else:
        motion_path = capture_module.lens_path_from_program(program, path_source="ideal")
        reference_path = capture_module.lens_path_from_program(reference_program, path_source="ideal")
    hil_summary = motion_path.info.get("hil")
    advance(steps[2])

    static_scene = scenes.head_scene(config.shape, velocity_px_per_s=(0.0, 0.0))
    rng = np.random.default_rng(config.seed)
    reference = capture_module.capture(static_scene, reference_path, optics=config.optics, rng=rng)
    static_capture = capture_module.capture(static_scene, motion_path, optics=config.optics, rng=rng)
    advance(steps[3])

    true_kernel = static_capture.kernels["background"]
    true_length_px = float(true_kernel.kernel.shape[1] - 1)
    reference_radiance = reference.to_radiance()
    static_radiance = static_capture.to_radiance()
    calibration = fit_sqrt_psf(reference_radiance, static_radiance, axis="x")
    calibrated_psf = calibration.to_psf()
    advance(steps[4])

    conventional = capture_module.capture(moving_scene, reference_path, optics=config.optics, rng=rng)
    moving_capture = capture_module.capture(moving_scene, motion_path, optics=config.optics, rng=rng)
    advance(steps[5])

    kernel = calibrated_psf.centred().astype(np.float32)
    deblurred_static = restoration.richardson_lucy(static_radiance, kernel, config.iterations)
    moving_radiance = moving_capture.to_radiance()
    deblurred_moving = restoration.richardson_lucy(moving_radiance, kernel, config.iterations)
    advance(steps[6])

    sharp_static = static_scene.composite()
    margin_px = int(round(true_length_px)) + 8
    static_mask = np.zeros(config.shape, dtype=bool)
    static_mask[margin_px:-margin_px, margin_px:-margin_px] = True
    moving_mask = _static_mask(moving_scene, moving_capture.kernels, margin_px)
    moving_kernel = moving_capture.kernels["head"]
    head_invariance_l1 = invariance.invariance_distance(moving_kernel, true_kernel)
    summary = {
        "config": config.to_dict(),
        "design": design.to_dict(),
        "true_psf_length_px": true_length_px,
        "designed_psf_length_px": design.psf_length_px,
        "fitted_psf_length_px": int(calibration.n_px),
        "fitted_shift_px": list(calibration.shift_px),
        "true_shift_px": [float(-true_kernel.origin_rc[1]), 0.0],
        "calibration_r_squared": calibration.r_squared,
        "calibration_rms_residual": calibration.rms_residual,
        "head_velocity_px_per_s": head_velocity_px_per_s,
        "head_inside_invariance_range": bool(design.invariant_velocity_range_px_per_s[0] <= head_velocity_px_per_s
                                             <= design.invariant_velocity_range_px_per_s[1]),
        "head_psf_l1_from_static": head_invariance_l1,
        "psnr_capture_db": psnr_db(moving_radiance, moving_scene.background, moving_mask),
        "psnr_deblurred_db": psnr_db(deblurred_moving, moving_scene.background, moving_mask),
        "psnr_static_capture_db": psnr_db(static_radiance, sharp_static, static_mask),
        "psnr_static_deblurred_db": psnr_db(deblurred_static, sharp_static, static_mask),
        "psnr_region": "static background of the moving-head capture, away from the head's blurred footprint "
                       f"and {margin_px} px from the edges; radiance units, data range 1",
        "lens_simulation": hil_summary,
        "elapsed_s": None,
    }

    out.mkdir(parents=True, exist_ok=True)
    program.save(out / "program.json")
    plots.save_figure(plots.design_figure(program, optics=config.optics), out / "design.png")
    if config.path_source == "hil":
        simulation.plot(out / "lens-simulation.png")
    metadata = {"demo": config.to_dict(), "calibration": calibration.to_dict() | {"kernel": None}}
    images = {
        "sharp-scene": (moving_scene.composite(), "float"),
        "reference-static-lens": (reference.dn, "dn"),
        "static-motion-invariant": (static_capture.dn, "dn"),
        "moving-static-lens": (conventional.dn, "dn"),
        "moving-motion-invariant": (moving_capture.dn, "dn"),
        "moving-motion-invariant-deblurred": (deblurred_moving, "float"),
        "static-motion-invariant-deblurred": (deblurred_static, "float"),
    }
    white = float(np.percentile(reference_radiance, 99.5))
    previews = {}
    for name, (image, kind) in images.items():
        if kind == "dn":
            image_io.write_image(out / f"{name}.tif", image, metadata=metadata)
            preview = reference.to_radiance(image)
        else:
            image_io.write_image(out / f"{name}.tif", np.asarray(image, dtype=np.float32), metadata=metadata)
            preview = image
        previews[name] = plots.display_image(preview, white=white)
        image_io.write_image(out / f"{name}.png", previews[name])
    overview = {"sharp scene (head moving at %.0f px/s)" % head_velocity_px_per_s: previews["sharp-scene"],
                "stationary lens: ordinary motion blur": previews["moving-static-lens"],
                "parabolic lens motion: one PSF for head and background": previews["moving-motion-invariant"],
                f"deblurred with the calibrated PSF (N = {calibration.n_px})":
                    previews["moving-motion-invariant-deblurred"]}
    plots.save_figure(plots.image_grid_figure(overview), out / "overview.png")
    plots.save_figure(plots.scanline_figure(
        {"stationary lens": reference_radiance, "parabolic motion": static_radiance,
         "stationary, blurred with the fitted PSF": capture_module.apply_psf(reference_radiance, calibrated_psf)},
        row=_bar_row(static_scene), title=f"Scan line through a bar (fitted N = {calibration.n_px})"),
        out / "scanline.png")
    kernels = {"true static PSF (simulated lens path)": true_kernel,
               f"PSF on the moving head ({head_velocity_px_per_s:.0f} px/s)": moving_kernel,
               f"calibrated 1/sqrt PSF, N = {calibration.n_px}": calibrated_psf}
    plots.save_figure(plots.psf_figure(kernels), out / "psf.png")
    plots.save_figure(plots.mtf_figure(kernels), out / "mtf.png")
    summary["elapsed_s"] = time.perf_counter() - started
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=2, default=_json_default) + "\n")
    write_text_atomic(out / "report.html", _report_html(summary, list(images), out))
    bar.update()
    bar.close()
    return summary


def _bar_row(scene):
    """A row through the top calibration bars of the head scene."""
    size = scene.metadata.get("bar_size_rc", [max(4, scene.shape[0] // 6), 0])
    return int(max(2, scene.shape[0] // 20) + size[0] // 2)


def _json_default(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _report_html(summary, image_names, out):
    """A self-contained HTML page (images referenced beside it) explaining what the demo did and found."""
    design = summary["design"]
    config = summary["config"]
    low, high = design["invariant_velocity_range_px_per_s"]
    rows = [
        ("Exposure T", f"{config['exposure_s'] * 1e3:.0f} ms"),
        ("Displacement d / segments N_s", f"{config['displacement_positions']:g} positions / {config['n_segments']}"),
        ("v_max (eq. 3)", f"{design['v_max_positions_per_s']:.0f} positions/s = {design['v_max_px_per_s']:.0f} px/s"
                          f" = {design['v_max_m_per_s']:.3f} m/s"),
        ("Invariance range", f"[{low:.0f}, {high:.0f}] px/s"),
        ("Lens path", config["path_source"]),
        ("Designed PSF length g d", f"{summary['designed_psf_length_px']:.1f} px"),
        ("True PSF length (simulated path)", f"{summary['true_psf_length_px']:.1f} px"),
        ("Fitted PSF length N", f"{summary['fitted_psf_length_px']} px (R^2 = {summary['calibration_r_squared']:.4f})"),
        ("Fitted global shift", f"{summary['fitted_shift_px'][0]:.2f} px (true vertex at "
                                f"{summary['true_shift_px'][0]:.2f} px)"),
        ("Head velocity", f"{summary['head_velocity_px_per_s']:.0f} px/s "
                          f"({'inside' if summary['head_inside_invariance_range'] else 'outside'} the range); "
                          f"L1 distance of its PSF from the static PSF {summary['head_psf_l1_from_static']:.3f}"),
        ("PSNR, motion-invariant capture", f"{summary['psnr_capture_db']:.2f} dB"),
        ("PSNR, deblurred", f"{summary['psnr_deblurred_db']:.2f} dB"),
    ]
    table = "\n".join(f"<tr><th>{html.escape(a)}</th><td>{html.escape(b)}</td></tr>" for a, b in rows)
    captions = {
        "sharp-scene": "The sharp scene at the start of the exposure.",
        "reference-static-lens": "Static scene, stationary lens: the calibration reference.",
        "static-motion-invariant": "Static scene through parabolic lens motion: every point blurred by the same 1/sqrt PSF.",
        "moving-static-lens": "Moving head, stationary lens: ordinary motion blur that depends on velocity.",
        "moving-motion-invariant": "Moving head through parabolic lens motion: head and background share one PSF.",
        "moving-motion-invariant-deblurred": "The capture above, deblurred with the calibrated PSF (Richardson-Lucy).",
        "static-motion-invariant-deblurred": "The static motion-invariant capture, deblurred.",
    }
    figures = "\n".join(
        f'<figure><img src="{name}.png" alt="{html.escape(captions[name])}"><figcaption>{html.escape(captions[name])}'
        f' (<a href="{name}.tif">16-bit/float TIFF</a>)</figcaption></figure>' for name in image_names)
    plots_html = "\n".join(
        f'<figure><img src="{name}.png" alt="{alt}"><figcaption>{alt}</figcaption></figure>'
        for name, alt in (("overview", "Overview: the moving head through a stationary lens and through lens motion, deblurred."),
                          ("design", "The lens program: path, PSFs at several velocities, MTFs."),
                          ("lens-simulation", "Firmware-in-the-loop lens simulation: commanded vs true path."),
                          ("scanline", "Scan line through a bar (cf. the paper's Fig. 6)."),
                          ("psf", "True, moving-object and calibrated PSFs."),
                          ("mtf", "Their MTFs: no zeros, so deconvolution is stable; contrast falls as 1/sqrt(f)."))
        if (out / f"{name}.png").is_file())
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>lensmotion demo</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em}}
table{{border-collapse:collapse}}th,td{{border:1px solid #ccc;padding:4px 8px;text-align:left}}
figure{{display:inline-block;width:48%;margin:0.5%}}img{{width:100%}}figcaption{{font-size:90%}}</style></head>
<body><h1>lensmotion demo: motion invariance from lens motion</h1>
<p>A parabolic program drove the simulated image-stabiliser element (the firmware's C code in the loop with a
physical model of the lens). A static scene captured through a stationary lens and through the parabola
calibrated the PSF (its length N and the global shift, fitted automatically); a head moving at
{summary['head_velocity_px_per_s']:.0f} px/s was then captured and deblurred with that one PSF, without
estimating its motion.</p>
<table>{table}</table>
<h2>Reading the numbers</h2>
<ul>
<li><b>Invariance.</b> A scene point is inside the invariance range when its motion relative to the moving lens
comes to rest during the exposure; its PSF then keeps the static 1/sqrt vertex. The L1 distance of the head's PSF
from the static one (after the best shift) is |v|/v_max for an ideal parabola: it measures how much light the
motion moves into the kernel's tail, not whether the vertex is kept.</li>
<li><b>Calibration.</b> N and the global shift (which the paper removed by hand) are fitted to the static pair;
the true values come from the simulated lens path.</li>
<li><b>PSNR.</b> {html.escape(summary['psnr_region'])}; against the sharp scene.</li>
</ul>
<h2>Images</h2>{figures}
<h2>Plots</h2>{plots_html}
<p>All numbers are in <code>summary.json</code>; every TIFF has a JSON sidecar with the parameters that made it.</p>
</body></html>
"""
