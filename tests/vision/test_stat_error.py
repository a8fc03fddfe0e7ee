"""h_cm's statistical error (``vision.profiles._sem``) against the spread of many time averages.

The reference: the event-driven simulation of the reference column (N = 10, d = 2.99 mm,
f = 21 Hz, A = 1.97 mm), sampled at 50 frames a second for 2700 s.  Its per-frame mean bead
height, cut into 300-frame stretches (a video's length), gives 450 time averages; the truth
is the whole series' mean (the long-time mean).  A quoted error should hold it within
1 sigma / 2 sigma in ~0.68 / 0.95 of the stretches, and its median should match the spread
of the averages.  Beside it a process whose spectrum is known in closed form.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from beadcol.vision.profiles import _sem

FPS = 50.0
STRETCH = 300


@pytest.fixture(scope="module")
def column_heights():
    from beadcol.sim import Observables, SimParams, simulate
    p = SimParams(beads=10, eps=0.92, eps_plate=1.0, frequency_hz=21.0, amplitude_m=1.97e-3,
                  diameter_m=2.99e-3)
    n = 450 * STRETCH
    t0 = 200 / p.frequency_hz
    r = simulate(p, periods=200 + n / FPS * p.frequency_hz, transient_periods=200, seed=7,
                 observables=Observables(frame_rate_hz=FPS, trajectory_start_s=t0))
    z = r.trajectory[[f"z{i + 1}_m" for i in range(10)]].to_numpy(float) * 1e3
    return z.mean(axis=1)[:n]


def _coverage(series, truth, stretch):
    m = series[: series.size // stretch * stretch].reshape(-1, stretch)
    se = np.array([_sem(x) for x in m])
    pull = np.abs(m.mean(axis=1) - truth) / se
    return float(np.mean(pull < 1)), float(np.mean(pull < 2)), se, m.mean(axis=1)


def test_the_error_covers_the_simulated_columns_long_time_mean(column_heights):
    h = column_heights
    c1, c2, se, means = _coverage(h, h.mean(), STRETCH)
    spread = float(np.std(means, ddof=1))
    # the correlation time read short (e.g. Geyer's initial positive sequence, corrected for
    # the series' own mean) gives a median error ~0.86 of the spread and covers ~0.63 / 0.87
    assert 0.9 < np.median(se) / spread < 1.1, (np.median(se), spread)
    assert 0.64 < c1 < 0.74, c1
    assert c2 > 0.885, c2


def _ar1_in_white(rng, n, phi, sig_e, sig_w, burn=200):
    e = rng.normal(0, sig_e, n + burn)
    y = np.empty(n + burn)
    y[0] = e[0] / math.sqrt(1 - phi ** 2)
    for t in range(1, n + burn):
        y[t] = phi * y[t - 1] + e[t]
    return y[burn:] + rng.normal(0, sig_w, n)


@pytest.mark.parametrize("phi", [0.0, 0.8, 0.9])
def test_the_error_of_a_process_with_a_known_spectrum(phi):
    """AR(1) in white noise, ``var(mean) = (g_0 + sig_w^2 + 2 sum_k (1 - k/n) g_k) / n``.

    ``g_k = sig_e^2 phi^k / (1 - phi^2)``; at ``phi = 0.9`` the correlation time is 19
    samples, the column's at 50 fps.
    """
    rng = np.random.default_rng(3)
    n, sig_e, sig_w = 300, 1.0, 2.0
    k = np.arange(1, n)
    g0 = sig_e ** 2 / (1 - phi ** 2)
    exact = math.sqrt((g0 + sig_w ** 2 + 2 * np.sum((1 - k / n) * g0 * phi ** k)) / n)
    se, dev = [], []
    for _ in range(300):
        x = _ar1_in_white(rng, n, phi, sig_e, sig_w)
        se.append(_sem(x))
        dev.append(x.mean())
    se, dev = np.array(se), np.abs(np.array(dev))
    assert 0.85 < np.median(se) / exact < 1.15, (np.median(se), exact)
    assert 0.62 < np.mean(dev < se) < 0.76
    assert np.mean(dev < 2 * se) > 0.9


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.floats(-1e3, 1e3), st.floats(1e-3, 1e3),
       st.integers(8, 400))
def test_the_error_moves_with_the_series_scale_and_ignores_its_offset(seed, c, k, n):
    x = np.cumsum(np.random.default_rng(seed).normal(size=n)) * 0.1 + \
        np.random.default_rng(seed + 1).normal(size=n)
    a, b = _sem(x), _sem(c + k * x)
    assert math.isclose(b, k * a, rel_tol=1e-6), (a, b)


def test_short_constant_and_missing_series():
    assert math.isnan(_sem(np.arange(3.0)))
    assert _sem(np.arange(7.0)) == pytest.approx(np.std(np.arange(7.0), ddof=1) / math.sqrt(7))
    assert _sem(np.full(50, 3.0)) == 0.0
    x = np.random.default_rng(0).normal(size=200)
    y = x.copy()
    y[[5, 50]] = np.nan
    assert _sem(y) == _sem(np.delete(x, [5, 50]))


def test_the_benchs_study_reports_each_column():
    from beadcol.benchmarks.vision import STAT_COLUMNS, _stat_error_study, _stat_report
    rows = _stat_error_study(6, stretch=100)
    assert [(r["beads"], r["stretches"]) for r in rows] == [(b, 6) for b, _ in STAT_COLUMNS]
    assert all(r["spread_mm"] > 0 and r["median_err_mm"] > 0 for r in rows)
    assert _stat_report(rows).count("covers") == len(STAT_COLUMNS)
