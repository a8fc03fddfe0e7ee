"""The numba kernels against their Python references and analytic answers."""
from __future__ import annotations

import math

import numpy as np
import pytest

from beadcol.vision import _kernels as K


@pytest.mark.parametrize("engine", ["python", "numba"])
def test_render_points_integral_and_centroid(engine):
    img = np.zeros((40, 30))
    K.kernel("render_points", engine)(img, np.array([12.3]), np.array([20.7]), np.array([500.0]), 1.4)
    yy, xx = np.mgrid[0:40, 0:30]
    assert img.sum() == pytest.approx(500.0, rel=1e-6)
    assert (img * xx).sum() / img.sum() == pytest.approx(12.3, abs=1e-6)
    assert (img * yy).sum() / img.sum() == pytest.approx(20.7, abs=1e-6)


def test_engines_agree_on_profile_and_runs(rng):
    img = rng.integers(0, 255, size=(50, 20)).astype(np.uint8)
    col0 = np.full(50, 5, np.int64)
    wts = rng.random((50, 7))
    wsum = wts.sum(axis=1)
    ring = np.tile(np.array([1, 2, 3, 14, 15, 16]), (50, 1)).astype(np.int64)
    kern = np.array([0.25, 0.5, 0.25])
    outs = []
    for eng in ("python", "numba"):
        p, q, bg = np.empty(50), np.empty(50), np.empty(50)
        K.kernel("band_profile", eng)(img, col0, wts, wsum, ring, 3, kern, np.zeros(50), p, q, bg)
        st, en = np.empty(10, np.int64), np.empty(10, np.int64)
        n = K.kernel("find_runs", eng)(q, float(np.median(q)), st, en)
        outs.append((p, q, bg, n, st[:min(n, 10)], en[:min(n, 10)]))
    for a, b in zip(*outs):
        np.testing.assert_allclose(a, b, rtol=1e-12)


def test_find_runs_counts_edges():
    q = np.array([0, 2, 2, 0, 0, 3, 0, 5.0])
    st, en = np.empty(4, np.int64), np.empty(4, np.int64)
    n = K.kernel("find_runs")(q, 1.0, st, en)
    assert n == 3
    assert st[:3].tolist() == [1, 5, 7] and en[:3].tolist() == [3, 6, 8]


@pytest.mark.parametrize("engine", ["python", "numba"])
def test_fit_gauss_recovers_subpixel_centre(engine):
    img = np.full((21, 21), 10.0)
    K.kernel("render_points", engine)(img, np.array([10.37]), np.array([9.81]), np.array([900.0]), 1.5)
    out = np.zeros(6)
    st = K.kernel("fit_gauss", engine)(img, 10.0, 10.0, 1.5, 4, True, 30, out)
    assert st == 0
    # a pixel-integrated Gaussian is symmetric: the fit centre is exact, sigma^2 ~ 1.5^2 + 1/12
    assert out[0] == pytest.approx(10.37, abs=1e-3)
    assert out[1] == pytest.approx(9.81, abs=1e-3)
    assert out[4] == pytest.approx(math.sqrt(1.5 ** 2 + 1 / 12), abs=0.02)
    assert out[3] == pytest.approx(10.0, abs=0.5)


def test_fit_gauss_refuses_window_outside_image():
    out = np.zeros(6)
    assert K.kernel("fit_gauss")(np.zeros((10, 10)), 1.0, 5.0, 1.5, 4, False, 10, out) == 1


@pytest.mark.parametrize("engine", ["python", "numba"])
def test_fit_gauss4_is_the_generic_fit_to_the_bit(engine, rng):
    """The written-out 4-parameter fit of the detector against the generic fit with the width
    held: the same status and the same numbers, bit for bit, on noisy spots of every offset
    (and on windows that leave the image or do not converge)."""
    gen, four = K.kernel("fit_gauss", engine), K.kernel("fit_gauss4", engine)
    n = 40 if engine == "python" else 400
    statuses = set()
    for k in range(n):
        img = rng.normal(8.0, 2.0, size=(17, 17))
        if k % 10:  # every 10th window is noise only
            K.kernel("render_points", "numba")(img, rng.uniform(6, 10, 1), rng.uniform(6, 10, 1),
                                               rng.uniform(100, 3000, 1), 1.4)
        img = np.round(img)
        x0, y0 = rng.uniform(2, 14, 2)
        a, b = np.full(6, np.nan), np.full(6, np.nan)
        sa = gen(img, x0, y0, 1.4, 4, False, 20, a)
        sb = four(img, x0, y0, 1.4, 4, 20, b)
        statuses.add(sa)
        assert sa == sb
        if sa == 0:
            assert np.array_equal(a, b)
    assert statuses >= {0, 1}


def test_engine_policy_is_checked():
    from beadcol.common.errors import ParameterError
    with pytest.raises(ParameterError, match="engine: expected one of"):
        K.check_engine("gpu")


@pytest.mark.parametrize("engine", ["python", "numba"])
@pytest.mark.parametrize("n_frames", [1, 4, 7])
def test_temporal_median_u8_equals_numpy(engine, n_frames, rng):
    stack = rng.integers(0, 256, size=(n_frames, 9, 5)).astype(np.uint8)
    stack[:, 0, 0] = 255  # the top bin
    stack[:, 0, 1] = 0
    out = np.full((9, 5), -1.0)
    K.kernel("temporal_median_u8", engine)(stack, out)
    np.testing.assert_array_equal(out, np.median(stack, axis=0))


def test_ndtr_is_the_normal_cdf():
    z = np.array([-40.0, -1.0, 0.0, 0.5, 3.0])
    for eng in ("python", "numba"):
        out = np.empty(z.size)
        K.kernel("ndtr", eng)(z, out)
        np.testing.assert_allclose(out, [0.0, 0.15865525393145707, 0.5, 0.6914624612740131,
                                         0.9986501019683699], atol=1e-15)


def test_edge_fit_engines_agree_and_find_the_minimum(rng):
    """The Nelder-Mead kernel of the diameter's edge fit: both engines reach the same point,
    and it is the likelihood's minimum (no neighbouring point is lower)."""
    x = np.sort(20.0 + np.where(rng.random(400) < 0.3, 0.0, rng.exponential(1.0, 400))
                + rng.normal(0, 0.07, 400))
    lo, hi = float(x[0]) - 0.3, float(x[-1])
    args = (lo, hi, 0.07, True, lo - 0.35, hi, 1e-5, 1.0, -1.0)
    p0 = np.array([20.1, 0.5, 0.0])
    simplex = np.vstack([p0, p0 + np.diag([0.05, 0.1, 0.1])])
    outs = []
    for eng in ("python", "numba"):
        out = np.empty(3)
        f = K.kernel("edge_fit", eng)(x, *args, simplex, 1e-7, 1e-7, 4000, out)
        outs.append((out, f))
    np.testing.assert_allclose(outs[0][0], outs[1][0], rtol=1e-9)
    best, f = outs[1]
    assert abs(best[0] - 20.0) < 0.03
    obj = K.kernel("edge_obj", "numba")
    for j in range(3):
        for h in (-1e-3, 1e-3):
            q = best.copy()
            q[j] += h
            assert obj(q, x, *args) >= f - 1e-9
