"""The drive-locked stage's rules on impact lists built here, with known answers."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings, strategies as st

from beadcol.acoustics.detect import Events, LockedSearch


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
