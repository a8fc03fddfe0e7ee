"""The event-driven simulation rendered by the forward model, analysed back.

The coupling lives in ``fitting.sim_audio`` (``acoustics`` never imports ``sim``).
The simulation groups its own plate impacts with ``common.impacts.group_impacts``;
the analyser must recover the same ``T_fl`` series and branches from the rendered
trace, within its timing accuracy (impact jitter of a few us at 20 dB).
"""
from __future__ import annotations

import numpy as np

from beadcol.acoustics import analyse_run, bifurcation_diagram
from beadcol.acoustics.synthetic import synthesize_trace
from beadcol.common.impacts import find_branches
from beadcol.fitting.sim_audio import simulate_collisions

F_HZ = 25.0


def _render_and_analyse(gamma, duration_s, folder, seed):
    run = simulate_collisions(gamma, frequency_hz=F_HZ, duration_s=duration_s, eps=0.6,
                              eps_plate=1.0, transient_periods=20)
    log = run.log
    tr = synthesize_trace(log.t_s, log.pair, log.v_rel_m_s, frequency_hz=F_HZ,
                          amplitude_mm=log.amplitude_mm, snr_db=20.0, t_start_s=run.t_start_s,
                          duration_s=duration_s, rng=np.random.default_rng(seed))
    return run, tr, analyse_run(tr.write_run(folder))


def test_same_instant_collisions_ring_together():
    """An LRV cascade logs many collisions at one instant: their ringing adds up."""
    kw = dict(frequency_hz=F_HZ, amplitude_mm=1.0, snr_db=30.0, t_start_s=0.0,
              duration_s=0.05, mode_jitter=0.0)
    one = synthesize_trace([0.01, 0.02], [0, 3], [0.4, 0.2], rng=np.random.default_rng(1), **kw)
    two = synthesize_trace([0.01, 0.01, 0.02, 0.02], [0, 0, 3, 3], [0.4, 0.4, 0.2, 0.2],
                           rng=np.random.default_rng(1), **kw)
    assert np.max(np.abs(one.clean_v)) > 0
    np.testing.assert_allclose(two.clean_v, 2 * one.clean_v, rtol=1e-12, atol=1e-15)
    assert two.truth["collisions"].tolist() == [2, 2]
    assert two.truth["kind"].tolist() == ["plate", "bead"]
    # a plate and a bead collision at one instant stay two clicks of their own kinds
    mixed = synthesize_trace([0.01, 0.01], [0, 3], [0.4, 0.2], rng=np.random.default_rng(1), **kw)
    assert mixed.truth["kind"].tolist() == ["plate", "bead"]
    assert bool(mixed.truth["impact"].iloc[0]) and not bool(mixed.truth["impact"].iloc[1])


def test_simulated_cascades_share_instants():
    run = simulate_collisions(4.1, frequency_hz=F_HZ, duration_s=0.5)
    t = run.log.t_s
    assert t.min() >= run.t_start_s and t.max() < run.t_start_s + 0.5
    assert np.sum(np.diff(t) == 0) > t.size // 2  # the block lands as one cluster


def test_analyser_recovers_the_simulated_flight_times(tmp_path):
    """The simulation's own flight times (Gamma 4.1, 2.5 s) recovered from its render:
    within 10 us RMS and 30 us at worst, period 2, its branches."""
    run, tr, res = _render_and_analyse(4.1, 2.5, tmp_path, seed=3)
    sim_tfl = run.flight_times_s
    assert sim_tfl.size > 40
    # the forward model's truth groups with the same rule: same impacts as the sim's
    np.testing.assert_allclose(tr.flight_times_s, sim_tfl, atol=1e-12)
    assert res.flight_times_s.size == sim_tfl.size
    d = res.flight_times_s - sim_tfl
    assert np.sqrt(np.mean(d ** 2)) < 10e-6 and np.max(np.abs(d)) < 30e-6
    assert res.period == 2
    np.testing.assert_allclose(res.branches_s, find_branches(sim_tfl, res.branch_tol_s),
                               atol=5e-6)


def test_bifurcation_sim_vs_analyser(tmp_path):
    """Fig. 11 in miniature: aluminium (eps = 0.6, N = 10) doubles its period near
    Gamma ~ 3.7, and the branches split further with Gamma -- the analyser sees the
    simulation's diagram."""
    gammas = (3.0, 3.6, 4.0, 4.3)
    results, sim_branches = [], []
    for k, g in enumerate(gammas):
        run, _, res = _render_and_analyse(g, 1.5, tmp_path / f"g{k}", seed=10 + k)
        results.append(res)
        sim_branches.append(find_branches(run.flight_times_s, res.branch_tol_s))
    diag = bifurcation_diagram(results)
    counts = [int((np.isclose(diag["gamma"], g)).sum()) for g in gammas]
    assert [b.size for b in sim_branches] == [1, 1, 2, 2]
    assert counts == [1, 1, 2, 2]
    for g, sb in zip(gammas, sim_branches):
        ab = diag.loc[np.isclose(diag["gamma"], g), "branch_s"].to_numpy()
        np.testing.assert_allclose(ab, sb, atol=10e-6)
    split = [np.ptp(sim_branches[2]), np.ptp(sim_branches[3])]
    assert split[1] > split[0] > 5e-3
    # period 1: T_fl = 1/f
    np.testing.assert_allclose(sim_branches[0], [1 / F_HZ], atol=10e-6)
