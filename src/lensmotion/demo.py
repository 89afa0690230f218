"""The main job: design, simulate the lens with the firmware in the loop, capture, calibrate and deblur, and report.

One call of :func:`run_demo` runs the paper's chain on a built-in scene (a head moving across a textured
background with static white bars, as in Fig. 7):

1. design a parabolic program (d = 1000 positions, N_s = 20, T = 300 ms by default) and a stationary hold;
2. run both through the firmware-in-the-loop lens simulation (or the ideal path);
3. capture a static pair (reference through the stationary lens, motion-invariant through the parabola);
4. calibrate the PSF length N and the global shift from that pair (the paper's procedure, shift automatic);
5. capture the moving head through the stationary lens (ordinary motion blur) and through the parabola;
6. deblur the motion-invariant captures with the calibrated PSF (Richardson-Lucy);
7. write images, zoomed before/after crops, plots, ``summary.json`` and an HTML report (``report.html``, a
   self-contained folder with relative links, readable on any screen width).
"""

from __future__ import annotations

import html
import json
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lensmotion import designers, units
from lensmotion.atomic import staged_folder, write_text_atomic

__all__ = ["DemoConfig", "run_demo", "psnr_db"]


#: Display exponent of the 8-bit previews and crops.
DISPLAY_GAMMA = 1 / 2.2
#: Width of the head crop window as a fraction of the head's width, and the crops' target size (px).
HEAD_CROP_FRACTION = 0.27
CROP_TARGET_PX = 560
#: Centre of the head crop (an eye) relative to the head's centre, as fractions of its (rows, cols).
HEAD_CROP_OFFSET_RC = (-0.03, 0.125)
#: The images of each zoomed crop, in the order shown: (full-frame name, title).
CROP_IMAGES = (("moving-static-lens", "stationary lens"), ("moving-motion-invariant", "moving lens (parabola)"),
               ("moving-motion-invariant-deblurred", "moving lens, deblurred"), ("reference", "sharp reference"))
REFERENCE_SOURCES = {"head": "the sharp scene with the head moved by {shift_px} px along x, where the "
                                "deblurred image shows it",
                     "bar": "sharp-scene.tif"}
CROP_REGION_TITLES = {"head": "The moving head (an eye)", "bar": "A static white bar on the wall"}
CROP_REGION_NOTES = {
    "head":
        "Through the stationary lens the head is smeared along its motion; with the moving lens it gets the "
        "wall's blur, which deblurring removes. Deblurred, the head appears {shift_px} px right of where it "
        "started: its blur, like the wall's, has its sharp peak at the moment the moving lens kept pace with it, "
        "and that is where the lens imaged it then. The window follows it there, and so does the reference.",
    "bar":
        "The stationary lens keeps the still bar sharp; the moving lens blurs it like everything else, and "
        "deblurring brings it back (near the frame edge, where deblurring has less to work with).",
}
#: The full frames of the report, in two groups: (heading, image names).
FRAME_GROUPS = (("The moving head", ("sharp-scene", "moving-static-lens", "moving-motion-invariant",
                                     "moving-motion-invariant-deblurred")),
                ("The still scene: calibration pair and its deblurred capture",
                 ("reference-static-lens", "static-motion-invariant", "static-motion-invariant-deblurred")))
IMAGE_CAPTIONS = {
    "sharp-scene": "The sharp scene at the start of the exposure: a head in front of a brick wall with four white "
                   "bars.",
    "reference-static-lens": "Still scene, stationary lens: the reference for the calibration.",
    "static-motion-invariant": "Still scene, moving lens: every point gets the same blur, whose length and shift the "
                               "calibration measures against the reference.",
    "moving-static-lens": "Moving head, stationary lens: the wall is sharp, the head smeared (ordinary motion blur, "
                          "different for every speed).",
    "moving-motion-invariant": "Moving head, moving lens: head and wall share one blur.",
    "moving-motion-invariant-deblurred": "That capture deblurred with the calibrated blur.",
    "static-motion-invariant-deblurred": "The still-scene capture deblurred with the calibrated blur.",
}
OVERVIEW_ALT = ("Four panels: the sharp scene; the moving head smeared through a stationary lens; head and wall "
                "equally blurred through the moving lens; and that image deblurred.")
OVERVIEW_CAPTION = ("Top left: the sharp scene. Top right: a stationary lens keeps the wall sharp but smears the "
                    "moving head. Bottom left: with the lens sweeping along the parabola, head and wall get the same "
                    "blur. Bottom right: that capture deblurred with the one calibrated blur; head and wall are sharp "
                    "again.")
PLOT_CAPTIONS = (
    ("design", "Three plots of the lens program: lens position against time, blur profiles at several speeds, and "
               "their contrast against spatial frequency.",
     "<b>The lens program.</b> Left: lens position against time (grey: the exposure). Middle: the blur (PSF) of "
     "objects at several speeds, as fractions of v<sub>max</sub>; up to v<sub>max</sub> they share the same sharp "
     "peak. Right: how much contrast each blur keeps at each spatial frequency (MTF)."),
    ("lens-simulation", "Commanded and simulated lens path, tracking error and coil drive against time.",
     "<b>The lens, simulated with the firmware in the loop.</b> Commanded against true path on each axis, the "
     "tracking error, and the drive of the voice coil."),
    ("scanline", "Brightness along one row through a white bar in three images.",
     "<b>One row through a white bar</b> (cf. the paper's Fig. 6): stationary lens, moving lens, and the "
     "stationary-lens image blurred with the fitted blur, which matches the moving-lens one."),
    ("psf", "Blur profiles against displacement on a log scale.",
     "<b>The blurs (PSFs):</b> the wall's (from the lens path the captures used), the moving head's, and the "
     "calibrated 1/&radic; model, each at its true offset. Within the invariance range the head's blur keeps the "
     "same sharp peak; its faint tail differs."),
    ("mtf", "Contrast kept against spatial frequency for the three blurs.",
     "<b>Their MTFs:</b> the contrast each blur keeps at each spatial frequency. None falls to zero, so no detail "
     "is lost for good and deblurring is stable; contrast falls off roughly as 1/&radic;f."),
)
#: Terms the page uses, in plain words.
GLOSSARY = (
    ("PSF (blur)", "Point spread function: the small streak a single bright point becomes in the image; the blur of "
                   "the whole image is every point spread that way."),
    ("1/&radic; blur", "The PSF of parabolic lens motion: bright at one end (the vertex, where the lens moved with "
                       "the object) and fading as one over the square root of the distance."),
    ("N", "Length of the blur in pixels, fitted from the calibration pair."),
    ("d, lens position", "Full travel of the lens; lens positions are the controller's position units, "
                         "each shifting the image by a fixed number of pixels."),
    ("N<sub>s</sub>", "Number of constant-speed segments the controller uses to approximate the parabola."),
    ("v<sub>max</sub>", "The fastest object speed the lens motion covers; slower objects get the same blur."),
    ("Firmware in the loop", "A simulation in which the controller's own C code runs against a physical model of "
                             "the lens, tick by tick, instead of assuming the lens follows commands perfectly."),
    ("PSNR", "Peak signal-to-noise ratio, in decibels (dB): 10 log10(1 / mean squared error) against the sharp "
             "scene, with 1 the sensor's full scale. Higher is better; +6 dB halves the typical (root-mean-square) "
             "error."),
    ("L1 distance", "The summed absolute difference of two PSFs (each summing to 1) after the best shift: 0 for "
                    "identical, 2 for non-overlapping."),
    ("MTF", "Modulation transfer function: the fraction of contrast a blur keeps at each spatial frequency."),
    ("Richardson-Lucy", "The iterative deblurring method used here."),
    ("px, px/s", "Sensor pixels, and image speed in pixels per second."),
)
REPORT_CSS = """
:root{color-scheme:light;--ink:#1f2328;--muted:#57606a;--line:#d0d7de;--accent:#0b5cad}
*{box-sizing:border-box}
body{margin:0 auto;max-width:1200px;padding:1rem clamp(0.75rem,3vw,2rem) 3rem;font:16px/1.55 system-ui,-apple-system,
"Segoe UI",Roboto,"DejaVu Sans",sans-serif;color:var(--ink);background:#fff}
h1{font-size:clamp(1.5rem,3.5vw,2.2rem);line-height:1.2;margin:0.5rem 0}
h2{margin-top:2.5rem;border-bottom:1px solid var(--line);padding-bottom:0.25rem}
h3{margin-bottom:0.25rem}
a{color:var(--accent)}
.lead{font-size:1.08rem;max-width:75ch}
.result{font-size:1.15rem;font-weight:600;padding:0.6rem 0.9rem;border-left:4px solid var(--accent);
background:#f3f7fb;max-width:75ch}
nav{margin:1rem 0;color:var(--muted)}
figure{margin:0}
img{display:block;max-width:100%;height:auto;background:#eee}
figcaption{font-size:0.9rem;color:var(--muted);margin-top:0.35rem}
.grid{display:grid;gap:1rem;align-items:start}
.frames{grid-template-columns:repeat(auto-fit,minmax(min(100%,250px),1fr))}
.frames img{width:100%}
.crops{grid-template-columns:repeat(auto-fit,minmax(min(100%,250px),1fr))}
.crops img{width:100%;image-rendering:pixelated}
.plot{margin:1.25rem 0}
.plot img{margin:0 auto}
.note{color:var(--muted);max-width:90ch}
.table{overflow-x:auto}
table{border-collapse:collapse;width:100%}
th,td{border-bottom:1px solid var(--line);padding:0.45rem 0.6rem;text-align:left;vertical-align:top}
tbody th{font-weight:600;width:22%}
td:nth-child(2){white-space:nowrap}
td:nth-child(3){color:var(--muted)}
dl{display:grid;grid-template-columns:minmax(8rem,max-content) 1fr;gap:0.35rem 1.25rem}
dt{font-weight:600}
dd{margin:0}
@media (max-width:640px){td:nth-child(2){white-space:normal}dl{grid-template-columns:1fr}dd{margin-bottom:0.5rem}}
footer{margin-top:3rem;color:var(--muted);font-size:0.9rem}
"""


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

        simulation = hil.simulate_program(program, rng=config.seed)
        motion_path = capture_module.lens_path_from_hil(simulation, program)
        reference_path = capture_module.lens_path_from_hil(hil.simulate_program(reference_program, rng=config.seed + 1),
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

    with staged_folder(out) as stage:  # files move into out together, or not at all
        folder = stage.path
        program.save(folder / "program.json")
        plots.save_figure(plots.design_figure(program, optics=config.optics), folder / "design.png")
        if config.path_source == "hil":
            simulation.plot(folder / "lens-simulation.png")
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
        display = {"white_radiance": white, "gamma": DISPLAY_GAMMA,
                   "mapping": "8-bit display preview: radiance / white_radiance clipped to [0, 1], raised to gamma, "
                              "times 255; not linear data (use the TIFF)"}
        previews = {}
        linear = {}
        for name, (image, kind) in images.items():
            if kind == "dn":
                image_io.write_image(folder / f"{name}.tif", image, metadata=metadata)
                linear[name] = reference.to_radiance(image)
            else:
                image_io.write_image(folder / f"{name}.tif", np.asarray(image, dtype=np.float32), metadata=metadata)
                linear[name] = image
            previews[name] = plots.display_image(linear[name], white=white, gamma=DISPLAY_GAMMA)
            image_io.write_image(folder / f"{name}.png", previews[name],
                                 metadata=metadata | {"preview": {"of": f"{name}.tif", "shows": IMAGE_CAPTIONS[name],
                                                                  "display": display}})
        head_shift_px = int(round(_vertex_offset_px(moving_kernel) - _vertex_offset_px(calibrated_psf)))
        head_centre_rc = moving_scene.metadata["head_centre_rc"]
        shifted_head_scene = scenes.head_scene(config.shape, velocity_px_per_s=(0.0, 0.0),
                                               head_centre_rc=(head_centre_rc[0], head_centre_rc[1] + head_shift_px))
        references = {"head": shifted_head_scene.composite(), "bar": moving_scene.composite()}
        crops = _write_crops(folder, moving_scene, linear, references, head_shift_px=head_shift_px, white=white,
                             display=display, metadata=metadata)
        summary["head_shift_in_deblurred_px"] = head_shift_px
        summary["crops"] = crops
        overview = {f"sharp scene: the head moves right at {config.head_velocity_m_per_s:g} m/s "
                    f"({head_velocity_px_per_s:.0f} px/s)": previews["sharp-scene"],
                    "stationary lens: the moving head is smeared": previews["moving-static-lens"],
                    "lens swept along a parabola: one blur for head and wall": previews["moving-motion-invariant"],
                    f"deblurred with the one calibrated blur ({calibration.n_px} px long)":
                        previews["moving-motion-invariant-deblurred"]}
        plots.save_figure(plots.image_grid_figure(overview), folder / "overview.png")
        plots.save_figure(plots.scanline_figure(
            {"stationary lens": reference_radiance, "parabolic motion": static_radiance,
             "stationary, blurred with the fitted PSF": capture_module.apply_psf(reference_radiance, calibrated_psf)},
            row=_bar_row(static_scene), title=f"Scan line through a bar (fitted N = {calibration.n_px})"),
            folder / "scanline.png")
        kernels = {"true static PSF (simulated lens path)": true_kernel,
                   f"PSF on the moving head ({head_velocity_px_per_s:.0f} px/s)": moving_kernel,
                   f"calibrated 1/sqrt PSF, N = {calibration.n_px}": calibrated_psf}
        plots.save_figure(plots.psf_figure(kernels), folder / "psf.png")
        plots.save_figure(plots.mtf_figure(kernels), folder / "mtf.png")
        summary["elapsed_s"] = time.perf_counter() - started
        write_text_atomic(folder / "summary.json", json.dumps(summary, indent=2, default=_json_default) + "\n")
        write_text_atomic(folder / "report.html", _report_html(summary, list(images), folder))
    bar.update()
    bar.close()
    return summary


def _bar_box(scene):
    """``(row_start, row_stop, col_start, col_stop)`` of the top-left calibration bar of the head scene.

    The margins are those of :func:`lensmotion.scenes.head_scene` (a twentieth of the frame).
    """
    rows, cols = scene.shape
    height_px, width_px = scene.metadata.get("bar_size_rc", [max(4, rows // 6), max(2, cols // 60)])
    top, left = max(2, rows // 20), max(2, cols // 20)
    return top, top + int(height_px), left, left + int(width_px)


def _bar_row(scene):
    """A row through the top calibration bars of the head scene."""
    top, bottom, _, _ = _bar_box(scene)
    return int((top + bottom) // 2)


def _vertex_offset_px(kernel):
    """Displacement along x (px) of a PSF's peak (the 1/sqrt vertex) from its zero-displacement origin."""
    return float((np.argmax(kernel.profile("x")) - kernel.origin_rc[1]) * kernel.bin_px)


def _window(centre_rc, size_px, shape):
    """A ``size_px`` x ``size_px`` window centred on ``centre_rc``, moved inside a frame of ``shape``.

    Returns ``(row_start, row_stop, col_start, col_stop)``.
    """
    bounds = []
    for centre, extent in zip(centre_rc, shape):
        start = int(np.clip(round(centre - size_px / 2), 0, max(0, extent - size_px)))
        bounds += [start, min(extent, start + size_px)]
    return tuple(bounds)


def _write_crops(out, scene, linear, references, *, head_shift_px, white, display, metadata):
    """Write the zoomed before/after crops: PNGs up-scaled by pixel repetition, each with a JSON sidecar.

    Two square windows, ``HEAD_CROP_FRACTION`` of the head's width on a side: an eye of the head, where the
    deblurred image shows it, and the top end of the top-left calibration bar, the bar near the window's left
    side and the wall to its right (away from the frame edge, where deconvolution has less to work with).

    Parameters
    ----------
    out : pathlib.Path
        Output folder.
    scene : Scene
        The moving-head scene (its head and bar geometry place the windows).
    linear : dict of str to ndarray, shape (rows, cols)
        Full frames in radiance units (relative to full scale) by image name.
    references : dict of str to ndarray, shape (rows, cols)
        Sharp reference radiance for each region ('head': the head where the deblurred image shows it,
        'bar': the scene at the start of the exposure).
    head_shift_px : int
        Where the deblurred image shows the head, relative to its position at the start of the exposure (px
        along x).
    white : float
        Radiance shown as white in the previews.
    display : dict
        The display mapping, recorded in the sidecars.
    metadata : dict
        Demo settings and calibration, recorded in the sidecars.

    Returns
    -------
    dict
        For each region: title, window (rows and columns of the frame), up-scaling factor and the crops
        (file, image, title, PSNR in the window in dB).
    """
    from lensmotion import image_io, plots

    head_rows, head_cols = scene.metadata["head_size_rc"]
    size_px = max(24, int(round(HEAD_CROP_FRACTION * head_cols)))
    factor = max(2, int(np.ceil(CROP_TARGET_PX / size_px)))
    centre_r, centre_c = scene.metadata["head_centre_rc"]
    bar_top, _, bar_left, _ = _bar_box(scene)
    centres = {"head": (centre_r + HEAD_CROP_OFFSET_RC[0] * head_rows,
                        centre_c + head_shift_px + HEAD_CROP_OFFSET_RC[1] * head_cols),
               "bar": (bar_top, bar_left - size_px / 8 + size_px / 2)}
    regions = {}
    for region, centre_rc in centres.items():
        top, bottom, left, right = _window(centre_rc, size_px, scene.shape)
        mask = np.zeros(scene.shape, dtype=bool)
        mask[top:bottom, left:right] = True
        entries = []
        for name, title in CROP_IMAGES:
            image = references[region] if name == "reference" else linear[name]
            preview = plots.display_image(image[top:bottom, left:right], white=white, gamma=DISPLAY_GAMMA)
            file_name = f"crop-{region}-{name}.png"
            image_io.write_image(out / file_name, np.repeat(np.repeat(preview, factor, axis=0), factor, axis=1),
                                 metadata=metadata | {"crop": {
                                     "of": REFERENCE_SOURCES[region].format(shift_px=head_shift_px)
                                           if name == "reference" else f"{name}.tif",
                                     "region": region, "rows": [top, bottom], "cols": [left, right],
                                     "upscale_factor": factor,
                                     "resampling": f"nearest neighbour: each frame pixel is a {factor} x {factor} "
                                                   "block",
                                     "display": display}})
            entries.append({"file": file_name, "image": name, "title": title,
                            "psnr_db": psnr_db(image, references[region], mask) if name != "reference" else None})
        regions[region] = {"title": CROP_REGION_TITLES[region], "rows": [top, bottom], "cols": [left, right],
                           "upscale_factor": factor, "crops": entries}
    return regions


def _json_default(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _png_size(path):
    """(width, height) in pixels from a PNG file's IHDR chunk."""
    with open(path, "rb") as handle:
        header = handle.read(24)
    if header[:8] != b"\x89PNG\r\n\x1a\n" or header[12:16] != b"IHDR":
        raise ValueError(f"{path}: not a PNG file")
    return struct.unpack(">II", header[16:24])


def _figure(src, alt, caption, out, css_class="", *, link=False):
    """One ``<figure>``: the image with its intrinsic size (so the page keeps its aspect ratio), alt text, caption.

    ``link`` wraps the image in a link to itself (full resolution in the browser).
    """
    width, height = _png_size(out / src)
    klass = f' class="{css_class}"' if css_class else ""
    image = (f'<img src="{html.escape(src)}" width="{width}" height="{height}" alt="{html.escape(alt)}">')
    if link:
        image = f'<a href="{html.escape(src)}">{image}</a>'
    return f"<figure{klass}>{image}<figcaption>{caption}</figcaption></figure>"


def _report_html(summary, image_names, out):
    """The report page: responsive, in plain words, with images beside it in ``out`` (relative links only).

    Parameters
    ----------
    summary : dict
        The demo's summary (the content of ``summary.json``, crops included).
    image_names : list of str
        Full frames written as ``<name>.png`` (preview) and ``<name>.tif`` (data).
    out : pathlib.Path
        The output folder; plots missing from it (the lens simulation of an ideal-path run) are left out.

    Returns
    -------
    str
        The HTML page.
    """
    esc = html.escape
    design = summary["design"]
    config = summary["config"]
    low, high = design["invariant_velocity_range_px_per_s"]
    px_per_position = config["optics"]["px_per_position"]
    hil = config["path_source"] == "hil"
    gain_db = summary["psnr_deblurred_db"] - summary["psnr_capture_db"]
    inside = summary["head_inside_invariance_range"]
    path_words = ("simulated with the firmware in the loop: the lens controller's real C firmware (1 kHz position "
                  "control) drives a physical model of the lens (mass, spring, friction, voice coil, position "
                  "sensor), so the path carries the small tracking errors a real lens would have"
                  if hil else
                  "the ideal commanded path, without lens dynamics (the default run simulates the lens with the "
                  "firmware in the loop)")
    rows = [
        ("Exposure time", f"{config['exposure_s'] * 1e3:.0f} ms", "How long the shutter was open."),
        ("Lens motion", f"parabola over d = {config['displacement_positions']:g} lens positions, "
                        f"N<sub>s</sub> = {config['n_segments']} segments",
         "The stabiliser lens sweeps back and forth along a parabola (speed changing linearly with time), "
         "built from N<sub>s</sub> constant-speed pieces; d is its full travel in the controller's position "
         "units."),
        ("Lens path used", "firmware in the loop" if hil else "ideal",
         esc(path_words[0].upper() + path_words[1:]) + "."),
        ("Fastest object speed covered (v<sub>max</sub>)",
         f"{design['v_max_px_per_s']:.0f} px/s on the sensor = {design['v_max_m_per_s']:.2f} m/s at "
         f"{config['optics']['subject_distance_m']:g} m",
         "Objects up to this speed (either direction) are met by the moving lens at some instant, so they get "
         "the same blur as the static background (eq. 3 of the paper)."),
        ("Speeds that get the same blur", f"{low:.0f} to {high:.0f} px/s",
         "The invariance range of the designed lens path: objects at these image speeds keep the sharp peak of "
         "the static blur."),
        ("Blur length, designed", f"{summary['designed_psf_length_px']:.1f} px",
         f"d times {px_per_position:g} px of image shift per lens position."),
        ("Blur length of the simulated path", f"{summary['true_psf_length_px']:.1f} px",
         "From the lens path the captures actually used."),
        ("Blur length fitted, N", f"{summary['fitted_psf_length_px']} px (fit R&sup2; = "
                                  f"{summary['calibration_r_squared']:.4f})",
         "Measured from a still scene photographed with the lens still and with the lens moving; "
         "R&sup2; = 1 would be a perfect fit of the 1/&radic; blur model."),
        ("Image shift fitted", f"{summary['fitted_shift_px'][0]:.2f} px (true {summary['true_shift_px'][0]:.2f} px)",
         "The lens motion also moves the whole image; the calibration finds the shift so the deblurred image "
         "lines up with the still-lens one."),
        ("Head speed", f"{summary['head_velocity_px_per_s']:.0f} px/s ({config['head_velocity_m_per_s']:g} m/s), "
                       f"{'inside' if inside else 'outside'} the range",
         f"Its blur differs from the wall's by L1 = {summary['head_psf_l1_from_static']:.3f} (0: identical, 2: no "
         "overlap); " + ("it keeps the wall blur's sharp peak, only the faint tail differs, so the wall's blur "
                         "deblurs it." if inside else "it is too fast to keep the wall blur's sharp peak, so the "
                                                      "wall's blur cannot deblur it well.")),
        ("Image quality of the wall, moving-head shot", f"{summary['psnr_capture_db']:.1f} dB captured &rarr; "
                                                        f"{summary['psnr_deblurred_db']:.1f} dB deblurred "
                                                        f"({gain_db:+.1f} dB)",
         "PSNR against the sharp scene, measured on the wall away from the head and the frame edges; "
         "higher is better; +6 dB halves the typical (root-mean-square) error."),
        ("Image quality, still-scene shot", f"{summary['psnr_static_capture_db']:.1f} dB &rarr; "
                                            f"{summary['psnr_static_deblurred_db']:.1f} dB",
         "The same for the calibration capture of the still scene."),
        ("Deblurring", f"Richardson-Lucy, {config['iterations']} iterations",
         "An iterative deconvolution that keeps the image non-negative."),
        ("Run time", f"{summary['elapsed_s']:.0f} s", f"{config['shape'][0]} x {config['shape'][1]} pixel frames."),
    ]
    table = "\n".join(f"<tr><th scope=\"row\">{a}</th><td>{b}</td><td>{c}</td></tr>" for a, b, c in rows)
    glossary = "\n".join(f"<dt>{term}</dt><dd>{meaning}</dd>" for term, meaning in GLOSSARY)
    crop_sections = []
    for key, region in summary["crops"].items():
        note = CROP_REGION_NOTES[key].format(shift_px=summary["head_shift_in_deblurred_px"])
        top, bottom = region["rows"]
        left, right = region["cols"]
        figures = []
        for crop in region["crops"]:
            quality = ("" if crop["psnr_db"] is None else f": PSNR {crop['psnr_db']:.1f} dB in this window")
            figures.append(_figure(crop["file"], f"{region['title']}, {crop['title']}, enlarged "
                                                 f"{region['upscale_factor']} times",
                                   f"<b>{esc(crop['title'])}</b>{quality}", out))
        crop_sections.append(
            f"<h3>{esc(region['title'])}</h3><p class=\"note\">{note} Frame rows "
            f"{top}&ndash;{bottom}, columns {left}&ndash;{right}.</p>"
            f"<div class=\"grid crops\">{''.join(figures)}</div>")
    frames = []
    for group, names in FRAME_GROUPS:
        figures = "\n".join(_figure(f"{name}.png", IMAGE_CAPTIONS[name], f"{esc(IMAGE_CAPTIONS[name])} "
                                     f"<a href=\"{name}.tif\">data (TIFF)</a>", out, link=True)
                             for name in names if name in image_names)
        frames.append(f"<h3>{esc(group)}</h3><div class=\"grid frames\">{figures}</div>")
    frames = "\n".join(frames)
    plots_html = "\n".join(_figure(f"{name}.png", alt, caption, out, "plot") for name, alt, caption in PLOT_CAPTIONS
                           if (out / f"{name}.png").is_file())
    overview = _figure("overview.png", OVERVIEW_ALT, OVERVIEW_CAPTION, out, "plot")
    factor = next(iter(summary["crops"].values()))["upscale_factor"]
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>lensmotion demo: one blur for still and moving objects</title>
<style>{REPORT_CSS}</style></head>
<body>
<header><h1>One blur for still and moving objects, then deblurring</h1>
<p class="lead">During a {config['exposure_s'] * 1e3:.0f} ms exposure the camera's image-stabiliser lens was swept
along a parabola. That motion blurs the static brick wall and a head moving across it at
{config['head_velocity_m_per_s']:g} m/s in nearly the same way, so one blur, calibrated beforehand on a still
scene, removes both, without measuring how the head moved (McCloskey, Muldoon and Venkatesha, <i>Motion Invariance
and Custom Blur from Lens Motion</i>, ICCP 2011). Everything here is simulated; the lens path is
{esc(path_words)}.</p>
<p class="result">Deblurring raised the image quality (PSNR) of the wall from {summary['psnr_capture_db']:.1f} dB
to {summary['psnr_deblurred_db']:.1f} dB ({gain_db:+.1f} dB; higher is better).</p>
<nav><a href="#overview">Overview</a> &middot; <a href="#zoom">Zoomed in</a> &middot;
<a href="#numbers">Numbers</a> &middot; <a href="#words">Words used</a> &middot; <a href="#frames">Full frames</a>
&middot; <a href="#plots">Plots</a></nav></header>
<main>
<section id="overview"><h2>Overview</h2>{overview}</section>
<section id="zoom"><h2>Zoomed in: what deblurring gained</h2>
<p>Each row shows one small window of the frame in the four images, enlarged {factor} times without smoothing: every
sensor pixel is a {factor} &times; {factor} block. Quality is the PSNR against the sharp reference in that window
(higher is better).</p>
{''.join(crop_sections)}</section>
<section id="numbers"><h2>The numbers</h2>
<div class="table"><table><thead><tr><th scope="col">What</th><th scope="col">Value</th>
<th scope="col">What it means</th></tr></thead><tbody>
{table}
</tbody></table></div></section>
<section id="words"><h2>Words used on this page</h2><dl>
{glossary}
</dl></section>
<section id="frames"><h2>Full frames</h2>
<p>Click an image for every pixel; the data (linear, 16-bit counts or float radiance) are in the TIFFs.</p>
{frames}
</section>
<section id="plots"><h2>Plots</h2>
{plots_html}
</section></main>
<footer><p>Every number is in <a href="summary.json">summary.json</a>. Every image file (TIFF data, PNG previews
and crops) has a JSON sidecar named after it (<code>moving-motion-invariant.tif.json</code>) with the settings and
the calibration that made it; a preview's or crop's sidecar also records its source, its window and how radiance
was mapped to grey levels. The plots have no sidecar: the settings behind them are in summary.json.</p></footer>
</body></html>
"""

