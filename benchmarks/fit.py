"""``beadcol bench fit``: calibration, accuracy and cost of the restitution fit.

1. Coverage: synthetic video recordings at the observable level (a fresh simulation per
   recording at a known eps drawn uniformly from --eps-truth, 300 frames at 50 fps, a drawn
   calibration error of the heights): --real-recordings fitted exactly as fit_restitution
   fits a video (each its own bins, the default design with its refinement, simulations
   of its own, eps marginalised over eps_plate's default prior, the recordings' eps_plate
   drawn from it), and --recordings fitted with one shared design; prints how often
   the 68 % and 95 % intervals hold the truth (with the binomial error of that rate), the
   SBC rank histogram and its KS p-value, bias and rmse.
2. Whole pipeline: --pipeline videos rendered by the forward model vision.synthetic (the
   demo's camera: tilt, glare, hot pixels, noise, MJPG, scale calibrated from the bead
   diameter) from simulations with eps_plate = 1 as the fit assumes, and --pipeline more
   with a nuisance the fit's model lacks, eps_plate = 0.95; each analysed by the vision
   pipeline and fitted; prints eps - truth against the error bar and where the time goes.
   The same with videos of the second forward model, vision.synthetic_lab (written apart
   from the first and from the analysis), for each of --lab-cases (its robustness matrix's
   names: 'clean', one nuisance, 'all'); beside eps, the h_cm the vision pipeline measured
   against the truth of the same frames, so that a vision error shows as such.
3. Whole-pipeline coverage (--pipeline-coverage N, run alone): N recordings at known eps,
   each a fresh simulation rendered as a 300-frame video by the two forward models in turn
   (vision.synthetic with the demo's camera, its view reaching 125 mm above the plate;
   vision.synthetic_lab with --lab-case-coverage),
   analysed by the vision pipeline and fitted (fitting.calibration.pipeline_coverage);
   every finished recording is stored under --store at once, so an interrupted run
   continues where it stopped.  --pipeline-design shared: groups of --per-design
   recordings share one design's simulations (24 points x 4 seeds, eps_plate 1) through
   the store; own: each fitted as beadcol fit fits a video, simulations of its own.
   Prints the coverage, the SBC ranks and the cost per recording.
3b. Whole-pipeline coverage from microphone traces (--audio-pipeline-coverage N, run
   alone): N fresh simulations of --audio-regime's column (fitting.calibration.AUDIO_REGIMES:
   steel-n5, 5 beads at Gamma 3.6 where the mean flight grows with eps; aluminium-n10, the
   demo's block, where it only bounds eps), each recorded --duration-s and rendered as a
   trace by acoustics.synthetic and acoustics.synthetic_lab in turn (--audio-case
   nuisances, SNR drawn from --snr-db), analysed by acoustics.analyse_run and fitted
   (fitting.calibration.audio_pipeline_coverage), resumable from --store.  Prints the
   coverage of the two-sided intervals, how often the one-sided bounds hold the truth, the
   mean T_fl the analysis read against the simulation's own, and the cost per recording.
4. With --wall-decel-m-s2 LIST, only the fit's accuracy on recordings of the soft-sphere
   column with wall friction (beadcol.benchmarks.fit_losses).
5. With --fill-videos N, only the video summaries of frames with beads missing
   (beadcol.benchmarks.fit_fill): lab-model videos' complete frames and filled-in frames
   against the truth of the same frames.
6. Where the time goes (video and audio analysis, simulation, emulator; the audio from a
   fit of the aluminium demo trace) and how the run time trades against the error of eps:
   periods per design point and replicates.
"""
from __future__ import annotations

import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

STEEL = dict(beads=10, diameter_m=2.99e-3, frequency_hz=21.0, amplitude_m=1.97e-3)


def register_args(p) -> None:
    p.add_argument("--recordings", type=int, default=200,
                   help="synthetic recordings of the coverage test (default 200)")
    p.add_argument("--eps-truth", default="0.91,0.96", metavar="LOW,HIGH",
                   help="range of the true eps (default 0.91,0.96)")
    p.add_argument("--real-recordings", type=int, default=200,
                   help="synthetic recordings fitted as fit_restitution fits a video: own bins, "
                        "the default design and refinement, simulations of their own, "
                        "eps_plate drawn from the default prior (default 200; 0 skips)")
    p.add_argument("--pipeline", type=int, default=3,
                   help="whole-pipeline recordings with nuisances (default 3)")
    p.add_argument("--lab-cases", default="clean,all", metavar="CASE[,CASE...]",
                   help="nuisance cases of the second forward model's whole-pipeline runs "
                        "(vision.synthetic_lab names; default clean,all; 'none' skips them)")
    p.add_argument("--pipeline-coverage", type=int, default=0, metavar="N",
                   help="run only the whole-pipeline coverage: N rendered recordings through "
                        "vision and the fit, resumable from --store (default 0: not run)")
    p.add_argument("--store", type=Path, default=None, metavar="DIR",
                   help="where --pipeline-coverage or --audio-pipeline-coverage keeps each "
                        "finished recording and the design's simulations (default "
                        "beadcol-out/bench-fit-pipeline, beadcol-out/bench-fit-audio-REGIME)")
    p.add_argument("--pipeline-design", choices=("shared", "own"), default="shared",
                   help="shared: --per-design recordings share one design's simulations; "
                        "own: each fitted as beadcol fit fits it (default shared)")
    p.add_argument("--per-design", type=int, default=20, metavar="K",
                   help="recordings sharing one design with --pipeline-design shared (default 20)")
    p.add_argument("--lab-case-coverage", default="clean", metavar="CASE",
                   help="the second forward model's nuisances in --pipeline-coverage "
                        "(vision.synthetic_lab names; default clean)")
    p.add_argument("--audio-pipeline-coverage", type=int, default=0, metavar="N",
                   help="run only the whole-pipeline coverage from microphone traces: N "
                        "simulated runs rendered by the two acoustic forward models in turn, "
                        "analysed and fitted, resumable from --store (default 0: not run)")
    p.add_argument("--combined-pipeline-coverage", type=int, default=0, metavar="N",
                   help="run only the coverage of fits of runs filmed and recorded at once "
                        "(video and trace of one simulation in one chi2; the lab forward "
                        "models), resumable from --store (default 0: not run)")
    p.add_argument("--audio-regime", default="steel-n5", metavar="NAME",
                   help="the column of --audio-pipeline-coverage (fitting.calibration."
                        "AUDIO_REGIMES: steel-n5, where T_fl measures eps; aluminium-n10, "
                        "where it bounds eps from above; default steel-n5)")
    p.add_argument("--audio-case", choices=("clean", "all"), default="all",
                   help="the acoustic forward models' nuisances (default all)")
    p.add_argument("--snr-db", default="20,40", metavar="DB|LOW,HIGH",
                   help="the traces' SNR, or the range it is drawn from (default 20,40)")
    p.add_argument("--duration-s", type=float, default=None,
                   help="length of each trace of --audio-pipeline-coverage (s, default the "
                        "regime's: 30 for steel-n5, 8 for aluminium-n10)")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--quick", action="store_true", help="40 recordings, 1 pipeline run, no trade-off")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    from beadcol.benchmarks import fit_fill, fit_losses
    fit_losses.register_args(p)
    fit_fill.register_args(p)


def _coverage(n, lo, hi, ex, settings, seed=7):
    from beadcol.fitting.calibration import coverage
    from beadcol.fitting.design import Conditions
    rng = np.random.default_rng(seed)
    truths = rng.uniform(lo, hi, n)
    t = time.perf_counter()
    r = coverage(Conditions(**STEEL), truths, settings=settings, executor=ex, seed=seed,
                 progress=True)
    return r, time.perf_counter() - t


def _coverage_real(n, lo, hi, ex, seed=8):
    """The real path: each recording fitted with FitSettings()'s defaults (its own bins,
    design and refinement, eps marginalised over eps_plate's default prior) and
    simulations of its own; the recordings' eps_plate drawn from that prior."""
    from beadcol.fitting.calibration import coverage
    from beadcol.fitting.design import Conditions
    from beadcol.fitting.fit import DEFAULT_EPS_PLATE_PRIOR
    rng = np.random.default_rng(seed)
    truths = rng.uniform(lo, hi, n)
    plates = rng.uniform(*DEFAULT_EPS_PLATE_PRIOR, n)
    t = time.perf_counter()
    r = coverage(Conditions(**STEEL), truths, executor=ex, seed=seed, progress=True,
                 real_path=True, eps_plate=plates)
    return r, plates, time.perf_counter() - t


def _fit_video(folder, row, ex, t_render):
    """One rendered run fitted from its video as ``beadcol fit`` does: ``row`` (holding
    ``truth``) with the fit's figures, or with ``error`` when the video was unusable (said,
    and the bench goes on); and the FitResult or None."""
    from beadcol.common.errors import InputError
    from beadcol.fitting.fit import FitSettings, fit_restitution
    t = time.perf_counter()
    try:
        fr = fit_restitution([folder], settings=FitSettings(eps_range=(0.85, 0.99)),
                             executor=ex, kinds=("video",))
    except InputError as exc:
        return {**row, "error": str(exc)}, None
    eps = row["truth"]
    return {**row, "eps": fr.eps, "eps_err": fr.eps_err, "pull": (fr.eps - eps) / fr.eps_err,
            "render_s": t_render, "fit_s": time.perf_counter() - t, "timings_s": fr.timings_s,
            "chi2_dof": fr.chi2_dof}, fr


def _pipeline(n, ex, lo, hi, seed=11, eps_plate=0.95):
    """Whole pipeline on videos of the first forward model; each group (``seed``) has its
    own simulations, so that the groups' errors are independent."""
    from beadcol.fitting.sim_vision import sim_trajectory
    from beadcol.vision.synthetic import make_demo
    rng = np.random.default_rng(seed)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(n):
            eps = float(rng.uniform(lo, hi))
            t = time.perf_counter()
            tr, res, _ = sim_trajectory(300, seed=1000 * seed + i, eps=eps, eps_plate=eps_plate)
            folder = Path(tmp) / f"lab{i}"
            make_demo(folder, tr, seed=seed + i, n_frames=300)
            t_render = time.perf_counter() - t
            rows.append(_fit_video(folder, {"truth": eps, "eps_plate": eps_plate}, ex,
                                   t_render)[0])
    return rows


def _pipeline_lab(n, ex, lo, hi, case, seed=31, eps_plate=1.0):
    """Whole pipeline on videos of the second forward model (vision.synthetic_lab)."""
    from beadcol.fitting.sim_vision import REFERENCE, sim_trajectory
    from beadcol.vision.synthetic_lab import lab_case, render_lab_run
    rng = np.random.default_rng(seed)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(n):
            eps = float(rng.uniform(lo, hi))
            t = time.perf_counter()
            tr, _, _ = sim_trajectory(300, seed=5000 + i, eps=eps, eps_plate=eps_plate)
            n_t = int(np.searchsorted(tr.t_s, tr.t_s[0] + 301 / 50.0))
            folder = Path(tmp) / f"lab{i}"
            truth = render_lab_run(folder, tr.t_s[:n_t], tr.z_m[:n_t], tr.plate_z_m[:n_t],
                                   bead_diameter_mm=REFERENCE["diameter_mm"],
                                   frequency_hz=REFERENCE["frequency_hz"],
                                   amplitude_mm=REFERENCE["amplitude_mm"],
                                   nuisances=lab_case(case), rng=np.random.default_rng(77 + i),
                                   progress=False)
            t_render = time.perf_counter() - t
            row = {"renderer": "lab", "case": case, "truth": eps, "eps_plate": eps_plate,
                   "h_cm_true_mm": truth.h_cm_mm()}
            row, fr = _fit_video(folder, row, ex, t_render)
            if fr is not None:
                h = fr.runs[0]["observables"]["video"]
                row.update(h_cm_measured_mm=h["measured"][0],
                           h_cm_measured_err_mm=h["measured_err"][0],
                           poor_fit=any(w.startswith("poor fit") for w in fr.warnings))
            rows.append(row)
    return rows


def _tradeoff(ex, lo, hi):
    from beadcol.fitting.fit import FitSettings
    rows = []
    for periods, reps in ((250, 2), (500, 3), (1000, 4), (2000, 4)):
        s = FitSettings(stages=0, points=20, replicates=reps, eps_range=(0.85, 0.99),
                        periods=periods, eps_plate_prior=None)
        r, wall = _coverage(30, lo, hi, ex, s, seed=periods)
        rows.append({"periods": periods, "replicates": reps, "wall_s": wall,
                     "rmse": r.rmse, "median_err": float(np.median(r.eps_err)),
                     "cover68": r.cover68})
    return rows


def _coverage_dict(c, n) -> dict:
    return {"recordings": int(c.truth.size), "cover68": c.cover68, "cover95": c.cover95,
            "within_0p01": c.within(0.01), "within_0p005": c.within(0.005),
            "cover68_binomial_err": float(np.sqrt(0.68 * 0.32 / n)),
            "cover95_binomial_err": float(np.sqrt(0.95 * 0.05 / n)),
            "sbc_rank_hist": c.rank_hist.tolist(), "sbc_ks_p": c.rank_ks_p, "bias": c.bias,
            "rmse": c.rmse, "median_err": float(np.median(c.eps_err)),
            "max_abs_pull": float(np.max(np.abs((c.eps - c.truth) / c.eps_err)))}


def _pipeline_coverage(args, lo, hi) -> int:
    from beadcol.fitting.calibration import pipeline_coverage
    from beadcol.fitting.cli._common import DEFAULT_OUT
    from beadcol.fitting.executor import make_executor, warm_kernels
    store = args.store if args.store is not None else DEFAULT_OUT / "bench-fit-pipeline"
    warm_kernels()
    out = {"machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                       "load_1min": os.getloadavg()[0]}}
    with make_executor(None, args.workers) as ex:
        r = pipeline_coverage(args.pipeline_coverage, store, eps_truth=(lo, hi),
                              design=args.pipeline_design, per_design=args.per_design,
                              lab_case=args.lab_case_coverage, executor=ex,
                              progress=not args.json)
    fitted_now = args.pipeline_coverage - r.resumed
    pc = {"recordings": int(len(r.rows)), "failed": r.failed, "resumed": r.resumed,
          "store": str(store), "design": args.pipeline_design, "wall_s": r.wall_s,
          "s_per_recording": r.wall_s / fitted_now if fitted_now > 0 else None,
          "cost_s": r.cost_s(), "load_1min_after": os.getloadavg()[0]}
    if r.coverage is not None:
        pc.update(_coverage_dict(r.coverage, r.coverage.truth.size))
        pc["by_renderer"] = {k: _coverage_dict(c, c.truth.size) for k, c in r.by_renderer.items()}
    out["pipeline_coverage"] = pc
    if args.json:
        from beadcol.common.tables import jsonable
        print(json.dumps(jsonable(out)))
        return 0
    print(f"[pipeline coverage]  {r.summary()}", flush=True)
    if fitted_now > 0:
        print(f"[pipeline coverage]  {fitted_now} recordings in {r.wall_s:.0f} s: "
              f"{r.wall_s / fitted_now:.2f} s per recording on {_workers(args)} worker(s) "
              f"(load {os.getloadavg()[0]:.1f})", flush=True)
    return 0


def _audio_pipeline_coverage(args) -> int:
    from beadcol.fitting.calibration import AUDIO_REGIMES, audio_pipeline_coverage
    from beadcol.fitting.cli._common import DEFAULT_OUT
    from beadcol.fitting.executor import make_executor, warm_kernels
    store = (args.store if args.store is not None else
             DEFAULT_OUT / f"bench-fit-audio-{args.audio_regime}")
    snr = tuple(float(x) for x in args.snr_db.split(","))
    eps_truth = None
    if args.eps_truth != "0.91,0.96":  # the video parts' default: the regime's own range then
        eps_truth = tuple(float(x) for x in args.eps_truth.split(","))
    warm_kernels()
    out = {"machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                       "load_1min": os.getloadavg()[0]}}
    with make_executor(None, args.workers) as ex:
        r = audio_pipeline_coverage(args.audio_pipeline_coverage, store,
                                    regime=args.audio_regime, design=args.pipeline_design,
                                    per_design=args.per_design, duration_s=args.duration_s,
                                    snr_db=snr if len(snr) == 2 else snr[0],
                                    case=args.audio_case, eps_truth=eps_truth, executor=ex,
                                    progress=not args.json)
    fitted_now = args.audio_pipeline_coverage - r.resumed
    pc = {"recordings": int(len(r.rows)), "failed": r.failed, "resumed": r.resumed,
          "store": str(store), "design": args.pipeline_design, "regime": args.audio_regime,
          "conditions": AUDIO_REGIMES[args.audio_regime], "case": args.audio_case,
          "wall_s": r.wall_s,
          "s_per_recording": r.wall_s / fitted_now if fitted_now > 0 else None,
          "cost_s": r.cost_s(), "bounds": r.bounds(), "load_1min_after": os.getloadavg()[0]}
    if r.coverage is not None:
        pc.update(_coverage_dict(r.coverage, r.coverage.truth.size))
        pc["by_renderer"] = {k: _coverage_dict(c, c.truth.size) for k, c in r.by_renderer.items()}
    ok = r.rows[r.rows["error"] == ""]
    if len(ok):
        rel = ok["t_fl_mean_periods"] / ok["t_fl_mean_periods_true"] - 1
        pc["t_fl_mean_read_rel"] = {"median": float(rel.median()),
                                    "max_abs": float(rel.abs().max())}
    out["audio_pipeline_coverage"] = pc
    if args.json:
        from beadcol.common.tables import jsonable
        print(json.dumps(jsonable(out)))
        return 0
    print(f"[audio pipeline coverage, {args.audio_regime}]  {r.summary()}", flush=True)
    if len(ok):
        print(f"[audio pipeline coverage]  mean T_fl read by the analysis against the "
              f"simulation's own: median {100 * rel.median():+.1f} %, largest "
              f"{100 * rel.abs().max():.1f} %", flush=True)
    if fitted_now > 0:
        print(f"[audio pipeline coverage]  {fitted_now} recordings in {r.wall_s:.0f} s: "
              f"{r.wall_s / fitted_now:.2f} s per recording on {_workers(args)} worker(s) "
              f"(load {os.getloadavg()[0]:.1f})", flush=True)
    return 0


def _combined_pipeline_coverage(args, lo, hi) -> int:
    from beadcol.fitting.calibration import combined_pipeline_coverage
    from beadcol.fitting.cli._common import DEFAULT_OUT
    from beadcol.fitting.executor import make_executor, warm_kernels
    store = args.store if args.store is not None else DEFAULT_OUT / "bench-fit-combined"
    snr = tuple(float(x) for x in args.snr_db.split(","))
    warm_kernels()
    with make_executor(None, args.workers) as ex:
        r = combined_pipeline_coverage(args.combined_pipeline_coverage, store, eps_truth=(lo, hi),
                                       case=args.audio_case,
                                       snr_db=snr if len(snr) == 2 else (snr[0], snr[0]),
                                       executor=ex, progress=not args.json)
    ok = r.rows[r.rows["error"] == ""]
    pc = {"recordings": int(len(r.rows)), "failed": r.failed, "resumed": r.resumed,
          "store": str(store), "wall_s": r.wall_s, "cost_s": r.cost_s(), "bounds": r.bounds()}
    if r.coverage is not None:
        pc.update(_coverage_dict(r.coverage, r.coverage.truth.size))
    if len(ok):
        d, dv = ok["eps"] - ok["truth"], ok["eps_video"] - ok["truth"]
        pc["video_alone"] = {"rmse": float(np.sqrt(np.mean(dv ** 2))),
                             "median_err": float(ok["eps_err_video"].median())}
        pc["video_and_trace"] = {"rmse": float(np.sqrt(np.mean(d ** 2))),
                                 "median_err": float(ok["eps_err"].median())}
    if args.json:
        from beadcol.common.tables import jsonable
        print(json.dumps(jsonable({"combined_pipeline_coverage": pc})))
        return 0
    print(f"[combined coverage]  {r.summary()}", flush=True)
    if len(ok):
        print(f"[combined coverage]  video alone: rmse {pc['video_alone']['rmse']:.4f}, median "
              f"error bar {pc['video_alone']['median_err']:.4f}; video and trace: rmse "
              f"{pc['video_and_trace']['rmse']:.4f}, median error bar "
              f"{pc['video_and_trace']['median_err']:.4f}", flush=True)
    return 0


def _workers(args) -> int:
    from beadcol.fitting.executor import worker_count
    return worker_count(args.workers)


def run(args) -> int:
    if args.wall_decel_m_s2 is not None:  # the losses part alone (benchmarks/fit_losses.py)
        from beadcol.benchmarks import fit_losses
        return fit_losses.run(args)
    if args.fill_videos:  # the missing-beads part alone (benchmarks/fit_fill.py)
        from beadcol.benchmarks import fit_fill
        return fit_fill.run(args)
    from beadcol.fitting.executor import make_executor, warm_kernels
    from beadcol.fitting.fit import FitSettings
    lo, hi = (float(x) for x in args.eps_truth.split(","))
    if args.pipeline_coverage:
        return _pipeline_coverage(args, lo, hi)
    if args.audio_pipeline_coverage:
        return _audio_pipeline_coverage(args)
    if args.combined_pipeline_coverage:
        return _combined_pipeline_coverage(args, lo, hi)
    n = 40 if args.quick else args.recordings
    warm_kernels()
    out = {"machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                       "load_1min": os.getloadavg()[0]}}
    with make_executor(None, args.workers) as ex:
        s = FitSettings(stages=0, points=24, replicates=4, eps_range=(0.85, 0.99),
                        eps_plate_prior=None)
        cov, wall = _coverage(n, lo, hi, ex, s)
        out["coverage"] = {"recordings": n, "cover68": cov.cover68, "cover95": cov.cover95,
                           "cover68_binomial_err": float(np.sqrt(0.68 * 0.32 / n)),
                           "cover95_binomial_err": float(np.sqrt(0.95 * 0.05 / n)),
                           "sbc_rank_hist": cov.rank_hist.tolist(), "sbc_ks_p": cov.rank_ks_p,
                           "bias": cov.bias, "rmse": cov.rmse,
                           "median_err": float(np.median(cov.eps_err)), "wall_s": wall}
        if not args.json:
            print(f"[coverage]  {cov.summary()}  ({wall:.0f} s)", flush=True)
        nr = 8 if args.quick else args.real_recordings
        if nr > 0:
            cr, plates, wall = _coverage_real(nr, lo, hi, ex)
            out["coverage_real_path"] = {
                "recordings": nr, "cover68": cr.cover68, "cover95": cr.cover95,
                "cover68_binomial_err": float(np.sqrt(0.68 * 0.32 / nr)),
                "cover95_binomial_err": float(np.sqrt(0.95 * 0.05 / nr)),
                "sbc_rank_hist": cr.rank_hist.tolist(), "sbc_ks_p": cr.rank_ks_p,
                "bias": cr.bias, "rmse": cr.rmse, "median_err": float(np.median(cr.eps_err)),
                "max_abs_pull": float(np.max(np.abs((cr.eps - cr.truth) / cr.eps_err))),
                "wall_s": wall, "s_per_fit": wall / nr}
            if not args.json:
                print(f"[coverage, real path]  {cr.summary()}; max |pull| "
                      f"{out['coverage_real_path']['max_abs_pull']:.2f}  ({wall:.0f} s, "
                      f"{wall / nr:.1f} s per fit)", flush=True)
        m = 1 if args.quick else args.pipeline
        pipe = _pipeline(m, ex, lo, hi, eps_plate=1.0) + _pipeline(m, ex, lo, hi, seed=23)
        cases = [c.strip() for c in args.lab_cases.split(",") if c.strip() and c.strip() != "none"]
        for c in cases:
            pipe += _pipeline_lab(m, ex, lo, hi, c)
        out["pipeline"] = pipe
        if not args.json:
            for r in pipe:
                if r.get("renderer") == "lab":
                    what = (f"not fitted: {r['error']}" if "error" in r else
                            f"eps {r['eps']:.4f} +- {r['eps_err']:.4f}, eps - truth "
                            f"{r['eps'] - r['truth']:+.4f}, pull {r['pull']:+.2f}, chi2/dof "
                            f"{r['chi2_dof']:.3g}{' (poor fit)' if r['poor_fit'] else ''}; "
                            f"h_cm measured {r['h_cm_measured_mm']:.2f} +- "
                            f"{r['h_cm_measured_err_mm']:.2f} mm, truth {r['h_cm_true_mm']:.2f}")
                    print(f"[pipeline]  lab forward model, {r['case']}: truth {r['truth']:.4f}: "
                          f"{what}", flush=True)
                    continue
                if "error" in r:
                    print(f"[pipeline]  truth {r['truth']:.4f} (eps_plate {r['eps_plate']:g}): "
                          f"not fitted: {r['error']}", flush=True)
                    continue
                t = r["timings_s"]
                print(f"[pipeline]  truth {r['truth']:.4f} (eps_plate {r['eps_plate']:g}, fit "
                      f"assumes 1; camera nuisances): eps {r['eps']:.4f} +- {r['eps_err']:.4f}, pull "
                      f"{r['pull']:+.2f}, chi2/dof {r['chi2_dof']:.3g}; time: render "
                      f"{r['render_s']:.1f} s, video analysis {t.get('observe', 0):.1f} s, "
                      f"simulation {t['simulate']:.1f} s, emulator {t['emulate']:.1f} s", flush=True)
        from beadcol.data import demo_dir
        from beadcol.fitting.fit import fit_restitution
        t = time.perf_counter()
        with tempfile.TemporaryDirectory() as tmp:  # a fresh cache: the trace is analysed
            fa = fit_restitution([demo_dir() / "aluminium_mic"], executor=ex, cache_dir=tmp,
                                 settings=FitSettings(eps_range=(0.3, 0.95)))
        ta = fa.timings_s
        out["audio_run"] = {"wall_s": time.perf_counter() - t, **ta, "eps": fa.eps,
                            "eps_err": fa.eps_err}
        if not args.json:
            print(f"[audio]     the aluminium demo trace: eps {fa.eps:.3f} +- {fa.eps_err:.3f} "
                  f"(T_fl bounds eps from above); time: audio analysis {ta['observe']:.1f} s, "
                  f"simulation {ta['simulate']:.1f} s, emulator {ta['emulate']:.1f} s", flush=True)
        if not args.quick:
            trade = _tradeoff(ex, lo, hi)
            out["tradeoff"] = trade
            if not args.json:
                for r in trade:
                    print(f"[trade-off] {r['periods']:5d} periods x {r['replicates']} replicates "
                          f"x 20 points: 30 fits in {r['wall_s']:.0f} s; rmse {r['rmse']:.4f}, "
                          f"median error bar {r['median_err']:.4f}, 68 % covers "
                          f"{100 * r['cover68']:.0f} %", flush=True)
    if args.json:
        from beadcol.common.tables import jsonable
        print(json.dumps(jsonable(out)))
    return 0
