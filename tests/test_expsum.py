"""Exponential-sum PSFs: the fit against 1/sqrt, the native recursive blur against scipy, and RL with the engine."""

import numpy as np
import pytest
import scipy.signal

from lensmotion import expsum, native_rl, restoration
from lensmotion.psf import sqrt_psf
from lensmotion.restoration import NoiseModel, choose_engine, deconvolve, richardson_lucy_reference

needs_native = pytest.mark.skipif(not native_rl.available(), reason="native library liblensrl not built "
                                  "(cmake --build build/firmware-host; LENSMOTION_RL_LIB)")


def closed_form(length):
    taps = 1 / np.sqrt(np.arange(1, length + 1))
    return taps / taps.sum()


def test_fit_of_the_papers_psf_is_within_its_stated_error_of_the_closed_form():
    terms = expsum.fit(closed_form(178))
    measured = np.max(np.abs(terms.taps() - closed_form(178)) / closed_form(178))
    assert terms.relative_error == pytest.approx(measured, rel=1e-9)
    assert measured <= expsum.DEFAULT_TOLERANCE
    assert terms.terms <= 8
    assert np.all((terms.rates > 0) & (terms.rates < 1)) and np.all(np.diff(terms.rates) > 0)


def test_a_looser_tolerance_takes_fewer_terms_and_stays_within_it():
    tight = expsum.fit(sqrt_psf(178), tolerance=1e-5)
    loose = expsum.fit(sqrt_psf(178), tolerance=1e-3)
    assert loose.terms < tight.terms
    assert tight.relative_error <= 1e-5 < loose.relative_error <= 1e-3


@pytest.mark.parametrize("taps, message", [
    (np.random.default_rng(3).random(60) + 0.1, "no sum of at most"),
    (np.exp(-np.linspace(-3, 3, 41) ** 2), "no sum of at most"),
    (np.r_[1.0, 0.0, 0.5], "positive"),
    (np.ones((3, 3)), "1D"),
])
def test_fit_refuses_what_it_cannot_approximate(taps, message):
    with pytest.raises(ValueError, match=message):
        expsum.fit(taps)


def test_blur_reference_is_scipy_same_mode_and_its_transpose():
    rng = np.random.default_rng(0)
    x, y = rng.random((3, 40)), rng.random((3, 40))
    taps = rng.random(9)
    np.testing.assert_allclose(expsum.blur_reference(x, taps), [scipy.signal.convolve(r, taps, "same") for r in x])
    assert np.vdot(expsum.blur_reference(x, taps), y) == pytest.approx(
        np.vdot(x, expsum.blur_reference(y, taps, adjoint=True)))


@needs_native
@pytest.mark.parametrize("adjoint", [False, True])
@pytest.mark.parametrize("length, centre", [(178, 88), (179, 89), (20, 0), (20, 19)])
def test_native_blur_matches_scipy_within_the_fit_error(length, centre, adjoint):
    rng = np.random.default_rng(length + centre)
    image = rng.random((37, 500)).astype(np.float32)  # 37 rows: the last block of 8 lanes is partial
    terms = expsum.fit(closed_form(length))
    out = np.empty_like(image)
    native_rl.exp_blur(image, out, terms.rates, terms.weights, length, centre, adjoint=adjoint)
    # the recursion is the approximant's blur, to float32 rounding ...
    approximant = expsum.blur_reference(image, terms.taps(), centre, adjoint=adjoint)
    np.testing.assert_allclose(out, approximant, rtol=2e-6, atol=1e-7)
    # ... and, the image being non-negative, within the fit's relative error of the exact blur, pixel by pixel, plus
    # the float32 states' rounding: a few units of float32 resolution of the largest value in the row
    exact = expsum.blur_reference(image, closed_form(length), centre, adjoint=adjoint)
    rounding = 8 * np.finfo(np.float32).eps * exact.max(axis=1, keepdims=True)
    assert np.all(np.abs(out - exact) <= terms.relative_error * exact + rounding)


@needs_native
@pytest.mark.parametrize("adjoint", [False, True])
def test_a_dark_region_beside_a_bright_one_keeps_its_relative_precision(adjoint):
    # A value leaves the recursion's window by subtraction: in a float32 state, the rounding of a bright band stays
    # behind for as long as a term remembers (measured: 5 % of a region 60000 times darker, with every term in
    # float32). The slow terms are split into blocks and subtract nothing, so the dark region after the band keeps
    # about 1e-6.
    rng = np.random.default_rng(1)
    image = (rng.random((16, 3000)) * 1000 + 10).astype(np.float32)
    image[:, 1000:1300] = 60000
    image[:, 1300:] = 1.0
    if adjoint:
        image = image[:, ::-1].copy()  # the adjoint runs backwards: the dark region after the band is on the left
    terms = expsum.fit(closed_form(178))
    out = np.empty_like(image)
    native_rl.exp_blur(image, out, terms.rates, terms.weights, 178, 88, adjoint=adjoint)
    approximant = expsum.blur_reference(image, terms.taps(), 88, adjoint=adjoint)
    dark = (slice(None), slice(1300 + 178, None)) if not adjoint else (slice(None), slice(0, 3000 - 1300 - 178))
    assert np.max(np.abs(out[dark] - approximant[dark]) / approximant[dark]) < 1e-5


@needs_native
@pytest.mark.parametrize("adjoint", [False, True])
@pytest.mark.parametrize("cols", [1, 50, 89, 90, 177, 178, 179, 267, 356, 357, 1000])
def test_the_split_slow_terms_are_exact_across_block_boundaries(cols, adjoint):
    # the slow terms restart every 178 columns of the recursion (which starts centre columns beyond the row for the
    # blur): rows shorter than a block, ending on a boundary or just past it
    image = np.random.default_rng(cols).random((9, cols)).astype(np.float32) + 0.01
    terms = expsum.fit(closed_form(178))
    assert np.any(1 / (1 - terms.rates) > 32)  # the fit has slow terms, which the kernel splits
    out = np.empty_like(image)
    native_rl.exp_blur(image, out, terms.rates, terms.weights, 178, 88, adjoint=adjoint)
    approximant = expsum.blur_reference(image, terms.taps(), 88, adjoint=adjoint)
    np.testing.assert_allclose(out, approximant, rtol=3e-6)


_KERNELS_SCRIPT = """
import sys
import numpy as np
from lensmotion import expsum, native_rl
length, centre, folder = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
taps = 1 / np.sqrt(np.arange(1, length + 1))
terms = expsum.fit(taps / taps.sum())
image = np.load(folder + "/image.npy")
outputs = {}
for adjoint in (False, True):
    outputs[f"blur{int(adjoint)}"] = out = np.empty_like(image)
    native_rl.exp_blur(image, out, terms.rates, terms.weights, length, centre, adjoint=adjoint)
outputs["step"] = estimate = image.copy()
native_rl.exp_step(estimate, (image * 0.9 + 0.05).astype(np.float32), terms.rates, terms.weights, length, centre,
                   region=(2, 19, 30, 650), support=(10, 690))
np.savez(sys.argv[4], **outputs)
"""


@needs_native
@pytest.mark.parametrize("length, centre", [(178, 88), (20, 19), (40, 3)])
def test_the_portable_kernels_agree_with_the_vector_ones(tmp_path, length, centre):
    # LENSRL_PORTABLE=1 selects the plain C kernels (what runs without AVX2 and FMA), in a fresh process each
    import os
    import subprocess
    import sys

    np.save(tmp_path / "image.npy", np.random.default_rng(length).random((21, 700)).astype(np.float32))
    results = {}
    for portable in ("", "1"):
        target = tmp_path / f"out{portable}.npz"
        subprocess.run([sys.executable, "-c", _KERNELS_SCRIPT, str(length), str(centre), str(tmp_path), str(target)],
                       check=True, env=dict(os.environ, LENSRL_PORTABLE=portable))
        results[portable] = np.load(target)
    for name in ("blur0", "blur1", "step"):
        vector, portable = results[""][name], results["1"][name]
        np.testing.assert_allclose(portable, vector, rtol=2e-5, atol=1e-7 * np.abs(vector).max())


# term sets beyond the kernels specialised at compile time (at most 8 with tails, 4 without): counts at run time
MANY_TERMS = {
    "untailed": (np.array([0.05, 0.1, 0.2, 0.3, 0.4, 0.5]), np.array([0.3, -0.1, 0.2, 0.1, -0.05, 0.2])),
    "tailed": (np.linspace(0.9, 0.999, 10), np.linspace(0.02, 0.1, 10)),
    "both": (np.r_[0.1, 0.2, 0.3, 0.4, 0.5, np.linspace(0.9, 0.999, 9)], np.r_[[0.1] * 5, [0.01] * 9]),
}


@needs_native
@pytest.mark.parametrize("adjoint", [False, True])
@pytest.mark.parametrize("terms", sorted(MANY_TERMS))
def test_native_blur_with_many_terms_matches_scipy(terms, adjoint):
    rates, weights = MANY_TERMS[terms]
    image = np.random.default_rng(5).random((6, 700)).astype(np.float32)
    out = np.empty_like(image)
    native_rl.exp_blur(image, out, rates, weights, 178, 60, adjoint=adjoint)
    taps = (rates[np.newaxis, :] ** np.arange(178)[:, np.newaxis]) @ weights
    expected = np.array([scipy.signal.convolve(row, taps[::-1] if adjoint else taps, "full")[
        (177 - 60 if adjoint else 60):][:700] for row in image.astype(np.float64)])
    np.testing.assert_allclose(out, expected, rtol=1e-5, atol=1e-6 * np.abs(expected).max())


@needs_native
def test_native_exponential_adjoint_is_the_transpose_of_the_blur():
    rng = np.random.default_rng(8)
    x = rng.random((9, 300)).astype(np.float32)
    y = rng.random((9, 300)).astype(np.float32)
    rates, weights = np.array([0.2, 0.7, 0.97, 0.999]), np.array([0.5, -0.1, 0.3, 0.05])
    hx, hty = np.empty_like(x), np.empty_like(y)
    native_rl.exp_blur(x, hx, rates, weights, 120, 40)
    native_rl.exp_blur(y, hty, rates, weights, 120, 40, adjoint=True)
    assert np.vdot(hx.astype(np.float64), y) == pytest.approx(np.vdot(x.astype(np.float64), hty), rel=1e-6)


@needs_native
@pytest.mark.parametrize("adjoint", [False, True])
def test_native_exponential_blur_has_no_drift_after_a_bright_value_leaves(adjoint):
    # a subtracting float32 state would keep about 1e6 * 6e-8 = 0.06 of the bright pixel once it has left the window,
    # 60 times the background; the split slow terms keep nothing measurable
    image = np.full((5, 2000), 1e-3, dtype=np.float32)
    image[:, -1 if adjoint else 0] = 1e6
    terms = expsum.fit(closed_form(178))
    out = np.empty_like(image)
    native_rl.exp_blur(image, out, terms.rates, terms.weights, 178, 88, adjoint=adjoint)
    far = out[:, 300:-300]
    np.testing.assert_allclose(far, 1e-3 * terms.taps().sum(), rtol=1e-5)


@needs_native
def test_native_exponential_kernels_refuse_bad_arguments():
    image = np.ones((4, 50), np.float32)
    out = np.empty_like(image)
    with pytest.raises(ValueError, match=r"rates must lie in \(0, 1\)"):
        native_rl.exp_blur(image, out, [1.0], [1.0], 10, 4)
    with pytest.raises(ValueError, match="centre"):
        native_rl.exp_blur(image, out, [0.5], [1.0], 10, 10)
    with pytest.raises(ValueError, match="refused"):
        native_rl.exp_step(image.copy(), image, [0.5], [1.0], 10, 4, region=(0, 4, 0, 60), support=(0, 50))
    with pytest.raises(TypeError, match="float32"):
        native_rl.exp_blur(image.astype(np.float64), out, [0.5], [1.0], 10, 4)


def blurred_scene(kernel, shape=(24, 300), seed=0):
    rng = np.random.default_rng(seed)
    kernel = np.atleast_2d(kernel)
    scene = rng.random((shape[0] + kernel.shape[0] - 1, shape[1] + kernel.shape[1] - 1)) + 0.1
    return scipy.signal.fftconvolve(scene, kernel / kernel.sum(), mode="valid").astype(np.float32)


@needs_native
@pytest.mark.parametrize("length", [60, 178])
def test_rl_with_exponentials_matches_the_plain_reference_within_the_fit_error(length):
    kernel = closed_form(length)[np.newaxis]
    blurred = blurred_scene(kernel)
    iterations = 12
    reference = richardson_lucy_reference(blurred, kernel, iterations)
    result = deconvolve(blurred, kernel, num_iter=iterations, engine="exponentials")
    error = result.parameters["psf_error"]
    assert result.parameters["engine"] == "exponentials" and 0 < error <= expsum.DEFAULT_TOLERANCE
    # each iteration's factor H^T(y / Hx) / H^T 1 moves by at most about 3 error (three blurs); float32 adds ~1e-5
    bound = 3 * iterations * error + 2e-5
    assert np.max(np.abs(result.image - reference)) / np.max(reference) <= bound


@needs_native
@pytest.mark.parametrize("options", [dict(boundary="zero"), dict(accelerate=True, tol=1e-9), dict(method="tv"),
                                     dict(vertical=True)])
def test_rl_with_exponentials_agrees_with_the_fft_engine(options):
    options = dict(options)
    kernel = sqrt_psf(100)[np.newaxis]
    blurred = blurred_scene(kernel, seed=4)
    if options.pop("vertical", False):
        kernel, blurred = kernel.T, np.ascontiguousarray(blurred.T)
    fft = deconvolve(blurred, kernel, num_iter=3, engine="fft", **options)
    ours = deconvolve(blurred, kernel, num_iter=3, engine="exponentials", **options)
    assert ours.parameters["engine"] == "exponentials"
    np.testing.assert_allclose(ours.image, fft.image, rtol=1e-4, atol=1e-4 * float(fft.image.max()))
    if options.get("tol"):
        assert ours.relative_change == pytest.approx(fft.relative_change, rel=1e-3)


@needs_native
def test_discrepancy_stop_with_exponentials_sees_the_same_fit_as_the_fft_engine():
    kernel = sqrt_psf(80)[np.newaxis]
    rng = np.random.default_rng(2)
    clean = blurred_scene(kernel, seed=5) * 1000 + 100
    noisy = rng.poisson(clean).astype(np.float32)
    noise = NoiseModel(gain_e_per_dn=1.0, read_noise_dn=1.0)
    runs = [deconvolve(noisy, kernel, num_iter=50, engine=engine, stop="discrepancy", noise=noise, accelerate=True)
            for engine in ("fft", "exponentials")]
    assert runs[1].iterations == runs[0].iterations < 50
    assert runs[1].parameters["discrepancy"] == pytest.approx(runs[0].parameters["discrepancy"], rel=1e-3)


@needs_native
def test_auto_takes_exponentials_for_the_papers_psf_and_reports_the_fit_error():
    name, terms, reason = choose_engine(sqrt_psf(178))
    assert name == "exponentials"
    assert terms.relative_error <= restoration.EXPONENTIAL_TOLERANCE
    assert f"{terms.relative_error:.2e}" in reason


@needs_native
def test_a_psf_that_does_not_fit_falls_back_to_fft_with_the_reason():
    kernel = np.random.default_rng(1).random(64) + 0.1
    name, terms, reason = choose_engine(kernel)
    assert (name, terms) == ("fft", None)
    assert "no sum of at most" in reason
    with pytest.raises(ValueError, match="engine='exponentials' cannot serve.*no sum of at most"):
        choose_engine(kernel, engine="exponentials")
    blurred = blurred_scene(kernel[np.newaxis])
    assert deconvolve(blurred, kernel, num_iter=2).parameters["engine"] == "fft"


@pytest.mark.parametrize("kwargs, message", [(dict(boundary="reflect"), "circular"),
                                             (dict(dtype=np.float64), "float32"),
                                             (dict(psf=np.ones((5, 5))), "1D PSFs")])
def test_exponentials_refuse_what_they_cannot_serve(kwargs, message):
    kwargs = dict(kwargs)
    psf = kwargs.pop("psf", sqrt_psf(178))
    with pytest.raises(ValueError, match=message):
        choose_engine(psf, engine="exponentials", **kwargs)


def test_without_the_native_library_auto_uses_ffts_and_exponentials_refuse(monkeypatch):
    monkeypatch.setattr(native_rl, "available", lambda: False)
    name, _, reason = choose_engine(sqrt_psf(178))
    assert name == "fft" and "not installed" in reason
    with pytest.raises(ValueError, match="not installed"):
        choose_engine(sqrt_psf(178), engine="exponentials")
    blurred = blurred_scene(sqrt_psf(50)[np.newaxis], shape=(8, 120))
    result = deconvolve(blurred, sqrt_psf(50), num_iter=3)
    assert result.parameters["engine"] == "fft"
    reference = richardson_lucy_reference(blurred, sqrt_psf(50), 3)
    assert np.max(np.abs(result.image - reference)) / np.max(reference) < 1e-4


def exp_step_reference(estimate, data, taps, centre, region, support, previous=None, alpha=0.0,
                       inverse_variance=None, inverse_norm=None, factor=None, gradient=None, eps=1e-12):
    """One exp_step in float64 numpy (expsum.blur_reference with the approximant's taps): the new estimate, previous,
    gradient and the five sums."""
    x = estimate.astype(np.float64)
    sums = np.zeros(5)
    new_previous = None
    if previous is not None:
        new_previous = x.copy()
        x = np.maximum(x + alpha * (x - previous), 0)
    r0, r1, c0, c1 = region
    inside = np.zeros(x.shape, bool)
    inside[r0:r1, c0:c1] = True
    on_support = np.zeros(x.shape[1], bool)
    on_support[support[0]:support[1]] = True
    blurred = expsum.blur_reference(np.where(on_support, x, 0), taps, centre)
    ratio = np.where(inside, data / np.maximum(blurred, eps), 0)
    if inverse_variance is not None:
        sums[4] = np.sum(np.where(inside, (data - blurred) ** 2 * inverse_variance, 0))
    correction = np.where(on_support, expsum.blur_reference(ratio, taps, centre, adjoint=True), 0)
    if inverse_norm is not None:
        correction = correction * inverse_norm
    if factor is not None:
        correction = correction * factor
    change = x * (correction - 1)
    new_gradient = None
    if gradient is not None:
        sums[0], sums[1] = np.vdot(change, gradient), np.vdot(gradient, gradient)
        new_gradient = change
    updated = np.maximum(x * correction, 0)
    sums[2], sums[3] = np.sum(change[inside] ** 2), np.sum(updated[inside] ** 2)
    return updated, new_previous, new_gradient, sums


@needs_native
@pytest.mark.parametrize("case", ["plain", "accelerated", "noise", "norm_plane", "factor", "rows", "narrow", "short",
                                  "many_terms"])
def test_native_exp_step_is_one_rl_iteration(case):
    # every option of the fused kernel against numpy in float64: 23 rows (a partial last block of 4), a data region
    # inside a padded grid, the support reaching past the data by the PSF (the 'valid' model)
    rng = np.random.default_rng(len(case))
    rows, cols, length = 23, 400, 61
    terms = expsum.fit(closed_form(length))
    centre = 30
    region, support = [0, rows, 70, 330], (70 + centre - length + 1, 330 + centre)
    if case == "rows":
        region[:2] = [5, 18]  # rows outside the region: ratio 0 there, no chi-square or change sums
    if case == "narrow":
        support = (70, 330)  # the 'zero' model
    if case == "short":
        rows, length, centre = 3, 7, 0  # fewer rows than lanes; a PSF shorter than the tails' cut-off
        terms = expsum.fit(closed_form(length))
        region, support = [0, rows, 20, 380], (20 - length + 1, 380)
    if case == "many_terms":
        rates, weights = MANY_TERMS["both"]
        terms = expsum.ExponentialSum(rates, weights / ((rates[np.newaxis] ** np.arange(length)[:, np.newaxis])
                                                       @ weights).sum(), length, 0.0)
    estimate = np.zeros((rows, cols), np.float32)
    estimate[:, support[0]:support[1]] = rng.random((rows, support[1] - support[0])) + 0.5
    data = (rng.random((rows, cols)) + 0.5).astype(np.float32)
    options = {}
    if case == "accelerated":
        options.update(previous=np.where(estimate > 0, estimate * 0.9, 0).astype(np.float32), alpha=0.4,
                       gradient=(rng.random((rows, cols)) - 0.5).astype(np.float32))
    if case == "noise":
        options["inverse_variance"] = (rng.random((rows, cols)) + 0.1).astype(np.float32)
    options["inverse_norm"] = (rng.random(cols) + 0.5).astype(np.float32)
    if case == "norm_plane":
        options["inverse_norm"] = (rng.random((rows, cols)) + 0.5).astype(np.float32)
    if case == "factor":
        options["factor"] = (rng.random((rows, cols)) + 0.5).astype(np.float32)
    expected, previous, gradient, sums = exp_step_reference(estimate, data, terms.taps(), centre, region, support,
                                                            **options)
    ours = estimate.copy()
    native = {key: value.copy() if isinstance(value, np.ndarray) else value for key, value in options.items()}
    got = np.zeros(5)
    for start, stop in ((0, min(9, rows)), (min(9, rows), rows)):  # two bands, the first ending mid-block
        if stop > start:
            native_rl.exp_step(ours, data, terms.rates, terms.weights, length, centre, rows=(start, stop),
                               region=region, support=support, sums_change=True, sums=got, **native)
    np.testing.assert_allclose(ours, expected, rtol=1e-5, atol=1e-6)
    if previous is not None:
        np.testing.assert_array_equal(native["previous"], previous.astype(np.float32))
    if gradient is not None:
        np.testing.assert_allclose(native["gradient"], gradient, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(got, sums, rtol=1e-4, atol=1e-9)
