"""Choosing the beads among the spots: the kernels against their references and brute force,
the order-keeping assignment against exhaustive search, the profile with beads missing."""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from beadcol.vision import _kernels as K
from beadcol.vision.select import (FIT_WEIGHT, MISS_COST_SEEN, _assign, _bead_distributions,
                                    _fit_costs)


def _frames(rng, n_frames=40):
    counts = rng.integers(0, 9, n_frames)
    offsets = np.r_[0, np.cumsum(counts)].astype(np.int64)
    n = int(offsets[-1])
    s = np.sort(rng.uniform(0, 100, n))
    return offsets, rng.normal(size=n), s, (rng.random(n) < 0.8).astype(np.int64)


@pytest.mark.parametrize("seed", range(5))
def test_greedy_select_engines_agree_and_choose_a_maximal_spaced_set(seed):
    rng = np.random.default_rng(seed)
    offsets, key, s, ok = _frames(rng)
    gap, n_pick = 7.0, 4
    outs = []
    for eng in ("python", "numba"):
        out = np.full(s.size, 9, np.int64)
        total = K.kernel("greedy_select", eng)(offsets, key, s, ok, n_pick, gap, out)
        assert total == out.sum()
        outs.append(out)
    assert np.array_equal(*outs)
    out = outs[0]
    for f in range(offsets.size - 1):
        j = np.arange(offsets[f], offsets[f + 1])
        ch = j[out[j] == 1]
        assert ch.size <= n_pick and np.all(ok[ch] == 1)
        assert all(abs(s[a] - s[b]) >= gap for a, b in itertools.combinations(ch, 2))
        if ch.size < n_pick:  # every candidate left out clashes with a better one taken
            for i in j[(out[j] == 0) & (ok[j] == 1)]:
                assert any(abs(s[i] - s[c]) < gap and key[c] >= key[i] for c in ch)


def test_accumulate_selected_is_accumulate_frame_by_frame_to_the_bit():
    rng = np.random.default_rng(7)
    n_rows, sub = 120, 4
    H_ref = np.zeros((3, n_rows * sub))
    ys, kinds, sts, ens, offs, segs, blocks = [], [], [], [], [], [], []
    seg_len = 0
    for f in range(9):
        p = rng.normal(size=n_rows) + 2.0
        nd = int(rng.integers(1, 6))
        det = np.zeros((nd, K.DET_COLS))
        for k in range(nd):
            a = int(rng.integers(0, n_rows - 20))
            b = a + int(rng.integers(2, 15))
            det[k, K.DET_Y] = rng.uniform(a, b)
            det[k, K.DET_KIND] = rng.integers(0, 4)
            det[k, K.DET_START], det[k, K.DET_END] = a, b
            ys.append(det[k, K.DET_Y]); kinds.append(int(det[k, K.DET_KIND]))
            sts.append(a); ens.append(b); blocks.append(f // 3)
            offs.append(seg_len); segs.append(p[a:b].copy()); seg_len += b - a
        K.kernel("accumulate", "numba")(det, nd, p, sub, H_ref[f // 3])
    args = (np.array(ys), np.array(kinds, np.int64), np.array(sts, np.int64),
            np.array(ens, np.int64), np.array(offs, np.int64), np.concatenate(segs),
            np.array(blocks, np.int64), sub)
    for eng in ("python", "numba"):
        H = np.zeros_like(H_ref)
        K.kernel("accumulate_selected", eng)(*args, H)
        assert np.array_equal(H, H_ref)


def _assign_cost(lab, s, fit, base, top, d_px, tol, blind, cdf=None):
    """The cost _assign documents, of the increasing numbering ``lab`` of the beads found:
    written per bead not found (its room from its own neighbours found)."""
    N, k = fit.shape[1], s.size
    room = 0.85 * d_px
    found = dict(zip(lab, s))
    c = float(sum(fit[j, lab[j]] for j in range(k)))
    gaps = {}  # (lo, hi) of each run of numbers not found -> those numbers
    for n in range(N):
        if n in found:
            continue
        below = [q for q in found if q < n]
        above = [q for q in found if q > n]
        lo = found[max(below)] if below else base - room
        hi = found[min(above)] if above else np.inf
        gaps.setdefault((lo, hi, max(below) if below else -1), []).append(n)
    for (lo, hi, nb), ns in gaps.items():
        m = len(ns)
        if np.isfinite(lo) and hi - lo < (m + 1) * room - tol:
            return np.inf
        in_blind = any(b0 < hi and b1 > lo for b0, b1 in blind)
        hidden = in_blind or lo + m * room > top
        c += m * (0.1 if hidden else MISS_COST_SEEN)
        if cdf is not None and not in_blind:  # a blind room's odds are not charged
            edges, F = cdf
            for q, n in enumerate(ns):
                a, b = lo + (q + 1) * room, hi - (m - q) * room
                pb = 1.0 if not np.isfinite(b) else np.interp(b, edges, F[n])
                c -= FIT_WEIGHT * math.log(max(pb - np.interp(a, edges, F[n]), 1e-6))
    return c


def _brute_assign(s, fit, base, top, d_px, tol, blind, cdf=None):
    """Exhaustive search over every increasing numbering: the least cost and a numbering."""
    best, arg = np.inf, None
    for lab in itertools.combinations(range(fit.shape[1]), s.size):
        c = _assign_cost(lab, s, fit, base, top, d_px, tol, blind, cdf)
        if c < best - 1e-12:
            best, arg = c, lab
    return best, arg


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10 ** 6))
def test_assign_is_the_exhaustive_optimum(seed):
    rng = np.random.default_rng(seed)
    N = int(rng.integers(2, 7))
    k = int(rng.integers(1, N))
    d = 10.0
    s = np.sort(rng.uniform(0, 8 * d, k))
    last = np.sort(rng.uniform(0, 8 * d, N))
    last[rng.random(N) < 0.2] = np.nan
    blind = [(30.0, 45.0)] if rng.random() < 0.5 else []
    base = float(rng.uniform(-5, 5))
    top = float(rng.uniform(60, 120))
    dist = cdf = None
    if rng.random() < 0.7:  # bead distributions from fake complete frames
        Hc = np.sort(rng.uniform(0, 8 * d, (40, N)), axis=1)
        dist = _bead_distributions(Hc, np.ones(40, bool), base, d)
        cdf = (dist[0], dist[2])
        assert np.all(np.diff(dist[2], axis=1) >= 0) and np.allclose(dist[2][:, -1], 1)
    fit = _fit_costs(s, last, dist, d)
    assert fit.shape == (k, N) and np.all(np.isfinite(fit)) and np.all(fit >= 0)
    lab = _assign(s, fit, base, top, d, 2.0, blind, cdf)
    best, ref = _brute_assign(s, fit, base, top, d, 2.0, blind, cdf)
    assert np.all(np.diff(lab) > 0) and lab.min() >= 0 and lab.max() < N
    if np.isfinite(best):  # the least cost (equal costs are ties: either numbering is optimal)
        assert _assign_cost(tuple(lab), s, fit, base, top, d, 2.0, blind, cdf) <= best + 1e-9, (
            tuple(lab), ref)
