"""The result of one simulation: observables with units, parameters, seed, counts."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from beadcol.common.impacts import ImpactGrouping, flight_times, group_impacts
from beadcol.sim import _kernels as K
from beadcol.sim.observables import Observables
from beadcol.sim.params import SimParams


@dataclass
class SimResult:
    """Observables of one run (averages over [t_avg_s, t_end_s]).

    Attributes
    ----------
    h_cm_m : float
        Time-averaged diameter-dependent c.m. height above the plate's mean surface (m).
    h_cm0_m : float
        The same with all beads at rest on the plate's mean surface, N d / 2 (m).
    dh_cm_m : float
        h_cm - h_cm0 (m), diameter independent.
    lambda_ : float
        Dilatation, Eq. 7 (reconstructed from the OCR): g <z_N - z_1> / (A omega)^2 with
        diameter-independent z (dimensionless; NaN with the plate at rest).
    energy_mean_j_kg : float
        <E> per unit bead mass (J/kg); E = sum_k (v_k^2/2 + g z_k), zero with all beads at
        rest on the plate's mean position.
    power_mean_w_kg : float
        <P>, the mean power fed in by the plate per unit bead mass (W/kg).
    tau_d_s : float
        tau_D = <E>/<P> (s), Eq. 8.
    dissipation_w_kg : float
        Mean power dissipated in collisions (W/kg); equals <P> in a steady state.
    steady : dict
        The steady-state check: h_cm over the first and second half of the window,
        their relative difference, the transient in units of tau_D.
    wall_s, cpu_s : float
        Wall time and CPU time (of the calling thread) of the event loop, s: the kernel's
        run time without setup (cpu_s does not count time spent waiting for a core).
    events, counts : int, dict
        Number of events; counts of plate and bead collisions, take-offs, merges, ...
    impacts : DataFrame or None
        Plate impacts of the lowest bead/cluster after the transient (if requested):
        t_s, v_rel_m_s, phase_rad, impact (True for the first collision of an impact).
    flight_times_s : ndarray or None
        T_fl between grouped impacts (common.impacts rule).
    profile : DataFrame or None
        z_m (bin centres, z*), rho_per_m (beads per metre; integrates to N),
        rho_err_per_m, theta_m2_s2 (<v^2> in the bin).
    cm_samples_m : ndarray or None
        h_cm(t) sampled ``sample_per_period`` times per period after the transient.
    trajectory : DataFrame or None
        t_s, plate_z_m, z1_m .. zN_m (diameter-dependent heights).
    collisions : DataFrame or None
        t_s, pair (0: lowest bead with the plate; i: beads i and i+1), v_rel_m_s.
    event_intervals_s : ndarray or None
    """

    params: SimParams
    observables: Observables
    seed: int | None
    periods: float
    t_avg_s: float
    t_end_s: float
    sim_time_s: float
    wall_s: float
    cpu_s: float
    events: int
    counts: dict
    h_cm_m: float
    h_cm0_m: float
    dh_cm_m: float
    lambda_: float
    energy_mean_j_kg: float
    power_mean_w_kg: float
    dissipation_w_kg: float
    tau_d_s: float
    steady: dict
    impacts: pd.DataFrame | None = None
    flight_times_s: np.ndarray | None = None
    profile: pd.DataFrame | None = None
    cm_samples_m: np.ndarray | None = None
    trajectory: pd.DataFrame | None = None
    collisions: pd.DataFrame | None = None
    event_intervals_s: np.ndarray | None = None
    final_z_m: np.ndarray | None = field(default=None, repr=False)
    final_v_m_s: np.ndarray | None = field(default=None, repr=False)
    final_energy_j_kg: float = math.nan
    interrupted: bool = False
    truncated: bool = False

    # ------------------------------------------------------------------ construction
    @classmethod
    def build(cls, *, params, observables, seed, periods, t_avg_s, t_end_s, t_now_s, wall_s, cpu_s,
              ist, acc, half, prof_n, prof_v2, z_min_m, dz_m, chunks, final_z_m, final_v_m_s,
              interrupted, truncated, final_energy_j_kg=math.nan):
        n = params.beads
        d = params.diameter_m
        span = t_now_s - t_avg_s
        nan = float("nan")
        if span > 0:
            zbar = acc[K.A_ZSUM] / span / n
            h_cm = zbar + n * d / 2.0
            dz = (acc[K.A_ZN] - acc[K.A_Z1]) / span
            e_mean = acc[K.A_E] / span
            p_mean = acc[K.A_WIN] / span
            diss = acc[K.A_WDISS] / span
        else:
            h_cm = dz = e_mean = p_mean = diss = nan
        aw2 = params.plate_speed_m_s ** 2
        lam = params.g_m_s2 * dz / aw2 if aw2 > 0 else nan
        tau = e_mean / p_mean if (p_mean and p_mean > 0) else nan
        steady = {"transient_s": t_avg_s, "transient_over_tau_d": t_avg_s / tau if tau == tau and tau > 0 else nan}
        if half is not None and span > 0:
            acc1, t1 = half
            s1, s2 = t1 - t_avg_s, t_now_s - t1
            if s1 > 0 and s2 > 0:
                h1 = acc1[K.A_ZSUM] / s1 / n + n * d / 2
                h2 = (acc[K.A_ZSUM] - acc1[K.A_ZSUM]) / s2 / n + n * d / 2
                steady.update(h_cm_first_half_m=h1, h_cm_second_half_m=h2,
                              h_cm_halves_rel_diff=abs(h2 - h1) / max(abs(h2 - n * d / 2), 1e-300))
        counts = {
            "plate_collisions": int(ist[K.I_PLATE_COLL]), "bead_collisions": int(ist[K.I_BB_COLL]),
            "takeoffs": int(ist[K.I_TAKEOFF]), "merges": int(ist[K.I_MERGES]),
            "cascades_capped": int(ist[K.I_LRV_CAPPED]), "zero_time_events": int(ist[K.I_ZERO_DT]),
            "largest_cascade": int(ist[K.I_MAX_CASCADE]),
            "binary_collisions": int(ist[K.I_BINARY]),
            "root_searches": int(ist[K.I_ROOT_CALLS]),
            "root_iterations_mean": float(ist[K.I_ROOT_ITERS] / max(ist[K.I_ROOT_CALLS], 1)),
            "beads_on_plate_at_end": int(ist[K.I_NPLATE]),
        }
        res = cls(params=params, observables=observables, seed=seed, periods=periods,
                  t_avg_s=t_avg_s, t_end_s=t_end_s, sim_time_s=t_now_s, wall_s=wall_s, cpu_s=cpu_s,
                  events=int(ist[K.I_EVENTS]), counts=counts, h_cm_m=h_cm, h_cm0_m=n * d / 2,
                  dh_cm_m=h_cm - n * d / 2, lambda_=lam, energy_mean_j_kg=e_mean,
                  power_mean_w_kg=p_mean, dissipation_w_kg=diss, tau_d_s=tau, steady=steady,
                  final_z_m=final_z_m, final_v_m_s=final_v_m_s,
                  final_energy_j_kg=final_energy_j_kg, interrupted=interrupted,
                  truncated=truncated)
        w = params.omega_rad_s
        if observables.flight_times:
            imp = chunks["imp"] if chunks["imp"] is not None else np.zeros((0, 2))
            imp = imp[imp[:, 0] >= t_avg_s]
            df = pd.DataFrame({"t_s": imp[:, 0], "v_rel_m_s": imp[:, 1],
                               "phase_rad": np.mod(w * imp[:, 0], 2 * math.pi)})
            gap = ImpactGrouping.for_drive(params.frequency_hz).gap_s
            starts = group_impacts(df["t_s"].to_numpy(), gap)
            df["impact"] = False
            df.loc[starts, "impact"] = True
            res.impacts = df
            res.flight_times_s = flight_times(df["t_s"].to_numpy()[starts])
        if prof_n is not None:
            samples = acc[K.A_PROF_N]
            centres = z_min_m + (np.arange(prof_n.size) + 0.5) * dz_m
            with np.errstate(invalid="ignore", divide="ignore"):
                rho = prof_n / max(samples, 1) / dz_m
                rho_err = np.sqrt(prof_n) / max(samples, 1) / dz_m
                theta = np.where(prof_n > 0, prof_v2 / np.maximum(prof_n, 1), np.nan)
            res.profile = pd.DataFrame({"z_m": centres, "rho_per_m": rho,
                                        "rho_err_per_m": rho_err, "theta_m2_s2": theta})
        if observables.cm_samples:
            res.cm_samples_m = chunks["cm"] if chunks["cm"] is not None else np.zeros(0)
        if chunks["frames"] is not None:
            fr = chunks["frames"]
            cols = {"t_s": fr[:, 0], "plate_z_m": fr[:, 1]}
            cols.update({f"z{k + 1}_m": fr[:, 2 + k] for k in range(n)})
            res.trajectory = pd.DataFrame(cols)
        elif observables.frame_rate_hz is not None or observables.trajectory_events:
            res.trajectory = pd.DataFrame({"t_s": [], "plate_z_m": []})
        if observables.collisions:
            c = chunks["coll"] if chunks["coll"] is not None else np.zeros((0, 3))
            res.collisions = pd.DataFrame({"t_s": c[:, 0], "pair": c[:, 1].astype(np.int64),
                                           "v_rel_m_s": c[:, 2]})
        if observables.event_intervals:
            res.event_intervals_s = chunks["dts"] if chunks["dts"] is not None else np.zeros(0)
        return res

    # ------------------------------------------------------------------ reporting
    @property
    def events_per_s(self) -> float:
        return self.events / self.wall_s if self.wall_s > 0 else float("nan")

    def flight_time_stats(self) -> tuple[float, float, int]:
        ft = self.flight_times_s
        if ft is None or ft.size == 0:
            return float("nan"), float("nan"), 0
        return float(ft.mean()), float(ft.std(ddof=1)) if ft.size > 1 else 0.0, int(ft.size)

    def to_dict(self) -> dict:
        """Scalar results with units in the keys (the ``--json`` payload)."""
        m, s, c = self.flight_time_stats()
        p = self.params
        return {
            "beads": p.beads, "eps": p.eps, "eps_plate": p.eps_plate,
            "frequency_hz": p.frequency_hz, "amplitude_mm": p.amplitude_m * 1e3,
            "gamma": p.gamma, "diameter_mm": p.diameter_m * 1e3, "v_cut_m_s": p.v_cut,
            "method": p.method, "seed": self.seed, "periods": self.periods,
            "transient_s": self.t_avg_s,
            "h_cm_m": self.h_cm_m, "h_cm0_m": self.h_cm0_m, "dh_cm_m": self.dh_cm_m,
            "lambda": self.lambda_, "energy_mean_j_kg": self.energy_mean_j_kg,
            "power_mean_w_kg": self.power_mean_w_kg, "dissipation_w_kg": self.dissipation_w_kg,
            "tau_d_s": self.tau_d_s, "events": self.events, "sim_time_s": self.sim_time_s,
            "wall_s": self.wall_s, "cpu_s": self.cpu_s, "events_per_s": self.events_per_s,
            "flight_time_mean_s": m, "flight_time_std_s": s, "flight_times_count": c,
            "interrupted": self.interrupted, "truncated": self.truncated,
            **{f"count_{k}": v for k, v in self.counts.items()},
            **{f"steady_{k}": v for k, v in self.steady.items()},
        }

    def to_frame(self) -> pd.DataFrame:
        """The scalar results as a one-row DataFrame."""
        return pd.DataFrame([self.to_dict()])

    def summary(self) -> str:
        p = self.params
        m, s, c = self.flight_time_stats()
        st = self.steady
        lines = [
            f"beadcol simulation: N={p.beads}, eps={p.eps:g}, eps_p={p.eps_plate:g}, "
            f"f={p.frequency_hz:g} Hz, A={p.amplitude_m * 1e3:.4g} mm (Gamma={p.gamma:.4g}), "
            f"d={p.diameter_m * 1e3:g} mm, v_c={p.v_cut:.3g} m/s, {p.method.upper()}, seed={self.seed}",
            f"  run         {self.periods:g} periods = {self.sim_time_s:.6g} s simulated, "
            f"averaged after {self.t_avg_s:.4g} s"
            + ("  [INTERRUPTED]" if self.interrupted else "") + ("  [TRUNCATED]" if self.truncated else "")
            + (f"\n  stopped at  {self.sim_time_s:.4g} s, before the averaging window: no averages, "
               "no flights counted" if self.sim_time_s <= self.t_avg_s else ""),
            f"  h_cm        {self.h_cm_m * 1e3:.5g} mm   (h_cm0 = {self.h_cm0_m * 1e3:.5g} mm, "
            f"h_cm - h_cm0 = {self.dh_cm_m * 1e3:.5g} mm)",
            f"  lambda      {self.lambda_:.5g}",
            f"  <E>         {self.energy_mean_j_kg:.5g} J/kg   <P> = {self.power_mean_w_kg:.5g} W/kg   "
            f"tau_D = {self.tau_d_s:.5g} s",
            f"  steady      transient = {st.get('transient_over_tau_d', float('nan')):.3g} tau_D; "
            f"h_cm halves differ by {100 * st.get('h_cm_halves_rel_diff', float('nan')):.3g}% of h_cm - h_cm0",
            f"  events      {self.events:,} in {self.wall_s:.3g} s wall ({self.events_per_s:,.0f}/s); "
            f"plate {self.counts['plate_collisions']:,}, beads {self.counts['bead_collisions']:,}, "
            f"take-offs {self.counts['takeoffs']:,}, merges {self.counts['merges']:,}",
        ]
        if self.flight_times_s is not None:
            lines.append(f"  T_fl        mean {m * 1e3:.5g} ms, std {s * 1e3:.4g} ms, {c} flights")
        return "\n".join(lines)

    def __repr__(self) -> str:
        p = self.params
        return (f"<SimResult N={p.beads} eps={p.eps:g} eps_p={p.eps_plate:g} Gamma={p.gamma:.4g} "
                f"f={p.frequency_hz:g}Hz h_cm={self.h_cm_m * 1e3:.4g}mm lambda={self.lambda_:.4g} "
                f"tau_D={self.tau_d_s:.4g}s events={self.events}>")
