"""One microphone trace to block-plate impacts, flight times ``T_fl`` and branches.

The stages, each a module with a typed result:

1. :mod:`.condition` -- the detection band, learned from the trace;
2. :mod:`.detect` -- clicks by their energy above the trace's own noise floor;
3. :mod:`.classify` -- coarse onsets, spectral centroids of the power each click adds,
   the room's echoes, plate vs bead-bead; where the classes split, the detector once more
   in the plate's band (:data:`_PLATE_BAND_X`), for landings that share a bead-bead
   click's detection (:func:`.classify.later_clicks`), and the echoes again, each of a
   source of its own class (:meth:`.classify.Echoes.of_like_class`);
4. impacts -- plate clicks grouped by the project's one chatter rule
   (:func:`beadcol.common.impacts.group_impacts`, gap ``0.1 / f``: the rule the
   simulation uses), so measured and simulated ``T_fl`` mean the same thing; then
   :func:`.locked.locked_search` for faint landings where the drive says they are due
   (their energy, then the landings' whitened matched filter), whose matched filter
   also places the faint impacts' coarse onsets;
5. :mod:`.timing` -- sub-sample impact times from the impacts' common waveform (in a
   phase-locked state, an impact off every branch's phase that rings unlike the
   landings is dropped as a mid-flight click; a faint impact ringing far unlike the
   others amid a burst's raised energy is dropped as the burst's, :func:`_burst_unlike`);
6. :mod:`.drive` -- the stated drive checked against the trace, drive phases.

:func:`analyse_trace` runs them; ``on_stage(name, seconds)``, when given, is called
after each stage with its wall time (the bench's timing hook), and the result keeps
the same figures in :attr:`FlightTimeResult.timings_s`.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd

from beadcol.acoustics.classify import (Classification, ClickFeatures, Echoes, assign_clicks,
                                        classify_clicks, click_features, find_echoes, later_clicks)
from beadcol.acoustics.condition import Band, butterworth_sos, learn_band
from beadcol.acoustics._matched import matched_filter
from beadcol.acoustics.detect import Events, detect_events
from beadcol.acoustics.locked import LockedSearch, locked_search
from beadcol.acoustics.drive import check_drive, fit_drive_channel, fit_inelastic_phase, fit_line
from beadcol.acoustics.timing import time_impacts
from beadcol.acoustics.traces import TraceReader, open_trace
from beadcol.common.errors import InputError, ParameterError, check_finite
from beadcol.common.impacts import ImpactGrouping, detect_period, find_branches, flight_times, group_impacts
from beadcol.common.runfolder import read_experiment

log = logging.getLogger(__name__)

_ONSET_HALF_S = 1e-3
"""An impact's coarse onset moves to the landings' matched filter's peak within this
(s) of it, where that peak exceeds ``_ONSET_MIN_Z`` (its noise spread 1) and the
click's peak SNR is below ``_ONSET_MAX_SNR_DB`` (a louder click's change point holds;
the matched filter of a trace whose loudest clicks are not landings would move it)."""
_ONSET_MIN_Z = 5.0
_ONSET_STRAY_S = 0.1e-3
"""A faint impact farther than this (s) from its due time has strayed (a ringing cycle at
the landings' 3-4 kHz is 0.25-0.3 ms)."""
_ONSET_DUE_HALF_S = 0.3e-3
"""In a phase-locked state a faint impact within the chatter gap of the time its branch
was due takes the matched filter's peak within this (s) of that time as its onset, where
the peak exceeds ``_ONSET_MIN_Z`` (the drive knows the landing's time better than the
faint click's change point; 10 dB, 3 draws of 3 s per periodic case: missed/false
115/67 -> 110/63 first model, 414/48 -> 388/23 lab)."""
_BRANCH_WIDTH_S = 1e-3
"""A click within this (s) of a branch's phase is on the branch
(:meth:`.locked.LockedSearch.branch_distance_s`)."""
_ONSET_MAX_SNR_DB = 15.0
_PLATE_BAND_X = 1.6
"""The plate's band, searched again where the classes split: its class's centroid times
and over this, below the split."""
_PLATE_BAND_SAME_S = 0.3e-3
"""A click the plate's band finds within this (s) of a click found already is that click."""
_UNLIKE_MAD_X = 6.0
_UNLIKE_MAX_RHO = 0.8
_UNLIKE_MAX_SNR_DB = 20.0
_BURST_HALF_S = 30e-3
_BURST_X = 2.5
"""A faint impact (peak SNR under ``_UNLIKE_MAX_SNR_DB``) whose correlation with the
impacts' template lies ``_UNLIKE_MAD_X`` robust spreads (1.4826 MAD) below the impacts'
median and under ``_UNLIKE_MAX_RHO`` (a landing's ringing is like the others' even in a
burst), inside a burst -- the median energy of the ``_BURST_HALF_S`` either side over
``_BURST_X`` times its median about all the impacts (the column's own ringing) -- is the
burst's, not a landing (:func:`_burst_unlike`)."""
_SLIP_S = 0.2e-3
"""An impact timed farther than this (s) from its branch's phase, whose coarse onset was
on it, slipped by ringing cycles in the timing stage (:func:`_unslip`)."""
__all__ = ["FlightTimeResult", "analyse_trace", "analyse_run", "bifurcation_diagram",
           "PHASE_METHODS", "STAGES"]

PHASE_METHODS = ("auto", "reference", "inelastic-fit", "none")
STAGES = ("read", "condition", "detect", "classify", "timing", "drive")
"""Stage names passed to ``on_stage`` (and keys of ``timings_s``)."""

IMPACT_COLUMNS = {
    "t_s": "impact time: the collision instant of its first plate click (s from the first sample)",
    "phase_rad": "drive phase at the impact, in [0, 2 pi); plate at A sin(phase) (NaN if unknown)",
    "amplitude": "peak of its first click in the detection band (trace unit)",
    "snr_db": "20 log10(amplitude / band-passed noise RMS)",
    "clicks": "number of clicks (plate and bead-bead) chained to it",
    "clipped": "its first click reached the trace's rails (two samples or more at its extreme)",
    "correlation": "normalised correlation of its waveform with its template",
}


def _block_sem(x: np.ndarray) -> float:
    """Standard error of the mean of a time-correlated series by batch means:
    ``std(block means) / sqrt(10)`` over 10 contiguous blocks."""
    blocks, x = 10, np.asarray(x, float)
    if x.size < 2 * blocks:
        return float(np.std(x, ddof=1) / math.sqrt(x.size)) if x.size > 1 else float("nan")
    m = x.size // blocks
    means = x[: m * blocks].reshape(blocks, m).mean(axis=1)
    return float(np.std(means, ddof=1) / math.sqrt(blocks))


@dataclass
class FlightTimeResult:
    """Everything the microphone analysis of one run yields.

    Attributes
    ----------
    impacts : DataFrame
        One row per block-plate impact, columns :data:`IMPACT_COLUMNS`.
    clicks : DataFrame
        Every detected click: ``t_s`` (coarse onset), ``kind`` (``plate``, ``bead`` or ``echo``),
        ``amplitude``, ``snr_db``, ``centroid_hz``, ``impact`` (index of the impact
        whose chain holds it, -1 if none).
    flight_times_s : ndarray, shape (K-1,)
        ``T_fl`` between successive impacts (s).
    branches_s : ndarray
        Distinct values ``T_fl`` cycles through (s), :func:`common.impacts.find_branches`.
    period : int or None
        Period of the ``T_fl`` series (:func:`common.impacts.detect_period`).
    sample_rate_hz, duration_s, noise_rms : float
    frequency_hz, gamma : float or None
    gap_s, branch_tol_s : float
    phase_source : str
        ``reference``, ``inelastic-fit`` or ``none``.
    phase_offset_rad : float or None
        Drive phase at the first sample.
    phase_fit_rms_s : float or None
        RMS landing-prediction error of the inelastic fit (s).
    band_hz : (float, float or None)
        The detection band learned.
    unit, source : str
    timings_s : dict
        Wall time of each stage (s), keys :data:`STAGES`.
    warnings : list of str
        What the analysis doubts (e.g. flights longer than the stated drive allows).
    params : dict
        The settings used.
    """

    impacts: pd.DataFrame
    clicks: pd.DataFrame
    flight_times_s: np.ndarray
    branches_s: np.ndarray
    period: int | None
    sample_rate_hz: float
    duration_s: float
    noise_rms: float
    frequency_hz: float | None
    gamma: float | None
    gap_s: float
    branch_tol_s: float
    phase_source: str
    phase_offset_rad: float | None = None
    phase_fit_rms_s: float | None = None
    band_hz: tuple = (float("nan"), None)
    unit: str = ""
    source: str = ""
    timings_s: dict = field(default_factory=dict, repr=False)
    params: dict = field(default_factory=dict, repr=False)
    warnings: list = field(default_factory=list)

    @property
    def n_impacts(self) -> int:
        return int(len(self.impacts))

    @property
    def impact_times_s(self) -> np.ndarray:
        """Impact times (s from the first sample), shape (K,)."""
        return self.impacts["t_s"].to_numpy()

    @property
    def flight_time_mean_s(self) -> float:
        t = self.flight_times_s
        return float(np.mean(t)) if t.size else float("nan")

    @property
    def flight_time_std_s(self) -> float:
        t = self.flight_times_s
        return float(np.std(t, ddof=1)) if t.size > 1 else float("nan")

    @property
    def flight_time_mean_err_s(self) -> float:
        """Standard error of :attr:`flight_time_mean_s` by batch means over 10
        contiguous blocks (flights are correlated in time)."""
        return _block_sem(self.flight_times_s)

    def branch_table(self) -> pd.DataFrame:
        """Per branch: ``branch_s``, ``count``, ``std_s`` and ``mean_err_s`` (batch means
        of that branch's flights in time order), the flights assigned to the nearest
        branch."""
        t, b = self.flight_times_s, np.asarray(self.branches_s)
        rows = []
        if t.size and b.size:
            own = np.argmin(np.abs(t[:, None] - b[None, :]), axis=1)
            for i, v in enumerate(b):
                x = t[own == i]
                rows.append((float(v), int(x.size), float(np.std(x, ddof=1)) if x.size > 1
                             else float("nan"), _block_sem(x)))
        return pd.DataFrame(rows, columns=["branch_s", "count", "std_s", "mean_err_s"])

    def __repr__(self):
        return (f"FlightTimeResult({self.n_impacts} impacts, {len(self.clicks)} clicks, "
                f"T_fl mean {self.flight_time_mean_s * 1e3:.3f} ms, "
                f"branches {np.round(self.branches_s * 1e3, 3).tolist()} ms)")

    def summary(self) -> str:
        hi = self.band_hz[1]
        lines = [
            "[trace]",
            f"  source           {self.source}",
            f"  sample_rate_hz   {self.sample_rate_hz:g}",
            f"  duration_s       {self.duration_s:.4f}",
            f"  noise_rms        {self.noise_rms:.4g} {self.unit}",
            f"  band_hz          {self.band_hz[0]:.0f}-{'%.0f' % hi if hi else 'fs/2'}",
            "[impacts]",
            f"  clicks           {len(self.clicks)}",
            f"  impacts          {self.n_impacts}",
            f"  gap_s            {self.gap_s:.6g}",
            f"  phase_source     {self.phase_source}",
        ]
        if self.phase_offset_rad is not None:
            lines.append(f"  phase_offset_rad {self.phase_offset_rad:.4f}")
        lines += [
            "[flight times]",
            f"  gamma            {self.gamma:.4f}" if self.gamma is not None else "  gamma            -",
            f"  T_fl mean (s)    {self.flight_time_mean_s:.6f} +- {self.flight_time_mean_err_s:.2g}",
            f"  T_fl std (s)     {self.flight_time_std_s:.6f}",
            f"  period           {self.period if self.period is not None else '-'}",
            f"  branches_s       {[round(float(b), 6) for b in self.branches_s]}",
        ]
        lines += [f"  warning          {w}" for w in self.warnings]
        return "\n".join(lines)

    def to_frame(self) -> pd.DataFrame:
        """The impacts with their following flight time (``t_fl_s``, NaN for the last)."""
        df = self.impacts.copy()
        t = np.full(len(df), np.nan)
        t[: self.flight_times_s.size] = self.flight_times_s
        df["t_fl_s"] = t
        return df

    def to_dict(self) -> dict:
        """The ``--json`` object (units in the keys)."""
        return {
            "source": self.source, "sample_rate_hz": self.sample_rate_hz,
            "duration_s": self.duration_s, "unit": self.unit, "noise_rms": self.noise_rms,
            "clicks": int(len(self.clicks)), "impacts": self.n_impacts,
            "frequency_hz": self.frequency_hz, "gamma": self.gamma, "gap_s": self.gap_s,
            "flight_time_mean_s": self.flight_time_mean_s,
            "flight_time_mean_err_s": self.flight_time_mean_err_s,
            "flight_time_std_s": self.flight_time_std_s,
            "flight_times_s": self.flight_times_s, "branches_s": self.branches_s,
            "branch_tol_s": self.branch_tol_s, "period": self.period,
            "phase_source": self.phase_source, "phase_offset_rad": self.phase_offset_rad,
            "phase_fit_rms_s": self.phase_fit_rms_s, "impact_times_s": self.impact_times_s,
            "impact_phases_rad": self.impacts["phase_rad"].to_numpy(),
            "band_low_hz": self.band_hz[0], "band_high_hz": self.band_hz[1],
            "timings_s": dict(self.timings_s), "warnings": list(self.warnings),
        }


def _chain_openers(t_s: np.ndarray, live: np.ndarray, gap_s: float) -> np.ndarray:
    """Per click (in the given order, times ``t_s``): does it open a chain -- is it
    live and at least ``gap_s`` after the previous live click?"""
    out = np.zeros(t_s.size, bool)
    idx = np.flatnonzero(live)
    idx = idx[np.argsort(t_s[idx], kind="stable")]
    if idx.size:
        out[idx] = np.concatenate([[True], np.diff(t_s[idx]) >= gap_s])
    return out


def _clipped(x: np.ndarray, onsets: np.ndarray, n: int) -> np.ndarray:
    """Whether the ``n`` samples from each onset hold two or more at the trace's
    largest or smallest value (its rails, when a recorder clipped)."""
    if not onsets.size:
        return np.zeros(0, bool)
    hi, lo = float(x.max()), float(x.min())
    rails = np.count_nonzero(x >= hi) + np.count_nonzero(x <= lo)
    if rails < 4:  # (a trace whose extremes are single samples never clipped)
        return np.zeros(onsets.size, bool)
    idx = np.clip(onsets[:, None] + np.arange(n), 0, x.size - 1)
    w = x[idx]
    return (np.count_nonzero(w >= hi, axis=1) + np.count_nonzero(w <= lo, axis=1)) >= 2


def _unslip(t_s: np.ndarray, coarse_s: np.ndarray, search) -> tuple[np.ndarray, int, int]:
    """Impact times with the timing stage's ringing-cycle slips undone, in a phase-locked
    state.  An impact timed farther than :data:`_SLIP_S` from its branch's phase (the
    branch's impacts' time less the instant the branch was due, a line in time:
    :func:`_drift_line`) has slipped (the faint click's correlation peaked on another
    cycle of its ringing): where its coarse onset lay within half that of the branch's
    coarse phase (the same line through the coarse onsets), it takes its coarse onset
    plus the branch's median move from coarse to timed; else (the coarse onset strayed
    too) the branch's phase at its cycle.  Returns the times and how many
    impacts took each of the two (the state's landings assumed to keep their phase within
    :data:`_SLIP_S`)."""
    t = np.asarray(t_s, float).copy()
    n_coarse = n_phase = 0
    if search.cycle_periods is None or not search.branch_phases_s or t.size < 3:
        return t, n_coarse, n_phase
    due = search.due_time_s(t)
    member = np.argmin(np.array([_phase_dist(t, c, search.cycle_s)
                                 for c in search.branch_phases_s]), axis=0)
    for b in range(len(search.branch_phases_s)):
        on = member == b
        if on.sum() < 3:
            continue
        dev, dev_c = t[on] - due[on], coarse_s[on] - due[on]
        ref, ref_c = _drift_line(t[on], dev), _drift_line(t[on], dev_c)
        far = np.abs(dev - ref) > _SLIP_S
        slip = far & (np.abs(dev_c - ref_c) <= 0.5 * _SLIP_S)
        if far.any() and (~far).sum() >= 3:
            move = float(np.median((t[on] - coarse_s[on])[~far]))
            idx = np.flatnonzero(on)
            t[idx[slip]] = coarse_s[idx[slip]] + move
            t[idx[far & ~slip]] = due[idx[far & ~slip]] + ref[far & ~slip]
            n_coarse += int(slip.sum())
            n_phase += int((far & ~slip).sum())
    return t, n_coarse, n_phase


def _drift_line(t: np.ndarray, dev: np.ndarray) -> np.ndarray:
    """A branch's deviations from its due instants as a straight line in time, at each
    time ``t`` (a recorder's clock off the stated drive makes them drift: 40 ppm is
    0.6 ms over 15 s): least squares over the deviations within :data:`_SLIP_S` of their
    median, then twice again over those within it of the line (the slipped ones, a
    ringing cycle or more off, left out from the start)."""
    line = np.full(t.size, float(np.median(dev)))
    for _ in range(3):
        use = np.abs(dev - line) <= _SLIP_S
        if use.sum() < 3 or np.ptp(t[use]) <= 0:
            break
        slope, icpt = fit_line(t[use], dev[use])
        line = icpt + slope * t
    return line


def _phase_dist(t, c, cycle_s):
    return np.abs(np.angle(np.exp(2j * np.pi * (np.asarray(t, float) - c) / cycle_s))
                  ) * cycle_s / (2 * np.pi)


def _echoes(feat: ClickFeatures, fs: float, gap_s: float, engine: str,
            is_plate: np.ndarray | None = None):
    """The room's echoes among the clicks (:func:`.classify.find_echoes`), per click in
    ``feat``'s order, with the :class:`.classify.Echoes` found; given each click's
    class (``is_plate``), only the echoes of a source of their own class."""
    order = np.argsort(feat.onset_sample, kind="stable")
    echo = find_echoes(feat.onset_sample[order] / fs, feat.level[order], min_delay_s=gap_s,
                       engine=engine)
    out = np.zeros(order.size, bool)
    out[order] = echo.is_echo if is_plate is None else echo.of_like_class(
        np.asarray(is_plate, bool)[order])
    return out, echo


def _burst_unlike(t_s: np.ndarray, rho: np.ndarray, snr_db: np.ndarray, ev, fs: float
                  ) -> np.ndarray:
    """The impacts at ``t_s`` (s) that are a burst's sounds (:data:`_BURST_X`): faint, their
    template correlation ``rho`` far below the impacts' own, amid a burst's raised
    energy (a door, speech: its onsets pass the detector and its spectrum may lean to
    the plate's side; a landing rings like the other landings even there)."""
    out = np.zeros(t_s.size, bool)
    if t_s.size < 20:
        return out
    med = float(np.median(rho))
    mad = 1.4826 * float(np.median(np.abs(rho - med)))
    cand = ((rho < min(med - _UNLIKE_MAD_X * mad, _UNLIKE_MAX_RHO))
            & (snr_db < _UNLIKE_MAX_SNR_DB))
    if not cand.any():
        return out
    bs, nb = ev.block_samples, ev.energy.size
    blk = np.clip((t_s * fs / bs).astype(np.int64), 0, nb - 1)
    h = int(round(_BURST_HALF_S * fs / bs))
    idx = blk[:, None] + np.arange(-h, h + 1)[None, :]
    # (only the trace's own blocks: a window past either end is shorter)
    local = np.nanmedian(np.where((idx >= 0) & (idx < nb), ev.energy[np.clip(idx, 0, nb - 1)],
                                  np.nan), axis=1)
    return cand & (local > _BURST_X * np.median(local))


class _Clock:
    """Calls ``on_stage(name, seconds)`` and records the stage times."""

    def __init__(self, on_stage: Callable[[str, float], None] | None):
        self.on_stage, self.times, self.t = on_stage, {}, time.perf_counter()

    def __call__(self, name: str) -> None:
        now = time.perf_counter()
        self.times[name] = self.times.get(name, 0.0) + now - self.t
        if self.on_stage is not None:
            self.on_stage(name, now - self.t)
        self.t = now


@dataclass(frozen=True)
class _Settings:
    """The keyword arguments of :func:`analyse_trace` checked, the defaults filled in, and
    the trace's sample rate ``fs`` (Hz)."""

    fs: float
    frequency_hz: float | None
    gamma: float | None
    channel: int
    drive_channel: int | None
    gap_s: float
    branch_tol_s: float
    phase: str
    refine: bool
    second_pass: bool
    check: bool
    alpha: float
    threshold: float | None
    min_low_hz: float
    mic_band_hz: tuple[float, float] | None
    experiment: str | Path | None
    engine: str


@dataclass
class _Clicks:
    """The clicks found (:func:`_classify`, :func:`_locked_search`).

    ``is_plate``: of the plate's class (by its spectrum, or a landing of the locked
    search: found by it or at a branch's phase); ``is_echo``: a room's echo (an echo is
    never a plate click); ``echoes``: the last echo search.
    """

    features: ClickFeatures
    is_plate: np.ndarray
    is_echo: np.ndarray
    classes: Classification
    echoes: Echoes
    search: LockedSearch | None = None

    def in_time_order(self) -> _Clicks:
        """The same clicks sorted by onset (ties in the order found)."""
        o = np.argsort(self.features.onset_sample, kind="stable")
        return replace(self, features=self.features.take(o), is_plate=self.is_plate[o],
                       is_echo=self.is_echo[o])


@dataclass
class _Impacts:
    """Impacts of the clicks in time order (:func:`_group`): each click a plate one
    (``is_plate``), each impact's first click (``first``, index of the clicks)."""

    is_plate: np.ndarray
    first: np.ndarray


@dataclass
class _Timed:
    """Impact times ``t_s`` (s) and template correlations, the index of each impact's
    first click, and how many impacts :func:`_unslip` retimed from their coarse onset
    and placed at their branch's phase (:func:`_time`)."""

    t_s: np.ndarray
    correlation: np.ndarray
    first: np.ndarray
    unslipped: tuple[int, int] = (0, 0)


@dataclass
class _Phases:
    """Drive phase of each impact (rad), its source, the phase at the first sample (rad),
    the inelastic fit's RMS (s) and the drive checks' warnings (:func:`_drive`)."""

    phase_rad: np.ndarray
    source: str
    offset_rad: float | None
    fit_rms_s: float | None
    warnings: list


def _settings(trace: TraceReader, *, frequency_hz, gamma, channel, drive_channel, gap_s,
              branch_tol_s, phase, mic_band_hz, **rest) -> _Settings:
    """The arguments of :func:`analyse_trace` checked, the defaults filled in."""
    if not isinstance(trace, TraceReader):
        raise ParameterError(f"trace: expected a TraceReader (acoustics.open_trace), got "
                             f"{type(trace).__name__}")
    if phase not in PHASE_METHODS:
        raise ParameterError(f"phase: expected one of {', '.join(map(repr, PHASE_METHODS))}, "
                             f"got {phase!r}")
    if frequency_hz is not None:
        frequency_hz = check_finite("frequency_hz", frequency_hz, lo=0, lo_open=True, unit="Hz")
    if gamma is not None:
        gamma = check_finite("gamma", gamma, lo=0)
    for name, ch in (("channel", channel), ("drive_channel", drive_channel)):
        if ch is not None and not (isinstance(ch, (int, np.integer)) and 0 <= ch < trace.n_channels):
            raise ParameterError(f"{name}: {trace.path} has channels 0..{trace.n_channels - 1}, "
                                 f"got {ch!r}")
    if drive_channel is not None and drive_channel == channel:
        raise ParameterError(f"drive_channel: must differ from the microphone channel {channel}")
    if gap_s is None:
        if frequency_hz is None:
            raise ParameterError("gap_s: give the chatter gap or the drive frequency_hz")
        gap_s = ImpactGrouping.for_drive(frequency_hz).gap_s
    gap_s = check_finite("gap_s", gap_s, lo=0, lo_open=True, unit="s")
    if branch_tol_s is None:
        branch_tol_s = 0.01 / frequency_hz if frequency_hz else 0.5e-3
    branch_tol_s = check_finite("branch_tol_s", branch_tol_s, lo=0, lo_open=True, unit="s")
    if phase == "reference" and drive_channel is None:
        raise ParameterError("phase='reference' needs a drive_channel")
    if phase == "inelastic-fit" and (frequency_hz is None or gamma is None or gamma <= 1):
        raise ParameterError("phase='inelastic-fit' needs frequency_hz and gamma > 1")
    if mic_band_hz is not None and not (len(mic_band_hz) == 2 and 0 < mic_band_hz[0] < mic_band_hz[1]):
        raise ParameterError(f"mic_band_hz: expected (low, high) with 0 < low < high (Hz), got "
                             f"{mic_band_hz!r}")
    return _Settings(fs=trace.sample_rate_hz, frequency_hz=frequency_hz, gamma=gamma,
                     channel=channel, drive_channel=drive_channel, gap_s=gap_s,
                     branch_tol_s=branch_tol_s, phase=phase, mic_band_hz=mic_band_hz, **rest)


def _band(trace: TraceReader, x: np.ndarray, min_low_hz: float) -> Band:
    """Stage 1: the detection band (:func:`.condition.learn_band`)."""
    try:
        return learn_band(x, trace.sample_rate_hz, min_low_hz=min_low_hz)
    except ParameterError as exc:
        raise InputError(f"{trace.path}: too short to analyse ({exc})") from None


def _classify(x: np.ndarray, band: Band, ev: Events, s: _Settings) -> _Clicks:
    """Stage 3: each click's features, the room's echoes, plate vs bead-bead; where the
    classes split, the plate's band's clicks (:func:`_plate_band_clicks`) and the echoes
    again, each of a source of its own class."""
    feat = click_features(x, ev, band, engine=s.engine)
    is_echo, echoes = _echoes(feat, s.fs, s.gap_s, s.engine)
    cls = classify_clicks(feat, _chain_openers(feat.onset_sample / s.fs, ~is_echo, s.gap_s),
                          use=~is_echo, drive_phase_rad=None if s.frequency_hz is None else
                          2 * np.pi * s.frequency_hz * feat.onset_sample / s.fs)
    is_plate = cls.is_plate
    if cls.split_hz is None:
        return _Clicks(feat, is_plate, is_echo, cls, echoes)
    more = _plate_band_clicks(x, band, ev, feat, cls, s) if cls.plate_hz < cls.split_hz else None
    if more is not None:
        feat = feat.joined(more)
        is_plate = np.concatenate([is_plate, np.ones(more.onset_sample.size, bool)])
    is_echo, echoes = _echoes(feat, s.fs, s.gap_s, s.engine, is_plate)
    return _Clicks(feat, is_plate, is_echo, cls, echoes)


def _plate_band_clicks(x: np.ndarray, band: Band, ev: Events, feat: ClickFeatures,
                       cls: Classification, s: _Settings) -> ClickFeatures | None:
    """The plate clicks the detector finds in the plate's band (:data:`_PLATE_BAND_X`)
    that ``feat`` lacks, or None: a landing in the ringing of a bead-bead click rises in
    the plate's band, which the detection band may miss (where bead-bead clicks
    outnumber the landings) or share with the beads' louder modes."""
    lo = max(band.min_low_hz, cls.plate_hz / _PLATE_BAND_X)
    hi = min(cls.split_hz, cls.plate_hz * _PLATE_BAND_X)
    if not hi > 1.2 * lo:
        return None
    plate_band = replace(band, low_hz=float(lo), high_hz=float(hi),
                         sos=butterworth_sos(s.fs, lo, hi))
    ev2 = detect_events(x, s.fs, plate_band, alpha=s.alpha,
                        window_s=min(ev.window_blocks * ev.block_samples / s.fs, 1e-3),
                        engine=s.engine)
    f2 = click_features(x, ev2, plate_band, engine=s.engine)
    f2 = f2.joined(later_clicks(x, ev2, plate_band, f2, engine=s.engine))
    t_all = np.sort(feat.onset_sample)
    i = np.clip(np.searchsorted(t_all, f2.onset_sample), 1, max(t_all.size - 1, 1))
    near = np.minimum(np.abs(t_all[i - 1] - f2.onset_sample),
                      np.abs(t_all[np.minimum(i, t_all.size - 1)] - f2.onset_sample))
    new = (near > _PLATE_BAND_SAME_S * s.fs) & assign_clicks(f2, cls)
    return f2.take(new) if new.any() else None


def _locked_search(x: np.ndarray, band: Band, ev: Events, clicks: _Clicks,
                   s: _Settings) -> _Clicks:
    """Stage 4: the drive-locked search (:func:`.locked.locked_search`) for landings too
    faint for the first pass, its matched filter's lag their onset; the room's echoes
    once more among all the clicks (a weak path's echoes may recur at a branch's phase
    and be found by the search); a "branch" most of whose clicks are echoes is an echo
    path behind a branch, its clicks echoes; a click at a branch's phase is a landing's,
    whatever its spectrum (a faint landing's detection holds the louder bead-bead
    clicks that follow it)."""
    feat, is_plate, is_echo = clicks.features, clicks.is_plate, clicks.is_echo
    echoes = clicks.echoes
    t = feat.onset_sample / s.fs
    tp = np.sort(t[is_plate & ~is_echo])  # (the first pass's impacts' times)
    search = locked_search(ev, tp[group_impacts(tp, s.gap_s)] if tp.size else tp, s.fs,
                           s.frequency_hz, gap_s=s.gap_s, alpha=s.alpha, clicks_s=t,
                           non_echo_s=t[~is_echo], engine=s.engine)
    n = len(search.events)
    if n:
        extra = click_features(x, search.events, band, engine=s.engine)
        if search.onset_sample is not None:
            extra = replace(extra, onset_sample=np.where(
                search.onset_sample >= 0, search.onset_sample, extra.onset_sample))
        feat = feat.joined(extra)
        is_plate = np.concatenate([is_plate, np.ones(n, bool)])
        again, echoes = _echoes(feat, s.fs, s.gap_s, s.engine,
                                is_plate if clicks.classes.split_hz is not None else None)
        is_echo = np.concatenate([is_echo, np.zeros(n, bool)]) | again
        t = feat.onset_sample / s.fs
    if search.cycle_periods is not None and search.branch_phases_s:
        member = search.branch_members(t, _BRANCH_WIDTH_S)
        echoic = np.array([m.any() and is_echo[m].mean() > 0.5 for m in member])
        if echoic.any():
            is_echo = is_echo | member[echoic].any(axis=0)
            search = replace(search, branch_phases_s=tuple(
                c for c, e in zip(search.branch_phases_s, echoic) if not e))
    if search.cycle_periods is not None:
        is_plate = is_plate | ((search.branch_distance_s(t) <= _BRANCH_WIDTH_S) & ~is_echo)
    return replace(clicks, features=feat, is_plate=is_plate, is_echo=is_echo, echoes=echoes,
                   search=search)


def _group(clicks: _Clicks, s: _Settings) -> _Impacts:
    """Stage 4: the plate clicks (in time order) grouped into impacts by the chatter rule,
    or, after a locked search, by :meth:`.locked.LockedSearch.impact_starts` (which may
    take a click off the plate's)."""
    is_plate = clicks.is_plate & ~clicks.is_echo
    plate = np.flatnonzero(is_plate)
    t = clicks.features.onset_sample[plate] / s.fs
    if clicks.search is None or not plate.size:
        first = plate[group_impacts(t, s.gap_s)] if plate.size else np.zeros(0, np.int64)
        return _Impacts(is_plate, first)
    starts, demoted = clicks.search.impact_starts(t, s.gap_s)
    is_plate[plate[demoted]] = False
    return _Impacts(is_plate, plate[starts])


def _coarse_onsets(ev: Events, clicks: _Clicks, first: np.ndarray, s: _Settings) -> np.ndarray:
    """Each impact's coarse onset (sample): its first click's, or, for a faint one in a
    locked state, where the landings' matched filter places it (the change point of a
    faint click strays by ringing cycles): at the time the drive says it was due where
    the filter sees it there, else within :data:`_ONSET_HALF_S` of its change point.
    (Where the search built no filter, it is built when a faint impact strays from its
    due time: three transforms of the whole trace.)"""
    fs, search = s.fs, clicks.search
    coarse = clicks.features.onset_sample[first]
    if search is None:
        return coarse
    faint = clicks.features.snr_db[first] < _ONSET_MAX_SNR_DB
    mf = search.matched
    if mf is None and search.cycle_periods is not None and first.size >= 5:
        c = coarse[faint] / fs
        off = np.abs(c - search.due_time_s(c))
        if np.any((off > _ONSET_STRAY_S) & (off <= s.gap_s)):
            mf = matched_filter(ev.band_passed, fs, coarse, length_s=4e-3)
    if mf is None:
        return coarse
    c = coarse[faint]
    due = search.due_time_s(c / fs)
    near_due = np.abs(c / fs - due) <= s.gap_s
    at_due, seen = mf.peaks(np.round(due * fs).astype(np.int64),
                            int(round(_ONSET_DUE_HALF_S * fs)), _ONSET_MIN_Z)
    coarse[faint] = np.where(near_due & seen, at_due,
                             mf.peaks(c, int(round(_ONSET_HALF_S * fs)), _ONSET_MIN_Z)[0])
    return coarse


def _time(x: np.ndarray, band: Band, ev: Events, clicks: _Clicks, first: np.ndarray,
          s: _Settings, duration_s: float) -> _Timed:
    """Stage 5: the impacts' coarse onsets (:func:`_coarse_onsets`); with ``s.refine`` and
    three impacts or more, sub-sample times (:func:`.timing.time_impacts`) in time order,
    else the coarse onsets.  In a phase-locked state an impact off every branch's phase
    that rings unlike the landings (its in-place correlation: the +-0.5 ms re-search
    would move an odd click onto a landing-like stretch of its own ringing) is a
    mid-flight click, dropped, and slipped ringing cycles are undone (:func:`_unslip`);
    a burst's sound (:func:`_burst_unlike`) is dropped.  ``duration_s``: the trace's (s)."""
    coarse = _coarse_onsets(ev, clicks, first, s)
    if not (s.refine and first.size >= 3):
        return _Timed(coarse / s.fs, np.full(first.size, np.nan), first)
    tim = time_impacts(x, s.fs, coarse, low_hz=band.low_hz, mic_band_hz=s.mic_band_hz,
                       engine=s.engine)
    o = np.argsort(tim.t_s, kind="stable")
    t, rho, first, t_coarse = tim.t_s[o], tim.correlation[o], first[o], coarse[o] / s.fs
    unslipped = (0, 0)
    if clicks.search is not None:
        ok = ~(clicks.search.mid_flight(t, tim.correlation_in_place[o])
               | clicks.search.between_landings(t, duration_s))
        t, *unslipped = _unslip(t[ok], t_coarse[ok], clicks.search)
        rho, first = rho[ok], first[ok]
    ok = ~_burst_unlike(t, rho, clicks.features.snr_db[first], ev, s.fs)
    return _Timed(t[ok], rho[ok], first[ok], tuple(unslipped))


def _drive(trace: TraceReader, t_s: np.ndarray, s: _Settings) -> _Phases:
    """Stage 6: the stated drive checked against the impacts at ``t_s`` (s)
    (:func:`.drive.check_drive`), their drive phases by ``s.phase``."""
    drive, phase, warnings = None, s.phase, []
    if s.drive_channel is not None and phase in ("auto", "reference"):
        drive = fit_drive_channel(trace.read_channel(s.drive_channel), s.fs)
    if s.check and s.frequency_hz is not None:
        warnings = check_drive(t_s, frequency_hz=s.frequency_hz, gamma=s.gamma, drive=drive,
                               experiment=s.experiment or "experiment.toml")
        for w in warnings:
            log.warning(w)
    f, gamma = s.frequency_hz, s.gamma
    if phase == "auto":
        phase = ("reference" if drive is not None else
                 "inelastic-fit" if (f and gamma and gamma > 1 and t_s.size >= 3) else "none")
    if phase == "reference":
        return _Phases(drive.phase_at(t_s), "reference", drive.phase_rad, None, warnings)
    if phase == "inelastic-fit" and t_s.size >= 3:
        phi0, rms = fit_inelastic_phase(t_s, f, gamma)
        return _Phases((2 * np.pi * f * t_s + phi0) % (2 * np.pi), "inelastic-fit", phi0, rms,
                       warnings)
    return _Phases(np.full(t_s.size, np.nan), "none", None, None, warnings)


def _owners(opens: np.ndarray, first: np.ndarray) -> np.ndarray:
    """Per click (time order): the impact whose gap-chain holds it (index of ``first``),
    -1 if none; ``opens``: does the click open a chain (:func:`_chain_openers`)."""
    i = np.arange(opens.size)
    if not first.size:
        return np.full(i.size, -1, dtype=np.int64)
    chain = np.cumsum(opens) - 1
    pos = np.sort(first)
    k = np.searchsorted(pos, i, side="right") - 1
    k0 = np.maximum(k, 0)
    own = np.argsort(first, kind="stable")  # (impact index of each sorted position)
    return np.where((k >= 0) & (chain == chain[pos[k0]]), own[k0], -1).astype(np.int64)


def _result(trace: TraceReader, x: np.ndarray, s: _Settings, band: Band, ev: Events,
            clicks: _Clicks, grouped: _Impacts, timed: _Timed, phases: _Phases,
            timings_s: dict) -> FlightTimeResult:
    """The stages' results as a :class:`FlightTimeResult`: each click's impact (by its
    gap-chain), the flight times, branches and period."""
    is_plate = grouped.is_plate.copy()
    is_plate[np.setdiff1d(grouped.first, timed.first)] = False  # (dropped by the timing)
    feat, first, t_click = clicks.features, timed.first, clicks.features.onset_sample / s.fs
    owner = _owners(_chain_openers(t_click, ~clicks.is_echo, s.gap_s), first)
    impacts = pd.DataFrame({
        "t_s": timed.t_s, "phase_rad": phases.phase_rad, "amplitude": feat.amplitude[first],
        "snr_db": feat.snr_db[first],
        "clicks": np.bincount(owner[owner >= 0], minlength=first.size).astype(np.int64),
        "clipped": _clipped(x, feat.onset_sample[first], int(round(0.5e-3 * s.fs))),
        "correlation": timed.correlation})
    kind = np.where(clicks.is_echo, "echo", np.where(is_plate, "plate", "bead"))
    tfl = flight_times(timed.t_s)
    search, echoes = clicks.search, clicks.echoes
    return FlightTimeResult(
        impacts=impacts, clicks=pd.DataFrame({
            "t_s": t_click, "kind": kind, "amplitude": feat.amplitude, "snr_db": feat.snr_db,
            "centroid_hz": feat.centroid_hz, "impact": owner}),
        flight_times_s=tfl,
        branches_s=np.asarray(find_branches(tfl, s.branch_tol_s) if tfl.size else np.zeros(0)),
        period=detect_period(tfl, s.branch_tol_s) if tfl.size else None,
        sample_rate_hz=s.fs, duration_s=trace.duration_s, noise_rms=math.sqrt(ev.noise_var),
        frequency_hz=s.frequency_hz, gamma=s.gamma, gap_s=s.gap_s, branch_tol_s=s.branch_tol_s,
        phase_source=phases.source, phase_offset_rad=phases.offset_rad,
        phase_fit_rms_s=phases.fit_rms_s, band_hz=(band.low_hz, band.high_hz), unit=trace.unit,
        source=str(trace.path), timings_s=dict(timings_s), warnings=list(phases.warnings),
        params={"channel": s.channel, "alpha": s.alpha, "min_low_hz": s.min_low_hz,
                "refine": s.refine, "check": s.check,
                "window_s": ev.window_blocks * ev.block_samples / s.fs,
                "threshold_ratio": ev.threshold_ratio, "classes": clicks.classes.summary(),
                "echo": echoes.summary(), "echo_delay_s": echoes.delay_s,
                "locked_search": search.summary() if search is not None else None,
                "retimed_from_coarse_onset": timed.unslipped[0],
                "placed_at_branch_phase": timed.unslipped[1],
                "mic_band_hz": None if s.mic_band_hz is None else
                list(map(float, s.mic_band_hz))})


def analyse_trace(trace: TraceReader, *, frequency_hz: float | None = None,
                  gamma: float | None = None, channel: int = 0, drive_channel: int | None = None,
                  gap_s: float | None = None, branch_tol_s: float | None = None,
                  phase: str = "auto", refine: bool = True, second_pass: bool = True,
                  check: bool = True, alpha: float = 0.01, threshold: float | None = None,
                  min_low_hz: float = 300.0,
                  mic_band_hz: tuple[float, float] | None = (20.0, 20_000.0),
                  experiment: str | Path | None = None, engine: str = "auto",
                  on_stage: Callable[[str, float], None] | None = None) -> FlightTimeResult:
    """Impacts, drive phases, ``T_fl`` and branches of one microphone trace.

    Parameters
    ----------
    trace : TraceReader
        From :func:`beadcol.acoustics.open_trace`.
    frequency_hz : float, optional
        Drive frequency f (Hz): the default gap ``0.1/f``, the checks, the phases.
    gamma : float, optional
        ``A omega^2 / g``: the checks and ``phase='inelastic-fit'``.
    channel, drive_channel : int
        Microphone channel; drive-reference channel (optional).
    gap_s : float, optional
        Chatter-grouping gap (s); default ``0.1 / frequency_hz``.
    branch_tol_s : float, optional
        Tolerance of :func:`common.impacts.find_branches` (s); default ``0.01 / f``.
    phase : {'auto', 'reference', 'inelastic-fit', 'none'}
        ``'auto'``: the drive channel when there is one, else the inelastic fit
        when f and Gamma > 1 are known, else none.
    refine : bool
        Sub-sample template timing (:mod:`.timing`); else the coarse onsets.
    check : bool
        Check the stated drive against the trace (:func:`.drive.check_drive`).
    second_pass : bool
        Search the drive-locked windows where a landing is due for landings too faint
        for the first pass (:func:`.locked.locked_search`).
    alpha : float
        False clicks per trace the detection threshold allows.
    threshold : float, optional
        The detection threshold as a window energy over the floor's mean, in place of
        the one ``alpha`` sets.
    min_low_hz : float
        Lowest corner of the learned detection band (Hz).
    mic_band_hz : (low, high) or None
        The microphone's band (data sheet, Hz); its phase is removed from the impact
        times (:func:`.timing.time_impacts`).  None: nothing removed.
    experiment : path, optional
        The ``experiment.toml`` named by the checks' messages.
    engine : {'auto', 'numba', 'python'}
    on_stage : callable, optional
        ``on_stage(name, seconds)`` after each stage of :data:`STAGES`.

    Returns
    -------
    FlightTimeResult

    Raises
    ------
    InputError
        The trace holds too little to analyse, or contradicts the stated drive.
    """
    clock = _Clock(on_stage)
    s = _settings(trace, frequency_hz=frequency_hz, gamma=gamma, channel=channel,
                  drive_channel=drive_channel, gap_s=gap_s, branch_tol_s=branch_tol_s,
                  phase=phase, refine=refine, second_pass=second_pass, check=check, alpha=alpha,
                  threshold=threshold, min_low_hz=min_low_hz, mic_band_hz=mic_band_hz,
                  experiment=experiment, engine=engine)
    x = trace.read_channel(s.channel)
    clock("read")
    band = _band(trace, x, s.min_low_hz)
    clock("condition")
    ev = detect_events(x, s.fs, band, alpha=s.alpha, threshold_ratio=s.threshold, engine=s.engine)
    clock("detect")
    clicks = _classify(x, band, ev, s)
    if s.second_pass and s.frequency_hz is not None:
        clicks = _locked_search(x, band, ev, clicks, s)
    clicks = clicks.in_time_order()
    grouped = _group(clicks, s)
    clock("classify")
    timed = _time(x, band, ev, clicks, grouped.first, s, trace.duration_s)
    clock("timing")
    phases = _drive(trace, timed.t_s, s)
    clock("drive")
    return _result(trace, x, s, band, ev, clicks, grouped, timed, phases, clock.times)


def analyse_run(folder: str | Path, **kwargs) -> FlightTimeResult:
    """:func:`analyse_trace` on a run folder (``experiment.toml`` + ``mic.wav``/``mic.csv``).

    Frequency, Gamma, the channels, the microphone's band (``[microphone]
    band_low_hz`` / ``band_high_hz``) and the sample rate of a CSV without a time
    column come from ``experiment.toml``; keyword arguments override them.

    Raises
    ------
    InputError
        No microphone trace in the folder, a bad trace or ``experiment.toml``, or a
        stated drive the trace contradicts.
    """
    exp = read_experiment(folder)
    if exp.mic_path is None:
        raise InputError(f"{Path(folder)}: no microphone trace (expected mic.wav or mic.csv)")
    trace = open_trace(exp.mic_path, sample_rate_hz=exp.sample_rate_hz)
    kwargs.setdefault("frequency_hz", exp.frequency_hz)
    kwargs.setdefault("gamma", exp.gamma)
    kwargs.setdefault("channel", exp.channel if exp.channel is not None else 0)
    kwargs.setdefault("drive_channel", exp.drive_channel)
    kwargs.setdefault("experiment", exp.folder / "experiment.toml")
    kwargs.setdefault("mic_band_hz", (
        exp.mic_band_low_hz if exp.mic_band_low_hz is not None else 20.0,
        exp.mic_band_high_hz if exp.mic_band_high_hz is not None else 20_000.0))
    for name in ("channel", "drive_channel"):
        ch = kwargs[name]
        if ch is not None and ch >= trace.n_channels:
            raise InputError(f"{exp.folder / 'experiment.toml'}: microphone.{name} = {ch}, but "
                             f"{exp.mic_path} has {trace.n_channels} channel(s)")
    return analyse_trace(trace, **kwargs)


def bifurcation_diagram(results) -> pd.DataFrame:
    """Points of a bifurcation diagram: one row per (run, branch).

    Returns a DataFrame with columns ``gamma``, ``branch_s``, ``period`` (-1 when
    none), ``source``.
    """
    rows = []
    for r in results:
        if r.gamma is None:
            raise ParameterError(f"{r.source}: Gamma unknown; cannot place it in the diagram")
        for b in r.branches_s:
            rows.append((r.gamma, float(b), r.period if r.period is not None else -1, r.source))
    return pd.DataFrame(rows, columns=["gamma", "branch_s", "period", "source"]).sort_values(
        ["gamma", "branch_s"], kind="stable").reset_index(drop=True)
