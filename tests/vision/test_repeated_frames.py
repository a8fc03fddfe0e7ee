"""A recorder's repeated frames are found spot for spot and nothing else is."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings, strategies as st

from beadcol.vision.profiles import _repeated_frames
from beadcol.vision.select import C_COLS, C_FRAME, C_MASS, C_S


def _table(rng, n_frames, n_spots):
    rows = []
    for f in range(n_frames):
        s = np.sort(rng.uniform(-300, 300, n_spots))
        r = np.zeros((n_spots, C_COLS))
        r[:, C_FRAME] = f
        r[:, C_S] = s
        r[:, C_MASS] = rng.uniform(800, 1200, n_spots)
        rows.append(r)
    return rows


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1), n_spots=st.integers(1, 12),
       repeat=st.sets(st.integers(1, 39), max_size=8))
def test_repeated_frames_are_found_and_only_they(seed, n_spots, repeat):
    rng = np.random.default_rng(seed)
    rows = _table(rng, 40, n_spots)
    for f in sorted(repeat):  # frame f copies frame f - 1 (itself perhaps a copy)
        rows[f] = rows[f - 1].copy()
        rows[f][:, C_FRAME] = f
    C = np.concatenate(rows)
    dup = _repeated_frames(C, 40, np.ones(40, bool))
    assert set(np.flatnonzero(dup)) == set(repeat)


def test_a_copy_with_its_own_noise_is_not_a_repeat():
    rng = np.random.default_rng(3)
    rows = _table(rng, 10, 6)
    rows[5] = rows[4].copy()
    rows[5][:, C_FRAME] = 5
    rows[5][:, C_S] += rng.normal(0, 0.01, 6)  # the same scene, filmed again
    dup = _repeated_frames(np.concatenate(rows), 10, np.ones(10, bool))
    assert not dup.any()


def test_a_still_picture_is_not_all_repeats():
    rows = _table(np.random.default_rng(4), 1, 5)
    C = np.concatenate([np.c_[np.full(5, f), r[:, 1:]] for f in range(20) for r in rows])
    assert not _repeated_frames(C, 20, np.ones(20, bool)).any()
