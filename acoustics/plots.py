"""Figures: a trace with its impacts marked, and the bifurcation diagram.

Both are written atomically as PNG (matplotlib's Agg backend; imported on call).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from beadcol.acoustics.traces import TraceReader

__all__ = ["plot_trace", "plot_bifurcation"]


def plot_bifurcation(diagram: pd.DataFrame, path: str | Path, *, frequency_hz: float | None = None):
    """Save ``T_fl`` (or ``T_fl f``) against Gamma as a PNG (atomically)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from beadcol.common.tables import atomic_path
    fig, ax = plt.subplots(figsize=(6, 4))
    y = diagram["branch_s"] * (frequency_hz if frequency_hz else 1e3)
    ax.plot(diagram["gamma"], y, "k.", ms=4)
    ax.set_xlabel("Γ = Aω²/g")
    ax.set_ylabel("T_fl · f" if frequency_hz else "T_fl (ms)")
    ax.set_title("bifurcation diagram of the flight time")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return Path(path)


def plot_trace(trace: TraceReader, result, path: str | Path, *,
               channel: int = 0) -> Path:
    """PNG of the trace (min/max envelope, bounded memory) with the impacts marked.

    Top: the whole trace, impacts as red ticks, bead-bead clicks grey; bottom: a
    zoom on the first 3 impacts' cascades.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from beadcol.common.tables import atomic_path
    n = trace.n_samples
    fs = trace.sample_rate_hz
    bins = max(1, int(math.ceil(n / 10000)))  # (20000 points at most)
    mins, maxs, tb = [], [], []
    step = bins * max(1, (1 << 20) // bins)
    for a in range(0, n, step):
        x = trace.read_channel(channel, a, min(n, a + step))
        m = x.size // bins
        if m == 0:
            continue
        xb = x[: m * bins].reshape(m, bins)
        mins.append(xb.min(axis=1)); maxs.append(xb.max(axis=1))
        tb.append((a + bins * np.arange(m) + bins / 2) / fs)
    fig, axes = plt.subplots(2, 1, figsize=(11, 6))
    ax = axes[0]
    if tb:
        t = np.concatenate(tb)
        ax.fill_between(t, np.concatenate(mins), np.concatenate(maxs), color="tab:blue", lw=0)
    ti = result.impacts["t_s"].to_numpy()
    bead = result.clicks.loc[result.clicks["kind"] == "bead", "t_s"].to_numpy()
    ymax = max(abs(np.concatenate(maxs)).max(), abs(np.concatenate(mins)).max()) if tb else 1.0
    ax.vlines(bead, -ymax, ymax, color="0.6", lw=0.4, label=f"bead-bead clicks ({bead.size})")
    ax.vlines(ti, -ymax, ymax, color="tab:red", lw=0.7, label=f"plate impacts ({ti.size})")
    ax.set_xlabel("t (s)"); ax.set_ylabel(f"signal ({trace.unit})")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(f"{Path(result.source).name}: T_fl mean {result.flight_time_mean_s * 1e3:.3f} ms, "
                 f"branches {np.round(result.branches_s * 1e3, 2).tolist()} ms")
    ax = axes[1]
    if ti.size:
        a = max(0, int((ti[0] - 2e-3) * fs))
        last = ti[min(3, ti.size) - 1]
        b = min(n, int((last + 6e-3) * fs))
        b = min(b, a + int(0.5 * fs))
        x = trace.read_channel(channel, a, b)
        tt = (a + np.arange(x.size)) / fs
        ax.plot(tt * 1e3, x, lw=0.5)
        sel = (result.clicks["t_s"] >= tt[0]) & (result.clicks["t_s"] <= tt[-1])
        for tc, kd in zip(result.clicks.loc[sel, "t_s"], result.clicks.loc[sel, "kind"]):
            ax.axvline(tc * 1e3, color="tab:red" if kd == "plate" else "0.5", lw=0.6,
                       ls="-" if kd == "plate" else ":")
        for tc in ti[(ti >= tt[0]) & (ti <= tt[-1])]:
            ax.axvline(tc * 1e3, color="tab:red", lw=1.5)
        ax.set_xlabel("t (ms)"); ax.set_ylabel(f"signal ({trace.unit})")
        ax.set_title("zoom: impacts (thick red), plate clicks (red), bead-bead clicks (dotted)")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)
    return Path(path)
