"""``beadcol bench audio``: the microphone analyser on a robustness matrix.

Each case is a rendered run folder with its ground truth -- a state (an inelastic
aluminium block at f = 25 Hz: ``period1`` Gamma 3.0, ``period2`` Gamma 4.1,
``period2w`` Gamma 4.6, whose second branch lands faintly), a nuisance (``none``,
``mains`` 50 Hz and odd harmonics at 3x the impacts' median peak, ``drift``,
``echo`` one 12-ms reflection at 0.4, ``bursts`` two background bursts per second,
``clip`` a full scale at 0.6 of the median peak, ``bits16``, ``fs100k``, and ``all``
of them) and an SNR -- rendered by each forward model available: ``ours``
(:func:`beadcol.acoustics.synthesize_trace` with
:func:`beadcol.acoustics.synthetic.with_nuisances`) and, when present, ``lab``
(:func:`beadcol.acoustics.synthetic_lab.render_lab_trace`, written apart from the
analyser).  Per case, summed over ``--draws`` noise draws: missed and false plate
impacts (a detection within 0.5 ms of a true impact matches it), the timing RMS
against the true impact times (us), the ``T_fl`` mean's and count's relative
errors, whether the branches are right where the truth is periodic, and the
analysis' speed as seconds of audio per second of wall time (one thread: BLAS held
to one), next to reading the same file in the same process (``read x``).
"""
from __future__ import annotations

import argparse
import json
import math
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

STATES = {"period1": 3.0, "period2": 4.1, "period2w": 4.6}
NUISANCES = ("none", "mains", "drift", "echo", "bursts", "clip", "bits16", "fs100k", "all")


def register_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--snr-db", type=float, nargs="+", default=[40, 20, 10])
    parser.add_argument("--states", nargs="+", default=list(STATES), choices=list(STATES))
    parser.add_argument("--nuisances", nargs="+", default=list(NUISANCES), choices=NUISANCES)
    parser.add_argument("--models", nargs="+", default=["ours", "lab"], choices=["ours", "lab"])
    parser.add_argument("--duration-s", type=float, default=4.0)
    parser.add_argument("--draws", type=int, default=1)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--speed-duration-s", type=float, default=10.0,
                        help="length of the trace timed for the throughput figure (s)")
    parser.add_argument("--repeats", type=int, default=7, help="timed repeats (median)")
    parser.add_argument("--json", action="store_true")


def _match(det, truth, tol=0.5e-3):
    det = np.sort(np.asarray(det, float))
    truth = np.sort(np.asarray(truth, float))
    if det.size == 0:
        return np.zeros(0), truth.size, 0
    j = np.clip(np.searchsorted(det, truth), 1, det.size - 1) if det.size > 1 else np.zeros(truth.size, int)
    if det.size > 1:
        j = np.where(np.abs(det[j - 1] - truth) < np.abs(det[j] - truth), j - 1, j)
    e = det[j] - truth
    ok = np.abs(e) <= tol
    used = np.unique(j[ok])
    return e[ok], int((~ok).sum()), int(det.size - used.size)


_HUM_ALL = 3.0 * (1 + 1 / 3 + 1 / 5 + 1 / 7) + 2.0
"""Peak of the mains hum and drift of ``all`` (x the median impact peak): its full scale
clips the clicks at 0.6 of their median peak above the hum's crest, not the hum itself."""


def _render_ours(folder, gamma, nuisance, snr_db, duration_s, rng):
    from beadcol.acoustics.synthetic import (Nuisances, block_collisions, synthesize_trace,
                                             with_nuisances)
    f = 25.0
    a_mm = gamma * 9.81 / (2 * math.pi * f) ** 2 * 1e3
    log = block_collisions(f, a_mm, duration_s, inflight_clicks=0.3, drive_phase_rad=0.7, rng=rng)
    kw = dict(sample_rate_hz=100_000.0 if nuisance in ("fs100k", "all") else 50_000.0,
              clip_rel={"clip": 0.6, "all": 0.6 + _HUM_ALL}.get(nuisance))
    tr = synthesize_trace(log.t_s, log.pair, log.v_rel_m_s, frequency_hz=f, amplitude_mm=a_mm,
                          snr_db=snr_db, t_start_s=0.0, duration_s=duration_s,
                          drive_phase_rad=0.7, drive_channel=False, rng=rng, **kw)
    nu = Nuisances(mains_rel=3.0 if nuisance in ("mains", "all") else 0.0,
                   drift_rel=2.0 if nuisance in ("drift", "all") else 0.0,
                   echo_delay_s=12e-3, echo_gain=0.4 if nuisance in ("echo", "all") else 0.0,
                   bursts_per_s=2.0 if nuisance in ("bursts", "all") else 0.0)
    tr = with_nuisances(tr, nu, rng=rng)
    tr.write_run(folder, bits=16 if nuisance in ("bits16", "all") else 8)
    return tr.impact_onsets_s, tr.flight_times_s


LAB_NAMES = {"none": "clean", "mains": "mains_hum", "drift": "dc_drift", "echo": "echo",
             "bursts": "bursts", "clip": "clipping", "bits16": "quantisation", "fs100k": "clean",
             "all": "all"}
"""The lab model's case for each nuisance of the matrix (``fs100k``: clean, at 100 kHz)."""


def _render_lab(folder, gamma, nuisance, snr_db, duration_s, rng):
    """The lab forward model's trace of a block's collisions (10 aluminium beads): the
    truth's impact times as they reach the microphone (its acoustic delay is a fixed
    offset no trace can reveal; ``T_fl`` is unaffected)."""
    from beadcol.acoustics import synthetic_lab as lab
    from beadcol.acoustics.synthetic import block_collisions
    nu = lab.lab_case(LAB_NAMES.get(nuisance, nuisance))
    f = 25.0
    a_mm = gamma * 9.81 / (2 * math.pi * f) ** 2 * 1e3
    log = block_collisions(f, a_mm, duration_s + 0.1, inflight_clicks=0.3, rng=rng)
    truth = lab.render_lab_trace(folder, log.t_s, np.where(log.pair == 0, "plate", "bead"),
                                 log.v_rel_m_s, beads=10, bead_diameter_mm=3.0, frequency_hz=f,
                                 amplitude_mm=a_mm, duration_s=duration_s, t_start_s=0.0,
                                 sample_rate_hz=100_000.0 if nuisance in ("fs100k", "all") else 50_000.0,
                                 snr_db=snr_db, fmt="wav", bits=16, nuisances=nu,
                                 drive_channel=False, rng=rng)
    return truth.plate_impact_times_s(at="microphone"), truth.flight_times_s()


def _score(res, t_true, tfl_true):
    from beadcol.common.impacts import detect_period, find_branches
    e, missed, false = _match(res.impact_times_s, t_true)
    tol = res.branch_tol_s
    per = detect_period(tfl_true, tol)
    br_ok = None
    if per is not None:
        bt, ba = find_branches(tfl_true, tol), res.branches_s
        br_ok = bool(ba.size == bt.size and np.all(np.abs(np.sort(ba) - np.sort(bt)) < tol))
    m_true = float(np.mean(tfl_true)) if tfl_true.size else float("nan")
    return dict(missed=missed, false=false, impacts=int(len(t_true)),
                sq=float(np.sum(e ** 2)), n_err=int(e.size),
                tfl_mean_rel=abs(res.flight_time_mean_s / m_true - 1) if tfl_true.size else float("nan"),
                count_rel=abs(res.flight_times_s.size / max(tfl_true.size, 1) - 1),
                branches_ok=br_ok)


def _speed(duration_s, repeats, seed):
    """Throughput on one 10-s trace (50 kHz, 8 bit, period 2, 20 dB): audio s per wall s."""
    from beadcol import acoustics
    from beadcol.acoustics.traces import open_trace
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp) / "speed"
        _render_ours(d, 4.1, "none", 20.0, duration_s, np.random.default_rng(seed))
        acoustics.analyse_run(d)  # warm-up: numba cache, imports
        t_an, t_rd, stages = [], [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            tr = open_trace(d / "mic.wav")
            tr.read_channel(0)
            t_rd.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            r = acoustics.analyse_run(d)
            r.to_dict()
            t_an.append(time.perf_counter() - t0)
            stages.append(r.timings_s)
    med = float(np.median(t_an))
    return dict(duration_s=duration_s, analysis_ms=med * 1e3, x_realtime=duration_s / med,
                read_x=duration_s / float(np.median(t_rd)),
                stages_ms={k: 1e3 * float(np.median([s.get(k, 0.0) for s in stages]))
                           for k in stages[0]})


def run(args) -> int:
    from threadpoolctl import threadpool_limits
    from beadcol import acoustics
    from beadcol.common.errors import BeadcolError
    models = {"ours": _render_ours}
    if "lab" in args.models:
        try:
            import beadcol.acoustics.synthetic_lab  # noqa: F401
            models["lab"] = _render_lab
        except ImportError:
            pass
    models = {k: v for k, v in models.items() if k in args.models}
    rows = []
    with threadpool_limits(1), tempfile.TemporaryDirectory() as tmp:
        speed = _speed(args.speed_duration_s, args.repeats, args.seed)
        for model, render in models.items():
            for state in args.states:
                for nu in args.nuisances:
                    for snr in args.snr_db:
                        acc = dict(missed=0, false=0, impacts=0, sq=0.0, n_err=0, tfl=[], cnt=[],
                                   br=[], errors=0)
                        for k in range(args.draws):
                            rng = np.random.default_rng([args.seed, k, int(snr * 10),
                                                         NUISANCES.index(nu)])
                            d = Path(tmp) / f"{model}-{state}-{nu}-{snr}-{k}"
                            t_true, tfl_true = render(d, STATES[state], nu, snr, args.duration_s, rng)
                            try:
                                res = acoustics.analyse_run(d)
                            except BeadcolError:
                                acc["errors"] += 1
                                acc["missed"] += len(t_true)
                                continue
                            s = _score(res, t_true, tfl_true)
                            for key in ("missed", "false", "impacts", "sq", "n_err"):
                                acc[key] += s[key]
                            acc["tfl"].append(s["tfl_mean_rel"])
                            acc["cnt"].append(s["count_rel"])
                            if s["branches_ok"] is not None:
                                acc["br"].append(s["branches_ok"])
                        rows.append(dict(
                            model=model, state=state, nuisance=nu, snr_db=snr, draws=args.draws,
                            impacts=acc["impacts"], missed=acc["missed"], false=acc["false"],
                            errors=acc["errors"],
                            rms_us=1e6 * math.sqrt(acc["sq"] / acc["n_err"]) if acc["n_err"] else float("nan"),
                            tfl_mean_rel_max=max(acc["tfl"]) if acc["tfl"] else float("nan"),
                            count_rel_max=max(acc["cnt"]) if acc["cnt"] else float("nan"),
                            branches_ok=(all(acc["br"]) if acc["br"] else None)))
    out = dict(machine=f"{platform.machine()} {platform.processor() or ''}".strip(),
               cpus=__import__("os").cpu_count(), speed=speed, cases=rows)
    if args.json:
        from beadcol.common.tables import jsonable
        print(json.dumps(jsonable(out)))
        return 0
    sp = speed
    print(f"machine: {out['machine']}, {out['cpus']} cpus; one thread")
    print(f"speed: {sp['duration_s']:g}-s trace analysed in {sp['analysis_ms']:.1f} ms: "
          f"{sp['x_realtime']:.0f}x real time (reading the file alone {sp['read_x']:.0f}x); "
          f"stages ms {({k: round(v, 2) for k, v in sp['stages_ms'].items()})}")
    print(f"{'model':6} {'state':9} {'nuisance':8} {'SNR':>4} {'impacts':>7} {'missed':>6} "
          f"{'false':>5} {'err':>3} {'RMS us':>7} {'Tfl mean':>8} {'count':>6} branches")
    for r in rows:
        br = "-" if r["branches_ok"] is None else ("ok" if r["branches_ok"] else "WRONG")
        print(f"{r['model']:6} {r['state']:9} {r['nuisance']:8} {r['snr_db']:4.0f} {r['impacts']:7d} "
              f"{r['missed']:6d} {r['false']:5d} {r['errors']:3d} {r['rms_us']:7.1f} "
              f"{100 * r['tfl_mean_rel_max']:7.3f}% {100 * r['count_rel_max']:5.2f}% {br}")
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="beadcol bench audio", description=__doc__)
    register_args(p)
    return run(p.parse_args(argv))
