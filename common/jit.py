"""The project's one numba decorator.

Every kernel in beadcol is compiled with ``@jit``: nopython, ``cache=True`` (the
on-disk cache makes the second test session start fast), no fastmath (results
must be reproducible and IEEE-exact where tests check conservation laws).
"""
from __future__ import annotations

import numba

jit = numba.njit(cache=True, nogil=True)
"""``@jit`` -- ``numba.njit(cache=True, nogil=True)``."""

ENGINES = ("auto", "python", "numba")
"""The ``engine`` policy strings every public function with kernels accepts."""


def check_engine(engine: str) -> str:
    """Validate an ``engine`` policy string; returns the resolved ``'python'`` or ``'numba'``.

    ``'auto'`` resolves to ``'numba'`` (numba is a dependency); ``'python'`` runs the
    pure-Python reference of each kernel (slow; for tests and debugging).
    """
    from beadcol.common.errors import ParameterError
    if engine not in ENGINES:
        raise ParameterError(f"engine: expected one of {', '.join(map(repr, ENGINES))}, "
                             f"got {engine!r}")
    return "python" if engine == "python" else "numba"


jit_parallel = numba.njit(cache=True, nogil=True, parallel=True)
"""``@jit_parallel`` for kernels with an explicit ``numba.prange`` loop."""

jit_ieee = numba.njit(cache=True, nogil=True, error_model="numpy")
"""``@jit`` with IEEE division (x / 0 is inf or nan, as in numpy; no ZeroDivisionError).

numba's default error model tests every float division for a zero divisor and keeps an
exception path beside it.  The simulation's event loop guards its divisions itself and
its driver checks every batch's state for non-finite values, so its kernels use this:
it removes a compare-and-branch per division on the hot path.
"""


def drop_stale_cache(package_file: str, modules: tuple[str, ...]) -> None:
    """Delete a package's numba cache when any of ``modules`` (source files) changed.

    numba's on-disk cache checks only the source file of the cached function itself: a
    kernel in ``_kernels.py`` that calls a kernel in ``_roots.py`` keeps the old callee's
    machine code after ``_roots.py`` is edited.  Call this at the top of the module
    whose kernels call across files, before anything is compiled: it hashes the listed
    source files and, when the hash differs from the one stored beside the cache, removes
    the cache entries of those modules.  Cheap (a few small files hashed at import).
    """
    import hashlib
    from pathlib import Path

    pkg = Path(package_file).resolve().parent
    cache = pkg / "__pycache__"
    h = hashlib.sha1()
    for m in modules:
        try:
            h.update((pkg / f"{m}.py").read_bytes())
        except OSError:
            return
    digest = h.hexdigest()
    stamp = cache / "beadcol-numba-sources.sha1"
    try:
        if stamp.read_text() == digest:
            return
    except OSError:
        pass
    try:
        cache.mkdir(exist_ok=True)
        for m in modules:
            for f in cache.glob(f"{m}.*.nb[ic]"):
                f.unlink(missing_ok=True)
        stamp.write_text(digest)
    except OSError:
        pass  # read-only install: numba then caches elsewhere or not at all


def is_cached(dispatcher) -> bool | None:
    """Whether numba's on-disk cache holds compiled code of ``dispatcher`` (None: unknown).

    Reads the cache index's location from numba's dispatcher; any signature counts.
    """
    import os
    try:
        return os.path.exists(dispatcher._cache._cache_file._index_path)
    except AttributeError:
        return None


def compile_notice(module: str, kernel: str, typical_s: float) -> bool:
    """Say on stderr that kernels will compile when ``module.kernel`` is not in the cache.

    Returns True when the notice was given.  ``typical_s`` is the command's measured cold
    start on a reference machine (``beadcol bench startup`` measures it on this one).
    """
    import importlib
    import sys
    try:
        d = getattr(importlib.import_module(module), kernel)
    except (ImportError, AttributeError):
        return False
    if is_cached(d) is False:
        print(f"beadcol: compiling kernels (first run only, ~{typical_s:.0f} s; "
              "'beadcol warmup' compiles every stage at once)", file=sys.stderr, flush=True)
        return True
    return False
