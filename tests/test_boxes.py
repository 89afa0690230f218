"""Rectangle decompositions of PSFs and the native running-sum kernel, against plain shifted sums and scipy."""

import numpy as np
import pytest
import scipy.signal

from lensmotion import boxes, designers, native_rl
from lensmotion import psf as psf_module
from lensmotion.restoration import choose_engine, deconvolve, richardson_lucy, richardson_lucy_reference

needs_native = pytest.mark.skipif(not native_rl.available(), reason="native library liblensrl not built "
                                  "(cmake --build build/firmware-host; LENSMOTION_RL_LIB)")


def cross_kernel(arm):
    kernel = np.zeros((2 * arm + 1, 2 * arm + 1))
    kernel[arm, :] = 1.0
    kernel[:, arm] = 1.0
    kernel[arm, arm] = 10.0
    return kernel


@pytest.mark.parametrize("kernel", [np.ones((15, 15)), cross_kernel(6), np.ones((1, 178)),
                                    np.arange(1, 13, dtype=float)[::-1].reshape(3, 4)])
def test_exact_decomposition_adds_up_to_the_kernel(kernel):
    decomposition = boxes.decompose(kernel)
    np.testing.assert_array_equal(decomposition.to_array(), kernel)
    assert decomposition.relative_error == 0.0


def test_a_box_is_one_rectangle_and_a_cross_a_few():
    assert len(boxes.decompose(np.ones((15, 15))).weights) == 1
    # the '+': the horizontal arm split around the centre, one vertical rectangle through the centre (bridging it),
    # and the centre's excess over the vertical arm
    decomposition = boxes.decompose(cross_kernel(6))
    assert len(decomposition.weights) == 4
    assert sorted(decomposition.weights) == [1.0, 1.0, 1.0, 9.0]
    assert len({(r0, r1) for r0, r1, _, _ in decomposition.rects}) == 2  # one row group, one column sum


@pytest.mark.parametrize("tolerance", [0.005, 0.02, 0.1])
def test_approximate_decomposition_stays_within_its_budget_and_is_cheaper(tolerance):
    kernel = 1 / np.sqrt(np.arange(1, 179))
    exact = boxes.decompose(kernel)
    approximate = boxes.decompose(kernel, tolerance=tolerance)
    measured = np.abs(approximate.to_array() - kernel[np.newaxis]).sum() / kernel.sum()
    assert approximate.relative_error == pytest.approx(measured)
    assert 0 < approximate.relative_error <= tolerance
    assert approximate.cost_per_pixel() < exact.cost_per_pixel()


def test_the_cross_designers_kernel_takes_a_few_rectangles_within_one_percent():
    kernel = psf_module.program_psf(designers.cross(0.4, 300)).kernel
    approximate = boxes.decompose(kernel, tolerance=0.01)
    assert approximate.relative_error <= 0.01
    assert len(approximate.weights) <= 12


@pytest.mark.parametrize("bad, message", [(np.zeros((3, 3)), "sums to zero"), (-np.ones(3), "non-negative"),
                                          (np.ones((2, 2, 2)), "1D or 2D")])
def test_decompose_refuses_bad_kernels(bad, message):
    with pytest.raises(ValueError, match=message):
        boxes.decompose(bad)


def _random_kernel(rng, shape):
    kernel = rng.integers(0, 3, size=shape).astype(float)
    kernel.flat[rng.integers(kernel.size)] += 1.0
    return kernel


@needs_native
@pytest.mark.parametrize("shape", [(1, 1), (1, 8), (5, 1), (4, 6), (7, 7), (3, 10)])
def test_native_blur_equals_shifted_sums_and_scipy_same_mode(shape):
    rng = np.random.default_rng(sum(shape))
    image = rng.random((37, 53)).astype(np.float32)
    kernel = _random_kernel(rng, shape)
    decomposition = boxes.decompose(kernel)
    offsets, weights = decomposition.offsets(), decomposition.weights.astype(np.float32)
    out = np.zeros_like(image)
    native_rl.box_step(native_rl.BLUR, image, out, offsets, weights)
    np.testing.assert_allclose(out, boxes.box_blur_reference(image, offsets, weights), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(out, scipy.signal.convolve(image.astype(np.float64), kernel, mode="same"),
                               rtol=1e-5, atol=1e-4)


def _mixed_kernel(rng):
    """Random taps, a long one-row run, a tall one-column run and a wide block: every kind of native term."""
    kernel = _random_kernel(rng, (9, 41))
    kernel[4, 3:38] = 2.5
    kernel[:, 30] = 1.5
    kernel[6:9, 5:20] = 0.75
    return kernel


@needs_native
@pytest.mark.parametrize("adjoint", [False, True])
def test_native_blur_across_several_column_spans_equals_shifted_sums(adjoint):
    # 1300 columns: the kernel adds its rectangles up span by span (512 columns), four row taps at a time
    rng = np.random.default_rng(11 + adjoint)
    image = rng.random((29, 1300)).astype(np.float32)
    decomposition = boxes.decompose(_mixed_kernel(rng))
    offsets, weights = decomposition.offsets(adjoint=adjoint), decomposition.weights.astype(np.float32)
    out = np.zeros_like(image)
    native_rl.box_step(native_rl.BLUR, image, out, offsets, weights)
    np.testing.assert_allclose(out, boxes.box_blur_reference(image, offsets, weights), rtol=1e-5, atol=1e-4)


@needs_native
def test_native_ratio_and_update_across_several_column_spans_follow_their_formulas():
    rng = np.random.default_rng(12)
    estimate = (rng.random((31, 1111)) + 0.5).astype(np.float32)
    data = (rng.random(estimate.shape) + 0.5).astype(np.float32)
    inverse_norm = (rng.random(estimate.shape) + 0.5).astype(np.float32)
    decomposition = boxes.decompose(_mixed_kernel(rng))
    weights = decomposition.weights.astype(np.float32)
    region = (3, 27, 40, 1050)
    blurred = boxes.box_blur_reference(estimate, decomposition.offsets(), weights)
    inside = np.zeros(estimate.shape, bool)
    inside[region[0]:region[1], region[2]:region[3]] = True
    expected_ratio = np.where(inside, data / np.maximum(blurred, 1e-12), 0.0)
    ratio = np.zeros_like(estimate)
    native_rl.box_step(native_rl.RATIO, estimate, ratio, decomposition.offsets(), weights, data=data, region=region,
                       eps=1e-12)
    np.testing.assert_allclose(ratio, expected_ratio, rtol=1e-4, atol=1e-7)
    back = boxes.box_blur_reference(ratio, decomposition.offsets(adjoint=True), weights)
    expected_update = np.maximum(estimate * back * inverse_norm, 0)
    updated = estimate.copy()
    native_rl.box_step(native_rl.UPDATE, ratio, updated, decomposition.offsets(adjoint=True), weights,
                       inverse_norm=inverse_norm, region=region)
    np.testing.assert_allclose(updated, expected_update, rtol=1e-4, atol=1e-6)


_PORTABLE_SCRIPT = """
import sys
import numpy as np
from lensmotion import native_rl
image, offsets, weights = (np.load(sys.argv[k]) for k in (1, 2, 3))
out = np.zeros_like(image)
native_rl.box_step(native_rl.BLUR, image, out, offsets, weights)
np.save(sys.argv[4], out)
"""


@needs_native
def test_the_portable_running_sum_agrees_with_the_vector_one(tmp_path):
    # LENSRL_PORTABLE=1 selects the plain C running sum (what runs without AVX2), in a fresh process each
    import os
    import subprocess
    import sys

    rng = np.random.default_rng(13)
    decomposition = boxes.decompose(_mixed_kernel(rng))
    np.save(tmp_path / "image.npy", (rng.random((19, 1213)) * 1e3).astype(np.float32))
    np.save(tmp_path / "offsets.npy", decomposition.offsets())
    np.save(tmp_path / "weights.npy", decomposition.weights.astype(np.float32))
    results = {}
    for portable in ("", "1"):
        target = tmp_path / f"out{portable}.npy"
        subprocess.run([sys.executable, "-c", _PORTABLE_SCRIPT, *(str(tmp_path / f"{name}.npy")
                        for name in ("image", "offsets", "weights")), str(target)],
                       check=True, env=dict(os.environ, LENSRL_PORTABLE=portable))
        results[portable] = np.load(target)
    np.testing.assert_allclose(results["1"], results[""], rtol=1e-6, atol=1e-6 * np.abs(results[""]).max())
    reference = boxes.box_blur_reference(np.load(tmp_path / "image.npy"), decomposition.offsets(),
                                         decomposition.weights.astype(np.float32))
    np.testing.assert_allclose(results["1"], reference, rtol=1e-5, atol=1e-4)


@needs_native
def test_native_adjoint_is_the_transpose_of_the_blur():
    rng = np.random.default_rng(5)
    x = rng.random((41, 47)).astype(np.float32)
    y = rng.random((41, 47)).astype(np.float32)
    decomposition = boxes.decompose(_random_kernel(rng, (6, 9)))
    weights = decomposition.weights.astype(np.float32)
    hx, hty = np.zeros_like(x), np.zeros_like(y)
    native_rl.box_step(native_rl.BLUR, x, hx, decomposition.offsets(), weights)
    native_rl.box_step(native_rl.BLUR, y, hty, decomposition.offsets(adjoint=True), weights)
    left = np.vdot(hx.astype(np.float64), y)
    right = np.vdot(x.astype(np.float64), hty)
    assert left == pytest.approx(right, rel=1e-6)


@needs_native
def test_native_blur_of_long_bands_has_no_running_sum_drift():
    # 600 rows: the running column sums restart every 256 rows; a bright first row must not leak below it
    image = np.full((600, 40), 1e-3, dtype=np.float32)
    image[0] = 1e6
    decomposition = boxes.decompose(np.ones((9, 3)))
    out = np.zeros_like(image)
    native_rl.box_step(native_rl.BLUR, image, out, decomposition.offsets(), decomposition.weights.astype(np.float32))
    np.testing.assert_allclose(out[20:-20, 5:-5], 27e-3, rtol=1e-4)


@needs_native
def test_native_step_refuses_bad_arguments():
    image = np.ones((10, 10), np.float32)
    out = np.zeros_like(image)
    empty_rect = np.array([[0, 0, 0, 1]], dtype=np.int32)
    with pytest.raises(ValueError, match="refused"):
        native_rl.box_step(native_rl.BLUR, image, out, empty_rect, np.ones(1, np.float32))
    with pytest.raises(ValueError, match="refused"):
        native_rl.box_step(native_rl.BLUR, image, out, np.array([[0, 1, 0, 1]], np.int32), np.ones(1, np.float32),
                           rows=(5, 11))
    with pytest.raises(TypeError, match="float32"):
        native_rl.box_step(native_rl.BLUR, image.astype(np.float64), out, empty_rect, np.ones(1, np.float32))


def _blurred_scene(kernel, shape=(48, 72), seed=0):
    rng = np.random.default_rng(seed)
    scene = rng.random((shape[0] + kernel.shape[0] - 1, shape[1] + kernel.shape[1] - 1)) + 0.1
    return scipy.signal.fftconvolve(scene, kernel / kernel.sum(), mode="valid").astype(np.float32)


@needs_native
@pytest.mark.parametrize("kernel", [np.ones((1, 21)), np.ones((9, 1)), np.ones((5, 5)), cross_kernel(4),
                                    np.ones((2, 6))])
def test_rl_on_rectangles_matches_the_plain_reference(kernel):
    blurred = _blurred_scene(kernel)
    reference = richardson_lucy_reference(blurred, kernel, 12)
    result = deconvolve(blurred, kernel, num_iter=12, engine="boxes")
    assert result.parameters["engine"] == "boxes"
    np.testing.assert_allclose(result.image, reference, rtol=0, atol=2e-5 * reference.max())


@needs_native
@pytest.mark.parametrize("options", [dict(accelerate=True), dict(tol=1e-9), dict(boundary="zero"),
                                     dict(method="tv", regularization=0.01)])
def test_rl_on_rectangles_matches_the_fft_path_with_every_option(options):
    kernel = cross_kernel(3)
    blurred = _blurred_scene(kernel, seed=1)
    options = dict(options)
    method = options.pop("method", "rl")
    fft = deconvolve(blurred, kernel, method, num_iter=10, engine="fft", **options)
    native = deconvolve(blurred, kernel, method, num_iter=10, engine="boxes", **options)
    np.testing.assert_allclose(native.image, fft.image, rtol=0, atol=1e-4 * fft.image.max())
    if "tol" in options:
        assert native.relative_change == pytest.approx(fft.relative_change, rel=1e-3)


def test_uniform_rows_of_the_sensitivity_are_found_and_nothing_else():
    from lensmotion.restoration import _uniform_rows

    plane = np.ones((12, 5))
    plane[:3] = 2.0
    plane[10:] = 0.5
    assert _uniform_rows(plane) == (3, 10)
    assert _uniform_rows(np.ones((12, 5))) == (0, 12)
    assert _uniform_rows(np.arange(60.0).reshape(12, 5)) is None
    assert _uniform_rows(np.ones(12)) is None


@needs_native
@pytest.mark.parametrize("boundary", ["valid", "zero"])
@pytest.mark.parametrize("kernel_name", ["cross", "offset", "row", "column", "box"])
def test_the_separable_sensitivity_is_the_native_blur_of_the_data_indicator(boundary, kernel_name):
    """``1 / H^T 1_D`` from the row and column counts of each rectangle equals one inverted through the native
    adjoint blur of the indicator plane, and its uniform rows are the ones the plane comparison finds."""
    from lensmotion.restoration import _prepare, _uniform_rows

    kernels = {"cross": cross_kernel(7), "offset": np.pad(np.ones((3, 4)), ((0, 4), (2, 0))),
               "row": np.ones((1, 9)), "column": np.linspace(1, 2, 6)[:, np.newaxis], "box": np.ones((5, 5))}
    kernel = kernels[kernel_name]
    image = np.random.default_rng(1).random((61, 47)).astype(np.float32) + 0.1
    problem, _ = _prepare(image, kernel, boundary, True, 2, None, engine="boxes")
    indicator = np.zeros(problem.grid_shape, dtype=np.float32)
    indicator[problem.data_region] = 1
    plane = indicator.reshape(1, -1) if problem.one_d else indicator
    blurred = np.empty_like(plane)
    native_rl.box_step(native_rl.BLUR, plane, blurred, problem.box_adjoint, problem.box_weights)
    support = tuple(slice(*axis.support) for axis in problem.axes)
    expected = np.zeros(problem.grid_shape, dtype=np.float32)
    norm = blurred.reshape(problem.grid_shape)[support]
    np.divide(1, norm, out=expected[support], where=norm > 1e-6)
    assert problem.inverse_norm.shape == expected.shape and problem.inverse_norm.dtype == np.float32
    assert problem.uniform_norm_rows == _uniform_rows(expected)
    if problem.one_d:
        np.testing.assert_allclose(problem.inverse_norm, expected, rtol=2e-6, atol=0)
        return
    # a 2D problem stores the rows outside its uniform run and the run's first row, which stands for the run
    r0, r1 = problem.uniform_norm_rows
    assert r1 - r0 >= image.shape[0] - 2 * kernel.shape[0]
    stored = np.r_[0:r0 + 1, r1:expected.shape[0]]
    np.testing.assert_allclose(problem.inverse_norm[stored], expected[stored], rtol=2e-6, atol=0)
    np.testing.assert_allclose(np.broadcast_to(problem.inverse_norm[r0], expected[r0:r1].shape), expected[r0:r1],
                               rtol=2e-6, atol=0)
    np.testing.assert_array_equal(problem.inverse_norm[r0 + 1:r1], 0)


@needs_native
@pytest.mark.parametrize("workers", [1, 3])
def test_rl_on_rectangles_in_bands_that_cross_the_uniform_rows_matches_the_reference(workers):
    # bands of the update start and end inside the border rows, where 1 / H^T 1 is read from the plane
    kernel = cross_kernel(5)
    blurred = _blurred_scene(kernel, seed=3)
    reference = richardson_lucy_reference(blurred, kernel, 8)
    result = richardson_lucy(blurred, kernel, 8, engine="boxes", workers=workers)
    np.testing.assert_allclose(result, reference, rtol=0, atol=2e-5 * reference.max())


@needs_native
def test_rl_on_stacks_and_with_one_worker():
    kernel = np.ones((3, 5))
    planes = np.stack([_blurred_scene(kernel, seed=s) for s in range(3)])
    stacked = richardson_lucy(planes, kernel, 5, engine="boxes", workers=1)
    for plane, result in zip(planes, stacked):
        np.testing.assert_allclose(result, richardson_lucy(plane, kernel, 5, engine="fft"), atol=1e-4)


@needs_native
def test_auto_engine_takes_rectangles_only_where_they_are_cheap():
    assert choose_engine(np.ones((15, 15)))[0] == "boxes"
    assert choose_engine(np.ones((1, 178)))[0] == "boxes"
    name, _, reason = choose_engine(1 / np.sqrt(np.arange(1, 179)))
    assert name == "exponentials" and "178 rectangles" in reason  # too many rectangles; smooth: exponentials
    name, _, reason = choose_engine(np.random.default_rng(0).random(178) + 0.1)
    assert name == "fft" and "178 rectangles" in reason
    assert choose_engine(np.ones((15, 15)), boundary="reflect")[0] == "fft"
    assert choose_engine(np.ones((15, 15)), dtype=np.float64)[0] == "fft"


def test_boxes_engine_names_why_it_cannot_serve():
    with pytest.raises(ValueError, match="circular"):
        choose_engine(np.ones((5, 5)), boundary="periodic", engine="boxes")
    with pytest.raises(ValueError, match="float32"):
        choose_engine(np.ones((5, 5)), dtype=np.float64, engine="boxes")
    with pytest.raises(ValueError, match="unknown engine"):
        choose_engine(np.ones((5, 5)), engine="gpu")


def test_without_the_native_library_auto_falls_back_to_ffts(monkeypatch):
    monkeypatch.setattr(native_rl, "available", lambda: False)
    kernel = np.ones((5, 5))
    blurred = _blurred_scene(kernel)
    result = deconvolve(blurred, kernel, num_iter=5)
    assert result.parameters["engine"] == "fft"
    assert "not installed" in result.parameters["engine_reason"]
    np.testing.assert_allclose(result.image, richardson_lucy_reference(blurred, kernel, 5), atol=1e-4)
    with pytest.raises(ValueError, match="not installed"):
        deconvolve(blurred, kernel, num_iter=5, engine="boxes")


@needs_native
def test_an_approximated_psf_reports_its_error_and_stays_close():
    kernel = psf_module.program_psf(designers.cross(0.4, 60)).kernel
    blurred = _blurred_scene(kernel, shape=(80, 96))
    exact = richardson_lucy_reference(blurred, kernel, 8)
    result = deconvolve(blurred, kernel, num_iter=8, engine="boxes", psf_tolerance=0.01)
    assert 0 < result.parameters["psf_error"] <= 0.01
    assert np.abs(result.image - exact).max() <= 0.05 * exact.max()


@needs_native
@pytest.mark.parametrize("kernel", [1 / np.sqrt(np.arange(1, 30))[np.newaxis], np.arange(1, 10.0).reshape(3, 3)])
@pytest.mark.parametrize("options", [dict(), dict(accelerate=True, tol=1e-9), dict(boundary="reflect"),
                                     dict(method="tv", regularization=0.01),
                                     dict(stop="discrepancy", discrepancy=1e-9)])
def test_fft_engine_pointwise_steps_native_and_numpy_agree(kernel, options, monkeypatch):
    from lensmotion.restoration import NoiseModel

    blurred = _blurred_scene(kernel, seed=3) * 1000 + 100
    options = dict(options)
    method = options.pop("method", "rl")
    if "stop" in options:
        options["noise"] = NoiseModel(2.0, 3.0, 100.0)
    native = deconvolve(blurred, kernel, method, num_iter=8, engine="fft", **options)
    monkeypatch.setattr(native_rl, "available", lambda: False)
    plain = deconvolve(blurred, kernel, method, num_iter=8, engine="fft", **options)
    np.testing.assert_allclose(native.image, plain.image, rtol=0, atol=2e-5 * plain.image.max())
    for key in ("discrepancy",):
        if key in plain.parameters:
            assert native.parameters[key] == pytest.approx(plain.parameters[key], rel=1e-4)
    if plain.relative_change is not None:
        assert native.relative_change == pytest.approx(plain.relative_change, rel=1e-3)


def test_a_decomposition_is_cached_per_kernel_and_tolerance_and_cannot_be_altered():
    kernel = np.zeros((9, 9))
    kernel[4, :] = np.linspace(1.0, 1.3, 9)
    kernel[:, 4] += 0.7
    first = boxes.decompose(kernel, tolerance=0.01)
    assert boxes.decompose(kernel.copy(), tolerance=0.01) is first
    assert boxes.decompose(kernel, tolerance=0.0) is not first
    np.testing.assert_allclose(boxes.decompose(kernel, tolerance=0.0).to_array(), kernel, rtol=0, atol=1e-12)
    changed = kernel.copy()
    changed[0, 0] = 0.5
    assert boxes.decompose(changed, tolerance=0.01).to_array()[0, 0] > 0
    with pytest.raises(ValueError):
        first.weights[0] = 2.0
