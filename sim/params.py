"""Parameters of a simulated column, validated on construction."""
from __future__ import annotations

import math
from dataclasses import dataclass, field, asdict, replace

from beadcol.common.constants import G_M_S2
from beadcol.common.errors import ParameterError, check_finite

DEFAULT_VC_FRACTION = 1e-4
"""Default cutoff velocity as a fraction of the plate's velocity scale A*omega.

The paper takes v_c 'orders of magnitude below A omega' and finds h_cm, tau_D and lambda
independent of v_c below ~1e-3 A omega (its Fig. 15).  1e-4 A omega sits an order of
magnitude inside that plateau; the number of chatter events it adds grows only like
log(A omega / v_c) / log(1/eps) per landing.  ``beadcol bench sim`` measures the plateau.
"""


@dataclass(frozen=True)
class SimParams:
    """Physical and numerical parameters of one simulation.

    Parameters
    ----------
    beads : int
        Number of beads N (>= 1), numbered from the bottom.
    eps : float
        Restitution coefficient between beads, in [0, 1].
    eps_plate : float
        Restitution coefficient between the lowest bead and the plate (the paper's
        eps_p), in [0, 1].
    frequency_hz : float
        Drive frequency f (Hz, > 0).
    amplitude_m : float
        Plate amplitude A (m, >= 0); z_p(t) = A sin(2 pi f t).  Use :meth:`from_gamma`
        to give Gamma = A omega^2 / g instead.
    diameter_m : float
        Bead diameter d (m, > 0); only enters diameter-dependent outputs (z*, h_cm).
    v_cut_m_s : float or None
        Cutoff velocity v_c (m/s, >= 0).  ``None``: DEFAULT_VC_FRACTION * A omega (or of
        sqrt(g d) with the plate at rest).  0 disables clustering (allowed only when no
        collision dissipates: eps = eps_plate = 1, else inelastic collapse stalls time).
    root_tol : float
        Relative tolerance of the plate-contact search: contact distance
        root_tol * max(A, d) (dimensionless, in (0, 1e-3]).
    method : {'lrv', 'icw'}
        How a collision involving clusters is resolved (Appendix A).
    g_m_s2 : float
        Gravity (m/s^2, > 0).
    """

    beads: int = 10
    eps: float = 0.92
    eps_plate: float = 1.0
    frequency_hz: float = 20.0
    amplitude_m: float = 4.97e-3
    diameter_m: float = 3e-3
    v_cut_m_s: float | None = None
    root_tol: float = 1e-12
    method: str = "lrv"
    g_m_s2: float = G_M_S2

    def __post_init__(self):
        b = self.beads
        if isinstance(b, bool) or not isinstance(b, (int,)) and not (
                isinstance(b, float) and b.is_integer()):
            raise ParameterError(f"beads: expected an integer >= 1, got {b!r}")
        if int(b) < 1:
            raise ParameterError(f"beads: expected an integer >= 1, got {b!r}")
        object.__setattr__(self, "beads", int(b))
        object.__setattr__(self, "eps", check_finite("eps", self.eps, lo=0, hi=1))
        object.__setattr__(self, "eps_plate", check_finite("eps_plate", self.eps_plate, lo=0, hi=1))
        object.__setattr__(self, "frequency_hz",
                           check_finite("frequency_hz", self.frequency_hz, lo=0, lo_open=True, unit="Hz"))
        object.__setattr__(self, "amplitude_m",
                           check_finite("amplitude_m", self.amplitude_m, lo=0, unit="m"))
        object.__setattr__(self, "diameter_m",
                           check_finite("diameter_m", self.diameter_m, lo=0, lo_open=True, unit="m"))
        object.__setattr__(self, "g_m_s2", check_finite("g_m_s2", self.g_m_s2, lo=0, lo_open=True))
        object.__setattr__(self, "root_tol",
                           check_finite("root_tol", self.root_tol, lo=0, hi=1e-3, lo_open=True))
        if self.method not in ("lrv", "icw"):
            raise ParameterError(f"method: expected 'lrv' or 'icw', got {self.method!r}")
        if self.v_cut_m_s is not None:
            vc = check_finite("v_cut_m_s", self.v_cut_m_s, lo=0, unit="m/s")
            object.__setattr__(self, "v_cut_m_s", vc)
        dissipative = self.eps_plate < 1 or (self.eps < 1 and self.beads > 1)
        if self.v_cut_m_s == 0 and dissipative:
            raise ParameterError(
                "v_cut_m_s: 0 disables clusters, which is allowed only without dissipation "
                f"(eps = eps_plate = 1); got eps={self.eps}, eps_plate={self.eps_plate}. "
                "Give v_cut_m_s > 0 or leave it unset for the default")

    # ---- alternative constructors and derived quantities
    @classmethod
    def from_gamma(cls, gamma: float, frequency_hz: float = 20.0, **kw) -> "SimParams":
        """Parameters with the amplitude given as Gamma = A omega^2 / g (dimensionless, >= 0)."""
        gamma = check_finite("gamma", gamma, lo=0)
        f = check_finite("frequency_hz", frequency_hz, lo=0, lo_open=True, unit="Hz")
        g = kw.get("g_m_s2", G_M_S2)
        return cls(frequency_hz=f, amplitude_m=gamma * g / (2 * math.pi * f) ** 2, **kw)

    @property
    def omega_rad_s(self) -> float:
        return 2.0 * math.pi * self.frequency_hz

    @property
    def period_s(self) -> float:
        return 1.0 / self.frequency_hz

    @property
    def gamma(self) -> float:
        """Gamma = A omega^2 / g."""
        return self.amplitude_m * self.omega_rad_s ** 2 / self.g_m_s2

    @property
    def plate_speed_m_s(self) -> float:
        """A omega, the plate's velocity scale (m/s)."""
        return self.amplitude_m * self.omega_rad_s

    @property
    def v_cut(self) -> float:
        """The cutoff velocity in force (m/s)."""
        if self.v_cut_m_s is not None:
            return self.v_cut_m_s
        scale = self.plate_speed_m_s
        if scale == 0:
            scale = math.sqrt(self.g_m_s2 * self.diameter_m)
        return DEFAULT_VC_FRACTION * scale

    @property
    def x_dissipation(self) -> float:
        """The paper's X (Eq. 13): (N-1)(1-eps) for eps_p = 1, N(1-eps) for eps_p = eps."""
        if self.eps_plate == 1.0:
            return (self.beads - 1) * (1 - self.eps)
        return self.beads * (1 - self.eps)

    def replace(self, **kw) -> "SimParams":
        return replace(self, **kw)

    def to_dict(self) -> dict:
        d = asdict(self)
        d.update(gamma=self.gamma, v_cut_in_force_m_s=self.v_cut,
                 amplitude_mm=self.amplitude_m * 1e3, diameter_mm=self.diameter_m * 1e3)
        return d
