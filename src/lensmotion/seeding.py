"""Seeds that can be written down: every random draw starts from an integer seed that a result records."""

from __future__ import annotations

import numpy as np

__all__ = ["fresh_seed", "resolve_seed", "recordable_seed"]


def fresh_seed():
    """A new seed from the operating system's entropy: a whole number below 2**53.

    ``numpy.random.default_rng(fresh_seed())`` draws the same numbers every time it is given that seed, so
    a run that was started without a seed can be repeated from the seed it records. 53 bits keep the seed
    exact in every JSON reader and in an int64 array.

    Returns
    -------
    int
    """
    return int(np.random.SeedSequence().generate_state(1, np.uint64)[0] >> np.uint64(11))


def resolve_seed(seed):
    """The seed to use: ``seed`` itself, or a :func:`fresh_seed` when it is None.

    Parameters
    ----------
    seed : None, int or numpy.random.Generator
        What the caller passed.

    Returns
    -------
    int or numpy.random.Generator
        An integer for None and integers (whole numbers >= 0), the Generator unchanged.

    Raises
    ------
    ValueError
        A negative or non-integer seed.
    """
    if seed is None:
        return fresh_seed()
    if isinstance(seed, np.random.Generator):
        return seed
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"a seed must be a whole number >= 0 or a numpy Generator, got {seed!r}")
    return int(seed)


def recordable_seed(seed):
    """The JSON-ready form of a resolved seed: the integer, or None for a Generator (whose state is not a seed).

    Parameters
    ----------
    seed : int or numpy.random.Generator

    Returns
    -------
    int or None
    """
    return int(seed) if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) else None
