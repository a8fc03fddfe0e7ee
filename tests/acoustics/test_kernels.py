"""Each numba kernel of beadcol.acoustics._kernels against its pure-Python reference,
and the filters against scipy's."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from beadcol.acoustics import _kernels as k
from beadcol.acoustics.condition import butterworth_sos, noise_statistics


@given(lo=st.floats(100, 5000), hi=st.floats(6000, 18000), fs=st.sampled_from([40e3, 50e3, 100e3]))
@settings(max_examples=20, deadline=None)
def test_butterworth_equals_scipy(lo, hi, fs):
    from scipy.signal import butter, sosfreqz
    ours = butterworth_sos(fs, lo, hi)
    ref = np.vstack([butter(4, lo, "highpass", fs=fs, output="sos"),
                     butter(2, hi, "lowpass", fs=fs, output="sos")])
    w = np.linspace(50, 0.49 * fs, 400)
    _, h1 = sosfreqz(ours, worN=w, fs=fs)
    _, h2 = sosfreqz(ref, worN=w, fs=fs)
    np.testing.assert_allclose(np.abs(h1), np.abs(h2), rtol=1e-9, atol=1e-12)


def _sosfilt(fn, sos, x, out):
    """The band-energy kernel (or its reference) as a plain filter from rest."""
    fn(sos, x, 0.0, 0, 1, out, np.empty(out.size))


def test_sosfilt_and_band_energy_agree_with_reference_and_scipy(rng):
    from scipy.signal import sosfilt
    sos = butterworth_sos(50e3, 800.0, 9000.0)
    x = rng.standard_normal(3000) + 0.3
    a, b = np.empty(3000), np.empty(3000)
    _sosfilt(k._band_energy, sos, x, a)
    _sosfilt(k._band_energy_py, sos, x, b)
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(a, sosfilt(sos, x), rtol=1e-10, atol=1e-12)
    y1, y2, e1, e2 = np.empty(2995), np.empty(2995), np.empty(599), np.empty(599)
    k._band_energy(sos, x, 0.3, 100, 5, y1, e1)
    k._band_energy_py(sos, x, 0.3, 100, 5, y2, e2)
    np.testing.assert_allclose(y1, y2, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(e1, e2, rtol=1e-12)
    np.testing.assert_allclose(e1, (y1 ** 2).reshape(599, 5).sum(axis=1), rtol=1e-12)


def test_filtfilt_rows_agree_and_are_zero_phase(rng):
    from scipy.signal import sosfilt
    sos = butterworth_sos(50e3, 1000.0, None)
    x = rng.standard_normal(4000)
    starts = np.array([0, 5, 1500, 3900], dtype=np.int64)
    a, b = np.empty((4, 80)), np.empty((4, 80))
    k._filtfilt_rows(sos, x, starts, 300, a, k.ROW_LANES)
    k._filtfilt_rows_py(sos, x, starts, 300, b)
    np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)
    # inside the trace (no mirroring) a row is scipy's filter run forwards then backwards
    # over the padded window from rest
    w = x[1200:1880] - x[1200:1880].mean()
    ref = sosfilt(sos, sosfilt(sos, w)[::-1])[::-1]
    np.testing.assert_allclose(a[2], ref[300:380], rtol=1e-9, atol=1e-12)


@given(rows=st.integers(1, 40), lanes=st.integers(1, 20), length=st.integers(1, 60),
       pad=st.integers(0, 40), sections=st.sampled_from([(2, None), (4, None), (4, 9000.0)]),
       seed=st.integers(0, 2 ** 31))
@settings(max_examples=40, deadline=None)
def test_filtfilt_rows_side_by_side_equal_the_reference_to_the_bit(rows, lanes, length, pad,
                                                                   sections, seed):
    """Windows filtered side by side in lanes (any count, a short last group, windows
    mirrored at either end of the trace) are those filtered one at a time to the bit,
    and the reference's (its mean summed pairwise) to rounding."""
    rng = np.random.default_rng(seed)
    sos = butterworth_sos(50e3, 800.0, sections[1], high_pass_order=sections[0])
    x = rng.standard_normal(int(rng.integers(length + 2 * pad + 2, 600))) + 0.3
    starts = rng.integers(-pad - 5, x.size + 5, rows).astype(np.int64)
    a, one, b = np.empty((rows, length)), np.empty((rows, length)), np.empty((rows, length))
    k._filtfilt_rows(sos, x, starts, pad, a, lanes)
    k._filtfilt_rows(sos, x, starts, pad, one, 1)
    k._filtfilt_rows_py(sos, x, starts, pad, b)
    assert np.array_equal(a, one)
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12 * np.abs(b).max())


def _aic_argmin_brute(w, lo, hi):
    """The change point minimising k log var(w[:k]) + (n - k) log var(w[k:]), from running
    sums over every k at once (a reference written apart from the kernel's loop)."""
    n = w.size
    k = np.arange(1, n)
    c1, c2 = np.cumsum(w)[:-1], np.cumsum(w ** 2)[:-1]
    v1 = c2 / k - (c1 / k) ** 2
    t1, t2 = w.sum() - c1, (w ** 2).sum() - c2
    v2 = t2 / (n - k) - (t1 / (n - k)) ** 2
    ok = (k >= max(lo, 2)) & (k < min(hi, n - 2)) & (v1 > 0) & (v2 > 0)
    a = np.where(ok, k * np.log(np.where(ok, v1, 1.0)) + (n - k) * np.log(np.where(ok, v2, 1.0)),
                 np.inf)
    return int(k[np.argmin(a)])


@given(n=st.integers(60, 200), cut=st.floats(0.25, 0.75), seed=st.integers(0, 2 ** 31))
@settings(max_examples=30, deadline=None)
def test_aic_pick_agrees_with_its_reference_and_a_brute_force(n, cut, seed):
    r = np.random.default_rng(seed)
    w = r.standard_normal(n)
    w[int(cut * n):] *= 20.0
    got = k._aic_pick(w, 0, n)
    assert got == k._aic_pick_py(w, 0, n)
    assert got == _aic_argmin_brute(w, 0, n)


def test_aic_pick_finds_a_variance_step():
    """A 20x step in the noise's scale is found where it is: an estimate, so judged over many
    draws (fixed seeds), not on each: the first samples after the step can be small by chance
    and the pick then lands a few samples late."""
    r = np.random.default_rng(20261222)
    err = []
    for _ in range(1000):
        n = int(r.integers(60, 201))
        c = int(r.uniform(0.25, 0.75) * n)
        w = r.standard_normal(n)
        w[c:] *= 20.0
        err.append(abs(k._aic_pick(w, 0, n) - c))
    err = np.asarray(err)
    assert np.mean(err <= 1) >= 0.97
    assert np.mean(err <= 3) >= 0.995
    assert err.max() <= 8


def test_render_clicks_agree():
    out1, out2 = np.zeros(2000), np.zeros(2000)
    args = (0.0, 1 / 50e3, np.array([0.005, 0.02]), np.array([1.0, 0.5]), np.array([15e-6, 20e-6]),
            np.array([3300.0, 12500.0]), np.array([4e-3, 0.5e-3]), np.array([[1.0, 0.3], [0.2, 1.0]]),
            8.0)
    k._render_clicks(*args, out1)
    k._render_clicks_py(*args, out2)
    np.testing.assert_allclose(out1, out2, rtol=1e-9, atol=1e-12)


def test_noise_statistics_against_simulated_noise(rng):
    """The Gamma shape of a window's energy matches filtered white noise's mean and
    variance (brute force over many windows)."""
    sos = butterworth_sos(50e3, 2000.0, 6000.0)
    gain, kk = noise_statistics(sos, 50)
    from scipy.signal import sosfilt
    y = sosfilt(sos, rng.standard_normal(2_000_000))[5000:]
    s = (y[: y.size // 50 * 50] ** 2).reshape(-1, 50).sum(axis=1)
    assert np.mean(y ** 2) == pytest.approx(gain, rel=0.02)
    assert s.mean() ** 2 / s.var() == pytest.approx(kk, rel=0.08)


def test_engine_names():
    assert k.kernels("python").aic_onsets is k._aic_onsets_py
    from beadcol.common.errors import ParameterError
    with pytest.raises(ParameterError, match="engine: expected one of"):
        k.kernels("fortran")


def test_inelastic_next_agrees_with_reference_and_the_renderer():
    """The landing predictor's kernel equals its reference, and predicts the exact
    inelastic landings of the forward model from each previous one."""
    import math
    from beadcol.acoustics._kernels import _inelastic_next, _inelastic_next_py
    from beadcol.acoustics.synthetic import inelastic_block_landings
    from beadcol.common.constants import G_M_S2
    f, gamma = 25.0, 4.1
    t = inelastic_block_landings(f, gamma * G_M_S2 / (2 * math.pi * f) ** 2 * 1e3, 1.0,
                                 drive_phase_rad=0.4)[0]
    phi = np.array([0.4, 2.0, 5.5])
    a, b = np.empty((3, t.size - 1)), np.empty((3, t.size - 1))
    _inelastic_next(t[:-1], 2 * math.pi * f, gamma, G_M_S2, phi, a)
    _inelastic_next_py(t[:-1], 2 * math.pi * f, gamma, G_M_S2, phi, b)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a[0], t[1:], rtol=0, atol=1e-6)


@given(gamma=st.floats(1.02, 12.0), f=st.floats(5.0, 120.0), seed=st.integers(0, 2 ** 31))
@settings(max_examples=25, deadline=None)
def test_inelastic_next_equals_reference_over_drives(gamma, f, seed):
    """Over drives from barely above Gamma = 1 to high Gamma (flights of up to several
    periods, marched above the plate's crest without a sine): the kernel's landings
    equal the reference's to 1e-9 s."""
    import math
    from beadcol.acoustics._kernels import _inelastic_next, _inelastic_next_py
    from beadcol.common.constants import G_M_S2
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0.0, 2.0, 30))
    phi = rng.uniform(0.0, 2 * math.pi, 3)
    a, b = np.empty((3, t.size)), np.empty((3, t.size))
    _inelastic_next(t, 2 * math.pi * f, gamma, G_M_S2, phi, a)
    _inelastic_next_py(t, 2 * math.pi * f, gamma, G_M_S2, phi, b)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)


@pytest.mark.parametrize("hp, lp", [(2, None), (4, None), (2, 9000.0), (4, 9000.0)])
def test_filters_of_one_to_three_sections_equal_their_reference_to_the_bit(rng, hp, lp):
    """The kernels hold up to three sections' state in registers (as many as
    ``butterworth_sos`` makes): the same arithmetic as the references' array-held step, so
    the same bits; a fourth section is refused."""
    sos = butterworth_sos(50e3, 800.0, lp, high_pass_order=hp)
    x = rng.standard_normal(2000) + 0.3
    a, b = np.empty(2000), np.empty(2000)
    _sosfilt(k._band_energy, sos, x, a)
    _sosfilt(k._band_energy_py, sos, x, b)
    assert np.array_equal(a, b)
    y1, y2, e1, e2 = np.empty(2000), np.empty(2000), np.empty(400), np.empty(400)
    k._band_energy(sos, x, 0.3, 100, 5, y1, e1)
    k._band_energy_py(sos, x, 0.3, 100, 5, y2, e2)
    assert np.array_equal(y1, y2)
    with pytest.raises(ValueError, match="at most 3"):
        _sosfilt(k._band_energy, np.vstack([sos] * 4), x, a)


@given(k_rows=st.integers(1, 6), r=st.integers(1, 12), L=st.integers(1, 40),
       extra=st.integers(0, 10), seed=st.integers(0, 2 ** 31))
@settings(max_examples=40, deadline=None)
def test_template_match_kernels_agree_with_reference_and_brute_force(k_rows, r, L, extra, seed):
    """Lagged correlations and energies, energy envelopes and re-cut windows: the kernels
    equal their references to the bit (sums in the same order) and a brute-force loop to
    rounding."""
    rng = np.random.default_rng(seed)
    a = r + int(rng.integers(0, 5))
    rows = rng.standard_normal((k_rows, a + r + L + extra)) * 10.0 ** rng.uniform(-3, 3)
    tmpl = rng.standard_normal(L)
    c1, e1, c2, e2 = (np.empty((k_rows, 2 * r + 1)) for _ in range(4))
    k._lagged_products(rows, tmpl, a, r, c1, e1)
    k._lagged_products_py(rows, tmpl, a, r, c2, e2)
    assert np.array_equal(c1, c2) and np.array_equal(e1, e2)
    for i in range(k_rows):
        for g in range(-r, r + 1):
            seg = rows[i, a + g: a + g + L]
            scale = np.abs(seg).max() * np.abs(tmpl).max() * L
            assert abs(c1[i, g + r] - seg @ tmpl) <= 1e-12 * scale
            assert abs(e1[i, g + r] - seg @ seg) <= 1e-12 * (rows[i] ** 2).sum()
    smooth = int(rng.integers(1, rows.shape[1] + 3))
    v1, v2 = np.empty_like(rows), np.empty_like(rows)
    k._box_energy(rows, smooth, v1)
    k._box_energy_py(rows, smooth, v2)
    assert np.array_equal(v1, v2)
    ref = np.array([np.convolve(v, np.ones(smooth) / smooth, "same") for v in rows ** 2])
    if smooth <= rows.shape[1]:  # (numpy's 'same' takes the longer input's length)
        np.testing.assert_allclose(v1, ref, rtol=1e-9, atol=1e-12 * (rows ** 2).sum())
    starts = rng.integers(-5, rows.shape[1] + 5, k_rows)
    g1, g2 = np.empty((k_rows, 7)), np.empty((k_rows, 7))
    k._gather_rows(rows, starts, g1)
    k._gather_rows_py(rows, starts, g2)
    assert np.array_equal(g1, g2)
    assert np.array_equal(g1[0], rows[0, np.clip(starts[0] + np.arange(7), 0, rows.shape[1] - 1)])
    if r >= 2:  # the match: best lag refined by a parabola, the correlation there
        s1, p1, s2, p2 = (np.empty(k_rows) for _ in range(4))
        k._match_rows(rows, tmpl, a, r, s1, p1)
        k._match_rows_py(rows, tmpl, a, r, s2, p2)
        np.testing.assert_allclose(s1, s2, rtol=0, atol=1e-9)
        np.testing.assert_allclose(p1, p2, rtol=1e-12, atol=1e-15)
        # a row holding the template itself at lag g is found there, correlation 1
        g = int(rng.integers(-r + 1, r))
        row = rng.standard_normal((1, rows.shape[1])) * 1e-9
        row[0, a + g: a + g + L] = 3.0 * tmpl
        sh, rh = np.empty(1), np.empty(1)
        k._match_rows(row, tmpl, a, r, sh, rh)
        if L >= 3:
            assert abs(sh[0] - g) < 0.5 and abs(rh[0] - 1.0) < 1e-6


@given(m=st.integers(1, 6), kf=st.integers(0, 3), seed=st.integers(0, 2 ** 31))
@settings(max_examples=25, deadline=None)
def test_ringing_fit_kernels_agree_with_reference(m, kf, seed):
    """The ringing onset's least-squares residuals at every candidate onset: kernels and
    references (numpy's batched Gram matrices and solves) agree to rounding, and no fit
    explains more than the data's energy."""
    rng = np.random.default_rng(seed)
    n_i, n_t, n = 2, 7, 40
    si, re = rng.standard_normal((2, n_i, n_t, m))
    basis = rng.standard_normal((n, m)) + 1j * rng.standard_normal((n, m))
    cr, dr = basis.real, basis.imag
    cc, cd, dd = cr.T @ cr, cr.T @ dr, dr.T @ dr
    y = rng.standard_normal((n_i, n))
    cy, dy, yy = y @ cr, y @ dr, np.einsum("in,in->i", y, y)
    r1, r2 = np.empty((n_i, n_t)), np.empty((n_i, n_t))
    k._phase_residuals(si, re, cc, cd, dd, cy, dy, yy, r1)
    k._phase_residuals_py(si, re, cc, cd, dd, cy, dy, yy, r2)
    np.testing.assert_allclose(r1, r2, rtol=1e-9, atol=1e-9 * yy.max())
    # the whole fit: modes from the segment's start, free ones projected out
    lam_c = -rng.uniform(0.01, 0.2, m) + 1j * rng.uniform(0.2, 2.5, m)
    lam_f = np.concatenate([[-0.001 + 0.05j], [-0.01 + 0j]])[: kf]
    gain_c = rng.uniform(0.5, 2, m) * np.exp(1j * rng.uniform(-1, 1, m))
    a0 = np.array([12, 15], dtype=np.int64)
    t0c = a0[:, None] - 6.0 + np.linspace(-2, 2, n_t)[None, :]
    f1, f2 = np.empty((n_i, n_t)), np.empty((n_i, n_t))
    k._phase_fit(y, a0, lam_f.astype(complex), lam_c, gain_c, t0c, f1)
    k._phase_fit_py(y, a0, lam_f.astype(complex), lam_c, gain_c, t0c, f2)
    np.testing.assert_allclose(f1, f2, rtol=1e-9, atol=1e-9 * yy.max())
    assert np.all(f1 >= -1e-9 * yy.max()) and np.all(f1 <= yy[:, None] * (1 + 1e-9))
    # struck from rest: modes decaying from candidate onsets, free components orthonormal
    lam = -rng.uniform(0.01, 0.2, m) + 1j * rng.uniform(0.2, 2.5, m)
    gain = rng.uniform(0.5, 2, m) * np.exp(1j * rng.uniform(-1, 1, m))
    f = np.linalg.qr(rng.standard_normal((n, kf)))[0] if kf else np.zeros((n, 0))
    t0s = rng.uniform(-3, n - 5, (n_i, n_t))
    s1, s2 = np.empty((n_i, n_t)), np.empty((n_i, n_t))
    k._struck_residuals(y, t0s, lam, gain, f, s1)
    k._struck_residuals_py(y, t0s, lam, gain, f, s2)
    np.testing.assert_allclose(s1, s2, rtol=1e-9, atol=1e-9 * yy.max())
    assert np.all(s1 >= -1e-9 * yy.max()) and np.all(s1 <= yy[:, None] * (1 + 1e-9))


@given(n=st.integers(60, 3000), w=st.integers(1, 40), seg=st.integers(10, 400),
       seed=st.integers(0, 2 ** 31))
@settings(max_examples=40, deadline=None)
def test_threshold_runs_equal_reference_and_brute_force_to_the_bit(n, w, seg, seed):
    from beadcol.acoustics.detect import _threshold_runs, gamma_quantile
    r = np.random.default_rng(seed)
    e = r.gamma(2.0, 1.0, n) * np.exp(np.linspace(0, 1, n))  # a drifting floor
    hit = r.choice(n, size=max(1, n // 50), replace=False)
    e[hit] += r.exponential(60.0, hit.size)  # sparse clicks
    got = _threshold_runs(e, w, 3.0, 0.01, seg, engine="numba")
    ref = _threshold_runs(e, w, 3.0, 0.01, seg, engine="python")
    for a, b in zip(got, ref):
        np.testing.assert_array_equal(a, b)
    s, mu, r_t, a, b, peak = got
    # brute force, from the definitions (the floor: numpy's quantile and interp)
    np.testing.assert_allclose(s, [e[j:j + w].sum() for j in range(n)], rtol=1e-12, atol=1e-9)
    n_seg = max(1, int(round(n / seg)))
    size = n // n_seg
    q = np.quantile(s[: n_seg * size].reshape(n_seg, size), 0.1, axis=1, method="lower")
    q = q / float(gamma_quantile(0.1, 3.0))
    np.testing.assert_array_equal(mu, np.full(n, q[0]) if n_seg == 1 else
                                  np.interp(np.arange(n), size * (np.arange(n_seg) + 0.5), q))
    cond = np.array([s[j] > r_t * mu[j] + 1.5 * (max(s[j - w] - mu[j], 0.0) if j >= w else 0.0)
                     for j in range(n)])
    starts = [j for j in range(n) if cond[j] and (j == 0 or not cond[j - 1])]
    ends = [j for j in range(n) if cond[j] and (j == n - 1 or not cond[j + 1])]
    np.testing.assert_array_equal(a, starts)
    np.testing.assert_array_equal(b, ends)
    bounds = list(starts[1:]) + [n]
    np.testing.assert_array_equal(peak, [np.max(s[i:j] / mu[i:j]) for i, j in zip(starts, bounds)])


@given(n_p=st.integers(2, 30), n=st.integers(1, 2000), step=st.sampled_from([1.0, 0.5, 7.25, 100.0]),
       seed=st.integers(0, 2 ** 31))
@settings(max_examples=40, deadline=None)
def test_interp_ramp_is_numpys_interp_to_the_bit(n_p, n, step, seed):
    r = np.random.default_rng(seed)
    xp = np.cumsum(r.uniform(0.1, 2.0, n_p)) * step - 3.0  # knots on and between samples
    h = n_p // 2
    on = np.round(xp[h])  # (one knot on a sample, the knots kept increasing)
    if (h == 0 or on > xp[h - 1]) and (h == n_p - 1 or on < xp[h + 1]):
        xp[h] = on
    fp = r.standard_normal(n_p)
    out = np.empty(n)
    k._interp_ramp(xp, fp, out)
    np.testing.assert_array_equal(out, np.interp(np.arange(n), xp, fp))


@given(k_clicks=st.integers(0, 60), seed=st.integers(0, 2 ** 31))
@settings(max_examples=40, deadline=None)
def test_echo_pairs_equal_reference_and_brute_force(k_clicks, seed):
    r = np.random.default_rng(seed)
    t = np.sort(r.uniform(0, 0.5, k_clicks))
    a = r.integers(1, 4, k_clicks).astype(float)  # ties: equal loudness is no echo
    j_hi = np.searchsorted(t, t + 25e-3, side="right").astype(np.int64)
    cap = int(np.sum(np.maximum(j_hi - np.arange(k_clicks) - 1, 0)))
    got = [np.empty(cap, np.int64) for _ in range(4)]
    m1 = k._echo_pairs(t, a, j_hi, 4e-3, got[0], got[1])
    m2 = k._echo_pairs_py(t, a, j_hi, 4e-3, got[2], got[3])
    brute = [(i, j) for i in range(k_clicks) for j in range(i + 1, k_clicks)
             if 4e-3 <= t[j] - t[i] <= 25e-3 and a[j] < a[i]]
    assert m1 == m2 == len(brute)
    assert list(zip(got[0][:m1], got[1][:m1])) == brute
    assert list(zip(got[2][:m2], got[3][:m2])) == brute


@given(seed=st.integers(0, 2 ** 31), n_starts=st.integers(0, 12))
@settings(max_examples=25, deadline=None)
def test_aic_onsets_are_each_windows_change_point(seed, n_starts):
    r = np.random.default_rng(seed)
    y = r.standard_normal(3000)
    starts = np.sort(r.integers(0, 3000, n_starts)).astype(np.int64)
    for s in starts:
        y[s:s + 40] *= 30.0
    a, b = np.empty(n_starts, np.int64), np.empty(n_starts, np.int64)
    k._aic_onsets(y, starts, 50, 120, 40, 70, a)
    k._aic_onsets_py(y, starts, 50, 120, 40, 70, b)
    np.testing.assert_array_equal(a, b)
    for i, s in enumerate(starts):
        lo_, hi_ = max(0, s - 50), min(3000, s + 120)
        assert a[i] == lo_ + k._aic_pick(y[lo_:hi_], max(2, s - 50 + 40 - lo_),
                                         min(hi_ - lo_ - 2, s - 50 + 70 - lo_))


@given(n=st.integers(20, 800), w=st.integers(1, 30), n_win=st.integers(0, 20),
       seed=st.integers(0, 2 ** 31))
@settings(max_examples=40, deadline=None)
def test_windows_over_equal_reference_and_brute_force(n, w, n_win, seed):
    r = np.random.default_rng(seed)
    s = r.gamma(3.0, 1.0, n)
    s[r.choice(n, max(1, n // 30), replace=False)] += 40.0
    mu = np.exp(np.linspace(0.5, 1.0, n))
    lo = r.integers(0, n, n_win).astype(np.int64)
    hi = np.minimum(lo + r.integers(0, 60, n_win), n).astype(np.int64)
    out = [np.empty(n_win, np.int64), np.empty(n_win, np.int64), np.empty(n_win)]
    ref = [np.empty(n_win, np.int64), np.empty(n_win, np.int64), np.empty(n_win)]
    k._windows_over(s, mu, w, 2.0, 1.5, lo, hi, *out)
    k._windows_over_py(s, mu, w, 2.0, 1.5, lo, hi, *ref)
    for a, b in zip(out, ref):
        np.testing.assert_array_equal(a, b)
    for i in range(n_win):
        over = [j for j in range(lo[i], hi[i])
                if s[j] > 2.0 * mu[j] + 1.5 * (max(s[j - w] - mu[j], 0.0) if j >= w else 0.0)]
        assert (out[0][i], out[1][i]) == ((over[0], over[-1]) if over else (-1, -1))
        assert out[2][i] == (max(s[lo[i]:hi[i]] / mu[lo[i]:hi[i]]) if hi[i] > lo[i] else -np.inf)


def test_whole_analysis_on_the_reference_kernels_equals_the_compiled_one(tmp_path):
    """``analyse_run(engine='python')`` runs every stage on the pure-Python references
    (detection, change points, echoes, the drive-locked search, timing): the same impact
    times as the compiled kernels, to the bit."""
    from beadcol.acoustics import analyse_run
    from beadcol.acoustics.synthetic import make_demo_run
    d = tmp_path / "run"
    make_demo_run(d, duration_s=2.0, seed=3)
    a, b = analyse_run(d), analyse_run(d, engine="python")
    assert len(a.impact_times_s) > 20
    np.testing.assert_array_equal(a.impact_times_s, b.impact_times_s)
    np.testing.assert_array_equal(a.flight_times_s, b.flight_times_s)
