"""Fig. 15: h_cm - h_cm0, tau_D and lambda against the cutoff velocity v_c (Appendix A 2)."""
from __future__ import annotations

import numpy as np

from beadcol.fitting.figures import _style as st

FIGURES = ("15",)
SWEEPS = ("fig15",)
USES_SCALING = False


def plot(fid, tables, out, scaling=None):
    t = tables["fig15"]
    g = t.groupby("v_cut_m_s").agg(dh_cm_mm=("dh_cm_m", lambda x: 1e3 * x.mean()),
                                   dh_cm_err_mm=("dh_cm_m", lambda x: 1e3 * x.sem()),
                                   tau_d_s=("tau_d_s", "mean"), tau_d_err_s=("tau_d_s", "sem"),
                                   lambda_dimensionless=("lambda", "mean"),
                                   lambda_err=("lambda", "sem"),
                                   events=("events", "mean")).reset_index()
    aw = float(t["plate_speed_m_s"].iloc[0])
    fig, axes = st.figure(3, 1, height_in=6.6, sharex=True)
    for ax, (col, err, lab, c, m) in zip(axes[:, 0], (
            ("dh_cm_mm", "dh_cm_err_mm", r"$h_{cm}-h_{cm,0}$ (mm)", st.COLORS[0], "^"),
            ("tau_d_s", "tau_d_err_s", r"$\tau_D$ (s)", st.COLORS[1], "o"),
            ("lambda_dimensionless", "lambda_err", r"$\lambda$", st.COLORS[2], "s"))):
        ax.errorbar(g["v_cut_m_s"], g[col], yerr=g[err].fillna(0), marker=m, color=c, ms=5,
                    capsize=2, lw=0.8)
        ax.set_ylabel(lab)
        ax.axvline(aw, color="0.5", ls=":", lw=1)
        ax.axvline(1e-4 * aw, color="0.5", ls="--", lw=0.8)
    axes[0, 0].set_xscale("log")
    axes[-1, 0].set_xlabel(r"$v_c$ (m/s)")
    axes[0, 0].set_title(rf"Fig. 15: N = {int(t['beads'].iloc[0])}, $A\omega$ = {aw:g} m/s "
                         rf"(dotted), $\varepsilon$ = {t['eps'].iloc[0]:g}, $\varepsilon_p$ = 1; "
                         r"dashed: the default $v_c = 10^{-4} A\omega$", fontsize=9.5)
    fig.tight_layout()
    return st.save(fig, g, out, "fig15", {"what": "mean over seeds and sem against v_c"})
