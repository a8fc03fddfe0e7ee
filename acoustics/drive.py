"""Stage 5, the drive: its phase, and the run's stated drive checked against the trace.

*Phase.*  From a drive-reference channel: a sinusoid (plus offset) fitted to each
second of the channel at its own frequency -- the channel's spectral peak, refined
by a parabola through the Hann-windowed spectrum's three top bins -- and the
unwrapped phases fitted by a line.  Without a channel, from the impacts alone given
f and Gamma: the phase for which a completely inelastic block (take-off where
``sin(phase) = 1/Gamma``) best predicts each landing from the previous one.
Phases are ``2 pi f t + phi0`` with the plate at ``A sin(phase)``.

*Checks* (:func:`check_drive`), each an :class:`~beadcol.common.errors.InputError`
naming ``experiment.toml``'s field:

* a drive channel whose frequency differs from ``drive.frequency_hz`` by more than 1 %;
* impacts that do not recur with the stated frequency: the Rayleigh statistic
  ``Z = K |mean exp(2 pi i f t_k)|**2`` of the K impact times, maximised over
  ``f (1 +- 0.2 %)``, below 3 -- landings lock to the drive in every periodic state
  and in the chaotic ones (Z of hundreds for a few hundred impacts), while at a
  wrong frequency the phases wind round (Z of order 1) -- when a frequency between
  0.5 Hz and 4 / median(T_fl) does show them locked (Z above 25 and 10x the stated
  frequency's); the message names it;
* a Gamma below 1 (the block never leaves the plate) while the trace has impacts;
* flights longer than any the stated drive allows: a block leaving the plate at most
  at the plate's top speed ``A omega`` and landing at worst ``2 A`` lower flies at
  most ``(Gamma + sqrt(Gamma**2 + 4 Gamma)) / omega``.  The flights' 10 % quantile is
  compared (a missed landing lengthens flights, never shortens them): beyond 2.2x the
  bound it is an error, beyond 1.1x a warning -- missed faint landings can do that.

A stated frequency of half the true one cannot be told from a period-2 state by the
impacts alone (both make the impacts recur with period 2/f): the drive channel
catches that, the checks without one do not.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from beadcol.acoustics._kernels import kernels
from beadcol.common.errors import InputError, ParameterError
from beadcol.common.runfolder import G_M_S2

__all__ = ["DriveFit", "fit_drive_channel", "check_drive", "fit_inelastic_phase", "fit_line",
           "rayleigh_z"]


@dataclass(frozen=True)
class DriveFit:
    """A drive-reference channel's sinusoid (:func:`fit_drive_channel`).

    Attributes
    ----------
    frequency_hz : float
    phase_rad : float
        Phase at the first sample, in [0, 2 pi): ``d(t) ~ R sin(2 pi f t + phase)``.
    amplitude : float
        ``R`` (trace unit).
    """

    frequency_hz: float
    phase_rad: float
    amplitude: float

    def phase_at(self, t_s: np.ndarray) -> np.ndarray:
        """Drive phase (rad, in [0, 2 pi)) at the times ``t_s`` (s from the first sample)."""
        return (2 * np.pi * self.frequency_hz * np.asarray(t_s) + self.phase_rad) % (2 * np.pi)


def fit_drive_channel(d: np.ndarray, sample_rate_hz: float) -> DriveFit:
    """Fit the drive reference ``d(t) = R sin(2 pi f t + phi) + c`` (module docstring).

    Parameters
    ----------
    d : ndarray, shape (n,)
        The drive channel.
    sample_rate_hz : float
    """
    fs = float(sample_rate_hz)
    d = np.asarray(d, dtype=np.float64)
    q = max(1, int(fs // 2000))  # the drive is far below 1 kHz: every q-th sample
    v = d[::q] - d[::q].mean()
    fsq = fs / q
    if v.size < 16 or not np.any(v):
        raise InputError("drive channel: no signal (constant or too short)")
    win = np.hanning(v.size)
    spec = np.abs(np.fft.rfft(v * win))
    spec[0] = 0.0
    k = int(np.argmax(spec[1:-1])) + 1
    a, b, c = np.log(spec[k - 1: k + 2] + 1e-300)
    frac = 0.5 * (a - c) / (a - 2 * b + c) if (a - 2 * b + c) < 0 else 0.0
    f = (k + frac) * fsq / v.size
    if f <= 0:
        raise InputError("drive channel: no sinusoid found")
    w = 2 * np.pi * f
    nb = max(int(fsq), int(2 * fsq / f))  # blocks of 1 s (2 cycles at least)
    tm, ph, amp = [], [], []
    for a0 in range(0, v.size, nb):
        seg = v[a0: a0 + nb]
        if seg.size < fsq / f:
            continue
        t = (a0 + np.arange(seg.size)) / fsq
        m = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones(seg.size)])
        coef, *_ = np.linalg.lstsq(m, seg, rcond=None)
        tm.append(t.mean())
        ph.append(math.atan2(coef[1], coef[0]))
        amp.append(math.hypot(coef[0], coef[1]))
    ph = np.unwrap(np.asarray(ph))
    slope, phi0 = (np.polyfit(tm, ph, 1) if len(tm) >= 2 else (0.0, ph[0]))
    return DriveFit(frequency_hz=float(f + slope / (2 * np.pi)),
                    phase_rad=float(phi0 % (2 * np.pi)), amplitude=float(np.median(amp)))


def rayleigh_z(t_s: np.ndarray, frequency_hz: np.ndarray) -> np.ndarray:
    """``Z = K |mean_k exp(2 pi i f t_k)|**2`` for each frequency (K impact times)."""
    t = np.asarray(t_s, dtype=float)
    f = np.atleast_1d(np.asarray(frequency_hz, dtype=float))
    if t.size == 0:
        return np.zeros(f.size)
    out = np.empty(f.size)
    for i in range(0, f.size, 256):
        e = np.exp(2j * np.pi * np.outer(f[i:i + 256], t - t[0]))
        out[i:i + 256] = np.abs(e.sum(axis=1)) ** 2 / t.size
    return out


def check_drive(impact_times_s: np.ndarray, *, frequency_hz: float, gamma: float | None,
                experiment: str | Path = "experiment.toml", drive: DriveFit | None = None
                ) -> list[str]:
    """Raise :class:`InputError` when the stated drive contradicts the trace (module
    docstring); return the warnings of the doubtful cases.  ``experiment`` names the
    file in the messages."""
    t = np.asarray(impact_times_s, dtype=float)
    where = str(experiment)
    if drive is not None and abs(drive.frequency_hz / frequency_hz - 1) > 0.01:
        raise InputError(f"{where}: drive.frequency_hz = {frequency_hz:g}, but the drive channel "
                         f"runs at {drive.frequency_hz:.4g} Hz (Hz expected, not rad/s?)")
    if t.size >= 8:
        z0 = float(rayleigh_z(t, frequency_hz * (1 + np.linspace(-2e-3, 2e-3, 21))).max())
        if z0 < 3.0:
            tfl = np.diff(t)
            hi = 4.0 / max(float(np.median(tfl)), 1e-6)
            span = max(t[-1] - t[0], 1e-6)
            grid = np.arange(0.5, hi, 0.1 / span)
            z = rayleigh_z(t, grid)
            j = int(np.argmax(z))
            if z[j] > 25.0 and z[j] > 10 * z0:
                raise InputError(
                    f"{where}: drive.frequency_hz = {frequency_hz:g}, but the {t.size} impacts do "
                    f"not recur at that frequency (Rayleigh Z {z0:.1f}); they lock to "
                    f"{grid[j]:.4g} Hz (Z {z[j]:.0f}): the drive frequency or a multiple of it "
                    "(Hz expected, not rad/s)")
    if gamma is None or t.size < 2:
        return []
    if gamma <= 1.0:
        raise InputError(f"{where}: drive.amplitude_mm and drive.frequency_hz give Gamma = "
                         f"{gamma:.4g} <= 1, where the block never leaves the plate, yet the trace "
                         f"has {t.size} impacts (amplitude in mm expected, not m?)")
    w = 2 * np.pi * frequency_hz
    longest = (gamma + math.sqrt(gamma * gamma + 4 * gamma)) / w
    tfl = np.diff(t)
    short = float(np.quantile(tfl, 0.1))  # (a missed landing merges two flights)
    msg = (f"{where}: drive.amplitude_mm and drive.frequency_hz give Gamma = {gamma:.4g}, which "
           f"allows flights of at most {longest * 1e3:.3g} ms, but the trace's shorter flights "
           f"(10 % quantile) last {short * 1e3:.4g} ms")
    if short > 2.2 * longest + 1e-3:  # not even every other landing missed explains it
        raise InputError(msg + " (amplitude in mm and frequency in Hz expected)")
    if short > 1.1 * longest + 1e-3:
        return [msg + ": landings missed, or the stated drive is off"]
    return []


class _LandingDelay:
    """Time from a landing to the next, ``delay(phase)``, for a completely inelastic block
    landing at drive phase ``phase`` (plate at ``A sin(phase)``).

    It depends on the landing's phase alone: landed where ``sin(phase) <= 1/Gamma`` the
    block rests until the take-off phase ``asin(1/Gamma)`` and then always flies the same
    flight; landed where the plate pulls away faster than g it takes off at once, on a
    flight that depends on that phase.  The flights of that interval are computed once on
    ``nodes`` phases by the landing kernel (``_kernels._inelastic_next``) and interpolated
    linearly; phases in a cell where the interpolation is not good to 1 us (by the
    second differences: near a flight that grazes the plate and jumps a cycle) are
    computed by the kernel itself.  Agrees with the kernel to 1 us (tested).
    """

    def __init__(self, omega: float, gamma: float, kern, *, nodes: int = 256):
        self.omega, self.gamma, self.kern = float(omega), float(gamma), kern
        self.off = math.asin(1.0 / gamma)
        # the interval's last node just inside it (at its end the block rests)
        self.nodes = np.linspace(self.off, math.pi - self.off, nodes)
        self.nodes[-1] = np.nextafter(self.nodes[-1], 0.0) - 1e-12
        self.flight = self._exact(self.nodes)
        self.rest_flight = float(self.flight[0])
        d2 = np.abs(np.diff(self.flight, 2)) / 8.0  # linear interpolation error of a cell
        err = np.full(nodes - 1, np.inf)
        err[1:] = d2
        err[:-1] = np.maximum(err[:-1], d2)
        self.bad_cell = err > 1e-6

    def _exact(self, phase: np.ndarray) -> np.ndarray:
        out = np.empty((phase.size, 1))
        self.kern.inelastic_next(np.zeros(1), self.omega, self.gamma, G_M_S2,
                                 np.ascontiguousarray(phase, dtype=np.float64), out)
        return out[:, 0]

    def __call__(self, phase: np.ndarray) -> np.ndarray:
        """Delay (s) to the next landing after a landing at ``phase`` (rad, any shape)."""
        ph = np.mod(np.asarray(phase, dtype=np.float64), 2 * np.pi)
        out = np.empty(ph.shape)
        rest = np.sin(ph) <= 1.0 / self.gamma
        out[rest] = np.mod(self.off - ph[rest], 2 * np.pi) / self.omega + self.rest_flight
        go = ~rest
        p = ph[go]
        cell = np.clip(np.searchsorted(self.nodes, p) - 1, 0, self.nodes.size - 2)
        v = np.interp(p, self.nodes, self.flight)
        bad = self.bad_cell[cell] | (p > self.nodes[-1])
        if bad.any():
            v[bad] = self._exact(p[bad])
        out[go] = v
        return out


def fit_line(t: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Least-squares line ``y = intercept + slope t`` through points (a clock's drift off
    the drive: impacts' deviations from their due instants over time).

    Returns ``(slope, intercept)``, as ``numpy.polyfit(t, y, 1)`` (to rounding), from the
    centred sums: a few array passes in place of a least-squares solver.  ``t`` must
    hold two distinct values or more.
    """
    t, y = np.asarray(t, float), np.asarray(y, float)
    tm, ym = t.mean(), y.mean()
    dt = t - tm
    slope = float(dt @ (y - ym) / (dt @ dt))
    return slope, float(ym - slope * tm)


def fit_inelastic_phase(impact_times_s: np.ndarray, frequency_hz: float, gamma: float,
                        *, engine: str = "auto") -> tuple[float, float]:
    """Drive phase at t = 0 from the impacts alone, by the completely inelastic block.

    Returns ``(phi0_rad, rms_s)``: the phase offset minimising the RMS error of each
    landing predicted from the previous one over the first 40 flights (a grid of 72
    phases refined twice by grids 20x finer), and that RMS (s).  A landing's successor depends on its drive
    phase alone (:class:`_LandingDelay`, from the kernel ``_kernels._inelastic_next``),
    so the grids cost one table; the RMS at the phase found is computed by the kernel
    directly.  Meaningful for a condensed block (low restitution); the RMS tells how
    well the model fits.
    """
    t = np.asarray(impact_times_s, float)[:41]  # (40 flights)
    if t.size < 3:
        raise ParameterError("impact_times_s: need at least 3 impacts to fit the drive phase")
    if not gamma > 1:
        raise ParameterError(f"gamma: the inelastic phase fit needs Gamma > 1, got {gamma:.4g}")
    w = 2 * np.pi * frequency_hz
    k = kernels(engine)
    delay = _LandingDelay(w, float(gamma), k)
    t0, t1 = t[:-1], t[1:]

    def cost(phi):
        d = delay(w * t0[None, :] + np.asarray(phi, dtype=np.float64)[:, None])
        return np.sqrt(np.mean((t0[None, :] + d - t1[None, :]) ** 2, axis=1))
    step = 2 * np.pi / 72
    grid = np.arange(72) * step
    for _ in range(3):
        c = cost(grid)
        b = grid[int(np.argmin(c))]
        grid = b + np.linspace(-step, step, 41)
        step /= 20
    phi = float(b)
    nxt = np.empty((1, t0.size))
    k.inelastic_next(np.ascontiguousarray(t0), w, float(gamma), G_M_S2, np.array([phi]), nxt)
    return float(phi % (2 * np.pi)), float(np.sqrt(np.mean((nxt[0] - t1) ** 2)))
