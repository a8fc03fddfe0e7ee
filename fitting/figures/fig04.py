"""Fig. 4: the dilatation lambda = g <z_N - z_1> / (A omega)^2 (Eq. 7) against Gamma."""
from __future__ import annotations

import numpy as np

from beadcol.fitting.figures import _style as st

FIGURES = ("4",)
SWEEPS = ("fig4_6",)
USES_SCALING = False


def plot(fid, tables, out, scaling=None):
    t = tables["fig4_6"]
    data = t[["beads", "eps", "frequency_hz", "gamma", "amplitude_mm", "lambda", "tau_d_s"]].rename(
        columns={"tau_d_s": "tau_d_s"}).sort_values(["beads", "frequency_hz", "gamma"])
    ns = sorted(data["beads"].unique())
    fig, axes = st.figure(1, len(ns), height_in=3.4, sharey=True)
    for ax, n in zip(axes[0], ns):
        d = data[data["beads"] == n]
        for f, g, c, m in st.by_group(d, "frequency_hz"):
            ax.plot(g["gamma"], g["lambda"], marker=m, color=c, ms=4, lw=0.8, label=f"{f:g} Hz")
        ax.set_xscale("log")
        ax.set_title(f"N = {n}")
        ax.set_xlabel(r"$\Gamma = A\omega^2/g$")
    axes[0][0].set_ylabel(r"$\lambda = g\langle z_N - z_1\rangle/(A\omega)^2$")
    axes[0][-1].legend(title="f", fontsize=8, loc="best")
    fig.suptitle(rf"Fig. 4: dilatation, $\varepsilon$ = {data['eps'].iloc[0]:g}, "
                 r"$\varepsilon_p$ = 1", y=1.02)
    data = data.rename(columns={"lambda": "lambda_dimensionless"})
    return st.save(fig, data, out, "fig4", {"what": "lambda against Gamma (Eq. 7)"})
