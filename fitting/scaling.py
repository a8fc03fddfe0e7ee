"""The paper's scaling laws of the fluidized column (Sec. IV C), fitted to our sweeps' tables.

Everything here is recomputed from simulation rows (columns of :mod:`beadcol.fitting.sweep`:
``beads``, ``eps``, ``eps_plate``, ``gamma``, ``plate_speed_m_s``, ``x_dissipation``,
``dh_cm_m``, ``tau_d_s``); the paper's values (``data/paper.toml``) only stand beside ours.

The laws, with Eqs. 10-17 rebuilt from the OCR as ``data/paper.toml [reconstructed]`` says:

* Eqs. 11-12: h_cm - h_cm0 ~ (1 - eps)^-beta1 at fixed N, ~ (N - 1)^-beta2 at fixed eps;
* Eq. 13: X = (N - 1)(1 - eps) for eps_p = 1, N (1 - eps) for eps_p = eps;
* Eq. 10, small X: F(X) = (h_cm - h_cm0) g / (A omega)^2 = c / X with c = 4/3;
* Eq. 15: psi(X) = F(X) 3 X / 4 = 1 - a1 X - a2 X^2 on X in [0, 2.8]; its root X_c (3.09;
  a linear fit on [2, 2.8] gives 3.17), against Bernu & Mazighi's X'_c = pi (Eq. B2);
* Eq. 16: tau_D g / (A omega) = C psi'(X) / X^gamma, psi'(X) = 1 - a3 X - a4 X^2 on [0, 2.8]
  (C = pi in the rebuilt formula; fitted here);
* Eq. 17: fluidized for Gamma >> Gamma_c = 2 pi X^gamma / (C psi'(X)) (tau_D f >> 1); the
  paper's Gamma_c = 2 X^gamma / psi'(X) is this with C = pi, as Eq. 16 is rebuilt in
  data/paper.toml; the prefactor is fitted, not assumed.

Uncertainties are one standard error from the least-squares covariance scaled by the
residuals (the scatter between runs and seeds), propagated to roots and Gamma_c to first order.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from beadcol.common.constants import G_M_S2

__all__ = ["Fit", "fit_power_law", "fit_psi", "quadratic_root", "fit_linear_root", "fit_tau",
           "gamma_c", "master_curve", "psi_values", "scaling_table", "FLUID_TAU_F", "X_FIT_MAX",
           "X_REF_GAMMA_C"]

X_FIT_MAX = 2.8
"""Upper end of the fits of psi and psi' (Eqs. 15b, 16b), as in the paper."""
X_POWER_MAX = 0.2
"""beta1, beta2 are fitted where X <= this: the nearly elastic limit in which psi ~ 1."""
X_SMALL = 0.1
"""F(X) X is averaged over X < this (the paper: 'at values X < 0.1')."""
FLUID_TAU_F = 10.0
"""Runs enter the fits only when fluidized: tau_D f above this (the paper checks tau_D >> 1/f)."""
X_REF_GAMMA_C = 0.72
"""Gamma_c (Eq. 17) is reported at this X: the paper's steel column, N = 10, eps = 0.92, eps_p = 1."""


@dataclass(frozen=True)
class Fit:
    """Parameters of a least-squares fit, their covariance, and how many points it used."""

    names: tuple
    values: np.ndarray
    cov: np.ndarray
    points: int

    def __getitem__(self, name: str) -> tuple[float, float]:
        i = self.names.index(name)
        return float(self.values[i]), float(math.sqrt(max(self.cov[i, i], 0.0)))


def _lstsq(A: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    dof = max(len(y) - A.shape[1], 1)
    s2 = float(np.sum((y - A @ coef) ** 2) / dof)
    return coef, s2 * np.linalg.pinv(A.T @ A)


def fit_power_law(x, y, groups=None) -> Fit:
    """Fit y = C_g x^(-beta) in log-log space (one intercept C_g per group): beta and its error."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = (x > 0) & (y > 0)
    x, y = x[ok], y[ok]
    g = np.zeros(len(x), dtype=int) if groups is None else pd.factorize(np.asarray(groups)[ok])[0]
    A = np.zeros((len(x), 1 + g.max() + 1))
    A[:, 0] = -np.log(x)
    A[np.arange(len(x)), 1 + g] = 1.0
    coef, cov = _lstsq(A, np.log(y))
    return Fit(("beta",) + tuple(f"logC{k}" for k in range(g.max() + 1)), coef, cov, len(x))


def fit_psi(X, psi, x_max: float = X_FIT_MAX, names=("a1", "a2")) -> Fit:
    """Fit psi(X) = 1 - a X - b X^2 on 0 < X <= x_max (Eq. 15b; psi(0) = 1 by Eq. 14)."""
    X, psi = np.asarray(X, float), np.asarray(psi, float)
    ok = (X > 0) & (X <= x_max) & np.isfinite(psi)
    A = np.column_stack([-X[ok], -X[ok] ** 2])
    coef, cov = _lstsq(A, psi[ok] - 1.0)
    return Fit(tuple(names), coef, cov, int(ok.sum()))


def quadratic_root(a: float, b: float, cov: np.ndarray) -> tuple[float, float]:
    """The positive root of 1 - a X - b X^2 and its first-order error."""
    def root(a, b):
        if abs(b) < 1e-12:
            return 1.0 / a
        disc = a * a + 4 * b
        return (-a + math.sqrt(disc)) / (2 * b) if disc >= 0 else math.nan
    r = root(a, b)
    h = 1e-7
    grad = np.array([(root(a + h, b) - root(a - h, b)) / (2 * h),
                     (root(a, b + h) - root(a, b - h)) / (2 * h)])
    return r, float(math.sqrt(max(grad @ cov @ grad, 0.0)))


def fit_linear_root(X, psi, lo: float = 2.0, hi: float = X_FIT_MAX) -> tuple[float, float, Fit]:
    """A straight line through psi on [lo, hi] and its root (the paper's 3.17)."""
    X, psi = np.asarray(X, float), np.asarray(psi, float)
    ok = (X >= lo) & (X <= hi) & np.isfinite(psi)
    A = np.column_stack([np.ones(ok.sum()), X[ok]])
    coef, cov = _lstsq(A, psi[ok])
    b0, b1 = coef
    r = -b0 / b1
    grad = np.array([-1 / b1, b0 / b1 ** 2])
    return float(r), float(math.sqrt(max(grad @ cov @ grad, 0.0))), Fit(("b0", "b1"), coef, cov,
                                                                        int(ok.sum()))


def fit_tau(X, tau_scaled, x_max: float = X_FIT_MAX) -> Fit:
    """Fit tau_D g / (A omega) = C (1 - a3 X - a4 X^2) / X^gamma on 0 < X <= x_max (Eq. 16).

    Least squares on the logarithm (relative errors).  The prefactor C is free (Eq. 16 as
    rebuilt in data/paper.toml has C = pi); fixed at a wrong value, a3, a4 and gamma would
    absorb the difference.
    """
    from scipy.optimize import curve_fit
    X, T = np.asarray(X, float), np.asarray(tau_scaled, float)
    ok = (X > 0) & (X <= x_max) & (T > 0) & np.isfinite(T)

    def model(x, log_c, a3, a4, gam):
        p = np.maximum(1 - a3 * x - a4 * x * x, 1e-12)
        return log_c + np.log(p) - gam * np.log(x)

    popt, pcov = curve_fit(model, X[ok], np.log(T[ok]), p0=(0.0, 0.1, 0.05, 1.5), maxfev=20000)
    # report C itself (first-order error from that of log C)
    vals = popt.copy()
    vals[0] = math.exp(popt[0])
    J = np.diag([vals[0], 1.0, 1.0, 1.0])
    return Fit(("C", "a3", "a4", "gamma"), vals, J @ pcov @ J.T, int(ok.sum()))


def gamma_c(x: float, fit: Fit) -> tuple[float, float]:
    """Gamma_c = 2 pi X^gamma / (C psi'(X)) (Eq. 17 from tau_D f = 1) at ``x``, with its error."""
    def g(p):
        c, a3, a4, gam = p
        return 2 * math.pi * x ** gam / (c * (1 - a3 * x - a4 * x * x))
    p = np.asarray(fit.values, float)
    v = g(p)
    h = 1e-7
    grad = np.array([(g(p + dp) - g(p - dp)) / (2 * h) for dp in np.eye(4) * h])
    return v, float(math.sqrt(max(grad @ fit.cov @ grad, 0.0)))


def master_curve(df: pd.DataFrame) -> pd.Series:
    """F = (h_cm - h_cm0) g / (A omega)^2 of each row (Eq. 10)."""
    return df["dh_cm_m"] * G_M_S2 / df["plate_speed_m_s"] ** 2


def psi_values(df: pd.DataFrame) -> pd.Series:
    """psi = F 3 X / 4: h_cm - h_cm0 over its small-X law (h^(0) - h_cm0) = (4/3)(A omega)^2/(g X)."""
    return master_curve(df) * 0.75 * df["x_dissipation"]


def tau_scaled(df: pd.DataFrame) -> pd.Series:
    """tau_D g / (A omega) of each row."""
    return df["tau_d_s"] * G_M_S2 / df["plate_speed_m_s"]


def fluidized(df: pd.DataFrame) -> pd.Series:
    """Rows whose dissipation time is well above the drive period (tau_D f > FLUID_TAU_F)."""
    return (df["tau_d_s"] * df["frequency_hz"] > FLUID_TAU_F) & df["dh_cm_m"].notna()


def scaling_table(tables: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """The scaling constants from the sweeps' tables, beside the paper's values.

    ``tables`` holds the rows of the sweeps ``fig7a``, ``fig7b``, ``fig8a``, ``fig8b`` (any
    missing one leaves its constants out).  Columns: name, value, err, paper, paper_err,
    points, definition.
    """
    from beadcol.data import paper_reference
    ref = paper_reference()["scaling"]
    rows = []

    def add(name, value, err, points, definition, paper=None, paper_err=None):
        entry = ref.get(name, {})
        rows.append({"name": name, "value": value, "err": err,
                     "paper": entry.get("value", paper) if paper is None else paper,
                     "paper_err": entry.get("err", paper_err), "points": points,
                     "definition": definition})

    for key, name, var, label in (("fig7a", "beta1", "one_minus_eps", "1 - eps"),
                                  ("fig7b", "beta2", "beads", "N - 1")):
        if key in tables:
            d = tables[key]
            d = d[fluidized(d) & (d["x_dissipation"] <= X_POWER_MAX)]
            x = 1 - d["eps"] if var == "one_minus_eps" else d["beads"] - 1
            grp = d["beads"] if var == "one_minus_eps" else d["eps"].round(9)
            f = fit_power_law(x, d["dh_cm_m"], grp)
            v, e = f["beta"]
            add(name, v, e, f.points, f"h_cm - h_cm0 ~ ({label})^-{name} (Eqs. 11-12), fluidized runs "
                f"with X <= {X_POWER_MAX}, one prefactor per {'N' if var == 'one_minus_eps' else 'eps'}")
    if "fig8a" in tables:
        d = tables["fig8a"]
        d = d[fluidized(d) & (d["x_dissipation"] < X_SMALL)]
        xf = master_curve(d) * d["x_dissipation"]
        add("F_small_X", float(xf.mean()), float(xf.std(ddof=1) / math.sqrt(max(len(xf), 1))),
            len(xf), f"F(X) X averaged over fluidized runs with X < {X_SMALL} (Fig. 8a; the paper: "
            "F = 4/(3X))", paper=ref["small_X"]["prefactor"])
    if "fig8b" in tables:
        d = tables["fig8b"]
        d = d[fluidized(d)]
        X = d["x_dissipation"].to_numpy()
        psi = psi_values(d).to_numpy()
        fp = fit_psi(X, psi)
        for n in ("a1", "a2"):
            add(n, *fp[n], fp.points, f"psi(X) = 1 - a1 X - a2 X^2 on X in (0, {X_FIT_MAX}] (Eq. 15b)")
        xc, xce = quadratic_root(fp.values[0], fp.values[1], fp.cov)
        add("X_c", xc, xce, fp.points, "root of the fitted psi(X) (Fig. 8b)")
        xl, xle, fl = fit_linear_root(X, psi)
        add("X_c_linear", xl, xle, fl.points, f"root of a straight line through psi on [2, {X_FIT_MAX}]")
        add("X_c_bernu_mazighi", xc, xce, fp.points,
            "our X_c beside Bernu & Mazighi's X'_c = pi (Eq. B2; a column hitting a wall, no gravity)")
        # tau_D over the whole fluidized master curve: Fig. 8b's Gamma = 10^4 runs and, for
        # the small X that fixes gamma, Fig. 8a's
        dt = pd.concat([d] + ([tables["fig8a"][fluidized(tables["fig8a"])]] if "fig8a" in tables
                              else []), ignore_index=True)
        ft = fit_tau(dt["x_dissipation"].to_numpy(), tau_scaled(dt).to_numpy())
        for n in ("a3", "a4", "gamma", "C"):
            add(n if n != "C" else "tau_prefactor", *ft[n], ft.points,
                f"tau_D g/(A omega) = C (1 - a3 X - a4 X^2) / X^gamma on X in (0, {X_FIT_MAX}] "
                "(Eq. 16), fluidized runs of Figs. 8a and 8b",
                paper=ref["tau_prefactor"]["value"] if n == "C" else None)
        small = dt[dt["x_dissipation"] < X_SMALL]
        fs = fit_power_law(small["x_dissipation"], tau_scaled(small))
        add("gamma_small_X", *fs["beta"], fs.points,
            f"tau_D g/(A omega) ~ X^-gamma fitted alone on X < {X_SMALL} (psi' ~ 1 there): a check "
            "of gamma independent of a3, a4", paper=ref["gamma"]["value"])
        gc, gce = gamma_c(X_REF_GAMMA_C, ft)
        pa3, pa4, pg = (ref[k]["value"] for k in ("a3", "a4", "gamma"))
        # the paper's Eq. 17: Gamma_c = 2 X^gamma / psi'(X) (tau_D f = 1 with C = pi in Eq. 16)
        paper_gc = 2 * X_REF_GAMMA_C ** pg / (1 - pa3 * X_REF_GAMMA_C - pa4 * X_REF_GAMMA_C ** 2)
        add("Gamma_c", gc, gce, ft.points,
            f"2 pi X^gamma / (C psi'(X)) at X = {X_REF_GAMMA_C} (Eq. 17: tau_D f = 1; N = 10, "
            "eps = 0.92, eps_p = 1); the paper's value: its Eq. 17, 2 X^gamma / psi'(X), with its "
            "a3, a4, gamma",
            paper=paper_gc)
    return pd.DataFrame(rows)


def table_markdown(table: pd.DataFrame) -> str:
    """The scaling table as Markdown (ours with its error, the paper's, what was fitted)."""
    lines = ["| constant | ours | paper | points | definition |", "|---|---|---|---|---|"]
    for r in table.to_dict("records"):
        paper = "" if r["paper"] is None or r["paper"] != r["paper"] else f"{r['paper']:.4g}"
        if r.get("paper_err") is not None and r["paper_err"] == r["paper_err"] and paper:
            paper += f" ± {r['paper_err']:.2g}"
        lines.append(f"| {r['name']} | {r['value']:.4g} ± {r['err']:.2g} | {paper} | {r['points']} | "
                     f"{r['definition']} |")
    return "\n".join(lines) + "\n"
