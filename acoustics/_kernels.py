"""Numba kernels of :mod:`acoustics` (private).

Each kernel is the jitted main body of one step of a public function, takes only
arrays, scalars and a preallocated ``out`` buffer, and never validates, draws
random numbers, logs or does I/O.  Each has a pure-Python reference beside it
(``*_py``), selected with ``engine='python'``; the tests check that both agree.
"""
from __future__ import annotations

import math

import numpy as np

from common.jit import jit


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
    returns the count (main body of candidate picking in ``detect_onsets``).
    """
    n = stat.size
    k = 0
    i = 0
    last_end = -min_gap - 1
    while i < n:
        if stat[i] > thr:
            j = i
            best = i
            while j < n and stat[j] > thr:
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
def _solve_small(a, b, m):
    """Solve the m x m system ``a x = b`` in place by Gaussian elimination with pivoting.

    Returns False when singular.  ``a`` (m, m) and ``b`` (m,) are overwritten; the
    solution ends up in ``b``.
    """
    for c in range(m):
        p = c
        for r in range(c + 1, m):
            if abs(a[r, c]) > abs(a[p, c]):
                p = r
        if abs(a[p, c]) < 1e-300:
            return False
        if p != c:
            for j in range(m):
                t = a[c, j]
                a[c, j] = a[p, j]
                a[p, j] = t
            t = b[c]
            b[c] = b[p]
            b[p] = t
        for r in range(c + 1, m):
            f = a[r, c] / a[c, c]
            for j in range(c, m):
                a[r, j] -= f * a[c, j]
            b[r] -= f * b[c]
    for c in range(m - 1, -1, -1):
        s = b[c]
        for j in range(c + 1, m):
            s -= a[c, j] * b[j]
        b[c] = s / a[c, c]
    return True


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
    if not _solve_small(a, b, m):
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

    ``out[i]`` is the signal at ``t0 + i dt``.  Click k starts at ``onsets[k]`` with
    amplitude ``amps[k]`` and a half-sine contact force of duration ``tcs[k]``;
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
            i0 = int(math.floor((onsets[k] - t0) / dt)) + 1
            if i0 < 0:
                i0 = 0
            i1 = int(math.floor((onsets[k] + ring_decays * mode_d[m] - t0) / dt)) + 1
            if i1 > n:
                i1 = n
            # after the contact: Im(C exp(lam tau)), C fixed
            c_after = (beta + np.exp(-lam * tc) * (-lam * math.sin(beta * tc)
                                                   - beta * math.cos(beta * tc))) / den
            for i in range(i0, i1):
                tau = t0 + i * dt - onsets[k]
                if tau <= 0.0:
                    continue
                if tau < tc:
                    c = (beta + np.exp(-lam * tau) * (-lam * math.sin(beta * tau)
                                                      - beta * math.cos(beta * tau))) / den
                else:
                    c = c_after
                e = np.exp(lam * tau) * c
                out[i] += w * e.imag * (beta / 2.0)
