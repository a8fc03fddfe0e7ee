"""Stage 3, classification: plate collisions and bead-bead clicks, from the trace's own clicks.

Each detected click gets a coarse onset (Akaike's change point of the band-passed
trace near its detection, less the band's group delay) and a spectral centroid:
a short Hann-windowed spectrum of the raw samples from its onset on (about 0.6 ms;
a quadratic fit removed first, which takes the hum and the drift out of so short a
window), less what it starts in: the spectrum of the same length just before its
onset where that stretch rings above the noise (a bead-bead click in a landing's
4-ms ringing is read without the plate's modes, a landing a millisecond after a
bead-bead click without the beads'), else the noise floor learned by
:mod:`.condition`; weighted over the bins above its ``min_low_hz`` where the training
found the clicks' power -- not the detection band's alone, which may hold only the
beads' modes where their clicks outnumber the landings.  A click that adds no power
there has no centroid and is not a plate click.  Plate collisions ring in the plate's low modes,
bead-bead clicks in the beads' higher ones; the log-centroids of the clicks at least
20 dB above the noise (a fainter click's centroid is mostly the noise's) are split in
two by the threshold of least within-class variance (Otsu).  The split is used only
when the two classes are distinct -- centres at least 1.5x apart and Ashman's D
above 2 -- and each holds at least 3 clicks; otherwise every click is a plate click (a click
without a centroid too).
The plate's class is the one holding most of the clicks that open a chain (follow a
quiet gap of the grouping rule): every flight ends with a landing, and a landing
opens a chain, so landings outnumber the bead-bead clicks of mid-flight there.
(A landing's first click may itself carry the beads' modes -- a block landing as
one cluster rings in both -- so the class's pitch is not assumed.)  In a fluidized
column that count misleads: the beads collide all through the flights, their clicks
outnumber the landings several times and open chains about as often as the landings
do.  So where the two classes open chains at like rates (the larger share less than
:data:`OPENER_SHARE_RATIO` times the smaller; a block's chatter seldom opens one),
the plate's class is the one whose clicks keep to the drive's phase the more (the
length of the mean of ``exp(i 2 pi f t)`` over its clicks): a landing meets the
plate while it moves in a part of its cycle, the beads meet each other at any
phase -- given the drive's frequency, and where the two lengths differ by more than
1.5 ``sqrt(1/n_1 + 1/n_2)`` (``n`` the classes' training clicks; the difference of two
lengths of like classes scatters by about 0.7 of that: 1.5 is about two of its
standard deviations); otherwise the count decides.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from beadcol.acoustics._kernels import kernels
from beadcol.acoustics.condition import Band
from beadcol.acoustics.detect import Events

__all__ = ["ClickFeatures", "Classification", "Echoes", "assign_clicks", "click_features",
           "classify_clicks", "find_echoes", "later_clicks", "OPENER_SHARE_RATIO"]

#: Below this ratio of the two classes' chain-opening shares the drive's phase picks
#: the plate's class (module docstring).
OPENER_SHARE_RATIO = 1.5
#: How many ``sqrt(1/n_1 + 1/n_2)`` the classes' drive-phase coherence lengths must
#: differ by for the phase to pick the plate's class (module docstring).
_PHASE_SCATTER_X = 1.5
#: The split's least centre ratio, Ashman's D and class size; the least SNR (dB) of a
#: click that trains it (a fainter click's centroid is mostly the noise's).
_MIN_RATIO, _MIN_D, _MIN_CLASS, _MIN_SNR_DB = 1.5, 2.0, 3, 20.0
#: A later click's power over that of the 0.3 ms before it (:func:`later_clicks`).
_MIN_RISE = 4.0
#: The echo search (:func:`find_echoes`): longest lag (s), the lags' bin (s), an echo's
#: distance from its path's lag (s), least pairs of a path, least share of the clicks
#: in the strongest path's bin.
_ECHO_MAX_DELAY_S, _ECHO_BIN_S, _ECHO_TOL_S, _ECHO_MIN_PAIRS, _ECHO_MIN_SHARE = (
    25e-3, 0.1e-3, 1e-3, 5, 0.1)


@dataclass
class ClickFeatures:
    """Per click: onset, amplitude, spectral centroid (:func:`click_features`).

    Attributes
    ----------
    onset_sample : ndarray of int, shape (K,)
        Coarse onset (sample index of the trace).
    amplitude : ndarray, shape (K,)
        Peak of the band-passed trace within 0.5 ms of the onset (trace unit).
    snr_db : ndarray, shape (K,)
        ``20 log10(amplitude / band-passed noise RMS)``.
    centroid_hz : ndarray, shape (K,)
        Noise-corrected spectral centroid of the first ~0.6 ms (Hz; NaN when the
        click adds no power above the floor).
    level : ndarray, shape (K,)
        Root of the largest band-passed window energy of its detection (trace unit x
        sqrt(samples)): the click's loudness over its whole ringing, which the echo
        test compares (a slowly rising click peaks after ``amplitude``'s 0.5 ms).
    added_power : ndarray, shape (K, B), optional
        The power each click adds per bin of ``added_hz`` (the bins its centroid is read
        over), over the ringing it starts in or the noise floor.
    added_hz : ndarray, shape (B,), optional
    """

    onset_sample: np.ndarray
    amplitude: np.ndarray
    snr_db: np.ndarray
    centroid_hz: np.ndarray
    level: np.ndarray
    added_power: np.ndarray | None = field(default=None, repr=False)
    added_hz: np.ndarray | None = field(default=None, repr=False)

    def take(self, rows: np.ndarray) -> ClickFeatures:
        """The clicks ``rows`` (a boolean mask or indices) selects, in that order."""
        return ClickFeatures(*(getattr(self, n)[rows] for n in _PER_CLICK), added_hz=self.added_hz)

    def joined(self, other: ClickFeatures) -> ClickFeatures:
        """These clicks followed by ``other``'s (the bins ``added_hz`` these clicks')."""
        return ClickFeatures(*(np.concatenate([getattr(self, n), getattr(other, n)])
                               for n in _PER_CLICK), added_hz=self.added_hz)


_PER_CLICK = ("onset_sample", "amplitude", "snr_db", "centroid_hz", "level", "added_power")


@dataclass
class Classification:
    """Plate or bead-bead per click (:func:`classify_clicks`).

    Attributes
    ----------
    is_plate : ndarray of bool, shape (K,)
    split_hz : float or None
        Centroid threshold between the classes; None when the clicks form one class.
    plate_hz, bead_hz : float or None
        Geometric mean centroid of each class.
    ashman_d : float or None
        Separation of the two classes (> 2: distinct).
    """

    is_plate: np.ndarray
    split_hz: float | None
    plate_hz: float | None
    bead_hz: float | None
    ashman_d: float | None

    def summary(self) -> str:
        if self.split_hz is None:
            return f"one class of clicks ({self.is_plate.size}, all taken as plate)"
        return (f"plate {int(self.is_plate.sum())} (~{self.plate_hz:.0f} Hz), bead-bead "
                f"{int((~self.is_plate).sum())} (~{self.bead_hz:.0f} Hz), split "
                f"{self.split_hz:.0f} Hz, D {self.ashman_d:.1f}")


def _aic_onsets(y, starts, pre, post, lo, hi, engine):
    out = np.empty(starts.size, dtype=np.int64)
    kernels(engine).aic_onsets(y, np.asarray(starts, np.int64), pre, post, lo, hi, out)
    return out


def group_delay_s(sos: np.ndarray, frequency_hz: float, sample_rate_hz: float) -> float:
    """Group delay (s) of the sections ``sos`` at ``frequency_hz``."""
    w = 2 * math.pi * frequency_hz / sample_rate_hz
    dw = 1e-4 * w
    ph = []
    for ww in (w - dw, w + dw):
        z = np.exp(-1j * ww)
        h = np.prod((sos[:, 0] + sos[:, 1] * z + sos[:, 2] * z * z)
                    / (sos[:, 3] + sos[:, 4] * z + sos[:, 5] * z * z))
        ph.append(np.angle(h))
    d = np.angle(np.exp(1j * (ph[1] - ph[0])))
    return float(-d / (2 * dw) / sample_rate_hz)


def _short_psd(x: np.ndarray, starts: np.ndarray, L: int, fs: float) -> np.ndarray:
    """Hann-windowed periodograms of the ``L`` samples from each start, a quadratic
    fit removed first (the hum and the drift in so short a window), shape (K, L//2+1)."""
    idx = np.clip(np.asarray(starts)[:, None] + np.arange(L), 0, x.size - 1)
    seg = x[idx]
    t = np.linspace(-1, 1, L)
    basis = np.vstack([np.ones(L), t, t * t]).T
    coef, *_ = np.linalg.lstsq(basis, seg.T, rcond=None)
    seg = seg - (basis @ coef).T
    win = np.hanning(L)
    return np.abs(np.fft.rfft(seg * win, axis=1)) ** 2 / (fs * np.sum(win ** 2))


def click_features(x: np.ndarray, events: Events, band: Band, *, engine: str = "auto"
                   ) -> ClickFeatures:
    """Onset, amplitude and spectral centroid of every detected click.

    Parameters
    ----------
    x : ndarray, shape (n,)
        The raw microphone samples.
    events : Events
        From :func:`.detect.detect_events` (with its band-passed trace).
    band : Band
    engine : {'auto', 'numba', 'python'}
    """
    fs = band.sample_rate_hz
    y = events.band_passed
    bs, w = events.block_samples, events.window_blocks
    starts = events.start_sample
    pre = int(round(1e-3 * fs))
    post = w * bs + int(round(0.5e-3 * fs))
    on = _aic_onsets(y, starts, pre, post, pre - 2 * bs, pre + w * bs + bs, engine)
    centre = float(np.sqrt(band.low_hz * (band.high_hz or 0.4 * fs)))
    on = on - int(round(group_delay_s(band.sos, centre, fs) * fs))
    on = np.clip(on, 0, x.size - 1)
    amp, snr, cen, ex, f_hz = _onset_features(x, y, on, band, events.noise_var)
    level = np.sqrt(events.peak_ratio * events.floor[np.clip(events.start_block, 0,
                                                             events.floor.size - 1)])
    return ClickFeatures(onset_sample=on.astype(np.int64), amplitude=amp, snr_db=snr,
                         centroid_hz=cen, level=level, added_power=ex, added_hz=f_hz)


def _onset_features(x: np.ndarray, y: np.ndarray, on: np.ndarray, band: Band,
                    noise_var: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Amplitude, SNR (dB) and the centroid of the power added, of clicks at onsets
    ``on`` (samples) of the raw trace ``x`` and its band-passed ``y``
    (:func:`click_features`)."""
    fs = band.sample_rate_hz
    na = int(round(0.5e-3 * fs))
    idx = np.clip(on[:, None] + np.arange(na), 0, y.size - 1)
    amp = np.max(np.abs(y[idx]), axis=1) if on.size else np.zeros(0)
    snr = 20 * np.log10(np.maximum(amp, 1e-300) / math.sqrt(noise_var))
    # short spectra of the raw samples from each onset
    L = int(2 ** np.clip(round(math.log2(0.6e-3 * fs)), 4, 8))
    p = _short_psd(x, on, L, fs)
    f = np.fft.rfftfreq(L, 1.0 / fs)
    floor = np.interp(f, band.freqs_hz, band.floor_psd)
    # the bins where the training found the clicks' power, above the drive's harmonics:
    # the others hold only noise.  Not only the detection band's: where bead-bead clicks
    # outnumber the landings the band may hold the beads' modes alone, and the plate's
    # lower ones are what tell a landing apart.
    excess = np.interp(f, band.freqs_hz, band.excess_psd)
    above = f >= band.min_low_hz
    top = float(excess[above].max()) if above.any() else 0.0
    sel = above & (excess >= 0.02 * top) if top > 0 else above
    # what the click adds: its spectrum less the ringing it starts in (the same length
    # just before its onset) where that ringing stands above the noise, else less the
    # noise floor (unclipped: the noise's fluctuations average out)
    gap = max(1, int(round(0.05e-3 * fs)))
    before = _short_psd(x, np.maximum(on - L - gap, 0), L, fs)[:, sel]
    fl = floor[sel]
    rings = ((before - fl).sum(axis=1) > 3.0 * math.sqrt(2.0 * float(np.sum(fl * fl))))
    rings &= on >= L + gap
    ex = p[:, sel] - np.where(rings[:, None], before, fl[None, :])
    tot = ex.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cen = np.where(tot > 0, (ex * f[sel]).sum(axis=1) / tot, np.nan)
    return amp, snr, cen, ex, f[sel]


def later_clicks(x: np.ndarray, events: Events, band: Band, features: ClickFeatures, *,
                 engine: str = "auto") -> ClickFeatures:
    """Clicks that start within another's detection, 0.1-1.4 ms after its onset.

    The detector reports one click per run above its threshold, and a landing a
    millisecond after a bead-bead click keeps the run going.  So after each click's
    onset (from 0.1 ms on, for 1.3 ms) the band-passed trace's change point is sought
    again (Akaike's criterion, as for the onsets), and kept where the power of the
    0.3 ms after it is at least :data:`_MIN_RISE` times that of the 0.3 ms before and stands
    10 dB above the noise: a new click rising in the ringing, not the ringing's decay.
    Its level (for the echo test) is its parent's scaled by their amplitudes.
    """
    fs = band.sample_rate_hz
    y = events.band_passed
    d0, post = int(round(0.1e-3 * fs)), int(round(1.3e-3 * fs))
    n = int(round(0.3e-3 * fs))
    s = np.clip(features.onset_sample + d0, 0, max(y.size - post - 1, 0))
    c = _aic_onsets(y, s, 0, post, 0, post, engine)
    idx_a = np.clip(c[:, None] + np.arange(n), 0, y.size - 1)
    idx_b = np.clip(c[:, None] - n + np.arange(n), 0, y.size - 1)
    p_a, p_b = np.mean(y[idx_a] ** 2, axis=1), np.mean(y[idx_b] ** 2, axis=1)
    keep = (p_a >= _MIN_RISE * p_b) & (p_a - p_b >= 10.0 * events.noise_var)
    centre = float(np.sqrt(band.low_hz * (band.high_hz or 0.4 * fs)))
    on = np.clip(c[keep] - int(round(group_delay_s(band.sos, centre, fs) * fs)), 0, x.size - 1)
    amp, snr, cen, ex, f_hz = _onset_features(x, y, on, band, events.noise_var)
    parent = features.amplitude[keep]
    level = features.level[keep] * amp / np.maximum(parent, 1e-300)
    return ClickFeatures(onset_sample=on.astype(np.int64), amplitude=amp, snr_db=snr,
                         centroid_hz=cen, level=level, added_power=ex, added_hz=f_hz)


def classify_clicks(features: ClickFeatures, opens_chain: np.ndarray, *,
                    use: np.ndarray | None = None,
                    drive_phase_rad: np.ndarray | None = None) -> Classification:
    """Split the clicks into plate and bead-bead by their centroids (module docstring).

    Parameters
    ----------
    features : ClickFeatures
    opens_chain : ndarray of bool, shape (K,)
        Clicks that follow a quiet gap (the grouping gap): every flight ends with a
        landing there, so the class holding most of them is the plate's.
    use : ndarray of bool, shape (K,), optional
        The clicks that may train the split (e.g. not the echoes).
    drive_phase_rad : ndarray, shape (K,), optional
        Each click's drive phase (``2 pi f t``, rad): picks the plate's class where
        the two open chains at like rates (module docstring).
    """
    c = features.centroid_hz
    k = c.size
    ok = np.isfinite(c) & (c > 0)
    train = ok & (features.snr_db >= _MIN_SNR_DB)
    if use is not None:
        train &= np.asarray(use, bool)
    one = Classification(is_plate=np.ones(k, bool), split_hz=None, plate_hz=None, bead_hz=None,
                         ashman_d=None)
    if train.sum() < 2 * _MIN_CLASS:
        return one
    v = np.sort(np.log(c[train]))
    n = v.size
    cs, cs2 = np.cumsum(v), np.cumsum(v * v)
    i = np.arange(_MIN_CLASS, n - _MIN_CLASS + 1)  # split after i values
    m1, m2 = cs[i - 1] / i, (cs[-1] - cs[i - 1]) / (n - i)
    within = (cs2[i - 1] - i * m1 ** 2) + ((cs2[-1] - cs2[i - 1]) - (n - i) * m2 ** 2)
    b = int(np.argmin(within))
    j = int(i[b])
    lo, hi = v[:j], v[j:]
    d = math.sqrt(2.0) * (hi.mean() - lo.mean()) / math.sqrt(max(lo.var() + hi.var(), 1e-30))
    if math.exp(hi.mean() - lo.mean()) < _MIN_RATIO or d < _MIN_D:
        return one
    split = 0.5 * (v[j - 1] + v[j])
    low = np.log(np.where(ok, c, 1.0)) < split
    opens = np.asarray(opens_chain, bool) & train
    plate_low = np.count_nonzero(low & opens) >= np.count_nonzero(~low & opens)
    if drive_phase_rad is not None:
        share = [np.count_nonzero(m & opens) / max(np.count_nonzero(m & train), 1)
                 for m in (low, ~low)]
        if max(share) < OPENER_SHARE_RATIO * min(share):
            z = np.exp(1j * np.asarray(drive_phase_rad, float))
            r_lo, r_hi = abs(z[low & train].mean()), abs(z[~low & train].mean())
            n_lo, n_hi = np.count_nonzero(low & train), np.count_nonzero(~low & train)
            if abs(r_lo - r_hi) > _PHASE_SCATTER_X * math.sqrt(1.0 / n_lo + 1.0 / n_hi):
                plate_low = r_lo > r_hi
    is_plate = ok & (low if plate_low else ~low)
    m_lo, m_hi = float(math.exp(lo.mean())), float(math.exp(hi.mean()))
    return Classification(is_plate=is_plate, split_hz=float(math.exp(split)),
                          plate_hz=m_lo if plate_low else m_hi,
                          bead_hz=m_hi if plate_low else m_lo, ashman_d=float(d))


def assign_clicks(features: ClickFeatures, classes: Classification) -> np.ndarray:
    """Plate or not for clicks that did not train ``classes``: by the side of its split
    their centroid lies on (a click with no centroid, which adds no power above what it
    starts in, is not a plate click); all plate when the clicks form one class."""
    c = features.centroid_hz
    if classes.split_hz is None:
        return np.ones(c.size, bool)
    if features.added_power is not None:
        # the power added on either side of the split, each bin alike (a faint click's
        # centroid leans on the noise of the bins farthest from it)
        lo = features.added_hz < classes.split_hz
        p_lo = features.added_power[:, lo].sum(axis=1)
        p_hi = features.added_power[:, ~lo].sum(axis=1)
        plate_low = classes.plate_hz < classes.split_hz
        return (p_lo > p_hi) & (p_lo > 0) if plate_low else (p_hi > p_lo) & (p_hi > 0)
    ok = np.isfinite(c) & (c > 0)
    low = np.where(ok, c, np.inf) < classes.split_hz
    return ok & (low if classes.plate_hz < classes.split_hz else ~low)


def _like_gain(a_source: np.ndarray, a_echo: np.ndarray) -> np.ndarray:
    """Pairs of one echo path whose loudness ratio is no more than twice the path's
    median ratio (its gain): a louder "echo" is a click of its own."""
    r = a_echo / np.maximum(a_source, 1e-300)
    return r <= 2.0 * np.median(r) if r.size else np.zeros(0, bool)


def _poisson_quantile(mean: float, p: float) -> float:
    """Smallest count ``c`` with ``P(X <= c) >= p`` for ``X`` Poisson of ``mean``."""
    from scipy.stats import poisson
    return float(poisson.ppf(p, max(mean, 1e-9)))


@dataclass
class Echoes:
    """Clicks that repeat an earlier, louder click at the room's echo delay
    (:func:`find_echoes`).

    Attributes
    ----------
    is_echo : ndarray of bool, shape (K,)
    delay_s : float or None
        The echo delay learned from the trace; None when none stands out.
    pairs : int
        Click pairs found at the delays.
    delays_s : tuple of float
        Every path's delay found (s), the strongest first.
    """

    is_echo: np.ndarray
    delay_s: float | None
    pairs: int
    delays_s: tuple = ()
    source_pairs: tuple | None = None
    """``(i, j)``: index arrays of every (louder click, its echo) pair at a path's lag."""

    def of_like_class(self, is_plate: np.ndarray) -> np.ndarray:
        """The echoes with a possible source of their own class (``is_plate`` per click): a
        click at the echo's lag behind louder clicks of the other class only is a click
        of its own (in a fluidized column, a landing after a bead-bead click)."""
        if self.source_pairs is None:
            return self.is_echo
        p = np.asarray(is_plate, bool)
        i, j, loud = self.source_pairs
        out = np.zeros(self.is_echo.size, bool)
        out[j[(p[i] == p[j]) & loud]] = True
        return out & self.is_echo

    def summary(self) -> str:
        if self.delay_s is None:
            return "no echo"
        at = ", ".join(f"{d * 1e3:.2f}" for d in (self.delays_s or (self.delay_s,)))
        return f"echo at {at} ms: {int(self.is_echo.sum())} clicks"


def find_echoes(t_s: np.ndarray, amplitude: np.ndarray, *, min_delay_s: float,
                max_paths: int = 3, engine: str = "auto") -> Echoes:
    """Echoes of the room: the one lag at which many clicks follow a louder one.

    Every pair of clicks ``(i, j)``, ``t_j - t_i`` between ``min_delay_s`` and
    :data:`_ECHO_MAX_DELAY_S` with ``j`` the quieter, votes for its lag in bins of
    :data:`_ECHO_BIN_S`; a reflection makes one bin (with its neighbours) hold
    :data:`_ECHO_MIN_SHARE` of the clicks or more and stand above the chance pairs (the
    Poisson quantile at ``1 - 0.01 / bins`` of the bins' median, the background of
    chance pairs; a mean would hold the echo paths' own pairs) -- landings recur at the
    drive's periods, never at one lag that short.  Each click then found at that lag
    (+- :data:`_ECHO_TOL_S`: an echo's coarse onset is less sharp than its source's)
    behind a louder one -- the source, or an echo of it -- is an echo.  A room has
    weaker paths too, up to ``max_paths`` in all: only the loudest clicks' echoes of a
    weak path are heard, and those clicks' strongest-path echo is heard too; so the
    next path is the lag at which quieter clicks follow the clicks that have a
    strongest-path echo (at least :data:`_ECHO_MIN_PAIRS` pairs, and more than chance:
    above the Poisson quantile at ``1 - 0.01 / bins`` of the bins' median).

    Parameters
    ----------
    t_s, amplitude : ndarray, shape (K,)
        Click times (sorted) and loudness (any measure proportional to amplitude;
        the analysis passes :attr:`ClickFeatures.level`).
    min_delay_s : float
        Shortest lag tested (s): the chatter gap (an echo within it joins its
        click's chain and is harmless).
    engine : {'auto', 'numba', 'python'}
        The pairs' kernel (:func:`._kernels._echo_pairs`) or its reference.
    """
    t = np.asarray(t_s, float)
    a = np.asarray(amplitude, float)
    k = t.size
    none = Echoes(np.zeros(k, bool), None, 0)
    if k < 2 * _ECHO_MIN_PAIRS or not _ECHO_MAX_DELAY_S > min_delay_s:
        return none
    j_hi = np.searchsorted(t, t + _ECHO_MAX_DELAY_S, side="right")
    cap = int(np.sum(np.maximum(j_hi - np.arange(k) - 1, 0)))
    ii, jj = np.empty(cap, np.int64), np.empty(cap, np.int64)
    m = kernels(engine).echo_pairs(t, a, j_hi.astype(np.int64), float(min_delay_s), ii, jj)
    ii, jj = ii[:m], jj[:m]
    if ii.size < _ECHO_MIN_PAIRS:
        return none
    lag = t[jj] - t[ii]
    nb = int(math.ceil((_ECHO_MAX_DELAY_S - min_delay_s) / _ECHO_BIN_S))

    def best_lag(use):
        h = np.bincount(np.minimum(((lag[use] - min_delay_s) / _ECHO_BIN_S).astype(np.int64),
                                   nb - 1), minlength=nb).astype(float)
        h3 = np.convolve(h, np.ones(3), "same")
        b = int(np.argmax(h3))
        sel = use & (np.abs(lag - (min_delay_s + (b + 0.5) * _ECHO_BIN_S)) <= 1.5 * _ECHO_BIN_S)
        return h3[b], float(np.median(h3)), (float(np.median(lag[sel])) if sel.any() else None)

    votes, back, delay = best_lag(np.ones(lag.size, bool))
    # (the chance pairs' count per lag is Poisson: a path stands out of it at the
    # 1 - 0.01 / bins quantile)
    if (delay is None or votes < max(_ECHO_MIN_PAIRS, _ECHO_MIN_SHARE * k)
            or votes < _poisson_quantile(back, 1.0 - 0.01 / nb)):
        return none
    sel = np.abs(lag - delay) <= _ECHO_TOL_S
    echo = np.zeros(k, bool)
    echo[jj[sel]] = True
    src_i, src_j, src_ok = [ii[sel]], [jj[sel]], [_like_gain(a[ii[sel]], a[jj[sel]])]
    has_echo = np.zeros(k, bool)
    has_echo[ii[sel]] = True
    delays, n_pairs = [delay], int(sel.sum())
    # the room's weaker paths: heard only behind the loudest clicks, whose strongest-path
    # echo is heard too
    for _ in range(max_paths - 1):
        use = has_echo[ii] & np.all([np.abs(lag - d) > _ECHO_TOL_S for d in delays], axis=0)
        if not use.any():
            break
        votes, back, d2 = best_lag(use)
        if d2 is None or votes < max(_ECHO_MIN_PAIRS, _poisson_quantile(back, 1.0 - 0.01 / nb)):
            break
        sel = use & (np.abs(lag - d2) <= _ECHO_TOL_S)
        echo[jj[sel]] = True
        src_i.append(ii[sel])
        src_j.append(jj[sel])
        src_ok.append(_like_gain(a[ii[sel]], a[jj[sel]]))
        delays.append(d2)
        n_pairs += int(sel.sum())
    return Echoes(echo, delays[0], n_pairs, tuple(delays),
                  (np.concatenate(src_i), np.concatenate(src_j), np.concatenate(src_ok)))

