"""Shared pytest fixtures for the lensmotion test suite (generic helpers only)."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture
def rng():
    """A seeded numpy Generator, so random test data is reproducible."""
    return np.random.default_rng(20110408)
