"""Time lensmotion's Richardson-Lucy against scikit-image's on a sensor-sized image with a 1x178 1/sqrt PSF.

Peak memory is measured with tracemalloc around the lensmotion call: numpy registers its data
buffers with tracemalloc, so the peak counts every array lensmotion allocates (the input image,
allocated before tracing starts, is not counted); it is also reported in image-sized float32 buffers.
ducc0 allocates its FFT scratch outside Python's allocator; that is a few rows per thread.

Usage: ``python benchmarks/bench_richardson_lucy.py [--size full|small] [--iterations K] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import tracemalloc

import numpy as np
from skimage.restoration import richardson_lucy as skimage_richardson_lucy

from lensmotion.psf import sqrt_psf
from lensmotion.restoration import richardson_lucy
from lensmotion.units import SENSOR_HEIGHT_PX, SENSOR_WIDTH_PX

SIZES = {"full": (SENSOR_HEIGHT_PX, SENSOR_WIDTH_PX), "small": (406, 609)}
PSF_LENGTH_PX = 178


def sqrt_psf_row(length_px):
    """The paper's eq. 2 kernel B(i) = 1/sqrt(i), i = 1..N, as a (1, N) float32 row of unit sum."""
    return sqrt_psf(length_px)[np.newaxis, :].astype(np.float32)


def make_image(shape, psf, rng=0):
    """A positive random-texture scene blurred along rows with ``psf`` (float32)."""
    from scipy.ndimage import convolve1d, gaussian_filter

    rng = np.random.default_rng(rng)
    scene = gaussian_filter(rng.random(shape, dtype=np.float32), 2.0) + 0.1
    return convolve1d(scene, psf[0], axis=1, mode="reflect")


def best_time(function, repeats):
    """Smallest wall time of ``repeats`` calls of ``function`` (seconds)."""
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        best = min(best, time.perf_counter() - start)
    return best


def main(argv=None):
    """Run the benchmark; print a table or one JSON object."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", choices=sorted(SIZES), default="full")
    parser.add_argument("--iterations", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=2, help="timed runs per implementation (best is kept)")
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    shape = SIZES[args.size]
    psf = sqrt_psf_row(PSF_LENGTH_PX)
    image = make_image(shape, psf)
    iterations = args.iterations

    ours_s = best_time(lambda: richardson_lucy(image, psf, iterations, workers=args.workers), args.repeats)
    theirs_s = best_time(lambda: skimage_richardson_lucy(image, psf, iterations, clip=False), args.repeats)

    tracemalloc.start()
    richardson_lucy(image, psf, iterations, workers=args.workers)
    _, peak_bytes = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    image_mb = image.nbytes / 2**20

    result = {
        "size": list(shape),
        "psf_length_px": PSF_LENGTH_PX,
        "iterations": iterations,
        "lensmotion_s_per_iter": ours_s / iterations,
        "skimage_s_per_iter": theirs_s / iterations,
        "ratio": theirs_s / ours_s,
        "peak_memory_mb": peak_bytes / 2**20,
        "peak_memory_image_buffers": peak_bytes / image.nbytes,
        "image_mb": image_mb,
    }
    if args.json:
        print(json.dumps(result))
    else:
        print(f"image {shape[0]}x{shape[1]} float32, PSF 1x{PSF_LENGTH_PX} 1/sqrt, {iterations} iterations")
        print(f"lensmotion : {1e3 * result['lensmotion_s_per_iter']:8.1f} ms/iteration")
        print(f"scikit-image: {1e3 * result['skimage_s_per_iter']:8.1f} ms/iteration")
        print(f"speed-up   : {result['ratio']:8.2f}x")
        print(f"lensmotion peak traced memory: {result['peak_memory_mb']:.0f} MB "
              f"= {result['peak_memory_image_buffers']:.2f} image-sized float32 buffers ({image_mb:.0f} MB each)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
