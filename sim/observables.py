"""Which observables a run computes: each is opt-in, and costs nothing when not asked for.

Always computed (O(1) per event): h_cm, h_cm - h_cm0, the dilatation lambda (Eq. 7), the
mean energy <E>, the input power <P>, tau_D = <E>/<P> (Eq. 8), event counts.
"""
from __future__ import annotations

from dataclasses import dataclass

from beadcol.common.errors import ParameterError, check_finite


@dataclass(frozen=True)
class Observables:
    """Opt-in observables of :func:`sim.simulate`.

    Parameters
    ----------
    profile_bins : int
        Number of bins of the density and kinetic-energy profiles rho(z*), theta(z*)
        (Fig. 5); 0 = no profiles.
    profile_z_max_m : float or None
        Upper edge of the profile grid (m, diameter-dependent z* above the plate's mean
        surface); the grid starts at -A.  ``None``: N d + 4 (A omega)^2 / g + 2 A.
    sample_per_period : int
        Sampling rate of profiles and c.m. samples, in samples per drive period
        (the paper: 25 for the c.m. spectrum).
    cm_samples : bool
        Record h_cm(t) at that rate after the transient (for its spectrum, Fig. 3 insets).
    flight_times : bool
        Record plate impacts of the lowest bead/cluster: times, approach speeds, drive
        phases, and the flight times T_fl between grouped impacts (Fig. 11).
    collisions : bool
        Record every binary collision (t_s, pair, v_rel_m_s): the input of the acoustic
        forward model.
    event_intervals : bool
        Record the interval between successive events Delta t^(m) (Fig. 2).
    frame_rate_hz : float or None
        Record the trajectory (all bead heights z*, plate position) at this rate.
    trajectory_events : bool
        Record the trajectory at every event instead (Figs. 2, 12-14; small runs only).
    trajectory_start_s : float
        Time at which frame recording starts (s).
    """

    profile_bins: int = 0
    profile_z_max_m: float | None = None
    sample_per_period: int = 25
    cm_samples: bool = False
    flight_times: bool = False
    collisions: bool = False
    event_intervals: bool = False
    frame_rate_hz: float | None = None
    trajectory_events: bool = False
    trajectory_start_s: float = 0.0

    def __post_init__(self):
        if not isinstance(self.profile_bins, int) or self.profile_bins < 0:
            raise ParameterError(f"profile_bins: expected an integer >= 0, got {self.profile_bins!r}")
        if not isinstance(self.sample_per_period, int) or self.sample_per_period < 1:
            raise ParameterError(
                f"sample_per_period: expected an integer >= 1, got {self.sample_per_period!r}")
        if self.profile_z_max_m is not None:
            check_finite("profile_z_max_m", self.profile_z_max_m, lo=0, lo_open=True, unit="m")
        if self.frame_rate_hz is not None:
            check_finite("frame_rate_hz", self.frame_rate_hz, lo=0, lo_open=True, unit="Hz")
        check_finite("trajectory_start_s", self.trajectory_start_s, lo=0, unit="s")

    @property
    def sampling(self) -> bool:
        return self.profile_bins > 0 or self.cm_samples
