"""Stage 2, detection: clicks found by their energy above the trace's own noise floor.

The band-passed trace (:mod:`.condition`) is squared and summed over blocks of
0.1 ms; ``S_j``, the energy of the ``W`` blocks from block ``j`` on, is what the
detector tests.  For noise alone ``S_j / mean`` is close to a Gamma variable of
shape ``k`` known from the band's filter (:func:`.condition.noise_statistics`), so
its quantiles are known without looking at the clicks.  The *floor* -- the noise
mean of ``S`` -- is measured locally, per half second, from the 10 % quantile of
``S`` divided by that quantile of the Gamma law: clicks occupy a minority of the
blocks and lift mostly the upper quantiles; the hum's and the drift's residues are
stationary and are part of the floor.  A click starts at block ``j`` when

    S_j > r_T floor_j + 1.5 max(S_{j-W} - floor_j, 0)

with ``r_T`` the Gamma quantile at ``1 - alpha / M`` (``M`` the trace's number of
independent windows, ``alpha = 0.01``: at most one false click in a hundred
traces from the noise's own fluctuations): in quiet stretches an energy test, in
the ringing of an earlier click a test for the energy it adds.

The window ``W`` is learned too: from the mean energy envelope of the loudest
clicks, whose decay time ``tau`` sets ``W = 1.26 tau`` (the length that maximises
an energy detector's deflection for an exponentially decaying energy), between
0.3 and 4 ms.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from statistics import NormalDist

import numpy as np

from beadcol.acoustics._kernels import kernels
from beadcol.acoustics.condition import Band, noise_statistics
from beadcol.common.errors import ParameterError

__all__ = ["Events", "detect_events", "gamma_quantile"]

JUMP_FACTOR = 1.5
def gamma_quantile(p: float | np.ndarray, k: float | np.ndarray) -> np.ndarray:
    """Quantile ``p`` of a Gamma variable of shape ``k`` and mean 1 (Wilson-Hilferty).

    Accurate to about 1 % of the value for ``k >= 2`` at the tails used here
    (``p`` between 1e-3 and 1 - 1e-8); tested against scipy.
    """
    p = np.asarray(p, dtype=float)
    z = np.vectorize(lambda q: NormalDist().inv_cdf(float(q)))(p)
    k = np.asarray(k, dtype=float)
    return np.maximum(1.0 - 1.0 / (9.0 * k) + z / (3.0 * np.sqrt(k)), 0.0) ** 3


@dataclass
class Events:
    """Clicks detected in a trace (:func:`detect_events`).

    Attributes
    ----------
    start_block, end_block : ndarray of int, shape (K,)
        First and last block of each click's run above the threshold.
    peak_ratio : ndarray, shape (K,)
        Largest ``S / floor`` in the run.
    block_samples : int
        Samples per block.
    window_blocks : int
        ``W``: blocks in the tested energy window.
    threshold_ratio : float
        ``r_T``.
    dof : float
        ``k``: the Gamma shape of a noise window's energy.
    alpha : float
        False clicks per trace the threshold allows.
    energy : ndarray, shape (n_blocks,)
        Band-passed energy per block.
    window_energy : ndarray, shape (n_blocks,)
        ``S``.
    floor : ndarray, shape (n_blocks,)
        Noise mean of ``S`` at each block.
    noise_var : float
        Median variance of the band-passed noise per sample.
    decay_s : float or None
        Decay time of the loudest clicks' energy (s) that set ``W`` (None when too
        few loud clicks: ``W`` is then 1 ms).
    band_passed : ndarray, shape (n_blocks * block_samples,)
        The causally band-passed trace.
    """

    start_block: np.ndarray
    end_block: np.ndarray
    peak_ratio: np.ndarray
    block_samples: int
    window_blocks: int
    threshold_ratio: float
    dof: float
    alpha: float
    energy: np.ndarray = field(repr=False)
    window_energy: np.ndarray = field(repr=False)
    floor: np.ndarray = field(repr=False)
    noise_var: float = 0.0
    decay_s: float | None = None
    band_passed: np.ndarray | None = field(default=None, repr=False)

    def __len__(self) -> int:
        return int(self.start_block.size)

    @property
    def start_sample(self) -> np.ndarray:
        """First sample of each click's first block."""
        return self.start_block * self.block_samples

    def summary(self) -> str:
        d = f"{self.decay_s * 1e3:.2f} ms" if self.decay_s else "-"
        return (f"{len(self)} clicks above {self.threshold_ratio:.2f} x floor "
                f"(window {self.window_blocks} x {self.block_samples} samples, k {self.dof:.1f}, "
                f"energy decay {d})")


def _threshold_runs(e, w, k, alpha, seg_blocks, r_fixed=None, engine="auto"):
    """Window energies ``S`` (:func:`._kernels._window_sums`), the floor (per segment of
    ``seg_blocks`` the 10 % quantile of ``S`` over the Gamma quantile, interpolated
    between segment centres), the threshold ``r_T`` and the runs above it with their
    peak ``S / floor`` (:func:`._kernels._threshold_runs`)."""
    kern = kernels(engine)
    n = e.size
    s = np.empty(n)
    kern.window_sums(np.ascontiguousarray(e, dtype=np.float64), int(w), s)
    n_seg = max(1, int(round(n / seg_blocks)))
    size = n // n_seg
    q = 0.1
    kth = int(math.floor((size - 1) * q))  # (numpy's quantile method 'lower')
    seg = np.partition(s[: n_seg * size].reshape(n_seg, size), kth, axis=1)[:, kth]
    seg = np.maximum(seg / float(gamma_quantile(q, k)), np.finfo(float).tiny)
    m = max(1.0, n / w)
    r_t = float(gamma_quantile(1.0 - alpha / m, k)) if r_fixed is None else float(r_fixed)
    mu = np.empty(n)
    a, b, peak = np.empty(n // 2 + 1, np.int64), np.empty(n // 2 + 1, np.int64), np.empty(n // 2 + 1)
    runs = kern.threshold_runs(s, seg, size, int(w), r_t, JUMP_FACTOR, mu, a, b, peak)
    return s, mu, r_t, a[:runs].copy(), b[:runs].copy(), peak[:runs].copy()


def _decay_time(e, mu_block, a, peak, block_s, n_loud=40):
    """Energy decay time (s) of the loudest clicks' mean envelope, or None."""
    if a.size < 5:
        return None
    span = int(round(20e-3 / block_s))
    loud = a[np.argsort(peak)[::-1][:n_loud]]
    loud = loud[loud + span < e.size]
    if loud.size < 5:
        return None
    env = np.mean([e[i:i + span] - mu_block[i:i + span] for i in loud], axis=0)
    top = int(np.argmax(env))
    if env[top] <= 0:
        return None
    tail = env[top:]
    cut = np.flatnonzero(tail < 0.05 * env[top])
    tail = tail[: cut[0]] if cut.size else tail
    return float(np.sum(tail) / env[top] * block_s)


def detect_events(x: np.ndarray, sample_rate_hz: float, band: Band, *, alpha: float = 0.01,
                  block_s: float = 1e-4, window_s: float | None = None,
                  segment_s: float = 0.5, threshold_ratio: float | None = None,
                  engine: str = "auto") -> Events:
    """Detect the clicks of a microphone trace (see the module docstring).

    Parameters
    ----------
    x : ndarray, shape (n,)
        Microphone samples.
    sample_rate_hz : float
    band : Band
        From :func:`.condition.learn_band`.
    alpha : float
        False clicks per trace allowed by the noise alone (Bonferroni over the
        trace's independent windows).
    block_s : float
        Block length (s); at least 2 samples.
    window_s : float, optional
        The energy window; default learned from the loudest clicks' decay.
    segment_s : float
        Length over which the floor is taken as constant (s).
    threshold_ratio : float, optional
        ``r_T`` given instead of the quantile ``alpha`` sets.
    engine : {'auto', 'numba', 'python'}

    Returns
    -------
    Events
    """
    if not 0 < alpha < 1:
        raise ParameterError(f"alpha: expected a value in (0, 1), got {alpha!r}")
    fs = float(sample_rate_hz)
    x = np.ascontiguousarray(x, dtype=np.float64)
    bs = max(2, int(round(block_s * fs)))
    n_blocks = x.size // bs
    if n_blocks < 50:
        raise ParameterError(f"x: {x.size} samples make only {n_blocks} blocks of {bs}; need 50")
    e = np.empty(n_blocks)
    y = np.empty(n_blocks * bs)
    lead = min(x.size - 1, int(0.02 * fs))
    kernels(engine).band_energy(np.ascontiguousarray(band.sos), x, float(np.mean(x)), lead, bs,
                                y, e)
    block = bs / fs
    seg_blocks = max(1, int(round(segment_s / block)))
    decay = None
    if window_s is None:
        w = max(1, int(round(1e-3 / block)))
        _, k = noise_statistics(band.sos, w * bs, engine=engine)
        s, mu, _, a, _, peak = _threshold_runs(e, w, k, alpha, seg_blocks, threshold_ratio,
                                                 engine)
        decay = _decay_time(e, mu / w, a, peak, block)
        if decay is not None:
            w = int(np.clip(round(1.26 * decay / block), round(0.3e-3 / block),
                            round(4e-3 / block)))
            w = max(w, 1)
    else:
        w = max(1, int(round(window_s / block)))
    _, k = noise_statistics(band.sos, w * bs, engine=engine)
    s, mu, r_t, a, b, peak = _threshold_runs(e, w, k, alpha, seg_blocks, threshold_ratio,
                                             engine)
    return Events(start_block=a.astype(np.int64), end_block=b.astype(np.int64),
                  peak_ratio=peak, block_samples=bs, window_blocks=w, threshold_ratio=r_t,
                  dof=k, alpha=alpha, energy=e, window_energy=s, floor=mu,
                  noise_var=float(np.median(mu) / (w * bs)), decay_s=decay, band_passed=y)
