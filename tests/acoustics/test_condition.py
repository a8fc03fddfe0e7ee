"""The conditioning stage against analytic results and traces built here."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from beadcol.acoustics.condition import (_expected_order_statistic, _median_rows,
                                        _rth_smallest, learn_band)


@given(n=st.integers(1, 12), seed=st.integers(0, 2 ** 31))
@settings(max_examples=20, deadline=None)
def test_expected_order_statistic_matches_sampling(n, seed):
    """The floor's scale: the mean r-th smallest of n unit exponentials, against 40,000
    draws (standard error below 1 % of the mean for every r)."""
    rng = np.random.default_rng(seed)
    s = np.sort(rng.exponential(size=(40_000, n)), axis=1)
    for r in range(1, n + 1):
        want = _expected_order_statistic(n, r)
        se = s[:, r - 1].std() / math.sqrt(s.shape[0])
        assert abs(s[:, r - 1].mean() - want) < 5 * se


@given(n=st.integers(1, 6), k=st.integers(1, 12), b=st.integers(1, 9), seed=st.integers(0, 2 ** 31),
       ties=st.booleans())
@settings(max_examples=60, deadline=None)
def test_order_statistics_equal_numpys(n, k, b, seed, ties):
    """The training's order statistics are numpy's to the bit: the r-th smallest of each
    block's segments (``numpy.partition``) and each bin's median (``numpy.median``), with
    ties and odd or even counts."""
    rng = np.random.default_rng(seed)
    a = rng.exponential(size=(n, k, b))
    if ties:
        a = np.round(a, 1)
    for r in range(1, k + 1):
        want = np.partition(a, r - 1, axis=1)[:, r - 1, :]
        assert np.array_equal(_rth_smallest(a, r), want)
    m = a.reshape(n * k, b)
    assert np.array_equal(_median_rows(np.ascontiguousarray(m.T)), np.median(m, axis=0))
    assert np.array_equal(_median_rows(m.T), np.median(m, axis=0))


def test_expected_order_statistic_closed_forms():
    """The minimum of n is exponential with mean 1/n; the maximum's mean is H_n."""
    assert _expected_order_statistic(7, 1) == pytest.approx(1 / 7)
    assert _expected_order_statistic(4, 4) == pytest.approx(1 + 1 / 2 + 1 / 3 + 1 / 4)


def test_white_noise_floor_is_its_psd():
    """White noise of variance s2 sampled at fs has the (two-sided, the periodogram's
    scaling here) PSD s2 / fs: the learned floor within 5 % of it (384 segments) and
    the excess a small fraction of it."""
    fs, s2 = 50_000.0, 4.0
    x = np.random.default_rng(3).normal(0, math.sqrt(s2), int(3 * fs))
    b = learn_band(x, fs)
    k = (b.freqs_hz > 500) & (b.freqs_hz < 20_000)
    assert np.median(b.floor_psd[k]) == pytest.approx(s2 / fs, rel=0.05)
    assert b.excess_psd[k].mean() < 0.05 * b.floor_psd[k].mean()


def _clicks_and_bursts(burst_amp: float, seed: int = 5):
    """3 s at 50 kHz: unit white noise; a 3.2 kHz click (1 ms decay, peak 10) every
    40 ms; tone bursts at 400-800 Hz of 50-300 ms covering about a third of the trace."""
    fs = 50_000.0
    rng = np.random.default_rng(seed)
    n = int(3 * fs)
    t = np.arange(n) / fs
    x = rng.normal(0, 1, n)
    tau = np.arange(int(8e-3 * fs)) / fs
    click = 10 * np.exp(-tau / 1e-3) * np.sin(2 * np.pi * 3200 * tau)
    for t0 in np.arange(0.01, 2.99, 0.04):
        i = int(t0 * fs)
        x[i:i + click.size] += click[: n - i]
    t0 = 0.05
    while t0 < 2.9:
        dur = rng.uniform(0.05, 0.3)
        m = (t >= t0) & (t < t0 + dur)
        f1 = rng.uniform(400, 800)
        x[m] += burst_amp * np.sin(2 * np.pi * f1 * t[m]) * np.sin(np.pi * (t[m] - t0) / dur)
        t0 += dur + rng.uniform(0.1, 0.6)
    return x, fs


@pytest.mark.parametrize("burst_amp", [3.0, 30.0])
def test_long_loud_bursts_do_not_take_the_band(burst_amp):
    """Background bursts of 50-300 ms, up to 3x the clicks' peak and carrying far more
    energy than they do, stay out of the band: it holds the clicks' 3.2 kHz and not the
    bursts' 400-800 Hz."""
    x, fs = _clicks_and_bursts(burst_amp)
    b = learn_band(x, fs)
    assert b.learned
    assert b.low_hz > 900 and b.low_hz < 3200 < (b.high_hz or fs)

