"""Numba kernels of :mod:`acoustics` (private).

Each kernel is the jitted main body of one step of a public function, takes only
arrays, scalars and a preallocated ``out`` buffer, and never validates, draws
random numbers, logs or does I/O.  Each has a pure-Python reference beside it
(``*_py``), selected with ``engine='python'``; the tests check that both agree.
"""
from __future__ import annotations

import math

import numpy as np

from beadcol.common._linalg import solve_small
from beadcol.common.jit import jit


# --------------------------------------------------------------------------------------
# window energies: forward and backward moving means of y**2
# --------------------------------------------------------------------------------------
@jit
def _jump_statistic(y, w, noise_var, out_fwd, out_bwd):
    """Forward and backward windowed mean power of ``y`` (main body of the detector).

    ``out_fwd[n] = mean(y[n:n+w]**2)`` and ``out_bwd[n] = mean(y[n-w:n]**2)``, both
    ``noise_var`` where the window leaves the array.  Contract: ``y`` 1-D float64,
    ``w >= 1``, outputs of ``y.size``.
    """
    n = y.size
    csum = np.empty(n + 1)
    csum[0] = 0.0
    for i in range(n):
        csum[i + 1] = csum[i] + y[i] * y[i]
    for i in range(n):
        if i + w <= n:
            out_fwd[i] = (csum[i + w] - csum[i]) / w
        else:
            out_fwd[i] = noise_var
        if i - w >= 0:
            out_bwd[i] = (csum[i] - csum[i - w]) / w
        else:
            out_bwd[i] = noise_var


def _jump_statistic_py(y, w, noise_var, out_fwd, out_bwd):
    """Pure-Python reference of :func:`_jump_statistic`."""
    c = np.concatenate(([0.0], np.cumsum(np.asarray(y, float) ** 2)))
    n = y.size
    idx = np.arange(n)
    out_fwd[:] = noise_var
    out_bwd[:] = noise_var
    ok = idx + w <= n
    out_fwd[ok] = (c[idx[ok] + w] - c[idx[ok]]) / w
    ok = idx - w >= 0
    out_bwd[ok] = (c[idx[ok]] - c[idx[ok] - w]) / w


@jit
def _pick_runs(stat, thr, min_gap, out_idx):
    """Indices of the maxima of ``stat`` in each run where ``stat > thr``.

    Runs closer than ``min_gap`` samples are merged.  Writes into ``out_idx`` and
    returns the count (main body of candidate picking in ``detect_onsets``).  The sweep
    itself is :func:`_runs_in` over the whole array.
    """
    k, last_end = _runs_in(stat, 0, stat.size, thr, min_gap, out_idx, 0, -min_gap - 1)
    return k


def _pick_runs_py(stat, thr, min_gap, out_idx):
    """Pure-Python reference of :func:`_pick_runs`."""
    above = stat > thr
    k = 0
    last_end = -min_gap - 1
    i, n = 0, stat.size
    while i < n:
        if above[i]:
            j = i
            while j < n and above[j]:
                j += 1
            best = i + int(np.argmax(stat[i:j]))
            if k > 0 and i - last_end <= min_gap:
                if stat[best] > stat[out_idx[k - 1]]:
                    out_idx[k - 1] = best
            elif k < out_idx.size:
                out_idx[k] = best
                k += 1
            last_end = j
            i = j
        else:
            i += 1
    return k


# --------------------------------------------------------------------------------------
# AIC picker (Maeda 1985) and sub-sample hinge fit
# --------------------------------------------------------------------------------------
@jit
def _aic_pick(x, lo, hi):
    """Sample index in ``[lo, hi)`` minimising Maeda's AIC of the split of ``x``.

    ``AIC(k) = k log var(x[:k]) + (n-k-1) log var(x[k:])``; ``x`` is a short window
    around one onset.  Main body of the coarse pick in ``refine_onsets``.
    """
    n = x.size
    c1 = np.empty(n + 1)
    c2 = np.empty(n + 1)
    c1[0] = 0.0
    c2[0] = 0.0
    for i in range(n):
        c1[i + 1] = c1[i] + x[i]
        c2[i + 1] = c2[i] + x[i] * x[i]
    best = lo
    best_v = 1e300
    for k in range(max(lo, 2), min(hi, n - 2)):
        m1 = c1[k] / k
        v1 = c2[k] / k - m1 * m1
        m2 = (c1[n] - c1[k]) / (n - k)
        v2 = (c2[n] - c2[k]) / (n - k) - m2 * m2
        if v1 <= 1e-300:
            v1 = 1e-300
        if v2 <= 1e-300:
            v2 = 1e-300
        a = k * math.log(v1) + (n - k - 1) * math.log(v2)
        if a < best_v:
            best_v = a
            best = k
    return best


def _aic_pick_py(x, lo, hi):
    """Pure-Python reference of :func:`_aic_pick`."""
    n = x.size
    best, best_v = lo, np.inf
    for k in range(max(lo, 2), min(hi, n - 2)):
        v1 = max(np.var(x[:k]), 1e-300)
        v2 = max(np.var(x[k:]), 1e-300)
        a = k * np.log(v1) + (n - k - 1) * np.log(v2)
        if a < best_v:
            best_v, best = a, k
    return best


@jit
def _hinge_rss(x, wgt, t0, n_base, order, coef):
    """Weighted residual sum of squares of the hinge model with onset ``t0`` (samples).

    Model: ``x[n] = sum_{j<n_base} b_j n^j + H(n - t0) sum_{j=1..order} c_j (n - t0)^j``.
    ``coef`` (n_base + order,) receives the coefficients.  Returns ``inf`` when the
    normal equations are singular.
    """
    m = n_base + order
    a = np.zeros((m, m))
    b = np.zeros(m)
    basis = np.empty(m)
    n = x.size
    centre = 0.5 * n
    for i in range(n):
        if wgt[i] == 0.0:
            continue
        u = (i - centre) / n
        p = 1.0
        for j in range(n_base):
            basis[j] = p
            p *= u
        d = i - t0
        if d > 0.0:
            q = d
            for j in range(order):
                basis[n_base + j] = q
                q *= d
        else:
            for j in range(order):
                basis[n_base + j] = 0.0
        for r in range(m):
            b[r] += wgt[i] * basis[r] * x[i]
            for c in range(m):
                a[r, c] += wgt[i] * basis[r] * basis[c]
    if not solve_small(a, b, m):
        return np.inf
    rss = 0.0
    for i in range(n):
        if wgt[i] == 0.0:
            continue
        u = (i - centre) / n
        p = 1.0
        f = 0.0
        for j in range(n_base):
            f += b[j] * p
            p *= u
        d = i - t0
        if d > 0.0:
            q = d
            for j in range(order):
                f += b[n_base + j] * q
                q *= d
        r_ = x[i] - f
        rss += wgt[i] * r_ * r_
    for j in range(m):
        coef[j] = b[j]
    return rss


@jit
def _hinge_onset(x, wgt, lo, hi, step, n_base, order, coef):
    """Sub-sample onset in ``[lo, hi]`` (samples into ``x``) by least-squares hinge fit.

    Scans ``t0`` on a grid of ``step`` samples, then refines the minimum of the
    residual by a parabola through the three grid points around it.  Returns the
    onset; ``coef`` receives the coefficients at the returned onset.  Main body of
    ``refine_onsets``.
    """
    n_grid = int((hi - lo) / step) + 1
    rss = np.empty(n_grid)
    best = 0
    for g in range(n_grid):
        rss[g] = _hinge_rss(x, wgt, lo + g * step, n_base, order, coef)
        if rss[g] < rss[best]:
            best = g
    t = lo + best * step
    if 0 < best < n_grid - 1:
        r0 = rss[best - 1]
        r1 = rss[best]
        r2 = rss[best + 1]
        den = r0 - 2.0 * r1 + r2
        if den > 0.0 and np.isfinite(den):
            t += 0.5 * step * (r0 - r2) / den
    _hinge_rss(x, wgt, t, n_base, order, coef)
    return t


def _hinge_onset_py(x, wgt, lo, hi, step, n_base, order, coef):
    """Pure-Python reference of :func:`_hinge_onset` (numpy least squares)."""
    n = x.size
    i = np.arange(n, dtype=float)
    u = (i - 0.5 * n) / n
    ok = wgt != 0

    def fit(t0):
        d = np.clip(i - t0, 0.0, None)
        cols = [u ** j for j in range(n_base)] + [d ** (j + 1) for j in range(order)]
        a = np.stack(cols, axis=1)[ok] * np.sqrt(wgt[ok])[:, None]
        y = x[ok] * np.sqrt(wgt[ok])
        c, *_ = np.linalg.lstsq(a, y, rcond=None)
        return float(np.sum((y - a @ c) ** 2)), c

    grid = lo + step * np.arange(int((hi - lo) / step) + 1)
    rss = np.array([fit(t)[0] for t in grid])
    b = int(np.argmin(rss))
    t = grid[b]
    if 0 < b < grid.size - 1:
        den = rss[b - 1] - 2 * rss[b] + rss[b + 1]
        if den > 0:
            t += 0.5 * step * (rss[b - 1] - rss[b + 1]) / den
    coef[:] = fit(t)[1]
    return t


# --------------------------------------------------------------------------------------
# forward model: render damped ringings
# --------------------------------------------------------------------------------------
@jit
def _render_clicks(t0, dt, onsets, amps, tcs, mode_f, mode_d, weights, ring_decays, out):
    """Add every click's ringing to ``out`` (main body of ``synthesize_trace``).

    ``out[i]`` is the signal at ``t0 + i dt``.  Click k is a half-sine contact force
    of duration ``tcs[k]`` centred on ``onsets[k]`` (the collision instant of an
    event-driven simulation is the middle of the real contact), amplitude ``amps[k]``;
    mode m has frequency ``mode_f[m]`` (Hz), decay ``mode_d[m]`` (s) and weight
    ``weights[k, m]``; each mode is cut after ``ring_decays`` decay times.
    """
    n = out.size
    two_pi = 2.0 * math.pi
    for k in range(onsets.size):
        for m in range(mode_f.size):
            w = weights[k, m] * amps[k]
            if w == 0.0:
                continue
            lam = complex(-1.0 / mode_d[m], two_pi * mode_f[m])
            tc = tcs[k]
            if tc > 0.45 / mode_f[m]:
                tc = 0.45 / mode_f[m]
            beta = math.pi / tc
            den = lam * lam + beta * beta
            t_start = onsets[k] - 0.5 * tc
            i0 = int(math.floor((t_start - t0) / dt)) + 1
            if i0 < 0:
                i0 = 0
            i1 = int(math.floor((t_start + ring_decays * mode_d[m] - t0) / dt)) + 1
            if i1 > n:
                i1 = n
            # after the contact: Im(C exp(lam tau)), C fixed
            c_after = (beta + np.exp(-lam * tc) * (-lam * math.sin(beta * tc)
                                                   - beta * math.cos(beta * tc))) / den
            for i in range(i0, i1):
                tau = t0 + i * dt - t_start
                if tau <= 0.0:
                    continue
                if tau < tc:
                    c = (beta + np.exp(-lam * tau) * (-lam * math.sin(beta * tau)
                                                      - beta * math.cos(beta * tau))) / den
                else:
                    c = c_after
                e = np.exp(lam * tau) * c
                out[i] += w * e.imag * (beta / 2.0)


# --------------------------------------------------------------------------------------
# the causal band-pass, four lanes at once
# --------------------------------------------------------------------------------------
@jit
def _unit_zi(sos):
    """Steady-state state of the cascade for a unit constant input (transposed direct
    form II, as ``scipy.signal.sosfilt_zi``, to rounding)."""
    n_sec = sos.shape[0]
    zu = np.empty((n_sec, 2))
    g = 1.0
    for s_ in range(n_sec):
        b0, b1, b2, a1, a2 = sos[s_, 0], sos[s_, 1], sos[s_, 2], sos[s_, 4], sos[s_, 5]
        y = (b0 + b1 + b2) / (1.0 + a1 + a2) * g
        zu[s_, 1] = b2 * g - a2 * y
        zu[s_, 0] = b1 * g - a1 * y + zu[s_, 1]
        g = y
    return zu


@jit
def _settle_samples(sos):
    """Samples after which a start-up error of the cascade has decayed by e^-80 (its
    slowest pole); -1 when a pole is not inside the unit circle."""
    r_max = 0.0
    for s_ in range(sos.shape[0]):
        a1, a2 = sos[s_, 4], sos[s_, 5]
        disc = a1 * a1 - 4.0 * a2
        if disc < 0.0:
            r = math.sqrt(a2)
        else:
            q = math.sqrt(disc)
            r = max(abs(0.5 * (-a1 + q)), abs(0.5 * (-a1 - q)))
        if r > r_max:
            r_max = r
    if not r_max < 1.0:
        return -1
    if r_max <= 0.0:
        return 16
    return int(80.0 / -math.log(r_max)) + 16


@jit
def _biquad2(v, b00, b01, b02, a01, a02, b10, b11, b12, a11, a12, s0, s1, s2, s3):
    """One sample through two second-order sections (transposed direct form II)."""
    y = b00 * v + s0
    s0 = b01 * v - a01 * y + s1
    s1 = b02 * v - a02 * y
    u = b10 * y + s2
    s2 = b11 * y - a11 * u + s3
    s3 = b12 * y - a12 * u
    return u, s0, s1, s2, s3


@jit
def _sosfilt_inplace(sos, x, z, out):
    """Causal second-order-section filter of ``x`` into ``out``, state ``z`` (updated)."""
    n_sec = sos.shape[0]
    for i in range(x.size):
        v = x[i]
        for s_ in range(n_sec):
            y = sos[s_, 0] * v + z[s_, 0]
            z[s_, 0] = sos[s_, 1] * v - sos[s_, 4] * y + z[s_, 1]
            z[s_, 1] = sos[s_, 2] * v - sos[s_, 5] * y
            v = y
        out[i] = v


@jit
def _biquad1(v, b0, b1, b2, a1, a2, s0, s1):
    """One sample through one second-order section (transposed direct form II)."""
    y = b0 * v + s0
    s0 = b1 * v - a1 * y + s1
    s1 = b2 * v - a2 * y
    return y, s0, s1


@jit
def _sosfilt_lanes1(sos, x, z, out, margin):
    """:func:`_sosfilt_fast` for one section: four interleaved lanes, the same scheme."""
    n = x.size
    zu = _unit_zi(sos)
    seg = (n + 3) // 4
    b0, b1, b2, a1, a2 = sos[0, 0], sos[0, 1], sos[0, 2], sos[0, 4], sos[0, 5]
    p1, p2, p3 = seg - margin, 2 * seg - margin, 3 * seg - margin
    A0, A1 = z[0, 0], z[0, 1]
    x1, x2, x3 = x[p1], x[p2], x[p3]
    B0, B1 = zu[0, 0] * x1, zu[0, 1] * x1
    C0, C1 = zu[0, 0] * x2, zu[0, 1] * x2
    D0, D1 = zu[0, 0] * x3, zu[0, 1] * x3
    last = n - 1 - p3
    for i in range(margin):  # lanes 1-3 settle while lane 0 runs
        u, A0, A1 = _biquad1(x[i], b0, b1, b2, a1, a2, A0, A1)
        out[i] = u
        u, B0, B1 = _biquad1(x[p1 + i], b0, b1, b2, a1, a2, B0, B1)
        u, C0, C1 = _biquad1(x[p2 + i], b0, b1, b2, a1, a2, C0, C1)
        u, D0, D1 = _biquad1(x[p3 + i], b0, b1, b2, a1, a2, D0, D1)
    for i in range(margin, margin + seg):
        if i < seg:
            u, A0, A1 = _biquad1(x[i], b0, b1, b2, a1, a2, A0, A1)
            out[i] = u
        u, B0, B1 = _biquad1(x[p1 + i], b0, b1, b2, a1, a2, B0, B1)
        out[p1 + i] = u
        u, C0, C1 = _biquad1(x[p2 + i], b0, b1, b2, a1, a2, C0, C1)
        out[p2 + i] = u
        if i <= last:
            u, D0, D1 = _biquad1(x[p3 + i], b0, b1, b2, a1, a2, D0, D1)
            out[p3 + i] = u
    z[0, 0], z[0, 1] = D0, D1


@jit
def _sosfilt_fast(sos, x, z, out):
    """:func:`_sosfilt_inplace`, for a two-section cascade in four interleaved lanes.

    The recursion is latency-bound, so the trace is cut in four quarters filtered side
    by side (independent dependency chains).  Lane 0 starts from ``z``; lanes 1-3
    start :func:`_settle_samples` before their quarter, in the steady state of the
    sample there, and have forgotten that start (by e^-80, in practice to the last
    bit) when their quarter begins.  ``z`` ends as the state after the last sample.
    Short inputs, other cascades: the plain loop.
    """
    n = x.size
    if sos.shape[0] == 1:
        # one section (the high-pass of a band reaching 0.45 fs): its own lanes
        margin = _settle_samples(sos)
        if margin < 0 or n < 16 * margin or n < 4096:
            _sosfilt_inplace(sos, x, z, out)
        else:
            _sosfilt_lanes1(sos, x, z, out, margin)
        return
    margin = _settle_samples(sos) if sos.shape[0] == 2 else -1
    if margin < 0 or n < 16 * margin or n < 4096:
        _sosfilt_inplace(sos, x, z, out)
        return
    zu = _unit_zi(sos)
    seg = (n + 3) // 4
    b00, b01, b02, a01, a02 = sos[0, 0], sos[0, 1], sos[0, 2], sos[0, 4], sos[0, 5]
    b10, b11, b12, a11, a12 = sos[1, 0], sos[1, 1], sos[1, 2], sos[1, 4], sos[1, 5]
    p1, p2, p3 = seg - margin, 2 * seg - margin, 3 * seg - margin
    A0, A1, A2, A3 = z[0, 0], z[0, 1], z[1, 0], z[1, 1]
    x1, x2, x3 = x[p1], x[p2], x[p3]
    B0, B1, B2, B3 = zu[0, 0] * x1, zu[0, 1] * x1, zu[1, 0] * x1, zu[1, 1] * x1
    C0, C1, C2, C3 = zu[0, 0] * x2, zu[0, 1] * x2, zu[1, 0] * x2, zu[1, 1] * x2
    D0, D1, D2, D3 = zu[0, 0] * x3, zu[0, 1] * x3, zu[1, 0] * x3, zu[1, 1] * x3
    last = n - 1 - p3
    # (lanes through 0-based views: no negative-index wraparound test in the loops)
    x1, x2, x3 = x[p1:], x[p2:], x[p3:]
    o1, o2, o3 = out[p1:], out[p2:], out[p3:]
    for i in range(margin):  # lanes 1-3 settle while lane 0 runs
        u, A0, A1, A2, A3 = _biquad2(x[i], b00, b01, b02, a01, a02, b10, b11, b12, a11, a12,
                                     A0, A1, A2, A3)
        out[i] = u
        u, B0, B1, B2, B3 = _biquad2(x1[i], b00, b01, b02, a01, a02, b10, b11, b12, a11,
                                     a12, B0, B1, B2, B3)
        u, C0, C1, C2, C3 = _biquad2(x2[i], b00, b01, b02, a01, a02, b10, b11, b12, a11,
                                     a12, C0, C1, C2, C3)
        u, D0, D1, D2, D3 = _biquad2(x3[i], b00, b01, b02, a01, a02, b10, b11, b12, a11,
                                     a12, D0, D1, D2, D3)
    for i in range(margin, margin + seg):
        if i < seg:
            u, A0, A1, A2, A3 = _biquad2(x[i], b00, b01, b02, a01, a02, b10, b11, b12, a11,
                                         a12, A0, A1, A2, A3)
            out[i] = u
        u, B0, B1, B2, B3 = _biquad2(x1[i], b00, b01, b02, a01, a02, b10, b11, b12, a11,
                                     a12, B0, B1, B2, B3)
        o1[i] = u
        u, C0, C1, C2, C3 = _biquad2(x2[i], b00, b01, b02, a01, a02, b10, b11, b12, a11,
                                     a12, C0, C1, C2, C3)
        o2[i] = u
        if i <= last:
            u, D0, D1, D2, D3 = _biquad2(x3[i], b00, b01, b02, a01, a02, b10, b11, b12,
                                         a11, a12, D0, D1, D2, D3)
            o3[i] = u
    z[0, 0], z[0, 1], z[1, 0], z[1, 1] = D0, D1, D2, D3


# --------------------------------------------------------------------------------------
# the drive-locked pass's fold: band-pass and fold the power by drive phase
# --------------------------------------------------------------------------------------
@jit
def _fold_power(sos, x, z, c0, dc, acc, cnt, y):
    """:func:`_fold_power_k` over one drive cycle."""
    _fold_power_k(sos, x, z, c0, dc, acc, cnt, y, 1)


@jit
def _fold_power_k(sos, x, z, c0, dc, acc, cnt, y, k_c):
    """Band-pass ``x`` (state ``z``, updated in place) and fold ``y**2`` by cycle phase.

    Sample i is at drive cycle ``c0 + i dc``; its bin is ``floor(frac(c) nb)`` with
    ``nb = acc.size``; ``acc[b] += y**2``, ``cnt[b] += 1``; ``y`` (``x.size``) is work
    space.  Main body of the fold in :func:`fold_trace`.
    """
    _sosfilt_fast(sos, x, z, y)  # (four lanes; z ends as the state after the chunk)
    _fold_bins_k(y, x.size, 0, c0, dc, acc, cnt, k_c)


@jit
def _fold_bins(y, n, i0, c0, dc, acc, cnt):
    """:func:`_fold_bins_k` over one drive cycle."""
    _fold_bins_k(y, n, i0, c0, dc, acc, cnt, 1)


@jit
def _fold_bins_k(y, n, i0, c0, dc, acc, cnt, k_c):
    """The fold of :func:`_fold_power` without its filter: ``y[:n]**2`` into the bins
    (``y`` already band-passed), sample i at cycle ``c0 + (i0 + i) dc`` (a part of a
    longer run folds as the whole run would, to the bit).  Over ``k_c`` cycles: the
    ``acc.size // k_c`` one-cycle bins of cycle ``floor(c) mod k_c`` (so the halves of
    a two-cycle fold add up to the one-cycle fold, bin by bin).  It is
    :func:`_fold_both_k` without the synchronous average."""
    _fold_both_k(y, n, i0, c0, dc, acc, cnt, k_c, acc[:0], cnt[:0], 0)


@jit
def _fold_both_k(y, n, i0, c0, dc, acc, cnt, k_c, acc2, cnt2, m):
    """:func:`_fold_bins_k` of ``y[:n]`` and, in the same sweep, :func:`_coherent_fold_k`
    of its first ``m`` samples into ``acc2``/``cnt2`` (none with ``m`` 0) -- the same
    additions in the same order as the two kernels one after the other, so the same bins
    to the bit (one pass over the samples instead of two: ~15 % of the fold's time)."""
    nb = acc.size // k_c
    nb2 = acc2.size
    # the power fold's bin changes every few samples: it is recomputed (floor, int) only
    # once the cycle count passes the current bin's upper edge (the bin's sums stay in
    # registers meanwhile: the same additions, in the same order)
    nxt = -1e300
    b = -1
    a_ = 0.0
    n_ = 0.0
    k = math.floor(0.5 * (c0 + i0 * dc))
    for i in range(n):
        v = y[i]
        c = c0 + (i0 + i) * dc
        if c >= nxt:
            fl = math.floor(c)
            nb_ = int((c - fl) * nb)
            if nb_ >= nb:
                nb_ = nb - 1
            nxt = fl + (nb_ + 1) / nb
            if k_c > 1:
                nb_ += nb * ((int(fl) % k_c + k_c) % k_c)
            if nb_ != b:
                if b >= 0:
                    acc[b] = a_
                    cnt[b] = n_
                b = nb_
                a_ = acc[b]
                n_ = cnt[b]
        a_ += v * v
        n_ += 1.0
        if i < m:
            w = 0.5 * c
            while w - k >= 1.0:
                k += 1.0
            bb = int((w - k) * nb2)
            if bb >= nb2:
                bb = nb2 - 1
            acc2[bb] += v
            cnt2[bb] += 1.0
    if b >= 0:
        acc[b] = a_
        cnt[b] = n_


@jit
def _coherent_fold_k(y, n, i0, c0, dc, acc, cnt):
    """The coherent fold over two drive cycles: ``y[:n]`` (band-passed) added, sample by
    sample, into the ``acc.size`` bins of the two-cycle phase ``frac(c / 2)`` (sample i
    at cycle ``c0 + (i0 + i) dc``; the nearest bin, not interpolated), ``cnt`` counting.
    The bins' mean is the two-cycle synchronous average: a landing locked to the drive
    adds coherently (its mean waveform's power falls as 1/cycles less than the noise's),
    where the power fold (:func:`_fold_bins_k`) only averages its power."""
    nb = acc.size
    # (floor(c / 2) kept as a counter: it moves by one every two cycles, dc > 0)
    k = math.floor(0.5 * (c0 + i0 * dc))
    for i in range(n):
        v = 0.5 * (c0 + (i0 + i) * dc)
        while v - k >= 1.0:
            k += 1.0
        b = int((v - k) * nb)
        if b >= nb:
            b = nb - 1
        acc[b] += y[i]
        cnt[b] += 1.0


def _coherent_fold_py(y, n, i0, c0, dc, acc, cnt):
    """Pure-Python reference of :func:`_coherent_fold_k`."""
    v = 0.5 * (c0 + (i0 + np.arange(n)) * dc)
    b = np.minimum(((v - np.floor(v)) * acc.size).astype(np.int64), acc.size - 1)
    acc += np.bincount(b, weights=y[:n], minlength=acc.size)
    cnt += np.bincount(b, minlength=acc.size)


@jit
def _gather_rows(y, starts, out):
    """``out[i] = y[starts[i]:starts[i] + L]`` (``L = out.shape[1]``), zero past the end
    of ``y`` and before its start (a negative start): windows of an already band-passed
    trace.  It is
    :func:`_gather_rows2` with an empty second part."""
    _gather_rows2(y, y[:0], starts, out)


@jit
def _gather_rows2(y0, y1, starts, out):
    """:func:`_gather_rows` from a trace held as two consecutive parts: sample ``j`` is
    ``y0[j]`` for ``j < y0.size``, else ``y1[j - y0.size]`` (the first pass's two
    kept blocks, no assembled copy); the same copies, so the same windows."""
    n0 = y0.size
    n = n0 + y1.size
    L = out.shape[1]
    for i in range(starts.size):
        s0 = starts[i]
        dst = out[i]
        if s0 < 0:  # (a window starting before the trace: zero there, the samples after)
            for q in range(L):
                jj = s0 + q
                if jj < 0 or jj >= n:
                    dst[q] = 0.0
                elif jj < n0:
                    dst[q] = y0[jj]
                else:
                    dst[q] = y1[jj - n0]
            continue
        m = n - s0
        if m > L:
            m = L
        if m < 0:
            m = 0
        j = 0
        if m > 0 and s0 < n0:
            k0 = n0 - s0
            if k0 > m:
                k0 = m
            src = y0[s0:s0 + k0]  # (0-based views: no wraparound test in the copies)
            for q in range(k0):
                dst[q] = src[q]
            j = k0
        if j < m:
            off = s0 + j - n0
            src = y1[off:off + m - j]
            for q in range(m - j):
                dst[j + q] = src[q]
        for q in range(m, L):
            dst[q] = 0.0

# --------------------------------------------------------------------------------------
# the streamed detector: causal band-pass, jump statistic, per-candidate characterisation
# --------------------------------------------------------------------------------------
@jit
def _sosfilt(sos, x, zi, out):
    """Causal second-order-section filter of ``x`` into ``out``, initial state ``zi``.

    ``sos`` (n_sections, 6) and ``zi`` (n_sections, 2) as in
    ``scipy.signal.sosfilt`` (transposed direct form II).  Main body of the
    conditioning in ``detect_onsets``.
    """
    z = zi.copy()
    _sosfilt_fast(sos, x, z, out)


def _sosfilt_py(sos, x, zi, out):
    """Pure-Python reference of :func:`_sosfilt` (``scipy.signal.sosfilt``)."""
    from scipy.signal import sosfilt
    out[:] = sosfilt(sos, x, zi=zi)[0]


@jit
def _jump_difference(y, w, ratio, noise_var, out):
    """``out[n] = P_f[n] - ratio * P_b[n]``: the unscaled jump statistic of ``y``.

    ``P_f``/``P_b`` as in :func:`_jump_statistic` (``noise_var`` where the window
    leaves the array).  Contract: ``y`` 1-D float64, ``w >= 1``.
    """
    n = y.size
    sf = 0.0
    sb = 0.0
    m = w if w < n else n
    for i in range(m):
        sf += y[i] * y[i]
    for i in range(n):
        # sf = sum y[i:i+w]**2 (if complete), sb = sum y[i-w:i]**2 (if complete)
        pf = sf / w if i + w <= n else noise_var
        pb = sb / w if i - w >= 0 else noise_var
        out[i] = pf - ratio * pb
        v = y[i] * y[i]
        sb += v
        if i - w >= 0:
            sb -= y[i - w] * y[i - w]
        sf -= v
        if i + w < n:
            sf += y[i + w] * y[i + w]


def _jump_difference_py(y, w, ratio, noise_var, out):
    """Pure-Python reference of :func:`_jump_difference`."""
    pf, pb = np.empty(y.size), np.empty(y.size)
    _jump_statistic_py(y, w, noise_var, pf, pb)
    out[:] = pf - ratio * pb


@jit
def _ar_normal(y, h0, a0, order, a, b):
    """Normal equations of an AR(``order``) fit over ``t in [h0, a0)``: ``a[r, c] = sum_t
    y[t-1-r] y[t-1-c]``, ``b[r] = sum_t y[t-1-r] y[t]`` (into zeroed ``a``, ``b``);
    returns ``sum_t y[t]**2``.  Each sum in the order of t, as one loop over t adding
    into every element would give, to the bit (a product's factors commute), but in
    registers, four elements of a row at a time, and the upper triangle mirrored."""
    m = a0 - h0
    yt = y[h0:a0]
    e0 = 0.0
    for q in range(m):
        e0 += yt[q] * yt[q]
    # (0-based views, y[t - 1 - c] = lag(c)[t - h0]: no negative-index wraparound test)
    for r in range(order):
        yr = y[h0 - 1 - r:a0 - 1 - r]
        c = r
        while c + 4 <= order:
            v0 = y[h0 - 1 - c:a0 - 1 - c]
            v1 = y[h0 - 2 - c:a0 - 2 - c]
            v2 = y[h0 - 3 - c:a0 - 3 - c]
            v3 = y[h0 - 4 - c:a0 - 4 - c]
            s0 = 0.0
            s1 = 0.0
            s2 = 0.0
            s3 = 0.0
            for q in range(m):
                u = yr[q]
                s0 += u * v0[q]
                s1 += u * v1[q]
                s2 += u * v2[q]
                s3 += u * v3[q]
            a[r, c] = s0
            a[r, c + 1] = s1
            a[r, c + 2] = s2
            a[r, c + 3] = s3
            c += 4
        while c < order:
            v0 = y[h0 - 1 - c:a0 - 1 - c]
            s0 = 0.0
            for q in range(m):
                s0 += yr[q] * v0[q]
            a[r, c] = s0
            c += 1
        for c in range(r):
            a[r, c] = a[c, r]
        s0 = 0.0
        for q in range(m):
            s0 += yr[q] * yt[q]
        b[r] = s0
    return e0


@jit
def _ar_innovation(y, a0, a1, order, out):
    """Prediction error of ``y[a0:a1]`` under an AR(``order``) model fitted before ``a0``.

    Writes ``a1 - a0`` values into ``out``.  Falls back to ``y[a0:a1]`` itself when
    there is too little history or the model does not predict it (no ringing):
    residual power above half the history's power.
    """
    m = a1 - a0
    h0 = a0 - 12 * order
    if h0 < order:
        h0 = order
    if order == 0 or a0 - order < 6 * order or a0 - h0 < 2 * order:
        for i in range(m):
            out[i] = y[a0 + i]
        return
    a = np.zeros((order, order))
    b = np.zeros(order)
    e0 = _ar_normal(y, h0, a0, order, a, b)
    if e0 <= 0.0:
        for i in range(m):
            out[i] = y[a0 + i]
        return
    for r in range(order):
        a[r, r] += 1e-9 * (a[r, r] + 1e-300)
    aa = a.copy()
    coef = b.copy()
    if not solve_small(aa, coef, order):
        for i in range(m):
            out[i] = y[a0 + i]
        return
    # (y[t - 1 - r] as hist[t - h0 + order - 1 - r], from 0: no wraparound test)
    hist = y[h0 - order:]
    res = 0.0
    for q in range(a0 - h0):
        p = 0.0
        for r in range(order):
            p += coef[r] * hist[q + order - 1 - r]
        d = hist[q + order] - p
        res += d * d
    if res > 0.5 * e0:
        for i in range(m):
            out[i] = y[a0 + i]
        return
    cur = y[a0 - order:]
    for i in range(m):
        p = 0.0
        for r in range(order):
            p += coef[r] * cur[i + order - 1 - r]
        out[i] = cur[i + order] - p


@jit
def _minus_forecast(x, f0, f1, order, out):
    """``x[f0:f1]`` minus the free-running AR(``order``) forecast of the ringing before ``f0``.

    Leaves a new click on a near-constant baseline, so the hinge fit is not thrown
    by earlier ringing.  Writes ``f1 - f0`` values into ``out``; ``x[f0:f1]``
    unchanged when the history (``12 order`` samples) holds no strongly
    predictable ringing (residual above 5 % of its power).
    """
    m = f1 - f0
    for i in range(m):
        out[i] = x[f0 + i]
    h0 = f0 - 12 * order
    if order == 0 or h0 < order:
        return
    mu = 0.0
    for t in range(h0 - order, f0):
        mu += x[t]
    mu /= f0 - h0 + order
    a = np.zeros((order, order))
    b = np.zeros(order)
    e0 = 0.0
    for t in range(h0, f0):
        yt = x[t] - mu
        e0 += yt * yt
        for r in range(order):
            yr = x[t - 1 - r] - mu
            b[r] += yr * yt
            for c in range(order):
                a[r, c] += yr * (x[t - 1 - c] - mu)
    if e0 <= 0.0:
        return
    for r in range(order):
        a[r, r] += 1e-9 * (a[r, r] + 1e-300)
    coef = b.copy()
    if not solve_small(a, coef, order):
        return
    res = 0.0
    for t in range(h0, f0):
        p = 0.0
        for r in range(order):
            p += coef[r] * (x[t - 1 - r] - mu)
        d = x[t] - mu - p
        res += d * d
    if res > 0.05 * e0:
        return
    buf = np.empty(order + m)
    for r in range(order):
        buf[r] = x[f0 - order + r] - mu
    for i in range(m):
        p = 0.0
        for r in range(order):
            p += coef[r] * buf[order + i - 1 - r]
        buf[order + i] = p
        out[i] = x[f0 + i] - (p + mu)


@jit
def _aic_curve_pick(x, lo, hi):
    """Sub-sample AIC pick: :func:`_aic_pick` refined by a parabola through its minimum."""
    n = x.size
    c1 = np.empty(n + 1)
    c2 = np.empty(n + 1)
    c1[0] = 0.0
    c2[0] = 0.0
    for i in range(n):
        c1[i + 1] = c1[i] + x[i]
        c2[i + 1] = c2[i] + x[i] * x[i]
    k0 = max(lo, 2)
    k1 = min(hi, n - 2)
    if k1 <= k0:
        return float(lo)
    vals = np.empty(k1 - k0)
    best = 0
    for k in range(k0, k1):
        m1 = c1[k] / k
        v1 = c2[k] / k - m1 * m1
        m2 = (c1[n] - c1[k]) / (n - k)
        v2 = (c2[n] - c2[k]) / (n - k) - m2 * m2
        if v1 <= 1e-300:
            v1 = 1e-300
        if v2 <= 1e-300:
            v2 = 1e-300
        vals[k - k0] = k * math.log(v1) + (n - k - 1) * math.log(v2)
        if vals[k - k0] < vals[best]:
            best = k - k0
    t = float(k0 + best)
    if 0 < best < vals.size - 1:
        den = vals[best - 1] - 2.0 * vals[best] + vals[best + 1]
        if den > 0.0:
            d = 0.5 * (vals[best - 1] - vals[best + 1]) / den
            if -0.5 <= d <= 0.5:
                t += d
    return t


@jit
def _characterise_clicks(y, x, clip, cand, w, spread, ar_order, ring, cw, pre, post,
                         hinge, rise_order, out):
    """Onset, amplitude, clipping, pitch and local noise of every candidate.

    Main body of ``detect_onsets_block``.  ``y`` is the causally conditioned
    signal, ``x`` the raw samples (for the hinge fit), ``clip`` 1.0 at the rails;
    ``cand`` the candidate indices (sorted).  Row j of ``out`` (len(cand), 7):
    onset (fractional sample, NaN if the candidate was dropped), AIC pick (sample),
    amplitude (peak |y| within ``ring`` samples after the onset, up to the next
    candidate), clipped (0/1), RMS frequency of the power the click adds (cycles
    per sample), noise power before the onset (NaN when no quiet history), and
    the mean of ``y**2`` over ``cw`` samples after the onset.  With ``hinge`` the
    onset is the sub-sample hinge fit on the raw samples, else the AIC pick
    refined by a parabola.
    """
    n = y.size
    nc = cand.size
    buf = np.empty(4 * (spread + w) + 8)
    coef = np.zeros(3 + rise_order)
    for j in range(nc):
        for q in range(out.shape[1]):
            out[j, q] = np.nan
        c = cand[j]
        a0 = c - spread - w
        a1 = c + spread + w
        if a0 < 0:
            a0 = 0
        if a1 > n:
            a1 = n
        if j > 0 and a0 < cand[j - 1] + 1:
            a0 = cand[j - 1] + 1
        if j + 1 < nc and a1 > cand[j + 1]:
            a1 = cand[j + 1]
        if a1 - a0 < 8:
            continue
        _ar_innovation(y, a0, a1, ar_order, buf)
        tk = a0 + _aic_curve_pick(buf[:a1 - a0], 2, a1 - a0 - 2)
        kk = int(math.floor(tk + 0.5))
        t_on = tk
        if hinge:
            f0 = kk - pre
            f1 = kk + post + 1
            if f0 < 0 or f1 > n:
                continue
            seg = np.empty(f1 - f0)
            wgt = np.empty(f1 - f0)
            nw = 0.0
            _minus_forecast(x, f0, f1, ar_order, seg)
            for i in range(f1 - f0):
                wgt[i] = 0.0 if clip[f0 + i] != 0 else 1.0
                nw += wgt[i]
            if nw < 3 + rise_order + 2:
                continue
            t_on = f0 + _hinge_onset(seg, wgt, float(pre - 2), float(pre + 1.5), 0.05, 3,
                                     rise_order, coef)
        i_on = int(math.ceil(t_on))
        if i_on < 0:
            i_on = 0
        e = i_on + ring
        if e > n:
            e = n
        if j + 1 < nc:
            lim = cand[j + 1] - spread // 2
            if lim < i_on + 2:
                lim = i_on + 2
            if e > lim:
                e = lim
        amp = 0.0
        for i in range(i_on, e):
            if abs(y[i]) > amp:
                amp = abs(y[i])
        cl = 0.0
        for i in range(max(0, i_on - 1), e):
            if clip[i] != 0.0:
                cl = 1.0
                break
        # pitch: RMS frequency of the added power, from the first difference
        pa = 0.0
        da = 0.0
        pb = 0.0
        db = 0.0
        for i in range(i_on + 1, min(n, i_on + cw)):
            pa += y[i] * y[i]
            d = y[i] - y[i - 1]
            da += d * d
        for i in range(max(1, i_on - cw), i_on):
            pb += y[i] * y[i]
            d = y[i] - y[i - 1]
            db += d * d
        p_add = pa - pb
        d_add = da - db
        cen = np.nan
        if p_add > 0.0 and d_add > 0.0:
            s = 0.5 * math.sqrt(d_add / p_add)
            if s > 1.0:
                s = 1.0
            cen = math.asin(s) / math.pi
        nv = np.nan
        q0 = a0 - 4 * w
        if q0 < 0:
            q0 = 0
        if a0 > 8:
            acc = 0.0
            for i in range(q0, a0):
                acc += y[i] * y[i]
            nv = acc / (a0 - q0)
        out[j, 0] = t_on
        out[j, 1] = kk
        out[j, 2] = amp
        out[j, 3] = cl
        out[j, 4] = cen
        out[j, 5] = nv
        out[j, 6] = pa / max(1, min(n, i_on + cw) - i_on - 1)


def _characterise_clicks_py(y, x, clip, cand, w, spread, ar_order, ring, cw, pre, post,
                            hinge, rise_order, out):
    """Pure-Python reference of :func:`_characterise_clicks` (the same algorithm run by
    the interpreter, with :func:`_hinge_onset_py` for the sub-sample fit)."""
    n = y.size
    out[:] = np.nan
    for j, c in enumerate(cand):
        a0 = max(0, c - spread - w)
        a1 = min(n, c + spread + w)
        if j > 0:
            a0 = max(a0, cand[j - 1] + 1)
        if j + 1 < cand.size:
            a1 = min(a1, cand[j + 1])
        if a1 - a0 < 8:
            continue
        buf = np.empty(a1 - a0)
        _ar_innovation.py_func(y, a0, a1, ar_order, buf)
        tk = a0 + _aic_curve_pick.py_func(buf, 2, a1 - a0 - 2)
        kk = int(math.floor(tk + 0.5))
        t_on = tk
        if hinge:
            f0, f1 = kk - pre, kk + post + 1
            if f0 < 0 or f1 > n:
                continue
            wgt = (clip[f0:f1] == 0).astype(np.float64)
            if wgt.sum() < 3 + rise_order + 2:
                continue
            seg = np.empty(f1 - f0)
            _minus_forecast.py_func(x, f0, f1, ar_order, seg)
            t_on = f0 + _hinge_onset_py(seg, wgt, float(pre - 2), float(pre + 1.5),
                                        0.05, 3, rise_order, np.zeros(3 + rise_order))
        i_on = max(0, int(math.ceil(t_on)))
        e = min(n, i_on + ring)
        if j + 1 < cand.size:
            e = min(e, max(i_on + 2, cand[j + 1] - spread // 2))
        amp = float(np.max(np.abs(y[i_on:e]))) if e > i_on else 0.0
        cl = float(np.any(clip[max(0, i_on - 1):e] != 0))
        ya = y[i_on:min(n, i_on + cw)]
        pa, da = float(np.sum(ya[1:] ** 2)), float(np.sum(np.diff(ya) ** 2))
        lo_b = max(1, i_on - cw)
        pb = float(np.sum(y[lo_b:i_on] ** 2))
        db = float(np.sum((y[lo_b:i_on] - y[lo_b - 1:i_on - 1]) ** 2)) if i_on > lo_b else 0.0
        p_add, d_add = pa - pb, da - db
        cen = (math.asin(min(1.0, 0.5 * math.sqrt(d_add / p_add))) / math.pi
               if p_add > 0 and d_add > 0 else np.nan)
        q0 = max(0, a0 - 4 * w)
        nv = float(np.mean(y[q0:a0] ** 2)) if a0 > 8 else np.nan
        out[j] = (t_on, kk, amp, cl, cen, nv, pa / max(1, min(n, i_on + cw) - i_on - 1))


# --------------------------------------------------------------------------------------
# impact template: alignment and sub-sample cross-correlation
# --------------------------------------------------------------------------------------
@jit
def _keys_weight(d):
    """Keys' cubic convolution kernel (a = -1/2) at distance ``d`` >= 0 (samples)."""
    if d < 1.0:
        return (1.5 * d - 2.5) * d * d + 1.0
    if d < 2.0:
        return ((-0.5 * d + 2.5) * d - 4.0) * d + 2.0
    return 0.0


@jit
def _cubic_at(v, pos):
    """Keys cubic interpolation of ``v`` at fractional index ``pos`` (0 outside)."""
    i = int(math.floor(pos))
    f = pos - i
    acc = 0.0
    for m in range(-1, 3):
        k = i + m
        if k < 0 or k >= v.size:
            continue
        acc += _keys_weight(abs(f - m)) * v[k]
    return acc


@jit
def _align_windows(wins, good, shifts, r, out):
    """Mean of the windows shifted back by their lags: the impact template.

    ``wins`` (K, L + 2r); window i holds its impact at lag ``r + shifts[i]``
    samples; ``out`` (L,) receives ``mean_i wins[i](r + shifts[i] + n)`` over the
    rows with ``good[i]`` (Keys cubic interpolation).  Main body of the template
    step of ``refine_impact_times``.
    """
    L = out.size
    for n in range(L):
        out[n] = 0.0
    cnt = 0
    wk = np.empty(4)
    for i in range(wins.shape[0]):
        if not good[i]:
            continue
        cnt += 1
        row = wins[i]
        m_ = row.size
        # the shift is the same for every sample of the row: one set of Keys weights
        # (those of _cubic_at at r + shift + n, to the rounding of the fraction)
        x0 = r + shifts[i]
        i0 = int(math.floor(x0))
        f = x0 - i0
        for m in range(-1, 3):
            wk[m + 1] = _keys_weight(abs(f - m))
        w0, w1, w2, w3 = wk[0], wk[1], wk[2], wk[3]
        # samples whose 4 taps lie inside the row, then the edges (0 outside)
        lo = 1 - i0 if 1 - i0 > 0 else 0
        hi = m_ - 2 - i0 if m_ - 2 - i0 < L else L
        if hi < lo:
            hi = lo
        # (the edges, then the inside as a loop without branches: it vectorises)
        for e in range(lo + (L - hi)):
            n = e if e < lo else hi + (e - lo)
            acc = 0.0
            for m in range(-1, 3):
                k = i0 + n + m
                if 0 <= k < m_:
                    acc += wk[m + 1] * row[k]
            out[n] += acc
        if hi > lo:
            # (slices indexed from 0: no negative-index wraparound test in the loop)
            base = i0 + lo - 1
            sr = row[base:base + (hi - lo) + 3]
            so = out[lo:hi]
            for q in range(hi - lo):
                so[q] += ((w0 * sr[q] + w1 * sr[q + 1]) + w2 * sr[q + 2]) + w3 * sr[q + 3]
    if cnt > 0:
        for n in range(L):
            out[n] /= cnt


def _align_windows_py(wins, good, shifts, r, out):
    """Pure-Python reference of :func:`_align_windows`."""
    L = out.size
    rows = [np.array([_cubic_at.py_func(wins[i], r + shifts[i] + n) for n in range(L)])
            for i in range(wins.shape[0]) if good[i]]
    out[:] = np.mean(rows, axis=0) if rows else 0.0


@jit
def _lag_sums(row, tmpl, nk, cs):
    """``cs[k] = sum_n tmpl[n] row[n + k]`` for k < nk, each sum in the order of n: many
    lags side by side (the loop over n outside, vectorised over k), a few two by two
    (two independent sums per loop, in registers)."""
    L = tmpl.size
    if nk >= 8:
        for k in range(nk):
            cs[k] = 0.0
        for n in range(L):
            tn = tmpl[n]
            for k in range(nk):
                cs[k] += tn * row[n + k]
        return
    k = 0
    while k + 2 <= nk:  # two lags per loop (two independent sums, each in the order of n)
        c0 = 0.0
        c1 = 0.0
        for n in range(L):
            tn = tmpl[n]
            c0 += tn * row[n + k]
            c1 += tn * row[n + k + 1]
        cs[k] = c0
        cs[k + 1] = c1
        k += 2
    if k < nk:
        c0 = 0.0
        for n in range(L):
            c0 += tmpl[n] * row[n + k]
        cs[k] = c0


@jit
def _grid_peak(cf, best, up):
    """The peak of a fine lag grid ``cf`` (lags ``best - 1 + q / up``, q = 0 .. 2 up):
    the lag of its largest value (the first of equals), refined by the parabola through
    it and its neighbours when that is a maximum inside the grid, and the value."""
    nf = cf.size
    fb = 0
    for q in range(nf):
        if cf[q] > cf[fb]:
            fb = q
    tau = best - 1.0 + fb / up
    if 0 < fb < nf - 1:
        den = cf[fb - 1] - 2.0 * cf[fb] + cf[fb + 1]
        if den < 0.0:
            tau += 0.5 * (cf[fb - 1] - cf[fb + 1]) / den / up
    return tau, cf[fb]


@jit
def _xcorr_shift(wins, tmpl, r, up, out_shift, out_amp, out_rho):
    """Lag of each window against the template, to 1/``up`` sample and a parabola.

    ``wins`` (K, L + 2r), ``tmpl`` (L,).  For each row: the integer lag in
    ``[0, 2r]`` maximising ``c(k) = sum_n tmpl[n] wins[i, n + k]``, then ``c`` on a
    grid of ``1/up`` within one sample of it (the template resampled once on that
    grid by Keys cubic interpolation), the maximum refined by a parabola.  Writes
    the lag minus ``r`` (samples), the least-squares amplitude ``c / |tmpl|^2`` and
    the correlation coefficient at the integer lag (not computed when ``out_rho`` is
    empty).  Main body of the re-timing in ``refine_impact_times``.
    """
    L = tmpl.size
    ee = 0.0
    for n in range(L):
        ee += tmpl[n] * tmpl[n]
    # tu[j] = tmpl((j - 2 up) / up), j in [0, (L + 4) up)
    nu = (L + 4) * up
    tu = np.empty(nu)
    for j in range(nu):
        tu[j] = _cubic_at(tmpl, (j - 2 * up) / up)
    nf = 2 * up + 1
    cf = np.empty(nf)
    nk = 2 * r + 1
    cs = np.empty(nk)
    # the resampled template by window sample: tq[mm, q] = tu[mm up - q] (0 outside), for
    # window samples m = best - 3 + mm; the grid's sums then run side by side over q
    tq = np.zeros((L + 6, nf))
    for mm in range(L + 6):
        for q in range(nf):
            j = mm * up - q
            if 0 <= j < nu:
                tq[mm, q] = tu[j]
    for i in range(wins.shape[0]):
        row = wins[i]
        # c(k) for every lag at once: the loop over n outside, so that the lags' sums
        # (each still added in the order of n: the same rounding) run side by side
        _lag_sums(row, tmpl, nk, cs)
        best = 0
        bestv = -1e300
        for k in range(nk):
            if cs[k] > bestv:
                bestv = cs[k]
                best = k
        # fine grid: c(tau) = sum_m row[m] tmpl(m - tau), tau = best - 1 + q / up
        for q in range(nf):
            cf[q] = 0.0
        for m in range(max(0, best - 3), min(row.size, best + L + 3)):
            rm = row[m]
            mm = m - best + 3
            for q in range(nf):
                cf[q] += rm * tq[mm, q]
        tau, top = _grid_peak(cf, best, up)
        out_shift[i] = tau - r
        out_amp[i] = top / ee if ee > 0 else 0.0
        if out_rho.size == 0:  # (not wanted)
            continue
        ss = 0.0
        for n in range(L):
            ss += row[n + best] * row[n + best]
        out_rho[i] = bestv / math.sqrt(ee * ss) if ee > 0 and ss > 0 else 0.0


def _xcorr_shift_py(wins, tmpl, r, up, out_shift, out_amp, out_rho):
    """Pure-Python reference of :func:`_xcorr_shift` (numpy correlation, same grid)."""
    L = tmpl.size
    ee = float(tmpl @ tmpl)
    for i, row in enumerate(wins):
        c = np.array([tmpl @ row[k:k + L] for k in range(2 * r + 1)])
        best = int(np.argmax(c))
        taus = best - 1.0 + np.arange(2 * up + 1) / up
        m = np.arange(row.size)
        cf = np.array([sum(row[mm] * _cubic_at.py_func(tmpl, mm - tau) for mm in
                           m[(m >= max(0, int(math.ceil(tau)) - 2)) & (m < min(row.size, int(math.floor(tau + L)) + 2))])
                       for tau in taus])
        fb = int(np.argmax(cf))
        tau = taus[fb]
        if 0 < fb < cf.size - 1:
            den = cf[fb - 1] - 2 * cf[fb] + cf[fb + 1]
            if den < 0:
                tau += 0.5 * (cf[fb - 1] - cf[fb + 1]) / den / up
        out_shift[i] = tau - r
        out_amp[i] = cf[fb] / ee if ee > 0 else 0.0
        if len(out_rho) == 0:
            continue
        ss = float(row[best:best + L] @ row[best:best + L])
        out_rho[i] = c[best] / math.sqrt(ee * ss) if ee > 0 and ss > 0 else 0.0


@jit
def _xcorr_shift_gemm(wins, tmpl, r, up, out_shift, out_amp, out_rho):
    """:func:`_xcorr_shift` with both correlations as matrix products (BLAS ``dgemm``).

    Same contract and result to rounding: the lag sums of a block of rows are
    ``wins[a:b] @ T`` with the Toeplitz matrix ``T[n + k, k] = tmpl[n]``, and the fine
    grid is ``R @ tq`` with ``R`` the rows' samples about their best lags (zero
    outside the row) and ``tq`` the resampled template of :func:`_xcorr_shift`.  The
    products add in BLAS's order (not in the order of n), so a lag sum can differ in
    its last bits, and the best integer lag of a near-tie can be the neighbour (the
    fine grid spans +-1 sample about it either way).  ``wins`` and ``tmpl`` C-contiguous.
    The rows go in blocks of 32, small enough for OpenBLAS to stay on the calling
    thread (its own threads spin against busy cores), and the work arrays stay small.
    """
    n_rows = wins.shape[0]
    M = wins.shape[1]
    L = tmpl.size
    ee = 0.0
    for n in range(L):
        ee += tmpl[n] * tmpl[n]
    nk = 2 * r + 1
    T = np.zeros((M, nk))
    for k in range(nk):
        for n in range(L):
            T[n + k, k] = tmpl[n]
    # tu[j] = tmpl((j - 2 up) / up); tq[mm, q] = tu[mm up - q] (0 outside), as _xcorr_shift
    nu = (L + 4) * up
    tu = np.empty(nu)
    for j in range(nu):
        tu[j] = _cubic_at(tmpl, (j - 2 * up) / up)
    nf = 2 * up + 1
    nm = L + 6
    tq = np.zeros((nm, nf))
    for mm in range(nm):
        for q in range(nf):
            j = mm * up - q
            if 0 <= j < nu:
                tq[mm, q] = tu[j]
    blk = 32
    R = np.empty((blk, nm))
    bests = np.empty(blk, np.int64)
    for a in range(0, n_rows, blk):
        b = min(n_rows, a + blk)
        C = np.dot(wins[a:b], T)
        for i in range(b - a):
            best = 0
            bestv = -1e300
            for k in range(nk):
                if C[i, k] > bestv:
                    bestv = C[i, k]
                    best = k
            bests[i] = best
            # window samples m = best - 3 + mm (0 outside the row)
            m0 = 3 - best if best < 3 else 0
            m1 = M + 3 - best if M + 3 - best < nm else nm
            for mm in range(m0):
                R[i, mm] = 0.0
            src = wins[a + i, best - 3 + m0:]
            dst = R[i]
            for q in range(m1 - m0):
                dst[m0 + q] = src[q]
            for mm in range(m1, nm):
                R[i, mm] = 0.0
        CF = np.dot(R[: b - a], tq)
        for i in range(b - a):
            best = bests[i]
            tau, top = _grid_peak(CF[i], best, up)
            out_shift[a + i] = tau - r
            out_amp[a + i] = top / ee if ee > 0 else 0.0
            if out_rho.size == 0:  # (not wanted)
                continue
            ss = 0.0
            for n in range(L):
                v = wins[a + i, n + best]
                ss += v * v
            out_rho[a + i] = C[i, best] / math.sqrt(ee * ss) if ee > 0 and ss > 0 else 0.0


@jit
def _loo_xcorr(scored, full, shifts, tmpl, n_t, r, rs, up, out_tmpls, out_shift, out_amp):
    """Each window against its template without its own share (the leave-one-out scores
    of ``acoustics.locked._leave_one_out``): for row q, ``own`` = ``full[q]`` aligned at
    ``shifts[q]`` (:func:`_align_windows` of that row alone, ``full`` of L + 2 ``r``
    samples), ``out_tmpls[q] = (n_t tmpl - own) / (n_t - 1)``, and ``scored[q]`` (L + 2
    ``rs`` samples) against it as :func:`_xcorr_shift` does (lags within +-``rs``, then
    ``up`` sub-steps about the best and a parabola) into ``out_shift[q]``,
    ``out_amp[q]``.  The sub-sample correlation is that of the template resampled by
    Keys' cubic, which is the same cubic through the integer-lag correlations
    (``c(k0 + f) = sum_a K(a - f) c(k0 + a)``: the double sum of template, row and
    kernel taken in the other order): no resampled template per row -- equal to
    :func:`_xcorr_shift` to rounding, ~8x faster for one row per template."""
    m = scored.shape[0]
    L = tmpl.size
    M = scored.shape[1]
    nk = 2 * rs + 1
    one = np.ones(1, np.bool_)
    own = np.empty(L)
    c = np.empty(nk + 5)  # lags -2 .. nk + 2 at c[k + 2]
    nf = 2 * up + 1
    cf = np.empty(nf)
    kw = np.empty((up, 4))  # Keys weights K(a - f), a = -1..2, for f = i / up
    for i in range(up):
        f = i / up
        for a in range(-1, 3):
            kw[i, a + 1] = _keys_weight(abs(f - a))
    for q in range(m):
        _align_windows(full[q:q + 1], one, shifts[q:q + 1], r, own)
        t = out_tmpls[q]
        ee = 0.0
        for j in range(L):
            t[j] = (n_t * tmpl[j] - own[j]) / (n_t - 1)
            ee += t[j] * t[j]
        row = scored[q]
        for kk in range(-2, nk + 3):
            acc = 0.0
            n0 = -kk if kk < 0 else 0
            n1 = M - kk if M - kk < L else L
            for n in range(n0, n1):
                acc += t[n] * row[n + kk]
            c[kk + 2] = acc
        best = 0
        bestv = -1e300
        for k in range(nk):
            if c[k + 2] > bestv:
                bestv = c[k + 2]
                best = k
        for qq in range(nf):
            k0 = best - 1 + qq // up
            fi = qq % up
            acc = 0.0
            for a in range(-1, 3):
                acc += kw[fi, a + 1] * c[k0 + a + 2]
            cf[qq] = acc
        tau, top = _grid_peak(cf, best, up)
        out_shift[q] = tau - rs
        out_amp[q] = top / ee if ee > 0 else 0.0


@jit
def _abs_median_rows(p, out):
    """``out[i] = numpy.median(abs(p[i]))`` for each row of ``p`` (by selection)."""
    n = p.shape[1]
    work = np.empty(n)
    for i in range(p.shape[0]):
        for j in range(n):
            work[j] = abs(p[i, j])
        out[i] = _select_median(work)


def _loo_xcorr_py(scored, full, shifts, tmpl, n_t, r, rs, up, out_tmpls, out_shift, out_amp):
    """Pure-Python reference of :func:`_loo_xcorr`."""
    L = tmpl.size
    for q in range(scored.shape[0]):
        own = np.zeros(L)
        _align_windows_py(full[q:q + 1], np.ones(1, bool), shifts[q:q + 1], r, own)
        out_tmpls[q] = (n_t * tmpl - own) / (n_t - 1)
        _xcorr_shift_py(scored[q:q + 1], out_tmpls[q], rs, up, out_shift[q:q + 1],
                        out_amp[q:q + 1], np.zeros(0))


# --------------------------------------------------------------------------------------
# the drive-locked pass: one phase's template iterations (acoustics.locked)
# --------------------------------------------------------------------------------------
@jit
def _template_onset_k(tmpl, w, ratio, rel):
    """Onset index of a template (``acoustics.locked._template_onset``; ``w`` its window
    in samples): the maximum of the power jump over its first run above ``rel`` x the
    jump's global maximum."""
    n = tmpl.size
    if n - 2 * w <= 0:
        return 0
    e = np.empty(n + 1)
    e[0] = 0.0
    for j in range(n):  # (as numpy.cumsum: in order)
        e[j + 1] = e[j] + tmpl[j] * tmpl[j]
    m = n - 2 * w
    jump = np.empty(m)
    top = -np.inf
    arg = 0
    for q in range(m):
        i = w + q
        jump[q] = (e[i + w] - e[i]) - ratio * (e[i] - e[i - w])
        if jump[q] > top:
            top = jump[q]
            arg = q
    if not top > 0:
        return w + arg
    a = 0
    while a < m and not jump[a] > rel * top:
        a += 1
    b = a
    while b < m and jump[b] > rel * top:
        b += 1
    best = a
    for q in range(a, b):
        if jump[q] > jump[best]:
            best = q
    # the first sample from 2 before that maximum, within the window after it, reaching
    # half the template's largest magnitude there
    lo = max(0, w + best - 2)
    hi = min(n, w + best + w)
    pk = 0.0
    for j in range(lo, hi):
        if abs(tmpl[j]) > pk:
            pk = abs(tmpl[j])
    for j in range(lo, hi):
        if abs(tmpl[j]) >= 0.5 * pk:
            return j
    return w + best


@jit
def _reference_amplitude_k(amp, score, conf, work_s, work_i, work_a):
    """``acoustics.locked._reference_amplitude``: the median amplitude of the better-
    scoring half of the confident windows (0 when none)."""
    m = 0
    for i in range(conf.size):
        if conf[i]:
            work_s[m] = score[i]
            work_i[m] = i
            m += 1
    if m == 0:
        return 0.0
    o = np.argsort(work_s[:m])
    h = max(1, (m + 1) // 2)
    for j in range(h):  # the h largest scores
        work_a[j] = amp[work_i[o[m - 1 - j]]]
    return _select_median(work_a[:h])


@jit
def _matvec_rows(a, v, out):
    """``out = a @ v`` (BLAS), 32 rows at a time (OpenBLAS then stays on this thread)."""
    for s0 in range(0, a.shape[0], 32):
        s1 = min(a.shape[0], s0 + 32)
        out[s0:s1] = np.dot(a[s0:s1], v)


@jit
def _locked_iterations(wins, avail, noise_mid, r, pre, thr_full, min_rel, on_w, on_ratio,
                       on_rel, first_attempt, init_sel, init_shift, tmpl, shift, amp, score, gain,
                       in_tmpl, tmpl_shift):
    """One phase's template and scores in the drive-locked pass (main body of the
    per-phase loop of ``acoustics.locked.detect_locked_impacts``).

    ``wins`` (K, L + 2r) its windows (``avail``: samples inside the trace); the
    template starts as the mean of the complete windows among ``init_sel`` (K, 0/1: all
    of them, or one period class's) -- aligned at ``init_shift`` (K) when that is given
    (size K; size 0: at lag 0) -- then twice the mean of the confident ones aligned by
    their lags.  Each round: noise = 1.4826 x median
    |noise_mid @ tmpl| (the filter's robust spread on noise-only windows), lags and
    amplitudes (:func:`_xcorr_shift_gemm`, 1/4 sample), ``gain`` (the part of the
    template inside the trace), ``score = amp |tmpl|^2 / (noise gain)``; confident:
    score > ``thr_full`` and amplitude > ``min_rel`` x the reference amplitude.  On the
    first attempt the last round is skipped when the template's onset is more than one
    sample off ``pre`` (the phase is re-centred, the round would be discarded).
    Writes ``tmpl`` (L), ``shift``, ``amp``, ``score``, ``gain`` (K), and which windows
    the final template averages (``in_tmpl``, K, 0/1) at which lags (``tmpl_shift``; 0
    for the plain mean of the complete windows), so that a window can be scored
    against the template without its own contribution; returns the noise level and
    the template's onset minus ``pre`` (``on_*``: :func:`_template_onset_k`).
    """
    K = wins.shape[0]
    L = tmpl.size
    M = L + 2 * r
    # the mean of the complete windows (numpy's mean over axis 0: rows added in order)
    nfull = 0
    for j in range(L):
        tmpl[j] = 0.0
    aligned = init_shift.size == K
    for i in range(K):
        use = avail[i] >= M and init_sel[i] != 0
        in_tmpl[i] = 1 if use else 0
        tmpl_shift[i] = init_shift[i] if (use and aligned) else 0.0
        if use and not aligned:
            wr = wins[i, r:r + L]  # (0-based view: no wraparound test)
            if nfull == 0:
                for j in range(L):
                    tmpl[j] = wr[j]
            else:
                for j in range(L):
                    tmpl[j] += wr[j]
        if use:
            nfull += 1
    if aligned and nfull > 0:  # (the same windows, aligned at the lags given)
        _align_windows(wins, in_tmpl != 0, init_shift, r, tmpl)
    else:
        for j in range(L):
            tmpl[j] = tmpl[j] / nfull if nfull > 0 else np.nan
    for i in range(K):
        shift[i] = 0.0
        amp[i] = 0.0
        score[i] = 0.0
        gain[i] = 1.0
    noise = np.nan
    nm = noise_mid.shape[0]
    pn = np.empty(nm)
    cum = np.empty(L + 1)
    conf = np.zeros(K, np.bool_)
    work_s = np.empty(K)
    work_i = np.empty(K, np.int64)
    work_a = np.empty(K)
    new = np.empty(L)
    no_rho = np.zeros(0)
    for it in range(3):
        if it == 2 and first_attempt and abs(_template_onset_k(tmpl, on_w, on_ratio, on_rel)
                                             - pre) > 1:
            break
        ee = np.dot(tmpl, tmpl)
        if nm > 0:
            _matvec_rows(noise_mid, tmpl, pn)
            for q in range(nm):
                pn[q] = abs(pn[q])
            noise = 1.4826 * _select_median(pn)
        else:
            noise = 0.0
        if not (ee > 0 and noise > 0):
            break
        _xcorr_shift_gemm(wins, tmpl, r, 4, shift, amp, no_rho)
        cum[0] = 0.0
        for j in range(L):
            cum[j + 1] = cum[j] + tmpl[j] * tmpl[j]
        for i in range(K):
            c = avail[i] - r
            c = 0 if c < 0 else (L if c > L else c)
            g = cum[c] if cum[c] > 1e-30 * ee else 1e-30 * ee
            gain[i] = math.sqrt(g / ee)
            score[i] = amp[i] * ee / (noise * gain[i])
            conf[i] = score[i] > thr_full
        a_ref = _reference_amplitude_k(amp, score, conf, work_s, work_i, work_a)
        n_conf = 0
        for i in range(K):
            conf[i] = conf[i] and amp[i] > min_rel * a_ref
            n_conf += 1 if conf[i] else 0
        if n_conf < 3 or it == 2:
            break
        _align_windows(wins, conf, shift, r, new)
        for j in range(L):
            tmpl[j] = new[j]
        for i in range(K):
            in_tmpl[i] = 1 if conf[i] else 0
            tmpl_shift[i] = shift[i]
    return noise, _template_onset_k(tmpl, on_w, on_ratio, on_rel) - pre


@jit
def _occupied_posterior_k(s, g, mu0, sd0, iterations, pi_max, out):
    """``acoustics.locked._occupied_posterior`` (two-component mixture fitted by EM) into
    ``out``; the sums in order (numpy's are pairwise: equal to rounding)."""
    n = s.size
    if sd0 < 1e-6:
        sd0 = 1e-6
    work = np.empty(n)
    for i in range(n):
        work[i] = s[i] / g[i]
    mu1 = _select_median(work) if n > 0 else np.nan
    sd1 = 1.0
    pi = 0.9
    e0 = np.empty(n)
    for i in range(n):
        z = (s[i] - mu0) / sd0
        e0[i] = math.exp(-0.5 * (z * z)) / sd0
    w = work
    for _ in range(iterations):
        ws = 0.0
        for i in range(n):
            z = (s[i] - g[i] * mu1) / sd1
            l1 = pi * (math.exp(-0.5 * (z * z)) / sd1)
            l0 = (1 - pi) * e0[i]
            w[i] = l1 / max(l0 + l1, 1e-300)
            ws += w[i]
        if ws < 1:
            break
        o_pi, o_mu, o_sd = pi, mu1, sd1
        pi = min(pi_max, max(0.01, ws / n))
        a = 0.0
        b = 0.0
        for i in range(n):
            a += w[i] * s[i] * g[i]
            b += w[i] * g[i] * g[i]
        mu1 = a / b
        q = 0.0
        for i in range(n):
            d = s[i] - g[i] * mu1
            q += w[i] * (d * d)
        sd1 = max(0.5, math.sqrt(q / ws))
        if max(abs(o_pi - pi), max(abs(o_mu - mu1), abs(o_sd - sd1))) < 1e-12:
            break
    for i in range(n):
        z0 = (s[i] - mu0) / sd0
        z1 = (s[i] - g[i] * mu1) / sd1
        l0 = (1 - pi) * (math.exp(-0.5 * (z0 * z0)) / sd0)
        l1 = pi * (math.exp(-0.5 * (z1 * z1)) / sd1)
        out[i] = l1 / max(l0 + l1, 1e-300)


# --------------------------------------------------------------------------------------
# the template's strike time: residuals of the mode model (flight_times.template_impact_time)
# --------------------------------------------------------------------------------------
@jit
def _strike_rss(template, f_m, fs, up, lead, fit_pre, fit_post, decay_s, mic_sos, band_sos,
                n0_lo, n0_hi, out_tc, out_rs):
    """Residual of the best mode fit for each strike time on the grid (main body of
    ``template_impact_time``).

    For each fine offset p (p / ``up`` sample) the basis is the response of every mode
    ``f_m`` (``exp(-t/decay) sin(2 pi f t)`` from the strike on) at ``up x fs``, through
    ``mic_sos`` (at that rate, from rest), taken every ``up``-th sample, through
    ``band_sos`` (from rest), samples ``lead .. lead + fit_pre + fit_post``, and a
    constant; for each strike sample ``n0`` in ``[n0_lo, n0_hi)`` whose fit stretch
    ``template[n0 - fit_pre : n0 + fit_post + 1]`` lies inside the template, the
    residual of the least-squares fit (pseudo-inverse of the basis's Gram matrix).
    Writes ``out_tc`` (n0 + p / up) and ``out_rs``; returns how many.
    """
    M = f_m.size
    nb = fit_pre + fit_post + 8
    J = up * (lead + nb)
    nfit = fit_pre + fit_post + 1
    fs_u = fs * up
    nq = M + 1
    basis = np.empty((up, nfit, nq))
    h = np.empty(J)
    d = np.empty(lead + nb)
    for p in range(up):
        for m in range(M):
            w = 2 * np.pi * f_m[m]
            for j in range(J):
                tau = (j - (lead + fit_pre) * up - p) / fs_u
                if tau >= 0:
                    h[j] = math.exp(-tau / decay_s) * math.sin(w * tau)
                else:
                    h[j] = 0.0
            z = np.zeros((mic_sos.shape[0], 2))
            _sosfilt_inplace(mic_sos, h, z, h)
            for q in range(lead + nb):
                d[q] = h[q * up]
            z = np.zeros((band_sos.shape[0], 2))
            _sosfilt_inplace(band_sos, d, z, d)
            for n in range(nfit):
                basis[p, n, m] = d[lead + n]
        for n in range(nfit):
            basis[p, n, M] = 1.0
    gram_inv = np.empty((up, nq, nq))
    g = np.empty((nq, nq))
    for p in range(up):
        for i in range(nq):
            for k in range(nq):
                acc = 0.0
                for n in range(nfit):
                    acc += basis[p, n, i] * basis[p, n, k]
                g[i, k] = acc
        gram_inv[p] = np.linalg.pinv(g)
    cnt = 0
    bty = np.empty(nq)
    for n0 in range(n0_lo, n0_hi):
        a = n0 - fit_pre
        if a < 0 or a + nfit > template.size:
            continue
        yy = 0.0
        for n in range(nfit):
            yy += template[a + n] * template[a + n]
        for p in range(up):
            for i in range(nq):
                acc = 0.0
                for n in range(nfit):
                    acc += basis[p, n, i] * template[a + n]
                bty[i] = acc
            cb = 0.0
            for i in range(nq):
                c = 0.0
                for k in range(nq):
                    c += gram_inv[p, i, k] * bty[k]
                cb += c * bty[i]
            out_tc[cnt] = n0 + p / up
            out_rs[cnt] = yy - cb
            cnt += 1
    return cnt


# --------------------------------------------------------------------------------------
# drive reference: least-squares sums of a sinusoid fit
# --------------------------------------------------------------------------------------
@jit
def _sinusoid_sums(d, c0, s0, cw, sw, out):
    """Normal-equation sums for ``d ~ a sin + b cos + c`` over one block.

    ``(c0, s0)`` are cos and sin of the phase at the first sample, ``(cw, sw)`` of
    the phase step; the phase advances by rotation (no per-sample trig).  ``out``
    (9,) receives sums of ss, cc, sc, s, c, 1, d s, d c, d.  Main body of
    ``fit_reference_phase``.
    """
    for q in range(9):
        out[q] = 0.0
    c = c0
    s = s0
    for i in range(d.size):
        v = d[i]
        out[0] += s * s
        out[1] += c * c
        out[2] += s * c
        out[3] += s
        out[4] += c
        out[5] += 1.0
        out[6] += v * s
        out[7] += v * c
        out[8] += v
        c, s = c * cw - s * sw, s * cw + c * sw
        if (i & 1023) == 1023:
            g = 1.0 / math.sqrt(c * c + s * s)
            c *= g
            s *= g


def _sinusoid_sums_py(d, c0, s0, cw, sw, out):
    """Pure-Python reference of :func:`_sinusoid_sums` (direct trigonometry)."""
    ph = math.atan2(s0, c0) + math.atan2(sw, cw) * np.arange(d.size)
    s, c = np.sin(ph), np.cos(ph)
    out[:] = [s @ s, c @ c, s @ c, s.sum(), c.sum(), d.size, d @ s, d @ c, d.sum()]


@jit
def _ncc_lag(wins, tmpl, r, out):
    """Integer lag in ``[0, 2r]`` of the largest normalised cross-correlation.

    ``c(k) / sqrt(sum_n wins[i, n + k]**2)`` with ``c(k) = sum_n tmpl[n] wins[i, n + k]``:
    unlike the plain correlation it penalises signal where the template is silent,
    so a template that starts with silence finds where the click *starts*.
    Writes the lag minus ``r`` into ``out``.  Main body of the cycle-slip search in
    ``refine_impact_times``.
    """
    L = tmpl.size
    nk = 2 * r + 1
    cs = np.empty(nk)
    for i in range(wins.shape[0]):
        row = wins[i]
        for k in range(nk):  # all lags side by side (each summed in the order of n)
            cs[k] = 0.0
        for n in range(L):
            tn = tmpl[n]
            for k in range(nk):
                cs[k] += tn * row[n + k]
        ss = 0.0
        for n in range(L):
            ss += row[n] * row[n]
        best = 0
        bestv = -1e300
        for k in range(nk):
            if k > 0:
                ss += row[k + L - 1] * row[k + L - 1] - row[k - 1] * row[k - 1]
            c = cs[k]
            v = c / math.sqrt(ss) if ss > 1e-300 else -1e300
            if v > bestv:
                bestv = v
                best = k
        out[i] = best - r


def _ncc_lag_py(wins, tmpl, r, out):
    """Pure-Python reference of :func:`_ncc_lag`."""
    L = tmpl.size
    for i, row in enumerate(wins):
        v = [tmpl @ row[k:k + L] / np.sqrt(max(row[k:k + L] @ row[k:k + L], 1e-300))
             for k in range(2 * r + 1)]
        out[i] = int(np.argmax(v)) - r


@jit
def _runs_in(stat, i0, i1, thr, min_gap, out_idx, k, last_end):
    """:func:`_pick_runs` over ``stat[i0:i1]``, continuing from ``k`` picks and the last
    run's end ``last_end``; returns both updated."""
    i = i0
    while i < i1:
        if stat[i] > thr:
            j = i
            best = i
            while j < i1 and stat[j] > thr:
                if stat[j] > stat[best]:
                    best = j
                j += 1
            if k > 0 and i - last_end <= min_gap:
                if stat[best] > stat[out_idx[k - 1]]:
                    out_idx[k - 1] = best
            else:
                if k < out_idx.size:
                    out_idx[k] = best
                    k += 1
            last_end = j
            i = j
        else:
            i += 1
    return k, last_end


@jit
def _pick_runs2(stat, thr_a, thr_b, min_gap, out_a, out_b):
    """:func:`_pick_runs` at ``thr_a`` into ``out_a`` and at ``thr_b`` into ``out_b``, in one
    sweep; returns both counts.  The sweep skips to the next sample above the lower
    threshold (8 samples tested at a time, vectorised); the runs of either threshold lie
    inside the stretches above it, which go to :func:`_runs_in`."""
    n = stat.size
    lo = min(thr_a, thr_b)
    ka = 0
    kb = 0
    la = -min_gap - 1
    lb = -min_gap - 1
    i = 0
    while i < n:
        while i + 8 <= n:
            hit = False
            for q in range(8):
                hit |= stat[i + q] > lo
            if hit:
                break
            i += 8
        while i < n and not stat[i] > lo:
            i += 1
        if i >= n:
            break
        j = i
        while j < n and stat[j] > lo:
            j += 1
        ka, la = _runs_in(stat, i, j, thr_a, min_gap, out_a, ka, la)
        kb, lb = _runs_in(stat, i, j, thr_b, min_gap, out_b, kb, lb)
        i = j
    return ka, kb


@jit
def _detect_pass(sos, x, zi, w, ratio, noise_var, thr, thr_weak, min_gap, out_y, out_s,
                 out_cand, out_weak):
    """Conditioning, jump statistic and candidate picking of ``x``.

    Equivalent to :func:`_sosfilt` into ``out_y``, :func:`_jump_difference` into
    ``out_s`` (both in four lanes: :func:`_sosfilt_fast`, :func:`_jump_lanes`; equal
    to rounding) and :func:`_pick_runs` at ``thr`` into ``out_cand`` and at
    ``thr_weak`` into ``out_weak`` (one sweep); returns the two counts.  Main body of
    ``detect_onsets_block``.
    """
    n = x.size
    z = zi.copy()
    # the band-pass (four lanes: the recursion is latency-bound), the statistic (four
    # lanes: its running sums are latency-bound too), then the pickers in one sweep
    _sosfilt_fast(sos, x, z, out_y)
    _jump_lanes(out_y, w, ratio, noise_var, out_s)
    # the run pickers of both thresholds in one sweep (between runs a block of 8 samples
    # is skipped when none of them is above the lower threshold)
    return _pick_runs2(out_s, thr, thr_weak, min_gap, out_cand, out_weak)


@jit
def _jump_init(y, lo, w):
    """Running sums of the jump statistic at sample ``lo``: ``sum y[lo:lo+w]**2`` and
    ``sum y[lo-w:lo]**2`` (clipped to the array)."""
    n = y.size
    sf = 0.0
    for i in range(lo, min(n, lo + w)):
        sf += y[i] * y[i]
    sb = 0.0
    for i in range(max(0, lo - w), lo):
        sb += y[i] * y[i]
    return sf, sb


@jit
def _jump_step(j, n, w, inv_w, ratio, noise_var, yj, y_in, y_out, sf, sb):
    """``P_f - ratio P_b`` at sample j (``noise_var`` where a window leaves the array)
    and the running sums slid to j + 1 (as :func:`_jump_difference`, the means as
    products with ``inv_w = 1 / w``: divisions would bound the loop); ``yj = y[j]``,
    ``y_in = y[j + w]``, ``y_out = y[j - w]`` (any value where outside).  Scalars only:
    an array argument would be reference-counted at every call."""
    pf = sf * inv_w if j + w <= n else noise_var
    pb = sb * inv_w if j - w >= 0 else noise_var
    val = pf - ratio * pb
    sf -= yj * yj
    if j + w < n:
        sf += y_in * y_in
    sb += yj * yj
    if j - w >= 0:
        sb -= y_out * y_out
    return val, sf, sb


@jit
def _jump_lanes(y, w, ratio, noise_var, out):
    """:func:`_jump_difference` in four interleaved lanes (quarters of ``y``, each with
    its running sums started afresh: equal to the serial sums to rounding)."""
    n = y.size
    inv_w = 1.0 / w
    if n < 64 * w or n < 4096:
        sf, sb = _jump_init(y, 0, w)
        for j in range(n):
            yi = y[j + w] if j + w < n else 0.0
            yo = y[j - w] if j - w >= 0 else 0.0
            out[j], sf, sb = _jump_step(j, n, w, inv_w, ratio, noise_var, y[j], yi, yo, sf, sb)
        return
    seg = (n + 3) // 4
    l1, l2, l3 = seg, 2 * seg, 3 * seg
    f0, b0 = _jump_init(y, 0, w)
    f1, b1 = _jump_init(y, l1, w)
    f2, b2 = _jump_init(y, l2, w)
    f3, b3 = _jump_init(y, l3, w)
    last = n - l3
    # (each lane through 0-based views: indices like j - w would carry numba's
    # negative-index wraparound test into the loop)
    y0p = y[w:]
    y1, y1p, y1m, o1 = y[l1:], y[l1 + w:], y[l1 - w:], out[l1:]
    y2, y2p, y2m, o2 = y[l2:], y[l2 + w:], y[l2 - w:], out[l2:]
    y3, y3p, y3m, o3 = y[l3:], y[l3 + w:], y[l3 - w:], out[l3:]
    n3p = y3p.size
    for t in range(seg):
        # lanes 1-3 start >= 64 w into the array and end >= w before its end (but the last)
        yo = y[t - w] if t >= w else 0.0
        out[t], f0, b0 = _jump_step(t, n, w, inv_w, ratio, noise_var, y[t], y0p[t], yo, f0, b0)
        o1[t], f1, b1 = _jump_step(l1 + t, n, w, inv_w, ratio, noise_var, y1[t], y1p[t], y1m[t],
                                   f1, b1)
        o2[t], f2, b2 = _jump_step(l2 + t, n, w, inv_w, ratio, noise_var, y2[t], y2p[t], y2m[t],
                                   f2, b2)
        if t < last:
            yi = y3p[t] if t < n3p else 0.0
            o3[t], f3, b3 = _jump_step(l3 + t, n, w, inv_w, ratio, noise_var, y3[t], yi, y3m[t],
                                       f3, b3)


def _detect_pass_py(sos, x, zi, w, ratio, noise_var, thr, thr_weak, min_gap, out_y, out_s,
                    out_cand, out_weak):
    """Pure-Python reference of :func:`_detect_pass`: the three references in turn."""
    _sosfilt_py(sos, x, zi, out_y)
    _jump_difference_py(out_y, w, ratio, noise_var, out_s)
    return (_pick_runs_py(out_s, thr, min_gap, out_cand),
            _pick_runs_py(out_s, thr_weak, min_gap, out_weak))


# --------------------------------------------------------------------------------------
# conditioned windows: gather, remove the run-in's mean, band-pass, in one loop
# --------------------------------------------------------------------------------------
@jit
def _condition_windows(block, offs, lead, sos, out):
    """Conditioned windows of ``block``: the main body of ``conditioned_windows``.

    Window i covers ``block[offs[i] - lead : offs[i] + L]`` (``L = out.shape[1]``;
    indices below 0 repeat ``block[0]``, the trace's first sample); the mean of its
    first ``lead`` samples is removed, it is filtered by ``sos`` (transposed direct
    form II, zero initial state, as ``scipy.signal.sosfilt``) and its last ``L``
    samples go to ``out[i]`` (the first ``lead`` are the filter's run-in).
    """
    n_sec = sos.shape[0]
    L = out.shape[1]
    z = np.zeros((n_sec, 2))
    i_first = 0
    if n_sec == 2:
        # four windows side by side (independent recursions: the filter is latency-bound)
        i_first = _condition_windows4(block, offs, lead, sos, out)
    elif n_sec == 1:
        i_first = _condition_windows4_1(block, offs, lead, sos, out)  # (a high-pass)
    for i in range(i_first, offs.size):
        a = offs[i] - lead
        m = 0.0
        for j in range(lead):
            p = a + j
            m += block[p if p > 0 else 0]
        m = m / lead if lead > 0 else 0.0
        for s_ in range(n_sec):
            z[s_, 0] = 0.0
            z[s_, 1] = 0.0
        for j in range(lead + L):
            p = a + j
            v = block[p if p > 0 else 0] - m
            for s_ in range(n_sec):
                y = sos[s_, 0] * v + z[s_, 0]
                z[s_, 0] = sos[s_, 1] * v - sos[s_, 4] * y + z[s_, 1]
                z[s_, 1] = sos[s_, 2] * v - sos[s_, 5] * y
                v = y
            if j >= lead:
                out[i, j - lead] = v


@jit
def _window_mean(block, a, lead):
    m = 0.0
    for j in range(lead):
        p = a + j
        m += block[p if p > 0 else 0]
    return m / lead if lead > 0 else 0.0


@jit
def _condition_windows4(block, offs, lead, sos, out):
    """The windows of :func:`_condition_windows` in groups of four, filtered side by
    side (two-section cascade); returns the index of the first window left over."""
    L = out.shape[1]
    b00, b01, b02, a01, a02 = sos[0, 0], sos[0, 1], sos[0, 2], sos[0, 4], sos[0, 5]
    b10, b11, b12, a11, a12 = sos[1, 0], sos[1, 1], sos[1, 2], sos[1, 4], sos[1, 5]
    n4 = (offs.size // 4) * 4
    for g in range(0, n4, 4):
        pa, pb, pc, pd = offs[g] - lead, offs[g + 1] - lead, offs[g + 2] - lead, offs[g + 3] - lead
        ma = _window_mean(block, pa, lead)
        mb = _window_mean(block, pb, lead)
        mc = _window_mean(block, pc, lead)
        md = _window_mean(block, pd, lead)
        A0 = A1 = A2 = A3 = 0.0
        B0 = B1 = B2 = B3 = 0.0
        C0 = C1 = C2 = C3 = 0.0
        D0 = D1 = D2 = D3 = 0.0
        for j in range(lead + L):
            qa, qb, qc, qd = pa + j, pb + j, pc + j, pd + j
            ua, A0, A1, A2, A3 = _biquad2(block[qa if qa > 0 else 0] - ma, b00, b01, b02, a01,
                                          a02, b10, b11, b12, a11, a12, A0, A1, A2, A3)
            ub, B0, B1, B2, B3 = _biquad2(block[qb if qb > 0 else 0] - mb, b00, b01, b02, a01,
                                          a02, b10, b11, b12, a11, a12, B0, B1, B2, B3)
            uc, C0, C1, C2, C3 = _biquad2(block[qc if qc > 0 else 0] - mc, b00, b01, b02, a01,
                                          a02, b10, b11, b12, a11, a12, C0, C1, C2, C3)
            ud, D0, D1, D2, D3 = _biquad2(block[qd if qd > 0 else 0] - md, b00, b01, b02, a01,
                                          a02, b10, b11, b12, a11, a12, D0, D1, D2, D3)
            if j >= lead:
                out[g, j - lead] = ua
                out[g + 1, j - lead] = ub
                out[g + 2, j - lead] = uc
                out[g + 3, j - lead] = ud
    return n4


@jit
def _condition_windows4_1(block, offs, lead, sos, out):
    """:func:`_condition_windows4` for one section (a high-pass)."""
    L = out.shape[1]
    b0, b1, b2, a1, a2 = sos[0, 0], sos[0, 1], sos[0, 2], sos[0, 4], sos[0, 5]
    n4 = (offs.size // 4) * 4
    for g in range(0, n4, 4):
        pa, pb, pc, pd = offs[g] - lead, offs[g + 1] - lead, offs[g + 2] - lead, offs[g + 3] - lead
        ma = _window_mean(block, pa, lead)
        mb = _window_mean(block, pb, lead)
        mc = _window_mean(block, pc, lead)
        md = _window_mean(block, pd, lead)
        A0 = A1 = B0 = B1 = C0 = C1 = D0 = D1 = 0.0
        for j in range(lead + L):
            qa, qb, qc, qd = pa + j, pb + j, pc + j, pd + j
            ua, A0, A1 = _biquad1(block[qa if qa > 0 else 0] - ma, b0, b1, b2, a1, a2, A0, A1)
            ub, B0, B1 = _biquad1(block[qb if qb > 0 else 0] - mb, b0, b1, b2, a1, a2, B0, B1)
            uc, C0, C1 = _biquad1(block[qc if qc > 0 else 0] - mc, b0, b1, b2, a1, a2, C0, C1)
            ud, D0, D1 = _biquad1(block[qd if qd > 0 else 0] - md, b0, b1, b2, a1, a2, D0, D1)
            if j >= lead:
                out[g, j - lead] = ua
                out[g + 1, j - lead] = ub
                out[g + 2, j - lead] = uc
                out[g + 3, j - lead] = ud
    return n4


def _condition_windows_py(block, offs, lead, sos, out):
    """Pure-Python reference of :func:`_condition_windows` (numpy gather, scipy filter)."""
    from scipy.signal import sosfilt
    L = out.shape[1]
    pos = np.maximum(offs[:, None] - lead + np.arange(lead + L)[None, :], 0)
    raw = block[pos].astype(np.float64)
    if lead > 0:
        raw -= raw[:, :lead].mean(axis=1, keepdims=True)
    out[:] = sosfilt(sos, raw, axis=1)[:, lead:]


# --------------------------------------------------------------------------------------
# WAV decoding of one channel
# --------------------------------------------------------------------------------------
@jit
def _decode_u8_channel(raw, nch, ch, step, out):
    """Unsigned 8-bit PCM frames ``raw`` (flat, ``nch`` bytes per frame) to float64 full
    scale, channel ``ch`` of every ``step``-th frame: ``(b - 128) / 128``."""
    for i in range(out.size):
        out[i] = (raw[(i * step) * nch + ch] - 128.0) * (1.0 / 128.0)


@jit
def _decode_i16_channel(raw, nch, ch, step, out):
    """Signed little-endian 16-bit PCM frames ``raw`` (flat bytes) to float64 full scale,
    channel ``ch`` of every ``step``-th frame."""
    for i in range(out.size):
        j = 2 * ((i * step) * nch + ch)
        v = raw[j] | (raw[j + 1] << 8)
        if v >= 32768:
            v -= 65536
        out[i] = v * (1.0 / 32768.0)


@jit
def _rails_mask(x, hi, lo, out):
    """``out[i] = x[i] >= hi or x[i] <= lo`` (uint8): samples at the recorder's rails."""
    for i in range(x.size):
        v = x[i]
        out[i] = 1 if (v >= hi or v <= lo) else 0


@jit
def _rails_mask_near(x, hi, lo, cand, before, after, out):
    """:func:`_rails_mask` only within ``[c - before, c + after]`` of each candidate c
    (``out`` zero elsewhere, as given): the samples the per-click kernel reads."""
    n = x.size
    done = 0  # (candidates sorted: the ranges are filled left to right, once)
    for j in range(cand.size):
        a = cand[j] - before
        b = cand[j] + after + 1
        if a < done:
            a = done
        if b > n:
            b = n
        for i in range(a, b):
            v = x[i]
            out[i] = 1 if (v >= hi or v <= lo) else 0
        if b > done:
            done = b


# --------------------------------------------------------------------------------------
# training: noise and click spectra of the segments, robust scales
# --------------------------------------------------------------------------------------
@jit
def _select_median(v):
    """Median of ``v`` (overwritten: partially reordered), as ``numpy.median``: the
    middle value, or the mean ``(a + b) / 2`` of the two middle values of an even
    count.  Quickselect with branch-free partitions (the branches of a classic
    partition mispredict on every other element): elements below the pivot to the
    front, then those equal to it; short ranges by insertion."""
    n = v.size
    k = n // 2
    lo = 0
    hi = n  # v[:lo] <= v[lo:hi] <= v[hi:]
    # (each range through a 0-based view: indices from lo would carry numba's
    # negative-index wraparound test into the loops)
    while hi - lo > 16:
        w = v[lo:hi]
        m = hi - lo
        a, b, c = w[0], w[m // 2], w[m - 1]
        piv = max(min(a, b), min(max(a, b), c))
        st = 0
        for i in range(m):
            x = w[i]
            w[i] = w[st]
            w[st] = x
            st += 1 if x < piv else 0
        st2 = st
        for i in range(st, m):
            x = w[i]
            w[i] = w[st2]
            w[st2] = x
            st2 += 1 if x <= piv else 0
        st += lo
        st2 += lo
        if k < st:
            hi = st
        elif k < st2:  # v[k] is the pivot
            lo = k
            hi = k + 1
            break
        else:
            lo = st2
    w = v[lo:hi]
    for i in range(1, hi - lo):
        x = w[i]
        j = i - 1
        while j >= 0 and w[j] > x:
            w[j + 1] = w[j]
            j -= 1
        w[j + 1] = x
    if n % 2 == 1:
        return v[k]
    m = v[0]  # the k smallest are v[:k]: the lower middle value is their maximum
    for i in range(1, k):
        if v[i] > m:
            m = v[i]
    return (m + v[k]) / 2.0


@jit
def _median_of(x, work):
    """``numpy.median(x)`` of a 1-D array, through the work array ``work`` (x.size)."""
    for i in range(x.size):
        work[i] = x[i]
    return _select_median(work)


@jit
def _median_abs_dev(x, med, work):
    """``numpy.median(numpy.abs(x - med))`` through ``work`` (x.size)."""
    for i in range(x.size):
        work[i] = abs(x[i] - med)
    return _select_median(work)


@jit
def _segment_spectra(per, out_median, out_mean, work):
    """Per frequency bin of the segments' periodograms ``per`` (m, nf): the median
    (as ``numpy.median``) and the mean over the segments (summed in segment order, as
    numpy's reduction along the first axis).  ``work`` (m,) is scratch.  Main body of
    ``detection_band``."""
    m, nf = per.shape
    for j in range(nf):
        s = 0.0
        for i in range(m):
            p = per[i, j]
            work[i] = p
            s += p
        out_mean[j] = s / m
        out_median[j] = _select_median(work)


def _segment_spectra_py(per, out_median, out_mean, work=None):
    """Pure-Python reference of :func:`_segment_spectra`."""
    out_median[:] = np.median(per, axis=0)
    out_mean[:] = per.mean(axis=0)
