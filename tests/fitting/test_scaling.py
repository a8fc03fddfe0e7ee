"""beadcol.fitting.scaling: the fits recover known constants from synthetic data."""
from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings, strategies as st

from beadcol.common.constants import G_M_S2
from beadcol.fitting import scaling as S


def _rows(X, beads, eps, eps_plate, gamma, f, dh, tau):
    aw = gamma * G_M_S2 / (2 * math.pi * f)
    return pd.DataFrame({"beads": beads, "eps": eps, "eps_plate": eps_plate, "gamma": gamma,
                         "frequency_hz": f, "plate_speed_m_s": aw, "x_dissipation": X,
                         "dh_cm_m": dh, "tau_d_s": tau})


def synthetic(rng, a=(0.098, 0.073, 0.087, 0.065, 1.5), noise=0.01, n=400, x_hi=2.8, c=1.0):
    """Rows obeying Eqs. 10, 15 and 16 exactly, with log-normal scatter of ``noise``."""
    a1, a2, a3, a4, gam = a
    beads = rng.integers(20, 101, n)
    X = rng.uniform(0.02, x_hi, n)
    eps = 1 - X / (beads - 1)
    gamma = np.full(n, 1e4)
    f = np.full(n, 20.0)
    aw = gamma * G_M_S2 / (2 * math.pi * f)
    dh = aw ** 2 / G_M_S2 * 4 / (3 * X) * (1 - a1 * X - a2 * X ** 2) * np.exp(noise * rng.normal(size=n))
    tau = c * aw / G_M_S2 * (1 - a3 * X - a4 * X ** 2) / X ** gam * np.exp(noise * rng.normal(size=n))
    return _rows(X, beads, eps, 1.0, gamma, f, dh, tau)


@settings(max_examples=25, deadline=None)
@given(st.floats(0.5, 2.0), st.floats(-3, 1), st.integers(0, 2 ** 31))
def test_power_law_exponent_is_recovered(beta, log_c, seed):
    rng = np.random.default_rng(seed)
    x = np.geomspace(1e-3, 1e-1, 30)
    groups = np.repeat([0, 1, 2], 10)
    y = np.exp(log_c + groups) * x ** -beta * np.exp(0.005 * rng.normal(size=30))
    fit = S.fit_power_law(x, y, groups)
    b, e = fit["beta"]
    assert abs(b - beta) < 5 * e + 1e-9 and e < 0.02


@pytest.mark.parametrize("c", [1.0, 3.1])
def test_psi_and_tau_constants_are_recovered_within_their_errors(rng, c):
    d = synthetic(rng, c=c)
    X, psi = d["x_dissipation"], S.psi_values(d)
    fp = S.fit_psi(X, psi)
    for name, true in (("a1", 0.098), ("a2", 0.073)):
        v, e = fp[name]
        assert abs(v - true) < 4 * e and e < 0.01
    xc, xce = S.quadratic_root(*fp.values, fp.cov)
    true_root = (-0.098 + math.sqrt(0.098 ** 2 + 4 * 0.073)) / (2 * 0.073)
    assert true_root == pytest.approx(3.09, abs=0.01)  # the paper's X_c is its fit's root
    assert abs(xc - true_root) < 4 * xce
    ft = S.fit_tau(X, S.tau_scaled(d))
    for name, true in (("C", c), ("a3", 0.087), ("a4", 0.065), ("gamma", 1.5)):
        v, e = ft[name]
        assert abs(v - true) < 4 * e
    gc, gce = S.gamma_c(0.72, ft)
    true_gc = 2 * math.pi * 0.72 ** 1.5 / (c * (1 - 0.087 * 0.72 - 0.065 * 0.72 ** 2))
    assert abs(gc - true_gc) < 4 * gce


def test_exact_data_give_exact_constants_and_zero_errors():
    X = np.linspace(0.05, 2.8, 50)
    psi = 1 - 0.1 * X - 0.05 * X ** 2
    fp = S.fit_psi(X, psi)
    np.testing.assert_allclose(fp.values, [0.1, 0.05], atol=1e-12)
    assert np.all(np.abs(fp.cov) < 1e-20)
    # the linear root through [2, 2.8] of a straight line is its root
    r, e, _ = S.fit_linear_root(X, 0.9 - 0.3 * X)
    assert r == pytest.approx(3.0) and e < 1e-9


def test_scaling_table_names_and_paper_values(rng):
    d = synthetic(rng)
    small = synthetic(rng, n=100, x_hi=0.09)
    tab = S.scaling_table({"fig8b": d, "fig8a": small})
    t = tab.set_index("name")
    assert {"a1", "a2", "X_c", "X_c_linear", "a3", "a4", "gamma", "Gamma_c", "F_small_X",
            "X_c_bernu_mazighi", "tau_prefactor", "beta1", "beta2"} - {"beta1", "beta2"} <= set(t.index)
    assert t.loc["a1", "paper"] == 0.098 and t.loc["X_c", "paper"] == 3.09
    assert t.loc["X_c_bernu_mazighi", "paper"] == pytest.approx(math.pi)
    # F X at small X is 4/3 psi(X) ~ 4/3 (1 - a1 X) for these rows
    assert t.loc["F_small_X", "value"] == pytest.approx(4 / 3 * (1 - 0.098 * 0.045), rel=0.01)
    md = S.table_markdown(tab)
    assert md.count("\n") == len(tab) + 2 and "| X_c |" in md


def test_fluidized_filter_drops_slow_dissipation():
    d = _rows(np.array([0.5, 0.5]), 10, 0.95, 1.0, 10.0, 20.0, np.array([0.01, 0.01]),
              np.array([1.0, 0.1]))
    assert S.fluidized(d).tolist() == [True, False]  # tau_D f = 20 and 2
