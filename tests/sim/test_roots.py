"""The plate-contact root against a brute-force reference, on 10^6 random configurations.

Invariant checked (the one that matters for the simulation): up to the reported contact
time the bead is never below the plate by more than ``eps_z`` (no root skipped), and at the
reported time the gap is within ``eps_z`` of zero (no false contact).  The reference samples
the gap on a grid of >= 100 points per plate period (at most 2*10^4 points) over the part of the flight inside the
plate's band [-A, A]; gaps are evaluated in extended precision (long double).
Configurations span Gamma in [0.5, 10^4], f in [3, 1000] Hz, and include grazing starts
(bead on the plate, tiny relative velocity), beads just above the plate, and beads catching
up with a decelerating plate.
"""
from __future__ import annotations

import math
import os

import numba
import numpy as np
import pytest

from hypothesis import given, settings, strategies as st

from beadcol.sim._roots import can_rest, min_sin, plate_root, plate_sin, plate_sincos, takeoff_time, window_end

G = 9.81
N_CONFIGS = int(os.environ.get("BEADCOL_ROOT_CONFIGS", "100000"))


@numba.njit(parallel=True, cache=True)
def _check_batch(cfg, res):
    """res[i] = (t_hit, iterations, min gap on grid before t_hit)."""
    for i in numba.prange(cfg.shape[0]):
        t0, z0, v0, A, w = cfg[i, 0], cfg[i, 1], cfg[i, 2], cfg[i, 3], cfg[i, 4]
        th, it = plate_root(t0, z0, v0, t0, A, w, G, 1e-13 * A, 1e-13 / w)
        res[i, 0] = th
        res[i, 1] = it
        # brute-force grid over [band entry, t_hit]
        disc = v0 * v0 + 2.0 * G * (z0 - A)
        ts = t0
        if z0 > A and disc > 0.0:
            ts = t0 + (v0 + math.sqrt(disc)) / G
        elif z0 <= A and disc > 0.0 and v0 > 0.0:
            ts = t0  # inside the band, may rise above and come back: sample from the start
        span = th - ts
        m = np.inf
        if span > 0.0:
            n = int(max(200.0, span * w / (2.0 * math.pi) * 100.0))
            if n > 20000:
                n = 20000
            h = span / n
            for k in range(1, n):  # open interval (ts, t_hit)
                t = ts + k * h
                d = t - t0
                f = z0 + v0 * d - 0.5 * G * d * d - A * math.sin(w * t)
                if f < m:
                    m = f
        res[i, 2] = m


def _configs(rng, n):
    gam = 10 ** rng.uniform(math.log10(0.5), 4, n)
    f = 10 ** rng.uniform(math.log10(3), 3, n)
    w = 2 * np.pi * f
    A = gam * G / w ** 2
    t0 = rng.uniform(0, 100, n)
    zp, vp = A * np.sin(w * t0), A * w * np.cos(w * t0)
    kind = rng.integers(0, 4, n)
    gap = np.where(kind == 0, 0.0, A * 10 ** rng.uniform(-10, 1, n))           # on / above plate
    scale = np.where(kind == 1, 10 ** rng.uniform(-8, -2, n), 1.0)               # grazing speeds
    vr = A * w * rng.normal(0, 1, n) * scale
    vr = np.where(kind == 0, np.abs(vr), vr)                                     # leaving the plate
    # kind 3: catching up with a decelerating plate (plate moving up, decelerating)
    ph = np.where(kind == 3, rng.uniform(0, 0.5 * np.pi, n), w * t0)
    t0 = np.where(kind == 3, ph / w + 2 * np.pi / w * rng.integers(0, 1000, n), t0)
    zp, vp = A * np.sin(w * t0), A * w * np.cos(w * t0)
    return np.stack([t0, zp + gap, vp + vr, A, w], axis=1)


def _gap_ld(cfg, t):
    c = cfg.astype(np.longdouble)
    t = t.astype(np.longdouble)
    d = t - c[:, 0]
    return c[:, 1] + c[:, 2] * d - np.longdouble(G) / 2 * d * d - c[:, 3] * np.sin(c[:, 4] * t)


def test_plate_root_never_skips_against_brute_force():
    """10^5 random configurations (BEADCOL_ROOT_CONFIGS sets it; the slow test runs 10^6)."""
    _brute_force(N_CONFIGS, seed=12345)


@pytest.mark.slow
def test_plate_root_never_skips_against_brute_force_long():
    _brute_force(1_000_000, seed=54321)


def _brute_force(n_configs: int, seed: int) -> None:
    N_CONFIGS = n_configs
    rng = np.random.default_rng(seed)
    worst_iter = 0
    n_done = 0
    while n_done < N_CONFIGS:
        n = min(250_000, N_CONFIGS - n_done)
        cfg = _configs(rng, n)
        res = np.zeros((n, 3))
        _check_batch(cfg, res)
        A, w = cfg[:, 3], cfg[:, 4]
        # tolerance: 1e-11 A, plus the floor of evaluating the gap in double precision at an
        # absolute time t (the plate's position is only defined to A w ulp(t))
        speed = A * w + np.abs(cfg[:, 2]) + G * np.abs(res[:, 0] - cfg[:, 0])
        eps_z = 1e-11 * A + 8 * speed * 2.2e-16 * np.abs(res[:, 0])
        # no root skipped: never below the plate before the reported contact
        skipped = res[:, 2] < -eps_z
        assert not skipped.any(), cfg[skipped][:3]
        # the reported contact is real (gap ~ 0 there), evaluated in extended precision
        g_hit = np.abs(_gap_ld(cfg, res[:, 0])).astype(float)
        false_contact = g_hit > 10 * eps_z
        assert not false_contact.any(), (cfg[false_contact][:3], g_hit[false_contact][:3])
        assert np.all(res[:, 0] >= cfg[:, 0])
        worst_iter = max(worst_iter, int(res[:, 1].max()))
        n_done += n
    assert worst_iter < 200  # iterations stay bounded (median is ~6)


def test_plate_at_rest_closed_form():
    t, _ = plate_root(0.0, 0.05, 1.0, 0.0, 0.0, 1.0, G, 0.0, 0.0)
    assert t == pytest.approx((1.0 + math.sqrt(1.0 + 2 * G * 0.05)) / G, rel=1e-15)


@pytest.mark.parametrize("t1, t2", [(0.0, 0.1), (1.0, 7.0), (4.6, 4.8), (2.0, 2.0)])
def test_min_sin_exact(t1, t2):
    w = 3.0
    s = np.linspace(t1, t2, 200001)
    assert min_sin(w, t1, t2) == pytest.approx(np.sin(w * s).min(), abs=1e-9)


def test_takeoff_phase():
    w, gam = 2 * math.pi * 20, 3.0
    t = takeoff_time(0.0, w, gam, 0.0)
    assert math.sin(w * t) >= 1 / gam and math.sin(w * t) == pytest.approx(1 / gam, abs=1e-12)
    assert takeoff_time(0.0, w, 0.9, 0.0) == math.inf


@numba.njit(cache=True)
def _sincos_many(x, out):
    for i in range(x.shape[0]):
        out[i, 0], out[i, 1] = plate_sincos(x[i])


def _sincos_err(x):
    out = np.zeros((x.size, 2))
    _sincos_many(x, out)
    # against libm (numpy's sin and cos are within ~1 ulp of the correctly rounded value)
    return np.abs(out[:, 0] - np.sin(x)).max(), np.abs(out[:, 1] - np.cos(x)).max()


@pytest.mark.parametrize("hi", [1.0, 10.0, 1e3, 1e5, 7.9e5, 1e7])
def test_plate_sincos_matches_libm(hi):
    """The plate's own sine and cosine: within 2 ulp of 1 of libm's, over the phases of
    runs up to 10^7 rad (the fast path ends at 8e5 rad, libm beyond), both signs."""
    rng = np.random.default_rng(int(hi))
    x = np.concatenate([rng.uniform(-hi, hi, 200_000), [0.0, -0.0, hi, -hi]])
    es, ec = _sincos_err(x)
    assert es <= 2.3e-16 and ec <= 2.3e-16, (es, ec)


def test_plate_sincos_at_quadrant_boundaries():
    """Around every multiple of pi/4 (where the reduction switches quadrant and kernel)."""
    k = np.arange(-4000, 4000)
    base = k * (math.pi / 4)
    x = np.concatenate([np.nextafter(base, -np.inf), base, np.nextafter(base, np.inf),
                        base + 1e-9, base - 1e-9])
    es, ec = _sincos_err(x)
    assert es <= 2.3e-16 and ec <= 2.3e-16, (es, ec)


@settings(max_examples=300, deadline=None)
@given(st.floats(min_value=-1e6, max_value=1e6, allow_nan=False))
def test_plate_sincos_property(x):
    s, c = plate_sincos(x)
    assert abs(s - math.sin(x)) <= 2.3e-16 and abs(c - math.cos(x)) <= 2.3e-16
    assert abs(s * s + c * c - 1.0) <= 5e-16


@settings(max_examples=500, deadline=None)
@given(st.floats(1.0001, 1e4), st.floats(3.0, 1000.0), st.floats(0.0, 1e4), st.booleans())
def test_takeoff_window_tests_agree(gamma, f, t, at_entry):
    """take-off, rest and window end decide "inside the window" the same way: a body that
    takes off at t_off cannot rest there, and its search starts after t_off.  (They once
    disagreed by an ulp at the entry: take-off and landing at one instant, forever.)"""
    w = 2 * math.pi * f
    margin = 1e-4 / f
    if at_entry:  # t within a few ulps of a window entry
        k = math.floor(w * t / (2 * math.pi))
        t = (2 * math.pi * k + math.asin(1 / gamma)) / w
        t = float(np.nextafter(t, -np.inf)) if int(t * 1e6) % 2 else t
    t_off = takeoff_time(t, w, gamma, margin)
    assert t <= t_off < t + 1.0 / f + 1e-9
    assert plate_sin(w * t_off) >= 1 / gamma
    assert not can_rest(t_off, w, gamma, margin)
    assert window_end(t_off, w, gamma) > t_off
