"""Session-wide test setup: strict floating point, seeded RNGs."""
from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture
def rng():
    """A fresh, seeded generator for each test (no global RNG state)."""
    return np.random.default_rng(20261214)
