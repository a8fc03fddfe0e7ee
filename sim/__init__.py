"""The event-driven column of beads on a vibrating plate (Luding et al. 1994).

Public API::

    from sim import SimParams, Observables, simulate
    res = simulate(SimParams.from_gamma(8.0, frequency_hz=20, beads=10, eps=0.92),
                   periods=2000, seed=1, observables=Observables(flight_times=True))
    print(res.summary())
"""
from sim._engine import InvariantError, initial_state, simulate
from sim.observables import Observables
from sim.params import DEFAULT_VC_FRACTION, G_M_S2, SimParams
from sim.result import SimResult

__all__ = ["SimParams", "Observables", "SimResult", "simulate", "initial_state",
           "InvariantError", "G_M_S2", "DEFAULT_VC_FRACTION"]
