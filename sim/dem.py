"""A soft-sphere (DEM) reference column, time-stepped, with friction on the groove's walls.

The event-driven engine (:func:`beadcol.sim.simulate`) is the paper's model: hard beads,
instantaneous collisions, no loss but the restitution ("we neglect the contacts the beads
have with the walls of the groove").  This module is a second, independent model of the
same column, written to make recordings with what that model lacks:

* every contact (bead-bead, bead-plate) is a linear spring-dashpot whose damping gives the
  restitution ``eps`` (``eps_plate``) of an isolated collision exactly, with a finite
  contact time ``contact_time_s``;
* the groove's walls act on each bead: a Coulomb sliding friction of deceleration
  ``wall_decel_m_s2`` opposing the bead's velocity relative to the walls, and/or a viscous
  drag ``wall_gamma_1_s`` times that velocity.

Contact law (derived; the form used)
------------------------------------
Two beads of mass m overlapping by x = d - (z_2 - z_1) > 0 feel a force m f apart with
f = k x + c dx/dt (per unit bead mass).  Their overlap obeys, with the reduced mass m/2,
x'' + 2 beta x' + w0^2 x = 0 with w0^2 = 2 k, beta = c; from x(0) = 0, x'(0) = v0:
x(t) = (v0 / w_d) exp(-beta t) sin(w_d t), w_d = sqrt(w0^2 - beta^2).  The contact ends
when the overlap returns to zero, at t_c = pi / w_d, with x'(t_c) = -v0 exp(-beta t_c): the
restitution is e = exp(-beta t_c) = exp(-pi zeta / sqrt(1 - zeta^2)), zeta = beta / w0.
Given e and t_c, beta = -ln(e) / t_c and w0^2 = (pi^2 + ln^2 e) / t_c^2, so
k = (pi^2 + ln^2 e) / (2 t_c^2), c = -ln(e) / t_c for a bead pair and, the plate's mass
being infinite (reduced mass m), k_p = (pi^2 + ln^2 e_p) / t_c^2, c_p = -2 ln(e_p) / t_c.
The contact lasts while the overlap is positive, so near its end the force is briefly
attractive (k x + c x' < 0); cutting it at zero instead would end the contact early and
give another e (Schwager & Poeschel 2007).  Gravity during a contact shifts e by
O(g t_c / v0); a collision that is not isolated (three beads at once, a column resting
on the plate) has no single restitution, which is the physics in which the two models
differ by construction.

Wall friction (a model of the groove)
-------------------------------------
The paper's beads (d = 2.99 mm) move in a groove 3 mm wide and deep with a glass window in
front.  A bead pressed against a wall by a normal force m g_n slides with a Coulomb
friction mu m g_n opposing its velocity relative to the wall: a constant deceleration
``wall_decel_m_s2`` = mu g_n (a groove tilted by theta from the vertical presses every bead
on its back wall with g_n = g sin theta: 1 deg and mu = 0.2 give 0.034 m/s^2).  It is
regularised below ``wall_v_reg_m_s`` (linear there), so that a bead at rest relative to the
walls feels no force.  A viscous drag ``wall_gamma_1_s`` (lubricated or air-borne
losses, proportional to the speed) is the alternative.  The walls move with the plate by
default (``walls='plate'``: the groove is cut in the block the shaker drives, its bottom
being the plate); ``walls='lab'`` keeps them at rest.  Rolling and spin are not modelled.

Limits: the time step resolves every contact (``steps_per_contact`` steps of
``contact_time_s``), so a run costs ~N (duration / dt) force evaluations; a column whose
contact time is not short against its flights (a long resting column, where a pressure
wave crosses N beads in ~N t_c) differs from the hard-sphere limit.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np
import pandas as pd

from beadcol.common.constants import G_M_S2
from beadcol.common.errors import ParameterError, check_finite
from beadcol.common.jit import check_engine
from beadcol.sim import _dem_kernels as K

__all__ = ["DemParams", "DemResult", "simulate_dem", "column_energy"]

BATCH_WALL_S = 0.2
"""Target wall time of one kernel call (s): Ctrl-C and the progress bar act between calls."""

WALLS = ("plate", "lab")


@dataclass(frozen=True)
class DemParams:
    """Physical and numerical parameters of the soft-sphere column.

    Parameters
    ----------
    beads : int
        Number of beads N (>= 1), numbered from the bottom.
    eps, eps_plate : float
        Restitution of an isolated bead-bead (bead-plate) collision, in (0, 1].
    frequency_hz : float
        Drive frequency f (Hz, > 0).
    amplitude_m : float
        Plate amplitude A (m, >= 0); z_p(t) = A sin(2 pi f t).  :meth:`from_gamma` takes
        Gamma = A omega^2 / g instead.
    diameter_m : float
        Bead diameter d (m, > 0).
    contact_time_s : float
        Duration t_c of an isolated collision (s, > 0); sets the stiffness (module
        docstring).  Default 2.5e-5 s: 1/1900 of the 21-Hz period, N t_c = 0.25 ms for
        N = 10 against flights of ~20-50 ms.  Measured against the event-driven column
        (N = 10, eps = 0.92, Gamma = 3.5; docs/sim.md): h_cm agrees within 0.3 mm from 1e-4
        to 1.25e-5 s; rho(z)'s top tail is ~15 % high at 1e-4 s, less from 2.5e-5 s on.
    steps_per_contact : int
        Time steps per contact time (>= 10): dt = contact_time_s / steps_per_contact.
    wall_decel_m_s2 : float
        Coulomb wall friction, a deceleration opposing each bead's velocity relative to the
        walls (m/s^2, >= 0).
    wall_gamma_1_s : float
        Viscous wall drag rate (1/s, >= 0): deceleration wall_gamma_1_s * (relative velocity).
    wall_v_reg_m_s : float
        Below this relative speed the Coulomb force is linear in the speed (m/s, > 0).
    walls : {'plate', 'lab'}
        The walls move with the plate ('plate') or are at rest.
    g_m_s2 : float
        Gravity (m/s^2, >= 0; 0 for collision tests).
    """

    beads: int = 10
    eps: float = 0.92
    eps_plate: float = 1.0
    frequency_hz: float = 21.0
    amplitude_m: float = 1.97e-3
    diameter_m: float = 2.99e-3
    contact_time_s: float = 2.5e-5
    steps_per_contact: int = 40
    wall_decel_m_s2: float = 0.0
    wall_gamma_1_s: float = 0.0
    wall_v_reg_m_s: float = 1e-3
    walls: str = "plate"
    g_m_s2: float = G_M_S2

    def __post_init__(self):
        b = self.beads
        if isinstance(b, bool) or not isinstance(b, (int, np.integer)) or int(b) < 1:
            raise ParameterError(f"beads: expected an integer >= 1, got {b!r}")
        object.__setattr__(self, "beads", int(b))
        for name in ("eps", "eps_plate"):
            object.__setattr__(self, name, check_finite(name, getattr(self, name), lo=0, hi=1,
                                                        lo_open=True))
        object.__setattr__(self, "frequency_hz", check_finite(
            "frequency_hz", self.frequency_hz, lo=0, lo_open=True, unit="Hz"))
        object.__setattr__(self, "amplitude_m", check_finite(
            "amplitude_m", self.amplitude_m, lo=0, unit="m"))
        object.__setattr__(self, "diameter_m", check_finite(
            "diameter_m", self.diameter_m, lo=0, lo_open=True, unit="m"))
        object.__setattr__(self, "contact_time_s", check_finite(
            "contact_time_s", self.contact_time_s, lo=0, lo_open=True, unit="s"))
        spc = self.steps_per_contact
        if isinstance(spc, bool) or not isinstance(spc, (int, np.integer)) or int(spc) < 10:
            raise ParameterError(f"steps_per_contact: expected an integer >= 10, got {spc!r}")
        object.__setattr__(self, "steps_per_contact", int(spc))
        object.__setattr__(self, "wall_decel_m_s2", check_finite(
            "wall_decel_m_s2", self.wall_decel_m_s2, lo=0, unit="m/s^2"))
        object.__setattr__(self, "wall_gamma_1_s", check_finite(
            "wall_gamma_1_s", self.wall_gamma_1_s, lo=0, unit="1/s"))
        object.__setattr__(self, "wall_v_reg_m_s", check_finite(
            "wall_v_reg_m_s", self.wall_v_reg_m_s, lo=0, lo_open=True, unit="m/s"))
        object.__setattr__(self, "g_m_s2", check_finite("g_m_s2", self.g_m_s2, lo=0))
        if self.walls not in WALLS:
            raise ParameterError(f"walls: expected one of {WALLS}, got {self.walls!r}")
        # explicit steps are stable in the regularised Coulomb band and the viscous drag only
        # when the relaxation rate times dt is well below 2
        rate = self.wall_decel_m_s2 / self.wall_v_reg_m_s + self.wall_gamma_1_s
        if rate * self.dt_s > 0.5:
            raise ParameterError(
                f"wall_decel_m_s2 / wall_v_reg_m_s + wall_gamma_1_s = {rate:.3g} 1/s is too "
                f"stiff for the time step {self.dt_s:.3g} s (their product must be <= 0.5): "
                "raise wall_v_reg_m_s or steps_per_contact")

    @classmethod
    def from_gamma(cls, gamma: float, frequency_hz: float = 21.0, **kw) -> "DemParams":
        """Parameters with the amplitude given as Gamma = A omega^2 / g (dimensionless, >= 0)."""
        gamma = check_finite("gamma", gamma, lo=0)
        f = check_finite("frequency_hz", frequency_hz, lo=0, lo_open=True, unit="Hz")
        g = kw.get("g_m_s2", G_M_S2)
        return cls(frequency_hz=f, amplitude_m=gamma * g / (2 * math.pi * f) ** 2, **kw)

    @property
    def omega_rad_s(self) -> float:
        return 2.0 * math.pi * self.frequency_hz

    @property
    def gamma(self) -> float:
        """Gamma = A omega^2 / g (nan with g = 0)."""
        return self.amplitude_m * self.omega_rad_s ** 2 / self.g_m_s2 if self.g_m_s2 else math.nan

    @property
    def dt_s(self) -> float:
        """The time step (s)."""
        return self.contact_time_s / self.steps_per_contact

    @property
    def zeta(self) -> float:
        """Damping ratio of a bead-bead contact, -ln e / sqrt(pi^2 + ln^2 e)."""
        le = math.log(self.eps)
        return -le / math.sqrt(math.pi ** 2 + le * le)

    def contact_constants(self) -> dict:
        """Stiffness and damping per unit bead mass: ``k_bb_1_s2``, ``c_bb_1_s`` (pair),
        ``k_bp_1_s2``, ``c_bp_1_s`` (plate); see the module docstring."""
        tc = self.contact_time_s
        le, lp = math.log(self.eps), math.log(self.eps_plate)
        return {"k_bb_1_s2": (math.pi ** 2 + le * le) / (2 * tc * tc), "c_bb_1_s": -le / tc,
                "k_bp_1_s2": (math.pi ** 2 + lp * lp) / (tc * tc), "c_bp_1_s": -2 * lp / tc}

    def replace(self, **kw) -> "DemParams":
        return replace(self, **kw)

    def to_dict(self) -> dict:
        d = asdict(self)
        d.update(gamma=self.gamma, dt_s=self.dt_s, amplitude_mm=self.amplitude_m * 1e3,
                 diameter_mm=self.diameter_m * 1e3, **self.contact_constants())
        return d


def _prm(p: DemParams, t0_s: float, t_avg_s: float, frame_t0_s: float, frame_dt_s: float):
    c = p.contact_constants()
    prm = np.zeros(K.N_PRM)
    prm[K.P_A] = p.amplitude_m
    prm[K.P_W] = p.omega_rad_s
    prm[K.P_G] = p.g_m_s2
    prm[K.P_D] = p.diameter_m
    prm[K.P_KBB] = c["k_bb_1_s2"]
    prm[K.P_CBB] = c["c_bb_1_s"]
    prm[K.P_KBP] = c["k_bp_1_s2"]
    prm[K.P_CBP] = c["c_bp_1_s"]
    prm[K.P_AW] = p.wall_decel_m_s2
    prm[K.P_GW] = p.wall_gamma_1_s
    prm[K.P_VREG] = p.wall_v_reg_m_s
    prm[K.P_WALLS] = 1.0 if p.walls == "plate" else 0.0
    prm[K.P_DT] = p.dt_s
    prm[K.P_T0] = t0_s
    prm[K.P_TAVG] = t_avg_s
    prm[K.P_FT0] = frame_t0_s
    prm[K.P_FDT] = frame_dt_s
    return prm


def column_energy(params: DemParams, z_m, v_m_s, t_s: float) -> float:
    """Mechanical energy per unit bead mass (J/kg): sum of v^2/2 + g z and the springs'
    k x^2 / 2 (bead pairs and the plate); z_m the bead centres' heights (m)."""
    z = np.asarray(z_m, float)
    v = np.asarray(v_m_s, float)
    c = params.contact_constants()
    d = params.diameter_m
    e = float(np.sum(0.5 * v * v + params.g_m_s2 * z))
    x = d - np.diff(z)
    e += float(np.sum(0.5 * c["k_bb_1_s2"] * np.clip(x, 0, None) ** 2))
    xp = params.amplitude_m * math.sin(params.omega_rad_s * t_s) + d / 2 - z[0]
    e += 0.5 * c["k_bp_1_s2"] * max(xp, 0.0) ** 2
    return e


@dataclass
class DemResult:
    """Result of :func:`simulate_dem`.

    Attributes
    ----------
    params : DemParams
    seed : int or None
    periods : float
        Requested run length (drive periods).
    t_avg_s, sim_time_s : float
        Start of the averaging window and the time reached (s).
    h_cm_m : float
        Time-averaged c.m. height of the bead centres above the plate's mean surface over
        [t_avg_s, sim_time_s] (m).
    trajectory : DataFrame or None
        t_s, plate_z_m, z1_m .. zN_m (bead centres, m) at the frame times, if requested.
    plate_contacts : DataFrame or None
        t_s, start (True: contact begins, False: ends), v_rel_m_s (bead 1's velocity
        relative to the plate), if requested.
    contacts_dropped : int
        Plate contacts beyond the log's capacity (not in ``plate_contacts``).
    final_z_m, final_v_m_s : ndarray
        The state at ``sim_time_s``.
    final_energy_j_kg : float
        :func:`column_energy` of that state.
    steps : int
    wall_s : float
        Wall time of the stepping (s).
    interrupted : bool
        Ctrl-C stopped the run; the result holds what was done.
    """

    params: DemParams
    seed: int | None
    periods: float
    t_avg_s: float
    sim_time_s: float
    h_cm_m: float
    trajectory: pd.DataFrame | None
    plate_contacts: pd.DataFrame | None
    contacts_dropped: int
    final_z_m: np.ndarray
    final_v_m_s: np.ndarray
    final_energy_j_kg: float
    steps: int
    wall_s: float
    interrupted: bool = False
    extra: dict = field(default_factory=dict)

    def heights_mm(self) -> np.ndarray:
        """The trajectory's bead heights (mm), shape (frames, N)."""
        if self.trajectory is None:
            raise ParameterError("heights_mm: the run recorded no trajectory (give frame_rate_hz)")
        n = self.params.beads
        return self.trajectory[[f"z{k + 1}_m" for k in range(n)]].to_numpy(float) * 1e3

    def to_dict(self) -> dict:
        p = self.params
        return {"model": "soft-sphere (DEM)", **p.to_dict(), "seed": self.seed,
                "periods": self.periods, "t_avg_s": self.t_avg_s, "sim_time_s": self.sim_time_s,
                "h_cm_mm": self.h_cm_m * 1e3, "steps": self.steps, "wall_s": self.wall_s,
                "interrupted": self.interrupted, "contacts_dropped": self.contacts_dropped}

    def to_frame(self) -> pd.DataFrame:
        """One row: parameters and observables."""
        return pd.DataFrame([self.to_dict()])

    def summary(self) -> str:
        p = self.params
        walls = ""
        if p.wall_decel_m_s2 or p.wall_gamma_1_s:
            walls = (f", walls ({p.walls}): Coulomb {p.wall_decel_m_s2:g} m/s^2, viscous "
                     f"{p.wall_gamma_1_s:g} 1/s")
        return (f"soft-sphere column: N={p.beads}, eps={p.eps:g}, eps_p={p.eps_plate:g}, "
                f"f={p.frequency_hz:g} Hz, Gamma={p.gamma:.3g}, d={p.diameter_m * 1e3:g} mm, "
                f"t_c={p.contact_time_s:.3g} s, dt={p.dt_s:.3g} s{walls}, seed={self.seed}\n"
                f"  h_cm = {self.h_cm_m * 1e3:.4g} mm over {self.sim_time_s - self.t_avg_s:.4g} s; "
                f"{self.steps} steps in {self.wall_s:.3g} s"
                + ("  [interrupted]" if self.interrupted else ""))

    def __repr__(self) -> str:
        p = self.params
        return (f"DemResult(N={p.beads}, eps={p.eps:g}, Gamma={p.gamma:.3g}, "
                f"h_cm_mm={self.h_cm_m * 1e3:.4g}, sim_time_s={self.sim_time_s:.4g})")


def initial_state(params: DemParams, rng: np.random.Generator, *, gap_m: float = 1e-3,
                  v_max_m_s: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Equidistant gaps, uniform random velocities (the event-driven engine's initial state):
    bead k (from 0) at (k + 1) gap_m + A + (k + 1/2) d, velocities uniform in [-v, v]."""
    n = params.beads
    k = np.arange(n)
    z = (k + 1.0) * gap_m + params.amplitude_m + (k + 0.5) * params.diameter_m
    return z, rng.uniform(-v_max_m_s, v_max_m_s, n)


def simulate_dem(params: DemParams | None = None, *, periods: float = 1000.0,
                 transient_periods: float | None = None, seed: int | None = 0,
                 frame_rate_hz: float | None = None, trajectory_start_s: float | None = None,
                 plate_contacts: bool = False,
                 initial: tuple[np.ndarray, np.ndarray] | None = None,
                 progress: bool = False, engine: str = "auto") -> DemResult:
    """Run the soft-sphere column and return its observables.

    Parameters
    ----------
    params : DemParams
    periods : float
        Length of the run in drive periods (> 0).
    transient_periods : float or None
        h_cm is averaged after this many periods (default: a fifth of the run).
    seed : int or None
        Seed of the initial velocities (numpy default_rng).
    frame_rate_hz : float or None
        Record the trajectory (bead centres, plate) at this rate (Hz), from
        ``trajectory_start_s`` (default: the end of the transient).
    plate_contacts : bool
        Log the starts and ends of the lowest bead's contacts with the plate.
    initial : (z_m, v_m_s) or None
        Initial bead-centre heights above the plate's mean surface (m, shape (N,)) and
        velocities (m/s); ``None``: :func:`initial_state`.
    progress : bool
        A tqdm bar over simulated time.
    engine : {'auto', 'numba', 'python'}
        'python' runs the pure-Python reference step (slow; tests).

    Returns
    -------
    DemResult
    """
    p = params if params is not None else DemParams()
    engine = check_engine(engine)
    periods = check_finite("periods", periods, lo=0, lo_open=True)
    if transient_periods is None:
        transient_periods = periods / 5.0
    transient_periods = check_finite("transient_periods", transient_periods, lo=0, hi=periods)
    period = 1.0 / p.frequency_hz
    t_end = periods * period
    t_avg = transient_periods * period
    n = p.beads
    if initial is None:
        z, v = initial_state(p, np.random.default_rng(seed))
    else:
        z, v = (np.array(x, dtype=float) for x in initial)
        if z.shape != (n,) or v.shape != (n,):
            raise ParameterError(f"initial: expected two arrays of shape ({n},), got "
                                 f"{z.shape} and {v.shape}")
        if not (np.all(np.isfinite(z)) and np.all(np.isfinite(v))):
            raise ParameterError("initial: heights and velocities must be finite")
    dt = p.dt_s
    n_steps = int(math.ceil(t_end / dt - 1e-9))
    if frame_rate_hz is not None:
        fps = check_finite("frame_rate_hz", frame_rate_hz, lo=0, lo_open=True, unit="Hz")
        ft0 = t_avg if trajectory_start_s is None else check_finite(
            "trajectory_start_s", trajectory_start_s, lo=0, unit="s")
        n_frames = max(0, int(math.floor((n_steps * dt - ft0) * fps + 1e-9)))
        fdt = 1.0 / fps
    else:
        ft0, fdt, n_frames = 0.0, 0.0, 0
    prm = _prm(p, 0.0, t_avg, ft0, fdt)
    frames = np.zeros((max(n_frames, 1), n + 2))
    cap = int(min(50 * periods + 1000, 5_000_000)) if plate_contacts else 1
    contacts = np.zeros((cap, 3))
    ist = np.zeros(K.N_IST, dtype=np.int64)
    acc = np.zeros(K.N_ACC)
    a = np.zeros(n)
    K.accelerations(z, v, 0.0, prm, a)
    scratch = np.zeros((3, n))
    flags = np.zeros((2, n), dtype=np.int64)
    if engine == "numba":
        K.run_steps(z, v, a, scratch, flags, prm, ist, acc, frames, contacts, 0)  # compile before timing
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=round(periods, 3), unit="period", desc="simulate (DEM)", leave=False,
                   delay=1.0, dynamic_ncols=True)
    interrupted = False
    chunk = 20_000 if engine == "numba" else 200
    wall0 = time.perf_counter()
    try:
        while ist[K.I_STEP] < n_steps:
            todo = int(min(chunk, n_steps - ist[K.I_STEP]))
            c0 = time.perf_counter()
            if engine == "numba":
                K.run_steps(z, v, a, scratch, flags, prm, ist, acc, frames, contacts, todo)
            else:
                K.run_steps_python(z, v, a, prm, ist, acc, frames, todo)
            took = time.perf_counter() - c0
            if took > 0:
                chunk = int(max(100, min(5_000_000, todo * BATCH_WALL_S / took)))
            if bar is not None:
                bar.update(round(ist[K.I_STEP] * dt / period, 3) - bar.n)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - wall0
    steps = int(ist[K.I_STEP])
    t_now = steps * dt
    h_cm = acc[K.A_ZSUM] / acc[K.A_TSUM] if acc[K.A_TSUM] > 0 else math.nan
    traj = None
    if frame_rate_hz is not None:
        fr = frames[:min(int(ist[K.I_FRAMES]), n_frames)]
        cols = {"t_s": fr[:, 0], "plate_z_m": fr[:, 1]}
        cols.update({f"z{k + 1}_m": fr[:, 2 + k] for k in range(n)})
        traj = pd.DataFrame(cols)
    pc = None
    dropped = 0
    if plate_contacts:
        c = contacts[:int(ist[K.I_CONTACTS])]
        pc = pd.DataFrame({"t_s": c[:, 0], "start": c[:, 1] > 0, "v_rel_m_s": c[:, 2]})
        dropped = int(ist[K.I_CONTACTS_SEEN] - ist[K.I_CONTACTS])
    return DemResult(params=p, seed=seed, periods=periods, t_avg_s=t_avg, sim_time_s=t_now,
                     h_cm_m=float(h_cm), trajectory=traj, plate_contacts=pc,
                     contacts_dropped=dropped, final_z_m=z.copy(), final_v_m_s=v.copy(),
                     final_energy_j_kg=column_energy(p, z, v, t_now), steps=steps, wall_s=wall,
                     interrupted=interrupted)
