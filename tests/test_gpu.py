"""The device Richardson-Lucy (lensmotion.gpu): its array code on numpy against the plain reference, and on a GPU."""

from __future__ import annotations

import numpy as np
import pytest

from lensmotion import gpu, psf, restoration

CUDA_ERROR = gpu.device_error("cuda")


def blurred_scene(rng, shape, kernel):
    import scipy.signal

    kernel = np.atleast_2d(kernel)
    scene = rng.random((shape[0] + kernel.shape[0] - 1, shape[1] + kernel.shape[1] - 1)) + 0.05
    return scipy.signal.fftconvolve(scene, kernel / kernel.sum(), mode="valid")


@pytest.mark.parametrize("kernel", [psf.sqrt_psf(23), np.ones((5, 9)), "random"], ids=["1/sqrt", "box", "random"])
def test_device_code_on_numpy_is_the_reference_iteration(rng, kernel):
    kernel = rng.random((4, 6)) if isinstance(kernel, str) else kernel
    image = blurred_scene(rng, (48, 71), kernel)
    reference = restoration.richardson_lucy_reference(image, kernel, 12)
    ours = gpu.richardson_lucy_on_device(image, kernel, 12, device="cpu", dtype=np.float64)
    np.testing.assert_allclose(ours, reference, rtol=1e-10, atol=1e-12)
    single = gpu.richardson_lucy_on_device(image, kernel, 12, device="cpu")
    assert single.dtype == np.float32
    np.testing.assert_allclose(single, reference, rtol=2e-5, atol=2e-5 * reference.max())


@pytest.mark.parametrize("kernel", [psf.sqrt_psf(23), "random"], ids=["1/sqrt", "random"])
def test_accelerated_device_code_on_numpy_is_the_cpu_engines_accelerated_iteration(rng, kernel):
    # the same Biggs-Andrews rule (extrapolation from the previous estimate, alpha from the last two steps, clipped
    # to [0, 1]) as restoration's FFT engine, run in float64 on both sides
    kernel = rng.random((4, 6)) if isinstance(kernel, str) else kernel
    image = blurred_scene(rng, (48, 71), kernel)
    cpu = restoration.richardson_lucy(image, kernel, 15, accelerate=True, engine="fft")
    ours = gpu.richardson_lucy_on_device(image, kernel, 15, device="cpu", dtype=np.float64, accelerate=True)
    np.testing.assert_allclose(ours, cpu, rtol=1e-9, atol=1e-12)
    plain = gpu.richardson_lucy_on_device(image, kernel, 15, device="cpu", dtype=np.float64)
    assert np.max(np.abs(ours - plain)) > 1e-3 * float(plain.max())  # the extrapolation did move the estimate


def test_device_code_refuses_bad_input(rng):
    image = rng.random((20, 30))
    with pytest.raises(ValueError, match="unknown device"):
        gpu.richardson_lucy_on_device(image, psf.sqrt_psf(5), device="tpu")
    with pytest.raises(ValueError, match="non-negative"):
        gpu.richardson_lucy_on_device(-image, psf.sqrt_psf(5), device="cpu")
    with pytest.raises(ValueError, match="larger than the image"):
        gpu.richardson_lucy_on_device(image, np.ones((1, 40)), device="cpu")
    with pytest.raises(ValueError, match="num_iter"):
        gpu.richardson_lucy_on_device(image, psf.sqrt_psf(5), 0, device="cpu")
    with pytest.raises(ValueError, match="dtype"):
        gpu.richardson_lucy_on_device(image, psf.sqrt_psf(5), device="cpu", dtype=np.int32)


@pytest.mark.skipif(CUDA_ERROR is None, reason="a CUDA device is present: the refusal cannot be seen here")
def test_cuda_without_a_device_says_why(rng):
    with pytest.raises(RuntimeError, match="device='cuda'"):
        gpu.richardson_lucy_on_device(rng.random((20, 30)), psf.sqrt_psf(5), device="cuda")


@pytest.mark.skipif(CUDA_ERROR is not None, reason=f"no GPU path here: {CUDA_ERROR}")
def test_cuda_matches_the_reference(rng):
    kernel = psf.sqrt_psf(41)
    image = blurred_scene(rng, (256, 300), kernel)
    reference = restoration.richardson_lucy_reference(image, kernel, 10)
    ours = gpu.richardson_lucy_on_device(image, kernel, 10, device="cuda", dtype=np.float64)
    np.testing.assert_allclose(ours, reference, rtol=1e-9, atol=1e-12)


def test_richardson_lucy_refuses_options_the_device_path_lacks(rng):
    image = rng.random((20, 30)).astype(np.float32)
    with pytest.raises(ValueError, match=r"drop tol=0.001, stop='discrepancy'"):
        restoration.richardson_lucy(image, psf.sqrt_psf(5), 5, device="cuda", tol=1e-3, stop="discrepancy")
    with pytest.raises(ValueError, match="boundary='zero'"):
        restoration.richardson_lucy(image, psf.sqrt_psf(5), 5, device="cuda", boundary="zero")
    with pytest.raises(ValueError, match="one 2D image"):
        restoration.richardson_lucy(np.stack([image, image]), psf.sqrt_psf(5), 5, device="cuda")


@pytest.mark.skipif(CUDA_ERROR is None, reason="a CUDA device is present: the refusal cannot be seen here")
def test_richardson_lucy_on_cuda_without_a_device_says_why(rng):
    with pytest.raises(RuntimeError, match="device='cuda'"):
        restoration.richardson_lucy(rng.random((20, 30)), psf.sqrt_psf(5), 5, device="cuda")


@pytest.mark.skipif(CUDA_ERROR is not None, reason=f"no GPU path here: {CUDA_ERROR}")
def test_richardson_lucy_on_cuda_matches_the_cpu_engines(rng):
    kernel = psf.sqrt_psf(41)
    image = blurred_scene(rng, (256, 300), kernel).astype(np.float32)
    calls = []
    ours = restoration.richardson_lucy(image, kernel, 10, device="cuda", progress=lambda i, n: calls.append(i))
    theirs = restoration.richardson_lucy(image, kernel, 10)
    assert ours.dtype == np.float32 and calls == list(range(1, 11))
    np.testing.assert_allclose(ours, theirs, rtol=1e-4, atol=1e-4 * float(theirs.max()))


def test_deconvolve_refuses_what_the_device_path_lacks(rng):
    image = rng.random((20, 30)).astype(np.float32)
    with pytest.raises(ValueError, match="method 'rl' only"):
        restoration.deconvolve(image, psf.sqrt_psf(5), "tv", device="cuda")
    with pytest.raises(ValueError, match="drop tol=0.01"):
        restoration.deconvolve(image, psf.sqrt_psf(5), device="cuda", tol=0.01)
    with pytest.raises(ValueError, match="unknown device"):
        restoration.deconvolve(image, psf.sqrt_psf(5), device="tpu")


def test_deconvolve_on_a_device_runs_the_device_code_and_records_it(rng, monkeypatch):
    # numpy stands in for CuPy (the same array code; what a GPU runs is checked below where there is one)
    original = gpu.array_module
    monkeypatch.setattr(gpu, "array_module", lambda device: np if device == "cuda" else original(device))
    kernel = psf.sqrt_psf(23)
    image = blurred_scene(rng, (48, 71), kernel).astype(np.float32)
    calls = []
    run = restoration.deconvolve(image, kernel, num_iter=7, device="cuda", progress=lambda i, n: calls.append(i))
    expected = gpu.richardson_lucy_on_device(image, kernel, 7, device="cpu")
    np.testing.assert_array_equal(run.image, expected)
    assert run.iterations == 7 and calls == list(range(1, 8))
    assert run.parameters["device"] == "cuda" and run.parameters["engine"] == "fft"
    assert run.parameters["boundary"] == "valid" and run.parameters["stop"] == "iterations"


@pytest.mark.skipif(CUDA_ERROR is None, reason="a CUDA device is present: the refusal cannot be seen here")
def test_deblur_cli_on_cuda_without_a_device_says_why_and_writes_nothing(rng, tmp_path, capsys):
    from lensmotion.cli import main
    from lensmotion.image_io import write_image

    source = tmp_path / "in.tif"
    write_image(source, rng.random((20, 30)).astype(np.float32))
    out = tmp_path / "out.tif"
    code = main(["deblur", str(source), "--out", str(out), "--psf-length", "5", "--device", "cuda"])
    assert code != 0 and not out.exists()
    assert "--device cuda: device='cuda'" in capsys.readouterr().err


@pytest.mark.skipif(CUDA_ERROR is not None, reason=f"no GPU path here: {CUDA_ERROR}")
def test_deconvolve_on_cuda_matches_the_cpu_engines(rng):
    kernel = psf.sqrt_psf(41)
    image = blurred_scene(rng, (256, 300), kernel).astype(np.float32)
    ours = restoration.deconvolve(image, kernel, num_iter=10, device="cuda")
    theirs = restoration.deconvolve(image, kernel, num_iter=10)
    assert ours.parameters["device"] == "cuda"
    np.testing.assert_allclose(ours.image, theirs.image, rtol=1e-4, atol=1e-4 * float(theirs.image.max()))


@pytest.mark.skipif(CUDA_ERROR is not None, reason=f"no GPU path here: {CUDA_ERROR}")
def test_accelerated_rl_on_cuda_matches_the_cpu_fft_engine(rng):
    kernel = rng.random((5, 7))
    image = blurred_scene(rng, (128, 150), kernel)
    ours = gpu.richardson_lucy_on_device(image, kernel, 12, device="cuda", dtype=np.float64, accelerate=True)
    cpu = restoration.richardson_lucy(image, kernel, 12, accelerate=True, engine="fft")
    np.testing.assert_allclose(ours, cpu, rtol=1e-8, atol=1e-11)
