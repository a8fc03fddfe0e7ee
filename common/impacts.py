"""Block-plate impacts: the chatter-grouping rule, flight times and their branches.

This one file defines how a sequence of plate collisions becomes a sequence of
*impacts* and flight times ``T_fl``.  The simulation (:mod:`sim`) and the
microphone analyser (:mod:`acoustics`) both call it, so that a simulated and a
measured ``T_fl`` mean the same thing.

The grouping rule
-----------------
When the block lands, the lowest bead rattles between the plate and the beads
above it: many plate collisions within a few milliseconds.  Collisions of the
lowest bead (or of the cluster holding it) with the plate are *chained*: a
collision less than ``gap_s`` after the previous one belongs to the same impact.
The impact's time is the time of its first collision, its velocity that
collision's approach speed, and ``T_fl`` is the time from one impact to the next.
The default gap is one tenth of the drive period, ``gap_s = 0.1 / f``: the chatter
of one landing in the simulations and in the lab lasts well below it (a few ms at
f = 20 Hz), while flights of a condensed block last a sizeable fraction of a
period or more.  A flight shorter than ``gap_s`` is therefore, by definition,
chatter.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DEFAULT_GAP_PERIODS = 0.1


@dataclass(frozen=True)
class ImpactGrouping:
    """The grouping rule: chain collisions closer than ``gap_s``.

    Use :meth:`for_drive` to get the default rule for a drive frequency.
    """

    gap_s: float

    @classmethod
    def for_drive(cls, frequency_hz: float, gap_periods: float = DEFAULT_GAP_PERIODS
                  ) -> "ImpactGrouping":
        if not (frequency_hz > 0 and gap_periods > 0):
            raise ValueError(f"frequency_hz and gap_periods must be > 0, got "
                             f"{frequency_hz!r}, {gap_periods!r}")
        return cls(gap_s=gap_periods / frequency_hz)


def group_impacts(times_s: np.ndarray, gap_s: float) -> np.ndarray:
    """Indices of the collisions that start an impact.

    Parameters
    ----------
    times_s : ndarray, shape (M,)
        Times of plate collisions (s), non-decreasing.
    gap_s : float
        Collisions less than ``gap_s`` after the previous collision are chatter of
        the same impact.

    Returns
    -------
    ndarray of int, shape (K,)
        Index into ``times_s`` of the first collision of each impact.

    Examples
    --------
    >>> group_impacts(np.array([0.0, 0.001, 0.002, 0.05, 0.1005, 0.101]), 0.005).tolist()
    [0, 3, 4]
    """
    t = np.asarray(times_s, dtype=float)
    if t.size == 0:
        return np.zeros(0, dtype=np.int64)
    if np.any(np.diff(t) < 0):
        raise ValueError("times_s must be non-decreasing")
    starts = np.empty(t.size, dtype=bool)
    starts[0] = True
    starts[1:] = np.diff(t) >= gap_s
    return np.flatnonzero(starts)


def flight_times(impact_times_s: np.ndarray) -> np.ndarray:
    """``T_fl``: the intervals between successive impacts (s), shape (K-1,)."""
    t = np.asarray(impact_times_s, dtype=float)
    return np.diff(t) if t.size > 1 else np.zeros(0)


def detect_period(t_fl_s: np.ndarray, tol_s: float, max_period: int = 32) -> int | None:
    """Smallest n such that the series repeats itself with period n within ``tol_s``.

    Returns ``None`` when no period up to ``max_period`` fits (chaos, or too short).
    At least two full cycles are required.
    """
    x = np.asarray(t_fl_s, dtype=float)
    for n in range(1, max_period + 1):
        if x.size < 2 * n:
            return None
        if np.all(np.abs(x[n:] - x[:-n]) <= tol_s):
            return n
    return None


def find_branches(t_fl_s: np.ndarray, tol_s: float, max_period: int = 32) -> np.ndarray:
    """The distinct values a flight-time series cycles through (sorted, s).

    For a period-n state these are the n values of one cycle (averaged over all
    cycles).  When no period up to ``max_period`` fits, the series is split into
    clusters wherever sorted neighbours differ by more than ``tol_s`` and the
    cluster means are returned (the points of a bifurcation diagram).

    Examples
    --------
    >>> find_branches(np.array([0.05, 0.03, 0.05, 0.03, 0.05, 0.03]), 1e-3).tolist()
    [0.03, 0.05]
    """
    x = np.asarray(t_fl_s, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return np.zeros(0)
    n = detect_period(x, tol_s, max_period)
    if n is not None:
        m = (x.size // n) * n
        phase_means = x[:m].reshape(-1, n).mean(axis=0)
        vals = np.sort(phase_means)
        # a cycle may visit the same value twice (e.g. n=4 with two equal flights)
        keep = np.concatenate(([True], np.diff(vals) > tol_s))
        out, start = [], 0
        idx = np.flatnonzero(keep)
        for k, i in enumerate(idx):
            j = idx[k + 1] if k + 1 < idx.size else vals.size
            out.append(vals[i:j].mean())
        return np.asarray(out)
    s = np.sort(x)
    cuts = np.flatnonzero(np.diff(s) > tol_s) + 1
    return np.asarray([c.mean() for c in np.split(s, cuts)])
