"""``beadcol bench audio``: the microphone analyser on a robustness matrix, both forward models.

Each case is a state, a nuisance and an SNR, rendered into a run folder with its ground
truth by each forward model: ``ours`` (:func:`beadcol.acoustics.synthesize_trace` with
:func:`beadcol.acoustics.synthetic.with_nuisances`) and ``lab``
(:func:`beadcol.acoustics.synthetic_lab.render_lab_trace`, written apart from the
analyser), printed side by side.  States (f = 25 Hz): an inelastic aluminium block's
landings, ``period1`` Gamma 3.0, ``period2`` 4.1, ``period2w`` 4.6 (its second branch
lands faintly), and ``chaotic``: the simulation of 10 beads (eps 0.9) at Gamma 5, whose
T_fl has no period.  Nuisances both models render: ``none``, ``mains`` (50 Hz and odd
harmonics, 3x the median impact peak in ours), ``drift``, ``echo``, ``bursts``,
``clip``, ``bits16``, ``fs100k`` and ``all``; the lab model's own switches alone:
``shaker_hum``, ``bead_clicks``, ``click_scatter``, ``band_pass``, ``coloured_noise``,
``clock_error``, ``drive_lag``.  Per case, over ``--draws`` draws: missed and false
plate impacts (a detection within 0.5 ms of a true impact matches it), runs the
analysis refused, the timing error's bias and jitter against the true impact times
(us; the lab's as the sound reaches the microphone), the T_fl mean's and count's
relative errors (worst draw), the branches where the truth is periodic, and the
issue's targets the case misses (:func:`targets_met`).  Speed: one trace analysed on
one thread (BLAS held to one), the stages' times from the analysis' ``on_stage``
hook, next to reading the same file.
"""
from __future__ import annotations

import argparse
import json
import math
import platform
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

STATES = {"period1": 3.0, "period2": 4.1, "period2w": 4.6, "chaotic": 5.0}
"""Gamma of each state: an inelastic block's landings (``block_collisions``), except
``chaotic``: the simulation of 10 beads (eps 0.9, plate 0.8), whose T_fl has no period."""


def _collisions(state, duration_s, rng, drive_phase_rad):
    """``(t_s, pair, v_rel_m_s, t_start_s, amplitude_mm, drive_phase_rad)`` of a state."""
    f = 25.0
    gamma = STATES[state]
    a_mm = gamma * 9.81 / (2 * math.pi * f) ** 2 * 1e3
    if state == "chaotic":
        from beadcol.fitting.sim_audio import simulate_collisions
        r = simulate_collisions(gamma, frequency_hz=f, duration_s=duration_s + 0.1, beads=10,
                                eps=0.9, eps_plate=0.8, seed=int(rng.integers(1 << 30)))
        c = r.log
        return c.t_s, c.pair, c.v_rel_m_s, r.t_start_s, a_mm, 0.0
    from beadcol.acoustics.synthetic import block_collisions
    log = block_collisions(f, a_mm, duration_s + 0.1, inflight_clicks=0.3,
                           drive_phase_rad=drive_phase_rad, rng=rng)
    return log.t_s, log.pair, log.v_rel_m_s, 0.0, a_mm, drive_phase_rad
NUISANCES = ("none", "mains", "drift", "echo", "bursts", "clip", "bits16", "fs100k", "all")
"""The nuisances both forward models render."""
LAB_ONLY = ("shaker_hum", "bead_clicks", "click_scatter", "band_pass", "coloured_noise",
            "clock_error", "drive_lag")
"""Nuisances of the lab model alone (its own switches, each alone)."""
ALL_NUISANCES = NUISANCES + LAB_ONLY


def register_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--snr-db", type=float, nargs="+", default=[40, 20, 10])
    parser.add_argument("--states", nargs="+", default=list(STATES), choices=list(STATES))
    parser.add_argument("--nuisances", nargs="+", default=list(ALL_NUISANCES),
                        choices=ALL_NUISANCES)
    parser.add_argument("--models", nargs="+", default=["ours", "lab"], choices=["ours", "lab"])
    parser.add_argument("--duration-s", type=float, default=4.0)
    parser.add_argument("--draws", type=int, default=1)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--speed-duration-s", type=float, default=10.0,
                        help="length of the trace timed for the throughput figure (s)")
    parser.add_argument("--repeats", type=int, default=7, help="timed repeats (median)")
    parser.add_argument("--fluidized", type=int, default=0, metavar="K",
                        help="run alone: K fresh traces per forward model and case (clean, all) "
                             "of the fit's fluidized column (fitting.calibration.AUDIO_REGIMES "
                             "steel-n5), scored against the simulation's impacts and flights")
    parser.add_argument("--fluidized-duration-s", type=float, default=10.0,
                        help="length of each --fluidized trace (s)")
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


CLIP_REL = 0.6
"""``clip``: the scope's full scale at this fraction of the impacts' median peak as recorded
(click, hum and DC offset together), and never below 1.1x the baseline's crest (hum and
offset): most impacts clip, the baseline does not -- a full scale below the baseline's crest
is a trace at one rail, nothing a person could read."""
_HUM_ALL = 3.0 * (1 + 1 / 3 + 1 / 5 + 1 / 7) + 2.0
"""Peak of the mains hum and drift of ``all`` (x the median impact peak): its full scale
is 0.6 of the median impact peak above them and the shaker's hum and offset."""


def _clipping(tr, nuisance):
    """The first model's trace ``tr`` with the scope's full scale of ``clip`` or ``all``."""
    ref = tr.params["ref_peak_v"]
    base = tr.hum_v + tr.dc_offset_v
    crest = float(np.max(np.abs(base))) / ref
    if nuisance == "all":
        rel = CLIP_REL + crest + _HUM_ALL
    else:
        fs = tr.sample_rate_hz
        on = np.round(tr.impact_onsets_s * fs).astype(np.int64)
        on = on[(on >= 0) & (on + int(1e-3 * fs) < base.size)]
        w = on[:, None] + np.arange(int(1e-3 * fs))
        peak = np.max(np.abs(base[w] + tr.clean_v[w]), axis=1) / ref
        rel = max(CLIP_REL * float(np.median(peak)), 1.1 * crest)
    return replace(tr, params={**tr.params, "clip_rel": rel})


def _render_ours(folder, state, nuisance, snr_db, duration_s, rng):
    from beadcol.acoustics.synthetic import Nuisances, synthesize_trace, with_nuisances
    f = 25.0
    t, pair, v, t0, a_mm, phase = _collisions(state, duration_s, rng, 0.7)
    kw = dict(sample_rate_hz=100_000.0 if nuisance in ("fs100k", "all") else 50_000.0)
    tr = synthesize_trace(t, pair, v, frequency_hz=f, amplitude_mm=a_mm,
                          snr_db=snr_db, t_start_s=t0, duration_s=duration_s,
                          drive_phase_rad=phase, drive_channel=False, rng=rng, **kw)
    nu = Nuisances(mains_rel=3.0 if nuisance in ("mains", "all") else 0.0,
                   drift_rel=2.0 if nuisance in ("drift", "all") else 0.0,
                   echo_delay_s=12e-3, echo_gain=0.4 if nuisance in ("echo", "all") else 0.0,
                   bursts_per_s=2.0 if nuisance in ("bursts", "all") else 0.0)
    if nuisance in ("clip", "all"):
        tr = _clipping(tr, nuisance)
    tr = with_nuisances(tr, nu, rng=rng)
    tr.write_run(folder, bits=16 if nuisance in ("bits16", "all") else 8)
    t_imp = tr.impact_onsets_s
    t_imp = t_imp[(t_imp >= 0) & (t_imp < duration_s)]  # (the log runs on past the end)
    return t_imp, np.diff(t_imp)


LAB_NAMES = {"none": "clean", "mains": "mains_hum", "drift": "dc_drift", "echo": "echo",
             "bursts": "bursts", "clip": "clipping", "bits16": "quantisation", "fs100k": "clean",
             "all": "all"}
"""The lab model's case for each nuisance of the matrix (``fs100k``: clean, at 100 kHz)."""


def _render_lab(folder, state, nuisance, snr_db, duration_s, rng):
    """The lab forward model's trace of a state's collisions (10 aluminium beads): the
    truth's impact times as they reach the microphone (its acoustic delay is a fixed
    offset no trace can reveal; ``T_fl`` is unaffected)."""
    from beadcol.acoustics import synthetic_lab as lab
    nu = lab.lab_case(LAB_NAMES.get(nuisance, nuisance))
    t, pair, v, t0, a_mm, _ = _collisions(state, duration_s, rng, 0.0)
    truth = lab.render_lab_trace(folder, t, np.where(pair == 0, "plate", "bead"), v, beads=10,
                                 bead_diameter_mm=3.0, frequency_hz=25.0, amplitude_mm=a_mm,
                                 duration_s=duration_s, t_start_s=t0,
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
    return dict(missed=missed, false=false, impacts=int(len(t_true)), errors_s=e,
                tfl_mean_rel=abs(res.flight_time_mean_s / m_true - 1) if tfl_true.size else float("nan"),
                count_rel=abs(res.flight_times_s.size / max(tfl_true.size, 1) - 1),
                branches_ok=br_ok)


MODELS = {"ours": _render_ours, "lab": _render_lab}


def evaluate_case(model: str, state: str, nuisance: str, snr_db: float, *, draws: int,
                  duration_s: float, seed: int, folder: Path) -> dict | None:
    """Render ``draws`` traces of one case with ``model``, analyse each, and score them
    against the truth; None when the model has no such nuisance.

    Returns a dict: ``impacts``, ``missed``, ``false`` (summed), ``errors`` (runs the
    analysis refused), ``rms_us`` / ``bias_us`` / ``jitter_us`` of the matched impacts'
    timing errors, the largest ``tfl_mean_rel`` and ``count_rel`` over the draws, and
    ``branches_ok`` (None where the truth is not periodic).
    """
    from beadcol import acoustics
    from beadcol.common.errors import BeadcolError
    if model == "ours" and nuisance not in NUISANCES:
        return None
    acc = dict(missed=0, false=0, impacts=0, errors=0, e=[], tfl=[], cnt=[], br=[])
    for k in range(draws):
        rng = np.random.default_rng([seed, k, int(snr_db * 10), ALL_NUISANCES.index(nuisance),
                                     list(STATES).index(state)])
        d = Path(folder) / f"{model}-{state}-{nuisance}-{snr_db:g}-{k}"
        t_true, tfl_true = MODELS[model](d, state, nuisance, snr_db, duration_s, rng)
        try:
            res = acoustics.analyse_run(d)
        except BeadcolError:
            acc["errors"] += 1
            acc["missed"] += len(t_true)
            acc["impacts"] += len(t_true)
            continue
        s = _score(res, t_true, tfl_true)
        for key in ("missed", "false", "impacts"):
            acc[key] += s[key]
        acc["e"].append(s["errors_s"])
        acc["tfl"].append(s["tfl_mean_rel"])
        acc["cnt"].append(s["count_rel"])
        if s["branches_ok"] is not None:
            acc["br"].append(s["branches_ok"])
    e = np.concatenate(acc["e"]) if acc["e"] else np.zeros(0)
    nan = float("nan")
    return dict(model=model, state=state, nuisance=nuisance, snr_db=snr_db, draws=draws,
                impacts=acc["impacts"], missed=acc["missed"], false=acc["false"],
                errors=acc["errors"],
                rms_us=1e6 * float(np.sqrt(np.mean(e ** 2))) if e.size else nan,
                bias_us=1e6 * float(np.mean(e)) if e.size else nan,
                jitter_us=1e6 * float(np.std(e)) if e.size > 1 else nan,
                tfl_mean_rel_max=max(acc["tfl"]) if acc["tfl"] else nan,
                count_rel_max=max(acc["cnt"]) if acc["cnt"] else nan,
                branches_ok=(all(acc["br"]) if acc["br"] else None))


def targets_met(row: dict) -> list[str]:
    """The issue's targets a case misses (empty: all met): at >= 20 dB no missed and no
    false impacts, at lower SNR at most 1 % missed and none false; the T_fl mean
    within 0.5 % and the count within 2 %; the branches right where the truth is
    periodic; timing <= 10 us RMS at 20 dB and above."""
    bad = []
    if row["snr_db"] >= 20:
        if row["missed"] or row["false"]:
            bad.append("detection")
        if not row["rms_us"] <= 10.0:
            bad.append("timing")
    elif row["missed"] > 0.01 * row["impacts"] or row["false"]:
        bad.append("detection")
    if not (row["tfl_mean_rel_max"] <= 0.005 and row["count_rel_max"] <= 0.02):
        bad.append("T_fl")
    if row["branches_ok"] is False:
        bad.append("branches")
    return bad


def _speed(duration_s, repeats, seed):
    """Throughput on one trace (50 kHz, 8 bit, period 2, 20 dB): audio s per wall s, and
    each stage's median time from the analysis' ``on_stage`` hook; the same in CPU time
    of this thread (``time.thread_time``: what the other processes of a shared machine
    take from it does not count), the stages' read at each call of the hook."""
    from beadcol import acoustics
    from beadcol.acoustics.traces import open_trace
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp) / "speed"
        _render_ours(d, "period2", "none", 20.0, duration_s, np.random.default_rng(seed))
        acoustics.analyse_run(d)  # warm-up: numba cache, imports
        t_an, t_rd, stages, t_cpu, stages_cpu = [], [], [], [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            tr = open_trace(d / "mic.wav")
            tr.read_channel(0)
            t_rd.append(time.perf_counter() - t0)
            got: dict[str, float] = {}
            cpu: dict[str, float] = {}
            last = [0.0]

            def hook(name, sec):
                now = time.thread_time()
                got[name] = got.get(name, 0.0) + sec
                cpu[name] = cpu.get(name, 0.0) + now - last[0]
                last[0] = now
            t0, last[0] = time.perf_counter(), time.thread_time()
            c0 = last[0]
            r = acoustics.analyse_run(d, on_stage=hook)
            r.to_dict()
            t_cpu.append(time.thread_time() - c0)
            t_an.append(time.perf_counter() - t0)
            stages.append(got)
            stages_cpu.append(cpu)
    med, med_cpu = float(np.median(t_an)), float(np.median(t_cpu))
    return dict(duration_s=duration_s, analysis_ms=med * 1e3, x_realtime=duration_s / med,
                read_x=duration_s / float(np.median(t_rd)),
                stages_ms={k: 1e3 * float(np.median([s.get(k, 0.0) for s in stages]))
                           for k in stages[0]},
                analysis_cpu_ms=med_cpu * 1e3, x_realtime_cpu=duration_s / med_cpu,
                stages_cpu_ms={k: 1e3 * float(np.median([s.get(k, 0.0) for s in stages_cpu]))
                               for k in stages_cpu[0]})


def _cell(r):
    if r is None:
        return f"{'(not rendered)':>44}"
    br = "-" if r["branches_ok"] is None else ("ok" if r["branches_ok"] else "WRONG")
    miss = targets_met(r)
    return (f"{r['missed']:4d}/{r['impacts']:<4d}{r['false']:4d}{r['errors']:2d} "
            f"{r['bias_us']:6.0f}{r['jitter_us']:6.0f} {100 * r['tfl_mean_rel_max']:6.2f}"
            f"{100 * r['count_rel_max']:5.1f} {br:5} {'ok' if not miss else ','.join(miss)}")


FLUIDIZED_TOL_S = 1e-3
"""A detection within this (s) of a simulated impact matches it, in the fluidized study: its
landings follow other collisions by a millisecond or less, so a detection matched more
tightly would count timing as detection."""


def _recorded_impacts(folder: Path) -> np.ndarray:
    """The plate impacts' onsets as the forward model recorded them (s, the trace's time
    base: a recorder's clock error and the sound's delay included), from its truth files:
    ``truth.csv``'s ``t_onset_trace_s`` (:mod:`beadcol.acoustics.synthetic`) or
    ``truth.json``'s ``impacts.onset_s`` (:mod:`beadcol.acoustics.synthetic_lab`)."""
    import pandas as pd
    t = pd.read_csv(Path(folder) / "truth.csv")
    if "t_onset_trace_s" in t.columns:
        return t["t_onset_trace_s"][t["impact"].astype(bool)].to_numpy(float)
    return np.asarray(json.loads((Path(folder) / "truth.json").read_text())["impacts"]["onset_s"],
                      float)


def fluidized(k: int, duration_s: float, seed: int, folder: Path) -> list[dict]:
    """``k`` fresh traces per forward model and case (``clean``, ``all``) of the fit's
    fluidized column (``steel-n5``: 5 beads at Gamma 3.6, eps uniform in [0.88, 0.94], SNR
    uniform in [20, 40] dB), each simulated, rendered by :func:`beadcol.fitting.sim_audio.
    render_trace` and analysed by :func:`beadcol.acoustics.analyse_run`.  One dict per
    trace: ``model``, ``case``, ``draw``, ``eps``, ``snr_db``, ``impacts`` (simulated),
    ``missed``, ``false`` (within :data:`FLUIDIZED_TOL_S`) and ``tfl_mean_rel`` (the mean
    T_fl read over the simulation's, less 1); the impacts are the forward model's as
    recorded (:func:`_recorded_impacts`)."""
    from beadcol import acoustics
    from beadcol.fitting.calibration import AUDIO_REGIMES
    from beadcol.fitting.sim_audio import render_trace, simulate_collisions
    reg = AUDIO_REGIMES["steel-n5"]
    out = []
    for mi, (model, renderer) in enumerate((("ours", "synthetic"), ("lab", "synthetic_lab"))):
        for ci, case in enumerate(("clean", "all")):
            for j in range(k):
                rng = np.random.default_rng([seed, j, mi, ci, 5])
                eps, snr = float(rng.uniform(*reg["eps_truth"])), float(rng.uniform(20.0, 40.0))
                run = simulate_collisions(reg["gamma"], frequency_hz=reg["frequency_hz"],
                                          duration_s=duration_s, beads=reg["beads"], eps=eps,
                                          diameter_m=reg["diameter_mm"] * 1e-3,
                                          transient_periods=200,
                                          seed=int(rng.integers(1 << 31)))
                d = Path(folder) / f"fluidized-{model}-{case}-{j}"
                render_trace(d, run, renderer, beads=reg["beads"],
                             diameter_m=reg["diameter_mm"] * 1e-3, snr_db=snr, case=case,
                             rng=rng)
                r = acoustics.analyse_run(d)
                t_true = _recorded_impacts(d)
                _, missed, false = _match(r.impact_times_s, t_true, tol=FLUIDIZED_TOL_S)
                out.append(dict(model=model, case=case, draw=j, eps=eps, snr_db=snr,
                                impacts=int(t_true.size), missed=missed,
                                false=false, tfl_mean_rel=float(
                                    r.flight_time_mean_s / np.mean(run.flight_times_s) - 1)))
    return out


def _run_fluidized(args) -> int:
    from threadpoolctl import threadpool_limits
    with threadpool_limits(1), tempfile.TemporaryDirectory() as tmp:
        rows = fluidized(args.fluidized, args.fluidized_duration_s, args.seed, Path(tmp))
    if args.json:
        from beadcol.common.tables import jsonable
        print(json.dumps(jsonable({"fluidized": rows})))
        return 0
    print(f"fluidized column (steel-n5), {args.fluidized} trace(s) of "
          f"{args.fluidized_duration_s:g} s per model and case; missed and false within "
          f"{FLUIDIZED_TOL_S * 1e3:g} ms of the impacts as recorded")
    for model in ("ours", "lab"):
        for case in ("clean", "all"):
            g = [r for r in rows if r["model"] == model and r["case"] == case]
            n = sum(r["impacts"] for r in g)
            e = 100 * np.abs([r["tfl_mean_rel"] for r in g])
            print(f"  {model:4} {case:5}: missed {100 * sum(r['missed'] for r in g) / n:5.1f} %, "
                  f"false {100 * sum(r['false'] for r in g) / n:5.1f} % of {n}; mean T_fl "
                  f"error median {np.median(e):.1f} %, largest {e.max():.1f} %")
    return 0


def run(args) -> int:
    if args.fluidized:
        return _run_fluidized(args)
    from threadpoolctl import threadpool_limits
    rows = []
    with threadpool_limits(1), tempfile.TemporaryDirectory() as tmp:
        speed = _speed(args.speed_duration_s, args.repeats, args.seed)
        for state in args.states:
            for nu in args.nuisances:
                for snr in args.snr_db:
                    for model in args.models:
                        r = evaluate_case(model, state, nu, snr, draws=args.draws,
                                          duration_s=args.duration_s, seed=args.seed,
                                          folder=Path(tmp))
                        if r is not None:
                            r["targets_missed"] = targets_met(r)
                            rows.append(r)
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
    print(f"speed, CPU time of this thread: {sp['analysis_cpu_ms']:.1f} ms, "
          f"{sp['x_realtime_cpu']:.0f}x real time; stages ms "
          f"{({k: round(v, 2) for k, v in sp['stages_cpu_ms'].items()})} (read: from the "
          "call, with experiment.toml)")
    print(f"{args.draws} draw(s) of {args.duration_s:g} s per case; per model: missed/impacts, "
          "false, refused runs, timing bias and jitter (us), T_fl mean and count error (%, "
          "worst draw), branches, targets")
    head = f"{'miss/imp':>9}{'fal':>4}{'er':>3}{'bias':>7}{'jit':>6}{'Tfl%':>7}{'cnt%':>5} {'br':5} targets"
    print(f"{'state':9} {'nuisance':11} {'SNR':>4} | " + " | ".join(
        f"{m + ': ' + head}" for m in args.models))
    by = {}
    for r in rows:
        by[(r["state"], r["nuisance"], r["snr_db"], r["model"])] = r
    for state in args.states:
        for nu in args.nuisances:
            for snr in args.snr_db:
                cells = [_cell(by.get((state, nu, snr, m))) for m in args.models]
                print(f"{state:9} {nu:11} {snr:4.0f} | " + " | ".join(
                    f"{' ' * (len(m) + 2)}{c}" for m, c in zip(args.models, cells)))
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="beadcol bench audio", description=__doc__)
    register_args(p)
    return run(p.parse_args(argv))
