"""Numba kernels of :mod:`beadcol.acoustics` (private).

Each kernel is the jitted main body of one step of a public function: it takes
arrays, scalars and a preallocated ``out`` buffer, and never validates, draws random
numbers, logs or does I/O.  Beside each is its pure-Python reference (``*_py``),
selected with ``engine='python'``; ``tests/acoustics/test_kernels.py`` checks that the
two agree.  :func:`kernels` returns the set for an engine name.
"""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from beadcol.common.jit import jit

ENGINES = ("auto", "numba", "python")


def _sos_py(sos, v, z):
    """One sample ``v`` through the cascade of second-order sections ``sos`` (shape (m, 6),
    scipy's layout, transposed direct form II), in Python; the state ``z`` (m, 2) is
    updated in place.  Returns the output sample.  (The references' step; the tests check
    the filters against scipy's ``sosfilt``, which is the independent reference.)"""
    for s in range(sos.shape[0]):
        y = sos[s, 0] * v + z[s, 0]
        z[s, 0] = sos[s, 1] * v - sos[s, 4] * y + z[s, 1]
        z[s, 1] = sos[s, 2] * v - sos[s, 5] * y
        v = y
    return v


MAX_SECTIONS = 3
"""Sections the kernels' filters take (``condition.butterworth_sos`` makes at most 3)."""


@jit
def _cascade(sos):
    """The coefficients of up to three sections as one tuple (b0, b1, b2, a1, a2 each),
    missing sections passing the signal through unchanged: the filters' state then
    lives in registers (:func:`_cascade_step`), not in an array."""
    if sos.shape[0] > 3:
        raise ValueError("at most 3 second-order sections")
    c = np.zeros((3, 5))
    for s in range(3):
        if s < sos.shape[0]:
            c[s, 0], c[s, 1], c[s, 2] = sos[s, 0], sos[s, 1], sos[s, 2]
            c[s, 3], c[s, 4] = sos[s, 4], sos[s, 5]
        else:
            c[s, 0] = 1.0
    return (c[0, 0], c[0, 1], c[0, 2], c[0, 3], c[0, 4], c[1, 0], c[1, 1], c[1, 2], c[1, 3],
            c[1, 4], c[2, 0], c[2, 1], c[2, 2], c[2, 3], c[2, 4])


_REST = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
"""The state of three sections at rest."""


@jit
def _cascade_step(c, z, v, m):
    """One sample ``v`` through the first ``m`` (1 to 3) sections ``c`` (:func:`_cascade`)
    in state ``z`` (6 floats): ``(output, new state)`` -- the same arithmetic, in the same
    order, as :func:`_sos_py`.  The sections past ``m`` are pass-throughs, skipped (run,
    they would change no bit: ``1 v + 0``); their state stays at rest."""
    y = c[0] * v + z[0]
    z0 = c[1] * v - c[3] * y + z[1]
    z1 = c[2] * v - c[4] * y
    z2, z3, z4, z5 = z[2], z[3], z[4], z[5]
    if m > 1:
        v = y
        y = c[5] * v + z[2]
        z2 = c[6] * v - c[8] * y + z[3]
        z3 = c[7] * v - c[9] * y
        if m > 2:
            v = y
            y = c[10] * v + z[4]
            z4 = c[11] * v - c[13] * y + z[5]
            z5 = c[12] * v - c[14] * y
    return y, (z0, z1, z2, z3, z4, z5)


# --------------------------------------------------------------------------------------
# the detection band: causal second-order sections, energy per block
# --------------------------------------------------------------------------------------
@jit
def _band_energy(sos, x, offset, lead, block, y_out, out):
    """The band-passed trace and its block energies (main body of
    ``detect.detect_events``; the impulse response of ``condition.noise_statistics``).

    ``y_out`` = the cascade of second-order sections ``sos`` (shape (m, 6), scipy's
    layout, transposed direct form II) applied to ``x - offset``, its state settled
    on the first ``lead`` samples played backwards (a mirror image joins the trace
    without a step, so the filter starts without a start-up transient; with ``lead = 0``
    and ``offset = 0`` it is scipy's ``sosfilt`` from rest, and ``block = 1`` the
    squares); ``out[j] = sum(y_out[j*block:(j+1)*block]**2)`` for ``j < out.size``
    (``y_out.size == out.size * block``).
    """
    c = _cascade(sos)
    m = sos.shape[0]
    z = _REST
    for i in range(lead, 0, -1):
        v, z = _cascade_step(c, z, x[i] - offset, m)
    for j in range(out.size):
        acc = 0.0
        for i in range(j * block, (j + 1) * block):
            v, z = _cascade_step(c, z, x[i] - offset, m)
            y_out[i] = v
            acc += v * v
        out[j] = acc


def _band_energy_py(sos, x, offset, lead, block, y_out, out):
    z = np.zeros((sos.shape[0], 2))
    for i in range(lead, 0, -1):
        _sos_py(sos, x[i] - offset, z)
    for i in range(y_out.size):
        y_out[i] = _sos_py(sos, x[i] - offset, z)
    out[:] = (y_out ** 2).reshape(out.size, block).sum(axis=1)


# --------------------------------------------------------------------------------------
# the detection threshold: window energies, the local floor, runs above the threshold
# --------------------------------------------------------------------------------------
@jit
def _interp_ramp(xp, fp, out):
    """``out[i] = numpy.interp(i, xp, fp)`` for ``i = 0 .. out.size - 1`` (``xp``
    increasing, at least two points): numpy's arithmetic (slopes computed first, the
    value at an exact knot taken as it is), the knots walked in order."""
    n_p = xp.size
    slopes = np.empty(n_p - 1)
    for i in range(n_p - 1):
        slopes[i] = (fp[i + 1] - fp[i]) / (xp[i + 1] - xp[i])
    n = out.size
    i = 0
    while i < n and i < xp[0]:
        out[i] = fp[0]
        i += 1
    for j in range(n_p - 1):  # the samples in [xp[j], xp[j + 1])
        sl, x0, f0, x1 = slopes[j], xp[j], fp[j], xp[j + 1]
        while i < n and i < x1:
            x = float(i)
            out[i] = f0 if x == x0 else sl * (x - x0) + f0
            i += 1
    while i < n:
        out[i] = fp[n_p - 1]
        i += 1


@jit
def _window_sums(e, w, s):
    """``s[j] = e[j] + ... + e[j+w-1]``, the last blocks summing what is left (main body
    of the window energies in ``detect.detect_events``): differences of the running
    sum ``c[j] = e[0] + ... + e[j-1]`` taken in index order, as ``numpy.cumsum``."""
    n = e.size
    c = np.empty(n + 1)
    c[0] = 0.0
    for j in range(n):
        c[j + 1] = c[j] + e[j]
    for j in range(n):
        s[j] = c[min(j + w, n)] - c[j]


def _window_sums_py(e, w, s):
    c = np.concatenate([[0.0], np.cumsum(e)])
    j = np.arange(e.size)
    s[:] = c[np.minimum(j + w, e.size)] - c[j]


@jit
def _threshold_runs(s, seg_mu, size, w, r_t, jump, mu, start, end, peak):
    """The local floor and the runs above the detection threshold (main body of
    ``detect.detect_events``); returns the number of runs.

    ``mu``: the segments' floors ``seg_mu`` placed at their centres ``size (q + 1/2)``
    and linearly interpolated between them (:func:`_interp_ramp`; one segment:
    constant).  Block ``j`` is over the threshold when ``s[j] > r_t mu[j] + jump
    max(s[j-w] - mu[j], 0)`` (the second term 0 for ``j < w``); run ``r`` covers blocks
    ``start[r] .. end[r]``, and ``peak[r]`` is the largest ``s / mu`` from ``start[r]`` to
    the next run's start (to the end for the last).  ``start``, ``end``, ``peak`` hold
    ``s.size // 2 + 1`` entries at least.
    """
    n = s.size
    n_seg = seg_mu.size
    if n_seg == 1:
        mu[:] = seg_mu[0]
    else:
        centres = np.empty(n_seg)
        for q in range(n_seg):
            centres[q] = size * (q + 0.5)
        _interp_ramp(centres, seg_mu, mu)
    runs = 0
    inside = False
    top = 0.0
    for j in range(n):
        ex = 0.0
        if j >= w:
            d = s[j - w] - mu[j]
            ex = d if d > 0.0 else 0.0
        over = s[j] > r_t * mu[j] + jump * ex
        if over and not inside:
            if runs > 0:
                peak[runs - 1] = top
            start[runs] = j
            top = s[j] / mu[j]
            runs += 1
        elif runs > 0 and s[j] > top * mu[j] * (1.0 - 1e-12):
            # (the division only where it may exceed the peak: a quotient rounded above
            # ``top`` has ``s > top mu (1 - 2**-53)``, far above the test's margin)
            v = s[j] / mu[j]
            if v > top:
                top = v
        if inside and not over:
            end[runs - 1] = j - 1
        inside = over
    if runs > 0:
        peak[runs - 1] = top
    if inside:
        end[runs - 1] = n - 1
    return runs


def _threshold_runs_py(s, seg_mu, size, w, r_t, jump, mu, start, end, peak):
    n = s.size
    j = np.arange(n)
    mu[:] = seg_mu[0] if seg_mu.size == 1 else np.interp(j, size * (np.arange(seg_mu.size) + 0.5),
                                                          seg_mu)
    prev = np.concatenate([np.full(w, np.nan), s[:-w]])[:n]
    excess = np.where(np.isfinite(prev), np.maximum(prev - mu, 0.0), 0.0)
    d = np.diff(np.concatenate([[0], (s > r_t * mu + jump * excess).astype(np.int8), [0]]))
    a, b = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    start[:a.size], end[:a.size] = a, b
    if a.size:
        peak[:a.size] = np.maximum.reduceat(s / mu, a)
    return a.size


@jit
def _windows_over(s, mu, w, r_t, jump, lo, hi, first, last, peak):
    """The first pass's test in given windows of blocks (main body of
    ``locked.locked_search``): for window ``i`` (blocks ``lo[i] .. hi[i] - 1``),
    ``first[i]``/``last[i]`` the first and last block with ``s[j] > r_t mu[j] + jump
    max(s[j-w] - mu[j], 0)`` (the second term 0 for ``j < w``; -1 when none) and ``peak[i]``
    the largest ``s / mu`` in the window (-inf when it is empty)."""
    for i in range(lo.size):
        first[i] = -1
        last[i] = -1
        top = -np.inf
        for j in range(lo[i], hi[i]):
            ex = 0.0
            if j >= w:
                d = s[j - w] - mu[j]
                ex = d if d > 0.0 else 0.0
            if s[j] > r_t * mu[j] + jump * ex:
                if first[i] < 0:
                    first[i] = j
                last[i] = j
            v = s[j] / mu[j]
            if v > top:
                top = v
        peak[i] = top


def _windows_over_py(s, mu, w, r_t, jump, lo, hi, first, last, peak):
    prev = np.concatenate([np.full(w, np.nan), s[:-w]])[: s.size]
    excess = np.where(np.isfinite(prev), np.maximum(prev - mu, 0.0), 0.0)
    cond = s > r_t * mu + jump * excess
    ratio = s / mu
    for i, (a, b) in enumerate(zip(lo, hi)):
        over = np.flatnonzero(cond[a:b])
        first[i], last[i] = (a + over[0], a + over[-1]) if over.size else (-1, -1)
        peak[i] = ratio[a:b].max() if b > a else -np.inf


# --------------------------------------------------------------------------------------
# zero-phase windows
# --------------------------------------------------------------------------------------
ROW_LANES = 16
"""Windows :func:`_filtfilt_rows` filters side by side, as ``timing.zero_phase_windows``
calls it (the compiler's vector lanes; passed at run time, a count the compiler does not
see vectorises better)."""


@jit
def _lanes_cascade(v, z0, z1, b0, b1, b2, a1, a2):
    """One sample of each lane ``v`` (shape (G,)) through the second-order sections
    ``b0 .. a2`` (shape (m,)) in place, their states ``z0``, ``z1`` (shape (m, G)) updated
    (transposed direct form II, :func:`_sos_py`'s order)."""
    for s in range(b0.size):
        c0, c1, c2, d1, d2 = b0[s], b1[s], b2[s], a1[s], a2[s]
        zs0, zs1 = z0[s], z1[s]
        for g in range(v.size):
            y = c0 * v[g] + zs0[g]
            zs0[g] = c1 * v[g] - d1 * y + zs1[g]
            zs1[g] = c2 * v[g] - d2 * y
            v[g] = y


@jit
def _filtfilt_rows(sos, x, starts, pad, out, lanes):
    """Zero-phase band-passed windows (main body of ``timing.zero_phase_windows``).

    Row k of ``out`` (shape (K, L)) is samples ``starts[k] .. starts[k] + L`` of
    ``x`` filtered forwards and then backwards by ``sos``, over the window widened by
    ``pad`` samples each side (mirrored at the trace's ends) and with the window's
    mean removed first; the widening absorbs both passes' start-up transients.

    ``lanes`` windows at a time, one per column of a buffer: each step of the recursion
    runs on all of them, which the compiler vectorises.  Each window's arithmetic is
    :func:`_sos_py`'s, in its order (a short last group repeats its last window).
    """
    m = sos.shape[0]
    if m > MAX_SECTIONS:
        raise ValueError("at most 3 second-order sections")
    n = x.size
    length = out.shape[1]
    w = length + 2 * pad
    n_rows = starts.size
    G = max(1, lanes)
    b0, b1, b2, a1, a2 = np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty(m)
    for s in range(m):
        b0[s], b1[s], b2[s], a1[s], a2[s] = sos[s, 0], sos[s, 1], sos[s, 2], sos[s, 4], sos[s, 5]
    buf = np.empty((w, G))
    mean = np.empty(G)
    z0, z1, v = np.empty((m, G)), np.empty((m, G)), np.empty(G)
    for k0 in range(0, n_rows, G):
        for g in range(G):
            a = starts[min(k0 + g, n_rows - 1)] - pad
            acc = 0.0
            for i in range(w):  # (the index mirrored at the trace's ends; summed in order)
                j = a + i
                if j < 0:
                    j = -j
                if j >= n:
                    j = 2 * (n - 1) - j
                if j < 0:
                    j = 0
                buf[i, g] = x[j]
                acc += x[j]
            mean[g] = acc / w
        # forwards, the mean removed, then backwards, each from rest
        for s in range(m):
            for g in range(G):
                z0[s, g] = 0.0
                z1[s, g] = 0.0
        for i in range(w):
            row = buf[i]
            for g in range(G):
                v[g] = row[g] - mean[g]
            _lanes_cascade(v, z0, z1, b0, b1, b2, a1, a2)
            for g in range(G):
                row[g] = v[g]
        for s in range(m):
            for g in range(G):
                z0[s, g] = 0.0
                z1[s, g] = 0.0
        for i in range(w - 1, -1, -1):
            row = buf[i]
            for g in range(G):
                v[g] = row[g]
            _lanes_cascade(v, z0, z1, b0, b1, b2, a1, a2)
            for g in range(G):
                row[g] = v[g]
        for g in range(min(G, n_rows - k0)):
            for i in range(length):
                out[k0 + g, i] = buf[pad + i, g]


def _filtfilt_rows_py(sos, x, starts, pad, out, lanes=1):
    # (one window at a time, whatever ``lanes``; its mean summed pairwise, by numpy)
    n, length = x.size, out.shape[1]
    for k, s0 in enumerate(starts):
        j = np.arange(s0 - pad, s0 + length + pad)
        j = np.abs(j)
        j = np.where(j >= n, 2 * (n - 1) - j, j).clip(0, n - 1)
        buf = x[j] - x[j].mean()
        for direction in (1, -1):
            z = np.zeros((sos.shape[0], 2))
            seq = range(buf.size) if direction == 1 else range(buf.size - 1, -1, -1)
            for i in seq:
                buf[i] = _sos_py(sos, buf[i], z)
        out[k] = buf[pad:pad + length]


# --------------------------------------------------------------------------------------
# template matching: windows cut, correlated at lags, their energies
# --------------------------------------------------------------------------------------
@jit
def _gather_rows(rows, starts, out):
    """``out[k, i] = rows[k, clip(starts[k] + i, 0, n - 1)]`` (``n = rows.shape[1]``):
    windows cut from each row, its end samples repeated past its ends (main body of the
    windows' re-cutting in ``timing.time_impacts``)."""
    n = rows.shape[1]
    for k in range(out.shape[0]):
        for i in range(out.shape[1]):
            j = starts[k] + i
            if j < 0:
                j = 0
            elif j > n - 1:
                j = n - 1
            out[k, i] = rows[k, j]


def _gather_rows_py(rows, starts, out):
    idx = np.clip(np.asarray(starts)[:, None] + np.arange(out.shape[1]), 0, rows.shape[1] - 1)
    out[:, :] = np.take_along_axis(rows, idx, axis=1)


@jit
def _lagged_products(rows, tmpl, a, r, c, e):
    """Correlations and energies of the windows at lags ``-r..r`` (main body of the
    template match in ``timing.time_impacts``): with ``L = tmpl.size`` and ``s = a + g``,
    ``c[k, g + r] = rows[k, s : s + L] @ tmpl`` and ``e[k, g + r] = cs[s + L] - cs[s]``,
    ``cs`` the running sum of ``rows[k] ** 2`` from 0 (summed in index order, as
    ``numpy.cumsum``)."""
    L = tmpl.size
    w = 2 * r + 1
    cs = np.empty(a + r + L + 1)
    acc = np.empty(w)
    for k in range(rows.shape[0]):
        cs[0] = 0.0
        for i in range(a + r + L):
            cs[i + 1] = cs[i] + rows[k, i] ** 2
        # every lag's sum in the order of i, the lags side by side (independent sums)
        acc[:] = 0.0
        row = rows[k, a - r:]
        for i in range(L):
            t = tmpl[i]
            for g in range(w):
                acc[g] += row[g + i] * t
        for g in range(w):
            s = a - r + g
            c[k, g] = acc[g]
            e[k, g] = cs[s + L] - cs[s]


def _lagged_products_py(rows, tmpl, a, r, c, e):
    L = tmpl.size
    win = np.lib.stride_tricks.sliding_window_view(rows, L, axis=1)[:, a - r: a + r + 1, :]
    c[:, :] = win @ tmpl
    cs = np.concatenate([np.zeros((rows.shape[0], 1)), np.cumsum(rows ** 2, axis=1)], axis=1)
    s = a - r + np.arange(2 * r + 1)
    e[:, :] = cs[:, s + L] - cs[:, s]


@jit
def _match_rows(rows, tmpl, a, r, shift, rho):
    """Each row matched to ``tmpl`` placed at ``a``, lags ``-r..r`` (main body of the
    template match in ``timing.time_impacts``): ``shift[k]`` the lag of the best
    correlation (:func:`_lagged_products`; kept off the range's ends) refined by a
    parabola through it and its neighbours (at most one sample), ``rho[k]`` the
    correlation there normalised by both energies."""
    L = tmpl.size
    c = np.empty((rows.shape[0], 2 * r + 1))
    e = np.empty_like(c)
    _lagged_products(rows, tmpl, a, r, c, e)
    tn = 0.0
    for i in range(L):
        tn += tmpl[i] * tmpl[i]
    tn = math.sqrt(tn)
    for k in range(rows.shape[0]):
        j = 0
        for g in range(1, 2 * r + 1):
            if c[k, g] > c[k, j]:
                j = g
        j = min(max(j, 1), 2 * r - 1)
        y0, y1, y2 = c[k, j - 1], c[k, j], c[k, j + 1]
        den = y0 - 2 * y1 + y2
        frac = 0.5 * (y0 - y2) / den if den < 0 else 0.0
        shift[k] = (j - r) + min(max(frac, -1.0), 1.0)
        rho[k] = y1 / max(math.sqrt(max(e[k, j], 0.0)) * tn, 1e-300)


def _match_rows_py(rows, tmpl, a, r, shift, rho):
    c, e = np.empty((2, rows.shape[0], 2 * r + 1))
    _lagged_products_py(rows, tmpl, a, r, c, e)
    j = np.clip(np.argmax(c, axis=1), 1, 2 * r - 1)
    k = np.arange(rows.shape[0])
    y0, y1, y2 = c[k, j - 1], c[k, j], c[k, j + 1]
    den = y0 - 2 * y1 + y2
    frac = np.where(den < 0, 0.5 * (y0 - y2) / np.where(den < 0, den, -1.0), 0.0)
    shift[:] = (j - r) + np.clip(frac, -1, 1)
    rho[:] = y1 / np.maximum(np.sqrt(np.maximum(e[k, j], 0.0)) * np.linalg.norm(tmpl), 1e-300)


@jit
def _box_energy(rows, smooth, out):
    """Energy envelope of each row: ``out[k, i]`` is the mean of ``rows[k] ** 2`` over
    ``[i - smooth // 2, i - smooth // 2 + smooth)`` clipped to the row (as
    ``numpy.convolve(v, ones(smooth) / smooth, 'same')`` of the squares, from running
    sums in index order)."""
    n = rows.shape[1]
    h0 = smooth // 2
    cs = np.empty(n + 1)
    for k in range(rows.shape[0]):
        cs[0] = 0.0
        for i in range(n):
            cs[i + 1] = cs[i] + rows[k, i] ** 2
        for i in range(n):
            hi = min(max(i - h0 + smooth, 0), n)
            lo = min(max(i - h0, 0), n)
            out[k, i] = (cs[hi] - cs[lo]) / smooth


def _box_energy_py(rows, smooth, out):
    n = rows.shape[1]
    cs = np.concatenate([np.zeros((rows.shape[0], 1)), np.cumsum(rows ** 2, axis=1)], axis=1)
    h0 = smooth // 2
    i = np.arange(n)
    out[:, :] = (cs[:, np.clip(i - h0 + smooth, 0, n)] - cs[:, np.clip(i - h0, 0, n)]) / smooth


# --------------------------------------------------------------------------------------
# ringing onset: least squares over real amplitudes at every candidate onset
# --------------------------------------------------------------------------------------
@jit
def _spd_quadratic(g, h, l):
    """``h . G^-1 h`` for a symmetric positive semi-definite ``G`` (``g``, left as it is;
    ``l`` scratch of its shape): the Cholesky factor ``G = L L^T``, then ``|L^-1 h|^2``
    (the fits' normal equations: the energy the least squares explains).  A pivot that is
    not positive is taken as ``1e-300``: a column of zeros (with ``h`` zero there) then
    explains nothing."""
    m = h.size
    for p in range(m):
        for q in range(p + 1):
            acc = g[p, q]
            for k in range(q):
                acc -= l[p, k] * l[q, k]
            if p == q:
                l[p, p] = math.sqrt(acc) if acc > 0.0 else 1e-300
            else:
                l[p, q] = acc / l[q, q]
    out = 0.0
    w = np.empty(m)
    for p in range(m):
        acc = h[p]
        for k in range(p):
            acc -= l[p, k] * w[k]
        w[p] = acc / l[p, p]
        out += w[p] * w[p]
    return out


@jit
def _phase_residuals(si, re, cc, cd, dd, cy, dy, yy, r):
    """Residuals of the ringing fits at every candidate onset (main body of
    ``timing.phase_onsets``).

    For row ``i`` and candidate ``t`` the modes' complex amplitudes are ``re + 1j si``
    (shape (I, T, M)); the fit's normal equations are ``G a = h`` with ``G[p, q] = si_p
    si_q cc[p, q] + si_p re_q cd[p, q] + re_p si_q cd[q, p] + re_p re_q dd[p, q]`` (plus
    ``1e-12 trace(G)`` on the diagonal) and ``h[p] = si_p cy[i, p] + re_p dy[i, p]``;
    ``r[i, t] = yy[i] - h . a``.
    """
    n_i, n_t, m = si.shape
    gram = np.empty((m, m))
    chol = np.empty((m, m))
    h = np.empty(m)
    for i in range(n_i):
        for t in range(n_t):
            for p in range(m):
                sp, rp = si[i, t, p], re[i, t, p]
                for q in range(m):
                    sq, rq = si[i, t, q], re[i, t, q]
                    gram[p, q] = (sp * sq * cc[p, q] + sp * rq * cd[p, q]
                                  + rp * sq * cd[q, p] + rp * rq * dd[p, q])
                h[p] = sp * cy[i, p] + rp * dy[i, p]
            tr = 0.0
            for p in range(m):
                tr += gram[p, p]
            for p in range(m):
                gram[p, p] += 1e-12 * tr
            r[i, t] = yy[i] - _spd_quadratic(gram, h, chol)


def _phase_residuals_py(si, re, cc, cd, dd, cy, dy, yy, r):
    gram = (si[..., :, None] * si[..., None, :] * cc + si[..., :, None] * re[..., None, :] * cd
            + re[..., :, None] * si[..., None, :] * cd.T + re[..., :, None] * re[..., None, :] * dd)
    h = si * cy[:, None, :] + re * dy[:, None, :]
    ridge = 1e-12 * np.trace(gram, axis1=-2, axis2=-1)[..., None, None] * np.eye(si.shape[2])
    coef = np.linalg.solve(gram + ridge, h[..., None])[..., 0]
    r[:, :] = yy[:, None] - np.einsum("itm,itm->it", h, coef)


@jit
def _phase_fit(y, a, lf, lc, gain, t0s, r):
    """Residuals of the ringing fits at every candidate onset (main body of
    ``timing.phase_onsets``): row ``i`` of ``y`` (its segment from sample ``a[i]``) fitted
    by the modes ``lc`` started at ``t0s[i, t]`` with real amplitudes (gains ``gain``),
    the modes ``lf`` with free phases projected out first (:func:`_phase_residuals`)."""
    n_i, n = y.shape
    kf = 0
    for lm in lf:
        kf += 2 if abs(lm.imag) > 1e-9 else 1
    m = lc.size
    cr = np.empty((n, m))
    dr = np.empty((n, m))
    for j in range(n):
        for q in range(m):
            e = np.exp(lc[q] * j)
            cr[j, q], dr[j, q] = e.real, e.imag
    yr = y.copy()
    if kf:
        fm = np.empty((n, kf))
        col = 0
        for lm in lf:
            for j in range(n):
                e = np.exp(lm * j)
                fm[j, col] = e.real
                if abs(lm.imag) > 1e-9:
                    fm[j, col + 1] = e.imag
            col += 2 if abs(lm.imag) > 1e-9 else 1
        q_, _ = np.linalg.qr(fm)
        q_ = np.ascontiguousarray(q_)  # numba's qr returns Fortran order
        qt = np.ascontiguousarray(q_.T)
        yr = y - (y @ q_) @ qt
        cr = cr - q_ @ (qt @ cr)
        dr = dr - q_ @ (qt @ dr)
    crt, drt = np.ascontiguousarray(cr.T), np.ascontiguousarray(dr.T)
    cc, cd, dd = crt @ cr, crt @ dr, drt @ dr
    cy, dy = yr @ cr, yr @ dr
    yy = np.empty(n_i)
    for i in range(n_i):
        acc = 0.0
        for j in range(n):
            acc += yr[i, j] * yr[i, j]
        yy[i] = acc
    n_t = t0s.shape[1]
    si = np.empty((n_i, n_t, m))
    re = np.empty((n_i, n_t, m))
    for i in range(n_i):
        for t in range(n_t):
            for q in range(m):
                c = gain[q] * np.exp(lc[q] * (a[i] - t0s[i, t]))
                si[i, t, q], re[i, t, q] = c.imag, c.real
    _phase_residuals(si, re, cc, cd, dd, cy, dy, yy, r)


def _phase_fit_py(y, a, lf, lc, gain, t0s, r):
    n = np.arange(y.shape[1])
    free = []
    for lm in lf:
        e = np.exp(lm * n)
        free += [e.real] + ([e.imag] if abs(lm.imag) > 1e-9 else [])
    ec = np.exp(lc[None, :] * n[:, None])  # (N, M) modes from the segment's start
    yr, cr, dr = y, ec.real, ec.imag
    if free:  # the free components projected out of the data and of the click modes
        q, _ = np.linalg.qr(np.array(free).T)
        yr = y - (y @ q) @ q.T
        cr, dr = cr - q @ (q.T @ cr), dr - q @ (q.T @ dr)
    cc, cd, dd = cr.T @ cr, cr.T @ dr, dr.T @ dr
    cy, dy = yr @ cr, yr @ dr  # (I, M)
    yy = np.einsum("in,in->i", yr, yr)
    c = gain[None, None, :] * np.exp(lc[None, None, :] * (a[:, None, None] - t0s[:, :, None]))
    _phase_residuals_py(c.imag, c.real, cc, cd, dd, cy, dy, yy, r)


@jit
def _struck_residuals(rows, t0s, lc, gain, f, r):
    """Residuals of the struck-from-rest fits (main body of ``timing.struck_residuals``).

    Row ``i`` (samples ``n = 0..N-1``) at candidate onset ``t0s[i, t]`` is fitted by the
    columns of ``f`` (N, kf; free components, orthonormal) and the modes ``b[n, q] =
    Im(gain[q] exp(lc[q] (n - t0)))`` for ``n >= t0``, 0 before (from its first sample by
    one step ``exp(lc[q])`` a sample), with real amplitudes:
    normal equations with ``1e-12`` times the modes' block's trace on its diagonal;
    ``r[i, t] = rows[i] . rows[i] - h . a``.
    """
    n_i, n = rows.shape
    kf, m = f.shape[1], lc.size
    d = kf + m
    b = np.empty((n, m))
    gram = np.empty((d, d))
    h = np.empty(d)
    z = np.exp(lc)  # one sample's step of each mode
    for i in range(n_i):
        yy = 0.0
        for j in range(n):
            yy += rows[i, j] * rows[i, j]
        for t in range(t0s.shape[1]):
            t0 = t0s[i, t]
            j0 = min(max(int(math.ceil(t0)), 0), n)
            b[:j0, :] = 0.0
            for q in range(m):  # the mode from its first sample on, step by step
                e = gain[q] * np.exp(lc[q] * (j0 - t0))
                for j in range(j0, n):
                    b[j, q] = e.imag
                    e = e * z[q]
            for p in range(d):
                for q in range(p, d):
                    acc = 0.0
                    if q < kf:
                        for j in range(n):
                            acc += f[j, p] * f[j, q]
                    elif p < kf:
                        for j in range(n):
                            acc += f[j, p] * b[j, q - kf]
                    else:
                        for j in range(n):
                            acc += b[j, p - kf] * b[j, q - kf]
                    gram[p, q] = acc
                    gram[q, p] = acc
                acc = 0.0
                if p < kf:
                    for j in range(n):
                        acc += rows[i, j] * f[j, p]
                else:
                    for j in range(n):
                        acc += b[j, p - kf] * rows[i, j]
                h[p] = acc
            tr = 0.0
            for p in range(kf, d):
                tr += gram[p, p]
            for p in range(kf, d):
                gram[p, p] += 1e-12 * tr
            coef = np.linalg.solve(gram, h)
            acc = 0.0
            for p in range(d):
                acc += h[p] * coef[p]
            r[i, t] = yy - acc


def _struck_residuals_py(rows, t0s, lc, gain, f, r):
    n = np.arange(rows.shape[1], dtype=float)
    u = n[None, None, :] - t0s[:, :, None]  # (I, T, N)
    b = np.where(u[..., None] >= 0, (gain * np.exp(lc * np.maximum(u, 0.0)[..., None])
                                     ).imag, 0.0)  # (I, T, N, M)
    kf, m = f.shape[1], lc.size
    gram = np.empty(b.shape[:2] + (kf + m, kf + m))
    gram[..., :kf, :kf] = f.T @ f
    fb = np.einsum("nk,itnm->itkm", f, b)
    gram[..., :kf, kf:] = fb
    gram[..., kf:, :kf] = np.swapaxes(fb, -1, -2)
    gram[..., kf:, kf:] = np.einsum("itnm,itnj->itmj", b, b)
    h = np.empty(b.shape[:2] + (kf + m,))
    h[..., :kf] = (rows @ f)[:, None, :]
    h[..., kf:] = np.einsum("itnm,in->itm", b, rows)
    diag = np.concatenate([np.zeros(kf), np.ones(m)])  # (the modes' block only)
    ridge = (1e-12 * np.trace(gram[..., kf:, kf:], axis1=-2, axis2=-1)[..., None, None]
             * np.diag(diag))
    coef = np.linalg.solve(gram + ridge, h[..., None])[..., 0]
    r[:, :] = np.einsum("in,in->i", rows, rows)[:, None] - np.einsum("itm,itm->it", h, coef)


# --------------------------------------------------------------------------------------
# change point: Akaike's criterion on two variances
# --------------------------------------------------------------------------------------
@jit
def _aic_pick(w, lo, hi):
    """Index k in ``[lo, hi)`` minimising ``k log var(w[:k]) + (n-k) log var(w[k:])``
    (main body of ``timing.aic_onsets``): where the signal's variance changes."""
    n = w.size
    cs = np.zeros(n + 1)
    cs2 = np.zeros(n + 1)
    for i in range(n):
        cs[i + 1] = cs[i] + w[i]
        cs2[i + 1] = cs2[i] + w[i] * w[i]
    best, arg = np.inf, lo
    for k in range(max(lo, 2), min(hi, n - 2)):
        m1 = cs[k] / k
        v1 = cs2[k] / k - m1 * m1
        m2 = (cs[n] - cs[k]) / (n - k)
        v2 = (cs2[n] - cs2[k]) / (n - k) - m2 * m2
        if v1 <= 0.0 or v2 <= 0.0:
            continue
        a = k * math.log(v1) + (n - k) * math.log(v2)
        if a < best:
            best, arg = a, k
    return arg


def _aic_pick_py(w, lo, hi):
    n = w.size
    best, arg = np.inf, lo
    for k in range(max(lo, 2), min(hi, n - 2)):
        v1, v2 = np.var(w[:k]), np.var(w[k:])
        if v1 <= 0 or v2 <= 0:
            continue
        a = k * math.log(v1) + (n - k) * math.log(v2)
        if a < best:
            best, arg = a, k
    return arg


@jit
def _aic_onsets(y, starts, pre, post, lo, hi, out):
    """Each detection's change point (main body of ``classify.click_features``):
    ``out[i] = a + _aic_pick(y[a:b], max(2, s - pre + lo - a), min(b - a - 2, s - pre +
    hi - a))`` with ``s = starts[i]``, ``a = max(0, s - pre)``, ``b = min(n, s + post)``."""
    n = y.size
    for i in range(starts.size):
        s = starts[i]
        a, b = max(0, s - pre), min(n, s + post)
        out[i] = a + _aic_pick(y[a:b], max(2, s - pre + lo - a), min(b - a - 2, s - pre + hi - a))


def _aic_onsets_py(y, starts, pre, post, lo, hi, out):
    n = y.size
    for i, s in enumerate(starts):
        a, b = max(0, s - pre), min(n, s + post)
        out[i] = a + _aic_pick_py(y[a:b], max(2, s - pre + lo - a), min(b - a - 2, s - pre + hi - a))


# --------------------------------------------------------------------------------------
# the room's echoes: pairs of clicks, the later one quieter
# --------------------------------------------------------------------------------------
@jit
def _echo_pairs(t, a, j_hi, min_delay_s, ii, jj):
    """Every pair ``i < j < j_hi[i]`` with ``t[j] - t[i] >= min_delay_s`` and ``a[j] <
    a[i]``, in order of ``i`` then ``j``, into ``ii``, ``jj`` (main body of
    ``classify.find_echoes``); returns their number."""
    m = 0
    for i in range(t.size):
        for j in range(i + 1, j_hi[i]):
            if t[j] - t[i] >= min_delay_s and a[j] < a[i]:
                ii[m] = i
                jj[m] = j
                m += 1
    return m


def _echo_pairs_py(t, a, j_hi, min_delay_s, ii, jj):
    got_i, got_j = [], []
    for i in range(t.size):
        j = np.arange(i + 1, j_hi[i])
        j = j[(t[j] - t[i] >= min_delay_s) & (a[j] < a[i])]
        got_i.append(np.full(j.size, i))
        got_j.append(j)
    m = int(sum(x.size for x in got_j))
    if m:
        ii[:m], jj[:m] = np.concatenate(got_i), np.concatenate(got_j)
    return m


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


def _render_clicks_py(t0, dt, onsets, amps, tcs, mode_f, mode_d, weights, ring_decays, out):
    n = out.size
    for k in range(onsets.size):
        for m in range(mode_f.size):
            w = weights[k, m] * amps[k]
            if w == 0.0:
                continue
            lam = complex(-1.0 / mode_d[m], 2 * math.pi * mode_f[m])
            tc = min(tcs[k], 0.45 / mode_f[m])
            beta = math.pi / tc
            t_start = onsets[k] - 0.5 * tc
            i0 = max(0, int(math.floor((t_start - t0) / dt)) + 1)
            i1 = min(n, int(math.floor((t_start + ring_decays * mode_d[m] - t0) / dt)) + 1)
            if i1 <= i0:
                continue
            tau = t0 + np.arange(i0, i1) * dt - t_start
            u = np.minimum(tau, tc)
            c = (beta + np.exp(-lam * u) * (-lam * np.sin(beta * u) - beta * np.cos(beta * u))) \
                / (lam * lam + beta * beta)
            out[i0:i1] += np.where(tau > 0, w * np.imag(np.exp(lam * tau) * c) * (beta / 2), 0.0)


# --------------------------------------------------------------------------------------
# the completely inelastic block: next landing after each landing
# --------------------------------------------------------------------------------------
@jit
def _inelastic_next(t_land, omega, gamma, g, phi0, out):
    """Next landing of a completely inelastic block after each landing (main body of
    ``drive.fit_inelastic_phase``): ``out[p, k]`` for landing ``t_land[k]`` (s) and drive
    phase offset ``phi0[p]`` (plate at ``A sin(omega t + phi0)``, ``A = gamma g /
    omega**2``).  The block rests until ``sin(phase) = 1/gamma``, then flies; the landing
    is the first crossing of block and plate, marched in steps of a 64th of a period
    (at most 4 periods) and bisected 30 times."""
    a = gamma * g / (omega * omega)
    ph_off = math.asin(1.0 / gamma)
    two_pi = 2.0 * math.pi
    dt = (two_pi / omega) / 64.0
    for p in range(phi0.size):
        for k in range(t_land.size):
            ph = (omega * t_land[k] + phi0[p]) % two_pi
            t_off = t_land[k]
            if math.sin(ph) <= 1.0 / gamma:
                t_off = t_land[k] + ((ph_off - ph) % two_pi) / omega
            z0 = a * math.sin(omega * t_off + phi0[p])
            v0 = a * omega * math.cos(omega * t_off + phi0[p])
            tau = dt
            for _ in range(64 * 4):
                par = z0 + v0 * tau - 0.5 * g * tau * tau
                # above the plate's crest the step needs no sine: ``par - a > 0`` implies
                # ``par - a sin(.) > 0`` in floating point too (rounding is monotonic)
                if par - a > 0.0:
                    tau += dt
                    continue
                h = par - a * math.sin(omega * (t_off + tau) + phi0[p])
                if h <= 0.0:
                    break
                tau += dt
            lo, hi = tau - dt, tau
            for _ in range(30):
                mid = 0.5 * (lo + hi)
                h = z0 + v0 * mid - 0.5 * g * mid * mid - a * math.sin(omega * (t_off + mid) + phi0[p])
                if h > 0.0:
                    lo = mid
                else:
                    hi = mid
            out[p, k] = t_off + 0.5 * (lo + hi)


def _inelastic_next_py(t_land, omega, gamma, g, phi0, out):
    t_land = np.asarray(t_land, float)[None, :]
    phi0 = np.asarray(phi0, float)[:, None]
    a = gamma * g / omega ** 2
    ph = (omega * t_land + phi0) % (2 * np.pi)
    t_off = np.where(np.sin(ph) <= 1.0 / gamma,
                     t_land + ((math.asin(1.0 / gamma) - ph) % (2 * np.pi)) / omega, t_land)
    z0 = a * np.sin(omega * t_off + phi0)
    v0 = a * omega * np.cos(omega * t_off + phi0)
    dt = (2 * np.pi / omega) / 64
    h = lambda tt: z0 + v0 * tt - 0.5 * g * tt ** 2 - a * np.sin(omega * (t_off + tt) + phi0)
    tau = np.full(t_off.shape, dt)
    for _ in range(64 * 4):
        active = h(tau) > 0
        if not active.any():
            break
        tau = np.where(active, tau + dt, tau)
    lo, hi = tau - dt, tau
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        pos = h(mid) > 0
        lo, hi = np.where(pos, mid, lo), np.where(pos, hi, mid)
    out[:, :] = t_off + 0.5 * (lo + hi)


_NUMBA = SimpleNamespace(band_energy=_band_energy, window_sums=_window_sums,
                         threshold_runs=_threshold_runs, windows_over=_windows_over,
                         filtfilt_rows=_filtfilt_rows, aic_onsets=_aic_onsets,
                         echo_pairs=_echo_pairs, inelastic_next=_inelastic_next,
                         gather_rows=_gather_rows, lagged_products=_lagged_products,
                         box_energy=_box_energy, match_rows=_match_rows, phase_fit=_phase_fit,
                         struck_residuals=_struck_residuals)
_PYTHON = SimpleNamespace(band_energy=_band_energy_py, window_sums=_window_sums_py,
                          threshold_runs=_threshold_runs_py, windows_over=_windows_over_py,
                          filtfilt_rows=_filtfilt_rows_py, aic_onsets=_aic_onsets_py,
                          echo_pairs=_echo_pairs_py, inelastic_next=_inelastic_next_py,
                          gather_rows=_gather_rows_py, lagged_products=_lagged_products_py,
                          box_energy=_box_energy_py, match_rows=_match_rows_py,
                          phase_fit=_phase_fit_py, struck_residuals=_struck_residuals_py)


def kernels(engine: str = "auto") -> SimpleNamespace:
    """The kernel set of ``engine``: ``'auto'``/``'numba'`` compiled, ``'python'`` the
    references (slow: for tests and debugging)."""
    if engine in ("auto", "numba"):
        return _NUMBA
    if engine == "python":
        return _PYTHON
    from beadcol.common.errors import ParameterError
    raise ParameterError(f"engine: expected one of {', '.join(map(repr, ENGINES))}, got {engine!r}")


@jit
def _fold_cycle(s, mu, e, keep, w, a, c, nb, cnt, f, g, cnt_all, g_all):
    """The window and block energies folded on a cycle (main body of
    ``locked._folded_branches``): block ``j``'s phase is ``p_j = j a - c`` modulo ``nb``,
    stepped from block to block (``p_0 = (-c) mod nb``, then ``+ a``, less ``nb`` on
    reaching it), its bin ``floor(p_j)``; per bin, over the blocks with ``keep`` (outside
    every detection) ``cnt`` counts them, ``f`` sums ``s / mu`` and ``g`` sums ``e w /
    mu``; over every block ``cnt_all`` and ``g_all``.  The five outputs (length ``nb``)
    are overwritten."""
    for k in range(nb):
        cnt[k] = 0.0
        f[k] = 0.0
        g[k] = 0.0
        cnt_all[k] = 0.0
        g_all[k] = 0.0
    p = (-c) % nb
    for j in range(s.size):
        k = int(p)
        if k > nb - 1:
            k = nb - 1
        eb = e[j] * (w / mu[j])
        cnt_all[k] += 1.0
        g_all[k] += eb
        if keep[j]:
            cnt[k] += 1.0
            f[k] += s[j] / mu[j]
            g[k] += eb
        p += a
        if p >= nb:
            p -= nb


def _fold_cycle_py(s, mu, e, keep, w, a, c, nb, cnt, f, g, cnt_all, g_all):
    k = np.empty(s.size, np.int64)
    p = (-c) % nb
    for j in range(s.size):  # (the phases stepped as the kernel steps them)
        k[j] = min(int(p), nb - 1)
        p += a
        if p >= nb:
            p -= nb
    eb = e * (w / mu)
    kp = np.asarray(keep, bool)
    cnt_all[:] = np.bincount(k, minlength=nb)
    g_all[:] = np.bincount(k, weights=eb, minlength=nb)
    cnt[:] = np.bincount(k[kp], minlength=nb)
    f[:] = np.bincount(k[kp], weights=(s / mu)[kp], minlength=nb)
    g[:] = np.bincount(k[kp], weights=eb[kp], minlength=nb)


_NUMBA.fold_cycle = _fold_cycle
_PYTHON.fold_cycle = _fold_cycle_py
