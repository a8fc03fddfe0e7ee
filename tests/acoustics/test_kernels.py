"""beadcol.acoustics._kernels: every numba kernel agrees with its pure-Python reference."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from beadcol.acoustics import _kernels as K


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


@given(n=st.integers(10, 400), seed=st.integers(0, 10_000))
@settings(max_examples=20, deadline=None)
def test_sosfilt_and_jump_difference_match_reference(n, seed):
    from scipy.signal import butter
    sos = np.ascontiguousarray(butter(2, [1000, 9000], btype="bandpass", fs=50_000, output="sos"))
    x = np.random.default_rng(seed).standard_normal(n)
    a, b = np.empty(n), np.empty(n)
    zi = np.random.default_rng(seed + 1).standard_normal((sos.shape[0], 2))
    K._sosfilt(sos, x, zi, a)
    K._sosfilt_py(sos, x, zi, b)
    np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)
    for w in (1, 7, 25):
        c, d = np.empty(n), np.empty(n)
        K._jump_difference(a, w, 1.5, 0.3, c)
        K._jump_difference_py(a, w, 1.5, 0.3, d)
        np.testing.assert_allclose(c, d, rtol=1e-9, atol=1e-10)


def _ring(n, t0, f=0.066, tau=150.0):
    i = np.arange(n, dtype=float)
    return np.where(i > t0, np.exp(-(i - t0) / tau) * np.sin(2 * np.pi * f * (i - t0)), 0.0)


@pytest.mark.parametrize("hinge", [True, False])
def test_characterise_clicks_matches_reference(rng, hinge):
    n = 3000
    x = _ring(n, 700.3) + 0.6 * _ring(n, 1990.7, f=0.11) + 1e-3 * rng.standard_normal(n)
    clip = np.zeros(n, np.uint8)
    cand = np.array([705, 1995], np.int64)
    a, b = np.empty((2, 7)), np.empty((2, 7))
    args = (x, x, clip, cand, 25, 14, 8, 50, 25, 15, 3, hinge, 2)
    K._characterise_clicks(*args, a)
    K._characterise_clicks_py(*args, b)
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(a[:, 0], [700.3, 1990.7], atol=0.1 if hinge else 1.0)
    assert a[1, 4] > a[0, 4]  # the second click is higher-pitched


def _smooth_ring(n, t0):
    """A band-limited click: a ringing with a smooth (Gaussian-ramp) onset."""
    i = np.arange(n, dtype=float)
    d = np.clip(i - t0, 0.0, None)
    return (1 - np.exp(-(d / 3.0) ** 2)) * np.exp(-d / 40.0) * np.sin(2 * np.pi * 0.08 * d)


def test_template_alignment_recovers_known_shifts(rng):
    """Windows of one waveform at known sub-sample lags: the kernels find the lags."""
    L, r, k = 60, 5, 12
    lags = rng.uniform(-3, 3, k)
    i = np.arange(L + 2 * r, dtype=float)
    wins = np.stack([_smooth_ring(L + 2 * r, r + 10.0 + d) for d in lags])
    tmpl = _smooth_ring(L, 10.0)
    out = [np.zeros(k) for _ in range(3)], [np.zeros(k) for _ in range(3)]
    K._xcorr_shift(wins, tmpl, r, 16, *out[0])
    K._xcorr_shift_py(wins, tmpl, r, 16, *out[1])
    for u, v in zip(*out):
        np.testing.assert_allclose(u, v, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(out[0][0], lags, atol=0.02)
    np.testing.assert_allclose(out[0][1], 1.0, atol=0.02)
    good = np.ones(k, bool)
    t1, t2 = np.zeros(L), np.zeros(L)
    K._align_windows(wins, good, lags, r, t1)
    K._align_windows_py(wins, good, lags, r, t2)
    np.testing.assert_allclose(t1, t2, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(t1, tmpl, atol=0.02)
    assert i.size == L + 2 * r


def test_sinusoid_sums_match_reference(rng):
    d = rng.standard_normal(5000)
    w = 2 * np.pi * 25 / 5000.0
    a, b = np.empty(9), np.empty(9)
    K._sinusoid_sums(d, np.cos(0.3), np.sin(0.3), np.cos(w), np.sin(w), a)
    K._sinusoid_sums_py(d, np.cos(0.3), np.sin(0.3), np.cos(w), np.sin(w), b)
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-8)


def test_ncc_lag_finds_the_onset_not_a_later_cycle(rng):
    """A template starting with silence, a slowly rising ringing: the normalised
    correlation finds the onset, where the plain one prefers a later, louder cycle."""
    L, r = 40, 20
    i = np.arange(L + 2 * r, dtype=float)
    d = np.clip(i - (r + 25.0), 0, None)
    row = np.where(d > 0, (1 - np.exp(-d / 60.0)) * np.sin(2 * np.pi * d / 16.0), 0.0)
    tmpl = row[r:r + L].copy()  # lag r: the template itself
    shifts = (-5, 0, 3)
    wins = np.stack([np.roll(row, s) for s in shifts]) + 1e-4 * rng.standard_normal((3, row.size))
    a, b = np.zeros(3, np.int64), np.zeros(3, np.int64)
    K._ncc_lag(wins, tmpl, r, a)
    K._ncc_lag_py(wins, tmpl, r, b)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, shifts)
    plain = [int(np.argmax([tmpl @ w[k:k + L] for k in range(2 * r + 1)])) - r for w in wins]
    assert plain != list(shifts)


@given(n=st.integers(120, 3000), seed=st.integers(0, 10_000), w=st.integers(2, 30))
@settings(max_examples=25, deadline=None)
def test_detect_pass_equals_its_parts(n, seed, w):
    from scipy.signal import butter
    sos = np.ascontiguousarray(butter(2, [1000, 9000], btype="bandpass", fs=50_000, output="sos"))
    rng = np.random.default_rng(seed)
    x = rng.standard_normal(n) + np.where(np.arange(n) > n // 2, 4 * np.sin(0.5 * np.arange(n)), 0)
    zi = rng.standard_normal((2, 2))
    outs = []
    for f in (K._detect_pass, K._detect_pass_py):
        y, s = np.empty(n), np.empty(n)
        c, wk = np.zeros(n, np.int64), np.zeros(n, np.int64)
        k = f(sos, x, zi, w, 1.5, 0.7, 3.0, 1.0, 3, y, s, c, wk)
        outs.append((y, s, c[:k[0]], wk[:k[1]]))
    for a, b in zip(*outs):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)


def test_condition_windows_matches_reference(rng):
    """Gather + run-in mean + band-pass in one kernel = numpy gather + scipy sosfilt,
    also for windows whose run-in starts before the trace."""
    from beadcol.acoustics.onsets import _band_sos
    x = rng.standard_normal(3000) + 0.3
    sos = np.ascontiguousarray(_band_sos(50_000.0, 1000.0, 15_000.0))
    offs = np.array([0, 5, 40, 900, 2500], np.int64)
    a, b = np.empty((offs.size, 300)), np.empty((offs.size, 300))
    K._condition_windows(x, offs, 64, sos, a)
    K._condition_windows_py(x, offs, 64, sos, b)
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


def test_conditioned_windows_across_chunks(rng):
    """Chunked reading gives the same windows as one block; windows leaving the trace
    are zero and flagged."""
    from beadcol.acoustics.flight_times import conditioned_windows
    from beadcol.acoustics.onsets import _band_sos
    x = rng.standard_normal(20_000)
    sos = _band_sos(50_000.0, 1000.0, None)
    get = lambda a, b: x[a:b]
    starts = np.array([-10, 3, 4000, 9000, 15_000, 19_900], np.int64)
    w1, ok1 = conditioned_windows(get, x.size, sos, starts, 200, 128, chunk=1024)
    w2, ok2 = conditioned_windows(get, x.size, sos, starts, 200, 128, chunk=1 << 20)
    np.testing.assert_array_equal(ok1, [False, True, True, True, True, False])
    np.testing.assert_array_equal(ok1, ok2)
    np.testing.assert_allclose(w1, w2, rtol=1e-12, atol=1e-15)
    assert not w1[~ok1].any()


def _assert_fast_sosfilt_equals_scipy_in_two_chunks(sos, x):
    """K._sosfilt_fast over x[:60000] then x[60000:] = scipy's sosfilt to rounding, the
    filter state carried between the chunks as scipy carries it."""
    from scipy.signal import sosfilt, sosfilt_zi
    zi = sosfilt_zi(sos) * x[0]
    ref, zf = sosfilt(sos, x[:60_000], zi=zi)
    ref2, _ = sosfilt(sos, x[60_000:], zi=zf)
    z = zi.copy()
    a, b = np.empty(60_000), np.empty(x.size - 60_000)
    K._sosfilt_fast(sos, np.ascontiguousarray(x[:60_000]), z, a)
    np.testing.assert_allclose(z, zf, rtol=1e-12, atol=1e-12)
    K._sosfilt_fast(sos, np.ascontiguousarray(x[60_000:]), z, b)
    scale = np.max(np.abs(ref))
    assert np.max(np.abs(a - ref)) < 1e-12 * scale
    assert np.max(np.abs(b - ref2)) < 1e-12 * scale


@pytest.mark.parametrize("band", [(1000.0, 19_531.0), (300.0, 5000.0)])
def test_four_lane_bandpass_equals_scipy_across_chunks(rng, band):
    """The four-lane filter (long inputs) = scipy's sosfilt to rounding, and its final
    state carries over to the next chunk as scipy's does."""
    from scipy.signal import butter, sosfilt_zi
    sos = np.ascontiguousarray(butter(2, list(band), btype="bandpass", fs=50_000.0, output="sos"))
    n = 80_000
    x = rng.standard_normal(n) + 0.4 + np.sin(2 * np.pi * 25.0 * np.arange(n) / 50_000.0)
    assert n >= 16 * K._settle_samples(sos)  # the lanes are used
    _assert_fast_sosfilt_equals_scipy_in_two_chunks(sos, x)
    np.testing.assert_allclose(K._unit_zi(sos), sosfilt_zi(sos), rtol=1e-12, atol=1e-14)


def test_detect_pass_long_input_equals_its_parts(rng):
    """Long inputs take the four-lane filter and statistic: still the references' output
    (to rounding), the same candidates."""
    from scipy.signal import butter, sosfilt_zi
    sos = np.ascontiguousarray(butter(2, [1000, 19_000], btype="bandpass", fs=50_000, output="sos"))
    n = 40_000
    x = 0.1 * rng.standard_normal(n) + 0.3
    for c in rng.integers(100, n - 500, 40):  # clicks, some near the lane boundaries
        x[c:c + 300] += np.exp(-np.arange(300) / 60.0) * np.sin(0.9 * np.arange(300))
    x[9_990:10_300] += np.exp(-np.arange(310) / 60.0) * np.sin(0.9 * np.arange(310))
    zi = sosfilt_zi(sos) * x[0]
    outs = []
    for f in (K._detect_pass, K._detect_pass_py):
        y, s = np.empty(n), np.empty(n)
        c, wk = np.zeros(n, np.int64), np.zeros(n, np.int64)
        k = f(sos, x, zi, 25, 1.5, 0.01, 0.05, 0.02, 5, y, s, c, wk)
        outs.append((y, s, c[:k[0]], wk[:k[1]]))
    assert outs[0][2].size >= 30
    for a, b in zip(*outs):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


def test_one_section_highpass_takes_the_lanes_and_equals_scipy(rng):
    """A band reaching 0.45 fs is a one-section high-pass: the four-lane filter (an
    identity second section) and the four-window conditioning equal scipy's sosfilt,
    state carried over as scipy's."""
    from scipy.signal import butter
    sos = np.ascontiguousarray(butter(2, 1367.0, btype="highpass", fs=50_000.0, output="sos"))
    assert sos.shape[0] == 1
    n = 80_000
    x = rng.standard_normal(n) + 0.4 + np.sin(2 * np.pi * 25.0 * np.arange(n) / 50_000.0)
    _assert_fast_sosfilt_equals_scipy_in_two_chunks(sos, x)
    offs = np.array([0, 5, 40, 900, 2500, 7000, 31_000, 50_000, 79_000], np.int64)
    w1, w2 = np.empty((offs.size, 300)), np.empty((offs.size, 300))
    K._condition_windows(x, offs, 64, sos, w1)
    K._condition_windows_py(x, offs, 64, sos, w2)
    np.testing.assert_allclose(w1, w2, rtol=1e-9, atol=1e-12)


def test_selection_median_equals_numpy(rng):
    """The selection median (training scales, segment spectra) is numpy's, bit for bit:
    odd and even counts, ties, short and long inputs."""
    for i in range(400):
        n = int(rng.integers(1, 600))
        v = rng.integers(0, 4, n).astype(float) if i % 3 == 0 else rng.standard_normal(n)
        work = np.empty(n)
        assert K._median_of(v, work) == np.median(v)
        assert K._median_abs_dev(v, 0.25, work) == np.median(np.abs(v - 0.25))
    per = rng.exponential(size=(391, 129))
    per[:, 5] = 1.0  # a constant bin
    m1, a1 = np.empty(129), np.empty(129)
    m2, a2 = np.empty(129), np.empty(129)
    K._segment_spectra(per, m1, a1, np.empty(391))
    K._segment_spectra_py(per, m2, a2)
    np.testing.assert_array_equal(m1, m2)
    np.testing.assert_array_equal(a1, a2)


@pytest.mark.parametrize("k_rows, L, r, up", [(70, 60, 5, 16), (33, 40, 2, 4), (5, 90, 15, 8)])
def test_xcorr_shift_gemm_matches_reference(rng, k_rows, L, r, up):
    """The matrix-product correlation (rows in blocks of 32, a block cut short, few and
    many lags) gives the loop kernel's lags, amplitudes and correlations to rounding."""
    lags = rng.uniform(-r + 1.5, r - 1.5, k_rows)
    wins = np.stack([_smooth_ring(L + 2 * r, r + 10.0 + d) for d in lags])
    wins += 0.01 * rng.standard_normal(wins.shape)
    tmpl = _smooth_ring(L, 10.0)
    out = [[np.zeros(k_rows) for _ in range(3)] for _ in range(3)]
    K._xcorr_shift_gemm(wins, tmpl, r, up, *out[0])
    K._xcorr_shift(wins, tmpl, r, up, *out[1])
    K._xcorr_shift_py(wins, tmpl, r, up, *out[2])
    for ref in out[1:]:
        for u, v in zip(out[0], ref):
            np.testing.assert_allclose(u, v, rtol=1e-9, atol=1e-9)
    if L >= 60:  # (a template long enough for the ringing: the true lags)
        np.testing.assert_allclose(out[0][0], lags, atol=0.05)
    sh, amp = np.zeros(k_rows), np.zeros(k_rows)
    K._xcorr_shift_gemm(wins, tmpl, r, up, sh, amp, np.zeros(0))  # (no rho)
    np.testing.assert_array_equal(sh, out[0][0])


def test_gather_rows_zero_outside(rng):
    y = rng.standard_normal(50)
    starts = np.array([0, 10, 45, -3, 50], np.int64)
    out = np.full((5, 8), 7.0)
    K._gather_rows(y, starts, out)
    np.testing.assert_array_equal(out[0], y[:8])
    np.testing.assert_array_equal(out[1], y[10:18])
    np.testing.assert_array_equal(out[2], np.r_[y[45:], np.zeros(3)])
    # before the trace: zero there, then the trace's first samples (a landing in the
    # trace's first 0.8 ms gets a drive-locked window)
    np.testing.assert_array_equal(out[3], np.r_[np.zeros(3), y[:5]])
    np.testing.assert_array_equal(out[4], 0.0)
    out2 = np.full((5, 8), 7.0)
    K._gather_rows2(y[:20], y[20:], starts, out2)
    np.testing.assert_array_equal(out2, out)
    # the python engine's windows of a band-passed trace: the same rows
    from beadcol.acoustics.locked import _windows
    w_py, a_py = _windows(None, y.size, None, starts, 8, engine="python", conditioned=y)
    np.testing.assert_array_equal(w_py, out)


@given(stat=st.lists(st.floats(-5, 5), min_size=1, max_size=300), gap=st.integers(0, 10),
       thr=st.sampled_from([(1.0, 0.3), (0.3, 1.0), (1.0, 1.0)]))
@settings(max_examples=60, deadline=None)
def test_pick_runs2_is_two_pickers(stat, gap, thr):
    """Both thresholds' runs in one sweep: the picks of two separate _pick_runs."""
    s = np.asarray(stat)
    oa, ob = np.zeros(s.size, np.int64), np.zeros(s.size, np.int64)
    ka, kb = K._pick_runs2(s, thr[0], thr[1], gap, oa, ob)
    ra, rb = np.zeros(s.size, np.int64), np.zeros(s.size, np.int64)
    assert ka == K._pick_runs_py(s, thr[0], gap, ra)
    assert kb == K._pick_runs_py(s, thr[1], gap, rb)
    np.testing.assert_array_equal(oa[:ka], ra[:ka])
    np.testing.assert_array_equal(ob[:kb], rb[:kb])


def test_strike_time_kernel_matches_numpy_model():
    """template_impact_time: the numba kernel of the mode model gives the numpy model's
    strike time (to rounding), and the strike of a rendered two-mode template."""
    from scipy.signal import sosfilt
    from beadcol.acoustics.flight_times import _mic_sos, template_impact_time
    from beadcol.acoustics.onsets import _band_sos
    fs, up, t_c = 50_000.0, 16, 25.37
    # a template rendered as the model describes it: modes struck at t_c, through the
    # microphone (at 16 fs) and the conditioning band-pass
    j = np.arange(75 * up)
    tau = (j - t_c * up) / (fs * up)
    x = np.where(tau >= 0, np.exp(-np.clip(tau, 0, None) / 2e-3)
                 * (np.sin(2 * np.pi * 4100.0 * tau) + 0.6 * np.sin(2 * np.pi * 9300.0 * tau)),
                 0.0)
    x = sosfilt(_mic_sos((20.0, 20_000.0), fs * up), x)[::up]
    tmpl = sosfilt(_band_sos(fs, 1000.0, 19_500.0), x)
    kw = dict(band_hz=(1000.0, 19_500.0), mic_band_hz=(20.0, 20_000.0))
    a = template_impact_time(tmpl, fs, 26.0, **kw)
    b = template_impact_time(tmpl, fs, 26.0, engine="python", **kw)
    assert a is not None and abs(a - b) < 1e-9
    assert abs(a - t_c) < 0.05


def test_rails_mask_near_candidates(rng):
    """The rails mask near the candidates only: the full mask there, zero elsewhere."""
    x = np.clip(rng.standard_normal(2000) * 0.6, -1.0, 1.0)
    full = np.empty(x.size, np.uint8)
    K._rails_mask(x, 0.99, -0.99, full)
    cand = np.array([5, 300, 310, 1990], np.int64)
    near = np.zeros(x.size, np.uint8)
    K._rails_mask_near(x, 0.99, -0.99, cand, 20, 40, near)
    inside = np.zeros(x.size, bool)
    for c in cand:
        inside[max(0, c - 20):c + 41] = True
    np.testing.assert_array_equal(near[inside], full[inside])
    assert not near[~inside].any() and full[~inside].any()


@pytest.mark.parametrize("k_c, m", [(2, 7000), (1, 20_000), (2, 0)])
def test_fused_fold_equals_the_two_folds_to_the_bit(rng, k_c, m):
    """_fold_both_k: the power fold of every sample and the synchronous average of the
    first m, in one sweep -- the same bins, to the bit, as _fold_bins_k and
    _coherent_fold_k one after the other (a part of a trace: i0 > 0)."""
    from beadcol.acoustics._kernels import _coherent_fold_k, _fold_bins_k, _fold_both_k
    y = rng.standard_normal(20_000)
    i0, c0, dc = 1234, 0.377, 25.0137 / 50_000.0
    nb, ns = 400 * k_c, 3998
    a1, n1, a2, n2 = np.zeros(nb), np.zeros(nb), np.zeros(ns), np.zeros(ns)
    _fold_bins_k(y, y.size, i0, c0, dc, a1, n1, k_c)
    _coherent_fold_k(y, m, i0, c0, dc, a2, n2)
    b1, m1, b2, m2 = np.zeros(nb), np.zeros(nb), np.zeros(ns), np.zeros(ns)
    _fold_both_k(y, y.size, i0, c0, dc, b1, m1, k_c, b2, m2, m)
    for u, v in ((a1, b1), (n1, m1), (a2, b2), (n2, m2)):
        np.testing.assert_array_equal(u, v)
    assert n2.sum() == m and n1.sum() == y.size
