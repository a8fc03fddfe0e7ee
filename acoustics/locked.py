"""Stage 2b, the drive-locked search: landings too faint for :func:`.detect.detect_events`,
where the drive says they are due.

:func:`locked_search` runs its steps in turn, each a function with a typed result:
the impacts' phase-locking on the drive (:func:`_lock`), the cycles where a branch's
landing is due and was not found (:func:`_due_windows`, with the branches the energy
folded on the cycle finds, :func:`_folded_branches`), the first pass's energy test in
those windows (:func:`_energy_test`), the whitened matched filter's test of each
branch's windows together (:func:`_joint_windows`), the landings found (:func:`_found`)
and the branches their clicks fill (:func:`_real_branches`).  Its tuning is one
:class:`LockedSettings`.  :class:`LockedSearch` holds the result and marks the impacts
off every branch (mid-flight clicks, clicks between two landings found).
"""
from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from statistics import NormalDist

import numpy as np

from beadcol.acoustics._kernels import kernels
from beadcol.acoustics._matched import (MatchedFilter, landing_posterior, matched_filter,
                                        take_within, window_max_sf)
from beadcol.acoustics.detect import JUMP_FACTOR, Events, gamma_quantile

__all__ = ["LockedSearch", "LockedSettings", "locked_search"]

_DUE_NEIGHBOURS = 8
"""A branch's landing is due on the drive's cycle offset by the median residual of this
many of the branch's landings found nearest in cycles (:func:`locked_search`)."""
_MF_PLACE_Z = 5.0
"""A landing found by the first pass is placed by the matched filter's peak (for the due
times) where that peak exceeds this (its noise spread 1)."""
_FOLD_PLACE_S = 0.5e-3
"""A branch the folded energy found is placed by the matched filter's output folded on
its cycles, within this (s) of the fold's phase (:func:`_joint_windows`)."""



@dataclass
class LockedSearch:
    """Landings found by the drive-locked search (:func:`locked_search`).

    Attributes
    ----------
    events : Events
        The landings found, as detections (their start blocks), for
        :func:`.classify.click_features`.
    cycle_periods : int or None
        ``n``: the impacts recur at fixed phases of ``n`` drive periods (None: they do
        not, e.g. a chaotic state, and nothing was searched).
    windows : int
        Windows searched (cycles where a branch's landing was due and not found).
    threshold_ratio : float
        ``S / floor`` a window's energy had to exceed.
    branch_phases_s : tuple of float
        Each branch's phase (s into the cycle of ``cycle_periods`` periods).
    cycle_s : float
        ``cycle_periods / f`` (s).
    onset_sample : ndarray of int, optional
        Per landing found, its onset from the matched filter's lag (-1: found by its
        energy, its onset left to :func:`.classify.click_features`).
    matched : MatchedFilter, optional
        The whitened matched filter of all the landings found by the first pass (None:
        not built -- nothing to search, fewer than 5 landings, no band-passed trace).
    due_s : ndarray, optional
        Per landing found, the time (s) it was due.
    """

    events: Events
    cycle_periods: int | None
    windows: int
    threshold_ratio: float
    branch_phases_s: tuple = ()
    cycle_s: float = float("nan")
    onset_sample: np.ndarray | None = None
    matched: MatchedFilter | None = field(default=None, repr=False)
    due_s: np.ndarray | None = None

    def off_branch(self, t_s: np.ndarray, width_s: float = 1e-3) -> np.ndarray:
        """Times farther than ``width_s`` from every branch's phase (none when the
        impacts are not phase-locked)."""
        if self.cycle_periods is None or not self.branch_phases_s:
            return np.zeros(np.size(t_s), bool)
        return self.branch_distance_s(np.mod(np.asarray(t_s, float), self.cycle_s)) > width_s

    def branch_distance_s(self, t_s: np.ndarray) -> np.ndarray:
        """Distance (s) of each time from the nearest branch's phase (inf when the
        impacts are not phase-locked)."""
        t = np.asarray(t_s, float)
        if self.cycle_periods is None or not self.branch_phases_s:
            return np.full(t.size, np.inf)
        return np.min([_phase_distance(t, c, self.cycle_s) for c in self.branch_phases_s],
                      axis=0)

    def branch_members(self, t_s: np.ndarray, width_s: float = 1e-3) -> np.ndarray:
        """Per branch, which times lie within ``width_s`` of its phase: shape
        (branches, K)."""
        t = np.asarray(t_s, float)
        if self.cycle_periods is None or not self.branch_phases_s:
            return np.zeros((0, t.size), bool)
        return np.array([_phase_distance(t, c, self.cycle_s) <= width_s
                         for c in self.branch_phases_s])

    def due_time_s(self, t_s: np.ndarray) -> np.ndarray:
        """The instant (s) of the branch's phase nearest each time (the times themselves
        when the impacts are not phase-locked)."""
        t = np.asarray(t_s, float)
        if self.cycle_periods is None or not self.branch_phases_s or t.size == 0:
            return t.copy()
        cyc = self.cycle_s
        d = np.array([np.angle(np.exp(2j * np.pi * (t - c) / cyc)) * cyc / (2 * np.pi)
                      for c in self.branch_phases_s])  # (signed: t minus the instant)
        return t - d[np.argmin(np.abs(d), axis=0), np.arange(t.size)]

    def impact_starts(self, t_s: np.ndarray, gap_s: float, width_s: float = 1e-3
                      ) -> tuple[np.ndarray, np.ndarray]:
        """The chatter grouping of plate clicks (:func:`common.impacts.group_impacts`),
        anchored on the branches: a click on a branch's phase (within ``width_s``) opens
        an impact of its own when it comes ``gap_s`` or more after its chain's first
        click (a click between two landings bridged them), and a chain whose first
        clicks lie off every branch's phase before such a click starts at it (those
        clicks are mid-flight clicks or bursts that ran into the landing).

        Parameters
        ----------
        t_s : ndarray, shape (K,)
            Plate clicks' times (s), sorted.

        Returns
        -------
        starts : ndarray of int
            Index of each impact's first click.
        demoted : ndarray of bool, shape (K,)
            Clicks dropped from the plate's: off-branch heads of a chain that reaches
            a branch's phase.
        """
        from beadcol.common.impacts import group_impacts
        t = np.asarray(t_s, float)
        demoted = np.zeros(t.size, bool)
        if self.cycle_periods is None or t.size == 0:
            return group_impacts(t, gap_s), demoted
        on = self.branch_distance_s(t) <= width_s
        starts = []
        head = 0
        for i in range(t.size):
            if i == 0 or t[i] - t[i - 1] >= gap_s:
                head = i
                starts.append(i)
            elif on[i] and t[i] - t[head] >= gap_s:
                head = i
                starts.append(i)
            elif on[i] and not on[head] and starts and starts[-1] == head:
                # an off-branch head running into a landing: the landing starts it
                demoted[head:i] = True
                starts[-1] = head = i
        return np.asarray(starts, np.int64), demoted

    def between_landings(self, t_s: np.ndarray, trace_s: float, width_s: float = 1e-3
                         ) -> np.ndarray:
        """Impacts off every branch's phase that lie between two due landings (of any
        branch, in time order) which were both found (or fall outside the trace, which
        ends at ``trace_s``): inside a flight whose two ends the state has, so not a
        landing of the state (a mid-flight click, a burst, an echo).  An off-branch
        impact next to a due landing not found is left (it may be that landing
        displaced).  None when the impacts are not phase-locked."""
        t = np.asarray(t_s, float)
        out = np.zeros(t.size, bool)
        if self.cycle_periods is None or not self.branch_phases_s or t.size == 0:
            return out
        d = self.branch_distance_s(t)
        off, found = d > width_s, t[d <= width_s]
        if not off.any() or found.size == 0:
            return out
        cyc = self.cycle_s
        lo, hi = float(t.min()) - cyc, float(t.max()) + cyc
        due = np.sort(np.concatenate([c + cyc * np.arange(np.floor((lo - c) / cyc),
                                                         np.ceil((hi - c) / cyc) + 1)
                                      for c in self.branch_phases_s]))
        j = np.searchsorted(found, due)
        near = np.minimum(np.abs(due - found[np.clip(j - 1, 0, found.size - 1)]),
                          np.abs(found[np.clip(j, 0, found.size - 1)] - due))
        present = (near <= width_s) | (due < 0) | (due > trace_s)  # (outside: unknowable)
        k = np.searchsorted(due, t[off])
        ok = (k >= 1) & (k < due.size)
        both = np.zeros(k.size, bool)
        both[ok] = present[k[ok] - 1] & present[k[ok]]
        out[np.flatnonzero(off)] = both
        return out

    def mid_flight(self, t_s: np.ndarray, correlation: np.ndarray, *, quantile: float = 0.05,
                   min_on: int = 10) -> np.ndarray:
        """Impacts that are mid-flight clicks: off every branch's phase
        (:meth:`off_branch`) and ringing unlike the landings -- their waveform's
        correlation with the landings' template (:mod:`.timing`) below the ``quantile``
        of the impacts on a branch (``min_on`` of them at least; else below half the
        median of all).  None when the impacts are not phase-locked."""
        rho = np.asarray(correlation, float)
        off = self.off_branch(t_s)
        on = ~off & np.isfinite(rho)
        if not off.any():
            return off
        cut = (float(np.quantile(rho[on], quantile)) if on.sum() >= min_on
               else 0.5 * float(np.nanmedian(rho)))
        return off & (rho < cut)

    def summary(self) -> str:
        if self.cycle_periods is None:
            return "drive-locked search: impacts not phase-locked, none searched"
        return (f"drive-locked search over {self.cycle_periods} period(s): {len(self.events)} "
                f"of {self.windows} windows above {self.threshold_ratio:.2f} x floor")


def _phase_distance(t, c, cycle_s):
    """Distance (s) of times ``t`` from the phase ``c`` of a cycle of ``cycle_s``."""
    return np.abs(np.angle(np.exp(2j * np.pi * (np.asarray(t, float) - c) / cycle_s))
                  ) * cycle_s / (2 * np.pi)


def _branch_phases(t, cycle_s, width_s):
    """Centres (s, in [0, cycle)) of the phase clusters holding the impacts (a tenth
    of the cycles or more), the fraction of impacts within ``width_s`` of one, and the
    largest cluster's share of the cycles."""
    ph = np.mod(t, cycle_s)
    nb = max(1, int(round(cycle_s / width_s)))
    h = np.bincount(np.minimum((ph / cycle_s * nb).astype(np.int64), nb - 1), minlength=nb)
    cycles = max(1.0, (t[-1] - t[0]) / cycle_s)
    centres = []
    for b in np.flatnonzero(h + np.roll(h, 1) + np.roll(h, -1) >= max(3, 0.1 * cycles)):
        if h[b] < h[(b - 1) % nb] or h[b] < h[(b + 1) % nb]:
            continue  # (a cluster's peak bin only)
        c = (b + 0.5) * cycle_s / nb
        sel = _phase_distance(ph, c, cycle_s) <= width_s
        if sel.any():
            c = float(np.mod(c + np.mean(np.angle(np.exp(2j * np.pi * (ph[sel] - c) / cycle_s)))
                             * cycle_s / (2 * np.pi), cycle_s))
            if not any(abs(c - q) < width_s for q in centres):
                centres.append(c)
    if not centres:
        return [], 0.0, 0.0
    d = np.array([_phase_distance(ph, c, cycle_s) for c in centres])
    occupancy = np.max(np.sum(d <= width_s, axis=1)) / cycles
    return centres, float(np.mean(d.min(axis=0) <= width_s)), float(occupancy)


def _branch_dues(tb: np.ndarray, cycle_s: float, lo_s: float, hi_s: float, *,
                 at: np.ndarray | None = None) -> np.ndarray:
    """When a branch's landings are due (s) in each cycle between ``lo_s`` and ``hi_s``
    where none of its landings ``tb`` (sorted, s) was found -- or, given ``at``, in the
    cycles of those times: on the drive's cycle, offset by the median residual of the
    branch's :data:`_DUE_NEIGHBOURS` landings found nearest in cycles (robust to one
    landing found a ringing cycle off, and following a slow drift of the phase)."""
    kb = np.round((tb - tb[0]) / cycle_s).astype(np.int64)
    res = tb - (tb[0] + kb * cycle_s)
    if at is None:
        m = np.arange(int(np.ceil((lo_s - tb[0]) / cycle_s)),
                      int(np.floor((hi_s - tb[0]) / cycle_s)) + 1)
        m = m[~np.isin(m, kb)]
    else:
        m = np.round((np.asarray(at, float) - tb[0]) / cycle_s).astype(np.int64)
    out = np.empty(m.size)
    for i, mi in enumerate(m):
        nearest = np.argsort(np.abs(kb - mi), kind="stable")[:_DUE_NEIGHBOURS]
        out[i] = tb[0] + mi * cycle_s + float(np.median(res[nearest]))
    return out


def _cycle_fit(t, centres, cycle_s, width_s):
    """The cycle (s) and a reference instant (s) of the branches' landings: a straight
    line through the members of the branch with most of them, time against cycle index
    (a recorder's clock off the stated drive stretches the cycle in trace time)."""
    best, t_ref, cyc = -1, float(centres[0]), float(cycle_s)
    for c in centres:
        k = np.round((t - c) / cycle_s)
        near = np.abs(t - (c + k * cycle_s)) <= width_s
        if near.sum() > best:
            best = int(near.sum())
            if near.sum() >= 3 and np.ptp(k[near]) > 0:
                slope, icpt = np.polyfit(k[near], t[near], 1)
                cyc, t_ref = float(slope), float(icpt)
            else:
                t_ref = float(c)
    return cyc, t_ref


def _folded_branches(events: Events, block_s: float, cycle_s: float, t_ref_s: float, known_s,
                     *, alpha: float, exclude_s: float, engine: str = "auto") -> list:
    """Phases (s after ``t_ref_s``, in [0, cycle)) of branches the first pass missed.

    The window energies over their floor, ``S / floor``, outside every detection (from
    ``W`` blocks before its run to ``W`` after), are averaged over the cycles at each
    phase of the drive-locked cycle (blocks of 0.1 ms).  A phase whose mean stands above
    the fold's own spread (median and MAD over the phases) by the normal quantile at
    ``1 - alpha / M`` (``M = cycle / W``, the cycle's independent windows) and lies
    farther than ``exclude_s`` from every branch ``known_s`` (phases after ``t_ref_s``;
    the chatter gap: a click nearer belongs to that branch's impact) holds a landing in
    most cycles, too faint to be detected in any one.  Its phase is the onset of the
    folded block energy's rise there: the first phase, from ``W`` blocks before the
    peak of ``S``, where the block energies' fold reaches half its largest excess (``S``
    sums ``W`` blocks and plateaus over a slow click)."""
    s_, mu, e = events.window_energy, events.floor, events.energy
    w, n = events.window_blocks, events.window_energy.size
    nb = int(round(cycle_s / block_s))
    if nb < 4 * w or n < 2 * nb:
        return []
    lo = np.clip(events.start_block - w, 0, n)
    hi = np.clip(events.end_block + w + 1, 0, n)
    d = np.zeros(n + 1, np.int64)
    np.add.at(d, lo, 1)
    np.add.at(d, hi, -1)
    keep = np.cumsum(d)[:n] == 0
    cnt, tot_f, tot_g, cnt_all, tot_ga = (np.empty(nb) for _ in range(5))
    kernels(engine).fold_cycle(s_, mu, e, keep, float(w), block_s * nb / cycle_s,
                               t_ref_s * nb / cycle_s, nb, cnt, tot_f, tot_g, cnt_all, tot_ga)
    ok = cnt >= 0.5 * n / nb
    if ok.sum() < 4 * w:
        return []
    m = np.maximum(cnt, 1)
    f = np.where(ok, tot_f / m, np.nan)
    g = np.where(ok, tot_g / m, np.nan)
    med = float(np.nanmedian(f))
    mad = 1.4826 * float(np.nanmedian(np.abs(f - med)))
    if not mad > 0:
        return []
    z = np.where(np.isfinite(f), (f - med) / mad, -np.inf)
    bins = np.arange(nb)
    for q in known_s:  # (the known branches' chatter)
        z[_phase_distance(bins * block_s + 0.5 * block_s, q, cycle_s) <= exclude_s] = -np.inf
    z_t = NormalDist().inv_cdf(1.0 - alpha / max(1.0, nb / w))
    ga = tot_ga / np.maximum(cnt_all, 1)

    def half_rise(prof, base, i, before):
        """First bin from ``before`` blocks ahead of ``i`` to ``w`` after where the
        3-block mean of ``prof`` reaches half its largest excess over ``base``."""
        idx = np.arange(i - before - 1, i + w + 2) % nb
        gs = np.convolve(prof[idx], np.ones(3) / 3, "valid") - base
        return i - before + (int(np.flatnonzero(gs >= 0.5 * gs.max())[0]) if gs.max() > 0
                             else before)

    # the rise's onset, calibrated on the known branches: the half-rise of the block
    # energies folded over every block, against each known branch's phase (a click's
    # energy peaks a few blocks after its onset)
    ga_med = float(np.median(ga))
    lag = float(np.median([np.angle(np.exp(2j * np.pi * (half_rise(ga, ga_med, int(q / block_s),
                                                                   2 * w)
                                                           * block_s - q) / cycle_s))
                           * cycle_s / (2 * np.pi) for q in known_s])) if known_s else 0.0
    g_med = float(np.nanmedian(g))
    g = np.where(np.isfinite(g), g, g_med)
    zq = np.where(np.isfinite(z), z, np.inf)  # (masked phases: clicks in most cycles)
    quiet = max(1, int(round(exclude_s / block_s)))
    out = []
    for _ in range(4):
        i = int(np.argmax(z))
        if not z[i] > z_t:
            break
        z[np.arange(i - w, i + w + 1) % nb] = -np.inf
        c = float(np.mod(half_rise(g, g_med, i, w) * block_s - lag, cycle_s))
        # a landing opens a chain: the fold is quiet for the chatter gap before its rise
        ic = int(round(c / block_s))
        if np.median(zq[np.arange(ic - w - quiet, ic - w) % nb]) > 1.0:
            continue
        if all(_phase_distance(c, q, cycle_s) > exclude_s for q in list(known_s) + out):
            out.append(c)
    return out


def _loo_residual(on_s: np.ndarray, cycle_s: float) -> np.ndarray:
    """Each landing's time (s, sorted) less the time :func:`_branch_dues` predicts for its
    cycle from the branch's other landings (its :data:`_DUE_NEIGHBOURS` nearest in
    cycles, itself left out)."""
    kb = np.round((on_s - on_s[0]) / cycle_s).astype(np.int64)
    res = on_s - (on_s[0] + kb * cycle_s)
    out = np.empty(on_s.size)
    for i in range(on_s.size):
        d = np.abs(kb - kb[i]).astype(float)
        d[i] = np.inf
        near = np.argsort(d, kind="stable")[:min(_DUE_NEIGHBOURS, on_s.size - 1)]
        out[i] = res[i] - float(np.median(res[near]))
    return out


@dataclass(frozen=True)
class LockedSettings:
    """Tuning of the drive-locked search (:func:`locked_search`).

    Attributes
    ----------
    half_width_s : float
        Half width (s) of the energy test's window about a due time; due times nearer
        than this to a found impact or a detected click are not searched.
    width_s : float
        Half width (s) of a branch's phase cluster.
    min_locked : float
        Share of the impacts within ``width_s`` of a branch for the state to be
        phase-locked.
    min_occupancy : float
        Share of the cycles a branch's clicks must fill for it to be a branch.
    fold : bool
        Look for branches the first pass missed in the energy folded on the cycle.
    matched_length_s : float
        Length (s) of the matched filter's template.
    matched_half_width_s : float
        Half width (s) of the matched filter's window where a branch's due times
        scatter unknown.
    matched_due_half_width_s : float
        Largest half width (s) of the matched filter's window about a due time.
    """

    half_width_s: float = 1e-3
    width_s: float = 1e-3
    min_locked: float = 0.6
    min_occupancy: float = 0.5
    fold: bool = True
    matched_length_s: float = 4e-3
    matched_half_width_s: float = 0.3e-3
    matched_due_half_width_s: float = 0.15e-3

    def span_s(self, events: Events, fs: float) -> tuple[float, float]:
        """First and last time (s) a window may be centred at in the trace of ``events``."""
        t_end_s = events.energy.size * events.block_samples / fs
        return 2 * self.half_width_s, t_end_s - 2 * self.half_width_s


LOCKED = LockedSettings()
"""The default :class:`LockedSettings`."""


@dataclass(frozen=True)
class _Lock:
    """The impacts' phase-locking: ``cycle_periods`` drive periods of ``cycle_s`` (s);
    the fitted cycle ``fit_cycle_s`` (s) and reference instant ``t_ref_s`` (s); per
    branch its phase ``centres`` (s) and its landings ``members`` (s)."""

    cycle_periods: int
    cycle_s: float
    fit_cycle_s: float
    t_ref_s: float
    centres: list[float]
    members: list[np.ndarray]


@dataclass(frozen=True)
class _Windows:
    """Where landings are due: per window its time ``due_s`` (s) and its branch
    ``owner`` (index into the lock's branches; ``-1 - q`` the fold's ``q``-th); every
    branch's phase ``centres`` (s, the fold's last)."""

    due_s: np.ndarray
    owner: np.ndarray
    centres: list[float]


@dataclass(frozen=True)
class _EnergyTest:
    """Per window its blocks ``lo .. hi - 1``, its first and last block over the
    ``threshold_ratio`` test (-1: none) and its largest ``S / floor`` ``top``."""

    threshold_ratio: float
    lo: np.ndarray
    hi: np.ndarray
    first: np.ndarray
    last: np.ndarray
    top: np.ndarray


@dataclass(frozen=True)
class _MatchedTest:
    """Per window whether the matched filter sees a landing (``seen``), its onset
    (samples, ``seen_at``) and the time (s) the landing was due (``due_s``)."""

    seen: np.ndarray
    seen_at: np.ndarray
    due_s: np.ndarray


@dataclass(frozen=True)
class _Found:
    """Landings found: blocks, peak ``S / floor``, onset (samples; -1: left to
    :func:`.classify.click_features`) and due time (s) of each."""

    start_block: np.ndarray
    end_block: np.ndarray
    peak_ratio: np.ndarray
    onset_sample: np.ndarray
    due_s: np.ndarray

    def take(self, keep: np.ndarray) -> "_Found":
        return _Found(*(getattr(self, f)[keep] for f in
                        ("start_block", "end_block", "peak_ratio", "onset_sample", "due_s")))


def _lock(t: np.ndarray, frequency_hz: float, s: LockedSettings) -> _Lock | None:
    """The phase-locking of the impacts ``t`` (s, sorted) on 1, 2 or 4 drive periods of
    ``1 / frequency_hz`` (Hz): the first for which ``s.min_locked`` of them lie on a
    branch and the strongest branch lands in 70 % of the cycles or more (else None:
    fewer than 8 impacts, no drive, a chaotic state)."""
    if t.size < 8 or not frequency_hz > 0:
        return None
    for n in (1, 2, 4):
        centres, frac, occupancy = _branch_phases(t, n / frequency_hz, s.width_s)
        if centres and frac >= s.min_locked and occupancy >= 0.7:
            break  # (and a branch lands in most cycles: not a period-2n state)
    else:
        return None
    cyc = n / frequency_hz
    cyc_fit, t_ref = _cycle_fit(t, centres, cyc, s.width_s)
    members = [t[np.abs(t - (c + np.round((t - c) / cyc) * cyc)) <= s.width_s]
               for c in centres]
    return _Lock(n, cyc, cyc_fit, t_ref, centres, members)


def _farther_than(x: np.ndarray, ref, d: float) -> np.ndarray:
    """Which of ``x`` lie farther than ``d`` from every one of ``ref`` (all without ``ref``)."""
    if x.size == 0 or ref is None or np.size(ref) == 0:
        return np.ones(x.size, bool)
    r = np.sort(np.asarray(ref, float))
    j = np.searchsorted(r, x)
    return np.minimum(np.abs(x - r[np.clip(j - 1, 0, r.size - 1)]),
                      np.abs(r[np.clip(j, 0, r.size - 1)] - x)) > d


def _due_windows(events: Events, t: np.ndarray, lock: _Lock, fs: float, *, gap_s: float,
                 alpha: float, clicks_s, s: LockedSettings, engine: str) -> _Windows:
    """The cycles where a branch's landing is due and none was found (:func:`_branch_dues`),
    and every cycle of the branches the fold finds (:func:`_folded_branches`), less
    those within ``s.half_width_s`` of an impact ``t`` or a click ``clicks_s`` (s)."""
    lo_s, hi_s = s.span_s(events, fs)
    cyc_fit, t_ref = lock.fit_cycle_s, lock.t_ref_s
    cand, owner = [], []
    for b, tb in enumerate(lock.members):
        if tb.size >= 2:
            d = _branch_dues(tb, cyc_fit, lo_s, hi_s)
            cand += list(d)
            owner += [b] * d.size
    centres = list(lock.centres)
    if s.fold:
        known = [float(np.mod(c - t_ref, cyc_fit)) for c in lock.centres]
        new = _folded_branches(events, events.block_samples / fs, cyc_fit, t_ref, known,
                               alpha=alpha, exclude_s=gap_s, engine=engine)
        for q, p in enumerate(new):
            t0 = t_ref + p
            k = np.arange(np.ceil((lo_s - t0) / cyc_fit), np.floor((hi_s - t0) / cyc_fit) + 1)
            cand += list(t0 + k * cyc_fit)
            owner += [-1 - q] * k.size
            centres.append(float(np.mod(t0, lock.cycle_s)))
    cand, owner = np.asarray(cand), np.asarray(owner, np.int64)
    for ref in (t, clicks_s):
        keep = _farther_than(cand, ref, s.half_width_s)
        cand, owner = cand[keep], owner[keep]
    return _Windows(cand, owner, centres)


def _energy_test(events: Events, due_s: np.ndarray, fs: float, *, alpha: float,
                 s: LockedSettings, engine: str) -> _EnergyTest:
    """The first pass's test (:func:`_kernels._windows_over`) in the windows of
    ``+-s.half_width_s`` about ``due_s`` (s), against the Gamma quantile at
    ``1 - alpha / M``, ``M`` the windows' independent energy windows."""
    bs, w = events.block_samples, events.window_blocks
    block_s = bs / fs
    half = max(1, int(round(s.half_width_s / block_s)))
    m = max(1.0, due_s.size * (2 * half + 1) / w)
    r_t = float(gamma_quantile(1.0 - alpha / m, events.dof))
    n_blk = events.window_energy.size
    # (S_j sums the w blocks from j on: the window from w blocks before)
    mid = [int(round(tc / block_s)) for tc in due_s]
    lo = np.array([max(0, i - half - w) for i in mid], np.int64)
    hi = np.array([min(n_blk, i + half + 1) for i in mid], np.int64)
    first, last, top = np.empty(lo.size, np.int64), np.empty(lo.size, np.int64), np.empty(lo.size)
    kernels(engine).windows_over(events.window_energy, events.floor, int(w), r_t, JUMP_FACTOR,
                                 lo, hi, first, last, top)
    return _EnergyTest(r_t, lo, hi, first, last, top)


def _branch_filter(mf: MatchedFilter, tb: np.ndarray, cycle_s: float, fs: float,
                   due_half: int, kw: dict, every: Callable[[], MatchedFilter]
                   ) -> tuple[MatchedFilter, np.ndarray, np.ndarray]:
    """A branch's filter (its own stack of its landings ``tb`` (s), restacked with
    ``kw``, where 5 or more are placed; else ``every()``, the filter of all the
    landings) and its landings' onsets (samples, sorted) and peak outputs there.

    The branch's landings are placed coherently: each at its cycle's time on the drive's
    cycle, offset by the median residual of all the branch's coarse onsets (a faint
    click's change point strays by ringing cycles), moved by the filter's output folded
    over them, then at the output's peak near there (above :data:`_MF_PLACE_Z`)."""
    on = np.zeros(0, np.int64)
    if tb.size >= 2:
        kb = np.round((tb - tb[0]) / cycle_s)
        lk = tb[0] + kb * cycle_s + float(np.median(tb - tb[0] - kb * cycle_s))
        lk = np.round(lk * fs).astype(np.int64)
        hf = max(1, int(round(_FOLD_PLACE_S * fs)))
        i0 = lk - mf.lead_samples
        v = (i0 - hf >= 0) & (i0 + hf < mf.size)
        if v.any():
            lk = lk + int(np.argmax(np.mean(mf.z_windows(i0[v] - hf, 2 * hf + 1), axis=0))) - hf
        on, z0 = mf.peak_values(lk, due_half)
        on = np.sort(on[z0 > _MF_PLACE_Z])
    fb = (mf.restack(on, **kw) if on.size >= 5 else None) or every()
    if on.size < 2:
        return fb, on, np.zeros(0)
    on, z_on = fb.peak_values(on, due_half)
    o = np.argsort(on)
    return fb, on[o], z_on[o]


def _joint_windows(mf: MatchedFilter, events: Events, t: np.ndarray, lock: _Lock,
                   win: _Windows, fs: float, *, alpha: float, s: LockedSettings
                   ) -> _MatchedTest:
    """The matched filter's test of the windows where a branch's landing is due, each
    branch's windows judged together with the branch (:func:`._matched.landing_posterior`).

    Per branch: its landings found by the first pass, placed by the filter of all the
    landings (:func:`_branch_filter`), make the branch's own template
    (:meth:`.MatchedFilter.restack`: its waveform; the filter of all the landings where
    it has fewer than 5), whose output is scaled by its spread over the segments that
    hold no detection and no window.  The landings placed again by that filter give the
    due times (:func:`_branch_dues`) and the prediction's scatter, each landing against
    its neighbours' prediction (1.4826 MAD of :func:`_loo_residual`): a window spans
    three times that scatter each side, two lags at least and
    ``s.matched_due_half_width_s`` at most (``s.matched_half_width_s`` where fewer than
    2 landings are placed).  A branch the fold found (no landings) is placed from the
    output folded on its cycles, within :data:`_FOLD_PLACE_S` of the fold's phase, and
    searched over the largest width.  Each window's chance of holding no landing comes
    from the mixture of its branch's cycles; a branch's windows are taken in order of
    that chance while its sum (the expected false landings) stays within the branch's
    share of ``alpha``, in proportion to its windows (a phantom branch -- an echo path's
    clicks -- does not spend a real one's); the budget left is spent on the windows
    left, each alone, where its output's peak over the largest width is unlikely over
    noise (:func:`._matched.window_max_sf` within the budget left over those windows: a
    landing far softer than its branch's others, which the mixture's normal law doubts,
    or one whose due time was placed off by part of a ringing cycle).
    """
    cand, owner, cycle_s = win.due_s, win.owner, lock.fit_cycle_s
    lo_s, hi_s = s.span_s(events, fs)
    place_half = max(1, int(round(s.matched_half_width_s * fs)))
    due_half = max(1, int(round(s.matched_due_half_width_s * fs)))
    bs, w = events.block_samples, events.window_blocks
    lead = int(round(0.5e-3 * fs))
    lt = int(round(s.matched_length_s * fs))
    ci = np.round(cand * fs).astype(np.int64)
    outside = (np.concatenate([(events.start_block - w) * bs, ci - lead]),
               np.concatenate([(events.end_block + w + 1) * bs, ci + lt]))
    kw = dict(length_s=s.matched_length_s, sample_rate_hz=fs, outside=outside)
    # (the filter of all the landings restacked outside the detections and windows)
    every = functools.cache(lambda: mf.restack(np.round(t * fs).astype(np.int64), **kw) or mf)
    seen_at = np.zeros(cand.size, np.int64)
    due_s = cand.copy()
    lfdr, tail = np.ones(cand.size), np.ones(cand.size)
    wide_at = np.zeros(cand.size, np.int64)
    for b in np.unique(owner):
        sel = np.flatnonzero(owner == b)
        if b >= 0:
            fb, on, z_on = _branch_filter(mf, lock.members[b], cycle_s, fs, due_half, kw, every)
            h = place_half
            if on.size >= 2:
                due_s[sel] = _branch_dues(on / fs, cycle_s, lo_s, hi_s, at=cand[sel])
                r = _loo_residual(on / fs, cycle_s) if on.size >= 3 else np.zeros(1)
                scatter = 1.4826 * float(np.median(np.abs(r - np.median(r))))
                # (the prediction, a median of the neighbours' residuals, strays less
                # than one landing's placement: by about sqrt(pi / 2 / n) of it)
                h = int(np.clip(np.ceil(3 * scatter * np.sqrt(np.pi / 2 / _DUE_NEIGHBOURS) * fs),
                                1, due_half))
        else:
            fb, z_on, h = every(), np.zeros(0), due_half
            i0 = np.round(cand[sel] * fs).astype(np.int64) - fb.lead_samples
            hf = max(1, int(round(_FOLD_PLACE_S * fs)))
            i0 = i0[(i0 - hf >= 0) & (i0 + hf < fb.size)]
            if i0.size >= 3:
                # the landings' waveform coherent over the branch's cycles
                zf = np.mean(fb.z_windows(i0 - hf, 2 * hf + 1), axis=0)
                due_s[sel] = cand[sel] + (int(np.argmax(zf)) - hf) / fs
            else:
                h = place_half
        d_i = np.round(due_s[sel] * fs).astype(np.int64)
        # (and over the whole search width, for the test of each window alone: a due
        # time placed off by part of a ringing cycle)
        wide_at[sel], z_w, seen_at[sel], z = fb.nested_peaks(d_i, max(h, due_half), h)
        lfdr[sel] = landing_posterior(z, np.full(sel.size, 2 * h + 1), z_on, fb.rate_per_lag)
        tail[sel] = window_max_sf(z_w, 2 * max(h, due_half) + 1, fb.rate_per_lag)
    seen = np.zeros(cand.size, bool)
    for b in np.unique(owner):  # (each branch spends its windows' share of the budget)
        sel = owner == b
        seen[sel] = take_within(lfdr[sel], alpha * sel.sum() / cand.size)
    # the budget left, over the windows left, each alone
    left = alpha - float(np.sum(lfdr[seen]))
    if left > 0 and not seen.all():
        alone = ~seen & (tail <= left / float(np.sum(~seen)))
        seen_at[alone] = wide_at[alone]
        seen |= alone
    return _MatchedTest(seen, seen_at, due_s)


def _found(events: Events, due_s: np.ndarray, energy: _EnergyTest,
           mt: _MatchedTest | None, lead: int) -> _Found:
    """The windows' landings: those over the energy test (their onset the matched
    filter's where it sees the landing: the window's energy rises from up to ``W``
    blocks early, where another click may start), then those the matched filter alone
    sees (their blocks from its onset)."""
    bs, w = events.block_samples, events.window_blocks
    s_, mu, n_blk = events.window_energy, events.floor, events.window_energy.size
    s0, s1, pk, onset, due = [], [], [], [], []
    for i in range(energy.lo.size):
        if energy.hi[i] - energy.lo[i] < 1:
            continue
        j = int(mt.seen_at[i]) - lead if mt is not None and mt.seen[i] else -1
        if energy.first[i] >= 0:
            s0.append(int(energy.first[i]))
            s1.append(int(energy.last[i]))
            pk.append(float(energy.top[i]))
        elif j >= 0:
            blk = min(n_blk - 1, (j + lead) // bs)
            s0.append(blk)
            s1.append(min(n_blk - 1, blk + w - 1))
            pk.append(float(s_[blk] / mu[blk]))
        else:
            continue
        onset.append(j + lead if j >= 0 else -1)
        due.append(mt.due_s[i] if mt is not None else due_s[i])
    return _Found(np.asarray(s0, np.int64), np.asarray(s1, np.int64), np.asarray(pk, float),
                  np.asarray(onset, np.int64), np.asarray(due, float))


def _real_branches(got: _Found, heard_s: np.ndarray, centres: list[float], cycle_s: float,
                   t_end_s: float, s: LockedSettings) -> tuple[_Found, list[float]]:
    """The branches whose cycles the clicks ``heard_s`` (s) fill ``s.min_occupancy`` of or
    more, and the landings ``got`` less those on another branch: a branch is a phase the
    landings recur at in most cycles, not a few bursts' or echoes' clicks that happened
    to share a phase."""
    cycles = max(1.0, t_end_s / cycle_s)
    keep, real = np.ones(got.due_s.size, bool), []
    for c in centres:
        on = heard_s[_phase_distance(heard_s, c, cycle_s) <= s.width_s]
        if np.unique(np.round((on - c) / cycle_s)).size / cycles >= s.min_occupancy:
            real.append(c)
        else:
            keep &= _phase_distance(got.due_s, c, cycle_s) > s.width_s
    return (got, real) if keep.all() else (got.take(keep), real)


def locked_search(events: Events, impact_times_s: np.ndarray, sample_rate_hz: float,
                  frequency_hz: float, *, gap_s: float, alpha: float = 0.01,
                  clicks_s: np.ndarray | None = None, non_echo_s: np.ndarray | None = None,
                  settings: LockedSettings = LOCKED, engine: str = "auto") -> LockedSearch:
    """Landings too faint for :func:`.detect.detect_events`, where the drive says they are due.

    In a periodic state the impacts recur at fixed phases of ``n`` drive periods
    (:func:`_lock`: ``n`` the smallest of 1, 2, 4 for which ``settings.min_locked`` of
    the impacts lie within ``settings.width_s`` of a phase cluster -- a branch, a tenth
    of the cycles or more -- and the strongest branch lands in 70 % of the cycles or
    more; ``min_locked`` leaves room for the mid-flight clicks and bursts taken for
    impacts, which :meth:`LockedSearch.mid_flight` then finds).  Each branch's landings
    follow one another by ``n`` periods; where one is missing, its due time
    (:func:`_due_windows`) is tested, first by its energy (:func:`_energy_test`: the
    window's largest ``S / floor`` within ``settings.half_width_s`` against the Gamma
    quantile at ``1 - alpha / M``, ``M`` now the number of independent windows searched
    -- far fewer than the whole trace's, so the threshold is lower -- with the first
    pass's allowance for an earlier click's ringing), then, where the energy test leaves
    it, by the landings' whitened matched filter (:mod:`._matched`, each branch's
    windows together with the branch: :func:`_joint_windows`), whose output's peak is
    the landing's onset (:attr:`LockedSearch.onset_sample`).  A branch whose cycles hold
    a click that is not an echo in fewer than ``settings.min_occupancy`` of the cycles
    is not one (:func:`_real_branches`): it is dropped with the landings the search
    found on it.  Chaotic states (no phase-locking) are left as they are.

    Parameters
    ----------
    events : Events
        The first pass's detections (:func:`.detect.detect_events`).
    impact_times_s : ndarray
        The first pass's impacts (s).
    sample_rate_hz : float
        The trace's sample rate (Hz).
    frequency_hz : float
        The drive's frequency (Hz).
    gap_s : float
        The chatter gap (s): windows within it of a found impact are not searched, nor
        is a folded branch within it of a known one.
    alpha : float
        False landings per trace the tests allow.
    clicks_s : ndarray, optional
        Clicks the first pass detected and classified (s): windows holding one are not
        searched (an echo or a bead-bead click recurring at a fixed phase is not a
        landing).
    non_echo_s : ndarray, optional
        Clicks that are not echoes (s), with the landings found, for the branches'
        occupancy.
    settings : LockedSettings
        The search's tuning.
    engine : {'auto', 'numba', 'python'}
        Runs the windows' test (:func:`._kernels._windows_over`) or its reference.

    Returns
    -------
    LockedSearch
    """
    s = settings
    t = np.sort(np.asarray(impact_times_s, float))
    fs = float(sample_rate_hz)
    lock = _lock(t, frequency_hz, s)

    def empty(m=0, r=float("nan"), phases=(), mf=None):
        return LockedSearch(replace(events, start_block=np.zeros(0, np.int64),
                                    end_block=np.zeros(0, np.int64), peak_ratio=np.zeros(0)),
                            lock.cycle_periods if lock else None, m, r, tuple(phases),
                            lock.cycle_s if lock else float("nan"), matched=mf)
    if lock is None:
        return empty()
    win = _due_windows(events, t, lock, fs, gap_s=gap_s, alpha=alpha, clicks_s=clicks_s,
                       s=s, engine=engine)
    energy = _energy_test(events, win.due_s, fs, alpha=alpha, s=s, engine=engine)
    mf = mt = None
    if win.due_s.size and events.band_passed is not None:
        mf = matched_filter(events.band_passed, fs, np.round(t * fs).astype(np.int64),
                            length_s=s.matched_length_s)
    if mf is not None:
        mt = _joint_windows(mf, events, t, lock, win, fs, alpha=alpha, s=s)
    got = _found(events, win.due_s, energy, mt, mf.lead_samples if mf is not None else 0)
    heard = np.concatenate([t, got.due_s] + ([np.asarray(non_echo_s, float)]
                                              if non_echo_s is not None else []))
    t_end_s = events.energy.size * events.block_samples / fs
    got, centres = _real_branches(got, heard, win.centres, lock.cycle_s, t_end_s, s)
    if got.due_s.size == 0:
        return empty(int(win.due_s.size), energy.threshold_ratio, centres, mf)
    return LockedSearch(replace(events, start_block=got.start_block, end_block=got.end_block,
                                peak_ratio=got.peak_ratio),
                        lock.cycle_periods, int(win.due_s.size), energy.threshold_ratio,
                        tuple(centres), lock.cycle_s, onset_sample=got.onset_sample,
                        matched=mf, due_s=got.due_s)
