"""Tests of lensmotion.restoration: agreement with scikit-image, boundaries, quality, acceleration, Wiener, TV-RL."""

import numpy as np
import pytest
from scipy.ndimage import convolve, convolve1d
from scipy.signal import convolve as signal_convolve
from skimage import data, transform
from skimage.metrics import peak_signal_noise_ratio, structural_similarity
from skimage.restoration import richardson_lucy as skimage_richardson_lucy

from lensmotion.psf import sqrt_psf
from lensmotion.restoration import deconvolve, fft_length, richardson_lucy, richardson_lucy_tv, wiener, working_dtype


def compact_scene(shape=(48, 80), rng=0):
    """Random texture inside a zero border wider than the test PSFs (so zero boundaries are exact)."""
    rng = np.random.default_rng(rng)
    scene = np.zeros(shape)
    scene[12:-12, 16:-16] = rng.random((shape[0] - 24, shape[1] - 32)) + 0.2
    return scene


def camera(size=192):
    """skimage's camera, downscaled, float64 in [0, 1]."""
    return transform.resize(data.camera().astype(float) / 255.0, (size, size), anti_aliasing=True)


ODD_PSFS = {
    "row_sqrt": sqrt_psf(15)[np.newaxis, :],
    "column_box": np.ones((11, 1)) / 11,
    "2d_random": np.random.default_rng(3).random((5, 7)),
}


@pytest.mark.parametrize("name", sorted(ODD_PSFS))
def test_agrees_with_skimage_on_its_boundary_model(name):
    psf = ODD_PSFS[name] / ODD_PSFS[name].sum()
    blurred = np.maximum(signal_convolve(compact_scene(), psf, mode="same"), 0)
    expected = skimage_richardson_lucy(blurred, psf, 15, clip=False)
    ours = richardson_lucy(blurred, psf, 15, boundary="zero", flux_preserving=False, initial=0.5)
    np.testing.assert_allclose(ours, expected, rtol=1e-7, atol=1e-9)
    ours32 = richardson_lucy(blurred.astype(np.float32), psf, 15, boundary="zero", flux_preserving=False,
                             initial=0.5)
    np.testing.assert_allclose(ours32, expected, rtol=2e-4, atol=2e-5)


def test_stack_is_deconvolved_plane_by_plane():
    psf = sqrt_psf(9)
    planes = np.stack([compact_scene(rng=seed) for seed in range(3)])
    blurred = convolve1d(planes, psf, axis=2, mode="reflect")
    stacked = richardson_lucy(blurred, psf, 8)
    single = [richardson_lucy(plane, psf, 8) for plane in blurred]
    np.testing.assert_allclose(stacked, np.stack(single), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("dtype, expected", [(np.float16, np.float32), (np.float32, np.float32),
                                             (np.float64, np.float64), (np.uint8, np.float64),
                                             (np.uint16, np.float64)])
def test_dtype_policy(dtype, expected):
    image = (compact_scene() * 100).astype(dtype)
    assert richardson_lucy(image, sqrt_psf(5), 2).dtype == expected
    assert wiener(image, sqrt_psf(5)).dtype == expected
    assert working_dtype(dtype) == expected


def test_vertical_psf_equals_transposed_horizontal_problem():
    psf = sqrt_psf(13)
    scene = camera(96)
    blurred = convolve1d(scene, psf, axis=0, mode="reflect")
    vertical = richardson_lucy(blurred, psf[:, np.newaxis], 12)
    horizontal = richardson_lucy(blurred.T.copy(), psf[np.newaxis, :], 12)
    np.testing.assert_allclose(vertical, horizontal.T, rtol=1e-10, atol=1e-12)


def test_edge_safe_boundaries_do_not_ring_at_edges():
    # A scene that is bright at the edges: a circulant model wraps the right edge onto the left one.
    rows, cols = np.mgrid[0:64, 0:128]
    scene = 0.2 + 0.8 * cols / 127 + 0.05 * np.sin(rows / 3.0)
    psf = sqrt_psf(31)
    blurred = convolve1d(scene, psf, axis=1, mode="reflect", origin=0)
    edge = np.s_[:, list(range(16)) + list(range(112, 128))]
    errors = {boundary: np.abs(richardson_lucy(blurred, psf, 30, boundary=boundary) - scene)[edge].mean()
              for boundary in ("valid", "reflect", "periodic")}
    assert errors["valid"] < 0.02
    assert errors["reflect"] < 0.25 * errors["periodic"]
    assert errors["valid"] < 0.5 * errors["reflect"]


def test_valid_boundary_recovers_the_unseen_border():
    # Observed image = 'valid' part of the blur of a larger scene: no assumption about the outside holds.
    psf = sqrt_psf(21)
    big = camera(160)
    blurred_full = signal_convolve(big, psf[np.newaxis, :], mode="full")
    observed = blurred_full[:, 40:140]
    # observed column n is the blurred value at scene column 40 + n - (L - 1) + (L - 1) // 2 = 30 + n
    truth = big[:, 30:130]
    error_valid = np.abs(richardson_lucy(observed, psf, 40, boundary="valid") - truth)
    error_zero = np.abs(richardson_lucy(observed, psf, 40, boundary="zero") - truth)
    border = np.s_[:, :15]
    assert error_valid[border].mean() < 0.5 * error_zero[border].mean()
    assert error_valid.mean() < 0.05


@pytest.mark.parametrize("boundary", ["periodic", "valid", "zero"])
def test_flux_is_preserved(boundary):
    psf = sqrt_psf(17)
    scene = compact_scene()
    blurred = np.maximum(signal_convolve(scene, psf[np.newaxis, :], mode="same"), 0)
    result = richardson_lucy(blurred, psf * 3.0, 20, boundary=boundary)
    assert result.sum() == pytest.approx(blurred.sum(), rel=1e-6)
    assert result.min() >= 0


def test_deblurring_raises_psnr_and_ssim():
    rng = np.random.default_rng(7)
    sharp = camera(192)
    psf = sqrt_psf(31)
    photons = 1e4
    blurred = rng.poisson(convolve1d(sharp, psf, axis=1, mode="reflect") * photons) / photons
    restored = richardson_lucy(blurred.astype(np.float32), psf, 20)
    psnr_before = peak_signal_noise_ratio(sharp, blurred, data_range=1)
    psnr_after = peak_signal_noise_ratio(sharp, restored, data_range=1)
    ssim_before = structural_similarity(sharp, blurred, data_range=1)
    ssim_after = structural_similarity(sharp, restored.astype(float), data_range=1)
    # measured: PSNR 18.9 -> 25.0 dB, SSIM 0.555 -> 0.751
    assert psnr_after > psnr_before + 5.0
    assert ssim_after > ssim_before + 0.15


def test_acceleration_reaches_quality_in_fewer_iterations():
    sharp = camera(128)
    psf = sqrt_psf(41)
    blurred = convolve1d(sharp, psf, axis=1, mode="reflect")
    error = {(iterations, accelerate): np.abs(richardson_lucy(blurred, psf, iterations, accelerate=accelerate)
                                             - sharp).mean()
             for iterations, accelerate in ((20, False), (40, False), (20, True))}
    # measured mean absolute errors: 0.0477 (20 plain), 0.0418 (40 plain), 0.0377 (20 accelerated)
    assert error[20, True] < 0.85 * error[20, False]
    assert error[20, True] < error[40, False]


def test_tolerance_stops_early_and_progress_is_reported():
    sharp = camera(64)
    psf = sqrt_psf(9)
    blurred = convolve1d(sharp, psf, axis=1, mode="reflect")
    calls = []
    run = deconvolve(blurred, psf, "rl", num_iter=500, tol=1e-3,
                     progress=lambda done, total: calls.append((done, total)))
    assert run.iterations < 500 and run.method == "rl"
    assert run.relative_change < 1e-3
    assert calls == [(k, 500) for k in range(1, run.iterations + 1)]
    step = richardson_lucy(blurred, psf, run.iterations + 1)
    assert np.linalg.norm(step - run.image) / np.linalg.norm(step) < 1e-3
    np.testing.assert_array_equal(richardson_lucy(blurred, psf, run.iterations), run.image)
    np.testing.assert_array_equal(deconvolve(blurred, psf, "tv", num_iter=7, regularization=0.01).image,
                                  richardson_lucy_tv(blurred, psf, 7, regularization=0.01))
    wiener_run = deconvolve(blurred, psf, "wiener", balance=0.02)
    assert wiener_run.iterations is None and wiener_run.parameters["boundary"] == "reflect"
    with pytest.raises(ValueError, match="accelerate is an option of 'rl' only"):
        deconvolve(blurred, psf, "tv", accelerate=True)


def test_threads_do_not_change_the_result():
    psf = sqrt_psf(25)
    blurred = convolve1d(camera(100), psf, axis=1, mode="reflect").astype(np.float32)
    one = richardson_lucy(blurred, psf, 6, accelerate=True, workers=1)
    two = richardson_lucy(blurred, psf, 6, accelerate=True, workers=3)
    np.testing.assert_allclose(one, two, rtol=1e-5, atol=1e-6)


def test_clip_limits_to_one():
    psf = sqrt_psf(7)
    blurred = convolve1d(compact_scene() * 3, psf, axis=1, mode="reflect")
    assert richardson_lucy(blurred, psf, 5, clip=True).max() <= 1.0


def test_wiener_inverts_a_circulant_blur():
    scene = camera(64)
    psf = sqrt_psf(11)
    blurred = convolve1d(scene, psf, axis=1, mode="wrap")
    restored = wiener(blurred, psf, 1e-9, boundary="periodic")
    np.testing.assert_allclose(restored, scene, atol=1e-5)


def test_wiener_inverts_a_circulant_2d_blur():
    scene = camera(64)
    kernel = np.random.default_rng(1).random((3, 5)) + 0.5
    kernel /= kernel.sum()
    restored = wiener(convolve(scene, kernel, mode="wrap"), kernel, 1e-9, boundary="periodic")
    np.testing.assert_allclose(restored, scene, atol=1e-5)


def test_wiener_with_mirror_padding_raises_psnr():
    sharp = camera(96)
    psf = sqrt_psf(15)
    blurred = convolve1d(sharp, psf, axis=1, mode="reflect")
    gain = peak_signal_noise_ratio(sharp, wiener(blurred, psf, 1e-2), data_range=1) - \
        peak_signal_noise_ratio(sharp, blurred, data_range=1)
    assert gain > 3.0  # measured 4.2 dB
    taps = np.exp(-((np.arange(5) - 2) ** 2) / 2.0)
    gaussian = np.outer(taps, taps) / np.outer(taps, taps).sum()
    blurred_2d = convolve(sharp, gaussian, mode="reflect")
    gain_2d = peak_signal_noise_ratio(sharp, wiener(blurred_2d, gaussian, 1e-4), data_range=1) - \
        peak_signal_noise_ratio(sharp, blurred_2d, data_range=1)
    assert gain_2d > 8.0  # measured 12.5 dB


def test_tv_regularisation_beats_plain_rl_on_noisy_data():
    rng = np.random.default_rng(11)
    sharp = camera(128)
    psf = sqrt_psf(21)
    photons = 300.0
    blurred = rng.poisson(convolve1d(sharp, psf, axis=1, mode="reflect") * photons) / photons
    plain = richardson_lucy(blurred, psf, 60)
    regularised = richardson_lucy_tv(blurred, psf, 60, regularization=0.01)
    assert peak_signal_noise_ratio(sharp, regularised, data_range=1) > \
        peak_signal_noise_ratio(sharp, plain, data_range=1) + 1.0
    assert np.allclose(richardson_lucy_tv(blurred, psf, 5, regularization=0.0), richardson_lucy(blurred, psf, 5))


def test_fft_length_is_smooth_and_cache_friendly():
    for minimum in (4872 + 356, 3248 + 356, 1000, 2047, 17):
        n = fft_length(minimum)
        assert n >= minimum
        remaining = n
        for prime in (2, 3, 5, 7):
            while remaining % prime == 0:
                remaining //= prime
        assert remaining == 1
        assert (4 * n) % 4096 != 0 and (4 * (n + 2)) % 4096 != 0


@pytest.mark.parametrize("call, message", [
    (lambda: richardson_lucy(-np.ones((8, 8)), np.ones(3)), "negative"),
    (lambda: richardson_lucy(np.full((8, 8), np.nan), np.ones(3)), "NaN"),
    (lambda: richardson_lucy(np.ones((8, 8)), np.ones(3), boundary="mirror"), "unknown boundary"),
    (lambda: richardson_lucy(np.ones((8, 8)), np.ones((2, 2, 2))), "psf must be"),
    (lambda: richardson_lucy(np.ones((8, 8)), -np.ones(3)), "negative entries"),
    (lambda: richardson_lucy(np.ones((8, 8)), np.ones(30)), "larger than the image"),
    (lambda: richardson_lucy(np.ones(8), np.ones(3)), "image must be"),
    (lambda: richardson_lucy(np.ones((8, 8)), np.ones(3), 0), "num_iter"),
    (lambda: wiener(np.ones((8, 8)), np.ones(3), boundary="valid"), "unknown boundary"),
    (lambda: wiener(np.ones((8, 8)), np.ones(3), balance=0), "balance"),
    (lambda: richardson_lucy_tv(np.ones((8, 8)), np.ones(3), regularization=0.7), "regularization"),
])
def test_bad_input_is_refused_clearly(call, message):
    with pytest.raises(ValueError, match=message):
        call()


@pytest.mark.parametrize("length", [2, 8, 178])
def test_even_length_psf_matches_rl_with_the_exact_adjoint(length):
    """Even-length kernels (the paper's N = 178): lensmotion uses the exact adjoint of its forward blur.

    The reference builds the forward operator as the matrix of ``scipy.signal.convolve(mode='same')`` (zero
    boundary) and iterates RL with that matrix's transpose, which is what scikit-image's flipped-PSF step misses by
    one pixel for even lengths (performance notes).
    """
    rng = np.random.default_rng(length)
    cols = 3 * length + 40
    sharp = rng.uniform(0.2, 1.0, (3, cols))
    psf = 1.0 / np.sqrt(np.arange(1, length + 1))
    psf /= psf.sum()
    forward = np.stack([signal_convolve(unit, psf, mode="same") for unit in np.eye(cols)], axis=1)
    blurred = sharp @ forward.T
    estimate = np.full_like(blurred, 0.5)
    for _ in range(15):
        estimate = estimate * ((blurred / (estimate @ forward.T)) @ forward)
    ours = richardson_lucy(blurred, psf[None, :], 15, boundary="zero", flux_preserving=False, initial=0.5)
    np.testing.assert_allclose(ours, estimate, rtol=1e-7, atol=1e-9)

    sensitivity = np.ones(cols) @ forward
    flux = np.full_like(blurred, 0.5)
    for _ in range(15):
        flux = flux * ((blurred / (flux @ forward.T)) @ forward) / sensitivity
    ours = richardson_lucy(blurred, psf[None, :], 15, boundary="zero", flux_preserving=True, initial=0.5)
    np.testing.assert_allclose(ours, flux, rtol=1e-7, atol=1e-9)
