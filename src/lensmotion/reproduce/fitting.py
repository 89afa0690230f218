"""Least-squares fit of the paper's 1/sqrt(i) PSF model (eq. 2) to a measured or simulated 1D kernel profile."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SqrtFit", "fit_sqrt_length"]


@dataclass(frozen=True)
class SqrtFit:
    """Best fit of the sampled, sum-normalised model B(i) = 1/sqrt(i), i = 1..N, to a kernel profile.

    Attributes
    ----------
    length_px : int
        Best-fit N (pixels).
    vertex_index : int
        Index of the profile bin that holds the model's first tap (the vertex).
    flipped : bool
        True when the profile's vertex is at its right end (the model was fitted to the reversed profile).
    residual_rms : float
        RMS of the profile minus the model over the fitted support (same units as the profile).
    relative_residual : float
        ``||profile - model|| / ||profile||``.
    """

    length_px: int
    vertex_index: int
    flipped: bool
    residual_rms: float
    relative_residual: float


def fit_sqrt_length(profile, *, max_length_px=None, vertex_search_px=3):
    """Fit the length N of the sampled 1/sqrt PSF to a kernel profile by exact least squares over N.

    The model is zero outside ``[vertex, vertex + N)``, so mass elsewhere counts as error. For every
    candidate vertex bin and every N the squared error has the closed form
    ``sum p^2 - 2 C_N / S_N + H_N / S_N^2`` with ``S_N = sum_{i<=N} i^-1/2``, ``H_N = sum_{i<=N} 1/i`` and
    ``C_N = sum_{i<=N} p[v + i - 1] i^-1/2``, so all N are scored at once from prefix sums.

    Parameters
    ----------
    profile : array_like, shape (n,)
        Non-negative kernel profile along the motion axis (normalised here to sum 1).
    max_length_px : int, optional
        Largest N considered (default ``3 n``).
    vertex_search_px : int, optional
        The vertex is searched within this many bins of the profile's peak (default 3).

    Returns
    -------
    SqrtFit
    """
    profile = np.asarray(profile, dtype=float)
    if profile.ndim != 1 or profile.size < 2:
        raise ValueError(f"profile must be 1D with at least 2 bins, got shape {profile.shape}")
    if not np.all(np.isfinite(profile)) or np.any(profile < 0) or profile.sum() <= 0:
        raise ValueError("profile must be finite, non-negative and not all zero")
    profile = profile / profile.sum()
    peak = int(np.argmax(profile))
    flipped = peak > (profile.size - 1) / 2
    if flipped:
        profile = profile[::-1]
        peak = profile.size - 1 - peak
    max_length = int(max_length_px or 3 * profile.size)
    padded = np.concatenate([profile, np.zeros(max_length)])
    i = np.arange(1, max_length + 1, dtype=float)
    inverse_sqrt = 1.0 / np.sqrt(i)
    s_n = np.cumsum(inverse_sqrt)
    h_n = np.cumsum(1.0 / i)
    total_power = float(np.sum(profile**2))
    best = None
    for vertex in range(max(0, peak - vertex_search_px), min(profile.size, peak + vertex_search_px + 1)):
        c_n = np.cumsum(padded[vertex:vertex + max_length] * inverse_sqrt)
        error = total_power - 2.0 * c_n / s_n + h_n / s_n**2
        error[0] = np.inf
        index = int(np.argmin(error))
        if best is None or error[index] < best[0]:
            best = (float(error[index]), index + 1, vertex)
    error, length, vertex = best
    error = max(error, 0.0)
    support = max(profile.size, vertex + length)
    residual_rms = float(np.sqrt(error / support))
    relative = float(np.sqrt(error / total_power))
    vertex_index = (len(profile) - 1 - vertex) if flipped else vertex
    return SqrtFit(int(length), int(vertex_index), bool(flipped), residual_rms, relative)
