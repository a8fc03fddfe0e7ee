"""beadcol.fitting.executor: local workers run single-threaded and give the serial results."""
from __future__ import annotations

import os

import pytest

from beadcol.common.errors import ParameterError
from beadcol.fitting.executor import make_executor, warm_kernels, worker_count


def _h_cm(seed):
    from beadcol.sim import SimParams, simulate
    r = simulate(SimParams.from_gamma(6.0, beads=4, eps=0.9), periods=200, seed=seed)
    return r.h_cm_m, os.environ.get("NUMBA_NUM_THREADS")


def test_local_workers_equal_serial_runs():
    warm_kernels()
    with make_executor(workers=2) as ex:
        got = list(ex.map(_h_cm, [1, 2, 3]))
    assert [h for h, _ in got] == [_h_cm(s)[0] for s in (1, 2, 3)]
    assert {t for _, t in got} == {"1"}


def test_worker_count():
    assert worker_count(3) == 3
    assert worker_count() >= 1
    with pytest.raises(ParameterError, match="workers"):
        worker_count(0)
