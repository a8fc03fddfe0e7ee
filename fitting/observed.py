"""A run folder -> its measured summaries with their block-estimated covariance.

This module is the fit's only caller of :mod:`beadcol.vision` and :mod:`beadcol.acoustics`
(:func:`_analyse_video`, :func:`_analyse_audio`).  Each recording a run has is analysed
(or an earlier analysis is reused: same recording bytes, same ``experiment.toml``, same
analyser version), then reduced to its summary vector (:mod:`beadcol.fitting.summaries`):

* video -> per-frame bead heights (a bead vision did not find drawn from its fill-in) ->
  ``h_cm_mm`` and the bead counts in height bins;
  covariance from block means of the per-frame values, plus the calibration's share (the
  heights' zero and scale errors move every frame together: a rank-one term, the change
  of the summaries when all heights shift by the calibration error);
* audio -> flight times ``T_fl`` -> their mean and spread in drive periods; covariance
  from block means of the flight sequence, with a floor for the timing resolution.

A recording whose analysis fails or whose result cannot be used is left out with the
reason (:attr:`ObservedRun.skipped`); it never stops the other recordings.
"""
from __future__ import annotations

import functools
import hashlib
import json
import logging
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from beadcol.common.errors import InputError
from beadcol.common.runfolder import Experiment, read_experiment
from beadcol.fitting.design import Conditions
from beadcol.fitting.summaries import (MAX_VIDEO_BINS, MIN_BLOCKS, AudioSummaryDef,
                                       VideoSummaryDef, audio_flight_summaries,
                                       block_covariance, integrated_time,
                                       video_bins, video_frame_summaries)

__all__ = ["ObservedSummary", "ObservedRun", "observe_run", "summarise_video_heights",
           "summarise_flights", "thin_edges", "analysis_version"]

log = logging.getLogger(__name__)


@functools.lru_cache(maxsize=2)
def analysis_version(kind: str) -> str:
    """beadcol's version and a hash of the sources a recording's summary depends on: the
    analyser (:mod:`beadcol.vision` for ``'video'``, :mod:`beadcol.acoustics` for
    ``'audio'``), :mod:`beadcol.common`, and the reduction to summaries (this module and
    :mod:`beadcol.fitting.summaries`).  Part of the key under which an analysed recording
    is reused, so that a changed analyser analyses again."""
    from beadcol import __version__
    import beadcol.common as common
    from beadcol.fitting import summaries
    from beadcol.fitting.executor import source_hash
    if kind == "video":
        import beadcol.vision as analyser
    elif kind == "audio":
        import beadcol.acoustics as analyser
    else:
        raise ValueError(f"kind: expected 'video' or 'audio', got {kind!r}")
    return f"{__version__}+{source_hash(analyser, common, summaries, sys.modules[__name__])}"


#: Fewest usable frames (every bead found or filled in) that a video needs; fewest flights
#: for a trace.
MIN_VIDEO_FRAMES = 4 * MIN_BLOCKS
MIN_FLIGHTS = 4 * MIN_BLOCKS
#: Largest fraction of a video's bead positions that vision filled in (beads it did not find
#: in frames where it found others) for the video to be used.  Below it, each frame with a
#: bead missing enters the summaries with the missing heights drawn from vision's fill-in
#: (:attr:`beadcol.vision.VideoResult.filled_heights_mm`), so that frames are not dropped
#: for where their beads are: leaving them out biases the profile wherever light hides a
#: stretch of the column or the top bead leaves the view.
MAX_FILLED_FRACTION = 0.2
#: Timing floor of the audio summaries (drive periods, standard deviation).
AUDIO_FLOOR_PERIODS = 1e-3


@dataclass
class ObservedSummary:
    """One recording's summary vector, as the fit uses it.

    Attributes
    ----------
    kind : {'video', 'audio'}
    labels : list of str
        Names of the components, with units.
    value : ndarray, shape (K,)
    cov : ndarray, shape (K, K)
        Sigma_obs: block estimate of the time average's covariance (+ calibration for video).
    n_blocks, block_samples : int
        The block estimate's blocks and their length (frames or flights).
    edges_mm : tuple
        Inner bin edges of the video summary (mm).
    details : dict
        What the report shows: the analyser's density profile (``z_mm``,
        ``density_per_mm``, ``density_err_per_mm``), ``h_cm_mm``, ``h_cm_err_mm``, or the
        flight times (``t_fl_periods``); ``reused`` when an earlier analysis was reused.
    """

    kind: str
    labels: list
    value: np.ndarray
    cov: np.ndarray
    n_blocks: int
    block_samples: int
    edges_mm: tuple = ()
    details: dict = field(default_factory=dict, repr=False)

    @property
    def err(self) -> np.ndarray:
        return np.sqrt(np.diag(self.cov))


@dataclass
class ObservedRun:
    """A run folder's conditions and usable summaries.

    Attributes
    ----------
    folder : Path
    name : str
    experiment : Experiment
    conditions : Conditions
    summaries : list of ObservedSummary
    skipped : list of (kind, reason)
        Recordings left out, with why.
    """

    folder: Path
    name: str
    experiment: Experiment
    conditions: Conditions
    summaries: list
    skipped: list

    @property
    def material(self) -> str | None:
        m = self.experiment.material
        return None if m is None else m.strip().lower()

    @property
    def kinds(self) -> tuple:
        return tuple(s.kind for s in self.summaries)

    def summary(self, kind: str) -> ObservedSummary | None:
        return next((s for s in self.summaries if s.kind == kind), None)


# ----------------------------------------------------------------- reductions (no I/O)
def summarise_video_heights(heights_mm: np.ndarray, *, cal_err_mm: float = 0.0,
                            max_bins: int = MAX_VIDEO_BINS,
                            edges_mm: tuple | None = None) -> ObservedSummary:
    """Reduce per-frame bead heights to the video summary with its covariance.

    Parameters
    ----------
    heights_mm : ndarray, shape (T, N)
        Bead heights per frame (mm above the plate's mean surface); rows with a NaN
        (frames without every bead) are left out.
    cal_err_mm : float
        Calibration error of the heights (mm), shared by all frames.
    max_bins : int
        At most this many bins (fewer when the recording has few independent blocks).
    edges_mm : tuple, optional
        Use these inner bin edges instead of the recording's quantiles (thinned by
        :func:`thin_edges` when the recording has too few blocks for that many bins; the
        given edges are then in ``details['edges_given_mm']``).

    Raises
    ------
    InputError
        Fewer than :data:`MIN_VIDEO_FRAMES` usable frames.
    """
    z = np.asarray(heights_mm, float)
    ok = np.all(np.isfinite(z), axis=1)
    n_ok = int(ok.sum())
    if n_ok < MIN_VIDEO_FRAMES:
        raise InputError(f"{n_ok} frames with every bead's height; need >= {MIN_VIDEO_FRAMES}")
    zo = z[ok]
    # The summary may have no more components than its block estimate can support: the
    # inverse of a K x K covariance estimated from n blocks is biased by (n - 1)/(n - K - 2)
    # and unbounded for K >= n - 2 (Hartlap et al. 2007).  Measured on 100 simulated
    # 300-frame recordings at eps = 0.94 (8-10 blocks): with 6 components chi2 against the
    # recording's own covariance averaged 31.7 (max 352) for 6 degrees of freedom; with 2
    # (the rule below) 3.4 for 2.  Given edges are thinned to the same rule.
    tau = integrated_time(zo.mean(axis=1))
    block = int(min(max(5, math.ceil(4 * tau)), n_ok // MIN_BLOCKS))
    n_bins = int(max(1, min(max_bins, (n_ok // block) // 4)))
    given = None
    if edges_mm is None:
        edges_mm = video_bins(zo, n_bins)
    elif len(edges_mm) + 1 > n_bins:
        given = tuple(edges_mm)
        edges_mm = thin_edges(given, n_bins)
    sdef = VideoSummaryDef(tuple(edges_mm))
    per = video_frame_summaries(zo, sdef)
    value, cov, nb = block_covariance(per)
    if cal_err_mm and cal_err_mm > 0:
        up = video_frame_summaries(zo + cal_err_mm, sdef).mean(axis=0)
        dn = video_frame_summaries(zo - cal_err_mm, sdef).mean(axis=0)
        J = 0.5 * (up - dn)
        cov = cov + np.outer(J, J)
    return ObservedSummary(kind="video", labels=sdef.labels, value=value, cov=cov,
                           n_blocks=nb, block_samples=n_ok // nb, edges_mm=sdef.edges_mm,
                           details={"frames_used": n_ok,
                                    **({"edges_given_mm": list(given)} if given else {})})


def thin_edges(edges_mm: tuple, n_bins: int) -> tuple:
    """Keep ``n_bins - 1`` of the inner edges ``edges_mm``, merging neighbouring bins.

    The kept edges are the ones nearest equal shares of the given bins (for equal-share
    edges, nearest the quantiles of the coarser binning), so recordings thinned to the same
    count share their edges.
    """
    e = tuple(float(x) for x in edges_mm)
    m = len(e) + 1
    if n_bins >= m:
        return e
    if n_bins <= 1:
        return ()
    return tuple(e[int(round(k * m / n_bins)) - 1] for k in range(1, n_bins))


def summarise_flights(flight_times_s: np.ndarray, frequency_hz: float) -> ObservedSummary:
    """Reduce a flight-time sequence to the audio summary with its covariance.

    Raises
    ------
    InputError
        Fewer than :data:`MIN_FLIGHTS` flights.
    """
    x = audio_flight_summaries(flight_times_s, frequency_hz)
    if x.shape[0] < MIN_FLIGHTS:
        raise InputError(f"{x.shape[0]} flights; need >= {MIN_FLIGHTS}")
    value, cov, nb = block_covariance(x, reduce="audio")
    cov = cov + np.eye(2) * AUDIO_FLOOR_PERIODS ** 2
    return ObservedSummary(kind="audio", labels=list(AudioSummaryDef().labels), value=value,
                           cov=cov, n_blocks=nb, block_samples=x.shape[0] // nb,
                           details={"t_fl_periods": (x[:, 0]).tolist()})


# ----------------------------------------------------------------- the analysers (I/O)
def _fingerprint(path: Path) -> str:
    h = hashlib.sha256()
    files = sorted(path.glob("*.png")) if path.is_dir() else [path]
    for f in files:
        h.update(f.name.encode())
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()


def _reuse_key(exp: Experiment, kind: str, recording: Path) -> str:
    h = hashlib.sha256()
    h.update((exp.folder / "experiment.toml").read_bytes())
    h.update(f"{kind}|{analysis_version(kind)}|{_fingerprint(recording)}".encode())
    return h.hexdigest()[:32]


def _analyse_video(exp: Experiment, progress: bool) -> tuple[np.ndarray, dict]:
    """vision -> (heights (T, N) mm, missing beads drawn from vision's fill-in, NaN rows for
    frames not used; details)."""
    from beadcol.vision import analyse_run
    res = analyse_run(exp, out_dir=None, progress=progress, overlay=False)
    h = res.to_frame()
    if h is None or len(h) == 0:
        raise InputError("the video analysis gave no per-frame heights")
    cols = [f"z{i + 1}_mm" for i in range(exp.beads)]
    if res.filled_heights_mm is not None:  # missing beads drawn from vision's fill-in
        z = np.array(res.filled_heights_mm, float, copy=True)
    else:  # the fast path: the complete frames only
        z = np.array(h[cols].to_numpy(float), copy=True)
        if "status" in h:
            z[(h["status"] != "ok").to_numpy()] = np.nan
    det = {"fps": float(res.fps) if res.fps else None, "h_cm_mm": float(res.h_cm_mm), "h_cm_err_mm": float(res.h_cm_err_mm),
           "h_cm_cal_err_mm": float(res.h_cm_cal_err_mm),
           "beads_detected_fraction": float(res.beads_detected_fraction),
           "imputed_fraction": float(res.imputed_fraction or 0.0),
           "frames": int(res.frames), "z_mm": np.asarray(res.z_mm, float).tolist(),
           "density_per_mm": np.asarray(res.density_per_mm, float).tolist(),
           "density_err_per_mm": np.asarray(res.density_err_per_mm, float).tolist(),
           "warnings": list(res.warnings)}
    return z, det


def _analyse_audio(exp: Experiment, progress: bool) -> tuple[np.ndarray, dict]:
    """acoustics -> (flight times (s), details).  One trace takes well under a second: no bar."""
    from threadpoolctl import threadpool_limits

    from beadcol.acoustics import analyse_run
    # BLAS on one thread, as ``beadcol audio`` runs it: the analysis' matrices are a few
    # dozen rows, and two BLAS threads on them made one trace about 3x slower
    with threadpool_limits(1):
        res = analyse_run(exp.folder)
    det = {"branches_s": np.asarray(res.branches_s, float).tolist(), "period": res.period,
           "impacts": int(len(res.flight_times_s) + 1)}
    return np.asarray(res.flight_times_s, float), det


def _cached(cache_dir: Path | None, key: str):
    if cache_dir is None:
        return None
    f = cache_dir / "analysis" / f"{key}.npz"
    if not f.is_file():
        return None
    try:
        with np.load(f, allow_pickle=False) as d:
            return d["data"], json.loads(str(d["details"]))
    except (OSError, ValueError, KeyError):
        return None


def _store(cache_dir: Path | None, key: str, data: np.ndarray, details: dict) -> None:
    if cache_dir is None:
        return
    from beadcol.common.tables import atomic_path, jsonable
    f = cache_dir / "analysis" / f"{key}.npz"
    f.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(f) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, data=data, details=np.array(json.dumps(jsonable(details))))


def observe_run(folder: str | Path, *, cache_dir: str | Path | None = None,
                kinds: tuple = ("video", "audio"), progress: bool = False,
                edges_mm: tuple | None = None) -> ObservedRun:
    """Analyse (or reuse the analysis of) a run folder's recordings; reduce to summaries.

    Parameters
    ----------
    folder : path
        The run folder (``experiment.toml`` + ``video.*``/``frames/`` and/or ``mic.*``).
    cache_dir : path, optional
        Where analyses are kept for reuse (``analysis/KEY.npz``; never the run folder).
    kinds : tuple
        Which recordings to use, of ``'video'``, ``'audio'``.
    progress : bool
    edges_mm : tuple, optional
        Inner bin edges of the video summary (mm) instead of the recording's own quantiles,
        thinned as :func:`summarise_video_heights` thins them: recordings of the same
        conditions given the same edges share a design's simulations
        (:func:`beadcol.fitting.calibration.pipeline_coverage`).

    Raises
    ------
    InputError
        No ``experiment.toml`` (or a bad one), or no recording at all.
    """
    exp = read_experiment(folder)
    recs = {"video": exp.video_path or exp.frames_dir, "audio": exp.mic_path}
    if not any(recs[k] is not None for k in kinds):
        raise InputError(f"{exp.folder}: no recording to fit (expected video.avi, video.mp4, "
                         "frames/*.png or mic.wav, mic.csv beside experiment.toml)")
    cond = Conditions(beads=exp.beads, diameter_m=exp.bead_diameter_mm * 1e-3,
                      frequency_hz=exp.frequency_hz, amplitude_m=exp.amplitude_mm * 1e-3)
    cache = Path(cache_dir) if cache_dir is not None else None
    summaries, skipped = [], []
    for kind in kinds:
        rec = recs[kind]
        if rec is None:
            continue
        key = _reuse_key(exp, kind, Path(rec))
        got = _cached(cache, key)
        reused = got is not None
        try:
            if got is None:
                got = (_analyse_video if kind == "video" else _analyse_audio)(exp, progress)
                _store(cache, key, *got)
            data, det = got
            if kind == "video":
                filled = det.get("imputed_fraction") or 0.0
                if filled > MAX_FILLED_FRACTION:
                    frac = det.get("beads_detected_fraction", 1.0)
                    raise InputError(
                        f"{100 * filled:.0f} % of the bead positions filled in (every bead "
                        f"found in {100 * frac:.0f} % of the frames); at most "
                        f"{100 * MAX_FILLED_FRACTION:.0f} % can be fitted")
                s = summarise_video_heights(data, cal_err_mm=det.get("h_cm_cal_err_mm", 0.0),
                                            edges_mm=edges_mm)
            else:
                s = summarise_flights(data, exp.frequency_hz)
        except InputError as exc:
            reason = str(exc) if str(rec) in str(exc) else f"{rec}: {exc}"
            log.warning("left out of the fit: %s", reason)
            skipped.append((kind, reason))
            continue
        s.details.update(det, reused=reused, recording=str(rec))
        summaries.append(s)
    return ObservedRun(folder=exp.folder, name=exp.folder.resolve().name, experiment=exp,
                       conditions=cond, summaries=summaries, skipped=skipped)
