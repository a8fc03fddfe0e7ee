"""The drive-locked search's joint test of a branch's windows (acoustics/_matched.py):
the window maximum's tail (Rice) against simulated noise, the branch mixture's chance
of no landing, the windows taken within the false-landing budget, and a branch's own
stack against the other branch's template."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings, strategies as st

from beadcol.acoustics._matched import (MatchedFilter, landing_posterior, matched_filter,
                                        take_within, window_max_sf)

FS = 50_000.0


def _click(f1=4e3, f2=9e3, w2=0.6, n=int(2e-3 * FS)):
    t = np.arange(n) / FS
    return np.exp(-t / 0.5e-3) * np.sin(2 * np.pi * f1 * t) + w2 * np.exp(-t / 0.3e-3) * np.sin(
        2 * np.pi * f2 * t)


def test_window_maximum_tail_matches_simulated_noise():
    """White noise through a unit-norm ringing template: the chance that the output's
    largest value over windows of 1, 3, 7 lags exceeds 2.5 and 3 is the formula's
    within 15 % (every window of 2.4 million samples of noise)."""
    rng = np.random.default_rng(11)
    tpl = _click()
    tpl /= np.linalg.norm(tpl)
    mf = MatchedFilter(y=np.zeros(1), kernel=tpl, kernel_lead=0, sigma=1.0, size=1,
                       lead_samples=0, landings=5, template=tpl)
    z = np.correlate(rng.normal(size=2_400_000), tpl, mode="valid")
    for lags in (1, 3, 7):
        win = np.lib.stride_tricks.sliding_window_view(z, lags)[::lags]
        top = win.max(axis=1)
        for u in (2.5, 3.0):
            want = float(window_max_sf(u, lags, mf.rate_per_lag))
            got = float(np.mean(top > u))
            assert abs(got - want) < 0.15 * want, (lags, u, got, want)


def test_posterior_counts_the_empty_cycles():
    """A branch whose cycles hold landings of output ~N(4.5, 1), one in ten empty (the
    window maximum over noise alone): the windows' chances of holding no landing sum to
    the number of empty cycles within 25 %, and are larger on the empty ones (median)
    than the landings' by a factor of 100."""
    rng = np.random.default_rng(5)
    k, lags = 400, 5
    empty = rng.random(k) < 0.1
    z = np.where(empty, np.max(rng.normal(size=(k, lags)), axis=1), rng.normal(4.5, 1.0, k))
    p = landing_posterior(z, np.full(k, lags), rng.normal(5.5, 1.0, 30), 0.12)
    assert abs(p.sum() - empty.sum()) < 0.25 * empty.sum()
    assert np.median(p[empty]) > 100 * np.median(p[~empty])


@settings(max_examples=25, deadline=None)
@given(mu=st.floats(2.0, 12.0), s=st.floats(0.3, 3.0), k=st.integers(3, 60),
       lags=st.integers(1, 15), seed=st.integers(0, 2 ** 31 - 1))
def test_posterior_falls_as_the_output_rises(mu, s, k, lags, seed):
    """Whatever the branch, a window's chance of holding no landing does not rise with its
    output (from 1 up), and lies in [0, 1]."""
    rng = np.random.default_rng(seed)
    zl = rng.normal(mu, s, k)
    zw = np.sort(np.concatenate([rng.normal(mu, s, 20), np.linspace(1.0, mu + 4 * s, 50)]))
    p = landing_posterior(zw, np.full(zw.size, lags), zl, 0.12)
    assert np.all((p >= 0) & (p <= 1))
    assert np.all(np.diff(p[zw >= 1.0]) <= 1e-12)


def test_windows_taken_hold_at_most_alpha_false_landings():
    """Branches of 40 cycles with landings of output ~N(4, 1.2) in a random 70-100 % of
    them: over 2000 simulated branches, the windows taken hold on average no more empty
    cycles than the budget 0.01 allows (within its Monte Carlo error), and more landings
    than a test of each window alone at the same budget (Bonferroni over the windows)
    takes."""
    rng = np.random.default_rng(2)
    from scipy.optimize import brentq
    false, found, alone = 0, 0, 0
    runs, lags, alpha = 2000, 5, 0.01
    for _ in range(runs):
        occ = rng.uniform(0.7, 1.0)
        full = rng.random(40) < occ
        z = np.where(full, rng.normal(4.0, 1.2, 40), np.max(rng.normal(size=(40, lags)), axis=1))
        known = full & (z > 5.0)  # (the first pass found the loudest)
        p = landing_posterior(z[~known], np.full((~known).sum(), lags), z[known], 0.12)
        took = take_within(p, alpha)
        false += int(np.sum(took & ~full[~known]))
        found += int(np.sum(took & full[~known]))
        m = int((~known).sum())
        u = brentq(lambda x: m * float(window_max_sf(x, lags, 0.12)) - alpha, 0.0, 10.0)
        alone += int(np.sum((z[~known] > u) & full[~known]))
    assert false / runs <= alpha + 3 * np.sqrt(alpha / runs)
    assert found > 1.1 * alone


def test_take_within_keeps_the_budget():
    p = np.array([0.004, 0.0001, 0.5, 0.003, 0.004])
    np.testing.assert_array_equal(take_within(p, 0.01), [True, True, False, True, False])
    assert not take_within(p, 0.0).any()


def test_a_branch_own_stack_beats_the_other_branch_template():
    """Loud landings of one waveform, faint ones of another (other mode weights): the
    faint ones' own stack (placed by the loud template's filter) gives them a larger
    output than the loud template's, and its spread over the segments with no click
    is 1 within 15 %."""
    rng = np.random.default_rng(4)
    n = 200_000
    y = rng.normal(size=n)
    loud_at = 1000 + 4000 * np.arange(48)
    faint_at = loud_at + 2000
    loud, faint = _click(), _click(f1=5e3, f2=9e3, w2=1.6)
    for i in loud_at:
        y[i:i + loud.size] += 25 * loud
    for i in faint_at:
        y[i:i + faint.size] += 1.2 * faint
    mf = matched_filter(y, FS, loud_at, length_s=2e-3)
    clicks = np.concatenate([loud_at, faint_at])
    own = mf.restack(faint_at, length_s=2e-3, sample_rate_hz=FS,
                     outside=(clicks - 100, clicks + 2 * loud.size))
    assert own is not None
    z_mf = mf.peak_values(faint_at, 3)[1]
    z_own = own.peak_values(faint_at, 3)[1]
    assert np.median(z_own) > 1.2 * np.median(z_mf)
    gaps = np.concatenate([np.arange(i + 400, i + 1500) for i in faint_at[:-1]])
    zq = own.z[gaps]
    assert 0.85 < np.std(zq) < 1.15
