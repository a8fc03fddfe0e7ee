"""Numerical kernels of :mod:`vision` (private).

Each kernel is written once as a plain Python function (``_name_py``, the
reference, callable without numba) and compiled with the project decorator
(``_name = jit(_name_py)``).  Kernels take only arrays, scalars and ``out``
buffers; they never validate, draw random numbers, do I/O or log -- the public
functions of :mod:`vision.detect`, :mod:`vision.profiles` and
:mod:`vision.synthetic` do that and are the documented wrappers named below.

Coordinates: ``x`` is the image column, ``y`` the image row (both in pixels,
pixel centres at integers).
"""
from __future__ import annotations

import math
import types

import numpy as np

from beadcol.common._linalg import solve_small
from beadcol.common.jit import ENGINES, check_engine, jit

# detection-table columns written by _process_runs (one row per detected dot)
DET_Y, DET_X, DET_MASS, DET_PEAK, DET_KIND, DET_LEN, DET_START, DET_END = range(8)
DET_COLS = 8
KIND_FIT, KIND_CENTROID, KIND_STREAK, KIND_SPLIT = 0, 1, 2, 3


def _render_points_py(img, xs, ys, ws, sigma):
    """Add pixel-integrated Gaussian spots to ``img`` in place.

    Main body of :func:`vision.synthetic.render_frame`.  ``img`` is float64
    (H, W); spot k has centre (``xs[k]``, ``ys[k]``) px, integral ``ws[k]`` and
    standard deviation ``sigma`` px.  Spots are truncated at 5 sigma.
    """
    h, w = img.shape
    r = int(math.ceil(5.0 * sigma)) + 1
    inv = 1.0 / (math.sqrt(2.0) * sigma)
    ex = np.empty(2 * r + 2)
    ey = np.empty(2 * r + 2)
    for k in range(xs.shape[0]):
        x0 = xs[k]
        y0 = ys[k]
        ix = int(math.floor(x0 + 0.5))
        iy = int(math.floor(y0 + 0.5))
        for j in range(2 * r + 1):
            px = ix - r + j
            ex[j] = 0.5 * (math.erf((px + 0.5 - x0) * inv) - math.erf((px - 0.5 - x0) * inv))
            py = iy - r + j
            ey[j] = 0.5 * (math.erf((py + 0.5 - y0) * inv) - math.erf((py - 0.5 - y0) * inv))
        wk = ws[k]
        for a in range(2 * r + 1):
            py = iy - r + a
            if py < 0 or py >= h:
                continue
            fy = wk * ey[a]
            for b in range(2 * r + 1):
                px = ix - r + b
                if px < 0 or px >= w:
                    continue
                img[py, px] += fy * ex[b]


def _band_profile_py(img, col0, wts, wsum, ring, bg_half, kern, base, p, q, bg):
    """Background-subtracted, matched-filtered profile along the column.

    Main body of :func:`vision.detect.detect_frame`.  For every row ``y`` of the
    crop ``img`` (H, W): the weighted sum ``sum_j wts[y, j] img[y, col0[y] + j]``
    across the band, minus ``wsum[y]`` times the row's background -- the mean of
    the pixels ``img[y, ring[y, :]]`` beside the band, averaged over the rows
    ``y - bg_half .. y + bg_half`` -- and minus the static baseline ``base[y]``
    (what the empty scene leaves, measured by the caller) into ``p[y]``; ``q`` is ``p`` convolved
    with the odd-length kernel ``kern`` (zero beyond the ends); ``bg[y]`` the
    smoothed background level per pixel.  Weights and columns are precomputed
    by the caller (they depend only on the column's geometry).
    """
    h = img.shape[0]
    m = wts.shape[1]
    nr = ring.shape[1]
    raw = np.empty(h)
    for y in range(h):
        c = col0[y]
        acc = 0.0
        for j in range(m):
            acc += wts[y, j] * img[y, c + j]
        p[y] = acc
        b = 0.0
        for j in range(nr):
            b += img[y, ring[y, j]]
        raw[y] = b / nr
    # running mean of the background over 2 bg_half + 1 rows
    acc = 0.0
    cnt = 0
    hi = -1
    lo = 0
    for y in range(h):
        while hi < min(y + bg_half, h - 1):
            hi += 1
            acc += raw[hi]
            cnt += 1
        while lo < y - bg_half:
            acc -= raw[lo]
            cnt -= 1
            lo += 1
        bg[y] = acc / cnt
        p[y] -= wsum[y] * bg[y] + base[y]
    r = kern.shape[0] // 2
    for y in range(h):
        acc = 0.0
        for j in range(-r, r + 1):
            i = y + j
            if 0 <= i < h:
                acc += kern[j + r] * p[i]
        q[y] = acc


def _find_runs_py(q, thr, starts, ends):
    """Runs of ``q > thr``: writes ``[starts[k], ends[k])`` and returns their number.

    Main body of :func:`vision.detect.detect_frame`; at most ``starts.size`` runs
    are reported (the rest are dropped and the return value says how many
    there were, so the caller can flag the frame).
    """
    n = 0
    inside = False
    cap = starts.shape[0]
    for i in range(q.shape[0]):
        above = q[i] > thr
        if above and not inside:
            if n < cap:
                starts[n] = i
            inside = True
        elif not above and inside:
            if n < cap:
                ends[n] = i
            n += 1
            inside = False
    if inside:
        if n < cap:
            ends[n] = q.shape[0]
        n += 1
    return n


def _fit_gauss_py(img, x0, y0, sigma, half, fit_sigma, n_iter, out):
    """Least-squares fit of a circular Gaussian plus a constant to a window of ``img``.

    Main body of the ``method='gauss'`` localiser of
    :func:`vision.detect.detect_frame`.  The window is the ``(2 half + 1)^2``
    pixels around the pixel nearest (``x0``, ``y0``); parameters are amplitude,
    x, y, background and (if ``fit_sigma``) sigma.  Gauss--Newton with at most
    ``n_iter`` steps.  Writes ``out = [x, y, amplitude, background, sigma,
    n_iterations]`` and returns 0 on success, 1 if the window leaves the image,
    2 if the fit diverged (centre left the window, sigma or amplitude not
    positive, singular normal equations).
    """
    h, w = img.shape
    ix = int(math.floor(x0 + 0.5))
    iy = int(math.floor(y0 + 0.5))
    if ix - half < 0 or iy - half < 0 or ix + half >= w or iy + half >= h:
        return 1
    m = 2 * half + 1
    # initial guess: border median-ish background, centroid of the excess
    bsum = 0.0
    nb = 0
    for a in range(m):
        for b in range(m):
            if a == 0 or b == 0 or a == m - 1 or b == m - 1:
                bsum += img[iy - half + a, ix - half + b]
                nb += 1
    bg = bsum / nb
    sw = 0.0
    sx = 0.0
    sy = 0.0
    pk = -1e300
    for a in range(m):
        for b in range(m):
            v = img[iy - half + a, ix - half + b] - bg
            if v > pk:
                pk = v
            if v > 0:
                sw += v
                sx += v * (ix - half + b)
                sy += v * (iy - half + a)
    if sw <= 0 or pk <= 0:
        return 2
    px = sx / sw
    py = sy / sw
    amp = pk
    sg = sigma
    npar = 5 if fit_sigma else 4
    jt = np.zeros(5)
    ata = np.zeros((npar, npar))
    atr = np.zeros(npar)
    step = np.zeros(npar)
    ex = np.empty(m)
    ey = np.empty(m)
    it = 0
    for it in range(n_iter):
        ata[:, :] = 0.0
        atr[:] = 0.0
        inv2 = 1.0 / (sg * sg)
        # the Gaussian is separable: one exponential per window row and column
        for a in range(m):
            dy = iy - half + a - py
            ey[a] = math.exp(-0.5 * dy * dy * inv2)
            dx = ix - half + a - px
            ex[a] = math.exp(-0.5 * dx * dx * inv2)
        for a in range(m):
            yy = iy - half + a
            dy = yy - py
            for b in range(m):
                xx = ix - half + b
                dx = xx - px
                r2 = dx * dx + dy * dy
                g = ey[a] * ex[b]
                model = bg + amp * g
                res = img[yy, xx] - model
                jt[0] = g
                jt[1] = amp * g * dx * inv2
                jt[2] = amp * g * dy * inv2
                jt[3] = 1.0
                jt[4] = amp * g * r2 * inv2 / sg
                for i in range(npar):
                    atr[i] += jt[i] * res
                    for j in range(i, npar):
                        ata[i, j] += jt[i] * jt[j]
        for i in range(npar):
            for j in range(i):
                ata[i, j] = ata[j, i]
        det_ok = True
        for i in range(npar):
            if not ata[i, i] > 0:
                det_ok = False
        if not det_ok:
            return 2
        # solve ata step = atr in place (no allocation)
        for i in range(npar):
            step[i] = atr[i]
        if not solve_small(ata, step, npar):
            return 2
        amp += step[0]
        px += step[1]
        py += step[2]
        bg += step[3]
        if fit_sigma:
            sg += step[4]
        if not (amp > 0 and sg > 0.2 and abs(px - ix) <= half and abs(py - iy) <= half):
            return 2
        if abs(step[1]) < 1e-4 and abs(step[2]) < 1e-4:
            break
    out[0] = px
    out[1] = py
    out[2] = amp
    out[3] = bg
    out[4] = sg
    out[5] = it + 1
    return 0


def _fit_gauss4_py(img, x0, y0, sigma, half, n_iter, out):
    """:func:`_fit_gauss_py` with ``fit_sigma=False`` (amplitude, x, y, background), the normal
    equations summed in scalars instead of arrays: the same operations in the same order, so
    the same result to the bit, about 2x faster.  The fit of :func:`_process_runs_py`.
    """
    h, w = img.shape
    ix = int(math.floor(x0 + 0.5))
    iy = int(math.floor(y0 + 0.5))
    if ix - half < 0 or iy - half < 0 or ix + half >= w or iy + half >= h:
        return 1
    m = 2 * half + 1
    bsum = 0.0
    nb = 0
    for a in range(m):
        for b in range(m):
            if a == 0 or b == 0 or a == m - 1 or b == m - 1:
                bsum += img[iy - half + a, ix - half + b]
                nb += 1
    bg = bsum / nb
    sw = 0.0
    sx = 0.0
    sy = 0.0
    pk = -1e300
    for a in range(m):
        for b in range(m):
            v = img[iy - half + a, ix - half + b] - bg
            if v > pk:
                pk = v
            if v > 0:
                sw += v
                sx += v * (ix - half + b)
                sy += v * (iy - half + a)
    if sw <= 0 or pk <= 0:
        return 2
    px = sx / sw
    py = sy / sw
    amp = pk
    sg = sigma
    npar = 4
    ata = np.zeros((npar, npar))
    step = np.zeros(npar)
    ex = np.empty(m)
    ey = np.empty(m)
    it = 0
    for it in range(n_iter):
        r0 = 0.0
        r1 = 0.0
        r2 = 0.0
        r3 = 0.0
        a00 = 0.0
        a01 = 0.0
        a02 = 0.0
        a03 = 0.0
        a11 = 0.0
        a12 = 0.0
        a13 = 0.0
        a22 = 0.0
        a23 = 0.0
        a33 = 0.0
        inv2 = 1.0 / (sg * sg)
        for a in range(m):
            dy = iy - half + a - py
            ey[a] = math.exp(-0.5 * dy * dy * inv2)
            dx = ix - half + a - px
            ex[a] = math.exp(-0.5 * dx * dx * inv2)
        for a in range(m):
            yy = iy - half + a
            dy = yy - py
            for b in range(m):
                xx = ix - half + b
                dx = xx - px
                g = ey[a] * ex[b]
                model = bg + amp * g
                res = img[yy, xx] - model
                j0 = g
                j1 = amp * g * dx * inv2
                j2 = amp * g * dy * inv2
                j3 = 1.0
                r0 += j0 * res
                a00 += j0 * j0
                a01 += j0 * j1
                a02 += j0 * j2
                a03 += j0 * j3
                r1 += j1 * res
                a11 += j1 * j1
                a12 += j1 * j2
                a13 += j1 * j3
                r2 += j2 * res
                a22 += j2 * j2
                a23 += j2 * j3
                r3 += j3 * res
                a33 += j3 * j3
        ata[0, 0] = a00
        ata[0, 1] = a01
        ata[0, 2] = a02
        ata[0, 3] = a03
        ata[1, 1] = a11
        ata[1, 2] = a12
        ata[1, 3] = a13
        ata[2, 2] = a22
        ata[2, 3] = a23
        ata[3, 3] = a33
        for i in range(npar):
            for j in range(i):
                ata[i, j] = ata[j, i]
        if not (a00 > 0 and a11 > 0 and a22 > 0 and a33 > 0):
            return 2
        step[0] = r0
        step[1] = r1
        step[2] = r2
        step[3] = r3
        if not solve_small(ata, step, npar):
            return 2
        amp += step[0]
        px += step[1]
        py += step[2]
        bg += step[3]
        if not (amp > 0 and sg > 0.2 and abs(px - ix) <= half and abs(py - iy) <= half):
            return 2
        if abs(step[1]) < 1e-4 and abs(step[2]) < 1e-4:
            break
    out[0] = px
    out[1] = py
    out[2] = amp
    out[3] = bg
    out[4] = sg
    out[5] = it + 1
    return 0


def _emit_row_py(out, nd, cap, y, x, mass, pk, kind, length, a, b):
    """Write detection ``nd`` (if it fits in ``out``) and return the new count."""
    if nd < cap:
        out[nd, 0] = y
        out[nd, 1] = x
        out[nd, 2] = mass
        out[nd, 3] = pk
        out[nd, 4] = kind
        out[nd, 5] = length
        out[nd, 6] = a
        out[nd, 7] = b
    return nd + 1


def _process_runs_py(img, p, q, starts, ends, n_runs, xc, sigma, sigma_q, thr, mass1,
                     half_fit, method, max_split, out):
    """Turn the runs of one frame's profile into detections (one row each in ``out``).

    Main body of :func:`vision.detect.detect_frame`.  ``img`` is the (hot-pixel
    repaired) crop as float, ``p`` the band profile of its top-hat, ``q`` the
    matched-filtered ``p``, runs ``[starts[k], ends[k])`` of ``q > thr``,
    ``xc[y]`` the axis column of row ``y``, ``sigma`` the PSF sigma (px),
    ``sigma_q`` the profile smoothing (px), ``mass1`` the median profile mass
    of one dot (0 while unknown: no splitting).  A run no longer than a point
    dot would make is localised by a Gaussian fit (``method == 0``) or by the
    profile centroid (``method == 1``); a longer run is a streak: the profile
    centroid, or -- when its mass is ``k >= 2`` dots' worth (``k <=
    max_split``) -- ``k`` equal-mass slices of it.  Rows of ``out``:
    ``[y, x, mass, peak, kind, length, start, end]``.  Returns the number of
    rows written (may exceed ``out.shape[0]``; the excess is dropped).
    """
    cap = out.shape[0]
    nh = p.shape[0]
    pad = int(math.ceil(2.0 * sigma))
    fit = np.zeros(6)
    nd = 0
    for k in range(min(n_runs, starts.shape[0])):
        a = starts[k]
        b = ends[k]
        lo = max(a - pad, 0)
        hi = min(b + pad, nh)
        mass = 0.0
        sy = 0.0
        pk = -1e300
        ipk = a
        for i in range(lo, hi):  # signed sums: the profile's noise has zero mean
            mass += p[i]
            sy += p[i] * i
        for i in range(a, b):
            if q[i] > pk:
                pk = q[i]
                ipk = i
        if mass <= 0:
            continue
        length = b - a
        # width above threshold of a point dot of this peak height (profile smoothed
        # by sigma_q on top of the PSF sigma); 3 px of slack for noise and pixelation
        s_eff = math.sqrt(sigma * sigma + sigma_q * sigma_q)
        ratio = pk / thr
        dot_len = 2.0 * s_eff * math.sqrt(2.0 * math.log(ratio)) if ratio > 1.0 else 0.0
        if length <= dot_len + 3.0:
            yc = sy / mass
            kind = KIND_CENTROID
            x = xc[min(max(int(math.floor(yc + 0.5)), 0), nh - 1)]
            if method == 0:
                st = _fit_gauss4(img, x, float(ipk), sigma, half_fit, 20, fit)
                if st == 0 and abs(fit[1] - yc) < 2.0 * sigma + 1.0:
                    yc = fit[1]
                    x = fit[0]
                    kind = KIND_FIT
            nd = _emit_row(out, nd, cap, yc, x, mass, pk, kind,
                           length, a, b)
            continue
        nsplit = 1
        if mass1 > 0:
            nsplit = int(math.floor(mass / mass1 + 0.5))
            nsplit = min(max(nsplit, 1), max_split)
        if nsplit == 1:
            yc = sy / mass
            nd = _emit_row(out, nd, cap, yc, xc[min(max(int(math.floor(yc + 0.5)), 0), nh - 1)], mass, pk, KIND_STREAK,
                           length, lo, hi)
            continue
        # equal-mass slices of a merged streak (bottom-up order does not matter here)
        part = mass / nsplit
        acc = 0.0
        cur = 0
        m0 = 0.0
        s0 = 0.0
        first = lo
        for i in range(lo, hi):
            v = p[i] if p[i] > 0 else 0.0
            rem = v
            while rem > 0 and cur < nsplit:
                take = min(rem, part - acc) if cur < nsplit - 1 else rem
                m0 += take
                s0 += take * i
                acc += take
                rem -= take
                if cur < nsplit - 1 and acc >= part * (1.0 - 1e-12):
                    yc = s0 / m0
                    nd = _emit_row(out, nd, cap, yc, xc[min(max(int(math.floor(yc + 0.5)), 0), nh - 1)], m0, pk, KIND_SPLIT,
                                   i + 1 - first, first, i + 1)
                    cur += 1
                    acc = 0.0
                    m0 = 0.0
                    s0 = 0.0
                    first = i
        if m0 > 0:
            yc = s0 / m0
            nd = _emit_row(out, nd, cap, yc, xc[min(max(int(math.floor(yc + 0.5)), 0), nh - 1)], m0, pk, KIND_SPLIT,
                           hi - first, first, hi)
    return nd


def _accumulate_py(det, nd, p, sub, hist):
    """Add one frame's detections to a density histogram over crop rows, in place.

    Main body of the density accumulation of :func:`vision.profiles.analyse_run`.
    ``hist`` has ``sub`` bins per crop row (bin ``j`` covers rows
    ``[j/sub - 1/2, (j+1)/sub - 1/2)``).  Each detection adds unit mass: a dot at
    its position (split linearly between the two nearest bins), a streak spread
    over its rows ``[start, end)`` in proportion to the profile ``p`` (its
    intensity along the column is the time the bead spent there).
    """
    nb = hist.shape[0]
    for k in range(nd):
        kind = det[k, DET_KIND]
        if kind == KIND_FIT or kind == KIND_CENTROID:
            u = (det[k, DET_Y] + 0.5) * sub - 0.5
            j = int(math.floor(u))
            f = u - j
            if 0 <= j < nb:
                hist[j] += 1.0 - f
            if 0 <= j + 1 < nb:
                hist[j + 1] += f
            continue
        a = int(det[k, DET_START])
        b = int(det[k, DET_END])
        tot = 0.0
        for i in range(a, b):
            if p[i] > 0:
                tot += p[i]
        if tot <= 0:
            continue
        # unit mass in proportion to the profile (the slices of a split streak share
        # their boundary row; each slice still adds exactly one)
        scale = 1.0 / tot
        for i in range(a, b):
            if p[i] > 0:
                share = p[i] * scale / sub
                for s in range(sub):
                    j = i * sub + s
                    if 0 <= j < nb:
                        hist[j] += share


def _repair_py(src, dst, r, c, rn, rs, cw, ce):
    """Copy ``src`` into ``dst`` with the pixels ``(r[k], c[k])`` replaced by the rounded mean
    of the four pixels ``(rn[k], c[k])``, ``(rs[k], c[k])``, ``(r[k], cw[k])``, ``(r[k], ce[k])``.

    Main body of :func:`vision.detect._repair` (hot pixels, read from ``src``).
    """
    h, w = src.shape
    for i in range(h):
        for j in range(w):
            dst[i, j] = src[i, j]
    for k in range(r.shape[0]):
        s4 = (np.int64(src[rn[k], c[k]]) + np.int64(src[rs[k], c[k]]) + np.int64(src[r[k], cw[k]])
              + np.int64(src[r[k], ce[k]]))
        dst[r[k], c[k]] = (s4 + 2) // 4


def _free_rows_py(p, starts, ends, n_runs, pad, tot, cnt):
    """Add the profile ``p`` into ``tot`` (and 1 into ``cnt``) on the rows farther than ``pad``
    from every run ``[starts[k], ends[k])``, ``k < n_runs``: the rows free of dots.

    Main body of the residual-baseline sums of :class:`vision.profiles._State` (the static
    background the setup frames' baseline left, measured over the whole video).
    """
    n = p.shape[0]
    k = 0
    nr = min(n_runs, starts.shape[0])
    i = 0
    while i < n:
        # skip runs that end (with the pad) before row i
        while k < nr and ends[k] + pad <= i:
            k += 1
        if k < nr and starts[k] - pad <= i:
            i = ends[k] + pad
            continue
        tot[i] += p[i]
        cnt[i] += 1
        i += 1



def _greedy_select_py(offsets, key, s, ok, n_pick, gap, out):
    """Per frame, choose up to ``n_pick`` candidates by decreasing ``key`` at least ``gap`` apart.

    Main body of the per-frame bead choice of :func:`vision.select.select_beads`.  The
    candidates of frame ``f`` are ``offsets[f]:offsets[f + 1]`` (any order); only those with
    ``ok`` non-zero compete.  Taken in order of decreasing ``key`` (ties: the earlier index),
    a candidate is chosen when its height ``s`` is at least ``gap`` from every one chosen
    before in its frame.  Writes ``out[j] = 1`` for the chosen, else 0; returns the number
    chosen over all frames.
    """
    total = 0
    for f in range(offsets.shape[0] - 1):
        a = offsets[f]
        b = offsets[f + 1]
        for j in range(a, b):
            out[j] = 0
        taken = 0
        while taken < n_pick:
            best = -1
            for j in range(a, b):
                if ok[j] == 0 or out[j] != 0:
                    continue
                if best < 0 or key[j] > key[best]:
                    clash = False
                    for i in range(a, b):
                        if out[i] == 1 and abs(s[i] - s[j]) < gap:
                            clash = True
                            break
                    if not clash:
                        best = j
            if best < 0:
                break
            out[best] = 1
            taken += 1
        total += taken
    return total


def _accumulate_selected_py(y, kind, start, end, seg_off, seg, block, sub, hist):
    """Add the chosen detections of a whole video to per-block density histograms, in place.

    Main body of the density accumulation of :func:`vision.profiles.analyse_run`: for
    detection ``k`` (crop row ``y[k]``, ``kind[k]``, run ``[start[k], end[k])``) of block
    ``block[k]``, exactly what :func:`_accumulate_py` adds for it to ``hist[block[k]]``
    (``sub`` bins per crop row), with the frame's profile over the run given as
    ``seg[seg_off[k]:seg_off[k] + end[k] - start[k]]`` (streaks only; unused for dots).
    """
    nb = hist.shape[1]
    for k in range(y.shape[0]):
        h = hist[block[k]]
        kd = kind[k]
        if kd == KIND_FIT or kd == KIND_CENTROID:
            u = (y[k] + 0.5) * sub - 0.5
            j = int(math.floor(u))
            f = u - j
            if 0 <= j < nb:
                h[j] += 1.0 - f
            if 0 <= j + 1 < nb:
                h[j + 1] += f
            continue
        a = int(start[k])
        b = int(end[k])
        o = seg_off[k]
        tot = 0.0
        for i in range(a, b):
            v = seg[o + i - a]
            if v > 0:
                tot += v
        if tot <= 0:
            continue
        scale = 1.0 / tot
        for i in range(a, b):
            v = seg[o + i - a]
            if v > 0:
                share = v * scale / sub
                for q in range(sub):
                    j = i * sub + q
                    if 0 <= j < nb:
                        h[j] += share

_render_points = jit(_render_points_py)
_band_profile = jit(_band_profile_py)
_repair = jit(_repair_py)
_free_rows = jit(_free_rows_py)


def _detect_frames_py(frames, r0, r1, c0, c1, hr, hc, hrn, hrs, hcw, hce, col0, wts, wsum, ring,
                      bg_half, kern, base, xc, sigma, sigma_q, thr, mass1, half_fit, method,
                      max_split, work, P, Q, BG, starts, ends, n_runs, out, n_det):
    """:func:`vision.detect.detect_frame`'s kernels for every frame of a stack, in one call.

    ``frames`` (F, H, W) uint8.  Frame ``f``'s crop ``[r0:r1, c0:c1]`` is copied into ``work``
    (C-ordered, so the kernels below run on contiguous rows) with the hot pixels ``(hr, hc)``
    repaired (:func:`_repair_py`; none when the arrays are empty), then gives the band profile
    ``P[f]``, ``Q[f]``, ``BG[f]`` (:func:`_band_profile_py`), its runs ``starts[f]``,
    ``ends[f]`` (their number in ``n_runs[f]``, :func:`_find_runs_py`) and its detections
    ``out[f]`` (their number in ``n_det[f]``, :func:`_process_runs_py`): the same kernels on
    the same values as one ``detect_frame`` per frame, without a call from Python for each.
    """
    for f in range(frames.shape[0]):
        _repair(frames[f, r0:r1, c0:c1], work, hr, hc, hrn, hrs, hcw, hce)
        _band_profile(work, col0, wts, wsum, ring, bg_half, kern, base, P[f], Q[f], BG[f])
        nr = _find_runs(Q[f], thr, starts[f], ends[f])
        n_runs[f] = nr
        n_det[f] = _process_runs(work, P[f], Q[f], starts[f], ends[f], nr, xc, sigma, sigma_q,
                                 thr, mass1, half_fit, method, max_split, out[f])


def _temporal_median_u8_py(stack, out):
    """Per-pixel median over frames of a uint8 stack (the "main body" of the setup's
    temporal median in :func:`vision.detect.find_column`).

    ``stack`` uint8, shape (F, H, W), F >= 1; ``out`` float64, shape (H, W).  The
    mean of the two middle values for even F (as :func:`numpy.median`), from a
    256-bin count per pixel.
    """
    nf, h, w = stack.shape
    k1 = (nf - 1) // 2
    k2 = nf // 2
    # one row at a time, frames outer: the stack is read contiguously (a pixel's values are a
    # frame apart in memory, so a per-pixel loop over frames missed the cache at every value)
    hist = np.zeros((w, 256), np.int32)
    for i in range(h):
        for f in range(nf):
            for j in range(w):
                hist[j, stack[f, i, j]] += 1
        for j in range(w):
            c = 0
            v1 = -1
            for v in range(256):
                c += hist[j, v]
                if v1 < 0 and c > k1:
                    v1 = v
                if c > k2:
                    out[i, j] = 0.5 * (v1 + v)
                    break
        for f in range(nf):  # back to zero (cheaper than clearing 256 bins)
            for j in range(w):
                hist[j, stack[f, i, j]] -= 1


def _ndtr_py(z, out):
    """The standard normal CDF of ``z`` (1-D) into ``out``."""
    r2 = math.sqrt(2.0)
    for i in range(z.shape[0]):
        out[i] = 0.5 * math.erfc(-z[i] / r2)


def _edge_obj_py(par, xs, lo, hi, sg0, fixed_s, d_lo, d_hi, s_lo, s_max, a_lim):
    """Negative log-likelihood of the lower-edge model at ``par`` (1e30 outside the bounds).

    The objective of :func:`vision.calibrate.scale_from_distances`'s fine fit: a contact peak
    ``w N(d, sg)`` plus ``(1 - w)`` a continuum ``1 + a (y - d)`` for ``y > d``, smeared by
    ``N(0, sg)``, each normalised on the window ``[lo, hi]``.  ``par`` is ``(d, [log sg,]
    asin(sqrt w), a)`` (``log sg`` only when ``fixed_s`` is false; else ``sg = sg0``).
    Bounds: ``d_lo < d < d_hi``, ``s_lo < sg <= s_max``, ``a (hi - d) >= a_lim``.
    """
    d = par[0]
    if fixed_s:
        sg = sg0
        k = 1
    else:
        sg = math.exp(min(par[1], 50.0))
        k = 2
    sw = math.sin(par[k])
    w = sw * sw
    a = par[k + 1]
    if not (d_lo < d < d_hi) or not (s_lo < sg <= s_max) or a * (hi - d) < a_lim:
        return 1e30
    r2 = math.sqrt(2.0)
    isq = 1.0 / math.sqrt(2.0 * math.pi)
    # window normalisations
    prim0 = 0.0
    prim1 = 0.0
    c0 = 0.0
    c1 = 0.0
    for e in range(2):
        tt = (lo if e == 0 else hi) - d
        zz = tt / sg
        cc = 0.5 * math.erfc(-zz / r2)
        pp = math.exp(-0.5 * zz * zz) * isq
        pr = sg * (zz * cc + pp) + a * sg * sg * (0.5 * (zz * zz + 1.0) * cc + 0.5 * zz * pp)
        if e == 0:
            prim0 = pr
            c0 = cc
        else:
            prim1 = pr
            c1 = cc
    cnorm = prim1 - prim0
    pnorm = c1 - c0
    if cnorm <= 0.0 or (w > 0.0 and pnorm <= 1e-300):
        return 1e30
    tot = 0.0
    for i in range(xs.shape[0]):
        t = xs[i] - d
        z = t / sg
        c = 0.5 * math.erfc(-z / r2)
        p = math.exp(-0.5 * z * z) * isq
        cont = c + a * (t * c + sg * p)
        if cont <= 0.0:
            return 1e30
        dens = (1.0 - w) * cont / cnorm
        if w > 0.0:
            dens += w * p / (sg * pnorm)
        tot -= math.log(max(dens, 1e-300))
    return tot


def _edge_fit_py(xs, lo, hi, sg0, fixed_s, d_lo, d_hi, s_lo, s_max, a_lim, simplex, xatol,
                 fatol, maxiter, out):
    """Nelder--Mead (scipy's coefficients and stopping rule) of :func:`_edge_obj_py` from
    ``simplex`` (k + 1, k); writes the best point into ``out`` (k,), returns its objective.

    Main body of :func:`vision.calibrate.scale_from_distances`'s fine fit and jackknife.
    """
    npt = simplex.shape[0]
    k = simplex.shape[1]
    sim = simplex.copy()
    f = np.empty(npt)
    for j in range(npt):
        f[j] = _edge_obj(sim[j], xs, lo, hi, sg0, fixed_s, d_lo, d_hi, s_lo, s_max, a_lim)
    xbar = np.empty(k)
    xr = np.empty(k)
    xe = np.empty(k)
    xc = np.empty(k)
    for it in range(maxiter):
        # sort by value (insertion sort: k + 1 <= 5 points)
        for j in range(1, npt):
            fv = f[j]
            row = sim[j].copy()
            i = j - 1
            while i >= 0 and f[i] > fv:
                f[i + 1] = f[i]
                sim[i + 1] = sim[i]
                i -= 1
            f[i + 1] = fv
            sim[i + 1] = row
        dx = 0.0
        dfv = 0.0
        for j in range(1, npt):
            dfv = max(dfv, abs(f[j] - f[0]))
            for m in range(k):
                dx = max(dx, abs(sim[j, m] - sim[0, m]))
        if dx <= xatol and dfv <= fatol:
            break
        for m in range(k):
            xbar[m] = 0.0
            for j in range(npt - 1):
                xbar[m] += sim[j, m]
            xbar[m] /= npt - 1
        for m in range(k):
            xr[m] = 2.0 * xbar[m] - sim[npt - 1, m]
        fr = _edge_obj(xr, xs, lo, hi, sg0, fixed_s, d_lo, d_hi, s_lo, s_max, a_lim)
        shrink = False
        if fr < f[0]:
            for m in range(k):
                xe[m] = 3.0 * xbar[m] - 2.0 * sim[npt - 1, m]
            fe = _edge_obj(xe, xs, lo, hi, sg0, fixed_s, d_lo, d_hi, s_lo, s_max, a_lim)
            if fe < fr:
                sim[npt - 1] = xe
                f[npt - 1] = fe
            else:
                sim[npt - 1] = xr
                f[npt - 1] = fr
        elif fr < f[npt - 2]:
            sim[npt - 1] = xr
            f[npt - 1] = fr
        else:
            if fr < f[npt - 1]:
                for m in range(k):
                    xc[m] = 1.5 * xbar[m] - 0.5 * sim[npt - 1, m]
                fc = _edge_obj(xc, xs, lo, hi, sg0, fixed_s, d_lo, d_hi, s_lo, s_max, a_lim)
                if fc <= fr:
                    sim[npt - 1] = xc
                    f[npt - 1] = fc
                else:
                    shrink = True
            else:
                for m in range(k):
                    xc[m] = 0.5 * xbar[m] + 0.5 * sim[npt - 1, m]
                fc = _edge_obj(xc, xs, lo, hi, sg0, fixed_s, d_lo, d_hi, s_lo, s_max, a_lim)
                if fc < f[npt - 1]:
                    sim[npt - 1] = xc
                    f[npt - 1] = fc
                else:
                    shrink = True
            if shrink:
                for j in range(1, npt):
                    for m in range(k):
                        sim[j, m] = sim[0, m] + 0.5 * (sim[j, m] - sim[0, m])
                    f[j] = _edge_obj(sim[j], xs, lo, hi, sg0, fixed_s, d_lo, d_hi, s_lo, s_max,
                                     a_lim)
    jb = 0
    for j in range(1, npt):
        if f[j] < f[jb]:
            jb = j
    for m in range(k):
        out[m] = sim[jb, m]
    return f[jb]


def _step_integral_py(t, sg):
    """``sg (t Phi(t) + phi(t))``: the integral of ``Phi((x - mu) / sg)`` dx up to ``t = (x - mu) / sg``."""
    return sg * (t * 0.5 * math.erfc(-t / math.sqrt(2.0))
                 + math.exp(-0.5 * t * t) / math.sqrt(2.0 * math.pi))


def _peak_em_py(x, lo, hi, par, tol, maxiter, resp):
    """EM fit of a Gaussian peak over two smeared steps to ``x`` (every value in ``[lo, hi]``).

    Main body of :func:`vision.calibrate.gravity_from_heights`: the free-flight peak of the
    frames' second differences ``w N(mu, sg)`` over the triples a collision spoilt.  A collision
    at a uniformly distributed time inside a triple shifts its second difference by the
    velocity change times a uniform fraction of a frame, so each sign of kick makes a flat
    continuum that starts at the peak: ``cp Phi((x - mu) / sg)`` above it and ``(1 - w - cp)
    Phi(-(x - mu) / sg)`` below (smeared by the same noise), each normalised on the window.
    ``par = (mu, sg, w, cp)`` is the start and receives the fit; ``resp`` (``x``'s size)
    receives each value's probability of being in the peak.  The M-step updates ``mu`` and
    ``sg`` from the peak's responsibilities alone (the steps follow ``mu`` in the next E-step).
    The Gaussian is not truncated to the window (the caller keeps it >= 8 sg wide on each
    side).  Returns the iterations used (``maxiter`` when it did not converge to ``tol`` in
    ``mu`` and ``sg``, relative to ``sg``, and in the weights), or -1 when the peak collapsed.
    """
    n = x.shape[0]
    mu = par[0]
    sg = par[1]
    w = par[2]
    cp = par[3]
    isq = 1.0 / math.sqrt(2.0 * math.pi)
    r2 = math.sqrt(2.0)
    for it in range(maxiter):
        if not (sg > 0.0) or not (w > 0.0) or n == 0:
            return -1
        cm = max(1.0 - w - cp, 0.0)
        zp = _step_integral((hi - mu) / sg, sg) - _step_integral((lo - mu) / sg, sg)
        zm = _step_integral((mu - lo) / sg, sg) - _step_integral((mu - hi) / sg, sg)
        if not (zp > 0.0 and zm > 0.0):
            return -1
        a = w * isq / sg
        bp = cp / zp
        bm = cm / zm
        s0 = 0.0
        s1 = 0.0
        sp = 0.0
        for i in range(n):
            z = (x[i] - mu) / sg
            g = a * math.exp(-0.5 * z * z)
            up = bp * 0.5 * math.erfc(-z / r2)
            dn = bm * 0.5 * math.erfc(z / r2)
            tot = g + up + dn
            r = g / tot if tot > 0.0 else 0.0
            resp[i] = r
            s0 += r
            s1 += r * x[i]
            if tot > 0.0:
                sp += up / tot
        if not (s0 > 0.0):
            return -1
        mu_n = s1 / s0
        s2 = 0.0
        for i in range(n):
            d = x[i] - mu_n
            s2 += resp[i] * d * d
        sg_n = math.sqrt(s2 / s0)
        w_n = min(s0 / n, 1.0 - 1e-12)
        cp_n = min(sp / n, 1.0 - w_n)
        done = (abs(mu_n - mu) <= tol * sg and abs(sg_n - sg) <= tol * sg
                and abs(w_n - w) <= tol and abs(cp_n - cp) <= tol)
        mu = mu_n
        sg = sg_n
        w = w_n
        cp = cp_n
        par[0] = mu
        par[1] = sg
        par[2] = w
        par[3] = cp
        if done:
            return it + 1
    return maxiter

_find_runs = jit(_find_runs_py)
_fit_gauss = jit(_fit_gauss_py)
_fit_gauss4 = jit(_fit_gauss4_py)
_emit_row = jit(_emit_row_py)
# _process_runs_py calls _fit_gauss4 and _emit_row, which numba resolves to the compiled kernels;
# the pure-Python twin is the same code with the names bound to the Python references
_process_runs = jit(_process_runs_py)
_process_runs_pure = types.FunctionType(_process_runs_py.__code__,
                                        {**globals(), "_fit_gauss4": _fit_gauss4_py,
                                         "_emit_row": _emit_row_py},
                                        "_process_runs_pure")
_accumulate = jit(_accumulate_py)
_greedy_select = jit(_greedy_select_py)
_accumulate_selected = jit(_accumulate_selected_py)
_ndtr = jit(_ndtr_py)
_edge_obj = jit(_edge_obj_py)
_edge_fit = jit(_edge_fit_py)
_step_integral = jit(_step_integral_py)
_peak_em = jit(_peak_em_py)
_peak_em_pure = types.FunctionType(_peak_em_py.__code__,
                                   {**globals(), "_step_integral": _step_integral_py},
                                   "_peak_em_pure")
_edge_fit_pure = types.FunctionType(_edge_fit_py.__code__, {**globals(), "_edge_obj": _edge_obj_py},
                                    "_edge_fit_pure")
_temporal_median_u8 = jit(_temporal_median_u8_py)
# _detect_frames_py calls the compiled kernels above; its pure-Python twin the references
_detect_frames = jit(_detect_frames_py)
_detect_frames_pure = types.FunctionType(_detect_frames_py.__code__,
                                         {**globals(), "_repair": _repair_py,
                                          "_band_profile": _band_profile_py,
                                          "_find_runs": _find_runs_py,
                                          "_process_runs": _process_runs_pure},
                                         "_detect_frames_pure")

_PY = {"render_points": _render_points_py, "band_profile": _band_profile_py,
       "find_runs": _find_runs_py, "fit_gauss": _fit_gauss_py, "fit_gauss4": _fit_gauss4_py,
       "process_runs": _process_runs_pure, "accumulate": _accumulate_py,
       "temporal_median_u8": _temporal_median_u8_py, "repair": _repair_py,
       "free_rows": _free_rows_py, "edge_obj": _edge_obj_py, "edge_fit": _edge_fit_pure,
       "ndtr": _ndtr_py, "detect_frames": _detect_frames_pure,
       "peak_em": _peak_em_pure, "greedy_select": _greedy_select_py,
       "accumulate_selected": _accumulate_selected_py}
_NB = {"render_points": _render_points, "band_profile": _band_profile,
       "find_runs": _find_runs, "fit_gauss": _fit_gauss, "fit_gauss4": _fit_gauss4,
       "process_runs": _process_runs, "accumulate": _accumulate,
       "temporal_median_u8": _temporal_median_u8, "repair": _repair,
       "free_rows": _free_rows, "edge_obj": _edge_obj, "edge_fit": _edge_fit,
       "ndtr": _ndtr, "detect_frames": _detect_frames,
       "peak_em": _peak_em, "greedy_select": _greedy_select,
       "accumulate_selected": _accumulate_selected}


def kernel(name: str, engine: str = "numba"):
    """The kernel ``name`` for a resolved engine (``'python'`` or ``'numba'``)."""
    return (_PY if engine == "python" else _NB)[name]
