"""The simulation against the paper's published results (Luding et al. 1994)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from beadcol.sim import InvariantError, Observables, SimParams, simulate
from beadcol.sim import _kernels as K


def _queue(n):
    L = 1 << max(1, math.ceil(math.log2(n + 1)))
    return np.zeros(2 * L), np.zeros(2 * L, dtype=np.int64)


def _cascade(v, vp, eps, epsp, method, vc=0.0, tree_min=K.LRV_TREE_MIN):
    """Resolve one collision of beads 0..n-1 with the plate (contacts 0..n-1)."""
    u = np.array(v, dtype=float)
    n = u.size
    ist = np.zeros(K.N_IST, dtype=np.int64)
    dv = np.zeros(n + 2)
    coll = np.zeros((1, 3))
    K.resolve(0, 0, n - 1, 0, u, vp, eps, epsp, vc, method, 100000, 0.0, 0, coll, ist, dv,
              np.zeros(2 * n + 4, dtype=np.int64), *_queue(n), tree_min)
    return u


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-2, 2), min_size=1, max_size=60), st.floats(0.0, 1.0),
       st.floats(0.0, 1.0), st.floats(-1, 1), st.sampled_from([0.0, 1e-6, 1e-3]))
def test_lrv_tree_and_candidate_list_pick_the_same_collisions(v, eps, epsp, vp, vc):
    """LRV's two selection structures (list for small contact sets, tree for large) give
    bit-identical cascades."""
    a = _cascade(v, vp, eps, epsp, 0, vc, tree_min=10 ** 9)
    b = _cascade(v, vp, eps, epsp, 0, vc, tree_min=0)
    np.testing.assert_array_equal(a, b)


def test_lrv_equals_icw_for_small_x():
    """Paper, App. A: a 5-bead cluster hitting the plate, eps = 0.9, eps_p = 1: LRV and ICW
    agree to better than 1e-10 m/s; for eps = 0.6 the collision waves interfere and differ."""
    v = np.full(5, -0.5)
    a = _cascade(v, 0.0, 0.9, 1.0, 0)
    b = _cascade(v, 0.0, 0.9, 1.0, 1)
    assert np.max(np.abs(a - b)) < 1e-10
    # both leave every contact separating (dv <= 0) and the column's momentum gained is
    # the plate's impulse only
    for u in (a, b):
        assert np.all(np.diff(u) >= -1e-12) and u[0] >= -1e-12


@pytest.mark.parametrize("n, eps", [(10, 0.6), (6, 0.6), (5, 0.3), (20, 0.9)])
def test_lrv_differs_from_icw_for_large_x(n, eps):
    """For large X = (N-1)(1-eps) later collision waves catch up with earlier ones: LRV
    (largest approach speed first) and ICW (waves from the plate, one after the other)
    collide adjacent pairs in a different causal order and the outcomes differ, by
    1e-4..1e-1 m/s after a 0.5 m/s impact (v_c = 5e-5 m/s).  With eps = 0.9 and N <= 10
    (small X) they are bit-identical (see above and the next test)."""
    v = np.full(n, -0.5)
    a = _cascade(v, 0.0, eps, 1.0, 0, vc=5e-5)
    b = _cascade(v, 0.0, eps, 1.0, 1, vc=5e-5)
    assert np.max(np.abs(a - b)) > 1e-5
    for u in (a, b):  # both end with no contact approaching faster than v_c
        assert np.all(np.diff(u) >= -5e-5 * (1 + 1e-9)) and u[0] >= -5e-5


@pytest.mark.parametrize("n", [5, 8, 10])
def test_lrv_equals_icw_bitwise_for_small_x(n):
    v = np.full(n, -0.5)
    a = _cascade(v, 0.0, 0.9, 1.0, 0, vc=5e-5)
    b = _cascade(v, 0.0, 0.9, 1.0, 1, vc=5e-5)
    np.testing.assert_array_equal(a, b)


@pytest.mark.xfail(strict=True, reason="known, issue 2 item 4, the paper's exact case: for N = 5, "
                   "eps = 0.6 (eps_p = 1 or 0.6, plate at rest or moving) LRV and ICW both perform "
                   "5 full collision waves in the same causal order of adjacent pairs (only "
                   "commuting, non-adjacent collisions are reordered), so the outcomes are "
                   "bit-identical; also for two other readings of Eq. A1 (unconditional "
                   "transfer-matrix waves; waves that stop at the first separating pair).  They "
                   "differ from X ~ 2 on (N = 6, eps = 0.6; N = 5, eps = 0.3): see the test above")
def test_lrv_differs_from_icw_paper_case_n5_eps06():
    v = np.full(5, -0.5)
    a6 = _cascade(v, 0.0, 0.6, 1.0, 0, vc=5e-5)
    b6 = _cascade(v, 0.0, 0.6, 1.0, 1, vc=5e-5)
    assert np.max(np.abs(a6 - b6)) > 1e-5


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(-2, 2), min_size=2, max_size=12), st.floats(0.0, 1.0),
       st.sampled_from([0, 1]))
def test_cascade_conserves_momentum_and_never_gains_energy(v, eps, method):
    """Bead-bead cascades (no plate): momentum conserved, energy non-increasing, and on exit
    no contact approaches faster than v_c."""
    u = np.array(v, dtype=float)
    n = u.size
    ist = np.zeros(K.N_IST, dtype=np.int64)
    dv = np.zeros(n + 2)
    coll = np.zeros((1, 3))
    p0, e0 = u.sum(), (u ** 2).sum()
    vc = 1e-6
    K.resolve(1, 1, n - 1, 0, u, 0.0, eps, 1.0, vc, method, 1_000_000, 0.0, 0, coll, ist, dv,
              np.zeros(2 * n + 4, dtype=np.int64), *_queue(n), K.LRV_TREE_MIN)
    assert u.sum() == pytest.approx(p0, abs=1e-12 * n)
    assert (u ** 2).sum() <= e0 * (1 + 1e-12) + 1e-15
    if ist[K.I_LRV_CAPPED] == 0:
        assert np.all(u[:-1] - u[1:] <= vc * (1 + 1e-9))


def _peak_fraction(x, spp):
    """Share of the c.m. spectrum's power within 2 bins of multiples of f/4."""
    x = x - x.mean()
    P = np.abs(np.fft.rfft(x * np.hanning(x.size))) ** 2
    P[0] = 0
    mask = np.zeros(P.size, bool)
    for m in np.arange(0.25, spp / 2, 0.25):
        i = int(round(m * x.size / spp))
        mask[max(i - 2, 0):i + 3] = True
    return P[mask].sum() / P.sum(), P


def test_fig3_three_regimes():
    """N=10, eps=0.92, eps_p=1, f=20 Hz: Gamma=8 fluidized (continuous c.m. spectrum),
    Gamma=2 harmonics and subharmonics, Gamma=1.5 locked with a period-doubling peak."""
    frac = {}
    spec = {}
    for g in (8.0, 2.0, 1.5):
        p = SimParams.from_gamma(g, frequency_hz=20.0, beads=10, eps=0.92)
        r = simulate(p, periods=2 * 328 + 20, transient_periods=328, seed=1,
                     observables=Observables(cm_samples=True, sample_per_period=25))
        x = r.cm_samples_m[:2 ** 13]
        assert x.size == 2 ** 13
        frac[g], spec[g] = _peak_fraction(x, 25)
    assert frac[8.0] < 0.1
    assert frac[2.0] > 0.2
    assert frac[1.5] > 0.9


def test_fig3_gamma_1p5_period_doubled_state():
    """Gamma = 1.5 (Fig. 3c): the locked column has a sub-harmonic f/2 peak.

    Here a period-1 and a period-2 locked state coexist: which one a run settles in depends
    on its initial velocities (about half of the seeds each; unchanged over 2000 periods of
    transient).  Every run must be locked, and the period-doubled state must be reached."""
    p = SimParams.from_gamma(1.5, frequency_hz=20.0, beads=10, eps=0.92)
    i_half = int(round(0.5 * 2 ** 13 / 25))
    half_share = []
    for seed in range(1, 7):
        r = simulate(p, periods=2 * 328 + 20, transient_periods=328, seed=seed,
                     observables=Observables(cm_samples=True, sample_per_period=25))
        frac, P = _peak_fraction(r.cm_samples_m[:2 ** 13], 25)
        assert frac > 0.9
        half_share.append(P[i_half - 2:i_half + 3].sum() / P.sum())
    assert sum(h > 1e-3 for h in half_share) >= 2


def test_fig4_lambda_collapses_across_frequencies():
    """Fig. 4: at fixed Gamma, lambda does not depend on f.  One 4000-period run scatters by
    1-2 % (sd over seeds), so a single seed per frequency made a 3 % range a coin toss on
    any rounding change; the mean of 8 seeds has a standard error of ~0.5 %."""
    lam = []
    for f in (10.0, 20.0, 40.0):
        p = SimParams.from_gamma(20.0, frequency_hz=f, beads=10, eps=0.92)
        lam.append(np.mean([simulate(p, periods=4000, seed=s).lambda_ for s in range(1, 9)]))
    assert np.ptp(lam) / np.mean(lam) < 0.03


@pytest.mark.slow
@pytest.mark.parametrize("n, eps, gamma", [(10, 0.99, 20.0), (20, 0.995, 50.0)])
def test_eq14_height_for_small_x(n, eps, gamma):
    """h_cm - h_cm0 = 4/(3X) (A w)^2 / g within 5% for X < 0.1 (eps_p = 1: X = (N-1)(1-eps))."""
    p = SimParams.from_gamma(gamma, frequency_hz=20.0, beads=n, eps=eps)
    assert p.x_dissipation < 0.1
    r = simulate(p, periods=200_000, seed=1)
    pred = 4 / (3 * p.x_dissipation) * p.plate_speed_m_s ** 2 / p.g_m_s2
    assert r.steady["transient_over_tau_d"] > 10
    assert r.dh_cm_m == pytest.approx(pred, rel=0.05)


def test_fig15_results_independent_of_v_cut_below_default():
    """N=10, A w = 0.25 m/s, eps = 0.9, eps_p = 1: h_cm, tau_D, lambda do not depend on v_c."""
    A = 0.25 / (2 * math.pi * 20)
    out = []
    for vc in (None, 2.5e-6, 2.5e-7):
        p = SimParams(beads=10, eps=0.9, frequency_hz=20.0, amplitude_m=A, v_cut_m_s=vc)
        r = simulate(p, periods=4000, seed=1)
        out.append((r.dh_cm_m, r.tau_d_s, r.lambda_))
    out = np.array(out)
    assert np.all(np.ptp(out, axis=0) / out.mean(axis=0) < 0.03)


def test_energy_balance_in_steady_state():
    """<P> fed by the plate equals the dissipation (the energy budget closes)."""
    p = SimParams.from_gamma(8.0, frequency_hz=20.0, beads=10, eps=0.92)
    r = simulate(p, periods=20000, seed=2)
    assert r.dissipation_w_kg == pytest.approx(r.power_mean_w_kg, rel=0.01)


def test_profiles_integrate_to_n():
    p = SimParams.from_gamma(5.0, frequency_hz=20.0, beads=10, eps=0.92)
    r = simulate(p, periods=1000, seed=1, observables=Observables(profile_bins=200))
    dz = np.diff(r.profile["z_m"]).mean()
    assert (r.profile["rho_per_m"].sum() * dz) == pytest.approx(10, rel=1e-3)
    # the profile's first moment is h_cm (sampled vs exact time integral)
    zbar = (r.profile["z_m"] * r.profile["rho_per_m"]).sum() * dz / 10
    assert zbar == pytest.approx(r.h_cm_m, rel=0.02)


def _stress(budget: int) -> None:
    """Random parameters over the stress ranges, invariants checked every 2000 events."""
    rng = np.random.default_rng(99)
    done = 0
    while done < budget:
        n = int(10 ** rng.uniform(0, 3))
        p = SimParams.from_gamma(float(10 ** rng.uniform(math.log10(0.5), 4)),
                                 frequency_hz=float(10 ** rng.uniform(0.7, 2.5)), beads=n,
                                 eps=float(rng.uniform(0.01, 1)), eps_plate=float(rng.uniform(0, 1)))
        # 2*10^4 events a configuration: many configurations per slice, since failures are
        # configuration-specific (a take-off-window stall at Gamma = 1.054 was the 12th)
        r = simulate(p, periods=1e6, seed=int(rng.integers(1 << 30)), check_invariants=True,
                     batch_events=2_000, max_events=min(20_000, budget - done))
        assert r.sim_time_s > 0 and np.all(np.isfinite(r.final_z_m))
        done += r.events


@pytest.mark.stress
def test_stress_random_parameters_invariants():
    """A bounded slice of the stability campaign (10^5 events; BEADCOL_STRESS_EVENTS sets it)."""
    import os
    _stress(int(os.environ.get("BEADCOL_STRESS_EVENTS", "100000")))


@pytest.mark.stress
@pytest.mark.slow
def test_stress_random_parameters_invariants_long():
    """10^6 events of the stability campaign (the full one is BEADCOL_STRESS_EVENTS=10^9)."""
    _stress(1_000_000)


def test_takeoff_at_window_entry_does_not_stall():
    """A stress-run configuration (seed 99's 12th) that stalled at t = 1.7229 s: the column
    took off where the plate's sine said "inside the take-off window" and landed at the same
    instant where the phase said "outside", 20000 events without time advancing."""
    p = SimParams.from_gamma(1.0543094264348984, frequency_hz=15.205750222159724, beads=4,
                             eps=0.6270007793728524, eps_plate=0.388581646783263)
    r = simulate(p, periods=1e6, seed=757721607, check_invariants=True, batch_events=1000,
                 max_events=20_000)
    assert r.counts["zero_time_events"] < 100 and r.sim_time_s > 50.0


def test_collision_wave_at_one_instant_is_not_a_stall():
    """A stress configuration (seed 99's 386th: N = 664, Gamma = 51) runs a collision wave
    through its touching beads as 12150 events at one instant, then goes on.  With batches
    of 2000 events "time advanced over every batch" flagged it; the stall check counts the
    events at the instant instead (limit max(batch, 2*10^4, 30 N))."""
    p = SimParams.from_gamma(50.832208066083126, frequency_hz=155.5879873299462, beads=664,
                             eps=0.8114553892317413, eps_plate=0.05740809647894041)
    r = simulate(p, periods=1e6, seed=92644417, check_invariants=True, batch_events=2000,
                 max_events=40_000)
    assert r.counts["zero_time_events"] > 10_000 and r.sim_time_s > 100.0


def test_a_real_stall_is_caught(monkeypatch):
    """The stall check fires when time stands still for the limit's worth of events (the
    kernel replaced by one that counts events without advancing time)."""
    import beadcol.sim._engine as E
    import beadcol.sim._kernels as K

    real = E.K.run_batch
    calls = {"n": 0}

    def frozen(*a):
        calls["n"] += 1
        if calls["n"] <= 2:  # warm-up and the first batch run for real
            return real(*a)
        ist = a[10]
        ist[K.I_EVENTS] += a[-1]
        return K.ST_BUDGET

    monkeypatch.setattr(E.K, "run_batch", frozen)
    p = SimParams.from_gamma(8.0, beads=10, eps=0.92)
    with pytest.raises(E.InvariantError, match="time did not advance"):
        simulate(p, periods=1e6, check_invariants=True, batch_events=1000, max_events=100_000)


@pytest.mark.stress
def test_inelastic_collapse_does_not_stall():
    """eps = 0.01, N = 100, Gamma = 1.5 advances 1000 periods.

    Every landing of the block is an inelastic collapse: its LRV cascade reaches the cap
    (10^4 binary collisions) and the block merges.  ~1.5 s here (was 221 s before the
    cap and the candidate list), so it runs in CI.
    """
    p = SimParams.from_gamma(1.5, frequency_hz=20.0, beads=100, eps=0.01)
    r = simulate(p, periods=1000, seed=1, check_invariants=True, max_events=5_000_000)
    assert not r.truncated and r.sim_time_s == pytest.approx(1000 / 20.0)
    assert r.counts["takeoffs"] > 900  # the block leaves the plate once a period
