"""Fig. 2: trajectories of ten beads (eps = 0.6, eps_p = 1) and the intervals between events."""
from __future__ import annotations

import numpy as np
import pandas as pd

from beadcol.fitting.figures import _style as st

FIGURES = ("2",)
SWEEPS = ("fig2",)
USES_SCALING = False


def plot(fid, tables, out, scaling=None):
    t = tables["fig2"].sort_values("seed")
    row = t.iloc[0]
    ts = np.asarray(row["trajectory_t_s"], float)
    zs = np.asarray([np.asarray(z, float) for z in row["trajectory_z_m"]])
    d = float(row["diameter_mm"]) * 1e-3
    n = int(row["beads"])
    zred = zs - ((np.arange(n) + 0.5) * d)[:, None]  # diameter-independent heights (Sec. III)
    plate = np.asarray(row["plate_z_m"], float)
    dts = np.asarray(row["event_intervals_s"], float)
    fig, axes = st.figure(2, 1, height_in=6.0, sharex=True, gridspec_kw={"height_ratios": [2, 1.2]})
    ax, ax2 = axes[0][0], axes[1][0]
    for k in range(n):
        ax.plot(ts, zred[k] * 1e3, lw=0.9, color=st.COLORS[k % 2])
    ax.plot(ts, plate * 1e3, "k:", lw=1.2, label="plate")
    ax.set_ylabel(r"$z_i'$ (mm), diameter independent")
    ax.legend(loc="upper right")
    ax.set_title(rf"Fig. 2: N = {n}, $\varepsilon$ = {row['eps']:g}, $\varepsilon_p$ = "
                 rf"{row['eps_plate']:g}, f = {row['frequency_hz']:g} Hz, $A\omega$ = "
                 rf"{row['plate_speed_m_s']:.3g} m/s (seed {row['seed']})", fontsize=10.5)
    # event m happens at the running sum of the intervals
    t_ev = np.cumsum(dts)
    pos = dts > 0
    ax2.semilogy(t_ev[pos], dts[pos], "v", ms=2.5, color=st.COLORS[1], mfc="none", mew=0.6)
    zero = int((~pos).sum())
    ax2.set_ylabel(r"$\Delta t^{(m)}$ (s)")
    ax2.set_xlabel("t (s)")
    ax2.text(0.01, 0.04, f"{len(dts)} events; {zero} at zero interval (cluster cascades) not shown",
             transform=ax2.transAxes, fontsize=8.5)
    ax2.set_xlim(0, ts.max() if len(ts) else 0.05)
    fig.tight_layout()
    traj = pd.DataFrame({"t_s": ts, "plate_z_m": plate,
                         **{f"z{k + 1}_reduced_m": zred[k] for k in range(n)}})
    ev = pd.DataFrame({"t_s": t_ev, "event_interval_s": dts})
    st.save_table(ev, out, "fig2_events", {"figure": "2", "seed": int(row["seed"])})
    return st.save(fig, traj, out, "fig2", {"what": "trajectories at 20 kHz", "seed": int(row["seed"])}) + [
        out / "fig2_events.csv"]
