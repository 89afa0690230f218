"""Block-wise capture and scene code (windows, line blurs, mattes, resizing) against plain references."""

import numpy as np
import pytest
import scipy.ndimage
import scipy.signal

from lensmotion import designers
from lensmotion.capture import (
    _BLOCK_LINES,
    LensPath,
    _Window,
    apply_psf,
    capture,
    lens_path_from_program,
    optics_kernel,
)
from lensmotion.psf import PathPSF
from lensmotion.scenes import (
    _BLOCK_ROWS,
    BRICK_WALL_SEED,
    Layer,
    Scene,
    _brick_wall32,
    _ellipse_matte,
    _linear_taps,
    _resize,
    head_scene,
)
from lensmotion.sensor import SensorParams, electrons_to_dn

# ---------------------------------------------------------------------------------------------------------------
# _Window: rows and columns of a frame, outside filled by mirroring (numpy.pad 'symmetric') or zeros


def _padded_window(array, rows, cols, mode):
    """``array[rows[0]:rows[1], cols[0]:cols[1]]`` of the frame padded far enough by numpy.pad."""
    pad = max(abs(rows[0]), abs(rows[1]), abs(cols[0]), abs(cols[1]), *array.shape) + 1
    padded = np.pad(array, pad, mode="symmetric" if mode == "reflect" else "constant")
    return padded[rows[0] + pad:rows[1] + pad, cols[0] + pad:cols[1] + pad]


_WINDOWS = [
    ((2, 9), (3, 11)),  # inside
    ((-4, 6), (2, 8)),  # over the top edge
    ((5, 16), (1, 9)),  # over the bottom edge
    ((1, 7), (-5, 6)),  # over the left edge
    ((3, 10), (8, 17)),  # over the right edge
    ((-3, 15), (-2, 14)),  # larger than the frame on every side
    ((-30, 41), (-26, 37)),  # several frame sizes beyond it: repeated reflections
    ((0, 11), (0, 13)),  # the frame itself
]


@pytest.mark.parametrize("mode", ["reflect", "constant"])
@pytest.mark.parametrize("rows, cols", _WINDOWS)
def test_window_materialise_is_numpy_pad(rng, mode, rows, cols):
    frame = rng.random((11, 13))
    expected = _padded_window(frame, rows, cols, mode)
    window = _Window(frame, rows, cols, mode)
    assert window.shape == expected.shape
    np.testing.assert_array_equal(window.materialise(np.float64), expected)
    single = window.materialise(np.float32)
    assert single.dtype == np.float32
    np.testing.assert_array_equal(single, expected.astype(np.float32))


@pytest.mark.parametrize("mode", ["reflect", "constant"])
@pytest.mark.parametrize("rows, cols", [((-4, 16), (-5, 17)), ((-30, 41), (-26, 37)), ((2, 9), (3, 11))])
def test_window_copy_rows_writes_only_the_window_columns(rng, mode, rows, cols):
    frame = rng.random((11, 13))
    expected = _padded_window(frame, rows, cols, mode)
    window = _Window(frame, rows, cols, mode)
    height, width = window.shape
    for start, stop in [(0, height), (1, height - 2), (height // 2, height // 2 + 3), (height - 1, height)]:
        out = np.full((stop - start, width + 7), -5.0)
        window.copy_rows(start, stop, out)
        np.testing.assert_array_equal(out[:, :width], expected[start:stop])
        np.testing.assert_array_equal(out[:, width:], -5.0)


def test_window_in_constant_mode_may_lie_outside_and_is_zero(rng):
    frame = rng.random((11, 13))
    for rows, cols in [((-9, -2), (0, 5)), ((-25, -3), (4, 9)), ((20, 25), (-40, 40)), ((0, 11), (13, 20))]:
        np.testing.assert_array_equal(_Window(frame, rows, cols, "constant").materialise(np.float64),
                                      np.zeros((rows[1] - rows[0], cols[1] - cols[0])))


@pytest.mark.parametrize("rows, cols", [((-9, 0), (0, 5)), ((11, 15), (0, 13)), ((0, 11), (-6, 0)),
                                        ((0, 11), (13, 20)), ((-20, -10), (-20, -10))])
def test_window_entirely_outside_the_frame_is_refused_when_mirroring(rng, rows, cols):
    with pytest.raises(ValueError, match="entirely outside"):
        _Window(rng.random((11, 13)), rows, cols, "reflect")


# ---------------------------------------------------------------------------------------------------------------
# apply_psf on every route against padding plus scipy.signal.fftconvolve


def _reference_blur(image, psf, boundary):
    """``out[p] = sum_j k[j] image[p + origin - j]``: numpy.pad, then a valid fftconvolve in float64."""
    kernel = psf.kernel
    origin = [int(round(v)) for v in psf.origin_rc]
    pads = [size + abs(o) + 1 for size, o in zip(kernel.shape, origin)]
    padded = np.pad(np.asarray(image, dtype=np.float64), [(p, p) for p in pads],
                    mode="symmetric" if boundary == "reflect" else "constant")
    valid = scipy.signal.fftconvolve(padded, kernel, mode="valid")
    r0 = pads[0] + origin[0] - (kernel.shape[0] - 1)
    c0 = pads[1] + origin[1] - (kernel.shape[1] - 1)
    return valid[r0:r0 + image.shape[0], c0:c0 + image.shape[1]]


_KERNELS = [
    ((1, 15), (0, 7)),  # one line: FFTs along rows, block by block
    ((1, 15), (0, -9)),  # one line, origin left of the kernel
    ((1, 15), (0, 31)),  # one line, origin right of the kernel
    ((3, 20), (1, 19)),  # few lines
    ((6, 9), (-2, 4)),  # few lines, origin above the kernel
    ((15, 1), (7, 0)),  # one column: the transposed route
    ((20, 4), (25, -3)),  # few columns, origin outside
    ((1, 1), (0, 0)),  # a delta
    ((1, 1), (-3, 5)),  # a shifted delta
    ((11, 13), (5, 2)),  # fftconvolve
    ((12, 10), (-4, 14)),  # fftconvolve, origin outside
]


@pytest.mark.parametrize("boundary", ["reflect", "constant"])
@pytest.mark.parametrize("kernel_shape, origin", _KERNELS)
def test_apply_psf_is_pad_and_fftconvolve(rng, boundary, kernel_shape, origin):
    # More rows and more columns than a block of lines: several blocks on either route.
    image = rng.random((2 * _BLOCK_LINES + 37, _BLOCK_LINES + 29))
    kernel = rng.random(kernel_shape)
    psf = PathPSF(kernel / kernel.sum(), (float(origin[0]), float(origin[1])))
    expected = _reference_blur(image, psf, boundary)
    one = apply_psf(image, psf, boundary=boundary, workers=1)
    two = apply_psf(image, psf, boundary=boundary, workers=2)
    assert one.dtype == np.float64 and one.shape == image.shape
    np.testing.assert_allclose(one, expected, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(one, two)
    single = apply_psf(image.astype(np.float32), psf, boundary=boundary, workers=2)
    assert single.dtype == np.float32
    np.testing.assert_allclose(single, _reference_blur(image.astype(np.float32), psf, boundary), rtol=0, atol=3e-6)
    np.testing.assert_array_equal(single, apply_psf(image.astype(np.float32), psf, boundary=boundary, workers=1))


def test_apply_psf_takes_integer_images_in_float64(rng):
    image = rng.integers(0, 4096, (300, 40)).astype(np.uint16)
    psf = PathPSF(np.full((1, 9), 1 / 9), (0.0, 4.0))
    result = apply_psf(image, psf, workers=2)
    assert result.dtype == np.float64
    np.testing.assert_allclose(result, _reference_blur(image, psf, "reflect"), rtol=0, atol=1e-9)


def test_apply_psf_window_outside_the_frame_is_refused_when_mirroring(rng):
    psf = PathPSF(np.ones((1, 3)) / 3, (0.0, 60.0))
    with pytest.raises(ValueError, match="entirely outside"):
        apply_psf(rng.random((20, 30)), psf)
    np.testing.assert_array_equal(apply_psf(rng.random((20, 30)), psf, boundary="constant"), 0)


# ---------------------------------------------------------------------------------------------------------------
# capture: thread independence and an independent composition


def _layered_scene(rng, shape):
    rows, cols = shape
    background = scipy.ndimage.gaussian_filter(rng.random(shape), 1.0) * 0.6 + 0.1
    # A layer at the bottom-left corner, across the boundary between the first two blocks of rows, and one inside.
    first = np.zeros(shape)
    first[_BLOCK_LINES - 60:, :50] = rng.uniform(0.3, 1.0, (rows - _BLOCK_LINES + 60, 50))
    second = np.zeros(shape)
    second[40:_BLOCK_LINES + 20, 70:140] = 1.0
    second[60:80, 90:120] = 0.5
    layers = (Layer(rng.random(shape) + 0.2, first, (400.0, 0.0), "across"),
              Layer(rng.random(shape) * 0.8, second, (200.0, 300.0), "diagonal"))
    return Scene(background, layers)


def _reference_capture(scene, kernels, taps):
    """Blur every layer with its kernel, composite back to front (over operator), clip at 0, optics both axes."""
    image = _reference_blur(scene.background, kernels["background"], "reflect")
    for layer in scene.layers:
        psf = kernels[layer.name]
        colour = _reference_blur(layer.alpha * layer.image, psf, "constant")
        alpha = np.clip(_reference_blur(layer.alpha, psf, "constant"), 0, 1)
        image = np.maximum(colour, 0) + (1 - alpha) * image
    image = np.maximum(image, 0)
    image = scipy.ndimage.convolve1d(image, taps, axis=1, mode="reflect")
    return scipy.ndimage.convolve1d(image, taps, axis=0, mode="reflect")


@pytest.mark.parametrize("axis", ["x", "y"])
def test_capture_is_independent_of_threads_and_matches_a_plain_composition(rng, axis):
    shape = (_BLOCK_LINES + 44, 180)
    scene = _layered_scene(rng, shape)
    path = lens_path_from_program(designers.parabolic(0.1, 300, 14, axis=axis))
    assert isinstance(path, LensPath)
    noisy = [capture(scene, path, rng=11, workers=workers) for workers in (1, 2)]
    np.testing.assert_array_equal(noisy[0].dn, noisy[1].dn)
    np.testing.assert_array_equal(noisy[0].irradiance, noisy[1].irradiance)

    result = capture(scene, path, noise=False, workers=2)
    kernels = result.kernels
    # The routes this covers: the background's kernel is one line (x) or one column (y); the layers' kernels are
    # one line and a full 2D kernel along x.
    if axis == "x":
        assert kernels["background"].kernel.shape[0] == 1 and kernels["across"].kernel.shape[0] == 1
        assert min(kernels["diagonal"].kernel.shape) > 8
    else:
        assert kernels["background"].kernel.shape[1] == 1
    taps = optics_kernel(0.5, 1.0)
    expected = _reference_capture(scene, kernels, taps)
    assert result.irradiance.dtype == np.float32
    np.testing.assert_allclose(result.irradiance, expected, rtol=0, atol=1e-5)
    np.testing.assert_array_equal(result.irradiance, capture(scene, path, noise=False, workers=1).irradiance)
    sensor = SensorParams()
    electrons = expected * (result.photons_per_unit * sensor.quantum_efficiency)
    electrons += sensor.dark_current_e_per_s * path.exposure_s
    expected_dn = electrons_to_dn(electrons.astype(np.float32), sensor).astype(int)
    assert np.abs(result.dn.astype(int) - expected_dn).max() <= 1


def test_capture_without_optics_blur_is_the_plain_composition(rng):
    scene = _layered_scene(rng, (_BLOCK_LINES + 10, 150))
    path = lens_path_from_program(designers.parabolic(0.1, 300, 14))
    result = capture(scene, path, noise=False, optics_sigma_px=0.0, workers=2)
    expected = _reference_capture(scene, result.kernels, np.ones(1))
    np.testing.assert_allclose(result.irradiance, expected, rtol=0, atol=1e-5)


# ---------------------------------------------------------------------------------------------------------------
# Scenes: elliptical matte, resizing, the head scene's background


def _matte_formula(shape, centre, semi_axes, edge_px):
    rows, cols = np.indices(shape, dtype=np.float64)
    radius = np.hypot((rows - centre[0]) / semi_axes[0], (cols - centre[1]) / semi_axes[1])
    return np.clip(0.5 + (1.0 - radius) * min(semi_axes) / (2.0 * edge_px), 0.0, 1.0)


@pytest.mark.parametrize("centre, semi_axes, edge_px", [
    ((60.0, 75.0), (40.0, 50.0), 1.5),  # centred
    ((60.3, 74.6), (40.2, 49.7), 1.5),  # centred, off the grid
    ((57.5, 80.2), (75.0, 95.0), 1.5),  # cut by every edge of the frame
    ((-3.0, 150.0), (30.0, 20.0), 2.0),  # cut by the top and right edges
    ((-80.0, -90.0), (20.0, 25.0), 1.5),  # entirely outside
    ((300.0, 40.0), (20.0, 25.0), 1.5),  # entirely outside, below
    ((33.4, 47.8), (2.0, 2.3), 1.5),  # tiny
    ((20.0, 20.0), (0.8, 0.9), 1.0),  # smaller than the ramp
    ((60.2, 75.1), (3.0, 70.0), 1.5),  # very elongated across
    ((61.7, 70.3), (58.0, 2.5), 0.7),  # very elongated down
    ((60.5, 75.5), (44.0, 17.0), 4.0),  # a wide ramp
])
def test_ellipse_matte_is_the_formula_on_the_whole_grid(centre, semi_axes, edge_px):
    shape = (121, 151)
    matte = _ellipse_matte(shape, centre, semi_axes, edge_px)
    assert matte.shape == shape and matte.dtype == np.float64
    np.testing.assert_allclose(matte, _matte_formula(shape, centre, semi_axes, edge_px), rtol=0, atol=1e-12)


def _plain_resize(image, shape):
    """Row and column linear interpolation with the mirrored taps, in the plainest numpy."""
    (r0, r1), rw = _linear_taps(image.shape[0], shape[0])
    (c0, c1), cw = _linear_taps(image.shape[1], shape[1])
    out = np.empty(shape)
    for j in range(shape[0]):
        row = image[r0[j]] * (1.0 - rw[j]) + image[r1[j]] * rw[j]
        out[j] = row[c0] * (1.0 - cw) + row[c1] * cw
    return out


@pytest.mark.parametrize("source, shape", [
    ((7, 9), (13, 22)),  # enlarging, odd sizes
    ((20, 15), (2 * _BLOCK_ROWS + 33, 41)),  # more rows than a block
    ((31, 17), (31, 40)),  # one axis kept
    ((1, 5), (9, 12)),  # a single row
    ((12, 12), (12, 12)),  # the same size
])
def test_resize_enlarging_is_two_pass_linear_interpolation(rng, source, shape):
    from skimage.transform import resize

    image = rng.random(source)
    result = _resize(image, shape)
    assert result.shape == shape and result.dtype == np.float64
    np.testing.assert_allclose(result, _plain_resize(image, shape), rtol=0, atol=1e-12)
    np.testing.assert_allclose(result, resize(image, shape, order=1, mode="reflect", anti_aliasing=True),
                               rtol=0, atol=1e-12)


@pytest.mark.parametrize("source, shape", [((40, 33), (17, 9)), ((300, 25), (41, 60)), ((9, 31), (21, 8))])
def test_resize_shrinking_is_scikit_image(rng, source, shape):
    from skimage.transform import resize

    image = rng.random(source)
    np.testing.assert_allclose(_resize(image, shape), resize(image, shape, order=1, mode="reflect",
                                                             anti_aliasing=True), rtol=0, atol=1e-12)


def test_head_scene_background_is_the_scaled_wall_and_repeats():
    shape = (_BLOCK_ROWS + 70, 200)
    scene = head_scene(shape)
    wall = _brick_wall32(shape, BRICK_WALL_SEED).astype(np.float64)
    background_level, bar_level = 0.25, 0.55  # head_scene's defaults
    expected = np.minimum(wall * (background_level / wall.mean()), 1.0)
    rows, cols = shape
    bar_height, bar_width = scene.metadata["bar_size_rc"]
    margin_r, margin_c = max(2, rows // 20), max(2, cols // 20)
    bars = np.zeros(shape, dtype=bool)
    for top in (margin_r, rows - margin_r - bar_height):
        for left in (margin_c, cols - margin_c - bar_width):
            bars[top:top + bar_height, left:left + bar_width] = True
    assert scene.background.dtype == np.float64
    np.testing.assert_array_equal(scene.background[bars], bar_level)
    np.testing.assert_allclose(scene.background[~bars], expected[~bars], rtol=1e-6, atol=0)
    again = head_scene(shape)
    np.testing.assert_array_equal(again.background, scene.background)
    np.testing.assert_array_equal(again.layers[0].image, scene.layers[0].image)
    np.testing.assert_array_equal(again.layers[0].alpha, scene.layers[0].alpha)


def test_the_wall_is_its_mortar_layout_filtered_by_scipys_gaussian(monkeypatch):
    # The wall by another route: rendered without the anti-aliasing filter (a sigma whose radius is 0 leaves one
    # tap), its mortar where a plain per-pixel rule of the running bond puts it, then filtered by
    # scipy.ndimage.gaussian_filter in float64: the wall of head_scene to the float32 rendering's 4e-7.
    from lensmotion import scenes

    shape = (300, 480)
    filtered = scenes._brick_wall32(shape, BRICK_WALL_SEED).astype(np.float64)
    monkeypatch.setattr(scenes, "WALL_ANTIALIAS_SIGMA_PX", 1e-3)
    raw = scenes._brick_wall32(shape, BRICK_WALL_SEED).astype(np.float64)
    length = int(np.clip(round(shape[1] / scenes.BRICKS_PER_WIDTH), 6, 1024))
    height = max(3, round(length / 3))
    mortar_px = max(1, round(height * 2 / 15))
    rows, cols = np.indices(shape)
    course = rows // height
    offset = np.where(course % 2 == 1, length // 2, 0)
    mortar = (rows % height < mortar_px) | ((cols + offset) % length < mortar_px)
    assert np.all(raw[mortar] == 1.5) and np.all(raw[~mortar] != 1.5)
    expected = scipy.ndimage.gaussian_filter(raw, 1.0, mode="reflect")
    np.testing.assert_allclose(filtered, expected, rtol=4e-7, atol=0)
