"""Forward model: the microphone trace of a simulated run, with its ground truth.

A run's collisions come in as three plain arrays (the simulation's opt-in
collision log -- ``fitting.sim_audio`` couples the two, this package never imports
``sim`` -- or :func:`block_collisions` below):

``t_s`` (K,)
    collision times (s), in the time base where the plate is at
    ``z_p = A sin(2 pi f t + drive_phase_rad)``;
``pair`` (K,) int
    0: the lowest bead (or the cluster holding it) hit the plate; i >= 1: beads i
    and i+1 collided (1-based, bead 1 lowest);
``v_rel_m_s`` (K,)
    the approach speed of the collision (m/s, >= 0).

:func:`synthesize_trace` turns them into what the lab's memory oscilloscope
recorded: each collision excites a damped ringing (the plate's modes for a plate
collision, the beads'/tube's higher, shorter modes for a bead-bead click, plus a
weak coupling into the plate) with a Hertzian half-sine contact force whose
amplitude grows as ``v**1.2`` and whose duration shrinks as ``v**-0.2``, centred on
the collision time (an event-driven simulation's instantaneous collision stands
for the whole, symmetric contact; its instant is the contact's middle) --
collisions at the same instant (a cluster's cascade: hundreds per landing of an
aluminium block) sum their ringing into one click per kind; the
shaker's hum at f and its harmonics; a microphone band-pass (2nd-order
Butterworth, causal, at 4x the scope rate); the scope's instantaneous sampling,
input noise, DC offset and 8-bit quantisation; optional clipping; an optional
drive-reference channel.  The result carries the ground truth (onset and kind of
every collision, the block-plate impacts by the shared grouping rule of
:mod:`common.impacts`, the clean signal and the noise level).

Signal-to-noise ratio, as used throughout :mod:`acoustics`:
``SNR_dB = 20 log10(median peak |clean| of the plate impacts / noise RMS)``, the
noise being the scope's white input noise (hum and quantisation come on top).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from beadcol.common.errors import ParameterError, check_finite
from beadcol.common.impacts import ImpactGrouping, find_branches, flight_times, group_impacts
from beadcol.common.runfolder import G_M_S2

PLATE_MODES = ((3300.0, 4.0e-3, 1.0), (5900.0, 2.5e-3, 0.6), (9700.0, 1.5e-3, 0.35))
"""Default plate modes: (frequency Hz, decay time s, relative weight)."""
BEAD_MODES = ((12500.0, 0.5e-3, 1.0), (17000.0, 0.3e-3, 0.6))
"""Default bead/tube modes of a bead-bead click: (frequency Hz, decay time s, weight)."""


# --------------------------------------------------------------------------------------
# collision logs with a known answer
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CollisionLog:
    """A run's collisions as plain arrays (see the module docstring for the fields)."""

    t_s: np.ndarray
    pair: np.ndarray
    v_rel_m_s: np.ndarray
    frequency_hz: float
    amplitude_mm: float
    landing_times_s: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def gamma(self) -> float:
        return self.amplitude_mm * 1e-3 * (2 * math.pi * self.frequency_hz) ** 2 / G_M_S2

    def __len__(self):
        return int(self.t_s.size)


def inelastic_block_landings(frequency_hz: float, amplitude_mm: float, duration_s: float,
                             *, t_start_s: float = 0.0, drive_phase_rad: float = 0.0
                             ) -> tuple[np.ndarray, np.ndarray]:
    """Landings of a completely inelastic block on the sinusoidal plate (exact).

    The block rests on the plate until the plate's downward acceleration exceeds g
    (``sin(phase) = 1/Gamma``), flies freely and lands with zero restitution; if it
    lands while ``sin(phase) > 1/Gamma`` it leaves again at once with the plate's
    velocity.  For ``Gamma`` between 1 and about 3.7 every flight lasts one period
    (period 1); near ``Gamma = 4`` the flights alternate between two values (period
    2), and so on (the Feigenbaum-type cascade of Mehta & Luck, 1990).

    Parameters
    ----------
    frequency_hz, amplitude_mm : float
        The drive; ``Gamma = A omega**2 / g`` must exceed 1.
    duration_s : float
        Landings in ``(t_start_s, t_start_s + duration_s)`` are returned.

    Returns
    -------
    t_land_s : ndarray, shape (K,)
        Landing times (s).
    v_rel_m_s : ndarray, shape (K,)
        Approach speed at each landing (m/s).
    """
    f = check_finite("frequency_hz", frequency_hz, lo=0, lo_open=True, unit="Hz")
    a = check_finite("amplitude_mm", amplitude_mm, lo=0, lo_open=True, unit="mm") * 1e-3
    check_finite("duration_s", duration_s, lo=0, lo_open=True, unit="s")
    w = 2 * math.pi * f
    gam = a * w * w / G_M_S2
    if gam <= 1.0:
        raise ParameterError(f"amplitude_mm: Gamma = A omega^2/g = {gam:.3f} <= 1; the block "
                             "never leaves the plate (raise the amplitude or the frequency)")
    from scipy.optimize import brentq
    ph0 = drive_phase_rad
    zp = lambda t: a * math.sin(w * t + ph0)
    vp = lambda t: a * w * math.cos(w * t + ph0)
    ph_off = math.asin(1.0 / gam)

    def next_takeoff(t):
        ph = (w * t + ph0) % (2 * math.pi)
        return t + ((ph_off - ph) % (2 * math.pi)) / w

    t_end = t_start_s + duration_s
    t_off = next_takeoff(t_start_s - 3.0 / f)  # settle a few periods before the window
    z0, v0 = zp(t_off), vp(t_off)
    out_t, out_v = [], []
    dt = 1.0 / (f * 512)
    while True:
        h = lambda t: z0 + v0 * (t - t_off) - 0.5 * G_M_S2 * (t - t_off) ** 2 - zp(t)
        t = t_off + dt
        while h(t) > 0:
            t += dt
        tl = brentq(h, t - dt, t, xtol=1e-13) if h(t - dt) > 0 else t
        if tl >= t_end:
            break
        vr = vp(tl) - (v0 - G_M_S2 * (tl - t_off))
        if tl > t_start_s:
            out_t.append(tl)
            out_v.append(max(vr, 0.0))
        if math.sin(w * tl + ph0) > 1.0 / gam:
            t_off, z0, v0 = tl, zp(tl), vp(tl)
        else:
            t_off = next_takeoff(tl)
            z0, v0 = zp(t_off), vp(t_off)
    return np.asarray(out_t), np.asarray(out_v)


def block_collisions(frequency_hz: float, amplitude_mm: float, duration_s: float, *,
                     n_beads: int = 10, t_start_s: float = 0.0, drive_phase_rad: float = 0.0,
                     inflight_clicks: float = 0.0, rng: np.random.Generator) -> CollisionLog:
    """A hand-made collision log: inelastic-block landings decorated with chatter.

    Each landing (:func:`inelastic_block_landings`) starts a cascade lasting well
    under the grouping gap ``0.1/f``: a compression wave of bead-bead clicks up the
    block (pair i about ``i x 120 us`` after the landing, speeds decaying by 0.75 per
    bead), one or two plate re-hits of the lowest bead (after about 0.4 and 0.9 ms,
    speeds 0.35 and 0.12 of the landing's) and a few weak late bead-bead clicks
    within 2.5 ms.  ``inflight_clicks`` adds, per flight, that many weak bead-bead
    clicks (on average, Poisson) in mid-flight -- the ones that must *not* be taken
    for plate impacts.

    Returns
    -------
    CollisionLog
        Sorted by time; ``landing_times_s`` holds the exact landings.
    """
    if not isinstance(n_beads, (int, np.integer)) or n_beads < 1:
        raise ParameterError(f"n_beads: expected an integer >= 1, got {n_beads!r}")
    check_finite("inflight_clicks", inflight_clicks, lo=0)
    tl, vl = inelastic_block_landings(frequency_hz, amplitude_mm, duration_s,
                                      t_start_s=t_start_s, drive_phase_rad=drive_phase_rad)
    scale = min(1.0, (0.1 / frequency_hz) / 4e-3)  # keep each cascade inside the gap
    ts, ps, vs = [], [], []
    for k, (t, v) in enumerate(zip(tl, vl)):
        ts.append(t); ps.append(0); vs.append(v)
        for i in range(1, n_beads):
            ts.append(t + scale * i * 120e-6 * rng.uniform(0.8, 1.2))
            ps.append(i)
            vs.append(v * 0.75 ** (i - 1) * rng.uniform(0.8, 1.2))
        for dt_rehit, frac in ((0.4e-3, 0.35), (0.9e-3, 0.12)):
            ts.append(t + scale * dt_rehit * rng.uniform(0.85, 1.15)); ps.append(0)
            vs.append(v * frac * rng.uniform(0.8, 1.2))
        for _ in range(rng.integers(1, 4)):
            ts.append(t + scale * rng.uniform(1.2e-3, 2.5e-3))
            ps.append(int(rng.integers(1, max(n_beads, 2))))
            vs.append(v * rng.uniform(0.03, 0.1))
        if inflight_clicks > 0 and k + 1 < tl.size:
            t_next = tl[k + 1]
            for _ in range(rng.poisson(inflight_clicks)):
                ts.append(rng.uniform(t + 0.35 * (t_next - t), t + 0.65 * (t_next - t)))
                ps.append(int(rng.integers(1, max(n_beads, 2))))
                vs.append(v * rng.uniform(0.05, 0.15))
    order = np.argsort(ts, kind="stable")
    return CollisionLog(t_s=np.asarray(ts)[order], pair=np.asarray(ps, dtype=np.int64)[order],
                        v_rel_m_s=np.asarray(vs)[order], frequency_hz=float(frequency_hz),
                        amplitude_mm=float(amplitude_mm), landing_times_s=tl)


# --------------------------------------------------------------------------------------
# the trace
# --------------------------------------------------------------------------------------
@dataclass
class SyntheticTrace:
    """A synthetic oscilloscope recording and its ground truth.

    Attributes
    ----------
    samples : ndarray, shape (n, channels)
        Quantised samples (V); channel 0 the microphone, channel 1 the drive
        reference when present.
    sample_rate_hz : float
    t0_s : float
        Time of sample 0 in the collision log's time base (s).
    truth : DataFrame
        One row per click -- collisions of one kind (plate / bead-bead) at the same
        instant, as an LRV/ICW cluster cascade logs them, ring together and are
        merged (``collisions`` counts them, ``v_max_m_s`` is their largest approach
        speed; ``pair`` and ``v_rel_m_s`` are the first one's): ``t_s``, ``t_onset_s``
        (the collision instant -- the middle of its contact -- at the microphone:
        ``t_s`` plus the acoustic delay; what :mod:`acoustics` estimates as an
        impact time), ``kind`` (``plate``/``bead``),
        ``peak_v`` (peak |clean| within 1 ms after onset), ``impact`` (first
        collision of a block-plate impact by :func:`common.impacts.group_impacts`).
    clean_v : ndarray, shape (n,)
        The microphone signal without noise, hum, offset or quantisation (V).
    noise_rms_v, snr_db, full_scale_v, dc_offset_v : float
    frequency_hz, amplitude_mm, drive_phase_rad : float
    drive_channel : int or None
    clipped_fraction : float
        Fraction of microphone samples at the rails.
    """

    samples: np.ndarray
    sample_rate_hz: float
    t0_s: float
    truth: pd.DataFrame
    clean_v: np.ndarray
    hum_v: np.ndarray
    noise_rms_v: float
    snr_db: float
    full_scale_v: float
    dc_offset_v: float
    frequency_hz: float
    amplitude_mm: float
    drive_phase_rad: float
    drive_channel: int | None
    clipped_fraction: float
    params: dict = field(default_factory=dict, repr=False)

    def __repr__(self):
        return (f"SyntheticTrace({self.duration_s:.3f} s at {self.sample_rate_hz:g} Hz, "
                f"{int(self.truth['impact'].sum())} impacts, {len(self.truth)} collisions, "
                f"SNR {self.snr_db:g} dB)")

    @property
    def duration_s(self) -> float:
        return self.samples.shape[0] / self.sample_rate_hz

    @property
    def gamma(self) -> float:
        return self.amplitude_mm * 1e-3 * (2 * math.pi * self.frequency_hz) ** 2 / G_M_S2

    @property
    def impact_onsets_s(self) -> np.ndarray:
        """True onsets of the block-plate impacts, in trace time (s from sample 0)."""
        return self.truth.loc[self.truth["impact"], "t_onset_s"].to_numpy() - self.t0_s

    @property
    def flight_times_s(self) -> np.ndarray:
        """True ``T_fl`` (s), from the impact collision times."""
        return flight_times(self.truth.loc[self.truth["impact"], "t_s"].to_numpy())

    def branches_s(self, tol_s: float = 0.5e-3) -> np.ndarray:
        return find_branches(self.flight_times_s, tol_s)

    def summary(self) -> str:
        t = self.flight_times_s
        return "\n".join([
            "[synthetic trace]",
            f"  duration_s      {self.duration_s:.4f}",
            f"  sample_rate_hz  {self.sample_rate_hz:g}",
            f"  gamma           {self.gamma:.4f}",
            f"  collisions      {len(self.truth)}",
            f"  impacts         {int(self.truth['impact'].sum())}",
            f"  snr_db          {self.snr_db:g}",
            f"  noise_rms_v     {self.noise_rms_v:.4g}",
            f"  full_scale_v    {self.full_scale_v:.4g}",
            f"  clipped         {self.clipped_fraction:.2%}",
            f"  T_fl mean (s)   {t.mean() if t.size else float('nan'):.6f}",
            f"  branches_s      {np.round(self.branches_s(), 6).tolist()}",
        ])

    def to_frame(self) -> pd.DataFrame:
        return self.truth.copy()

    def impact_snr_db(self) -> np.ndarray:
        """Each block-plate impact's own SNR (dB): ``20 log10(peak_v / noise_rms_v)``.

        The trace's :attr:`snr_db` with the landing's own peak (``truth['peak_v']``, peak
        |clean| within 1 ms after the onset) in place of the median landing's: in a
        period-2 state whose branches land at different speeds, the weak branch lies
        well below the trace's SNR (at Gamma 4.6 ~7 dB below).  In order of
        :attr:`impact_onsets_s`.
        """
        peak = self.truth.loc[self.truth["impact"], "peak_v"].to_numpy(float)
        return 20.0 * np.log10(np.maximum(peak, 1e-300) / self.noise_rms_v)

    def oracle_z(self, *, pre_s: float = 0.5e-3, post_s: float = 4e-3) -> np.ndarray:
        """Matched-filter SNR of each block-plate impact for an observer who knows it.

        ``z_i = ||s_i|| / sigma``: ``s_i`` the clean microphone signal from ``pre_s``
        before the impact's onset to ``post_s`` after it (the drive-locked pass's
        window: 0.5 + 4 ms), ``sigma`` the RMS of the white noise and the 8-bit
        quantisation together (``sqrt(noise_rms**2 + step**2 / 12)``).  It is the SNR
        of the best linear detector of that landing -- exact waveform, exact time,
        hum and offset known -- in white noise: its statistic ``<x, s_i> / (sigma
        ||s_i||)`` is normal with unit variance and mean ``z_i`` (0 without the
        landing).  No detector that must learn the waveform and find the time from
        the trace does better, so it bounds what any analyser can detect: a landing
        with ``z_i`` of 3-4 is missed by that oracle 46-82 % of the time (250 landings) at a
        1 %-per-trace false-alarm threshold (:func:`oracle_missed`).  In order of
        :attr:`impact_onsets_s`.
        """
        a, b, sigma = self._oracle_windows(pre_s, post_s)
        c = np.asarray(self.clean_v, float)
        cum = np.concatenate([[0.0], np.cumsum(c * c)])
        return np.sqrt(np.maximum(cum[b] - cum[a], 0.0)) / sigma

    def _oracle_windows(self, pre_s: float, post_s: float):
        """The oracle's windows about each landing's onset (sample ranges ``[a, b)``,
        clipped to the trace) and its noise level ``sigma``: the RMS of the white noise
        and the 8-bit quantisation together, ``sqrt(noise_rms**2 + step**2 / 12)``."""
        fs = self.sample_rate_hz
        pre, post = int(round(pre_s * fs)), int(round(post_s * fs))
        step = self.full_scale_v / 2 ** (int(self.params.get("bits", 8)) - 1)
        sigma = math.sqrt(self.noise_rms_v ** 2 + step ** 2 / 12.0)
        i = np.round(self.impact_onsets_s * fs).astype(np.int64)
        n = self.clean_v.size
        return np.clip(i - pre, 0, n), np.clip(i + post, 0, n), sigma

    def oracle_statistic(self, *, pre_s: float = 0.5e-3, post_s: float = 4e-3) -> np.ndarray:
        """The oracle's statistic on *this* noise draw, one per block-plate impact.

        ``T_i = <x - hum - offset, s_i> / (sigma ||s_i||)`` with ``x`` the recorded
        (noisy, quantised) microphone samples and ``s_i``, ``sigma`` as in
        :meth:`oracle_z`: normal with unit variance and mean ``z_i`` over draws.  The
        oracle misses landing i in this draw when ``T_i`` stays below its threshold
        (:func:`oracle_threshold`) -- a landing the noise cancelled, which no
        detector at that false-alarm rate could have found.  In order of
        :attr:`impact_onsets_s`.
        """
        lo, hi, sigma = self._oracle_windows(pre_s, post_s)
        c = np.asarray(self.clean_v, float)
        r = self.samples[:, 0] - self.hum_v - self.dc_offset_v
        out = np.zeros(lo.size)
        for q, (a, b) in enumerate(zip(lo, hi)):
            s_ = c[a:b]
            nrm = float(np.sqrt(s_ @ s_))
            out[q] = float(r[a:b] @ s_) / (sigma * nrm) if nrm > 0 else 0.0
        return out

    def with_snr(self, snr_db: float, *, rng: np.random.Generator) -> "SyntheticTrace":
        """The same collisions and clean signal with fresh noise at ``snr_db``."""
        p = dict(self.params)
        p["snr_db"] = snr_db
        return _finish(self.clean_v, self.hum_v, self.truth, self.t0_s, rng=rng, **p)

    def write_run(self, folder: str | Path, *, beads: int = 10, bead_diameter_mm: float = 2.99,
                  material: str = "aluminium", fmt: str = "wav", bits: int = 8) -> Path:
        """Write a run folder: ``experiment.toml``, ``mic.wav`` (or ``mic.csv``), ``truth.csv``.

        The WAV holds the scope's 8-bit codes (``bits=8``) in full-scale units;
        ``truth.csv`` holds :attr:`truth` with onsets in trace time
        (``t_onset_trace_s``); ``truth.json`` the run's parameters and answer.
        """
        from beadcol.common.runfolder import write_experiment
        from beadcol.common.tables import write_json, write_table
        from beadcol.acoustics.traces import write_wav
        folder = Path(folder)
        mic = {"sample_rate_hz": float(self.sample_rate_hz), "channel": 0}
        band = self.params.get("info", {}).get("mic_band_hz")
        if band is not None and tuple(band) != (20.0, 20_000.0):  # (the analyser's default)
            mic.update(band_low_hz=float(band[0]), band_high_hz=float(band[1]))
        if self.drive_channel is not None:
            mic["drive_channel"] = int(self.drive_channel)
        if fmt == "wav":
            write_wav(folder / "mic.wav", self.samples / self.full_scale_v, self.sample_rate_hz,
                      bits=bits)
        elif fmt == "csv":
            from beadcol.common.tables import atomic_path
            t = np.arange(self.samples.shape[0]) / self.sample_rate_hz
            cols = ["CH1"] + (["CH2"] if self.samples.shape[1] > 1 else [])
            with atomic_path(folder / "mic.csv") as tmp:
                with open(tmp, "w") as fh:
                    fh.write("Model,beadcol-synthetic\nSample Rate," + f"{self.sample_rate_hz:g}\n\n")
                    fh.write("TIME," + ",".join(cols) + "\n")
                    np.savetxt(fh, np.column_stack([t, self.samples]), delimiter=",",
                               fmt=["%.9e"] + ["%.6g"] * self.samples.shape[1])
        else:
            raise ParameterError(f"fmt: expected 'wav' or 'csv', got {fmt!r}")
        write_experiment(folder, beads=beads, bead_diameter_mm=bead_diameter_mm,
                         frequency_hz=self.frequency_hz, amplitude_mm=self.amplitude_mm,
                         material=material, microphone=mic)
        truth = self.truth.copy()
        truth["t_onset_trace_s"] = truth["t_onset_s"] - self.t0_s
        write_table(truth, folder / "truth.csv", {"t0_s": self.t0_s, "snr_db": self.snr_db})
        write_json({"gamma": self.gamma, "frequency_hz": self.frequency_hz,
                    "amplitude_mm": self.amplitude_mm, "snr_db": self.snr_db,
                    "noise_rms_v": self.noise_rms_v, "full_scale_v": self.full_scale_v,
                    "t0_s": self.t0_s, "impacts": int(truth["impact"].sum()),
                    "flight_times_s": self.flight_times_s, "branches_s": self.branches_s(),
                    "params": {k: v for k, v in self.params.items()}},
                   folder / "truth.json")
        return folder


@dataclass(frozen=True)
class Nuisances:
    """Lab nuisances added on top of :func:`synthesize_trace`'s hum, offset and noise.

    Attributes (amplitudes relative to the median plate-impact peak)
    ----------
    mains_hz, mains_rel : float
        A mains line and its odd harmonics up to 7 (amplitude ``mains_rel / k``).
    drift_rel : float
        A slow drift of the offset (a 0.3 Hz sinusoid).
    echo_delay_s, echo_gain : float
        One room reflection of the clicks.
    bursts_per_s, burst_rel : float
        Background bursts: 3-10 ms of band-limited noise at random times.
    """

    mains_hz: float = 50.0
    mains_rel: float = 0.0
    drift_rel: float = 0.0
    echo_delay_s: float = 10e-3
    echo_gain: float = 0.0
    bursts_per_s: float = 0.0
    burst_rel: float = 0.5


def with_nuisances(trace: "SyntheticTrace", nuisances: Nuisances, *, snr_db: float | None = None,
                   rng: np.random.Generator) -> "SyntheticTrace":
    """The same collisions with ``nuisances`` added to the hum and fresh noise at
    ``snr_db`` (default the trace's); the truth is unchanged."""
    p = dict(trace.params)
    if snr_db is not None:
        p["snr_db"] = float(snr_db)
    fs = trace.sample_rate_hz
    n = trace.clean_v.size
    ref = p["ref_peak_v"]
    t = trace.t0_s + np.arange(n) / fs
    extra = np.zeros(n)
    nu = nuisances
    if nu.mains_rel:
        for h in (1, 3, 5, 7):
            extra += (nu.mains_rel * ref / h) * np.sin(2 * math.pi * h * nu.mains_hz * t
                                                       + rng.uniform(0, 2 * math.pi))
    if nu.drift_rel:
        extra += nu.drift_rel * ref * np.sin(2 * math.pi * 0.3 * t + rng.uniform(0, 2 * math.pi))
    if nu.echo_gain:
        d = int(round(nu.echo_delay_s * fs))
        extra[d:] += nu.echo_gain * trace.clean_v[:-d]
    if nu.bursts_per_s:
        from scipy.signal import butter, sosfilt
        sos = butter(2, [500.0, min(15000.0, 0.45 * fs)], "bandpass", fs=fs, output="sos")
        for _ in range(rng.poisson(nu.bursts_per_s * n / fs)):
            a = int(rng.integers(0, n))
            m = int(rng.uniform(3e-3, 10e-3) * fs)
            b = min(n, a + m)
            w = sosfilt(sos, rng.standard_normal(b - a)) * np.hanning(b - a)
            extra[a:b] += nu.burst_rel * ref * w / max(np.max(np.abs(w)), 1e-300)
    return _finish(trace.clean_v, trace.hum_v + extra, trace.truth, trace.t0_s, rng=rng, **p)


def oracle_threshold(n_landings: int, *, alpha: float = 0.01) -> float:
    """The oracle's threshold on its statistic: ``Phi^-1(1 - alpha / n)`` (Bonferroni
    over the ``n`` landings it tests: any false landing in the trace at most ``alpha``)."""
    from statistics import NormalDist
    return float(NormalDist().inv_cdf(1.0 - alpha / max(1, int(n_landings))))


def oracle_missed(z: np.ndarray, *, alpha: float = 0.01) -> float:
    """Expected number of landings the oracle detector of :meth:`SyntheticTrace.oracle_z`
    misses.

    The oracle tests each of the ``n = z.size`` landings once (known waveform, known
    time) against a threshold that keeps the chance of any false landing in the trace
    at ``alpha`` (Bonferroni: ``t = Phi^-1(1 - alpha / n)``, 3.9 for 250 landings); it
    misses landing i with probability ``Phi(t - z_i)``.  The sum is a floor for an
    analyser that decides landing by landing at that false-alarm rate; one that also
    uses the drive-locked periodicity (a class of landings at the same phase) can go
    below it.
    """
    z = np.asarray(z, float)
    if z.size == 0:
        return 0.0
    t = oracle_threshold(z.size, alpha=alpha)  # (the drive-locked pass's own quantile)
    return float(sum(0.5 * math.erfc((float(v) - t) / math.sqrt(2.0)) for v in z))


def _mode_response_py(tau_s: np.ndarray, f_hz: float, decay_s: float, tc_s: float) -> np.ndarray:
    """Response of one damped mode to a unit-area half-sine force of duration ``tc_s``.

    ``tau_s`` is the time since contact began.  For ``tc_s -> 0`` it tends to
    ``exp(-t/decay) sin(2 pi f t)``.
    """
    lam = 2j * math.pi * f_hz - 1.0 / decay_s
    beta = math.pi / tc_s
    t = np.maximum(tau_s, 0.0)
    u = np.minimum(t, tc_s)
    integral = (beta + np.exp(-lam * u) * (-lam * np.sin(beta * u) - beta * np.cos(beta * u))) \
        / (lam * lam + beta * beta)
    r = np.imag(np.exp(lam * t) * integral) * (beta / 2.0)  # unit area: int sin(beta s) ds = 2/beta
    return np.where(tau_s > 0, r, 0.0)


def _same_instant_groups(t: np.ndarray, is_plate: np.ndarray, tol_s: float = 1e-9):
    """Collisions at one instant (within ``tol_s``) and of one kind form one click.

    Returns the index of each group's first collision (time order) and each
    collision's group.
    """
    instant = np.concatenate(([0], np.cumsum(np.diff(t) > tol_s)))
    key = 2 * instant + (~is_plate).astype(np.int64)
    _, first_sorted, g_of = np.unique(key, return_index=True, return_inverse=True)
    return first_sorted, g_of.ravel()


def synthesize_trace(t_s, pair, v_rel_m_s, *, frequency_hz: float, amplitude_mm: float,
                     sample_rate_hz: float = 50_000.0, snr_db: float = 30.0,
                     t_start_s: float | None = None, duration_s: float | None = None,
                     drive_phase_rad: float = 0.0, plate_modes=PLATE_MODES,
                     bead_modes=BEAD_MODES, bead_gain: float = 0.5,
                     bead_plate_coupling: float = 0.15, velocity_exponent: float = 1.2,
                     contact_time_s: float = 15e-6, v_ref_m_s: float = 0.5,
                     plate_peak_v: float = 0.2, mode_jitter: float = 0.1,
                     hum_rel: float = 0.5, hum_harmonics: int = 6, dc_offset_v: float = 0.02,
                     mic_band_hz: tuple[float, float] = (20.0, 20_000.0),
                     mic_delay_s: float = 0.0, bits: int = 8,
                     clip_rel: float | None = None, drive_channel: bool = True,
                     oversample: int = 4, rng: np.random.Generator) -> SyntheticTrace:
    """Synthesise the oscilloscope trace of a run's collisions.

    Parameters
    ----------
    t_s, pair, v_rel_m_s : array_like, shape (K,)
        The collision log (see the module docstring).
    frequency_hz, amplitude_mm : float
        The drive (plate ``z_p = A sin(2 pi f t + drive_phase_rad)``).
    sample_rate_hz : float
        The scope's sampling rate (Hz).
    snr_db : float
        ``20 log10(median plate-impact peak / noise RMS)``.
    t_start_s, duration_s : float, optional
        The recorded window (default: from 5 ms before the first collision to 20 ms
        after the last).
    plate_modes, bead_modes : sequence of (frequency_hz, decay_s, weight)
        The resonances excited by plate collisions and by bead-bead clicks.
    bead_gain : float
        Peak of a bead-bead click relative to a plate collision at the same speed.
    bead_plate_coupling : float
        Weight of the plate modes in a bead-bead click (sound carried down the block).
    velocity_exponent : float
        Amplitude ``~ v_rel**velocity_exponent`` (Hertz: 6/5).
    contact_time_s : float
        Contact duration at ``v_ref_m_s`` (Hertz: ``~ v**-1/5``).
    plate_peak_v : float
        Scale: the clean peak (V) of a plate collision at ``v_ref_m_s``.
    mode_jitter : float
        Relative random spread of each mode's weight per collision.
    hum_rel : float
        Amplitude of the hum at f relative to the median plate peak; harmonic k has
        ``hum_rel / k`` (k = 1..``hum_harmonics``).
    dc_offset_v : float
    mic_band_hz : (low, high)
        Microphone band-pass corners (Hz).
    mic_delay_s : float
        Acoustic delay from the plate to the microphone (s).
    bits : int
        Scope resolution (8).
    clip_rel : float, optional
        Scope full scale as a fraction of the median plate peak (< 1 clips most
        impacts); default: 1.3 x the largest sample, no clipping.
    drive_channel : bool
        Record the drive reference ``sin(2 pi f t + drive_phase_rad)`` on channel 1.
    oversample : int
        The analogue part is computed at ``oversample x sample_rate_hz``.
    rng : numpy.random.Generator

    Returns
    -------
    SyntheticTrace
    """
    t = np.asarray(t_s, dtype=float).ravel()
    p = np.asarray(pair).ravel()
    v = np.asarray(v_rel_m_s, dtype=float).ravel()
    if not (t.size == p.size == v.size):
        raise ParameterError(f"t_s, pair, v_rel_m_s: expected equal lengths, got "
                             f"{t.size}, {p.size}, {v.size}")
    if t.size == 0:
        raise ParameterError("t_s: the collision log is empty; nothing to synthesise")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        raise ParameterError("t_s: expected finite, non-decreasing collision times")
    if not np.all(np.isfinite(v)) or np.any(v < 0):
        raise ParameterError("v_rel_m_s: expected finite approach speeds >= 0")
    if np.any(p < 0) or not np.issubdtype(p.dtype, np.integer):
        raise ParameterError("pair: expected integers >= 0 (0 plate, i beads i and i+1)")
    fs = check_finite("sample_rate_hz", sample_rate_hz, lo=1000, unit="Hz")
    f = check_finite("frequency_hz", frequency_hz, lo=0, lo_open=True, unit="Hz")
    check_finite("amplitude_mm", amplitude_mm, lo=0, unit="mm")
    check_finite("snr_db", snr_db, lo=-20, hi=120, unit="dB")
    if not isinstance(oversample, (int, np.integer)) or oversample < 1:
        raise ParameterError(f"oversample: expected an integer >= 1, got {oversample!r}")
    lo_hz, hi_hz = (float(mic_band_hz[0]), float(mic_band_hz[1]))
    if not (0 < lo_hz < hi_hz < 0.5 * fs * oversample):
        raise ParameterError(f"mic_band_hz: expected 0 < low < high < {0.5 * fs * oversample:g}, "
                             f"got {mic_band_hz!r}")
    if t_start_s is None:
        t_start_s = t[0] - 5e-3
    if duration_s is None:
        duration_s = t[-1] + 20e-3 - t_start_s
    check_finite("duration_s", duration_s, lo=0, lo_open=True, unit="s")
    n = int(round(duration_s * fs))
    fs_hi = fs * oversample
    n_hi = n * oversample
    clean_hi = np.zeros(n_hi)
    t_on = t + mic_delay_s
    kind = np.where(p == 0, "plate", "bead")
    plate_modes = [tuple(map(float, m)) for m in plate_modes]
    bead_modes = [tuple(map(float, m)) for m in bead_modes]
    nm_p, nm_b = len(plate_modes), len(bead_modes)
    mode_f = np.array([m[0] for m in plate_modes + bead_modes])
    mode_d = np.array([m[1] for m in plate_modes + bead_modes])
    base_w = np.zeros((t.size, nm_p + nm_b))
    is_plate = p == 0
    base_w[is_plate, :nm_p] = [m[2] for m in plate_modes]
    base_w[~is_plate, :nm_p] = [m[2] * bead_plate_coupling for m in plate_modes]
    base_w[~is_plate, nm_p:] = [m[2] for m in bead_modes]
    weights = base_w * (1.0 + mode_jitter * rng.standard_normal(base_w.shape))
    rel = np.where(v > 0, v / v_ref_m_s, 0.0)
    amps = plate_peak_v * rel ** velocity_exponent * np.where(is_plate, 1.0, bead_gain)
    tcs = contact_time_s * np.where(rel > 0, rel, 1.0) ** -0.2
    # collisions at the same instant (an LRV/ICW cascade resolves a whole cluster at once)
    # ring together: one click per instant and kind, its mode weights the sum of theirs,
    # its contact time their amplitude-weighted mean
    g_first, g_of = _same_instant_groups(t, is_plate)
    g_w = np.zeros((g_first.size, weights.shape[1]))
    np.add.at(g_w, g_of, weights * amps[:, None])
    g_a = np.bincount(g_of, weights=amps, minlength=g_first.size)
    g_tc = np.bincount(g_of, weights=amps * tcs, minlength=g_first.size)
    g_n = np.bincount(g_of, minlength=g_first.size)
    g_tc = np.where(g_a > 0, g_tc / np.where(g_a > 0, g_a, 1.0),
                    np.bincount(g_of, weights=tcs, minlength=g_first.size) / g_n)
    g_vmax = np.zeros(g_first.size)
    np.maximum.at(g_vmax, g_of, v)
    from beadcol.acoustics._kernels import _render_clicks
    _render_clicks(float(t_start_s), 1.0 / fs_hi, t_on[g_first], np.ones(g_first.size), g_tc,
                   mode_f, mode_d, g_w, 8.0, clean_hi)
    # hum (at the microphone: acoustic and pick-up), then the microphone band-pass
    from scipy.signal import butter, sosfilt
    sos = butter(2, [lo_hz, hi_hz], btype="bandpass", fs=fs_hi, output="sos")
    clean = sosfilt(sos, clean_hi)[::oversample]
    # median plate-impact peak of the clean signal (for SNR and hum scales)
    t, p, v, t_on, kind = t[g_first], p[g_first], v[g_first], t_on[g_first], kind[g_first]
    truth = pd.DataFrame({"t_s": t, "pair": p.astype(np.int64), "v_rel_m_s": v,
                          "t_onset_s": t_on, "kind": kind, "collisions": g_n.astype(np.int64),
                          "v_max_m_s": g_vmax})
    idx0 = np.round((t_on - t_start_s) * fs).astype(np.int64)
    w1 = int(1e-3 * fs)
    peak = np.array([np.max(np.abs(clean[max(i, 0):max(i, 0) + w1])) if 0 <= i < n else np.nan
                     for i in idx0])
    truth["peak_v"] = peak
    plate = p == 0
    gap = ImpactGrouping.for_drive(f).gap_s
    imp = np.zeros(t.size, dtype=bool)
    if plate.any():
        starts = np.flatnonzero(plate)[group_impacts(t[plate], gap)]
        imp[starts] = True
    truth["impact"] = imp
    ref = np.nanmedian(peak[imp]) if imp.any() else np.nanmax(peak)
    # the hum runs before the recording starts: filter it from 0.2 s earlier (no start-up
    # transient of the microphone band-pass at the first sample)
    n_lead = int(round(0.2 * fs)) * oversample
    ph = 2 * math.pi * f * (t_start_s + np.arange(-n_lead, n_hi) / fs_hi) + drive_phase_rad
    hum_hi = np.zeros(n_hi + n_lead)
    for h in range(1, int(hum_harmonics) + 1):
        hum_hi += (hum_rel * ref / h) * np.sin(h * ph + rng.uniform(0, 2 * math.pi))
    hum = sosfilt(sos, hum_hi)[n_lead::oversample]
    params = dict(sample_rate_hz=fs, snr_db=float(snr_db), frequency_hz=f,
                  amplitude_mm=float(amplitude_mm), drive_phase_rad=float(drive_phase_rad),
                  dc_offset_v=float(dc_offset_v), bits=int(bits), clip_rel=clip_rel,
                  drive_channel=bool(drive_channel), ref_peak_v=float(ref))
    info = dict(plate_modes=plate_modes, bead_modes=bead_modes, bead_gain=bead_gain,
                bead_plate_coupling=bead_plate_coupling, velocity_exponent=velocity_exponent,
                contact_time_s=contact_time_s, hum_rel=hum_rel, hum_harmonics=hum_harmonics,
                mic_band_hz=(lo_hz, hi_hz), mic_delay_s=mic_delay_s, oversample=oversample)
    return _finish(clean, hum, truth, t_start_s, rng=rng, info=info, **params)


def _finish(clean, hum, truth, t0_s, *, rng, sample_rate_hz, snr_db, frequency_hz, amplitude_mm,
            drive_phase_rad, dc_offset_v, bits, clip_rel, drive_channel, ref_peak_v, info=None):
    """Noise, offset, quantisation, clipping and the drive channel (shared by with_snr)."""
    sigma = ref_peak_v / 10 ** (snr_db / 20)
    x = clean + hum + dc_offset_v + sigma * rng.standard_normal(clean.size)
    if clip_rel is None:
        fsv = 1.3 * float(np.max(np.abs(x)))
    else:
        fsv = float(check_finite("clip_rel", clip_rel, lo=0, lo_open=True)) * ref_peak_v
    q = 2 ** (bits - 1)
    step = fsv / q
    codes = np.clip(np.round(x / step), -q, q - 1)
    mic = codes * step
    clipped = float(np.mean((codes == -q) | (codes == q - 1)))
    cols = [mic]
    if drive_channel:
        n = clean.size
        tt = t0_s + np.arange(n) / sample_rate_hz
        d = 0.8 * np.sin(2 * math.pi * frequency_hz * tt + drive_phase_rad) \
            + 0.005 * rng.standard_normal(n)
        cols.append(np.clip(np.round(d / (1.0 / q)), -q, q - 1) * (1.0 / q) * fsv)
    params = dict(sample_rate_hz=sample_rate_hz, snr_db=snr_db, frequency_hz=frequency_hz,
                  amplitude_mm=amplitude_mm, drive_phase_rad=drive_phase_rad,
                  dc_offset_v=dc_offset_v, bits=bits, clip_rel=clip_rel,
                  drive_channel=drive_channel, ref_peak_v=ref_peak_v)
    if info:
        params["info"] = info
    return SyntheticTrace(samples=np.column_stack(cols), sample_rate_hz=sample_rate_hz, t0_s=t0_s,
                          truth=truth, clean_v=clean, hum_v=hum, noise_rms_v=sigma,
                          snr_db=float(snr_db), full_scale_v=fsv, dc_offset_v=dc_offset_v,
                          frequency_hz=frequency_hz, amplitude_mm=amplitude_mm,
                          drive_phase_rad=drive_phase_rad,
                          drive_channel=1 if drive_channel else None,
                          clipped_fraction=clipped, params=params)


DEMO = dict(frequency_hz=25.0, gamma=4.1, duration_s=8.0, snr_db=20.0, seed=20261214,
            n_beads=10, drive_phase_rad=0.7, inflight_clicks=0.3)
"""Parameters of the shipped demo run ``data/demo/aluminium_mic`` (period 2 at Gamma 4.1)."""


def make_demo_run(folder: str | Path, *, log: CollisionLog | None = None,
                  t_start_s: float = 0.0, **overrides) -> SyntheticTrace:
    """Write the demo run folder (deterministic for given parameters; see :data:`DEMO`).

    Parameters
    ----------
    folder : path
    log : CollisionLog, optional
        The run's collisions, e.g. an event-driven simulation's log
        (``fitting.sim_audio.make_simulated_demo_run`` passes one: this package never
        imports ``sim``); its ``frequency_hz`` and ``amplitude_mm`` override
        :data:`DEMO`'s.  Default: an aluminium column (N = 10) modelled as a
        completely inelastic block with hand-made chatter cascades
        (:func:`block_collisions`).
    t_start_s : float
        Start of the recorded window in the log's time base (s); the window lasts
        ``duration_s``.
    **overrides
        Keys of :data:`DEMO`.

    At f = 25 Hz, Gamma = 4.1 the state is period 2 (T_fl alternating between about
    0.80/f and 1.20/f), recorded at 50 kHz, 8 bits, SNR 20 dB, with a drive-reference
    channel.
    """
    p = dict(DEMO)
    p.update(overrides)
    rng = np.random.default_rng(p["seed"])
    if log is None:
        f = p["frequency_hz"]
        a_mm = p["gamma"] * G_M_S2 / (2 * math.pi * f) ** 2 * 1e3
        log = block_collisions(f, a_mm, p["duration_s"], n_beads=p["n_beads"],
                               drive_phase_rad=p["drive_phase_rad"],
                               inflight_clicks=p["inflight_clicks"], rng=rng)
    else:
        f, a_mm = log.frequency_hz, log.amplitude_mm
        p.update(frequency_hz=f, gamma=log.gamma, inflight_clicks=None)
    tr = synthesize_trace(log.t_s, log.pair, log.v_rel_m_s, frequency_hz=f, amplitude_mm=a_mm,
                          snr_db=p["snr_db"], t_start_s=float(t_start_s),
                          duration_s=p["duration_s"], drive_phase_rad=p["drive_phase_rad"],
                          rng=rng)
    tr.params["demo"] = p
    tr.write_run(folder, beads=p["n_beads"])
    return tr
