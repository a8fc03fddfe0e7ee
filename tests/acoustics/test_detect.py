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
