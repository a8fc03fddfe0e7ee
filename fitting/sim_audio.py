"""Coupling of the simulation to the acoustic forward model (sim -> acoustics).

:mod:`acoustics` never imports :mod:`sim`: its forward model
(:func:`acoustics.synthesize_trace`) takes a run's collisions as plain arrays.
This module runs the event-driven simulation and hands its collision log over,
windowed to the recorded interval, together with the simulation's own plate
impacts and flight times (grouped by :func:`common.impacts.group_impacts`, the
rule the analyser uses), so that a rendered trace can be checked against the
simulation's ``T_fl``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from beadcol.acoustics.synthetic import CollisionLog
from beadcol.common.errors import ParameterError, check_finite


@dataclass(frozen=True)
class SimulatedRun:
    """A simulated run, windowed to the recording.

    Attributes
    ----------
    log : CollisionLog
        Collisions in ``[t_start_s, t_start_s + duration_s)`` (sim time base: plate at
        ``z_p = A sin(2 pi f t)``, drive phase 0); ``landing_times_s`` the sim's impact
        times in the window.
    t_start_s, duration_s : float
        The recorded window (s, sim time).
    impact_times_s : ndarray, shape (K,)
        The simulation's impacts (first collision of each group) in the window (s).
    flight_times_s : ndarray, shape (K-1,)
        ``T_fl`` between them (s).
    gamma : float
    result : sim.SimResult
        The full result (collisions from t = 0).
    """

    log: CollisionLog
    t_start_s: float
    duration_s: float
    impact_times_s: np.ndarray
    flight_times_s: np.ndarray
    gamma: float
    result: object


def simulate_collisions(gamma: float, *, frequency_hz: float = 25.0, duration_s: float = 8.0,
                        beads: int = 10, eps: float = 0.6, eps_plate: float = 1.0,
                        diameter_m: float = 3e-3, transient_periods: int = 20,
                        seed: int = 1) -> SimulatedRun:
    """Simulate a column and return its collision log over a recording window.

    The window starts after ``transient_periods`` drive periods and lasts
    ``duration_s``; the simulation runs 2 periods past its end so that the last
    impact's chatter is complete.

    Parameters
    ----------
    gamma : float
        Normalised acceleration ``A omega**2 / g``.
    frequency_hz, duration_s : float
        Drive frequency (Hz) and recorded duration (s).
    beads, eps, eps_plate, diameter_m
        The column (aluminium: ``eps ~ 0.6``).
    transient_periods : int
        Periods simulated before the window (left out).
    seed : int

    Returns
    -------
    SimulatedRun
    """
    from beadcol.sim import Observables, SimParams, simulate
    f = check_finite("frequency_hz", frequency_hz, lo=0, lo_open=True, unit="Hz")
    dur = check_finite("duration_s", duration_s, lo=0, lo_open=True, unit="s")
    if not isinstance(transient_periods, (int, np.integer)) or transient_periods < 0:
        raise ParameterError(f"transient_periods: expected an integer >= 0, got "
                             f"{transient_periods!r}")
    p = SimParams.from_gamma(gamma, frequency_hz=f, beads=beads, eps=eps, eps_plate=eps_plate,
                             diameter_m=diameter_m)
    t0 = transient_periods / f
    periods = int(math.ceil(dur * f)) + 2
    r = simulate(p, periods=transient_periods + periods, transient_periods=transient_periods,
                 seed=seed, observables=Observables(collisions=True, flight_times=True))
    return recording_window(r, t0, dur)


def recording_window(result, t_start_s: float, duration_s: float) -> SimulatedRun:
    """The collision log and the plate impacts of a simulation's run over the window
    ``[t_start_s, t_start_s + duration_s)`` (the result's ``collisions`` and ``impacts``
    observables on)."""
    p = result.params
    t0, dur = float(t_start_s), float(duration_s)
    c = result.collisions
    t = c["t_s"].to_numpy()
    keep = (t >= t0) & (t < t0 + dur)
    imp = result.impacts
    ti = imp.loc[imp["impact"].to_numpy(), "t_s"].to_numpy()
    ti = ti[(ti >= t0) & (ti < t0 + dur)]
    log = CollisionLog(t_s=t[keep], pair=c["pair"].to_numpy().astype(np.int64)[keep],
                       v_rel_m_s=c["v_rel_m_s"].to_numpy()[keep], frequency_hz=p.frequency_hz,
                       amplitude_mm=p.amplitude_m * 1e3, landing_times_s=ti)
    return SimulatedRun(log=log, t_start_s=t0, duration_s=dur, impact_times_s=ti,
                        flight_times_s=np.diff(ti), gamma=p.gamma, result=result)


DEMO_SIM = dict(gamma=4.1, frequency_hz=25.0, duration_s=8.0, beads=10, eps=0.6, eps_plate=1.0,
                diameter_m=3e-3, transient_periods=20, sim_seed=1, snr_db=20.0, seed=20261214)
"""The shipped demo ``data/demo/aluminium_mic``: an aluminium column (N = 10, eps = 0.6)
at f = 25 Hz, Gamma = 4.1 (period 2), simulated, 8 s recorded after 20 periods."""


def make_simulated_demo_run(folder, **overrides):
    """Simulate the demo column and write its run folder (see :data:`DEMO_SIM`).

    The event-driven simulation's collision log (after the transient) is rendered by
    :func:`acoustics.synthetic.make_demo_run` (drive phase 0: the simulation's plate
    is ``A sin(2 pi f t)``).  Returns ``(SyntheticTrace, SimulatedRun)``.
    """
    from beadcol.acoustics.synthetic import make_demo_run
    p = dict(DEMO_SIM)
    unknown = set(overrides) - set(p)
    if unknown:
        raise ParameterError(f"make_simulated_demo_run: unknown keys {sorted(unknown)}; "
                             f"expected some of {sorted(p)}")
    p.update(overrides)
    run = simulate_collisions(p["gamma"], frequency_hz=p["frequency_hz"],
                              duration_s=p["duration_s"], beads=p["beads"], eps=p["eps"],
                              eps_plate=p["eps_plate"], diameter_m=p["diameter_m"],
                              transient_periods=p["transient_periods"], seed=p["sim_seed"])
    tr = make_demo_run(folder, log=run.log, t_start_s=run.t_start_s, duration_s=p["duration_s"],
                       snr_db=p["snr_db"], seed=p["seed"], n_beads=p["beads"],
                       drive_phase_rad=0.0)
    tr.params["demo"].update(sim={k: p[k] for k in ("eps", "eps_plate", "diameter_m",
                                                    "transient_periods", "sim_seed")})
    return tr, run


#: The forward models a simulated run's collisions can be rendered by
#: (:func:`render_trace`): :mod:`beadcol.acoustics.synthetic` and the independent
#: :mod:`beadcol.acoustics.synthetic_lab`.
AUDIO_RENDERERS = ("synthetic", "synthetic_lab")


def first_model_nuisances(case: str):
    """The first forward model's nuisances for ``case``: ``'clean'`` (its hum, offset and
    noise only) or ``'all'`` (as ``beadcol bench audio``'s ``all`` without clipping and
    16-bit codes: mains at 3x the median impact peak and its odd harmonics, a drift of 2x,
    one echo 12 ms later at 0.4, two background bursts a second)."""
    from beadcol.acoustics.synthetic import Nuisances
    if case == "clean":
        return Nuisances()
    if case == "all":
        return Nuisances(mains_rel=3.0, drift_rel=2.0, echo_delay_s=12e-3, echo_gain=0.4,
                         bursts_per_s=2.0)
    raise ParameterError(f"case: expected 'clean' or 'all', got {case!r}")


def render_trace(folder, run: SimulatedRun, renderer: str, *, beads: int, diameter_m: float,
                 snr_db: float, case: str, rng: np.random.Generator,
                 material: str = "synthetic") -> dict:
    """Render a simulated run's collisions as a microphone recording in a run folder.

    Parameters
    ----------
    folder : path
        The run folder to write (``experiment.toml``, ``mic.wav`` and the forward model's
        truth files).
    run : SimulatedRun
        From :func:`simulate_collisions` (sim time base: drive phase 0).
    renderer : {'synthetic', 'synthetic_lab'}
        ``'synthetic'``: :func:`beadcol.acoustics.synthesize_trace` (8-bit scope codes, a
        drive channel) with :func:`first_model_nuisances`; ``'synthetic_lab'``:
        :func:`beadcol.acoustics.synthetic_lab.render_lab_trace` (16-bit sound card, no
        drive channel) with :func:`beadcol.acoustics.synthetic_lab.lab_case`.
    beads, diameter_m : int, float
        Written to ``experiment.toml``.
    snr_db : float
    case : {'clean', 'all'}
        The forward model's nuisances.
    rng : numpy.random.Generator

    Returns
    -------
    dict
        ``t_fl_mean_periods``, ``t_fl_std_periods``: the simulation's own flights in the
        window (its impacts grouped by the analyser's rule), in drive periods.
    """
    from pathlib import Path
    log, f = run.log, run.log.frequency_hz
    folder = Path(folder)
    if renderer == "synthetic":
        from beadcol.acoustics.synthetic import synthesize_trace, with_nuisances
        tr = synthesize_trace(log.t_s, log.pair, log.v_rel_m_s, frequency_hz=f,
                              amplitude_mm=log.amplitude_mm, snr_db=snr_db,
                              t_start_s=run.t_start_s, duration_s=run.duration_s,
                              drive_phase_rad=0.0, rng=rng)
        tr = with_nuisances(tr, first_model_nuisances(case), rng=rng)
        tr.write_run(folder, beads=beads, bead_diameter_mm=diameter_m * 1e3, material=material)
    elif renderer == "synthetic_lab":
        from beadcol.acoustics.synthetic_lab import lab_case, render_lab_trace
        render_lab_trace(folder, log.t_s, np.where(log.pair == 0, "plate", "bead"),
                         log.v_rel_m_s, beads=beads, bead_diameter_mm=diameter_m * 1e3,
                         frequency_hz=f, amplitude_mm=log.amplitude_mm,
                         duration_s=run.duration_s, t_start_s=run.t_start_s, snr_db=snr_db,
                         nuisances=lab_case(case), rng=rng, material=material)
    else:
        raise ParameterError(f"renderer: expected one of {AUDIO_RENDERERS}, got {renderer!r}")
    x = np.asarray(run.flight_times_s, float) * f
    return {"t_fl_mean_periods": float(x.mean()) if x.size else float("nan"),
            "t_fl_std_periods": float(x.std()) if x.size else float("nan")}
