"""Drive-locked detection of weak impacts: fold, per-phase matched filter, period classes.

A vibrated block lands at (nearly) fixed phases of the drive.  When the first
pass (:mod:`acoustics.onsets`) may have missed impacts -- at low SNR it may find
none at all -- :func:`detect_locked_impacts` uses that prior:

1. **Fold.**  One streamed sweep band-passes the trace (the first pass's
   conditioning filter) and adds ``y**2`` into bins of the drive cycle (0.1 ms
   wide; the cycle from the drive-reference fit, or ``t f`` without one).  Over
   hundreds of periods the impacts' energy piles up at their phases while the
   noise averages out.  Its jump statistic (power over the next 1 ms minus 1.5 x
   that over the 1 ms before, in robust standard deviations of the bins: the
   decaying ringing after an impact makes it negative) peaks at the impacts'
   onset phases (``fold_z``, default 3.5; the strongest within 0.1 cycle, the
   chatter gap, kept; the fold over two cycles adds the phases of a branch landing
   every other cycle, and the two-cycle synchronous average -- the samples
   themselves, where a drive-locked landing adds coherently -- those above z 8).
   No peak: the state is not drive-locked (e.g. chaotic) and nothing is done.  A
   phase row whose template, re-centred once, still has its onset beyond the lag
   search and at another row's phase sees that row's landings
   late in its windows, and is dropped (:func:`_drop_echo_rows`).
2. **Windows and templates.**  Every drive cycle gets one window per peak phase
   (``pre_s`` before the predicted onset, ``template_s`` after, +-``search_s``
   of lag).  Per phase, the template is the mean of its windows, then twice the
   mean of the confident ones aligned by their lags.  Score = correlation peak
   (best lag, 1/4 sample) / the matched filter's noise level -- its robust spread
   over windows at phases away from every peak (noise only).
3. **Confident impacts.**  Score above ``thr_full`` = the Gaussian quantile of
   ``alpha / (windows x lags)`` (default alpha 0.01: < 1 % chance of one false
   impact in the whole trace, whatever the state), and an amplitude (least-squares
   scale of the template) of at least ``min_amplitude_rel`` (0.3) of the phase's
   landings -- the decaying ringing of an earlier landing matches the filter too,
   but weakly.
4. **Period classes.**  A period-n state lands at the same phases every n drive
   cycles: with classes (cycle mod n, phase), the period is the n (up to
   ``max_period``) of least BIC for the rate of confident windows per class
   (:func:`_period_by_bic`); a class is occupied with > 5 % confident windows, >= 3
   of them, and its mean window must show a landing's onset
   (:func:`_drop_ringing_classes`).  A faint row -- no occupied class, or one with
   few confident windows -- is scored again against its class's mean window, each
   window against the mean of the others (:func:`_retemplate_rows`; the class is
   occupied on the median of those scores against the noise-only null).  In an
   occupied class a landing is expected in every window: its lag is searched only
   within the class's spread of lags (+-max(1, 3 x robust spread) samples), and the
   window is an impact by a two-component mixture -- the noise component measured by
   the same search on noise-only windows, the landing component and the occupancy (at
   most 0.99) fitted by EM -- when its posterior exceeds 1/2 (and its amplitude
   reaches ``min_amplitude_rel``).  Windows of other classes need
   the empty-class threshold (``alpha_empty``, 0.01 % per trace; ``thr_full``
   without a period) and that amplitude, scored on what is left of them after their
   class's mean window (what every cycle puts there: the ringing of a landing at
   another phase, which the matched filter also matches; with it, a noise excursion
   that alone stays below the threshold can pass it), a window the template
   averages against the template without it (:func:`_empty_class_scores`).

The analyser's other stages (grouping, re-timing against the common template,
phases) treat the accepted windows like first-pass impacts; a window that is a
landing the first pass already found is not added, but replaces the first-pass
onset when the two lie further apart than the re-timing's onset search
(:func:`acoustics.flight_times._add_locked_impacts`).
"""
from __future__ import annotations

import functools
import logging
import math

import numpy as np
from beadcol.acoustics._filters import norm_isf

log = logging.getLogger(__name__)

# (the fold's kernel lives in acoustics._kernels, beside the filter it calls: numba's
# cache is invalidated by changes to the kernel's own source file only, so a kernel
# calling another module's kernel could keep a stale copy of it)
from beadcol.acoustics._kernels import _fold_power, _fold_power_k  # noqa: F401


# --------------------------------------------------------------------------------------
# the fold: band-pass and fold the power by drive phase, streamed (kernel
# acoustics._kernels._fold_power)
# --------------------------------------------------------------------------------------
def _fold_bins_py(y, c, acc, cnt, k_c=1):
    """Pure-Python reference of :func:`acoustics._kernels._fold_bins_k`: ``y**2`` of the
    samples at cycles ``c`` into the ``acc.size // k_c`` one-cycle bins of cycle
    ``floor(c) mod k_c``."""
    nb = acc.size // k_c
    b = np.minimum(((c - np.floor(c)) * nb).astype(np.int64), nb - 1)
    b = b + nb * (np.floor(c).astype(np.int64) % k_c)
    acc += np.bincount(b, weights=y * y, minlength=acc.size)
    cnt += np.bincount(b, minlength=acc.size)


def _fold_power_py(sos, x, z, c0, dc, acc, cnt, y=None, k_c=1):
    """Pure-Python reference of :func:`_fold_power_k` (of :func:`_fold_power`: ``k_c`` 1)."""
    from scipy.signal import sosfilt
    y, zf = sosfilt(sos, x, zi=z)
    z[:] = zf
    _fold_bins_py(y, c0 + np.arange(x.size) * dc, acc, cnt, k_c)


def fold_trace(get, n_samples: int, sample_rate_hz: float, band_hz, cycles_at_0: float,
               cycles_per_s: float, *, bin_s: float = 1e-4, chunk_samples: int = 1 << 20,
               engine: str = "auto", conditioned: np.ndarray | None = None,
               two_cycles: bool = False, coherent: bool = False,
               average_cycles: int = 256):
    """Mean band-passed power per drive-phase bin (``bin_s`` wide), streamed in chunks.

    The filter runs continuously over the chunks (started in the steady state of
    the first sample), so memory is one chunk.  ``conditioned``: the trace already
    band-passed by that filter (:func:`acoustics.onsets.conditioned_trace`), folded as
    it is -- or its consecutive parts ``[(start, samples), ...]``
    (:func:`acoustics.onsets.conditioned_parts`), each folded into its own bins (in the
    pool's thread but the first), the bins then added in order.  Returns the fold,
    shape (nb,).  ``two_cycles``: also the fold over two drive cycles (shape (2 nb,),
    phase in units of two cycles), from the same sweep -- a period-2 state's branch
    lands in one half of it only, twice as distinct as in the one-cycle fold, which
    is then the sum of its two halves; returns ``(fold, fold_2)``.  ``coherent`` (with
    ``two_cycles``): also the two-cycle synchronous average of the band-passed samples,
    one bin per sample period (``round(2 fs / f)`` bins; :func:`acoustics._kernels.
    _coherent_fold_k`), over the first ``average_cycles`` drive cycles (256: ~10 s at 25
    Hz; the phases it finds are scored on every cycle, and a faint branch of 75 two-cycle
    periods already stands at z 10-17 at 10 dB -- over a 40-s trace the average cost
    ~4 ms more), from the same sweep; returns ``(fold, fold_2, average_2)``.
    """
    from beadcol.acoustics.onsets import _band_sos, _scratch, _zi
    fs = sample_rate_hz
    nb1 = max(8, int(round(1.0 / (cycles_per_s * bin_s))))
    k_c = 2 if two_cycles else 1
    nb = k_c * nb1  # (the bins of the fold swept: over k_c cycles)
    coherent = bool(coherent and two_cycles)
    ns = max(16, int(round(2 * fs / cycles_per_s))) if coherent else 0
    acc, cnt = np.zeros(nb + ns), np.zeros(nb + ns)  # (the coherent bins after the fold's)
    dc = cycles_per_s / fs
    from beadcol.acoustics._kernels import _coherent_fold_k, _coherent_fold_py, _fold_both_k
    coh_k = _coherent_fold_py if engine == "python" else _coherent_fold_k

    n_avg = int(math.ceil(average_cycles / cycles_per_s * fs)) if coherent else 0

    def averaged(n, g0):  # (how many of n samples from sample g0 on the average takes)
        return max(0, min(n, n_avg - g0))

    def average_part(y, n, i0, c0, g0, acc, cnt):  # (y[0] is sample g0 of the trace)
        m = averaged(n, g0)
        if m > 0:
            coh_k(y, m, i0, c0, dc, acc[nb:], cnt[nb:])

    def fold_part(y, n, i0, c0, dc, acc, cnt, g0=0):
        # (the fold over k_c cycles and the synchronous average of its first samples, one
        # sweep: _kernels._fold_both_k)
        _fold_both_k(y, n, i0, c0, dc, acc[:nb], cnt[:nb], k_c, acc[nb:], cnt[nb:],
                     averaged(n, g0))

    def out(acc, cnt):
        f = acc[:nb] / np.maximum(cnt[:nb], 1.0)
        if k_c == 1:
            return f
        res = ((acc[:nb1] + acc[nb1:nb]) / np.maximum(cnt[:nb1] + cnt[nb1:nb], 1.0), f)
        if coherent:
            res = res + (acc[nb:] / np.maximum(cnt[nb:], 1.0),)
        return res
    if isinstance(conditioned, list) and engine != "python" and n_samples <= chunk_samples \
            and sum(part.size for _, part in conditioned) == n_samples:
        from beadcol.acoustics.onsets import _pool
        bins = [(np.zeros(nb + ns), np.zeros(nb + ns)) for _ in conditioned[1:]]
        futs = [_pool(1).submit(fold_part, part, part.size, lo, cycles_at_0, dc, a_, c_, lo)
                for (lo, part), (a_, c_) in zip(conditioned[1:], bins)]
        lo, part = conditioned[0]
        fold_part(part, part.size, lo, cycles_at_0, dc, acc, cnt, lo)
        for f, (a_, c_) in zip(futs, bins):
            f.result()
            acc += a_
            cnt += c_
        return out(acc, cnt)
    if isinstance(conditioned, list):
        from beadcol.acoustics.onsets import _scratch
        y = _scratch("fold_parts", n_samples)
        for lo, part in conditioned:
            y[lo:lo + part.size] = part
        conditioned = y
    if conditioned is not None and conditioned.size == n_samples:
        if engine == "python":
            for a in range(0, n_samples, chunk_samples):
                yc = conditioned[a:a + chunk_samples]
                _fold_bins_py(yc, cycles_at_0 + a * dc + np.arange(yc.size) * dc, acc[:nb],
                              cnt[:nb], k_c)
                average_part(yc, yc.size, a, cycles_at_0, a, acc, cnt)
        elif n_samples > chunk_samples:  # (the cycles counted per chunk, as below)
            # every other chunk in the pool's thread, each into its own bins, added in order
            from beadcol.acoustics.onsets import _pool
            parts = [(a, min(n_samples, a + chunk_samples) - a)
                     for a in range(0, n_samples, chunk_samples)]
            bins = [(np.zeros(nb + ns), np.zeros(nb + ns)) for _ in parts]
            futs = [_pool(1).submit(fold_part, conditioned[a:a + m], m, 0,
                                    cycles_at_0 + a * dc, dc, *bins[i], a)
                    for i, (a, m) in enumerate(parts) if i % 2]
            for i, (a, m) in enumerate(parts):
                if i % 2 == 0:
                    fold_part(conditioned[a:a + m], m, 0, cycles_at_0 + a * dc, dc, *bins[i], a)
            for f in futs:
                f.result()
            for a_, c_ in bins:
                acc += a_
                cnt += c_
        elif n_samples >= 1 << 17:
            # two halves side by side (the second in the pool's thread), their bins added
            from beadcol.acoustics.onsets import _pool
            h = n_samples // 2
            acc2, cnt2 = np.zeros(nb + ns), np.zeros(nb + ns)
            fut = _pool(1).submit(fold_part, conditioned[h:], n_samples - h, h,
                                  cycles_at_0, dc, acc2, cnt2, h)
            fold_part(conditioned, h, 0, cycles_at_0, dc, acc, cnt)
            fut.result()
            acc += acc2
            cnt += cnt2
        else:
            fold_part(conditioned, n_samples, 0, cycles_at_0, dc, acc, cnt)
        return out(acc, cnt)
    sos = _band_sos(fs, *band_hz)
    kern = _fold_power_py if engine == "python" else _fold_power_k
    z = None
    for a in range(0, n_samples, chunk_samples):
        x = np.ascontiguousarray(get(a, min(n_samples, a + chunk_samples)), dtype=np.float64)
        if z is None:
            z = np.ascontiguousarray(_zi(sos) * x[0])
        y = _scratch("fold", x.size)
        kern(sos, x, z, cycles_at_0 + a * dc, dc, acc[:nb], cnt[:nb], y, k_c)
        average_part(y, x.size, a, cycles_at_0, a, acc, cnt)  # (y: the chunk band-passed)
    return out(acc, cnt)


def fold_peaks(fold: np.ndarray, cycles_per_s: float, *, sum_s: float = 1e-3,
               ratio: float = 1.5, merge_cycles: float = 0.1, z_min: float = 8.0,
               max_peaks: int = 16):
    """Impact phases in a fold: where its power *starts*.

    The fold's jump statistic -- its sum over the next ``sum_s`` minus ``ratio``
    times its sum over the ``sum_s`` before, as in the first pass: the decaying
    ringing after an impact makes it negative -- in robust standard deviations of
    its bins; its peaks above ``z_min``, the strongest within ``merge_cycles``
    (default 0.1 cycle, the chatter gap) kept.  Returns ``(phases_cycles, z)``
    (strongest first), empty when there is none or when more than ``max_peaks``
    are found (not a drive-locked state).
    """
    nb = fold.size
    w = max(1, int(round(sum_s * cycles_per_s * nb)))
    ext = np.concatenate([fold[-w:], fold, fold[:w]])
    cs = np.concatenate([[0.0], np.cumsum(ext)])
    fwd = cs[2 * w:2 * w + nb] - cs[w:w + nb]
    bwd = cs[w:w + nb] - cs[:nb]
    J = fwd - ratio * bwd
    med = _median(J)
    mad = 1.4826 * _median(np.abs(J - med))
    if not mad > 0:
        return np.zeros(0), np.zeros(0)
    z = (J - med) / mad
    loc = np.flatnonzero((z > z_min) & (z >= np.roll(z, 1)) & (z >= np.roll(z, -1)))
    loc = loc[np.argsort(z[loc])[::-1]]
    m = max(1, int(round(merge_cycles * nb)))
    keep = []
    for j in loc:
        if all(min(abs(j - k), nb - abs(j - k)) > m for k in keep):
            keep.append(int(j))
    if len(keep) > max_peaks:
        return np.zeros(0), np.zeros(0)
    keep = np.asarray(keep, np.int64)
    return (keep + 0.5) / nb, z[keep]


def locked_phases(fold: np.ndarray, frequency_hz: float, df_hz: float = 0.0, *,
                  fold_z: float = 3.5, fold_2: np.ndarray | None = None,
                  average_2: np.ndarray | None = None, average_z: float = 8.0) -> np.ndarray:
    """The drive phases (cycles) where impacts land, from a fold: :func:`fold_peaks`
    above ``fold_z``, the strongest within the chatter gap (0.1 / f) kept.

    ``fold_2``: the fold over two drive cycles (:func:`fold_trace` ``two_cycles``); its
    peaks above ``fold_z`` add their phases (mod 1) not within the gap of one found: a
    period-2 state's weak branch lands in every other cycle, so the one-cycle fold
    averages it with as many empty cycles (Gamma = 4.6, 10 dB: z 2.8-3.8 there, as
    high as noise reaches; in the two-cycle fold twice the contrast).  ``average_2``: the
    two-cycle synchronous average (:func:`fold_trace` ``coherent``); the peaks of its
    power above ``average_z`` (default 8, :func:`fold_peaks`' own default) add their
    phases likewise: a landing locked to the drive adds there coherently, so a branch
    whose power the folds show at z ~3 (Gamma = 4.6, 10 dB, ~10 % of noise draws: the
    branch then lost whole) stands at z 10-17, and noise (at 10-20 dB, 12 draws) never
    reached 3.
    """
    fd = frequency_hz + df_hz
    merge = min(0.5, 0.1 * fd / frequency_hz)
    ph, _ = fold_peaks(fold, fd, z_min=fold_z, merge_cycles=merge)
    if fold_2 is None:
        return ph
    ph2, _ = fold_peaks(fold_2, fd / 2, z_min=fold_z, merge_cycles=merge / 2)
    out = list(ph)
    extra = [(2 * ph2) % 1.0]
    if average_2 is not None:
        ph3, _ = fold_peaks(average_2 * average_2, fd / 2, z_min=average_z,
                            merge_cycles=merge / 2)
        extra.append((2 * ph3) % 1.0)
    for p in np.concatenate(extra):
        if all(abs((p - q + 0.5) % 1.0 - 0.5) > merge for q in out):
            out.append(float(p))
    return np.asarray(out, float)


# --------------------------------------------------------------------------------------
# the pass
# --------------------------------------------------------------------------------------
def _windows(get, n_samples, sos, starts, length, lead=256, engine="auto", out=None,
             conditioned=None):
    """Conditioned windows ``[start, start + length)`` (``lead`` samples of filter run-in).

    A window leaving the trace is zero outside it (after conditioning).
    ``conditioned``: the whole trace already band-passed by ``sos``
    (:func:`acoustics.onsets.conditioned_trace`), or its consecutive parts
    ``[(start, samples), ...]`` (:func:`acoustics.onsets.conditioned_parts`: the same
    samples without the assembled copy); the windows are then its samples (no
    run-in: they differ from re-filtered ones by the run-in's start-up error, ~1e-10 of
    the hum and offset for the first pass's bands).
    Returns the windows and how many of their samples lie inside the trace.
    """
    from beadcol.acoustics.flight_times import conditioned_windows
    starts = np.asarray(starts, np.int64)
    avail = np.clip(n_samples - starts, 0, length)
    if isinstance(conditioned, list):  # (consecutive parts, :func:`fold_trace`'s form)
        if sum(part.size for _, part in conditioned) != n_samples:
            conditioned = None
        elif engine != "python" and len(conditioned) <= 2:
            from beadcol.acoustics._kernels import _gather_rows2
            if out is None:
                out = np.empty((starts.size, length))
            y0 = conditioned[0][1]
            y1 = conditioned[1][1] if len(conditioned) == 2 else y0[:0]
            _gather_rows2(y0, y1, np.ascontiguousarray(starts), out)
            return out, avail
        else:
            conditioned = np.concatenate([part for _, part in conditioned])
    if conditioned is not None and conditioned.size == n_samples:
        if out is None:
            out = np.empty((starts.size, length))
        if engine == "python":
            for i, s0 in enumerate(starts):
                out[i] = 0.0
                if s0 >= 0:
                    out[i, : avail[i]] = conditioned[s0:s0 + avail[i]]
                elif -s0 < length:  # (zero before the trace, as _gather_rows)
                    take = min(length + s0, n_samples)
                    out[i, -s0:-s0 + take] = conditioned[:take]
        else:
            from beadcol.acoustics._kernels import _gather_rows
            _gather_rows(conditioned, np.ascontiguousarray(starts), out)
        return out, avail  # (zero before and after the trace, as below)
    # (a window leaving the trace: what lies inside, zero outside)
    y, _ = conditioned_windows(get, n_samples, sos, starts, length, lead, engine=engine,
                               out=out, partial=True)
    return y, avail


def _template_onset(tmpl, r, fs, window_s: float = 0.25e-3, ratio: float = 1.5,
                    rel: float = 0.5) -> int:
    """Onset index of a (high-SNR) template: where its power *first* jumps.

    The jump is the power in the next ``window_s`` minus ``ratio`` x the power in the
    ``window_s`` before; its maximum over the first run above ``rel`` x its global
    maximum locates the click.  (Not the global maximum: a plate re-hit a few tenths of
    a ms after the landing can add as large a jump to the averaged template -- whose own
    onset is a little smeared by the windows' lag errors -- and the phase would be
    re-centred on the re-hit.)  The onset is then the first sample, from 2 before that
    maximum and within ``window_s`` after it, reaching half the template's largest
    magnitude there: for a click shorter than the window the jump is flat over the
    window's length ahead of it, and its maximum was placed by noise up to 0.14 ms
    early (Gamma = 4.6, 12 dB, the weak branch: its impacts then 75-250 us early).
    """
    w = max(2, int(round(window_s * fs)))
    e = np.concatenate([[0.0], np.cumsum(tmpl * tmpl)])
    i = np.arange(w, tmpl.size - w)
    if i.size == 0:
        return 0
    jump = (e[i + w] - e[i]) - ratio * (e[i] - e[i - w])
    top = float(jump.max())
    if not top > 0:
        return int(i[np.argmax(jump)])
    above = jump > rel * top
    a = int(np.argmax(above))
    b = a + int(np.argmin(above[a:])) if not above[a:].all() else jump.size
    best = int(i[a + np.argmax(jump[a:b])])
    lo, hi = max(0, best - 2), min(tmpl.size, best + w)
    mag = np.abs(tmpl[lo:hi])
    return lo + int(np.argmax(mag >= 0.5 * mag.max())) if mag.size else best


def _median(x) -> float:
    """``numpy.median`` of a 1-D float array without NaN, by selection (the same value;
    numpy's call costs more than the selection on a few hundred values)."""
    from beadcol.acoustics._kernels import _median_of
    x = np.ascontiguousarray(x, dtype=np.float64)
    if x.size == 0:
        return float("nan")
    return float(_median_of(x, np.empty(x.size)))


def _reference_amplitude(amp, score, conf):
    """A phase's landing amplitude: the median over the better-scoring half of its
    confident windows (robust to windows holding only the ringing of an earlier
    landing, which the matched filter also finds, at a small amplitude)."""
    if not conf.any():
        return 0.0
    a = amp[conf][np.argsort(score[conf])[::-1]]
    return _median(a[: max(1, (a.size + 1) // 2)])


def _locked_iterations_py(wins, avail, noise_mid, r, pre, thr_full, min_rel, on_w, on_ratio,
                          on_rel, first_attempt, init_sel, init_shift, tmpl, shift, amp, score,
                          gain, in_tmpl, tmpl_shift, *, fs):
    """Pure-Python reference of :func:`acoustics._kernels._locked_iterations`."""
    from beadcol.acoustics._kernels import _xcorr_shift_py, _align_windows_py
    L = tmpl.size
    full = (avail >= L + 2 * r) & (np.asarray(init_sel) != 0)
    t = wins[full, r:r + L].mean(axis=0)
    in_tmpl[:], tmpl_shift[:] = full, 0.0
    if np.size(init_shift) == wins.shape[0] and full.any():
        t = np.zeros(L)
        _align_windows_py(wins, full, init_shift, r, t)
        tmpl_shift[full] = np.asarray(init_shift)[full]
    K = wins.shape[0]
    shift[:], amp[:], score[:], gain[:] = 0.0, 0.0, 0.0, 1.0
    noise = float("nan")
    tone = functools.partial(_template_onset, r=r, fs=fs, window_s=on_w / fs, ratio=on_ratio,
                             rel=on_rel)
    for it in range(3):
        if it == 2 and first_attempt and abs(tone(t) - pre) > 1:
            break  # (the phase is re-centred on this template: the last scoring would be
            # discarded)
        ee = float(t @ t)
        noise = 1.4826 * float(np.median(np.abs(noise_mid @ t))) if noise_mid.size else 0.0
        if not (ee > 0 and noise > 0):
            break
        _xcorr_shift_py(wins, t, r, 4, shift, amp, np.zeros(0))
        # a window cut by the end of the trace: the noise of the part of the template left
        cum = np.concatenate([[0.0], np.cumsum(t * t)])
        gain[:] = np.sqrt(np.maximum(cum[np.clip(avail - r, 0, L)], 1e-30 * ee) / ee)
        score[:] = amp * ee / (noise * gain)
        conf = score > thr_full
        a_ref = _reference_amplitude(amp, score, conf)
        conf &= amp > min_rel * a_ref
        if conf.sum() < 3 or it == 2:
            break
        new = np.zeros(L)
        _align_windows_py(wins, conf, shift, r, new)
        t = new
        in_tmpl[:], tmpl_shift[:] = conf, shift
    tmpl[:] = t
    return noise, tone(t) - pre


def _null_scores(k, noise_wins, tmpl, r, noise):
    """Median and robust spread of the score (best lag within +-r) on noise-only windows."""
    if noise_wins.shape[0] < 20 or noise_wins.shape[1] < tmpl.size + 2 * r or not noise > 0:
        return float("nan"), float("nan")
    nw = np.ascontiguousarray(noise_wins[:, : tmpl.size + 2 * r])
    m = nw.shape[0]
    a = np.zeros(m)
    k["xcorr_gemm"](nw, tmpl, r, 4, np.zeros(m), a, np.zeros(0))  # (no rho)
    s0 = a * float(tmpl @ tmpl) / noise
    med = float(np.median(s0))
    return med, 1.4826 * float(np.median(np.abs(s0 - med)))


def _empty_class_scores(k, rw, sel, r, min_windows: int = 8, noise_mid=None):
    """Scores, amplitudes and lags of the windows ``sel`` of an empty class, each scored
    on what is left of it after removing what the class's windows hold in common.

    The windows of a class outside the occupied ones share what lands at other
    phases: e.g. the ringing of a landing 8 ms earlier, the same in every drive
    cycle (the state is drive-locked), which the matched filter also matches -- at
    its best lag the score of such a window is that ringing's correlation plus the
    noise's, a tail the noise-only null does not have.  Their mean over the class's
    windows (not the confident ones; at least ``min_windows`` whole windows, else
    nothing is removed) estimates it; each window is scored without it, its noise
    level scaled for the mean's own noise (by sqrt(1 -+ 1/n) for windows in and out
    of the mean).  A window the template averages (``rw['in_tmpl']``, at lag
    ``rw['tmpl_shift']``) is scored against the template without it, its noise level
    measured anew on ``noise_mid`` (the noise-only windows): against its own template it
    would match its own noise -- a noise window that crossed the threshold once, and
    joined the template, rose by 0.2-1.2 noise units (more with fewer windows in the
    template), the false landings of 1-2.5 % of period-2 traces at 10 dB.  Returns
    ``(score, amplitude, shift)`` for ``np.flatnonzero(sel)``.
    """
    idx = np.flatnonzero(sel)
    w = rw["wins"][idx]  # (a copy)
    m = w.shape[1]
    avail = rw["avail"][idx]
    bg = (avail >= m) & ~rw["conf"][idx]
    nb = int(bg.sum())
    infl = np.ones(idx.size)
    if nb >= min_windows:
        w -= w[bg].mean(axis=0)
        for j in np.flatnonzero(avail < m):  # (zero past the end of the trace, as before)
            w[j, max(0, int(avail[j])):] = 0.0
        infl = np.sqrt(np.where(bg, 1.0 - 1.0 / nb, 1.0 + 1.0 / nb))
    tm = rw["tmpl"]
    sh, a = np.zeros(idx.size), np.zeros(idx.size)
    w = np.ascontiguousarray(w)
    k["xcorr_gemm"](w, tm, r, 4, sh, a, np.zeros(0))
    score = a * float(tm @ tm) / (rw["noise"] * rw["gain"][idx] * infl)
    _leave_one_out(k, rw, idx, w, r, noise_mid, infl, score, a, sh)
    return score, a, sh


def _leave_one_out(k, rw, idx, w, r, noise_mid, infl, score, a, sh, r_search=None):
    """Rescore, in place, the windows ``idx`` of a phase row that its template averages
    (``rw['in_tmpl']``, at lags ``rw['tmpl_shift']``) against the template without them,
    its noise level measured anew on ``noise_mid``: against its own template a window
    matches its own noise (a noise window in a template of n adds ~sqrt(L / n) noise
    units at lag 0).  ``w``: the windows scored (rows of ``idx``, as they are or with a
    common part removed; ``L + 2 r_search`` samples, the lags searched within
    ``+-r_search``, default the row's ``r``, and reported from the middle of ``w``),
    ``infl`` their noise inflation; ``score``, ``a``, ``sh``: their scores, amplitudes
    and lags, overwritten for the windows in the template.  Nothing is done with fewer
    than 3 windows in the template or 20 noise windows."""
    rs = r if r_search is None else r_search
    in_t = rw.get("in_tmpl")
    n_t = int(np.count_nonzero(in_t)) if in_t is not None else 0
    if not (n_t >= 3 and noise_mid is not None and noise_mid.shape[0] >= 20):
        return
    tm = rw["tmpl"]
    L = tm.size
    js = np.flatnonzero(in_t[idx])
    if js.size == 0:
        return
    ii = idx[js]
    # (the templates without each window and its best lag in one kernel, their noise
    # levels from one product with the noise-only windows)
    tj = np.empty((js.size, L))
    s1, a1 = np.zeros(js.size), np.zeros(js.size)
    k["loo_xcorr"](np.ascontiguousarray(w[js]), np.ascontiguousarray(rw["wins"][ii]),
                   np.ascontiguousarray(rw["tmpl_shift"][ii], dtype=np.float64), tm,
                   float(n_t), r, rs, 4, tj, s1, a1)
    ee = np.einsum("ij,ij->i", tj, tj)
    from beadcol.acoustics._kernels import _abs_median_rows
    noise_j = np.empty(js.size)
    _abs_median_rows(tj @ noise_mid.T, noise_j)
    noise_j *= 1.4826
    cum = np.concatenate([np.zeros((js.size, 1)), np.cumsum(tj * tj, axis=1)], axis=1)
    c = np.clip(rw["avail"][ii] - r, 0, L).astype(np.int64)
    g = np.sqrt(np.maximum(cum[np.arange(js.size), c], 1e-30 * ee) / np.where(ee > 0, ee, 1.0))
    good = (ee > 0) & (noise_j > 0)
    sh[js[good]] = s1[good]
    a[js[good]] = a1[good]
    score[js[good]] = (a1 * ee / (np.where(good, noise_j, 1.0) * g * infl[js]))[good]


def _occupied_posterior(s, g, mu0, sd0, iterations: int = 30, pi_max: float = 0.99):
    """Posterior probability that each window of an occupied class holds a landing.

    Two-component mixture: noise ``N(mu0, sd0)`` (measured on noise-only windows
    with the same search) and a landing ``N(g mu1, sd1)`` (``g`` <= 1: the part of
    the template inside the trace); the class's occupancy ``pi`` (at most
    ``pi_max``), ``mu1`` and ``sd1`` are fitted by EM.
    """
    sd0 = max(sd0, 1e-6)
    mu1 = float(np.median(s / g))
    sd1 = 1.0
    pi = 0.9
    e0 = np.exp(-0.5 * ((s - mu0) / sd0) ** 2) / sd0  # the noise part is fixed
    for _ in range(iterations):
        l0 = (1 - pi) * e0
        l1 = pi * np.exp(-0.5 * ((s - g * mu1) / sd1) ** 2) / sd1
        w = l1 / np.maximum(l0 + l1, 1e-300)
        if w.sum() < 1:
            break
        old = (pi, mu1, sd1)
        pi = float(min(pi_max, max(0.01, w.mean())))
        mu1 = float(np.sum(w * s * g) / np.sum(w * g * g))
        sd1 = float(max(0.5, math.sqrt(np.sum(w * (s - g * mu1) ** 2) / w.sum())))
        if max(abs(a - b) for a, b in zip(old, (pi, mu1, sd1))) < 1e-12:
            break  # converged
    l0 = (1 - pi) * np.exp(-0.5 * ((s - mu0) / sd0) ** 2) / sd0
    l1 = pi * np.exp(-0.5 * ((s - g * mu1) / sd1) ** 2) / sd1
    return l1 / np.maximum(l0 + l1, 1e-300)


_NOISE_DRAWS: dict = {}


def _noise_positions(n_samples, L, n_noise, cycles_at_0, fs, fd, ph):
    """Starts of the noise-only windows: ``8 n_noise`` positions drawn by
    ``default_rng(0)`` (the same draw for the same trace length: kept), the first
    ``n_noise`` of those at least 8 ms (else 4 ms, when fewer than 50 are) after every
    peak ``ph`` and ending 1 ms before the next.

    The cycles since a peak as ``x - floor(x)``, one phase at a time: equal to the
    bit to ``x % 1.0`` (both are one rounding of the same exact fraction), a quarter
    of its cost on a (positions x phases) array reduced along its short axis.
    """
    key = (256, max(257, n_samples - L), 8 * n_noise)
    draw = _NOISE_DRAWS.get(key)
    if draw is None:
        if len(_NOISE_DRAWS) > 16:
            _NOISE_DRAWS.clear()
        draw = _NOISE_DRAWS[key] = np.random.default_rng(0).integers(*key)
        draw.flags.writeable = False
    c = cycles_at_0 + draw / fs * fd
    since = []
    for p in ph:
        x = c - p
        since.append(x - np.floor(x))  # (cycles since the peak p)
    span = (L / fs + 1e-3) * fd
    for after_s in (8e-3, 4e-3):
        lo = after_s * fd
        far = np.ones(draw.size, bool)
        for x in since:
            far &= (x >= lo) & (x + span <= 1.0)
        if np.count_nonzero(far) >= 50:
            break
    return draw[far][:n_noise]


def _class_counts(rows, n_top: int) -> dict:
    """Per period n <= ``n_top`` and phase row: the confident and the usable windows per
    class ``cycle mod n`` (two int arrays of length n)."""
    out = {}
    for n in range(1, n_top + 1):
        out[n] = [(np.bincount(rw["cyc"][rw["conf"] & rw["ok"]] % n, minlength=n),
                   np.bincount(rw["cyc"][rw["ok"]] % n, minlength=n)) for rw in rows]
    return out


def _occupied_classes(counts_n, min_frac: float):
    """The occupied classes of one period n (:func:`_class_counts` ``[n]``): at least 3
    confident windows, more than ``min_frac`` of the class's windows.  Returns the least
    fill among them (0 when none) and their ``(row, class)`` pairs."""
    occ, q = [], []
    for i, (n_conf, n_ok) in enumerate(counts_n):
        for c in range(n_conf.size):
            nc = int(n_conf[c])
            frac = nc / max(1, int(n_ok[c]))
            if frac > min_frac and nc >= 3:
                occ.append((i, c))
                q.append(frac)
    return (min(q) if q else 0.0), occ


def _period_by_bic(rows, n_top: int, min_frac: float, counts: dict | None = None) -> int:
    """The period n (drive cycles) that best explains which windows are confident.

    Each phase row's windows fall in classes ``cycle mod n``; each class gets its own
    rate of confident windows (binomial).  The n of least BIC (-2 log-likelihood +
    (rows x n) log(windows)) wins: a larger n must earn its extra classes, so a
    period-2 state gives 2 (not 4, whose classes repeat 2's rates, nor 1, which mixes
    a full and an empty class), a period-4 state 4 (not 3: mod 3 mixes its classes).
    (The older rule -- the n whose *least-filled* occupied class is filled best --
    chose n = 1 for a period-2 state whose weak branch only 15-25 % of the windows
    confirm: its loud phase, half filled under n = 1, scored above the weak class
    under n = 2.)  0 when no class of the n found holds at least 3 confident windows at
    a rate above ``min_frac``.  ``counts``: :func:`_class_counts` of the rows.
    """
    if counts is None:
        counts = _class_counts(rows, n_top)
    n_win = sum(int(rw["ok"].sum()) for rw in rows)
    if n_win == 0:
        return 0
    log_w = math.log(n_win)
    best, best_bic = 0, math.inf
    for n in range(1, n_top + 1):
        ll = 0.0
        for k, m in counts[n]:
            for kk, mm in zip(k.tolist(), m.tolist()):
                if 0 < kk < mm:
                    q = kk / mm
                    ll += kk * math.log(q) + (mm - kk) * math.log1p(-q)
        bic = -2.0 * ll + len(rows) * n * log_w
        if bic < best_bic - 1e-9:
            best, best_bic = n, bic
    return best if _occupied_classes(counts[best], min_frac)[1] else 0


def _onset_jump(mean, on: int, w: int, ratio: float = 2.0) -> bool:
    """Whether a class's mean window has a landing's power jump at index ``on``: its mean
    power over the ``w`` samples from ``on`` above ``ratio`` x that over the ``w`` before
    (the decaying ringing of an earlier landing, the same in every window of a class,
    has none: ~0.9; noise ~1, within a factor ~2)."""
    a = mean[on:on + w]
    b = mean[max(0, on - w):on]
    if a.size == 0 or b.size == 0:
        return False
    return bool(np.mean(a * a) > ratio * np.mean(b * b))


def _drop_ringing_classes(rows, classes, r, pre, L, fs) -> dict:
    """The occupied classes without those whose mean window (at lag 0, over the class's
    complete windows) has no landing: its onset (:func:`_template_onset`) more than the
    lag search ``r`` from the windows' onset point, or no power jump there
    (:func:`_onset_jump`, over the 0.5-ms pre-window).  Such a class holds what every
    drive cycle puts at that phase -- the ringing of a loud landing ~7 ms earlier (Gamma
    = 4.6, 12 dB: a fold noise peak there, re-centred, 7 of 75 windows past the full
    threshold on that ringing, then 34 false landings from the occupied-class
    posterior) -- and its windows go to the empty-class rule, which scores them on what
    is left after that common part."""
    M = L + 2 * r
    out = {}
    for (i, c), sel in classes.items():
        rw = rows[i]
        use = sel & rw["ok"] & (rw["avail"] >= M)
        if use.sum() >= 8:
            mean = rw["wins"][use, r:r + L].mean(axis=0)
            on = _template_onset(mean, r, fs)
            if abs(on - pre) > r or not _onset_jump(mean, on, pre):
                log.info("drive-locked pass: phase %.4f, class %d: its mean window has no "
                         "landing onset (ringing of another); decided as an empty class",
                         rw["p"], c)
                continue
        out[(i, c)] = sel
    return out


def _class_z(k, noise_wins, tmpl, r, noise, s_c):
    """How far a class's leave-one-out scores ``s_c`` stand above the noise-only null of
    ``tmpl`` (:func:`_null_scores`): their median's distance from the null's, in standard
    errors of a median (``1.2533 sd0 sqrt(2 / n)``, the variance doubled because each pair
    of windows meets in both leave-one-out means).  None without a null or 8 scores."""
    mu0, sd0 = _null_scores(k, noise_wins, tmpl, r, noise)
    if not (sd0 > 0 and s_c.size >= 8):
        return None
    return (_median(s_c) - mu0) / (1.2533 * sd0 * math.sqrt(2.0 / s_c.size))


def _narrowed_lags(shifts, r):
    """The lag range of an occupied class: ``(c0, r2)``, its centre (the median of
    ``shifts``) and half-width (3 robust spreads, 1 to ``r - 1`` samples), or None when
    it would reach beyond the windows' +-``r``."""
    centre = _median(shifts)
    spread = 1.4826 * _median(np.abs(shifts - centre))
    r2 = int(min(r - 1, max(1, math.ceil(3 * spread))))
    c0 = int(round(centre))
    return None if abs(c0) + r2 > r else (c0, r2)


def _null_moments(k, noise_wins, tmpl, r2, noise):
    """Mean and standard deviation of the score on the noise-only windows, lags within
    +-``r2`` (the null of an occupied class's narrowed search), or None with < 20."""
    L = tmpl.size
    if noise_wins.shape[0] < 20 or noise_wins.shape[1] < L + 2 * r2:
        return None
    from beadcol.acoustics.onsets import _scratch  # (contiguous, in a per-thread work array)
    nw = _scratch("locked_noise_r2", noise_wins.shape[0] * (L + 2 * r2)).reshape(
        noise_wins.shape[0], L + 2 * r2)
    nw[:] = noise_wins[:, : L + 2 * r2]
    s0 = np.zeros(nw.shape[0])
    k["xcorr_gemm"](nw, tmpl, r2, 4, np.zeros(nw.shape[0]), s0, np.zeros(0))
    s0 = s0 * float(tmpl @ tmpl) / noise
    return float(np.mean(s0)), float(np.std(s0))


def _aligned_class_mean(k, iterate, rw, idx, s_c, a_c, sh_c, noise_wins, noise_mid, r, pre, L,
                        on_w):
    """One alignment round of a class mean: the mean of the class's complete windows
    ``idx`` aligned at their leave-one-out lags ``sh_c`` (a branch whose landings jitter
    against the drive -- by 20-100 us -- is smeared in the mean at lag 0: its ringing,
    a few kHz, averages out), the row scored against it as the pass's rounds score
    (``iterate`` with that first template and no threshold), its class's windows again
    against the mean of the others, and the class's z against the null of the new
    template.  Returns ``(row, scores, amplitudes, lags, z)`` or None."""
    wins, avail = rw["wins"], rw["avail"]
    K = wins.shape[0]
    init = np.zeros(K, np.uint8)
    init[idx] = 1
    shifts = np.zeros(K)
    shifts[idx] = sh_c
    if int((init.astype(bool) & (avail >= L + 2 * r)).sum()) < 8:
        return None
    t2, shift, amp = np.empty(L), np.empty(K), np.empty(K)
    score, gain = np.empty(K), np.empty(K)
    in_t, ts = np.empty(K, np.uint8), np.empty(K)
    noise, d_on = iterate(wins, avail, noise_mid, r, pre, math.inf, 0.0, on_w, 1.5, 0.5, False,
                          init, shifts, t2, shift, amp, score, gain, in_t, ts)
    if not noise > 0:
        return None
    new = dict(rw, tmpl=t2, score=score, shift=shift, amp=amp, noise=noise, gain=gain,
               d_on=float(d_on), in_tmpl=in_t.astype(bool), tmpl_shift=ts)
    s2, a2, sh2 = score[idx].copy(), amp[idx].copy(), shift[idx].copy()
    _leave_one_out(k, new, idx, wins[idx], r, noise_mid, np.ones(idx.size), s2, a2, sh2)
    z = _class_z(k, noise_wins, t2, r, noise, s2)
    return None if z is None else (new, s2, a2, sh2, z)


def _retemplate_rows(rows, classes, n, k, iterate, gather, noise_wins, noise_mid, r, pre, L,
                     thr_full, thr_class, min_rel, on_w, fs, fd, *, weak_frac: float = 0.5,
                     max_conf: int = 40, fold_tol_s: float = 1e-3, align_rounds: int = 1):
    """Rows without an occupied class under the period ``n`` (>= 2), and rows whose one
    occupied class has fewer than ``weak_frac`` of its windows confident, scored again
    against one class's mean window (the occupied one, for the latter).

    A row's template starts as the mean of all its windows -- for a branch that lands
    in one cycle of ``n``, ``1/n`` of its waveform in the noise of all -- and the rounds
    that follow, twice the mean of the few windows above the full threshold, can settle
    on noise: at 10 dB (Gamma = 4.6, the weak branch at oracle z ~4) the branch was
    then lost whole, in every window of its class (19 of 200 noise draws).  Here the
    template of each class ``c`` with at least 8 complete windows is the mean of those
    windows, kept as it is (a template rebuilt from the few of them above the threshold
    is noisier than the mean of all: 4-13 windows, whose leave-one-out scores then fall
    below it); each window of the class is scored against the mean of the others
    (:func:`_leave_one_out`: in its own mean a window matches its own noise, by
    ~sqrt(L / n_windows) noise units).  The class is occupied when the median of those
    scores stands above the noise-only null's (:func:`_null_scores`, the same template
    and lag search) by ``thr_class`` standard errors (``1.2533 sd0 sqrt(2 / n)``: the
    median's, doubled in variance for the scores' shared windows -- each pair of windows
    meets in both leave-one-out means), and when the mean's onset (``_template_onset``)
    lies within the lag search ``r`` of the windows' onset point: a landing at this
    phase, not the decaying ringing of an earlier one that every window of the class
    holds (its power has no jump).  Of the classes that pass, the one of largest z
    replaces the row; its windows are then decided as an occupied class's, on their
    leave-one-out scores (``rw['loo']``; ``detect_locked_impacts``' decisions).  A faint
    row that the usual rule found occupied decides better so too (the mean of its 75
    windows is a better template than that of the 5-40 confident ones): Gamma = 4.6 at
    10 dB (`beadcol bench audio --gamma 4.6 --duration-s 6 --snr-db 12 10 --draws 100`
    with and without this rescoring, the other passes alike) it misses about a third as
    many landings, none false.  The mean is taken at the row's phase, or at the fold's (``rw['p_fold']``,
    windows from ``gather(p)``) when the row's own re-centring on its noisy template
    moved it more than ``fold_tol_s`` from there (a faint row 1.1 ms past its landings,
    onto the chatter after them: 74 false landings); it is re-centred once on its own
    onset and must stay within ``fold_tol_s`` of the fold's phase -- or come back to
    within 2 samples of the row's own phase (the fold's peak off, the row right: the
    class mean at the fold's phase, 2.9 ms before the landings, re-centred onto them;
    a faint branch is otherwise lost whole at Gamma 4.6, 10 dB).
    Only while its template is poor: fewer than ``max_conf`` (40) confident windows -- a
    mean of that many aligned landings is as good a template as the class's mean (over a
    40-s trace a row of 500 windows, 40 % confident under the stricter Bonferroni
    threshold, was rescored for 9 ms and no landing).
    Returns ``(rows, classes)``.
    """
    M = L + 2 * r
    for i, rw in enumerate(rows):
        occ = [c for (ii, c) in classes if ii == i]
        cands = range(n)
        if occ:
            if len(occ) != 1:
                continue
            sel = ((rw["cyc"] % n) == occ[0]) & rw["ok"]
            n_conf = int(rw["conf"][sel].sum())
            if not (n_conf < weak_frac * sel.sum() and n_conf < max_conf):
                continue
            cands = occ
        best = None
        for c in cands:
            # at the row's phase (its windows) unless its re-centring on its own noisy
            # template moved it beyond fold_tol_s from the fold's phase (a faint row 1.1
            # ms, onto the chatter after its landings): then at the fold's; re-centred
            # once on the class mean's onset, and within fold_tol_s of the fold's phase
            p0 = rw.get("p_fold", rw["p"])
            near = abs((rw["p"] - p0 + 0.5) % 1.0 - 0.5) <= fold_tol_s * fd
            p = rw["p"] if near else p0
            got = None
            for attempt in range(2):
                got = ((rw["cyc"], rw["t"], rw["starts"], rw["wins"], rw["avail"])
                       if attempt == 0 and near else gather(p))
                if got is None:
                    break
                c_p, t_p, starts, wins, avail = got
                init = ((c_p % n) == c) & (avail >= M)
                if init.sum() < 8:
                    got = None
                    break
                K = wins.shape[0]
                tmpl, shift, amp = np.empty(L), np.empty(K), np.empty(K)
                score, gain = np.empty(K), np.empty(K)
                in_tmpl, tmpl_shift = np.empty(K, np.uint8), np.empty(K)
                # (no threshold: the first template, the class's mean, stays; one scoring)
                noise, d_on = iterate(wins, avail, noise_mid, r, pre, math.inf, min_rel, on_w,
                                      1.5, 0.5, False, init.astype(np.uint8), np.zeros(0), tmpl,
                                      shift, amp, score, gain, in_tmpl, tmpl_shift)
                if attempt == 0 and abs(d_on) > 1 and noise > 0:
                    p = p + d_on / fs * fd
                    continue
                break
            if got is None or not (noise > 0 and abs(d_on) <= r
                                   and _onset_jump(tmpl, pre + int(round(d_on)), pre)):
                continue
            # (within fold_tol_s of the fold's phase -- or, for a row that had moved away,
            # back at the row's own phase: the fold's class mean re-centred on its onset
            # to where the row's own template had put it, two estimates agreeing)
            if abs((p - p0 + 0.5) % 1.0 - 0.5) > fold_tol_s * fd and (
                    near or abs((p - rw["p"] + 0.5) % 1.0 - 0.5) > 2.0 / fs * fd):
                continue
            ok = np.ones(starts.size, bool)
            new = dict(rw, p=p, cyc=c_p, t=t_p, starts=starts, wins=wins, avail=avail, ok=ok,
                       tmpl=tmpl, score=score, shift=shift, amp=amp, noise=noise, gain=gain,
                       d_on=float(d_on), in_tmpl=in_tmpl.astype(bool), tmpl_shift=tmpl_shift)
            idx = np.flatnonzero((c_p % n) == c)
            s_c, a_c, sh_c = score[idx].copy(), amp[idx].copy(), shift[idx].copy()
            _leave_one_out(k, new, idx, wins[idx], r, noise_mid, np.ones(idx.size), s_c, a_c,
                           sh_c)
            z = _class_z(k, noise_wins, tmpl, r, noise, s_c)
            if z is None or not z > thr_class:
                continue
            for _ in range(align_rounds):
                got = _aligned_class_mean(k, iterate, new, idx, s_c, a_c, sh_c, noise_wins,
                                          noise_mid, r, pre, L, on_w)
                if got is None:
                    break
                new2, s2_, a2_, sh2_, z2 = got
                if not z2 > thr_class:
                    break
                new, s_c, a_c, sh_c, z = new2, s2_, a2_, sh2_, z2
            if best is None or z > best[0]:
                a_ref = _reference_amplitude(a_c, s_c, np.ones(idx.size, bool))
                conf = np.zeros(K, bool)
                conf[idx] = (s_c > thr_full) & (a_c > min_rel * a_ref)
                new.update(a_ref=a_ref, conf=conf, loo=(c, idx, s_c, a_c, sh_c))
                best = (z, c, new)
        if best is not None:
            z, c, new = best
            log.info("drive-locked pass: phase %.4f scored against the mean of class %d of "
                     "%d's windows (phase %.4f): occupied at z %.1f", rw["p"], c, n, new["p"], z)
            rows[i] = new
            classes[(i, c)] = (new["cyc"] % n) == c
    return rows, classes


def _drop_echo_rows(rows, r: int, fs: float, fd: float, *, merge_cycles: float) -> list:
    """The phase rows without those that see another row's landings.

    A row whose template's onset, re-centred once, is still more than the lag search
    ``r`` (samples) from its windows' onset point, and lies within ``merge_cycles`` of
    another row's phase, holds that row's landings late in its windows: a noise peak
    of the fold up to ~4 ms before the landings' phase, re-centred on its own noise
    template to where every window holds a landing near its end.  All its windows
    match, and every impact would be timed ``d_on`` early -- the chatter grouping then
    takes them for the landings (Gamma 5.3, 10 dB: one draw in 200, every impact 3.7
    ms early).  It is dropped.  A row off by as much without another row there (a weak
    branch whose noisy template's onset is poorly placed) is kept, as before.
    """
    keep = [rw for rw in rows if abs(rw["d_on"]) <= r]
    out = []
    for rw in rows:
        if abs(rw["d_on"]) > r:
            onset = rw["p"] + rw["d_on"] / fs * fd
            near = [q["p"] for q in keep
                    if abs((onset - q["p"] + 0.5) % 1.0 - 0.5) <= merge_cycles]
            if near:
                log.info("drive-locked pass: phase %.4f dropped (its template's onset %+d "
                         "samples off, at the landings of phase %.4f)", rw["p"],
                         int(round(rw["d_on"])), near[0])
                continue
        out.append(rw)
    return out


def detect_locked_impacts(get, n_samples: int, sample_rate_hz: float, frequency_hz: float,
                          band_hz, *, cycles_at_0: float = 0.0, df_hz: float = 0.0,
                          skip_t_s=None, skip_before_s: float = 1e-3,
                          skip_after_s: float | None = None,
                          pre_s: float = 0.5e-3, template_s: float = 4e-3,
                          search_s: float = 0.3e-3, alpha: float = 0.01,
                          alpha_empty: float = 1e-4,
                          fold_z: float = 3.5, max_period: int = 8, n_noise: int = 600,
                          min_amplitude_rel: float = 0.3, fold: np.ndarray | None = None,
                          chunk_samples: int = 1 << 20, engine: str = "auto",
                          conditioned: np.ndarray | None = None,
                          phases_cycles: np.ndarray | None = None,
                          min_occupied_frac: float = 0.05) -> dict:
    """The drive-locked pass (module docstring).

    Parameters
    ----------
    get : callable ``(start, stop) -> ndarray``
        Raw microphone samples.
    frequency_hz, df_hz : float
        The drive frequency and its correction from the reference fit (Hz).
    band_hz : (low, high or None)
        The conditioning band (the first pass's).
    cycles_at_0 : float
        Drive phase at sample 0, in cycles (``phi0 / 2 pi``; 0 without a reference).
    fold : ndarray, optional
        The trace's fold (:func:`fold_trace` with these ``band_hz``, ``cycles_at_0``
        and ``frequency_hz + df_hz``), when already computed.
    phases_cycles : ndarray, optional
        ``locked_phases(fold, frequency_hz, df_hz, fold_z=fold_z)``, when already known.
    conditioned : ndarray or list, optional
        The whole trace band-passed in ``band_hz`` (the first pass's
        :func:`acoustics.onsets.conditioned_trace`, or its parts,
        :func:`acoustics.onsets.conditioned_parts`): the windows are cut from it
        instead of being band-passed one by one.
    alpha, alpha_empty : float
        Chance of a false landing per trace that the full threshold ``thr_full`` allows
        (Bonferroni over all windows and lags; default 1 %), and that a window outside
        the period's occupied classes must beat (default 0.01 %: a landing the periodic
        state does not predict needs a hundred times the evidence, ~0.9 noise units more
        -- at 1 %, 1-2.5 % of period-2 traces at 10 dB had a false landing there; the
        search over quarter-sample lags and the template's own windows lift noise
        beyond the bound; at 0.1 % 2 in 1400 independent draws at 10 dB and 2 in 800 at
        Gamma 4.3, 10-12 dB; at 0.01 % 1 and 0, and no landing lost in any of them).
        Without a period, ``alpha`` applies everywhere.
    min_occupied_frac : float
        A class (cycle mod n, phase) is occupied when at least 3 and more than this
        fraction of its windows are confident (default 0.05; it was 0.2, which left a
        weak branch that only 12-19 % of its windows confirm, at Gamma 4.3 / 4.6 and
        10 dB, to the empty-class rule: missed whole; then 0.1, which still lost the weak
        branch whole in 49 of 200 noise draws at Gamma 4.6, 10 dB -- 19 at 0.05, no
        draw worse, no false landing added in 1400 draws at 10 dB and 800 at 12-15 dB).
        A false confident window is rare
        (the full threshold is Bonferroni-corrected over all windows and lags).  The
        period is the n that best explains which windows are confident
        (:func:`_period_by_bic`); when that n has no occupied class, the older rule (the
        n whose least-filled occupied class is filled best).
    skip_t_s : array, optional
        Impacts already found: windows whose predicted onset lies within
        ``skip_before_s`` before or ``skip_after_s`` (default ``0.1 / f``) after one
        are not reported (they are scored, so that the templates and classes see them).

    Returns
    -------
    dict
        ``t_s`` (predicted onset + lag, s), ``score``, ``amplitude`` (peak of the
        scaled template, trace unit), ``phases_cycles`` (fold peaks), ``period``
        (drive cycles, 0 when none), ``thr_full``, ``noise`` and ``n_windows``.
    """
    from beadcol.acoustics.onsets import _band_sos, _kernels
    fs = sample_rate_hz
    fd = frequency_hz + df_hz
    out = {"t_s": np.zeros(0), "score": np.zeros(0), "amplitude": np.zeros(0),
           "row": np.zeros(0, np.int64),
           "phases_cycles": np.zeros(0), "period": 0, "thr_full": float("nan"),
           "noise": float("nan"), "n_windows": 0}
    if fold is None:
        fold = fold_trace(get, n_samples, fs, band_hz, cycles_at_0, fd,
                          chunk_samples=chunk_samples, engine=engine, conditioned=conditioned)
    ph = (np.asarray(phases_cycles, float) if phases_cycles is not None
          else locked_phases(fold, frequency_hz, df_hz, fold_z=fold_z))
    out["phases_cycles"] = ph
    if ph.size == 0:
        return out
    k = _kernels(engine)
    sos = _band_sos(fs, *band_hz)
    pre = int(round(pre_s * fs))
    L = pre + int(round(template_s * fs))
    r = max(2, int(round(search_s * fs)))
    n_cyc = int(math.ceil(n_samples / fs * fd)) + 1
    cyc = np.arange(-1, n_cyc + 1)
    # noise: windows at phases away from every peak
    pos = _noise_positions(n_samples, L, n_noise, cycles_at_0, fs, fd, ph)
    # (into a per-thread work array: the noise windows are a fixed ~1 MB, and a fresh
    # one costs its page faults on every analysis)
    from beadcol.acoustics.onsets import _scratch
    nw_all = _scratch("locked_noise", pos.size * (L + 2 * r)).reshape(pos.size, L + 2 * r)
    noise_wins, nav = _windows(get, n_samples, sos, pos, L + 2 * r, engine=engine, out=nw_all,
                               conditioned=conditioned)
    full_nw = nav >= L + 2 * r
    noise_wins = noise_wins if full_nw.all() else noise_wins[full_nw]
    noise_mid = _scratch("locked_noise_mid", noise_wins.shape[0] * L).reshape(-1, L)
    noise_mid[:] = noise_wins[:, r:r + L]  # (contiguous once: matmul copied it every time)
    thr_full = norm_isf(alpha / max(1, ph.size * n_cyc * (2 * r + 1)))
    thr_empty = norm_isf(alpha_empty / max(1, ph.size * n_cyc * (2 * r + 1)))
    out["thr_full"] = thr_full
    on_w = max(2, int(round(0.25e-3 * fs)))  # (_template_onset's window)
    if engine == "python":
        iterate = functools.partial(_locked_iterations_py, fs=fs)
    else:
        from beadcol.acoustics._kernels import _locked_iterations as iterate
    def gather(p):
        """The windows at phase ``p`` (cycles): ``(cycles, predicted onsets, starts,
        windows, samples inside the trace)``, or None with fewer than 8."""
        t_pred = (cyc + p - cycles_at_0) / fd
        starts = np.round(t_pred * fs).astype(np.int64) - pre - r
        # (from the band-passed trace a window may start before the trace -- zero there
        # -- so that a landing in its first 0.8 ms is scored too; streamed, it may not)
        inside = ((starts >= (2 - r - pre if conditioned is not None else 0))
                  & (starts + r + pre + int(0.5e-3 * fs) <= n_samples))
        if inside.sum() < 8:
            return None
        starts = starts[inside]
        wins, avail = _windows(get, n_samples, sos, starts, L + 2 * r, engine=engine,
                               conditioned=conditioned)
        return cyc[inside], t_pred[inside], starts, wins, avail

    def phase_row(p):
        p_fold = p
        for attempt in range(2):
            got = gather(p)
            if got is None:
                return None
            c_p, t_p, starts, wins, avail = got
            ok = np.ones(starts.size, bool)
            K = wins.shape[0]
            tmpl, shift, amp = np.empty(L), np.empty(K), np.empty(K)
            score, gain = np.empty(K), np.empty(K)
            in_tmpl, tmpl_shift = np.empty(K, np.uint8), np.empty(K)
            noise, d_on = iterate(wins, avail, noise_mid, r, pre, thr_full, min_amplitude_rel,
                                  on_w, 1.5, 0.5, attempt == 0, np.ones(K, np.uint8),
                                  np.zeros(0), tmpl, shift, amp, score, gain, in_tmpl, tmpl_shift)
            # re-centre the phase on the template's onset (the fold's peak is only
            # as sharp as its bins and noise allow), then score once more
            if attempt == 0 and abs(d_on) > 1:
                p = p + d_on / fs * fd
                continue
            break
        a_ref = _reference_amplitude(amp, score, ok & (score > thr_full))
        return dict(p=p, p_fold=p_fold, cyc=c_p, t=t_p, starts=starts, wins=wins, avail=avail,
                    ok=ok, tmpl=tmpl, score=score, shift=shift, amp=amp, noise=noise, gain=gain,
                    a_ref=a_ref, d_on=float(d_on), in_tmpl=in_tmpl.astype(bool),
                    tmpl_shift=tmpl_shift)

    if conditioned is not None and engine != "python" and ph.size > 1:
        # the phases side by side: the pool's thread takes every other one (the kernels
        # release the GIL; windows cut from the band-passed trace need no shared reader)
        from beadcol.acoustics.onsets import _pool
        futs = {i: _pool(1).submit(phase_row, ph[i]) for i in range(1, ph.size, 2)}
        got = {i: phase_row(ph[i]) for i in range(0, ph.size, 2)}
        got.update({i: f.result() for i, f in futs.items()})
        rows = [got[i] for i in range(ph.size) if got[i] is not None]
    else:
        rows = [rw for rw in map(phase_row, ph) if rw is not None]
    rows = _drop_echo_rows(rows, r, fs, fd, merge_cycles=min(0.5, 0.1 * fd / frequency_hz))
    if not rows:
        return out
    out["noise"] = float(np.median([rw["noise"] for rw in rows]))
    out["n_windows"] = int(sum(rw["score"].size for rw in rows))
    for rw in rows:
        rw["conf"] = rw["ok"] & (rw["score"] > thr_full) & (rw["amp"] > min_amplitude_rel
                                                            * rw["a_ref"])
    # period classes (cycle mod n, phase) and the period n
    best_n, classes = 0, {}
    n_top = min(max_period, max(1, n_cyc // 8))
    counts = _class_counts(rows, n_top)
    n_bic = _period_by_bic(rows, n_top, min_occupied_frac, counts)
    if n_bic:
        best_n = n_bic
        _, occ = _occupied_classes(counts[n_bic], min_occupied_frac)
        classes = {(i, c): (rows[i]["cyc"] % n_bic) == c for (i, c) in occ}
    else:  # (the older rule: the n whose least-filled occupied class is filled best)
        quals = {n: _occupied_classes(counts[n], min_occupied_frac) for n in range(1, n_top + 1)}
        q_max = max(v[0] for v in quals.values())
        if q_max > 0:
            for n in range(1, n_top + 1):
                if quals[n][0] >= 0.9 * q_max:
                    best_n = n
                    classes = {(i, c): (rows[i]["cyc"] % n) == c for (i, c) in quals[n][1]}
                    break
    classes = _drop_ringing_classes(rows, classes, r, pre, L, fs)
    if best_n >= 2:
        n_tests = max(1, best_n * len(rows))  # (every class of every row: an upper bound)
        rows, classes = _retemplate_rows(rows, classes, best_n, k, iterate, gather, noise_wins,
                                         noise_mid, r, pre, L, thr_full,
                                         norm_isf(alpha_empty / n_tests), min_amplitude_rel,
                                         on_w, fs, fd)
    out["period"] = best_n
    # decisions
    gap = skip_after_s if skip_after_s is not None else 0.1 / frequency_hz

    def _posterior(s_, g_, mu0, sd0):
        if engine == "python":
            return _occupied_posterior(s_, g_, mu0, sd0)
        from beadcol.acoustics._kernels import _occupied_posterior_k
        post = np.empty(s_.size)
        _occupied_posterior_k(s_, g_, mu0, sd0, 30, 0.99, post)
        return post
    skip = np.sort(np.asarray(skip_t_s, float)) if skip_t_s is not None else np.zeros(0)
    def decide(i):
        rw = rows[i]
        # outside the occupied classes a window needs the empty-class threshold
        # (thr_empty, alpha_empty; thr_full without a period) and an
        # amplitude of min_amplitude_rel of the phase's landings, both measured on what
        # is left of it after the class's common part (_empty_class_scores: e.g. the
        # ringing of a landing at another phase, the same in every cycle, which the
        # filter also matches; a window the template averages against the template
        # without it), and a score beyond its class's own null: the
        # threshold's distance from the noise-only null (same search, noise-only
        # windows) measured from the class's median, in units of its spread where that
        # exceeds the noise-only one
        acc = rw["conf"].copy()
        shift = rw["shift"].copy()
        redo = []  # (windows, scores, amplitudes) of the empty classes decided
        n_cl = best_n if best_n > 0 else 1
        null = None
        for c in range(n_cl):
            if (i, c) in classes:
                continue
            sel = ((rw["cyc"] % n_cl) == c) & rw["ok"]
            if sel.sum() < 8 or not acc[sel].any():
                continue
            if null is None:  # (only where there is something to decide)
                null = _null_scores(k, noise_wins, rw["tmpl"], r, rw["noise"])
            mu0, sd0 = null
            if not sd0 > 0:
                continue
            sc_, am_, sh_ = _empty_class_scores(k, rw, sel, r, noise_mid=noise_mid)
            med = _median(sc_)
            sd = 1.4826 * _median(np.abs(sc_ - med))
            thr_e = thr_empty if best_n > 0 else thr_full
            thr_c = max(thr_e, med + (thr_e - mu0) * max(1.0, sd / sd0))
            idx = np.flatnonzero(sel)
            acc[idx] &= (sc_ > thr_c) & (am_ > min_amplitude_rel * rw["a_ref"])
            shift[idx] = sh_  # (timed, scored and scaled on what is left of them)
            redo.append((idx, sc_, am_))
        t_on = (rw["starts"] + r + shift + pre) / fs
        score = rw["score"].copy()
        for idx, sc_, am_ in redo:
            score[idx] = sc_
            rw["amp"][idx] = am_
        for (ii, c), sel in classes.items():
            if ii != i:
                continue
            # the lags searched again within 3 spreads of the class's centre, against
            # the noise-only windows' same search; the windows decided by the posterior
            tm = rw["tmpl"]
            if "loo" in rw and rw["loo"][0] == c:
                # (scored against the mean of the others: the centre from the better-
                # scoring half's lags -- over +-r a landing at z ~4 takes a noise peak or
                # another cycle of its ringing up to 0.3 ms off in ~1 of 10 windows)
                _, idx, s_c, a_c, sh_c = rw["loo"]
                rng_ = _narrowed_lags(sh_c[s_c >= _median(s_c)], r)
                if rng_ is None:
                    continue
                c0, r2 = rng_
                g = rw["gain"][idx]
                # (a window whose best lag over +-r lies inside the narrowed range, with the
                # sample either side its fine grid reads, keeps it: the same samples against
                # the same template; the others are searched again)
                s2, a2, sh = s_c.copy(), a_c.copy(), sh_c - c0
                redo = np.flatnonzero(np.abs(sh) > r2 - 2)
                if redo.size:
                    sub = np.ascontiguousarray(rw["wins"][idx[redo], r + c0 - r2:r + c0 + r2 + L])
                    s_r, a_r, sh_r = np.zeros(redo.size), np.zeros(redo.size), np.zeros(redo.size)
                    k["xcorr_gemm"](sub, tm, r2, 4, sh_r, a_r, np.zeros(0))
                    s_r = a_r * float(tm @ tm) / (rw["noise"] * g[redo])
                    _leave_one_out(k, rw, idx[redo], sub, r, noise_mid, np.ones(redo.size), s_r,
                                   a_r, sh_r, r_search=r2)
                    s2[redo], a2[redo], sh[redo] = s_r, a_r, sh_r
                onset = pre + rw["d_on"]  # (the class mean's own onset)
            else:
                rng_ = _narrowed_lags(rw["shift"][sel & rw["conf"]], r)
                if rng_ is None:
                    continue
                c0, r2 = rng_
                idx = np.flatnonzero(sel & rw["ok"])
                sub = np.ascontiguousarray(rw["wins"][idx, r + c0 - r2:r + c0 + r2 + L])
                sh, a2 = np.zeros(idx.size), np.zeros(idx.size)
                k["xcorr_gemm"](sub, tm, r2, 4, sh, a2, np.zeros(0))
                g = rw["gain"][idx]
                s2 = a2 * float(tm @ tm) / (rw["noise"] * g)
                onset = pre
            null = _null_moments(k, noise_wins, tm, r2, rw["noise"])
            if null is None:
                continue
            post = _posterior(s2, g, *null)
            acc[idx] = (post > 0.5) & (a2 > min_amplitude_rel * rw["a_ref"])
            score[idx] = s2
            t_on[idx] = (rw["starts"][idx] + r + c0 + sh + onset) / fs
            rw["amp"][idx] = a2
        acc &= rw["ok"]
        if skip.size:
            j = np.searchsorted(skip, t_on, side="right") - 1
            after = (j >= 0) & (t_on - skip[np.maximum(j, 0)] < gap)
            jn = np.minimum(j + 1, skip.size - 1)
            before = (j + 1 < skip.size) & (skip[jn] - t_on < skip_before_s)
            acc &= ~after & ~before
        peak = float(np.max(np.abs(rw["tmpl"]))) if rw["tmpl"].size else 0.0
        return t_on[acc], score[acc], rw["amp"][acc] * peak, np.full(int(acc.sum()), i)

    if conditioned is not None and engine != "python" and len(rows) > 1:
        # the phases side by side again (their classes' searches are independent)
        from beadcol.acoustics.onsets import _pool
        futs = {i: _pool(1).submit(decide, i) for i in range(1, len(rows), 2)}
        got = {i: decide(i) for i in range(0, len(rows), 2)}
        got.update({i: f.result() for i, f in futs.items()})
        dec = [got[i] for i in range(len(rows))]
    else:
        dec = [decide(i) for i in range(len(rows))]
    ts, sc, am, rw_i = ([d[q] for d in dec] for q in range(4))
    t = np.concatenate(ts)
    o = np.argsort(t, kind="stable")
    out.update(t_s=t[o], score=np.concatenate(sc)[o], amplitude=np.concatenate(am)[o],
               row=np.concatenate(rw_i)[o])
    return out
