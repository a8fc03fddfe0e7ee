"""The whitened matched filter of the drive-locked search on traces built here: coloured
noise of known spectrum, ringing landings at known samples."""
from __future__ import annotations

from statistics import NormalDist

import numpy as np
from hypothesis import given, settings, strategies as st

from beadcol.acoustics._matched import correlate_windows, matched_filter

FS = 50_000.0


def _trace(rng, n=150_000, loud=40, faint_amp=0.0):
    """AR(1)-coloured noise (a strongly low-frequency-heavy spectrum), loud landings
    every 3000 samples and faint ones midway between them: a 4-kHz and a 9-kHz mode
    decaying in 0.5 and 0.3 ms."""
    e = rng.normal(0, 1, n)
    y = np.empty(n)
    acc = 0.0
    for i in range(n):  # (pure Python: 150k samples, fast enough)
        acc = 0.9 * acc + e[i]
        y[i] = acc
    t = np.arange(int(4e-3 * FS)) / FS
    click = (np.exp(-t / 0.5e-3) * np.sin(2 * np.pi * 4e3 * t)
             + 0.6 * np.exp(-t / 0.3e-3) * np.sin(2 * np.pi * 9e3 * t))
    loud_at = 1000 + 3000 * np.arange(loud)
    for i in loud_at:
        y[i:i + click.size] += 30 * click
    faint_at = loud_at + 1500
    if faint_amp:
        for i in faint_at:
            y[i:i + click.size] += faint_amp * click
    return y, loud_at, faint_at


@settings(max_examples=5, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1))
def test_noise_output_is_unit_and_faint_landings_peak_at_their_onset(seed):
    """Between the clicks the output's spread over coloured noise is 1 within 15 %
    (its own scale); the faint landings (peak 1.5x the noise's sample spread) peak
    within 2 samples of their onsets (nine in ten at least: the others slip by a ringing
    cycle), and at their onsets the output's median exceeds the one-sided threshold for
    the lags a +-0.3 ms search tests."""
    rng = np.random.default_rng(seed)
    y, loud_at, faint_at = _trace(rng, faint_amp=1.5 * 2.3)  # (AR(1) 0.9: sd 2.3)
    mf = matched_filter(y, FS, loud_at, length_s=2e-3)
    assert mf is not None and mf.landings == 40
    quiet = np.concatenate([mf.z[i + 400:i + 1000] for i in loud_at[:-1]])
    assert 0.85 < np.std(quiet) < 1.15
    h = 15
    thr = NormalDist().inv_cdf(1.0 - 0.01 / (faint_at.size * (2 * h + 1) / 2))
    peaks = np.array([i - h + np.argmax(mf.z[i - mf.lead_samples - h:i - mf.lead_samples + h + 1])
                      for i in faint_at])
    assert np.mean(np.abs(peaks - faint_at) <= 2) >= 0.9
    z_at = mf.z[faint_at - mf.lead_samples]
    assert np.median(z_at) > thr


def test_too_few_landings_give_no_filter():
    rng = np.random.default_rng(1)
    y, loud_at, _ = _trace(rng, n=30_000, loud=4)
    assert matched_filter(y, FS, loud_at, length_s=2e-3) is None


@settings(max_examples=30, deadline=None)
@given(n=st.integers(1, 300), width=st.integers(1, 80), taps=st.integers(1, 60),
       starts=st.lists(st.integers(-120, 350), min_size=1, max_size=6),
       seed=st.integers(0, 2 ** 31 - 1))
def test_correlate_windows_is_the_correlation_over_each_window(n, width, taps, starts, seed):
    """Against numpy.correlate on the zero-padded trace, window by window (windows
    reaching past either end included)."""
    rng = np.random.default_rng(seed)
    y, k = rng.normal(size=n), rng.normal(size=taps)
    got = correlate_windows(y, np.array(starts), width, k)
    pad = 500
    yp = np.concatenate([np.zeros(pad), y, np.zeros(pad)])
    for row, s in zip(got, starts):
        ref = np.correlate(yp[pad + s:pad + s + width + taps - 1], k, mode="valid")
        np.testing.assert_allclose(row, ref, rtol=0, atol=1e-12 * max(1.0, np.abs(ref).max()))


def test_windows_and_peaks_agree_with_the_whole_output():
    """z_windows and peaks read the same output as the whole-trace z (brute force:
    argmax over the slice of z), at the trace's ends too."""
    rng = np.random.default_rng(3)
    y, loud_at, faint_at = _trace(rng, faint_amp=1.5 * 2.3)
    mf = matched_filter(y, FS, loud_at, length_s=2e-3)
    z = mf.z
    assert z.size == y.size
    np.testing.assert_allclose(mf.z_windows(faint_at[:5] - 7, 30),
                               np.array([z[i - 7:i + 23] for i in faint_at[:5]]), atol=1e-9)
    probe = np.concatenate([faint_at, [3, y.size - 2]])
    h = 15
    got, ok = mf.peaks(probe, h, 4.0)
    for u, g, k in zip(probe, got, ok):
        lo, hi = max(0, u - mf.lead_samples - h), min(z.size, u - mf.lead_samples + h + 1)
        j = lo + int(np.argmax(z[lo:hi]))
        assert k == (z[j] > 4.0)
        assert g == (j + mf.lead_samples if k else u)
