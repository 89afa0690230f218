"""Scenes for the capture simulator: a static background plus moving layers, built in or loaded from files.

Values are linear radiance relative to the capture's full-scale flux (1.0 = the full-scale flux; highlights
may exceed 1 and saturate the sensor). Arrays are (row, col), float64. A :class:`Layer` is an image with an
alpha matte and a constant image velocity; its arrays give where the layer is at the start of the exposure
(t = 0) as seen through the lens at its reference position, so a layer moving at ``(vx, vy)`` px/s has
moved by ``(vx t, vy t)`` at time t.

Built-ins (each takes a ``shape`` so tests can use small frames and the demo the full 3248 x 4872 sensor):

- ``bar``: a bright bar on a dark background (the paper's Fig. 6 calibration feature);
- ``head``: a head (the face of ``skimage.data.astronaut`` in an elliptical matte) crossing a brick wall
  (running bond, brick faces textured with ``skimage.data.gravel``, no seams), with white calibration bars in the
  corners (Fig. 7);
- ``led``: an LED point moving horizontally on black (Fig. 4);
- ``night``: a dark street with ~100x saturating highlights and small text (Fig. 9).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lensmotion import units
from lensmotion.threads import cpu_count, run_blocks

__all__ = [
    "Layer",
    "Scene",
    "BUILTIN_SCENES",
    "builtin_scene",
    "bar_scene",
    "head_scene",
    "brick_wall",
    "led_scene",
    "night_scene",
    "load_scene",
    "image_to_radiance",
    "render_text",
]

#: Default (rows, cols) of the built-in scenes: small enough for tests, large enough to look at.
DEFAULT_SHAPE = (512, 768)


def _check_shape(shape):
    try:
        rows, cols = (int(v) for v in shape)
    except (TypeError, ValueError):
        raise ValueError(f"shape must be (rows, cols), got {shape!r}") from None
    if rows < 8 or cols < 8:
        raise ValueError(f"shape must be at least 8 x 8 pixels, got {rows} x {cols}")
    if rows * cols > 4 * units.SENSOR_WIDTH_PX * units.SENSOR_HEIGHT_PX:
        raise ValueError(f"shape {rows} x {cols} is larger than four sensors; refusing to allocate it")
    return rows, cols


def _as_velocity(velocity_px_per_s):
    velocity = np.asarray(velocity_px_per_s, dtype=float).reshape(-1)
    if velocity.shape != (2,) or not np.all(np.isfinite(velocity)):
        raise ValueError(f"velocity_px_per_s must be a finite (vx, vy) pair, got {velocity_px_per_s!r}")
    return float(velocity[0]), float(velocity[1])


#: Rows per block of the whole-frame passes below (reductions, scaling), run on threads (numpy releases the GIL).
_BLOCK_ROWS = 256


def _row_blocks(function, array):
    """``function(block)`` for blocks of rows of ``array`` on threads, results concatenated along axis 0."""
    starts = range(0, array.shape[0], _BLOCK_ROWS)
    return np.concatenate(run_blocks(lambda index: function(array[starts[index]:starts[index] + _BLOCK_ROWS]),
                                     len(starts), cpu_count()))


def _row_blocks_at(function, rows):
    """``function(start)`` for the first rows ``start`` of blocks of ``rows`` rows, on threads."""
    starts = range(0, rows, _BLOCK_ROWS)
    run_blocks(lambda index: function(starts[index]), len(starts), cpu_count())


def _value_range(array):
    """``(min, max)`` of a float array, NaN when it holds a NaN (so NaN fails every range check)."""
    ranges = _row_blocks(lambda block: np.array([[block.min(), block.max()]]), array)
    return float(ranges[:, 0].min()), float(ranges[:, 1].max())


#: Rows a matte's summary reads at a time within a block: the four reductions of a chunk read it from cache.
_SUMMARY_CHUNK_ROWS = 64


def _matte_summary(alpha):
    """``(min, max, bounding box)`` of a matte in one sweep (the box as :attr:`Layer.bounding_box`, None if empty)."""
    cols = alpha.shape[1]

    def summarise(block):
        low, high = np.inf, -np.inf
        rows_hit = np.zeros(block.shape[0], dtype=bool)
        cols_hit = np.zeros(cols, dtype=bool)
        for start in range(0, block.shape[0], _SUMMARY_CHUNK_ROWS):
            chunk = block[start:start + _SUMMARY_CHUNK_ROWS]
            low, high = np.minimum(low, chunk.min()), np.maximum(high, chunk.max())  # NaN propagates
            np.any(chunk, axis=1, out=rows_hit[start:start + _SUMMARY_CHUNK_ROWS])
            cols_hit |= np.any(chunk, axis=0)
        return low, high, rows_hit, cols_hit

    starts = range(0, alpha.shape[0], _BLOCK_ROWS)
    parts = run_blocks(lambda index: summarise(alpha[starts[index]:starts[index] + _BLOCK_ROWS]), len(starts),
                       cpu_count())
    low = np.min([part[0] for part in parts])
    high = np.max([part[1] for part in parts])
    rows = np.flatnonzero(np.concatenate([part[2] for part in parts]))
    if rows.size == 0:
        return float(low), float(high), None
    cols_found = np.flatnonzero(np.logical_or.reduce([part[3] for part in parts]))
    return float(low), float(high), (int(rows[0]), int(rows[-1]) + 1, int(cols_found[0]), int(cols_found[-1]) + 1)


@dataclass(frozen=True)
class Layer:
    """A moving scene layer: radiance, alpha matte and constant image velocity.

    Parameters
    ----------
    image : ndarray, shape (rows, cols)
        Linear radiance (>= 0) of the layer where its matte is non-zero; float64.
    alpha : ndarray, shape (rows, cols)
        Coverage in [0, 1].
    velocity_px_per_s : tuple of float
        Image-plane velocity ``(vx, vy)`` in px/s.
    name : str, optional
        Label used for the layer's kernel in capture results.
    """

    image: np.ndarray
    alpha: np.ndarray
    velocity_px_per_s: tuple = (0.0, 0.0)
    name: str = "layer"
    _bounding_box: tuple = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self):
        image = np.asarray(self.image, dtype=np.float64)
        alpha = np.asarray(self.alpha, dtype=np.float64)
        if image.ndim != 2 or image.size == 0:
            raise ValueError(f"layer {self.name!r}: image must be a non-empty 2D array, got shape {image.shape}")
        if alpha.shape != image.shape:
            raise ValueError(f"layer {self.name!r}: alpha has shape {alpha.shape}, the image {image.shape}")
        low, high = _value_range(image)
        if not (low >= 0 and math.isfinite(high)):
            raise ValueError(f"layer {self.name!r}: image must be finite and non-negative")
        low, high, box = _matte_summary(alpha)
        if not (low >= 0 and high <= 1):
            raise ValueError(f"layer {self.name!r}: alpha must lie in [0, 1]")
        object.__setattr__(self, "image", image)
        object.__setattr__(self, "alpha", alpha)
        object.__setattr__(self, "_bounding_box", box)
        object.__setattr__(self, "velocity_px_per_s", _as_velocity(self.velocity_px_per_s))

    @classmethod
    def from_object_velocity(cls, image, alpha, velocity_m_per_s, optics=None, name="layer"):
        """A layer whose object moves at ``(Vx, Vy)`` m/s at the optics' subject distance.

        Parameters
        ----------
        image, alpha : ndarray, shape (rows, cols)
            As for :class:`Layer`.
        velocity_m_per_s : tuple of float
            Object velocity in the plane at ``optics.subject_distance_m`` (m/s).
        optics : Optics, optional
            Geometry (default ``Optics()``).
        name : str, optional
        """
        optics = optics or units.Optics()
        velocity = optics.object_velocity_to_px_per_s(_as_velocity(velocity_m_per_s))
        return cls(image, alpha, (float(velocity[0]), float(velocity[1])), name)

    @property
    def bounding_box(self):
        """``(row_start, row_stop, col_start, col_stop)`` of the non-zero matte, or None when it is empty (found
        at construction, in the pass that checks the matte's range: a layer's arrays are not to change after it)."""
        return self._bounding_box

    def describe(self):
        """JSON-ready description (no arrays)."""
        return {"name": self.name, "velocity_px_per_s": list(self.velocity_px_per_s),
                "bounding_box": self.bounding_box}


@dataclass(frozen=True)
class Scene:
    """A static background and moving layers, composited back to front.

    Parameters
    ----------
    background : ndarray, shape (rows, cols)
        Static radiance (>= 0), float64.
    layers : tuple of Layer, optional
        Moving layers, back to front; each the background's shape.
    name : str, optional
    metadata : dict, optional
        JSON-ready description of how the scene was made.
    """

    background: np.ndarray
    layers: tuple = ()
    name: str = "scene"
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        background = np.asarray(self.background, dtype=np.float64)
        if background.ndim != 2 or background.size == 0:
            raise ValueError(f"scene background must be a non-empty 2D array, got shape {background.shape}")
        low, high = _value_range(background)
        if not (low >= 0 and math.isfinite(high)):
            raise ValueError("scene background must be finite and non-negative")
        layers = tuple(self.layers)
        for layer in layers:
            if not isinstance(layer, Layer):
                raise ValueError(f"scene layers must be Layer objects, got {type(layer).__name__}")
            if layer.image.shape != background.shape:
                raise ValueError(f"layer {layer.name!r} has shape {layer.image.shape}, the background "
                                 f"{background.shape}")
        names = [layer.name for layer in layers]
        if len(set(names)) != len(names) or "background" in names:
            raise ValueError(f"layer names must be unique and not 'background', got {names}")
        object.__setattr__(self, "background", background)
        object.__setattr__(self, "layers", layers)
        object.__setattr__(self, "metadata", dict(self.metadata))

    @property
    def shape(self):
        """(rows, cols) of the scene."""
        return self.background.shape

    def composite(self):
        """The sharp scene at t = 0: layers composited over the background with their mattes (over operator)."""
        result = self.background.copy()
        for layer in self.layers:
            result = layer.alpha * layer.image + (1.0 - layer.alpha) * result
        return result

    def describe(self):
        """JSON-ready description of the scene (no arrays)."""
        return {"name": self.name, "shape": list(self.shape), "layers": [layer.describe() for layer in self.layers],
                **({"builtin": self.metadata} if self.metadata else {})}


def _resize(image, shape):
    """``skimage.transform.resize(image, shape, order=1, mode='reflect', anti_aliasing=True)`` in float64.

    Enlarging along both axes it is bilinear interpolation at ``(i + 0.5) in / out - 0.5`` with mirrored edges (no
    anti-aliasing filter then), done here as two 1D passes (same values up to rounding, several times faster);
    shrinking goes to scikit-image.
    """
    image = np.asarray(image, dtype=np.float64)
    if any(new < old for new, old in zip(shape, image.shape)):
        from skimage.transform import resize

        return resize(image, shape, order=1, mode="reflect", anti_aliasing=True)
    rows_index, rows_weight = _linear_taps(image.shape[0], shape[0])
    cols_index, cols_weight = _linear_taps(image.shape[1], shape[1])
    across = image[:, cols_index[0]] * (1.0 - cols_weight) + image[:, cols_index[1]] * cols_weight
    out = np.empty(shape)

    def output_rows(start):
        rows = slice(start, start + _BLOCK_ROWS)
        block = out[rows]
        np.take(across, rows_index[0][rows], axis=0, out=block)
        block *= (1.0 - rows_weight[rows])[:, np.newaxis]
        below = across[rows_index[1][rows]]
        below *= rows_weight[rows][:, np.newaxis]
        block += below

    _row_blocks_at(output_rows, shape[0])
    return out


def _linear_taps(size_in, size_out):
    """Neighbour indices ``(i0, i1)`` and weights of ``i1`` for linear interpolation from ``size_in`` samples to
    ``size_out`` at ``x = (j + 0.5) size_in / size_out - 0.5``, mirrored about the edge samples (ndimage 'mirror')."""
    position = (np.arange(size_out) + 0.5) * (size_in / size_out) - 0.5
    below = np.floor(position)
    weight = position - below
    below = below.astype(np.intp)

    def mirror(index):
        if size_in == 1:
            return np.zeros_like(index)
        period = 2 * (size_in - 1)
        folded = np.mod(index, period)
        return np.where(folded >= size_in, period - folded, folded)

    return (mirror(below), mirror(below + 1)), weight


def _grey(image):
    from skimage.color import rgb2gray

    image = np.asarray(image)
    scale = 1.0 / np.iinfo(image.dtype).max if image.dtype.kind in "ui" else 1.0
    if image.ndim == 3:
        return rgb2gray(image[..., :3].astype(np.float64) * scale)
    return image.astype(np.float64) * scale


def _srgb_to_linear(value):
    """Undo the sRGB tone curve of 8-bit photographs so the built-ins hold linear radiance."""
    value = np.asarray(value, dtype=np.float64)
    return np.where(value <= 0.04045, value / 12.92, ((value + 0.055) / 1.055) ** 2.4)


def render_text(text, shape, *, height_px, position_rc=(0.5, 0.5), family="DejaVu Sans"):
    """Render a line of text into a coverage mask with matplotlib's Agg renderer.

    Parameters
    ----------
    text : str
        The text.
    shape : tuple of int
        (rows, cols) of the output mask.
    height_px : float
        Font size in pixels (cap height is about 0.7 of it).
    position_rc : tuple of float, optional
        Centre of the text as fractions of (rows, cols).
    family : str, optional
        Font family (matplotlib ships DejaVu Sans).

    Returns
    -------
    ndarray, shape ``shape``, float64
        Coverage in [0, 1] (anti-aliased).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rows, cols = _check_shape(shape)
    dpi = 100.0
    figure = Figure(figsize=(cols / dpi, rows / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(figure)
    figure.patch.set_facecolor("black")
    figure.text(position_rc[1], 1.0 - position_rc[0], text, color="white", ha="center", va="center",
                fontsize=height_px * 72.0 / dpi, family=family)
    canvas.draw()
    buffer = np.asarray(canvas.buffer_rgba())[..., 0].astype(np.float64) / 255.0
    return buffer[:rows, :cols]


def bar_scene(shape=(256, 512), *, bar_width_px=None, bar_height_fraction=0.6, bar_level=0.8,
              background_level=0.05):
    """A bright vertical bar on a dark background (the paper's Fig. 6 feature), static.

    Parameters
    ----------
    shape : tuple of int, optional
        (rows, cols).
    bar_width_px : int, optional
        Bar width (default cols // 32, at least 3).
    bar_height_fraction : float, optional
        Bar height as a fraction of the rows.
    bar_level, background_level : float, optional
        Radiance of the bar and of the background.

    Returns
    -------
    Scene
    """
    rows, cols = _check_shape(shape)
    width = int(bar_width_px) if bar_width_px is not None else max(3, cols // 32)
    if not 1 <= width < cols:
        raise ValueError(f"bar_width_px must lie in 1..{cols - 1}, got {width}")
    if not 0 < bar_height_fraction <= 1:
        raise ValueError(f"bar_height_fraction must lie in (0, 1], got {bar_height_fraction}")
    background = np.full((rows, cols), float(background_level))
    height = max(1, int(round(rows * bar_height_fraction)))
    top, left = (rows - height) // 2, (cols - width) // 2
    background[top:top + height, left:left + width] = float(bar_level)
    meta = {"builtin": "bar", "bar_width_px": width, "bar_rows": [top, top + height],
            "bar_cols": [left, left + width], "bar_level": bar_level, "background_level": background_level}
    return Scene(background, (), "bar", meta)


def _ellipse_matte(shape, centre_rc, semi_axes_rc, edge_px=1.5):
    """Soft elliptical matte: 1 inside, 0 outside, a linear edge ``2 edge_px`` wide (float64, ``shape``).

    The value is ``clip(0.5 + (1 - radius) min(semi_axes) / (2 edge_px), 0, 1)`` with ``radius`` the ellipse's
    normalised radius. It is evaluated only near the edge: per block of rows, over the columns where some row of the
    block may cross the edge (found from the rows' chords, with half a pixel to spare); the columns every row of
    the block has well inside are set to 1, the rest stays 0. A full-sensor matte costs the head's outline, not its
    area (the same values as the formula on the whole grid).
    """
    matte = np.zeros(shape)
    smaller = min(semi_axes_rc)
    reach = 1.0 + edge_px / smaller
    inner = 1.0 - edge_px / smaller
    low_row = max(0, int(np.floor(centre_rc[0] - semi_axes_rc[0] * reach)) - 1)
    high_row = min(shape[0], int(np.ceil(centre_rc[0] + semi_axes_rc[0] * reach)) + 2)

    def evaluate(rows, c0, c1):
        c0, c1 = max(0, c0), min(shape[1], c1)
        if c0 >= c1:
            return
        grid_r = np.arange(rows.start, rows.stop, dtype=np.float64)[:, np.newaxis]
        grid_c = np.arange(c0, c1, dtype=np.float64)[np.newaxis, :]
        radius = np.hypot((grid_r - centre_rc[0]) / semi_axes_rc[0], (grid_c - centre_rc[1]) / semi_axes_rc[1])
        distance_px = (1.0 - radius) * smaller
        matte[rows, c0:c1] = np.clip(0.5 + distance_px / (2.0 * edge_px), 0.0, 1.0)

    block_rows = 16
    for start in range(low_row, high_row, block_rows):
        rows = slice(start, min(high_row, start + block_rows))
        offset = (np.arange(rows.start, rows.stop, dtype=np.float64) - centre_rc[0]) / semi_axes_rc[0]
        # Half chords (columns from the centre) of the outer and inner edge of the ramp, per row.
        outer = semi_axes_rc[1] * np.sqrt(np.maximum(reach**2 - offset**2, 0.0))
        chord = semi_axes_rc[1] * np.sqrt(np.maximum(inner**2 - offset**2, 0.0)).min() if inner > 0 else 0.0
        left = int(np.floor(centre_rc[1] - outer.max())) - 1
        right = int(np.ceil(centre_rc[1] + outer.max())) + 2
        full_left = max(0, int(np.ceil(centre_rc[1] - chord + 0.5)))
        full_right = min(shape[1], int(np.floor(centre_rc[1] + chord - 0.5)) + 1)
        if chord <= 1.0 or full_left >= full_right:
            evaluate(rows, left, right)
            continue
        evaluate(rows, left, full_left)
        evaluate(rows, full_right, right)
        matte[rows, full_left:full_right] = 1.0
    return matte


#: Seed of the built-in brick wall (each brick's albedo and grain crop): the head scene is the same on every call.
BRICK_WALL_SEED = 2011
#: Bricks across the frame's width (mortar included); a course is a third of a brick length high.
BRICKS_PER_WIDTH = 16
#: Gaussian pre-filter of the rendered wall (px): anti-aliasing, so the 1 px mortar steps and the photograph's
#: finest grain do not alias at the pixel grid (the sub-pixel shifts of calibration assume a band-limited scene).
WALL_ANTIALIAS_SIGMA_PX = 1.0


def brick_wall(shape, *, seed=BRICK_WALL_SEED):
    """A running-bond brick wall without seams: relative radiance for the head scene's background.

    Each brick face is its own crop of ``skimage.data.gravel`` (linearised from sRGB and resized once, so that a
    brick length spans 120 of the photograph's pixels, about six stones), times a per-brick albedo; the mortar
    is flat and brighter. Crops change only at mortar joints, where a wall is discontinuous anyway, and the head
    joints of alternate courses are offset by half a brick, so no straight line runs down the wall (only the
    horizontal bed joints run across it): the texture has no tile seams and no repetition, at any ``shape``.
    Brick length is ``cols / BRICKS_PER_WIDTH`` (clipped to 6..1024 px), course height a third of it, so the
    wall scales with the frame as the head does. The rendered wall goes through a Gaussian of
    ``WALL_ANTIALIAS_SIGMA_PX`` (anti-aliasing).

    Parameters
    ----------
    shape : tuple of int
        (rows, cols).
    seed : int, optional
        Seed of the per-brick albedo and crop positions.

    Returns
    -------
    ndarray, shape (rows, cols), float64
        Relative radiance (positive, mean about 1). Rendered and filtered in float32 (the values are float32
        numbers, within 4e-7 relative of a float64 rendering: measured 3.7e-7 at full size).
    """
    return _brick_wall32(_check_shape(shape), seed).astype(np.float64)


def _gaussian_taps(sigma_px):
    """The taps of ``scipy.ndimage.gaussian_filter`` (radius ``int(4 sigma + 0.5)``, unit sum), float64."""
    radius = int(4.0 * sigma_px + 0.5)
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    taps = np.exp(-0.5 / sigma_px**2 * x**2)
    return taps / taps.sum()


@functools.lru_cache(maxsize=4)
def _brick_texture(brick_length_px):
    """The brick faces' texture for bricks of ``brick_length_px``, albedo aside: ``skimage.data.gravel`` linearised
    and resized so that a brick spans 120 of its pixels, mean 1, contrast 0.6, float32 (a brick face is a crop of it
    times the albedo). Made once a process per brick length, like the sensor's PRNU pattern (read-only)."""
    from skimage import data

    grain = _srgb_to_linear(_grey(data.gravel()))
    grain_size_px = max(brick_length_px, round(grain.shape[0] * brick_length_px / 120))
    grain = _resize(grain, (grain_size_px, grain_size_px))
    grain /= grain.mean()
    texture = (1.0 + 0.6 * (grain - 1.0)).astype(np.float32)
    texture.flags.writeable = False
    return texture


def _brick_wall32(shape, seed):
    """:func:`brick_wall` as float32: rendered brick by brick (slices of the texture, no gathers) on threads, then
    the anti-aliasing Gaussian as two 1D float32 passes (:mod:`lensmotion.filters`, scipy.ndimage's 'reflect')."""
    from lensmotion.filters import filter_columns, filter_rows

    rows, cols = shape
    rng = np.random.default_rng(seed)
    brick_length_px = int(np.clip(round(cols / BRICKS_PER_WIDTH), 6, 1024))
    course_height_px = max(3, round(brick_length_px / 3))
    mortar_px = max(1, round(course_height_px * 2 / 15))
    texture = _brick_texture(brick_length_px)
    grain_size_px = texture.shape[0]
    # Every course's random numbers first, in the order of a course-by-course loop: the wall does not depend on
    # how the courses are then shared out.
    courses = []
    for course, top in enumerate(range(0, rows, course_height_px)):
        offset = brick_length_px // 2 if course % 2 else 0
        count = (cols - 1 + offset) // brick_length_px + 1
        crop_rows = rng.integers(0, grain_size_px - course_height_px + 1, count)
        crop_cols = rng.integers(0, grain_size_px - brick_length_px + 1, count)
        albedo = rng.uniform(0.4, 1.4, count)
        courses.append((top, offset, crop_rows, crop_cols, albedo))
    wall = np.empty((rows, cols), dtype=np.float32)

    def render(index):
        top, offset, crop_rows, crop_cols, albedo = courses[index]
        band = wall[top:top + course_height_px]
        height = band.shape[0]
        for brick in range(albedo.size):
            start = brick * brick_length_px - offset
            first, stop = max(0, start), min(cols, start + brick_length_px)
            local = first - start
            face = texture[crop_rows[brick]:crop_rows[brick] + height,
                           crop_cols[brick] + local:crop_cols[brick] + local + stop - first]
            np.multiply(face, np.float32(albedo[brick]), out=band[:, first:stop])
            band[:, first:max(first, min(stop, start + mortar_px))] = 1.5
        band[:mortar_px] = 1.5

    run_blocks(render, len(courses), cpu_count())
    taps = _gaussian_taps(WALL_ANTIALIAS_SIGMA_PX)
    across = filter_rows(wall, taps, workers=cpu_count())
    return filter_columns(across, taps, out=wall, workers=cpu_count())


def head_scene(shape=DEFAULT_SHAPE, *, velocity_px_per_s=None, velocity_m_per_s=None, optics=None,
               head_height_fraction=0.55, head_centre_rc=None, background_level=0.25, head_level=0.4,
               bar_level=0.55):
    """A head crossing a textured background, with white static calibration bars in the corners (Fig. 7).

    The head is the face of ``skimage.data.astronaut`` (linearised from sRGB) in an elliptical matte; the
    background is :func:`brick_wall` (no seams, no repetition) scaled to a mean radiance of ``background_level``.

    Parameters
    ----------
    shape : tuple of int, optional
        (rows, cols).
    velocity_px_per_s : tuple of float, optional
        Image velocity of the head (default 1500 px/s along x: the paper's ~0.3 m/s head at 5.6 m, 200 mm).
    velocity_m_per_s : tuple of float, optional
        Object velocity instead (m/s), converted with ``optics``; exclusive with ``velocity_px_per_s``.
    optics : Optics, optional
        Geometry for ``velocity_m_per_s`` (default ``Optics()``).
    head_height_fraction : float, optional
        Head height as a fraction of the rows.
    head_centre_rc : tuple of float, optional
        Head centre (pixels) at the start of the exposure (default the frame centre).
    background_level, head_level, bar_level : float, optional
        Mean radiance of the background and of the face, and radiance of the bars (default 0.55: the
        brightest objects, yet below the 12-bit ADC's clipping up to T = 0.5 s at the default photon
        scale, so calibrations from the bars stay linear).

    Returns
    -------
    Scene
    """
    from skimage import data

    rows, cols = _check_shape(shape)
    if velocity_px_per_s is not None and velocity_m_per_s is not None:
        raise ValueError("give velocity_px_per_s or velocity_m_per_s, not both")
    wall = _brick_wall32((rows, cols), BRICK_WALL_SEED)
    scale = background_level / float(np.mean(wall, dtype=np.float64))
    background = np.empty((rows, cols))

    def level_rows(block):
        """The wall scaled to the background level and clipped at 1, in float64, for one block of rows."""
        out = background[block:block + _BLOCK_ROWS]
        np.multiply(wall[block:block + _BLOCK_ROWS], scale, out=out, dtype=np.float64)
        np.minimum(out, 1.0, out=out)

    _row_blocks_at(level_rows, rows)
    bar_width = max(2, cols // 60)
    bar_height = max(4, rows // 6)
    margin_r, margin_c = max(2, rows // 20), max(2, cols // 20)
    for top in (margin_r, rows - margin_r - bar_height):
        for left in (margin_c, cols - margin_c - bar_width):
            background[top:top + bar_height, left:left + bar_width] = bar_level
    face = _srgb_to_linear(_grey(data.astronaut()[10:200, 145:305]))
    head_rows = max(8, int(round(rows * head_height_fraction)))
    head_cols = max(8, int(round(head_rows * face.shape[1] / face.shape[0])))
    face = _resize(face, (head_rows, head_cols))
    face *= head_level / face.mean()
    np.minimum(face, 1.0, out=face)
    centre = (rows / 2.0, cols / 2.0) if head_centre_rc is None else tuple(float(v) for v in head_centre_rc)
    top, left = int(round(centre[0] - head_rows / 2)), int(round(centre[1] - head_cols / 2))
    image = np.zeros((rows, cols))
    rr = slice(max(0, top), min(rows, top + head_rows))
    cc = slice(max(0, left), min(cols, left + head_cols))
    image[rr, cc] = face[rr.start - top:rr.stop - top, cc.start - left:cc.stop - left]
    alpha = _ellipse_matte((rows, cols), centre, (0.48 * head_rows, 0.46 * head_cols))
    if velocity_m_per_s is not None:
        layer = Layer.from_object_velocity(image, alpha, velocity_m_per_s, optics, name="head")
    else:
        layer = Layer(image, alpha, (1500.0, 0.0) if velocity_px_per_s is None else velocity_px_per_s, "head")
    meta = {"builtin": "head", "head_centre_rc": list(centre), "head_size_rc": [head_rows, head_cols],
            "velocity_px_per_s": list(layer.velocity_px_per_s),
            "background": f"brick_wall (running bond, faces from skimage.data.gravel, seed {BRICK_WALL_SEED})",
            "head": "skimage.data.astronaut[10:200, 145:305]", "bar_size_rc": [bar_height, bar_width]}
    return Scene(background, (layer,), "head", meta)


def led_scene(shape=(128, 512), *, velocity_px_per_s=(500.0, 0.0), start_rc=None, radius_px=1.5, level=1.0,
              background_level=0.0):
    """A small LED (Gaussian spot) moving at constant velocity on black (Fig. 4).

    Parameters
    ----------
    shape : tuple of int, optional
        (rows, cols).
    velocity_px_per_s : tuple of float, optional
        LED image velocity (default 500 px/s along x).
    start_rc : tuple of float, optional
        LED position at the start of the exposure (default: centre row, one fifth across).
    radius_px : float, optional
        Gaussian sigma of the spot (px).
    level : float, optional
        Peak radiance.
    background_level : float, optional
        Radiance of the black background.

    Returns
    -------
    Scene
    """
    rows, cols = _check_shape(shape)
    if not radius_px > 0:
        raise ValueError(f"radius_px must be positive, got {radius_px}")
    start = (rows / 2.0, cols / 5.0) if start_rc is None else tuple(float(v) for v in start_rc)
    grid_r, grid_c = np.indices((rows, cols), dtype=np.float64)
    spot = np.exp(-((grid_r - start[0]) ** 2 + (grid_c - start[1]) ** 2) / (2.0 * radius_px**2))
    alpha = np.where(spot > 1e-4, np.minimum(1.0, spot * 4.0), 0.0)
    image = np.full((rows, cols), float(level))
    layer = Layer(image * np.divide(spot, alpha, out=np.zeros_like(spot), where=alpha > 0), alpha,
                  velocity_px_per_s, "led")
    meta = {"builtin": "led", "start_rc": list(start), "radius_px": radius_px, "level": level,
            "velocity_px_per_s": list(layer.velocity_px_per_s)}
    return Scene(np.full((rows, cols), float(background_level)), (layer,), "led", meta)


def night_scene(shape=DEFAULT_SHAPE, *, highlight_level=100.0, n_highlights=12, text="OPEN 24 HOURS  ICCP 2011",
                text_height_px=None, rng=0):
    """A dark street with saturating point highlights (~100x full scale) and small text (Fig. 9).

    Parameters
    ----------
    shape : tuple of int, optional
        (rows, cols).
    highlight_level : float, optional
        Peak radiance of the highlights relative to full scale (default 100: they saturate).
    n_highlights : int, optional
        Number of lamps.
    text : str, optional
        Sign text rendered below the lamps.
    text_height_px : float, optional
        Font size (default rows / 24).
    rng : int or numpy.random.Generator, optional
        Placement of buildings and lamps.

    Returns
    -------
    Scene
    """
    rows, cols = _check_shape(shape)
    generator = np.random.default_rng(rng)
    background = np.full((rows, cols), 0.01)
    grid_r, grid_c = np.indices((rows, cols), dtype=np.float64)
    background += 0.02 * (grid_r / rows)
    skyline = rows * 0.35
    for _ in range(max(3, cols // 96)):
        left = int(generator.integers(0, cols))
        width = int(generator.integers(max(4, cols // 20), max(5, cols // 6)))
        top = int(skyline + generator.uniform(-0.2, 0.2) * rows)
        background[top:, left:left + width] = generator.uniform(0.03, 0.08)
        for wr in range(top + rows // 40, rows - rows // 8, max(3, rows // 24)):
            for wc in range(left + 2, left + width - 2, max(3, cols // 60)):
                if generator.random() < 0.3:
                    background[wr:wr + max(1, rows // 80), wc:wc + max(1, cols // 160)] = generator.uniform(0.2, 0.5)
    height = float(text_height_px) if text_height_px is not None else max(6.0, rows / 24.0)
    mask = render_text(text, (rows, cols), height_px=height, position_rc=(0.8, 0.5))
    background = background * (1 - mask) + 0.5 * mask
    lamps = []
    for _ in range(int(n_highlights)):
        r = generator.uniform(0.1, 0.6) * rows
        c = generator.uniform(0.05, 0.95) * cols
        lamps.append([float(r), float(c)])
        background += highlight_level * np.exp(-((grid_r - r) ** 2 + (grid_c - c) ** 2) / (2.0 * 1.0**2))
    meta = {"builtin": "night", "highlight_level": highlight_level, "lamps_rc": lamps, "text": text,
            "text_height_px": height, "text_centre_rc": [0.8 * rows, 0.5 * cols]}
    return Scene(background, (), "night", meta)


#: Built-in scene constructors by name.
BUILTIN_SCENES = {"bar": bar_scene, "head": head_scene, "led": led_scene, "night": night_scene}


def builtin_scene(name, shape=None, **kwargs):
    """Build a built-in scene by name ('bar', 'head', 'led', 'night'); ``shape`` None uses its default."""
    if name not in BUILTIN_SCENES:
        raise ValueError(f"unknown scene {name!r}; built-ins are {', '.join(sorted(BUILTIN_SCENES))}")
    if shape is not None:
        kwargs["shape"] = shape
    return BUILTIN_SCENES[name](**kwargs)


def image_to_radiance(image, *, what="image"):
    """Map stored pixel values to linear radiance: integers divided by their dtype's maximum, floats as they are.

    Parameters
    ----------
    image : ndarray
        Pixel values (uint8/uint16 or float, no gamma: files are taken to be linear).
    what : str, optional
        Name used in error messages.

    Returns
    -------
    ndarray, float64
    """
    image = np.asarray(image)
    if image.ndim != 2:
        raise ValueError(f"{what} must be a 2D monochrome image, got shape {image.shape}")
    if image.dtype.kind in "ui":
        return image.astype(np.float64) / np.iinfo(image.dtype).max
    if image.dtype.kind == "f":
        values = image.astype(np.float64)
        if not np.all(np.isfinite(values)) or values.min() < 0:
            raise ValueError(f"{what} must hold finite, non-negative values")
        return values
    raise ValueError(f"{what} has unsupported dtype {image.dtype}")


def _read(path):
    from lensmotion.image_io import read_image

    image, _ = read_image(path, colour="luminance")
    if image.ndim != 2:
        raise ValueError(f"{path}: expected one image plane, got shape {image.shape}")
    return image


def load_scene(background_path, layers=(), *, name=None):
    """Build a scene from image files (PNG/TIFF via :mod:`lensmotion.image_io`).

    Parameters
    ----------
    background_path : str or os.PathLike
        Background image; integer files are scaled by their dtype's maximum (0..1), float files kept.
    layers : sequence of (image_path, matte_path, velocity_px_per_s)
        Moving layers, back to front; the matte is read the same way and must lie in [0, 1].
    name : str, optional
        Scene name (default the background's file stem).

    Returns
    -------
    Scene
    """
    background = image_to_radiance(_read(background_path), what=str(background_path))
    built = []
    for index, entry in enumerate(layers):
        try:
            image_path, matte_path, velocity = entry
        except (TypeError, ValueError):
            raise ValueError(f"layer {index} must be (image_path, matte_path, velocity_px_per_s)") from None
        image = image_to_radiance(_read(image_path), what=str(image_path))
        matte = image_to_radiance(_read(matte_path), what=str(matte_path))
        if image.shape != background.shape or matte.shape != background.shape:
            raise ValueError(f"layer {index}: {image_path} is {image.shape[0]}x{image.shape[1]} and {matte_path} "
                             f"{matte.shape[0]}x{matte.shape[1]}, the background {background_path} "
                             f"{background.shape[0]}x{background.shape[1]}; all must match")
        if matte.max() > 1:
            raise ValueError(f"{matte_path}: a matte must lie in [0, 1], found {matte.max():g}")
        built.append(Layer(image, matte, velocity, name=Path(image_path).stem or f"layer{index}"))
    names = [layer.name for layer in built]
    for index, layer in enumerate(built):
        if names.count(layer.name) > 1 or layer.name == "background":
            built[index] = Layer(layer.image, layer.alpha, layer.velocity_px_per_s, f"layer{index}")
    return Scene(background, tuple(built), name or Path(background_path).stem,
                 {"background_path": str(background_path),
                  "layer_paths": [[str(entry[0]), str(entry[1])] for entry in layers]})
