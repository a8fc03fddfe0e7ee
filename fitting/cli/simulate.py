"""``beadcol simulate``: run the event-driven column and print its observables."""
from __future__ import annotations

import argparse
from pathlib import Path

from beadcol.common.errors import ParameterError

HELP = """Simulate N beads on a plate vibrating as z_p(t) = A sin(2 pi f t) (Luding et al. 1994).

Examples:
  beadcol simulate --beads 10 --eps 0.92 --eps-plate 1 --freq-hz 20 --gamma 8 --periods 2000 --seed 1
  beadcol simulate --beads 10 --eps 0.6 --gamma 2.5 --periods 500 --out run.parquet --json

The summary reports time averages after the transient (default: the first fifth of the
run): h_cm (diameter-dependent c.m. height above the plate's mean surface), lambda
(dilatation, Eq. 7), <E>, <P> and tau_D = <E>/<P> (Eq. 8), and the flight times T_fl of the
lowest bead/cluster between grouped plate impacts (rule: common/impacts.py).
--out writes the plate impacts (or, with --frame-rate-hz, the trajectory) as Parquet or
CSV (by extension) with the parameters in its metadata.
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
    p.add_argument("--out", type=Path, default=None, help="write a table (.parquet or .csv)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    from beadcol.sim import Observables, SimParams, simulate

    if args.out is not None and args.out.suffix.lower() not in (".parquet", ".csv"):
        raise ParameterError(f"--out: expected a .parquet or .csv file name, got {args.out}")
    if not args.diameter_mm > 0:  # named in the CLI's unit; SimParams checks the rest
        raise ParameterError(f"--diameter-mm: expected a value > 0, got {args.diameter_mm!r}")
    kw = dict(beads=args.beads, eps=args.eps, eps_plate=args.eps_plate,
              diameter_m=args.diameter_mm * 1e-3, v_cut_m_s=args.v_cut_m_s, method=args.method)
    if args.amplitude_mm is not None:
        params = SimParams(frequency_hz=args.freq_hz, amplitude_m=args.amplitude_mm * 1e-3, **kw)
    else:
        params = SimParams.from_gamma(8.0 if args.gamma is None else args.gamma,
                                      frequency_hz=args.freq_hz, **kw)
    obs = Observables(flight_times=True, profile_bins=args.profile_bins,
                      frame_rate_hz=args.frame_rate_hz)
    res = simulate(params, periods=args.periods, transient_periods=args.transient_periods,
                   seed=args.seed, observables=obs, progress=not (args.quiet or args.json))
    if args.out is not None:
        from beadcol.common.tables import write_table
        table = res.trajectory if args.frame_rate_hz is not None else res.impacts
        write_table(table, args.out, {"kind": "trajectory" if args.frame_rate_hz else "impacts",
                                      **res.to_dict()})
    if args.json:
        from beadcol.fitting.cli import emit_json
        d = res.to_dict()
        if res.profile is not None:
            d["profile_z_m"] = res.profile["z_m"].to_numpy()
            d["profile_rho_per_m"] = res.profile["rho_per_m"].to_numpy()
            d["profile_theta_m2_s2"] = res.profile["theta_m2_s2"].to_numpy()
        emit_json(d)
    else:
        print(res.summary())
        if args.out is not None:
            print(f"  wrote       {args.out}")
    return 130 if res.interrupted else 0
