"""The conditioning stage's helpers against numpy."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings, strategies as st

from beadcol.acoustics.condition import _median_rows


@given(rows=st.integers(1, 20), n=st.integers(1, 60), ties=st.booleans(),
       seed=st.integers(0, 2 ** 31))
@settings(max_examples=60, deadline=None)
def test_median_rows_equals_numpy_median(rows, n, ties, seed):
    """The training spectra's floor: the same values as ``numpy.median`` (odd and even
    counts, ties), from the rows' columns too (a transposed view)."""
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((n, rows))
    if ties:
        a = np.round(a * 2)
    assert np.array_equal(_median_rows(a.T), np.median(a, axis=0))
