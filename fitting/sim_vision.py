"""Coupling of the simulation to the video forward model (sim -> vision).

:mod:`beadcol.vision` never imports :mod:`beadcol.sim`: its forward model
(:func:`beadcol.vision.synthetic.render_run`) takes a trajectory as plain arrays.
:func:`sim_trajectory` runs the event-driven simulation and hands over its trajectory
and the density profile over the same window, for videos with a known answer.
"""
from __future__ import annotations


#: The reference column of the paper's Fig. 10 (steel, N = 10).
REFERENCE = dict(beads=10, eps=0.92, eps_plate=1.0, frequency_hz=21.0, amplitude_mm=1.97,
                 diameter_mm=2.99)


def sim_trajectory(n_frames: int, *, fps: float = 50.0, seed: int = 1,
                   transient_periods: float = 200.0, sample_rate_hz: float = 5000.0,
                   profile_bins_per_d: int = 10, beads: int = 10, eps: float = 0.92,
                   eps_plate: float = 1.0, frequency_hz: float = 21.0, amplitude_mm: float = 1.97,
                   diameter_mm: float = 2.99):
    """The event-driven simulation's trajectory, as the forward model's input.

    Runs :func:`sim.simulate` for ``transient_periods`` plus the ``n_frames / fps``
    seconds the video covers, recording the trajectory at ``sample_rate_hz``
    from the end of the transient, and the density profile over the same window.
    The profile's bins are aligned with the pipeline's (edges on multiples of the
    bin width ``dz = A / k``, ``dz`` close to ``d / profile_bins_per_d``), so the
    two profiles compare bin by bin with ``analyse_run(..., bin_mm=dz_mm)``.

    Returns
    -------
    trajectory : vision.Trajectory
        ``t_s`` (from the end of the transient), ``z_m`` (N columns, z* above the
        plate's mean surface), ``plate_z_m``.
    result : sim.SimResult
        The whole simulation result (``profile``: z_m, rho_per_m, rho_err_per_m).
    dz_mm : float
        The profile's bin width (mm).
    """
    import math
    from beadcol.common.constants import G_M_S2
    from beadcol.sim import Observables, SimParams, simulate
    from beadcol.vision.synthetic import Trajectory
    p = SimParams(beads=beads, eps=eps, eps_plate=eps_plate, frequency_hz=frequency_hz,
                  amplitude_m=amplitude_mm * 1e-3, diameter_m=diameter_mm * 1e-3)
    t0 = transient_periods / frequency_hz
    window_periods = (n_frames / fps) * frequency_hz + 0.05
    k = max(1, round(amplitude_mm / (diameter_mm / profile_bins_per_d)))
    dz = amplitude_mm / k
    z_top = beads * diameter_mm + 4 * (amplitude_mm * 1e-3 * 2 * math.pi * frequency_hz) ** 2 \
        / G_M_S2 * 1e3 + 2 * amplitude_mm
    n_bins = int(math.ceil((z_top + amplitude_mm) / dz))
    obs = Observables(frame_rate_hz=sample_rate_hz, trajectory_start_s=t0, profile_bins=n_bins,
                      profile_z_max_m=(n_bins * dz - amplitude_mm) * 1e-3)
    r = simulate(p, periods=transient_periods + window_periods,
                 transient_periods=transient_periods, seed=seed, observables=obs)
    tr = r.trajectory
    z = tr[[f"z{i + 1}_m" for i in range(beads)]].to_numpy(float)
    return Trajectory(tr.t_s.to_numpy(float), z, tr.plate_z_m.to_numpy(float)), r, dz
