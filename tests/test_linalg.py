"""beadcol.common._linalg.solve_small against numpy's LAPACK solve, both engines."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from beadcol.common._linalg import solve_small, solve_small_py


@pytest.mark.parametrize("fn", [solve_small_py, solve_small], ids=["python", "numba"])
@given(m=st.integers(1, 6), seed=st.integers(0, 10_000))
@settings(max_examples=60, deadline=None)
def test_solves_like_lapack(fn, m, seed):
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((m, m)) + 3 * np.eye(m) * rng.choice([-1, 1], m)
    b = rng.standard_normal(m)
    x = np.linalg.solve(a, b)
    aa, bb = a.copy(), b.copy()
    assert fn(aa, bb, m)
    np.testing.assert_allclose(bb, x, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("fn", [solve_small_py, solve_small], ids=["python", "numba"])
def test_singular_and_nan_are_refused(fn):
    a = np.array([[1.0, 2.0], [2.0, 4.0]])
    assert not fn(a.copy(), np.ones(2), 2)
    assert not fn(np.full((2, 2), np.nan), np.ones(2), 2)


def test_solves_the_leading_block_of_a_larger_buffer():
    a = np.zeros((4, 4))
    a[:2, :2] = [[2.0, 1.0], [1.0, 3.0]]
    b = np.array([3.0, 5.0, 99.0, 99.0])
    assert solve_small(a, b, 2)
    np.testing.assert_allclose(b[:2], np.linalg.solve([[2.0, 1.0], [1.0, 3.0]], [3.0, 5.0]))
    assert b[2] == 99.0
