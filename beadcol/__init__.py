"""beadcol: vibrated one-dimensional columns of beads, after Luding et al., Phys. Rev. E 49, 1634 (1994).

Subpackages (each a top-level folder of the source tree):

* :mod:`beadcol.sim`        -- the event-driven column and its observables;
* :mod:`beadcol.vision`     -- CCD videos of the light dots -> bead heights -> rho(z), h_cm;
* :mod:`beadcol.acoustics`  -- microphone traces -> impact times -> flight times T_fl;
* :mod:`beadcol.fitting`    -- couples the three: restitution fits, sweeps, the command line;
* :mod:`beadcol.common`     -- what the stages agree on (run folders, impact grouping, output).
"""
from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("beadcol")
except PackageNotFoundError:  # a source tree that is not installed
    __version__ = "0+unknown"

__all__ = ["__version__"]
