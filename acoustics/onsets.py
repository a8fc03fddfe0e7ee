"""Onsets of collision clicks in a microphone trace, with sub-sample timing.

The method, in three steps per click:

1. **Condition and detect.**  A causal Butterworth band-pass over the band where
   clicks add power (:func:`detection_band`, learned from the first 2 s: hum lines
   and DC get no weight), started in steady state, removes the DC offset and the
   shaker's hum.  With ``P_f[n]`` and ``P_b[n]`` the mean power in the
   ``window_s`` after and before sample n, the jump statistic
   ``S = (P_f - ratio * P_b)`` is large only where a click *starts*: the decay of
   an earlier click's ringing makes ``P_f < P_b`` (hence robust to ringing),
   stationary noise makes it small.  Its location and spread (median absolute
   deviation, robust to the clicks) come from the training stretch.  Each run of
   ``S`` above ``threshold`` spreads gives one candidate at its maximum; runs above
   ``weak_threshold`` are kept as weak candidates for the matched-filter pass of
   :func:`acoustics.analyse_trace`.  One numba sweep does all of this.
2. **Coarse pick.**  Maeda's AIC picker on the prediction error of an AR model of
   the preceding ringing, around the candidate, refined by a parabola through the
   AIC minimum (``subsample='aic'``).
3. **Sub-sample fit** (``subsample='hinge'``, the default of
   :func:`detect_onsets`).  On the *raw* samples minus the AR forecast of earlier
   ringing, a least-squares hinge model -- a quadratic baseline plus, from the
   onset ``t0`` on, a polynomial rise -- is fitted for ``t0`` on a grid of 1/20
   sample around the pick, and the minimum of the residual is refined by a
   parabola.  Clipped samples (at the rails) get zero weight.

The result is a :class:`Onsets` table; :mod:`acoustics.flight_times` tells plate
impacts from bead-bead clicks and re-times the impacts against their template.
"""
from __future__ import annotations

import itertools
import logging
import threading
from concurrent.futures import Future
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from beadcol.common.errors import ParameterError, check_finite
from beadcol.common.jit import ENGINES, check_engine

log = logging.getLogger(__name__)

def _kernels(engine: str):
    from beadcol.acoustics import _kernels as k
    if check_engine(engine) == "python":
        return dict(jump=k._jump_statistic_py, runs=k._pick_runs_py, aic=k._aic_pick_py,
                    hinge=k._hinge_onset_py, sosfilt=k._sosfilt_py,
                    jump_diff=k._jump_difference_py, characterise=k._characterise_clicks_py,
                    align=k._align_windows_py, xcorr=k._xcorr_shift_py,
                    xcorr_gemm=k._xcorr_shift_py,
                    drive=k._sinusoid_sums_py, ncc=k._ncc_lag_py, detect=k._detect_pass_py,
                    cond_windows=k._condition_windows_py, loo_xcorr=k._loo_xcorr_py)
    return dict(jump=k._jump_statistic, runs=k._pick_runs, aic=k._aic_pick, hinge=k._hinge_onset,
                sosfilt=k._sosfilt, jump_diff=k._jump_difference,
                characterise=k._characterise_clicks, align=k._align_windows,
                xcorr=k._xcorr_shift, xcorr_gemm=k._xcorr_shift_gemm, drive=k._sinusoid_sums,
                ncc=k._ncc_lag,
                detect=k._detect_pass, cond_windows=k._condition_windows,
                loo_xcorr=k._loo_xcorr)


@dataclass(frozen=True)
class OnsetParams:
    """Settings of the onset detector (all times in s, frequencies in Hz).

    Attributes
    ----------
    window_s : float
        Length of the power windows of the jump statistic (default 0.5 ms).
    threshold : float
        Detection threshold on ``S`` in robust standard deviations (default 10).
    ratio : float
        Weight of the preceding power in ``S`` (default 1.5; > 1 suppresses ringing).
    highpass_hz : float
        Corner of the conditioning high-pass (default 1000 Hz).
    min_separation_s : float
        Candidates closer than this are merged (default 0.1 ms).
    pre_s, post_s : float
        Hinge-fit window before and after the coarse pick (defaults 0.3 ms, 60 us).
    rise_order : int
        Polynomial order of the rise in the hinge fit (default 2).
    centroid_window_s : float
        Window for each click's spectral centroid (default 0.5 ms).
    ar_order : int
        Order of the linear predictor that removes earlier ringing before the
        coarse pick (default 8; 0 disables).
    weak_threshold : float
        Lower threshold on ``S`` for *weak candidates* (default 4): not clicks by
        themselves, but the places where the matched-filter pass of
        :func:`acoustics.analyse_trace` looks for impacts too weak for ``threshold``.
    """

    window_s: float = 0.5e-3
    threshold: float = 10.0
    ratio: float = 1.5
    highpass_hz: float = 1000.0
    min_separation_s: float = 0.1e-3
    pre_s: float = 0.3e-3
    post_s: float = 60e-6
    rise_order: int = 2
    centroid_window_s: float = 0.5e-3
    ar_order: int = 8
    weak_threshold: float = 4.0

    def validated(self, sample_rate_hz: float) -> "OnsetParams":
        check_finite("window_s", self.window_s, lo=2 / sample_rate_hz, unit="s")
        check_finite("threshold", self.threshold, lo=0, lo_open=True)
        check_finite("ratio", self.ratio, lo=1)
        check_finite("highpass_hz", self.highpass_hz, lo=0, lo_open=True,
                     hi=0.45 * sample_rate_hz, unit="Hz")
        check_finite("min_separation_s", self.min_separation_s, lo=0, unit="s")
        check_finite("pre_s", self.pre_s, lo=4 / sample_rate_hz, unit="s")
        check_finite("post_s", self.post_s, lo=2 / sample_rate_hz, unit="s")
        if self.rise_order not in (1, 2, 3):
            raise ParameterError(f"rise_order: expected 1, 2 or 3, got {self.rise_order!r}")
        check_finite("centroid_window_s", self.centroid_window_s, lo=4 / sample_rate_hz, unit="s")
        check_finite("weak_threshold", self.weak_threshold, lo=0, lo_open=True)
        if not isinstance(self.ar_order, int) or not 0 <= self.ar_order <= 32:
            raise ParameterError(f"ar_order: expected an integer in [0, 32], got {self.ar_order!r}")
        return self


ONSET_COLUMNS = {
    "t_s": "onset time from the first sample (s), sub-sample",
    "index": "sample index of the coarse pick",
    "amplitude": "peak |high-passed signal| within 1 ms after the onset (trace unit)",
    "snr_db": "20 log10(amplitude / noise RMS of the high-passed signal)",
    "score": "detection statistic S at the candidate (robust standard deviations)",
    "centroid_hz": "spectral centroid of the power the click adds (Hz)",
    "clipped": "a sample at the rails within 1 ms after the onset",
}


@dataclass
class Onsets:
    """Detected click onsets of one trace.

    Attributes
    ----------
    table : DataFrame
        One row per click, columns :data:`ONSET_COLUMNS`, sorted by time.
    sample_rate_hz : float
    noise_rms : float
        Median noise RMS of the high-passed signal over the blocks (trace unit).
    params : OnsetParams
    band_hz : (float, float or None)
        The conditioning band (:func:`detection_band`; None: a plain high-pass).
    weak_index : ndarray of int
        Sample indices of the weak candidates (``OnsetParams.weak_threshold``).
    """

    table: pd.DataFrame
    sample_rate_hz: float
    noise_rms: float
    params: OnsetParams = field(default_factory=OnsetParams)
    band_hz: tuple = (1000.0, None)
    weak_index: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    _conditioned: tuple | None = field(default=None, repr=False, compare=False)
    """(private) The band-passed blocks of the sweep, ``(generation, [(own_lo, own_hi,
    block_start, y), ...])`` -- per-thread work arrays of the calling thread, valid until
    its next :func:`detect_onsets` (see :func:`conditioned_trace`); None when the trace
    took more than one group of blocks."""

    def __len__(self):
        return len(self.table)

    def __repr__(self):
        return (f"Onsets({len(self)} clicks at {self.sample_rate_hz:g} Hz, "
                f"noise RMS {self.noise_rms:.3g})")

    @property
    def t_s(self) -> np.ndarray:
        return self.table["t_s"].to_numpy()

    def summary(self) -> str:
        t = self.table
        lines = ["[onsets]", f"  clicks          {len(t)}",
                 f"  sample_rate_hz  {self.sample_rate_hz:g}",
                 f"  noise_rms       {self.noise_rms:.4g}"]
        if len(t):
            lines += [f"  snr_db median   {np.median(t['snr_db']):.1f}",
                      f"  clipped         {int(t['clipped'].sum())}"]
        return "\n".join(lines)

    def to_frame(self) -> pd.DataFrame:
        return self.table.copy()


def _empty_columns() -> dict:
    """The columns of a table without clicks (numpy; a DataFrame of them costs ~0.8 ms)."""
    return {"t_s": np.zeros(0), "index": np.zeros(0, np.int64), "amplitude": np.zeros(0),
            "snr_db": np.zeros(0), "score": np.zeros(0), "centroid_hz": np.zeros(0),
            "clipped": np.zeros(0, bool)}


def _empty_table() -> pd.DataFrame:
    return pd.DataFrame(_empty_columns())



_SOS: dict = {}


def _clip_mask(x: np.ndarray, full_scale: float | None, bits: int | None) -> np.ndarray:
    """Samples at the rails.

    With a known full scale, within one code of it; otherwise the block's extreme
    values when at least 3 samples sit exactly on them.
    """
    if full_scale is not None:
        lsb = full_scale / (2 ** (bits - 1)) if bits else 0.0
        from beadcol.acoustics._kernels import _rails_mask
        m = np.empty(x.size, np.uint8)
        _rails_mask(np.ascontiguousarray(x, dtype=np.float64), full_scale - 1.5 * lsb,
                    -full_scale + 0.5 * lsb, m)
        return m.view(bool)
    m = np.zeros(x.size, bool)
    if x.size == 0:
        return m
    for v in (x.max(), x.min()):
        hit = x == v
        # rails: the extreme value held by several runs of >= 2 consecutive samples
        runs = np.count_nonzero(hit[1:] & hit[:-1])
        if runs >= 3:
            m |= hit
    return m


def detection_band(x: np.ndarray, sample_rate_hz: float, *, highpass_hz: float = 1000.0,
                   segment: int = 256, rel: float = 0.1) -> tuple[float, float | None]:
    """Band where clicks add power, from a training stretch of the trace.

    Over segments of ``segment`` samples, the noise spectrum ``N`` is the median
    periodogram (clicks occupy a minority of segments; chi-square-2 median
    corrected) and the click spectrum ``S`` the mean minus ``N``; the Eckart gain
    ``sqrt(S) / N`` (hum lines and DC are in both and get none) is thresholded at
    ``rel`` of its maximum.  Returns ``(low_hz, high_hz)``: ``low_hz`` at least
    ``highpass_hz``; ``high_hz`` None when the band reaches 0.45 fs (then a plain
    high-pass), and ``(highpass_hz, None)`` for a trace without excess power.
    """
    x = np.asarray(x, dtype=np.float64)
    fs = sample_rate_hz
    m = x.size // segment
    if m < 16:
        return float(highpass_hz), None
    freqs = np.fft.rfftfreq(segment, 1.0 / fs)
    seg = x[: m * segment].reshape(m, segment)
    # (the same operations into per-thread work arrays: fresh ones cost their page
    # faults on every analysis, as much time as the arithmetic)
    nf = segment // 2 + 1
    w = _scratch("band_seg", m * segment).reshape(m, segment)
    np.subtract(seg, seg.mean(axis=1, keepdims=True), out=w)
    np.multiply(w, np.hanning(segment), out=w)
    spec = _scratch("band_fft", 2 * m * nf).view(np.complex128).reshape(m, nf)
    np.fft.rfft(w, axis=1, out=spec)
    per = _scratch("band_per", m * nf).reshape(m, nf)
    np.abs(spec, out=per)
    np.square(per, out=per)
    # median and mean over the segments per bin (one kernel: numpy's median along the
    # first axis was a third of the training)
    from beadcol.acoustics import _kernels as K
    med, mean = np.empty(per.shape[1]), np.empty(per.shape[1])
    K._segment_spectra(per, med, mean, np.empty(m))
    noise = med / np.log(2.0)
    excess = np.clip(mean - noise, 0.0, None)
    noise = np.maximum(noise, 1e-12 * noise.max() + 1e-300)
    eck = np.sqrt(excess) / noise * (freqs >= highpass_hz)
    if not (np.any(eck > 0) and np.all(np.isfinite(eck))):
        return float(highpass_hz), None
    on = np.flatnonzero(eck >= rel * eck.max())
    df = freqs[1]
    lo = max(float(highpass_hz), float(freqs[on[0]] - df))
    hi = float(freqs[on[-1]] + df)
    if hi >= 0.45 * fs or hi <= 1.5 * lo:
        return lo, None
    return lo, hi


def _band_sos(fs, lo, hi):
    key = ("band", float(fs), float(lo), None if hi is None else float(hi))
    if key not in _SOS:
        # (scipy.signal's butter to the bit, without its ~0.6 s import: acoustics._filters)
        from beadcol.acoustics._filters import butter2_sos
        _SOS[key] = np.ascontiguousarray(butter2_sos(fs, lo, hi))
    return _SOS[key]


_ZI: dict = {}


def _condition(x, sos, k):
    """Causal band-pass of the raw samples.

    The filter starts in the steady state of a constant input equal to the first
    sample, so the DC offset (and the hum's value there) makes no start-up step.
    """
    y = np.empty(x.size)
    k["sosfilt"](sos, x, _zi(sos) * x[0], y)
    return y


def _filter_rows(sos, x, k):
    """Each row of ``x`` filtered from rest (``scipy.signal.sosfilt(sos, x, axis=1)``,
    equal to rounding), by the engine's ``sosfilt``."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    out = np.empty_like(x)
    z0 = np.zeros((sos.shape[0], 2))
    for i in range(x.shape[0]):
        k["sosfilt"](sos, x[i], z0, out[i])
    return out


def _zi(sos):
    """Steady-state filter state for a unit constant input (cached)."""
    key = sos.tobytes()
    if key not in _ZI:
        from beadcol.acoustics._filters import sosfilt_zi
        _ZI[key] = sosfilt_zi(sos)
    return _ZI[key]


def detect_onsets_block(x: np.ndarray, sample_rate_hz: float, *, params: OnsetParams | None = None,
                        own: tuple[int, int] | None = None, full_scale: float | None = None,
                        bits: int | None = None, engine: str = "auto",
                        band_hz: tuple[float, float | None] | None = None,
                        stat_scale: tuple[float, float, float] | None = None,
                        subsample: str = "hinge", _columns: bool = False,
                        _out_y: np.ndarray | None = None):
    """Onsets in one block of samples (the worker of :func:`detect_onsets`).

    Parameters
    ----------
    x : ndarray, shape (n,)
        Raw samples of the microphone channel.
    sample_rate_hz : float
    params : OnsetParams, optional
    own : (start, stop), optional
        Keep only candidates whose coarse pick falls in ``[start, stop)`` (the block
        minus its overlap margins); default the whole block.
    full_scale, bits : optional
        The recorder's full scale and resolution, to flag clipped samples.
    engine : {'auto', 'numba', 'python'}
    band_hz : (low, high or None), optional
        Conditioning band (see :func:`detection_band`); default learned from this block.
    stat_scale : (location, spread, noise power), optional
        Of the jump statistic (:func:`block_scale`); default from this block.
    subsample : {'hinge', 'aic'}
        Sub-sample onset: hinge fit on the raw samples, or the parabola through the
        AIC minimum (cheaper; :func:`acoustics.analyse_trace` re-times impacts
        against their template anyway).

    _out_y : ndarray, optional
        (private) Where to write the band-passed block (``x.size`` float64), kept by
        :func:`detect_onsets` for :func:`conditioned_trace`.

    Returns
    -------
    table : DataFrame
        Columns :data:`ONSET_COLUMNS`, times from sample 0 of the block.
    noise_rms : float
        Robust noise RMS of the conditioned block.
    weak_index : ndarray of int
        Weak candidates (``OnsetParams.weak_threshold``), sample indices into the block.
    """
    p = (params or OnsetParams()).validated(sample_rate_hz)
    if subsample not in ("hinge", "aic"):
        raise ParameterError(f"subsample: expected 'hinge' or 'aic', got {subsample!r}")
    k = _kernels(engine)
    x = np.ascontiguousarray(x, dtype=np.float64)
    n = x.size
    fs = sample_rate_hz
    w = max(2, int(round(p.window_s * fs)))
    if n < 4 * w:
        return (_empty_columns() if _columns else _empty_table()), float("nan"), \
            np.zeros(0, np.int64)
    if band_hz is None:
        band_hz = detection_band(x, fs, highpass_hz=p.highpass_hz)
    sos = _band_sos(fs, *band_hz)
    lo_own, hi_own = own if own is not None else (0, n)
    min_gap = int(round(p.min_separation_s * fs))
    cand = np.empty(max(16, n // max(1, w // 2)), dtype=np.int64)
    weak = np.empty(max(16, n // max(1, w // 2)), dtype=np.int64)
    s = _scratch("s", n)
    if stat_scale is None:
        if _out_y is None:
            y = _condition(x, sos, k)
        else:
            y = _out_y
            k["sosfilt"](sos, x, _zi(sos) * x[0], y)
        nb = min(n, 1 << 16) // w
        # robust noise power: median of non-overlapping window means (of the first 2**16)
        noise_var = float(np.median((y[: nb * w] ** 2).reshape(nb, w).mean(axis=1)))
        if not noise_var > 0:
            noise_var = float(np.mean(y * y)) or 1e-30
        k["jump_diff"](y, w, p.ratio, noise_var, s)
        med, mad = _stat_scale(s, w, noise_var)
        nc = k["runs"](s, med + p.threshold * mad, min_gap, cand)
        nw = k["runs"](s, med + min(p.weak_threshold, p.threshold) * mad, min_gap, weak)
    else:
        # one sweep: conditioning, statistic and both pickers (scale from the training block)
        med, mad, noise_var = stat_scale
        y = _scratch("y", n) if _out_y is None else _out_y
        nc, nw = k["detect"](sos, x, _zi(sos) * x[0], w, p.ratio, noise_var,
                             med + p.threshold * mad,
                             med + min(p.weak_threshold, p.threshold) * mad, min_gap, y, s,
                             cand, weak)
    cand = cand[:nc]
    cand = np.ascontiguousarray(cand[(cand >= lo_own) & (cand < hi_own)])
    weak = weak[:nw]
    weak = weak[(weak >= lo_own) & (weak < hi_own)]
    pre = max(4, int(round(p.pre_s * fs)))
    post = max(2, int(round(p.post_s * fs)))
    cw = max(4, int(round(p.centroid_window_s * fs)))
    ring = int(round(1e-3 * fs))
    if full_scale is not None:
        # the rails only where the per-click kernel looks: within its search (spread + w
        # about the candidate), the hinge fit's pre/post and the ringing after the onset
        lsb = full_scale / (2 ** (bits - 1)) if bits else 0.0
        from beadcol.acoustics._kernels import _rails_mask_near
        clip = np.zeros(n, np.uint8)
        sp = w // 2 + 2
        _rails_mask_near(x, full_scale - 1.5 * lsb, -full_scale + 0.5 * lsb, cand,
                         sp + w + pre + 8, sp + w + max(ring, cw) + post + 8, clip)
    else:
        clip = _clip_mask(x, full_scale, bits).view(np.uint8)
    res = np.empty((cand.size, 7))
    k["characterise"](y, x, clip, cand, w, w // 2 + 2, p.ar_order, ring, cw,
                      pre, post, subsample == "hinge", p.rise_order, res)
    ok = np.isfinite(res[:, 0])
    nv = res[ok, 5]
    nv = nv[np.isfinite(nv)]
    noise_rms = float(np.sqrt(np.median(nv))) if nv.size >= 3 else float(np.sqrt(noise_var))
    r = res[ok]
    amp = r[:, 2]
    cols = {"t_s": r[:, 0] / fs, "index": r[:, 1].astype(np.int64), "amplitude": amp,
            "snr_db": 20 * np.log10(np.maximum(amp, 1e-300) / noise_rms),
            "score": (s[cand[ok]] - med) / mad, "centroid_hz": r[:, 4] * fs,
            "clipped": r[:, 3] > 0}
    return (cols if _columns else pd.DataFrame(cols)), noise_rms, weak


_POOLS: dict = {}
_POOLS_LOCK = threading.Lock()


class _InlineExecutor:
    """An executor that runs each call at once in the calling thread (the pool of a
    process that analyses one trace per core: :mod:`acoustics.batch`).  The work is
    split and summed as with threads, so the results are the same to the bit."""

    def submit(self, fn, *args, **kwargs):
        f = Future()
        try:
            f.set_result(fn(*args, **kwargs))
        except BaseException as e:  # (raised by result(), as a thread pool's would be)
            f.set_exception(e)
        return f


_SINGLE_THREAD = False
"""True in the worker processes of :func:`acoustics.batch.analyse_runs`: every pool call
runs inline (each process has a core of its own; no threads are started)."""


def _pool(workers: int):
    """A process-wide pool of ``workers`` threads (started once: starting threads on
    every call costs a noticeable part of a short trace's analysis on a loaded
    machine), or -- in a batch worker (``_SINGLE_THREAD``) -- an inline executor.  The
    pool runs the analysis' independent parts (blocks, fold halves, phase rows), which
    hold no shared state."""
    if _SINGLE_THREAD:
        return _InlineExecutor()
    with _POOLS_LOCK:
        ex = _POOLS.get(workers)
        if ex is None:
            from concurrent.futures import ThreadPoolExecutor
            ex = _POOLS[workers] = ThreadPoolExecutor(workers, thread_name_prefix="beadcol-onsets")
        return ex


_SCRATCH = threading.local()


def _scratch(name: str, n: int) -> np.ndarray:
    """A float64 work array of ``n`` samples, kept per thread and reused by the next
    block (fresh multi-MB arrays cost their page faults on every block).  Only for
    arrays that do not outlive the call."""
    pool = getattr(_SCRATCH, "pool", None)
    if pool is None:
        pool = _SCRATCH.pool = {}
    buf = pool.get(name)
    if buf is None or buf.size < n:
        buf = pool[name] = np.empty(n)
    return buf[:n]


def _stat_scale(s, w, noise_var):
    from beadcol.acoustics import _kernels as K
    sub = s[::max(1, w // 4)]
    work = np.empty(sub.size)
    med = float(K._median_of(sub, work))  # (= numpy.median, by selection)
    mad = float(K._median_abs_dev(sub, med, work)) * 1.4826
    if not mad > 0:
        mad = noise_var * np.sqrt(4.0 / w)
    return med, mad


def block_scale(x, sample_rate_hz, band_hz, params, engine="auto", window_factors=(1,)):
    """Location and robust spread of the jump statistic of a (training) block, and its
    noise power, one triple per window (``window_factors`` x ``params.window_s``)."""
    k = _kernels(engine)
    x = np.ascontiguousarray(x, dtype=np.float64)
    sos = _band_sos(sample_rate_hz, *band_hz)
    y = _scratch("train_y", x.size)  # (as _condition, into a per-thread work array)
    k["sosfilt"](sos, x, _zi(sos) * x[0], y)
    out = []
    for f in window_factors:
        w = f * max(2, int(round(params.window_s * sample_rate_hz)))
        if y.size < 8 * w:
            out.append(None)
            continue
        nb = y.size // w
        from beadcol.acoustics import _kernels as K
        sq = _scratch("train_sq", nb * w)
        np.square(y[: nb * w], out=sq)
        pw = sq.reshape(nb, w).mean(axis=1)
        noise_var = float(K._median_of(pw, np.empty(nb))) or 1e-30
        s = _scratch("train_s", y.size)
        k["jump_diff"](y, w, params.ratio, noise_var, s)
        out.append(_stat_scale(s, w, noise_var) + (noise_var,))
    return out


def template_band(template: np.ndarray, sample_rate_hz: float, *, rel: float = 0.1,
                  within: tuple[float, float | None] = (1000.0, None)) -> tuple[float, float]:
    """Band holding the template's power: where its spectrum exceeds ``rel`` of the peak.

    Clipped to ``within`` (the conditioning band); at least one octave wide.
    """
    fs = sample_rate_hz
    nfft = 1 << max(10, int(np.ceil(np.log2(4 * template.size))))
    f = np.fft.rfftfreq(nfft, 1.0 / fs)
    pw = np.abs(np.fft.rfft((template - template.mean()) * np.hanning(template.size), nfft)) ** 2
    hi_w = within[1] if within[1] is not None else 0.45 * fs
    pw[(f < within[0]) | (f > hi_w)] = 0.0
    on = np.flatnonzero(pw >= rel * pw.max())
    lo, hi = float(f[on[0]]), float(f[on[-1]])
    mid = np.sqrt(lo * hi)
    lo, hi = min(lo, mid / np.sqrt(2)), max(hi, mid * np.sqrt(2))
    return max(lo, within[0]), min(hi, hi_w)


def detect_candidates(get, n_samples: int, sample_rate_hz: float, band_hz, *, window_s: float,
                      threshold: float, ratio: float = 1.5, chunk_samples: int = 1 << 20,
                      engine: str = "auto") -> np.ndarray:
    """Candidate onsets of the jump statistic in a given band, streamed in chunks.

    The statistic's location and spread come from the first 2 s.  Returns sample
    indices (the maxima of the runs above ``threshold``).
    """
    k = _kernels(engine)
    fs = sample_rate_hz
    sos = _band_sos(fs, *band_hz)
    w = max(2, int(round(window_s * fs)))
    margin = 4 * w + 512
    train = np.ascontiguousarray(get(0, min(n_samples, int(2 * fs))), dtype=np.float64)
    if train.size < 8 * w:
        return np.zeros(0, np.int64)
    y = _condition(train, sos, k)
    nb = y.size // w
    noise_var = float(np.median((y[: nb * w] ** 2).reshape(nb, w).mean(axis=1))) or 1e-30
    s = np.empty(y.size)
    k["jump_diff"](y, w, ratio, noise_var, s)
    med, mad = _stat_scale(s, w, noise_var)
    thr = med + threshold * mad
    out = []
    for start in range(0, n_samples, chunk_samples):
        a = max(0, start - margin)
        b = min(n_samples, start + chunk_samples + margin)
        x = np.ascontiguousarray(get(a, b), dtype=np.float64)
        if x.size < 4 * w:
            continue
        y, s = np.empty(x.size), np.empty(x.size)
        cand = np.empty(max(16, x.size // max(1, w // 2)), dtype=np.int64)
        spare = np.empty(cand.size, dtype=np.int64)
        nc, _ = k["detect"](sos, x, _zi(sos) * x[0], w, ratio, noise_var, thr, thr, w, y, s,
                            cand, spare)
        c = cand[:nc] + a
        out.append(c[(c >= start) & (c < min(n_samples, start + chunk_samples))])
    return np.concatenate(out) if out else np.zeros(0, np.int64)


def detect_onsets(x, sample_rate_hz: float, *, params: OnsetParams | None = None,
                  full_scale: float | None = None, bits: int | None = None,
                  chunk_samples: int = 1 << 20, engine: str = "auto",
                  subsample: str = "hinge", workers: int = 2, progress: bool = False,
                  _columns: bool = False) -> Onsets:
    """Detect click onsets in a trace (an array, or a :class:`~acoustics.traces.TraceReader`).

    Parameters
    ----------
    x : ndarray, shape (n,), or (TraceReader, channel)
        The microphone samples, or an open reader and the channel to use; a reader
        is processed in chunks of ``chunk_samples`` with overlapping margins, so
        memory stays bounded.
    sample_rate_hz : float
        Sampling rate (Hz); ignored (taken from the reader) for a reader.
    params : OnsetParams, optional
        Detector settings (defaults documented there).
    full_scale, bits : optional
        Recorder full scale and resolution, to flag clipping.
    chunk_samples : int
    engine : {'auto', 'numba', 'python'}
        ``'auto'`` uses the numba kernels.
    subsample : {'hinge', 'aic'}
        Sub-sample onset of each click: the hinge fit on the raw samples (default),
        or the parabola through the AIC minimum (about 3x cheaper, a few us worse).
    workers : int
        Threads analysing blocks at once: the calling one and ``workers - 1`` of a
        process-wide pool (a trace shorter than a chunk is split in that many blocks
        when it holds at least 2**17 samples per block).
    progress : bool
        Show a tqdm progress bar (seconds of audio).
    _columns : bool
        (private) ``table`` as a dict of numpy columns, not a DataFrame (for
        :func:`acoustics.analyse_trace`, which builds its own tables).

    Returns
    -------
    Onsets
        ``table`` columns: ``t_s`` (s from the first sample), ``index``,
        ``amplitude``, ``snr_db``, ``score``, ``centroid_hz``, ``clipped``.

    Examples
    --------
    A single ringing that starts at 0.0101 s (between samples 505 and 506):

    >>> import numpy as np
    >>> fs = 50_000.0
    >>> t = np.arange(2000) / fs
    >>> tau = t - 0.0101
    >>> x = np.where(tau > 0, np.exp(-tau / 2e-3) * np.sin(2 * np.pi * 3e3 * tau), 0.0)
    >>> on = detect_onsets(x + 1e-3 * np.random.default_rng(0).standard_normal(t.size), fs)
    >>> len(on), round(abs(on.t_s[0] - 0.0101) * 1e6) < 5
    (1, True)
    """
    from beadcol.acoustics.traces import TraceReader
    if isinstance(x, tuple) and len(x) == 2 and isinstance(x[0], TraceReader):
        reader, channel = x
        if not (0 <= channel < reader.n_channels):
            raise ParameterError(f"channel: {reader.path} has {reader.n_channels} channel(s), "
                                 f"got channel {channel}")
        fs = reader.sample_rate_hz
        p = (params or OnsetParams()).validated(fs)
        full_scale = reader.full_scale if full_scale is None else full_scale
        bits = reader.bits if bits is None else bits
        n = reader.n_samples
        get = reader.channel_getter(channel, chunk_samples + 8192)
    else:
        arr = np.asarray(x, dtype=np.float64)
        if arr.ndim != 1:
            raise ParameterError(f"x: expected a 1-D array of samples, got shape {arr.shape}")
        if arr.size < 16:
            raise ParameterError(f"x: expected at least 16 samples, got {arr.size}")
        if not np.all(np.isfinite(arr)):
            raise ParameterError("x: the samples contain NaN or infinity")
        fs = check_finite("sample_rate_hz", sample_rate_hz, lo=0, lo_open=True, unit="Hz")
        p = (params or OnsetParams()).validated(fs)
        n = arr.size
        get = lambda a, b: arr[a:b]
    if not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ParameterError(f"workers: expected an integer >= 1, got {workers!r}")
    if not isinstance(chunk_samples, (int, np.integer)) or chunk_samples < 1024:
        raise ParameterError(f"chunk_samples: expected an integer >= 1024, got {chunk_samples!r}")
    margin = int(max(0.02 * fs, 8 * p.window_s * fs, 4 * p.pre_s * fs)) + 8
    tables, noises, weak = [], [], []
    train = get(0, min(n, int(2 * fs)))  # the first 2 s set the filter and the scale
    band = detection_band(train, fs, highpass_hz=p.highpass_hz)
    scale, = block_scale(train, fs, band, p, engine, (1,))
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=n / fs, unit="s", unit_scale=False, desc="onsets", leave=False,
                   bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s audio [{elapsed}<{remaining}]")
    # the blocks: chunks of chunk_samples, and a trace that fits one chunk split in
    # ``workers`` pieces; blocks are read here and analysed by a pool of threads (the
    # kernels release the GIL), at most ``workers`` blocks in memory at a time
    step = chunk_samples
    if workers > 1 and n <= chunk_samples and n >= workers * (1 << 17):
        step = -(-n // workers)
    starts = list(range(0, n, step))
    # the blocks keep their band-passed samples (work arrays of this thread) for the
    # later passes (conditioned_trace) when the trace is one group of blocks, or up to
    # KEEP_MAX_SAMPLES (longer traces are streamed again by the later passes; the
    # arrays of a trace beyond one group are released after its analysis,
    # release_long_scratch)
    keep = len(starts) <= max(1, workers) or n <= KEEP_MAX_SAMPLES
    gen = _next_generation()
    kept = []

    def out_y(start):
        if not keep:
            return None
        a = max(0, start - margin)
        b = min(n, start + step + margin)
        if a == 0:  # (the first block straight into the whole trace's array)
            y = _scratch("cond_trace", max(n, b))[:b]
        else:
            y = _scratch(f"cond_block{len(kept)}", b - a)
        kept.append((start, min(n, start + step), a, y))
        return y

    def work(start):
        a = max(0, start - margin)
        b = min(n, start + step + margin)
        return start, a, detect_onsets_block(get(a, b), fs, params=p,
                                             own=(start - a, min(n, start + step) - a),
                                             full_scale=full_scale, bits=bits, engine=engine,
                                             band_hz=band, stat_scale=scale,
                                             subsample=subsample, _columns=True,
                                             _out_y=out_y(start))

    def blocks():
        if workers <= 1 or len(starts) == 1:
            for st in starts:
                yield work(st)
            return
        ex = _pool(workers - 1)
        for i in range(0, len(starts), workers):
            # read in this thread (the block cache is not shared between threads); a
            # block is a view of the cache's array, which a later read replaces but
            # never overwrites, so the view stays valid without a copy
            group = [(st, max(0, st - margin), get(max(0, st - margin),
                                                   min(n, st + step + margin)))
                     for st in starts[i:i + workers]]
            kw = dict(params=p, full_scale=full_scale, bits=bits, engine=engine, band_hz=band,
                      stat_scale=scale, subsample=subsample, _columns=True)
            # the first block of the group in this thread, the others in the pool
            ys = [out_y(st) for st, _, _ in group]
            futs = [ex.submit(detect_onsets_block, x_, fs, own=(st - a, min(n, st + step) - a),
                              _out_y=y_, **kw) for (st, a, x_), y_ in zip(group[1:], ys[1:])]
            st, a, x_ = group[0]
            yield st, a, detect_onsets_block(x_, fs, own=(st - a, min(n, st + step) - a),
                                             _out_y=ys[0], **kw)
            for (st, a, _), f in zip(group[1:], futs):
                yield st, a, f.result()

    try:
        for start, a, (tab, nr, wk) in blocks():
            weak.append(wk + a)
            if tab["t_s"].size:
                tab["t_s"] = tab["t_s"] + a / fs
                tab["index"] = tab["index"] + a
                tables.append(tab)
            if np.isfinite(nr):
                noises.append(nr)
            if bar is not None:
                bar.update((min(n, start + step) - start) / fs)
    finally:
        if bar is not None:
            bar.close()
    if tables:
        # one table at the end (columns concatenated, stably sorted by time)
        cols = {c: np.concatenate([t[c] for t in tables]) for c in tables[0]}
        o = np.argsort(cols["t_s"], kind="stable")
        table = {c: v[o] for c, v in cols.items()}
        if not _columns:
            table = pd.DataFrame(table)
    else:
        table = _empty_columns() if _columns else _empty_table()
    noise = float(np.median(noises)) if noises else float("nan")
    log.info("%d clicks, noise RMS %.3g", len(table["t_s"]), noise)
    return Onsets(table=table, sample_rate_hz=fs, noise_rms=noise, params=p, band_hz=band,
                  weak_index=np.concatenate(weak) if weak else np.zeros(0, np.int64),
                  _conditioned=(gen, kept) if keep else None)


_GENERATIONS = itertools.count(1)

KEEP_MAX_SAMPLES = 1 << 23
"""Longest trace (samples) whose band-passed samples the first pass keeps for the later
passes (2.8 min at 50 kHz; then up to ~2 x 8 bytes per sample are held during the
analysis: the blocks and their assembly).  Longer traces are read and filtered again
by the fold and the drive-locked pass, in chunks (bounded memory)."""


def release_long_scratch(chunk_samples: int) -> None:
    """Drop this thread's work arrays beyond what a trace of one group of blocks keeps
    (called after the analysis of a longer trace: its kept blocks and their assembly
    would otherwise stay allocated until the thread's next analysis)."""
    pool = getattr(_SCRATCH, "pool", None)
    if not pool:
        return
    limit = 2 * chunk_samples + (1 << 16)
    drop = [k for k, v in pool.items()
            if v.size > limit or (k.startswith("cond_block") and k != "cond_block1")]
    for name in drop:
        del pool[name]
    if drop:  # (the kept blocks are gone: conditioned_parts/_trace then return None)
        _SCRATCH.generation = 0
        _SCRATCH.assembled = None


def _next_generation() -> int:
    """A new process-wide number for this thread's kept blocks (older Onsets, and those
    of other threads, then see theirs as gone)."""
    g = next(_GENERATIONS)
    _SCRATCH.generation = g
    return g


def conditioned_parts(on: Onsets, n_samples: int) -> list | None:
    """The band-passed trace of :func:`conditioned_trace` as its blocks' owned parts,
    ``[(start, samples), ...]`` in order (views, no copy), or None (as there)."""
    c = on._conditioned
    if c is None or getattr(_SCRATCH, "generation", 0) != c[0] or not c[1]:
        return None
    if c[1][-1][1] != n_samples:
        return None
    return [(lo, yb[lo - a:hi - a]) for lo, hi, a, yb in c[1]]


def conditioned_trace(on: Onsets, n_samples: int) -> np.ndarray | None:
    """The whole band-passed trace of :func:`detect_onsets`'s sweep, or None.

    The sweep's blocks (each filtered from the steady state of its first sample, a
    margin before the samples it owns) assembled by owned range into one per-thread work
    array: the trace's samples through the first pass's conditioning filter, as a
    continuous run of it gives them to rounding (the margin, >= 1000 samples, is many
    times the filter's settling).  None when the sweep did not keep its blocks (a trace
    of more than one group of blocks), from another thread, or when this thread ran
    :func:`detect_onsets` again since.  Valid until this thread's next call.
    """
    c = on._conditioned
    if conditioned_parts(on, n_samples) is None:
        return None
    y = _scratch("cond_trace", n_samples)
    if getattr(_SCRATCH, "assembled", None) != c[0]:  # (once per sweep)
        for lo, hi, a, yb in c[1]:
            if a > 0:  # (the first block was written in place)
                y[lo:hi] = yb[lo - a:hi - a]
        _SCRATCH.assembled = c[0]
    return y
