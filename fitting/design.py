"""The simulations of a fit: one task per (run conditions, eps, eps_plate, seed).

A task simulates the column of one recorded run at one parameter point and returns the
run's summary vector (:mod:`beadcol.fitting.summaries`) computed exactly as from the
recording: the video summary from the trajectory sampled 25 times a period, the audio
summary from the simulated flights.  Tasks run through an executor with the
:class:`concurrent.futures.Executor` interface (:func:`beadcol.fitting.executor.make_executor`:
local processes, or a Dask cluster); each finished task is written at once to the store
sweeps use (``CACHE/runs/KEY.json``), so that Ctrl-C (or a crash) loses only the tasks
still running and a rerun starts where the last one stopped.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import time
from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from beadcol.common.errors import InputError, ParameterError

__all__ = ["Conditions", "SimTask", "TaskResult", "simulate_task", "run_tasks", "SimCache"]

#: Samples of the trajectory per drive period (the simulation's time average of the profile).
SAMPLES_PER_PERIOD = 25
#: Bin width of the report's density profile, in bead diameters.
PROFILE_BIN_D = 0.1


@dataclass(frozen=True)
class Conditions:
    """The experimental conditions of a run, as the simulation takes them (SI units)."""

    beads: int
    diameter_m: float
    frequency_hz: float
    amplitude_m: float

    @property
    def gamma(self) -> float:
        from beadcol.common.constants import G_M_S2
        return self.amplitude_m * (2 * math.pi * self.frequency_hz) ** 2 / G_M_S2


@dataclass(frozen=True)
class SimTask:
    """One simulation of a design.

    Attributes
    ----------
    conditions : Conditions
    eps, eps_plate : float
    seed : int
    periods : float
        Periods averaged (after ``transient_periods``).
    transient_periods : float
    kinds : tuple of str
        ``'video'`` and/or ``'audio'``: which summaries to compute (only those).
    edges_mm : tuple
        Inner bin edges of the video summary (mm).
    profile : bool
        Also return the fine density profile (for the report).
    frame_rate_hz : float or None
        Sample the trajectory at the recording's frame rate (default: 25 per period).
    segment_frames : int
        Also cut the sampled frames into segments as long as the recording (this many
        frames) and return each segment's mean and its block-estimated covariance: how
        well a recording of that length estimates its own covariance (see
        :func:`beadcol.fitting.fit._short_record_cov`).
    segment_s : float
        The same for the audio summary: cut the flights into segments as long as the
        recording (s) and return each one's summary and its block-estimated covariance.
    """

    conditions: Conditions
    eps: float
    eps_plate: float
    seed: int
    periods: float
    transient_periods: float
    kinds: tuple
    edges_mm: tuple = ()
    profile: bool = False
    frame_rate_hz: float | None = None
    segment_frames: int = 0
    segment_s: float = 0.0

    def key(self) -> str:
        """A stable hash of the task and of the simulation's code (the cache key)."""
        from beadcol.fitting.executor import simulation_version
        d = asdict(self)
        if not d["segment_s"]:  # (absent from the keys of tasks without audio segments)
            del d["segment_s"]
        d["_v"] = 1
        d["_code"] = simulation_version()
        return hashlib.sha1(json.dumps(d, sort_keys=True, default=float).encode()).hexdigest()


@dataclass
class TaskResult:
    """What one task returns: the summaries it was asked for, with its cost."""

    key: str
    eps: float
    eps_plate: float
    seed: int
    video: list | None = None
    audio: list | None = None
    video_segments: list | None = None
    video_segment_cov: list | None = None
    audio_segments: list | None = None
    audio_segment_cov: list | None = None
    profile_z_mm: list | None = None
    profile_per_mm: list | None = None
    flight_times_periods: list | None = None
    wall_s: float = 0.0
    events: int = 0
    extra: dict = field(default_factory=dict)

    def to_json(self) -> str:
        return json.dumps(asdict(self), allow_nan=True)

    @classmethod
    def from_json(cls, line: str) -> "TaskResult":
        return cls(**json.loads(line))


def simulate_task(task: SimTask) -> TaskResult:
    """Run one task (in a worker process): simulate, then reduce to the summaries."""
    from beadcol.fitting.summaries import (VideoSummaryDef, audio_flight_summaries,
                                           video_frame_summaries)
    from beadcol.sim import Observables, SimParams, simulate
    c = task.conditions
    p = SimParams(beads=c.beads, eps=task.eps, eps_plate=task.eps_plate,
                  frequency_hz=c.frequency_hz, amplitude_m=c.amplitude_m,
                  diameter_m=c.diameter_m)
    t0 = task.transient_periods / c.frequency_hz
    video = "video" in task.kinds
    rate = task.frame_rate_hz or SAMPLES_PER_PERIOD * c.frequency_hz
    obs = Observables(frame_rate_hz=rate if video else None,
                      trajectory_start_s=t0, flight_times="audio" in task.kinds)
    t = time.perf_counter()
    r = simulate(p, periods=task.transient_periods + task.periods,
                 transient_periods=task.transient_periods, seed=task.seed, observables=obs)
    out = TaskResult(key=task.key(), eps=task.eps, eps_plate=task.eps_plate, seed=task.seed,
                     events=int(r.events))
    if video:
        tr = r.trajectory
        z_mm = tr[[f"z{i + 1}_m" for i in range(c.beads)]].to_numpy(float) * 1e3
        s = video_frame_summaries(z_mm, VideoSummaryDef(tuple(task.edges_mm)))
        out.video = s.mean(axis=0).tolist()
        n = int(task.segment_frames)
        if n > 0 and s.shape[0] >= n:
            from beadcol.fitting.summaries import block_covariance
            segs, covs = [], []
            for k in range(s.shape[0] // n):
                try:
                    m, cv, _ = block_covariance(s[k * n:(k + 1) * n])
                except (InputError, ParameterError):
                    break
                segs.append(m.tolist())
                covs.append(cv.tolist())
            out.video_segments, out.video_segment_cov = segs, covs
        if task.profile:
            d_mm = c.diameter_m * 1e3
            dz = PROFILE_BIN_D * d_mm
            from beadcol.common.constants import G_M_S2
            aw = c.amplitude_m * 2 * math.pi * c.frequency_hz
            top = c.beads * d_mm + 8e3 * aw ** 2 / G_M_S2 + 2e3 * c.amplitude_m  # fixed grid
            edges = np.arange(-c.amplitude_m * 1e3, top + dz, dz)
            hist, _ = np.histogram(z_mm.ravel(), bins=edges)
            out.profile_z_mm = (0.5 * (edges[1:] + edges[:-1])).tolist()
            out.profile_per_mm = (hist / z_mm.shape[0] / dz).tolist()
    if "audio" in task.kinds:
        ft = r.flight_times_s if r.flight_times_s is not None else np.zeros(0)
        if ft.size >= 2:
            x = audio_flight_summaries(ft, c.frequency_hz)
            m = x.mean(axis=0)
            out.audio = [float(m[0]), float(math.sqrt(max(m[1] - m[0] ** 2, 0.0)))]
        else:
            out.audio = [float("nan"), float("nan")]
        if task.segment_s > 0 and ft.size >= 2:
            out.audio_segments, out.audio_segment_cov = _audio_segments(
                ft, c.frequency_hz, float(task.segment_s))
        if task.profile:
            out.flight_times_periods = (ft * c.frequency_hz).tolist()
    out.wall_s = time.perf_counter() - t
    return out


def _audio_segments(flight_times_s: np.ndarray, frequency_hz: float, segment_s: float):
    """The audio summary and its block-estimated covariance of each ``segment_s`` long
    stretch of a simulation's flights (as :func:`beadcol.fitting.observed.summarise_flights`
    reduces a recording of that length, without its timing floor: the floor is no part of
    the block estimate whose shortfall the segments measure, and left in, it would cancel
    the recording's own floor where the flights do not scatter at all, a locked state);
    stretches too short for a block estimate end the list."""
    from beadcol.fitting.observed import AUDIO_FLOOR_PERIODS, summarise_flights
    ft = np.asarray(flight_times_s, float)
    t = np.concatenate([[0.0], np.cumsum(ft)])
    segs, covs = [], []
    for k in range(int(t[-1] // segment_s)):
        sel = (t[:-1] >= k * segment_s) & (t[1:] <= (k + 1) * segment_s)
        try:
            sm = summarise_flights(ft[sel], frequency_hz)
        except (InputError, ParameterError):
            break
        segs.append(sm.value.tolist())
        covs.append((sm.cov - np.eye(2) * AUDIO_FLOOR_PERIODS ** 2).tolist())
    return segs, covs


class SimCache:
    """Finished tasks in the store sweeps use: ``folder/runs/KEY.json``, one file each,
    written atomically (:func:`beadcol.fitting.sweep.store_write`).

    ``folder=None`` keeps them in memory only.  A ``folder/simulations.jsonl`` (one JSON
    line per task, the format of earlier versions of the fit) is read too, so that such a
    cache keeps being reused.
    """

    def __init__(self, folder: str | os.PathLike | None):
        self.folder = None if folder is None else Path(folder)
        self.path = None if folder is None else self.folder / "runs"
        self._mem: dict[str, TaskResult] = {}
        legacy = None if folder is None else self.folder / "simulations.jsonl"
        if legacy is not None and legacy.is_file():
            for line in legacy.read_text().splitlines():
                try:
                    r = TaskResult.from_json(line)
                except (ValueError, TypeError):
                    continue  # a line cut short by a crash
                self._mem[r.key] = r

    def get(self, key: str) -> TaskResult | None:
        r = self._mem.get(key)
        if r is None and self.path is not None:
            from beadcol.fitting.sweep import store_read
            d = store_read(self.path / f"{key}.json")
            if d is not None:
                try:
                    r = TaskResult(**_nan_lists(d))
                except TypeError:
                    return None
                self._mem[key] = r
        return r

    def put(self, r: TaskResult) -> None:
        self._mem[r.key] = r
        if self.path is not None:
            from beadcol.fitting.sweep import store_write
            self.path.mkdir(parents=True, exist_ok=True)
            store_write(asdict(r), self.path / f"{r.key}.json")


def _nan_lists(d: dict) -> dict:
    """A stored TaskResult's nulls back to NaN (the store writes non-finite numbers as null)."""
    def fix(v):
        if isinstance(v, list):
            return [fix(x) for x in v]
        return float("nan") if v is None else v
    return {k: (fix(v) if isinstance(v, list) else v) for k, v in d.items()}


def run_tasks(tasks: list[SimTask], executor=None, *, cache: SimCache | None = None,
              progress: bool = False, desc: str = "simulations") -> list[TaskResult]:
    """Run ``tasks`` (those not in ``cache``) and return their results in task order.

    Parameters
    ----------
    tasks : list of SimTask
    executor : concurrent.futures.Executor or None
        ``None``: run in this process.
    cache : SimCache, optional
        Results are taken from it and every finished task is put in it at once.
    progress : bool
        A tqdm bar.

    Raises
    ------
    KeyboardInterrupt
        After cancelling what has not started; finished tasks are in the cache.
    """
    cache = cache if cache is not None else SimCache(None)
    keys = [t.key() for t in tasks]
    todo = [(k, t) for k, t in zip(keys, tasks) if cache.get(k) is None]
    seen = set()
    todo = [(k, t) for k, t in todo if not (k in seen or seen.add(k))]
    bar = None
    if progress and todo:
        from tqdm import tqdm
        bar = tqdm(total=len(todo), unit="sim", desc=desc, leave=False)
    try:
        if executor is None:
            for k, t in todo:
                cache.put(simulate_task(t))
                if bar is not None:
                    bar.update(1)
        else:
            pending = {executor.submit(simulate_task, t) for _, t in todo}
            try:
                while pending:
                    done, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for f in done:
                        cache.put(f.result())
                        if bar is not None:
                            bar.update(1)
            except BaseException:
                for f in pending:
                    f.cancel()
                raise
    finally:
        if bar is not None:
            bar.close()
    return [cache.get(k) for k in keys]
