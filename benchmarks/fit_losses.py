"""``beadcol bench fit --wall-decel-m-s2 LIST``: the fit's accuracy on recordings with losses it lacks.

The fit's model (the event-driven column) loses energy only in collisions.  The recordings
here come from the soft-sphere column (:mod:`beadcol.sim.dem`), a second model written apart
from it, with Coulomb friction on the groove's walls of deceleration ``wall_decel_m_s2``
(each strength in LIST, m/s^2; 0 is the soft-sphere column without friction).  Each
recording is fitted as ``fit_restitution`` fits a video (default settings: its own bins,
the default design and refinement, simulations of its own, eps marginalised over eps_plate's
default prior); the bench prints eps - truth against eps_err per recording, per strength the
mean bias and how many recordings are within +-0.01 of the truth, and the weakest friction
at which the +-0.01 target fails.

First, the two models are compared without friction (``--compare-seeds``; 0 skips): h_cm and
rho(z) of the soft-sphere column at its default contact time t_c and t_c/2 against the event-driven
column's, N = 10, eps = 0.92, eps_plate = 1, the paper's Fig. 10 conditions (f = 21 Hz,
A = 1.97 mm, Gamma = 3.5), with error bars from blocks of the runs (:func:`compare_engines`).
"""
from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

STEEL = dict(beads=10, diameter_m=2.99e-3, frequency_hz=21.0, amplitude_m=1.97e-3)


def register_args(p) -> None:
    """The options of this part (added to ``beadcol bench fit``)."""
    p.add_argument("--wall-decel-m-s2", default=None, metavar="LIST",
                   help="run only the losses part: recordings of the soft-sphere column "
                        "(beadcol.sim.dem) with Coulomb wall friction of these decelerations "
                        "(m/s^2, comma-separated, e.g. 0,0.3,1,3), fitted with default settings")
    p.add_argument("--loss-recordings", type=int, default=3,
                   help="recordings per wall-friction strength (default 3)")
    p.add_argument("--loss-eps-plate", type=float, default=0.95,
                   help="the recordings' eps_plate (default 0.95, inside the fit's prior)")
    p.add_argument("--compare-seeds", type=int, default=4,
                   help="seeds per model of the soft-sphere/event-driven comparison "
                        "at t_c and t_c/2 (default 4, about 10 min on 2 workers; 0 skips it)")


def dem_heights(eps: float, seed: int, *, eps_plate: float = 1.0, wall_decel_m_s2: float = 0.0,
                n_frames: int = 300, fps: float = 50.0, transient_periods: float = 200.0,
                contact_time_s: float | None = None, conditions: dict | None = None):
    """Bead heights (mm, shape (n_frames, N)) of the soft-sphere column at the frame times
    after the transient, and the run's h_cm (mm) over the same window."""
    from beadcol.sim.dem import DemParams, simulate_dem
    c = dict(STEEL if conditions is None else conditions)
    p = DemParams(beads=c["beads"], eps=eps, eps_plate=eps_plate,
                  frequency_hz=c["frequency_hz"], amplitude_m=c["amplitude_m"],
                  diameter_m=c["diameter_m"], wall_decel_m_s2=wall_decel_m_s2,
                  **({} if contact_time_s is None else {"contact_time_s": contact_time_s}))
    periods = transient_periods + n_frames / fps * c["frequency_hz"] + 0.05
    r = simulate_dem(p, periods=periods, transient_periods=transient_periods, seed=seed,
                     frame_rate_hz=fps)
    return r.heights_mm()[:n_frames], r.h_cm_m * 1e3


def dem_video_run(eps: float, seed: int, *, eps_plate: float = 1.0,
                  wall_decel_m_s2: float = 0.0, n_frames: int = 300, fps: float = 50.0,
                  cal_err_mm: float = 0.05, rng: np.random.Generator | None = None,
                  heights_mm: np.ndarray | None = None, name: str = "dem"):
    """An observable-level video recording made by the soft-sphere column: its heights at
    the frame times, a calibration error drawn from ``rng`` and added to every frame, reduced
    as a video's (:func:`beadcol.fitting.observed.summarise_video_heights`), as
    :func:`beadcol.fitting.calibration.simulated_video_run` does with the event-driven one."""
    from beadcol.common.runfolder import Experiment
    from beadcol.fitting.design import Conditions
    from beadcol.fitting.observed import ObservedRun, summarise_video_heights
    z = heights_mm if heights_mm is not None else dem_heights(
        eps, seed, eps_plate=eps_plate, wall_decel_m_s2=wall_decel_m_s2, n_frames=n_frames,
        fps=fps)[0]
    if cal_err_mm > 0:
        rng = rng if rng is not None else np.random.default_rng(seed)
        z = z + rng.normal(0.0, cal_err_mm)
    s = summarise_video_heights(z, cal_err_mm=cal_err_mm)
    s.details.update(h_cm_mm=float(s.value[0]), fps=fps,
                     recording="soft-sphere column (observable level)")
    c = Conditions(**STEEL)
    exp = Experiment(folder=Path(name), beads=c.beads, bead_diameter_mm=c.diameter_m * 1e3,
                     frequency_hz=c.frequency_hz, amplitude_mm=c.amplitude_m * 1e3,
                     material="synthetic", fps=fps)
    return ObservedRun(folder=exp.folder, name=name, experiment=exp, conditions=c,
                       summaries=[s], skipped=[])


def _dem_job(args):
    eps, seed, eps_plate, aw = args
    return dem_heights(eps, seed, eps_plate=eps_plate, wall_decel_m_s2=aw)


def fit_losses(strengths, recordings: int, ex, *, eps_truth=(0.91, 0.96), eps_plate=0.95,
               seed: int = 41, progress: bool = True) -> list[dict]:
    """Fit soft-sphere recordings at known eps for each wall-friction strength (m/s^2).

    The truths are the same for every strength (drawn once from ``eps_truth``), so that the
    strengths compare on the same eps; every recording has simulations of its own."""
    from beadcol.fitting.design import SimCache
    from beadcol.fitting.fit import FitSettings, fit_observed
    rng = np.random.default_rng(seed)
    truths = rng.uniform(*eps_truth, recordings)
    jobs = [(float(truths[i]), 9000 + 100 * seed + i, eps_plate, float(aw))
            for aw in strengths for i in range(recordings)]
    t = time.perf_counter()
    heights = list(ex.map(_dem_job, jobs)) if ex is not None else [_dem_job(j) for j in jobs]
    t_dem = (time.perf_counter() - t) / max(len(jobs), 1)
    rows = []
    it = list(zip(jobs, heights))
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc="fits (wall friction)", unit="fit", leave=False)
    for k, ((eps, sd, ep, aw), (z, h_cm)) in enumerate(it):
        i = k % recordings
        run = dem_video_run(eps, sd, eps_plate=ep, wall_decel_m_s2=aw, heights_mm=z,
                            rng=np.random.default_rng(sd))
        settings = replace(FitSettings(), seed=FitSettings().seed + 100_003 * seed + i)
        t = time.perf_counter()
        fr = fit_observed([run], settings=settings, executor=ex, sim_cache=SimCache(None))
        rows.append({"wall_decel_m_s2": aw, "truth": eps, "eps_plate": ep, "eps": fr.eps,
                     "eps_err": fr.eps_err, "error": fr.eps - eps,
                     "pull": (fr.eps - eps) / fr.eps_err,
                     "in95": bool(fr.eps_interval_95[0] <= eps <= fr.eps_interval_95[1]),
                     "chi2_dof": fr.chi2_dof, "h_cm_mm": h_cm, "fit_s": time.perf_counter() - t,
                     "dem_s": t_dem})
    return rows


def summarise_losses(rows: list[dict], tolerance: float = 0.01) -> list[dict]:
    """Per strength: mean error, its standard error, rms error bar, recordings within
    ``tolerance`` and inside their 95 % interval."""
    out = []
    for aw in sorted({r["wall_decel_m_s2"] for r in rows}):
        rs = [r for r in rows if r["wall_decel_m_s2"] == aw]
        err = np.array([r["error"] for r in rs])
        out.append({"wall_decel_m_s2": aw, "recordings": len(rs), "bias": float(err.mean()),
                    "bias_se": float(err.std(ddof=1) / math.sqrt(len(rs))) if len(rs) > 1
                    else math.nan,
                    "median_eps_err": float(np.median([r["eps_err"] for r in rs])),
                    "within": int(np.sum(np.abs(err) <= tolerance)),
                    "in95": int(sum(r["in95"] for r in rs)),
                    "h_cm_mm": float(np.mean([r["h_cm_mm"] for r in rs]))})
    return out


def _ed_job(args):
    seed, periods, fps = args
    from beadcol.sim import Observables, SimParams, simulate
    p = SimParams(eps=0.92, eps_plate=1.0, **STEEL)
    r = simulate(p, periods=periods, seed=seed,
                 observables=Observables(frame_rate_hz=fps, trajectory_start_s=r_start(periods)))
    z = r.trajectory[[f"z{k + 1}_m" for k in range(p.beads)]].to_numpy(float) * 1e3
    return r.h_cm_m * 1e3, z


def _dem_cmp_job(args):
    seed, periods, fps, tc = args
    from beadcol.sim.dem import DemParams, simulate_dem
    p = DemParams(eps=0.92, eps_plate=1.0, contact_time_s=tc, **STEEL)
    r = simulate_dem(p, periods=periods, seed=seed, frame_rate_hz=fps)
    return r.h_cm_m * 1e3, r.heights_mm()


def r_start(periods: float) -> float:
    """Start of the averaging window (s): a fifth of the run, both models' default."""
    return periods / 5.0 / STEEL["frequency_hz"]


def compare_engines(seeds: int, ex, *, periods: float = 1000.0, fps: float = 97.0,
                    contact_times_s=(2.5e-5, 1.25e-5), bin_mm: float = 1.495,
                    blocks_per_run: int = 8) -> dict:
    """h_cm and rho(z) of the soft-sphere column (at each contact time) against the
    event-driven column's, friction 0, N = 10, eps = 0.92, eps_plate = 1, Gamma = 3.5.

    Each model runs ``seeds`` seeds of ``periods`` periods; the bead centres are sampled at
    ``fps`` (a rate incommensurate with the drive) over the last four fifths, and each run's
    samples are cut into ``blocks_per_run`` consecutive blocks (~4.8 s each at the defaults,
    far longer than the column's correlation time), so that the error bars come from
    ``seeds * blocks_per_run`` blocks.  h_cm is the samples' mean height (mm); rho(z) their
    histogram in bins of ``bin_mm`` (d/2), in beads per mm.  Returns per model h_cm_mm,
    h_cm_se_mm and, against the event-driven column, the h_cm difference in its combined
    sigma and chi2 of the profiles over the bins where either holds beads (``rho_bins``);
    ``event_driven_halves`` is the same chi2 of the event-driven column's first half of seeds
    against its second (the statistic's own null)."""
    jobs_ed = [(s, periods, fps) for s in range(1, seeds + 1)]
    mapper = ex.map if ex is not None else map
    ed = list(mapper(_ed_job, jobs_ed))
    dem = {tc: list(mapper(_dem_cmp_job, [(s, periods, fps, tc) for s in range(1, seeds + 1)]))
           for tc in contact_times_s}
    edges = np.arange(0.0, 80.0 + bin_mm, bin_mm)

    def stats(rs):
        h, prof = [], []
        for _, z in rs:
            for b in np.array_split(z, blocks_per_run):
                h.append(b.mean())
                prof.append(np.histogram(b.ravel(), edges)[0] / b.shape[0] / bin_mm)
        h, prof = np.array(h), np.array(prof)
        m = h.size
        return h.mean(), h.std(ddof=1) / math.sqrt(m), prof.mean(axis=0), \
            prof.std(axis=0, ddof=1) / math.sqrt(m)

    def chi2(a, b):
        var = a[3] ** 2 + b[3] ** 2
        ok = var > 0
        return float(np.sum((a[2][ok] - b[2][ok]) ** 2 / var[ok])), int(ok.sum())

    s_ed = stats(ed)
    out = {"event_driven": {"h_cm_mm": s_ed[0], "h_cm_se_mm": s_ed[1], "seeds": seeds},
           "periods": periods, "bin_mm": bin_mm, "blocks": seeds * blocks_per_run,
           "z_mm": (0.5 * (edges[1:] + edges[:-1])).tolist(),
           "rho_event_driven_per_mm": s_ed[2].tolist()}
    if seeds >= 2:
        c, k = chi2(stats(ed[:seeds // 2]), stats(ed[seeds // 2:]))
        out["event_driven_halves"] = {"rho_chi2": c, "rho_bins": k}
    for tc, rs in dem.items():
        s = stats(rs)
        c, k = chi2(s, s_ed)
        out[f"dem_tc_{tc:g}_s"] = {"contact_time_s": tc, "h_cm_mm": s[0], "h_cm_se_mm": s[1],
                                   "h_cm_diff_sigma": (s[0] - s_ed[0]) / math.hypot(s[1], s_ed[1]),
                                   "rho_chi2": c, "rho_bins": k, "rho_per_mm": s[2].tolist()}
    return out


def run(args) -> int:
    """The losses part of ``beadcol bench fit`` (when --wall-decel-m-s2 is given)."""
    import json
    import os
    import platform

    from beadcol.fitting.executor import make_executor, warm_kernels
    from beadcol.common.errors import ParameterError, check_finite
    try:
        strengths = [check_finite("--wall-decel-m-s2", x, lo=0, unit="m/s^2")
                     for x in args.wall_decel_m_s2.split(",") if x.strip()]
    except ParameterError as exc:
        raise ParameterError(f"{exc} (expected a comma-separated list of decelerations, "
                             f"got {args.wall_decel_m_s2!r})") from None
    if not strengths:
        raise ParameterError(f"--wall-decel-m-s2: expected at least one deceleration (m/s^2), "
                             f"got {args.wall_decel_m_s2!r}")
    warm_kernels()
    out = {"machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                       "load_1min": os.getloadavg()[0]}}
    with make_executor(None, args.workers) as ex:
        if args.compare_seeds > 0:
            t = time.perf_counter()
            cmp = compare_engines(args.compare_seeds, ex)
            out["compare_engines"] = cmp
            if not args.json:
                e = cmp["event_driven"]
                hv = cmp.get("event_driven_halves")
                halves = (f"; its halves of seeds against each other: rho(z) chi2 "
                          f"{hv['rho_chi2']:.1f} over {hv['rho_bins']} bins") if hv else ""
                print(f"[reference column] N=10, eps 0.92, eps_p 1, Gamma 3.5, friction 0, "
                      f"{args.compare_seeds} seeds x {cmp['periods']:g} periods each "
                      f"({cmp['blocks']} blocks): event-driven h_cm {e['h_cm_mm']:.3f} +- "
                      f"{e['h_cm_se_mm']:.3f} mm{halves}  ({time.perf_counter() - t:.0f} s)",
                      flush=True)
                for k, v in cmp.items():
                    if k.startswith("dem_"):
                        print(f"[reference column]   soft-sphere, t_c {v['contact_time_s']:g} s: "
                              f"h_cm {v['h_cm_mm']:.3f} +- {v['h_cm_se_mm']:.3f} mm "
                              f"({v['h_cm_diff_sigma']:+.2f} sigma); rho(z) chi2 "
                              f"{v['rho_chi2']:.1f} over {v['rho_bins']} bins of d/2",
                              flush=True)
        t = time.perf_counter()
        rows = fit_losses(strengths, args.loss_recordings, ex, eps_plate=args.loss_eps_plate)
        summ = summarise_losses(rows)
        fails = [s["wall_decel_m_s2"] for s in summ
                 if s["within"] < s["recordings"] or abs(s["bias"]) > 0.01]
        out.update(wall_friction_rows=rows, wall_friction=summ,
                   target_fails_at_m_s2=min(fails) if fails else None,
                   wall_s=time.perf_counter() - t)
        if not args.json:
            for r in rows:
                print(f"[wall friction] {r['wall_decel_m_s2']:g} m/s^2: truth {r['truth']:.4f} "
                      f"(eps_p {r['eps_plate']:g}, h_cm {r['h_cm_mm']:.2f} mm): eps "
                      f"{r['eps']:.4f} +- {r['eps_err']:.4f}, eps - truth {r['error']:+.4f}, "
                      f"pull {r['pull']:+.2f}, chi2/dof {r['chi2_dof']:.3g}", flush=True)
            for s in summ:
                print(f"[wall friction] {s['wall_decel_m_s2']:g} m/s^2: bias {s['bias']:+.4f} "
                      f"+- {s['bias_se']:.4f}, median error bar {s['median_eps_err']:.4f}, "
                      f"{s['within']}/{s['recordings']} within 0.01, {s['in95']}/"
                      f"{s['recordings']} inside their 95 % interval", flush=True)
            f = out["target_fails_at_m_s2"]
            per = (f"; {rows[0]['dem_s']:.1f} s per soft-sphere recording (wall time on "
                   f"{args.workers or os.cpu_count()} workers), "
                   f"{np.median([r['fit_s'] for r in rows]):.1f} s per fit") if rows else ""
            print("[wall friction] the +-0.01 target "
                  + (f"fails from {f:g} m/s^2 on" if f is not None else
                     "holds at every strength tried") + f" ({out['wall_s']:.0f} s{per})",
                  flush=True)
    if args.json:
        from beadcol.common.tables import jsonable
        print(json.dumps(jsonable(out)))
    return 0
