"""Classification rules on click lists built here, with known answers."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from beadcol.acoustics.classify import find_echoes


def _room(rng, delays_s, gains, n_clicks=60, weak_path_min=0.5):
    """Click times and amplitudes: sources 25-45 ms apart with amplitudes spread over
    20 dB, each followed by its echo at every path's delay x gain, a path's echo kept only
    where it stays above ``weak_path_min`` (what a detector would hear)."""
    t0 = np.cumsum(rng.uniform(25e-3, 45e-3, n_clicks))
    a0 = 10 ** rng.uniform(0, 1, n_clicks)
    t, a, echo = [t0], [a0], [np.zeros(n_clicks, bool)]
    for d, g in zip(delays_s, gains):
        keep = a0 * g >= weak_path_min
        t.append(t0[keep] + d + rng.normal(0, 0.05e-3, keep.sum()))
        a.append(a0[keep] * g)
        echo.append(np.ones(keep.sum(), bool))
    t, a, echo = map(np.concatenate, (t, a, echo))
    o = np.argsort(t)
    return t[o], a[o], echo[o]


def test_every_path_of_a_room_is_found():
    """Three paths (6.3, 9.0, 19.5 ms; gains 0.15, 0.1, 0.08): the weaker paths' echoes
    are heard only behind the loudest clicks; their echoes are found (behind the source
    or behind an earlier echo of it), no source is taken for an echo; the strongest path
    alone leaves the weaker paths' echoes as clicks."""
    rng = np.random.default_rng(11)
    t, a, is_echo = _room(rng, (6.3e-3, 9.0e-3, 19.5e-3), (0.15, 0.1, 0.08))
    e = find_echoes(t, a, min_delay_s=4e-3)
    assert e.delay_s == pytest.approx(6.3e-3, abs=0.2e-3)
    assert 2 <= len(e.delays_s) <= 3
    assert not np.any(e.is_echo & ~is_echo)
    assert np.mean(e.is_echo[is_echo]) >= 0.95
    one = find_echoes(t, a, min_delay_s=4e-3, max_paths=1)
    assert np.mean(one.is_echo[is_echo]) < 0.8


def test_clicks_at_a_fixed_lag_behind_clicks_without_a_heard_echo_are_not_echoes():
    """Quieter clicks at one fixed lag behind the quieter sources -- those whose
    strongest-path echo is not heard -- are landings, not a weaker path of the room."""
    rng = np.random.default_rng(5)
    t, a, is_echo = _room(rng, (6.3e-3,), (0.3,))
    src = np.flatnonzero(~is_echo & (a * 0.3 < 0.5))  # (their echo too faint to be heard)
    assert src.size >= 10
    t2 = np.concatenate([t, t[src] + 14e-3])
    a2 = np.concatenate([a, 0.8 * a[src]])
    o = np.argsort(t2)
    e = find_echoes(t2[o], a2[o], min_delay_s=4e-3)
    assert len(e.delays_s) == 1 and e.delay_s == pytest.approx(6.3e-3, abs=0.2e-3)
    assert not e.is_echo[o >= t.size].any()


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1))
def test_no_room_no_echo(seed):
    """Clicks 25-45 ms apart with no reflection: no path found, no click an echo."""
    rng = np.random.default_rng(seed)
    t, a, _ = _room(rng, (), ())
    e = find_echoes(t, a, min_delay_s=4e-3)
    assert e.delay_s is None and not e.is_echo.any()


def _bursts(rng, t_end_s, n_bursts=3, per_burst=40):
    """Background bursts: ``per_burst`` clicks of random loudness within 50-300 ms each."""
    t, a = [], []
    for _ in range(n_bursts):
        t0, dur = rng.uniform(0, t_end_s), rng.uniform(0.05, 0.3)
        t.append(t0 + np.sort(rng.uniform(0, dur, per_burst)))
        a.append(10 ** rng.uniform(-0.5, 0.7, per_burst))
    return np.concatenate(t), np.concatenate(a)


@pytest.mark.parametrize("seed", [3, 8, 21])
def test_a_weak_path_is_found_above_the_chance_pairs_of_bursts(seed):
    """Three paths (6.3, 11.7, 17.9 ms; gains 0.15, 0.08, 0.05) and three bursts of 40
    clicks each, whose chance pairs fill every lag: the weakest path's echoes (heard behind
    the loudest sources only) are still found -- their count stands above the chance
    pairs' Poisson spread.  A source is taken for an echo only by chance, inside a
    burst's reach (within 25 ms after a louder burst click at a path's lag): at most 2
    of the 80."""
    rng = np.random.default_rng(seed)
    t, a, is_echo = _room(rng, (6.3e-3, 11.7e-3, 17.9e-3), (0.15, 0.08, 0.05), n_clicks=80,
                          weak_path_min=0.3)
    tb, ab = _bursts(rng, t.max())
    t2, a2 = np.concatenate([t, tb]), np.concatenate([a, ab])
    src = np.concatenate([~is_echo, np.zeros(tb.size, bool)])
    echo = np.concatenate([is_echo, np.zeros(tb.size, bool)])
    o = np.argsort(t2)
    e = find_echoes(t2[o], a2[o], min_delay_s=4e-3)
    assert len(e.delays_s) == 3
    assert sorted(round(d * 1e3) for d in e.delays_s) == [6, 12, 18]
    bad = t2[o][e.is_echo & src[o]]
    assert bad.size <= 2 and all(np.any((tb < x) & (tb > x - 25e-3)) for x in bad)
    assert np.mean(e.is_echo[echo[o]]) >= 0.9


def test_a_landing_at_the_echo_lag_behind_a_louder_click_of_the_other_class_is_kept():
    """A room's echo (6.3 ms, gain 0.3) of every click; then landings placed at that lag
    (+-0.5 ms) behind louder bead-bead clicks, and louder ones at that lag behind
    landings: by lag and loudness alone the first are echoes (the pairs' test votes for
    them), but an echo repeats a click of its own class and at the path's gain, so
    neither kind is an echo; the room's echoes stay echoes."""
    rng = np.random.default_rng(8)
    t, a, is_echo = _room(rng, (6.3e-3,), (0.3,), n_clicks=200)
    plate = rng.random(t.size) < 0.5
    src = np.flatnonzero(~is_echo)
    plate[is_echo] = False
    # each echo takes its source's class
    for j in np.flatnonzero(is_echo):
        i = src[np.argmin(np.abs(t[src] + 6.3e-3 - t[j]))]
        plate[j] = plate[i]
    beads = src[~plate[src]][:25]
    landings = src[plate[src]][:25]
    t_new = np.concatenate([t[beads] + 6.3e-3 + rng.uniform(-0.5e-3, 0.5e-3, beads.size),
                            t[landings] + 6.3e-3 + rng.uniform(-0.5e-3, 0.5e-3, landings.size)])
    a_new = np.concatenate([0.9 * a[beads], 0.95 * a[landings]])
    p_new = np.concatenate([np.ones(beads.size, bool), np.ones(landings.size, bool)])
    tt = np.concatenate([t, t_new])
    aa = np.concatenate([a, a_new])
    pp = np.concatenate([plate, p_new])
    new = np.arange(tt.size) >= t.size
    o = np.argsort(tt)
    e = find_echoes(tt[o], aa[o], min_delay_s=4e-3)
    assert e.delay_s == pytest.approx(6.3e-3, abs=0.2e-3)
    kept = e.of_like_class(pp[o])
    is_new = new[o]
    room = np.concatenate([is_echo, np.zeros(t_new.size, bool)])[o]
    assert not kept[is_new].any()
    assert np.mean(kept[room]) >= 0.9
    # by lag and loudness alone many of the new clicks would be echoes
    assert np.mean(e.is_echo[is_new]) >= 0.5
