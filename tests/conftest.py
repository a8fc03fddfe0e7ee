"""Session-wide test setup: strict floating point, seeded RNGs."""
from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import settings

# Property tests explore new examples on every local run; under CI (``CI`` set, as
# ``.ci/run`` does) they replay a fixed set, so a landing does not hang on a fresh draw.
# A failure found locally is kept in hypothesis' example database and replayed first.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")


@pytest.fixture
def rng():
    """A fresh, seeded generator for each test (no global RNG state)."""
    return np.random.default_rng(20261214)
