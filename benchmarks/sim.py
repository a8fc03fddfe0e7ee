"""``beadcol bench sim``: speed and run-time-versus-error of the simulation.

Prints, for the issue's reference scenes, events per second (of wall time and of the
thread's CPU time: on a shared machine the wall time also counts the time the process
waited for a core), simulated periods per wall second and peak memory (tracemalloc of the Python-side allocations, which hold every
array the kernel touches); then h_cm and tau_D against a high-accuracy reference run as
v_c and the root tolerance vary.  Medians over --repeat runs, in one process, after a
warm-up run that compiles (or loads from cache) every kernel.
"""
from __future__ import annotations

import json
import os
import platform
import statistics
import tracemalloc

SCENES = [
    # name, N, eps, eps_p, gamma, f (Hz), periods
    ("N=10 fluidized (eps=0.92, Gamma=8)", 10, 0.92, 1.0, 8.0, 20.0, 20000),
    ("N=10 condensed (eps=0.6, Gamma=2.5)", 10, 0.6, 1.0, 2.5, 20.0, 20000),
    ("N=100 (eps=0.99, Gamma=8)", 100, 0.99, 1.0, 8.0, 20.0, 2000),
    ("N=1000 (eps=0.99, Gamma=8)", 1000, 0.99, 1.0, 8.0, 20.0, 100),
    ("N=10^4 (eps=0.99, Gamma=8)", 10000, 0.99, 1.0, 8.0, 20.0, 5),
    # from the stress ranges (X = 24): large cascades, some capped at 10^4 collisions
    ("N=73 stress case (eps=.67, eps_p=.45, G=142)", 73, 0.67, 0.45, 141.7, 17.0, 400),
]


def register_args(p) -> None:
    p.add_argument("--repeat", type=int, default=3, help="runs per scene (median; default 3)")
    p.add_argument("--quick", action="store_true", help="shorter runs")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")


def _baseline_ns_per_event(repeat: int) -> float:
    """The floor of the event loop: one elastic ball on a resting plate (closed-form events)."""
    from beadcol.sim import SimParams, simulate

    p = SimParams(beads=1, eps=1.0, eps_plate=1.0, amplitude_m=0.0, v_cut_m_s=0.0)
    walls, cpus = [], []
    for _ in range(repeat):
        r = simulate(p, periods=1e9, max_events=2_000_000, initial=([0.01], [0.0]))
        cpus.append(r.cpu_s / r.events)
        walls.append(r.wall_s / r.events)
    return 1e9 * statistics.median(walls), 1e9 * statistics.median(cpus)


def run(args) -> int:
    from beadcol.sim import SimParams, simulate

    simulate(SimParams.from_gamma(8.0, beads=3), periods=20, seed=0)  # warm the kernels
    scale = 0.1 if args.quick else 1.0
    load_1min = os.getloadavg()[0]
    base_ns, base_cpu_ns = _baseline_ns_per_event(args.repeat)
    rows = []
    for name, n, eps, eps_p, gam, f, per in SCENES:
        p = SimParams.from_gamma(gam, frequency_hz=f, beads=n, eps=eps, eps_plate=eps_p)
        walls, cpus, evs, bins, peaks = [], [], [], [], []
        for r in range(args.repeat):
            # (tracemalloc slows Python-side allocations only, none inside the kernel)
            tracemalloc.start()
            res = simulate(p, periods=max(per * scale, 2), seed=r)
            cpus.append(res.cpu_s)
            peaks.append(tracemalloc.get_traced_memory()[1])
            tracemalloc.stop()
            walls.append(res.wall_s)
            evs.append(res.events)
            bins.append(res.counts["binary_collisions"])
        w = statistics.median(walls)
        cpu = statistics.median(cpus)
        e = statistics.median(evs)
        b = statistics.median(bins)
        rows.append({"scene": name, "beads": n, "events": e, "wall_s": w,
                     "events_per_s": e / w, "periods_per_s": per * scale / w,
                     "ns_per_event": 1e9 * w / e, "ratio_to_baseline": 1e9 * w / e / base_ns,
                     "cpu_s": cpu, "events_per_cpu_s": e / cpu, "ns_per_event_cpu": 1e9 * cpu / e,
                     "binary_collisions_per_event": b / e,
                     "ns_per_binary_collision": 1e9 * w / max(b, 1),
                     "peak_mem_mib": max(peaks) / 2 ** 20})
    # run time versus error (N = 10, eps = 0.92, Gamma = 8 and the condensed scene)
    err_rows = []
    for name, n, eps, gam in (("fluidized", 10, 0.92, 8.0), ("condensed", 10, 0.6, 2.5)):
        base = SimParams.from_gamma(gam, frequency_hz=20.0, beads=n, eps=eps)
        per = 20000 * scale
        ref_p = base.replace(v_cut_m_s=base.v_cut / 100, root_tol=1e-14)
        ref = simulate(ref_p, periods=per, seed=0)
        # the statistical scale of the differences: the same reference run from another seed
        ref2 = simulate(ref_p, periods=per, seed=1)
        err_rows.append({"scene": name, "setting": "reference, seed 1", "wall_s": ref2.wall_s,
                         "wall_ratio_to_ref": ref2.wall_s / ref.wall_s,
                         "h_cm_rel_err": (ref2.dh_cm_m - ref.dh_cm_m) / ref.dh_cm_m,
                         "tau_d_rel_err": (ref2.tau_d_s - ref.tau_d_s) / ref.tau_d_s})
        for label, p in (("default", base),
                         ("v_c x10", base.replace(v_cut_m_s=base.v_cut * 10)),
                         ("v_c x100", base.replace(v_cut_m_s=base.v_cut * 100)),
                         ("v_c /10", base.replace(v_cut_m_s=base.v_cut / 10)),
                         ("root_tol 1e-9", base.replace(root_tol=1e-9)),
                         ("root_tol 1e-6", base.replace(root_tol=1e-6))):
            r = simulate(p, periods=per, seed=0)
            err_rows.append({"scene": name, "setting": label, "wall_s": r.wall_s,
                             "wall_ratio_to_ref": r.wall_s / ref.wall_s,
                             "h_cm_rel_err": (r.dh_cm_m - ref.dh_cm_m) / ref.dh_cm_m,
                             "tau_d_rel_err": (r.tau_d_s - ref.tau_d_s) / ref.tau_d_s})
    # energy drift, eps = eps_p = 1, plate at rest: the reference states' energy after 10^7
    # events (SimResult.final_energy_j_kg) against the initial energy
    drift_rows = []
    for n in (2, 10):
        import numpy as np
        pe = SimParams(beads=n, eps=1.0, eps_plate=1.0, amplitude_m=0.0, v_cut_m_s=0.0)
        z = (np.arange(n) + 1) * 2e-3
        v = np.random.default_rng(3).uniform(-1, 1, n)
        e0 = float(np.sum(0.5 * v ** 2 + pe.g_m_s2 * z))
        events = int(1e6 if args.quick else 1e7)
        r = simulate(pe, periods=1e9, transient_periods=0, max_events=events,
                     initial=(z + (np.arange(n) + 0.5) * pe.diameter_m, v))
        drift_rows.append({"beads": n, "events": r.events,
                           "energy_rel_drift": (r.final_energy_j_kg - e0) / e0})
    machine = f"{platform.machine()}, {platform.processor() or 'cpu'}, python {platform.python_version()}"
    if args.json:
        from beadcol.fitting.cli import emit_json
        emit_json({"machine": machine, "load_avg_1min": load_1min,
                   "baseline_ns_per_event": base_ns, "baseline_ns_per_event_cpu": base_cpu_ns,
                   "scenes": rows,
                   "error": err_rows, "energy_drift": drift_rows})
        return 0
    print(f"beadcol bench sim  (machine: {machine}; load {load_1min:.2f} at start; "
          f"medians of {args.repeat}; one core)")
    print(f"baseline: one elastic ball on a resting plate (closed-form events), "
          f"{base_ns:.0f} ns/event in this process ({base_cpu_ns:.0f} ns of CPU time)")
    print(f"{'scene':40s} {'events':>10s} {'Mevents/s':>10s} {'(CPU)':>7s} {'ns/event':>9s} "
          f"{'x base':>7s} {'coll/ev':>8s} {'ns/coll':>8s} {'periods/s':>10s} {'peak MiB':>9s}")
    for r in rows:
        print(f"{r['scene']:40s} {r['events']:10.0f} {r['events_per_s'] / 1e6:10.2f} "
              f"{r['events_per_cpu_s'] / 1e6:7.2f} "
              f"{r['ns_per_event']:9.0f} {r['ratio_to_baseline']:7.1f} "
              f"{r['binary_collisions_per_event']:8.1f} {r['ns_per_binary_collision']:8.0f} "
              f"{r['periods_per_s']:10.0f} {r['peak_mem_mib']:9.2f}")
    print("(an event is one pop of the event queue; a cluster collision is one event holding"
          " coll/ev binary collisions of its LRV cascade; Mevents/s of wall time, and of the"
          " thread's CPU time in brackets)")
    print("\nrun time vs error against a reference run (v_c/100, root_tol 1e-14), same seed;"
          " differences include the chaotic divergence of trajectories (statistical error):"
          " the row 'reference, seed 1' shows its size")
    print(f"{'scene':10s} {'setting':18s} {'wall ratio':>10s} {'h_cm-h0 err':>12s} {'tau_D err':>10s}")
    for r in err_rows:
        print(f"{r['scene']:10s} {r['setting']:18s} {r['wall_ratio_to_ref']:10.2f} "
              f"{100 * r['h_cm_rel_err']:11.2f}% {100 * r['tau_d_rel_err']:9.2f}%")
    print("\nenergy drift, eps = eps_p = 1, plate at rest (target 1e-12 over 10^7 events)")
    for r in drift_rows:
        print(f"  N={r['beads']:<3d} {r['events']:>10,d} events   relative drift {r['energy_rel_drift']:+.1e}")
    return 0
