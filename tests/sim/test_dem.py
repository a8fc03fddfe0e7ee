"""The soft-sphere reference column against analytic results and its own Python reference."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.optimize import brentq

from beadcol.common.errors import ParameterError
from beadcol.sim import _dem_kernels as K
from beadcol.sim.dem import DemParams, _prm, column_energy, simulate_dem

G = 9.81
D = 2.99e-3


def _collide_pair(eps, v_rel, spc=40, tc=1e-4):
    """Two free beads (no gravity) meeting at relative speed v_rel: their restitution."""
    p = DemParams(beads=2, eps=eps, eps_plate=1.0, amplitude_m=0.0, g_m_s2=0.0,
                  contact_time_s=tc, steps_per_contact=spc)
    z0 = np.array([0.05, 0.05 + D + 1e-6])
    r = simulate_dem(p, periods=0.1, transient_periods=0,
                     initial=(z0, np.array([0.5 * v_rel, -0.5 * v_rel])))
    v = r.final_v_m_s
    return (v[1] - v[0]) / v_rel, v.sum()


def _hit_plate(eps_p, v0, spc=40, tc=1e-4, g=0.0):
    """A bead hitting the resting plate at speed v0: (contact log, final velocity)."""
    p = DemParams(beads=1, eps=1.0, eps_plate=eps_p, amplitude_m=0.0, g_m_s2=g,
                  contact_time_s=tc, steps_per_contact=spc)
    r = simulate_dem(p, periods=0.05, transient_periods=0, plate_contacts=True,
                     initial=(np.array([D / 2 + 1e-6]), np.array([-v0])))
    return r.plate_contacts, r.final_v_m_s[0]


@settings(max_examples=25, deadline=None)
@given(eps=st.floats(0.3, 1.0), v_rel=st.floats(0.02, 3.0))
def test_isolated_pair_restitution_is_eps(eps, v_rel):
    """e = exp(-pi zeta / sqrt(1 - zeta^2)) is the contact law's restitution: the integrated
    pair rebounds with eps within the scheme's first-order error, momentum exactly kept."""
    e, momentum = _collide_pair(eps, v_rel)
    # first order in dt: |e - eps| ~ 0.4 |ln eps| / steps_per_contact, measured 3e-4 at
    # eps = 0.8 and 40 steps; the bound allows 4 times that at the worst eps of the range
    assert abs(e - eps) <= 0.02 * max(-math.log(eps), 0.01) + 1e-5
    assert abs(momentum) <= 1e-12


@settings(max_examples=25, deadline=None)
@given(eps_p=st.floats(0.3, 1.0), v0=st.floats(0.02, 3.0))
def test_isolated_plate_restitution_is_eps_plate(eps_p, v0):
    _, v_out = _hit_plate(eps_p, v0)
    assert abs(v_out / v0 - eps_p) <= 0.02 * max(-math.log(eps_p), 0.01) + 1e-5


def test_restitution_converges_at_first_order():
    """Halving the step halves the restitution's error (the scheme is first order in the
    dashpot); the limit is the analytic e."""
    errs = [abs(_collide_pair(0.7, 1.0, spc=s)[0] - 0.7) for s in (40, 80, 160)]
    assert errs[0] < 2e-3
    for a, b in zip(errs, errs[1:]):
        assert 1.5 < a / b < 2.7


def test_contact_time_is_the_given_one():
    log, _ = _hit_plate(0.8, 1.0, tc=2e-4)
    t = log["t_s"].to_numpy()
    assert list(log["start"]) == [True, False]
    assert t[1] - t[0] == pytest.approx(2e-4, abs=2e-4 / 40)


def _plate_rebound_with_gravity(eps_p, v0, tc):
    """Exact rebound speed of the linear spring-dashpot on a resting plate under gravity:
    x'' = g - k x - c x', x(0) = 0, x'(0) = v0 (x the overlap), until x returns to 0."""
    le = math.log(eps_p)
    beta = -le / tc
    wd = math.pi / tc
    w0sq = wd * wd + beta * beta
    c1 = -G / w0sq
    c2 = (v0 + beta * c1) / wd

    def x(t):
        return G / w0sq + math.exp(-beta * t) * (c1 * math.cos(wd * t) + c2 * math.sin(wd * t))

    def xdot(t):
        e = math.exp(-beta * t)
        return e * ((-beta * c1 + wd * c2) * math.cos(wd * t) + (-beta * c2 - wd * c1) * math.sin(wd * t))

    t_end = brentq(x, 0.5 * tc, 1.5 * tc, xtol=1e-16)
    return -xdot(t_end)


def test_bouncing_ball_flights_and_restitution_match_analytic():
    """A ball dropped on the resting plate: every flight lasts 2 v_out / g (ballistic) with
    v_out from the exact solution of the contact under gravity; successive flights shrink
    by that restitution (eps_p = 0.8 and its gravity correction)."""
    eps_p, h, tc = 0.8, 0.05, 1e-4
    p = DemParams(beads=1, eps=1.0, eps_plate=eps_p, amplitude_m=0.0, frequency_hz=20.0,
                  contact_time_s=tc)
    r = simulate_dem(p, periods=30, transient_periods=0, plate_contacts=True,
                     initial=(np.array([h + D / 2]), np.zeros(1)))
    log = r.plate_contacts
    starts = log["t_s"][log["start"]].to_numpy()
    ends = log["t_s"][~log["start"]].to_numpy()
    flights = starts[1:] - ends[:starts.size - 1]
    assert flights.size >= 5
    v = math.sqrt(2 * G * h)
    assert starts[0] == pytest.approx(math.sqrt(2 * h / G), abs=2 * p.dt_s)
    for k in range(5):
        # each landing's speed from the flight before it (ballistic), the rebound exact;
        # the scheme's own restitution error is ~4e-4 (test above)
        v_out = _plate_rebound_with_gravity(eps_p, v, tc)
        assert flights[k] == pytest.approx(2 * v_out / G, rel=1e-3), k
        v = G * flights[k] / 2
    e = flights[1:6] / flights[:5]
    np.testing.assert_allclose(e, eps_p, atol=3e-3)


def test_energy_conserved_elastic_column_plate_at_rest():
    """eps = eps_p = 1, no friction, plate still: the mechanical energy (springs included)
    stays constant over 2 s of a 5-bead column (many thousands of contacts)."""
    p = DemParams(beads=5, eps=1.0, eps_plate=1.0, amplitude_m=0.0, frequency_hz=20.0)
    rng = np.random.default_rng(3)
    z0 = (np.arange(5) + 0.5) * D + np.cumsum(rng.uniform(1e-4, 2e-3, 5))
    v0 = rng.uniform(-0.5, 0.5, 5)
    e0 = column_energy(p, z0, v0, 0.0)
    r = simulate_dem(p, periods=40, transient_periods=0, initial=(z0, v0), plate_contacts=True)
    assert r.plate_contacts.shape[0] > 50
    # velocity Verlet is symplectic for the springs and gravity: no drift, only O(dt^2)
    # oscillation during contacts (and the sub-steps where contacts open and close)
    assert abs(r.final_energy_j_kg - e0) <= 1e-4 * abs(e0)


def test_coulomb_wall_friction_on_a_free_bead():
    """A bead thrown up in the groove (walls at rest, no contact): decelerates at g + a_w
    going up and accelerates at g - a_w coming down."""
    aw, v0, z0 = 2.0, 2.0, 0.5
    p = DemParams(beads=1, eps=1.0, eps_plate=1.0, amplitude_m=0.0, frequency_hz=10.0,
                  wall_decel_m_s2=aw, walls="lab")
    r = simulate_dem(p, periods=5, transient_periods=0, frame_rate_hz=500.0,
                     trajectory_start_s=0.0, initial=(np.array([z0]), np.array([v0])))
    t = r.trajectory["t_s"].to_numpy()
    z = r.trajectory["z1_m"].to_numpy()
    t_up = v0 / (G + aw)
    z_top = z0 + v0 * v0 / (2 * (G + aw))
    expect = np.where(t < t_up, z0 + v0 * t - 0.5 * (G + aw) * t * t,
                      z_top - 0.5 * (G - aw) * (t - t_up) ** 2)
    # the regularised band |u| < v_reg lasts ~2 v_reg / (g - a_w) near the apex, in which
    # the force differs from Coulomb's by at most a_w
    band = 2 * p.wall_v_reg_m_s / (G - aw)
    bound = aw * band * np.maximum(t - t_up + band, 0) + 1e-9
    assert np.all(np.abs(z - expect) <= bound)
    assert np.max(np.abs(z - expect)) > 0  # the band is not nothing
    frictionless = z0 + v0 * t - 0.5 * G * t * t
    assert np.max(np.abs(frictionless - expect)) > 100 * np.max(bound)


def test_viscous_wall_drag_with_walls_moving_with_the_plate():
    """Viscous drag gamma (v - v_p) on a free bead, the walls moving with the plate
    (A sin w t): the analytic solution of z'' = -g - gamma (z' - A w cos w t)."""
    gam, A, f = 5.0, 1.97e-3, 21.0
    w = 2 * math.pi * f
    z0, v0 = 0.5, 1.0
    p = DemParams(beads=1, eps=1.0, eps_plate=1.0, amplitude_m=A, frequency_hz=f,
                  wall_gamma_1_s=gam, walls="plate")
    r = simulate_dem(p, periods=10, transient_periods=0, frame_rate_hz=400.0,
                     trajectory_start_s=0.0, initial=(np.array([z0]), np.array([v0])))
    t = r.trajectory["t_s"].to_numpy()
    z = r.trajectory["z1_m"].to_numpy()
    q = gam * A * w / (gam * gam + w * w)

    def zp(t):  # a particular solution's position
        return -G * t / gam + q * (gam * np.sin(w * t) / w - np.cos(w * t))

    vpart0 = -G / gam + q * gam
    c = v0 - vpart0  # v = v_part + c exp(-gam t)
    expect = z0 + zp(t) - zp(0.0) + c * (1 - np.exp(-gam * t)) / gam
    # the drag is evaluated with the half-step velocity: first order in gamma dt
    err = np.max(np.abs(z - expect))
    assert err < 1e-5
    finer = simulate_dem(p.replace(steps_per_contact=80), periods=10, transient_periods=0,
                         frame_rate_hz=400.0, trajectory_start_s=0.0,
                         initial=(np.array([z0]), np.array([v0])))
    assert 1.6 < err / np.max(np.abs(finer.trajectory["z1_m"].to_numpy() - expect)) < 2.5
    # at rest relative to the walls there is no drag: 'lab' walls give another path
    r_lab = simulate_dem(p.replace(walls="lab"), periods=10, transient_periods=0,
                         frame_rate_hz=400.0, trajectory_start_s=0.0,
                         initial=(np.array([z0]), np.array([v0])))
    assert np.max(np.abs(r_lab.trajectory["z1_m"].to_numpy() - expect)) > 1e-5


def test_kernel_matches_python_reference():
    """The numba kernel and the pure-Python reference step (written apart) agree on a
    driven 3-bead column with both wall terms, over steps with many contacts."""
    p = DemParams(beads=3, eps=0.9, eps_plate=0.8, wall_decel_m_s2=0.5, wall_gamma_1_s=2.0,
                  contact_time_s=2e-4, steps_per_contact=20)
    z0 = np.array([D / 2 + p.amplitude_m + 2e-5, 1.5 * D + p.amplitude_m + 4e-5,
                   2.5 * D + p.amplitude_m + 1e-4])
    v0 = np.array([-0.3, 0.2, -0.4])
    kw = dict(periods=0.5, transient_periods=0.1, initial=(z0, v0), frame_rate_hz=2000.0)
    a = simulate_dem(p, engine="numba", **kw)
    b = simulate_dem(p, engine="python", **kw)
    assert a.steps == b.steps
    np.testing.assert_allclose(a.final_z_m, b.final_z_m, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.final_v_m_s, b.final_v_m_s, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.trajectory.to_numpy(), b.trajectory.to_numpy(), rtol=0,
                               atol=1e-12)
    assert a.h_cm_m == pytest.approx(b.h_cm_m, rel=1e-12)


def test_split_batches_give_the_same_run():
    """Where the run splits into kernel calls does not change it (the state is in arrays)."""
    p = DemParams(beads=4, eps=0.9, wall_decel_m_s2=0.3)
    z, v = np.array([2e-3, 5.2e-3, 8.5e-3, 12e-3]), np.array([0.1, -0.2, 0.3, -0.1])
    runs = []
    for parts in ((3000,), (1000, 1, 1999)):
        zz, vv = z.copy(), v.copy()
        prm = _prm(p, 0.0, 0.0, 0.0, 1e-4)
        a = np.zeros(4)
        K.accelerations(zz, vv, 0.0, prm, a)
        ist, acc = np.zeros(K.N_IST, np.int64), np.zeros(K.N_ACC)
        frames, contacts = np.zeros((100, 6)), np.zeros((100, 3))
        scratch, flags = np.zeros((3, 4)), np.zeros((2, 4), np.int64)
        for n in parts:
            K.run_steps(zz, vv, a, scratch, flags, prm, ist, acc, frames, contacts, n)
        runs.append((zz, vv, frames, contacts, acc))
    for x, y in zip(*runs):
        np.testing.assert_array_equal(x, y)


def test_bad_parameters_are_named():
    with pytest.raises(ParameterError, match="eps: expected a value in \\(0, 1\\]"):
        DemParams(eps=0.0)
    with pytest.raises(ParameterError, match="walls: expected one of"):
        DemParams(walls="glass")
    with pytest.raises(ParameterError, match="wall_decel_m_s2: expected a value >= 0"):
        DemParams(wall_decel_m_s2=-1)
    with pytest.raises(ParameterError, match="too stiff for the time step"):
        DemParams(wall_decel_m_s2=1000.0, wall_v_reg_m_s=1e-6)
    with pytest.raises(ParameterError, match="steps_per_contact"):
        DemParams(steps_per_contact=3)
    with pytest.raises(ParameterError, match="initial: expected two arrays of shape \\(2,\\)"):
        simulate_dem(DemParams(beads=2), periods=1, initial=(np.zeros(3), np.zeros(3)))


def test_result_reports():
    r = simulate_dem(DemParams(beads=2), periods=5, seed=2, frame_rate_hz=50.0)
    assert "soft-sphere column: N=2" in r.summary()
    assert "DemResult(N=2" in repr(r)
    row = r.to_frame()
    assert row.shape[0] == 1 and {"h_cm_mm", "contact_time_s", "wall_decel_m_s2"} <= set(row)
    assert r.heights_mm().shape == (r.trajectory.shape[0], 2)
    assert 0 < r.h_cm_m < 0.1


@pytest.mark.slow
def test_agrees_with_the_event_driven_column_without_friction():
    """N = 10, eps = 0.92, eps_p = 1, Gamma = 3.5 (the paper's Fig. 10), friction 0: h_cm and
    rho(z) of the soft-sphere column at t_c and t_c / 2 against the event-driven column's,
    within the seeds' own error bars (figures in docs/sim.md)."""
    from scipy.stats import chi2 as chi2_dist

    from beadcol.benchmarks.fit_losses import compare_engines
    out = compare_engines(4, None)
    for k, v in out.items():
        if k.startswith("dem_"):
            assert abs(v["h_cm_diff_sigma"]) < 3, (k, v["h_cm_mm"], out["event_driven"])
            assert chi2_dist.sf(v["rho_chi2"], v["rho_bins"]) > 1e-3, (k, v["rho_chi2"])
