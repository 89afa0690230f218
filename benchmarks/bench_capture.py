"""Time a capture simulation (head scene, parabolic path) beside a 2D ``scipy.signal.fftconvolve`` baseline.

The baseline blurs the whole background once with the same motion kernel through a 2D FFT (what a naive
simulator does per layer); lensmotion's route transforms along the motion axis only. Both blurs are timed in
the same run on the same float32 image, and their results are compared. The full capture (blur of the
background and the head layer, compositing, optics, CCD noise) is timed separately, with its peak traced
memory (numpy registers its buffers with tracemalloc).

Usage: ``python benchmarks/bench_capture.py [--size full|small] [--path ideal|hil] [--repeat K] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import time
import tracemalloc

import numpy as np
import scipy.signal

from lensmotion import designers
from lensmotion.capture import apply_psf, capture, lens_path_from_program
from lensmotion.scenes import head_scene
from lensmotion.units import SENSOR_HEIGHT_PX, SENSOR_WIDTH_PX

SIZES = {"full": (SENSOR_HEIGHT_PX, SENSOR_WIDTH_PX), "small": (406, 609)}


def _best_of(function, repeat):
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        result = function()
        times.append(time.perf_counter() - start)
    return min(times), result


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", choices=sorted(SIZES), default="full")
    parser.add_argument("--path", choices=("ideal", "hil"), default="ideal")
    parser.add_argument("--repeat", type=int, default=3, help="runs per timing; the best is reported")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    shape = SIZES[args.size]
    program = designers.parabolic(0.3, 1000, 20)
    start = time.perf_counter()
    scene = head_scene(shape)
    scene_s = time.perf_counter() - start
    lens_path = lens_path_from_program(program, path_source=args.path, rng=1)
    result = capture(scene, lens_path, rng=0)
    psf = result.kernels["background"]
    image = scene.background.astype(np.float32)
    ours_s, ours = _best_of(lambda: apply_psf(image, psf), args.repeat)

    def baseline():
        origin = tuple(int(v) for v in psf.origin_rc)
        rows, cols = psf.kernel.shape
        pads = ((rows - 1 - origin[0], origin[0]), (cols - 1 - origin[1], origin[1]))
        if min(min(pair) for pair in pads) < 0:
            raise SystemExit("the baseline needs the kernel origin inside the kernel (true for parabolas)")
        padded = np.pad(image, pads, mode="symmetric")
        return scipy.signal.fftconvolve(padded, psf.kernel.astype(np.float32), mode="valid")

    baseline_s, reference = _best_of(baseline, args.repeat)
    max_difference = float(np.max(np.abs(ours - reference)))
    tracemalloc.start()
    capture_s, _ = _best_of(lambda: capture(scene, lens_path, rng=0), 1)
    _, peak_bytes = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    capture_noiseless_s, _ = _best_of(lambda: capture(scene, lens_path, noise=False), args.repeat)
    figures = {
        "size": list(shape), "path": args.path, "kernel_shape": list(psf.kernel.shape),
        "head_kernel_shape": list(result.kernels["head"].kernel.shape),
        "blur_one_axis_fft_s": ours_s, "baseline_fftconvolve_2d_s": baseline_s,
        "speedup_vs_baseline": baseline_s / ours_s, "max_abs_difference": max_difference,
        "capture_full_pipeline_s": capture_s, "capture_without_noise_s": capture_noiseless_s,
        "capture_peak_traced_mib": peak_bytes / 2**20,
        "image_float32_mib": image.nbytes / 2**20, "scene_build_s": scene_s,
    }
    if args.json:
        print(json.dumps(figures))
    else:
        print(f"capture benchmark, {shape[0]}x{shape[1]}, {args.path} path, background kernel "
              f"{psf.kernel.shape[0]}x{psf.kernel.shape[1]}, head kernel "
              f"{figures['head_kernel_shape'][0]}x{figures['head_kernel_shape'][1]}")
        print(f"  blur, FFT along the motion axis : {ours_s * 1e3:8.1f} ms")
        print(f"  blur, scipy.signal.fftconvolve 2D: {baseline_s * 1e3:8.1f} ms  "
              f"(x{figures['speedup_vs_baseline']:.1f}; max |difference| {max_difference:.2e})")
        print(f"  full capture (2 layers, optics, CCD noise): {capture_s:.2f} s, "
              f"peak traced memory {figures['capture_peak_traced_mib']:.0f} MiB "
              f"({figures['capture_peak_traced_mib'] / figures['image_float32_mib']:.1f} float32 frames)")
        print(f"  capture without noise: {capture_noiseless_s:.2f} s; scene build {scene_s:.2f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
