"""From click onsets to block-plate impacts, drive phases, ``T_fl`` and branches.

1. **Plate impacts vs bead-bead clicks.**  A landing of the block starts a cascade
   of clicks lasting a few ms.  Each click carries the spectral centroid of the
   power it adds (:mod:`acoustics.onsets`): plate collisions ring in the plate's
   low modes, bead-bead clicks in the beads' higher ones.  The reference centroid
   of plate collisions is the median over the first clicks of the cascades; a
   click whose centroid exceeds it by more than ``centroid_ratio`` (default 1.6)
   while its amplitude is below half the median cascade-opening click, or whose
   amplitude is below ``min_amplitude_rel`` (default 0.15) of it, is a bead-bead
   click.
2. **Impacts.**  The plate clicks are grouped by the project's one chatter rule,
   :func:`common.impacts.group_impacts` with ``gap_s = 0.1 / f`` by default --
   the rule the simulation uses -- so measured and simulated ``T_fl`` mean the
   same thing.
3. **Timing refinement.**  All impacts of a run ring alike, so their onsets are
   re-measured against each other: a template (the mean of the aligned impact
   waveforms) is matched to each impact -- first its onset alone by normalised
   correlation within +-0.4 ms (no cycle slips), then the whole 1.5 ms by
   correlation to 1/16 sample and a parabola -- and re-averaged.  The absolute
   time is the template's *strike time* (:func:`template_impact_time`): the
   instant from which damped plate modes, heard through the microphone's
   band-pass (data-sheet corners, ``mic_band_hz``) and the conditioning filter,
   best fit the template's first 160 us.  That is the collision instant (the
   middle of the short symmetric contact) -- what the simulation logs -- with the
   microphone's group delay and the contact's rise compensated by the model, not
   by any measured offset.
   **Second passes.**  When the first pass may have missed impacts (the
   amplitude at its threshold is within 1.5x of the weakest impact the state can
   have) and, with f known, the fold does not show it complete
   (:func:`_first_pass_complete`): the drive-locked pass
   (:mod:`acoustics.locked`; it also replaces first-pass onsets that lie beyond
   the re-timing's onset search from its own), or -- without f, or without
   drive-locked phases in the fold -- the matched-filter pass: weak candidates
   (runs of the energy jump, in the band of the impacts' own spectrum, above a
   low threshold) tested with a 5.5 ms template (:func:`detect_weak_impacts`).
4. **Drive phase.**  From the reference channel (a sinusoid at f fitted per
   second, its slow phase drift fitted linearly), or -- without one -- fitted
   from the impacts given f and Gamma: the phase offset for which a completely
   inelastic block (take-off at ``sin phase = 1/Gamma``) best predicts each
   landing from the previous one.  Phases are ``omega t + phi`` with the plate
   at ``z_p = A sin(phase)``.
5. ``T_fl`` = intervals between impacts (:func:`common.impacts.flight_times`),
   branches by :func:`common.impacts.find_branches`.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from beadcol.common.errors import InputError, ParameterError, check_finite
from beadcol.common.impacts import ImpactGrouping, detect_period, find_branches, flight_times, group_impacts
from beadcol.common.runfolder import G_M_S2, read_experiment

from beadcol.acoustics.onsets import OnsetParams, Onsets, _kernels, detect_onsets
from beadcol.acoustics.traces import TraceReader, open_trace

log = logging.getLogger(__name__)

PHASE_METHODS = ("auto", "reference", "inelastic-fit", "none")

IMPACT_COLUMNS = {
    "t_s": "impact time: onset of its first plate collision (s from the first sample)",
    "phase_rad": "drive phase at the impact, in [0, 2 pi); plate at A sin(phase) (NaN if unknown)",
    "amplitude": "peak amplitude of its first click (trace unit)",
    "snr_db": "20 log10(amplitude / noise RMS)",
    "clicks": "number of clicks (plate and bead-bead) in its cascade",
    "clipped": "its first click reached the rails",
}


@dataclass
class FlightTimeResult:
    """Everything the microphone analysis of one run yields.

    Attributes
    ----------
    impacts : DataFrame
        One row per block-plate impact, columns :data:`IMPACT_COLUMNS`.
    clicks : DataFrame
        Every detected click: the onset columns plus ``kind`` (``plate``/``bead``)
        and ``impact`` (index of the impact whose cascade holds it, -1 if none).
    flight_times_s : ndarray, shape (K-1,)
        ``T_fl`` between successive impacts (s).
    branches_s : ndarray
        Distinct values ``T_fl`` cycles through (s), :func:`common.impacts.find_branches`.
    period : int or None
        Period of the ``T_fl`` series (:func:`common.impacts.detect_period`).
    sample_rate_hz, duration_s, noise_rms : float
    frequency_hz, gamma : float or None
    gap_s, branch_tol_s : float
        The grouping gap and the branch tolerance used.
    phase_source : str
        ``reference``, ``inelastic-fit`` or ``none``.
    phase_offset_rad : float or None
        Drive phase at t = 0 (first sample).
    phase_fit_rms_s : float or None
        RMS landing-prediction error of the inelastic fit (s).
    template_onset_s : float or None
        Onset of the impact template (s after the window start), None if not refined.
    unit : str
        Trace unit of the amplitudes.
    source : str
        The file analysed.

    Notes
    -----
    ``impacts`` and ``clicks`` are built as DataFrames on first access (the analysis
    hands over numpy columns: a DataFrame costs ~0.5 ms, a few % of a 10-s trace's
    analysis, and ``--json`` needs neither table).
    """

    _impacts: object  # DataFrame, or a dict of numpy columns until first access
    _clicks: object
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
    template_onset_s: float | None = None
    unit: str = ""
    source: str = ""
    params: dict = field(default_factory=dict, repr=False)

    @property
    def impacts(self) -> pd.DataFrame:
        """One row per block-plate impact, columns :data:`IMPACT_COLUMNS`."""
        if not isinstance(self._impacts, pd.DataFrame):
            self._impacts = pd.DataFrame(self._impacts)
        return self._impacts

    @property
    def clicks(self) -> pd.DataFrame:
        """Every detected click (onset columns, ``kind``, ``impact``)."""
        if not isinstance(self._clicks, pd.DataFrame):
            self._clicks = pd.DataFrame(self._clicks)
        return self._clicks

    def _column(self, table: str, name: str) -> np.ndarray:
        """One column as numpy, without building the DataFrame."""
        t = getattr(self, table)
        return t[name].to_numpy() if isinstance(t, pd.DataFrame) else np.asarray(t[name])

    @property
    def n_impacts(self) -> int:
        return int(self._column("_impacts", "t_s").size)

    @property
    def n_clicks(self) -> int:
        return int(self._column("_clicks", "t_s").size)

    def __repr__(self):
        return (f"FlightTimeResult({self.n_impacts} impacts, {self.n_clicks} clicks, "
                f"T_fl mean {self.flight_time_mean_s * 1e3:.3f} ms, "
                f"branches {np.round(self.branches_s * 1e3, 3).tolist()} ms)")

    @property
    def flight_time_mean_s(self) -> float:
        t = self.flight_times_s
        return float(np.mean(t)) if t.size else float("nan")

    @property
    def flight_time_std_s(self) -> float:
        t = self.flight_times_s
        return float(np.std(t, ddof=1)) if t.size > 1 else float("nan")

    def summary(self) -> str:
        lines = [
            "[trace]",
            f"  source           {self.source}",
            f"  sample_rate_hz   {self.sample_rate_hz:g}",
            f"  duration_s       {self.duration_s:.4f}",
            f"  noise_rms        {self.noise_rms:.4g} {self.unit}",
            "[impacts]",
            f"  clicks           {self.n_clicks}",
            f"  impacts          {self.n_impacts}",
            f"  gap_s            {self.gap_s:.6g}",
            f"  phase_source     {self.phase_source}",
        ]
        if self.phase_offset_rad is not None:
            lines.append(f"  phase_offset_rad {self.phase_offset_rad:.4f}")
        if self.n_impacts and self.phase_source != "none":
            ph = self._column("_impacts", "phase_rad")
            lines.append(f"  phase mean (rad) {float(np.angle(np.mean(np.exp(1j * ph)))) % (2 * np.pi):.4f}")
        lines += [
            "[flight times]",
            f"  gamma            {self.gamma:.4f}" if self.gamma is not None else "  gamma            -",
            f"  T_fl mean (s)    {self.flight_time_mean_s:.6f}",
            f"  T_fl std (s)     {self.flight_time_std_s:.6f}",
            f"  period           {self.period if self.period is not None else '-'}",
            f"  branches_s       {[round(float(b), 6) for b in self.branches_s]}",
        ]
        return "\n".join(lines)

    def to_frame(self) -> pd.DataFrame:
        """The impacts with their following flight time (``t_fl_s``, NaN for the last)."""
        df = self.impacts.copy()
        t = np.full(len(df), np.nan)
        t[: self.flight_times_s.size] = self.flight_times_s
        df["t_fl_s"] = t
        return df

    def to_dict(self) -> dict:
        """The ``--json`` object."""
        return {
            "source": self.source, "sample_rate_hz": self.sample_rate_hz,
            "duration_s": self.duration_s, "unit": self.unit, "noise_rms": self.noise_rms,
            "clicks": self.n_clicks, "impacts": self.n_impacts,
            "frequency_hz": self.frequency_hz, "gamma": self.gamma, "gap_s": self.gap_s,
            "flight_time_mean_s": self.flight_time_mean_s,
            "flight_time_std_s": self.flight_time_std_s,
            "flight_times_s": self.flight_times_s, "branches_s": self.branches_s,
            "branch_tol_s": self.branch_tol_s, "period": self.period,
            "phase_source": self.phase_source, "phase_offset_rad": self.phase_offset_rad,
            "phase_fit_rms_s": self.phase_fit_rms_s, "impact_times_s": self._column("_impacts", "t_s"),
            "impact_phases_rad": self._column("_impacts", "phase_rad"),
        }


# --------------------------------------------------------------------------------------
# classification and grouping
# --------------------------------------------------------------------------------------
def _col(tab, name: str) -> np.ndarray:
    """Column ``name`` of a click table: a DataFrame, or (inside :func:`analyse_trace`,
    which builds its DataFrames only at the end) a dict of numpy columns."""
    v = tab[name]
    return v if isinstance(v, np.ndarray) else v.to_numpy()


def _sorted_columns(cols: dict, add: dict | None = None) -> dict:
    """The columns (plus the rows ``add``), stably sorted by ``t_s``."""
    if add is not None:
        cols = {c: np.concatenate([v, add[c]]) for c, v in cols.items()}
    o = np.argsort(cols["t_s"], kind="stable")
    return {c: v[o] for c, v in cols.items()}


def classify_clicks(clicks: pd.DataFrame, gap_s: float, *, centroid_ratio: float = 1.6,
                    min_amplitude_rel: float = 0.15) -> np.ndarray:
    """``'plate'`` or ``'bead'`` for each click (see the module docstring, step 1).

    Parameters
    ----------
    clicks : DataFrame (or a dict of numpy columns)
        Onset table (``t_s``, ``amplitude``, ``centroid_hz``), sorted by time.
    gap_s : float
        The chatter-grouping gap (s).

    Returns
    -------
    ndarray of str, shape (len(clicks),)
    """
    t = _col(clicks, "t_s")
    n = t.size
    kind = np.full(n, "plate", dtype=object)
    if n == 0:
        return kind.astype(str)
    firsts = group_impacts(t, gap_s)
    cen = _col(clicks, "centroid_hz")
    amp = _col(clicks, "amplitude")
    c_ref = np.nanmedian(cen[firsts]) if np.any(np.isfinite(cen[firsts])) else np.nan
    a_ref = np.median(amp[firsts])
    if np.isfinite(c_ref):
        # high-pitched *and* weaker than a landing: a plate click's centroid window can
        # hold the first bead-bead clicks of its own cascade, so pitch alone is not enough
        kind[np.isfinite(cen) & (cen > centroid_ratio * c_ref) & (amp < 0.5 * a_ref)] = "bead"
    kind[amp < min_amplitude_rel * a_ref] = "bead"
    return kind.astype(str)


# --------------------------------------------------------------------------------------
# template refinement of impact onsets
# --------------------------------------------------------------------------------------
def _gather_windows(get, n_samples: int, starts: np.ndarray, length: int,
                    chunk: int = 1 << 20, lead: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Raw windows ``[start, start + length)`` of the trace, read chunk by chunk.

    The first ``lead`` samples of a window (conditioning run-in) may lie before
    the trace: they repeat its first sample.  Returns the windows (K, length) and
    a mask of those whose rest lies inside the trace.
    """
    k = starts.size
    out = np.zeros((k, length))
    ok = (starts + lead >= 0) & (starts + length <= n_samples)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return out, ok
    order = idx[np.argsort(starts[idx], kind="stable")]
    j = 0
    while j < order.size:
        c0 = max(0, int(starts[order[j]]))
        c1 = min(n_samples, c0 + chunk + length)
        sel = [order[j]]
        j += 1
        while j < order.size and starts[order[j]] + length <= c1:
            sel.append(order[j])
            j += 1
        block = np.asarray(get(c0, c1), dtype=np.float64)
        sel = np.asarray(sel)
        pos = np.maximum((starts[sel] - c0)[:, None] + np.arange(length)[None, :], 0)
        out[sel] = block[pos]
    return out, ok


def conditioned_windows(get, n_samples: int, sos: np.ndarray, starts: np.ndarray, length: int,
                        lead: int = 256, chunk: int = 1 << 20,
                        engine: str = "auto", out: np.ndarray | None = None,
                        partial: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Band-passed windows ``[start, start + length)`` of the trace, read chunk by chunk.

    Each window is preceded by ``lead`` samples of filter run-in (before the trace:
    its first sample repeated), whose mean is removed first; then ``sos`` filters it
    from rest.  One kernel pass per chunk (no raw copy of the windows).  Returns the
    windows (K, length) -- zero where the window leaves the trace -- and a mask of
    those inside it (``start >= 0`` and ``start + length <= n_samples``).  ``out``: a
    float64 array (K, length) to write the windows into (returned).  ``partial``: a
    window that leaves the trace holds what lies inside it (else it is all zero).
    """
    k = _kernels(engine)
    starts = np.asarray(starts, np.int64)
    ok = (starts >= 0) & (starts + length <= n_samples)
    if out is None:
        out = np.zeros((starts.size, length))
    else:
        if out.shape != (starts.size, length) or out.dtype != np.float64 \
                or not out.flags.c_contiguous:
            raise ParameterError(f"out: expected a C-contiguous float64 array of shape "
                                 f"({starts.size}, {length}), got {out.dtype} {out.shape}")
        out[~ok] = 0.0
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return out, ok
    order = idx[np.argsort(starts[idx], kind="stable")]
    ends = starts[order] + length  # (ascending)
    sos = np.ascontiguousarray(sos, dtype=np.float64)
    j = 0
    while j < order.size:
        c0 = max(0, int(starts[order[j]]) - lead)
        c1 = min(n_samples, c0 + chunk + lead + length)
        # the windows that end inside this chunk (at least the first)
        j1 = max(j + 1, int(np.searchsorted(ends, c1, side="right")))
        sel = order[j:j1]
        block = np.ascontiguousarray(get(c0, c1), dtype=np.float64)
        offs = np.ascontiguousarray(starts[sel] - c0)
        if sel.size == out.shape[0] and np.all(sel[1:] > sel[:-1]):
            k["cond_windows"](block, offs, lead, sos, out)  # (all rows, in order: in place)
        else:
            res = np.empty((sel.size, length))
            k["cond_windows"](block, offs, lead, sos, res)
            out[sel] = res
        j = j1
    if partial:
        # windows leaving the trace: what lies inside, filtered as a whole window is (run-in
        # before the trace: its first sample repeated; past its end: its last), zero outside
        from beadcol.acoustics.onsets import _filter_rows
        for i in np.flatnonzero(~ok & (starts < n_samples) & (starts + length > 0)):
            a0, s0 = int(starts[i]) - lead, int(starts[i])
            seg = np.asarray(get(max(0, a0), min(n_samples, s0 + length)), dtype=np.float64)
            raw = np.empty(lead + length)
            head = max(0, -a0)
            raw[:head] = seg[0]
            raw[head:head + seg.size] = seg
            raw[head + seg.size:] = seg[-1]
            raw -= raw[:lead].mean()
            y = _filter_rows(sos, raw[None, :], k)[0, lead:]
            q = s0 + np.arange(length)
            y[(q < 0) | (q >= n_samples)] = 0.0
            out[i] = y
    return out, ok


def _mode_frequencies(template: np.ndarray, i0: int, fs: float, band_hz, n_modes: int,
                      span: int) -> np.ndarray:
    """The ``n_modes`` strongest spectral peaks of ``template[i0:i0+span]`` inside the band."""
    seg = template[i0:i0 + span]
    if seg.size < 8:
        return np.zeros(0)
    nfft = 1 << 13
    spec = np.abs(np.fft.rfft((seg - seg.mean()) * np.hanning(seg.size), nfft))
    f = np.fft.rfftfreq(nfft, 1.0 / fs)
    lo = band_hz[0]
    hi = band_hz[1] if band_hz[1] is not None else 0.45 * fs
    ok = (f >= lo) & (f <= hi)
    peak = np.zeros(spec.size, bool)
    peak[1:-1] = (spec[1:-1] > spec[:-2]) & (spec[1:-1] >= spec[2:])
    idx = np.flatnonzero(peak & ok)
    if idx.size == 0:
        return np.zeros(0)
    idx = idx[np.argsort(spec[idx])[::-1]]
    keep = [i for i in idx if spec[i] >= 0.05 * spec[idx[0]]][:n_modes]
    return np.sort(f[keep])


_MIC_SOS: dict = {}


def _mic_sos(band, fs):
    if (band, fs) not in _MIC_SOS:
        from beadcol.acoustics._filters import butter2_sos  # (= scipy.signal.butter, to the bit)
        _MIC_SOS[(band, fs)] = butter2_sos(fs, *band)
    return _MIC_SOS[(band, fs)]


def template_impact_time(template: np.ndarray, sample_rate_hz: float, t_guess: float, *,
                         band_hz=(1000.0, None), mic_band_hz=(20.0, 20_000.0),
                         n_modes: int = 3, fit_pre: int = 12, fit_post: int = 8,
                         decay_s: float = 2e-3, up: int = 16, max_lead_s: float = 30e-6,
                         engine: str = "auto") -> float | None:
    """Impact time within the template: the instant the plate's modes were struck.

    The forward model of one impact: each plate mode m rings as
    ``A_m exp(-t/decay) sin(2 pi f_m (t - t_c))`` from ``t_c`` on, heard through the
    microphone's band-pass (2nd-order Butterworth at ``mic_band_hz``, the
    microphone's data-sheet band) and the analyser's own conditioning filter.
    ``t_c`` is the collision instant -- the middle of the short, symmetric contact,
    to second order in (contact time x frequency) -- and what an event-driven
    simulation calls the collision time.  The mode frequencies are the strongest
    peaks of the template's spectrum; ``t_c`` is fitted (grid of 1/``up`` sample
    from ``max_lead_s`` before to half a sample after the first audible rise
    ``t_guess`` -- the strike precedes the rise by the microphone's group delay and
    half the contact, some 20 us -- parabola through the best residuals) with the
    real amplitudes ``A_m`` and a constant free (linear least squares), on the
    ``fit_pre`` samples before and ``fit_post`` after ``t_c`` -- before the first
    bead-bead click of the cascade (about 100 us after the landing).  This timing
    thus compensates the microphone's group delay and the contact's rise, and uses
    nothing of the true times.

    Returns
    -------
    float or None
        ``t_c`` in samples from the template's first sample; None when no mode is
        found.
    """
    from beadcol.acoustics.onsets import _band_sos
    fs = sample_rate_hz
    f_m = _mode_frequencies(template, int(max(0, round(t_guess))), fs, band_hz, n_modes,
                            int(round(1e-3 * fs)))
    if f_m.size == 0:
        return None
    lead = 2  # the responses are causal: zero before the strike, whatever the lead
    mic = _mic_sos(tuple(map(float, mic_band_hz)), float(fs * up))
    lo_c, hi_c = t_guess - max_lead_s * fs, t_guess + 0.5
    if engine != "python":
        # (the same model and fit in one kernel: _kernels._strike_rss)
        from beadcol.acoustics._kernels import _strike_rss
        n0_lo, n0_hi = int(np.floor(lo_c)) - 1, int(np.ceil(hi_c)) + 1
        n_max = max(0, n0_hi - n0_lo) * up
        tc, rs = np.empty(n_max), np.empty(n_max)
        cnt = _strike_rss(np.ascontiguousarray(template, dtype=np.float64),
                          np.ascontiguousarray(f_m, dtype=np.float64), float(fs), int(up), lead,
                          int(fit_pre), int(fit_post), float(decay_s), np.ascontiguousarray(mic),
                          np.ascontiguousarray(_band_sos(fs, *band_hz)), n0_lo, n0_hi, tc, rs)
        return _strike_pick(tc[:cnt], rs[:cnt], lo_c, hi_c, up)
    from scipy.signal import sosfilt  # (the python engine's reference)
    nb = fit_pre + fit_post + 8
    fs_u = fs * up
    # high-rate responses of each mode to a strike at fine offset phi (phi / up samples)
    j = np.arange(up * (lead + nb))
    phis = np.arange(up)
    tau = (j[None, :] - (lead + fit_pre) * up - phis[:, None]) / fs_u      # (up, J)
    resp = np.where(tau[None] >= 0, np.exp(-np.clip(tau[None], 0, None) / decay_s)
                    * np.sin(2 * np.pi * f_m[:, None, None] * tau[None]), 0.0)   # (M, up, J)
    resp = sosfilt(mic, resp, axis=-1)[..., ::up]                         # (M, up, lead + nb)
    resp = sosfilt(_band_sos(fs, *band_hz), resp, axis=-1)[..., lead:lead + fit_pre + fit_post + 1]
    m = f_m.size
    nfit = fit_pre + fit_post + 1
    basis = np.concatenate([resp.transpose(1, 2, 0), np.ones((up, nfit, 1))], axis=2)  # (up, n, M+1)
    gram_inv = np.linalg.pinv(np.einsum("pni,pnj->pij", basis, basis))
    cands, rss = [], []
    for n0 in range(int(np.floor(lo_c)) - 1, int(np.ceil(hi_c)) + 1):
        a = n0 - fit_pre
        if a < 0 or a + nfit > template.size:
            continue
        yv = template[a:a + nfit]
        bty = np.einsum("pni,n->pi", basis, yv)
        coef = np.einsum("pij,pj->pi", gram_inv, bty)
        r = yv @ yv - np.einsum("pi,pi->p", coef, bty)
        cands.append(n0 + phis / up)
        rss.append(r)
    if not cands:
        return None
    return _strike_pick(np.concatenate(cands), np.concatenate(rss), lo_c, hi_c, up)


def _strike_pick(tc, rs, lo_c, hi_c, up):
    """The strike time of :func:`template_impact_time`: the grid point of least
    residual within ``[lo_c, hi_c]``, refined by a parabola; None when there is none."""
    if tc.size == 0:
        return None
    inside = (tc >= lo_c) & (tc <= hi_c)
    tc, rs = tc[inside], rs[inside]
    if tc.size == 0:
        return None
    order = np.argsort(tc)
    tc, rs = tc[order], rs[order]
    b = int(np.argmin(rs))
    t = float(tc[b])
    if 0 < b < rs.size - 1:
        den = rs[b - 1] - 2 * rs[b] + rs[b + 1]
        if den > 0:
            t += 0.5 * (rs[b - 1] - rs[b + 1]) / den / up
    return t


def _significant_slips(sub: np.ndarray, tmpl: np.ndarray, d: np.ndarray, r: int, keep: int,
                       pre: int, good: np.ndarray, *, z_min: float) -> np.ndarray:
    """The onset search's lags ``d`` with the insignificant ones set to 0.

    A lag beyond ``keep`` samples (what the full-template correlation corrects
    anyway) moves an onset by about a period of the ringing, where the
    normalised correlation ``v(k)`` of :func:`acoustics._kernels._ncc_lag` has
    another peak of nearly the same height.  At low SNR noise decides between the
    two (a correct first-pass onset moved 0.32 ms at 13 dB), so the move is kept
    only when ``v(d) - v(0)`` exceeds ``z_min`` standard deviations of what white
    noise of the windows' level gives that difference:
    ``sigma * ||T(. - d) - T|| / sqrt(mean window energy)``.  ``sigma**2`` is the
    median (over the ``good`` rows) mean square of the first ``r + pre // 2``
    samples of each row (before the first-pass onset).
    """
    big = np.flatnonzero(np.abs(d) > keep)
    if big.size == 0:
        return d
    L = tmpl.size
    noise_var = float(np.median(np.mean(sub[good, : r + pre // 2] ** 2, axis=1)))
    out = d.copy()
    for i in big:
        a, b = sub[i, r:r + L], sub[i, r + d[i]:r + d[i] + L]
        ea, eb = float(a @ a), float(b @ b)
        if not (ea > 0 and eb > 0):
            out[i] = 0
            continue
        dv = float(tmpl @ b) / math.sqrt(eb) - float(tmpl @ a) / math.sqrt(ea)
        s = abs(int(d[i]))
        diff = np.zeros(L + s)  # T(. - d) - T on the union of the two supports
        if d[i] > 0:
            diff[:L] -= tmpl
            diff[s:] += tmpl
        else:
            diff[s:] -= tmpl
            diff[:L] += tmpl
        sd = math.sqrt(noise_var) * float(np.linalg.norm(diff)) / math.sqrt(0.5 * (ea + eb))
        if not dv > z_min * sd:
            out[i] = 0
    return out


def refine_impact_times(get, n_samples: int, sample_rate_hz: float, t_s: np.ndarray, *,
                        band_hz: tuple[float, float | None] = (1000.0, None),
                        pre_s: float = 0.5e-3, post_s: float = 1.0e-3, search_s: float = 0.1e-3,
                        detect_post_s: float = 5e-3, detect_template: bool = False,
                        onset_search_s: float = 0.4e-3,
                        onset_post_s: float = 1.0e-3,
                        iterations: int = 2, params: OnsetParams | None = None,
                        timing: str = "strike", mic_band_hz=(20.0, 20_000.0),
                        pinned: np.ndarray | None = None,
                        pinned_group: np.ndarray | None = None, slip_z: float = 3.0,
                        engine: str = "auto") -> tuple[np.ndarray, np.ndarray, float | None, dict]:
    """Re-time impacts against their common template (module docstring, step 3).

    Parameters
    ----------
    get : callable ``(start, stop) -> ndarray``
        Raw samples of the microphone channel.
    n_samples : int
    sample_rate_hz : float
    t_s : ndarray, shape (K,)
        First-pass onsets (s from the first sample).
    band_hz : (low, high or None)
        Conditioning band (as in :func:`acoustics.onsets.detection_band`).
    pre_s, post_s : float
        Template window before and after the onset (s).
    search_s : float
        Largest correction of a first-pass onset by the full template (s).
    onset_search_s, onset_post_s : float
        Before that, each onset is moved by up to ``onset_search_s`` to the best match
        of the template's onset (``pre_s`` of silence and ``onset_post_s`` of the
        click): the cure for cycle slips, a first-pass onset one period of the
        ringing off (0: no such search).
    pinned : bool array, shape (K,), optional
        Impacts left out of that onset search (their onsets already come from a
        matched filter over several ms, e.g. the drive-locked pass: the 1-ms onset
        piece alone is less reliable at low SNR), and aligned to the template within
        +-1 sample only, not ``search_s`` (its correlation's side peaks a ringing period
        away win on noise for faint landings).
    pinned_group : int array, shape (K,), optional
        For pinned impacts, the drive-locked phase (row) each came from (-1: none).  A
        group of at least 8 is moved as one by the onset search (the mean of its
        windows against the template's onset): the pass times a row's landings against
        its own template, whose onset a faint branch's noisy template can misplace by
        several samples for every landing of the row at once (Gamma 4.6, 10 dB, 2 of
        30 draws: every weak landing 170-220 us early).
    slip_z : float
        A move of the onset search beyond ``search_s`` (about a period of the
        ringing) is kept only when its gain in normalised correlation is this many
        noise standard deviations (:func:`_significant_slips`); else the first-pass
        onset stays (0: every move kept, as before).

    Returns
    -------
    t_refined_s : ndarray, shape (K,)
    template : ndarray
        The mean impact waveform (conditioned), starting ``pre_s`` before its onset.
    template_onset_s : float or None
        Onset within the template (s); None when fewer than 3 impacts.
    fit : dict
        ``amplitude`` (K,) least-squares scale of the template in each window,
        ``rho`` (K,) correlation coefficient, ``good`` (K,) bool, with
        ``detect_template`` also ``detect_template`` (the same average over ``pre_s + detect_post_s``, the
        matched filter of :func:`detect_weak_impacts`), ``pre`` (samples before the
        first-pass onset in both templates) and ``t_c`` (impact time in the
        templates, samples).
    """
    from beadcol.acoustics.onsets import _band_sos
    fs = sample_rate_hz
    t = np.asarray(t_s, float).copy()
    k_imp = t.size
    pre = int(round(pre_s * fs))
    post = int(round(post_s * fs))
    lead = 256  # samples of conditioning before each window (causal filter settles)
    L = pre + post
    empty = {"amplitude": np.zeros(k_imp), "rho": np.zeros(k_imp), "good": np.zeros(k_imp, bool)}
    if k_imp < 3:
        return t, np.zeros(0), None, empty
    k = _kernels(engine)
    sos = _band_sos(fs, *band_hz)
    pin_mask = np.asarray(pinned, bool) if pinned is not None else None
    R = max(1, int(round(search_s * fs)))
    starts = np.round(t * fs).astype(np.int64) - pre
    L_det = pre + int(round(detect_post_s * fs))
    ext = max(0, L_det - L) if detect_template else 0
    r2 = int(round(onset_search_s * fs))
    wins_all, ok = conditioned_windows(get, n_samples, sos, starts - R - r2,
                                       L + ext + 2 * (R + r2), lead, engine=engine,
                                       partial=True)
    # a landing whose window leaves the trace (its first or last ms) is not averaged into
    # the template, but aligned to it on what lies inside: its onset 2 samples in and
    # 0.3 ms of it after the onset
    edge = (~ok & (starts + pre + R >= 2)
            & (starts + pre + R + int(round(0.3e-3 * fs)) <= n_samples))
    wins = np.ascontiguousarray(wins_all[:, r2:r2 + L + 2 * R])
    amp = np.max(np.abs(wins[:, R:R + L]), axis=1)
    good = ok & (amp > 0)
    if good.sum() < 3:
        return t, np.zeros(0), None, empty
    shift = np.zeros(k_imp)
    template = np.zeros(L)
    a_fit, rho = np.zeros(k_imp), np.zeros(k_imp)
    if r2 > 0:
        # cycle slips: a first-pass onset a whole period of the ringing off.  Search
        # +-onset_search_s with the template's onset alone (its first ``onset_post_s``),
        # which -- unlike the ringing -- does not repeat itself a period later, by
        # normalised correlation (which penalises sound where the template is silent).
        k["align"](wins, good, shift, R, template)
        lo_ = pre + int(round(onset_post_s * fs))
        sub = np.ascontiguousarray(wins_all[:, R:R + lo_ + 2 * r2])
        d = np.zeros(k_imp, np.int64)
        k["ncc"](sub, np.ascontiguousarray(template[:lo_]), r2, d)
        d = np.where(good, d, 0)
        d = _significant_slips(sub, template[:lo_], d, r2, R, pre, good, z_min=slip_z)
        if pin_mask is not None:
            d = np.where(pin_mask, 0, d)
            if pinned_group is not None:
                pg = np.where(pin_mask & good, np.asarray(pinned_group, np.int64), -1)
                for g_ in np.unique(pg[pg >= 0]):
                    mem = np.flatnonzero(pg == g_)
                    if mem.size < 8:
                        continue
                    d_g = np.zeros(1, np.int64)
                    k["ncc"](np.ascontiguousarray(sub[mem].mean(axis=0)[None, :]),
                             np.ascontiguousarray(template[:lo_]), r2, d_g)
                    d[mem] = d_g[0]
        starts = starts + d
        rows = (r2 + d)[:, None] + np.arange(L + ext + 2 * R)[None, :]
        wins_long = np.take_along_axis(wins_all, rows, axis=1)
    else:
        wins_long = wins_all
    wins = np.ascontiguousarray(wins_long[:, :L + 2 * R])
    # impacts whose onsets come from the drive-locked pass's matched filter (``pinned``)
    # are aligned within +-1 sample only: sub-sample placement on the common template,
    # but not the +-R search, whose correlation peaks a ringing period away (~75 us) win
    # on noise for faint landings (Gamma 4.6, 10 dB: 101 of 1792 weak landings moved
    # from < 50 us to 50-100 us off)
    pin = (np.flatnonzero(pin_mask & good) if pin_mask is not None and R > 1
           else np.zeros(0, np.int64))
    for _ in range(iterations):
        k["align"](wins, good, shift, R, template)
        new = np.zeros(k_imp)
        k["xcorr_gemm"](wins, template, R, 8, new, a_fit, rho)
        if pin.size:
            sp, ap, rp = np.zeros(pin.size), np.zeros(pin.size), np.zeros(pin.size)
            k["xcorr_gemm"](np.ascontiguousarray(wins[pin, R - 1:R + 1 + L]), template, 1, 8,
                            sp, ap, rp)
            new[pin], a_fit[pin], rho[pin] = sp, ap, rp
        shift = np.where(good, new, 0.0)
    k["align"](wins, good, shift, R, template)
    # the template's onset: AIC + hinge fit on its (high-SNR) samples
    p = params or OnsetParams()
    kk = k["aic"](np.ascontiguousarray(template[: pre + post // 2]), max(2, pre // 2),
                  min(pre + post // 2 - 2, pre + int(0.1e-3 * fs)))
    # ... but not after the rise: the AIC split of so short a stretch after the onset can
    # fall past the click's first peak (a common +40 us offset on every impact at
    # Gamma = 4.6, where the averaged template's first peak is one sample after the
    # rise); at most one sample before the first sample reaching a quarter of the peak
    # of the template's first 0.2 ms after the onset
    a0 = max(2, pre // 2)
    head = np.abs(template[a0:pre + max(4, int(round(0.2e-3 * fs)))])
    if head.size and head.max() > 0:
        cross = a0 + int(np.argmax(head >= 0.25 * head.max()))
        kk = min(int(kk), max(a0, cross - 1))
    hp = max(4, int(round(p.pre_s * fs)))
    po = max(2, int(round(p.post_s * fs)))
    f0, f1 = max(0, kk - hp), kk + po + 1
    seg = np.ascontiguousarray(template[f0:f1])
    coef = np.zeros(3 + p.rise_order)
    t_on = f0 + k["hinge"](seg, np.ones(seg.size), float(kk - f0 - 2), float(kk - f0 + 1.5), 0.05,
                           3, p.rise_order, coef)
    # ... and not more than 20 us before the first sample reaching 15 % of that early peak:
    # a noise bump of the template itself (its windows' noise averaged, ~4-5 of its own
    # sigma, 10-13 % of the peak, 3-4 samples before the rise) drew the hinge and the
    # strike fit onto it -- every impact of the trace 90-120 us early (Gamma 5.6, 12 dB,
    # 2 of 60 draws); a rise is at most ~0.5 sample before that crossing at 50 kHz
    if head.size and head.max() > 0:
        c15 = a0 + int(np.argmax(head >= 0.15 * head.max()))
        t_on = max(t_on, c15 - max(1.0, 20e-6 * fs))
    if timing == "strike":
        t_c = template_impact_time(template, fs, t_on, band_hz=band_hz, mic_band_hz=mic_band_hz,
                                   engine=engine)
        if t_c is not None:
            t_on = t_c
    t_new = t.copy()
    t_new[good] = (starts[good] + shift[good] + t_on) / fs
    if edge.any():
        ie = np.flatnonzero(edge)
        sh_e, a_e, r_e = np.zeros(ie.size), np.zeros(ie.size), np.zeros(ie.size)
        k["xcorr_gemm"](np.ascontiguousarray(wins[ie]), template, R, 8, sh_e, a_e, r_e)
        t_new[ie] = (starts[ie] + sh_e + t_on) / fs
    fit = {"amplitude": a_fit, "rho": rho, "good": good, "pre": pre, "t_c": t_on}
    if detect_template:
        det = np.zeros(L_det)
        k["align"](np.ascontiguousarray(wins_long), good, shift, R, det)
        fit["detect_template"] = det
    return t_new, template, t_on / fs, fit


def detect_weak_impacts(get, n_samples: int, sample_rate_hz: float, cand_idx: np.ndarray,
                        template: np.ndarray, pre: int, t_c: float, *,
                        band_hz=(1000.0, None), search: int | None = None,
                        threshold=7.0, min_amplitude: float = 0.0,
                        n_noise: int = 400, avoid_idx: np.ndarray | None = None,
                        noise_power: float | None = None, quiet_ratio: float = 2.0,
                        quiet_s: float = 1e-3,
                        engine: str = "auto") -> dict:
    """Second detection pass: the average impact as a matched filter on weak candidates.

    Each candidate (a sample index where the jump statistic passed a *low*
    threshold) is correlated with ``template`` -- the mean waveform of the
    confidently detected impacts, conditioned like them -- over lags of
    ``+-search`` samples.  The score is the correlation peak over the matched
    filter's noise level, the robust spread (1.4826 x median absolute value) of
    the same correlation at ``n_noise`` evenly spaced positions of the trace (those
    within 8 ms after an index of ``avoid_idx``, the known impacts, left out); a
    candidate is an impact when its score exceeds ``threshold`` (a scalar, or one
    per candidate), its
    least-squares amplitude (in units of the template) exceeds ``min_amplitude``
    and the ``quiet_s`` before its onset are quiet -- mean power below ``quiet_ratio``
    x ``noise_power`` (the conditioned noise power) and below that of the 1 ms
    after it: a landing follows a silent flight, whereas the filter also matches
    the decaying ringing of an earlier landing.

    Returns
    -------
    dict
        ``t_s`` (impact times, s, timed like the template's own impacts),
        ``score``, ``amplitude`` (template units) and ``index`` of the accepted
        candidates; ``noise`` the matched filter's noise level.
    """
    from beadcol.acoustics.onsets import _band_sos, _filter_rows
    fs = sample_rate_hz
    k = _kernels(engine)
    sos = _band_sos(fs, *band_hz)
    L = template.size
    lead = 256
    r = int(search if search is not None else max(4, round(1.0e-3 * fs)))
    out = {"t_s": np.zeros(0), "score": np.zeros(0), "amplitude": np.zeros(0),
           "index": np.zeros(0, np.int64), "noise": float("nan")}
    ee = float(template @ template)
    if ee <= 0 or n_samples < 4 * (L + lead):
        return out
    # noise level of the matched filter: robust spread at evenly spaced positions, away
    # from the known impacts' ringing
    pos = np.linspace(lead, n_samples - L - 1, n_noise).astype(np.int64)
    if avoid_idx is not None and len(avoid_idx):
        av = np.sort(np.asarray(avoid_idx, np.int64))
        j = np.searchsorted(av, pos + L, side="right") - 1
        near = (j >= 0) & (pos - av[np.maximum(j, 0)] < int(8e-3 * fs))
        if (~near).sum() >= 50:
            pos = pos[~near]
    raw, ok = _gather_windows(get, n_samples, pos - lead, lead + L)
    raw -= raw[:, :lead].mean(axis=1, keepdims=True)
    c0 = _filter_rows(sos, raw, k)[ok, lead:] @ template
    noise = 1.4826 * float(np.median(np.abs(c0)))
    out["noise"] = noise
    cand = np.asarray(cand_idx, np.int64)
    if cand.size == 0 or not noise > 0:
        return out
    starts = cand - pre - r
    q = max(4, int(round(quiet_s * fs)))
    raw, ok = _gather_windows(get, n_samples, starts - q - lead, lead + q + L + 2 * r, lead=lead)
    raw -= raw[:, :lead].mean(axis=1, keepdims=True)
    full = _filter_rows(sos, raw, k)[:, lead:]
    wins = np.ascontiguousarray(full[:, q:])
    shift, amp, rho = np.zeros(cand.size), np.zeros(cand.size), np.zeros(cand.size)
    k["xcorr"](wins, template, r, 16, shift, amp, rho)
    score = amp * ee / noise
    # a landing comes out of a quiet flight: the ``quiet`` samples before the onset hold
    # noise only (not the ringing of an earlier landing, which the filter also matches)
    on_i = q + np.clip(np.floor(r + shift + t_c - 1).astype(np.int64), 0, wins.shape[1] - 1)
    idx = on_i[:, None] - q + np.arange(q)[None, :]
    p_pre = np.mean(np.take_along_axis(full, idx, axis=1) ** 2, axis=1)
    qa = int(round(1e-3 * fs))
    idx = np.minimum(on_i[:, None] + 1 + np.arange(qa)[None, :], full.shape[1] - 1)
    p_post = np.mean(np.take_along_axis(full, idx, axis=1) ** 2, axis=1)
    quiet = p_post > p_pre  # the power jumps up at the onset (decaying ringing does not)
    if noise_power is not None:
        quiet &= p_pre < quiet_ratio * noise_power
    acc = ok & (score > threshold) & (amp > min_amplitude) & quiet
    t = (starts + r + shift + t_c) / fs
    return {"t_s": t[acc], "score": score[acc], "amplitude": amp[acc], "index": cand[acc],
            "noise": noise}


# --------------------------------------------------------------------------------------
# drive phase
# --------------------------------------------------------------------------------------
def fit_reference_phase(get, n_samples: int, sample_rate_hz: float, frequency_hz: float,
                        *, block_s: float = 1.0, engine: str = "auto",
                        get_step=None) -> tuple[float, float]:
    """Phase of the drive reference ``d(t) = R sin(2 pi f t + phi(t))``.

    Fits a sinusoid at f (plus offset) to each ``block_s`` of the reference channel
    (every q-th sample: 200 per drive period), then ``phi(t) = phi0 + 2 pi df t`` to
    the unwrapped block phases.  ``get_step(start, stop, q)``, when given, reads those
    samples alone (``get(start, stop)[::q]``, without decoding the others).

    Returns
    -------
    phi0_rad : float
        Phase at t = 0 (first sample).
    df_hz : float
        Frequency correction (the drive ran at ``f + df``).
    """
    fs = sample_rate_hz
    w = 2 * np.pi * frequency_hz
    nb = max(int(block_s * fs), int(2 * fs / frequency_hz))
    k = _kernels(engine)
    sums = np.empty(9)
    q = max(1, int(fs / (200 * frequency_hz)))  # 200 points per drive period are plenty
    cw, sw = math.cos(w * q / fs), math.sin(w * q / fs)
    tm, ph, wt = [], [], []
    for a in range(0, n_samples, nb):
        b = min(n_samples, a + nb)
        if b - a < fs / frequency_hz:
            continue
        if get_step is not None:
            d = np.ascontiguousarray(get_step(a, b, q), dtype=np.float64)
        else:
            d = np.ascontiguousarray(np.asarray(get(a, b), dtype=np.float64)[::q])
        k["drive"](d, math.cos(w * a / fs), math.sin(w * a / fs), cw, sw, sums)
        ss, cc, sc, s1, c1, n1, ds, dc, d1 = sums
        m = np.array([[ss, sc, s1], [sc, cc, c1], [s1, c1, n1]])
        try:
            c = np.linalg.solve(m, np.array([ds, dc, d1]))
        except np.linalg.LinAlgError:
            continue
        amp = math.hypot(c[0], c[1])
        if amp <= 0:
            continue
        tm.append((a + 0.5 * q * (d.size - 1)) / fs); ph.append(math.atan2(c[1], c[0])); wt.append(amp)
    if not tm:
        raise InputError("drive reference channel: too short for one period of the drive")
    if max(wt) < 1e-6:
        raise InputError("drive reference channel: no signal at the drive frequency")
    ph = np.unwrap(np.asarray(ph))
    tm = np.asarray(tm)
    if tm.size >= 2:
        slope, phi0 = np.polyfit(tm, ph, 1)
    else:
        slope, phi0 = 0.0, ph[0]
    return float(phi0 % (2 * np.pi)), float(slope / (2 * np.pi))


def _inelastic_next(t_land, omega, gamma, phi0):
    """Predicted next landing of a completely inelastic block after each landing.

    Vectorised over ``t_land`` (s); the plate is at ``A sin(omega t + phi0)`` with
    ``A = gamma g / omega^2``.
    """
    a = gamma * G_M_S2 / omega ** 2
    ph_off = math.asin(1.0 / gamma)
    ph = (omega * t_land + phi0) % (2 * np.pi)
    stuck = np.sin(ph) <= 1.0 / gamma
    t_off = np.where(stuck, t_land + ((ph_off - ph) % (2 * np.pi)) / omega, t_land)
    z0 = a * np.sin(omega * t_off + phi0)
    v0 = a * omega * np.cos(omega * t_off + phi0)
    # march to the first crossing, then bisect
    dt = (2 * np.pi / omega) / 256
    tau = np.full(t_land.shape, dt)
    h = lambda tt: z0 + v0 * tt - 0.5 * G_M_S2 * tt ** 2 - a * np.sin(omega * (t_off + tt) + phi0)
    active = np.ones(t_land.shape, bool)
    for _ in range(256 * 6):
        hv = h(tau)
        active = hv > 0
        if not active.any():
            break
        tau = np.where(active, tau + dt, tau)
    lo, hi = tau - dt, tau
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        pos = h(mid) > 0
        lo = np.where(pos, mid, lo)
        hi = np.where(pos, hi, mid)
    return t_off + 0.5 * (lo + hi)


def fit_inelastic_phase(impact_times_s: np.ndarray, frequency_hz: float, gamma: float,
                        *, max_impacts: int = 60) -> tuple[float, float]:
    """Drive phase at t = 0 from the impacts alone, by the completely inelastic block.

    Returns ``(phi0_rad, rms_s)``: the phase offset minimising the RMS error of each
    landing predicted from the previous one, and that RMS (s).  Meaningful for a
    condensed block (low restitution); the RMS tells how well the model fits.
    """
    t = np.asarray(impact_times_s, float)[: max_impacts + 1]
    if t.size < 3:
        raise ParameterError("impact_times_s: need at least 3 impacts to fit the drive phase")
    if not gamma > 1:
        raise ParameterError(f"gamma: the inelastic phase fit needs Gamma > 1, got {gamma:.4g}")
    w = 2 * np.pi * frequency_hz
    obs = t[1:]

    def cost(phi):
        pred = _inelastic_next(t[:-1], w, gamma, phi)
        e = pred - obs
        return float(np.sqrt(np.mean(e * e)))

    grid = np.linspace(0, 2 * np.pi, 73)[:-1]
    costs = np.array([cost(g) for g in grid])
    b = grid[int(np.argmin(costs))]
    lo, hi = b - 2 * np.pi / 72, b + 2 * np.pi / 72
    gr = (math.sqrt(5) - 1) / 2
    c, d = hi - gr * (hi - lo), lo + gr * (hi - lo)
    fc, fd = cost(c), cost(d)
    for _ in range(40):
        if fc < fd:
            hi, d, fd = d, c, fc
            c = hi - gr * (hi - lo)
            fc = cost(c)
        else:
            lo, c, fc = c, d, fd
            d = lo + gr * (hi - lo)
            fd = cost(d)
    phi = 0.5 * (lo + hi)
    return float(phi % (2 * np.pi)), cost(phi)


# --------------------------------------------------------------------------------------
# the analysis of one trace / run
# --------------------------------------------------------------------------------------
def _phase_distance(x: np.ndarray, sorted_ph: np.ndarray) -> np.ndarray:
    """Circular distance (rad) of each phase in ``x`` to the nearest of ``sorted_ph``."""
    ext = np.concatenate([sorted_ph[-1:] - 2 * np.pi, sorted_ph, sorted_ph[:1] + 2 * np.pi])
    j = np.clip(np.searchsorted(ext, x), 1, ext.size - 1)
    return np.minimum(np.abs(x - ext[j - 1]), np.abs(ext[j] - x))


def _phase_cover(sorted_ph: np.ndarray, half_width: float) -> float:
    """Fraction of the cycle within ``half_width`` of one of ``sorted_ph`` (in [0, 2 pi))."""
    if sorted_ph.size == 0:
        return 0.0
    gaps = np.diff(np.concatenate([sorted_ph, sorted_ph[:1] + 2 * np.pi]))
    return float(np.sum(np.minimum(gaps, 2 * half_width)) / (2 * np.pi))


def _add_weak_impacts(clicks, on, get, trace, fs, gap_s, weak_amplitude_rel, engine, *,
                      phase_fn=None, phase_window_rad: float = 0.05,
                      max_phase_cover: float = 0.1, threshold: float = 7.0,
                      phase_threshold: float = 5.5, mic_band_hz=(20.0, 20_000.0)):
    """The matched-filter pass of :func:`analyse_trace`: weak impacts join the clicks.

    Skipped when the first pass cannot have missed an impact: when the amplitude
    at its detection threshold is below 1/1.5 of the weakest impact the state can
    have (``weak_amplitude_rel`` x the median first-pass impact).  Otherwise the
    template comes from the impacts of the first pass; weak candidates (those of
    the first pass, and those of the energy jump in the impacts' own band) within
    1 ms before or ``gap_s`` after a first-pass impact (its own cascade) are not
    tested.  A candidate needs a matched-filter score of ``threshold``; with a
    drive reference (``phase_fn``, time -> drive phase) and first-pass impacts
    locked to the drive -- the union of ``+-phase_window_rad`` about their phases
    covers at most ``max_phase_cover`` of the cycle, as in any periodic state --
    a candidate at such a phase needs only ``phase_threshold``: it is tested
    against far fewer noise excursions.  Accepted impacts are plate clicks with
    ``score`` the matched-filter score.
    """
    kind = _col(clicks, "kind")
    plate_idx = np.flatnonzero(kind == "plate")
    tt = _col(clicks, "t_s")
    t_imp = tt[plate_idx[group_impacts(tt[plate_idx], gap_s)]]
    if t_imp.size < 3 or on.weak_index.size == 0:
        return clicks
    if not _first_pass_may_miss(clicks, on, gap_s, weak_amplitude_rel):
        log.info("matched-filter pass skipped: the first pass cannot have missed an impact")
        return clicks
    _, _, _, fit = refine_impact_times(get, trace.n_samples, fs, t_imp, band_hz=on.band_hz,
                                       params=on.params, engine=engine, detect_template=True,
                                       mic_band_hz=mic_band_hz)
    if "detect_template" not in fit:
        return clicks
    # weak candidates again, in the band of the impacts' own spectrum (narrower than the
    # first pass's, learned from the first 2 s): less noise for the same ringing
    from beadcol.acoustics.onsets import detect_candidates, template_band
    band2 = template_band(fit["detect_template"], fs, within=on.band_hz)
    extra = detect_candidates(get, trace.n_samples, fs, band2, window_s=4 * on.params.window_s,
                              threshold=0.75 * on.params.weak_threshold, ratio=1.0,
                              engine=engine)
    weak = np.union1d(on.weak_index, extra)
    log.info("matched-filter pass: band %.0f-%.0f Hz, %d weak candidates", *band2, weak.size)
    wt = weak / fs
    j = np.searchsorted(t_imp, wt, side="right") - 1
    after = (j >= 0) & (wt - t_imp[np.maximum(j, 0)] < gap_s)
    jn = np.minimum(j + 1, t_imp.size - 1)
    before = (j + 1 < t_imp.size) & (t_imp[jn] - wt < 1e-3)
    cand = weak[~after & ~before]
    a_ref = float(np.median(fit["amplitude"][fit["good"]])) if fit["good"].any() else 0.0
    kw = dict(band_hz=on.band_hz, min_amplitude=weak_amplitude_rel * a_ref,
              avoid_idx=np.round(t_imp * fs).astype(np.int64),
              noise_power=on.noise_rms ** 2 if np.isfinite(on.noise_rms) else None, engine=engine)
    thr = np.full(cand.size, float(threshold))
    res = detect_weak_impacts(get, trace.n_samples, fs, cand, fit["detect_template"], fit["pre"],
                              fit["t_c"], threshold=thr, **kw)
    if phase_fn is not None and cand.size:
        # drive-locked impacts: candidates at their phases meet fewer noise excursions.
        # The phases come from all impacts found so far (the first pass may hold only
        # the louder branch of a period-n state).
        ph = np.sort(phase_fn(np.concatenate([t_imp, res["t_s"]])) % (2 * np.pi))
        cover = _phase_cover(ph, phase_window_rad)
        if cover <= max_phase_cover:
            near = _phase_distance(phase_fn(cand / fs) % (2 * np.pi), ph) <= phase_window_rad
            thr[near] = phase_threshold
            log.info("drive-locked impacts (phase cover %.3f): %d candidates at their phases",
                     cover, int(near.sum()))
            res = detect_weak_impacts(get, trace.n_samples, fs, cand, fit["detect_template"],
                                      fit["pre"], fit["t_c"], threshold=thr, **kw)
    if res["t_s"].size == 0:
        return clicks
    peak = float(np.max(np.abs(fit["detect_template"])))
    amp = res["amplitude"] * peak
    add = {"t_s": res["t_s"], "index": np.asarray(res["index"], np.int64), "amplitude": amp,
           "snr_db": 20 * np.log10(np.maximum(amp, 1e-300) / on.noise_rms),
           "score": res["score"], "centroid_hz": np.full(amp.size, np.nan),
           "clipped": np.zeros(amp.size, bool), "kind": np.full(amp.size, "plate")}
    log.info("matched filter: %d weak impacts added", amp.size)
    cols = {c: _col(clicks, c) for c in clicks}
    return _sorted_columns(cols, {c: add[c] for c in cols})


def _threshold_amplitude(clicks, idx, threshold):
    """The amplitude at the first pass's threshold, median(amplitude / sqrt(score)) x
    sqrt(threshold), over the clicks ``idx`` with positive amplitude and score; with the
    amplitudes of ``idx``.  ``None`` for the limit when fewer than 3 such clicks."""
    amp = _col(clicks, "amplitude")[idx]
    sc = _col(clicks, "score")[idx]
    ok = (amp > 0) & (sc > 0)
    if ok.sum() < 3:
        return None, amp, ok
    return float(np.median(amp[ok] / np.sqrt(sc[ok]))) * math.sqrt(threshold), amp, ok


def _first_pass_may_miss(clicks, on, gap_s, weak_amplitude_rel):
    """Whether the first pass can have missed an impact.

    True with fewer than 3 first-pass impacts, or when the amplitude at the first
    pass's threshold is within 1.5x of the weakest impact the state can have
    (``weak_amplitude_rel`` x the median first-pass impact).  The first pass's score
    grows as the click's power (amplitude**2), so the amplitude at its threshold is
    ``a_lim = median(amplitude / sqrt(score)) x sqrt(threshold)``; with a margin of
    1.5 between it and the weakest possible impact, none was missed.
    """
    kind = _col(clicks, "kind")
    plate_idx = np.flatnonzero(kind == "plate")
    tt = _col(clicks, "t_s")
    first = plate_idx[group_impacts(tt[plate_idx], gap_s)]
    if first.size < 3:
        return True
    a_lim, amp1, ok1 = _threshold_amplitude(clicks, first, on.params.threshold)
    if a_lim is None:
        return True
    return not weak_amplitude_rel * float(np.median(amp1[ok1])) > 1.5 * a_lim


def _first_pass_complete(clicks, first, on, branch_tol_s, phases_cycles, cycles_at_0,
                         cycles_per_s, *, margin: float = 1.5, min_impacts: int = 8,
                         phase_tol_s: float = 1e-3) -> bool:
    """Whether the first pass found every impact of a periodic, drive-locked state.

    True when (i) its impacts' ``T_fl`` series is periodic
    (:func:`common.impacts.detect_period`: a missed landing merges two flights
    into one and breaks the period), (ii) its weakest impact is ``margin`` x above
    the amplitude at its threshold (see :func:`_first_pass_may_miss`), and (iii)
    every drive-locked phase of the fold (``phases_cycles``) holds first-pass
    impacts within ``phase_tol_s`` -- a branch missed whole would leave the series
    periodic, but its phase in the fold without impacts.
    """
    if first.size < min_impacts or phases_cycles.size == 0:
        return False
    t = _col(clicks, "t_s")[first]
    tfl = flight_times(t)
    if detect_period(tfl, branch_tol_s) is None:
        return False
    a_lim, amp, _ = _threshold_amplitude(clicks, first, on.params.threshold)
    if a_lim is None:
        return False
    if not amp.min() > margin * a_lim:
        return False
    ph = (cycles_at_0 + t * cycles_per_s) % 1.0
    tol = phase_tol_s * cycles_per_s
    for p in phases_cycles:
        d = np.abs((ph - p + 0.5) % 1.0 - 0.5)
        if not np.any(d <= tol):
            return False
    return True


def _add_locked_impacts(clicks, on, get, trace, fs, gap_s, frequency_hz, ref_phase,
                        weak_amplitude_rel, engine, *, chunk_samples=1 << 20,
                        onset_search_s: float = 0.4e-3, branch_tol_s: float | None = None,
                        replace_beyond_s: float = 0.1e-3):
    """The drive-locked pass of :func:`analyse_trace` (:mod:`acoustics.locked`).

    Runs whenever the first pass may have missed impacts (also when it found many:
    at 15 dB it finds the louder branch of a period-2 state), unless the fold shows
    that it found them all (:func:`_first_pass_complete`).  A locked impact within
    1 ms before or ``gap_s`` after a first-pass impact is that landing: it is not
    added, but when the two onsets differ by more than ``replace_beyond_s`` (0.1 ms:
    beyond the re-timing's fine alignment; its onset search moves an onset that far
    only on a significant gain) the first-pass onset -- one click's AIC pick, at low
    SNR sometimes on a noise excursion before the landing -- is replaced by the
    pass's.

    Returns ``(clicks, done, (t_pinned_s, rows))`` (``t_pinned_s``: the pass's impacts
    scoring below twice its full threshold, whose onsets the re-timing keeps -- its 1-ms
    onset search is less reliable than the pass's own lag there -- and ``rows`` the
    phase row each came from, which the re-timing moves as one): ``done`` False when the
    pass did not apply (the first pass cannot have missed an impact -- then nothing
    is to be done either, ``done`` is True -- or the trace shows no drive-locked
    impacts: False, the caller falls back to the matched-filter pass).
    """
    from beadcol.acoustics.locked import detect_locked_impacts, fold_trace, locked_phases
    if not _first_pass_may_miss(clicks, on, gap_s, weak_amplitude_rel):
        log.info("drive-locked pass skipped: the first pass cannot have missed an impact")
        return clicks, True, (np.zeros(0), np.zeros(0, np.int64))
    kind = _col(clicks, "kind")
    plate_idx = np.flatnonzero(kind == "plate")
    tt = _col(clicks, "t_s")
    first = plate_idx[group_impacts(tt[plate_idx], gap_s)]
    t_imp = tt[first]
    phi0, df = ref_phase if ref_phase is not None else (0.0, 0.0)
    c0 = phi0 / (2 * np.pi)
    from beadcol.acoustics.onsets import conditioned_parts, conditioned_trace
    # (the first pass's band-passed trace: its blocks for the fold and the windows)
    fold, fold_2, avg_2 = fold_trace(get, trace.n_samples, fs, on.band_hz, c0,
                                     frequency_hz + df, chunk_samples=chunk_samples,
                                     engine=engine, two_cycles=True, coherent=True,
                                     conditioned=(conditioned_parts(on, trace.n_samples)
                                                  if trace.n_samples <= chunk_samples
                                                  else conditioned_trace(on, trace.n_samples)))
    if branch_tol_s is None:
        branch_tol_s = 0.01 / frequency_hz
    phases = locked_phases(fold, frequency_hz, df, fold_2=fold_2, average_2=avg_2)
    if _first_pass_complete(clicks, first, on, branch_tol_s, phases, c0, frequency_hz + df):
        log.info("drive-locked pass skipped: the first pass's impacts are periodic, well above "
                 "its threshold and cover every drive-locked phase")
        return clicks, True, (np.zeros(0), np.zeros(0, np.int64))
    # (the windows are cut from the blocks' parts as they are: no assembled copy)
    cond = (conditioned_parts(on, trace.n_samples) if trace.n_samples <= chunk_samples
            else None)
    if cond is None:
        cond = conditioned_trace(on, trace.n_samples)
    res = detect_locked_impacts(get, trace.n_samples, fs, frequency_hz, on.band_hz,
                                cycles_at_0=c0, df_hz=df, fold=fold,
                                chunk_samples=chunk_samples, engine=engine,
                                min_amplitude_rel=weak_amplitude_rel, conditioned=cond,
                                phases_cycles=phases)
    if res["phases_cycles"].size == 0:
        log.info("drive-locked pass: no drive-locked impacts in the fold")
        return clicks, False, (np.zeros(0), np.zeros(0, np.int64))
    lt = res["t_s"]
    # a locked impact within 1 ms before or gap_s after a first-pass impact is that
    # landing: the first pass's onset -- one click's AIC pick, which at low SNR can sit
    # on a noise excursion up to 0.8 ms early, beyond the re-timing's onset search --
    # is replaced by the pass's (a matched filter over the whole landing, at its phase)
    same = np.full(lt.size, -1, np.int64)
    if t_imp.size and lt.size:
        j = np.searchsorted(t_imp, lt, side="right") - 1
        after = (j >= 0) & (lt - t_imp[np.maximum(j, 0)] < gap_s)
        jn = np.minimum(j + 1, t_imp.size - 1)
        before = (j + 1 < t_imp.size) & (t_imp[jn] - lt < 1e-3)
        same = np.where(after, j, np.where(before, jn, -1))
        # one locked impact per first-pass impact (the nearest; the first of equals)
        k = np.flatnonzero(same >= 0)
        if k.size:
            dist = np.abs(lt[k] - t_imp[same[k]])
            o = np.lexsort((k, dist, same[k]))  # by impact, then distance, then index
            g = same[k][o]
            head = np.ones(o.size, bool)
            head[1:] = g[1:] != g[:-1]
            same[k[o[~head]]] = -2
    # ... but only beyond replace_beyond_s (0.1 ms, the re-timing's fine alignment
    # reach): a nearer first-pass onset is re-timed against the common template of all
    # impacts, more precise than a per-phase template; a farther one would need the
    # re-timing's onset search to move it, which it does only on a significant gain
    # (at 15 dB a first-pass onset 0.21 ms early stayed, and came out 242 us early)
    if t_imp.size:
        far = (same >= 0) & (np.abs(lt - t_imp[np.maximum(same, 0)]) > replace_beyond_s)
        same[(same >= 0) & ~far] = -2
    n_rep = int((same >= 0).sum())
    new = same == -1
    log.info("drive-locked pass: phases %s (cycles), period %d, %d windows, %d impacts added, "
             "%d first-pass onsets replaced", np.round(res["phases_cycles"], 4).tolist(),
             res["period"], res["n_windows"], int(new.sum()), n_rep)
    weak = res["score"] < 2 * res["thr_full"]
    keep_pin = weak & (same != -2)
    pinned = lt[keep_pin]
    pinned_rows = res["row"][keep_pin] if "row" in res else np.full(pinned.size, -1)
    if n_rep or new.any():
        # (as numpy columns, stably sorted by time; the DataFrame is built at the end)
        cols = {c: _col(clicks, c) for c in clicks}
        if n_rep:
            cols["t_s"] = cols["t_s"].copy()
            cols["t_s"][first[same[same >= 0]]] = lt[same >= 0]
        add = None
        if new.any():
            amp = res["amplitude"][new]
            add = {"t_s": lt[new], "index": np.round(lt[new] * fs).astype(np.int64),
                   "amplitude": amp,
                   "snr_db": 20 * np.log10(np.maximum(amp, 1e-300) / on.noise_rms),
                   "score": res["score"][new], "centroid_hz": np.full(amp.size, np.nan),
                   "clipped": np.zeros(amp.size, bool), "kind": np.full(amp.size, "plate")}
            add = {c: add[c] for c in cols}
        clicks = _sorted_columns(cols, add)
    return clicks, True, (pinned, pinned_rows)


def _releasing_long_scratch(fn):
    """After the analysis of a trace longer than one group of blocks (two chunks), its
    kept band-passed blocks are released (:func:`acoustics.onsets.release_long_scratch`)."""
    import functools

    @functools.wraps(fn)
    def wrapper(trace, **kwargs):
        try:
            return fn(trace, **kwargs)
        finally:
            chunk = kwargs.get("chunk_samples", 1 << 20)
            if isinstance(trace, TraceReader) and trace.n_samples > 2 * chunk:
                from beadcol.acoustics.onsets import release_long_scratch
                release_long_scratch(chunk)
    return wrapper


@_releasing_long_scratch
def analyse_trace(trace: TraceReader, *, frequency_hz: float | None = None,
                  gamma: float | None = None, channel: int = 0, drive_channel: int | None = None,
                  gap_s: float | None = None, branch_tol_s: float | None = None,
                  phase: str = "auto", refine: bool = True, params: OnsetParams | None = None,
                  centroid_ratio: float = 1.6, min_amplitude_rel: float = 0.15,
                  engine: str = "auto", progress: bool = False,
                  chunk_samples: int = 1 << 20, second_pass: bool = True,
                  weak_amplitude_rel: float = 0.3, locked: bool = True,
                  mic_band_hz: tuple[float, float] = (20.0, 20_000.0)) -> FlightTimeResult:
    """Impacts, drive phases, ``T_fl`` and branches of one microphone trace.

    Parameters
    ----------
    trace : TraceReader
        From :func:`acoustics.traces.open_trace`.
    frequency_hz : float, optional
        Drive frequency f (Hz); needed for the default gap ``0.1/f`` and for phases.
    gamma : float, optional
        ``A omega^2 / g``; needed by ``phase='inelastic-fit'``.
    channel, drive_channel : int
        Microphone channel; drive-reference channel (optional).
    gap_s : float, optional
        Chatter-grouping gap (s); default ``0.1 / frequency_hz``.
    branch_tol_s : float, optional
        Tolerance of :func:`common.impacts.find_branches` (s); default ``0.01 / f``
        (1 % of the period), or 0.5 ms without f.
    phase : {'auto', 'reference', 'inelastic-fit', 'none'}
        ``'auto'``: the reference channel when there is one, else the inelastic fit
        when f and Gamma > 1 are known, else none.
    refine : bool
        Template refinement of impact times (step 3).
    params : OnsetParams, optional
    centroid_ratio, min_amplitude_rel : float
        Classification thresholds (step 1).
    engine : {'auto', 'numba', 'python'}
    progress : bool
        tqdm progress bar.
    chunk_samples : int
        Block size of the streamed analysis.
    second_pass : bool
        With ``refine``: look for impacts among the weak candidates with the
        average impact as a matched filter (:func:`detect_weak_impacts`).
    locked : bool
        With ``second_pass`` and f known: the drive-locked pass
        (:func:`acoustics.locked.detect_locked_impacts`) looks for the impacts the
        first pass may have missed; the matched-filter pass of
        :func:`detect_weak_impacts` is used only when the trace shows no
        drive-locked impacts (or ``locked=False``).
    weak_amplitude_rel : float
        A weak impact's matched-filter amplitude must reach this fraction of the
        median first-pass impact's (default 0.3: landings of one state differ by
        well under 3x; weak mid-flight bead-bead clicks stay below).
    mic_band_hz : (low, high)
        The microphone's band-pass corners (Hz, data sheet), for the strike-time
        model of :func:`template_impact_time`.

    Returns
    -------
    FlightTimeResult
    """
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
    check_finite("centroid_ratio", centroid_ratio, lo=1)
    check_finite("min_amplitude_rel", min_amplitude_rel, lo=0, hi=1)
    check_finite("weak_amplitude_rel", weak_amplitude_rel, lo=0, hi=1)
    if not (len(mic_band_hz) == 2 and 0 < mic_band_hz[0] < mic_band_hz[1] < 0.5 * 16 * trace.sample_rate_hz):
        raise ParameterError(f"mic_band_hz: expected (low, high) with 0 < low < high (Hz), got "
                             f"{mic_band_hz!r}")
    if phase == "reference" and drive_channel is None:
        raise ParameterError("phase='reference' needs a drive_channel")
    if phase == "inelastic-fit" and (frequency_hz is None or gamma is None or gamma <= 1):
        raise ParameterError("phase='inelastic-fit' needs frequency_hz and gamma > 1")
    fs = trace.sample_rate_hz
    ref_fit = None  # the drive reference's fit, (phi0, df), in the pool's thread meanwhile
    if drive_channel is not None and phase in ("auto", "reference") and frequency_hz:
        from beadcol.acoustics.onsets import _pool
        dget = lambda a, b: trace.read_channel(drive_channel, a, b)
        dstep = lambda a, b, q: trace.read_channel(drive_channel, a, b, step=q)
        # (it reads the drive channel only -- the reader's decoding is thread-safe -- and
        # runs while this thread trains the first pass; the pool's thread is free then)
        ref_fit = _pool(1).submit(fit_reference_phase, dget, trace.n_samples, fs,
                                  frequency_hz, engine=engine, get_step=dstep)
    try:
        # the click table as numpy columns until the end (pandas column access and
        # assignment cost more than the arithmetic on a few hundred rows)
        on = detect_onsets((trace, channel), fs, params=params, engine=engine,
                           progress=progress, chunk_samples=chunk_samples,
                           subsample="aic" if refine else "hinge", _columns=True)
    except BaseException:
        if ref_fit is not None and not ref_fit.cancel():
            ref_fit.exception()  # (let it finish; the first error is the one raised)
        raise
    ref_phase = ref_fit.result() if ref_fit is not None else None  # (phi0, df)
    clicks = dict(on.table)
    kind = classify_clicks(clicks, gap_s, centroid_ratio=centroid_ratio,
                           min_amplitude_rel=min_amplitude_rel)
    clicks["kind"] = kind
    get = trace.channel_getter(channel, chunk_samples + 8192)
    locked_t = (np.zeros(0), np.zeros(0, np.int64))  # pinned impacts of the pass, their rows
    if refine and second_pass:
        phase_fn = None
        if ref_phase is not None:
            phase_fn = lambda tt: (2 * np.pi * (frequency_hz + ref_phase[1]) * tt
                                   + ref_phase[0]) % (2 * np.pi)
        done = False
        if frequency_hz and locked:
            clicks, done, locked_t = _add_locked_impacts(clicks, on, get, trace, fs, gap_s,
                                                         frequency_hz, ref_phase,
                                                         weak_amplitude_rel, engine,
                                                         chunk_samples=chunk_samples,
                                                         branch_tol_s=branch_tol_s)
        if not done:
            clicks = _add_weak_impacts(clicks, on, get, trace, fs, gap_s, weak_amplitude_rel,
                                       engine, phase_fn=phase_fn, mic_band_hz=mic_band_hz)
        kind = _col(clicks, "kind")
    plate_idx = np.flatnonzero(kind == "plate")
    tt = _col(clicks, "t_s")
    first_plate = plate_idx[group_impacts(tt[plate_idx], gap_s)]
    t_imp = tt[first_plate]
    # cascade membership: each click to the last impact at or before it, within the gap chain
    owner = np.full(tt.size, -1, dtype=np.int64)
    if len(first_plate):
        j = np.searchsorted(t_imp, tt, side="right") - 1
        # a click belongs to the impact if it is chained to it by gaps < gap_s
        chain_start = np.zeros(tt.size, dtype=np.int64)
        starts = group_impacts(tt, gap_s)
        chain_start[starts] = 1
        chain_id = np.cumsum(chain_start) - 1
        imp_chain = chain_id[first_plate]
        ok = (j >= 0)
        owner[ok] = np.where(chain_id[ok] == imp_chain[j[ok]], j[ok], -1)
    clicks["impact"] = owner
    template_onset = None
    if refine and t_imp.size >= 3:
        pinned = pinned_group = None
        if locked_t[0].size:
            pinned = np.isin(t_imp, locked_t[0])
            o_ = np.argsort(locked_t[0])
            j_ = np.clip(np.searchsorted(locked_t[0][o_], t_imp), 0, locked_t[0].size - 1)
            pinned_group = np.where(pinned, locked_t[1][o_][j_], -1)
        t_imp, _, template_onset, _fit = refine_impact_times(get, trace.n_samples, fs, t_imp,
                                                             band_hz=on.band_hz,
                                                             params=on.params, engine=engine,
                                                             mic_band_hz=mic_band_hz,
                                                             pinned=pinned,
                                                             pinned_group=pinned_group)
    n_clicks = np.bincount(owner[owner >= 0], minlength=t_imp.size) if t_imp.size else np.zeros(0, int)
    phase_rad = np.full(t_imp.size, np.nan)
    # drive phase
    phase_source, phi0, fit_rms = "none", None, None
    if phase == "auto":
        phase = ("reference" if drive_channel is not None else
                 "inelastic-fit" if (frequency_hz and gamma and gamma > 1 and t_imp.size >= 3)
                 else "none")
    if phase != "none" and frequency_hz is None:
        raise ParameterError("frequency_hz: needed for drive phases")
    if phase == "reference":
        phi0, df = ref_phase
        phase_rad = (2 * np.pi * (frequency_hz + df) * t_imp + phi0) % (2 * np.pi)
        phase_source = "reference"
    elif phase == "inelastic-fit" and t_imp.size >= 3:
        phi0, fit_rms = fit_inelastic_phase(t_imp, frequency_hz, gamma)
        phase_rad = (2 * np.pi * frequency_hz * t_imp + phi0) % (2 * np.pi)
        phase_source = "inelastic-fit"
    impacts = {  # (numpy columns: the result builds its DataFrames on first access)
        "t_s": t_imp,
        "phase_rad": phase_rad,
        "amplitude": _col(clicks, "amplitude")[first_plate],
        "snr_db": _col(clicks, "snr_db")[first_plate],
        "clicks": n_clicks.astype(np.int64),
        "clipped": _col(clicks, "clipped")[first_plate],
    }
    tfl = flight_times(t_imp)
    branches = find_branches(tfl, branch_tol_s) if tfl.size else np.zeros(0)
    period = detect_period(tfl, branch_tol_s) if tfl.size else None
    return FlightTimeResult(
        impacts, clicks, flight_times_s=tfl, branches_s=np.asarray(branches),
        period=period, sample_rate_hz=fs, duration_s=trace.duration_s, noise_rms=on.noise_rms,
        frequency_hz=frequency_hz, gamma=gamma, gap_s=gap_s, branch_tol_s=branch_tol_s,
        phase_source=phase_source, phase_offset_rad=phi0, phase_fit_rms_s=fit_rms,
        template_onset_s=template_onset, unit=trace.unit, source=str(trace.path),
        params={"onsets": on.params.__dict__, "centroid_ratio": centroid_ratio,
                "min_amplitude_rel": min_amplitude_rel, "refine": refine,
                "mic_band_hz": [float(mic_band_hz[0]), float(mic_band_hz[1])]})


def analyse_run(folder: str | Path, **kwargs) -> FlightTimeResult:
    """:func:`analyse_trace` on a run folder (``experiment.toml`` + ``mic.wav``/``mic.csv``).

    Frequency, Gamma, the channels, the microphone's band (``[microphone]
    band_low_hz`` / ``band_high_hz``, for the strike-time model) and (for CSV) the
    sample rate come from ``experiment.toml``; keyword arguments override the
    analysis settings.

    Raises
    ------
    InputError
        No microphone trace in the folder, or a bad trace or ``experiment.toml``.
    """
    exp = read_experiment(folder)
    if exp.mic_path is None:
        raise InputError(f"{Path(folder)}: no microphone trace (expected mic.wav or mic.csv)")
    trace = open_trace(exp.mic_path, sample_rate_hz=exp.sample_rate_hz)
    kwargs.setdefault("frequency_hz", exp.frequency_hz)
    kwargs.setdefault("gamma", exp.gamma)
    kwargs.setdefault("channel", exp.channel if exp.channel is not None else 0)
    kwargs.setdefault("drive_channel", exp.drive_channel)
    if exp.mic_band_low_hz is not None or exp.mic_band_high_hz is not None:
        kwargs.setdefault("mic_band_hz", (
            exp.mic_band_low_hz if exp.mic_band_low_hz is not None else 20.0,
            exp.mic_band_high_hz if exp.mic_band_high_hz is not None else 20_000.0))
    for name in ("channel", "drive_channel"):
        ch = kwargs[name]
        if ch is not None and ch >= trace.n_channels:
            raise InputError(f"{exp.folder / 'experiment.toml'}: microphone.{name} = {ch}, but "
                             f"{exp.mic_path} has {trace.n_channels} channel(s)")
    return analyse_trace(trace, **kwargs)


# --------------------------------------------------------------------------------------
# bifurcation diagram across runs
# --------------------------------------------------------------------------------------
def bifurcation_diagram(results) -> pd.DataFrame:
    """Points of a bifurcation diagram: one row per (run, branch).

    Parameters
    ----------
    results : iterable of FlightTimeResult
        Runs with ``gamma`` known.

    Returns
    -------
    DataFrame
        Columns ``gamma``, ``branch_s``, ``period`` (-1 when none), ``source``.
    """
    rows = []
    for r in results:
        if r.gamma is None:
            raise ParameterError(f"{r.source}: Gamma unknown; cannot place it in the diagram")
        for b in r.branches_s:
            rows.append((r.gamma, float(b), r.period if r.period is not None else -1, r.source))
    return pd.DataFrame(rows, columns=["gamma", "branch_s", "period", "source"]).sort_values(
        ["gamma", "branch_s"], kind="stable").reset_index(drop=True)


def plot_bifurcation(diagram: pd.DataFrame, path: str | Path, *, frequency_hz: float | None = None):
    """Save ``T_fl`` (or ``T_fl f``) against Gamma as a PNG (atomically)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from beadcol.common.tables import atomic_path
    fig, ax = plt.subplots(figsize=(6, 4))
    y = diagram["branch_s"] * (frequency_hz if frequency_hz else 1e3)
    ax.plot(diagram["gamma"], y, "k.", ms=4)
    ax.set_xlabel("Γ = Aω²/g")
    ax.set_ylabel("T_fl · f" if frequency_hz else "T_fl (ms)")
    ax.set_title("bifurcation diagram of the flight time")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return Path(path)


def plot_trace(trace: TraceReader, result: FlightTimeResult, path: str | Path, *,
               channel: int = 0, max_points: int = 20000, zoom_impacts: int = 3) -> Path:
    """PNG of the trace (min/max envelope, bounded memory) with the impacts marked.

    Top: the whole trace, impacts as red ticks, bead-bead clicks grey; bottom: a
    zoom on the first ``zoom_impacts`` impacts' cascades.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from beadcol.common.tables import atomic_path
    n = trace.n_samples
    fs = trace.sample_rate_hz
    bins = max(1, int(math.ceil(n / (max_points // 2))))
    mins, maxs, tb = [], [], []
    step = bins * max(1, (1 << 20) // bins)
    for a in range(0, n, step):
        x = trace.read(a, min(n, a + step))[:, channel]
        m = x.size // bins
        if m == 0:
            continue
        xb = x[: m * bins].reshape(m, bins)
        mins.append(xb.min(axis=1)); maxs.append(xb.max(axis=1))
        tb.append((a + bins * np.arange(m) + bins / 2) / fs)
    fig, axes = plt.subplots(2, 1, figsize=(11, 6))
    ax = axes[0]
    if tb:
        t = np.concatenate(tb)
        ax.fill_between(t, np.concatenate(mins), np.concatenate(maxs), color="tab:blue", lw=0)
    ti = result.impacts["t_s"].to_numpy()
    bead = result.clicks.loc[result.clicks["kind"] == "bead", "t_s"].to_numpy()
    ymax = max(abs(np.concatenate(maxs)).max(), abs(np.concatenate(mins)).max()) if tb else 1.0
    ax.vlines(bead, -ymax, ymax, color="0.6", lw=0.4, label=f"bead-bead clicks ({bead.size})")
    ax.vlines(ti, -ymax, ymax, color="tab:red", lw=0.7, label=f"plate impacts ({ti.size})")
    ax.set_xlabel("t (s)"); ax.set_ylabel(f"signal ({trace.unit})")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(f"{Path(result.source).name}: T_fl mean {result.flight_time_mean_s * 1e3:.3f} ms, "
                 f"branches {np.round(result.branches_s * 1e3, 2).tolist()} ms")
    ax = axes[1]
    if ti.size:
        a = max(0, int((ti[0] - 2e-3) * fs))
        last = ti[min(zoom_impacts, ti.size) - 1]
        b = min(n, int((last + 6e-3) * fs))
        b = min(b, a + int(0.5 * fs))
        x = trace.read(a, b)[:, channel]
        tt = (a + np.arange(x.size)) / fs
        ax.plot(tt * 1e3, x, lw=0.5)
        sel = (result.clicks["t_s"] >= tt[0]) & (result.clicks["t_s"] <= tt[-1])
        for tc, kd in zip(result.clicks.loc[sel, "t_s"], result.clicks.loc[sel, "kind"]):
            ax.axvline(tc * 1e3, color="tab:red" if kd == "plate" else "0.5", lw=0.6,
                       ls="-" if kd == "plate" else ":")
        for tc in ti[(ti >= tt[0]) & (ti <= tt[-1])]:
            ax.axvline(tc * 1e3, color="tab:red", lw=1.5)
        ax.set_xlabel("t (ms)"); ax.set_ylabel(f"signal ({trace.unit})")
        ax.set_title("zoom: impacts (thick red), plate clicks (red), bead-bead clicks (dotted)")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)
    return Path(path)
