"""The event-driven column of beads on a vibrating plate (Luding et al. 1994).

Public API::

    from beadcol.sim import SimParams, Observables, simulate
    res = simulate(SimParams.from_gamma(8.0, frequency_hz=20, beads=10, eps=0.92),
                   periods=2000, seed=1, observables=Observables(flight_times=True))
    print(res.summary())
"""
from beadcol.sim._engine import InvariantError, initial_state, simulate
from beadcol.sim.observables import Observables
from beadcol.sim.params import DEFAULT_VC_FRACTION, G_M_S2, SimParams
from beadcol.sim.result import SimResult

__all__ = ["SimParams", "Observables", "SimResult", "simulate", "initial_state",
           "InvariantError", "G_M_S2", "DEFAULT_VC_FRACTION"]
