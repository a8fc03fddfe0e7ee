"""Interrupting a resumable coverage run in the middle, as Ctrl-C would."""
from __future__ import annotations

import pytest


def interrupted_at_second_fit(run, *args, **kwargs) -> None:
    """Call ``run(*args, **kwargs)`` with :func:`beadcol.fitting.fit.fit_observed` raising
    KeyboardInterrupt on its second call; assert that it propagates.  (The coverage runs
    look ``fit_observed`` up in its module when called.)"""
    import beadcol.fitting.fit as fitmod
    orig = fitmod.fit_observed
    calls = []

    def interrupted(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return orig(*a, **k)

    fitmod.fit_observed = interrupted
    try:
        with pytest.raises(KeyboardInterrupt):
            run(*args, **kwargs)
    finally:
        fitmod.fit_observed = orig
