"""Onsets of collision clicks in a microphone trace, with sub-sample timing.

The method, in three steps per click:

1. **Condition and detect.**  A zero-phase Butterworth high-pass (default 1 kHz)
   removes the DC offset and the shaker's hum at f and its harmonics.  With
   ``P_f[n]`` and ``P_b[n]`` the mean power in the ``window_s`` after and before
   sample n, the jump statistic ``S = (P_f - ratio * P_b) / sigma_S`` is large only
   where a click *starts*: the decay of an earlier click's ringing makes
   ``P_f < P_b`` (hence robust to ringing), stationary noise makes ``S`` zero-mean.
   ``sigma_S`` is the spread of S over the block (median absolute deviation, so
   robust to the clicks themselves).  Each run of ``S > threshold`` gives one
   candidate at its maximum.
2. **Coarse pick.**  Maeda's AIC picker on the high-passed signal around the
   candidate gives the onset to the sample.
3. **Sub-sample fit.**  On the *raw* samples (no filter, so no filter delay or
   pre-ringing), a least-squares hinge model -- a quadratic baseline (DC offset
   and hum) plus, from the onset ``t0`` on, a polynomial rise ``c1 (t-t0) + c2
   (t-t0)^2`` -- is fitted for ``t0`` on a grid of 1/20 sample around the pick,
   and the minimum of the residual is refined by a parabola.  Clipped samples
   (at the rails) get zero weight.

The result is a :class:`Onsets` table; :mod:`acoustics.flight_times` tells plate
impacts from bead-bead clicks.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from common.errors import ParameterError, check_finite

log = logging.getLogger(__name__)

ENGINES = ("auto", "numba", "python")


def _kernels(engine: str):
    if engine not in ENGINES:
        raise ParameterError(f"engine: expected one of {', '.join(map(repr, ENGINES))}, "
                             f"got {engine!r}")
    from acoustics import _kernels as k
    if engine == "python":
        return dict(jump=k._jump_statistic_py, runs=k._pick_runs_py, aic=k._aic_pick_py,
                    hinge=k._hinge_onset_py)
    return dict(jump=k._jump_statistic, runs=k._pick_runs, aic=k._aic_pick, hinge=k._hinge_onset)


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
    """

    table: pd.DataFrame
    sample_rate_hz: float
    noise_rms: float
    params: OnsetParams = field(default_factory=OnsetParams)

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


def _empty_table() -> pd.DataFrame:
    return pd.DataFrame({"t_s": np.zeros(0), "index": np.zeros(0, np.int64),
                         "amplitude": np.zeros(0), "snr_db": np.zeros(0), "score": np.zeros(0),
                         "centroid_hz": np.zeros(0), "clipped": np.zeros(0, bool)})


def _highpass(x: np.ndarray, sample_rate_hz: float, corner_hz: float) -> np.ndarray:
    from scipy.signal import butter, sosfiltfilt
    sos = _sos_cache(sample_rate_hz, corner_hz)
    return sosfiltfilt(sos, x, padtype="odd", padlen=min(x.size - 1, 3 * 64))


_SOS: dict = {}


def _sos_cache(fs, fc):
    key = (float(fs), float(fc))
    if key not in _SOS:
        from scipy.signal import butter
        _SOS[key] = butter(2, fc, btype="highpass", fs=fs, output="sos")
    return _SOS[key]


def design_detection_filter(x: np.ndarray, sample_rate_hz: float, *, highpass_hz: float = 1000.0,
                            n_taps: int = 255, segment: int = 256) -> np.ndarray:
    """Zero-phase FIR that whitens the noise and weights the bands where clicks add power.

    The Eckart filter ``|H(f)|^2 = S(f) / N(f)^2`` maximises the deflection of a
    random transient of power spectrum ``S`` in noise of spectrum ``N``.  Both come
    from the data: over segments of ``segment`` samples, ``N`` is the median
    periodogram (clicks occupy a minority of segments; chi-square-2 median
    corrected) and ``S`` the mean minus ``N``.  Stationary lines -- the hum and its
    harmonics -- are in both and so get no weight; below ``highpass_hz`` the gain is
    zero (DC offset, hum).  The narrow plate resonances thus get most of the weight,
    which is what makes weak impacts detectable.  Falls back to a plain high-pass
    when no band carries excess power (a trace of pure noise).

    Returns
    -------
    ndarray, shape (n_taps,)
        Symmetric taps (unit energy); apply with ``mode='same'`` (no delay).
    """
    x = np.asarray(x, dtype=np.float64)
    freqs = np.fft.rfftfreq(segment, 1.0 / sample_rate_hz)
    m = x.size // segment
    gain = (freqs >= highpass_hz).astype(float)
    if m >= 16:
        seg = x[: m * segment].reshape(m, segment)
        seg = (seg - seg.mean(axis=1, keepdims=True)) * np.hanning(segment)
        per = np.abs(np.fft.rfft(seg, axis=1)) ** 2
        noise = np.median(per, axis=0) / np.log(2.0)
        excess = np.clip(per.mean(axis=0) - noise, 0.0, None)
        noise = np.maximum(noise, 1e-12 * noise.max() + 1e-300)
        eck = np.sqrt(excess) / noise * gain
        if np.any(eck > 0) and np.all(np.isfinite(eck)):
            gain = eck / eck.max()
    n_taps = int(n_taps) | 1
    nfft = 2 * (gain.size - 1)
    h = np.fft.irfft(gain, nfft)
    h = np.roll(h, n_taps // 2)[:n_taps] if n_taps <= nfft else np.roll(h, nfft // 2)
    h = h * np.hanning(h.size + 2)[1:-1]
    return h / np.sqrt(np.sum(h * h))


def _apply_fir(y: np.ndarray, taps: np.ndarray, block: int = 1 << 14) -> np.ndarray:
    """``np.convolve(y, taps, 'same')`` by overlap-add FFT (numpy's pocketfft)."""
    n, m = y.size, taps.size
    if n == 0:
        return y.copy()
    nfft = block
    while nfft < 4 * m:
        nfft *= 2
    step = nfft - m + 1
    hf = np.fft.rfft(taps, nfft)
    full = np.zeros(n + m - 1 + nfft)
    for i in range(0, n, step):
        seg = y[i:i + step]
        full[i:i + nfft] += np.fft.irfft(np.fft.rfft(seg, nfft) * hf, nfft)
    h = m // 2
    return full[h:h + n]


def _clip_mask(x: np.ndarray, full_scale: float | None, bits: int | None) -> np.ndarray:
    """Samples at the rails.

    With a known full scale, within one code of it; otherwise the block's extreme
    values when at least 3 samples sit exactly on them.
    """
    if full_scale is not None:
        lsb = full_scale / (2 ** (bits - 1)) if bits else 0.0
        return (x >= full_scale - 1.5 * lsb) | (x <= -full_scale + 0.5 * lsb)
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


def detect_onsets_block(x: np.ndarray, sample_rate_hz: float, *, params: OnsetParams | None = None,
                        own: tuple[int, int] | None = None, full_scale: float | None = None,
                        bits: int | None = None, engine: str = "auto",
                        detection_taps: np.ndarray | None = None,
                        stat_scale: tuple[float, float] | None = None) -> tuple[pd.DataFrame, float]:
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
    detection_taps : ndarray, optional
        Zero-phase FIR applied before the jump statistic (see
        :func:`design_detection_filter`); default designed from this block.

    Returns
    -------
    table : DataFrame
        Columns :data:`ONSET_COLUMNS`, times from sample 0 of the block.
    noise_rms : float
        Robust noise RMS of the high-passed block.
    """
    p = (params or OnsetParams()).validated(sample_rate_hz)
    k = _kernels(engine)
    x = np.ascontiguousarray(x, dtype=np.float64)
    n = x.size
    fs = sample_rate_hz
    w = max(2, int(round(p.window_s * fs)))
    if n < 4 * w:
        return _empty_table(), float("nan")
    taps = detection_taps if detection_taps is not None else design_detection_filter(
        x, fs, highpass_hz=p.highpass_hz)
    m = min(taps.size, n - 1)
    xp = np.pad(x - np.median(x), m, mode="reflect")  # no edge step into the filter
    yd = _apply_fir(xp, taps)[m:m + n]
    nb = n // w
    # robust noise power: median of non-overlapping window means, chi-square corrected
    noise_var = float(np.median((yd[: nb * w] ** 2).reshape(nb, w).mean(axis=1)))
    if not noise_var > 0:
        noise_var = float(np.mean(yd * yd)) or 1e-30
    pf = np.empty(n)
    pb = np.empty(n)
    k["jump"](yd, w, noise_var, pf, pb)
    s = pf - p.ratio * pb
    if stat_scale is None:
        med, mad = _stat_scale(s, w, noise_var)
    else:
        med, mad = stat_scale
    stat = (s - med) / mad
    lo_own, hi_own = own if own is not None else (0, n)
    cand = np.empty(max(16, n // max(1, w // 2)), dtype=np.int64)
    nc = k["runs"](stat, p.threshold, int(round(p.min_separation_s * fs)), cand)
    cand = cand[:nc]
    cand = cand[(cand >= lo_own) & (cand < hi_own)]
    clip = _clip_mask(x, full_scale, bits)
    table, noise_rms = _characterise(x, cand, stat, fs, p, k, clip, spread=taps.size // 2)
    return table, noise_rms


def _stat_scale(s, w, noise_var):
    sub = s[::max(1, w // 4)]
    med = float(np.median(sub))
    mad = float(np.median(np.abs(sub - med))) * 1.4826
    if not mad > 0:
        mad = noise_var * np.sqrt(4.0 / w)
    return med, mad


def block_scale(x, sample_rate_hz, taps, params):
    """Location and robust spread of the jump statistic of a (training) block."""
    from acoustics._kernels import _jump_statistic
    w = max(2, int(round(params.window_s * sample_rate_hz)))
    yd = _apply_fir(x - x.mean(), taps)
    nb = yd.size // w
    noise_var = float(np.median((yd[: nb * w] ** 2).reshape(nb, w).mean(axis=1))) or 1e-30
    pf, pb = np.empty(yd.size), np.empty(yd.size)
    _jump_statistic(yd, w, noise_var, pf, pb)
    return _stat_scale(pf - params.ratio * pb, w, noise_var)


def _innovation(y: np.ndarray, a0: int, a1: int, order: int) -> np.ndarray:
    """Prediction error of ``y[a0:a1]`` under an AR(``order``) model fitted before ``a0``.

    The ringing of earlier clicks is a sum of damped sinusoids, which an AR model
    predicts; a new click is not predictable, so its onset stands out in the error
    even on top of strong ringing.  With too little history, ``y[a0:a1]`` itself.
    """
    hist = a0 - order
    if order == 0 or hist < 6 * order:
        return np.ascontiguousarray(y[a0:a1])
    h0 = max(order, a0 - 12 * order)
    rows = np.lib.stride_tricks.sliding_window_view(y[h0 - order:a0], order + 1)
    a, b = rows[:, :-1][:, ::-1], rows[:, -1]
    scale = float(np.sqrt(np.mean(b * b)))
    if scale == 0:
        return np.ascontiguousarray(y[a0:a1])
    coef, *_ = np.linalg.lstsq(a / scale, b / scale, rcond=None)
    # only trust the model if it predicts the history well (i.e. there is ringing)
    res = b - a @ coef
    if np.mean(res * res) > 0.5 * np.mean(b * b):
        return np.ascontiguousarray(y[a0:a1])
    seg = np.lib.stride_tricks.sliding_window_view(y[a0 - order:a1], order + 1)
    return np.ascontiguousarray(seg[:, -1] - seg[:, :-1][:, ::-1] @ coef)


def _minus_forecast(x: np.ndarray, f0: int, f1: int, order: int) -> np.ndarray:
    """``x[f0:f1]`` minus the free-running AR forecast of the ringing before ``f0``.

    Leaves the new click (plus a small forecast error) on a near-constant
    baseline, so the hinge fit is not thrown by earlier ringing.  Returns
    ``x[f0:f1]`` unchanged when the history holds no predictable ringing.
    """
    seg = np.ascontiguousarray(x[f0:f1], dtype=np.float64)
    h0 = f0 - 12 * order
    if order == 0 or h0 < order:
        return seg
    hist = x[h0 - order:f0] - x[h0 - order:f0].mean()
    rows = np.lib.stride_tricks.sliding_window_view(hist, order + 1)
    a, b = rows[:, :-1][:, ::-1], rows[:, -1]
    e0 = float(np.mean(b * b))
    if e0 == 0:
        return seg
    coef, *_ = np.linalg.lstsq(a, b, rcond=None)
    res = b - a @ coef
    if np.mean(res * res) > 0.05 * e0:  # no strong predictable ringing: leave as is
        return seg
    buf = list(hist[-order:])
    fc = np.empty(seg.size)
    for i in range(seg.size):
        v = float(np.dot(coef, buf[::-1][:order]))
        fc[i] = v
        buf.append(v)
        buf.pop(0)
    return seg - (fc + x[h0 - order:f0].mean())


def _characterise(x, cand, stat, fs, p, k, clip_all, spread):
    """Coarse pick, sub-sample fit, amplitude, clipping and centroid of each candidate."""
    n = x.size
    w = max(2, int(round(p.window_s * fs)))
    pre = max(4, int(round(p.pre_s * fs)))
    post = max(2, int(round(p.post_s * fs)))
    ring = int(round(1e-3 * fs))
    cw = max(4, int(round(p.centroid_window_s * fs)))
    nfft = 1 << int(np.ceil(np.log2(2 * cw)))
    freqs = np.fft.rfftfreq(nfft, 1 / fs)
    half = spread + 2 * w + pre + 64     # local segment around each candidate
    rows = []
    coef = np.zeros(3 + p.rise_order)
    sos = _sos_cache(fs, p.highpass_hz)
    from scipy.signal import sosfilt
    noise_vals = []
    for j, c in enumerate(cand):
        s0 = max(0, c - half)
        s1 = min(n, c + half)
        xs = x[s0:s1]
        if xs.size < 64:
            continue
        # causal high-pass: no response before the onset (a zero-phase one rings ahead)
        y = sosfilt(sos, xs - xs[: max(8, pre)].mean())
        cc = c - s0
        # 2. coarse: AIC on the high-passed signal over the spread of the detection filter
        a0 = max(0, cc - spread - w)
        a1 = min(y.size, cc + spread + w)
        if j > 0:
            a0 = max(a0, cand[j - 1] - s0 + 1)
        if j + 1 < cand.size:
            a1 = min(a1, cand[j + 1] - s0)
        if a1 - a0 < 8:
            continue
        kk = a0 + k["aic"](_innovation(y, a0, a1, p.ar_order), 2, a1 - a0 - 2)
        # 3. sub-sample hinge fit on the raw samples
        f0 = kk - pre
        f1 = kk + post + 1
        if f0 + s0 < 0 or f1 + s0 > n or f0 < 0 or f1 > xs.size:
            continue
        seg = _minus_forecast(xs, f0, f1, p.ar_order)
        wgt = (~clip_all[s0 + f0:s0 + f1]).astype(np.float64)
        if wgt.sum() < 3 + p.rise_order + 2:
            continue
        t_rel = k["hinge"](seg, wgt, float(pre - 2), float(pre + 1.5), 0.05, 3, p.rise_order, coef)
        t_loc = f0 + t_rel
        i_on = int(np.ceil(t_loc))
        e = min(y.size, i_on + ring)
        if j + 1 < cand.size:
            e = min(e, max(i_on + 2, cand[j + 1] - s0 - spread // 2))
        amp = float(np.max(np.abs(y[i_on:e]))) if e > i_on else 0.0
        cl = bool(clip_all[s0 + max(0, i_on - 1):s0 + e].any())
        sa = y[i_on:min(y.size, i_on + cw)]
        sb = y[max(0, i_on - cw):i_on]
        noise_vals.append(float(np.mean(y[max(0, a0 - 4 * w):max(1, a0)] ** 2)) if a0 > 8 else np.nan)
        if sa.size > 3:
            pa = np.abs(np.fft.rfft(sa * np.hanning(sa.size), nfft)) ** 2
            pb_ = np.abs(np.fft.rfft(sb * np.hanning(sb.size), nfft)) ** 2 if sb.size > 3 else 0.0
            d = np.clip(pa - pb_, 0, None)
            cen = float(np.sum(freqs * d) / np.sum(d)) if np.sum(d) > 0 else float("nan")
        else:
            cen = float("nan")
        rows.append((t_loc + s0, int(kk + s0), amp, float(stat[c]), cen, cl))
    # noise of the high-passed signal: quiet stretches before the candidates, else the block
    nv = np.asarray(noise_vals, float)
    nv = nv[np.isfinite(nv)]
    if nv.size >= 3:
        noise_rms = float(np.sqrt(np.median(nv)))
    else:
        yb = sosfilt(sos, x[: min(n, 1 << 16)] - x[: min(n, 1 << 16)].mean())[64:]
        noise_rms = float(np.sqrt(np.median(yb * yb) / 0.4549))
    if not rows:
        return _empty_table(), noise_rms
    arr = list(zip(*rows))
    amp = np.asarray(arr[2])
    table = pd.DataFrame({"t_s": np.asarray(arr[0]) / fs, "index": np.asarray(arr[1], np.int64),
                          "amplitude": amp,
                          "snr_db": 20 * np.log10(np.maximum(amp, 1e-300) / noise_rms),
                          "score": np.asarray(arr[3]), "centroid_hz": np.asarray(arr[4]),
                          "clipped": np.asarray(arr[5], bool)})
    return table, noise_rms


def detect_onsets(x, sample_rate_hz: float, *, params: OnsetParams | None = None,
                  full_scale: float | None = None, bits: int | None = None,
                  chunk_samples: int = 1 << 20, engine: str = "auto",
                  progress: bool = False) -> Onsets:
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
    progress : bool
        Show a tqdm progress bar (seconds of audio).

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
    from acoustics.traces import TraceReader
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
        get = lambda a, b: reader.read(a, b)[:, channel]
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
    if not isinstance(chunk_samples, (int, np.integer)) or chunk_samples < 1024:
        raise ParameterError(f"chunk_samples: expected an integer >= 1024, got {chunk_samples!r}")
    margin = int(max(0.02 * fs, 8 * p.window_s * fs, 4 * p.pre_s * fs)) + 8
    tables, noises = [], []
    train = get(0, min(n, int(2 * fs)))  # the first 2 s set the filter and the scale
    taps = design_detection_filter(train, fs, highpass_hz=p.highpass_hz)
    scale = block_scale(train, fs, taps, p) if train.size >= 8 * p.window_s * fs else None
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=n / fs, unit="s", unit_scale=False, desc="onsets", leave=False,
                   bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s audio [{elapsed}<{remaining}]")
    try:
        for start in range(0, n, chunk_samples):
            a = max(0, start - margin)
            b = min(n, start + chunk_samples + margin)
            block = get(a, b)
            tab, nr = detect_onsets_block(block, fs, params=p, own=(start - a, min(n, start + chunk_samples) - a),
                                          full_scale=full_scale, bits=bits, engine=engine,
                                          detection_taps=taps, stat_scale=scale)
            if len(tab):
                tab["t_s"] += a / fs
                tab["index"] += a
                tables.append(tab)
            if np.isfinite(nr):
                noises.append(nr)
            if bar is not None:
                bar.update((min(n, start + chunk_samples) - start) / fs)
    finally:
        if bar is not None:
            bar.close()
    table = pd.concat(tables, ignore_index=True) if tables else _empty_table()
    table = table.sort_values("t_s", kind="stable").reset_index(drop=True)
    noise = float(np.median(noises)) if noises else float("nan")
    log.info("%d clicks, noise RMS %.3g", len(table), noise)
    return Onsets(table=table, sample_rate_hz=fs, noise_rms=noise, params=p)
