"""Figs. 3(a)-(c): trajectories shaded by speed (light: fast) and the c.m. spectrum (inset)."""
from __future__ import annotations

import numpy as np
import pandas as pd

from beadcol.fitting.figures import _style as st

FIGURES = ("3a", "3b", "3c")
SWEEPS = ("fig3",)
USES_SCALING = False
GAMMA = {"3a": 8.0, "3b": 2.0, "3c": 1.5}
WINDOW_PERIODS = 3.0


def plot(fid, tables, out, scaling=None):
    from matplotlib.collections import LineCollection
    t = tables["fig3"]
    row = t.iloc[int(np.argmin(np.abs(t["gamma"] - GAMMA[fid])))]
    f = float(row["frequency_hz"])
    ts = np.asarray(row["trajectory_t_s"], float)
    keep = ts <= ts[0] + WINDOW_PERIODS / f
    ts = ts[keep]
    zs = np.asarray([np.asarray(z, float)[keep] for z in row["trajectory_z_m"]])
    plate = np.asarray(row["plate_z_m"], float)[keep]
    speeds = np.abs(np.gradient(zs, ts, axis=1))
    vmax = float(np.quantile(speeds, 0.99)) or 1.0
    fig, axes = st.figure(1, 2, height_in=4.2, gridspec_kw={"width_ratios": [2.3, 1]})
    ax, ins = axes[0]
    ax.set_facecolor("white")
    for k in range(zs.shape[0]):
        pts = np.column_stack([ts - ts[0], zs[k] * 1e3])
        seg = np.stack([pts[:-1], pts[1:]], axis=1)
        lc = LineCollection(seg, cmap="gray_r", norm=None, linewidths=1.6)
        # light grey = fast, dark = slow (the paper's grey code): reversed map of 1 - v/vmax
        lc.set_array(1 - np.clip(speeds[k, :-1] / vmax, 0, 1))
        lc.set_clim(-0.6, 1.0)  # the fastest stay visible as light grey
        ax.add_collection(lc)
    ax.plot(ts - ts[0], plate * 1e3, "k:", lw=1)
    ax.set_xlim(0, ts[-1] - ts[0])
    ax.set_ylim(min(plate.min(), zs.min()) * 1e3 - 1, zs.max() * 1e3 * 1.05)
    ax.set_xlabel(f"time after t = {ts[0]:.0f} s (s)")
    ax.set_ylabel(r"$z_i$ (mm), bead centres")
    ax.set_title(f"light = fast (to {vmax:.2f} m/s), dark = slow", fontsize=9.5)
    fig.suptitle(rf"Fig. 3({fid[-1]}): N = {int(row['beads'])}, f = {f:g} Hz, $\Gamma$ = "
                 rf"{row['gamma']:.3g}, $\varepsilon$ = {row['eps']:g}, $\varepsilon_p$ = "
                 rf"{row['eps_plate']:g}", y=1.0)
    fr = np.asarray(row["spectrum_f_hz"], float)
    pw = np.asarray(row["spectrum_power_m2"], float)
    sel = (fr > 0) & (fr <= 2.2 * f)
    ins.semilogy(fr[sel], pw[sel] * 1e6, lw=0.8, color=st.COLORS[0])
    ins.set_xlabel("f (Hz)")
    ins.set_ylabel(r"c.m. power spectrum (mm$^2$)")
    ins.set_title(f"c.m. spectrum ({int(row['cm_samples_count'])} samples)", fontsize=9.5)
    fig.tight_layout()
    st.save_table(pd.DataFrame({"f_hz": fr, "power_m2": pw}), out, f"fig{fid}_spectrum",
                  {"figure": fid, "what": "one-sided power spectrum of h_cm(t), sums to its variance"})
    traj = pd.DataFrame({"t_s": ts, "plate_z_m": plate,
                         **{f"z{k + 1}_m": zs[k] for k in range(zs.shape[0])},
                         **{f"v{k + 1}_abs_m_s": speeds[k] for k in range(zs.shape[0])}})
    return st.save(fig, traj, out, f"fig{fid}", {"what": "trajectories, speeds by differences"}) + [
        out / f"fig{fid}_spectrum.csv"]
