"""The drive-locked stage's rules on impact lists built here, with known answers."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings, strategies as st

from beadcol.acoustics.detect import Events
from beadcol.acoustics.locked import LockedSearch


def _search(phases_s, cycle_s):
    z = np.zeros(0)
    ev = Events(start_block=z.astype(np.int64), end_block=z.astype(np.int64), peak_ratio=z,
                block_samples=5, window_blocks=10, threshold_ratio=3.0, dof=20.0, alpha=0.01,
                energy=z, window_energy=z, floor=z)
    return LockedSearch(ev, 2, 0, 3.0, tuple(phases_s), cycle_s)


def _landings(rng, n_cycles=60, cycle_s=0.08, phases_s=(0.012, 0.058)):
    t = np.sort(np.concatenate([k * cycle_s + np.array(phases_s) + rng.normal(0, 50e-6, 2)
                                for k in range(n_cycles)]))
    return t, np.clip(rng.normal(0.9, 0.04, t.size), 0, 1)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1))
def test_mid_flight_clicks_that_ring_unlike_the_landings_are_found(seed):
    """Mid-flight clicks off both branches' phases ringing less like the template than
    the landings do (correlation 0.45-0.7 against the landings' 0.9 +- 0.04) are all
    found; no landing is; an off-branch click ringing like the landings is kept."""
    rng = np.random.default_rng(seed)
    t, rho = _landings(rng)
    extra = rng.uniform(0.03, 0.05, 12) + 0.08 * rng.integers(0, 60, 12)  # between branches
    t_all = np.concatenate([t, extra, [0.08 * 30 + 0.035]])
    rho_all = np.concatenate([rho, rng.uniform(0.45, 0.7, 12), [0.9]])
    odd = _search((0.012, 0.058), 0.08).mid_flight(t_all, rho_all)
    assert odd[t.size:t.size + 12].all()
    assert not odd[:t.size].any() and not odd[-1]


def test_not_phase_locked_nothing_is_mid_flight():
    rng = np.random.default_rng(2)
    t, rho = _landings(rng)
    s = _search((), 0.08)
    s.cycle_periods = None
    assert not s.mid_flight(t, rho * 0.1).any()


def _period2(rng, n_cycles=40, cycle_s=0.08, phases_s=(0.0166, 0.0229)):
    """Two branches 6.3 ms apart (period2w's short flight), each landing followed by
    chatter within 2 ms."""
    land = np.sort(np.concatenate([k * cycle_s + np.array(phases_s) + rng.normal(0, 30e-6, 2)
                                   for k in range(n_cycles)]))
    chatter = land[:, None] + np.sort(rng.uniform(0.2e-3, 2e-3, (land.size, 2)), axis=1)
    return land, np.sort(np.concatenate([land, chatter.ravel()]))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1))
def test_branch_anchored_grouping_is_the_chatter_rule_on_landings_and_chatter(seed):
    """Landings and their chatter alone: the anchored grouping is the chatter rule's,
    nothing demoted."""
    from beadcol.common.impacts import group_impacts
    rng = np.random.default_rng(seed)
    land, t = _period2(rng)
    starts, demoted = _search((0.0166, 0.0229), 0.08).impact_starts(t, 4e-3)
    assert np.array_equal(starts, group_impacts(t, 4e-3))
    assert np.allclose(t[starts], land) and not demoted.any()


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1))
def test_a_click_bridging_two_landings_does_not_merge_them(seed):
    """A click between the two landings 6.3 ms apart, within the 4-ms gap of both, chains
    them by the chatter rule; anchored on the branches each landing starts its impact.
    A burst 1.5 ms before a landing (off both branches) that runs into it is demoted and
    the landing starts the impact."""
    from beadcol.common.impacts import group_impacts
    rng = np.random.default_rng(seed)
    land, t = _period2(rng)
    k = rng.choice(land.size // 2, 8, replace=False)
    bridge = land[2 * k] + rng.uniform(2.6e-3, 3.6e-3, k.size)  # (before the second's)
    early = land[2 * k[4:]] - rng.uniform(1.3e-3, 1.8e-3, 4)
    t_all = np.sort(np.concatenate([t, bridge, early]))
    assert group_impacts(t_all, 4e-3).size < land.size
    starts, demoted = _search((0.0166, 0.0229), 0.08).impact_starts(t_all, 4e-3)
    assert np.allclose(t_all[starts], land)
    assert np.isin(t_all[demoted], early).all() and demoted.sum() == early.size


def test_impacts_inside_a_flight_whose_two_landings_were_found_are_not_landings():
    """Off-branch impacts between two found landings are flagged; one next to a landing
    not found is left (it may be that landing displaced); so is one before the first due
    landing inside the trace when the previous due time lies before the trace."""
    rng = np.random.default_rng(4)
    land, _ = _period2(rng)
    s = _search((0.0166, 0.0229), 0.08)
    mid = land[10:20:2] + 30e-3  # (mid-flight of the long flight)
    gone = 25  # a landing not found, and an impact 3 ms after its due time
    displaced = land[gone] + 3e-3
    edge = 0.005  # before the first landing; the due time before it is outside the trace
    found = np.delete(land, gone)
    t = np.sort(np.concatenate([found, mid, [displaced, edge]]))
    flag = s.between_landings(t, trace_s=40 * 0.08)
    assert set(np.round(t[flag], 6)) == set(np.round(np.concatenate([mid, [edge]]), 6))
    assert not flag[np.isin(t, found)].any()


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1))
def test_due_time_is_the_nearest_branch_instant(seed):
    """Times within 5 ms of a landing of either branch map to that landing's instant."""
    rng = np.random.default_rng(seed)
    s = _search((0.0166, 0.0229), 0.08)
    k = rng.integers(0, 40, 50)
    b = rng.integers(0, 2, 50)
    instant = 0.08 * k + np.array([0.0166, 0.0229])[b]
    dt = rng.uniform(-3e-3, 3e-3, 50)  # (nearer its own branch than the other, 6.3 ms away)
    assert np.allclose(s.due_time_s(instant + dt), instant, atol=1e-12)


def _faint_branch_trace(rng, faint_amp, *, fs=50_000.0, duration_s=3.0, cycle_s=0.08,
                        loud_s=0.0228, faint_s=0.0165, loud_amp=40.0):
    """White noise (sigma 1) with a loud landing at ``loud_s`` into each cycle and, when
    ``faint_amp`` > 0, a faint one at ``faint_s`` (3.5 kHz, 1 ms decay; jitter 20 us)."""
    n = int(duration_s * fs)
    x = rng.normal(0.0, 1.0, n)
    tk = np.arange(int(6e-3 * fs)) / fs
    ring = np.exp(-tk / 1e-3) * np.sin(2 * np.pi * 3500.0 * tk)
    for k in range(int(duration_s / cycle_s) + 1):
        for ph, a in ((loud_s, loud_amp), (faint_s, faint_amp)):
            i = int(round((k * cycle_s + ph + rng.normal(0, 20e-6)) * fs))
            if a > 0 and i + ring.size < n:
                x[i:i + ring.size] += a * ring
    return x, fs


def _first_pass(x, fs):
    from beadcol.acoustics.classify import click_features
    from beadcol.acoustics.condition import learn_band
    from beadcol.acoustics.detect import detect_events
    band = learn_band(x, fs)
    ev = detect_events(x, fs, band)
    return ev, np.sort(click_features(x, ev, band).onset_sample / fs)


def test_folded_energy_finds_a_branch_the_first_pass_misses():
    """A faint landing (peak 1.2 sigma: the first pass finds none of it) 6.3 ms before
    each loud one: the fold finds its branch, 6.3 ms before the loud one's within 0.3 ms,
    and the search then finds most of its landings; without the fold, none."""
    from beadcol.acoustics.locked import LockedSettings, locked_search
    x, fs = _faint_branch_trace(np.random.default_rng(3), 1.2)
    ev, t = _first_pass(x, fs)
    assert np.sum(np.abs(np.mod(t, 0.08) - 0.0165) < 1e-3) == 0
    got = locked_search(ev, t, fs, 25.0, gap_s=4e-3)
    assert len(got.branch_phases_s) == 2
    loud, faint = got.branch_phases_s
    assert abs(faint - loud + 6.3e-3) < 0.3e-3, got.branch_phases_s
    assert np.sum(np.abs(np.mod(got.due_s - faint + 0.04, 0.08) - 0.04) < 1e-3) >= 0.8 * 37
    assert len(locked_search(ev, t, fs, 25.0, gap_s=4e-3,
                             settings=LockedSettings(fold=False)).events) == 0


def test_folded_energy_finds_no_branch_in_noise_alone():
    """Loud landings only: in 10 traces the fold adds no branch (alpha 0.01 per trace)."""
    from beadcol.acoustics.locked import locked_search
    extra = 0
    for seed in range(10):
        x, fs = _faint_branch_trace(np.random.default_rng(100 + seed), 0.0)
        ev, t = _first_pass(x, fs)
        got = locked_search(ev, t, fs, 25.0, gap_s=4e-3)
        extra += len(got.branch_phases_s) - 1
    assert extra == 0


def test_due_times_follow_the_branch_not_one_landing_a_cycle_off():
    """A branch on a 80-ms cycle with one landing found 0.57 ms late (two ringing cycles):
    the missing landings next to it are due on the branch's phase, not shifted."""
    from beadcol.acoustics.locked import _branch_dues
    cyc = 0.08
    k = np.array([0, 1, 2, 3, 5, 6, 7, 9, 10])
    tb = 0.0165 + k * cyc
    tb[4] += 0.57e-3  # (cycle 5: found late)
    due = _branch_dues(tb, cyc, 0.0, 0.9)
    np.testing.assert_allclose(due, 0.0165 + np.array([4, 8, 11]) * cyc, atol=1e-12)
    at = _branch_dues(tb, cyc, 0.0, 0.9, at=np.array([0.0165 + 5 * cyc]))
    np.testing.assert_allclose(at, 0.0165 + 5 * cyc, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1))
def test_timing_slips_are_undone_and_nothing_else_moves(seed):
    """Two branches, impacts timed 30 us (sd) about their phase, coarse onsets 60 us
    about it: none moves.  Then one impact timed two ringing cycles (0.6 ms) late with
    its coarse onset on the phase takes its coarse onset plus the branch's move; one
    whose coarse onset is off too takes the branch's phase; the others stay."""
    from beadcol.acoustics.analysis import _unslip
    rng = np.random.default_rng(seed)
    s = _search((0.012, 0.058), 0.08)
    t = np.sort(np.concatenate([k * 0.08 + np.array([0.012, 0.058]) for k in range(40)]))
    timed = t + 50e-6 + rng.normal(0, 30e-6, t.size)
    coarse = t - 80e-6 + rng.normal(0, 60e-6, t.size)
    np.testing.assert_array_equal(_unslip(timed, coarse, s)[0], timed)
    bad = timed.copy()
    bad[10] += 0.6e-3
    bad[31] -= 0.6e-3
    coarse[31] += 0.7e-3
    got, n_coarse, n_phase = _unslip(bad, coarse, s)
    assert n_coarse + n_phase == 2 and n_phase >= 1
    assert abs(got[10] - t[10] - 50e-6) < 0.2e-3 and abs(got[31] - t[31] - 50e-6) < 0.1e-3
    keep = np.ones(t.size, bool)
    keep[[10, 31]] = False
    np.testing.assert_array_equal(got[keep], bad[keep])
    s.cycle_periods = None
    np.testing.assert_array_equal(_unslip(bad, coarse, s)[0], bad)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1), n=st.integers(1, 3000), nb=st.integers(1, 900),
       c=st.floats(-5e3, 5e3))
def test_fold_kernel_equals_its_reference(seed, n, nb, c):
    """``_kernels._fold_cycle`` and its Python reference give the same folds to the bit,
    and they are the folds by definition (bins of the phase ``j a - c`` modulo ``nb``)."""
    from beadcol.acoustics._kernels import kernels
    rng = np.random.default_rng(seed)
    s, e = rng.random(n) * 5, rng.random(n)
    mu = rng.random(n) + 0.5
    keep = rng.random(n) > 0.3
    a = nb / (nb + rng.uniform(-0.5, 0.5))
    outs = {}
    for engine in ("numba", "python"):
        o = [np.full(nb, np.nan) for _ in range(5)]
        kernels(engine).fold_cycle(s, mu, e, keep, 7.0, a, c, nb, *o)
        outs[engine] = o
    for x, y in zip(*outs.values()):
        np.testing.assert_array_equal(x, y)
    cnt, f, g, cnt_all, g_all = outs["numba"]
    ph = np.mod(np.arange(n) * a - c, nb)
    k = np.clip(np.floor(ph).astype(np.int64), 0, nb - 1)
    edge = np.abs(ph - np.round(ph)) < 1e-7  # (a phase stepped may round across a bin edge)
    if not edge.any():
        np.testing.assert_array_equal(cnt_all, np.bincount(k, minlength=nb))
        np.testing.assert_allclose(f, np.bincount(k[keep], (s / mu)[keep], minlength=nb),
                                   rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(g_all, np.bincount(k, e * 7.0 / mu, minlength=nb),
                                   rtol=1e-9, atol=1e-12)
    assert cnt_all.sum() == n and cnt.sum() == keep.sum()


def test_a_clock_drift_is_not_taken_for_slips():
    """A recorder's clock 40 ppm fast over 15 s moves the landings 0.6 ms off the stated
    drive's phases by the end: nothing moves; a slip of 0.3 ms at the end is still undone."""
    from beadcol.acoustics.analysis import _unslip
    rng = np.random.default_rng(4)
    s = _search((0.012, 0.058), 0.08)
    t = np.sort(np.concatenate([k * 0.08 + np.array([0.012, 0.058]) for k in range(187)]))
    t = t * (1 + 40e-6)
    timed = t + rng.normal(0, 5e-6, t.size)
    coarse = t - 80e-6 + rng.normal(0, 20e-6, t.size)
    got, n_coarse, n_phase = _unslip(timed, coarse, s)
    np.testing.assert_array_equal(got, timed)
    assert n_coarse == n_phase == 0
    bad = timed.copy()
    bad[-3] += 0.3e-3
    got, n_coarse, n_phase = _unslip(bad, coarse, s)
    assert n_coarse == 1 and abs(got[-3] - t[-3]) < 60e-6
