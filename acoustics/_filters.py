"""The analyser's filter design without ``scipy.signal``.

Importing ``scipy.signal`` costs ~0.6 s (it parses its docstrings at import), more
than half of a first analysis in a fresh process (``beadcol audio RUN`` on a 10-s
trace: ~1.1 s, of which the analysis proper is ~15 ms).  The analyser needs only
second-order Butterworth sections (a high-pass, or a band-pass of two sections),
their steady-state initial conditions and one normal quantile.  They are computed
here with the *same arithmetic* as scipy 1.17 (``butter`` -> ``buttap``,
``lp2hp_zpk``/``lp2bp_zpk``, ``bilinear_zpk``, ``zpk2sos`` with nearest pairing;
``sosfilt_zi`` -> ``lfilter_zi``), so the coefficients are equal to the bit
(``tests/acoustics/test_filters.py`` checks that against scipy on random bands).
The python engine's reference paths and the forward model still use scipy.
"""
from __future__ import annotations

from statistics import NormalDist

import numpy as np

from beadcol.common.errors import ParameterError

__all__ = ["butter2_sos", "sosfilt_zi", "norm_isf"]


def _buttap2():
    m = np.arange(-1, 2, 2, dtype=np.float64)
    return -np.exp(1j * np.pi * m / (2 * 2))


def _poly(roots: np.ndarray) -> np.ndarray:
    """``scipy.signal._polyutils.poly`` (numpy's convolution, real when conjugate)."""
    a = np.ones((1,), dtype=roots.dtype)
    one = np.ones_like(roots[0])
    for r in roots:
        a = np.convolve(a, np.stack((one, -r)), mode="full")
    if np.iscomplexobj(a):
        rr = np.asarray(roots, dtype=np.complex128)
        if np.all(np.sort(rr.imag) == np.sort(np.conj(rr).imag)):
            a = np.real(a).copy()
    return a


def _cplx_representatives(p: np.ndarray) -> np.ndarray:
    """``scipy.signal._filter_design._cplxreal`` for conjugate pairs of distinct real
    parts (two Butterworth pairs): one element per pair, the average of the pair."""
    tol = 100 * np.finfo(np.float64).eps
    p = p[np.lexsort((abs(p.imag), p.real))]
    if np.any(abs(p.imag) <= tol * abs(p)):
        raise ParameterError("butter2_sos: a real pole (band too wide for two pairs)")
    zp, zn = p[p.imag > 0], p[p.imag < 0]
    if zp.size != zn.size or np.any(abs(zp - zn.conj()) > tol * abs(zn)):
        raise ParameterError("butter2_sos: poles not in conjugate pairs")
    return (zp + zn.conj()) / 2


def butter2_sos(sample_rate_hz: float, low_hz: float, high_hz: float | None = None) -> np.ndarray:
    """Second-order Butterworth sections: a high-pass at ``low_hz`` (``high_hz`` None,
    one section) or a band-pass ``low_hz``-``high_hz`` (two sections).

    Equal to the bit to ``scipy.signal.butter(2, ..., fs=sample_rate_hz,
    output='sos')`` (same operations in the same order).

    Returns
    -------
    ndarray, shape (1, 6) or (2, 6)
        ``[b0, b1, b2, 1, a1, a2]`` per section, as ``scipy.signal.sosfilt`` takes them.
    """
    fs = float(sample_rate_hz)
    band = [low_hz] if high_hz is None else [low_hz, high_hz]
    wn = np.asarray(band if high_hz is not None else low_hz, dtype=np.float64) / (fs / 2)
    if not (np.all(wn > 0) and np.all(wn < 1)):
        raise ParameterError(f"butter2_sos: corners {band} Hz must lie in (0, {fs / 2:g}) Hz")
    if high_hz is not None and not wn[0] < wn[1]:
        raise ParameterError(f"butter2_sos: expected low_hz < high_hz, got {band}")
    p = _buttap2()
    k = 1.0
    fsd = 2.0
    warped = 2 * fsd * np.tan(np.pi * wn / fsd)
    if high_hz is None:  # lp2hp_zpk (no promotion of the empty zeros)
        z = np.asarray([], dtype=np.float64)
        wo = float(warped)
        degree = p.shape[0] - z.shape[0]
        z, p, k = (np.concatenate((wo / z, np.zeros(degree))), wo / p,
                   k * np.real(np.prod(-z) / np.prod(-p)))
    else:  # lp2bp_zpk (zeros promoted to complex with the poles)
        z = np.asarray([], dtype=np.complex128)
        bw = float(warped[1] - warped[0])
        wo = float(np.sqrt(warped[0] * warped[1]))
        degree = p.shape[0] - z.shape[0]
        p_lp = (p * bw / 2).astype(np.complex128)
        z = np.concatenate((z, np.zeros(degree)))
        p = np.concatenate((p_lp + np.sqrt(p_lp ** 2 - wo ** 2),
                            p_lp - np.sqrt(p_lp ** 2 - wo ** 2)))
        k = k * bw ** degree
    # bilinear_zpk at fs = 2
    degree = p.shape[0] - z.shape[0]
    fs2 = 2.0 * fsd
    z_z = np.concatenate(((fs2 + z) / (fs2 - z), -np.ones(degree)))
    p_z = (fs2 + p) / (fs2 - p)
    k_z = k * np.real(np.prod(fs2 - z) / np.prod(fs2 - p))
    # zpk2sos, nearest pairing: zeros all real (+-1), poles in conjugate pairs
    zr = np.real(z_z[np.lexsort((abs(z_z.imag), z_z.real))]) if np.iscomplexobj(z_z) \
        else np.sort(z_z)
    zr = zr.astype(np.float64)
    pc = _cplx_representatives(p_z)
    n_sec = pc.size
    sos = np.zeros((n_sec, 6))
    for si in range(n_sec - 1, -1, -1):
        i1 = np.argmin(np.abs(1 - np.abs(pc)))  # the pole nearest the unit circle last
        p1 = pc[i1]
        pc = np.delete(pc, i1)
        j1 = np.argsort(np.abs(zr - p1))[0]
        z1 = zr[j1]
        zr = np.delete(zr, j1)
        j2 = np.argsort(np.abs(zr - p1))[0]
        z2 = zr[j2]
        zr = np.delete(zr, j2)
        b = np.multiply(np.asarray([1.0]), _poly(np.asarray([z1, z2])))
        a = _poly(np.asarray([p1, p1.conj()]))
        sos[si, 3 - b.size:3] = b
        sos[si, 6 - a.size:6] = a
    sos[0][:3] *= float(np.real(k_z))
    return sos


def sosfilt_zi(sos: np.ndarray) -> np.ndarray:
    """``scipy.signal.sosfilt_zi``: the sections' state in the steady state of a unit
    step (same arithmetic: ``lfilter_zi``'s linear solve per section)."""
    sos = np.asarray(sos, dtype=np.float64)
    if sos.ndim != 2 or sos.shape[1] != 6:
        raise ParameterError(f"sosfilt_zi: sos must be shape (n_sections, 6), got {sos.shape}")
    zi = np.empty((sos.shape[0], 2))
    scale = 1.0
    for s in range(sos.shape[0]):
        b, a = sos[s, :3], sos[s, 3:]
        if a[0] != 1.0:
            b, a = b / a[0], a / a[0]
        comp = np.zeros((2, 2))
        comp[0] = -a[1:] / a[0]
        comp[1, 0] = 1.0
        i_minus_a = np.eye(2) - comp.T
        zi[s] = scale * np.linalg.solve(i_minus_a, b[1:] - a[1:] * b[0])
        scale *= np.sum(b) / np.sum(a)
    return zi


_NORMAL = NormalDist()


def norm_isf(q: float) -> float:
    """Upper-tail quantile of the standard normal, ``scipy.stats.norm.isf(q)`` =
    ``-scipy.special.ndtri(q)`` to <= 1e-15 relative (Wichura's AS241, stdlib)."""
    q = float(q)
    if not 0.0 < q < 1.0:
        raise ParameterError(f"norm_isf: expected 0 < q < 1, got {q!r}")
    return -_NORMAL.inv_cdf(q)
