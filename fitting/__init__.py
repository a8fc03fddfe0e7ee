"""Fitting restitution coefficients against recordings, the paper's figures, and the CLI.

``fitting`` is the one package that couples ``sim``, ``vision`` and ``acoustics``;
nothing imports it.

Public API of the fit (loaded on first use)::

    from beadcol.fitting import fit_restitution
    res = fit_restitution(["data/demo/steel-n10-f21"])
    print(res.summary())
"""

_FIT = {"fit_restitution": "beadcol.fitting.fit", "FitResult": "beadcol.fitting.fit",
        "FitSettings": "beadcol.fitting.fit", "write_report": "beadcol.fitting.report",
        "observe_run": "beadcol.fitting.observed"}

__all__ = list(_FIT)


def __getattr__(name):
    if name in _FIT:
        import importlib
        return getattr(importlib.import_module(_FIT[name]), name)
    raise AttributeError(f"module 'beadcol.fitting' has no attribute {name!r}")
