"""Fig. 6: the dissipation time tau_D = <E>/<P> (Eq. 8) against Gamma (the runs of Fig. 4).

The paper plots tau_D; the collapse it states (tau_D f proportional to Gamma in the
fluidized regime, Eq. 9) shows on tau_D f, which is plotted with a line of slope 1.
"""
from __future__ import annotations

import numpy as np

from beadcol.fitting.figures import _style as st

FIGURES = ("6",)
SWEEPS = ("fig4_6",)
USES_SCALING = False


def plot(fid, tables, out, scaling=None):
    t = tables["fig4_6"]
    data = t[["beads", "eps", "frequency_hz", "gamma", "amplitude_mm", "tau_d_s"]].copy()
    data["tau_d_f"] = data["tau_d_s"] * data["frequency_hz"]
    data = data.sort_values(["beads", "frequency_hz", "gamma"])
    fig, axes = st.figure(1, 2, height_in=3.6)
    ax, ax2 = axes[0]
    fmark = {f: st.MARKERS[k % len(st.MARKERS)] for k, f in enumerate(sorted(data["frequency_hz"].unique()))}
    for n, g, c, _ in st.by_group(data, "beads"):
        for f, gf in g.groupby("frequency_hz"):
            ax.plot(gf["gamma"], gf["tau_d_s"], ls="none", marker=fmark[f], color=c, ms=4, mfc="none")
            ax2.plot(gf["gamma"], gf["tau_d_f"], ls="none", marker=fmark[f], color=c, ms=4, mfc="none")
        ax2.plot([], [], color=c, marker="o", ls="none", label=f"N = {n}")
    for f, m in fmark.items():
        ax.plot([], [], color="0.3", marker=m, ls="none", mfc="none", label=f"{f:g} Hz")
    g = np.geomspace(data["gamma"].min(), data["gamma"].max(), 10)
    top = data.loc[data["gamma"] == data["gamma"].max(), "tau_d_f"].median()
    ax2.plot(g, top * g / g[-1], "k--", lw=1, label=r"$\propto \Gamma$")
    for a in (ax, ax2):
        a.set_xscale("log")
        a.set_yscale("log")
        a.set_xlabel(r"$\Gamma = A\omega^2/g$")
    ax.set_ylabel(r"$\tau_D$ (s)")
    ax2.set_ylabel(r"$\tau_D\, f$")
    ax.legend(fontsize=7.5, ncol=2, loc="upper left")
    ax2.legend(fontsize=8, loc="upper left")
    fig.suptitle(rf"Fig. 6: dissipation time, $\varepsilon$ = {data['eps'].iloc[0]:g}, "
                 r"$\varepsilon_p$ = 1", y=1.02)
    fig.tight_layout()
    data = data.rename(columns={"tau_d_f": "tau_d_times_f_dimensionless"})
    return st.save(fig, data, out, "fig6", {"what": "tau_D against Gamma (Eq. 8, 9)"})
