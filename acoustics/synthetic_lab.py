"""A second, independent forward model of the microphone traces: a lab recording.

The model renders what a microphone beside the cell of Luding et al. (1994, Sec. II) records
while the column bounces, from the simulation's collision log, and writes a run folder
(``experiment.toml``, the trace ``mic.wav`` or ``mic.csv``) with the ground truth beside it
(``truth.json``, ``truth.csv``).  It is built from a written list of physical nuisances
(``docs/acoustics-forward-model-lab.md``), each switchable, so that an analyser can be
tested against each nuisance alone and against all of them together.

Signal chain (each stage is described, with its defaults and their reasons, in the doc)::

    collisions --> clicks: Hertzian half-sine force on damped modes (plate 2-8 kHz,
                   bead-bead 8-15 kHz), amplitude ~ v^p, click-to-click scatter
               --> pressure at the microphone (Pa): direct clicks, room echoes,
                   shaker hum (f, 2f, 3f), background bursts (door, speech)
               --> microphone + preamplifier (V): sensitivity, mains pickup (50 Hz ...),
                   band-pass (high-pass ~40 Hz, capsule low-pass ~16 kHz), the recorder's
                   anti-alias low-pass
               --> recorder: white / 1/f noise, DC offset and slow drift, clipping at full
                   scale, quantisation, a sample clock off by some ppm

Public API::

    from beadcol.acoustics.synthetic_lab import (LabNuisances, LabTraceTruth, LAB_CASES,
                                                 CSV_LAYOUTS, lab_case, render_lab_trace,
                                                 read_lab_truth)

    truth = render_lab_trace("run1", r.collisions.t_s, r.collisions.pair,
                             r.collisions.v_rel_m_s, beads=10, bead_diameter_mm=2.99,
                             frequency_hz=15.0, amplitude_mm=3.86, duration_s=3.0,
                             t_start_s=1.0, nuisances=lab_case("all"),
                             rng=np.random.default_rng(1))
    print(truth.summary())

SNR.  ``snr_db = 20 log10(P / sigma)``: ``P`` is the median, over the block-plate impacts in
the recording, of an impact's peak voltage at the recorder's input from its own plate sound
alone (the clicks of the plate collisions grouped into that impact, before the band-pass,
without echo, bead-bead clicks or any other sound); ``sigma`` is the RMS of the added noise
(white plus 1/f) over the whole recording, as recorded (after the band-pass).  Quantisation
noise is not part of ``sigma``.

Limits.  Not modelled: a diffuse reverberant tail (only discrete echoes), the beads'
rubbing on the groove's walls, linear-phase (pre-ringing) decimation filters of
sigma-delta sound cards, the spread in time of a collision cascade that the simulation
resolves at one instant (its clicks start together), echoes of the hum and of the bursts.
Memory grows with duration x internal rate (about 5 arrays of 8 bytes per internal sample,
the internal rate being >= 160 kHz with the band-pass on): minutes of trace need GBs.
"""
from __future__ import annotations

import hashlib
import math
import wave
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import signal
from tqdm.auto import tqdm

from beadcol.acoustics import _lab_kernels as _K
from beadcol.common.errors import InputError, ParameterError, check_finite
from beadcol.common.impacts import ImpactGrouping, flight_times, group_impacts
from beadcol.common.runfolder import write_experiment
from beadcol.common.tables import atomic_path, read_table, write_json, write_table

__all__ = ["LabNuisances", "LabTraceTruth", "LAB_CASES", "CSV_LAYOUTS", "lab_case",
           "render_lab_trace", "read_lab_truth"]

SPEED_OF_SOUND_M_S = 343.0
"""Speed of sound in air at 20 C (m/s): the delay from the cell to the microphone."""

_SWITCHES = ("bead_clicks", "click_scatter", "shaker_hum", "mains_hum", "dc_drift", "echo",
             "bursts", "band_pass", "coloured_noise", "clipping", "quantisation",
             "clock_error", "acoustic_delay", "drive_lag")

LAB_CASES: tuple[str, ...] = ("clean",) + _SWITCHES + ("all",)
"""Names accepted by :func:`lab_case`: 'clean', each nuisance alone, 'all'."""

CSV_LAYOUTS: tuple[str, ...] = ("time_s", "t_V", "tektronix", "rigol", "semicolon", "no_time")
"""Oscilloscope-export layouts of ``mic.csv`` (see :func:`render_lab_trace`)."""

_INTERNAL_RATE_HZ = 160_000.0    # least internal rate with the band-pass on (10 x 16 kHz)
_HEADROOM = 1.25                 # full scale / largest sample when nothing may clip
_DRIVE_FRACTION = 0.5            # drive channel's amplitude, fraction of full scale
_PEAK_STEPS_PER_PERIOD = 32      # click peaks: grid step 1/(32 f_max), peak error <= 0.5 %
_RING_DECAYS = 25.0              # clicks are rendered from this many decay times earlier
_MAX_DURATION_S = 600.0
_TRUTH_FORMAT = "beadcol-lab-truth"
_TRUTH_VERSION = 1


# --------------------------------------------------------------------------- nuisances
@dataclass(frozen=True)
class LabNuisances:
    """The lab's nuisances: each switch turns one on; the fields after it set it.

    The defaults (``LabNuisances()`` is :meth:`all`) describe the 1994 set-up as far as the
    paper tells it (glass plate, brass cell, microphone near the cell into a memory
    oscilloscope or a sound card); ``docs/acoustics-forward-model-lab.md`` gives the reason
    for each value.  Amplitudes of the nuisances are stated as multiples of the median
    landing's peak ``P`` (see the module's SNR definition) so that a case is equally hard
    whatever the simulated state; the clicks themselves are in pascals.

    Attributes
    ----------
    bead_clicks : bool
        Bead-bead collisions click (modes ``bead_modes_hz``); off: they are silent.
    click_scatter : bool
        Click-to-click scatter of amplitude (log-normal, ``click_amplitude_scatter``) and
        of each mode's weight (``click_mode_scatter``).
    shaker_hum : bool
        Airborne hum of the shaker at f, 2f, 3f (``shaker_hum_x_landing`` x P each, before
        the band-pass), phase-locked to the drive (``shaker_hum_phases_rad``).
    mains_hum : bool
        Electrical pickup at ``mains_frequency_hz`` x ``mains_harmonics``.
    dc_drift : bool
        The recorder's DC offset and a slow random drift (RMS ``drift_rms_x_landing`` x P,
        spectrum Gaussian below ``drift_corner_hz``).
    echo : bool
        Room reflections: copies of every click ``echo_delays_ms`` later, x ``echo_gains``.
    bursts : bool
        Background sounds: door knocks and speech-like bursts, Poisson at
        ``burst_rate_hz`` (at least ``burst_min_count``), 50-300 ms, peak 0.5-3 x P.
    band_pass : bool
        The microphone's high-pass (``mic_high_pass_hz``, 2nd order), the capsule's
        low-pass (``mic_low_pass_hz``, 2nd order) and, when ``recorder_anti_alias``, the
        recorder's anti-alias low-pass (8th order Butterworth at 0.45 x sample rate); all
        causal.  Off: the pressure is point-sampled (content above Nyquist aliases).
    coloured_noise : bool
        ``pink_fraction`` of the noise power is 1/f (flat below ``pink_low_hz``), the rest
        white; off: white only.
    clipping : bool
        The recorder's range is set so that ``clip_fraction`` of the samples clip; off: the
        range is 1.25 x the largest sample.
    quantisation : bool
        The ADC resolves ``adc_bits`` bits of its range whatever the file's sample width.
    clock_error : bool
        The recorder's sample clock runs ``clock_error_ppm`` fast of its stated rate.
    acoustic_delay : bool
        Sound takes ``mic_distance_mm`` / 343 m/s from the cell to the microphone.
    drive_lag : bool
        The drive channel (the generator's sine) leads the plate's motion by
        ``drive_lag_deg`` (the shaker's phase lag).
    plate_modes_hz, plate_decays_ms, plate_weights : tuple of float
        The plate's modes: frequency (Hz), 1/e decay time of the amplitude (ms), signed
        weight (the nominal click is normalised to a peak of 1).
    plate_peak_pa_at_ref : float
        Peak pressure at the microphone of a plate click at ``speed_ref_m_s`` (Pa).
    plate_speed_exponent : float
        Plate click amplitude ~ v^plate_speed_exponent.
    speed_ref_m_s : float
        Reference approach speed (m/s) of the amplitude laws and the contact time.
    contact_time_us_at_ref : float
        Hertzian contact duration at ``speed_ref_m_s`` (us); it scales as v^(-1/5).
    mic_sensitivity_v_per_pa : float
        Microphone and preamplifier: volts at the recorder's input per pascal.
    bead_modes_hz, bead_decays_ms, bead_weights, bead_peak_pa_at_ref, bead_speed_exponent
        The same for bead-bead clicks.
    """

    bead_clicks: bool = True
    click_scatter: bool = True
    shaker_hum: bool = True
    mains_hum: bool = True
    dc_drift: bool = True
    echo: bool = True
    bursts: bool = True
    band_pass: bool = True
    coloured_noise: bool = True
    clipping: bool = True
    quantisation: bool = True
    clock_error: bool = True
    acoustic_delay: bool = True
    drive_lag: bool = True
    # the clicks (always: they are the signal)
    plate_modes_hz: tuple = (2400.0, 3650.0, 5300.0, 7100.0)
    plate_decays_ms: tuple = (1.8, 1.0, 0.6, 0.35)
    plate_weights: tuple = (1.0, -0.7, 0.5, -0.3)
    plate_peak_pa_at_ref: float = 0.2
    plate_speed_exponent: float = 1.2
    speed_ref_m_s: float = 0.3
    contact_time_us_at_ref: float = 15.0
    mic_sensitivity_v_per_pa: float = 0.5
    # bead_clicks
    bead_modes_hz: tuple = (8800.0, 11500.0, 13900.0)
    bead_decays_ms: tuple = (0.5, 0.35, 0.25)
    bead_weights: tuple = (1.0, -0.6, 0.4)
    bead_peak_pa_at_ref: float = 0.06
    bead_speed_exponent: float = 1.0
    # click_scatter
    click_amplitude_scatter: float = 0.25
    click_mode_scatter: float = 0.3
    # shaker_hum
    shaker_hum_x_landing: tuple = (4.0, 1.5, 0.8)
    shaker_hum_phases_rad: tuple = (0.4, 1.9, 3.7)
    # mains_hum
    mains_frequency_hz: float = 50.0
    mains_harmonics: tuple = (1, 2, 3, 5)
    mains_hum_x_landing: tuple = (0.3, 0.05, 0.12, 0.05)
    # dc_drift
    dc_offset_x_landing: float = 0.4
    drift_rms_x_landing: float = 0.25
    drift_corner_hz: float = 0.3
    # echo
    echo_delays_ms: tuple = (6.3, 11.7, 17.9)
    echo_gains: tuple = (0.15, 0.08, 0.05)
    # bursts
    burst_rate_hz: float = 0.5
    burst_min_count: int = 1
    burst_duration_ms: tuple = (50.0, 300.0)
    burst_peak_x_landing: tuple = (0.5, 3.0)
    # band_pass
    mic_high_pass_hz: float = 40.0
    mic_low_pass_hz: float = 16000.0
    recorder_anti_alias: bool = True
    # coloured_noise
    pink_fraction: float = 0.5
    pink_low_hz: float = 20.0
    # clipping
    clip_fraction: float = 0.002
    # quantisation
    adc_bits: int = 8
    # clock_error
    clock_error_ppm: float = 40.0
    # acoustic_delay
    mic_distance_mm: float = 50.0
    # drive_lag
    drive_lag_deg: float = 15.0

    def __post_init__(self):
        for name in _SWITCHES + ("recorder_anti_alias",):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ParameterError(f"LabNuisances.{name}: expected True or False, "
                                     f"got {getattr(self, name)!r}")
            object.__setattr__(self, name, bool(getattr(self, name)))
        for kind in ("plate", "bead"):
            modes = self._floats(f"{kind}_modes_hz", lo=1.0, hi=200_000.0)
            decays = self._floats(f"{kind}_decays_ms", lo=1e-3, hi=1000.0)
            weights = self._floats(f"{kind}_weights")
            if not (len(modes) == len(decays) == len(weights)) or not modes:
                raise ParameterError(
                    f"LabNuisances.{kind}_modes_hz, {kind}_decays_ms, {kind}_weights: expected "
                    f"tuples of one common length >= 1, got lengths {len(modes)}, "
                    f"{len(decays)}, {len(weights)}")
            if not any(w != 0 for w in weights):
                raise ParameterError(f"LabNuisances.{kind}_weights: expected a non-zero "
                                     f"weight, got {weights!r}")
            self._scalar(f"{kind}_peak_pa_at_ref", lo=0.0, lo_open=kind == "plate")
            self._scalar(f"{kind}_speed_exponent", lo=0.1, hi=5.0)
        self._scalar("speed_ref_m_s", lo=0.0, lo_open=True)
        self._scalar("contact_time_us_at_ref", lo=0.1, hi=1000.0)
        self._scalar("mic_sensitivity_v_per_pa", lo=0.0, lo_open=True)
        self._scalar("click_amplitude_scatter", lo=0.0, hi=2.0)
        self._scalar("click_mode_scatter", lo=0.0, hi=2.0)
        hum = self._floats("shaker_hum_x_landing", lo=0.0)
        ph = self._floats("shaker_hum_phases_rad")
        if len(hum) != len(ph):
            raise ParameterError(f"LabNuisances.shaker_hum_x_landing, shaker_hum_phases_rad: "
                                 f"expected equal lengths, got {len(hum)} and {len(ph)}")
        self._scalar("mains_frequency_hz", lo=1.0, hi=1000.0)
        harm = self.mains_harmonics
        if (not isinstance(harm, (tuple, list)) or not harm
                or any(isinstance(h, bool) or not isinstance(h, (int, np.integer)) or h < 1
                       for h in harm)):
            raise ParameterError(f"LabNuisances.mains_harmonics: expected a tuple of integers "
                                 f">= 1, got {harm!r}")
        object.__setattr__(self, "mains_harmonics", tuple(int(h) for h in harm))
        mains = self._floats("mains_hum_x_landing", lo=0.0)
        if len(mains) != len(self.mains_harmonics):
            raise ParameterError(f"LabNuisances.mains_hum_x_landing: expected one amplitude per "
                                 f"harmonic ({len(self.mains_harmonics)}), got {len(mains)}")
        self._scalar("dc_offset_x_landing")
        self._scalar("drift_rms_x_landing", lo=0.0)
        self._scalar("drift_corner_hz", lo=0.0, lo_open=True, hi=100.0)
        delays = self._floats("echo_delays_ms", lo=0.0, lo_open=True, hi=1000.0)
        gains = self._floats("echo_gains", lo=0.0, hi=1.0, hi_open=True)
        if len(delays) != len(gains):
            raise ParameterError(f"LabNuisances.echo_delays_ms, echo_gains: expected equal "
                                 f"lengths, got {len(delays)} and {len(gains)}")
        self._scalar("burst_rate_hz", lo=0.0, hi=100.0)
        m = self.burst_min_count
        if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 0:
            raise ParameterError(f"LabNuisances.burst_min_count: expected an integer >= 0, "
                                 f"got {m!r}")
        object.__setattr__(self, "burst_min_count", int(m))
        for name, lo in (("burst_duration_ms", 1.0), ("burst_peak_x_landing", 0.0)):
            rng_ = self._floats(name, lo=lo, lo_open=name.endswith("landing"))
            if len(rng_) != 2 or rng_[0] > rng_[1]:
                raise ParameterError(f"LabNuisances.{name}: expected (low, high) with "
                                     f"low <= high, got {rng_!r}")
        self._scalar("mic_high_pass_hz", lo=0.1, hi=2000.0)
        self._scalar("mic_low_pass_hz", lo=1000.0, hi=200_000.0)
        self._scalar("pink_fraction", lo=0.0, hi=1.0)
        self._scalar("pink_low_hz", lo=0.01, hi=10_000.0)
        self._scalar("clip_fraction", lo=0.0, lo_open=True, hi=0.2)
        b = self.adc_bits
        if isinstance(b, bool) or not isinstance(b, (int, np.integer)) or not 4 <= b <= 24:
            raise ParameterError(f"LabNuisances.adc_bits: expected an integer in [4, 24], "
                                 f"got {b!r}")
        object.__setattr__(self, "adc_bits", int(b))
        self._scalar("clock_error_ppm", lo=-1000.0, hi=1000.0)
        self._scalar("mic_distance_mm", lo=0.0, hi=10_000.0)
        self._scalar("drive_lag_deg", lo=-180.0, hi=180.0)

    def _scalar(self, name, **kw):
        object.__setattr__(self, name, check_finite(f"LabNuisances.{name}", getattr(self, name),
                                                    **kw))

    def _floats(self, name, **kw) -> tuple:
        v = getattr(self, name)
        if isinstance(v, (str, bytes)) or not hasattr(v, "__len__"):
            raise ParameterError(f"LabNuisances.{name}: expected a tuple of numbers, got {v!r}")
        out = tuple(check_finite(f"LabNuisances.{name}[{i}]", x, **kw) for i, x in enumerate(v))
        object.__setattr__(self, name, out)
        return out

    # ---- constructors
    @classmethod
    def all(cls, **kw) -> "LabNuisances":
        """Every nuisance on, at its default (same as ``LabNuisances()``)."""
        return cls(**kw)

    @classmethod
    def clean(cls, **kw) -> "LabNuisances":
        """No nuisance: plate clicks only, point-sampled (noise still at the given SNR)."""
        off = {name: False for name in _SWITCHES}
        off.update(kw)
        return cls(**off)

    def replace(self, **kw) -> "LabNuisances":
        """A copy with some fields changed (validated again)."""
        return replace(self, **kw)

    def with_random_cell(self, rng: np.random.Generator) -> "LabNuisances":
        """A copy whose plate and bead-bead modes are drawn from the documented ranges.

        Plate: 4 modes in 2-8 kHz, decays 0.3-2 ms (shorter for higher modes), weights of
        random sign, magnitudes 0.3-1 after a first mode of 1.  Bead-bead: 3 modes in
        8-15 kHz, decays 0.15-0.6 ms.  For robustness sweeps over cells.
        """
        if not isinstance(rng, np.random.Generator):
            raise ParameterError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")

        def draw(n, f_lo, f_hi, d_lo, d_hi):
            f = np.sort(rng.uniform(f_lo, f_hi, n))
            d = np.sort(rng.uniform(d_lo, d_hi, n))[::-1]
            w = rng.uniform(0.3, 1.0, n) * rng.choice([-1.0, 1.0], n)
            w[0] = 1.0
            return tuple(np.round(f, 1)), tuple(np.round(d, 3)), tuple(np.round(w, 3))

        pf, pd_, pw = draw(4, 2000.0, 8000.0, 0.3, 2.0)
        bf, bd, bw = draw(3, 8000.0, 15000.0, 0.15, 0.6)
        return self.replace(plate_modes_hz=pf, plate_decays_ms=pd_, plate_weights=pw,
                            bead_modes_hz=bf, bead_decays_ms=bd, bead_weights=bw)

    # ---- reporting
    @property
    def switched_on(self) -> tuple[str, ...]:
        """Names of the nuisances that are on."""
        return tuple(n for n in _SWITCHES if getattr(self, n))

    def to_dict(self) -> dict:
        """Every field (JSON-ready: tuples become lists)."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> "LabNuisances":
        """Inverse of :meth:`to_dict` (unknown keys are an error naming them)."""
        names = {f.name for f in fields(cls)}
        extra = set(d) - names
        if extra:
            raise ParameterError(f"LabNuisances: unknown fields {sorted(extra)}")
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()})

    def summary(self) -> str:
        on = self.switched_on
        return ("LabNuisances: " + (", ".join(on) if on else "none (clean)")
                + f"; plate modes {', '.join(f'{f / 1e3:g}' for f in self.plate_modes_hz)} kHz")


def lab_case(name: str) -> LabNuisances:
    """The nuisances of one lab case: 'clean', one nuisance alone (its switch name), 'all'.

    See :data:`LAB_CASES` for the names.
    """
    if name == "clean":
        return LabNuisances.clean()
    if name == "all":
        return LabNuisances.all()
    if name in _SWITCHES:
        return LabNuisances.clean(**{name: True})
    raise ParameterError(f"lab_case: expected one of {', '.join(LAB_CASES)}, got {name!r}")


# --------------------------------------------------------------------------- the truth
@dataclass(repr=False)
class LabTraceTruth:
    """Ground truth of one rendered trace.

    Times are in the recording's time base: seconds since the first sample, sample n at
    ``n / sample_rate_hz`` (the stated rate; with ``clock_error`` on, true seconds are
    these divided by 1 + clock_error_ppm 1e-6).  In ``mic.csv`` the time column (when there
    is one) reads ``file_time_origin_s + n / sample_rate_hz``.

    Attributes
    ----------
    folder, trace_path : Path
        The run folder and its trace (``mic.wav`` or ``mic.csv``).
    fmt, bits, csv_layout : str, int or 'float', str or None
        File format, sample width (WAV) or the recorder's resolution (CSV), CSV layout.
    sample_rate_hz : float
        Stated sample rate (Hz).
    n_samples, channels, mic_channel, drive_channel : int, int, int, int or None
    duration_s, file_time_origin_s, t_start_s : float
        Length of the recording (s), the CSV time column's first value (s), the simulation
        time of the first sample (s).
    frequency_hz, amplitude_mm, beads, bead_diameter_mm : float, float, int, float
    drive_phase_rad : float
        Phase of the plate's motion at the first sample: z_p = A sin(drive_phase_rad +
        2 pi f t_true) with t_true the true time since the first sample (rad, [0, 2 pi)).
    drive_channel_phase_rad : float or None
        Phase of the drive channel's sine at the first sample (drive_phase_rad + lag).
    clock_error_ppm, acoustic_delay_s, gap_s : float
        Realised clock error (0 when off), cell-to-microphone delay (true seconds: x (1 +
        clock_error_ppm 1e-6) in the recording's time base), impact grouping gap (s).
    snr_db, noise_rms_v, reference_peak_pa, reference_peak_v, reference : float, ..., str
        The SNR as defined in the module docstring (inf: no noise), sigma (V), P (Pa and V)
        and what P is ('median landing' or, without impacts, 'plate click at speed_ref').
    full_scale_v, clipped_fraction, mic_sensitivity_v_per_pa : float
    t_collision_s, t_onset_s : ndarray, shape (C,)
        Every rendered collision: its time, and the arrival of its sound at the microphone.
        Collisions up to a few tenths of a second before the first sample are included
        (``in_recording`` False): their sound rings into the recording.
    kind, pair, v_rel_m_s : ndarray, shape (C,)
        'plate' or 'bead'; the simulation's pair (-1 when given as kind strings); approach
        speed (m/s).
    peak_pa, peak_v, snr_collision_db : ndarray, shape (C,)
        The collision's own click: peak pressure at the microphone (Pa), at the recorder's
        input before the band-pass (V), and 20 log10(peak_v / noise_rms_v).
    impact_index, in_recording : ndarray, shape (C,)
        Index of the impact a plate collision is grouped into (-1: none in the recording or
        a bead-bead collision); whether its sound starts within the recording.
    impact_t_s, impact_onset_s, impact_v_rel_m_s : ndarray, shape (K,)
        Block-plate impacts (common.impacts grouping of the plate collisions' times, gap
        ``gap_s``) whose sound starts in the recording: first collision's time, its sound's
        arrival, its approach speed.
    impact_peak_pa, impact_peak_v, impact_snr_db, impact_collisions : ndarray, shape (K,)
        The impact's own plate sound (all its plate collisions): peak (Pa, V), SNR, count.
    t_fl_s : ndarray, shape (K-1,)
        Flight times between successive impacts (s, recording time base).
    bursts : DataFrame
        start_s, duration_s, kind ('door' / 'speech'), peak_pa, peak_v.
    mains_phases_rad : tuple of float
    nuisances : LabNuisances
    samples_v : ndarray, shape (n_samples, channels) or None
        The samples as written, in volts at the recorder's input (file value x full scale
        for WAV); ``None`` when read back with :func:`read_lab_truth`.
    components_v : dict of ndarray or None
        With ``keep_components``: each part of the microphone channel before clipping and
        quantisation (V, shape (n_samples,)): plate_clicks, bead_clicks, echo, shaker_hum,
        bursts, mains_hum, noise, dc_drift.
    """

    folder: Path
    trace_path: Path
    fmt: str
    bits: object
    csv_layout: str | None
    sample_rate_hz: float
    n_samples: int
    channels: int
    mic_channel: int
    drive_channel: int | None
    duration_s: float
    file_time_origin_s: float
    t_start_s: float
    frequency_hz: float
    amplitude_mm: float
    beads: int
    bead_diameter_mm: float
    drive_phase_rad: float
    drive_channel_phase_rad: float | None
    clock_error_ppm: float
    acoustic_delay_s: float
    gap_s: float
    snr_db: float
    noise_rms_v: float
    reference_peak_pa: float
    reference_peak_v: float
    reference: str
    full_scale_v: float
    clipped_fraction: float
    mic_sensitivity_v_per_pa: float
    t_collision_s: np.ndarray
    t_onset_s: np.ndarray
    kind: np.ndarray
    pair: np.ndarray
    v_rel_m_s: np.ndarray
    peak_pa: np.ndarray
    peak_v: np.ndarray
    snr_collision_db: np.ndarray
    impact_index: np.ndarray
    in_recording: np.ndarray
    impact_t_s: np.ndarray
    impact_onset_s: np.ndarray
    impact_v_rel_m_s: np.ndarray
    impact_peak_pa: np.ndarray
    impact_peak_v: np.ndarray
    impact_snr_db: np.ndarray
    impact_collisions: np.ndarray
    t_fl_s: np.ndarray
    bursts: pd.DataFrame
    mains_phases_rad: tuple
    nuisances: LabNuisances
    samples_v: np.ndarray | None = field(default=None)
    components_v: dict | None = field(default=None)

    def plate_impact_times_s(self, at: str = "collision") -> np.ndarray:
        """Times of the block-plate impacts in the recording (s, recording time base).

        ``at='collision'``: when the block hit the plate; ``at='microphone'``: when its sound
        reached the microphone (later by ``acoustic_delay_s``).
        """
        if at == "collision":
            return self.impact_t_s.copy()
        if at == "microphone":
            return self.impact_onset_s.copy()
        raise ParameterError(f"at: expected 'collision' or 'microphone', got {at!r}")

    def flight_times_s(self) -> np.ndarray:
        """T_fl between successive block-plate impacts (s), shape (K-1,)."""
        return self.t_fl_s.copy()

    def to_frame(self) -> pd.DataFrame:
        """Every rendered collision, one row each (the columns of ``truth.csv``)."""
        return pd.DataFrame({
            "t_collision_s": self.t_collision_s, "t_onset_s": self.t_onset_s,
            "kind": self.kind, "pair": self.pair, "v_rel_m_s": self.v_rel_m_s,
            "peak_pa": self.peak_pa, "peak_v": self.peak_v, "snr_db": self.snr_collision_db,
            "impact": self.impact_index, "in_recording": self.in_recording})

    def impacts_frame(self) -> pd.DataFrame:
        """The block-plate impacts in the recording, with the flight time that follows each."""
        t_fl = np.full(self.impact_t_s.size, np.nan)
        t_fl[:self.t_fl_s.size] = self.t_fl_s
        return pd.DataFrame({
            "t_s": self.impact_t_s, "onset_s": self.impact_onset_s,
            "v_rel_m_s": self.impact_v_rel_m_s, "peak_pa": self.impact_peak_pa,
            "peak_v": self.impact_peak_v, "snr_db": self.impact_snr_db,
            "collisions": self.impact_collisions, "t_fl_after_s": t_fl})

    def summary(self) -> str:
        snr = "no noise" if not np.isfinite(self.snr_db) else f"SNR {self.snr_db:g} dB"
        tfl = (f"T_fl median {np.median(self.t_fl_s) * 1e3:.2f} ms" if self.t_fl_s.size
               else "no flight time")
        return (f"{self.trace_path}: {self.n_samples} samples at {self.sample_rate_hz:g} Hz "
                f"({self.duration_s:g} s, {self.fmt} {self.bits}"
                f"{', ' + self.csv_layout if self.csv_layout else ''}, {self.channels} ch); "
                f"{int(self.in_recording.sum())} collisions, {self.impact_t_s.size} impacts, "
                f"{tfl}; {snr} (P = {self.reference_peak_v:.3g} V, sigma = "
                f"{self.noise_rms_v:.3g} V); full scale {self.full_scale_v:.3g} V, "
                f"{100 * self.clipped_fraction:.2f} % clipped; {self.nuisances.summary()}")

    def __repr__(self) -> str:
        return (f"LabTraceTruth(folder={str(self.folder)!r}, fmt={self.fmt!r}, "
                f"n_samples={self.n_samples}, sample_rate_hz={self.sample_rate_hz:g}, "
                f"impacts={self.impact_t_s.size}, collisions={self.t_collision_s.size}, "
                f"snr_db={self.snr_db:g}, nuisances={self.nuisances.switched_on!r})")


# --------------------------------------------------------------------------- rendering
@dataclass(frozen=True)
class _Modes:
    lam_per_s: np.ndarray       # complex rates (1/s)
    weights: np.ndarray         # normalised: the nominal click at speed_ref peaks at 1
    tau_max_s: float
    f_max_hz: float


def _modes(nz: LabNuisances, kind: str) -> _Modes:
    f = np.asarray(getattr(nz, f"{kind}_modes_hz"))
    tau = np.asarray(getattr(nz, f"{kind}_decays_ms")) * 1e-3
    w = np.asarray(getattr(nz, f"{kind}_weights"), dtype=float)
    lam = -1.0 / tau + 2j * np.pi * f
    step = 1.0 / (_PEAK_STEPS_PER_PERIOD * f.max())
    tc = np.array([nz.contact_time_us_at_ref * 1e-6])
    p = _K.click_peaks(tc, w[None, :], lam, step, 10.0 * tau.max())[0]
    return _Modes(lam_per_s=lam, weights=w / p, tau_max_s=float(tau.max()),
                  f_max_hz=float(f.max()))


def _parse_kind(kind, n: int, beads: int) -> tuple[np.ndarray, np.ndarray]:
    """(is_plate, pair) from 'plate'/'bead' strings or the simulation's pair integers."""
    k = np.asarray(kind)
    if k.ndim != 1 or k.size != n:
        raise ParameterError(f"kind: expected shape ({n},) like t_s, got {k.shape}")
    if n == 0:
        return np.zeros(0, bool), np.zeros(0, np.int64)
    if k.dtype.kind in "iu" or (k.dtype.kind == "f" and np.all(np.isfinite(k))
                                and np.all(k == np.round(k))):
        pair = k.astype(np.int64)
        bad = np.flatnonzero((pair < 0) | (pair > beads - 1))
        if bad.size:
            i = bad[0]
            raise ParameterError(f"kind[{i}]: expected a pair in [0, {beads - 1}] (0: plate "
                                 f"and bead 1; i: beads i and i+1, beads = {beads}), got "
                                 f"{k[i]!r}")
        return pair == 0, pair
    if k.dtype.kind in "US" or k.dtype == object:
        s = k.astype(str)
        bad = np.flatnonzero(~np.isin(s, ("plate", "bead")))
        if bad.size:
            i = bad[0]
            raise ParameterError(f"kind[{i}]: expected 'plate' or 'bead' (or the simulation's "
                                 f"pair integer), got {k[i]!r}")
        return s == "plate", np.full(n, -1, np.int64)
    raise ParameterError(f"kind: expected 'plate'/'bead' strings or pair integers, got an "
                         f"array of dtype {k.dtype}")


def _sos_chain(nz: LabNuisances, rate_hz: float, out_rate_hz: float) -> list[np.ndarray]:
    """The analog band-pass chain as digital sections at ``rate_hz`` (causal)."""
    chain = [signal.butter(2, nz.mic_high_pass_hz, "highpass", fs=rate_hz, output="sos")]
    if nz.mic_low_pass_hz < 0.49 * rate_hz:
        chain.append(signal.butter(2, nz.mic_low_pass_hz, "lowpass", fs=rate_hz, output="sos"))
    if nz.recorder_anti_alias and 0.45 * out_rate_hz < 0.49 * rate_hz:
        chain.append(signal.butter(8, 0.45 * out_rate_hz, "lowpass", fs=rate_hz, output="sos"))
    return chain


def _bursts(nz, rng, t_true_s, fs_int, ref_pa):
    """Background bursts: (table, list of (start sample offset from recording start, wave))."""
    rows, waves = [], []
    if not nz.bursts:
        return rows, waves
    count = max(nz.burst_min_count, int(rng.poisson(nz.burst_rate_hz * t_true_s)))
    for _ in range(count):
        d = rng.uniform(*nz.burst_duration_ms) * 1e-3
        d = min(d, t_true_s)
        start = round(rng.uniform(0.0, max(t_true_s - d, 0.0)) * fs_int) / fs_int  # on the grid
        kind = "door" if rng.random() < 0.5 else "speech"
        n = max(int(d * fs_int), 8)
        t = np.arange(n) / fs_int
        if kind == "door":
            f0 = rng.uniform(60.0, 150.0)
            thump = np.sin(2 * np.pi * f0 * t) * np.exp(-t / (d / 4.0))
            knock = rng.standard_normal(n) * np.exp(-t / rng.uniform(2e-3, 6e-3))
            knock = signal.sosfilt(signal.butter(2, 4000.0, "lowpass", fs=fs_int,
                                                 output="sos"), knock)
            w = thump / max(np.abs(thump).max(), 1e-300) \
                + 0.7 * knock / max(np.abs(knock).max(), 1e-300)
        else:
            f0 = rng.uniform(100.0, 220.0)
            src = np.zeros(n)
            k = np.arange(0.0, d, 1.0 / f0)
            k = k + rng.normal(0.0, 0.01 / f0, k.size)
            idx = np.clip(np.round(k * fs_int).astype(np.int64), 0, n - 1)
            np.add.at(src, idx, 1.0)
            src += 0.05 * rng.standard_normal(n)           # aspiration
            for fc, bw in ((rng.uniform(300.0, 800.0), 80.0), (rng.uniform(900.0, 2500.0), 120.0)):
                r = math.exp(-math.pi * bw / fs_int)
                th = 2 * math.pi * fc / fs_int
                src = signal.lfilter([1.0 - r], [1.0, -2 * r * math.cos(th), r * r], src)
            syl = rng.uniform(3.0, 6.0)
            env = np.sin(np.pi * t / d) ** 2 * (0.55 + 0.45 * np.sin(
                2 * np.pi * syl * t + rng.uniform(0, 2 * np.pi))) ** 2
            w = src * env
        fade = min(n, int(5e-3 * fs_int))
        if fade > 1:
            w[-fade:] *= 0.5 * (1 + np.cos(np.linspace(0, np.pi, fade)))
        x = math.exp(rng.uniform(math.log(nz.burst_peak_x_landing[0]),
                                 math.log(nz.burst_peak_x_landing[1])))
        w = w * (x * ref_pa / max(np.abs(w).max(), 1e-300))
        rows.append({"start_true_s": start, "duration_true_s": n / fs_int, "kind": kind,
                     "peak_pa": x * ref_pa})
        waves.append(w)
    return rows, waves


def _pink(n: int, rate_hz: float, low_hz: float, rng) -> np.ndarray:
    """Unit-RMS noise with a 1/f power spectrum above ``low_hz``, flat below, no DC."""
    spec = np.fft.rfft(rng.standard_normal(n))
    f = np.fft.rfftfreq(n, 1.0 / rate_hz)
    spec *= 1.0 / np.sqrt(np.maximum(f, low_hz))
    spec[0] = 0.0
    x = np.fft.irfft(spec, n)
    return x / max(np.sqrt(np.mean(x * x)), 1e-300)


def _drift(n: int, rate_hz: float, corner_hz: float, rng) -> np.ndarray:
    """Unit-RMS, zero-mean slow random drift: Gaussian spectrum below ``corner_hz``."""
    spec = np.fft.rfft(rng.standard_normal(n))
    f = np.fft.rfftfreq(n, 1.0 / rate_hz)
    spec *= np.exp(-0.5 * (f / corner_hz) ** 2)
    spec[0] = 0.0
    x = np.fft.irfft(spec, n)
    rms = np.sqrt(np.mean(x * x))
    return x / rms if rms > 0 else x


def _quantise(x_v: np.ndarray, full_scale_v: float, bits, adc_bits: int | None):
    """(file values, volts written): codes (int64) or float32 fractions of full scale."""
    y = x_v / full_scale_v
    if adc_bits is not None:
        q = 2.0 ** (adc_bits - 1)
        y = np.clip(np.round(y * q), -q, q - 1) / q
    if bits == "float":
        f32 = y.astype(np.float32)
        return f32, f32.astype(np.float64) * full_scale_v
    q = 2 ** (int(bits) - 1)
    code = np.clip(np.round(y * q), -q, q - 1).astype(np.int64)
    return code, code * (full_scale_v / q)


def render_lab_trace(folder, t_s, kind, v_rel_m_s, *, beads: int, bead_diameter_mm: float,
                     frequency_hz: float, amplitude_mm: float, duration_s: float,
                     t_start_s: float = 0.0, sample_rate_hz: float = 50000,
                     snr_db: float | None = 30.0, fmt: str = "wav", bits=16,
                     nuisances: LabNuisances | None = None, drive_channel: bool = False,
                     rng: np.random.Generator, csv_layout: str = "time_s",
                     material: str | None = None, keep_components: bool = False,
                     progress: bool = False) -> LabTraceTruth:
    """Render a lab microphone recording of a collision log into a run folder.

    Parameters
    ----------
    folder : path
        The run folder to write (created if needed).  Written: ``experiment.toml``
        ([column], [drive], [microphone] with sample_rate_hz, channel, drive_channel and,
        with the band-pass, band_low_hz / band_high_hz), ``mic.wav`` or ``mic.csv``,
        ``truth.json`` and ``truth.csv``; each file atomically, experiment.toml last.  A
        folder holding a trace but no ``truth.json`` (a user's recording) is refused.
    t_s : array_like, shape (C,)
        Collision times (s, simulation time, the plate at A sin(2 pi f t_s)).
    kind : array_like, shape (C,)
        'plate' (bead-plate) or 'bead' (bead-bead), or the simulation's pair integers
        (0: plate and bead 1; i: beads i and i+1).
    v_rel_m_s : array_like, shape (C,)
        Approach speeds (m/s, >= 0).
    beads, bead_diameter_mm, frequency_hz, amplitude_mm : int, float, float, float
        The column and the drive (written to experiment.toml; f also sets the shaker hum,
        the drive channel and the impact grouping gap 0.1 / f).
    duration_s : float
        Length of the recording (s, <= 600).
    t_start_s : float
        Simulation time of the first sample (s).
    sample_rate_hz : float
        Stated sample rate (Hz, 1 kHz-1 MHz; an integer for WAV).  Labs use 20-200 kHz.
    snr_db : float or None
        SNR as defined in the module docstring (dB); ``None`` or ``inf``: no noise.
    fmt : {'wav', 'csv'}
        ``mic.wav`` (sound card) or ``mic.csv`` (oscilloscope export, volts).
    bits : {8, 16, 24, 32, 'float'}
        WAV: PCM sample width (8-bit is unsigned, as WAV requires) or 32-bit IEEE float
        (fractions of full scale).  CSV: the recorder's resolution (any integer in [4, 32])
        or 'float' (unquantised).
    nuisances : LabNuisances or None
        ``None``: :meth:`LabNuisances.all`.
    drive_channel : bool
        Record a second channel with the drive's sine (channel 1).
    rng : numpy.random.Generator
        Every random draw (scatter, bursts, phases, drift, noise).  The same generator state
        and arguments give the same files.
    csv_layout : str
        One of :data:`CSV_LAYOUTS`: 'time_s' (``time_s,volts``), 't_V' (``t (s),V``),
        'tektronix' (key,value preamble, then ``TIME,CH1``; time origin -duration/2),
        'rigol' (``X,CH1,Start,Increment,`` + ``Sequence,Volt,<start>,<dt>``, then sample
        index and volts; origin -duration/2), 'semicolon' (``Temps (s);Tension (V)``,
        decimal commas), 'no_time' (a ``volts`` column only: the rate is in experiment.toml
        alone).  With a drive channel a second volts column follows the first.
    material : str or None
        Written to experiment.toml's [column].
    keep_components : bool
        Keep each part of the microphone channel in ``LabTraceTruth.components_v``.
    progress : bool
        Show a tqdm bar over the rendering stages.

    Returns
    -------
    LabTraceTruth

    Raises
    ------
    ParameterError
        A parameter or a collision (named by index) is out of range.
    """
    # ---------------------------------------------------------------- validation
    nz = LabNuisances.all() if nuisances is None else nuisances
    if not isinstance(nz, LabNuisances):
        raise ParameterError(f"nuisances: expected a LabNuisances or None, got "
                             f"{type(nz).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise ParameterError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    if isinstance(beads, bool) or not isinstance(beads, (int, np.integer)) or beads < 1:
        raise ParameterError(f"beads: expected an integer >= 1, got {beads!r}")
    beads = int(beads)
    bead_diameter_mm = check_finite("bead_diameter_mm", bead_diameter_mm, lo=0, lo_open=True,
                                    unit="mm")
    frequency_hz = check_finite("frequency_hz", frequency_hz, lo=0, lo_open=True, unit="Hz")
    amplitude_mm = check_finite("amplitude_mm", amplitude_mm, lo=0, unit="mm")
    duration_s = check_finite("duration_s", duration_s, lo=0, lo_open=True,
                              hi=_MAX_DURATION_S, unit="s")
    t_start_s = check_finite("t_start_s", t_start_s, unit="s")
    fs = check_finite("sample_rate_hz", sample_rate_hz, lo=1000.0, hi=1e6, unit="Hz")
    if fmt not in ("wav", "csv"):
        raise ParameterError(f"fmt: expected 'wav' or 'csv', got {fmt!r}")
    if fmt == "wav":
        if fs != round(fs):
            raise ParameterError(f"sample_rate_hz: a WAV file states an integer rate, got "
                                 f"{sample_rate_hz!r}")
        if bits not in (8, 16, 24, 32, "float") or isinstance(bits, bool):
            raise ParameterError(f"bits: expected 8, 16, 24, 32 or 'float' for WAV, got {bits!r}")
    else:
        if bits != "float" and (isinstance(bits, bool) or not isinstance(bits, (int, np.integer))
                                or not 4 <= bits <= 32):
            raise ParameterError(f"bits: expected an integer in [4, 32] or 'float' for CSV, "
                                 f"got {bits!r}")
        if csv_layout not in CSV_LAYOUTS:
            raise ParameterError(f"csv_layout: expected one of {', '.join(CSV_LAYOUTS)}, got "
                                 f"{csv_layout!r}")
    bits = bits if bits == "float" else int(bits)
    if snr_db is None or (isinstance(snr_db, (int, float)) and snr_db == math.inf):
        snr_db = math.inf
    else:
        snr_db = check_finite("snr_db", snr_db, lo=-40.0, hi=200.0, unit="dB")
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(v_rel_m_s, dtype=float)
    if t.ndim != 1:
        raise ParameterError(f"t_s: expected a 1-D array, got shape {t.shape}")
    if v.shape != t.shape:
        raise ParameterError(f"v_rel_m_s: expected shape {t.shape} like t_s, got {v.shape}")
    for name, arr in (("t_s", t), ("v_rel_m_s", v)):
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            raise ParameterError(f"{name}[{bad[0]}]: expected a finite number, got {arr[bad[0]]!r}")
    bad = np.flatnonzero(v < 0)
    if bad.size:
        raise ParameterError(f"v_rel_m_s[{bad[0]}]: expected an approach speed >= 0 m/s, got "
                             f"{v[bad[0]]!r}")
    is_plate_all, pair_all = _parse_kind(kind, t.size, beads)
    folder = Path(folder)
    trace_name = "mic.wav" if fmt == "wav" else "mic.csv"
    for name in ("mic.wav", "mic.csv"):
        if (folder / name).exists() and not (folder / "truth.json").is_file():
            raise ParameterError(f"{folder / name}: exists without truth.json (a recording, "
                                 f"not a rendered trace); it is never overwritten -- choose "
                                 f"another folder")
        if name != trace_name and (folder / name).exists():
            raise ParameterError(f"{folder / name}: a rendered trace of the other format is in "
                                 f"the folder (a run folder holds one trace); remove it or "
                                 f"choose another folder")

    bar = tqdm(total=7, desc="lab trace", disable=not progress, leave=False)
    try:
        truth = _render(folder, trace_name, t, is_plate_all, pair_all, v, nz, rng, bar,
                        beads=beads, bead_diameter_mm=bead_diameter_mm,
                        frequency_hz=frequency_hz, amplitude_mm=amplitude_mm,
                        duration_s=duration_s, t_start_s=t_start_s, fs=fs, snr_db=snr_db,
                        fmt=fmt, bits=bits, drive=bool(drive_channel),
                        csv_layout=csv_layout if fmt == "csv" else None, material=material,
                        keep_components=keep_components)
    finally:
        bar.close()
    return truth


def _render(folder, trace_name, t, is_plate_all, pair_all, v, nz, rng, bar, *, beads,
            bead_diameter_mm, frequency_hz, amplitude_mm, duration_s, t_start_s, fs, snr_db,
            fmt, bits, drive, csv_layout, material, keep_components) -> LabTraceTruth:
    # ---------------------------------------------------------------- time base
    clock_ppm = nz.clock_error_ppm if nz.clock_error else 0.0
    stretch = 1.0 + clock_ppm * 1e-6          # recording seconds per true second
    fs_true = fs * stretch
    n_samples = int(round(duration_s * fs))
    if n_samples < 16:
        raise ParameterError(f"duration_s: expected at least 16 samples at {fs:g} Hz, got "
                             f"{n_samples}")
    dur_rec = n_samples / fs
    t_true_len = n_samples / fs_true
    delay = nz.mic_distance_mm * 1e-3 / SPEED_OF_SOUND_M_S if nz.acoustic_delay else 0.0
    gap_s = ImpactGrouping.for_drive(frequency_hz).gap_s
    plate = _modes(nz, "plate")
    bead = _modes(nz, "bead")
    tau_max = max(plate.tau_max_s, bead.tau_max_s if nz.bead_clicks else 0.0)
    echo_max = max(nz.echo_delays_ms) * 1e-3 if nz.echo else 0.0
    pre_filter_s = max(0.05, 4.0 / nz.mic_high_pass_hz) if nz.band_pass else 0.0
    pre_s = pre_filter_s + _RING_DECAYS * tau_max + echo_max + 1.5 * gap_s

    # ---------------------------------------------------------------- collisions
    tau_all = t - t_start_s
    keep = (tau_all + delay >= -pre_s) & (tau_all + delay < t_true_len)
    idx = np.flatnonzero(keep)
    idx = idx[np.argsort(tau_all[idx], kind="stable")]
    tau = tau_all[idx]
    vv = v[idx]
    is_plate = is_plate_all[idx]
    pair = pair_all[idx]
    n_c = idx.size
    t_col = tau * stretch
    t_on = (tau + delay) * stretch
    in_rec = (t_on >= 0) & (t_on < dur_rec)

    v_ref = nz.speed_ref_m_s
    tc_s = np.clip(nz.contact_time_us_at_ref * 1e-6
                   * (np.maximum(vv, 1e-9) / v_ref) ** -0.2, 1e-6, 1e-3)
    amp_c = np.where(is_plate, nz.plate_peak_pa_at_ref * (vv / v_ref) ** nz.plate_speed_exponent,
                     (nz.bead_peak_pa_at_ref if nz.bead_clicks else 0.0)
                     * (vv / v_ref) ** nz.bead_speed_exponent)
    if nz.click_scatter and n_c:
        amp_c = amp_c * np.exp(nz.click_amplitude_scatter * rng.standard_normal(n_c))

    def mode_amps(sel, modes):
        w = np.broadcast_to(modes.weights, (int(sel.sum()), modes.weights.size)).copy()
        if nz.click_scatter and w.size:
            w *= np.exp(nz.click_mode_scatter * rng.standard_normal(w.shape))
        return amp_c[sel, None] * w

    amps = {"plate": mode_amps(is_plate, plate), "bead": mode_amps(~is_plate, bead)}
    sels = {"plate": is_plate, "bead": ~is_plate}
    mode_of = {"plate": plate, "bead": bead}
    peak_pa = np.zeros(n_c)
    for k in ("plate", "bead"):
        rows = np.flatnonzero(sels[k])
        loud = amp_c[rows] > 0
        if loud.any():
            m = mode_of[k]
            peak_pa[rows[loud]] = _K.click_peaks(tc_s[rows[loud]], amps[k][loud], m.lam_per_s,
                                                 1.0 / (_PEAK_STEPS_PER_PERIOD * m.f_max_hz),
                                                 10.0 * m.tau_max_s)
    bar.update()

    # ---------------------------------------------------------------- impacts
    plate_idx = np.flatnonzero(is_plate)
    starts_local = group_impacts(t_col[plate_idx], gap_s)
    bounds = np.append(starts_local, plate_idx.size)
    impact_index = np.full(n_c, -1, np.int64)
    imp_rows = []
    for j in range(starts_local.size):
        members = plate_idx[bounds[j]:bounds[j + 1]]
        if in_rec[members[0]]:
            imp_rows.append(members)
    for k_imp, members in enumerate(imp_rows):
        impact_index[members] = k_imp
    n_imp = len(imp_rows)
    imp_first = np.array([m[0] for m in imp_rows], dtype=np.int64)
    imp_peak_pa = np.zeros(n_imp)
    step = 1.0 / (_PEAK_STEPS_PER_PERIOD * plate.f_max_hz)
    pa = amps["plate"]
    pos_in_plate = np.cumsum(is_plate) - 1           # row of each plate collision in pa
    for k_imp, members in enumerate(imp_rows):
        on = (tau[members] - tau[members[0]]) / step
        n_grid = int(on[-1] + 10.0 * plate.tau_max_s / step) + 2
        out = np.zeros(n_grid)
        _K.render_modes(on, tc_s[members] / step, pa[pos_in_plate[members]],
                        plate.lam_per_s * step, out)
        imp_peak_pa[k_imp] = np.abs(out).max()
    t_fl = flight_times(t_col[imp_first]) if n_imp else np.zeros(0)
    if n_imp:
        ref_pa, ref_what = float(np.median(imp_peak_pa)), "median landing"
    else:
        ref_pa, ref_what = nz.plate_peak_pa_at_ref, "plate click at speed_ref"
    sens = nz.mic_sensitivity_v_per_pa
    ref_v = ref_pa * sens
    sigma_v = ref_v / 10.0 ** (snr_db / 20.0) if np.isfinite(snr_db) else 0.0
    bar.update()

    # ---------------------------------------------------------------- internal grid
    m_over = int(math.ceil(_INTERNAL_RATE_HZ / fs)) if nz.band_pass else 1
    fs_int = fs_true * m_over
    n_pre_out = int(math.ceil(pre_filter_s * fs))
    n_out_all = n_pre_out + n_samples
    n_int = n_out_all * m_over
    n_pre_int = n_pre_out * m_over
    t_int = (np.arange(n_int) - n_pre_int) / fs_int          # true time since first sample
    chain = _sos_chain(nz, fs_int, fs) if nz.band_pass else []
    phase0 = (2 * np.pi * frequency_hz * t_start_s) % (2 * np.pi)

    def to_output(x_v):
        for sos in chain:
            x_v = signal.sosfilt(sos, x_v)
        return np.ascontiguousarray(x_v[::m_over][n_pre_out:])

    def click_render(onset_true_s, sel_rows, kind_name, gain=1.0):
        out = np.zeros(n_int)
        m = mode_of[kind_name]
        if onset_true_s.size and np.any(sel_rows[0]):
            order = np.argsort(onset_true_s, kind="stable")
            _K.render_modes(onset_true_s[order] * fs_int + n_pre_int,
                            sel_rows[1][order] * fs_int, gain * sel_rows[0][order],
                            m.lam_per_s / fs_int, out)
        return out

    comps: dict[str, np.ndarray] = {}
    arr_true = tau + delay
    for k in ("plate", "bead"):
        s = sels[k]
        comps[f"{k}_clicks"] = to_output(sens * click_render(arr_true[s], (amps[k], tc_s[s]), k))
    echo_v = np.zeros(n_samples)
    if nz.echo:
        for k in ("plate", "bead"):
            s = sels[k]
            if not s.any() or not np.any(amps[k]):
                continue
            ons = np.concatenate([arr_true[s] + d * 1e-3 for d in nz.echo_delays_ms])
            a = np.concatenate([g * amps[k] for g in nz.echo_gains])
            tcs = np.tile(tc_s[s], len(nz.echo_gains))
            echo_v += to_output(sens * click_render(ons, (a, tcs), k))
    comps["echo"] = echo_v
    bar.update()

    hum = np.zeros(n_int)
    if nz.shaker_hum:
        for h, (x, ph) in enumerate(zip(nz.shaker_hum_x_landing, nz.shaker_hum_phases_rad), 1):
            hum += x * ref_pa * np.sin(h * phase0 + 2 * np.pi * h * frequency_hz * t_int + ph)
    comps["shaker_hum"] = to_output(sens * hum)
    del hum
    burst_rows, burst_waves = _bursts(nz, rng, t_true_len, fs_int, ref_pa)
    bursts_p = np.zeros(n_int)
    for row, w in zip(burst_rows, burst_waves):
        i0 = n_pre_int + int(round(row["start_true_s"] * fs_int))
        i1 = min(i0 + w.size, n_int)
        bursts_p[i0:i1] += w[:i1 - i0]
    comps["bursts"] = to_output(sens * bursts_p)
    del bursts_p
    mains = np.zeros(n_int)
    mains_phases = ()
    if nz.mains_hum:
        mains_phases = tuple(float(p) for p in rng.uniform(0, 2 * np.pi,
                                                           len(nz.mains_harmonics)))
        for h, x, ph in zip(nz.mains_harmonics, nz.mains_hum_x_landing, mains_phases):
            mains += x * ref_v * np.sin(2 * np.pi * h * nz.mains_frequency_hz * t_int + ph)
    comps["mains_hum"] = to_output(mains)
    del mains, t_int
    bar.update()

    # ---------------------------------------------------------------- recorder
    if sigma_v > 0:
        noise = rng.standard_normal(n_out_all)
        if nz.coloured_noise and nz.pink_fraction > 0:
            noise = (math.sqrt(1.0 - nz.pink_fraction) * noise
                     + math.sqrt(nz.pink_fraction) * _pink(n_out_all, fs_true, nz.pink_low_hz,
                                                           rng))
        if nz.band_pass:
            noise = signal.sosfilt(signal.butter(2, nz.mic_high_pass_hz, "highpass",
                                                 fs=fs_true, output="sos"), noise)
        noise = noise[n_pre_out:]
        noise *= sigma_v / np.sqrt(np.mean(noise * noise))
    else:
        noise = np.zeros(n_samples)
    comps["noise"] = noise
    dc = np.zeros(n_samples)
    if nz.dc_drift:
        dc = nz.dc_offset_x_landing * ref_v + nz.drift_rms_x_landing * ref_v * _drift(
            n_samples, fs_true, nz.drift_corner_hz, rng)
    comps["dc_drift"] = dc
    mic = np.zeros(n_samples)
    for name in ("plate_clicks", "bead_clicks", "echo", "shaker_hum", "bursts", "mains_hum",
                 "noise", "dc_drift"):
        mic += comps[name]
    peak_abs = float(np.abs(mic).max())
    if nz.clipping:
        full_scale = float(np.quantile(np.abs(mic), 1.0 - nz.clip_fraction))
        if not full_scale > 0:
            full_scale = peak_abs if peak_abs > 0 else 1.0
        clipped = float(np.mean(np.abs(mic) > full_scale))
        mic_c = np.clip(mic, -full_scale, full_scale)
    else:
        full_scale = _HEADROOM * peak_abs if peak_abs > 0 else 1.0
        clipped = 0.0
        mic_c = mic
    adc = nz.adc_bits if nz.quantisation else None
    vals, volts = _quantise(mic_c, full_scale, bits, adc)
    chans_vals, chans_v = [vals], [volts]
    lag = math.radians(nz.drive_lag_deg) if nz.drive_lag else 0.0
    drive_phase_ch = None
    if drive:
        tt = np.arange(n_samples) / fs_true
        d_v = _DRIVE_FRACTION * full_scale * np.sin(phase0 + lag + 2 * np.pi * frequency_hz * tt)
        dv_vals, dv_v = _quantise(d_v, full_scale, bits, adc)
        chans_vals.append(dv_vals)
        chans_v.append(dv_v)
        drive_phase_ch = float((phase0 + lag) % (2 * np.pi))
    file_vals = np.stack(chans_vals, axis=1)
    samples_v = np.stack(chans_v, axis=1)
    bar.update()

    # ---------------------------------------------------------------- files
    folder.mkdir(parents=True, exist_ok=True)
    trace_path = folder / trace_name
    origin = -0.5 * dur_rec if csv_layout in ("tektronix", "rigol") else 0.0
    if fmt == "wav":
        _write_wav(trace_path, file_vals, int(round(fs)), bits)
    else:
        _write_csv(trace_path, samples_v, fs, origin, csv_layout, bits, full_scale)
    bar.update()
    sha = hashlib.sha256(trace_path.read_bytes()).hexdigest()

    with np.errstate(divide="ignore"):
        snr_c = 20 * np.log10(peak_pa * sens / sigma_v) if sigma_v > 0 else np.full(n_c, np.inf)
        snr_i = (20 * np.log10(imp_peak_pa * sens / sigma_v) if sigma_v > 0
                 else np.full(n_imp, np.inf))
    kind_str = np.where(is_plate, "plate", "bead")
    bursts_df = pd.DataFrame({
        "start_s": [r["start_true_s"] * stretch for r in burst_rows],
        "duration_s": [r["duration_true_s"] * stretch for r in burst_rows],
        "kind": [r["kind"] for r in burst_rows],
        "peak_pa": [r["peak_pa"] for r in burst_rows],
        "peak_v": [r["peak_pa"] * sens for r in burst_rows]})
    truth = LabTraceTruth(
        folder=folder, trace_path=trace_path, fmt=fmt, bits=bits, csv_layout=csv_layout,
        sample_rate_hz=fs, n_samples=n_samples, channels=file_vals.shape[1], mic_channel=0,
        drive_channel=1 if drive else None, duration_s=dur_rec, file_time_origin_s=origin,
        t_start_s=t_start_s, frequency_hz=frequency_hz, amplitude_mm=amplitude_mm,
        beads=beads, bead_diameter_mm=bead_diameter_mm, drive_phase_rad=float(phase0),
        drive_channel_phase_rad=drive_phase_ch, clock_error_ppm=clock_ppm,
        acoustic_delay_s=delay, gap_s=gap_s, snr_db=snr_db, noise_rms_v=sigma_v,
        reference_peak_pa=ref_pa, reference_peak_v=ref_v, reference=ref_what,
        full_scale_v=full_scale, clipped_fraction=clipped, mic_sensitivity_v_per_pa=sens,
        t_collision_s=t_col, t_onset_s=t_on, kind=kind_str, pair=pair, v_rel_m_s=vv,
        peak_pa=peak_pa, peak_v=peak_pa * sens, snr_collision_db=snr_c,
        impact_index=impact_index, in_recording=in_rec, impact_t_s=t_col[imp_first],
        impact_onset_s=t_on[imp_first], impact_v_rel_m_s=vv[imp_first],
        impact_peak_pa=imp_peak_pa, impact_peak_v=imp_peak_pa * sens, impact_snr_db=snr_i,
        impact_collisions=np.array([m.size for m in imp_rows], dtype=np.int64), t_fl_s=t_fl,
        bursts=bursts_df, mains_phases_rad=mains_phases, nuisances=nz, samples_v=samples_v,
        components_v=comps if keep_components else None)
    _write_truth(truth, sha, material)
    microphone = {"sample_rate_hz": int(fs) if fs == int(fs) else fs, "channel": 0}
    if drive:
        microphone["drive_channel"] = 1
    if nz.band_pass:
        microphone["band_low_hz"] = nz.mic_high_pass_hz
        microphone["band_high_hz"] = nz.mic_low_pass_hz
    write_experiment(folder, beads=beads, bead_diameter_mm=bead_diameter_mm,
                     frequency_hz=frequency_hz, amplitude_mm=amplitude_mm, material=material,
                     microphone=microphone)
    bar.update()
    return truth


# --------------------------------------------------------------------------- file output
def _write_wav(path: Path, vals: np.ndarray, rate: int, bits) -> None:
    """PCM through the stdlib ``wave`` module; float through scipy.io.wavfile."""
    with atomic_path(path) as tmp:
        if bits == "float":
            from scipy.io import wavfile
            wavfile.write(tmp, rate, vals.astype(np.float32))
            return
        if bits == 8:
            raw = (vals + 128).astype(np.uint8).tobytes()          # WAV 8-bit is unsigned
        elif bits == 16:
            raw = vals.astype("<i2").tobytes()
        elif bits == 24:
            b4 = vals.astype("<i4").reshape(-1, 1).view(np.uint8).reshape(-1, 4)
            raw = np.ascontiguousarray(b4[:, :3]).tobytes()
        else:
            raw = vals.astype("<i4").tobytes()
        with wave.open(str(tmp), "wb") as w:
            w.setnchannels(vals.shape[1])
            w.setsampwidth(bits // 8)
            w.setframerate(rate)
            w.writeframes(raw)


def _volt_format(bits) -> str:
    digits = 9 if bits == "float" else int(math.ceil(int(bits) * math.log10(2))) + 2
    return f"%.{digits}e"


def _write_csv(path: Path, samples_v: np.ndarray, fs: float, origin: float, layout: str,
               bits, full_scale: float) -> None:
    """An oscilloscope export in one of :data:`CSV_LAYOUTS`."""
    import io
    n, ch = samples_v.shape
    vf = _volt_format(bits)
    t = origin + np.arange(n) / fs
    tf = "%.10e"
    buf = io.StringIO()
    if layout == "time_s":
        buf.write("time_s,volts" + (",drive_volts" if ch > 1 else "") + "\n")
        np.savetxt(buf, np.column_stack([t, samples_v]), fmt=[tf] + [vf] * ch, delimiter=",")
    elif layout == "t_V":
        buf.write("t (s),V" + (",V drive" if ch > 1 else "") + "\n")
        np.savetxt(buf, np.column_stack([t, samples_v]), fmt=[tf] + [vf] * ch, delimiter=",")
    elif layout == "tektronix":
        pre = [("Model", "MDO3024"), ("Firmware Version", "1.26"), ("", ""),
               ("Waveform Type", "ANALOG"), ("Point Format", "Y"),
               ("Horizontal Units", "s"), ("Horizontal Scale", f"{n / fs / 10:.6e}"),
               ("Horizontal Delay", "0.0E+00"), ("Sample Interval", f"{1 / fs:.6e}"),
               ("Record Length", f"{n}"), ("Gating", "0.0% to 100.0%"),
               ("Probe Attenuation", "1"), ("Vertical Units", "V"),
               ("Vertical Offset", "0.0E+00"), ("Vertical Scale", f"{full_scale / 5:.6e}"),
               ("Label", ""), ("", "")]
        for k, val in pre:
            buf.write(f"{k},{val}\n" if k else "\n")
        buf.write("TIME,CH1" + (",CH2" if ch > 1 else "") + "\n")
        np.savetxt(buf, np.column_stack([t, samples_v]), fmt=[tf] + [vf] * ch, delimiter=",")
    elif layout == "rigol":
        buf.write("X,CH1," + ("CH2," if ch > 1 else "") + "Start,Increment,\n")
        buf.write("Sequence,Volt," + ("Volt," if ch > 1 else "")
                  + f"{origin:.6e},{1 / fs:.6e}\n")
        np.savetxt(buf, np.column_stack([np.arange(n), samples_v]), fmt=["%d"] + [vf] * ch,
                   delimiter=",")
    elif layout == "semicolon":
        buf.write("Temps (s);Tension (V)" + (";Tension voie 2 (V)" if ch > 1 else "") + "\n")
        body = io.StringIO()
        np.savetxt(body, np.column_stack([t, samples_v]), fmt=[tf] + [vf] * ch, delimiter=";")
        buf.write(body.getvalue().replace(".", ","))
    elif layout == "no_time":
        buf.write("volts" + (",drive_volts" if ch > 1 else "") + "\n")
        np.savetxt(buf, samples_v, fmt=[vf] * ch, delimiter=",")
    else:  # validated by render_lab_trace
        raise ParameterError(f"csv_layout: expected one of {', '.join(CSV_LAYOUTS)}, got "
                             f"{layout!r}")
    with atomic_path(path) as tmp:
        tmp.write_text(buf.getvalue())


_COLUMNS = {
    "t_collision_s": "collision time (s, recording time base: seconds since the first sample)",
    "t_onset_s": "arrival of its sound at the microphone (s, recording time base)",
    "kind": "'plate' (bead-plate) or 'bead' (bead-bead)",
    "pair": "simulation's pair: 0 plate and bead 1, i beads i and i+1 (-1: not given)",
    "v_rel_m_s": "approach speed (m/s)",
    "peak_pa": "peak pressure of its own click at the microphone (Pa)",
    "peak_v": "the same at the recorder's input, before the band-pass (V)",
    "snr_db": "20 log10(peak_v / noise_rms_v) (dB; inf without noise)",
    "impact": "index of the block-plate impact it is grouped into (-1: none in the recording)",
    "in_recording": "its sound starts within the recording",
}


def _write_truth(tr: LabTraceTruth, sha: str, material) -> None:
    write_table(tr.to_frame(), tr.folder / "truth.csv",
                metadata={"format": _TRUTH_FORMAT, "version": _TRUTH_VERSION,
                          "columns": _COLUMNS})
    doc = {
        "format": _TRUTH_FORMAT, "version": _TRUTH_VERSION,
        "files": {"trace": tr.trace_path.name, "trace_sha256": sha, "collisions": "truth.csv"},
        "time_base": "seconds since the first sample (sample n at n / sample_rate_hz); "
                     "true seconds are these / (1 + clock_error_ppm 1e-6)",
        "recording": {"fmt": tr.fmt, "bits": tr.bits, "csv_layout": tr.csv_layout,
                      "sample_rate_hz": tr.sample_rate_hz, "n_samples": tr.n_samples,
                      "duration_s": tr.duration_s, "channels": tr.channels,
                      "mic_channel": tr.mic_channel, "drive_channel": tr.drive_channel,
                      "file_time_origin_s": tr.file_time_origin_s,
                      "full_scale_v": tr.full_scale_v, "clipped_fraction": tr.clipped_fraction},
        "column": {"beads": tr.beads, "bead_diameter_mm": tr.bead_diameter_mm,
                   "material": material},
        "drive": {"frequency_hz": tr.frequency_hz, "amplitude_mm": tr.amplitude_mm,
                  "t_start_s": tr.t_start_s, "phase_at_first_sample_rad": tr.drive_phase_rad,
                  "drive_channel_phase_at_first_sample_rad": tr.drive_channel_phase_rad},
        "acoustics": {"clock_error_ppm": tr.clock_error_ppm,
                      "acoustic_delay_s": tr.acoustic_delay_s,
                      "mic_sensitivity_v_per_pa": tr.mic_sensitivity_v_per_pa,
                      "snr_db": tr.snr_db, "noise_rms_v": tr.noise_rms_v,
                      "reference_peak_pa": tr.reference_peak_pa,
                      "reference_peak_v": tr.reference_peak_v, "reference": tr.reference,
                      "mains_phases_rad": list(tr.mains_phases_rad)},
        "impacts": {"gap_s": tr.gap_s, "t_s": tr.impact_t_s, "onset_s": tr.impact_onset_s,
                    "v_rel_m_s": tr.impact_v_rel_m_s, "peak_pa": tr.impact_peak_pa,
                    "peak_v": tr.impact_peak_v, "snr_db": tr.impact_snr_db,
                    "collisions": tr.impact_collisions},
        "t_fl_s": tr.t_fl_s,
        "bursts": {c: tr.bursts[c].tolist() for c in tr.bursts.columns},
        "nuisances": tr.nuisances.to_dict(),
        "collision_columns": _COLUMNS,
    }
    write_json(doc, tr.folder / "truth.json", digits=None)


def read_lab_truth(folder) -> LabTraceTruth:
    """Read back the truth of a rendered folder (``samples_v`` and ``components_v`` None).

    Raises
    ------
    InputError
        ``truth.json`` or ``truth.csv`` missing or not of this format (names the file).
    """
    import json
    folder = Path(folder)
    path = folder / "truth.json"
    if not path.is_file():
        raise InputError(f"{path}: missing; not a folder rendered by render_lab_trace")
    try:
        d = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None
    if d.get("format") != _TRUTH_FORMAT or d.get("version") != _TRUTH_VERSION:
        raise InputError(f"{path}: expected format {_TRUTH_FORMAT!r} version {_TRUTH_VERSION}, "
                         f"got {d.get('format')!r} version {d.get('version')!r}")
    df, _ = read_table(folder / "truth.csv")
    rec, drv, ac, imp = d["recording"], d["drive"], d["acoustics"], d["impacts"]

    def arr(x, dtype=float):
        return np.asarray([np.nan if v is None else v for v in x], dtype=dtype)

    inf_if_none = (lambda x: math.inf if x is None else x)
    return LabTraceTruth(
        folder=folder, trace_path=folder / d["files"]["trace"], fmt=rec["fmt"],
        bits=rec["bits"], csv_layout=rec["csv_layout"], sample_rate_hz=rec["sample_rate_hz"],
        n_samples=rec["n_samples"], channels=rec["channels"], mic_channel=rec["mic_channel"],
        drive_channel=rec["drive_channel"], duration_s=rec["duration_s"],
        file_time_origin_s=rec["file_time_origin_s"], t_start_s=drv["t_start_s"],
        frequency_hz=drv["frequency_hz"], amplitude_mm=drv["amplitude_mm"],
        beads=d["column"]["beads"], bead_diameter_mm=d["column"]["bead_diameter_mm"],
        drive_phase_rad=drv["phase_at_first_sample_rad"],
        drive_channel_phase_rad=drv["drive_channel_phase_at_first_sample_rad"],
        clock_error_ppm=ac["clock_error_ppm"], acoustic_delay_s=ac["acoustic_delay_s"],
        gap_s=imp["gap_s"], snr_db=inf_if_none(ac["snr_db"]), noise_rms_v=ac["noise_rms_v"],
        reference_peak_pa=ac["reference_peak_pa"], reference_peak_v=ac["reference_peak_v"],
        reference=ac["reference"], full_scale_v=rec["full_scale_v"],
        clipped_fraction=rec["clipped_fraction"],
        mic_sensitivity_v_per_pa=ac["mic_sensitivity_v_per_pa"],
        t_collision_s=df["t_collision_s"].to_numpy(float), t_onset_s=df["t_onset_s"].to_numpy(float),
        kind=df["kind"].to_numpy(str), pair=df["pair"].to_numpy(np.int64),
        v_rel_m_s=df["v_rel_m_s"].to_numpy(float), peak_pa=df["peak_pa"].to_numpy(float),
        peak_v=df["peak_v"].to_numpy(float), snr_collision_db=df["snr_db"].to_numpy(float),
        impact_index=df["impact"].to_numpy(np.int64), in_recording=df["in_recording"].to_numpy(bool),
        impact_t_s=arr(imp["t_s"]), impact_onset_s=arr(imp["onset_s"]),
        impact_v_rel_m_s=arr(imp["v_rel_m_s"]), impact_peak_pa=arr(imp["peak_pa"]),
        impact_peak_v=arr(imp["peak_v"]),
        impact_snr_db=np.array([inf_if_none(x) for x in imp["snr_db"]], dtype=float),
        impact_collisions=arr(imp["collisions"], np.int64), t_fl_s=arr(d["t_fl_s"]),
        bursts=pd.DataFrame(d["bursts"], columns=["start_s", "duration_s", "kind", "peak_pa",
                                                  "peak_v"]),
        mains_phases_rad=tuple(ac["mains_phases_rad"]),
        nuisances=LabNuisances.from_dict(d["nuisances"]))
