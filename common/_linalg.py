"""Small dense linear algebra for numba kernels (private).

Least-squares fits inside the kernels of :mod:`beadcol.vision` and
:mod:`beadcol.acoustics` solve systems of a few unknowns per call, millions of times;
LAPACK's call overhead would dominate, so they share this one elimination.
"""
from __future__ import annotations

from beadcol.common.jit import jit


def solve_small_py(a, b, m):
    """Solve the ``m`` x ``m`` system ``a x = b`` in place (Gaussian elimination, partial pivoting).

    Reference implementation of :func:`solve_small`.  ``a`` (at least (m, m)) and ``b``
    (at least (m,)) are overwritten; the solution ends up in ``b[:m]``.  Returns False
    (and leaves ``b`` undefined) when a pivot is below 1e-300 in magnitude or not a number.
    No allocation.
    """
    for c in range(m):
        p = c
        for r in range(c + 1, m):
            if abs(a[r, c]) > abs(a[p, c]):
                p = r
        if not abs(a[p, c]) >= 1e-300:
            return False
        if p != c:
            for j in range(m):
                t = a[c, j]
                a[c, j] = a[p, j]
                a[p, j] = t
            t = b[c]
            b[c] = b[p]
            b[p] = t
        for r in range(c + 1, m):
            f = a[r, c] / a[c, c]
            for j in range(c, m):
                a[r, j] -= f * a[c, j]
            b[r] -= f * b[c]
    for c in range(m - 1, -1, -1):
        s = b[c]
        for j in range(c + 1, m):
            s -= a[c, j] * b[j]
        b[c] = s / a[c, c]
    return True


solve_small = jit(solve_small_py)
