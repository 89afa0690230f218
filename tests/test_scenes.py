"""Tests of scenes: built-ins (shapes, content the paper's figures need), layers, velocities and file loading."""

import numpy as np
import pytest

from lensmotion import units
from lensmotion.image_io import write_image
from lensmotion.scenes import Layer, Scene, bar_scene, builtin_scene, head_scene, led_scene, load_scene, night_scene


@pytest.mark.parametrize("name", ["bar", "head", "led", "night"])
def test_builtins_take_a_shape_and_hold_valid_radiance(name):
    scene = builtin_scene(name, (64, 160))
    assert scene.shape == (64, 160)
    assert scene.background.dtype == np.float64 and scene.background.min() >= 0
    for layer in scene.layers:
        assert layer.image.shape == (64, 160) and 0 <= layer.alpha.min() and layer.alpha.max() <= 1


def test_bar_scene_geometry():
    scene = bar_scene((100, 320), bar_width_px=10, bar_level=0.8, background_level=0.05)
    cols = np.flatnonzero(scene.background[50] == 0.8)
    assert cols.size == 10 and cols[0] == 155
    assert np.all(scene.background[:, :150] == 0.05)


def test_head_scene_has_moving_head_and_static_white_bars():
    scene = head_scene((240, 360))
    (head,) = scene.layers
    assert head.velocity_px_per_s == (1500.0, 0.0)
    assert np.sum(scene.background == 0.55) > 4 * 10, "four white calibration bars"
    assert head.alpha[120, 180] == 1.0 and head.alpha[5, 5] == 0.0
    rows, cols = np.nonzero(head.alpha > 0.5)
    assert rows.mean() == pytest.approx(120, abs=2) and cols.mean() == pytest.approx(180, abs=2)
    assert head.image[head.alpha == 1].std() > 0.02, "a textured face, not a flat disk"
    moving = head_scene((240, 360), velocity_m_per_s=(0.3, 0.0), optics=units.Optics())
    expected = units.Optics().object_velocity_to_px_per_s(0.3)
    assert moving.layers[0].velocity_px_per_s[0] == pytest.approx(float(expected))
    with pytest.raises(ValueError, match="not both"):
        head_scene((64, 64), velocity_px_per_s=(1, 0), velocity_m_per_s=(1, 0))


def test_led_and_night_scenes():
    led = led_scene((50, 200), velocity_px_per_s=(400, 0), start_rc=(25, 40))
    composite = led.composite()
    assert np.unravel_index(np.argmax(composite), composite.shape) == (25, 40)
    night = night_scene((200, 300), highlight_level=100.0)
    assert night.background.max() > 50, "highlights saturate the sensor (~100x full scale)"
    text_row = int(round(0.8 * 200))
    band = night.background[text_row - 5:text_row + 5]
    assert np.sum(np.abs(np.diff(band, axis=1)) > 0.1) > 20, "the rendered text has many edges"


def test_composite_is_the_over_operator():
    background = np.full((10, 10), 0.2)
    alpha = np.zeros((10, 10))
    alpha[2:5, 2:5] = 0.5
    scene = Scene(background, (Layer(np.full((10, 10), 1.0), alpha, (0, 0), "a"),))
    assert scene.composite()[3, 3] == pytest.approx(0.6)
    assert scene.composite()[8, 8] == pytest.approx(0.2)


def test_bad_layers_are_refused():
    with pytest.raises(ValueError, match="alpha must lie"):
        Layer(np.ones((4, 4)), np.full((4, 4), 1.5))
    with pytest.raises(ValueError, match="shape"):
        Scene(np.ones((4, 4)), (Layer(np.ones((5, 5)), np.ones((5, 5))),))
    with pytest.raises(ValueError, match="unique"):
        Scene(np.ones((4, 4)), (Layer(np.ones((4, 4)), np.ones((4, 4)), name="x"),) * 2)
    with pytest.raises(ValueError, match="unknown scene"):
        builtin_scene("moon")
    with pytest.raises(ValueError, match="at least 8"):
        bar_scene((4, 4))


def test_load_scene_from_files(tmp_path):
    background = (np.arange(12 * 16, dtype=np.uint16).reshape(12, 16) * 100)
    write_image(tmp_path / "bg.tif", background)
    write_image(tmp_path / "obj.png", np.full((12, 16), 65535, np.uint16))
    matte = np.zeros((12, 16), np.float32)
    matte[3:6, 4:9] = 1.0
    write_image(tmp_path / "matte.tif", matte)
    scene = load_scene(tmp_path / "bg.tif", [(tmp_path / "obj.png", tmp_path / "matte.tif", (200.0, 0.0))])
    np.testing.assert_allclose(scene.background, background / 65535.0)
    assert scene.layers[0].velocity_px_per_s == (200.0, 0.0) and scene.layers[0].bounding_box == (3, 6, 4, 9)
    write_image(tmp_path / "small.tif", np.zeros((5, 5), np.uint16))
    with pytest.raises(ValueError, match="must match"):
        load_scene(tmp_path / "bg.tif", [(tmp_path / "small.tif", tmp_path / "matte.tif", (0.0, 0.0))])


def _largest_repeat(image, axis):
    """Largest normalised autocorrelation of ``image`` along ``axis`` at lags from 1/8 to 1/2 of its extent."""
    lines = np.moveaxis(image, axis, -1)
    lines = lines - lines.mean(axis=-1, keepdims=True)
    size = lines.shape[-1]
    spectrum = np.fft.rfft(lines, n=2 * size, axis=-1)
    correlation = np.fft.irfft(np.abs(spectrum) ** 2, axis=-1)[..., :size].reshape(-1, size).sum(axis=0)
    correlation /= size - np.arange(size)
    correlation /= correlation[0]
    return float(correlation[size // 8:size // 2 + 1].max())


@pytest.mark.parametrize("shape", [(1200, 1600), (256, 1400)])
def test_head_background_is_not_tiled(shape):
    """A tiled texture repeats itself exactly; bricks with their own grain only share the mortar pattern."""
    background = head_scene(shape).background
    assert _largest_repeat(background, axis=1) < 0.5, "the texture repeats along x: it is tiled"
    if shape[0] >= 1024:
        assert _largest_repeat(background, axis=0) < 0.75, "the texture repeats along y: it is tiled"


@pytest.mark.parametrize("shape", [(1200, 1600), (256, 1400), (240, 360)])
def test_head_background_has_no_seam_down_the_frame(shape):
    """No straight discontinuity runs down the frame: a vertical seam, blurred along x, leaves a ghost.

    A running-bond wall staggers its head joints, so a column crosses a joint in about half the courses; the
    25th percentile over rows of the jump across a column boundary then stays near the texture's own level
    (at most about 5 times the median column here; the tiled photograph reached 160 to 185). Rows through the
    white calibration bars are left out: their edges are meant to be there.
    """
    background = head_scene(shape).background
    background = background[~np.any(background == 0.55, axis=1)]
    jump = np.percentile(np.abs(background[:, 3:] - background[:, :-3]), 25, axis=0)
    assert jump.max() < 10 * np.median(jump)


def test_head_background_keeps_its_level_and_names_its_source():
    scene = head_scene((240, 360), background_level=0.3, bar_level=0.9)
    wall = scene.background[scene.background != 0.9]
    assert wall.mean() == pytest.approx(0.3, rel=0.05)
    assert wall.std() > 0.15 * wall.mean(), "a textured wall, not a flat field"
    source = scene.metadata["background"]
    assert source.startswith("brick_wall") and "skimage.data.gravel" in source
    np.testing.assert_array_equal(scene.background, head_scene((240, 360), background_level=0.3,
                                                               bar_level=0.9).background)


@pytest.mark.parametrize("centre_rc, semi_axes_rc", [((120, 200), (60, 45)), ((5, -3), (10, 20)),
                                                     ((39.5, 59), (30, 3)), ((-50, 10), (5, 5))])
def test_ellipse_matte_on_its_bounding_box_equals_the_full_grid_formula(centre_rc, semi_axes_rc):
    from lensmotion.scenes import _ellipse_matte

    shape = (240, 400)
    rows, cols = np.indices(shape, dtype=np.float64)
    radius = np.hypot((rows - centre_rc[0]) / semi_axes_rc[0], (cols - centre_rc[1]) / semi_axes_rc[1])
    expected = np.clip(0.5 + (1.0 - radius) * min(semi_axes_rc) / 3.0, 0.0, 1.0)
    np.testing.assert_array_equal(_ellipse_matte(shape, centre_rc, semi_axes_rc), expected)


def test_the_brick_texture_is_made_once_and_cannot_be_changed():
    from lensmotion import scenes

    texture = scenes._brick_texture(40)
    assert scenes._brick_texture(40) is texture and not texture.flags.writeable
    np.testing.assert_array_equal(texture, scenes._brick_texture.__wrapped__(40))
    assert texture.dtype == np.float32 and texture.shape == (round(512 * 40 / 120),) * 2
    np.testing.assert_allclose(texture.mean(dtype=np.float64), 1.0, rtol=1e-6)
    with pytest.raises(ValueError, match="read-only"):
        texture[0, 0] = 0


@pytest.mark.parametrize("shape", [(700, 300), (256, 256), (3, 5)])
def test_a_layers_bounding_box_is_that_of_its_nonzero_matte(rng, shape):
    alpha = np.zeros(shape)
    r0, c0 = rng.integers(0, shape[0]), rng.integers(0, shape[1])
    r1, c1 = rng.integers(r0 + 1, shape[0] + 1), rng.integers(c0 + 1, shape[1] + 1)
    alpha[r0:r1, c0:c1] = rng.random((r1 - r0, c1 - c0)) * 0.9 + 0.1
    rows, cols = np.nonzero(alpha)
    layer = Layer(np.ones(shape), alpha, (1.0, 0.0))
    assert layer.bounding_box == (rows.min(), rows.max() + 1, cols.min(), cols.max() + 1)
    assert Layer(np.ones(shape), np.zeros(shape)).bounding_box is None
    alpha[r0, c0] = np.nan
    with pytest.raises(ValueError, match=r"alpha must lie in \[0, 1\]"):
        Layer(np.ones(shape), alpha)
