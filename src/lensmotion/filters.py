"""Symmetric FIR filters of planes along rows and columns with mirrored edges: the native kernel, numpy elsewhere.

The capture's optics blur and the brick wall's anti-aliasing are separable filters with a few symmetric taps.
A float32 plane goes to the C kernels of :mod:`lensmotion.native_filter` where they load; other dtypes, layouts
and machines without the library go through numpy as sums of mirrored pairs of shifted slices. Both compute
``acc = t_0 c``, then ``acc = acc + (a_j + b_j) t_j`` for ``j = 1..r`` in the working precision, so they give the
same bits. Edges mirror with the edge sample repeated (scipy.ndimage's 'reflect', numpy.pad's 'symmetric').
"""

from __future__ import annotations

import numpy as np
import scipy.ndimage

from lensmotion import native_filter
from lensmotion.threads import run_blocks

__all__ = ["ENGINES", "filter_columns", "filter_rows", "filter_rows_block", "filter_shifted", "source_index",
           "symmetric_taps"]

#: The engines of :func:`filter_rows` and :func:`filter_columns`: 'auto' takes the native one where it applies.
ENGINES = ("auto", "native", "numpy")


def source_index(start, stop, size, mode):
    """Indices into an axis of ``size`` samples for the window positions ``start..stop - 1``.

    Parameters
    ----------
    start, stop : int
        First and one-past-last window position (may lie outside ``0..size - 1``).
    size : int
        Samples along the axis.
    mode : {'reflect', 'constant'}
        'reflect' mirrors with the edge sample repeated (``numpy.pad``'s 'symmetric', periodic beyond one
        reflection); 'constant' marks positions outside the axis with -1 (zero).

    Returns
    -------
    ndarray of int, shape (stop - start,)
    """
    positions = np.arange(start, stop)
    if mode == "constant":
        return np.where((positions >= 0) & (positions < size), positions, -1)
    folded = np.mod(positions, 2 * size)
    return np.where(folded >= size, 2 * size - 1 - folded, folded)


def symmetric_taps(taps):
    """``taps`` as float64 after checking they are odd in number and symmetric.

    Parameters
    ----------
    taps : array_like, shape (2 r + 1,)
        Filter taps.

    Returns
    -------
    ndarray of float64, shape (2 r + 1,)

    Raises
    ------
    ValueError
        If they are not one-dimensional, odd in number and symmetric (to 1e-15).
    """
    taps = np.asarray(taps, dtype=np.float64)
    if taps.ndim != 1 or taps.size % 2 != 1 or not np.allclose(taps, taps[::-1], rtol=0, atol=1e-15):
        raise ValueError(f"a symmetric filter needs an odd, symmetric set of taps, got {taps!r}")
    return taps


def _native_applies(engine, *planes):
    """Whether ``engine`` sends these planes to the C kernels ('native' insists, saying why it cannot)."""
    if engine not in ENGINES:
        raise ValueError(f"unknown filter engine {engine!r}; choose one of {', '.join(map(repr, ENGINES))}")
    if engine == "numpy":
        return False
    problems = [problem for problem in map(native_filter.plane_problem, planes) if problem is not None]
    if engine == "native":
        if problems:
            raise ValueError(f"the native filter needs float32 planes: a plane {problems[0]}")
        if not native_filter.available():
            raise RuntimeError(native_filter.load_error())
        return True
    return not problems and native_filter.available()


def filter_shifted(padded, taps, out, axis):
    """``out[i] = sum_j taps[j] padded[i + j]`` along ``axis`` for symmetric taps, as sums of shifted slices.

    Parameters
    ----------
    padded : ndarray, shape (rows + 2 r, cols) or (rows, cols + 2 r)
        Input, ``r = taps.size // 2`` extra samples each side along ``axis`` (any array module numpy dispatches).
    taps : ndarray, shape (2 r + 1,)
        Symmetric taps (float64; applied in ``out``'s dtype).
    out : ndarray, shape (rows, cols)
        Result, written in place.
    axis : {0, 1}
        The filtered axis.
    """
    half = taps.size // 2
    length = out.shape[axis]

    def part(offset):
        return padded[:, offset:offset + length] if axis == 1 else padded[offset:offset + length]

    dtype = out.dtype.type
    np.multiply(part(half), dtype(taps[half]), out=out)
    pair = np.empty_like(out)
    for j in range(1, half + 1):
        np.add(part(half - j), part(half + j), out=pair)
        pair *= dtype(taps[half + j])
        out += pair


def filter_rows_block(source, taps, out, *, engine="auto"):
    """``out = source`` filtered along axis 1 with symmetric ``taps`` (mirrored edges), in one call.

    Parameters
    ----------
    source : ndarray, shape (rows, cols)
        Float plane.
    taps : ndarray, shape (2 r + 1,)
        Symmetric taps (float64; applied in ``out``'s dtype).
    out : ndarray, shape (rows, cols)
        Result, written in place; may be ``source`` itself.
    engine : {'auto', 'native', 'numpy'}, optional
        'auto' (default) takes the C kernel for float32 planes where it loads.
    """
    taps = symmetric_taps(taps)
    _filter_rows_block(source, taps, out, _native_applies(engine, source, out))


def _filter_rows_block(source, taps, out, native):
    """:func:`filter_rows_block` for checked ``taps``, the engine decided (``native``: the C kernel)."""
    half = taps.size // 2
    cols = source.shape[1]
    if half == 0:
        np.multiply(source, out.dtype.type(taps[0]), out=out)
        return
    if cols <= half:
        scipy.ndimage.convolve1d(source, taps.astype(out.dtype), axis=1, mode="reflect", output=out)
        return
    if native:
        native_filter.filter_rows(source, taps, out)
        return
    padded = np.empty((source.shape[0], cols + 2 * half), dtype=out.dtype)
    padded[:, half:half + cols] = source
    padded[:, :half] = source[:, half - 1::-1]
    padded[:, half + cols:] = source[:, :cols - half - 1:-1]
    filter_shifted(padded, taps, out, axis=1)


def _filter_columns_block(source, start, stop, taps, out, native):
    """Rows ``start..stop - 1`` of ``source`` filtered along axis 0 with symmetric ``taps`` (mirrored edges)."""
    half = taps.size // 2
    rows = source.shape[0]
    if native:
        native_filter.filter_columns(source, source_index(start - half, stop + half, rows, "reflect"), taps, out)
    elif start - half >= 0 and stop + half <= rows:
        filter_shifted(source[start - half:stop + half], taps, out, axis=0)
    else:
        filter_shifted(source[source_index(start - half, stop + half, rows, "reflect")], taps, out, axis=0)


def filter_rows(image, taps, *, out=None, workers=1, block_rows=64, engine="auto"):
    """Filter along axis 1 with symmetric ``taps``, mirrored edges (scipy.ndimage's 'reflect' mode), on threads.

    Parameters
    ----------
    image : ndarray, shape (rows, cols)
        Float image (not modified).
    taps : array_like, shape (2 r + 1,)
        Symmetric taps.
    out : ndarray, shape (rows, cols), optional
        Result (default a new array of ``image``'s dtype); must not overlap ``image``.
    workers : int, optional
        Threads over blocks of rows.
    block_rows : int, optional
        Rows per block (a block and its temporaries stay in cache).
    engine : {'auto', 'native', 'numpy'}, optional
        'auto' (default) takes the C kernel for float32 planes where it loads; the engines give the same bits.

    Returns
    -------
    ndarray, shape (rows, cols)
        ``scipy.ndimage.convolve1d(image, taps, axis=1, mode='reflect')`` up to rounding.
    """
    return _filter_blocks(image, taps, out, workers, block_rows, engine,
                          lambda taps, start, stop, out, native: _filter_rows_block(image[start:stop], taps, out,
                                                                                    native))


def filter_columns(image, taps, *, out=None, workers=1, block_rows=64, engine="auto"):
    """Filter along axis 0 with symmetric ``taps``, mirrored edges (scipy.ndimage's 'reflect' mode), on threads.

    Parameters
    ----------
    image : ndarray, shape (rows, cols)
        Float image (not modified).
    taps : array_like, shape (2 r + 1,)
        Symmetric taps.
    out : ndarray, shape (rows, cols), optional
        Result (default a new array of ``image``'s dtype); blocks of output rows read their neighbours' rows, so
        ``out`` must not overlap ``image``.
    workers : int, optional
        Threads over blocks of rows.
    block_rows : int, optional
        Rows per block.
    engine : {'auto', 'native', 'numpy'}, optional
        'auto' (default) takes the C kernel for float32 planes where it loads; the engines give the same bits.

    Returns
    -------
    ndarray, shape (rows, cols)
        ``scipy.ndimage.convolve1d(image, taps, axis=0, mode='reflect')`` up to rounding.
    """
    return _filter_blocks(image, taps, out, workers, block_rows, engine,
                          lambda taps, start, stop, out, native: _filter_columns_block(image, start, stop, taps, out,
                                                                                       native))


def _filter_blocks(image, taps, out, workers, block_rows, engine, filter_block):
    """The driver of :func:`filter_rows` and :func:`filter_columns`: ``filter_block(taps, start, stop,
    out[start:stop], native)`` for blocks of ``block_rows`` output rows, on threads; returns ``out`` (new if None)."""
    taps = symmetric_taps(taps)
    out = np.empty_like(image) if out is None else out
    native = _native_applies(engine, image, out) and image.shape[0] > 0
    starts = range(0, image.shape[0], block_rows)

    def block(index):
        start = starts[index]
        stop = min(image.shape[0], start + block_rows)
        filter_block(taps, start, stop, out[start:stop], native)

    run_blocks(block, len(starts), workers)
    return out
