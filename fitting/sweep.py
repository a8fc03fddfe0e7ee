"""Parameter sweeps: a spec -> parameter sets -> one result row per run, stored run by run.

A sweep spec (TOML, or the same structure as a dict) names the runs::

    [sweep]
    periods = 3000                  # or {events = 1e6, tau_d = 50, min = 200, max = 1e7}
    seeds = [1, 2]                  # or a count: seeds = 4 -> 1, 2, 3, 4
    observables = ["h_cm", "tau_d", "flight_times"]
    [params]                        # the grid: the product of the lists
    beads = [6, 10]
    eps = [0.9, 0.95]
    eps_plate = 1.0                 # a scalar is fixed; "eps" ties it to eps
    frequency_hz = 20
    gamma = {start = 2.0, stop = 8.0, num = 4}     # a range; add log = true for log spacing

``[[runs]]`` tables list parameter sets explicitly (each a sub-grid of its own lists and
ranges, crossed with the grid), and
``[random]`` (``num``, ``seed``) draws ``num`` parameter sets, each parameter given as
``{low, high[, log = true][, integer = true]}`` or ``{choices = [...]}`` (a scalar is fixed).  Parameters:
``beads``, ``eps`` (or ``one_minus_eps``, or ``x`` -- the paper's X of Eq. 13, which with
``beads`` fixes eps), ``eps_plate``, ``frequency_hz``, ``gamma`` (or ``amplitude_mm``, or
``plate_speed_m_s`` = A omega), ``diameter_mm``, ``v_cut_m_s``, ``method``, ``periods``, and in ``[[runs]]`` the initial
bead-centre heights and velocities ``initial_z_mm``, ``initial_v_m_s`` (lists of N).
``label`` and keys starting with ``tag_`` are carried into the rows untouched.

A ``[quick]`` table (overrides for ``beadcol figures --quick``) is ignored here.

A run length ``{events, tau_d, min, max}`` is sized per run from a pilot run (its first
``events / 10`` events, averaged from the start): long enough for ``events`` events and
``tau_d`` dissipation times, within [``min``, ``max``] periods; the pilot's numbers are in
the row (``pilot_*``).  The averaging window starts after ``transient`` of the run
(default 1/5, the paper's 10 tau_D of 50).

Observables (each adds columns): ``h_cm`` (h_cm_m, h_cm0_m, dh_cm_m), ``tau_d`` (tau_d_s,
energy_mean_j_kg, power_mean_w_kg, dissipation_w_kg), ``lambda``, ``flight_times``
(flight_time_mean_s, flight_time_std_s, flight_times_count, flight_times_s),
``profile`` (profile_z_m, profile_rho_per_m, profile_theta_m2_s2 on ``profile_bins``
bins), ``cm_spectrum`` (spectrum_f_hz, spectrum_power_m2 of h_cm(t) sampled
``samples_per_period`` times a period), ``trajectory`` (trajectory_t_s, plate_z_m,
trajectory_z_m: bead heights at ``frame_rate_hz`` from ``trajectory_start_s``, or at
every event with ``trajectory_events = true``; final_z_m, final_v_m_s), ``event_intervals``.  Every row also has
events, wall and CPU times, the steady-state check and the event counts.

Each finished run is written at once, atomically, to ``OUT/runs/KEY.json``, where KEY
hashes the run's resolved parameters, seed, run length, observables and the code version
(:func:`code_version`): a crash, ``kill -9`` or Ctrl-C loses no finished run and a rerun
recomputes nothing.  A run that raises is reported (``OUT/failures.csv``) with its
parameters and does not stop the sweep; it is retried on the next run.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np
import pandas as pd

from beadcol.common.errors import InputError, ParameterError

__all__ = ["SweepSpec", "SweepResult", "load_spec", "expand", "run_sweep", "run_one",
           "code_version", "run_key", "store_read", "store_write", "OBSERVABLES", "PARAMS"]

log = logging.getLogger("beadcol.sweep")

OBSERVABLES = ("h_cm", "tau_d", "lambda", "flight_times", "profile", "cm_spectrum",
               "trajectory", "event_intervals")
PARAMS = ("beads", "eps", "one_minus_eps", "x", "eps_plate", "frequency_hz", "gamma",
          "amplitude_mm", "plate_speed_m_s", "diameter_mm", "v_cut_m_s", "method", "periods",
          "root_tol", "initial_z_mm", "initial_v_m_s")
SWEEP_KEYS = ("name", "periods", "transient", "seeds", "observables", "profile_bins",
              "profile_z_max_mm", "samples_per_period", "frame_rate_hz", "trajectory_start_s",
              "trajectory_events", "max_events", "check_invariants", "check_every_events", "initial_gap_mm",
              "initial_speed_max_m_s", "check_every_events", "description")
STORE_FORMAT = 2
"""Version of the per-run store's layout (part of every run key)."""

def code_version() -> str:
    """The code version in every run key: :func:`beadcol.fitting.executor.simulation_version`
    and this module's store format, so that a change of the simulation invalidates stored
    runs and nothing else does."""
    from beadcol.fitting.executor import simulation_version
    return f"{simulation_version()}.s{STORE_FORMAT}"


# ---------------------------------------------------------------------------------- specs
@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep spec: run-wide settings and the list of parameter sets (with seeds).

    Attributes
    ----------
    name : str
        The sweep's name (the spec file's stem by default).
    settings : dict
        The ``[sweep]`` table (periods, transient, observables and their options).
    runs : list of dict
        One dict per run: the spec's parameters as given, plus ``seed``.
    source : str
        Where the spec came from (a path, or ``'<dict>'``).
    """

    name: str
    settings: dict
    runs: list
    source: str = "<dict>"

    def __len__(self) -> int:
        return len(self.runs)


def load_spec(spec: str | os.PathLike | Mapping) -> SweepSpec:
    """Read and expand a sweep spec (a TOML file or its dict); errors name the field."""
    if isinstance(spec, Mapping):
        raw, source, stem = dict(spec), "<dict>", "sweep"
    else:
        path = Path(spec)
        if not path.is_file():
            raise InputError(f"{path}: no such spec file")
        import tomllib
        try:
            raw = tomllib.loads(path.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise InputError(f"{path}: not a TOML file: {exc}") from None
        source, stem = str(path), path.stem
    return expand(raw, source=source, default_name=stem)


def _where(source: str, key: str) -> str:
    return f"{source}: {key}" if source != "<dict>" else key


def _values(key: str, v, source: str) -> list:
    """A [params] entry as a list: a list, a range table, or a scalar."""
    if isinstance(v, Mapping):
        extra = set(v) - {"start", "stop", "num", "log"}
        if extra or not {"start", "stop", "num"} <= set(v):
            raise ParameterError(f"{_where(source, 'params.' + key)}: expected a list, a scalar "
                                 f"or {{start, stop, num[, log]}}, got {dict(v)!r}")
        num = v["num"]
        if not isinstance(num, int) or num < 1:
            raise ParameterError(f"{_where(source, 'params.' + key)}.num: expected an integer >= 1, "
                                 f"got {num!r}")
        if v.get("log"):
            if not (v["start"] > 0 and v["stop"] > 0):
                raise ParameterError(f"{_where(source, 'params.' + key)}: log = true needs "
                                     f"start, stop > 0, got {v['start']!r}, {v['stop']!r}")
            return [float(x) for x in np.geomspace(v["start"], v["stop"], num)]
        return [float(x) for x in np.linspace(v["start"], v["stop"], num)]
    if isinstance(v, list):
        if not v:
            raise ParameterError(f"{_where(source, 'params.' + key)}: an empty list")
        return list(v)
    return [v]


def _is_tag(k: str) -> bool:
    return k == "label" or k.startswith("tag_")


def _check_param_names(keys: Iterable[str], table: str, source: str) -> None:
    for k in keys:
        if k not in PARAMS and not _is_tag(k):
            raise ParameterError(f"{_where(source, table + '.' + k)}: unknown parameter; "
                                 f"expected one of {', '.join(PARAMS)}")


def _draw(rtable: Mapping, source: str) -> list[dict]:
    num, seed = rtable.get("num"), rtable.get("seed", 0)
    if not isinstance(num, int) or num < 1:
        raise ParameterError(f"{_where(source, 'random.num')}: expected an integer >= 1, got {num!r}")
    spec = {k: v for k, v in rtable.items() if k not in ("num", "seed")}
    _check_param_names(spec, "random", source)
    rng = np.random.default_rng(seed)
    out = [{} for _ in range(num)]
    for key, d in spec.items():  # one column at a time, in the spec's order: reproducible
        where = _where(source, "random." + key)
        if not isinstance(d, (Mapping, list)):  # a scalar is fixed
            for o in out:
                o[key] = d
            continue
        if isinstance(d, Mapping) and "choices" in d:
            ch = list(d["choices"])
            idx = rng.integers(0, len(ch), num)
            for o, i in zip(out, idx):
                o[key] = ch[int(i)]
            continue
        if not isinstance(d, Mapping) or not {"low", "high"} <= set(d):
            raise ParameterError(f"{where}: expected {{low, high[, log][, integer]}} or "
                                 f"{{choices = [...]}}, got {d!r}")
        lo, hi = float(d["low"]), float(d["high"])
        if not hi >= lo:
            raise ParameterError(f"{where}: expected low <= high, got {lo!r}, {hi!r}")
        if d.get("log"):
            if lo <= 0:
                raise ParameterError(f"{where}: log = true needs low > 0, got {lo!r}")
            x = np.exp(rng.uniform(math.log(lo), math.log(hi), num))
        else:
            x = rng.uniform(lo, hi, num)
        for o, xi in zip(out, x):
            o[key] = int(round(xi)) if d.get("integer") else float(xi)
    return out


def expand(raw: Mapping, *, source: str = "<dict>", default_name: str = "sweep") -> SweepSpec:
    """Expand a spec's structure into its list of runs (see the module docstring)."""
    unknown = set(raw) - {"sweep", "params", "runs", "random", "quick"}
    if unknown:
        raise ParameterError(f"{source}: unknown table(s) {', '.join(sorted(unknown))}; "
                             "expected [sweep], [params], [[runs]], [random]")
    settings = dict(raw.get("sweep", {}))
    for k in settings:
        if k not in SWEEP_KEYS:
            raise ParameterError(f"{_where(source, 'sweep.' + k)}: unknown setting; expected one "
                                 f"of {', '.join(SWEEP_KEYS)}")
    obs = settings.get("observables", ["h_cm", "tau_d"])
    if isinstance(obs, str) or not isinstance(obs, list):
        raise ParameterError(f"{_where(source, 'sweep.observables')}: expected a list, got {obs!r}")
    for o in obs:
        if o not in OBSERVABLES:
            raise ParameterError(f"{_where(source, 'sweep.observables')}: unknown observable {o!r}; "
                                 f"expected some of {', '.join(OBSERVABLES)}")
    settings["observables"] = sorted(set(obs))
    seeds = settings.get("seeds", [1])
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        if seeds < 1:
            raise ParameterError(f"{_where(source, 'sweep.seeds')}: expected a count >= 1 or a list, "
                                 f"got {seeds!r}")
        seeds = list(range(1, seeds + 1))
    if not isinstance(seeds, list) or not seeds or not all(
            isinstance(s, int) and not isinstance(s, bool) for s in seeds):
        raise ParameterError(f"{_where(source, 'sweep.seeds')}: expected a list of integers, "
                             f"got {seeds!r}")
    settings["seeds"] = seeds
    periods = settings.get("periods", 2000)
    _check_periods(periods, _where(source, "sweep.periods"))
    settings["periods"] = periods
    settings.setdefault("transient", 0.2)
    check_frac = settings["transient"]
    if not isinstance(check_frac, (int, float)) or not 0 <= check_frac < 1:
        raise ParameterError(f"{_where(source, 'sweep.transient')}: expected a fraction in [0, 1), "
                             f"got {check_frac!r}")
    params = dict(raw.get("params", {}))
    _check_param_names(params, "params", source)
    grid_keys = list(params)
    grid = [dict(zip(grid_keys, combo))
            for combo in itertools.product(*(_values(k, params[k], source) for k in grid_keys))]
    listed = raw.get("runs", [{}])
    if not isinstance(listed, list) or not all(isinstance(r, Mapping) for r in listed):
        raise ParameterError(f"{source}: [[runs]] must be an array of tables")
    for r in listed:
        _check_param_names(r, "runs", source)
    # each [[runs]] table is a sub-grid: its lists and ranges expand (initial states stay lists)
    sub = []
    for r in listed:
        keys_r = [k for k in r if k not in ("initial_z_mm", "initial_v_m_s")]
        for combo in itertools.product(*(_values(k, r[k], source) for k in keys_r)):
            sub.append({**dict(r), **dict(zip(keys_r, combo))})
    listed = sub
    drawn = _draw(raw["random"], source) if "random" in raw else [{}]
    sets = [{**g, **dict(r), **d} for r in listed for d in drawn for g in grid]
    runs = [{**s, "seed": seed} for s in sets for seed in seeds]
    for i, r in enumerate(runs):  # validate every run before any work
        try:
            resolve_params(r)
        except ParameterError as exc:
            raise ParameterError(f"{source}: run {i} ({_fmt_params(r)}): {exc}") from None
    return SweepSpec(name=str(settings.get("name", default_name)), settings=settings, runs=runs,
                     source=source)


def _check_periods(periods, where: str) -> None:
    if isinstance(periods, Mapping):
        extra = set(periods) - {"events", "tau_d", "min", "max"}
        if extra or not ({"events", "tau_d"} & set(periods)):
            raise ParameterError(f"{where}: expected a number or {{events, tau_d, min, max}}, got "
                                 f"{dict(periods)!r}")
        for k, v in periods.items():
            if not isinstance(v, (int, float)) or not v > 0:
                raise ParameterError(f"{where}.{k}: expected a number > 0, got {v!r}")
    elif isinstance(periods, bool) or not isinstance(periods, (int, float)) or not periods > 0:
        raise ParameterError(f"{where}: expected a number > 0 or {{events, tau_d, min, max}}, "
                             f"got {periods!r}")


def _fmt_params(r: Mapping) -> str:
    return ", ".join(f"{k}={v}" for k, v in r.items())


def resolve_params(r: Mapping):
    """The :class:`beadcol.sim.SimParams` of one run's parameter set."""
    from beadcol.sim import SimParams
    from beadcol.common.constants import G_M_S2
    r = dict(r)
    for k in ("seed", "periods", "initial_z_mm", "initial_v_m_s"):
        r.pop(k, None)
    for k in [k for k in r if _is_tag(k)]:
        r.pop(k)
    beads = r.pop("beads", 10)
    n_eps = sum(k in r for k in ("eps", "one_minus_eps", "x"))
    if n_eps > 1:
        raise ParameterError("give one of eps, one_minus_eps, x")
    eps_plate = r.pop("eps_plate", 1.0)
    if "one_minus_eps" in r:
        eps = 1.0 - float(r.pop("one_minus_eps"))
    elif "x" in r:
        x = float(r.pop("x"))
        contacts = beads if eps_plate == "eps" else beads - 1
        if contacts < 1:
            raise ParameterError(f"x: needs at least one dissipative contact (beads = {beads})")
        eps = 1.0 - x / contacts
    else:
        eps = r.pop("eps", 0.92)
    if eps_plate == "eps":
        eps_plate = eps
    elif isinstance(eps_plate, str):
        raise ParameterError(f"eps_plate: expected a number or \"eps\", got {eps_plate!r}")
    f = r.pop("frequency_hz", 20.0)
    kw = dict(beads=beads, eps=eps, eps_plate=eps_plate)
    if "diameter_mm" in r:
        kw["diameter_m"] = float(r.pop("diameter_mm")) * 1e-3
    for k in ("v_cut_m_s", "method", "root_tol"):
        if k in r:
            kw[k] = r.pop(k)
    amp = [k for k in ("gamma", "amplitude_mm", "plate_speed_m_s") if k in r]
    if len(amp) > 1:
        raise ParameterError("give one of gamma, amplitude_mm, plate_speed_m_s")
    if amp == ["amplitude_mm"]:
        return SimParams(frequency_hz=f, amplitude_m=float(r.pop("amplitude_mm")) * 1e-3, **kw)
    if amp == ["plate_speed_m_s"]:
        ff = float(f)
        if not ff > 0:
            raise ParameterError(f"frequency_hz: expected a value > 0, got {f!r}")
        return SimParams(frequency_hz=ff, amplitude_m=float(r.pop("plate_speed_m_s")) / (2 * math.pi * ff),
                         **kw)
    return SimParams.from_gamma(r.pop("gamma", 8.0), frequency_hz=f, **kw)


# ---------------------------------------------------------------------------------- runs
def run_key(run: Mapping, settings: Mapping, version: str) -> str:
    """The store key of one run: a hash of its parameters, seed, length, observables, version."""
    from beadcol.common.tables import jsonable
    params = resolve_params(run).to_dict()
    obs_opts = {k: settings.get(k) for k in ("profile_bins", "profile_z_max_mm", "samples_per_period",
                                             "frame_rate_hz", "trajectory_start_s",
                                             "trajectory_events", "max_events", "check_invariants", "check_every_events",
                                             "initial_gap_mm", "initial_speed_max_m_s")}
    payload = {"params": params, "seed": run["seed"],
               "initial": [run.get("initial_z_mm"), run.get("initial_v_m_s")],
               "tags": {k: v for k, v in run.items() if _is_tag(k)},
               "periods": run.get("periods", settings["periods"]),
               "transient": settings["transient"], "observables": list(settings["observables"]),
               "options": obs_opts, "version": version}
    text = json.dumps(jsonable(payload), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def _observables(settings: Mapping):
    from beadcol.sim import Observables
    obs = settings["observables"]
    zmax = settings.get("profile_z_max_mm")
    return Observables(
        profile_bins=int(settings.get("profile_bins", 60)) if "profile" in obs else 0,
        profile_z_max_m=None if zmax is None else float(zmax) * 1e-3,
        sample_per_period=int(settings.get("samples_per_period", 25)),
        cm_samples="cm_spectrum" in obs,
        flight_times="flight_times" in obs,
        event_intervals="event_intervals" in obs,
        frame_rate_hz=(settings.get("frame_rate_hz") if "trajectory" in obs
                       and not settings.get("trajectory_events") else None),
        trajectory_events=bool(settings.get("trajectory_events")) and "trajectory" in obs,
        trajectory_start_s=float(settings.get("trajectory_start_s", 0.0)))


def _initial(params, settings, seed, run=None):
    if run is not None and ("initial_z_mm" in run or "initial_v_m_s" in run):
        if not ("initial_z_mm" in run and "initial_v_m_s" in run):
            raise ParameterError("initial_z_mm and initial_v_m_s go together")
        return (np.asarray(run["initial_z_mm"], float) * 1e-3, np.asarray(run["initial_v_m_s"], float))
    if "initial_gap_mm" not in settings and "initial_speed_max_m_s" not in settings:
        return None
    from beadcol.sim import initial_state
    rng = np.random.default_rng(seed)
    z, v = initial_state(params, rng, gap_m=float(settings.get("initial_gap_mm", 1.0)) * 1e-3,
                         v_max_m_s=float(settings.get("initial_speed_max_m_s", 1.0)))
    # initial_state gives reduced heights; simulate takes bead-centre heights
    return z + (np.arange(params.beads) + 0.5) * params.diameter_m, v


def run_one(run: Mapping, settings: Mapping) -> dict:
    """Simulate one run of a sweep and return its row (parameters, seed, observables).

    Runs in a worker process.  A run that raises returns ``{"error": message}`` with its
    parameters instead of a result.
    """
    t0 = time.perf_counter()
    c0 = time.process_time()
    try:
        row = _run_one(run, settings, t0)
        row["worker_cpu_s"] = time.process_time() - c0
        return row
    except Exception as exc:  # reported with the parameters; the sweep goes on
        return {**dict(run), "error": f"{type(exc).__name__}: {exc}",
                "worker_wall_s": time.perf_counter() - t0}


def _run_one(run: Mapping, settings: Mapping, t0: float) -> dict:
    from beadcol.sim import simulate
    params = resolve_params(run)
    obs = _observables(settings)
    seed = int(run["seed"])
    periods = run.get("periods", settings["periods"])
    frac = float(settings["transient"])
    max_events = settings.get("max_events")
    row: dict[str, Any] = dict(run)
    init = _initial(params, settings, seed, run)
    if isinstance(periods, Mapping):
        periods, pilot = _size_run(params, periods, seed, init, max_events)
        row.update(pilot)
    rule = run.get("periods", settings["periods"])
    for attempt in range(4):
        res = simulate(params, periods=float(periods), transient_periods=frac * float(periods),
                       seed=seed, observables=obs, initial=init,
                       check_invariants=bool(settings.get("check_invariants", False)),
                       batch_events=int(settings.get("check_every_events", 2_000_000)),
                       max_events=None if max_events is None else int(max_events))
        row["length_attempts"] = attempt + 1
        # a run sized in tau_D must last that many of its own measured tau_D (the pilot
        # sees the transient, whose <E>/<P> underestimates the steady state's)
        if not isinstance(rule, Mapping) or "tau_d" not in rule or res.truncated:
            break
        need = float(rule["tau_d"]) * res.tau_d_s * params.frequency_hz
        top = float(rule.get("max", 1e8))
        if not (np.isfinite(need) and need > periods and periods < top):
            break
        periods = min(top, 1.5 * need)
    if res.interrupted:  # Ctrl-C reached the worker: the run is not finished, nothing is kept
        return {**dict(run), "error": "interrupted before the end of the run", "interrupted_run": True}
    d = res.to_dict()
    keep = ("events", "sim_time_s", "wall_s", "cpu_s", "transient_s", "interrupted", "truncated")
    row.update({k: d[k] for k in keep})
    row.update({k: v for k, v in d.items() if k.startswith(("count_", "steady_"))})
    p = params
    row.update(eps=p.eps, eps_plate=p.eps_plate, beads=p.beads, frequency_hz=p.frequency_hz,
               gamma=p.gamma, amplitude_mm=p.amplitude_m * 1e3, diameter_mm=p.diameter_m * 1e3,
               plate_speed_m_s=p.plate_speed_m_s, v_cut_in_force_m_s=p.v_cut, method=p.method,
               x_dissipation=p.x_dissipation, periods=float(periods))
    want = settings["observables"]
    if "h_cm" in want:
        row.update(h_cm_m=res.h_cm_m, h_cm0_m=res.h_cm0_m, dh_cm_m=res.dh_cm_m)
    if "tau_d" in want:
        row.update(tau_d_s=res.tau_d_s, energy_mean_j_kg=res.energy_mean_j_kg,
                   power_mean_w_kg=res.power_mean_w_kg, dissipation_w_kg=res.dissipation_w_kg)
    if "lambda" in want:
        row["lambda"] = res.lambda_
    if "flight_times" in want:
        m, s, c = res.flight_time_stats()
        row.update(flight_time_mean_s=m, flight_time_std_s=s, flight_times_count=c,
                   flight_times_s=[float(x) for x in res.flight_times_s])
    if "profile" in want:
        pr = res.profile
        row.update(profile_z_m=pr["z_m"].tolist(), profile_rho_per_m=pr["rho_per_m"].tolist(),
                   profile_theta_m2_s2=[None if not np.isfinite(x) else float(x)
                                        for x in pr["theta_m2_s2"]])
    if "cm_spectrum" in want:
        f_hz, pw = cm_spectrum(res.cm_samples_m, p.frequency_hz * obs.sample_per_period)
        row.update(spectrum_f_hz=f_hz.tolist(), spectrum_power_m2=pw.tolist(),
                   cm_samples_count=int(res.cm_samples_m.size))
    if "trajectory" in want:
        tr = res.trajectory
        row.update(trajectory_t_s=tr["t_s"].tolist(), plate_z_m=tr["plate_z_m"].tolist(),
                   trajectory_z_m=[tr[f"z{k + 1}_m"].tolist() for k in range(p.beads)]
                   if len(tr) else [])
        row.update(final_z_m=res.final_z_m.tolist(), final_v_m_s=res.final_v_m_s.tolist())
    if "event_intervals" in want:
        row["event_intervals_s"] = res.event_intervals_s.tolist()
    row["worker_wall_s"] = time.perf_counter() - t0
    return row


def _size_run(params, rule: Mapping, seed: int, init, max_events) -> tuple[float, dict]:
    """Periods for a run from a pilot: enough for ``events`` events and ``tau_d`` tau_D."""
    from beadcol.sim import simulate
    target_ev = float(rule.get("events", 0))
    target_tau = float(rule.get("tau_d", 0))
    lo, hi = float(rule.get("min", 100)), float(rule.get("max", 1e8))
    pilot_events = int(max(2000, target_ev / 10 if target_ev else 20000))
    r = simulate(params, periods=hi, transient_periods=0.0, seed=seed, initial=init,
                 max_events=pilot_events)
    t_per = r.sim_time_s * params.frequency_hz
    ev_per_period = r.events / t_per if t_per > 0 else math.inf
    tau_periods = r.tau_d_s * params.frequency_hz if np.isfinite(r.tau_d_s) else 0.0
    need = lo
    if target_ev:
        need = max(need, target_ev / ev_per_period)
    if target_tau and tau_periods > 0:
        need = max(need, target_tau * tau_periods)
    return float(min(hi, need)), {"pilot_events": r.events, "pilot_periods": t_per,
                                  "pilot_tau_d_s": r.tau_d_s}


def cm_spectrum(samples_m: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """One-sided power spectrum of the c.m. height samples (mean removed): (f_hz, power_m2).

    ``power_m2[k]`` is |FFT|^2 / n^2 doubled for k > 0, so that it sums to the variance of
    the samples (Parseval); the longest power-of-two prefix is used, as the paper's FFT
    (2^13 samples) did.
    """
    x = np.asarray(samples_m, dtype=float)
    if x.size < 4:
        return np.zeros(0), np.zeros(0)
    n = 1 << int(math.floor(math.log2(x.size)))
    x = x[:n] - x[:n].mean()
    spec = np.abs(np.fft.rfft(x)) ** 2 / n ** 2
    spec[1:-1] *= 2
    return np.fft.rfftfreq(n, 1.0 / rate_hz), spec


# ---------------------------------------------------------------------------------- sweep
@dataclass
class SweepResult:
    """What a sweep did: counts, the table of rows, the failures, where things are.

    Attributes
    ----------
    runs, done, cached, failed : int
        Runs in the spec; run now; reused from the store; failed (reported, retried next time).
    table : DataFrame
        One row per finished run, in the spec's order.
    failures : DataFrame
        Parameters, seed and error message of each failed run.
    table_path, out : Path or None
        The Parquet table and the sweep's folder.
    cpu_s, wall_s : float
        CPU seconds of the worker processes summed over the runs done now (pilot runs
        included), and the sweep's wall time.
    """

    runs: int
    done: int
    cached: int
    failed: int
    table: pd.DataFrame
    failures: pd.DataFrame
    table_path: Path | None
    out: Path | None
    wall_s: float
    cpu_s: float
    interrupted: bool = False

    def to_dict(self) -> dict:
        return {"runs": self.runs, "done": self.done, "cached": self.cached, "failed": self.failed,
                "table": None if self.table_path is None else str(self.table_path),
                "out": None if self.out is None else str(self.out), "wall_s": self.wall_s,
                "core_s": self.cpu_s, "interrupted": self.interrupted,
                "failures": self.failures.to_dict("records")}

    def summary(self) -> str:
        lines = [f"beadcol sweep: {self.runs} runs: {self.done} run now, {self.cached} cached, "
                 f"{self.failed} failed, in {self.wall_s:.3g} s"
                 + ("  [INTERRUPTED]" if self.interrupted else "")]
        for f in self.failures.to_dict("records")[:10]:
            lines.append(f"  failed: {_fmt_params({k: v for k, v in f.items() if k != 'error'})}: "
                         f"{f['error']}")
        if self.table_path is not None:
            lines.append(f"  table       {self.table_path}")
        return "\n".join(lines)


def _plain(x):
    """A row's values as JSON values at full precision (NaN and infinities become None)."""
    if isinstance(x, Mapping):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_plain(v) for v in (x.tolist() if isinstance(x, np.ndarray) else x)]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    return x


def store_write(row: Mapping, path: Path) -> None:
    """Write one finished run of a store (``OUT/runs/KEY.json``) atomically.

    The store of finished simulations, shared by sweeps and by a fit's design
    (:class:`beadcol.fitting.design.SimCache`): one JSON file per run, named by a key that
    hashes what the run computed and the simulation's code
    (:func:`beadcol.fitting.executor.simulation_version`); non-finite numbers become null.
    """
    from beadcol.common.tables import atomic_path
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(_plain(row), allow_nan=False, sort_keys=True))


def store_read(path: Path) -> dict | None:
    """One stored run, or None when it is not there (or unreadable)."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):  # a file cut short cannot exist (atomic), but be lenient
        return None


def run_sweep(spec: SweepSpec | Mapping | str | os.PathLike, out: str | os.PathLike | None = None, *,
              scheduler: str | None = None, workers: int | None = None, executor=None,
              progress: bool = False, write: bool = True) -> SweepResult:
    """Run every run of ``spec`` not already in the store ``out/runs``; write ``out/table.parquet``.

    Parameters
    ----------
    spec : SweepSpec, dict or path
        The sweep (see the module docstring).
    out : path or None
        The sweep's folder: ``runs/`` (the per-run store), ``table.parquet``,
        ``failures.csv``, ``sweep.json``.  ``None``: run everything, store nothing.
    scheduler : str or None
        A Dask scheduler address (``tcp://HOST:PORT``); ``None``: local worker processes.
    workers : int or None
        Number of local workers (default: one per core).
    executor : concurrent.futures.Executor or None
        Use this executor instead of making one (it is not shut down).
    progress : bool
        Show a tqdm bar over the runs with its ETA.
    """
    from concurrent.futures import as_completed
    from beadcol.common.tables import OUTPUT_MARKER, check_output_dir, jsonable, write_json, write_table
    from beadcol.fitting.executor import make_executor, warm_kernels

    if not isinstance(spec, SweepSpec):
        spec = load_spec(spec)
    t0 = time.perf_counter()
    version = code_version()
    settings = spec.settings
    keys = [run_key(r, settings, version) for r in spec.runs]
    store = None
    if out is not None:
        out = check_output_dir(out)
        store = out / "runs"
        store.mkdir(parents=True, exist_ok=True)
        marker = out / OUTPUT_MARKER
        if not marker.exists():
            write_json({"command": "sweep", "spec": spec.source}, marker)
    rows: dict[int, dict] = {}
    todo: list[int] = []
    seen: dict[str, int] = {}
    for i, k in enumerate(keys):
        if k in seen:  # the same run twice in a spec: computed once
            continue
        seen[k] = i
        got = store_read(store / f"{k}.json") if store is not None else None
        if got is not None and "error" not in got:
            rows[i] = got
        else:
            todo.append(i)
    cached = len(rows)
    failures: list[dict] = []
    cpu = 0.0
    done = 0
    interrupted = False
    if todo:
        own = executor is None
        if own:
            warm_kernels()  # compile (or load) once here, before workers start
            executor = make_executor(scheduler, workers)
        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=len(spec.runs), initial=cached, unit="run", desc=f"sweep {spec.name}",
                       dynamic_ncols=True, smoothing=0.05)
        futures = {}
        try:
            for i in todo:
                futures[executor.submit(run_one, spec.runs[i], settings)] = i
            for fut in as_completed(futures):
                i = futures[fut]
                try:
                    row = fut.result()
                except Exception as exc:  # the worker itself died
                    row = {**spec.runs[i], "error": f"{type(exc).__name__}: {exc}"}
                if row.get("interrupted_run"):
                    interrupted = True
                elif "error" in row:
                    failures.append(row)
                    log.warning("run %d failed (%s): %s", i, _fmt_params(spec.runs[i]), row["error"])
                else:
                    row["run_key"] = keys[i]
                    row["code_version"] = version
                    row = _plain(row)  # a stored row and a fresh one are the same values
                    if store is not None:
                        store_write(row, store / f"{keys[i]}.json")
                    rows[i] = row
                    done += 1
                    cpu += float(row.get("worker_cpu_s", 0.0))
                if bar is not None:
                    bar.update(1)
        except KeyboardInterrupt:
            interrupted = True
            for f in futures:
                f.cancel()
        finally:
            if bar is not None:
                bar.close()
            if own:
                executor.shutdown(wait=not interrupted, cancel_futures=True)
    for i, k in enumerate(keys):  # duplicates share the first one's row
        if i not in rows and k in seen and seen[k] in rows:
            rows[i] = dict(rows[seen[k]])
    table = pd.DataFrame([rows[i] for i in sorted(rows)])
    if len(table):  # the spec's parameters and the seed first, then the rest by name
        first = list(dict.fromkeys(k for r in spec.runs for k in r if k in table.columns))
        table = table[first + sorted(c for c in table.columns if c not in first)]
    fail_df = pd.DataFrame(failures)
    table_path = None
    if out is not None and write:
        table_path = write_table(table, out / "table.parquet",
                                 {"kind": "sweep", "spec": spec.source, "name": spec.name,
                                  "settings": settings, "code_version": version})
        if failures:
            write_table(fail_df.astype(str), out / "failures.csv", {"kind": "sweep failures"})
        elif (out / "failures.csv").exists():
            (out / "failures.csv").unlink()
    res = SweepResult(runs=len(spec.runs), done=done, cached=cached,
                      failed=len(failures), table=table, failures=fail_df, table_path=table_path,
                      out=out, wall_s=time.perf_counter() - t0, cpu_s=cpu, interrupted=interrupted)
    if out is not None and write:
        write_json({k: v for k, v in res.to_dict().items()}, out / "sweep.json")
    return res
