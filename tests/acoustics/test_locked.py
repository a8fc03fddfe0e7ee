"""beadcol.acoustics.locked: the drive-locked pass finds impacts far below the first pass's reach.

Truth is the forward model's: the event-driven simulation's collision log rendered
by :func:`acoustics.synthesize_trace` (``truth.csv`` onsets).  At 10 dB SNR (median
plate-impact peak / noise RMS) the first pass finds no impact at all.
"""
from __future__ import annotations

import numpy as np
import pytest

from beadcol.acoustics import analyse_run
from beadcol.acoustics import _kernels  # noqa: F401  (numba kernels compiled once)
from beadcol.acoustics.locked import _fold_power, _fold_power_py, fold_peaks
from beadcol.acoustics.onsets import _band_sos, _zi
from beadcol.acoustics.synthetic import synthesize_trace
from beadcol.fitting.sim_audio import simulate_collisions

from .conftest import base_render, bench_render, match

F_HZ = 25.0
DUR_S = 4.0


@pytest.fixture(scope="module")
def sim_run():
    """4 s of the demo column (aluminium, N = 10, Gamma = 4.1: period 2) after 20 periods."""
    return simulate_collisions(4.1, frequency_hz=F_HZ, duration_s=DUR_S, eps=0.6, eps_plate=1.0,
                               transient_periods=20)


def _render(log, run, snr_db, seed, keep=None):
    t, p, v = log.t_s, log.pair, log.v_rel_m_s
    if keep is not None:
        t, p, v = t[keep], p[keep], v[keep]
    return synthesize_trace(t, p, v, frequency_hz=F_HZ, amplitude_mm=log.amplitude_mm,
                            snr_db=snr_db, t_start_s=run.t_start_s, duration_s=DUR_S,
                            rng=np.random.default_rng(seed))


def test_fold_kernel_matches_reference_across_chunks(rng):
    x = rng.standard_normal(5000)
    sos = _band_sos(50_000.0, 1000.0, None)
    out = []
    for kern in (_fold_power, _fold_power_py):
        acc, cnt = np.zeros(37), np.zeros(37)
        z = np.ascontiguousarray(_zi(sos) * x[0])
        dc = 25.0 / 50_000.0
        for a in (0, 1234, 4000):  # chunks of different sizes: the state carries over
            b = {0: 1234, 1234: 4000, 4000: 5000}[a]
            kern(sos, np.ascontiguousarray(x[a:b]), z, 0.3 + a * dc, dc, acc, cnt, np.empty(b - a))
        out.append((acc, cnt))
    np.testing.assert_allclose(out[0][0], out[1][0], rtol=1e-9)
    np.testing.assert_array_equal(out[0][1], out[1][1])
    assert out[0][1].sum() == x.size


def test_fold_peaks_are_onsets_not_ringing():
    """A fold with an impact's decaying ringing: one peak, at the onset."""
    nb = 400
    fold = np.ones(nb)
    on = 123
    k = np.arange(60)
    fold[on:on + 60] += 50.0 * np.exp(-k / 15.0)
    fold += 0.05 * np.random.default_rng(2).standard_normal(nb)
    ph, z = fold_peaks(fold, F_HZ)
    assert ph.size == 1 and abs(ph[0] * nb - on) <= 1.5 and z[0] > 8
    assert fold_peaks(np.ones(nb) + 0.01 * np.random.default_rng(3).standard_normal(nb),
                      F_HZ)[0].size == 0


@pytest.mark.parametrize("seed", [3, 4])
def test_10db_every_impact_and_nothing_else(sim_run, tmp_path, seed):
    """At 10 dB: every simulated landing found, none invented, T_fl equal to the sim's."""
    tr = _render(sim_run.log, sim_run, 10.0, seed)
    d = tr.write_run(tmp_path / "r")
    first = analyse_run(d, second_pass=False)
    assert len(first.impacts) < 0.1 * tr.impact_onsets_s.size  # the first pass is blind here
    res = analyse_run(d)
    err, missed, false = match(res.impacts["t_s"], tr.impact_onsets_s)
    assert missed == 0 and false == 0
    # T_fl against the simulation's own (a common timing offset cancels in T_fl)
    tfl_err = res.flight_times_s - tr.flight_times_s
    print("10 dB: offset %.1f us, T_fl RMS %.1f us" % (np.median(err) * 1e6,
                                                      np.sqrt(np.mean(tfl_err ** 2)) * 1e6))
    assert np.sqrt(np.mean(tfl_err ** 2)) < 30e-6
    np.testing.assert_allclose(np.sort(res.branches_s), np.sort(tr.branches_s()), atol=50e-6)


def test_10db_dropped_landings_are_not_invented(sim_run, tmp_path):
    """Landings removed from the log (their whole cascade) leave windows of a
    drive-locked class empty: the pass must not fill them."""
    log = sim_run.log
    land = np.sort(log.landing_times_s)
    drop = land[[5, 18, 33, 34, 61]]
    keep = np.ones(log.t_s.size, bool)
    for t in drop:
        keep &= ~((log.t_s >= t - 1e-9) & (log.t_s < t + 2e-3))
    tr = _render(log, sim_run, 10.0, 5, keep=keep)
    assert tr.impact_onsets_s.size == land.size - drop.size
    res = analyse_run(tr.write_run(tmp_path / "r"))
    _, missed, false = match(res.impacts["t_s"], tr.impact_onsets_s)
    assert false == 0 and missed == 0


@pytest.mark.parametrize("seed", [6, 7])
def test_15db_first_pass_impacts_completed_by_the_locked_pass(sim_run, tmp_path, seed):
    """At 15 dB the first pass finds only part of the landings (the louder branch) and
    the matched-filter pass alone leaves some missed; the drive-locked pass finds every
    one and nothing else.  Seed 7 holds a first-pass onset on a noise excursion ~0.6 ms
    before its landing (beyond the re-timing's onset search): the pass's onset replaces
    it."""
    tr = _render(sim_run.log, sim_run, 15.0, seed)
    d = tr.write_run(tmp_path / "r")
    _, m0, _ = match(analyse_run(d, second_pass=False).impacts["t_s"], tr.impact_onsets_s)
    assert m0 > 10
    _, m_mf, _ = match(analyse_run(d, locked=False).impacts["t_s"], tr.impact_onsets_s)
    assert m_mf > 0  # what the drive-locked pass is needed for
    err, missed, false = match(analyse_run(d).impacts["t_s"], tr.impact_onsets_s)
    assert missed == 0 and false == 0
    assert np.sqrt(np.mean(err ** 2)) < 10e-6


def test_template_onset_is_the_first_jump_not_a_later_rehit():
    """A landing whose averaged onset rises over a few samples, then a plate re-hit
    0.3 ms later that adds as large a power jump: the onset is the landing's."""
    from beadcol.acoustics.locked import _template_onset
    fs = 50_000.0
    n = 225
    t = np.arange(n) / fs
    x = np.zeros(n)
    for t0, a, rise in ((25 / fs, 1.0, 4), (40 / fs, 0.8, 1)):
        tau = t - t0
        env = np.clip(tau * fs / rise, 0, 1) * np.exp(-np.clip(tau, 0, None) / 1e-3)
        x += np.where(tau >= 0, a * env * np.sin(2 * np.pi * 3300 * tau), 0.0)
    # the later jump is the larger one: the global maximum would pick the re-hit
    w = int(round(0.25e-3 * fs))
    e = np.concatenate([[0.0], np.cumsum(x * x)])
    i = np.arange(w, n - w)
    jump = (e[i + w] - e[i]) - 1.5 * (e[i] - e[i - w])
    assert abs(i[np.argmax(jump)] - 40) <= 3  # the global maximum: the re-hit
    assert abs(_template_onset(x, 15, fs) - 25) <= 3


def test_template_onset_of_a_click_shorter_than_the_window(rng):
    """A click that has died away well within the jump's 0.25-ms window (the weak
    branch's averaged landing at Gamma = 4.6): the jump is flat over the window's length
    ahead of it, and its maximum is anywhere there; the onset is the click's first
    large sample, in the Python reference and the kernel alike."""
    from beadcol.acoustics._kernels import _template_onset_k
    from beadcol.acoustics.locked import _template_onset
    fs = 50_000.0
    n, t0 = 225, 32
    tau = (np.arange(n) - t0) / fs
    click = np.where(tau >= 0, np.exp(-np.clip(tau, 0, None) / 40e-6)
                     * np.cos(2 * np.pi * 9000 * tau), 0.0)
    w = int(round(0.25e-3 * fs))
    for k in range(20):
        x = click + 0.08 * rng.standard_normal(n)
        got = _template_onset(x, 15, fs)
        assert got == t0
        assert _template_onset_k(x, w, 1.5, 0.5) == got
    # without the refinement the maximum of the flat jump sits up to ~0.14 ms early
    e = np.concatenate([[0.0], np.cumsum(click * click)])
    i = np.arange(w, n - w)
    jump = (e[i + w] - e[i]) - 1.5 * (e[i] - e[i - w])
    assert np.sum(jump > 0.99 * jump.max()) >= 5


def test_weak_branch_timed_at_its_onset(sim_gamma46, tmp_path):
    """Gamma = 4.6 at 12 dB (6 s, noise draws 1000 / 2000): the weak branch (0.44 of the
    median peak) is found by the drive-locked pass; its template's onset was placed 7
    samples early by the flat jump, and the re-timing then locked its impacts 75-250 us
    early (121 us RMS).  Now every impact within the 10 us RMS."""
    log, run = sim_gamma46
    tr = base_render(log, run, 1000).with_snr(12.0, rng=np.random.default_rng(2000))
    err, missed, false = match(analyse_run(tr.write_run(tmp_path / "r")).impacts["t_s"],
                               tr.impact_onsets_s)
    assert (missed, false) == (0, 0)
    assert np.sqrt(np.mean(err ** 2)) < 10e-6


@pytest.mark.parametrize("first_attempt", [True, False])
@pytest.mark.parametrize("init", ["all", "class", "aligned"])
def test_locked_iterations_kernel_matches_reference(rng, first_attempt, init):
    """One phase's template rounds: the numba kernel and the numpy reference agree
    (template, lags, amplitudes, scores, gains, noise, onset) on windows of a ringing
    at jittered lags, some empty, the last cut by the end of the trace; the first
    template from every window, from every other one (a period class's), or from every
    other one aligned at the ringing's lags."""
    from beadcol.acoustics._kernels import _locked_iterations
    from beadcol.acoustics.locked import _locked_iterations_py
    fs, L, r, pre = 50_000.0, 120, 6, 20
    k = np.arange(L + 2 * r, dtype=float)
    rows = []
    lags = rng.uniform(-2, 2, 40)
    for i in range(40):
        d = np.clip(k - (r + pre + lags[i]), 0.0, None)
        ring = (1 - np.exp(-(d / 2.0) ** 2)) * np.exp(-d / 30.0) * np.sin(2 * np.pi * 0.11 * d)
        rows.append((0.0 if i % 5 == 4 else 1.0) * ring + 0.1 * rng.standard_normal(k.size))
    wins = np.ascontiguousarray(rows)
    avail = np.full(wins.shape[0], L + 2 * r, np.int64)
    avail[-1] = L // 2
    wins[-1, L // 2:] = 0.0
    noise_mid = np.ascontiguousarray(0.1 * rng.standard_normal((50, L)))
    init_sel = (np.ones(40) if init == "all" else np.arange(40) % 2 == 0).astype(np.uint8)
    init_shift = lags if init == "aligned" else np.zeros(0)
    out = []
    for fn in (_locked_iterations, _locked_iterations_py):
        bufs = ([np.empty(L)] + [np.empty(wins.shape[0]) for _ in range(4)]
                + [np.empty(wins.shape[0], np.uint8), np.empty(wins.shape[0])])
        kw = {} if fn is _locked_iterations else {"fs": fs}
        res = fn(wins, avail, noise_mid, r, pre, 4.0, 0.3, 12, 1.5, 0.5, first_attempt,
                 init_sel, init_shift, *bufs, **kw)
        out.append((res, bufs))
    (n0, d0), b0 = out[0]
    (n1, d1), b1 = out[1]
    assert d0 == d1 and abs(d0) <= 2
    np.testing.assert_allclose(n0, n1, rtol=1e-12)
    for u, v in zip(b0, b1):
        np.testing.assert_allclose(u, v, rtol=1e-9, atol=1e-12)
    # the template is the aligned mean of the windows and lags it reports (what its
    # leave-one-out copies are built from), and those are the ringing's windows
    from beadcol.acoustics._kernels import _align_windows
    again = np.empty(L)
    _align_windows(wins, b0[5].astype(bool), b0[6], r, again)
    np.testing.assert_allclose(again, b0[0], rtol=0, atol=1e-14)
    assert b0[5][np.arange(40) % 5 == 4].sum() <= 1 and b0[5].sum() >= 25
    # nothing confident (threshold out of reach): the template stays the first one, the
    # mean of the complete windows among init_sel
    first = (avail >= L + 2 * r) & (init_sel != 0)
    for fn in (_locked_iterations, _locked_iterations_py):
        bufs = ([np.empty(L)] + [np.empty(wins.shape[0]) for _ in range(4)]
                + [np.empty(wins.shape[0], np.uint8), np.empty(wins.shape[0])])
        kw = {} if fn is _locked_iterations else {"fs": fs}
        fn(wins, avail, noise_mid, r, pre, 1e9, 0.3, 12, 1.5, 0.5, first_attempt, init_sel,
           init_shift, *bufs, **kw)
        np.testing.assert_array_equal(bufs[5].astype(bool), first)
        if init == "aligned":  # (the mean of the windows aligned at the lags given)
            again = np.empty(L)
            _align_windows(wins, first, lags, r, again)
            np.testing.assert_allclose(bufs[0], again, rtol=1e-12)
            np.testing.assert_array_equal(bufs[6], np.where(first, lags, 0.0))
        else:
            np.testing.assert_allclose(bufs[0], wins[first, r:r + L].mean(axis=0), rtol=1e-12)
    score = b0[3]
    assert np.all(score[np.arange(40) % 5 != 4][:-1] > 4.0)  # the ringing scores
    assert np.median(score[np.arange(40) % 5 == 4]) < 4.0  # the empty windows do not


def test_conditioned_trace_is_the_continuous_band_pass(rng):
    """The first pass's kept blocks (two, in two threads) assemble to the whole trace
    band-passed in one run (to rounding); the fold and the windows cut from it agree
    with those filtered anew; a later sweep in the same thread retires them."""
    from scipy.signal import sosfilt
    from beadcol.acoustics.locked import _windows, fold_trace
    from beadcol.acoustics.onsets import conditioned_trace, detect_onsets
    fs, n = 50_000.0, 300_000
    x = 0.3 + 0.05 * np.sin(2 * np.pi * 50 * np.arange(n) / fs) + rng.standard_normal(n)
    on = detect_onsets(x, fs)
    y = conditioned_trace(on, n)
    assert y is not None and len(on._conditioned[1]) == 2
    sos = _band_sos(fs, *on.band_hz)
    ref = sosfilt(sos, x, zi=_zi(sos) * x[0])[0]
    np.testing.assert_allclose(y, ref, rtol=0, atol=1e-9 * np.abs(ref).max())
    get = lambda a, b: x[a:b]
    f1 = fold_trace(get, n, fs, on.band_hz, 0.2, 25.0, conditioned=y)
    f2 = fold_trace(get, n, fs, on.band_hz, 0.2, 25.0)
    np.testing.assert_allclose(f1, f2, rtol=1e-9)
    from beadcol.acoustics.onsets import conditioned_parts
    f3 = fold_trace(get, n, fs, on.band_hz, 0.2, 25.0, conditioned=conditioned_parts(on, n))
    np.testing.assert_allclose(f3, f2, rtol=1e-9)
    # the two-cycle fold of the same sweep: its halves add up to the one-cycle fold, and
    # each half is the one-cycle fold of the even / odd cycles (brute force; a drive
    # frequency whose bins do not fall on samples, so that rounding cannot move a sample)
    fd = 25.0137
    f_1 = fold_trace(get, n, fs, on.band_hz, 0.2, fd, conditioned=y)
    for cond in (y, conditioned_parts(on, n), None):
        g1, g2 = fold_trace(get, n, fs, on.band_hz, 0.2, fd, conditioned=cond, two_cycles=True)
        np.testing.assert_allclose(g1, f_1, rtol=1e-9)
        c = 0.2 + np.arange(n) * fd / fs
        nb1 = f_1.size
        b2 = np.minimum(((c - np.floor(c)) * nb1).astype(np.int64), nb1 - 1)
        b2 = b2 + nb1 * (np.floor(c).astype(np.int64) % 2)
        ref2 = np.bincount(b2, weights=ref * ref, minlength=2 * nb1) / np.maximum(
            np.bincount(b2, minlength=2 * nb1), 1)
        np.testing.assert_allclose(g2, ref2, rtol=1e-6)
    # the two-cycle synchronous average of the same sweep, every path (whole trace, its
    # parts in two threads, streamed, numpy): the samples' mean per two-cycle phase bin
    # of one sample period (brute force)
    ns = int(round(2 * fs / fd))
    u = 0.5 * c - np.floor(0.5 * c)
    b3 = np.minimum((u * ns).astype(np.int64), ns - 1)
    ref3 = np.bincount(b3, weights=ref, minlength=ns) / np.maximum(
        np.bincount(b3, minlength=ns), 1)
    for cond, eng in ((y, "auto"), (conditioned_parts(on, n), "auto"), (None, "auto"),
                      (y, "python")):
        h1, h2, h3 = fold_trace(get, n, fs, on.band_hz, 0.2, fd, conditioned=cond,
                                two_cycles=True, coherent=True, engine=eng)
        np.testing.assert_allclose(h1, f_1, rtol=1e-9)
        np.testing.assert_allclose(h3, ref3, rtol=0, atol=1e-9 * np.abs(ref).max())
        # over the first average_cycles cycles only
        m = int(np.ceil(40 / fd * fs))
        ref4 = np.bincount(b3[:m], weights=ref[:m], minlength=ns) / np.maximum(
            np.bincount(b3[:m], minlength=ns), 1)
        h4 = fold_trace(get, n, fs, on.band_hz, 0.2, fd, conditioned=cond, two_cycles=True,
                        coherent=True, engine=eng, average_cycles=40)[2]
        np.testing.assert_allclose(h4, ref4, rtol=0, atol=1e-9 * np.abs(ref).max())
    starts = np.array([300, 150_000, n - 100], np.int64)
    w1, a1 = _windows(get, n, sos, starts, 400, conditioned=y)
    w2, a2 = _windows(get, n, sos, starts, 400)
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_allclose(w1, w2, rtol=0, atol=1e-6 * np.abs(ref).max())
    assert np.all(w1[2, 100:] == 0.0)
    # cut from the two parts as they are (no assembled copy): the same samples, to the
    # bit -- a window across the parts' boundary, one past the end, one before the start
    parts = conditioned_parts(on, n)
    lo1 = parts[1][0]
    st = np.array([-5, 0, 300, lo1 - 400, lo1 - 1, lo1, lo1 + 7, n - 100, n + 3], np.int64)
    w3, a3 = _windows(get, n, sos, st, 400, conditioned=parts)
    w4, a4 = _windows(get, n, sos, st, 400, conditioned=y)
    np.testing.assert_array_equal(a3, a4)
    np.testing.assert_array_equal(w3, w4)
    w5, _ = _windows(get, n, sos, st, 400, conditioned=parts, engine="python")
    np.testing.assert_array_equal(w5, w4)
    detect_onsets(x[:1000], fs)
    assert conditioned_trace(on, n) is None


def test_occupied_posterior_kernel_matches_reference(rng):
    """The EM posterior of an occupied class: numba and numpy agree (to rounding) on a
    class of landings with a few empty windows and a few cut by the trace's end."""
    from beadcol.acoustics._kernels import _occupied_posterior_k
    from beadcol.acoustics.locked import _occupied_posterior
    n = 125
    g = np.where(rng.random(n) < 0.05, rng.uniform(0.3, 1.0, n), 1.0)
    land = rng.random(n) < 0.85
    s = np.where(land, 6.0 + rng.standard_normal(n), 1.4 + 0.7 * rng.standard_normal(n)) * g
    ref = _occupied_posterior(s, g, 1.4, 0.7)
    out = np.empty(n)
    _occupied_posterior_k(s, g, 1.4, 0.7, 30, 0.99, out)
    np.testing.assert_allclose(out, ref, rtol=1e-9, atol=1e-12)
    assert np.mean((out > 0.5) == land) > 0.95


@pytest.mark.parametrize("engine", ["numba", "python"])
def test_empty_class_scores_ignore_what_the_windows_share(rng, engine):
    """An empty class's windows scored on what is left after their common part: the
    same scores whether every window carries a drive-locked ringing (of a landing at
    another phase) or not; a landing in one window still scores as one."""
    from beadcol.acoustics.locked import _empty_class_scores
    from beadcol.acoustics.onsets import _kernels
    k = _kernels(engine)
    L, r, K = 120, 6, 60
    d = np.arange(L, dtype=float)
    tmpl = np.exp(-d / 30.0) * np.sin(2 * np.pi * 0.11 * d)
    noise = rng.standard_normal((K, L + 2 * r))
    m = np.arange(L + 2 * r)
    ringing = 0.8 * np.exp(-m / 200.0) * np.sin(2 * np.pi * 0.11 * m + 0.4)
    landing = np.zeros(L + 2 * r)
    landing[r + 2:r + 2 + L] = 4.0 * tmpl  # (score ~11)
    def rw(wins, conf):
        return dict(wins=np.ascontiguousarray(wins), avail=np.full(K, L + 2 * r, np.int64),
                    conf=conf, tmpl=tmpl, noise=float(np.linalg.norm(tmpl)),
                    gain=np.ones(K))
    conf = np.zeros(K, bool)
    conf[7] = True  # (the candidate: not in the class's mean)
    sel = np.ones(K, bool)
    bare = noise.copy()
    bare[7] += landing
    s0, a0, h0 = _empty_class_scores(k, rw(bare, conf), sel, r)
    s1, a1, h1 = _empty_class_scores(k, rw(bare + ringing, conf), sel, r)
    np.testing.assert_allclose(s1, s0, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(a1, a0, rtol=1e-9, atol=1e-12)
    assert np.argmax(s1) == 7 and s1[7] > 2 * np.sort(s1)[-2] and abs(h1[7] - 2) < 0.3
    # as they were, the ringing raises every score
    s2, _, _ = _empty_class_scores(k, rw(bare + ringing, conf), sel, r, min_windows=K + 1)
    assert np.median(s2) > np.median(s1) + 1.0


@pytest.mark.parametrize("engine", ["numba", "python"])
def test_empty_class_window_in_the_template_is_scored_without_it(rng, engine):
    """A window the template averages is scored against the template rebuilt without it
    (brute force: the aligned mean of the other windows), its noise level measured anew
    on the noise-only windows; a noise window's score against a template that holds
    it is raised by its own share (1/n of its noise, matched to itself)."""
    from beadcol.acoustics._kernels import _align_windows
    from beadcol.acoustics.locked import _empty_class_scores
    from beadcol.acoustics.onsets import _kernels
    k = _kernels(engine)
    L, r, K, n_t = 120, 6, 60, 3
    d = np.arange(L, dtype=float)
    ring = np.exp(-d / 30.0) * np.sin(2 * np.pi * 0.11 * d)
    wins = rng.standard_normal((K, L + 2 * r))
    in_t = np.zeros(K, bool)
    in_t[:n_t - 1] = True  # two landings at lags 0.3 ...
    for i in range(n_t - 1):
        wins[i, r:r + L] += 3.0 * ring
    in_t[20] = True  # ... and a noise window that joined them, at lag -2
    t_shift = np.where(in_t, 0.3, 0.0)
    t_shift[20] = -2.0
    tmpl = np.empty(L)
    _align_windows(wins, in_t, t_shift, r, tmpl)
    noise_mid = np.ascontiguousarray(rng.standard_normal((200, L)))
    noise = 1.4826 * float(np.median(np.abs(noise_mid @ tmpl)))
    conf = in_t.copy()
    sel = np.zeros(K, bool)
    sel[10:] = True  # the empty class: windows 10..59, the noise window 20 among them
    rw = dict(wins=np.ascontiguousarray(wins), avail=np.full(K, L + 2 * r, np.int64),
              conf=conf, tmpl=tmpl, noise=noise, gain=np.ones(K), in_tmpl=in_t,
              tmpl_shift=t_shift)
    s_loo, a_loo, h_loo = _empty_class_scores(k, rw, sel, r, noise_mid=noise_mid)
    s_own, _, _ = _empty_class_scores(k, rw, sel, r)  # (no noise windows: as before)
    j = 20 - 10
    others = [i for i in np.flatnonzero(sel) if i != 20]
    np.testing.assert_allclose(np.delete(s_loo, j), s_own[np.arange(sel.sum()) != j],
                               rtol=1e-12)
    # brute force: window 20, less the class's background mean, against the template of
    # the other two at its best lag (the same search)
    wo = in_t.copy()
    wo[20] = False
    t5 = np.empty(L)
    _align_windows(wins, wo, t_shift, r, t5)
    bg = sel & ~conf
    w20 = wins[20] - wins[bg].mean(axis=0)
    sh, a = np.zeros(1), np.zeros(1)
    k["xcorr_gemm"](np.ascontiguousarray(w20[None]), t5, r, 4, sh, a, np.zeros(0))
    n5 = 1.4826 * float(np.median(np.abs(noise_mid @ t5)))
    nb = int(bg.sum())
    ref = a[0] * float(t5 @ t5) / (n5 * np.sqrt(1 + 1 / nb))
    assert s_loo[j] == pytest.approx(ref, rel=1e-9)
    assert s_own[j] > s_loo[j] + 1.0  # (its own share, a third, raised it)
    assert len(others) == sel.sum() - 1


def test_ringing_in_an_empty_class_is_not_a_landing(bench_base, tmp_path, monkeypatch):
    """The bench's render with noise draw 14 (`--seed 11` at 20 dB, `--seed 10` at 15 dB,
    the extended grid's `--seed 7` at 13 dB and `--seed 6` at 12 dB): a noise excursion
    of ~4.4 sigma at 1.0475 s, 8.2 ms after a loud landing, in the windows where the weak
    branch does not land -- windows that all hold the ringing of that loud landing, which
    the weak phase's template matches too.  Scored on what is left of each window after
    the class's common part, it stays below the full threshold; scored with the ringing,
    it was a false impact (at 13 and 15 dB with this collision log's render).  (The two
    later guards -- a window scored against the template without its own share, and the
    empty classes' 0.01 % threshold -- are turned off for the comparison: with either,
    this excursion is not a landing even with the ringing.)"""
    import functools
    import beadcol.acoustics.locked as locked
    tr = bench_base.with_snr(13.0, rng=np.random.default_rng(14))
    d = tr.write_run(tmp_path / "r")
    _, missed, false = match(analyse_run(d).impacts["t_s"], tr.impact_onsets_s)
    assert (missed, false) == (0, 0)
    orig, orig_pass = locked._empty_class_scores, locked.detect_locked_impacts
    monkeypatch.setattr(locked, "detect_locked_impacts",
                        functools.partial(orig_pass, alpha_empty=0.01))
    for bg_min, want_false in ((8, 0), (10 ** 9, 1)):  # (the common part removed, or not)
        monkeypatch.setattr(locked, "_empty_class_scores",
                            lambda k, rw, sel, r, bg_min=bg_min, **kw:
                            orig(k, rw, sel, r, min_windows=bg_min))
        t = analyse_run(d).impacts["t_s"].to_numpy()
        _, missed, false = match(t, tr.impact_onsets_s)
        assert false == want_false and missed == 0
    assert np.min(np.abs(t - 1.04745)) < 0.2e-3


def test_long_trace_kept_blocks_equal_the_streamed_passes(bench_base, tmp_path, monkeypatch):
    """A trace of several groups of blocks (here 10 s in chunks of 2^17 samples: 4 blocks)
    keeps its band-passed blocks for the fold and the drive-locked pass, as a short one
    does; streamed again instead (``KEEP_MAX_SAMPLES`` 0, the path of traces beyond it)
    the same impacts come out, to rounding -- and both find every true one.  After the
    analysis the thread's work arrays are back to a short trace's footprint."""
    import beadcol.acoustics.onsets as onsets
    tr = bench_base.with_snr(15.0, rng=np.random.default_rng(5))
    d = tr.write_run(tmp_path / "r")
    chunk = 1 << 17
    used = []  # what the later passes got: the kept trace, or None (stream again)
    orig = onsets.conditioned_trace
    monkeypatch.setattr(onsets, "conditioned_trace",
                        lambda on, n: used.append(orig(on, n)) or used[-1])
    kept = analyse_run(d, chunk_samples=chunk)
    assert used and all(u is not None and u.size == tr.samples.shape[0] for u in used)
    pool = getattr(onsets._SCRATCH, "pool", {})
    assert max(v.size for v in pool.values()) <= 2 * chunk + (1 << 16)
    monkeypatch.setattr(onsets, "KEEP_MAX_SAMPLES", 0)
    used.clear()
    streamed = analyse_run(d, chunk_samples=chunk)
    assert used and all(u is None for u in used)
    a, b = kept.impacts["t_s"].to_numpy(), streamed.impacts["t_s"].to_numpy()
    assert a.size == b.size
    assert np.max(np.abs(a - b)) < 1e-9
    for t in (a, b):
        _, missed, false = match(t, tr.impact_onsets_s)
        assert (missed, false) == (0, 0)


def _rows(patterns, n_cyc=150):
    """Phase rows for :func:`acoustics.locked._unsplit_period`: ``patterns`` maps a row
    to a function cycle -> confident (bool)."""
    cyc = np.arange(n_cyc)
    return [{"cyc": cyc, "ok": np.ones(n_cyc, bool), "conf": np.array([f(c) for c in cyc])}
            for f in patterns]


def test_period_from_which_windows_are_confident(rng):
    """A period-2 state: the loud phase confirmed in every even cycle, the weak phase in
    ~20 % of the odd ones (never in the even ones): period 2 -- the older rule (the
    n whose least-filled occupied class is filled best) took 1, the loud phase's
    half-filled single class beating the weak one's 20 %.  Period 1 and 4 states, and
    noise with a couple of scattered confident windows (no class with 3 at > 10 %)."""
    from beadcol.acoustics.locked import _period_by_bic
    weak = rng.random(150) < 0.2
    rows = _rows([lambda c: c % 2 == 0, lambda c: c % 2 == 1 and weak[c]])
    assert _period_by_bic(rows, 8, 0.1) == 2
    assert _period_by_bic(_rows([lambda c: True, lambda c: weak[c]]), 8, 0.1) == 1
    assert _period_by_bic(_rows([lambda c: c % 4 == 1, lambda c: c % 4 == 3]), 8, 0.1) == 4
    assert _period_by_bic(_rows([lambda c: c in (17, 90)]), 8, 0.1) == 0


@pytest.mark.parametrize("gamma, seed, max_missed", [(4.3, 1, 0), (4.6, 1, 12), (4.6, 2, 25)])
def test_weak_branch_found_at_10_db(gamma, seed, max_missed, sim_gamma43, sim_gamma46, tmp_path):
    """The bench's Gamma = 4.3 and 4.6 renders at 10 dB (`beadcol bench audio --gamma G
    --duration-s 6 --seed 1 --snr-db 20 15 12 10`): the weak branch, 0.62 / 0.44 of the
    median peak (~6 / ~3 dB), is confirmed by only 16-23 % of its windows; it was
    missed whole (75 landings) -- period 1 chosen at 4.6, the class not counted as
    occupied at 4.3.  `--seed 2` at 4.6: the weak phase's peak in the one-cycle fold is
    z = 3.0 (noise reaches 2.9), below the fold's 3.5 -- the phase was never tried; in
    the two-cycle fold it stands at 4.5.  Now most landings (75 missed before), none
    false."""
    log, run = sim_gamma43 if gamma == 4.3 else sim_gamma46
    tr = bench_render(log, run, seed, 10.0)
    t = analyse_run(tr.write_run(tmp_path / "r")).impacts["t_s"]
    _, missed, false = match(t, tr.impact_onsets_s)
    assert false == 0
    assert missed <= max_missed


def test_first_pass_onset_far_off_is_replaced(tmp_path):
    """The bench's `--seed 30` at 15 dB (its own render: clean signal from seed 30, noise
    from 34): the first pass's onset of the landing at 1.839 s is 0.21 ms early (one
    click's AIC pick on a noise excursion).  The drive-locked pass's onset of the same
    landing was kept out because the two were within the re-timing's 0.4-ms onset
    search -- but that search only moves an onset beyond 0.1 ms on a significant gain,
    which this noise does not give, so the impact came out 242 us early.  Now the pass's
    onset replaces a first-pass one beyond 0.1 ms (the fine alignment's reach)."""
    from beadcol.fitting.sim_audio import DEMO_SIM, simulate_collisions
    run = simulate_collisions(DEMO_SIM["gamma"], frequency_hz=F_HZ, duration_s=10.0,
                              beads=DEMO_SIM["beads"], eps=DEMO_SIM["eps"],
                              eps_plate=DEMO_SIM["eps_plate"], diameter_m=DEMO_SIM["diameter_m"],
                              transient_periods=DEMO_SIM["transient_periods"],
                              seed=DEMO_SIM["sim_seed"])
    tr = bench_render(run.log, run, 30, 15.0, snr_list=(40.0, 30.0, 20.0, 15.0, 10.0))
    err, missed, false = match(analyse_run(tr.write_run(tmp_path / "r")).impacts["t_s"],
                               tr.impact_onsets_s)
    assert (missed, false) == (0, 0)
    assert np.max(np.abs(err)) < 30e-6
    assert np.sqrt(np.mean(err ** 2)) < 10e-6


def test_landing_at_the_start_of_the_trace(sim_gamma30, tmp_path):
    """Gamma = 3.0, the bench's `--seed 2` render at 12 dB: the trace's first landing is
    0.15 ms after its first sample.  The drive-locked pass's window for it starts before
    the trace (zero there); it was not opened, and the landing was missed (at 15 dB it
    also gave a false impact: the first pass's onset 0.73 ms off).  Its re-timing window
    leaves the trace too: it is aligned to the template on the part inside."""
    log, run = sim_gamma30
    truth_first = None
    for snr in (12.0, 15.0):
        tr = bench_render(log, run, 2, snr)
        truth_first = float(np.min(tr.impact_onsets_s))
        t = analyse_run(tr.write_run(tmp_path / f"r{snr:g}")).impacts["t_s"].to_numpy()
        _, missed, false = match(t, tr.impact_onsets_s)
        assert (missed, false) == (0, 0)
        # re-timed on what of its window lies inside the trace (it kept the pass's onset,
        # 25-26 us off, when such windows were left out of the re-timing)
        assert np.min(np.abs(t - truth_first)) < 15e-6
    assert truth_first < 0.3e-3


def test_fold_noise_peak_before_the_landings_is_not_a_phase(sim_gamma53, tmp_path):
    """Gamma = 5.3 (one landing every two cycles), clean render of seed 1, 10 dB with noise
    seed 5135 (one of 200 draws): the fold has a noise peak 5.9 ms before the landings'
    phase.  Its windows held no landing; their template's onset (noise) re-centred the
    phase to 3.7 ms before the landings, where every window holds a landing near its end
    -- 75 confident 'impacts' at the wrong phase, which the chatter grouping then took
    for the landings: every impact 3.7 ms early (75 false, 75 missed).  A phase whose
    template's onset is still beyond the lag search after re-centring is dropped."""
    log, run = sim_gamma53
    tr = _fa_render(log, run, 5135)
    err, missed, false = match(analyse_run(tr.write_run(tmp_path / "r")).impacts["t_s"],
                               tr.impact_onsets_s)
    assert (missed, false) == (0, 0)
    assert np.sqrt(np.mean(err ** 2)) < 10e-6


def _fa_render(log, run, noise_seed, snr_db=10.0):
    """A clean render of seed 1 with noise draw ``noise_seed`` (the 200-draw false-alarm
    sweeps use noise seeds 5000-5199)."""
    return base_render(log, run, 1).with_snr(snr_db, rng=np.random.default_rng(noise_seed))


def _fa_counts(sim, noise_seed, tmp_path):
    """(missed, false) of the analysis of :func:`_fa_render` for ``sim = (log, run)``."""
    tr = _fa_render(*sim, noise_seed)
    _, missed, false = match(analyse_run(tr.write_run(tmp_path / "r")).impacts["t_s"],
                             tr.impact_onsets_s)
    return missed, false


def test_noise_window_that_joined_the_template_is_not_a_landing(sim_gamma43, tmp_path):
    """Gamma 4.3, 10 dB, noise draw 5013: a noise window where the weak branch does not
    land crossed the full threshold in the template rounds, joined the template, and then
    matched its own noise in it: 6.0 against it, 4.9 against the template of the other 31
    -- a false landing 13 ms after a true one.  Scored without its own share, and against
    the empty-class threshold, it is not one (the threshold alone does not remove it)."""
    missed, false = _fa_counts(sim_gamma43, 5013, tmp_path)
    assert false == 0
    assert missed <= 3


def test_unexpected_landing_needs_more_evidence(sim_gamma53, tmp_path):
    """Gamma 5.3 (one landing every two cycles), 10 dB, noise draw 5041: a 5-sigma noise
    window one cycle after a landing, where the state does not land, passed the full
    threshold (Bonferroni at 1 % per trace) -- 1-2.5 % of period-2 traces at 10 dB had
    such a false landing (200 draws x 5 Gammas).  Outside the period's occupied classes a
    window now needs the threshold at 0.01 % per trace (``alpha_empty``): the false rate
    is then 1 in 1400 draws, and no landing was lost in them."""
    missed, false = _fa_counts(sim_gamma53, 5041, tmp_path)
    assert (missed, false) == (0, 0)


def test_weak_class_confirmed_by_few_windows_is_occupied(sim_gamma46, tmp_path):
    """Gamma 4.6, 10 dB, noise draw 5108: the weak branch (oracle z 3.8 per landing: an
    observer who knew each waveform and time would miss ~46 % of them) is confirmed by
    only 5-10 % of its class's windows -- the class was not counted as occupied (10 %),
    and all 75 of its landings went to the empty-class rule: missed whole.  At 5 % (and
    3 windows at least) the class's windows are decided by the occupied-class posterior:
    most of them found, none false."""
    missed, false = _fa_counts(sim_gamma46, 5108, tmp_path)
    assert false == 0
    assert missed <= 25


def _class_rows(rng, class1, n_cyc=150, r=15, pre=25, L=225):
    """A phase row of ``n_cyc`` windows (L + 2r samples, white noise of unit variance)
    whose odd cycles hold ``class1`` (an array of L + 2r samples, the same in each), and
    600 noise-only windows: the arguments of :func:`acoustics.locked._retemplate_rows`."""
    from beadcol.acoustics._kernels import _locked_iterations
    from beadcol.acoustics._filters import norm_isf
    from beadcol.acoustics.onsets import _kernels
    M = L + 2 * r
    cyc = np.arange(n_cyc)
    wins = rng.standard_normal((n_cyc, M))
    wins[cyc % 2 == 1] += class1
    noise_wins = rng.standard_normal((600, M))
    row = {"p": 0.4, "cyc": cyc, "wins": np.ascontiguousarray(wins),
           "avail": np.full(n_cyc, M, np.int64), "ok": np.ones(n_cyc, bool),
           "conf": np.zeros(n_cyc, bool), "starts": 1000 * cyc, "t": cyc / 25.0}
    thr_full = norm_isf(0.01 / (n_cyc * (2 * r + 1)))
    gather = lambda p: (cyc, cyc / 25.0, row["starts"], row["wins"], row["avail"])
    return ([row], {}, 2, _kernels("auto"), _locked_iterations, gather, noise_wins,
            np.ascontiguousarray(noise_wins[:, r:r + L]), r, pre, L, thr_full,
            norm_isf(1e-4 / 2), 0.3, 12, 50_000.0, 25.0)


def _ringing(r=15, pre=25, L=225, start=0.0):
    d = np.arange(L + 2 * r) - (r + pre) - start
    return np.where(d > 0, (1 - np.exp(-(d / 2.0) ** 2)) * np.exp(-d / 40.0)
                    * np.sin(2 * np.pi * 0.11 * d), 0.0)


def test_class_mean_finds_a_branch_too_faint_for_its_windows(rng):
    """A branch in every other cycle at matched-filter z 3.5 per window (the Gamma = 4.6
    weak branch at 10 dB: ~4), none of its windows past the full threshold on its own
    (z ~4.6): against the mean of its class's other windows the class stands out and is
    occupied; the row's windows are then decided as an occupied class's."""
    from beadcol.acoustics.locked import _retemplate_rows
    ring = _ringing()
    args = _class_rows(rng, 3.5 * ring / np.sqrt(ring @ ring))
    rows, classes = _retemplate_rows(*args)
    assert list(classes) == [(0, 1)]
    c, idx, s_c, a_c, sh_c = rows[0]["loo"]
    assert c == 1 and np.all(rows[0]["cyc"][idx] % 2 == 1)
    assert 2.5 < np.median(s_c) < 4.5  # (its z, seen through the noisy mean of 74)


def test_class_mean_of_noise_or_ringing_is_no_branch():
    """Pure noise in both classes (20 draws), and a class whose windows all hold the same
    decaying ringing of an earlier landing (no onset in them): no class occupied.  Each
    window is scored against the mean of the others -- against a mean that holds it, a
    noise window scores up to sqrt(L / n) = 1.7 noise units higher (at the lag of its own
    share), and 2 of these 20 noise rows had a class occupied."""
    from beadcol.acoustics.locked import _retemplate_rows
    for seed in range(20):
        _, classes = _retemplate_rows(*_class_rows(np.random.default_rng(seed), 0.0))
        assert classes == {}, seed
    tail = 2.0 * _ringing(start=-60.0)
    _, classes = _retemplate_rows(*_class_rows(np.random.default_rng(99), tail))
    assert classes == {}


def _assert_found(tr, tmp_path, *, max_missed: int):
    """The analysed run folder of ``tr``: no false landing, at most ``max_missed``
    missed, the found ones timed within 15 us RMS."""
    t = analyse_run(tr.write_run(tmp_path / "r")).impacts["t_s"].to_numpy()
    err, missed, false = match(t, tr.impact_onsets_s)
    assert false == 0
    assert missed <= max_missed
    assert np.sqrt(np.mean(err ** 2)) < 15e-6


@pytest.mark.parametrize("k, draw", [(3, 10), (3, 15), (1, 76)])
def test_weak_branch_lost_whole_is_found_from_its_class_mean(sim_gamma46, tmp_path, k, draw):
    """`beadcol bench audio --gamma 4.6 --duration-s 6 --snr-db 20 15 12 10 --draws 200`,
    10 dB, draws 10 and 15 (``default_rng([20261214, 3, j])``), and `--snr-db 12 10`'s
    draw 76 (``[20261214, 1, 76]``): the weak branch's row (oracle z ~3.9 per landing)
    built its template from the few windows above the full threshold, which settled on
    noise (1 and 3 confident of 75): all 75 landings missed.  Scored against the mean of
    its class's windows (:func:`acoustics.locked._retemplate_rows`: class z 12-17) they
    are found and timed like the other draws' weak landings; nothing false.  In draw 76
    the row's own re-centring had moved it 1.1 ms past the landings, onto the chatter
    after them: the class mean there, at its own onset, made 74 false landings -- the
    class mean is now taken from the fold's phase, re-centred on its own onset."""
    log, run = sim_gamma46
    tr = base_render(log, run, 20261214).with_snr(
        10.0, rng=np.random.default_rng([20261214, k, draw]))
    _assert_found(tr, tmp_path, max_missed=5)


def test_faint_row_right_where_the_fold_peak_is_off(sim_gamma46, tmp_path):
    """`beadcol bench audio --gamma 4.6 --duration-s 6 --seed 7 --snr-db 15 12 10 --draws
    200`, 10 dB, draw 98 (``default_rng([7, 2, 98])``): the weak branch's fold peak lay
    2.9 ms before its landings and the row re-centred onto them; the class mean, taken at
    the fold's phase (the rule against a row re-centred onto chatter), re-centred onto
    them too -- and was then refused for lying beyond 1 ms of the fold's phase.  The row
    stayed on its template of 9 confident windows, whose amplitudes (2.4x its landings')
    set the floor that 14 landings fell below (2 of them found by the oracle in this
    draw).  Two estimates agreeing on the row's phase now stand."""
    log, run = sim_gamma46
    tr = base_render(log, run, 7).with_snr(10.0, rng=np.random.default_rng([7, 2, 98]))
    _assert_found(tr, tmp_path, max_missed=3)


def test_class_holding_another_landings_ringing_is_not_occupied(sim_gamma46, tmp_path):
    """`beadcol bench audio --gamma 4.6 --duration-s 6 --snr-db 12 10 --draws 100`, 12 dB,
    draw 59 (``default_rng([20261214, 0, 59])``): a noise peak of the two-cycle fold, its
    row re-centred to 6.9 ms after the loud landings, found 7 of 75 windows of the loud
    landings' class past the full threshold on their ringing; the class counted as
    occupied, and its posterior accepted 34 false landings.  The class's mean window has
    no onset there (no power jump: the ringing decays through it), so it is decided as an
    empty class -- on what is left after that common ringing: nothing."""
    log, run = sim_gamma46
    tr = base_render(log, run, 20261214).with_snr(
        12.0, rng=np.random.default_rng([20261214, 0, 59]))
    t = analyse_run(tr.write_run(tmp_path / "r")).impacts["t_s"].to_numpy()
    _, missed, false = match(t, tr.impact_onsets_s)
    assert (missed, false) == (0, 0)


def test_onset_jump_of_a_landing_not_of_ringing():
    """The class-mean onset test: a ringing that starts at the index has the jump, the
    same ringing started 60 samples earlier (its tail) has none, nor has flat noise."""
    from beadcol.acoustics.locked import _onset_jump
    rng = np.random.default_rng(5)
    ring, tail = _ringing(), _ringing(start=-60.0)
    noise = 0.02 * rng.standard_normal(ring.size)
    assert _onset_jump(ring + noise, 15 + 25, 25)
    assert not _onset_jump(tail + noise, 15 + 25, 25)
    assert not _onset_jump(noise, 15 + 25, 25)


@pytest.mark.parametrize("rs", [15, 3])
def test_loo_xcorr_kernel_matches_reference(rng, rs):
    """The leave-one-out lags: the numba kernel (sub-sample correlation as the cubic
    through the integer-lag ones) and the reference (the resampled template of
    ``_xcorr_shift``) agree to rounding, on ringing windows at jittered lags scored
    over +-15 and, cut to the middle, +-3 samples; each window's template is the
    template without its own aligned share."""
    from beadcol.acoustics._kernels import _align_windows, _loo_xcorr, _loo_xcorr_py
    L, r, n = 225, 15, 40
    k = np.arange(L + 2 * r, dtype=float)
    lags = rng.uniform(-2, 2, n)
    wins = np.ascontiguousarray([10 * _ringing(start=d) + rng.standard_normal(k.size)
                                 for d in lags])
    tmpl = np.empty(L)
    _align_windows(wins, np.ones(n, bool), lags, r, tmpl)
    scored = np.ascontiguousarray(wins[:, r - rs:r + rs + L])
    out = []
    for fn in (_loo_xcorr, _loo_xcorr_py):
        bufs = (np.empty((n, L)), np.zeros(n), np.zeros(n))
        fn(scored, wins, lags, tmpl, float(n), r, rs, 4, *bufs)
        out.append(bufs)
    np.testing.assert_allclose(out[0][0], out[1][0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[0][1], out[1][1], rtol=0, atol=1e-9)
    np.testing.assert_allclose(out[0][2], out[1][2], rtol=1e-9)
    own = np.empty(L)
    _align_windows(wins[3:4], np.ones(1, bool), lags[3:4], r, own)
    np.testing.assert_allclose(out[0][0][3], (n * tmpl - own) / (n - 1), rtol=1e-12)
    assert np.all(np.abs(out[0][1] - lags) < 0.25)  # (the ringing's own lags)


def test_branch_the_folds_miss_is_found_in_the_synchronous_average(sim_gamma46, tmp_path):
    """`beadcol bench audio --gamma 4.6 --duration-s 6 --seed 7 --snr-db 15 12 10 --draws
    200`, 10 dB, draw 25 (``default_rng([7, 2, 25])``): the weak branch's phase stands at
    z 3.2 in the two-cycle power fold (below its 3.5) and nowhere in the one-cycle fold --
    no row, all 75 landings missed (4 of 40 draws so).  In the two-cycle synchronous
    average, where a drive-locked landing adds coherently, it stands at z 17."""
    log, run = sim_gamma46
    tr = base_render(log, run, 7).with_snr(10.0, rng=np.random.default_rng([7, 2, 25]))
    _assert_found(tr, tmp_path, max_missed=5)


def test_class_mean_aligned_for_a_jittered_branch():
    """A faint branch (z 4 per window) whose landings jitter by 2.5 samples (50 us at
    50 kHz) against the drive: the class's mean at lag 0 is smeared (its 9-sample ringing
    half averaged out); averaged again at the windows' leave-one-out lags it is sharper --
    in each of 6 draws the windows' leave-one-out scores rise (median +0.5 to +1.1) and
    more of their lags (the decisions' lags) come within 2 samples of the true jitter."""
    from beadcol.acoustics.locked import _retemplate_rows
    for seed in range(6):
        rng = np.random.default_rng(seed)
        jit = 2.5 * rng.standard_normal(150)
        args = list(_class_rows(rng, 0.0))
        row = args[0][0]
        ring = _ringing()
        scale = 4.0 / np.sqrt(ring @ ring)
        for i in np.flatnonzero(row["cyc"] % 2 == 1):
            row["wins"][i] += scale * _ringing(start=jit[i])
        got = []
        for rounds in (0, 1):
            rows, classes = _retemplate_rows([dict(row)], {}, *args[2:], align_rounds=rounds)
            assert list(classes) == [(0, 1)]
            c, idx, s_c, a_c, sh_c = rows[0]["loo"]
            e = sh_c + rows[0]["d_on"] - jit[idx]
            got.append((np.mean(np.abs(e - np.median(e)) < 2), np.median(s_c)))
        (f0, m0), (f1, m1) = got
        assert f1 > f0 and m1 > m0 + 0.3, (seed, got)
