"""Argparse ``type=`` converters whose errors name the expected form (argparse adds the option's name)."""

from __future__ import annotations

import argparse
import math

__all__ = ["probability", "seed"]


def probability(text):
    """A probability option value: a number in 0..1.

    Parameters
    ----------
    text : str
        The command-line text.

    Returns
    -------
    float

    Raises
    ------
    argparse.ArgumentTypeError
        Not a number, or outside 0..1.
    """
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a probability, a number in 0..1 such as 0.01; got {text!r}")
    return value


def seed(text):
    """A random seed option value: a whole number >= 0 (what ``numpy.random.default_rng`` accepts).

    Parameters
    ----------
    text : str
        The command-line text.

    Returns
    -------
    int

    Raises
    ------
    argparse.ArgumentTypeError
        Not a whole number, or negative.
    """
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a seed, a whole number >= 0 such as 1; got {text!r}")
    return value
