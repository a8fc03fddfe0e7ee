"""Shared fixtures of the acoustics tests: small synthetic runs with known answers."""
from __future__ import annotations

import math

import numpy as np
import pytest

from beadcol.acoustics.synthetic import block_collisions, synthesize_trace

F_HZ = 25.0
GAMMA = 4.1  # period 2 for the completely inelastic block
A_MM = GAMMA * 9.81 / (2 * math.pi * F_HZ) ** 2 * 1e3


BENCH_SEED = 20261214  # beadcol.benchmarks.audio's default --seed


@pytest.fixture(scope="session")
def bench_base():
    """The bench's clean 10-s render (``beadcol bench audio``, default seed): the
    simulated period-2 column (the demo's parameters) after the transient; fresh noise
    by ``.with_snr(snr, rng=np.random.default_rng(noise_seed))`` -- the bench's case k
    of ``--seed S`` is noise seed ``S + 1 + k``."""
    from beadcol.fitting.sim_audio import DEMO_SIM, simulate_collisions
    f = DEMO_SIM["frequency_hz"]
    run = simulate_collisions(DEMO_SIM["gamma"], frequency_hz=f, duration_s=10.0,
                              beads=DEMO_SIM["beads"], eps=DEMO_SIM["eps"],
                              eps_plate=DEMO_SIM["eps_plate"], diameter_m=DEMO_SIM["diameter_m"],
                              transient_periods=DEMO_SIM["transient_periods"],
                              seed=DEMO_SIM["sim_seed"])
    log = run.log
    return synthesize_trace(log.t_s, log.pair, log.v_rel_m_s, frequency_hz=f,
                            amplitude_mm=log.amplitude_mm, sample_rate_hz=50_000.0, snr_db=20.0,
                            t_start_s=run.t_start_s, duration_s=10.0, drive_phase_rad=0.0,
                            rng=np.random.default_rng(BENCH_SEED))


def _sim_at(gamma):
    from beadcol.fitting.sim_audio import DEMO_SIM, simulate_collisions
    run = simulate_collisions(gamma, frequency_hz=DEMO_SIM["frequency_hz"], duration_s=6.0,
                              beads=DEMO_SIM["beads"], eps=DEMO_SIM["eps"],
                              eps_plate=DEMO_SIM["eps_plate"], diameter_m=DEMO_SIM["diameter_m"],
                              transient_periods=DEMO_SIM["transient_periods"],
                              seed=DEMO_SIM["sim_seed"])
    return run.log, run


@pytest.fixture(scope="session")
def sim_gamma46():
    """6 s of the simulated column at Gamma = 4.6 (the demo's parameters otherwise):
    ``(log, run)`` of :func:`fitting.sim_audio.simulate_collisions` -- what
    ``beadcol bench audio --gamma 4.6 --duration-s 6`` renders."""
    return _sim_at(4.6)


@pytest.fixture(scope="session")
def sim_gamma43():
    """As :func:`sim_gamma46` at Gamma = 4.3."""
    return _sim_at(4.3)


@pytest.fixture(scope="session")
def sim_gamma30():
    """As :func:`sim_gamma46` at Gamma = 3.0 (period 1; its first landing 0.15 ms after
    the rendered trace starts)."""
    return _sim_at(3.0)


@pytest.fixture(scope="session")
def sim_gamma53():
    """As :func:`sim_gamma46` at Gamma = 5.3 (period 2: one landing every two cycles)."""
    return _sim_at(5.3)


@pytest.fixture(scope="session")
def sim_gamma56():
    """As :func:`sim_gamma46` at Gamma = 5.6 (one landing every two cycles)."""
    return _sim_at(5.6)


def base_render(log, run, seed: int):
    """The bench's clean render of a simulated run (``--seed seed``; 20 dB, 50 kHz, drive
    phase 0): fresh noise by ``.with_snr(snr, rng=...)``."""
    return synthesize_trace(log.t_s, log.pair, log.v_rel_m_s, frequency_hz=log.frequency_hz,
                            amplitude_mm=log.amplitude_mm, sample_rate_hz=50_000.0,
                            snr_db=20.0, t_start_s=run.t_start_s, duration_s=run.duration_s,
                            drive_phase_rad=0.0, rng=np.random.default_rng(seed))


def bench_render(log, run, seed: int, snr_db: float, snr_list=(20.0, 15.0, 12.0, 10.0)):
    """The bench's render of ``--seed seed --snr-db *snr_list`` at ``snr_db`` (its case k
    draws the noise from ``seed + 1 + k``)."""
    base = base_render(log, run, seed)
    k = list(snr_list).index(snr_db)
    return base.with_snr(snr_db, rng=np.random.default_rng(seed + 1 + k))


@pytest.fixture(scope="session")
def period2_trace():
    """2.5 s of a period-2 run at 20 dB, with in-flight bead clicks and a drive channel."""
    rng = np.random.default_rng(11)
    log = block_collisions(F_HZ, A_MM, 2.5, inflight_clicks=0.5, drive_phase_rad=0.7, rng=rng)
    return synthesize_trace(log.t_s, log.pair, log.v_rel_m_s, frequency_hz=F_HZ,
                            amplitude_mm=A_MM, snr_db=20.0, drive_phase_rad=0.7, rng=rng)


def match(detected: np.ndarray, truth: np.ndarray, tol_s: float = 0.5e-3):
    """Pair detections with true times (nearest within ``tol_s``): errors, missed, false."""
    detected = np.sort(np.asarray(detected))
    truth = np.sort(np.asarray(truth))
    err, used = [], np.zeros(detected.size, bool)
    missed = 0
    for t in truth:
        if detected.size == 0:
            missed += 1
            continue
        j = int(np.argmin(np.abs(detected - t)))
        if abs(detected[j] - t) <= tol_s and not used[j]:
            used[j] = True
            err.append(detected[j] - t)
        else:
            missed += 1
    return np.asarray(err), missed, int((~used).sum())
