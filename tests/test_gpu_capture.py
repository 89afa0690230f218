"""The device capture (lensmotion.gpu_capture): its array code run with numpy against the CPU capture and the
sensor's closed forms, and on CUDA where a GPU and CuPy are present."""

import numpy as np
import pytest
import scipy.ndimage

from lensmotion import designers, gpu, gpu_capture
from lensmotion.capture import capture, lens_path_from_program, optics_kernel
from lensmotion.scenes import Layer, Scene
from lensmotion.sensor import SensorParams, flat_field_dn_mean, flat_field_dn_variance, prnu_pattern

CUDA_ERROR = gpu.device_error("cuda")


def _scene(rng, shape=(150, 190)):
    background = scipy.ndimage.gaussian_filter(rng.random(shape), 1.0) * 0.6 + 0.1
    matte = np.zeros(shape)
    matte[30:110, 20:90] = 1.0
    matte[50:70, 40:60] = 0.4
    edge = np.zeros(shape)
    edge[100:, 150:] = 1.0  # cut by the frame's corner
    layers = (Layer(rng.random(shape) + 0.2, matte, (500.0, 150.0), "middle"),
              Layer(rng.random(shape) * 0.8, edge, (-300.0, 0.0), "corner"))
    return Scene(background, layers)


@pytest.mark.parametrize("axis, sigma_px", [("x", 0.5), ("y", 0.0), ("x", 1.2)])
def test_the_device_model_run_with_numpy_is_the_cpu_capture(axis, sigma_px):
    scene = _scene(np.random.default_rng(2))
    path = lens_path_from_program(designers.parabolic(0.1, 300, 12, axis=axis))
    reference = capture(scene, path, noise=False, optics_sigma_px=sigma_px)
    image = gpu_capture.render_on_device(scene, reference.kernels, optics_kernel(sigma_px, 1.0), device="cpu")
    assert image.shape == scene.shape and image.dtype == np.float32
    np.testing.assert_allclose(image, reference.irradiance, rtol=0, atol=2e-5 * float(reference.irradiance.max()))


@pytest.mark.parametrize("mean_signal_e", [300.0, 12000.0])
def test_the_device_sensor_run_with_numpy_has_the_closed_form_mean_and_variance(mean_signal_e):
    sensor = SensorParams()
    shape = (400, 500)
    photons_per_unit = 20000.0
    image = np.full(shape, mean_signal_e / (sensor.quantum_efficiency * photons_per_unit), dtype=np.float32)
    frame_dn = gpu_capture.expose_on_device(image, 0.3, sensor, photons_per_unit, prnu_pattern(shape, sensor), 7,
                                            device="cpu")
    assert frame_dn.dtype == np.uint16 and frame_dn.shape == shape
    frame = frame_dn.astype(float)
    assert frame.mean() == pytest.approx(flat_field_dn_mean(mean_signal_e, 0.3, sensor), rel=2e-3)
    assert frame.var() == pytest.approx(flat_field_dn_variance(mean_signal_e, 0.3, sensor), rel=0.05)
    saturated = gpu_capture.expose_on_device(np.full(shape, 1e3, dtype=np.float32), 0.3, sensor, photons_per_unit,
                                             prnu_pattern(shape, sensor), 7, device="cpu")
    assert saturated.dtype == np.uint16 and np.all(saturated == sensor.max_dn)


def test_capture_refuses_an_unknown_device():
    scene = _scene(np.random.default_rng(0), (40, 60))
    with pytest.raises(ValueError, match="unknown device"):
        capture(scene, lens_path_from_program(designers.parabolic(0.1, 100, 4)), device="tpu")


@pytest.mark.skipif(CUDA_ERROR is None, reason="a CUDA device is present: the refusal cannot be seen here")
def test_capture_on_cuda_without_a_gpu_says_why():
    scene = _scene(np.random.default_rng(0), (40, 60))
    with pytest.raises(RuntimeError, match="cuda"):
        capture(scene, lens_path_from_program(designers.parabolic(0.1, 100, 4)), device="cuda")


@pytest.mark.skipif(CUDA_ERROR is not None, reason=f"no CUDA capture here: {CUDA_ERROR}")
def test_capture_on_cuda_matches_the_cpu_capture_and_the_sensor_model():
    scene = _scene(np.random.default_rng(3))
    path = lens_path_from_program(designers.parabolic(0.1, 300, 12))
    reference = capture(scene, path, noise=False)
    on_device = capture(scene, path, noise=False, device="cuda")
    np.testing.assert_allclose(on_device.irradiance, reference.irradiance, rtol=0, atol=2e-5 * float(reference.irradiance.max()))
    noisy = capture(scene, path, rng=1, device="cuda")
    assert noisy.metadata["device"] == "cuda"
    assert abs(noisy.dn.astype(float).mean() - capture(scene, path, rng=1).dn.astype(float).mean()) < 1.0
