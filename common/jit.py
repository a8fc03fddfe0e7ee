"""The project's one numba decorator.

Every kernel in beadcol is compiled with ``@jit``: nopython, ``cache=True`` (the
on-disk cache makes the second test session start fast), no fastmath (results
must be reproducible and IEEE-exact where tests check conservation laws).
"""
from __future__ import annotations

import numba

jit = numba.njit(cache=True, nogil=True)
"""``@jit`` -- ``numba.njit(cache=True, nogil=True)``."""

jit_parallel = numba.njit(cache=True, nogil=True, parallel=True)
"""``@jit_parallel`` for kernels with an explicit ``numba.prange`` loop."""
