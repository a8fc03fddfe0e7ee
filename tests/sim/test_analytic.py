"""The simulation against analytic results: Zeno ball, completely inelastic ball, conservation."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import fsolve

from beadcol.common.errors import ParameterError
from beadcol.sim import Observables, SimParams, simulate

G = 9.81


def test_zeno_bouncing_ball_on_resting_plate():
    """Plate at rest: intervals shrink by eps_p, rest at t0 (1 + eps_p)/(1 - eps_p)."""
    eps_p, h, d = 0.8, 0.05, 3e-3
    vc = 1e-4
    p = SimParams(beads=1, eps=1.0, eps_plate=eps_p, frequency_hz=20.0, amplitude_m=0.0,
                  diameter_m=d, v_cut_m_s=vc)
    res = simulate(p, periods=100.0, transient_periods=0.0, initial=(np.array([h + d / 2]), np.zeros(1)),
                   observables=Observables(flight_times=True))
    t0 = math.sqrt(2 * h / G)
    v0 = G * t0
    t = res.impacts["t_s"].to_numpy()
    # impact k (k = 0, 1, ...) at t0 + sum_{j=1..k} 2 eps^j t0, with speed eps^k v0
    k = np.arange(t.size)
    expect = t0 + 2 * t0 * eps_p * (1 - eps_p ** k) / (1 - eps_p)
    np.testing.assert_allclose(t, expect, rtol=1e-11, atol=0)
    np.testing.assert_allclose(np.diff(t)[1:] / np.diff(t)[:-1], eps_p, rtol=1e-8)
    np.testing.assert_allclose(res.impacts["v_rel_m_s"], v0 * eps_p ** k, rtol=1e-10)
    # it stops bouncing at the first impact whose rebound would be slower than v_c
    k_last = math.ceil(math.log(vc / (eps_p * v0)) / math.log(eps_p))
    assert t.size == k_last + 1
    t_rest = t0 * (1 + eps_p) / (1 - eps_p)
    assert t[-1] == pytest.approx(t_rest, abs=2 * t0 * eps_p ** (k_last + 1) / (1 - eps_p) * 1.0001)
    assert res.counts["beads_on_plate_at_end"] == 1
    assert res.sim_time_s == pytest.approx(5.0, rel=1e-15)  # 100 periods of 20 Hz, the bead at rest
    assert res.final_z_m[0] == pytest.approx(d / 2, abs=1e-15)


def _inelastic_ball(gamma, periods=400):
    p = SimParams.from_gamma(gamma, frequency_hz=10.0, beads=1, eps=1.0, eps_plate=0.0)
    res = simulate(p, periods=periods, transient_periods=periods / 2,
                   observables=Observables(flight_times=True))
    return p, res


def test_inelastic_ball_takes_off_at_one_over_gamma():
    p, res = _inelastic_ball(2.0, periods=50)
    # resting, then take-off when sin(w t) = 1/Gamma: every flight starts at that phase
    assert res.counts["takeoffs"] >= 20
    phi0 = math.asin(1 / 2.0)
    # between impacts the ball rests; impacts are one period apart
    ft = res.flight_times_s
    np.testing.assert_allclose(ft, p.period_s, rtol=1e-9)
    # the landing phase is the end of the ballistic flight from phi0 (solve independently)
    w = p.omega_rad_s
    A = p.amplitude_m

    def gap(th):  # flight from phase phi0 for phase-duration th
        return A * math.sin(phi0) + A * w * math.cos(phi0) * th / w - 0.5 * G * (th / w) ** 2 \
            - A * np.sin(phi0 + th)
    th = fsolve(gap, 5.0)[0]
    np.testing.assert_allclose(res.impacts["phase_rad"], (phi0 + th) % (2 * math.pi), atol=1e-7)


def test_inelastic_ball_flight_of_exactly_one_period():
    p, res = _inelastic_ball(math.sqrt(1 + math.pi ** 2), periods=100)
    np.testing.assert_allclose(res.flight_times_s, p.period_s, rtol=1e-8)
    np.testing.assert_allclose(np.sin(res.impacts["phase_rad"]), 1 / p.gamma, atol=1e-6)


@pytest.mark.parametrize("gamma", [3.3, 3.6, 3.7])
def test_inelastic_ball_period_one_below_first_doubling(gamma):
    # near the doubling the orbit attracts slowly (multiplier -> -1): judge the last 100 flights
    p, res = _inelastic_ball(gamma, periods=2000)
    np.testing.assert_allclose(res.flight_times_s[-100:], p.period_s, rtol=1e-7)
    # period-1 orbit lands and leaves at cos(phi) = pi / Gamma (derived: A w cos(phi) T = g T^2/2)
    np.testing.assert_allclose(np.cos(res.impacts["phase_rad"]), math.pi / gamma, atol=1e-6)


def _first_landing(phi, gamma):
    """Phase-length theta of the flight of a ball leaving the plate at phase phi with the
    plate's velocity: first root theta > 0 of
        sin(phi) + theta cos(phi) - theta^2 / (2 Gamma) - sin(phi + theta)
    (heights in units of A, time in units of 1/omega).  Bracketed on a fine grid, then brentq.
    """
    from scipy.optimize import brentq

    def F(th):
        return math.sin(phi) + th * math.cos(phi) - th * th / (2 * gamma) - math.sin(phi + th)
    grid = np.linspace(1e-6, 8 * math.pi, 200001)
    vals = np.sin(phi) + grid * np.cos(phi) - grid ** 2 / (2 * gamma) - np.sin(phi + grid)
    i = int(np.flatnonzero(vals < 0)[0])
    return brentq(F, grid[i - 1], grid[i], xtol=1e-15)


def _inelastic_map(gamma, n_impacts=400):
    """Independent reference: iterate the exact impact map of a completely inelastic ball.

    A ball landing inside the take-off window [phi_off, pi - phi_off] leaves at once with
    the plate's velocity; otherwise it rests until the next phi_off.  Each flight is the
    first root of the gap (brute-force grid + brentq).  Returns impact-to-impact intervals
    in units of 1/omega.
    """
    phi_off = math.asin(1 / gamma)
    phase = phi_off  # absolute phase of the current take-off
    last_impact = None
    out = []
    for _ in range(n_impacts):
        land = phase + _first_landing(phase % (2 * math.pi), gamma)
        if last_impact is not None:
            out.append(land - last_impact)
        last_impact = land
        r = land % (2 * math.pi)
        if phi_off <= r < math.pi - phi_off:
            phase = land
        else:
            phase = land - r + (phi_off if r < phi_off else 2 * math.pi + phi_off)
    return np.array(out)


@pytest.mark.parametrize("gamma", [3.8, 3.9])
def test_inelastic_ball_period_doubling_branches(gamma):
    """Above sqrt(4 + pi^2) the impact interval alternates between two values, which the
    exact impact map (independent implementation above) gives."""
    ref = _inelastic_map(gamma)
    assert abs(ref[-1] - ref[-2]) > 0.1 and abs(ref[-1] - ref[-3]) < 1e-9  # period two
    p, res = _inelastic_ball(gamma, periods=1000)
    w = p.omega_rad_s
    ft = res.flight_times_s
    np.testing.assert_allclose(np.sort(ft[-2:]), np.sort(ref[-2:]) / w, rtol=1e-8)
    np.testing.assert_allclose(ft[2:], ft[:-2], rtol=1e-8)


def test_inelastic_ball_first_doubling_at_sqrt_4_plus_pi2():
    g1 = math.sqrt(4 + math.pi ** 2)
    lo, hi = _inelastic_map(g1 - 0.01, 1500), _inelastic_map(g1 + 0.02, 1500)
    assert np.ptp(lo[-20:]) < 1e-6 and np.ptp(hi[-20:]) > 1e-3


@pytest.mark.parametrize("n, events, rel", [
    (10, 1_000_000, 1e-12),
    (3, 1_000_000, 1e-12),
    (10, 10_000_000, 1e-12),
    (2, 10_000_000, 1e-12),
])
def test_energy_conserved_elastic_resting_plate(n, events, rel):
    """eps = eps_p = 1, plate at rest: energy conserved to 1e-12 over 10^7 events."""
    d = 3e-3
    p = SimParams(beads=n, eps=1.0, eps_plate=1.0, frequency_hz=20.0, amplitude_m=0.0,
                  diameter_m=d, v_cut_m_s=0.0)
    rng = np.random.default_rng(3)
    z = (np.arange(n) + 1) * 2e-3
    v = rng.uniform(-1, 1, n)
    e0 = np.sum(0.5 * v ** 2 + G * z)
    res = simulate(p, periods=1e9, transient_periods=0, max_events=events,
                   initial=(z + (np.arange(n) + 0.5) * d, v))
    assert res.events == events
    zr = res.final_z_m - (np.arange(n) + 0.5) * d
    e1 = np.sum(0.5 * res.final_v_m_s ** 2 + G * zr)
    assert abs(e1 - e0) / e0 < rel
    # the same from the beads' reference states (no evaluation at the absolute time)
    assert abs(res.final_energy_j_kg - e0) / e0 < rel
    assert res.counts["merges"] == 0
    assert np.all(np.diff(zr) >= -1e-12) and zr[0] >= -1e-12


@pytest.mark.parametrize("kw, match", [
    (dict(eps=1.5), r"eps: expected a value in \[0, 1\], got 1.5"),
    (dict(eps_plate=-0.1), r"eps_plate: expected a value in \[0, 1\]"),
    (dict(beads=0), r"beads: expected an integer >= 1, got 0"),
    (dict(frequency_hz=0.0), r"frequency_hz: expected a value > 0"),
    (dict(amplitude_m=float("nan")), r"amplitude_m: expected a finite number"),
    (dict(diameter_m=-1.0), r"diameter_m: expected a value > 0"),
    (dict(v_cut_m_s=0.0, eps=0.9), r"v_cut_m_s: 0 disables clusters"),
    (dict(method="xyz"), r"method: expected 'lrv' or 'icw'"),
])
def test_bad_parameters_are_named(kw, match):
    with pytest.raises(ParameterError, match=match):
        SimParams(**kw)


def test_reproducible_from_seed():
    p = SimParams.from_gamma(5.0, beads=4, eps=0.9)
    a = simulate(p, periods=50, seed=7)
    b = simulate(p, periods=50, seed=7)
    c = simulate(p, periods=50, seed=8)
    assert a.h_cm_m == b.h_cm_m and a.events == b.events
    assert a.h_cm_m != c.h_cm_m


@pytest.mark.parametrize("beads,eps,eps_p,gamma,vc_factor", [
    (10, 0.92, 1.0, 8.0, 1.0),     # fluidized: nearly all events are two lone beads
    (10, 0.6, 0.6, 2.5, 1.0),      # condensed: clusters, take-offs, cascades
    (30, 0.95, 0.8, 4.0, 100.0),   # a large v_c: many binary collisions end in a merge
])
def test_binary_special_case_equals_generic_cascade(beads, eps, eps_p, gamma, vc_factor):
    """The written-out path for two lone beads gives bit-identical runs to the generic code."""
    p = SimParams.from_gamma(gamma, beads=beads, eps=eps, eps_plate=eps_p)
    p = p.replace(v_cut_m_s=p.v_cut * vc_factor)
    obs = Observables(collisions=True, flight_times=True, profile_bins=8)
    a = simulate(p, periods=60, seed=3, observables=obs)
    b = simulate(p, periods=60, seed=3, observables=obs, _generic_binary=True)
    assert a.counts["merges"] > 0 or beads == 10 and eps == 0.92
    assert a.events == b.events and a.counts == b.counts
    assert a.h_cm_m == b.h_cm_m and a.tau_d_s == b.tau_d_s
    np.testing.assert_array_equal(a.final_z_m, b.final_z_m)
    np.testing.assert_array_equal(a.collisions.to_numpy(), b.collisions.to_numpy())
    np.testing.assert_array_equal(a.profile.to_numpy(), b.profile.to_numpy())


def test_ctrl_c_returns_the_finished_part(monkeypatch, capsys):
    """Ctrl-C during a run: the result holds what was simulated, flagged ``interrupted``."""
    import beadcol.sim._engine as E

    real = E.K.run_batch
    calls = {"n": 0}

    def interrupting(*a):
        calls["n"] += 1
        if calls["n"] == 4:  # warm-up call, then two batches, then the user's Ctrl-C
            raise KeyboardInterrupt
        return real(*a)

    monkeypatch.setattr(E.K, "run_batch", interrupting)
    p = SimParams.from_gamma(8.0, beads=10, eps=0.92)
    r = simulate(p, periods=1e6, transient_periods=0, batch_events=20_000, progress=True)
    assert r.interrupted and not r.truncated
    assert r.events == 40_000 and 0 < r.sim_time_s < 1e6 * p.period_s
    assert np.isfinite(r.h_cm_m) and np.all(np.isfinite(r.final_z_m))
    # a run this short (well under the bar's 1 s delay) prints no progress bar
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("n, eps, gamma", [(10, 0.92, 8.0), (10, 0.6, 2.5)])
def test_result_does_not_depend_on_how_the_run_splits_into_calls(monkeypatch, n, eps, gamma):
    """Kernel calls are sized by wall time (Ctrl-C between them): the split must not matter."""
    import beadcol.sim._engine as E
    p = SimParams.from_gamma(gamma, beads=n, eps=eps)
    obs = Observables(flight_times=True, profile_bins=20)
    a = simulate(p, periods=300, seed=3, observables=obs)
    monkeypatch.setattr(E, "BATCH_BINARY", 777)
    monkeypatch.setattr(E, "FIRST_BATCH_EVENTS", 1001)
    b = simulate(p, periods=300, seed=3, observables=obs, batch_events=1001)
    assert a.events == b.events
    assert a.h_cm_m == b.h_cm_m and a.tau_d_s == b.tau_d_s
    np.testing.assert_array_equal(a.impacts["t_s"], b.impacts["t_s"])
    np.testing.assert_array_equal(a.profile["rho_per_m"], b.profile["rho_per_m"])
