"""The performance suite: one row per case, lensmotion against a named baseline timed in the same run.

Cases (``--cases`` picks some):

- ``rl_1d``: Richardson-Lucy, 20 iterations, the paper's 1x178 1/sqrt PSF; baseline scikit-image's
  ``richardson_lucy``. Every RL time includes set-up.
- ``rl_2d_box``: 15x15 box, 20 iterations; baseline scikit-image.
- ``rl_2d_cross``: the ``cross`` designer's kernel (a '+' traced during 10% of a 400 ms exposure, arms of 300
  positions), 20 iterations, written as rectangles within 1% L1 (``psf_tolerance=0.01``, the bound printed);
  baseline scikit-image with the exact kernel.
- ``rl_time_to_psnr``: accelerated RL, as many iterations as it needs to reach the PSNR that 100 plain RL
  iterations of the same zero-boundary model reach (1x179 PSF, odd so that scikit-image's flipped-PSF step is the
  exact adjoint; noiseless; PSNR over the interior); baseline 100 scikit-image iterations (whose own PSNR is
  printed: without the ``H^T 1`` normalisation its edges degrade and spread inwards).
- ``capture``: building the head scene and simulating its capture (parabola d = 1000, N_s = 20, 300 ms, full CCD
  noise); baseline the same scene build, one 2D ``scipy.signal.fftconvolve`` of the background with its kernel
  and the same sensor model (what a naive simulator does for one layer).
- ``hil``: one 500 ms parabola with the firmware in the loop; baseline the simulated time itself (ratio = times
  faster than real time).
- ``hil_batch``: Table 1's 300 runs (5 displacements x 6 segment counts x 10 seeds, 300 ms) on a local process pool
  of all cores; baseline 300 times the median serial run of the same programs.
- ``batch_deblur``: ``lensmotion deblur FOLDER --out-dir`` over 4 sensor-sized float32 TIFFs (8 at ``--size
  small``; 1x178 1/sqrt PSF, 10 iterations) with the worker count it chooses; baseline the same batch with
  ``--workers 1``. The note gives items per second; the peak memory is that of one item, traced in this process.
- ``batch_calibrate``: ``lensmotion calibrate --pairs LIST.csv`` over 4 sensor-sized float32 pairs (8 at ``--size
  small``; one shared reference, captures blurred with ``sqrt_psf(178)``) with the worker count it chooses, each
  run into a new database; baseline the same batch with ``--workers 1``. The note gives pairs per second; the
  error is the largest |N - 178| / 178; the peak memory is that of one pair's worker item, traced in this process.
- ``rl_gpu``: plain RL of the ``rl_1d`` case on a CUDA device (``richardson_lucy(..., device='cuda')``, CuPy, set-up
  and transfers included); baseline the CPU engines (``device=None``) in the same run. Where no GPU is usable the
  row says why (``skipped`` in the JSON) instead of timing anything.
- ``capture_gpu``: the ``capture`` case with ``device='cuda'`` (blur, compositing, optics and noise through CuPy;
  the scene built on the host, transfers included); baseline the CPU capture in the same run; skipped, saying why,
  without a GPU.
- ``calibrate``: fit N and the shift on a 16 Mpixel stationary/moving pair (made by blurring a texture with
  ``sqrt_psf(178)`` shifted by 3 px, with noise); baseline an exhaustive least-squares search over integer N in
  [2, 400] (250 at ``--size small``) at the true shift, on the same rows; lensmotion searches the same N.

Where both sides are timed ``--repeat`` times they alternate (lensmotion, baseline, lensmotion, ...), so that a slow
or fast phase of a shared host does not fall on one side only.

``error`` is the max relative difference of lensmotion's result from a plain reference computed by another route:
for RL, :func:`lensmotion.restoration.richardson_lucy_reference` (float64 ``fftconvolve``) on a 406x609 tile of the
same case (for the exponential-sum engine it includes the approximation, whose bounded relative tap error the note
gives); for ``rl_time_to_psnr`` the structured PSF's bounded approximation error (the exponential sum's largest
relative tap error; none for FFTs); for ``capture`` the background blur against ``fftconvolve``; for ``calibrate`` |N - 178| / 178; ``hil``
rows have none. Peak memory is traced with tracemalloc around a separate lensmotion run (numpy registers its
buffers; ``hil_batch`` reports the largest worker's peak resident set, VmHWM, instead).

Usage: ``python benchmarks/suite.py [--size full|small] [--cases rl_1d,capture,...] [--repeat K] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
import tracemalloc

import numpy as np

CASES = ("rl_1d", "rl_2d_box", "rl_2d_cross", "rl_time_to_psnr", "capture", "hil", "hil_batch", "calibrate",
         "batch_deblur", "batch_calibrate", "rl_gpu", "capture_gpu")
SIZES = {"full": (3248, 4872), "small": (406, 609)}
TILE = SIZES["small"]
ITERATIONS = 20
PSF_LENGTH_PX = 178
CROSS_TOLERANCE = 0.01
TABLE1_DISPLACEMENTS = (500, 1000, 1500, 2000, 2500)
TABLE1_SEGMENTS = (12, 16, 20, 24, 28, 32)
TABLE1_SEEDS = 10
TABLE1_EXPOSURE_S = 0.3


def median_time(function, repeat):
    """Median wall time of ``repeat`` calls (seconds) and the last call's result."""
    times, result = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        result = function()
        times.append(time.perf_counter() - start)
    return statistics.median(times), result


def paired_median_times(ours, baseline, repeat):
    """Median wall times of ``ours`` and ``baseline``, timed alternately (ours, baseline, ours, ...).

    Alternating keeps a slow or fast phase of a shared host from falling on one side only, which back-to-back
    series let it do (this project's 2-core hosts moved by up to 1.8x within an hour). Returns ``(ours_s,
    ours_result, baseline_s, baseline_result)`` with each side's last result.
    """
    ours_times, baseline_times, ours_result, baseline_result = [], [], None, None
    for _ in range(repeat):
        start = time.perf_counter()
        ours_result = ours()
        ours_times.append(time.perf_counter() - start)
        start = time.perf_counter()
        baseline_result = baseline()
        baseline_times.append(time.perf_counter() - start)
    return statistics.median(ours_times), ours_result, statistics.median(baseline_times), baseline_result


def traced_peak_mb(function):
    """Peak memory (MiB) numpy and Python allocate while ``function`` runs."""
    tracemalloc.start()
    try:
        function()
        return tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()


def texture(shape, seed=0):
    """A positive random texture (float32), smooth at 2 px, in [0.1, 1.1]."""
    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng(seed)
    return (gaussian_filter(rng.random(shape, dtype=np.float32), 2.0) + 0.1).astype(np.float32)


def blurred_texture(shape, kernel, seed=0):
    """The texture grown by the kernel support, blurred to ``shape`` (the 'valid' model, float32)."""
    import scipy.signal

    grown = texture((shape[0] + kernel.shape[0] - 1, shape[1] + kernel.shape[1] - 1), seed)
    return scipy.signal.fftconvolve(grown, kernel.astype(np.float32) / kernel.sum(), mode="valid").astype(np.float32)


def sqrt_kernel(length_px=PSF_LENGTH_PX):
    """The paper's eq. 2 PSF as a (1, length) row of unit sum."""
    from lensmotion.psf import sqrt_psf

    return sqrt_psf(length_px)[np.newaxis, :]


def cross_kernel():
    from lensmotion import designers
    from lensmotion.psf import program_psf

    return program_psf(designers.cross(0.4, 300)).kernel


def relative_difference(ours, reference):
    return float(np.max(np.abs(np.asarray(ours, np.float64) - reference)) / np.max(np.abs(reference)))


def rl_case(name, shape, kernel, repeat, *, psf_tolerance=0.0):
    """An RL row: lensmotion (engine chosen automatically) against scikit-image, 20 iterations each."""
    from skimage.restoration import richardson_lucy as skimage_rl

    from lensmotion.restoration import deconvolve, richardson_lucy_reference

    image = blurred_texture(shape, kernel)
    kernel32 = (kernel / kernel.sum()).astype(np.float32)

    def ours():
        return deconvolve(image, kernel, num_iter=ITERATIONS, psf_tolerance=psf_tolerance)

    ours_s, result, baseline_s, _ = paired_median_times(
        ours, lambda: skimage_rl(image, kernel32, ITERATIONS, clip=False), repeat)
    tile = blurred_texture(TILE, kernel, seed=1)
    tile_result = deconvolve(tile, kernel, num_iter=ITERATIONS, psf_tolerance=psf_tolerance).image
    error = relative_difference(tile_result, richardson_lucy_reference(tile, kernel, ITERATIONS))
    note = f"engine {result.parameters['engine']}: {result.parameters['engine_reason']}"
    if result.parameters["engine"] == "exponentials":
        note += f"; {(ours_s / ITERATIONS) * 1e3:.1f} ms per iteration with set-up"
    return {"case": name, "lensmotion_s": ours_s, "baseline_s": baseline_s, "baseline": "skimage richardson_lucy",
            "peak_memory_mb": traced_peak_mb(ours), "error": error, "note": note}


def psnr_db(estimate, truth, border):
    inner = (slice(border, -border), slice(border, -border))
    error = np.asarray(estimate, np.float64)[inner] - truth[inner]
    return float(10 * np.log10(np.ptp(truth[inner]) ** 2 / np.mean(error ** 2)))


def rl_time_to_psnr_case(shape, repeat):
    """Accelerated RL to the PSNR of 100 plain scikit-image iterations; time against those 100 iterations."""
    import scipy.signal
    from skimage.restoration import richardson_lucy as skimage_rl

    from lensmotion.restoration import deconvolve, richardson_lucy

    kernel = sqrt_kernel(PSF_LENGTH_PX + 1)
    truth = texture(shape, seed=2).astype(np.float64)
    image = scipy.signal.fftconvolve(truth, kernel, mode="same").astype(np.float32)
    np.maximum(image, 0, out=image)
    border = PSF_LENGTH_PX
    kernel32 = kernel.astype(np.float32)
    baseline_s, skimage_result = median_time(lambda: skimage_rl(image, kernel32, 100, clip=False), 1)
    skimage_db = psnr_db(skimage_result, truth, border)
    target_db = psnr_db(richardson_lucy(image, kernel, 100, boundary="zero"), truth, border)

    def accelerated(iterations):
        return richardson_lucy(image, kernel, iterations, accelerate=True, boundary="zero")

    iterations, reached = 1, None
    for candidate in (2, 4, 8, 12, 16, 24, 32, 48, 64, 100):
        iterations = candidate
        reached = psnr_db(accelerated(candidate), truth, border)
        if reached >= target_db:
            break
    ours_s, _ = median_time(lambda: accelerated(iterations), repeat)
    parameters = deconvolve(image[:8], kernel, num_iter=1, accelerate=True, boundary="zero").parameters
    note = (f"{iterations} accelerated iterations reach {reached:.2f} dB, 100 plain RL iterations of the same "
            f"(zero-boundary) model {target_db:.2f} dB, scikit-image's 100 {skimage_db:.2f} dB (interior PSNR); "
            f"{ours_s / iterations * 1e3:.1f} ms per iteration with set-up; engine {parameters['engine']}: "
            f"{parameters['engine_reason']}")
    return {"case": "rl_time_to_psnr", "lensmotion_s": ours_s, "baseline_s": baseline_s,
            "baseline": "skimage richardson_lucy, 100 iterations", "peak_memory_mb": traced_peak_mb(
                lambda: accelerated(iterations)), "error": parameters["psf_error"], "note": note}


def capture_lens_path():
    """The capture cases' lens path: a parabola of 1000 positions in 20 segments over 300 ms, seed 1."""
    from lensmotion import designers
    from lensmotion.capture import lens_path_from_program

    return lens_path_from_program(designers.parabolic(0.3, 1000, 20), rng=1)


def capture_case(shape, repeat):
    """Scene build + full capture against scene build + one 2D fftconvolve + the same sensor model."""
    import scipy.signal

    from lensmotion.capture import apply_psf, capture
    from lensmotion.scenes import head_scene
    from lensmotion.sensor import SensorParams, expose

    lens_path = capture_lens_path()

    def ours():
        return capture(head_scene(shape), lens_path, rng=0)

    result = ours()  # the kernels the baseline blurs with (and a warm-up)
    psf = result.kernels["background"]
    origin = tuple(int(v) for v in psf.origin_rc)
    rows, cols = psf.kernel.shape
    pads = ((rows - 1 - origin[0], origin[0]), (cols - 1 - origin[1], origin[1]))
    kernel = psf.kernel.astype(np.float32)

    def baseline():
        scene = head_scene(shape)
        padded = np.pad(scene.background.astype(np.float32), pads, mode="symmetric")
        blurred = scipy.signal.fftconvolve(padded, kernel, mode="valid")
        photons = np.maximum(blurred, 0) * np.float32(result.photons_per_unit)
        return blurred, expose(photons, lens_path.exposure_s, SensorParams(), rng=0)

    ours_s, _, baseline_s, (reference, _) = paired_median_times(ours, baseline, repeat)
    ours_blur = apply_psf(head_scene(shape).background.astype(np.float32), psf)
    return {"case": "capture", "lensmotion_s": ours_s, "baseline_s": baseline_s,
            "baseline": "scene + 2D fftconvolve of the background + sensor", "peak_memory_mb": traced_peak_mb(ours),
            "error": relative_difference(ours_blur, reference),
            "note": f"background kernel {rows}x{cols}, head kernel {result.kernels['head'].kernel.shape}"}


def hil_run(exposure_s=0.5, displacement=1000, segments=20, seed=0):
    from lensmotion import designers
    from lensmotion.hil import simulate_program

    return simulate_program(designers.parabolic(exposure_s, displacement, segments), rng=seed)


def hil_case(repeat):
    ours_s, result = median_time(hil_run, repeat)
    simulated_s = float(result.times_s[-1] - result.times_s[0])
    return {"case": "hil", "lensmotion_s": ours_s, "baseline_s": simulated_s, "baseline": "real time",
            "peak_memory_mb": traced_peak_mb(hil_run), "error": None,
            "note": f"{simulated_s:.3f} s simulated, 500 ms parabola d=1000 N_s=20"}


def resident_peak_mb():
    """This process's peak resident set since it started its program (VmHWM; Linux), MiB, or None."""
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def table1_task(params, seed_sequence):
    """One Table 1 run (module level, for the process pool): the HIL parabola; returns the worker's peak memory.

    The worker reads its own VmHWM: the resident-set figure of ``getrusage(RUSAGE_CHILDREN)`` would count the pages
    of the parent that a spawned worker shares between fork and exec.
    """
    hil_run(TABLE1_EXPOSURE_S, params["displacement"], params["segments"], int(seed_sequence.generate_state(1)[0]))
    return resident_peak_mb()


def hil_batch_case(repeat):
    from lensmotion.tasks import LocalPool, task_seed_sequence

    params = [{"displacement": d, "segments": n, "repeat": r} for d in TABLE1_DISPLACEMENTS
              for n in TABLE1_SEGMENTS for r in range(TABLE1_SEEDS)]
    seeds = [task_seed_sequence(0, p) for p in params]
    pool = LocalPool()
    try:
        ours_s, peaks = median_time(lambda: pool.run(table1_task, params, seeds, lambda index, result: None), repeat)
    finally:
        pool.close()
    sample = params[:: len(params) // 10]
    serial = [median_time(lambda p=p: table1_task(p, task_seed_sequence(0, p)), 1)[0] for p in sample]
    baseline_s = statistics.median(serial) * len(params)
    worker_mb = max((peak for peak in peaks if peak is not None), default=float("nan"))
    return {"case": "hil_batch", "lensmotion_s": ours_s, "baseline_s": baseline_s,
            "baseline": f"{len(params)} x the median serial run ({len(sample)} timed)", "peak_memory_mb": worker_mb,
            "error": None, "note": f"{len(params)} runs on {pool.workers} worker processes"}


def calibrate_case(shape, repeat):
    import scipy.signal

    from lensmotion.calibrate import fit_sqrt_psf
    from lensmotion.psf import sqrt_psf

    rng = np.random.default_rng(3)
    reference = texture(shape, seed=4).astype(np.float64)
    true_shift = 3
    taps = sqrt_psf(PSF_LENGTH_PX)
    cols = shape[1]
    n_max = 400 if cols >= 2000 else 250
    moved = scipy.signal.fftconvolve(np.roll(reference, true_shift, axis=1), taps[np.newaxis], axes=1)[:, :cols]
    captured = moved + rng.normal(0, 0.002, shape)
    reference = reference + rng.normal(0, 0.002, shape)

    def ours():
        return fit_sqrt_psf(reference, captured, n_range=(2, n_max))

    ours_s, fit = median_time(ours, repeat)
    rows = np.linspace(0, shape[0] - 1, min(512, shape[0])).astype(int)
    ref_rows = np.roll(reference[rows], true_shift, axis=1)
    target = captured[rows]
    interior = slice(0, cols)

    def baseline():
        best = (np.inf, None)
        for n in range(2, n_max + 1):
            model = scipy.signal.fftconvolve(ref_rows, sqrt_psf(n)[np.newaxis], axes=1)[:, :cols][:, interior]
            design = np.stack([model.ravel(), np.ones(model.size)], axis=1)
            coefficients, residual, *_ = np.linalg.lstsq(design, target[:, interior].ravel(), rcond=None)
            ssr = float(residual[0]) if residual.size else float(np.sum((design @ coefficients
                                                                          - target[:, interior].ravel()) ** 2))
            best = min(best, (ssr, n))
        return best[1]

    baseline_s, baseline_n = median_time(baseline, 1)
    return {"case": "calibrate", "lensmotion_s": ours_s, "baseline_s": baseline_s,
            "baseline": f"exhaustive search over N in [2, {n_max}] at the true shift (lensmotion searches the same N)", "peak_memory_mb": traced_peak_mb(ours),
            "error": abs(fit.n_px - PSF_LENGTH_PX) / PSF_LENGTH_PX,
            "note": f"N {fit.n_px} (baseline {baseline_n}, truth {PSF_LENGTH_PX}), shift {np.round(fit.shift_px, 2).tolist()} px "
                    f"(truth {true_shift})"}


def batch_deblur_case(shape, repeat):
    """Items per second of a deblur batch with the chosen workers against one worker; outputs compared."""
    import tempfile
    from pathlib import Path

    from lensmotion import batch
    from lensmotion.cli import main as cli_main
    from lensmotion.image_io import read_image, write_image

    count = 4 if shape[0] * shape[1] > 10**6 else 8
    kernel = sqrt_kernel()
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch) / "captures"
        folder.mkdir()
        for index in range(count):
            write_image(folder / f"cap{index}.tif", blurred_texture(shape, kernel, seed=index))
        options = ["--psf-length", str(PSF_LENGTH_PX), "--iterations", "10"]
        batches = {}
        for label, extra in (("one", ["--workers", "1"]), ("all", [])):
            def run(label=label, extra=extra):
                out = Path(scratch) / label
                status = cli_main(["deblur", str(folder), "--out-dir", str(out), "--force", *options, *extra])
                if status != 0:
                    raise SystemExit(f"batch_deblur: the {label}-worker batch failed (exit {status})")
            batches[label] = run
        all_s, _, one_s, _ = paired_median_times(batches["all"], batches["one"], repeat)
        runs = {"all": all_s, "one": one_s}
        error = max(relative_difference(read_image(Path(scratch) / "all" / f"cap{i}.tif")[0],
                                        read_image(Path(scratch) / "one" / f"cap{i}.tif")[0].astype(np.float64))
                    for i in range(count))
        item = {"input": str(folder / "cap0.tif"), "output": str(Path(scratch) / "traced.tif"),
                "options": options + ["--threads", "1"]}
        peak = traced_peak_mb(lambda: batch.deblur_item(item, None))
        workers, why = batch.worker_count(count, shape)
    return {"case": "batch_deblur", "lensmotion_s": runs["all"], "baseline_s": runs["one"],
            "baseline": "the same batch on one worker", "peak_memory_mb": peak, "error": error,
            "note": f"{count} items of {shape[0]}x{shape[1]}: {count / runs['all']:.2f} items/s on {workers} workers "
                    f"({why}) against {count / runs['one']:.2f} on one"}


def batch_calibrate_case(shape, repeat):
    """Pairs per second of a calibration batch with the chosen workers against one worker; fits compared."""
    import tempfile

    import scipy.signal
    from pathlib import Path

    from lensmotion import batch, designers, pairs
    from lensmotion.calibration_db import CalibrationDB
    from lensmotion.cli import main as cli_main
    from lensmotion.image_io import write_image

    count = 4 if shape[0] * shape[1] > 10**6 else 8
    n_max = 400 if shape[1] >= 2000 else 250
    kernel = sqrt_kernel()
    program = designers.parabolic(0.3, 1000, 6).to_dict()
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch)
        reference = texture(shape, seed=4)
        write_image(folder / "still.tif", reference)
        blurred = scipy.signal.fftconvolve(reference, kernel.astype(np.float32), axes=1)[:, :shape[1]]
        rows = ["reference,capture"]
        for index in range(count):
            noise = np.random.default_rng(index).normal(0, 0.002, shape).astype(np.float32)
            write_image(folder / f"cap{index}.tif", blurred + noise, metadata={"program": program})
            rows.append(f"still.tif,cap{index}.tif")
        (folder / "pairs.csv").write_text("\n".join(rows) + "\n")
        runs, fits, batches = {}, {}, {}
        for label, extra in (("one", ["--workers", "1"]), ("all", [])):
            def run(label=label, extra=extra):
                db_path = folder / f"{label}.sqlite"
                db_path.unlink(missing_ok=True)
                status = cli_main(["calibrate", "--pairs", str(folder / "pairs.csv"), "--db", str(db_path),
                                   "--manifest", str(folder / f"{label}.json"), "--n-range", f"2,{n_max}", *extra])
                if status != 0:
                    raise SystemExit(f"batch_calibrate: the {label}-worker batch failed (exit {status})")
                with CalibrationDB(db_path) as db:
                    return sorted((row["n_px"], tuple(row["shift_px"])) for row in db.list())
            batches[label] = run
        runs["all"], fits["all"], runs["one"], fits["one"] = paired_median_times(batches["all"], batches["one"],
                                                                                 repeat)
        if fits["one"] != fits["all"]:
            raise SystemExit("batch_calibrate: one worker and all workers fitted differently")
        item = {"reference": str(folder / "still.tif"), "capture": str(folder / "cap0.tif"), "axis": "x",
                "method": "sqrt", "n_range": (2, n_max), "max_shift_px": None, "key_from": None, "raw": "refuse",
                "store": False, "db": None, "force": True}
        peak = traced_peak_mb(lambda: pairs.calibrate_item(item, None))
        workers, why = batch.worker_count(count, shape, buffers_per_item=pairs.BUFFERS_PER_ITEM)
    error = max(abs(n_px - PSF_LENGTH_PX) / PSF_LENGTH_PX for n_px, _ in fits["all"])
    return {"case": "batch_calibrate", "lensmotion_s": runs["all"], "baseline_s": runs["one"],
            "baseline": "the same batch on one worker", "peak_memory_mb": peak, "error": error,
            "note": f"{count} pairs of {shape[0]}x{shape[1]}: {count / runs['all']:.2f} pairs/s on {workers} workers "
                    f"({why}) against {count / runs['one']:.2f} on one; N {sorted({n for n, _ in fits['all']})}"}


def rl_gpu_case(shape, repeat):
    """RL of the rl_1d case on the GPU against the CPU engines, or a skipped row saying why there is no GPU."""
    from lensmotion import gpu
    from lensmotion.restoration import richardson_lucy, richardson_lucy_reference

    reason = gpu.device_error("cuda")
    if reason is not None:
        return {"case": "rl_gpu", "skipped": reason}
    kernel = sqrt_kernel()
    image = blurred_texture(shape, kernel)
    ours_s, _, baseline_s, _ = paired_median_times(lambda: richardson_lucy(image, kernel, ITERATIONS, device="cuda"),
                                                   lambda: richardson_lucy(image, kernel, ITERATIONS), repeat)
    tile = blurred_texture(TILE, kernel, seed=1)
    error = relative_difference(richardson_lucy(tile, kernel, ITERATIONS, device="cuda"),
                                richardson_lucy_reference(tile, kernel, ITERATIONS))
    return {"case": "rl_gpu", "lensmotion_s": ours_s, "baseline_s": baseline_s,
            "baseline": "the CPU engines (device=None)", "peak_memory_mb": None, "error": error,
            "note": "CuPy on the current CUDA device; peak host memory not traced"}


def capture_gpu_case(shape, repeat):
    """The capture case on the GPU against the CPU capture, or a skipped row saying why there is no GPU."""
    from lensmotion import gpu
    from lensmotion.capture import capture
    from lensmotion.scenes import head_scene

    reason = gpu.device_error("cuda")
    if reason is not None:
        return {"case": "capture_gpu", "skipped": reason}
    lens_path = capture_lens_path()
    ours_s, _, baseline_s, _ = paired_median_times(
        lambda: capture(head_scene(shape), lens_path, rng=0, device="cuda"),
        lambda: capture(head_scene(shape), lens_path, rng=0), repeat)
    scene = head_scene(shape)
    reference = capture(scene, lens_path, noise=False).irradiance
    error = relative_difference(capture(scene, lens_path, noise=False, device="cuda").irradiance, reference)
    return {"case": "capture_gpu", "lensmotion_s": ours_s, "baseline_s": baseline_s,
            "baseline": "the CPU capture (device=None)", "peak_memory_mb": None, "error": error,
            "note": "CuPy on the current CUDA device, scene on the host; error: noise-free irradiance vs the CPU's"}


def run_case(name, shape, repeat):
    if name == "rl_1d":
        return rl_case(name, shape, sqrt_kernel(), repeat)
    if name == "rl_2d_box":
        return rl_case(name, shape, np.ones((15, 15)), repeat)
    if name == "rl_2d_cross":
        return rl_case(name, shape, cross_kernel(), repeat, psf_tolerance=CROSS_TOLERANCE)
    if name == "rl_time_to_psnr":
        return rl_time_to_psnr_case(shape, repeat)
    if name == "capture":
        return capture_case(shape, repeat)
    if name == "hil":
        return hil_case(repeat)
    if name == "hil_batch":
        return hil_batch_case(repeat)
    if name == "batch_deblur":
        return batch_deblur_case(shape, repeat)
    if name == "batch_calibrate":
        return batch_calibrate_case(shape, repeat)
    if name == "rl_gpu":
        return rl_gpu_case(shape, repeat)
    if name == "capture_gpu":
        return capture_gpu_case(shape, repeat)
    return calibrate_case(shape, repeat)


def main(argv=None):
    """Run the chosen cases; print the table (or a JSON list with ``--json``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", choices=sorted(SIZES), default="full")
    parser.add_argument("--cases", default=",".join(CASES), help="comma-separated subset of " + ", ".join(CASES))
    parser.add_argument("--repeat", type=int, default=3, help="timed runs of each side (the median is reported)")
    parser.add_argument("--json", action="store_true", help="print a JSON list of rows")
    args = parser.parse_args(argv)
    names = [name.strip() for name in args.cases.split(",") if name.strip()]
    unknown = sorted(set(names) - set(CASES))
    if unknown:
        parser.error(f"unknown case(s) {', '.join(unknown)}; choose from {', '.join(CASES)}")
    if args.repeat < 1:
        parser.error("--repeat must be >= 1")
    shape = SIZES[args.size]
    rows = []
    if not args.json:
        print(f"lensmotion performance suite, {shape[0]}x{shape[1]}, {os.cpu_count()} cores, median of "
              f"{args.repeat}")
        print(f"{'case':16} {'lensmotion':>11} {'baseline':>11} {'ratio':>8} {'peak MiB':>9} {'error':>9}  notes")
    for name in names:
        row = run_case(name, shape, args.repeat)
        rows.append(row)
        if "skipped" in row:
            if not args.json:
                print(f"{name:16} skipped: {row['skipped']}", flush=True)
            continue
        row["ratio"] = row["baseline_s"] / row["lensmotion_s"]
        if not args.json:
            error = "-" if row["error"] is None else f"{row['error']:.2e}"
            memory = "-" if row["peak_memory_mb"] is None else f"{row['peak_memory_mb']:.0f}"
            print(f"{name:16} {row['lensmotion_s']:10.3f}s {row['baseline_s']:10.3f}s {row['ratio']:7.1f}x "
                  f"{memory:>9} {error:>9}  vs {row['baseline']}; {row['note']}", flush=True)
    if args.json:
        json.dump(rows, sys.stdout, indent=1)
        print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
