"""Blur kernels as sums of weighted rectangles, exact or within a stated L1 error, for running-sum convolution.

A lens path made of constant-velocity segments spreads a point into a sum of boxes (each segment spends equal time
on every pixel it crosses), and so does a box or a '+' kernel. A rectangle's blur costs two reads per pixel with
running sums, whatever its size, so such a kernel blurs faster than an FFT can. :func:`decompose` finds the
rectangles: exactly (runs of equal values along rows, merged down the columns) or, with ``tolerance``, as the
fewest constant pieces per row whose L1 error stays within the budget, with the achieved error
(``BoxKernel.relative_error``) always computed and reported.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

__all__ = ["BoxKernel", "decompose", "box_blur_reference"]


@dataclass(frozen=True)
class BoxKernel:
    """A kernel written as ``sum_r weights[r] * 1[rows r0..r1, cols c0..c1]``.

    Attributes
    ----------
    rects : (R, 4) ndarray of int32
        ``(row0, row1, col0, col1)`` of each rectangle, half open, in kernel pixel coordinates.
    weights : (R,) ndarray of float64
        Value of each rectangle.
    shape : tuple of int
        Shape ``(K, L)`` of the kernel it approximates.
    relative_error : float
        ``||kernel - to_array()||_1 / ||kernel||_1`` (0 for an exact decomposition).
    """

    rects: np.ndarray
    weights: np.ndarray
    shape: tuple
    relative_error: float

    def to_array(self):
        """The kernel the rectangles add up to, shape ``self.shape`` (float64)."""
        return _sum_of_rectangles(self.rects, self.weights, self.shape)

    def offsets(self, adjoint=False):
        """The rectangles as ``(dy0, dy1, dx0, dx1)`` pixel offsets of the blur centred as ``mode='same'``.

        The blur ``H x`` (``adjoint=False``) is ``sum_r w_r sum_{dy, dx in rect} x[y + dy, x + dx]``; its adjoint
        ``H^T`` flips the offsets.

        Parameters
        ----------
        adjoint : bool, optional
            The offsets of ``H^T`` instead of ``H``.

        Returns
        -------
        (R, 4) ndarray of int32
        """
        centre_row = (self.shape[0] - 1) // 2
        centre_col = (self.shape[1] - 1) // 2
        r0, r1, c0, c1 = (self.rects[:, k].astype(np.int64) for k in range(4))
        if adjoint:
            offsets = np.stack([r0 - centre_row, r1 - centre_row, c0 - centre_col, c1 - centre_col], axis=1)
        else:
            offsets = np.stack([centre_row - r1 + 1, centre_row - r0 + 1, centre_col - c1 + 1, centre_col - c0 + 1],
                               axis=1)
        return np.ascontiguousarray(offsets, dtype=np.int32)

    def cost_per_pixel(self):
        """Reads and multiply-adds per output pixel of one blur (the native kernel's cost model).

        Each distinct vertical extent costs its running column sum (its height in reads when at most 2 rows,
        else 2) and a running sum along the row (2) if any of its rectangles is wider than one pixel; each
        rectangle then costs 1 (one pixel wide) or 2 reads. An extent one row high whose rectangles are all one
        pixel wide reads its taps straight from the image: 1 a rectangle, nothing else.
        """
        cost = 0.0
        extents = {}
        for r0, r1, c0, c1 in self.rects:
            extents.setdefault((int(r0), int(r1)), []).append(int(c1 - c0))
        for (r0, r1), widths in extents.items():
            height = r1 - r0
            if height == 1 and all(width == 1 for width in widths):
                cost += len(widths)
                continue
            cost += height if height <= 2 else 2
            cost += 2 if any(width > 1 for width in widths) else 0
            cost += sum(1 if width == 1 else 2 for width in widths)
        return cost


def _sum_of_rectangles(rects, weights, shape):
    """``sum_r weights[r] * 1[rect r]`` on a float64 array of ``shape``."""
    kernel = np.zeros(shape)
    for (r0, r1, c0, c1), weight in zip(rects, weights):
        kernel[r0:r1, c0:c1] += weight
    return kernel


def _row_pieces(values, budget):
    """Fewest constant pieces ``[(start, stop, value)]`` of ``values`` whose L1 error is <= ``budget``.

    Exact runs of equal values when ``budget`` is 0; otherwise a least-squares segmentation (dynamic programming
    over piece counts, each piece at its mean) grown until its L1 error fits the budget.
    """
    n = values.size
    if budget <= 0 or n <= 1:
        edges = np.flatnonzero(np.diff(values) != 0) + 1
        starts = np.concatenate([[0], edges])
        stops = np.concatenate([edges, [n]])
        return [(int(a), int(b), float(values[a])) for a, b in zip(starts, stops)]
    first = np.concatenate([[0.0], np.cumsum(values)])
    second = np.concatenate([[0.0], np.cumsum(values * values)])
    starts = np.arange(n + 1)
    best = np.full(n + 1, np.inf)
    best[0] = 0.0
    choices = []
    for pieces in range(1, n + 1):
        new = np.full(n + 1, np.inf)
        choice = np.zeros(n + 1, dtype=np.int64)
        for stop in range(pieces, n + 1):
            a = starts[pieces - 1:stop]
            length = stop - a
            total = first[stop] - first[a]
            cost = best[a] + (second[stop] - second[a]) - total * total / length
            k = int(np.argmin(cost))
            new[stop] = cost[k]
            choice[stop] = a[k]
        choices.append(choice)
        best = new
        result = []
        stop = n
        for level in range(pieces - 1, -1, -1):
            start = int(choices[level][stop])
            result.append((start, stop, float(values[start:stop].mean())))
            stop = start
        result.reverse()
        error = sum(float(np.abs(values[a:b] - v).sum()) for a, b, v in result)
        if error <= budget:
            return result
    raise AssertionError("unreachable: n pieces reproduce the row exactly")


def decompose(kernel, *, tolerance=0.0):
    """Write ``kernel`` as a sum of weighted rectangles (:class:`BoxKernel`).

    Parameters
    ----------
    kernel : (K, L) or (L,) array_like
        Non-negative blur kernel; an ``(L,)`` kernel is one row.
    tolerance : float, optional
        Largest relative L1 error ``||kernel - approximation||_1 / ||kernel||_1`` allowed (default 0: exact). A
        share of the budget goes to the pieces along each row (each row gets its part of the kernel's mass), the
        rest to merging pieces of consecutive rows with the same extent whose values lie within a relative spread
        of their mean; a few splits and spreads are tried and the cheapest result within the budget is kept
        (:meth:`BoxKernel.cost_per_pixel`).

    Returns
    -------
    BoxKernel
        With ``relative_error`` computed from the result, <= ``tolerance``.

    Raises
    ------
    ValueError
        If the kernel is empty, not finite, negative, all zero, or the tolerance is outside [0, 1).
    """
    kernel = np.asarray(kernel, dtype=np.float64)
    if kernel.ndim == 1:
        kernel = kernel[np.newaxis, :]
    if kernel.ndim != 2 or kernel.size == 0:
        raise ValueError(f"kernel must be 1D or 2D and not empty, got shape {kernel.shape}")
    if not np.all(np.isfinite(kernel)) or np.any(kernel < 0):
        raise ValueError("kernel must be finite and non-negative")
    if not kernel.sum() > 0:
        raise ValueError("kernel sums to zero")
    if not (0 <= tolerance < 1):
        raise ValueError(f"tolerance must be in [0, 1), got {tolerance!r}")
    return _decompose_cached(kernel.tobytes(), kernel.shape, float(tolerance))


@functools.lru_cache(maxsize=32)
def _decompose_cached(kernel_bytes, shape, tolerance):
    """:func:`decompose` of a checked float64 kernel given as bytes (a deblurring series reuses one PSF's
    decomposition: the '+' kernel's within 1 % takes about 0.2 s). The result's arrays are read-only."""
    kernel = np.frombuffer(kernel_bytes, dtype=np.float64).reshape(shape)
    mass = float(kernel.sum())
    shares = (0.0,) if tolerance == 0 else (0.25, 0.5, 0.75)
    spreads = (0.0,) if tolerance == 0 else tuple(tolerance * f for f in (0.25, 0.5, 1.0, 2.0, 4.0))
    best = None
    for share in shares:
        row_pieces = [_nonzero_row_pieces(row, share * tolerance) for row in kernel]
        for spread in spreads:
            rects, weights = _merge_down(row_pieces, spread)
            rects = np.asarray(rects, dtype=np.int32).reshape(-1, 4)
            weights = np.asarray(weights, dtype=np.float64)
            error = float(np.abs(_sum_of_rectangles(rects, weights, kernel.shape) - kernel).sum()) / mass
            if error > tolerance + 1e-12:
                continue
            candidate = BoxKernel(rects, weights, kernel.shape, error)
            if best is None or candidate.cost_per_pixel() < best.cost_per_pixel():
                best = candidate
    if best is None:
        raise AssertionError("unreachable: the exact runs meet any tolerance")
    best.rects.setflags(write=False)
    best.weights.setflags(write=False)
    return best


def _nonzero_row_pieces(row, relative_budget):
    """Constant pieces of a kernel row's non-zero span within ``relative_budget`` of the row's mass."""
    nonzero = np.flatnonzero(row)
    if nonzero.size == 0:
        return []
    lo, hi = int(nonzero[0]), int(nonzero[-1]) + 1
    pieces = _row_pieces(row[lo:hi], relative_budget * float(row.sum()))
    return [(a + lo, b + lo, v) for a, b, v in pieces if v != 0]


def _merge_down(row_pieces, relative_spread):
    """Merge pieces with the same column extent on consecutive rows into taller rectangles.

    A run of rows merges while every value lies within ``relative_spread`` of the run's mean (exact equality when
    ``relative_spread`` is 0); the merged rectangle takes the mean. A run also bridges a row whose piece of that
    extent is brighter, when the row after it continues the run (the vertical arms of a '+' through its centre):
    the rectangle covers that row too, and the row keeps the excess as a rectangle of its own (exact: the two add up
    to the piece), so one running column sum serves both arms.
    """
    runs = {}
    rects, weights = [], []

    def weight_of(values):
        return values[0] if relative_spread == 0 else float(np.mean(values))

    def fits(values, value):
        if relative_spread == 0:
            return all(v == value for v in values)
        mean = float(np.mean(values + [value]))
        return all(abs(v - mean) <= relative_spread * mean for v in values + [value])

    def close(extent, run):
        weight = weight_of(run["values"])
        rects.append((run["start"], run["stop"], extent[0], extent[1]))
        weights.append(weight)
        for row, value in run["bridges"]:
            rects.append((row, row + 1, extent[0], extent[1]))
            weights.append(value - weight)

    rows = row_pieces + [[]]
    for row_index, pieces in enumerate(rows):
        following = {(a, b): v for a, b, v in rows[row_index + 1]} if row_index + 1 < len(rows) else {}
        seen = set()
        for start, stop, value in pieces:
            extent = (start, stop)
            seen.add(extent)
            run = runs.get(extent)
            if run is not None and run["stop"] == row_index:
                if fits(run["values"], value):
                    run["values"].append(value)
                    run["stop"] += 1
                    continue
                after = following.get(extent)
                if value > weight_of(run["values"]) and after is not None and fits(run["values"], after):
                    run["bridges"].append((row_index, value))
                    run["stop"] += 1
                    continue
                close(extent, run)
            runs[extent] = {"start": row_index, "stop": row_index + 1, "values": [value], "bridges": []}
        for extent in [e for e, run in runs.items() if e not in seen]:
            close(extent, runs.pop(extent))
    return rects, weights


def box_blur_reference(image, offsets, weights):
    """``sum_r w_r sum_{dy, dx in rect r} image[y + dy, x + dx]`` with zeros outside, by shifted sums (slow, plain).

    The obviously correct version of the native kernel, for tests.

    Parameters
    ----------
    image : (M, N) ndarray
    offsets : (R, 4) array_like of int
        ``(dy0, dy1, dx0, dx1)`` per rectangle, half open.
    weights : (R,) array_like

    Returns
    -------
    (M, N) ndarray of float64
    """
    image = np.asarray(image, dtype=np.float64)
    rows, cols = image.shape
    out = np.zeros_like(image)
    for (dy0, dy1, dx0, dx1), weight in zip(np.asarray(offsets), np.asarray(weights, dtype=np.float64)):
        for dy in range(int(dy0), int(dy1)):
            for dx in range(int(dx0), int(dx1)):
                y0, y1 = max(0, -dy), min(rows, rows - dy)
                x0, x1 = max(0, -dx), min(cols, cols - dx)
                if y0 < y1 and x0 < x1:
                    out[y0:y1, x0:x1] += weight * image[y0 + dy:y1 + dy, x0 + dx:x1 + dx]
    return out
