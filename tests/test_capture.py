"""Tests of the capture simulator: blur routes against scipy, global shift, compositing and occlusion, noise."""


import numpy as np
import pytest
import scipy.ndimage
from scipy.signal import convolve2d

from lensmotion import designers, units
from lensmotion.capture import LensPath, apply_psf, capture, capture_program, lens_path_from_program, optics_kernel
from lensmotion.psf import PathPSF, program_psf
from lensmotion.scenes import Layer, Scene


def _reference_blur(image, psf):
    """out[p] = sum_j k[j] image[p + origin - j] by scipy's direct 2D convolution of a mirrored frame."""
    kernel = psf.kernel
    origin = tuple(int(v) for v in psf.origin_rc)
    pad = tuple((size + abs(o) + 2, size + abs(o) + 2) for size, o in zip(kernel.shape, origin))
    full = convolve2d(np.pad(image, pad, mode="symmetric"), kernel, mode="full")
    r0, c0 = pad[0][0] + origin[0], pad[1][0] + origin[1]
    return full[r0:r0 + image.shape[0], c0:c0 + image.shape[1]]


@pytest.mark.parametrize("shape, origin", [((1, 61), (0, 30)), ((3, 40), (1, 39)), ((45, 2), (0, 0)),
                                           ((11, 13), (5, 2)), ((1, 1), (0, 0)), ((1, 20), (0, -7))])
def test_apply_psf_matches_direct_convolution(rng, shape, origin):
    image = rng.random((37, 150))
    kernel = rng.random(shape)
    psf = PathPSF(kernel / kernel.sum(), (float(origin[0]), float(origin[1])))
    np.testing.assert_allclose(apply_psf(image, psf), _reference_blur(image, psf), atol=1e-12)
    single = apply_psf(image.astype(np.float32), psf)
    assert single.dtype == np.float32
    np.testing.assert_allclose(single, _reference_blur(image, psf), atol=2e-5)


def test_apply_psf_refuses_off_grid_kernels():
    with pytest.raises(ValueError, match="not on the pixel grid"):
        apply_psf(np.ones((5, 5)), PathPSF(np.ones((1, 2)) / 2, (0.0, 0.5)))
    with pytest.raises(ValueError, match="bin_px"):
        apply_psf(np.ones((5, 5)), PathPSF(np.ones((1, 2)) / 2, (0.0, 0.0), bin_px=0.5))


def test_optics_kernel_is_scipy_gaussian_without_aperture(rng):
    image = rng.random((30, 40))
    taps = optics_kernel(0.5, fill_factor=0.0)
    ours = scipy.ndimage.convolve1d(scipy.ndimage.convolve1d(image, taps, axis=0, mode="reflect"), taps, axis=1,
                                    mode="reflect")
    np.testing.assert_allclose(ours, scipy.ndimage.gaussian_filter(image, 0.5, mode="reflect"), atol=1e-12)
    wide = optics_kernel(0.5, fill_factor=0.8)
    step = 1e-3
    x = np.arange(-6, 6 + step / 2, step)
    gaussian = np.exp(-0.5 * (x / 0.5) ** 2)
    box = (np.abs(x) <= 0.4).astype(float)
    continuous = np.convolve(gaussian, box, mode="same")
    samples = np.interp(np.arange(-(wide.size // 2), wide.size // 2 + 1), x, continuous)
    np.testing.assert_allclose(wide, samples / samples.sum(), atol=1e-3)


def _static_scene(rng, shape=(60, 400)):
    return Scene(scipy.ndimage.gaussian_filter(rng.random(shape), 1.0) * 0.5 + 0.1)


def test_held_lens_offset_shifts_the_image_by_g_times_the_offset(rng):
    scene = _static_scene(rng)
    offset_positions = 100.0
    program = designers.hold(0.1, (units.CENTRE_POSITION + offset_positions, units.CENTRE_POSITION))
    result = capture_program(scene, program, noise=False, optics_sigma_px=0.0)
    shift_px = units.Optics().positions_to_px(offset_positions)
    expected = scipy.ndimage.shift(scene.background, (0.0, float(shift_px)), order=1, mode="mirror")
    inner = (slice(None), slice(30, -30))
    np.testing.assert_allclose(result.irradiance[inner], expected[inner], atol=1e-5)
    assert result.kernels["background"].shift_px[0] == pytest.approx(shift_px, abs=1e-9)


def test_compositing_order_and_over_operator_with_a_held_lens(rng):
    """With the lens held and static layers every kernel is a delta: the capture is the sharp composite."""
    background = _static_scene(rng).background
    first = np.zeros_like(background)
    first[10:40, 100:200] = 0.7
    second = np.zeros_like(background)
    second[25:55, 150:300] = 1.0
    layers = (Layer(np.full(background.shape, 0.9), first, (0.0, 0.0), "back"),
              Layer(np.full(background.shape, 0.2), second, (0.0, 0.0), "front"))
    scene = Scene(background, layers)
    result = capture_program(scene, designers.hold(0.1), noise=False, optics_sigma_px=0.0)
    np.testing.assert_allclose(result.irradiance, scene.composite(), atol=1e-6)
    assert result.irradiance[30, 170] == pytest.approx(0.2, abs=1e-6)
    assert result.irradiance[15, 120] == pytest.approx(0.7 * 0.9 + 0.3 * background[15, 120], abs=1e-6)


def test_opaque_full_frame_layer_hides_the_background(rng):
    background = _static_scene(rng, (60, 800)).background
    layer = Layer(_static_scene(rng, (60, 800)).background, np.ones_like(background), (400.0, 0.0), "cover")
    program = designers.parabolic(0.3, 500, 14)
    result = capture_program(Scene(background, (layer,)), program, noise=False, optics_sigma_px=0.0)
    expected = apply_psf(layer.image, result.kernels["cover"], boundary="constant")
    inner = (slice(None), slice(250, -250))
    np.testing.assert_allclose(result.irradiance[inner], expected[inner], atol=2e-5)


def test_occlusion_boundary_breaks_the_convolution_model(rng):
    """Away from the moving layer the capture is the background kernel's blur, inside it the layer kernel's;
    near the occluding contour it is neither (the paper's artifacts near the occluding contour)."""
    rows, cols = 80, 900
    background = scipy.ndimage.gaussian_filter(rng.random((rows, cols)), 1.0) + 0.2
    alpha = np.zeros((rows, cols))
    box_cols = (300, 640)
    alpha[:, box_cols[0]:box_cols[1]] = 1.0
    layer_image = scipy.ndimage.gaussian_filter(rng.random((rows, cols)), 1.0) + 0.5
    velocity = 900.0
    scene = Scene(background, (Layer(layer_image, alpha, (velocity, 0.0), "object"),))
    program = designers.parabolic(0.3, 500, 14)
    result = capture_program(scene, program, noise=False, optics_sigma_px=0.0)
    static_psf, moving_psf = result.kernels["background"], result.kernels["object"]
    np.testing.assert_allclose(moving_psf.kernel, program_psf(program, (velocity, 0.0)).kernel, atol=0.02)
    sharp = scene.composite()
    static_blur = apply_psf(sharp, static_psf)
    moving_blur = apply_psf(sharp, moving_psf)
    reach = np.flatnonzero(moving_psf.profile("x")) - moving_psf.origin_rc[1]
    reach_static = np.flatnonzero(static_psf.profile("x")) - static_psf.origin_rc[1]
    affected = (box_cols[0] + int(min(reach.min(), reach_static.min())),
                box_cols[1] - 1 + int(max(reach.max(), reach_static.max())))
    far = np.r_[int(reach_static.max()) + 1:affected[0] - 1,
                affected[1] + 2:cols + int(reach_static.min()) - 1]
    interior = np.arange(box_cols[0] + int(reach.max()) + 1, box_cols[1] - 1 + int(reach.min()))
    assert far.size > 50 and interior.size > 50
    np.testing.assert_allclose(result.irradiance[:, far], static_blur[:, far], atol=2e-5)
    np.testing.assert_allclose(result.irradiance[:, interior], moving_blur[:, interior], atol=2e-5)
    boundary = np.arange(affected[0], box_cols[0] + int(reach.max()))
    for one_kernel in (static_blur, moving_blur):
        difference = np.abs(result.irradiance[:, boundary] - one_kernel[:, boundary]).mean(axis=0)
        assert difference.max() > 0.01, "500 times the agreement tolerance elsewhere"


def test_noisy_capture_mean_matches_expected_dn():
    scene = Scene(np.full((200, 300), 0.3))
    program = designers.parabolic(0.3, 250, 14)
    result = capture_program(scene, program, rng=4)
    assert result.dn.dtype == np.uint16
    expected = result.expected_dn
    assert result.dn.mean() == pytest.approx(float(expected.mean()), abs=0.5)
    electrons = 0.3 * result.photons_per_unit * 0.45
    assert electrons == pytest.approx(9000.0, rel=1e-9)
    again = capture_program(scene, program, rng=4)
    np.testing.assert_array_equal(result.dn, again.dn)
    assert result.metadata["seed"] == 4 and result.metadata["kernels"]["background"]["shape"][1] > 40


def test_coarse_path_is_resampled_for_the_kernel():
    program = designers.parabolic(0.3, 1000, 20)
    fine = LensPath(*program.exposure_path(20_000), exposure_s=0.3)
    coarse = LensPath(*program.exposure_path(1_000), exposure_s=0.3)
    optics = units.Optics()
    times_s, positions = coarse.dense(optics)
    assert times_s.size >= 4 * coarse.times_s.size
    assert np.max(np.abs(np.diff(optics.positions_to_px(positions[:, 0])))) <= 0.25 + 1e-9
    scene = Scene(np.zeros((10, 400)))
    a = capture(scene, fine, noise=False).kernels["background"]
    b = capture(scene, coarse, noise=False).kernels["background"]
    assert a.origin_rc == b.origin_rc and abs(a.kernel.shape[1] - b.kernel.shape[1]) <= 1
    size = max(a.kernel.shape[1], b.kernel.shape[1])
    pa, pb = (np.pad(k.profile("x"), (0, size - k.kernel.shape[1])) for k in (a, b))
    assert np.abs(pa - pb).sum() < 0.02


def test_lens_path_validation():
    with pytest.raises(ValueError, match="strictly increasing"):
        LensPath([0.1, 0.05], [[2048, 2048], [2048, 2048]])
    with pytest.raises(ValueError, match="shape"):
        LensPath([0.1], [[2048, 2048, 1]])
    with pytest.raises(ValueError, match="past"):
        LensPath([0.1, 0.4], [[2048, 2048], [2048, 2048]], exposure_s=0.3)
    with pytest.raises(ValueError, match="path_source"):
        lens_path_from_program(designers.hold(0.1), path_source="measured")
    with pytest.raises(ValueError, match="Scene"):
        capture(np.zeros((4, 4)), LensPath([0.05], [[2048, 2048]], exposure_s=0.1))


def _firmware_available():
    from lensmotion import firmware

    try:
        firmware.load_library()
        return True
    except firmware.FirmwareUnavailableError:
        return False


@pytest.mark.native
@pytest.mark.skipif(not _firmware_available(), reason="firmware host library not built")
def test_hil_path_gives_a_kernel_close_to_the_ideal_one():
    scene = Scene(np.zeros((16, 500)))
    program = designers.parabolic(0.3, 1000, 20)
    hil = capture_program(scene, program, path_source="hil", rng=3, noise=False)
    ideal = capture_program(scene, program, noise=False)
    assert hil.metadata["lens_path"]["source"] == "hil"
    hil_profile = hil.kernels["background"].profile("x")
    ideal_profile = ideal.kernels["background"].profile("x")
    assert abs(hil_profile.size - ideal_profile.size) < 0.2 * ideal_profile.size
    assert abs(hil.kernels["background"].shift_px[0] - ideal.kernels["background"].shift_px[0]) < 10.0


def test_a_capture_without_a_seed_records_one_that_repeats_it():
    scene = Scene(np.full((64, 96), 0.3))
    lens_path = lens_path_from_program(designers.hold(0.3))
    first = capture(scene, lens_path)
    seed = first.metadata["seed"]
    assert isinstance(seed, int)
    np.testing.assert_array_equal(capture(scene, lens_path, rng=seed).dn, first.dn)
    assert capture(scene, lens_path, rng=np.random.default_rng(1)).metadata["seed"] == "Generator"
    with pytest.raises(ValueError, match="a seed must be a whole number"):
        capture(scene, lens_path, rng=-3)
