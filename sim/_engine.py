"""The Python side of the simulation: allocation, the batch loop, results.

:func:`simulate` validates, draws the initial state, allocates every array, and calls the
kernel :func:`sim._kernels.run_batch` in batches; between batches it flushes output
buffers, updates the progress bar, optionally checks invariants, and handles Ctrl-C (the
run stops cleanly and returns what it has, flagged ``interrupted``).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from beadcol.common.errors import ParameterError, check_finite
from beadcol.sim import _kernels as K
from beadcol.sim.observables import Observables
from beadcol.sim.params import SimParams
from beadcol.sim.result import SimResult

BATCH_EVENTS = 2_000_000
BATCH_WALL_S = 0.2
"""Target wall time of one kernel call (s): Ctrl-C and the progress bar act between calls."""
FIRST_BATCH_EVENTS = 20_000
BATCH_BINARY = 4_000_000
_BUF = 65536


class InvariantError(RuntimeError):
    """The simulation state broke an invariant (a bug: please report with the parameters)."""


@dataclass
class _Buffers:
    coll: np.ndarray
    imp: np.ndarray
    dts: np.ndarray
    frames: np.ndarray
    cm: np.ndarray


def initial_state(params: SimParams, rng: np.random.Generator, *, gap_m: float = 1e-3,
                  v_max_m_s: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """The paper's initial state: equidistant gaps, uniform random velocities.

    Bead k (from 0) starts at reduced height (k + 1) * gap_m above the plate's mean
    surface (so the plate and every pair of neighbours are gap_m apart); velocities are
    uniform in [-v_max_m_s, v_max_m_s].  Returns reduced heights and velocities.
    """
    n = params.beads
    z = (np.arange(n) + 1.0) * gap_m + params.amplitude_m
    v = rng.uniform(-v_max_m_s, v_max_m_s, n)
    return z, v


def simulate(params: SimParams | None = None, *, periods: float = 2000.0,
             transient_periods: float | None = None, seed: int | None = 0,
             observables: Observables | None = None,
             initial: tuple[np.ndarray, np.ndarray] | None = None,
             progress: bool = False, check_invariants: bool = False,
             batch_events: int = BATCH_EVENTS, max_events: int | None = None,
             _generic_binary: bool = False) -> SimResult:
    """Run the event-driven column and return its observables.

    Parameters
    ----------
    params : SimParams
        Physical and numerical parameters (default: the paper's Fig. 3(a) column).
    periods : float
        Length of the run in drive periods, 1/f each (also when the plate is at rest,
        A = 0).
    transient_periods : float or None
        Averaging starts after this many periods.  ``None``: one fifth of the run (the
        paper averages from 10 tau_D to 50 tau_D, i.e. from 1/5 of its runs); the result
        reports tau_D so the choice can be checked (``SimResult.steady``).
    seed : int or None
        Seed of the initial velocities (numpy default_rng); a run is reproducible from
        its parameters and seed.
    observables : Observables
        The opt-in observables.
    initial : (z_m, v_m_s) or None
        Initial diameter-dependent bead-centre heights z* above the plate's mean surface
        (m, shape (N,)) and velocities (m/s); ``None``: :func:`initial_state`.
    progress : bool
        Show a tqdm progress bar over simulated time.
    check_invariants : bool
        After every batch check order, positions above the plate and finiteness, and that
        time has advanced within the last max(batch_events, 20000, 30 N) events (a stall);
        raise :class:`InvariantError` on a violation.  (A collision wave through a long
        column of touching, unbonded beads is thousands of events at one instant: 12150
        for N = 664 in a stress run, so "time advanced over every batch" would flag a
        correct run when batches are short.)
    batch_events : int
        Most events per kernel call.  Calls are sized to last about ``BATCH_WALL_S`` (from
        the event rate measured so far), so that Ctrl-C stops a run within a fraction of a
        second whatever its cost per event; where a run splits into calls does not change
        its result (the kernel resumes from its state arrays).
    max_events : int or None
        Stop after this many events (the result is then flagged ``truncated``).
    _generic_binary : bool
        Tests only: resolve two lone beads meeting by the generic cascade code instead of
        its written-out special case (the results must be identical).

    Returns
    -------
    SimResult
    """
    params = params if params is not None else SimParams()
    obs = observables if observables is not None else Observables()
    periods = check_finite("periods", periods, lo=0, lo_open=True)
    unit_s = params.period_s  # periods of the drive frequency, also with the plate at rest
    t_end = periods * unit_s
    if transient_periods is None:
        transient_periods = periods / 5.0
    transient_periods = check_finite("transient_periods", transient_periods, lo=0, hi=periods)
    t_avg = transient_periods * unit_s
    n = params.beads
    rng = np.random.default_rng(seed)
    d = params.diameter_m
    if initial is None:
        z, v = initial_state(params, rng)
    else:
        zs, v = (np.asarray(a, dtype=float).copy() for a in initial)
        if zs.shape != (n,) or v.shape != (n,):
            raise ParameterError(f"initial: expected two arrays of shape ({n},), got "
                                 f"{zs.shape} and {v.shape}")
        if not (np.all(np.isfinite(zs)) and np.all(np.isfinite(v))):
            raise ParameterError("initial: heights and velocities must be finite")
        z = zs - (np.arange(n) + 0.5) * d
        if np.any(np.diff(z) < -1e-12 * max(d, 1e-3)):
            raise ParameterError("initial: beads overlap (z*_{i+1} - z*_i < d somewhere)")
        if z[0] < -1e-12 * max(d, 1e-3):  # plate at t=0 is at 0
            raise ParameterError("initial: the lowest bead starts below the plate surface")
        z = np.maximum.accumulate(np.maximum(z, 0.0))

    prm = np.zeros(K.N_PRM)
    prm[K.P_A] = params.amplitude_m
    prm[K.P_W] = params.omega_rad_s
    prm[K.P_G] = params.g_m_s2
    prm[K.P_EPS] = params.eps
    prm[K.P_EPSP] = params.eps_plate
    prm[K.P_VC] = params.v_cut
    scale = max(params.amplitude_m, d)
    prm[K.P_TOLZ] = params.root_tol * scale
    prm[K.P_TOLT] = params.root_tol * unit_s
    prm[K.P_GAMMA] = params.gamma
    # a body landing in the last 1e-4 period of the take-off window rests instead of leaving:
    # leaving there it would separate by only ~A (2 pi 1e-4)^3 before falling back (below
    # the resolution of double precision), and come back within ~1e-4 period
    prm[K.P_MARGIN] = 1e-4 * unit_s
    prm[K.P_TAVG] = t_avg
    prm[K.P_TEND] = t_end
    prm[K.P_D] = d
    nbins = obs.profile_bins
    aw = params.plate_speed_m_s
    zmax = obs.profile_z_max_m or (n * d + 4 * aw * aw / params.g_m_s2 + 2 * params.amplitude_m)
    prm[K.P_ZMIN] = -params.amplitude_m
    prm[K.P_DZ] = (zmax + params.amplitude_m) / nbins if nbins else 1.0
    if obs.sampling:
        prm[K.P_SDT] = unit_s / obs.sample_per_period
    if obs.frame_rate_hz is not None:
        prm[K.P_FDT] = 1.0 / obs.frame_rate_hz
    opt = np.zeros(K.N_OPT, dtype=np.int64)
    opt[K.O_METHOD] = 0 if params.method == "lrv" else 1
    opt[K.O_NBINS] = nbins
    opt[K.O_REC_COLL] = int(obs.collisions)
    opt[K.O_REC_IMP] = int(obs.flight_times)
    opt[K.O_REC_DT] = int(obs.event_intervals)
    opt[K.O_TRAJ_EV] = int(obs.trajectory_events)
    opt[K.O_REC_CM] = int(obs.cm_samples)
    # binary collisions allowed in one cascade before it is ended inelastically (see
    # sim._kernels.resolve); cascades of N=10 columns need at most a few thousand
    opt[K.O_LRV_CAP] = max(10_000, 20 * n)
    opt[K.O_GENERIC] = int(_generic_binary)
    # one call's work in binary collisions (~BATCH_WALL_S at ~50 ns each): the cost of an
    # event changes by orders of magnitude when the column condenses into long cascades
    opt[K.O_MAX_BINARY] = BATCH_BINARY

    tr = np.zeros(n)
    zr = z.copy()
    vr = v.copy()
    ti = np.zeros(n)
    bond = np.zeros(n + 1, dtype=np.int8)
    leaf_base = 1 << max(1, math.ceil(math.log2(n + 1)))
    tree_t = np.full(2 * leaf_base, np.inf)  # event queue: times of the tree's nodes
    lazy = np.zeros(leaf_base, dtype=np.int8)
    tree = np.zeros(2 * leaf_base, dtype=np.int64)
    ist = np.zeros(K.N_IST, dtype=np.int64)
    acc = np.zeros(K.N_ACC)
    clock = np.zeros(K.N_CLOCK)
    clock[K.C_NEXT_S] = 0.0
    clock[K.C_NEXT_F] = obs.trajectory_start_s
    clock[K.C_LAST_EV] = 0.0
    ubuf = np.zeros(n + 1)
    dvbuf = np.zeros(n + 2)
    ibuf = np.zeros(2 * (n + 2), dtype=np.int64)
    qv = np.zeros(2 * leaf_base)  # LRV's tournament tree over the contacts of a cascade
    qi = np.zeros(2 * leaf_base, dtype=np.int64)
    need_frames = obs.frame_rate_hz is not None or obs.trajectory_events
    bufs = _Buffers(
        coll=np.zeros((_BUF + opt[K.O_LRV_CAP] + 1 if obs.collisions else 1, 3)),
        imp=np.zeros((_BUF if obs.flight_times else 1, 2)),
        dts=np.zeros(_BUF if obs.event_intervals else 1),
        frames=np.zeros((max(1, _BUF // max(1, n)) if need_frames else 1, n + 2)),
        cm=np.zeros(_BUF if obs.cm_samples else 1),
    )
    prof_n = np.zeros(max(nbins, 1))
    prof_v2 = np.zeros(max(nbins, 1))
    chunks: dict[str, list[np.ndarray]] = {"coll": [], "imp": [], "dts": [], "frames": [], "cm": []}

    K.init_slots(0.0, tr, zr, vr, bond, tree_t, lazy, tree, prm, ist)

    t_mid = 0.5 * (t_avg + t_end)
    half = None
    interrupted = False
    truncated = False
    # a zero-event call compiles (or loads from the numba cache) the kernel before the clock
    # starts, so wall_s and events/s measure the simulation, not the JIT
    K.run_batch(tr, zr, vr, ti, bond, tree_t, lazy, tree, prm, opt, ist, acc, clock, ubuf, dvbuf, ibuf, qv, qi,
                bufs.coll, bufs.imp, bufs.dts, bufs.frames, bufs.cm, prof_n, prof_v2, 0)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=round(periods, 3), unit="period", desc="simulate", leave=False, delay=1.0,
                   dynamic_ncols=True)
    wall0 = time.perf_counter()
    cpu0 = time.thread_time()
    t_prev = 0.0
    ev_adv = 0  # events when time last advanced (the stall check)
    stall_events = max(batch_events, 20_000, 30 * n)
    chunk = min(batch_events, FIRST_BATCH_EVENTS)
    try:
        for stop_at in (t_mid, t_end):
            prm[K.P_TEND] = stop_at
            while True:
                budget = chunk
                if max_events is not None:
                    budget = min(budget, max_events - int(ist[K.I_EVENTS]))
                    if budget <= 0:
                        truncated = True
                        break
                ev0, c0 = int(ist[K.I_EVENTS]), time.perf_counter()
                st = K.run_batch(tr, zr, vr, ti, bond, tree_t, lazy, tree, prm, opt, ist, acc, clock,
                                 ubuf, dvbuf, ibuf, qv, qi, bufs.coll, bufs.imp, bufs.dts, bufs.frames, bufs.cm,
                                 prof_n, prof_v2, budget)
                _drain(bufs, ist, chunks)
                took = time.perf_counter() - c0
                done = int(ist[K.I_EVENTS]) - ev0
                if done > 0 and took > 0:  # size the next call to last about BATCH_WALL_S
                    chunk = int(min(batch_events, max(1000, done * BATCH_WALL_S / took)))
                if check_invariants:
                    # time must advance within stall_events events (a batch cut short by a
                    # full output buffer may legitimately end at the same instant)
                    ev_now = int(ist[K.I_EVENTS])
                    if clock[K.C_NOW] > t_prev:
                        ev_adv = ev_now
                    _check(clock[K.C_NOW], t_prev, tr, zr, vr, ist, prm, params,
                           require_progress=(st == K.ST_BUDGET and ev_now - ev_adv >= stall_events),
                           events_at_instant=ev_now - ev_adv)
                    t_prev = clock[K.C_NOW]
                if bar is not None:
                    # update(), not refresh(): refresh() would show the bar before its delay
                    bar.update(round(clock[K.C_NOW] / unit_s, 3) - bar.n)
                if st == K.ST_DONE:
                    break
            if truncated:
                break
            if half is None:
                K.finalize(clock[K.C_NOW], tr, zr, vr, ti, ist, prm, acc)
                half = (acc.copy(), clock[K.C_NOW])
    except KeyboardInterrupt:
        interrupted = True
        _drain(bufs, ist, chunks)  # what the last call recorded before the interrupt
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - wall0
    cpu = time.thread_time() - cpu0
    t_now = clock[K.C_NOW]
    K.finalize(t_now, tr, zr, vr, ti, ist, prm, acc)
    z_now = np.zeros(n)
    v_now = np.zeros(n)
    K.state_at(t_now, tr, zr, vr, ist[K.I_NPLATE], prm, z_now, v_now)
    e_final = K.energy_of_state(t_now, tr, zr, vr, ist[K.I_NPLATE], prm)
    cat = {k: (np.concatenate(v) if v else None) for k, v in chunks.items()}
    return SimResult.build(
        params=params, observables=obs, seed=seed, periods=periods, t_avg_s=t_avg,
        t_end_s=t_end, t_now_s=t_now, wall_s=wall, cpu_s=cpu, ist=ist.copy(), acc=acc.copy(), half=half,
        prof_n=prof_n if nbins else None, prof_v2=prof_v2 if nbins else None,
        z_min_m=prm[K.P_ZMIN], dz_m=prm[K.P_DZ], chunks=cat,
        final_z_m=z_now + (np.arange(n) + 0.5) * d, final_v_m_s=v_now, final_energy_j_kg=e_final,
        interrupted=interrupted, truncated=truncated)


def _drain(bufs: _Buffers, ist, chunks) -> None:
    for name, counter in (("coll", K.I_C_COLL), ("imp", K.I_C_IMP), ("dts", K.I_C_DT),
                          ("frames", K.I_C_FRAME), ("cm", K.I_C_CM)):
        c = int(ist[counter])
        if c:
            chunks[name].append(getattr(bufs, name)[:c].copy())
            ist[counter] = 0


def _check(t, t_prev, tr, zr, vr, ist, prm, params, require_progress=True,
           events_at_instant=0) -> None:
    n = tr.shape[0]
    z = np.zeros(n)
    v = np.zeros(n)
    K.state_at(t, tr, zr, vr, ist[K.I_NPLATE], prm, z, v)
    tol = 1e-9 * max(params.amplitude_m, params.diameter_m)
    zp = params.amplitude_m * math.sin(params.omega_rad_s * t)
    problems = []
    if not (np.all(np.isfinite(z)) and np.all(np.isfinite(v)) and math.isfinite(t)):
        problems.append("non-finite positions or velocities")
    if n and z[0] < zp - tol:
        problems.append(f"bead 1 below the plate by {zp - z[0]:.3e} m")
    if n > 1 and np.any(np.diff(z) < -tol):
        k = int(np.argmin(np.diff(z)))
        problems.append(f"beads {k + 1} and {k + 2} overlap by {-np.diff(z)[k]:.3e} m")
    if require_progress and not t > t_prev:
        problems.append(f"time did not advance ({t_prev!r} -> {t!r}; "
                        f"{events_at_instant} events at this instant)")
    if problems:
        raise InvariantError(f"at t = {t!r} s, {params}: " + "; ".join(problems))
