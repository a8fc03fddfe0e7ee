"""Figs. 12-14: collisions of clusters (Appendix A), from trajectories recorded at 20 kHz.

Fig. 12: clusters of 2 and 3 beads meeting in flight (eps = 0.8) with inner gaps s from
1e-2 mm to 0 (LRV): after the collision the trajectories coincide as s -> 0.  Fig. 13: a
cluster of 5 hitting the plate, LRV against ICW (Bernu & Mazighi's independent collision
waves): equal for small X (eps = 0.9), different for large X (eps = 0.6).  Fig. 14: 3
beads hitting 2 resting on the plate.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from beadcol.fitting.figures import _style as st

FIGURES = ("12", "13", "14")
SWEEPS = ("fig12_14",)
USES_SCALING = False


T_COMPARE_S = 0.015
"""Fig. 12 compares the beads' velocities at this time, after the clusters' collision."""


def _velocity_at(row, t_s):
    ts, zs = _traj(row)
    k = int(np.searchsorted(ts, t_s))
    return (zs[:, k + 1] - zs[:, k - 1]) / (ts[k + 1] - ts[k - 1])


def _traj(row):
    ts = np.asarray(row["trajectory_t_s"], float)
    zs = np.asarray([np.asarray(z, float) for z in row["trajectory_z_m"]])
    return ts, zs


def _draw(ax, row, style="-", color=None, label=None, lw=1.2):
    ts, zs = _traj(row)
    for k in range(zs.shape[0]):
        ax.plot(ts * 1e3, zs[k] * 1e3, style, color=color or st.COLORS[k % len(st.COLORS)], lw=lw,
                label=label if k == 0 else None)


def _frame(rows, fid):
    out = []
    for r in rows:
        ts, zs = _traj(r)
        df = pd.DataFrame({"t_s": ts, **{f"z{k + 1}_m": zs[k] for k in range(zs.shape[0])}})
        df.insert(0, "method", r["method"])
        df.insert(0, "eps", r["eps"])
        df.insert(0, "gap_mm", r.get("tag_gap_mm", 0.0))
        out.append(df)
    return pd.concat(out, ignore_index=True)


def plot(fid, tables, out, scaling=None):
    t = tables["fig12_14"]
    sel = t[t["label"] == f"fig{fid}"]
    rows = [r for _, r in sel.iterrows()]
    meta = {}
    if fid == "12":
        fig, axes = st.figure(1, 1, height_in=4.4)
        ax = axes[0][0]
        rows.sort(key=lambda r: -r["tag_gap_mm"])
        ref = _velocity_at(rows[-1], T_COMPARE_S)  # s = 0 (LRV)
        for k, r in enumerate(rows):
            lab = f"s = {r['tag_gap_mm']:g} mm" + (" (LRV)" if r["tag_gap_mm"] == 0 else "")
            _draw(ax, r, "-" if r["tag_gap_mm"] == 0 else "--", st.COLORS[k], lab,
                  lw=1.8 if r["tag_gap_mm"] == 0 else 0.9)
            meta[f"v_max_diff_to_lrv_s{r['tag_gap_mm']:g}_m_s"] = float(
                np.max(np.abs(_velocity_at(r, T_COMPARE_S) - ref)))
        ax.set_title(r"Fig. 12: clusters of 2 and 3 beads colliding, $\varepsilon$ = 0.8" + "\n"
                     f"max |v - v(s = 0)| at t = {T_COMPARE_S * 1e3:g} ms, by s: " + ", ".join(
                         f"{v:.1e}" for v in list(meta.values())[:-1]) + " m/s", fontsize=9.5)
    elif fid == "13":
        fig, axes = st.figure(1, 2, height_in=4.0, sharey=True)
        for ax, eps in zip(axes[0], (0.9, 0.6)):
            pair = {r["method"]: r for r in rows if abs(r["eps"] - eps) < 1e-9}
            _draw(ax, pair["lrv"], "-", st.COLORS[0], "LRV", lw=1.8)
            _draw(ax, pair["icw"], "--", st.COLORS[1], "ICW", lw=1.0)
            (_, za), (_, zb) = _traj(pair["lrv"]), _traj(pair["icw"])
            m = min(za.shape[1], zb.shape[1])
            dz = float(np.max(np.abs(za[:, :m] - zb[:, :m])))
            meta[f"trajectory_max_diff_lrv_icw_eps{eps:g}_m"] = dz
            ax.set_title(rf"$\varepsilon$ = {eps:g}, X = {4 * (1 - eps):.2g}" + "\n"
                         f"max |z(LRV) - z(ICW)| = {dz * 1e3:.2g} mm", fontsize=9.5)
            ax.legend(loc="upper right")
        fig.suptitle(r"Fig. 13: a cluster of 5 beads hits the plate ($\varepsilon_p$ = 1)", y=1.01)
    else:
        fig, axes = st.figure(1, 1, height_in=4.2)
        ax = axes[0][0]
        _draw(ax, rows[0])
        ax.set_title(r"Fig. 14: 3 beads hit 2 resting on the plate, $\varepsilon$ = "
                     f"{rows[0]['eps']:g}", fontsize=10.5)
    for ax in axes.ravel():
        ax.axhline(0, color="k", lw=1.5)
        ax.set_xlabel("t (ms)")
    axes[0][0].set_ylabel(r"$z_i$ (mm), bead centres")
    if fid == "12":
        axes[0][0].legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    return st.save(fig, _frame(rows, fid), out, f"fig{fid}", {"what": "trajectories at 20 kHz", **meta})
