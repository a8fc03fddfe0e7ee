"""``beadcol simulate``: run the event-driven column and print its observables."""
from __future__ import annotations

import argparse
from pathlib import Path

from beadcol.common.errors import ParameterError
from beadcol.fitting.cli._common import add_common_args, compile_notice, out_dir, progress

COLD_START_S = 60
"""Typical first start of ``beadcol simulate`` (s): numba compiles the event loop
(``beadcol bench startup`` measures it on this machine)."""

HELP = """Simulate N beads on a plate vibrating as z_p(t) = A sin(2 pi f t) (Luding et al. 1994).

Examples:
  beadcol simulate --beads 10 --eps 0.92 --eps-plate 1 --freq-hz 20 --gamma 8 --periods 2000 --seed 1
  beadcol simulate --beads 10 --eps 0.6 --gamma 2.5 --periods 500 --out run.parquet --json

The summary reports time averages after the transient (default: the first fifth of the
run): h_cm (diameter-dependent c.m. height above the plate's mean surface), lambda
(dilatation, Eq. 7), <E>, <P> and tau_D = <E>/<P> (Eq. 8), and the flight times T_fl of the
lowest bead/cluster between grouped plate impacts (rule: common/impacts.py).

Files in --out (default beadcol-out/simulate): summary.json (the --json payload),
impacts.parquet (plate impacts after the transient: t_s, v_rel_m_s, phase_rad, impact),
profile.csv with --profile-bins, trajectory.parquet with --frame-rate-hz.  An --out
ending in .parquet or .csv writes that one table instead (the trajectory if recorded,
else the impacts).  Ctrl-C stops within a fraction of a second and keeps what was
simulated (exit 130).
"""


def register(sub) -> None:
    p = sub.add_parser("simulate", help="run the event-driven column simulation",
                       description=HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--beads", type=int, default=10, help="number of beads N (default 10)")
    p.add_argument("--eps", type=float, default=0.92, help="bead-bead restitution (default 0.92)")
    p.add_argument("--eps-plate", type=float, default=1.0,
                   help="bead-plate restitution eps_p (default 1)")
    p.add_argument("--freq-hz", type=float, default=20.0, help="drive frequency f in Hz (default 20)")
    amp = p.add_mutually_exclusive_group()
    amp.add_argument("--gamma", type=float, default=None,
                     help="normalised acceleration Gamma = A omega^2/g (default 8)")
    amp.add_argument("--amplitude-mm", type=float, default=None, help="plate amplitude A in mm")
    p.add_argument("--diameter-mm", type=float, default=3.0, help="bead diameter d in mm (default 3)")
    p.add_argument("--v-cut-m-s", type=float, default=None,
                   help="cutoff velocity v_c in m/s (default 1e-4 A omega)")
    p.add_argument("--method", choices=("lrv", "icw"), default="lrv",
                   help="cluster-collision resolution (default lrv)")
    p.add_argument("--periods", type=float, default=2000.0, help="run length in periods (default 2000)")
    p.add_argument("--transient-periods", type=float, default=None,
                   help="averaging starts after this many periods (default: periods/5)")
    p.add_argument("--seed", type=int, default=0, help="seed of the initial velocities (default 0)")
    p.add_argument("--profile-bins", type=int, default=0,
                   help="also compute rho(z*) and theta(z*) on this many bins")
    p.add_argument("--frame-rate-hz", type=float, default=None,
                   help="record the trajectory at this rate (written by --out)")
    add_common_args(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from beadcol.sim import Observables, SimParams, simulate

    table_file = args.out is not None and args.out.suffix.lower() in (".parquet", ".csv")
    out = args.out if table_file else out_dir(args, "simulate")
    if table_file and args.out.exists() and args.out.is_dir():
        raise ParameterError(f"--out: {args.out} is a folder; a table file name was expected")
    if not args.diameter_mm > 0:  # named in the CLI's unit; SimParams checks the rest
        raise ParameterError(f"--diameter-mm: expected a value > 0, got {args.diameter_mm!r}")
    kw = dict(beads=args.beads, eps=args.eps, eps_plate=args.eps_plate,
              diameter_m=args.diameter_mm * 1e-3, v_cut_m_s=args.v_cut_m_s, method=args.method)
    if args.amplitude_mm is not None:
        params = SimParams(frequency_hz=args.freq_hz, amplitude_m=args.amplitude_mm * 1e-3, **kw)
    else:
        params = SimParams.from_gamma(8.0 if args.gamma is None else args.gamma,
                                      frequency_hz=args.freq_hz, **kw)
    compile_notice(args, "beadcol.sim._kernels", "run_batch", COLD_START_S)
    obs = Observables(flight_times=True, profile_bins=args.profile_bins,
                      frame_rate_hz=args.frame_rate_hz)
    res = simulate(params, periods=args.periods, transient_periods=args.transient_periods,
                   seed=args.seed, observables=obs, progress=progress(args))
    d = res.to_dict()
    if res.profile is not None:
        d["profile_z_m"] = res.profile["z_m"].to_numpy()
        d["profile_rho_per_m"] = res.profile["rho_per_m"].to_numpy()
        d["profile_theta_m2_s2"] = res.profile["theta_m2_s2"].to_numpy()
    from beadcol.common.tables import output_dir, write_json, write_table
    meta = res.to_dict()
    if table_file:
        table = res.trajectory if args.frame_rate_hz is not None else res.impacts
        write_table(table, out, {"kind": "trajectory" if args.frame_rate_hz else "impacts", **meta})
    else:
        from beadcol import __version__
        with output_dir(out, marker={"command": "simulate", "version": __version__}) as tmp:
            write_json(d, tmp / "summary.json")
            write_table(res.impacts, tmp / "impacts.parquet", {"kind": "impacts", **meta})
            if res.profile is not None:
                write_table(res.profile, tmp / "profile.csv", {"kind": "profile", **meta})
            if res.trajectory is not None:
                write_table(res.trajectory, tmp / "trajectory.parquet", {"kind": "trajectory", **meta})
    if args.json:
        from beadcol.fitting.cli import emit_json
        emit_json(d)
    elif not args.quiet:
        print(res.summary())
        print(f"  wrote       {out}")
    return 130 if res.interrupted else 0
