"""Fig. 5: number density rho(z*) (a) and kinetic-energy profile theta(z*) = <v^2> (b)."""
from __future__ import annotations

import numpy as np
import pandas as pd

from beadcol.fitting.figures import _style as st

FIGURES = ("5",)
SWEEPS = ("fig5",)
USES_SCALING = False


def plot(fid, tables, out, scaling=None):
    t = tables["fig5"].sort_values("gamma")
    fig, axes = st.figure(1, 2, height_in=3.9)
    ax, ax2 = axes[0]
    rows = []
    for k, r in enumerate(t.itertuples()):
        z = np.asarray(r.profile_z_m, float)
        rho = np.asarray(r.profile_rho_per_m, float)
        th = np.asarray([np.nan if v is None else v for v in r.profile_theta_m2_s2], float)
        c = st.COLORS[k % len(st.COLORS)]
        ax.plot(z * 1e3, rho * 1e-3, color=c, label=rf"$\Gamma$ = {r.gamma:g}")
        ok = rho * 1e-3 > 1e-3  # theta where the density is resolved
        ax2.semilogy(z[ok] * 1e3, th[ok], color=c, label=rf"$\Gamma$ = {r.gamma:g}")
        rows.append(pd.DataFrame({"gamma": r.gamma, "z_mm": z * 1e3, "rho_per_mm": rho * 1e-3,
                                  "theta_m2_s2": th}))
    ax.set_xlabel(r"$z^*$ (mm)")
    ax.set_ylabel(r"$\rho(z^*)$ (beads/mm)")
    ax.set_title("(a) density", fontsize=10.5)
    ax.legend()
    ax2.set_xlabel(r"$z^*$ (mm)")
    ax2.set_ylabel(r"$\theta(z^*) = \langle v^2\rangle$ (m$^2$/s$^2$)")
    ax2.set_title("(b) kinetic energy", fontsize=10.5)
    r0 = t.iloc[0]
    fig.suptitle(rf"Fig. 5: N = {int(r0['beads'])}, $\varepsilon$ = {r0['eps']:g}, "
                 rf"$\varepsilon_p$ = {r0['eps_plate']:g}, f = {r0['frequency_hz']:g} Hz, "
                 rf"d = {r0['diameter_mm']:g} mm", y=1.02)
    ax.set_xlim(0, None)
    ax2.set_xlim(0, None)
    fig.tight_layout()
    return st.save(fig, pd.concat(rows, ignore_index=True), out, "fig5",
                   {"what": "rho(z*) and theta(z*) profiles"})
