"""The separable symmetric filters (lensmotion.filters): scipy.ndimage.convolve1d(mode='reflect'), and the native
kernel giving numpy's bits."""

import numpy as np
import pytest
import scipy.ndimage

from lensmotion import filters, native_filter
from lensmotion.filters import filter_columns, filter_rows, filter_rows_block

needs_native = pytest.mark.skipif(not native_filter.available(),
                                  reason=f"native filters: {native_filter.load_error()}")
FUNCTIONS = [(filter_rows, 1), (filter_columns, 0)]


def _symmetric(rng, size):
    taps = rng.random(size) + 0.1
    taps = taps + taps[::-1]
    return taps / taps.sum()


@pytest.mark.parametrize("dtype, rtol", [(np.float64, 1e-12), (np.float32, 1e-6)])
@pytest.mark.parametrize("size", [1, 3, 5, 9, 21])
@pytest.mark.parametrize("shape", [(37, 50), (37, 7), (6, 11), (37, 11), (70, 10)])
def test_filters_are_convolve1d_reflect(rng, dtype, rtol, size, shape):
    image = (rng.random(shape) + 0.5).astype(dtype)
    taps = _symmetric(rng, size)
    for function, axis in FUNCTIONS:
        expected = scipy.ndimage.convolve1d(image.astype(np.float64), taps, axis=axis, mode="reflect")
        results = [function(image, taps, workers=workers, block_rows=block_rows)
                   for workers in (1, 2) for block_rows in (64, 16, 5, 1)]
        for result in results:
            assert result.dtype == dtype and result.shape == shape
            np.testing.assert_allclose(result, expected, rtol=rtol, atol=0)
        np.testing.assert_array_equal(results[0], results[4])  # workers 1 and 2, one block size
        np.testing.assert_array_equal(results[2], results[6])


@needs_native
@pytest.mark.parametrize("size", [1, 3, 7, 9, 21])
@pytest.mark.parametrize("shape", [(37, 50), (37, 7), (6, 11), (3, 2), (70, 1500), (1, 9)])
def test_the_native_filters_give_numpys_bits(rng, size, shape):
    image = (rng.random(shape) * 10.0 ** rng.uniform(-3, 3, shape)).astype(np.float32)
    taps = _symmetric(rng, size)
    for function, axis in FUNCTIONS:
        numpy_result = function(image, taps, engine="numpy", block_rows=5)
        native_result = function(image, taps, engine="native", block_rows=5, workers=2)
        np.testing.assert_array_equal(native_result, numpy_result)
        expected = scipy.ndimage.convolve1d(image.astype(np.float64), taps, axis=axis, mode="reflect")
        np.testing.assert_allclose(native_result, expected, rtol=2e-6, atol=0)


@needs_native
def test_the_native_row_filter_works_in_place_and_on_strided_planes(rng):
    taps = _symmetric(rng, 7)
    frame = rng.random((40, 64)).astype(np.float32)
    before = frame.copy()
    view = frame[3:30, 5:50]  # rows of pitch 64
    expected = np.empty_like(view)
    filter_rows_block(view.copy(), taps, expected, engine="numpy")
    filter_rows_block(view, taps, view, engine="native")
    np.testing.assert_array_equal(view, expected)
    outside = np.ones(frame.shape, dtype=bool)
    outside[3:30, 5:50] = False
    np.testing.assert_array_equal(frame[outside], before[outside])
    columns = filter_columns(frame[2:38, 4:60], taps, engine="native")
    np.testing.assert_array_equal(columns, filter_columns(np.ascontiguousarray(frame[2:38, 4:60]), taps,
                                                          engine="numpy"))


def test_filters_write_into_the_given_output_and_leave_the_input(rng):
    for dtype, rtol in ((np.float64, 1e-12), (np.float32, 1e-6)):
        image = rng.random((40, 30)).astype(dtype)
        copy = image.copy()
        taps = _symmetric(rng, 7)
        for function, axis in FUNCTIONS:
            out = np.empty_like(image)
            assert function(image, taps, out=out, block_rows=9, workers=2) is out
            np.testing.assert_allclose(out, scipy.ndimage.convolve1d(image.astype(np.float64), taps, axis=axis,
                                                                     mode="reflect"), rtol=rtol)
            np.testing.assert_array_equal(image, copy)


@pytest.mark.parametrize("taps", [[0.5, 0.5], [0.2, 0.3, 0.5], [0.25, 0.25, 0.25, 0.25], np.ones((3, 1)) / 3])
def test_filters_refuse_taps_that_are_not_odd_and_symmetric(taps):
    for function in (filter_rows, filter_columns):
        with pytest.raises(ValueError, match="odd, symmetric"):
            function(np.ones((10, 10)), taps)
    with pytest.raises(ValueError, match="odd, symmetric"):
        filter_rows_block(np.ones((10, 10)), taps, np.ones((10, 10)))


def test_filters_refuse_an_unknown_engine_and_native_on_float64():
    with pytest.raises(ValueError, match="unknown filter engine 'fast'"):
        filter_rows(np.ones((10, 10), np.float32), [1.0], engine="fast")
    with pytest.raises(ValueError, match="float32"):
        filter_columns(np.ones((10, 10)), [0.25, 0.5, 0.25], engine="native")


@needs_native
def test_the_native_kernels_refuse_what_they_cannot_read(rng):
    plane = rng.random((10, 12)).astype(np.float32)
    out = np.empty_like(plane)
    taps = np.array([0.25, 0.5, 0.25])
    with pytest.raises(ValueError, match="row_index must lie in 0..9"):
        native_filter.filter_columns(plane, np.arange(-1, 11), taps, out)
    with pytest.raises(ValueError, match="row_index needs 12 entries"):
        native_filter.filter_columns(plane, np.arange(10), taps, out)
    with pytest.raises(ValueError, match="not longer than the taps' half width 2"):
        native_filter.filter_rows(plane[:, :2], np.ones(5) / 5, out[:, :2])
    with pytest.raises(ValueError, match="out must be writeable"):
        out.flags.writeable = False
        native_filter.filter_rows(plane, taps, out)
    with pytest.raises(ValueError, match="source must have contiguous rows"):
        native_filter.filter_rows(plane[:, ::2], taps, np.empty((10, 6), np.float32))


def test_the_numpy_engine_runs_where_the_native_one_is_missing(rng, monkeypatch):
    image = rng.random((20, 30)).astype(np.float32)
    taps = _symmetric(rng, 5)
    expected = {function: function(image, taps, engine="numpy") for function, _ in FUNCTIONS}

    def refuse(*args):
        raise AssertionError("the native kernel was called although the library is missing")

    monkeypatch.setattr(native_filter, "available", lambda: False)
    monkeypatch.setattr(native_filter, "filter_rows", refuse)
    monkeypatch.setattr(native_filter, "filter_columns", refuse)
    assert filters._native_applies("auto", image) is False
    for function, _ in FUNCTIONS:
        np.testing.assert_array_equal(function(image, taps), expected[function])
    out = np.empty_like(image)
    filter_rows_block(image, taps, out)
    np.testing.assert_array_equal(out, expected[filter_rows])
