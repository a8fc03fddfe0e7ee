"""acoustics._kernels: every numba kernel agrees with its pure-Python reference."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from acoustics import _kernels as K


@given(n=st.integers(5, 300), w=st.integers(1, 40), seed=st.integers(0, 10_000))
@settings(max_examples=30, deadline=None)
def test_jump_statistic_matches_reference(n, w, seed):
    y = np.random.default_rng(seed).standard_normal(n)
    a, b, c, d = (np.empty(n) for _ in range(4))
    K._jump_statistic(y, w, 0.7, a, b)
    K._jump_statistic_py(y, w, 0.7, c, d)
    np.testing.assert_allclose(a, c, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(b, d, rtol=1e-9, atol=1e-12)


@given(stat=st.lists(st.floats(-5, 5), min_size=1, max_size=200), gap=st.integers(0, 10))
@settings(max_examples=50, deadline=None)
def test_pick_runs_matches_reference(stat, gap):
    s = np.asarray(stat)
    o1, o2 = np.zeros(s.size, np.int64), np.zeros(s.size, np.int64)
    k1 = K._pick_runs(s, 1.0, gap, o1)
    k2 = K._pick_runs_py(s, 1.0, gap, o2)
    assert k1 == k2
    np.testing.assert_array_equal(o1[:k1], o2[:k2])
    assert np.all(s[o1[:k1]] > 1.0)


def test_aic_and_hinge_match_reference(rng):
    n = 40
    i = np.arange(n, dtype=float)
    t0 = 17.3
    x = 0.2 + 0.01 * i + np.where(i > t0, 3.0 * (i - t0) - 0.2 * (i - t0) ** 2, 0.0)
    x = x + 0.01 * rng.standard_normal(n)
    assert K._aic_pick(x, 2, n - 2) == K._aic_pick_py(x, 2, n - 2)
    c1, c2 = np.zeros(5), np.zeros(5)
    w = np.ones(n)
    a = K._hinge_onset(x, w, 15.0, 20.0, 0.05, 3, 2, c1)
    b = K._hinge_onset_py(x, w, 15.0, 20.0, 0.05, 3, 2, c2)
    assert a == pytest.approx(b, abs=1e-6)
    assert a == pytest.approx(t0, abs=0.02)


def test_hinge_ignores_zero_weight_samples():
    n = 40
    i = np.arange(n, dtype=float)
    x = np.where(i > 20.4, 2.0 * (i - 20.4), 0.0)
    w = np.ones(n)
    x_bad = x.copy()
    x_bad[30:] = 5.0  # "clipped"
    w[30:] = 0.0
    c = np.zeros(5)
    assert K._hinge_onset(x_bad, w, 18.0, 23.0, 0.05, 3, 2, c) == pytest.approx(20.4, abs=1e-3)
