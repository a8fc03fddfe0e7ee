"""The fit's report folder: ``index.html`` with PNG figures and CSV tables beside it.

Figures, in the manner of the paper's Figs. 9-11: per run the density profile rho(z)
measured against simulated at the best eps; h_cm measured and simulated against Gamma
or N over the runs; T_fl measured and simulated against Gamma; the residuals of every
summary in units of their error; chi2(eps) with the posterior; the emulator over eps
with the design simulations.  Tables: ``parameters.csv`` (the fitted values),
``grid.csv`` (chi2 and posterior), ``design.csv`` (every simulation), ``observables.csv``
(measured, simulated, emulated per run and summary).
"""
from __future__ import annotations

import html
from pathlib import Path

import numpy as np
import pandas as pd

__all__ = ["write_report"]


def _fig(path: Path, draw) -> str:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    try:
        draw(ax)
        fig.tight_layout()
        fig.savefig(path, dpi=90)
    finally:
        plt.close(fig)
    return path.name


def _observables_frame(res) -> pd.DataFrame:
    rows = []
    for r in res.runs:
        for kind, o in r["observables"].items():
            for k, lab in enumerate(o["labels"]):
                m, e = o["measured"][k], o["measured_err"][k]
                s, se = o["simulated"][k], o["simulated_err"][k]
                rows.append({"run": r["name"], "kind": kind, "summary": lab, "measured": m,
                             "measured_err": e, "simulated": s, "simulated_err": se,
                             "emulated": o["emulated"][k], "emulated_err": o["emulated_err"][k],
                             "pull": (m - s) / np.hypot(e, se) if np.hypot(e, se) > 0 else np.nan})
    return pd.DataFrame(rows)


def write_report(res, folder: str | Path) -> Path:
    """Write the report of a :class:`~beadcol.fitting.fit.FitResult` into ``folder``.

    Returns the path of ``index.html``.  ``folder`` must exist (the command line builds it
    with :func:`beadcol.common.tables.output_dir`, so that it is complete or absent).
    """
    from beadcol.common.tables import write_table
    out = Path(folder)
    figs: list[tuple[str, str]] = []
    # --- tables
    write_table(res.to_frame(), out / "parameters.csv")
    write_table(res.grid, out / "grid.csv")
    write_table(res.design, out / "design.csv")
    obs = _observables_frame(res)
    write_table(obs, out / "observables.csv")

    # --- chi2 and posterior
    figs.append(("chi2(eps) and the posterior" if res.eps_plate is None else
                 "The posterior of eps and eps_plate",
                 _fig(out / "chi2.png", lambda ax: res.plot(ax=ax))))

    # --- per-run density profiles (Fig. 9/10)
    for r, o in zip(res.runs, res.observed):
        s = o.summary("video")
        if s is None:
            continue
        sims = [x for x in res.best_sims.get(r["name"], []) if x.profile_z_mm]

        def draw(ax, s=s, sims=sims, r=r):
            z = np.asarray(s.details.get("z_mm", []), float)
            rho = np.asarray(s.details.get("density_per_mm", []), float)
            err = np.asarray(s.details.get("density_err_per_mm", []), float)
            if z.size:
                ax.fill_between(z, rho - err, rho + err, color="C0", alpha=0.3, lw=0)
                ax.plot(z, rho, color="C0", label="measured (video)")
            if sims:
                zs = np.asarray(sims[0].profile_z_mm)
                rs = np.mean([np.asarray(x.profile_per_mm) for x in sims], axis=0)
                ax.plot(zs, rs, color="C3", ls="--", label=f"simulated, eps = {res.eps:.3f}")
            for e in s.edges_mm:
                ax.axvline(e, color="0.6", lw=0.6, ls=":")
            ax.set_xlabel("z above the plate's mean surface (mm)")
            ax.set_ylabel("rho (beads / mm)")
            ax.set_title(f"{r['name']}: N = {r['beads']}, Gamma = {r['gamma']:.3g}")
            ax.legend()
        figs.append((f"Density profile of {html.escape(r['name'])} (dotted: the summary's bins)",
                     _fig(out / f"profile_{_safe(r['name'])}.png", draw)))

    # --- h_cm against Gamma or N (Fig. 10 style) and T_fl against Gamma (Fig. 11 style)
    def series(kind, k):
        xs = []
        for r in res.runs:
            o = r["observables"].get(kind)
            if o:
                xs.append((r, o["measured"][k], o["measured_err"][k], o["simulated"][k],
                           o["simulated_err"][k]))
        return xs

    hc = series("video", 0)
    if hc:
        byN = len({r["gamma"] for r, *_ in hc}) == 1 and len({r["beads"] for r, *_ in hc}) > 1

        def draw_h(ax):
            x = np.array([r["beads"] if byN else r["gamma"] for r, *_ in hc], float)
            m, me, s, se = (np.array([t[i] for t in hc], float) for i in range(1, 5))
            ax.errorbar(x, m, me, fmt="o", color="C0", label="measured (video)")
            ax.errorbar(x, s, se, fmt="s", mfc="none", color="C3",
                        label=f"simulated, eps = {res.eps:.3f}")
            for (r, *_), xi, yi in zip(hc, x, m):
                ax.annotate(f"N={r['beads']}" if not byN else f"G={r['gamma']:.2g}", (xi, yi),
                            textcoords="offset points", xytext=(6, 0), fontsize=7)
            ax.set_xlabel("N" if byN else "Gamma")
            ax.set_ylabel("h_cm (mm)")
            ax.legend()
        figs.append(("h_cm against " + ("N" if byN else "Gamma"), _fig(out / "h_cm.png", draw_h)))
    tf = series("audio", 0)
    if tf:
        def draw_t(ax):
            for r, o in zip(res.runs, res.observed):
                s = o.summary("audio")
                if s is None:
                    continue
                t = np.asarray(s.details.get("t_fl_periods", []), float)
                ax.plot(np.full(t.size, r["gamma"]), t, "o", color="C0", ms=3, alpha=0.4)
                for x in res.best_sims.get(r["name"], [])[:1]:
                    if x.flight_times_periods:
                        ts = np.asarray(x.flight_times_periods, float)
                        ax.plot(np.full(ts.size, r["gamma"]) + 0.03, ts, "s", mfc="none",
                                color="C3", ms=3, alpha=0.4)
            ax.plot([], [], "o", color="C0", label="measured (microphone)")
            ax.plot([], [], "s", mfc="none", color="C3", label=f"simulated, eps = {res.eps:.3f}")
            ax.set_xlabel("Gamma")
            ax.set_ylabel("T_fl f (drive periods)")
            ax.legend()
        figs.append(("Flight times T_fl against Gamma", _fig(out / "t_fl.png", draw_t)))

    # --- residuals
    if len(obs):
        def draw_r(ax):
            y = obs["pull"].to_numpy(float)
            ax.axhspan(-1, 1, color="0.9")
            ax.plot(np.arange(y.size), y, "o")
            ax.axhline(0, color="k", lw=0.6)
            ax.set_xticks(np.arange(y.size))
            ax.set_xticklabels([f"{a}\n{b}" for a, b in zip(obs["run"], obs["summary"])],
                               fontsize=6, rotation=30)
            ax.set_ylabel("(measured - simulated) / error")
        figs.append(("Residuals at the best eps", _fig(out / "residuals.png", draw_r)))

    # --- the emulator
    for name, kinds in res.emulated.items():
        for kind, df in kinds.items():
            lab = [c for c in df.columns if c != "eps" and not c.endswith(("_err", "_run_sd"))][0]
            d = res.design[res.design["run"] == name]
            col = f"{kind}:{lab}"

            def draw_e(ax, df=df, lab=lab, d=d, col=col):
                m, e = df[lab].to_numpy(), df[lab + "_err"].to_numpy()
                ax.fill_between(df["eps"], m - e, m + e, color="C2", alpha=0.3, lw=0)
                ax.plot(df["eps"], m, color="C2", label="emulator (mean +- its error)")
                if col in d:
                    ax.plot(d["eps"], d[col], ".", color="k", ms=3, label="simulations")
                ax.axvline(res.eps, color="C1", lw=0.8)
                ax.set_xlabel("eps")
                ax.set_ylabel(lab)
                ax.legend()
            figs.append((f"Emulator of {lab} for {html.escape(name)}",
                         _fig(out / f"emulator_{_safe(name)}_{kind}.png", draw_e)))

    # --- the page
    rows = "".join(
        f"<tr><td>{html.escape(str(x.run))}</td><td>{html.escape(str(x.summary))}</td>"
        f"<td>{x.measured:.5g} &plusmn; {x.measured_err:.2g}</td>"
        f"<td>{x.simulated:.5g} &plusmn; {x.simulated_err:.2g}</td><td>{x.pull:+.2f}</td></tr>"
        for x in obs.itertuples())
    warn = "".join(f"<li>{html.escape(w)}</li>" for w in res.warnings)
    plate = ""
    if res.eps_plate is not None:
        plate = (f"<p class='value'>eps_plate = <span id='eps-plate'>{res.eps_plate:.4f}</span>"
                 f" &plusmn; {res.eps_plate_err:.4f}; correlation {res.correlation:+.2f}"
                 + ("" if res.eps_plate_identified is not False else
                    " (not identified by these recordings: read the contour)") + "</p>")
    else:
        if res.eps_plate_prior is None:
            plate = f"<p>eps_plate held at {res.eps_plate_fixed:g}.</p>"
        else:
            lo, hi = res.eps_plate_prior
            moved = ", ".join(f"{v:+.4f} at eps_plate {k}"
                              for k, v in (res.eps_plate_shift or {}).items())
            plate = (f"<p>eps_plate not fitted: eps is marginalised over eps_plate in "
                     f"[{lo:g}, {hi:g}] (uniform; the simulations at {res.eps_plate_fixed:g}"
                     + (f"; eps moves {moved}" if moved else "")
                     + f"). With eps_plate held at {res.eps_plate_fixed:g} the error would be "
                     f"{res.eps_err_at_eps_plate:.4f}."
                     + ("" if res.eps_interval_68_any_plate is None else
                        " Whatever eps_plate is in [{:g}, {:g}]: 68 % {:.4f} &ndash; {:.4f}, "
                        "95 % {:.4f} &ndash; {:.4f}.".format(lo, hi, *res.eps_interval_68_any_plate,
                                                            *res.eps_interval_95_any_plate))
                     + "</p>")
    value = (f'<p class="value">eps = <span id="eps">{res.eps:.4f}</span> &plusmn; '
             f'<span id="eps-err">{res.eps_err:.4f}</span>\n(68 %: {res.eps_interval_68[0]:.4f} '
             f'&ndash; {res.eps_interval_68[1]:.4f};\n95 %: {res.eps_interval_95[0]:.4f} &ndash; '
             f'{res.eps_interval_95[1]:.4f})</p>')
    if res.eps_bound_kind is not None:
        elo, ehi = res.settings.eps_range
        up = res.eps_bound_kind == "upper"
        bound = res.eps_upper_95 if up else res.eps_lower_95
        value = (f'<p class="value"><span id="eps-bound">eps {"&le;" if up else "&ge;"} '
                 f'{bound:.4f}</span> (95 %, one-sided)</p>\n'
                 f'<p>The recordings bound eps from {"above" if up else "below"} only: the '
                 f'likelihood is flat {"below" if up else "above"} the bound to the prior '
                 f'range\'s end ({elo if up else ehi:g}). The posterior median '
                 f'<span id="eps">{res.eps:.4f}</span> &plusmn; <span id="eps-err">'
                 f'{res.eps_err:.4f}</span> and its 95 % interval {res.eps_interval_95[0]:.4f} '
                 f'&ndash; {res.eps_interval_95[1]:.4f} are set by the prior range '
                 f'[{elo:g}, {ehi:g}], not by the data.</p>')
    body = "".join(f"<figure><img src='{f}' alt='{html.escape(t)}'><figcaption>{t}</figcaption>"
                   "</figure>" for t, f in figs)
    title = res.bound_text() or f"eps = {res.eps:.4f}"
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>beadcol fit: {title}</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:2em auto;padding:0 1em}}
img{{max-width:100%}} table{{border-collapse:collapse}} td,th{{border:1px solid #ccc;padding:2px 6px}}
.value{{font-size:1.4em}}</style></head><body>
<h1>Restitution fit</h1>
{value}
{plate}
<p>chi2/dof = <span id="chi2-dof">{res.chi2_dof:.3g}</span> ({res.dof} degrees of freedom);
{len(res.design)} simulations of {res.settings.periods:g} periods; {html.escape(res.message)}.</p>
{"<h2>Warnings</h2><ul>" + warn + "</ul>" if warn else ""}
<h2>Measured and simulated at the best eps</h2>
<table><tr><th>run</th><th>summary</th><th>measured</th><th>simulated</th><th>pull</th></tr>{rows}</table>
<h2>Figures</h2>{body}
<p>Tables: <a href="parameters.csv">parameters.csv</a>, <a href="observables.csv">observables.csv</a>,
<a href="grid.csv">grid.csv</a>, <a href="design.csv">design.csv</a>.</p>
</body></html>
"""
    index = out / "index.html"
    index.write_text(page)
    return index


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name)
