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

from beadcol.common.runfolder import Experiment
from beadcol.fitting.design import Conditions
from beadcol.fitting.observed import ObservedRun, summarise_video_heights

__all__ = ["simulated_video_run", "coverage", "CoverageResult"]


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

    def summary(self) -> str:
        n = self.truth.size
        return (f"{n} recordings: 68 % interval covers {100 * self.cover68:.1f} % "
                f"(+- {100 * np.sqrt(0.68 * 0.32 / n):.1f}), 95 % covers "
                f"{100 * self.cover95:.1f} % (+- {100 * np.sqrt(0.95 * 0.05 / n):.1f}); "
                f"SBC ranks KS p = {self.rank_ks_p:.3g}, histogram {self.rank_hist.tolist()}; "
                f"bias {self.bias:+.4f}, rmse {self.rmse:.4f}, median error bar "
                f"{float(np.median(self.eps_err)):.4f}")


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

    from scipy.stats import kstest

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
        g = res.grid
        cdf = np.cumsum(g["posterior"].to_numpy()) * (g["eps"].iloc[1] - g["eps"].iloc[0])
        rank = float(np.interp(truths[i], g["eps"], cdf / cdf[-1]))
        rows.append((res.eps, res.eps_err, *res.eps_interval_68, *res.eps_interval_95, rank))
    a = np.array(rows)
    eps, err, lo68, hi68, lo95, hi95, rank = a.T
    c68 = float(np.mean((truths >= lo68) & (truths <= hi68)))
    c95 = float(np.mean((truths >= lo95) & (truths <= hi95)))
    return CoverageResult(truth=truths, eps=eps, eps_err=err, lo68=lo68, hi68=hi68, lo95=lo95,
                          hi95=hi95, rank=rank, cover68=c68, cover95=c95,
                          rank_ks_p=float(kstest(rank, "uniform").pvalue),
                          rank_hist=np.histogram(rank, bins=10, range=(0, 1))[0],
                          bias=float(np.mean(eps - truths)),
                          rmse=float(np.sqrt(np.mean((eps - truths) ** 2))))
