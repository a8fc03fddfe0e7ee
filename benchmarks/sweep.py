"""``beadcol bench sweep``: a slice of the stability campaign, and its cost per event by scene class.

Runs the first --runs configurations of data/sweeps/stability.toml (random parameters over
the stress ranges, invariants checked every 2000 events) with --events events each, on
local workers (or --scheduler), and prints the wall time per event and the binary
collisions per event of each scene class (N below 10, 10..99, 100 and above; X below 1,
1..3.1, 3.1 and above, X of Eq. 13): a column with X above X_c condenses and each landing
is one event holding a cascade of up to 10^4 binary collisions.  The full campaign's
cost in core-hours is projected from the class costs and the classes' shares among the
spec's 50 000 configurations (known from the spec before anything runs).
"""
from __future__ import annotations

import math
import platform

N_EDGES = (0, 10, 100, math.inf)
X_EDGES = (-math.inf, 1.0, 3.1, math.inf)


def register_args(p) -> None:
    p.add_argument("--runs", type=int, default=24, help="configurations of the slice (default 24)")
    p.add_argument("--events", type=int, default=4000,
                   help="events per configuration (default 4000; the campaign: 20000)")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address (default: local)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")


def scene_class(beads: int, x: float) -> str:
    """The scene class of a configuration: its N band and X band."""
    n = next(f"N < {hi:g}" if lo == 0 else (f"N >= {lo:g}" if hi == math.inf
                                            else f"N {lo:g}..{hi - 1:g}")
             for lo, hi in zip(N_EDGES, N_EDGES[1:]) if lo <= beads < hi)
    xb = next(f"X < {hi:g}" if lo == -math.inf else (f"X >= {lo:g}" if hi == math.inf
                                                      else f"X {lo:g}..{hi:g}")
              for lo, hi in zip(X_EDGES, X_EDGES[1:]) if lo <= x < hi)
    return f"{n}, {xb}"


def run(args) -> int:
    import pandas as pd
    from importlib.resources import files
    from beadcol.fitting.sweep import expand, resolve_params, run_sweep, load_spec
    import tomllib

    path = files("beadcol.data").joinpath("sweeps/stability.toml")
    raw = tomllib.loads(path.read_text())
    full = expand(raw, source=str(path))
    per_config = float(raw["sweep"]["max_events"])
    shares = pd.Series([scene_class(p.beads, p.x_dissipation)
                        for p in map(resolve_params, full.runs)]).value_counts(normalize=True)
    sl = dict(raw)
    sl["sweep"] = {**raw["sweep"], "max_events": args.events}
    spec = expand(sl, source=str(path))
    spec = type(spec)(name=spec.name, settings=spec.settings, runs=spec.runs[:args.runs],
                      source=spec.source)
    res = run_sweep(spec, None, scheduler=args.scheduler)
    t = res.table
    t["scene_class"] = [scene_class(b, x) for b, x in zip(t["beads"], t["x_dissipation"])]
    t["ns_per_event"] = 1e9 * t["wall_s"] / t["events"]
    g = t.groupby("scene_class").agg(runs=("events", "size"), events=("events", "sum"),
                                    wall_s=("wall_s", "sum"),
                                    binary=("count_binary_collisions", "sum"))
    g["ns_per_event"] = 1e9 * g["wall_s"] / g["events"]
    g["binary_collisions_per_event"] = g["binary"] / g["events"]
    g["share_of_campaign"] = shares.reindex(g.index).fillna(0.0)
    # classes the slice did not reach are costed at the slice's overall mean
    mean_ns = 1e9 * t["wall_s"].sum() / t["events"].sum()
    cost = {c: shares[c] * g["ns_per_event"].get(c, mean_ns) for c in shares.index}
    total_events = per_config * len(full.runs)
    core_h = total_events * sum(cost.values()) * 1e-9 / 3600
    out = {"machine": f"{platform.machine()}, python {platform.python_version()}",
           "slice_runs": len(t), "slice_events": int(t["events"].sum()),
           "slice_failed": res.failed, "slice_wall_s": res.wall_s,
           "campaign_configurations": len(full.runs), "campaign_events": total_events,
           "campaign_core_hours": core_h,
           "classes": [{"scene_class": c, **{k: (float(v) if k != "runs" else int(v))
                                             for k, v in r.items() if k != "binary"}}
                       for c, r in g.iterrows()]}
    if args.json:
        from beadcol.fitting.cli import emit_json
        emit_json(out)
        return 0
    print(f"beadcol bench sweep  (machine: {out['machine']}): stability campaign slice, "
          f"{len(t)} configurations x {args.events} events, {res.failed} failed "
          f"(invariant broken), {res.wall_s:.1f} s wall")
    print(f"{'scene class':24s} {'runs':>5s} {'events':>9s} {'us/event':>9s} {'coll/event':>10s} "
          f"{'share':>6s}")
    for c, r in g.iterrows():
        print(f"{c:24s} {int(r['runs']):5d} {int(r['events']):9d} {r['ns_per_event'] / 1e3:9.2f} "
              f"{r['binary_collisions_per_event']:10.1f} {100 * r['share_of_campaign']:5.1f}%")
    print(f"full campaign: {len(full.runs)} configurations x {per_config:.0f} events = "
          f"{total_events:.3g} events, projected {core_h:.3g} core-hours "
          "(class costs weighted by the classes' shares of the spec)")
    return 0
