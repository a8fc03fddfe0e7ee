"""Figs. 7a-b: h_cm - h_cm0 against 1 - eps (fixed N) and against N - 1 (fixed eps), Gamma = 10."""
from __future__ import annotations

import numpy as np

from beadcol.fitting.figures import _style as st

FIGURES = ("7a", "7b")
SWEEPS = ("fig7a", "fig7b")
USES_SCALING = True


def _beta(scaling, name):
    if scaling is None:
        return ""
    r = scaling[scaling["name"] == name]
    if not len(r):
        return ""
    r = r.iloc[0]
    return rf"; fit: $\beta_{name[-1]}$ = {r['value']:.3f} $\pm$ {r['err']:.3f} (paper {r['paper']:g})"


def plot(fid, tables, out, scaling=None):
    from beadcol.fitting.scaling import X_POWER_MAX
    key = "fig7a" if fid == "7a" else "fig7b"
    t = tables[key]
    cols = ["beads", "eps", "eps_plate", "gamma", "seed", "x_dissipation", "dh_cm_m", "tau_d_s"]
    d = t[cols].copy()
    d["one_minus_eps"] = 1 - d["eps"]
    d["n_minus_1"] = d["beads"] - 1
    d["dh_cm_mm"] = d["dh_cm_m"] * 1e3
    xcol, group, glabel = (("one_minus_eps", "beads", "N = {:g}") if fid == "7a"
                           else ("n_minus_1", "one_minus_eps", r"1 - $\varepsilon$ = {:g}"))
    d[group] = d[group].round(9)
    avg = d.groupby([group, xcol]).agg(dh_cm_mm=("dh_cm_mm", "mean"),
                                      dh_cm_err_mm=("dh_cm_mm", "sem"),
                                      x_dissipation=("x_dissipation", "first"),
                                      seeds=("seed", "size")).reset_index()
    fig, axes = st.figure(1, 1, height_in=4.2)
    ax = axes[0][0]
    for val, g, c, m in st.by_group(avg, group):
        ax.errorbar(g[xcol], g["dh_cm_mm"], yerr=g["dh_cm_err_mm"].fillna(0), marker=m, color=c,
                    ls="none", ms=5, capsize=2, label=glabel.format(val))
        # a slope of -1 through the group's most elastic point
        k = g["x_dissipation"].idxmin()
        x0, y0 = g.loc[k, xcol], g.loc[k, "dh_cm_mm"]
        xs = np.geomspace(g[xcol].min(), g[xcol].max(), 5)
        ax.plot(xs, y0 * x0 / xs, "--", color=c, lw=0.8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_ylabel(r"$h_{cm} - h_{cm,0}$ (mm)")
    if fid == "7a":
        ax.set_xlabel(r"$1 - \varepsilon$")
        title = r"Fig. 7(a): $h_{cm}-h_{cm,0}$ against $1-\varepsilon$" + _beta(scaling, "beta1")
    else:
        ax.set_xlabel(r"$N - 1$")
        title = r"Fig. 7(b): $h_{cm}-h_{cm,0}$ against $N-1$" + _beta(scaling, "beta2")
    ax.set_title(title, fontsize=10.5)
    ax.text(0.02, 0.03, rf"$\Gamma$ = {d['gamma'].iloc[0]:g}, $\varepsilon_p$ = 1, f = 20 Hz; "
            rf"dashed: slope $-1$; fit on X $\leq$ {X_POWER_MAX:g}", transform=ax.transAxes, fontsize=8.5)
    ax.legend(loc="upper right")
    return st.save(fig, avg, out, f"fig{fid}", {"what": "h_cm - h_cm0 (mean over seeds, sem)"})
