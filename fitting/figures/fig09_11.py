"""Figs. 9-11: experiment against simulation.

The experimental side comes from the recorded runs shipped in ``data/demo/`` (analysed
here with :func:`beadcol.vision.analyse_run` and :func:`beadcol.acoustics.analyse_run`; the
results are cached under ``OUT/experiments/``): the steel column ``steel-n10-f21`` (N = 10,
A = 1.97 mm, f = 21 Hz: one point of Fig. 9(d) and the measured profile of Fig. 10) and the
aluminium column ``aluminium_mic`` (its T_fl branches at one Gamma of Fig. 11).  The
simulation side is the sweeps fig9, fig10, fig11 at the paper's eps = 0.92 (steel) and
eps = 0.6 (aluminium).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from beadcol.common.constants import G_M_S2
from beadcol.fitting.figures import _style as st

FIGURES = ("9", "10", "11")
SWEEPS = ("fig9", "fig10", "fig11")
USES_SCALING = True
STEEL_RUN = "steel-n10-f21"
ALUMINIUM_RUN = "aluminium_mic"


def experiments(out: Path) -> dict:
    """The demo runs' analyses (cached as ``out/experiments/RUN.json``)."""
    from beadcol.common.tables import write_json
    from beadcol.data import demo_dir
    cache = out / "experiments"
    cache.mkdir(parents=True, exist_ok=True)
    got = {}
    for name in (STEEL_RUN, ALUMINIUM_RUN):
        path = cache / f"{name}.json"
        if path.is_file():
            got[name] = json.loads(path.read_text())
            continue
        run = Path(demo_dir()) / name
        if name == STEEL_RUN:
            import tempfile
            from beadcol.vision import analyse_run
            with tempfile.TemporaryDirectory() as tmp:
                d = analyse_run(run, out_dir=Path(tmp)).to_dict()
        else:
            from beadcol.acoustics import analyse_run
            d = analyse_run(run).to_dict()
        import tomllib
        d["experiment"] = tomllib.loads((run / "experiment.toml").read_text())
        write_json(d, path)
        got[name] = json.loads(path.read_text())
    return got


def _law_mm(beads, eps, gamma, f, d_mm, a1, a2):
    """Eq. 15: h_cm = N d / 2 + (4/3) (A omega)^2 / (g X) psi(X), diameter dependent (mm)."""
    x = (beads - 1) * (1 - eps)
    aw = gamma * G_M_S2 / (2 * math.pi * f)
    return beads * d_mm / 2 + 1e3 * (4 / 3) * aw ** 2 / (G_M_S2 * x) * (1 - a1 * x - a2 * x * x)


def plot(fid, tables, out, scaling=None, exp=None):
    exp = exp if exp is not None else experiments(out)
    return {"9": _fig9, "10": _fig10, "11": _fig11}[fid](tables, out, scaling, exp)


def _coeffs(scaling):
    from beadcol.data import paper_reference
    ref = paper_reference()["scaling"]
    paper = (ref["a1"]["value"], ref["a2"]["value"])
    ours = None
    if scaling is not None and (scaling["name"] == "a1").any():
        v = scaling.set_index("name")["value"]
        ours = (float(v["a1"]), float(v["a2"]))
    return paper, ours


def _fig9(tables, out, scaling, exp):
    t = tables["fig9"].copy()
    t["h_cm_mm"] = t["h_cm_m"] * 1e3
    g = t.groupby(["label", "beads", "frequency_hz", "gamma", "amplitude_mm"]).agg(
        h_cm_mm=("h_cm_mm", "mean"), h_cm_err_mm=("h_cm_mm", "sem"),
        eps=("eps", "first"), diameter_mm=("diameter_mm", "first")).reset_index()
    paper, ours = _coeffs(scaling)
    steel = exp[STEEL_RUN]
    e = steel["experiment"]
    fig, axes = st.figure(2, 3, height_in=6.4)
    titles = {"9a": "(a) f = 16.5 Hz", "9b": "(b) f = 15 Hz", "9c": "(c) A = 3.42 mm",
              "9d": "(d) A = 1.96 mm", "9e": "(e) A = 2.98 mm, f = 15 Hz"}
    for ax, lab in zip(axes.ravel(), titles):
        d = g[g["label"] == lab].sort_values("beads" if lab == "9e" else "gamma")
        x = d["beads"] if lab == "9e" else d["gamma"]
        ax.errorbar(x, d["h_cm_mm"], yerr=d["h_cm_err_mm"].fillna(0), fmt="s", ms=3.5,
                    color=st.COLORS[0], capsize=1.5, label="simulation")
        for (a1, a2), style, name in ((paper, ":", "Eq. 15, paper"), (ours, "-", "Eq. 15, our fit")):
            if a1 is None:
                continue
            law = _law_mm(d["beads"], d["eps"], d["gamma"], d["frequency_hz"], d["diameter_mm"], a1, a2)
            ax.plot(x, law, style, color="k", lw=1, label=name)
        if lab == "9d":
            f_e = e["drive"]["frequency_hz"]
            gam = e["drive"]["amplitude_mm"] * 1e-3 * (2 * math.pi * f_e) ** 2 / G_M_S2
            ax.errorbar([gam], [steel["h_cm_mm"]], yerr=[steel["h_cm_err_mm"]], fmt="o", ms=6,
                        mfc="none", color=st.COLORS[1], label=f"recorded run ({f_e:g} Hz, "
                                                          f"A = {e['drive']['amplitude_mm']:g} mm)")
        ax.set_title(titles[lab], fontsize=10)
        ax.set_xlabel("N" if lab == "9e" else r"$\Gamma$")
        ax.set_ylabel(r"$h_{cm}$ (mm)")
        ax.set_ylim(0, max(d["h_cm_mm"].max() * 1.6, 10))
    axes[0, 0].legend(fontsize=7.5, loc="upper left")
    axes[1, 1].legend(fontsize=7.5, loc="upper left")
    axes[1, 0].legend(fontsize=7, loc="upper left")
    ax = axes[1, 2]
    ax.axis("off")
    ax.text(0.0, 0.95, "steel: N = 10 (a-d),\n" r"$\varepsilon$ = 0.92, $\varepsilon_p$ = 1," "\n"
            "d = 2.99 mm\n\nsquares: simulation,\nmean of seeds\n\nexperiment: the shipped\n"
            f"recorded run {STEEL_RUN}\n(the paper's own data\nare not available)",
            va="top", fontsize=9, transform=ax.transAxes)
    fig.suptitle("Fig. 9: c.m. height of steel columns, experiment against simulation", y=1.0)
    fig.tight_layout()
    return st.save(fig, g, out, "fig9", {"what": "h_cm (diameter dependent) by panel",
                                         "experiment_run": STEEL_RUN,
                                         "experiment_h_cm_mm": steel["h_cm_mm"],
                                         "experiment_h_cm_err_mm": steel["h_cm_err_mm"]})


def _fig10(tables, out, scaling, exp):
    t = tables["fig10"]
    steel = exp[STEEL_RUN]
    fig, axes = st.figure(1, 1, height_in=4.2)
    ax = axes[0][0]
    zs = np.asarray(t["profile_z_m"].iloc[0], float) * 1e3
    rho = np.mean([np.asarray(r, float) for r in t["profile_rho_per_m"]], axis=0) * 1e-3
    ax.plot(zs, rho, "-", color=st.COLORS[0], lw=1.5,
            label=f"simulation, {len(t)} seed(s), h_cm = {t['h_cm_m'].mean() * 1e3:.3g} mm")
    ze = np.asarray(steel["z_mm"], float)
    de = np.asarray(steel["density"], float)
    ee = np.asarray(steel["density_err"], float)
    ax.errorbar(ze, de, yerr=ee, fmt="o", ms=3, mfc="none", color=st.COLORS[1], elinewidth=0.6,
                label=f"recorded run {STEEL_RUN}, h_cm = {steel['h_cm_mm']:.3g} ± "
                      f"{steel['h_cm_err_mm']:.2g} mm")
    ax.set_xlabel(r"$z$ (mm) above the plate's mean surface")
    ax.set_ylabel(r"$\rho$ (beads/mm)")
    ax.set_xlim(0, max(zs[rho > 1e-3].max(), ze.max()) * 1.05)
    r0 = t.iloc[0]
    ax.set_title(rf"Fig. 10: N = {int(r0['beads'])}, f = {r0['frequency_hz']:g} Hz, A = "
                 rf"{r0['amplitude_mm']:.3g} mm, $\varepsilon$ = {r0['eps']:g}, "
                 rf"$\varepsilon_p$ = {r0['eps_plate']:g}", fontsize=10.5)
    ax.legend(fontsize=8.5)
    data = pd.concat([pd.DataFrame({"source": "simulation", "z_mm": zs, "rho_per_mm": rho}),
                      pd.DataFrame({"source": "experiment", "z_mm": ze, "rho_per_mm": de,
                                    "rho_err_per_mm": ee})], ignore_index=True)
    return st.save(fig, data, out, "fig10", {"what": "number density against height",
                                             "experiment_run": STEEL_RUN})


def _fig11(tables, out, scaling, exp):
    t = tables["fig11"].sort_values("gamma")
    al = exp[ALUMINIUM_RUN]
    rows = []
    for r in t.itertuples():
        ft = np.asarray(r.flight_times_s, float)
        ft = ft[len(ft) // 3:]  # after the column has settled on its attractor
        rows.append(pd.DataFrame({"gamma": r.gamma, "t_fl_s": ft}))
    data = pd.concat(rows, ignore_index=True)
    f = float(t["frequency_hz"].iloc[0])
    fig, axes = st.figure(1, 1, height_in=4.4)
    ax = axes[0][0]
    ax.plot(data["gamma"], data["t_fl_s"] * f, "o", ms=2.2, color=st.COLORS[0], alpha=0.5, mew=0)
    ax.plot([], [], "s", ms=3, color=st.COLORS[0], label=rf"simulation, $\varepsilon$ = "
                                                       f"{t['eps'].iloc[0]:g}, N = {int(t['beads'].iloc[0])}")
    br = np.asarray(al.get("branches_s") or [], float)
    if br.size:
        fa = al["frequency_hz"]
        ax.plot(np.full(br.size, al["gamma"]), br * fa, "o", ms=8, mfc="none", mew=1.5,
                color=st.COLORS[1], label=f"recorded run {ALUMINIUM_RUN} (f = {fa:g} Hz), branches")
    ax.set_xlabel(r"$\Gamma$")
    ax.set_ylabel(r"$T_{fl}\, f$ (flight time in drive periods)")
    ax.set_title(f"Fig. 11: flight times of an aluminium column (f = {f:g} Hz)", fontsize=10.5)
    ax.legend(fontsize=8.5, loc="upper left")
    data["t_fl_periods"] = data["t_fl_s"] * f
    return st.save(fig, data, out, "fig11", {"what": "T_fl after the first third of each run",
                                             "experiment_run": ALUMINIUM_RUN,
                                             "experiment_gamma": al["gamma"],
                                             "experiment_branches_s": list(br)})
