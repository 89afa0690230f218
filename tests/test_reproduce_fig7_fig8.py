"""Tests of Fig. 7's deblurring-quality and PSF-size measures and of Fig. 8's noise gain at matched restoration."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import convolve1d, gaussian_filter

from lensmotion.psf import sqrt_psf
from lensmotion.reproduce.fig7 import (aligned_rms, deblurring_error_ratio, head_interior, ramp_width_px)
from lensmotion.reproduce.fig8 import iterations_to_target, noise_gain, restoration_rmse
from lensmotion.restoration import richardson_lucy

SHAPE = (48, 320)


def _texture(rng, shape=SHAPE):
    """A smooth positive texture (radiance about 0.2-0.6)."""
    field = gaussian_filter(rng.standard_normal(shape), 2.0)
    return 0.4 + 0.2 * field / np.abs(field).max()


def _blur(image, kernel):
    """Blur along x with the origin Richardson-Lucy uses for ``kernel`` (tap (L - 1) // 2)."""
    kernel = np.asarray(kernel, dtype=float)
    origin = (kernel.size - 1) // 2 - kernel.size // 2
    return convolve1d(image, kernel / kernel.sum(), axis=1, mode="reflect", origin=origin)


def _deblur(image, kernel, iterations=30):
    return richardson_lucy(image.astype(np.float32), kernel, iterations, workers=1).astype(np.float64)


@pytest.fixture(scope="module")
def scene(rng_module):
    return _texture(rng_module)


@pytest.fixture(scope="module")
def rng_module():
    return np.random.default_rng(7)



def _rows(result, text):
    rows = [c for c in result.comparisons if text in c.quantity]
    assert rows, f"no comparison mentions {text!r}"
    return rows


def _t_ms(comparison):
    return int(comparison.quantity.split("T=")[1].split(" ")[0])


# Fig. 7: measures


def test_ramp_width_of_sqrt_psf_and_box():
    # The 1/sqrt kernel's mass below xi is sqrt(xi / N): 10% at 0.01 N and 90% at 0.81 N, a ramp of 0.8 N.
    for n in (89, 178, 267):
        assert ramp_width_px(sqrt_psf(n, kind="pixel_integrated")) == pytest.approx(0.8 * n, abs=1.0)
    # A box spreads its mass evenly: 80% of its length.
    assert ramp_width_px(np.ones(100)) == pytest.approx(80.0, abs=1.0)
    # Leading and trailing zeros do not change the width.
    assert ramp_width_px(np.r_[np.zeros(7), np.ones(100), np.zeros(30)]) == pytest.approx(80.0, abs=1.0)
    with pytest.raises(ValueError, match="non-negative"):
        ramp_width_px(np.zeros(5))


def test_head_interior_is_the_shrunk_ellipse_inside_the_matte():
    grid_r, grid_c = np.ogrid[:200, :300]
    matte = (((grid_r - 100) / 60.0) ** 2 + ((grid_c - 140) / 50.0) ** 2 <= 1).astype(float)
    interior = head_interior(matte, 0.75)
    assert interior.sum() == pytest.approx(0.75 ** 2 * (matte >= 0.5).sum(), rel=0.03)
    assert not np.any(interior & (matte < 0.5))
    assert np.array_equal(head_interior(matte, 1.0), matte >= 0.5)
    with pytest.raises(ValueError, match="coverage"):
        head_interior(np.zeros((10, 10)))


def test_aligned_rms_finds_the_shift_and_skips_shifts_leaving_the_image(scene):
    mask = np.zeros(SHAPE, bool)
    mask[10:40, 100:160] = True
    shifted = np.roll(scene, 37, axis=1)
    rms, shift = aligned_rms(shifted, scene, mask, range(-60, 61))
    assert (rms, shift) == (pytest.approx(0.0, abs=1e-12), 37)
    # Only shifts that keep the mask's columns inside the image are scored (here 37 is out of reach).
    rms, shift = aligned_rms(shifted, scene, mask, range(150, 200))
    assert 150 <= shift <= 160 and rms > 0.01
    with pytest.raises(ValueError, match="no shift"):
        aligned_rms(shifted, scene, mask, [400])


def test_deblurring_error_ratio_of_a_static_head_against_itself_is_one(scene, rng_module):
    kernel = sqrt_psf(40)
    capture = _blur(scene, kernel) + rng_module.normal(0.0, 0.004, SHAPE)
    deblurred = _deblur(np.clip(capture, 0, None), kernel)
    mask = np.zeros(SHAPE, bool)
    mask[8:40, 80:240] = True
    quality = deblurring_error_ratio(deblurred, deblurred, scene, mask, range(-30, 31))
    assert quality.ratio == 1.0 and quality.moving_shift_px == quality.static_shift_px
    assert quality.static_rms > 0
    # An exactly invariant kernel: the moving object's deblur is the static one displaced; the ratio stays 1.
    displaced = np.roll(deblurred, 12, axis=1)
    quality = deblurring_error_ratio(displaced, deblurred, scene, mask, range(-30, 31))
    assert quality.ratio == pytest.approx(1.0, abs=1e-12) and quality.moving_shift_px - quality.static_shift_px == 12


def test_deblurring_error_ratio_grows_when_the_kernel_is_not_the_static_one(scene, rng_module):
    # A subject whose kernel is not the static 1/sqrt one (here a box of the same length, as in ordinary motion
    # blur) is restored worse by the static PSF than the static subject.
    kernel = sqrt_psf(40)
    mask = np.zeros(SHAPE, bool)
    mask[8:40, 80:240] = True
    noise = [rng_module.normal(0.0, 0.004, SHAPE) for _ in range(2)]
    static = _deblur(np.clip(_blur(scene, kernel) + noise[0], 0, None), kernel)
    moving = _deblur(np.clip(_blur(scene, np.ones(40)) + noise[1], 0, None), kernel)
    quality = deblurring_error_ratio(moving, static, scene, mask, range(-40, 41))
    assert quality.ratio > 1.5, quality


# Fig. 8: matched restoration


def _fig8_inputs(scene, rng, length_px, sigma=0.004):
    kernel = sqrt_psf(length_px)
    blurred = _blur(scene, kernel)
    draws = [np.clip(blurred + rng.normal(0.0, sigma, SHAPE), 0, None) for _ in range(2)]
    core = (slice(4, SHAPE[0] - 4), slice(40, SHAPE[1] - 40))
    return kernel, blurred, draws, core


def test_iterations_to_target_returns_the_fewest_iterations(scene, rng_module):
    kernel, blurred, _, core = _fig8_inputs(scene, rng_module, 48)
    target = restoration_rmse(blurred, scene, kernel, 9, core, 3)
    iterations, rmse, reached = iterations_to_target(blurred, scene, kernel, target, core, 3)
    assert reached and iterations <= 9 and rmse <= target
    assert restoration_rmse(blurred, scene, kernel, iterations - 1, core, 3) > target
    # A target below what RL reaches within the cap is reported as not reached, at the cap.
    iterations, rmse, reached = iterations_to_target(blurred, scene, kernel, 1e-9, core, 3, max_iterations=5)
    assert (iterations, reached) == (5, False) and rmse > 1e-9
    with pytest.raises(ValueError, match="max_iterations"):
        iterations_to_target(blurred, scene, kernel, target, core, 3, max_iterations=0)


def test_noise_gain_of_identical_draws_is_refused(scene, rng_module):
    kernel, blurred, draws, core = _fig8_inputs(scene, rng_module, 24)
    with pytest.raises(ValueError, match="identical"):
        noise_gain([draws[0], draws[0]], kernel, 5, core)
    _, capture_noise, _ = noise_gain(draws, kernel, 5, core)
    assert capture_noise == pytest.approx(0.004 * 2 ** 0.5, rel=0.1), "the two draws' difference has sqrt(2) sigma"


def test_matched_restoration_noise_gain_grows_with_n_for_sqrt_psf_blurs(scene):
    # The paper's claim in its simplest form: pure 1/sqrt blurs of one scene with Gaussian noise, each deblurred
    # until the noise-free capture reaches the error the longest PSF reaches in 10 iterations. A longer PSF needs
    # more iterations to get there and amplifies the noise more.
    rng = np.random.default_rng(3)
    inputs = {n: _fig8_inputs(scene, rng, n) for n in (12, 24, 48)}
    kernel, blurred, _, core = inputs[48]
    target = restoration_rmse(blurred, scene, kernel, 10, core, 3)
    iterations, gains = [], []
    for kernel, blurred, draws, core in inputs.values():
        count, _, reached = iterations_to_target(blurred, scene, kernel, target, core, 3)
        assert reached
        iterations.append(count)
        gains.append(noise_gain(draws, kernel, count, core)[0])
    assert iterations[0] < iterations[1] < iterations[2] <= 10, iterations
    assert gains[0] < gains[1] < gains[2], gains
    # At a fixed count the order is the other way round: the reason the fixed-count gain is not the comparison.
    fixed = [noise_gain(draws, kernel, 30, core)[0] for kernel, _, draws, core in inputs.values()]
    assert fixed[0] > fixed[2], fixed


# The experiments (quick mode)


@pytest.mark.native
@pytest.mark.slow
def test_fig7_rows_judge_size_and_deblurring_with_the_invariance_margin(quick):
    result = quick("fig7")
    sizes = {_t_ms(c): c for c in _rows(result, "PSF size on the moving head")}
    qualities = {_t_ms(c): c for c in _rows(result, "deblurring error of the moving head")}
    assert set(sizes) == set(qualities) == {300, 400, 500}
    for comparison in result.comparisons:
        if "static PSF length" not in comparison.quantity:
            assert "r = v/v_max = " in comparison.quantity, comparison.quantity
    margins = {t: float(c.quantity.split("r = v/v_max = ")[1].split(";")[0].split(")")[0]) for t, c in sizes.items()}
    assert margins[300] < margins[400] < 1 < margins[500]
    # A head beyond v_max at 500 ms has r >= 0.8 at 400 ms (eq. 3): its kernel keeps the vertex but spreads the
    # share r over (1 + r)^2 N, so its best-fit N is not 'about the same' as the static one, and the row says so.
    assert margins[400] >= 0.8 and sizes[400].lensmotion > 1.25 and not sizes[400].agrees
    assert sizes[500].lensmotion > sizes[400].lensmotion > sizes[300].lensmotion
    # Deblurring quality: the head beyond v_max is restored clearly worse than inside the range.
    assert qualities[500].lensmotion >= 1.5 and qualities[500].agrees
    assert qualities[500].lensmotion > max(qualities[300].lensmotion, qualities[400].lensmotion)
    assert all(c.basis == "prediction" for c in (*sizes.values(), *qualities.values()))
    verdicts = _rows(result, "motion invariance covers")
    assert all(c.basis == "calibrated" and c.parameter == "subject_distance_m (Z)" for c in verdicts)
    assert not any("last > 2" in c.tolerance for c in result.comparisons)


@pytest.mark.native
def test_fig8_noise_gain_at_matched_restoration_is_a_prediction_in_the_papers_direction(quick):
    result = quick("fig8")
    (row,) = _rows(result, "noise amplification of RL at matched restoration")
    assert row.basis == "prediction" and row.tolerance.startswith("strictly increasing")
    gains = [float(value) for value in row.lensmotion.split(" < ")]
    assert row.agrees == bool(np.all(np.diff(gains) > 0))
    table = next(t for t in result.tables if t.title.startswith("PSF length, contrast and noise gain"))
    iterations = [r[table.headers.index("iterations at matched restoration")] for r in table.rows]
    assert iterations[-1] <= 30 and iterations == sorted(iterations)
    by_construction = [c for c in result.comparisons if c.basis == "by_construction"]
    assert {c.quantity.split(" ")[0] for c in by_construction} == {"MTF", "amplification"}
