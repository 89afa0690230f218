"""Coded exposure: Raskar's code (T7), the gated-shutter PSF, the coded capture, the band figures and the deblur."""

import math

import numpy as np
import pytest

from lensmotion import coded, designers, psf, scenes
from lensmotion.capture import capture_program
from lensmotion.coded import CodedExposure
from lensmotion.sensor import SensorParams, flat_field_dn_mean, flat_field_dn_variance

EXPOSURE_S = 0.3
CODE = np.array([int(c) for c in coded.RASKAR_CODE], dtype=float)


def _runs(code, value):
    longest = current = 0
    for chip in code:
        current = current + 1 if chip == value else 0
        longest = max(longest, current)
    return longest


def _moving_bar(shape, velocity_px_per_s, *, left=None, width=12, level=0.8, background=0.1):
    """A bar layer moving along x over a flat background, and the sharp composite at t = 0."""
    alpha = np.zeros(shape)
    left = shape[1] // 3 if left is None else left
    alpha[:, left:left + width] = 1.0
    layer = scenes.Layer(np.full(shape, level), alpha, (velocity_px_per_s, 0.0), "bar")
    scene = scenes.Scene(np.full(shape, background), (layer,), "moving-bar")
    return scene, scene.composite()


def _psnr_db(estimate, truth):
    return 10 * math.log10(1.0 / float(np.mean((np.asarray(estimate, float) - truth) ** 2)))


# T7 -----------------------------------------------------------------------------------------------------------------

def test_raskar_code_properties_t7():
    assert len(coded.RASKAR_CODE) == 52 and CODE.sum() == 26
    assert _runs(CODE, 1) == 4 and _runs(CODE, 0) == 5
    spectrum_4096 = coded.code_dft_magnitude(coded.RASKAR_CODE, 4096)
    assert spectrum_4096[0] == pytest.approx(26.0)
    assert spectrum_4096.min() == pytest.approx(1.324, abs=1e-3)
    assert coded.code_dft_magnitude(coded.RASKAR_CODE, 52).min() == pytest.approx(1.972, abs=1e-3)
    omega = 2 * np.pi * np.argmin(spectrum_4096) / 4096
    assert min(omega, 2 * np.pi - omega) == pytest.approx(2 * np.pi - 3.656, abs=2e-3)


def test_a_52_chop_box_has_exact_zeros():
    box = coded.code_dft_magnitude("1" * 52, 52)
    assert box[0] == pytest.approx(52.0)
    assert np.all(box[1:] < 1e-12)
    assert coded.code_dft_magnitude("1" * 52, 4096).min() < 1e-12
    assert coded.code_dft_magnitude(CodedExposure.raskar(EXPOSURE_S), 52).min() > 1.9


# CodedExposure ------------------------------------------------------------------------------------------------------

def test_coded_exposure_timings_and_intervals():
    exposure = CodedExposure.raskar(EXPOSURE_S)
    assert exposure.code == tuple(int(c) for c in coded.RASKAR_CODE)
    assert exposure.chop_s == pytest.approx(EXPOSURE_S / 52)
    assert exposure.open_fraction == 0.5 and exposure.open_s == pytest.approx(0.15)
    intervals = exposure.open_intervals_s() / exposure.chop_s
    np.testing.assert_allclose(intervals[:3], [[0, 1], [2, 3], [7, 10]], atol=1e-12)
    assert np.sum(intervals[:, 1] - intervals[:, 0]) == pytest.approx(26)
    again = CodedExposure(exposure.to_dict()["code"], exposure.to_dict()["exposure_s"])
    assert again == exposure
    assert CodedExposure((1, 0, 1), 0.003).open_fraction == pytest.approx(2 / 3)
    assert CodedExposure.box(EXPOSURE_S).open_fraction == 1.0


@pytest.mark.parametrize("code, exposure_s, message", [
    ("", 0.3, "non-empty"),
    ((), 0.3, "empty"),
    ("1021", 0.3, "'0' and '1'"),
    ((1, 2, 0), 0.3, "numbers 0"),
    ((True, False), 0.3, "numbers 0"),
    ((1, "1"), 0.3, "numbers 0"),
    ("0000", 0.3, "no open chop"),
    ("1", 0.0, "positive"),
    ("1", -0.3, "positive"),
    ("1", float("nan"), "positive"),
    ("1", "0.3", "number of seconds"),
    ("1", 0.3000005, "whole number of microseconds"),
    ("1" * 52, 0.001, "shorter than the 100 us"),
    ("1", 601.0, "longer than"),
])
def test_coded_exposure_refuses_bad_input(code, exposure_s, message):
    with pytest.raises(ValueError, match=message):
        CodedExposure(code, exposure_s)


# coded_psf ----------------------------------------------------------------------------------------------------------

def test_coded_psf_of_a_still_object_is_a_delta():
    for splat in ("bilinear", "area"):
        kernel = coded.coded_psf(CodedExposure.raskar(EXPOSURE_S), 0.0, splat=splat)
        assert kernel.kernel.shape == (1, 1) and kernel.origin_rc == (0.0, 0.0)
        assert kernel.kernel[0, 0] == pytest.approx(1.0)


def test_one_chop_per_pixel_gives_the_code_itself():
    exposure = CodedExposure.raskar(EXPOSURE_S)
    velocity = 1.0 / exposure.chop_s
    aligned = coded.coded_psf(exposure, velocity, splat="area", start_px=(-0.5, 0.0))
    assert aligned.origin_rc == (0.0, 0.0)
    np.testing.assert_allclose(aligned.kernel[0], CODE / 26, atol=1e-12)
    vertical = coded.coded_psf(exposure, (0.0, velocity), splat="area", start_px=(0.0, -0.5))
    np.testing.assert_allclose(vertical.kernel[:, 0], CODE / 26, atol=1e-12)
    # Chips straddling two pixels: each chip shares its light equally between them (both bin functions).
    straddling = (np.r_[CODE, 0] + np.r_[0, CODE]) / 52
    for splat in ("area", "bilinear"):
        np.testing.assert_allclose(coded.coded_psf(exposure, velocity, splat=splat).kernel[0], straddling, atol=1e-12)
    # Centred chips seen through the tent: 1/8, 3/4, 1/8 of each chip.
    tent = coded.coded_psf(exposure, velocity, start_px=(-0.5, 0.0))
    assert tent.origin_rc == (0.0, 1.0)
    np.testing.assert_allclose(tent.kernel[0], np.convolve(CODE, [0.125, 0.75, 0.125]) / 26, atol=1e-12)


def test_box_area_kernel_of_non_integer_length_is_the_exact_pixel_integral():
    exposure = CodedExposure.box(EXPOSURE_S)
    length_px = 7.3
    kernel = coded.coded_psf(exposure, length_px / EXPOSURE_S, splat="area")
    expected = np.array([0.5, 1, 1, 1, 1, 1, 1, 0.8]) / length_px
    np.testing.assert_allclose(kernel.kernel[0], expected, atol=1e-12)
    assert kernel.origin_rc == (0.0, 0.0)


@pytest.mark.parametrize("velocity", [(1.7 / (EXPOSURE_S / 52), 0.0), (-2.3 / (EXPOSURE_S / 52), 0.0), (600.0, 250.0)])
def test_coded_psf_matches_densely_sampled_path_psf(velocity):
    """A different route: psf.path_psf of a still lens, sampled 2000 times per chop during the open chops only."""
    exposure = CodedExposure.raskar(EXPOSURE_S)
    per_chop = 2000
    open_chops = np.flatnonzero(CODE)
    times_s = ((open_chops[:, None] + (np.arange(per_chop)[None, :] + 0.5) / per_chop) * exposure.chop_s).ravel()
    positions = np.full((times_s.size, 2), 2048.0)
    for splat, tolerance in (("bilinear", 1e-5), ("area", 2e-3)):
        exact = coded.coded_psf(exposure, velocity, splat=splat)
        sampled = psf.path_psf(times_s, positions, velocity, splat=splat)
        assert exact.kernel.shape == sampled.kernel.shape and exact.origin_rc == sampled.origin_rc
        assert np.abs(exact.kernel - sampled.kernel).sum() < tolerance
        assert exact.kernel.sum() == pytest.approx(1.0, abs=1e-12)


def test_coded_psf_centroid_and_mirror_symmetry():
    exposure = CodedExposure.raskar(EXPOSURE_S)
    mean_open_time_s = np.mean((np.flatnonzero(CODE) + 0.5) * exposure.chop_s)
    velocity = (611.0, -237.0)
    kernel = coded.coded_psf(exposure, velocity)
    assert kernel.shift_px == pytest.approx((velocity[0] * mean_open_time_s, velocity[1] * mean_open_time_s), abs=1e-9)
    forward = coded.coded_psf(exposure, 333.0)
    backward = coded.coded_psf(exposure, -333.0)
    np.testing.assert_allclose(backward.kernel[0], forward.kernel[0, ::-1], atol=1e-12)
    assert backward.origin_rc == (0.0, forward.kernel.shape[1] - 1.0)


def test_coded_psf_refuses_bad_input():
    exposure = CodedExposure.raskar(EXPOSURE_S)
    with pytest.raises(ValueError, match="CodedExposure"):
        coded.coded_psf("1010", 100.0)
    with pytest.raises(ValueError, match="splat"):
        coded.coded_psf(exposure, 100.0, splat="nearest")
    with pytest.raises(ValueError, match="velocity_px_per_s"):
        coded.coded_psf(exposure, (1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match="velocity_px_per_s"):
        coded.coded_psf(exposure, float("inf"))
    with pytest.raises(ValueError, match="four sensors"):
        coded.coded_psf(exposure, 1e12)


# capture_coded ------------------------------------------------------------------------------------------------------

def test_a_half_open_code_collects_half_the_light_and_its_shot_noise():
    sensor = SensorParams()
    scene = scenes.Scene(np.full((64, 64), 0.3))
    raskar = coded.capture_coded(scene, CodedExposure.raskar(EXPOSURE_S), rng=5, workers=1, sensor=sensor)
    box = coded.capture_coded(scene, CodedExposure.box(EXPOSURE_S), rng=5, workers=1, sensor=sensor)
    assert raskar.photons_per_unit == pytest.approx(0.5 * box.photons_per_unit)
    assert raskar.metadata["full_scale_photons_per_s"] == box.metadata["full_scale_photons_per_s"]
    assert raskar.metadata["coded_exposure"]["open_fraction"] == 0.5
    assert raskar.metadata["exposure_s"] == EXPOSURE_S
    for result in (raskar, box):
        signal_e = 0.3 * result.photons_per_unit * sensor.quantum_efficiency
        dn = result.dn.astype(float)
        assert dn.mean() == pytest.approx(flat_field_dn_mean(signal_e, EXPOSURE_S, sensor), abs=0.5)
        assert dn.var() == pytest.approx(flat_field_dn_variance(signal_e, EXPOSURE_S, sensor), rel=0.08)
        assert result.to_radiance().mean() == pytest.approx(0.3, rel=0.005)
    # A rescaled box frame would have a quarter of the box's variance; the coded frame has the half-signal's.
    box_signal_e = 0.3 * box.photons_per_unit * sensor.quantum_efficiency
    assert raskar.dn.astype(float).var() > 1.5 * 0.25 * flat_field_dn_variance(box_signal_e, EXPOSURE_S, sensor)


def test_coded_capture_of_a_moving_bar_is_the_sharp_bar_convolved_with_coded_psf():
    exposure = CodedExposure.raskar(EXPOSURE_S)
    velocity = 150.0
    shape = (16, 256)
    scene, sharp = _moving_bar(shape, velocity, left=60)
    result = coded.capture_coded(scene, exposure, optics_sigma_px=0.0, noise=False, workers=1)
    kernel = coded.coded_psf(exposure, velocity)
    assert np.abs(result.kernels["bar"].kernel - kernel.kernel).sum() < 2e-3
    assert result.kernels["bar"].origin_rc == kernel.origin_rc
    assert result.kernels["background"].kernel.shape == (1, 1)
    taps = kernel.kernel[0]
    expected = np.array([np.convolve(row, taps)[:shape[1]] for row in sharp])
    interior = slice(taps.size, shape[1] - taps.size)
    contrast = 0.7
    assert np.abs(result.irradiance[:, interior] - expected[:, interior]).max() < 2e-3 * contrast
    noisy = coded.capture_coded(scene, exposure, optics_sigma_px=0.0, rng=11, workers=1)
    residual = noisy.to_radiance()[:, interior] - expected[:, interior]
    sensor = SensorParams()
    gain = sensor.gain_e_per_dn / (sensor.quantum_efficiency * noisy.photons_per_unit)
    level_e = expected[:, interior] * noisy.photons_per_unit * sensor.quantum_efficiency
    predicted = np.sqrt(np.mean([flat_field_dn_variance(e, EXPOSURE_S, sensor) for e in level_e.ravel()[::7]])) * gain
    assert abs(residual.mean()) < 0.2 * predicted
    assert residual.std() == pytest.approx(predicted, rel=0.15)


def test_an_all_open_code_reproduces_the_capture_through_a_held_lens():
    velocity = 300.0
    scene, _ = _moving_bar((16, 256), velocity, left=40)
    box = coded.capture_coded(scene, CodedExposure.box(EXPOSURE_S), noise=False, workers=1)
    held = capture_program(scene, designers.hold(EXPOSURE_S), noise=False, workers=1, rng=1)
    assert box.photons_per_unit == pytest.approx(held.photons_per_unit)
    assert np.abs(box.irradiance - held.irradiance).max() < 2e-3
    assert np.abs(box.dn.astype(int) - held.dn.astype(int)).max() <= 1


def test_capture_coded_refuses_bad_input():
    scene = scenes.Scene(np.full((16, 16), 0.3))
    with pytest.raises(ValueError, match="CodedExposure"):
        coded.capture_coded(scene, "1010")
    with pytest.raises(ValueError, match="full_scale_photons_per_s"):
        coded.capture_coded(scene, CodedExposure.raskar(EXPOSURE_S), full_scale_photons_per_s=0.0)


# band figures -------------------------------------------------------------------------------------------------------

def test_figures_of_a_delta():
    for band in ((0.0, 0.5), (0.1, 0.3)):
        assert coded.mtf_minimum([1.0], band) == pytest.approx(1.0)
        assert coded.deconvolution_noise_gain([1.0], band) == pytest.approx(1.0)
        assert coded.deconvolution_noise_gain([1.0], band, regularization=0.25) == pytest.approx(0.8)


def test_box_mtf_zeros_at_multiples_of_one_over_length_t6():
    length = 16
    box = np.ones(length) / length
    assert coded.mtf_minimum(box) < 1e-12
    assert coded.deconvolution_noise_gain(box) == math.inf
    for k in range(1, length // 2 + 1):
        centre = k / length
        band = (centre - 1e-3, min(0.5, centre + 1e-3))
        assert coded.mtf_minimum(box, band, n_frequencies=2001 if k < length // 2 else 1001) < 1e-9
    edge = 0.9 / length
    dirichlet = abs(math.sin(math.pi * edge * length) / (length * math.sin(math.pi * edge)))
    assert coded.mtf_minimum(box, (0.0, edge)) == pytest.approx(dirichlet, rel=1e-9)


def test_noise_gain_of_a_two_tap_kernel_is_the_closed_form():
    # |H|^2 = a^2 + b^2 + 2 a b cos(2 pi f): its mean inverse over the whole band is 1 / (a^2 - b^2).
    a, b = 0.75, 0.25
    assert coded.deconvolution_noise_gain([a, b]) == pytest.approx(1 / math.sqrt(a * a - b * b), rel=1e-6)
    assert coded.mtf_minimum([a, b]) == pytest.approx(a - b)


def test_mtf_minimum_of_the_code_is_its_dft_minimum():
    assert coded.mtf_minimum(CODE / 26) == pytest.approx(coded.code_dft_magnitude(CODE, 4096).min() / 26, abs=1e-6)
    assert coded.mtf_minimum(coded.coded_psf(CodedExposure.raskar(EXPOSURE_S), 1.0 / (EXPOSURE_S / 52),
                                             splat="area", start_px=(-0.5, 0.0))) == pytest.approx(1.324 / 26, abs=1e-4)


def test_two_pixel_chips_multiply_the_code_spectrum_by_a_cosine():
    exposure = CodedExposure.raskar(EXPOSURE_S)
    kernel = coded.coded_psf(exposure, 2.0 / exposure.chop_s, splat="area", start_px=(-0.5, 0.0))
    np.testing.assert_allclose(kernel.kernel[0], np.repeat(CODE, 2) / 52, atol=1e-12)
    band = (0.0, 0.2)
    frequencies = np.linspace(*band, 1025)
    chips = np.arange(52)
    code_spectrum = np.abs(np.exp(-2j * np.pi * 2 * frequencies[:, None] * chips[None, :]) @ CODE)
    expected = np.min(code_spectrum * np.abs(np.cos(np.pi * frequencies))) / 26
    assert coded.mtf_minimum(kernel, band, n_frequencies=1025) == pytest.approx(expected, rel=1e-9)
    # Each 2 px chip is a 2 px box: a zero at 0.5 cycles/px that the code cannot fill.
    assert coded.mtf_minimum(kernel, (0.45, 0.5)) < 1e-12


def test_coded_beats_box_of_the_same_length_within_its_velocity_range():
    exposure = CodedExposure.raskar(EXPOSURE_S)
    box = CodedExposure.box(EXPOSURE_S)
    band = (0.0, 0.45)
    for velocity in (52.0, 104.0, 150.0):
        coded_kernel = coded.coded_psf(exposure, velocity)
        box_kernel = coded.coded_psf(box, velocity)
        assert coded.mtf_minimum(coded_kernel, band) > 10 * coded.mtf_minimum(box_kernel, band)
        assert coded.deconvolution_noise_gain(coded_kernel, band) < 0.2 * coded.deconvolution_noise_gain(box_kernel,
                                                                                                         band)


def test_band_figures_refuse_bad_input():
    with pytest.raises(ValueError, match="band"):
        coded.mtf_minimum([1.0], (0.3, 0.2))
    with pytest.raises(ValueError, match="band"):
        coded.mtf_minimum([1.0], (0.0, 0.6))
    with pytest.raises(ValueError, match="1D"):
        coded.mtf_minimum(np.ones((2, 2)))
    with pytest.raises(ValueError, match="non-zero sum"):
        coded.deconvolution_noise_gain([0.0, 0.0])
    with pytest.raises(ValueError, match="regularization"):
        coded.deconvolution_noise_gain([1.0], regularization=-1.0)


# deblur_coded -------------------------------------------------------------------------------------------------------

def test_deblur_passes_white_noise_with_the_predicted_gain():
    """A different route to the noise gain: deblur pure white noise and measure its rms away from the edges."""
    kernel = coded.coded_psf(CodedExposure.raskar(EXPOSURE_S), 150.0)
    noise = np.random.default_rng(2).standard_normal((32, 768))
    length = kernel.kernel.shape[1]
    for regularization in (1e-3, 1e-2):
        estimate, info = coded.deblur_coded(noise, kernel, regularization=regularization, workers=1, full_output=True)
        assert info["converged"]
        measured = estimate[:, 2 * length:-2 * length].std()
        predicted = coded.deconvolution_noise_gain(kernel, regularization=regularization)
        assert measured == pytest.approx(predicted, rel=0.05)


def test_deblur_inverts_the_valid_blur_of_a_patch():
    """Noise-free data made by numpy's convolution; the estimate is exact up to the null space decaying from the edges."""
    rng = np.random.default_rng(4)
    sharp = np.full((24, 512), 0.4)
    sharp[4:20, 200:280] += 0.3 * rng.random((16, 80))
    middle = slice(192, 320)
    for velocity, splat, start_px in ((173.0, "area", (-0.5, 0.0)), (150.0, "bilinear", (0.0, 0.0))):
        kernel = coded.coded_psf(CodedExposure.raskar(EXPOSURE_S), (velocity, 0.0), splat=splat, start_px=start_px)
        taps = kernel.kernel[0]
        blurred = np.array([np.convolve(row, taps)[:512] for row in sharp])
        estimate, info = coded.deblur_coded(blurred, kernel, regularization=1e-8, tol=1e-10, max_iter=2000, workers=1,
                                            full_output=True)
        assert info["converged"] and info["relative_residual"] <= 1e-10
        assert np.abs(estimate[:, middle] - sharp[:, middle]).max() < 0.005
        assert np.abs(blurred[:, middle] - sharp[:, middle]).max() > 0.25
        centred = coded.deblur_coded(blurred, kernel.centred(), regularization=1e-8, tol=1e-10, max_iter=2000,
                                     workers=1)
        np.testing.assert_allclose(centred, estimate, atol=1e-6)


@pytest.mark.parametrize("velocity", [(0.0, -150.0), (80.0, 40.0)])
def test_deblur_inverts_vertical_and_diagonal_blur(velocity):
    """2D kernels: data made by scipy's fftconvolve of the scene extended by its edge values."""
    from scipy.signal import fftconvolve

    kernel = coded.coded_psf(CodedExposure.raskar(EXPOSURE_S), velocity)
    taps = kernel.kernel
    origin = [int(v) for v in kernel.origin_rc]
    margins = [3 * n + 8 for n in taps.shape]
    shape = (40 + 2 * margins[0], 40 + 2 * margins[1])
    patch = (slice(margins[0], margins[0] + 40), slice(margins[1], margins[1] + 40))
    sharp = np.full(shape, 0.4)
    sharp[patch] += 0.3 * np.random.default_rng(1).random((40, 40))
    extended = np.pad(sharp, ((taps.shape[0],) * 2, (taps.shape[1],) * 2), mode="edge")
    full = fftconvolve(extended, taps, mode="full")
    rows, cols = taps.shape[0] + origin[0], taps.shape[1] + origin[1]
    blurred = full[rows:rows + shape[0], cols:cols + shape[1]]
    estimate = coded.deblur_coded(blurred, kernel, regularization=1e-6, tol=1e-8, max_iter=3000, workers=1)
    error = np.sqrt(np.mean((estimate[patch] - sharp[patch]) ** 2))
    assert error < 0.005
    assert np.sqrt(np.mean((blurred[patch] - sharp[patch]) ** 2)) > 20 * error


def test_deblurring_a_coded_capture_with_the_right_kernel_beats_the_box_kernel_and_the_box_exposure():
    velocity = 150.0
    shape = (32, 320)
    scene, sharp = _moving_bar(shape, velocity)
    exposure = CodedExposure.raskar(EXPOSURE_S)
    box = CodedExposure.box(EXPOSURE_S)
    coded_capture = coded.capture_coded(scene, exposure, optics_sigma_px=0.0, rng=3, workers=1)
    box_capture = coded.capture_coded(scene, box, optics_sigma_px=0.0, rng=3, workers=1)
    region = (slice(None), slice(60, 260))
    observed = coded_capture.to_radiance()
    right = coded.deblur_coded(observed, coded_capture.kernels["bar"], workers=1)
    wrong = coded.deblur_coded(observed, coded.coded_psf(box, velocity), workers=1)
    from_box = coded.deblur_coded(box_capture.to_radiance(), box_capture.kernels["bar"], workers=1)
    psnr = {name: _psnr_db(image[region], sharp[region]) for name, image in
            (("right", right), ("wrong", wrong), ("box", from_box), ("blurred", observed))}
    assert psnr["right"] > psnr["blurred"] + 8
    assert psnr["right"] > psnr["wrong"] + 8
    assert psnr["right"] > psnr["box"] + 2


def test_deblur_dtype_and_refusals():
    image = np.random.default_rng(0).random((16, 64)).astype(np.float32)
    assert coded.deblur_coded(image, [0.5, 0.5], workers=1).dtype == np.float32
    assert coded.deblur_coded(image.astype(np.float64), [1.0]).dtype == np.float64
    np.testing.assert_allclose(coded.deblur_coded(image, [1.0], regularization=1e-9), image, atol=1e-6)
    with pytest.raises(ValueError, match="regularization"):
        coded.deblur_coded(image, [0.5, 0.5], regularization=0.0)
    with pytest.raises(ValueError, match="larger than the image"):
        coded.deblur_coded(image, np.ones(65))
    with pytest.raises(ValueError, match="2D"):
        coded.deblur_coded(image[0], [1.0])
    with pytest.raises(ValueError, match="pixel grid"):
        coded.deblur_coded(image, psf.PathPSF(np.ones((1, 3)) / 3, (0.0, 0.5)))
