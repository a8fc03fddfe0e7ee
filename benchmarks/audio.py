"""``beadcol bench audio``: the microphone analyser against ground truth and librosa.

For each SNR, one synthetic period-2 run (the demo's parameters: the event-driven
simulation of an aluminium column, N = 10, eps = 0.6, f = 25 Hz, Gamma = 4.1 or ``--gamma``, its
collision log after the transient rendered by :func:`acoustics.synthesize_trace`
at 50 kHz, 8 bit, hum, DC offset, drive channel) is written as
a run folder and analysed by :func:`acoustics.analyse_run`; the same microphone
samples go to librosa's onset detection, set up for clicks (:data:`LIBROSA_SETTINGS`:
``onset_strength`` -- mel spectral flux -- with a 2.56 ms window (``n_fft`` 128 at
50 kHz, not the 41 ms default), hop 16 samples = 0.32 ms, 16 mel bands from 1 kHz;
``onset_detect`` backtracked, peak-picking ``delta`` 0.2, ``wait`` one chatter gap;
chosen as the fewest missed + false impacts at 20 dB over a small grid: ``n_fft``
64-512, hop 8-32, ``delta`` 0.07-0.5), whose onsets are grouped by the same
chatter rule (:func:`common.impacts.group_impacts`, gap 0.1/f).  Reported per case:

* impact-timing error against the true impact times -- the collision instants
  of the log (the middle of each contact) at the microphone, which the analyser
  estimates as the template's strike time -- as RMS, median (common offset) and
  RMS about the median (jitter), in us;
* ``T_fl`` error (RMS, us) -- what the flight times see;
* missed and false plate impacts (a detection within 0.5 ms of a true impact
  matches it);
* what can be detected at all: each true landing's oracle matched-filter SNR z
  (:meth:`acoustics.SyntheticTrace.oracle_z`: exact waveform and time known) --
  the weakest (``oracle_z_min``), the expected misses of that oracle deciding
  landing by landing at 1 % false alarms per trace (``oracle_missed_expected``,
  :func:`acoustics.synthetic.oracle_missed`), and the oracle z of each landing the
  analyser missed (``missed_oracle_z``) -- at 10 dB a period-2 state's weak branch
  can lie at z 3-4, where no detector finds every landing without false ones --
  and that oracle's decisions on this very noise draw
  (:meth:`acoustics.SyntheticTrace.oracle_statistic`): the landings it misses
  (``oracle_missed``: the noise cancelled them) and the landings the analyser missed
  although the oracle found them (``missed_oracle_found``: the misses that are the
  analyser's, not the noise's);
* each true landing's own SNR, ``20 log10(peak / noise RMS)`` with its own peak
  (:meth:`acoustics.SyntheticTrace.impact_snr_db`; the trace's ``--snr-db`` uses the
  median landing's peak, and a period-2 state's weak branch lies up to ~7 dB below
  it): the weakest (``own_snr_db_min``), how many landings reach 10 dB
  (``impacts_own_snr_ge``), the missed ones' own SNR (``missed_own_snr_db``) and how
  many missed landings were at 10 dB or more of their own (``missed_own_snr_ge``);
* with ``--draws N``: missed and false landings summed over N independent noise
  draws of each case and the number of traces with any (rates per trace, which one
  draw per case cannot give: the cases of nearby ``--seed`` values share noise draws);
* throughput: seconds of audio per wall second (median of ``--repeats`` timed
  runs, after a warm-up run, so numba compilation is excluded and its cache warm),
  reading the WAV and forming the ``--json`` object (``FlightTimeResult.to_dict``)
  included -- the impact and click DataFrames are built on first access, so a
  script that reads them pays ~0.5 ms each on top; beside it the bare read of the same file (open and
  decode every channel to float64, same process, median of as many repeats);
  ``x realtime`` is one trace at a time (the analysis' own threads on the cores),
  ``batch x`` a batch of them, one single-threaded analysis per core in worker
  processes (:func:`acoustics.analyse_runs`, ``--workers``; the same results to the
  bit) -- how a bifurcation diagram's runs, ``--draws`` and fits are analysed.

librosa is a benchmark-only extra (``pip install -e '.[bench]'``).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np


def register_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--snr-db", type=float, nargs="+", default=[40, 30, 20, 15, 10],
                        help="SNRs to test (dB; default 40 30 20 15 10)")
    parser.add_argument("--duration-s", type=float, default=10.0,
                        help="length of each synthetic trace (s, default 10)")
    parser.add_argument("--sample-rate-hz", type=float, default=50_000.0)
    parser.add_argument("--repeats", type=int, default=3, help="timed repeats (median)")
    parser.add_argument("--seed", type=int, default=20261214,
                        help="seed of the clean render; case k (the k-th --snr-db) draws its "
                             "noise from seed + 1 + k, so seeds less than 6 apart share "
                             "noise draws -- space them for independent cases, or use "
                             "--draws")
    parser.add_argument("--draws", type=int, default=1,
                        help="analyse each SNR case over this many independent noise draws "
                             "(the first is the timed one; the others from "
                             "default_rng([seed, k, j])) and report missed and false "
                             "landings summed over them and the traces with any (default "
                             "1; e.g. --gamma 5.3 --duration-s 6 --snr-db 10 --draws 200 "
                             "for false-alarm rates per trace; Ctrl-C keeps the draws done)")
    parser.add_argument("--gamma", type=float, default=None,
                        help="simulate the column at this Gamma instead of the demo's 4.1 "
                             "(the demo's other parameters; e.g. 4.3 or 4.6 for the "
                             "period-2 states whose weak branch is fainter)")
    parser.add_argument("--workers", type=int, default=None,
                        help="worker processes of the batch figure and of --draws "
                             "(acoustics.analyse_runs; default: the cores; 1: no batch "
                             "figure, draws analysed one after the other)")
    parser.add_argument("--no-librosa", action="store_true", help="skip the librosa comparison")
    parser.add_argument("--stages", action="store_true",
                        help="also time the analysis' stages (per thread: CPU and wall ms per "
                             "analysis, over the repeats) and the whole analysis with every "
                             "pool call run in the calling thread ('inline')")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _match(det, truth, tol=0.5e-3):
    """Errors of the matched detections, the missed-truth mask, the false count."""
    det = np.sort(np.asarray(det, float))
    used = np.zeros(det.size, bool)
    err, missed = [], np.zeros(len(truth), bool)
    for i, t in enumerate(truth):
        if det.size == 0:
            missed[i] = True
            continue
        j = int(np.argmin(np.abs(det - t)))
        if abs(det[j] - t) <= tol and not used[j]:
            used[j] = True
            err.append(det[j] - t)
        else:
            missed[i] = True
    return np.asarray(err), missed, int((~used).sum())


def _scores(det, truth_onsets, truth_tfl, oracle_z=None, own_snr_db=None, oracle_found=None):
    err, missed_mask, false = _match(det, truth_onsets)
    missed = int(missed_mask.sum())
    out = {"missed": missed, "false": false, "matched": int(err.size)}
    if oracle_z is not None:  # (the oracle's SNR of the landings missed, weakest first)
        out["missed_oracle_z"] = sorted(float(round(v, 2)) for v in oracle_z[missed_mask])
    if own_snr_db is not None:  # (the missed landings' own SNR, and those at >= OWN_SNR_DB)
        out["missed_own_snr_db"] = sorted(float(round(v, 2)) for v in own_snr_db[missed_mask])
        out["missed_own_snr_ge"] = int(np.count_nonzero(missed_mask & (own_snr_db >= OWN_SNR_DB)))
    if oracle_found is not None:  # (missed, though the oracle found them in this draw)
        out["missed_oracle_found"] = int(np.count_nonzero(missed_mask & oracle_found))
    if err.size:
        out.update(rms_us=float(np.sqrt(np.mean(err ** 2)) * 1e6),
                   offset_us=float(np.median(err) * 1e6),
                   jitter_us=float(np.sqrt(np.mean((err - np.median(err)) ** 2)) * 1e6))
    else:
        out.update(rms_us=float("nan"), offset_us=float("nan"), jitter_us=float("nan"))
    d = np.sort(np.asarray(det))
    if missed == 0 and false == 0 and d.size == truth_onsets.size:
        out["tfl_rms_us"] = float(np.sqrt(np.mean((np.diff(d) - truth_tfl) ** 2)) * 1e6)
    else:
        out["tfl_rms_us"] = float("nan")
    return out


OWN_SNR_DB = 10.0
"""The landings counted apart by their own SNR (:meth:`acoustics.SyntheticTrace.impact_snr_db`):
``missed_own_snr_ge`` counts the missed ones at or above it (the issue's "10 dB and above"
read landing by landing)."""

LIBROSA_SETTINGS = {"n_fft": 128, "hop_length": 16, "n_mels": 16, "fmin": 1000.0,
                    "backtrack": True, "delta": 0.2}
"""librosa onset settings for clicks at 50 kHz (window and hop scale with the rate)."""


def _librosa_impacts(x, fs, gap_s, settings=None):
    import warnings
    import librosa
    from beadcol.common.impacts import group_impacts
    st = dict(LIBROSA_SETTINGS, **(settings or {}))
    scale = fs / 50_000.0
    n_fft = max(16, int(round(st["n_fft"] * scale)))
    hop = max(1, int(round(st["hop_length"] * scale)))
    y = (x - np.median(x)).astype(np.float32)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # (empty mel filters at the band edges)
        env = librosa.onset.onset_strength(y=y, sr=fs, hop_length=hop, n_fft=n_fft,
                                           n_mels=st["n_mels"], fmin=st["fmin"], fmax=fs / 2)
        on = librosa.onset.onset_detect(onset_envelope=env, sr=fs, hop_length=hop,
                                        backtrack=st["backtrack"], units="time",
                                        delta=st["delta"],
                                        wait=max(1, int(gap_s * fs / hop)))
    on = np.sort(np.asarray(on, float))
    return on[group_impacts(on, gap_s)] if on.size else on


STAGES = (("beadcol.acoustics.flight_times", "read_experiment"), ("beadcol.acoustics.flight_times", "open_trace"),
          ("beadcol.acoustics.flight_times", "fit_reference_phase"), ("beadcol.acoustics.onsets", "detection_band"),
          ("beadcol.acoustics.onsets", "block_scale"), ("beadcol.acoustics.onsets", "detect_onsets_block"),
          ("beadcol.acoustics.flight_times", "detect_onsets"), ("beadcol.acoustics.flight_times", "classify_clicks"),
          ("beadcol.acoustics.locked", "fold_trace"), ("beadcol.acoustics.locked", "detect_locked_impacts"),
          ("beadcol.acoustics.flight_times", "_add_locked_impacts"),
          ("beadcol.acoustics.flight_times", "refine_impact_times"),
          ("beadcol.acoustics.flight_times", "template_impact_time"))
"""Functions ``--stages`` times (module, name): the analysis' stages, nested."""


def _time_stages(folder, repeats: int) -> dict:
    """Per stage and thread: calls, CPU and wall ms per analysis (``--stages``); and the
    analysis' wall time threaded and with every pool call inline (medians)."""
    import functools
    import importlib
    import threading
    from collections import defaultdict
    from beadcol import acoustics
    import beadcol.acoustics.onsets as onsets
    rec = defaultdict(list)
    saved = []

    def wrap(mod, name):
        fn = getattr(mod, name)

        @functools.wraps(fn)
        def timed(*a, **kw):
            t0, c0 = time.perf_counter(), time.thread_time()
            try:
                return fn(*a, **kw)
            finally:
                thread = "main" if threading.current_thread() is threading.main_thread() else "pool"
                rec[(name, thread)].append((time.thread_time() - c0, time.perf_counter() - t0))
        saved.append((mod, name, fn))
        setattr(mod, name, timed)

    def walls():
        acoustics.analyse_run(folder)
        w = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            acoustics.analyse_run(folder).to_dict()
            w.append(time.perf_counter() - t0)
        return float(np.median(w) * 1e3)

    out = {}
    try:
        for modname, name in STAGES:
            wrap(importlib.import_module(modname), name)
        acoustics.analyse_run(folder)
        rec.clear()
        out["wall_ms"] = walls()
        n_runs = repeats + 1
        out["stages"] = [{"stage": k[0], "thread": k[1], "calls": len(v) / n_runs,
                          "cpu_ms": float(np.sum([x[0] for x in v]) / n_runs * 1e3),
                          "wall_ms": float(np.sum([x[1] for x in v]) / n_runs * 1e3)}
                         for k, v in rec.items()]
        pool = onsets._pool
        onsets._pool = lambda workers: onsets._InlineExecutor()
        try:
            out["inline_wall_ms"] = walls()
        finally:
            onsets._pool = pool
    finally:
        for mod, name, fn in saved:
            setattr(mod, name, fn)
    return out


def _oracle_found(tr) -> np.ndarray:
    """Which landings the oracle finds in this draw: its statistic
    (:meth:`acoustics.SyntheticTrace.oracle_statistic`) at or above its threshold at 1 %
    false alarms per trace (:func:`acoustics.synthetic.oracle_threshold`)."""
    from beadcol.acoustics.synthetic import oracle_threshold
    t = tr.oracle_statistic()
    return t >= oracle_threshold(t.size)


def _batch_x_realtime(folder, duration_s, workers, repeats):
    """Seconds of audio per wall second of a batch: the same run folder analysed
    ``max(8 workers, 2 repeats)`` times by :func:`acoustics.analyse_runs` (``workers``
    processes, one single-threaded analysis each; the ``--json`` object formed of every
    result), median of 3 batches after a warm-up one (which starts the workers)."""
    from beadcol.acoustics.batch import analyse_runs
    n = max(8 * workers, 2 * repeats)
    analyse_runs([folder] * (2 * workers), workers=workers)
    walls = []
    for _ in range(3):
        t0 = time.perf_counter()
        for r in analyse_runs([folder] * n, workers=workers):
            r.to_dict()
        walls.append(time.perf_counter() - t0)
    return float(n * duration_s / np.median(walls))


def _over_draws(base, snr, seed, k, n_draws, folder, first, first_found, truth_on,
                oracle_per_draw, own_snr_db, workers=None):
    """Missed and false landings of case k over ``n_draws`` independent noise draws
    (draw 0: the timed case's, ``first``; draw j: ``default_rng([seed, k, j])``), each
    analysed as a run folder (by ``workers`` processes, :func:`acoustics.batch.
    iter_analyse_runs`).  Interrupted (Ctrl-C), the draws done are reported.  The
    oracle's expected misses are the timed draw's times the draws done (its z depend on
    the draw only through the scope's full scale, i.e. the 8-bit step: < 0.1 % at 10-40 dB);
    the landings' own SNR (``own_snr_db``) is the same in every draw (same noise RMS); the
    oracle's realised decisions are each draw's (:func:`_oracle_found`)."""
    from tqdm import tqdm
    from beadcol.acoustics.batch import iter_analyse_runs
    per = []  # (missed, false, missed at own SNR >= OWN_SNR_DB, oracle missed,
    #           missed though the oracle found them) per draw
    err = []
    def add(res, found):
        e, miss, false = _match(res.impacts["t_s"].to_numpy(), truth_on)
        per.append((int(miss.sum()), false,
                    int(np.count_nonzero(miss & (own_snr_db >= OWN_SNR_DB))),
                    int(np.count_nonzero(~found)), int(np.count_nonzero(miss & found))))
        err.append(e)
    add(first, first_found)  # (draw 0: the timed case's, its oracle decisions as scored)
    interrupted = False
    traces = {}  # (the draws written and not yet scored)

    def folders():
        for j in range(1, n_draws):
            traces[j] = tr = base.with_snr(snr, rng=np.random.default_rng([seed, k, j]))
            yield tr.write_run(folder / f"d{j}")
    try:
        with tqdm(total=n_draws - 1, desc=f"{snr:g} dB draws", unit="draw", leave=False) as bar:
            for j, res in enumerate(iter_analyse_runs(folders(), workers=workers), start=1):
                add(res, _oracle_found(traces.pop(j)))
                bar.update()
    except KeyboardInterrupt:
        interrupted = True
    m = np.asarray(per)
    e = np.concatenate(err) if err else np.zeros(0)
    return {"n": int(m.shape[0]), "interrupted": interrupted,
            "missed": int(m[:, 0].sum()), "false": int(m[:, 1].sum()),
            "missed_own_snr_ge": int(m[:, 2].sum()),
            "oracle_missed": int(m[:, 3].sum()),
            "missed_oracle_found": int(m[:, 4].sum()),
            "traces_with_missed": int(np.count_nonzero(m[:, 0])),
            "traces_with_false": int(np.count_nonzero(m[:, 1])),
            "false_draws": np.flatnonzero(m[:, 1]).tolist(),  # (j: default_rng([seed, k, j]))
            "rms_us": float(np.sqrt(np.mean(e ** 2)) * 1e6) if e.size else float("nan"),
            "oracle_missed_expected": float(oracle_per_draw * m.shape[0])}


def run(args) -> int:
    from beadcol import acoustics
    from beadcol.acoustics.synthetic import oracle_missed, synthesize_trace
    from beadcol.common.errors import ParameterError
    from beadcol.common.runfolder import G_M_S2
    acoustics.quiet()
    if args.duration_s <= 0.2 or args.repeats < 1:
        raise ParameterError("--duration-s must be > 0.2 and --repeats >= 1")
    n_draws = getattr(args, "draws", 1)
    if not n_draws >= 1:
        raise ParameterError(f"--draws: expected >= 1, got {n_draws}")
    have_librosa = not args.no_librosa
    if have_librosa:
        try:
            import librosa  # noqa: F401
        except ImportError:
            raise ParameterError("librosa is not installed: pip install -e '.[bench]' "
                                 "(or pass --no-librosa)") from None
    from beadcol.fitting.sim_audio import DEMO_SIM, simulate_collisions
    from beadcol.acoustics.batch import default_workers
    workers = default_workers() if args.workers is None else args.workers
    if not workers >= 1:
        raise ParameterError(f"--workers: expected >= 1, got {workers}")
    f = DEMO_SIM["frequency_hz"]
    gamma = DEMO_SIM["gamma"] if args.gamma is None else args.gamma
    if not gamma > 1:
        raise ParameterError(f"--gamma: expected > 1 (the block must take off), got {gamma}")
    run_sim = simulate_collisions(gamma, frequency_hz=f, duration_s=args.duration_s,
                                  beads=DEMO_SIM["beads"], eps=DEMO_SIM["eps"],
                                  eps_plate=DEMO_SIM["eps_plate"],
                                  diameter_m=DEMO_SIM["diameter_m"],
                                  transient_periods=DEMO_SIM["transient_periods"],
                                  seed=DEMO_SIM["sim_seed"])
    log = run_sim.log
    rng = np.random.default_rng(args.seed)
    base = synthesize_trace(log.t_s, log.pair, log.v_rel_m_s, frequency_hz=f,
                            amplitude_mm=log.amplitude_mm, sample_rate_hz=args.sample_rate_hz,
                            snr_db=20.0, t_start_s=run_sim.t_start_s,
                            duration_s=args.duration_s, drive_phase_rad=0.0, rng=rng)
    truth_on = base.impact_onsets_s
    truth_tfl = base.flight_times_s
    gap = 0.1 / f
    cases = []
    with tempfile.TemporaryDirectory() as tmp:
        for k, snr in enumerate(args.snr_db):
            tr = base.with_snr(float(snr), rng=np.random.default_rng(args.seed + 1 + k))
            d = tr.write_run(Path(tmp) / f"snr{snr:g}")
            acoustics.analyse_run(d)  # warm-up (numba cache, imports)
            walls = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                res = acoustics.analyse_run(d)
                res.to_dict()  # (what --json prints; the tables are built on access)
                walls.append(time.perf_counter() - t0)
            z = tr.oracle_z()
            own = tr.impact_snr_db()
            found = _oracle_found(tr)
            case = {"snr_db": float(snr), "impacts_true": int(truth_on.size),
                    "oracle_z_min": float(z.min()) if z.size else float("nan"),
                    "oracle_missed_expected": oracle_missed(z),
                    "own_snr_db_min": float(own.min()) if own.size else float("nan"),
                    "impacts_own_snr_ge": int(np.count_nonzero(own >= OWN_SNR_DB)),
                    "oracle_missed": int(np.count_nonzero(~found)),
                    "beadcol": _scores(res.impacts["t_s"].to_numpy(), truth_on, truth_tfl, z,
                                       own, found)}
            case["beadcol"]["x_realtime"] = float(tr.duration_s / np.median(walls))
            if workers > 1:
                case["beadcol"]["batch_x_realtime"] = _batch_x_realtime(d, tr.duration_s,
                                                                        workers, args.repeats)
            # baseline: opening and decoding the same file (every channel, float64), same process
            walls = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                acoustics.open_trace(d / "mic.wav").read()
                walls.append(time.perf_counter() - t0)
            case["read_x_realtime"] = float(tr.duration_s / np.median(walls))
            case["beadcol"]["branches_s"] = res.branches_s.tolist()
            if have_librosa:
                x = acoustics.open_trace(d / "mic.wav").read()[:, 0]
                _librosa_impacts(x[: int(args.sample_rate_hz)], args.sample_rate_hz, gap)
                walls = []
                for _ in range(args.repeats):
                    t0 = time.perf_counter()
                    x = acoustics.open_trace(d / "mic.wav").read()[:, 0]
                    li = _librosa_impacts(x, args.sample_rate_hz, gap)
                    walls.append(time.perf_counter() - t0)
                case["librosa"] = _scores(li, truth_on, truth_tfl, z, own, found)
                case["librosa"]["x_realtime"] = float(tr.duration_s / np.median(walls))
            if getattr(args, "stages", False):
                case["stages"] = _time_stages(d, args.repeats)
            if n_draws > 1:
                case["draws"] = _over_draws(base, float(snr), args.seed, k, n_draws,
                                            Path(tmp) / f"draws{snr:g}", res, found, truth_on,
                                            oracle_missed(z), own, workers)
            cases.append(case)
            if n_draws > 1 and case["draws"]["interrupted"]:
                break  # (Ctrl-C: report the cases done, this one's draws so far)
    machine = {"cpus": os.cpu_count(), "machine": platform.machine(),
               "processor": platform.processor() or platform.machine(),
               "python": platform.python_version()}
    out = {"duration_s": args.duration_s, "sample_rate_hz": args.sample_rate_hz,
           "librosa_settings": LIBROSA_SETTINGS if have_librosa else None,
           "gamma": gamma, "frequency_hz": f, "true_branches_s": base.branches_s().tolist(),
           "workers": workers,
           "machine": machine, "cases": cases}
    if args.json:
        from beadcol.fitting.cli import emit_json
        emit_json(out)
        return 0
    print(f"beadcol bench audio: {args.duration_s:g} s traces at {args.sample_rate_hz:g} Hz, "
          f"8 bit, simulated run (Gamma {gamma:g}, {len(base.branches_s())} T_fl branch(es), "
          f"f {f:g} Hz, {truth_on.size} impacts); "
          f"{machine['cpus']} CPUs ({machine['processor']}), medians of {args.repeats} runs")
    if have_librosa:
        print("librosa: " + ", ".join(f"{k} {v}" for k, v in LIBROSA_SETTINGS.items())
              + " (at 50 kHz; onsets grouped by the chatter gap)")
    hdr = (f"{'SNR dB':>6} | {'method':<8} | {'RMS us':>7} {'offset':>7} {'jitter':>7} "
           f"{'T_fl RMS':>8} | {'missed':>6} {'false':>5} | {'x realtime':>10} {'batch x':>7} | "
           f"{'read x':>7} | {'oracle z_min':>12} {'oracle missed':>13}")
    print(hdr)
    print("-" * len(hdr))
    for c in cases:
        for m in ("beadcol", "librosa"):
            if m not in c:
                continue
            s = c[m]
            print(f"{c['snr_db']:6g} | {m:<8} | {s['rms_us']:7.1f} {s['offset_us']:7.1f} "
                  f"{s['jitter_us']:7.1f} {s['tfl_rms_us']:8.1f} | {s['missed']:6d} "
                  f"{s['false']:5d} | {s['x_realtime']:10.0f} "
                  f"{s.get('batch_x_realtime', float('nan')):7.0f} | "
                  + (f"{c['read_x_realtime']:7.0f} | {c['oracle_z_min']:12.1f} "
                     f"{c['oracle_missed_expected']:13.2f}" if m == "beadcol" else f"{'':7} |"))
    missed = [(c["snr_db"], c["beadcol"]["missed_oracle_z"], c["beadcol"]["missed_own_snr_db"])
              for c in cases if c["beadcol"]["missed"]]
    print("oracle: each landing's matched-filter SNR z for an observer knowing its waveform and "
          "time (SyntheticTrace.oracle_z); 'oracle missed': how many such an observer, deciding "
          "landing by landing at 1 % false alarms per trace, misses on average "
          "(acoustics.synthetic.oracle_missed)")
    for snr, zs, own in missed:
        print(f"  beadcol's missed landings at {snr:g} dB have oracle z "
              + ", ".join(f"{v:.1f}" for v in zs[:12]) + (" ..." if len(zs) > 12 else "")
              + f"; own SNR {min(own):.1f}-{max(own):.1f} dB")
    for c in cases:
        print(f"  {c['snr_db']:g} dB: the oracle misses {c['oracle_missed']} in this draw; beadcol "
              f"missed {c['beadcol']['missed_oracle_found']} that the oracle found"
              + (f" (librosa {c['librosa']['missed_oracle_found']})" if "librosa" in c else ""))
    print("own SNR: each landing's 20 log10(peak / noise RMS) (SyntheticTrace.impact_snr_db; "
          "the trace's SNR takes the median landing's peak)")
    for c in cases:
        print(f"  {c['snr_db']:g} dB: weakest landing {c['own_snr_db_min']:.1f} dB, "
              f"{c['impacts_own_snr_ge']} of {c['impacts_true']} at >= {OWN_SNR_DB:g} dB; "
              f"missed among those: {c['beadcol']['missed_own_snr_ge']}"
              + (f" (librosa {c['librosa']['missed_own_snr_ge']})" if "librosa" in c else ""))
    for c in cases:
        if "draws" in c:
            dr = c["draws"]
            print(f"{c['snr_db']:g} dB over {dr['n']} noise draws"
                  + (" (interrupted)" if dr["interrupted"] else "")
                  + f": missed {dr['missed']} of {dr['n'] * c['impacts_true']} landings (in "
                  f"{dr['traces_with_missed']} traces; the oracle misses "
                  f"{dr['oracle_missed_expected']:.0f}), false {dr['false']} (in "
                  f"{dr['traces_with_false']} traces"
                  + (f": draws {dr['false_draws'][:10]}" if dr["false_draws"] else "")
                  + f"), RMS {dr['rms_us']:.1f} us; missed at own SNR >= {OWN_SNR_DB:g} dB: "
                  f"{dr['missed_own_snr_ge']}; the oracle's own decisions in these draws: "
                  f"{dr['oracle_missed']} missed, beadcol missed {dr['missed_oracle_found']} "
                  f"that it found")
    for c in cases:
        if "stages" not in c:
            continue
        st = c["stages"]
        print(f"\nstages at {c['snr_db']:g} dB (ms per analysis, totals over its calls; nested: "
              f"a stage includes those it calls; the pool's thread runs beside the main one): "
              f"wall {st['wall_ms']:.2f} ms (timers on), {st['inline_wall_ms']:.2f} ms with "
              f"every pool call inline")
        print(f"  {'stage':<24} {'thread':<6} {'calls':>5} {'CPU ms':>7} {'wall ms':>7}")
        for r in sorted(st["stages"], key=lambda r: -r["wall_ms"]):
            print(f"  {r['stage']:<24} {r['thread']:<6} {r['calls']:5.1f} {r['cpu_ms']:7.2f} "
                  f"{r['wall_ms']:7.2f}")
    return 0


def main(argv=None) -> int:  # pragma: no cover - convenience: python -m beadcol.benchmarks.audio
    p = argparse.ArgumentParser(prog="beadcol bench audio", description=__doc__.split("\n")[0])
    register_args(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
