"""Figs. 8a-b: the master curve of h_cm against X (Eq. 13) and the fits of psi(X), psi'(X)."""
from __future__ import annotations

import numpy as np

from beadcol.fitting.figures import _style as st

FIGURES = ("8a", "8b")
SWEEPS = ("fig8a", "fig8b")
USES_SCALING = True


_RULE_LABEL = {"eps_p = 1": r"$\varepsilon_p = 1$", "eps_p = eps": r"$\varepsilon_p = \varepsilon$"}


def _val(scaling, name):
    r = scaling[scaling["name"] == name].iloc[0]
    return float(r["value"]), float(r["err"]), r["paper"]


def plot(fid, tables, out, scaling=None):
    from beadcol.fitting import scaling as S
    t = tables["fig8a" if fid == "8a" else "fig8b"]
    d = t[["beads", "eps", "eps_plate", "gamma", "frequency_hz", "seed", "x_dissipation",
           "dh_cm_m", "tau_d_s", "plate_speed_m_s"]].copy()
    d["F_dimensionless"] = S.master_curve(d)
    d["psi_dimensionless"] = S.psi_values(d)
    d["tau_d_scaled_dimensionless"] = S.tau_scaled(d)
    d["tau_d_f"] = d["tau_d_s"] * d["frequency_hz"]
    d["fluidized"] = S.fluidized(d)
    d["eps_plate_rule"] = np.where(d["eps_plate"] == 1.0, "eps_p = 1", "eps_p = eps")
    if fid == "8a":
        return _plot_8a(d, out, scaling)
    return _plot_8b(d, out, scaling, tables.get("fig8a"))


def _plot_8a(d, out, scaling):
    from beadcol.fitting import scaling as S
    fig, axes = st.figure(1, 1, height_in=4.4)
    ax = axes[0][0]
    for k, (rule, g) in enumerate(d.groupby("eps_plate_rule")):
        fl = g[g["fluidized"]]
        ax.loglog(fl["x_dissipation"], fl["F_dimensionless"], ls="none", marker=st.MARKERS[k],
                  ms=3, color=st.COLORS[k], alpha=0.7, label=_RULE_LABEL[rule])
    nf = d[~d["fluidized"]]
    if len(nf):
        ax.loglog(nf["x_dissipation"], nf["F_dimensionless"], ls="none", marker="x", ms=3,
                  color="0.6", label=rf"$\tau_D f \leq$ {S.FLUID_TAU_F:g} (not in the fits)")
    x = np.geomspace(d["x_dissipation"].min(), d["x_dissipation"].max(), 200)
    ax.loglog(x, 4 / (3 * x), "k--", lw=1, label=r"$4/(3X)$ (paper, $X < 0.1$)")
    if scaling is not None and (scaling["name"] == "a1").any():
        a1, a2 = _val(scaling, "a1")[0], _val(scaling, "a2")[0]
        xs = x[x <= S.X_FIT_MAX]
        ax.loglog(xs, 4 / (3 * xs) * (1 - a1 * xs - a2 * xs ** 2), "k-", lw=1,
                  label=r"$4\psi(X)/(3X)$, our fit (Fig. 8b)")
    if scaling is not None and (scaling["name"] == "F_small_X").any():
        v, e, p = _val(scaling, "F_small_X")
        ax.set_title(rf"Fig. 8(a): master curve; $X F(X)$ = {v:.3f} $\pm$ {e:.3f} at $X<0.1$ "
                     rf"(paper 4/3)", fontsize=10.5)
    ax.set_xlabel(r"$X$  (Eq. 13)")
    ax.set_ylabel(r"$(h_{cm} - h_{cm,0})\, g / (A\omega)^2$")
    ax.legend(fontsize=8.5, loc="lower left")
    ax.text(0.98, 0.97, f"{len(d)} runs: N = {d['beads'].min()}..{d['beads'].max()}, "
            rf"$\Gamma$ = {d['gamma'].min():.3g}..{d['gamma'].max():.3g}",
            transform=ax.transAxes, ha="right", va="top", fontsize=8.5)
    return st.save(fig, d, out, "fig8a", {"what": "F(X) = (h_cm - h_cm0) g / (A omega)^2"})


def _plot_8b(d, out, scaling, a_table=None):
    from beadcol.data import paper_reference
    from beadcol.fitting import scaling as S
    ref = paper_reference()["scaling"]
    fig, axes = st.figure(1, 2, height_in=5.0)
    ax, ax2 = axes[0]
    fl, nf = d[d["fluidized"]], d[~d["fluidized"]]
    ax.plot(fl["x_dissipation"], fl["psi_dimensionless"], "o", ms=3, color=st.COLORS[0], alpha=0.6,
            label="runs")
    if len(nf):
        ax.plot(nf["x_dissipation"], nf["psi_dimensionless"], "x", ms=3, color="0.6",
                label=rf"$\tau_D f \leq$ {S.FLUID_TAU_F:g}")
    x = np.linspace(0, 3.6, 200)
    pa1, pa2 = ref["a1"]["value"], ref["a2"]["value"]
    ax.plot(x, 1 - pa1 * x - pa2 * x * x, color="0.5", ls=":", lw=1.2,
            label=f"paper: a1={pa1}, a2={pa2},\nX_c={ref['X_c']['value']}")
    if scaling is not None and (scaling["name"] == "a1").any():
        a1, a1e, _ = _val(scaling, "a1")
        a2, a2e, _ = _val(scaling, "a2")
        xc, xce, _ = _val(scaling, "X_c")
        xl, xle, _ = _val(scaling, "X_c_linear")
        ax.plot(x, 1 - a1 * x - a2 * x * x, "k-", lw=1.3,
                label=f"fit on [0, {S.X_FIT_MAX}]: a1={a1:.3f}, a2={a2:.3f},\nX_c={xc:.2f}±{xce:.2f}")
        fitl = S.fit_linear_root(fl["x_dissipation"], fl["psi_dimensionless"])[2]
        xx = np.linspace(2.0, xl, 20)
        ax.plot(xx, fitl.values[0] + fitl.values[1] * xx, "k--", lw=1.1,
                label=f"linear fit on [2, {S.X_FIT_MAX}]:\nX_c={xl:.2f}±{xle:.2f}")
    ax.axhline(0, color="k", lw=0.6)
    ax.axvline(np.pi, color=st.COLORS[1], lw=0.8, ls="-.", label=r"Bernu & Mazighi $X'_c=\pi$")
    ax.set_xlim(0, 4.1)
    ax.set_ylim(-0.25, 1.15)
    ax.set_xlabel(r"$X$")
    ax.set_ylabel(r"$\psi = (h_{cm}-h_{cm,0}) / (h^{(0)}_{cm}-h_{cm,0})$")
    ax.legend(fontsize=7.5, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, handlelength=1.6)
    ax.set_title(r"Fig. 8(b): $\psi(X)$ at $\Gamma = 10^4$", fontsize=10.5)
    ax2.loglog(fl["x_dissipation"], fl["tau_d_scaled_dimensionless"], "o", ms=3, color=st.COLORS[2],
               alpha=0.6, label=r"runs, $\Gamma = 10^4$")
    if a_table is not None:
        a = a_table[S.fluidized(a_table)]
        ax2.loglog(a["x_dissipation"], S.tau_scaled(a), "s", ms=2.5, color=st.COLORS[3], alpha=0.5,
                   label=r"Fig. 8(a) runs, $\Gamma$ = 10..$10^4$")
    lo = fl["x_dissipation"].min() if a_table is None else a_table["x_dissipation"].min()
    xs = np.geomspace(max(lo, 1e-3), S.X_FIT_MAX, 100)
    pa3, pa4, pg = (ref[k]["value"] for k in ("a3", "a4", "gamma"))
    ax2.loglog(xs, (1 - pa3 * xs - pa4 * xs ** 2) / xs ** pg, color="0.5", ls=":", lw=1.2,
               label=rf"paper: a3, a4, $\gamma$={pg}, C = 1")
    ax2.loglog(xs, np.pi * (1 - pa3 * xs - pa4 * xs ** 2) / xs ** pg, color="0.5", ls="--", lw=1.0,
               label=r"paper, C = $\pi$ (Eq. 16)")
    if scaling is not None and (scaling["name"] == "gamma").any():
        a3, a4, g, c = (_val(scaling, k)[0] for k in ("a3", "a4", "gamma", "tau_prefactor"))
        ge = _val(scaling, "gamma")[1]
        ax2.loglog(xs, c * (1 - a3 * xs - a4 * xs ** 2) / xs ** g, "k-", lw=1.2,
                   label=rf"fit: $\gamma$={g:.3f}±{ge:.3f}, C={c:.2f}," + f"\na3={a3:.3f}, a4={a4:.3f}")
    ax2.set_xlabel(r"$X$")
    ax2.set_ylabel(r"$\tau_D\, g/(A\omega)$")
    ax2.set_title(r"Eq. 16: $\tau_D g/(A\omega) = C\,\psi'(X)/X^\gamma$", fontsize=10.5)
    ax2.legend(fontsize=7.5, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=1, handlelength=1.6)
    fig.tight_layout()
    return st.save(fig, d, out, "fig8b", {"what": "psi(X) and tau_D g/(A omega) against X"})
