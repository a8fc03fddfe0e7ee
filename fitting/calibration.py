"""Calibration of the fit's error bar: many synthetic recordings at known eps.

Two paths make a synthetic recording at a known eps:

* the *observable-level* path (:func:`simulated_video_run`): a fresh simulation (new seed)
  of the recording's duration, its trajectory sampled at the camera's frame rate, and the
  per-frame heights reduced exactly as a video's (:func:`observed.summarise_video_heights`),
  with a calibration error of the heights drawn and applied as the camera's would be.  It
  skips rendering and detection (milliseconds per recording), so that hundreds of draws are
  cheap; the detection's own errors are what the vision pipeline's tests bound;
* the *whole-pipeline* path (``beadcol bench fit --pipeline``): the forward models render
  the video, and the vision pipeline analyses it (:mod:`beadcol.benchmarks.fit`).

:func:`coverage` fits each recording with one shared design (the design depends only on the
run's conditions, so its simulations are reused between recordings) and reports how often
the 68 % and 95 % intervals hold the truth, and the simulation-based calibration rank of the
truth in the posterior (uniform when the posterior is calibrated).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from beadcol.common.runfolder import Experiment
from beadcol.fitting.design import Conditions
from beadcol.fitting.observed import ObservedRun, summarise_video_heights

__all__ = ["simulated_video_run", "simulated_audio_run", "coverage", "CoverageResult",
           "pipeline_coverage", "PipelineCoverageResult", "audio_pipeline_coverage",
           "AUDIO_REGIMES", "combined_pipeline_coverage"]


def simulated_video_run(conditions: Conditions, eps: float, seed: int, *, n_frames: int = 300,
                        fps: float = 50.0, eps_plate: float = 1.0,
                        transient_periods: float = 200.0, cal_err_mm: float = 0.0,
                        rng: np.random.Generator | None = None,
                        edges_mm: tuple | None = None, name: str = "synthetic") -> ObservedRun:
    """An observable-level synthetic video recording at a known eps.

    Parameters
    ----------
    conditions : Conditions
    eps, eps_plate : float
    seed : int
        The simulation's seed (fresh for every recording).
    n_frames, fps : int, float
        The recording's length and frame rate.
    transient_periods : float
    cal_err_mm : float
        Standard deviation of the heights' calibration (zero) error; a draw from ``rng`` is
        added to every frame's heights and the error enters the covariance as a video's.
    rng : numpy.random.Generator, optional
    edges_mm : tuple, optional
        The summary's bin edges (default: the recording's quantiles).
    """
    from pathlib import Path

    from beadcol.sim import Observables, SimParams, simulate
    c = conditions
    p = SimParams(beads=c.beads, eps=eps, eps_plate=eps_plate, frequency_hz=c.frequency_hz,
                  amplitude_m=c.amplitude_m, diameter_m=c.diameter_m)
    t0 = transient_periods / c.frequency_hz
    periods = transient_periods + n_frames / fps * c.frequency_hz + 0.05
    r = simulate(p, periods=periods, transient_periods=transient_periods, seed=seed,
                 observables=Observables(frame_rate_hz=fps, trajectory_start_s=t0))
    tr = r.trajectory
    z = tr[[f"z{i + 1}_m" for i in range(c.beads)]].to_numpy(float)[:n_frames] * 1e3
    if cal_err_mm > 0:
        rng = rng if rng is not None else np.random.default_rng(seed)
        z = z + rng.normal(0.0, cal_err_mm)
    s = summarise_video_heights(z, cal_err_mm=cal_err_mm, edges_mm=edges_mm)
    s.details.update(h_cm_mm=float(s.value[0]), fps=fps,
                     recording="simulated (observable level)")
    exp = Experiment(folder=Path(name), beads=c.beads,
                     bead_diameter_mm=c.diameter_m * 1e3, frequency_hz=c.frequency_hz,
                     amplitude_mm=c.amplitude_m * 1e3, material="synthetic", fps=fps)
    return ObservedRun(folder=exp.folder, name=name, experiment=exp, conditions=c,
                       summaries=[s], skipped=[])


def simulated_audio_run(conditions: Conditions, eps: float, seed: int, *,
                        duration_s: float = 10.0, eps_plate: float = 1.0,
                        transient_periods: float = 200.0, timing_err_s: float = 1e-5,
                        rng: np.random.Generator | None = None,
                        name: str = "synthetic") -> ObservedRun:
    """An observable-level synthetic microphone recording at a known eps.

    A fresh simulation (``seed``) of ``duration_s`` after ``transient_periods``; its plate
    impacts (first collision of each group, the analyser's rule) are moved by a Gaussian
    timing error of ``timing_err_s`` each (drawn from ``rng``) and reduced to the audio
    summary exactly as a trace's flight times (:func:`observed.summarise_flights`).

    Parameters
    ----------
    conditions : Conditions
    eps, eps_plate : float
    seed : int
    duration_s : float
        The recording's length (s).
    transient_periods : float
    timing_err_s : float
        Standard deviation of each impact time's error (s).
    rng : numpy.random.Generator, optional
    name : str
    """
    from pathlib import Path

    from beadcol.fitting.observed import summarise_flights
    from beadcol.sim import Observables, SimParams, simulate
    c = conditions
    p = SimParams(beads=c.beads, eps=eps, eps_plate=eps_plate, frequency_hz=c.frequency_hz,
                  amplitude_m=c.amplitude_m, diameter_m=c.diameter_m)
    r = simulate(p, periods=transient_periods + duration_s * c.frequency_hz,
                 transient_periods=transient_periods, seed=seed,
                 observables=Observables(flight_times=True))
    ft = np.asarray(r.flight_times_s if r.flight_times_s is not None else [], float)
    rng = rng if rng is not None else np.random.default_rng(seed)
    impacts = np.concatenate([[0.0], np.cumsum(ft)])
    impacts = impacts + rng.normal(0.0, timing_err_s, impacts.size)
    s = summarise_flights(np.diff(impacts), c.frequency_hz)
    s.details.update(recording="simulated (observable level)")
    exp = Experiment(folder=Path(name), beads=c.beads, bead_diameter_mm=c.diameter_m * 1e3,
                     frequency_hz=c.frequency_hz, amplitude_mm=c.amplitude_m * 1e3,
                     material="synthetic")
    return ObservedRun(folder=exp.folder, name=name, experiment=exp, conditions=c,
                       summaries=[s], skipped=[])


@dataclass
class CoverageResult:
    """Coverage of the intervals over synthetic recordings at known eps.

    Attributes
    ----------
    truth, eps, eps_err, lo68, hi68, lo95, hi95, rank : ndarray
        Per recording: the true eps, the fitted value, its error, its intervals, and the
        posterior CDF at the truth (the SBC rank, in [0, 1]).
    cover68, cover95 : float
        Fractions of recordings whose interval holds the truth.
    rank_ks_p : float
        Kolmogorov-Smirnov p-value of the ranks against uniform.
    rank_hist : ndarray
        Counts of the ranks in 10 equal bins.
    bias, rmse : float
        Mean and root-mean-square of eps - truth.
    """

    truth: np.ndarray
    eps: np.ndarray
    eps_err: np.ndarray
    lo68: np.ndarray
    hi68: np.ndarray
    lo95: np.ndarray
    hi95: np.ndarray
    rank: np.ndarray
    cover68: float
    cover95: float
    rank_ks_p: float
    rank_hist: np.ndarray
    bias: float
    rmse: float

    def within(self, tol: float) -> float:
        """Fraction of recordings whose fitted eps is within ``tol`` of the truth."""
        return float(np.mean(np.abs(self.eps - self.truth) <= tol)) if self.truth.size else \
            float("nan")

    def summary(self) -> str:
        n = self.truth.size
        return (f"{n} recordings: 68 % interval covers {100 * self.cover68:.1f} % "
                f"(+- {100 * np.sqrt(0.68 * 0.32 / n):.1f}), 95 % covers "
                f"{100 * self.cover95:.1f} % (+- {100 * np.sqrt(0.95 * 0.05 / n):.1f}); "
                f"SBC ranks KS p = {self.rank_ks_p:.3g}, histogram {self.rank_hist.tolist()}; "
                f"bias {self.bias:+.4f}, rmse {self.rmse:.4f}, median error bar "
                f"{float(np.median(self.eps_err)):.4f}; within +-0.01: "
                f"{100 * self.within(0.01):.1f} %, +-0.005: {100 * self.within(0.005):.1f} % "
                f"(largest {float(np.max(np.abs(self.eps - self.truth))):.4f})")


def coverage(conditions: Conditions, truths, *, settings=None, executor=None, cache_dir=None,
             n_frames: int = 300, fps: float = 50.0, cal_err_mm: float = 0.05,
             seed: int = 1, progress: bool = False, real_path: bool = False,
             eps_plate=1.0) -> CoverageResult:
    """Fit synthetic recordings at the eps values ``truths`` and measure the coverage.

    ``real_path=False``: the design is fixed (``settings.stages`` is used as given; 0 keeps
    one design for all recordings, whose simulations are then run once) and the summary
    bins are those of the first recording (thinned where a recording's blocks support
    fewer, :func:`beadcol.fitting.observed.thin_edges`), so that the fits share the
    design's simulations.

    ``real_path=True``: every recording is fitted as :func:`beadcol.fitting.fit.fit_restitution`
    fits a video -- its own bins, the default design with its refinement (``settings``,
    default :class:`beadcol.fitting.fit.FitSettings`) -- with simulations of its own
    (the design's seeds differ between recordings), so that the fits are independent.

    ``eps_plate``: the recordings' eps_plate, a number or an array (one per truth).
    """
    from dataclasses import replace

    from beadcol.fitting.design import SimCache
    from beadcol.fitting.fit import FitSettings, fit_observed
    if settings is None:
        settings = FitSettings() if real_path else FitSettings(stages=0, points=24,
                                                               replicates=4,
                                                               eps_plate_prior=None)
    truths = np.asarray(truths, float)
    plates = np.broadcast_to(np.asarray(eps_plate, float), truths.shape)
    rng = np.random.default_rng(seed)
    edges = None
    if not real_path:
        first = simulated_video_run(conditions, float(truths[0]), seed=10_000 + seed,
                                    n_frames=n_frames, fps=fps, cal_err_mm=cal_err_mm, rng=rng)
        edges = first.summaries[0].edges_mm
    cache = cache_dir if cache_dir is not None else None
    mem = SimCache(None) if cache is None else None
    rows = []
    it = range(truths.size)
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc="coverage" + (" (real path)" if real_path else ""), unit="fit",
                  leave=False)
    for i in it:
        run = simulated_video_run(conditions, float(truths[i]), seed=20_000 + 1000 * seed + i,
                                  n_frames=n_frames, fps=fps, cal_err_mm=cal_err_mm, rng=rng,
                                  edges_mm=edges, eps_plate=float(plates[i]))
        s = replace(settings, seed=settings.seed + 100_003 * seed + i) if real_path else settings
        res = fit_observed([run], settings=s, executor=executor, cache_dir=cache,
                           sim_cache=SimCache(None) if real_path and cache is None else mem)
        rows.append((res.eps, res.eps_err, *res.eps_interval_68, *res.eps_interval_95,
                     _rank(res, float(truths[i]))))
    return _coverage_result(truths, rows)


def _rank(res, truth: float) -> float:
    """The SBC rank of ``truth``: the fit's posterior CDF there (in [0, 1])."""
    g = res.grid
    cdf = np.cumsum(g["posterior"].to_numpy()) * (g["eps"].iloc[1] - g["eps"].iloc[0])
    return float(np.interp(truth, g["eps"], cdf / cdf[-1]))


def _coverage_result(truths, rows) -> CoverageResult:
    """CoverageResult from the truths and per fit (eps, eps_err, lo68, hi68, lo95, hi95, rank)."""
    from scipy.stats import kstest
    truths = np.asarray(truths, float)
    a = np.array(rows, float).reshape(-1, 7)
    eps, err, lo68, hi68, lo95, hi95, rank = a.T
    c68 = float(np.mean((truths >= lo68) & (truths <= hi68)))
    c95 = float(np.mean((truths >= lo95) & (truths <= hi95)))
    return CoverageResult(truth=truths, eps=eps, eps_err=err, lo68=lo68, hi68=hi68, lo95=lo95,
                          hi95=hi95, rank=rank, cover68=c68, cover95=c95,
                          rank_ks_p=float(kstest(rank, "uniform").pvalue),
                          rank_hist=np.histogram(rank, bins=10, range=(0, 1))[0],
                          bias=float(np.mean(eps - truths)),
                          rmse=float(np.sqrt(np.mean((eps - truths) ** 2))))


# ------------------------------------------------------------ the whole pipeline, resumable
#: The forward models whose videos a whole-pipeline coverage alternates between.
RENDERERS = ("synthetic", "synthetic_lab")
#: The design the recordings of one group share (``design='shared'``): 24 points of eps in
#: [0.85, 0.99], 4 seeds each, no refinement, eps_plate held at 1 (the recordings' value).
SHARED_DESIGN = dict(stages=0, points=24, replicates=4, eps_range=(0.85, 0.99),
                     eps_plate_prior=None)
#: The first forward model's camera in a whole-pipeline coverage: the demo's
#: (:data:`beadcol.vision.synthetic.DEMO_CAMERA`: scale, tilt, glare, hot pixels, MJPG) with
#: the view reaching 125 mm above the plate instead of 68 mm.  The demo's view is framed for
#: eps = 0.92; above eps ~ 0.945 the top bead flies out of it (simulated 300-frame runs:
#: above 66 mm in 59-72 % of the time at eps = 0.95, up to 117 mm at 0.96), and in 4 of 12
#: recordings at 0.95-0.96 every bead was found in only 18-44 % of the frames.
PIPELINE_VIEW = dict(height_px=896, plate_y_px=836.4)
#: Frames of the long simulated recording whose quantiles give a group's bin edges.
EDGE_FRAMES = 3000


@dataclass
class PipelineCoverageResult:
    """Coverage of the fit's intervals through the whole pipeline (render -> analysis -> fit).

    Attributes
    ----------
    coverage : CoverageResult or None
        Over every fitted recording with a two-sided interval (None when there is none);
        the fits that only bound eps are in :meth:`bounds`.
    by_renderer : dict
        Forward model name -> CoverageResult of its recordings (two-sided ones).
    rows : DataFrame
        One row per recording: ``index``, ``renderer``, ``truth``, ``eps_plate``, ``eps``,
        ``eps_err``, ``lo68``, ``hi68``, ``lo95``, ``hi95``, ``rank``, ``chi2_dof``,
        ``chi2_check``, ``poor_fit``, ``bound_kind`` (``''``, ``'upper'`` or ``'lower'``),
        ``eps_upper_95``, ``eps_lower_95``, ``render_s``, ``observe_s``, ``fit_s``,
        ``new_simulations``, ``error`` (why a recording was not fitted, else empty),
        ``code`` (a hash of the sources of the packages that made it; :meth:`summary` says
        when a resumed store holds rows of several); videos also ``h_cm_measured_mm``,
        ``h_cm_true_mm``; traces ``snr_db``, ``t_fl_mean_periods`` and
        ``t_fl_std_periods`` (read by the analysis), ``t_fl_mean_err_periods``,
        ``t_fl_mean_periods_true`` and ``t_fl_std_periods_true`` (the simulation's own).
    resumed : int
        Recordings read back from the store rather than fitted in this call.
    wall_s : float
        Wall time of this call.
    store : str
    analyser : str
        What read the recordings (``'vision'``, ``'acoustics'``), for the summary.
    """

    coverage: CoverageResult | None
    by_renderer: dict
    rows: pd.DataFrame
    resumed: int
    wall_s: float
    store: str
    analyser: str = "vision"

    @property
    def failed(self) -> int:
        return int((self.rows["error"] != "").sum()) if len(self.rows) else 0

    def cost_s(self) -> dict:
        """Median seconds per fitted recording (as measured when it was fitted): ``render``
        (its simulation and video), ``observe`` (the vision pipeline), ``fit``, and
        ``new_simulations`` (the median count of simulations its fit ran)."""
        r = self.rows[self.rows["error"] == ""]
        if not len(r):
            return {}
        return {"render": float(r["render_s"].median()), "observe": float(r["observe_s"].median()),
                "fit": float(r["fit_s"].median()),
                "new_simulations": float(r["new_simulations"].median())}

    def bounds(self) -> dict:
        """The fitted recordings whose eps is only bounded (``bound_kind`` 'upper' or
        'lower', :func:`beadcol.fitting.fit.bound_kind`): how many, and the fraction whose
        95 % one-sided bound holds the truth (at least 0.95 when calibrated).  Their
        two-sided intervals are the prior range's and are left out of :attr:`coverage`."""
        r = self.rows[self.rows["error"] == ""]
        kind = r["bound_kind"] if "bound_kind" in r else pd.Series("", index=r.index)
        up, lo = r[kind == "upper"], r[kind == "lower"]
        held = int((up["truth"] <= up["eps_upper_95"]).sum() +
                   (lo["truth"] >= lo["eps_lower_95"]).sum())
        n = len(up) + len(lo)
        return {"fitted": int(len(r)), "interval": int(len(r) - n), "upper": int(len(up)),
                "lower": int(len(lo)), "bound_holds": held / n if n else float("nan"),
                "upper_95_median": float(up["eps_upper_95"].median()) if len(up) else float("nan")}

    def summary(self) -> str:
        n = len(self.rows)
        lines = [f"{n} recordings through render -> {self.analyser} -> fit ({self.resumed} read "
                 f"back from {self.store}, {self.failed} not fitted)"]
        if self.coverage is not None:
            lines.append(f"  all: {self.coverage.summary()}")
        for name, c in self.by_renderer.items():
            lines.append(f"  {name}: {c.summary()}")
        flagged = self.rows["poor_fit"].fillna(False).astype(bool) if "poor_fit" in self.rows \
            else None
        if flagged is not None and flagged.any():
            good = self.rows[(self.rows["error"] == "") & ~flagged &
                             (self.rows["bound_kind"] == "")]
            c = _coverage_result(good["truth"], good[["eps", "eps_err", "lo68", "hi68", "lo95",
                                                      "hi95", "rank"]].to_numpy(float)) \
                if len(good) else None
            lines.append(f"  {int(flagged.sum())} fits warned 'poor fit' (the trace unlike every "
                         "simulation); without them" +
                         (f": {c.summary()}" if c is not None else ": none left"))
        b = self.bounds()
        if b["upper"] or b["lower"]:
            lines.append(f"  one-sided bounds: {b['upper']} upper, {b['lower']} lower of "
                         f"{b['fitted']} fitted ({b['interval']} two-sided intervals, counted "
                         f"above); the 95 % bound holds the truth in "
                         f"{100 * b['bound_holds']:.1f} % (median upper bound "
                         f"{b['upper_95_median']:.4f})")
        c = self.cost_s()
        if c:
            lines.append(f"  per recording (median): render {c['render']:.2f} s, {self.analyser} "
                         f"{c['observe']:.2f} s, fit {c['fit']:.2f} s "
                         f"({c['new_simulations']:.0f} new simulations)")
        codes = self.rows["code"].dropna().unique() if "code" in self.rows else []
        if len(codes) > 1:
            lines.append(f"  the rows were made by {len(codes)} versions of the code "
                         f"({', '.join(codes)}): the store was resumed after a change")
        for _, r in self.rows[self.rows["error"] != ""].iterrows():
            lines.append(f"  recording {r['index']} ({r['renderer']}) not fitted: {r['error']}")
        return "\n".join(lines)


class _CountingCache:
    """A SimCache that counts the simulations put in it (the ones run, not reused)."""

    def __init__(self, cache):
        self.cache, self.new = cache, 0

    def get(self, key):
        return self.cache.get(key)

    def put(self, r):
        self.new += 1
        self.cache.put(r)


def _draw(seed: int, i: int, lo: float, hi: float, design: str) -> dict:
    """Recording ``i``'s truth and seeds: a function of (seed, i) only, so that a resumed
    run draws what the interrupted one would have."""
    from beadcol.fitting.fit import DEFAULT_EPS_PLATE_PRIOR
    rng = np.random.default_rng([seed, i])
    eps = float(rng.uniform(lo, hi))
    plate = float(rng.uniform(*DEFAULT_EPS_PLATE_PRIOR))
    sim_seed, render_seed = (int(x) for x in rng.integers(1, 2 ** 31, 2))
    return {"eps": eps, "eps_plate": 1.0 if design == "shared" else plate,
            "sim_seed": sim_seed, "render_seed": render_seed}


def _group_edges(conditions: Conditions, seed: int, group: int, lo: float, hi: float,
                 fps: float) -> tuple:
    """The bin edges a group of recordings shares: the quantiles (at most MAX_VIDEO_BINS
    bins) of a long simulated recording at the truth range's middle; each recording thins
    them to what its blocks support (:func:`beadcol.fitting.observed.thin_edges`)."""
    from beadcol.fitting.summaries import MAX_VIDEO_BINS, video_bins
    from beadcol.sim import Observables, SimParams, simulate
    c = conditions
    p = SimParams(beads=c.beads, eps=0.5 * (lo + hi), eps_plate=1.0, frequency_hz=c.frequency_hz,
                  amplitude_m=c.amplitude_m, diameter_m=c.diameter_m)
    t0 = 200.0 / c.frequency_hz
    r = simulate(p, periods=200.0 + EDGE_FRAMES / fps * c.frequency_hz, transient_periods=200.0,
                 seed=int(np.random.default_rng([seed, group, 7]).integers(1, 2 ** 31)),
                 observables=Observables(frame_rate_hz=fps, trajectory_start_s=t0))
    z = r.trajectory[[f"z{k + 1}_m" for k in range(c.beads)]].to_numpy(float) * 1e3
    return tuple(float(x) for x in video_bins(z, MAX_VIDEO_BINS))


def _render_and_observe(job: dict) -> dict:
    """One recording (in a worker): simulate at the truth, render the video with forward
    model ``job['renderer']``, analyse it with the vision pipeline, reduce it to summaries.
    Returns the ObservedRun (``run``) or the reason it is unusable (``error``), the true
    h_cm of the rendered frames and the times."""
    import tempfile
    import time
    from pathlib import Path

    from beadcol.common.errors import InputError
    from beadcol.fitting.observed import observe_run
    from beadcol.fitting.sim_vision import REFERENCE, sim_trajectory
    n, fps = job["n_frames"], 50.0
    t = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="beadcol-pipe-") as tmp:
        folder = Path(tmp) / "run"  # one name: the name is part of the design's seeds
        tr, _, _ = sim_trajectory(n, fps=fps, seed=job["sim_seed"], eps=job["eps"],
                                  eps_plate=job["eps_plate"])
        if job["renderer"] == "synthetic":
            from dataclasses import replace

            from beadcol.vision.synthetic import DEMO_CAMERA, make_demo
            h_true = float(make_demo(folder, tr, seed=job["render_seed"], n_frames=n,
                                     camera=replace(DEMO_CAMERA, **PIPELINE_VIEW))["h_cm_mm"])
        else:
            from beadcol.vision.synthetic_lab import lab_case, render_lab_run
            n_t = int(np.searchsorted(tr.t_s, tr.t_s[0] + (n + 1) / fps))
            truth = render_lab_run(folder, tr.t_s[:n_t], tr.z_m[:n_t], tr.plate_z_m[:n_t],
                                   bead_diameter_mm=REFERENCE["diameter_mm"],
                                   frequency_hz=REFERENCE["frequency_hz"],
                                   amplitude_mm=REFERENCE["amplitude_mm"],
                                   nuisances=lab_case(job["lab_case"]),
                                   rng=np.random.default_rng(job["render_seed"]), progress=False)
            h_true = float(truth.h_cm_mm())
        t_render = time.perf_counter() - t
        t = time.perf_counter()
        out = {"h_cm_true_mm": h_true, "render_s": t_render}
        try:
            run = observe_run(folder, kinds=("video",), edges_mm=job["edges_mm"])
        except InputError as exc:
            return {**out, "error": str(exc), "observe_s": time.perf_counter() - t}
        out["observe_s"] = time.perf_counter() - t
        if not run.summaries:
            return {**out, "error": "; ".join(why for _, why in run.skipped) or "no summary"}
        return {**out, "run": run}


def _check_coverage_args(n, design: str, per_design) -> None:
    """The arguments the whole-pipeline coverages share: ``n`` recordings (an integer >= 1),
    ``design`` ('shared' or 'own') and ``per_design`` recordings per shared design (>= 1)."""
    from beadcol.common.errors import ParameterError
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ParameterError(f"n: expected an integer >= 1, got {n!r}")
    if design not in ("shared", "own"):
        raise ParameterError(f"design: expected 'shared' or 'own', got {design!r}")
    if isinstance(per_design, bool) or not isinstance(per_design, int) or per_design < 1:
        raise ParameterError(f"per_design: expected an integer >= 1, got {per_design!r}")


def pipeline_coverage(n: int, store, *, eps_truth=(0.91, 0.96), design: str = "shared",
                      per_design: int = 20, n_frames: int = 300, lab_case: str = "clean",
                      seed: int = 1, settings=None, executor=None,
                      progress: bool = False) -> PipelineCoverageResult:
    """Coverage of the fit's intervals over recordings rendered and analysed end to end.

    Recording ``i`` (``i = 0 .. n-1``) is a fresh simulation at a true eps drawn uniformly
    from ``eps_truth``, rendered as a video of ``n_frames`` frames at 50 fps by the forward
    model ``RENDERERS[i % 2]`` (:func:`beadcol.vision.synthetic.make_demo`: the demo's
    camera with a taller view, :data:`PIPELINE_VIEW`, scale from the bead diameter; :func:`beadcol.vision.synthetic_lab.render_lab_run`
    with the nuisances ``lab_case``), analysed by the vision pipeline and fitted.  Each
    finished recording's row is written atomically to ``store/rows/`` at once, and the
    design's simulations to ``store/sims/`` (the sweeps' store), so that an interrupted
    call continues where it stopped.

    Parameters
    ----------
    n : int
        Recordings (the store may already hold some of them).
    store : path
        The store's folder; it remembers these arguments (``store/coverage.json``) and
        refuses others.
    eps_truth : (float, float)
    design : {'shared', 'own'}
        ``'shared'``: the recordings of a group of ``per_design`` consecutive ones share
        one design (:data:`SHARED_DESIGN`, eps_plate 1 in recordings and fit) and its bin
        edges, so that its simulations are run once per group; the groups' designs are
        independent.  ``'own'``: each recording is fitted as ``beadcol fit`` fits a video
        (its own bins, :class:`beadcol.fitting.fit.FitSettings`'s default design and
        refinement, eps marginalised over eps_plate's prior; the recording's eps_plate
        drawn from that prior) with simulations of its own.
    per_design : int
    n_frames : int
    lab_case : str
        The second forward model's nuisances (:func:`beadcol.vision.synthetic_lab.lab_case`).
    seed : int
        Draws the truths, the recordings' and the designs' seeds.
    settings : FitSettings, optional
        Instead of the design's default (tests use a smaller one).
    executor : concurrent.futures.Executor, optional
        Renders and analyses recordings ahead of the fits, and runs the simulations.
    progress : bool
        A tqdm bar over the recordings.

    Returns
    -------
    PipelineCoverageResult

    Raises
    ------
    ParameterError
        Bad arguments, or a store made with other arguments.
    KeyboardInterrupt
        The recordings finished so far are in the store.
    """
    import time
    from dataclasses import asdict, replace
    from pathlib import Path

    from beadcol.common.errors import ParameterError
    from beadcol.fitting.design import SimCache
    from beadcol.fitting.fit import FitSettings, fit_observed
    from beadcol.fitting.sim_vision import REFERENCE
    from beadcol.vision.synthetic_lab import lab_case as _check_case
    _check_coverage_args(n, design, per_design)
    lo, hi = (float(x) for x in eps_truth)
    if not 0 < lo < hi < 1:
        raise ParameterError(f"eps_truth: expected 0 < low < high < 1, got {lo}, {hi}")
    _check_case(lab_case)
    if settings is None:
        settings = FitSettings(**SHARED_DESIGN) if design == "shared" else \
            FitSettings(eps_range=(0.85, 0.99))
    if design == "shared" and (settings.eps_plate_prior is not None or settings.eps_plate != 1):
        raise ParameterError("settings: a shared design holds eps_plate at 1 "
                             "(eps_plate=1, eps_plate_prior=None)")
    t_start = time.perf_counter()
    store = Path(store)
    cfg = {"n_frames": n_frames, "eps_truth": [lo, hi], "design": design,
           "per_design": per_design if design == "shared" else None, "lab_case": lab_case,
           "seed": seed, "renderers": list(RENDERERS),
           "settings": {k: (list(v) if isinstance(v, tuple) else v)
                        for k, v in asdict(settings).items()}}
    rows, row_path = _open_store(store, cfg, n)
    resumed = len(rows)
    cache = _CountingCache(SimCache(store / "sims"))
    cond = Conditions(beads=REFERENCE["beads"], diameter_m=REFERENCE["diameter_mm"] * 1e-3,
                      frequency_hz=REFERENCE["frequency_hz"],
                      amplitude_m=REFERENCE["amplitude_mm"] * 1e-3)
    edges: dict = {}

    def job(i):
        d = _draw(seed, i, lo, hi, design)
        g = i // per_design
        e = None
        if design == "shared":
            if g not in edges:
                edges[g] = _group_edges(cond, seed, g, lo, hi, 50.0)
            e = edges[g]
        return {"index": i, "renderer": RENDERERS[i % len(RENDERERS)], "n_frames": n_frames,
                "lab_case": lab_case, "edges_mm": e, **d}

    import beadcol.common
    import beadcol.fitting
    import beadcol.sim
    import beadcol.vision
    from beadcol.fitting.executor import source_hash
    code = source_hash(beadcol.sim, beadcol.vision, beadcol.fitting, beadcol.common)

    def fit(jb, got):
        run = got["run"]
        s = replace(settings, seed=(1_000_003 * seed + (jb["index"] // per_design if design ==
                                                        "shared" else 7919 * jb["index"] + 1))
                    % 2 ** 31)
        cache.new = 0
        t = time.perf_counter()
        res = fit_observed([run], settings=s, executor=executor, sim_cache=cache)
        return {**_fit_row(res, jb["eps"]),
                "h_cm_measured_mm": float(run.summaries[0].value[0]),
                "fit_s": time.perf_counter() - t, "new_simulations": cache.new}

    def row0(jb, got):
        return {"index": jb["index"], "renderer": jb["renderer"], "code": code,
                "truth": jb["eps"], "eps_plate": jb["eps_plate"],
                "h_cm_true_mm": got["h_cm_true_mm"], "render_s": got["render_s"],
                "observe_s": got["observe_s"], "error": ""}

    _stored_loop(rows, row_path, job, _render_and_observe, row0, fit, executor, progress,
                 "pipeline coverage")
    return _pipeline_result(rows, RENDERERS, resumed, t_start, store)


def _open_store(store, cfg: dict, n: int) -> tuple[dict, list]:
    """Open (or make) a coverage store for the arguments ``cfg``: the rows already there
    (index -> row) and the paths of the ``n`` recordings' rows.  A store made with other
    arguments is refused, naming the ones that differ."""
    from pathlib import Path

    from beadcol.common.errors import ParameterError
    from beadcol.fitting.sweep import store_read, store_write
    store = Path(store)
    cfg_path = store / "coverage.json"
    old = store_read(cfg_path)
    if old is not None and old != _as_stored(cfg):
        diff = ", ".join(f"{k}: stored {old.get(k)!r}, asked {_as_stored(cfg).get(k)!r}"
                         for k in cfg if old.get(k) != _as_stored(cfg).get(k))
        raise ParameterError(f"{store}: the store holds a coverage run with other arguments "
                             f"({diff}); give another --store or the same arguments")
    store.mkdir(parents=True, exist_ok=True)
    store_write(cfg, cfg_path)
    row_path = [store / "rows" / f"{i:05d}.json" for i in range(n)]
    rows = {i: store_read(q) for i, q in enumerate(row_path)}
    return {i: r for i, r in rows.items() if r is not None}, row_path


def _fit_row(res, truth: float) -> dict:
    """A stored row's figures of one fit against its truth."""
    return dict(eps=res.eps, eps_err=res.eps_err, lo68=res.eps_interval_68[0],
                hi68=res.eps_interval_68[1], lo95=res.eps_interval_95[0],
                hi95=res.eps_interval_95[1], rank=_rank(res, truth), chi2_dof=res.chi2_dof,
                bound_kind=res.eps_bound_kind or "", eps_upper_95=res.eps_upper_95,
                eps_lower_95=res.eps_lower_95, chi2_check=res.chi2_check,
                poor_fit=any(w.startswith("poor fit") for w in res.warnings))


def _stored_loop(rows: dict, row_path: list, job, work, row0, fit, executor, progress: bool,
                 desc: str) -> None:
    """Make the recordings missing from ``rows``, each finished one stored at once.

    ``job(i)`` describes recording ``i``; ``work(job)`` (on the executor's workers, ahead
    of the fits) makes and analyses it, returning ``run`` or ``error``; ``row0(job, got)``
    is its row without a fit and ``fit(job, got)`` the fit's columns.  Each row is written
    atomically to ``row_path[i]`` (and read back into ``rows``) as soon as it is done, so
    that a Ctrl-C loses at most the recordings in flight.
    """
    from beadcol.fitting.sweep import store_read, store_write
    n = len(row_path)
    todo = [i for i in range(n) if i not in rows]
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=n, initial=n - len(todo), desc=desc, unit="recording")
    ahead = 2 * max(1, getattr(executor, "_max_workers", 2)) if executor is not None else 0
    pending: dict = {}
    try:
        for k, i in enumerate(todo):
            if executor is not None:
                for j in todo[k:k + ahead + 1]:
                    if j not in pending:
                        jj = job(j)
                        pending[j] = (jj, executor.submit(work, jj))
                jb, fut = pending.pop(i)
                got = fut.result()
            else:
                jb = job(i)
                got = work(jb)
            row = row0(jb, got)
            if "run" in got:
                row.update(fit(jb, got))
            else:
                row["error"] = got["error"]
            store_write(row, row_path[i])
            rows[i] = store_read(row_path[i])
            if bar is not None:
                bar.update(1)
    except BaseException:
        for _, f in pending.values():
            f.cancel()
        raise
    finally:
        if bar is not None:
            bar.close()


def _pipeline_result(rows: dict, renderers, resumed: int, t_start: float, store,
                     analyser: str = "vision") -> "PipelineCoverageResult":
    """The result over the stored rows: coverage of the two-sided intervals (all of them,
    and by forward model), and the one-sided bounds' rate of holding the truth."""
    import time
    df = pd.DataFrame([rows[i] for i in sorted(rows)])
    for col in ("fit_s", "new_simulations", "render_s", "observe_s"):
        if col not in df:
            df[col] = np.nan
    if "bound_kind" not in df:
        df["bound_kind"] = ""
    df["bound_kind"] = df["bound_kind"].fillna("")
    ok = df[df["error"] == ""]
    two = ok[ok["bound_kind"] == ""]
    cols = ["eps", "eps_err", "lo68", "hi68", "lo95", "hi95", "rank"]

    def cov(sel):
        return _coverage_result(sel["truth"], sel[cols].to_numpy(float)) if len(sel) else None

    by = {name: cov(two[two["renderer"] == name]) for name in renderers
          if (two["renderer"] == name).any()}
    return PipelineCoverageResult(coverage=cov(two), by_renderer=by, rows=df, resumed=resumed,
                                  wall_s=time.perf_counter() - t_start, store=str(store),
                                  analyser=analyser)


# --------------------------------------------------- the whole pipeline from microphone traces
#: Conditions of the audio whole-pipeline coverage (f = 25 Hz, d = 2.99 mm, eps_plate 1
#: unless drawn).  Where T_fl carries eps was measured on simulations (3 seeds x 250
#: periods per point, mean T_fl f +- its seed-to-seed scatter):
#:
#: * ``steel-n5``: 5 beads at Gamma 3.6, a steel-like eps in [0.88, 0.94].  The column is
#:   fluidized: several impacts a period, and the mean flight grows steadily with eps
#:   (0.526 +- 0.007, 0.610 +- 0.009, 0.727 +- 0.012, 0.895 +- 0.060 periods at eps = 0.86,
#:   0.89, 0.92, 0.95), by about 4.5 periods per unit eps against a 0.01 scatter: a trace
#:   places eps.  Below 0.86 the mean is flat (0.520 at 0.83), hence the range.
#: * ``aluminium-n10``: the paper's aluminium block, 10 beads at Gamma 4.1 (the demo's
#:   conditions), eps in [0.4, 0.72].  The column lands as one inelastic block in a
#:   period-2 state whose flights are the same for every eps up to about 0.74 (mean and
#:   spread 0.9992 and 0.2016 periods at 0.70, 0.72 and 0.74 to four digits); from 0.76 the
#:   state changes, but not steadily (mean 0.795, 0.856, 0.889, 0.999, 1.000 at 0.76 ... 0.84,
#:   with multistable seeds).  A trace there bounds eps from above only; its one-sided 95 %
#:   bound must hold the truth at least 95 % of the time.
#:
#: Ten beads in the fluidized regime (eps >= 0.88) were tried too: the mean flight is not
#: monotonic in eps there (Gamma 3.2: 0.388, 0.344, 0.371 at eps 0.90, 0.93, 0.96).
#:
#: ``duration_s`` is the recordings' default length: an 8-s trace of the fluidized column
#: places eps only to about 0.02 (its mean flight scatters by 0.03-0.05 periods between
#: seeds), a 30-s one to about 0.005; ``periods`` is the design's simulation length, two
#: recordings long so that the short-record covariance
#: (:func:`beadcol.fitting.fit._short_record_cov`) has segments to measure.
AUDIO_REGIMES = {
    "steel-n5": dict(beads=5, diameter_mm=2.99, frequency_hz=25.0, gamma=3.6,
                     eps_truth=(0.88, 0.94), eps_range=(0.8, 0.97), duration_s=30.0,
                     periods=2000.0),
    "aluminium-n10": dict(beads=10, diameter_mm=2.99, frequency_hz=25.0, gamma=4.1,
                          eps_truth=(0.4, 0.72), eps_range=(0.3, 0.95), duration_s=8.0,
                          periods=1000.0),
}


def _audio_design(regime: str, design: str):
    """The fit's settings of an audio coverage: ``shared`` as :data:`SHARED_DESIGN` over
    the regime's prior range; ``own`` as ``beadcol fit --eps-range`` the regime's range."""
    from beadcol.fitting.fit import FitSettings
    g = AUDIO_REGIMES[regime]
    if design == "shared":
        return FitSettings(**{**SHARED_DESIGN, "eps_range": g["eps_range"],
                              "periods": g["periods"]})
    return FitSettings(eps_range=g["eps_range"], periods=g["periods"])


def _render_and_analyse_trace(job: dict) -> dict:
    """One recording (in a worker): simulate the regime's column at the truth, render its
    collisions as a trace with forward model ``job['renderer']``
    (:func:`beadcol.fitting.sim_audio.render_trace`), analyse it with the acoustic pipeline
    and reduce it to the audio summary (:func:`beadcol.fitting.observed.observe_run`).
    Returns the ObservedRun (``run``) or why it is unusable (``error``), the simulation's
    own flights' mean and spread, and the times."""
    import tempfile
    import time
    from pathlib import Path

    from beadcol.common.errors import InputError
    from beadcol.fitting.observed import observe_run
    from beadcol.fitting.sim_audio import render_trace, simulate_collisions
    g = AUDIO_REGIMES[job["regime"]]
    d_m = g["diameter_mm"] * 1e-3
    t = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="beadcol-apipe-") as tmp:
        folder = Path(tmp) / "run"  # one name: the name is part of the design's seeds
        sim = simulate_collisions(g["gamma"], frequency_hz=g["frequency_hz"],
                                  duration_s=job["duration_s"], beads=g["beads"], eps=job["eps"],
                                  eps_plate=job["eps_plate"], diameter_m=d_m,
                                  transient_periods=200, seed=job["sim_seed"])
        truth = render_trace(folder, sim, job["renderer"], beads=g["beads"], diameter_m=d_m,
                             snr_db=job["snr_db"], case=job["case"],
                             rng=np.random.default_rng(job["render_seed"]))
        out = {**{k + "_true": v for k, v in truth.items()},
               "render_s": time.perf_counter() - t}
        t = time.perf_counter()
        try:
            run = observe_run(folder, kinds=("audio",))
        except InputError as exc:
            return {**out, "error": str(exc), "observe_s": time.perf_counter() - t}
        out["observe_s"] = time.perf_counter() - t
        if not run.summaries:
            return {**out, "error": "; ".join(why for _, why in run.skipped) or "no summary"}
        return {**out, "run": run}


def audio_pipeline_coverage(n: int, store, *, regime: str = "steel-n5", design: str = "shared",
                            per_design: int = 20, duration_s: float | None = None,
                            snr_db=(20.0, 40.0), case: str = "all", eps_truth=None,
                            seed: int = 1, settings=None, executor=None,
                            progress: bool = False) -> PipelineCoverageResult:
    """Coverage of the fit's intervals over microphone traces rendered and analysed end to end.

    Recording ``i`` is a fresh simulation of the regime's column (:data:`AUDIO_REGIMES`) at
    a true eps drawn uniformly from ``eps_truth`` (default the regime's), ``duration_s``
    recorded after 200 periods, its collision log rendered as a trace by the forward model
    ``AUDIO_RENDERERS[i % 2]`` with the nuisances ``case`` at an SNR drawn uniformly from
    ``snr_db`` (:func:`beadcol.fitting.sim_audio.render_trace`), analysed by
    :func:`beadcol.acoustics.analyse_run` and fitted as ``beadcol fit`` fits a trace.  Rows
    and the design's simulations are stored as :func:`pipeline_coverage` stores them
    (resumable; a store of other arguments is refused).  Where a fit only bounds eps
    (``bound_kind``), its two-sided interval is the prior's: it is left out of the coverage
    and counted by :meth:`PipelineCoverageResult.bounds` instead.

    Parameters
    ----------
    n : int
    store : path
    regime : str
        A key of :data:`AUDIO_REGIMES`.
    design : {'shared', 'own'}
        As :func:`pipeline_coverage`'s (``shared``: eps_plate 1 in recordings and fit,
        groups of ``per_design`` share a design; ``own``: the default design with its
        refinement over the regime's prior range, eps marginalised over eps_plate's prior,
        the recording's eps_plate drawn from it).
    per_design : int
    duration_s : float, optional
        The recording's length (s; default the regime's).
    snr_db : float or (float, float)
        The SNR, or the range it is drawn from uniformly (dB).
    case : {'clean', 'all'}
        The forward models' nuisances (:func:`beadcol.fitting.sim_audio.first_model_nuisances`,
        :func:`beadcol.acoustics.synthetic_lab.lab_case`).
    eps_truth : (float, float), optional
    seed : int
    settings : FitSettings, optional
    executor : concurrent.futures.Executor, optional
    progress : bool

    Returns
    -------
    PipelineCoverageResult

    Raises
    ------
    ParameterError
        Bad arguments, or a store made with other arguments.
    KeyboardInterrupt
        The recordings finished so far are in the store.
    """
    import time
    from dataclasses import asdict, replace
    from pathlib import Path

    from beadcol.common.errors import ParameterError, check_finite
    from beadcol.fitting.design import SimCache
    from beadcol.fitting.fit import fit_observed
    from beadcol.fitting.sim_audio import AUDIO_RENDERERS, first_model_nuisances
    _check_coverage_args(n, design, per_design)
    if regime not in AUDIO_REGIMES:
        raise ParameterError(f"regime: expected one of {', '.join(AUDIO_REGIMES)}, got {regime!r}")
    first_model_nuisances(case)
    if duration_s is None:
        duration_s = AUDIO_REGIMES[regime]["duration_s"]
    check_finite("duration_s", duration_s, lo=1.0, hi=600.0, unit="s")
    snr = np.broadcast_to(np.asarray(snr_db, float), (2,)) if np.ndim(snr_db) == 0 else \
        np.asarray(snr_db, float)
    if snr.shape != (2,) or not np.all(np.isfinite(snr)) or snr[0] > snr[1]:
        raise ParameterError(f"snr_db: expected a number or (low, high), got {snr_db!r}")
    reg = AUDIO_REGIMES[regime]
    lo, hi = (float(x) for x in (eps_truth if eps_truth is not None else reg["eps_truth"]))
    if not 0 < lo < hi < 1:
        raise ParameterError(f"eps_truth: expected 0 < low < high < 1, got {lo}, {hi}")
    if settings is None:
        settings = _audio_design(regime, design)
    if design == "shared" and (settings.eps_plate_prior is not None or settings.eps_plate != 1):
        raise ParameterError("settings: a shared design holds eps_plate at 1 "
                             "(eps_plate=1, eps_plate_prior=None)")
    t_start = time.perf_counter()
    store = Path(store)
    cfg = {"kind": "audio", "regime": regime, "conditions": reg, "duration_s": float(duration_s),
           "eps_truth": [lo, hi], "design": design,
           "per_design": per_design if design == "shared" else None, "case": case,
           "snr_db": [float(snr[0]), float(snr[1])], "seed": seed,
           "renderers": list(AUDIO_RENDERERS),
           "settings": {k: (list(v) if isinstance(v, tuple) else v)
                        for k, v in asdict(settings).items()}}
    rows, row_path = _open_store(store, cfg, n)
    resumed = len(rows)
    cache = _CountingCache(SimCache(store / "sims"))

    def job(i):
        d = _draw(seed, i, lo, hi, design)
        u = float(np.random.default_rng([seed, i, 3]).uniform())
        return {"index": i, "renderer": AUDIO_RENDERERS[i % len(AUDIO_RENDERERS)],
                "regime": regime, "duration_s": float(duration_s), "case": case,
                "snr_db": float(snr[0] + u * (snr[1] - snr[0])), **d}

    import beadcol.acoustics
    import beadcol.common
    import beadcol.fitting
    import beadcol.sim
    from beadcol.fitting.executor import source_hash
    code = source_hash(beadcol.sim, beadcol.acoustics, beadcol.fitting, beadcol.common)

    def fit(jb, got):
        run = got["run"]
        s = replace(settings, seed=(1_000_003 * seed + (jb["index"] // per_design if design ==
                                                        "shared" else 7919 * jb["index"] + 1))
                    % 2 ** 31)
        cache.new = 0
        t = time.perf_counter()
        res = fit_observed([run], settings=s, executor=executor, sim_cache=cache)
        sa = run.summaries[0]
        return {**_fit_row(res, jb["eps"]), "t_fl_mean_periods": float(sa.value[0]),
                "t_fl_std_periods": float(sa.value[1]),
                "t_fl_mean_err_periods": float(sa.err[0]),
                "fit_s": time.perf_counter() - t, "new_simulations": cache.new}

    def row0(jb, got):
        return {"index": jb["index"], "renderer": jb["renderer"], "code": code,
                "truth": jb["eps"], "eps_plate": jb["eps_plate"], "snr_db": jb["snr_db"],
                "t_fl_mean_periods_true": got["t_fl_mean_periods_true"],
                "t_fl_std_periods_true": got["t_fl_std_periods_true"],
                "render_s": got["render_s"], "observe_s": got["observe_s"], "error": ""}

    _stored_loop(rows, row_path, job, _render_and_analyse_trace, row0, fit, executor, progress,
                 f"audio pipeline coverage ({regime})")
    return _pipeline_result(rows, AUDIO_RENDERERS, resumed, t_start, store, analyser="acoustics")


# ------------------------------------------- one simulated run, filmed and recorded at once
def _render_and_observe_both(job: dict) -> dict:
    """One run (in a worker) filmed and recorded at once: a single simulation of the
    reference column (:data:`beadcol.fitting.sim_vision.REFERENCE`) at the truth, its
    trajectory rendered as a 300-frame video by :mod:`beadcol.vision.synthetic_lab` and its
    collisions over the same 6 s as a trace by :mod:`beadcol.acoustics.synthetic_lab`
    (``job['case']``), both in one run folder, analysed by both pipelines.  Returns the
    ObservedRun (``run``, with both summaries) or why it is unusable (``error``)."""
    import math
    import shutil
    import tempfile
    import time
    import tomllib
    from pathlib import Path

    from beadcol.common.errors import InputError
    from beadcol.common.runfolder import write_experiment
    from beadcol.fitting.observed import observe_run
    from beadcol.fitting.sim_audio import recording_window, render_trace
    from beadcol.fitting.sim_vision import REFERENCE
    from beadcol.sim import Observables, SimParams, simulate
    from beadcol.vision.synthetic_lab import lab_case, render_lab_run
    g = REFERENCE
    n, fps, f = job["n_frames"], 50.0, g["frequency_hz"]
    dur = n / fps
    t = time.perf_counter()
    p = SimParams(beads=g["beads"], eps=job["eps"], eps_plate=job["eps_plate"], frequency_hz=f,
                  amplitude_m=g["amplitude_mm"] * 1e-3, diameter_m=g["diameter_mm"] * 1e-3)
    t0 = 200.0 / f
    r = simulate(p, periods=200.0 + math.ceil(dur * f) + 2, transient_periods=200.0,
                 seed=job["sim_seed"], observables=Observables(
                     frame_rate_hz=5000.0, trajectory_start_s=t0, collisions=True,
                     flight_times=True))
    tr = r.trajectory
    ts = tr.t_s.to_numpy(float)
    z = tr[[f"z{i + 1}_m" for i in range(g["beads"])]].to_numpy(float)
    sim = recording_window(r, t0, dur)
    rng = np.random.default_rng(job["render_seed"])
    with tempfile.TemporaryDirectory(prefix="beadcol-both-") as tmp:
        fv, fa, folder = Path(tmp) / "v", Path(tmp) / "a", Path(tmp) / "run"
        n_t = int(np.searchsorted(ts, ts[0] + (n + 1) / fps))
        truth = render_lab_run(fv, ts[:n_t], z[:n_t], tr.plate_z_m.to_numpy(float)[:n_t],
                               bead_diameter_mm=g["diameter_mm"], frequency_hz=f,
                               amplitude_mm=g["amplitude_mm"], nuisances=lab_case("clean"),
                               rng=rng, progress=False)
        a_truth = render_trace(fa, sim, "synthetic_lab", beads=g["beads"],
                               diameter_m=g["diameter_mm"] * 1e-3, snr_db=job["snr_db"],
                               case=job["case"], rng=rng)
        folder.mkdir()
        for src in (fv, fa):
            for item in src.iterdir():
                if item.name in ("experiment.toml", "truth.json", "truth.csv"):
                    continue
                (shutil.copytree if item.is_dir() else shutil.copy2)(item, folder / item.name)
        cv = tomllib.loads((fv / "experiment.toml").read_text())
        ca = tomllib.loads((fa / "experiment.toml").read_text())
        write_experiment(folder, beads=g["beads"], bead_diameter_mm=g["diameter_mm"],
                         frequency_hz=f, amplitude_mm=g["amplitude_mm"], material="steel",
                         camera=cv.get("camera"), microphone=ca.get("microphone"))
        out = {"h_cm_true_mm": float(truth.h_cm_mm()), "render_s": time.perf_counter() - t,
               **{k + "_true": v for k, v in a_truth.items()}}
        t = time.perf_counter()
        try:
            run = observe_run(folder, kinds=("video", "audio"))
        except InputError as exc:
            return {**out, "error": str(exc), "observe_s": time.perf_counter() - t}
        out["observe_s"] = time.perf_counter() - t
        if len(run.summaries) < 2:
            return {**out, "error": "; ".join(why for _, why in run.skipped) or "no summary"}
        return {**out, "run": run}


def combined_pipeline_coverage(n: int, store, *, eps_truth=(0.91, 0.96), case: str = "clean",
                               snr_db=(20.0, 40.0), seed: int = 1, settings=None,
                               executor=None, progress: bool = False) -> PipelineCoverageResult:
    """Coverage of fits of one simulated run filmed and recorded at once: video and trace in
    one chi2 (:func:`_render_and_observe_both`), each run fitted as ``beadcol fit`` fits a
    run folder with both recordings (the default design and refinement over
    [0.85, 0.99], eps marginalised over eps_plate's prior, the run's eps_plate drawn from
    it).  Stored and resumable as :func:`pipeline_coverage`; rows also hold the fit of the
    video alone (``eps_video``, ``eps_err_video``), with the same design seeds, so that the
    trace's share shows.

    Parameters
    ----------
    n : int
    store : path
    eps_truth : (float, float)
    case : {'clean', 'all'}
        The acoustic lab model's nuisances (the video's are its ``clean`` case).
    snr_db : (float, float)
    seed : int
    settings : FitSettings, optional
    executor : concurrent.futures.Executor, optional
    progress : bool
    """
    import time
    from dataclasses import asdict, replace

    from beadcol.common.errors import ParameterError
    from beadcol.fitting.design import SimCache
    from beadcol.fitting.fit import FitSettings, fit_observed
    from pathlib import Path

    from beadcol.fitting.observed import ObservedRun
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ParameterError(f"n: expected an integer >= 1, got {n!r}")
    lo, hi = (float(x) for x in eps_truth)
    if not 0 < lo < hi < 1:
        raise ParameterError(f"eps_truth: expected 0 < low < high < 1, got {lo}, {hi}")
    settings = settings if settings is not None else FitSettings(eps_range=(0.85, 0.99))
    snr = np.asarray(snr_db, float)
    t_start = time.perf_counter()
    cfg = {"kind": "video+audio", "n_frames": 300, "eps_truth": [lo, hi], "case": case,
           "snr_db": [float(snr[0]), float(snr[1])], "seed": seed,
           "settings": {k: (list(v) if isinstance(v, tuple) else v)
                        for k, v in asdict(settings).items()}}
    rows, row_path = _open_store(store, cfg, n)
    resumed = len(rows)
    cache = _CountingCache(SimCache(Path(store) / "sims"))

    def job(i):
        d = _draw(seed, i, lo, hi, "own")
        u = float(np.random.default_rng([seed, i, 3]).uniform())
        return {"index": i, "renderer": "synthetic_lab", "n_frames": 300, "case": case,
                "snr_db": float(snr[0] + u * (snr[1] - snr[0])), **d}

    import beadcol.acoustics
    import beadcol.common
    import beadcol.fitting
    import beadcol.sim
    import beadcol.vision
    from beadcol.fitting.executor import source_hash
    code = source_hash(beadcol.sim, beadcol.vision, beadcol.acoustics, beadcol.fitting,
                       beadcol.common)

    def fit(jb, got):
        run = got["run"]
        s = replace(settings, seed=(1_000_003 * seed + 7919 * jb["index"] + 1) % 2 ** 31)
        cache.new = 0
        t = time.perf_counter()
        res = fit_observed([run], settings=s, executor=executor, sim_cache=cache)
        fit_s = time.perf_counter() - t
        new = cache.new
        video = ObservedRun(folder=run.folder, name=run.name, experiment=run.experiment,
                            conditions=run.conditions, summaries=[run.summary("video")],
                            skipped=[])
        rv = fit_observed([video], settings=s, executor=executor, sim_cache=cache)
        sa = run.summary("audio")
        return {**_fit_row(res, jb["eps"]), "eps_video": rv.eps, "eps_err_video": rv.eps_err,
                "h_cm_measured_mm": float(run.summary("video").value[0]),
                "t_fl_mean_periods": float(sa.value[0]), "fit_s": fit_s,
                "new_simulations": new}

    def row0(jb, got):
        return {"index": jb["index"], "renderer": "synthetic_lab", "code": code,
                "truth": jb["eps"], "eps_plate": jb["eps_plate"], "snr_db": jb["snr_db"],
                "h_cm_true_mm": got["h_cm_true_mm"],
                "t_fl_mean_periods_true": got["t_fl_mean_periods_true"],
                "render_s": got["render_s"], "observe_s": got["observe_s"], "error": ""}

    _stored_loop(rows, row_path, job, _render_and_observe_both, row0, fit, executor, progress,
                 "combined coverage")
    return _pipeline_result(rows, ("synthetic_lab",), resumed, t_start, store,
                            analyser="vision + acoustics")


def _as_stored(d):
    """``d`` as the store writes it and reads it back (tuples to lists, non-finite to null)."""
    import json

    from beadcol.fitting.sweep import _plain
    return json.loads(json.dumps(_plain(d), sort_keys=True))
